"""``WheelLeg-InSitu-v0``: in-situ leveling (paper section 4.3.2) from a tilted start."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.envs import base
from wheelleg_env.envs.base import WheelLegBaseEnv
from wheelleg_env.envs.checks import START_ANGLE, Choice, EnvArgumentError, Real, check_arguments, check_value
from wheelleg_env.geometry import GEOMETRY, LEG_SIGN_X, RobotGeometry

#: Table 3 of the paper: starting (pitch, roll) in degrees of the five in-situ leveling trials.
TABLE3_START_DEG: dict[str, tuple[float, float]] = {
    "table3-1": (15.7, -2.2),
    "table3-2": (3.2, 9.6),
    "table3-3": (-10.9, 10.1),
    "table3-4": (-20.1, 3.2),
    "table3-5": (-7.9, -8.5),
}
CASES = tuple(TABLE3_START_DEG) + ("random",)


def stance_lengths(
    roll_rad: float, pitch_rad: float, geometry: RobotGeometry = GEOMETRY, tol_m: float = 1e-9
) -> np.ndarray:
    """Cylinder lengths that hold the body at (roll, pitch) with all four wheels on flat ground.

    Every wheel centre must sit one wheel radius above the ground: ``T_z + (R w_i(L_i))_z = r``. Each leg's
    height is monotonic in its length, so each L_i follows in closed form for a given body height T_z; T_z itself
    is chosen by bisection (to ``tol_m``) so the legs are centred in the stroke (equal margin at both ends).
    Raises ValueError when no body height fits the tilt inside the stroke.
    """
    g = geometry
    row = kinematics.rotation_zyx(roll_rad, pitch_rad, 0.0)[2]
    lo_L, hi_L = g.cylinder_min_m, g.cylinder_max_m

    def heights(L: np.ndarray) -> np.ndarray:  # (R w_i)_z for each leg
        return kinematics.wheel_centres_body(L, np.zeros(4), g, check=False) @ row

    # With the arms straight (theta = 0) the wheel centre is w_i = o_i + [s_i P_x, 0, -P_z], and eq. (4) gives
    # P_x = l_AH + l_HE cos(phi), P_z = l_EG - l_HE sin(phi): the tilted height (R w_i)_z is
    # K_i + l_HE (A_i cos(phi) + B sin(phi)), a sinusoid in the link angle phi, so each leg's length for a body
    # height follows in closed form (phi = asin(c / R) - d, then eq. (1) inverted), clipped to the stroke where
    # the height is out of its reach (the check below then refuses the tilt).
    b = g.link_he_m
    A, B = row[0] * LEG_SIGN_X, row[2]
    K = g.leg_origins_m @ row + A * g.arm_length_ah_m - B * g.fork_eg_m
    R, d = np.hypot(A, B), np.arctan2(A, B)
    a = g.link_ch_m

    def lengths_for(tz: float) -> np.ndarray:
        c = (g.wheel_radius_m - tz - K) / (b * R)
        che = g.anchor_c_angle_rad - (np.arcsin(np.clip(c, -1.0, 1.0)) - d)
        return np.clip(np.sqrt(a * a + b * b - 2.0 * a * b * np.cos(che)), lo_L, hi_L)

    # body height at which the legs sit symmetrically inside the stroke
    t_lo, t_hi = -1.0, 2.0
    while t_hi - t_lo > tol_m:
        tz = 0.5 * (t_lo + t_hi)
        L = lengths_for(tz)
        if (L.min() - lo_L) < (hi_L - L.max()):
            t_lo = tz
        else:
            t_hi = tz
    L = lengths_for(0.5 * (t_lo + t_hi))
    err = np.abs(heights(L) - (g.wheel_radius_m - 0.5 * (t_lo + t_hi)))
    if np.any(err > 1e-6):
        raise ValueError(
            f"pitch {math.degrees(pitch_rad):.1f} deg, roll {math.degrees(roll_rad):.1f} deg cannot be made with "
            f"cylinder offsets on flat ground within the {lo_L * 1e3:.0f}-{hi_L * 1e3:.0f} mm stroke"
        )
    return L


#: What each argument may be: the base env's and these (checked at construction).
ARGUMENTS = {**base.ARGUMENTS, "case": Choice(tuple(CASES)), "duration_s": Real(0.0, 120.0, lo_open=True, unit="s")}


class WheelLegInSituEnv(WheelLegBaseEnv):
    """
    ## Description
    In-situ leveling (paper section 4.3.2, Table 3): the robot stands still on flat ground, tilted by moving
    some cylinders; the agent must level the body with the four cylinders within a fixed duration.

    ## Cases
    `case="table3-1"` ... `"table3-5"`: the five starting attitudes of Table 3 (pitch, roll in deg:
    (15.7, -2.2), (3.2, 9.6), (-10.9, 10.1), (-20.1, 3.2), (-7.9, -8.5)); `case="random"` (default): pitch
    uniform in [-20, 20] deg and roll in [-10, 10] deg, redrawn until the stroke can make it on flat ground.
    `reset(options={"case": ...})` overrides the case for one episode, `options={"pitch_deg": p, "roll_deg": r}`
    asks for a given start. The tilt is made by cylinder offsets (:func:`stance_lengths`).

    ## Action Space, Observation Space, Rewards
    As `WheelLeg-Course-v0` (see its docstring): four normalised cylinder speeds; the 30-value sensor
    observation; reward `level + tilt + virtual_leg + com_height + action_rate` (and the training-only
    `termination_penalty`, 0 by default).

    ## Episode End
    Truncated after `duration_s` (default 6 s, 300 control steps); terminated on tip-over or body strike.

    ## Arguments
    | Parameter     | Type  | Default    | Description                                    |
    |---------------|-------|------------|------------------------------------------------|
    | `case`        | str   | `"random"` | a Table 3 case or `random`                     |
    | `duration_s`  | float | `6.0`      | episode duration (s)                           |
    | others        |       |            | as `WheelLeg-Course-v0` (terrain is flat)      |

    Arguments are checked at construction by type and range (`wheelleg_env.envs.insitu_v0.ARGUMENTS`),
    and so are the reset options: `case` one of the cases, `pitch_deg` / `roll_deg` finite numbers in
    [-45, 45] deg (or None); a start the stroke cannot make on flat ground is refused with the numbers.

    ## Version History
    - v0: initial release.
    """

    def __init__(self, case: str = "random", duration_s: float = 6.0, **kwargs):
        check_arguments(ARGUMENTS, {"case": case, "duration_s": duration_s})
        if "max_episode_s" in kwargs:
            raise EnvArgumentError(f"argument max_episode_s={kwargs['max_episode_s']!r}: WheelLeg-InSitu-v0 takes its "
                                   "time limit as duration_s (s); allowed a finite number in (0, 120]")
        kwargs.setdefault("terrain", "flat")
        super().__init__(max_episode_s=duration_s, **kwargs)
        self.case = case
        self._episode_case = case
        self.start_attitude_deg = (0.0, 0.0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"reset options must be a dict or None; got {type(options).__name__}")
        options = dict(options or {})
        case = options.pop("case", self.case)
        check_value("case", case, Choice(tuple(CASES)), "reset option")
        requested = (options.pop("pitch_deg", None), options.pop("roll_deg", None))
        for name, v in zip(("pitch_deg", "roll_deg"), requested):
            check_value(name, v, START_ANGLE, "reset option")
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; allowed: case, pitch_deg, roll_deg")
        self._episode_case, self._requested = case, requested
        return super().reset(seed=seed)

    def _draw_start(self) -> tuple[float, float]:
        p, r = self._requested
        if p is not None or r is not None:
            return float(p or 0.0), float(r or 0.0)
        if self._episode_case != "random":
            return TABLE3_START_DEG[self._episode_case]
        for _ in range(100):
            pitch, roll = self.np_random.uniform(-20, 20), self.np_random.uniform(-10, 10)
            try:
                stance_lengths(math.radians(roll), math.radians(pitch), self.geometry)
                return float(pitch), float(roll)
            except ValueError:
                continue
        raise RuntimeError("could not draw a feasible random start")  # pragma: no cover

    def _place_for_episode(self) -> None:
        pitch_deg, roll_deg = self._draw_start()
        self.start_attitude_deg = (pitch_deg, roll_deg)
        L = stance_lengths(math.radians(roll_deg), math.radians(pitch_deg), self.geometry)
        self.place_robot(L, roll_rad=math.radians(roll_deg), pitch_rad=math.radians(pitch_deg))

    def _info(self, out, reason="", with_reward=True):
        info = super()._info(out, reason, with_reward)
        info["case"] = self._episode_case
        info["start_attitude_deg"] = self.start_attitude_deg
        return info
