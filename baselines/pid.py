"""The PID leveling baseline the paper compares NSGA-II against (section 3.3, Fig. 15).

Two independent loops, pitch and roll, each a PID on the IMU angle, mixed onto the four cylinders:

    u_pitch -> +front / -rear     (pitch > 0 is nose down: extend the front legs, which raises the front)
    u_roll  -> +right / -left     (roll > 0 is left side up: extend the right legs)
    v_i = v_max * (sx_i * u_pitch - sy_i * u_roll)

with ``sx = (+1, +1, -1, -1)`` (front/rear) and ``sy = (-1, +1, +1, -1)`` (right/left) in rf, lf, lr, rr order
(:data:`wheelleg_env.geometry.LEG_SIGN_X`, ``LEG_SIGN_Y``). Each loop's output is in units of the speed limit
(1 = 30 mm/s), so the gains below read as "fraction of the speed limit per rad".

Details that make it a fair baseline rather than a straw man:

* **Derivative on measurement**: the D term uses the IMU rate (``pitch_rate``/``roll_rate``), no derivative
  kick, no differentiated noise.
* **Saturation and mixing**: if a leg's mixed command exceeds the limit, all four are scaled by the same factor,
  so the pitch/roll ratio (the direction of correction) is kept.
* **Stroke clamp**: no command pushes a cylinder past a stroke end (:meth:`Controller.clamp_speeds`).
* **Anti-windup** (conditional integration plus a limited back-calculation, :meth:`_Loop.update`) on the
  loop's *effective* output after mixing, saturation and stroke clamp (the projection of the four clamped
  commands back onto the loop's mixing vector), so a blocked stroke or a saturated leg winds nothing up.
  ``anti_windup=False`` turns it off (for tests).
* **Leveling threshold with hysteresis**: a loop engages when its error exceeds ``engage_rad`` and releases
  (outputs zero, integrator frozen) once the error is inside ``release_rad``.
* **Stroke centring** (``centre_stroke_s``, off by default): the paper's pid has no heave, so the legs' mean stays
  where the run starts (472 mm, 50 mm above the short stroke end and 100 mm below the long one), and on a climb the
  front cylinders reach the short end first and the levelling goes on with the rear legs alone. With
  ``centre_stroke_s = T > 0`` a heave ``(mid - mean(length)) / T`` (the speed that closes the gap in ``T``) is added
  to the mixed command, clipped to what the levelling leaves of every leg's speed limit, so it never slows the
  levelling and keeps the legs' mean at mid-stroke, where the two ends are equally far (measured in
  ``docs/baselines.md``; the course residual's base, ``docs/rl-design.md`` section 13). The default keeps the
  paper's controller.

The plant from loop output to angle is an integrator (cylinder speed -> angle rate), which a P term alone levels
without steady-state error; the I term only matters against a ramp disturbance (driving onto a slope), and it is
what over-levels into the opposite tilt when it winds up (the behaviour the paper criticises).

Tuning (defaults): a grid on the paper's scenarios, roll gains at half the pitch gains (the track is about half
the wheelbase, so the roll plant is about twice as fast), scored in situ (Table 3) and on the paper course;
higher ``kp`` limit-cycles under the env's worst domain randomisation and ``Td > 0`` slows the final approach
(the grid's results: docs/baselines.md). Chosen: ``kp_pitch = 80``, ``ki_pitch = 80`` (1/s), ``kd_pitch = 0``;
``kp_roll = 40``, ``ki_roll = 40``, ``kd_roll = 0``.
"""

from __future__ import annotations

import math

import numpy as np

from wheelleg.baselines.base import Controller
from wheelleg_env.geometry import LEG_SIGN_X, LEG_SIGN_Y
from wheelleg_env.robot import RobotSpec


class _Loop:
    """One PID loop (positional form with back-calculation anti-windup and an engage/release threshold)."""

    def __init__(self, kp: float, ki: float, kd: float, tt_s: float, engage: float, release: float, aw: bool):
        self.kp, self.ki, self.kd, self.tt_s = kp, ki, kd, tt_s
        self.engage, self.release, self.anti_windup = engage, release, aw
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.active = False
        self.u_unsat = 0.0

    def output(self, error: float, rate: float) -> float:
        """Unsaturated loop output for this error (rad) and measured error rate (rad/s)."""
        if not self.active and abs(error) > self.engage:
            self.active = True
        elif self.active and abs(error) < self.release:
            self.active = False
        if not self.active:
            self.u_unsat = 0.0
            return 0.0
        self.u_unsat = self.kp * error + self.integral + self.kd * rate
        return self.u_unsat

    def update(self, error: float, u_applied: float, dt_s: float) -> None:
        """Advance the integrator once the applied (effective) output is known.

        Anti-windup: (1) conditional integration - no integration while the output is held back (saturation,
        mixing or stroke clamp) in the direction the error would push it; (2) back-calculation of the held-back
        part onto the integrator with time constant T_t, limited so that it only bleeds the integrator towards
        zero (never past it: the P term's own excess must not wind the integrator the other way); (3) the
        integrator never asks for more than the full speed limit on its own.
        """
        if not self.active:
            return
        excess = self.u_unsat - u_applied
        held = abs(excess) > 1e-9
        if not self.anti_windup:
            self.integral += self.ki * error * dt_s
            return
        if not (held and excess * error > 0):
            self.integral += self.ki * error * dt_s
        if held and excess * self.integral > 0:
            bleed = min(abs(excess) * dt_s / self.tt_s, abs(self.integral))
            self.integral -= math.copysign(bleed, self.integral)
        self.integral = min(max(self.integral, -1.0), 1.0)


class PIDController(Controller):
    """Pitch and roll PID loops mixed onto the four cylinders (module docstring).

    Gains are in fraction of the speed limit per rad (``kp``), per rad s (``ki``) and per rad/s (``kd``).

    Parameters (keyword-only): ``kp_pitch`` (80), ``ki_pitch`` (80), ``kd_pitch`` (0), ``kp_roll`` (40),
    ``ki_roll`` (40), ``kd_roll`` (0); ``tracking_time_s`` (0.1): back-calculation time constant T_t (s);
    ``engage_rad`` (0.2 deg) and ``release_rad`` (0.05 deg): leveling threshold and release, per loop;
    ``anti_windup`` (True); ``centre_stroke_s`` (0 = off): the time constant (s) of the stroke-centring heave.
    """

    name = "pid"

    def __init__(
        self,
        robot: RobotSpec | None = None,
        *,
        kp_pitch: float = 80.0,
        ki_pitch: float = 80.0,
        kd_pitch: float = 0.0,
        kp_roll: float = 40.0,
        ki_roll: float = 40.0,
        kd_roll: float = 0.0,
        tracking_time_s: float = 0.1,
        engage_rad: float = math.radians(0.2),
        release_rad: float = math.radians(0.05),
        anti_windup: bool = True,
        centre_stroke_s: float = 0.0,
    ) -> None:
        super().__init__(robot)
        if tracking_time_s <= 0:
            raise ValueError(f"tracking_time_s must be > 0; got {tracking_time_s}")
        if not (isinstance(centre_stroke_s, (int, float)) and math.isfinite(centre_stroke_s) and centre_stroke_s >= 0):
            raise ValueError(f"centre_stroke_s must be a finite number >= 0 (0 turns the centring off); "
                             f"got {centre_stroke_s!r}")
        self.centre_stroke_s = float(centre_stroke_s)
        if release_rad > engage_rad:
            raise ValueError(f"release_rad ({release_rad}) must not exceed engage_rad ({engage_rad})")
        self.pitch_loop = _Loop(kp_pitch, ki_pitch, kd_pitch, tracking_time_s, engage_rad, release_rad, anti_windup)
        self.roll_loop = _Loop(kp_roll, ki_roll, kd_roll, tracking_time_s, engage_rad, release_rad, anti_windup)
        # mixing vectors: leg speed (in units of the limit) per unit loop output
        self._mix_pitch = LEG_SIGN_X.astype(float)
        self._mix_roll = -LEG_SIGN_Y.astype(float)
        lay = self.robot.layout
        self._get = lay.get

    def reset(self) -> None:
        super().reset()
        self.pitch_loop.reset()
        self.roll_loop.reset()

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        get = self._get
        pitch, roll = float(get(obs, "pitch")[0]), float(get(obs, "roll")[0])
        pitch_rate, roll_rate = float(get(obs, "pitch_rate")[0]), float(get(obs, "roll_rate")[0])
        length = get(obs, "cylinder_length")
        # error = measured angle (target 0); its rate is the measured angle rate
        up = self.pitch_loop.output(pitch, pitch_rate)
        ur = self.roll_loop.output(roll, roll_rate)
        u = up * self._mix_pitch + ur * self._mix_roll
        peak = float(np.abs(u).max())
        if peak > 1.0:  # keep the pitch/roll direction when a leg saturates
            u = u / peak
        if self.centre_stroke_s > 0.0:  # the heave to mid-stroke, in what the levelling leaves of every leg
            mid = 0.5 * (self.length_min_m + self.length_max_m)
            heave = (mid - float(np.mean(length))) / (self.centre_stroke_s * self.speed_limit_m_s)
            u = u + min(max(heave, -float(np.min(1.0 + u))), float(np.min(1.0 - u)))
        v = self.clamp_speeds(u * self.speed_limit_m_s, length)
        # effective loop outputs after saturation and stroke clamp (mixing vectors are orthogonal, norm^2 = 4)
        u_eff = v / self.speed_limit_m_s
        self.pitch_loop.update(pitch, float(u_eff @ self._mix_pitch) / 4.0, self.dt_s)
        self.roll_loop.update(roll, float(u_eff @ self._mix_roll) / 4.0, self.dt_s)
        return v
