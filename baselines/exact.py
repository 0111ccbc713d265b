"""The exact leveling controller: the closed-form inverse of the paper's attitude model, tracked at the limit.

Beyond the paper. Where the paper searches the four cylinder adjustments with NSGA-II (section 3.2), the
leveling problem has a closed form once the wheel-centre heights are held fixed (the paper's own assumption:
"the wheel-centre positions are the same before and after leveling"):

1. wheel-centre heights above the body origin in the gravity-aligned frame, from the IMU attitude, the
   cylinder lengths and the arm angles: :func:`wheelleg_env.kinematics.wheel_heights_level_frame`
   (eqs. 5-7);
2. a level body over those heights needs ``P_z_i = O1_z - h_i + rise`` (:func:`~wheelleg_env.kinematics.level_pz`),
   with one free body height ``rise`` (4 legs, 3 constraints: height, pitch, roll fixed by the wheels);
3. the cylinder lengths follow from the linkage inverse :func:`~wheelleg_env.kinematics.length_from_pz`
   (eqs. 1-4).

The fourth freedom of the four-leg stance, the *twist* (legs rf, lr against lf, rr,
:data:`baselines.base.DIAGONAL_SIGN`), moves no rigid-body degree of freedom; it is used to balance the
ground loads: a measured diagonal load difference ``D = (F_rf + F_lr) - (F_lf + F_rr)`` asks for a P_z twist
``-twist_gain * D / twist_stiffness`` per ``tau_s``, added as its own speed (at most ``twist_share`` of the
limit) so that it acts even while the leveling motion is saturated; re-evaluated every step, it is an
integral action on D.

The rise is chosen (``rise_mode``) within the interval that keeps every leg inside the stroke with
``stroke_margin_m``:

* ``"fastest"`` (default): the middle of the required P_z changes, so the largest cylinder travel - hence the
  leveling time at the speed limit - is smallest; on flat ground this is the "middle" target of
  :func:`baselines.bound.insitu_min_time_s`;
* ``"lowest"``: the lowest body (centre of mass lowest), the shortest leg at its margin;
* ``"centred"``: the legs centred in the stroke (equal margin to both ends).

If no rise fits (the terrain twists more than the stroke allows), the rise is centred in the empty interval and
the targets are clipped to the stroke: the best the legs can do.

Tracking: the four legs move together along the straight line *in P_z* to the target (the wheel heights
relative to the body change linearly, so every intermediate stance is one a rigid body can take: no twist
builds up on the way - a straight line in cylinder length would twist the stance by the differences of
dP_z/dL between the legs, about 650 N of diagonal load in table3-4; and the tilt falls monotonically in both
axes, so no axis over-levels): ``d_i = (P_z*_i - P_z_i) / (dP_z/dL)_i``, at the speed limit when far and with
time constant ``tau_s`` when near, ``speed = d / max(tau_s, max|d| / v_max)``. The default ``tau_s = 0.1 s``
(five control periods) reaches the target without overshoot and stays stable under the env's worst domain
randomisation (2 periods of observation delay plus a 60 ms cylinder lag), where ``tau_s = 0.04 s``
limit-cycles at +-0.8 deg of roll; it costs about 0.03 s of leveling time against 0.04 s.

Speed allocation under saturation (``allocation="priority"``, the default). When the terrain asks for more than
the speed limit, scaling the whole straight line down (``allocation="uniform"``, the earlier tracker) shrinks its
twist component with it: the stance falls behind the terrain's twist, a wheel unloads, and the load-balancing twist
then takes its share from every leg. On hills seed 1010 (94.6-96.5 s) the terrain asks for cylinder speeds of
(-38, -16, +31, +38) mm/s (rf, lf, lr, rr; heave removed) for two seconds; the uniform tracker gave on average
(-30, -11, +16, +25), alternating every few periods between the lf wheel off the ground with the twist at its
full share (leveling left with 13.5 mm/s) and back, and reached 5.6 deg of pitch and 2.2 deg of roll, where NSGA-II
(lf hanging as a virtual leg for 2 s) reached 4.4 and 1.8. :func:`allocate_speeds` splits the P_z error into heave,
twist and tilt (pitch and roll; the orthogonal leg patterns of the symmetric stance) and gives them the speed
box in order: the twist first (the load balancing and the target's twist, so that all four wheels stay down), the
tilt next, scaled as one vector (so pitch and roll keep their ratio and fall together) by the largest factor that
some heave fits into the box, the heave last (its wanted value clipped to what is left). The box is the speed limit
intersected with what each cylinder can do before its stroke end in one period. In closed form: each ordered leg
pair bounds the tilt factor by a linear inequality (12 of them). Unsaturated, the result is the straight line.

Twist integral (``twist_integral_s``, 0.5 s): the level target has (nearly) no twist component of its own - the
held wheel heights are those of the legs - so on ground that twists as the robot drives, the twist follows only
the loads. A proportional load loop lags a twist ramp by ``D = rate * k * tau / gain`` (on seed 1010 about 17 kN,
far beyond the wheel loads), i.e. a wheel lifts; an integral of the load-balancing twist speed (clipped to
``twist_share`` of the limit) learns the terrain's twist rate. While a wheel is off the ground the twist towards
landing it ramps up over ``landing_ramp_s`` (0.1 s) of airborne time instead of jumping to the full share, which
on the symmetric paper course set off a diagonal limit cycle.

Tilt feedforward (``tilt_feedforward_tau_s``, 0.2 s): the rate of the target's *tilt* component (heave and twist
removed), low-passed, added to the tilt before the allocation. The target jumps when a wheel lifts or lands, so
the rate is only measured while all four wheels carry load (the filter holds otherwise) - the whole-target
feedforward below has neither restriction.

Together, on the evaluation scenarios (nominal env): hills seeds 1000-1019 max pitch / roll 5.56 / 2.16 -> 3.73 /
1.47 deg and RMS 0.33 / 0.14 -> 0.09 / 0.03 deg, no virtual leg (NSGA-II: 4.69 / 1.76, 3.5 s); hills seeds 0-19,
which nothing here was tuned on, 7.16 / 2.62 -> 5.87 / 1.63 deg; the paper course 5.41 -> 5.10 deg, RMS pitch 0.95
-> 0.85 deg; ``paper-diagonal`` 7.78 / 6.05 -> 6.24 / 5.87 deg with 4.6 -> 1.5 s of virtual legs; Table 3 levels as
before. Under the env's worst domain randomisation (2 periods of delay, 60 ms lag, the default mass, CoM, friction
and noise ranges) the tilt is as good or better (paper course RMS pitch 3.2 -> 1.1 deg) but the landing ramp,
slowed by the delay, lets wheels hang longer: on five hills seeds 2.8 -> 16 s of virtual legs per episode (4.7 s
with ``landing_ramp_s=None``, which limit-cycles on the nominal paper course).

Feedforward: on a slope that keeps changing (driving over a bump) the level target moves, and a proportional
tracker lags it by ``tau_s`` times its rate. The target does not move with the legs' own motion (it is the level
stance over the *held* wheel heights, and the "fastest" rise is invariant along the straight line), so its
change between periods is the terrain's doing; its rate, low-passed with ``feedforward_tau_s``, is added to the
speed. On WheelLeg-Course-v0 ``terrain="paper"`` this lowers the RMS pitch from 1.04 to 0.92 deg, but on twisted
ground (``paper-diagonal``, ``hills``) the filtered rate of a target that jumps when a wheel lands or lifts drove
the body to 28 deg of roll and once (hills seed 1002) to a tip-over, so it is **off by default**
(``feedforward_tau_s=0.2`` turns it on; the tilt feedforward above is the restricted form that is on).

Solve time: the per-step math is four calls into :mod:`wheelleg_env.kinematics` on 4-vectors
(``wheel_heights_level_frame``, ``level_pz``, ``leg_position``, ``dpz_dlength``; the linkage inverse is not
even needed, the speed follows from the P_z error) plus a few scalar operations, with the P_z range
precomputed: well under 0.2 ms per step (:attr:`Controller.solve_times_s`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from baselines.base import DIAGONAL_SIGN, Controller
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry
from wheelleg_env.robot import RobotSpec

RiseMode = Literal["fastest", "lowest", "centred"]
RISE_MODES: tuple[str, ...] = ("fastest", "lowest", "centred")
Allocation = Literal["priority", "uniform"]
ALLOCATIONS: tuple[str, ...] = ("priority", "uniform")

#: Diagonal load stiffness of the simulated stance: N of diagonal load difference per m of P_z twist
#: ``sum_i DIAGONAL_SIGN_i * dP_z_i``. Measured on WheelLeg-InSitu-v0 standing level: a commanded twist of
#: 0.24 mm of cylinder length (0.88 mm of P_z) moved about 970 N between the diagonals within one period (the
#: cylinder servo is the compliance; the ground is rigid). A real tyre is softer; an overestimate only slows
#: the load balancing down.
TWIST_STIFFNESS_N_M: float = 1.1e6
#: The stance recentres only while no leg needs more than this P_z change (m) to level (see level_pz_targets).
RECENTRE_GATE_M: float = 0.003


def level_pz_targets(
    length_m: np.ndarray,
    theta_rad: np.ndarray,
    roll_rad: float,
    pitch_rad: float,
    *,
    rise_mode: RiseMode = "fastest",
    stroke_margin_m: float = 0.002,
    twist_pz_m: float = 0.0,
    geometry: RobotGeometry = GEOMETRY,
    pz_range_m: tuple[float, float] | None = None,
    pz_now_m: np.ndarray | None = None,
    recentre_m: float = 0.0,
) -> tuple[np.ndarray, float, bool]:
    """P_z per leg (m, positive down) that levels the body over the current wheel-centre heights.

    With ``rise_mode="fastest"``, ``recentre_m`` moves the rise at most that far (P_z, m) from the fastest one
    towards the centred one, so that while it levels the body the stance also drifts back to the middle of
    the stroke, keeping travel in reserve both ways for the next feature.

    Steps 1-2 of the module docstring plus the choice of the rise. ``twist_pz_m`` adds
    ``DIAGONAL_SIGN * twist_pz_m`` (the free twist of the stance); ``stroke_margin_m`` is the margin (in P_z)
    kept from both stroke ends. Returns ``(target_pz_m, rise_m, feasible)``; when no rise keeps every leg inside
    the stroke, ``feasible`` is False and the targets are clipped to the reachable P_z range. ``pz_range_m``
    and ``pz_now_m`` (current P_z) may be passed in when already computed.
    """
    L = np.asarray(length_m, dtype=float)
    h = kinematics.wheel_heights_level_frame(L, theta_rad, roll_rad, pitch_rad, geometry, check=False)
    pz0 = kinematics.level_pz(h, 0.0, geometry)
    if twist_pz_m:
        pz0 = pz0 + DIAGONAL_SIGN * twist_pz_m
    pz_lo, pz_hi = pz_range_m if pz_range_m is not None else kinematics.pz_range_m(geometry)
    # the rises that keep every leg inside [pz_lo + margin, pz_hi - margin]
    rise_lo = pz_lo + stroke_margin_m - float(pz0.min())
    rise_hi = pz_hi - stroke_margin_m - float(pz0.max())
    feasible = rise_lo <= rise_hi
    if not feasible:
        rise = 0.5 * (rise_lo + rise_hi)
    elif rise_mode == "fastest":
        if pz_now_m is None:
            _, pz_now_m = kinematics.leg_position(L, geometry, check=False)
        d = pz0 - pz_now_m  # P_z change each leg needs at zero rise
        rise = -0.5 * (float(d.max()) + float(d.min()))
        # recentre only once the stance is nearly where it must be (a quiet stretch): while the terrain keeps
        # asking for leg motion (hills), a heave would only take speed from the leveling
        if recentre_m > 0.0 and 0.5 * (float(d.max()) - float(d.min())) < RECENTRE_GATE_M:
            rise += min(max(0.5 * (rise_lo + rise_hi) - rise, -recentre_m), recentre_m)
        rise = min(max(rise, rise_lo), rise_hi)
    elif rise_mode == "lowest":
        rise = rise_lo
    elif rise_mode == "centred":
        rise = 0.5 * (rise_lo + rise_hi)
    else:
        raise ValueError(f"unknown rise_mode {rise_mode!r}; allowed: {list(RISE_MODES)}")
    target = pz0 + rise
    if not feasible:
        target = np.clip(target, pz_lo, pz_hi)
    return target, float(rise), bool(feasible)


def level_lengths(
    length_m: np.ndarray,
    theta_rad: np.ndarray,
    roll_rad: float,
    pitch_rad: float,
    *,
    rise_mode: RiseMode = "fastest",
    stroke_margin_m: float = 0.002,
    twist_pz_m: float = 0.0,
    geometry: RobotGeometry = GEOMETRY,
    pz_range_m: tuple[float, float] | None = None,
) -> tuple[np.ndarray, float, bool]:
    """Cylinder lengths that level the body over the current wheel-centre heights (closed form, steps 1-3).

    As :func:`level_pz_targets`, through the linkage inverse
    :func:`~wheelleg_env.kinematics.length_from_pz`. Returns ``(target_lengths_m, rise_m, feasible)``.
    """
    pz, rise, feasible = level_pz_targets(
        length_m, theta_rad, roll_rad, pitch_rad, rise_mode=rise_mode, stroke_margin_m=stroke_margin_m,
        twist_pz_m=twist_pz_m, geometry=geometry, pz_range_m=pz_range_m,
    )
    return kinematics.length_from_pz(pz, geometry, check=False), rise, feasible


#: Ordered leg pairs (i, j), i != j, of :func:`allocate_speeds`.
_PAIRS: tuple[tuple[int, int], ...] = tuple((i, j) for i in range(4) for j in range(4) if i != j)


def allocate_speeds(
    dz_m: np.ndarray,
    dpz_dl: np.ndarray,
    tau_s: float,
    speed_lo_m_s: np.ndarray,
    speed_hi_m_s: np.ndarray,
    twist_pz_m_s: np.ndarray | None = None,
    tilt_feedforward_pz_m_s: np.ndarray | None = None,
) -> np.ndarray:
    """Cylinder speeds (m/s) towards the P_z error ``dz_m`` (4,): twist first, then the tilt, then the heave.

    ``dz_m`` is split into heave ``h`` (mean), twist ``t`` (along :data:`~baselines.base.DIAGONAL_SIGN`) and tilt
    (the rest: pitch and roll). Wanted P_z speeds: heave ``h / tau_s``, twist ``t / tau_s`` plus ``twist_pz_m_s``
    (the load balancing, P_z m/s), tilt ``tilt / tau_s`` plus ``tilt_feedforward_pz_m_s``. The box is
    ``[speed_lo_m_s, speed_hi_m_s]`` per leg (cylinder m/s, ``lo <= 0 <= hi``). The twist is scaled down only if
    it alone does not fit; the tilt is then scaled by the largest factor in [0, 1] for which some heave fits
    (each ordered leg pair ``(i, j)`` gives ``p_i - p_j <= hi_i - lo_j`` in P_z), and the heave is the wanted one
    clipped into what is left. Without saturation this is ``dz_m / tau_s`` plus the extra terms.
    """
    # plain floats: on 4-vectors and 12 pairs this is several times faster than numpy's per-call overhead
    k = dpz_dl.tolist()
    z = dz_m.tolist()
    up = [a * b for a, b in zip(speed_hi_m_s.tolist(), k)]
    dn = [a * b for a, b in zip(speed_lo_m_s.tolist(), k)]
    inv_tau = 1.0 / tau_s
    h = 0.25 * (z[0] + z[1] + z[2] + z[3])
    t = 0.25 * (z[0] - z[1] + z[2] - z[3])
    sign = (1.0, -1.0, 1.0, -1.0)  # DIAGONAL_SIGN
    tilt = [(z[i] - h - t * sign[i]) * inv_tau for i in range(4)]
    if tilt_feedforward_pz_m_s is not None:
        tilt = [a + b for a, b in zip(tilt, tilt_feedforward_pz_m_s.tolist())]
    w = [t * inv_tau * sign[i] for i in range(4)]
    if twist_pz_m_s is not None:
        w = [a + b for a, b in zip(w, twist_pz_m_s.tolist())]
    pairs = _PAIRS
    # the twist alone must fit: w_i - w_j <= up_i - dn_j
    shrink = 1.0
    for i, j in pairs:
        dw = w[i] - w[j]
        room = up[i] - dn[j]
        if dw > room:
            shrink = min(shrink, room / dw)
    if shrink < 1.0:
        w = [a * shrink for a in w]
    # the largest tilt factor for which a heave fits: scale * (tilt_i - tilt_j) <= up_i - dn_j - (w_i - w_j)
    scale = 1.0
    for i, j in pairs:
        a = tilt[i] - tilt[j]
        if a > 1e-12:
            scale = min(scale, (up[i] - dn[j] - (w[i] - w[j])) / a)
    scale = max(scale, 0.0)
    p = [scale * a + b for a, b in zip(tilt, w)]
    c = min(max(h * inv_tau, max(dn[i] - p[i] for i in range(4))), min(up[i] - p[i] for i in range(4)))
    return np.array([(c + p[i]) / k[i] for i in range(4)])


class ExactController(Controller):
    """Closed-form leveling (module docstring): exact targets, coordinated tracking at the speed limit.

    Parameters (keyword-only):

    ``tau_s`` (0.1): tracking time constant near the target (s), at least one control period.
    ``rise_mode`` ("fastest"): how the free body height is chosen (module docstring).
    ``stroke_margin_m`` (0.002): P_z margin from the stroke ends (m).
    ``twist_gain`` (0.5): fraction of the measured diagonal load difference removed per ``tau_s`` (0 = off).
    ``twist_stiffness_n_m`` (:data:`TWIST_STIFFNESS_N_M`): diagonal load per m of P_z twist (N/m).
    ``twist_deadband_n`` (100): diagonal load differences below this (N) are left alone.
    ``twist_share`` (0.55): largest share of the speed limit the load balancing may use (swept 0.2-0.7 on
    ``paper-diagonal``: 0.2 gave 13.7 deg max roll and 58 s of virtual legs, 0.55 gives 6.3 deg and 5 s; more
    starts to cost pitch). While a wheel is off the ground the twist runs at this full share (virtual-leg rule).
    ``level_deadband_rad`` (0.0): tilt below which the legs hold (0 = always track).
    ``feedforward_tau_s`` (None = off): low-pass time constant (s) of the target-rate feedforward, e.g. 0.2.
    ``recentre_speed_m_s`` (0.006): common cylinder speed of the drift back to mid-stroke in quiet stretches.
    ``allocation`` ("priority"): how a saturated command is shared (module docstring): "priority" (twist, tilt,
    heave; :func:`allocate_speeds`) or "uniform" (the straight line scaled down, the twist reserved up front).
    ``twist_integral_s`` (0.5; None = off): integral time (s) of the load-balancing twist.
    ``twist_integral_leak_s`` (None = none): time constant (s) over which that integral decays (a leaky
    integrator), so it forgets an old twist rate instead of holding it inside the deadband. Its state then
    depends only on the last few time constants of the loads, which an imitation student with observation
    filters of similar time constants can read (``baselines.history``); a pure integral's held value it cannot.
    ``tilt_feedforward_tau_s`` (0.2; None = off): low-pass time constant (s) of the tilt feedforward ("priority"
    only).
    ``landing_ramp_s`` (0.1; None = at once): airborne time (s) over which the landing twist ramps up to its share.
    """

    name = "exact"

    def __init__(
        self,
        robot: RobotSpec | None = None,
        *,
        tau_s: float = 0.1,
        rise_mode: RiseMode = "fastest",
        stroke_margin_m: float = 0.002,
        twist_gain: float = 0.5,
        twist_stiffness_n_m: float = TWIST_STIFFNESS_N_M,
        twist_deadband_n: float = 100.0,
        twist_share: float = 0.55,
        level_deadband_rad: float = 0.0,
        feedforward_tau_s: float | None = None,
        recentre_speed_m_s: float = 0.006,
        allocation: Allocation = "priority",
        twist_integral_s: float | None = 0.5,
        twist_integral_leak_s: float | None = None,
        tilt_feedforward_tau_s: float | None = 0.2,
        landing_ramp_s: float | None = 0.1,
    ) -> None:
        super().__init__(robot)
        if rise_mode not in RISE_MODES:
            raise ValueError(f"unknown rise_mode {rise_mode!r}; allowed: {list(RISE_MODES)}")
        if tau_s <= 0:
            raise ValueError(f"tau_s must be > 0; got {tau_s}")
        if not (0.0 <= twist_share < 1.0):
            raise ValueError(f"twist_share must be in [0, 1); got {twist_share}")
        self.tau_s = max(float(tau_s), self.dt_s)
        self.rise_mode: RiseMode = rise_mode
        self.stroke_margin_m = float(stroke_margin_m)
        self.twist_gain = float(twist_gain)
        self.twist_stiffness_n_m = float(twist_stiffness_n_m)
        self.twist_deadband_n = float(twist_deadband_n)
        self.twist_share = float(twist_share)
        self.level_deadband_rad = float(level_deadband_rad)
        self.feedforward_tau_s = feedforward_tau_s
        if recentre_speed_m_s < 0:
            raise ValueError(f"recentre_speed_m_s must be >= 0; got {recentre_speed_m_s}")
        self.recentre_speed_m_s = float(recentre_speed_m_s)
        if allocation not in ALLOCATIONS:
            raise ValueError(f"unknown allocation {allocation!r}; allowed: {list(ALLOCATIONS)}")
        for label, value in (
            ("twist_integral_s", twist_integral_s),
            ("twist_integral_leak_s", twist_integral_leak_s),
            ("tilt_feedforward_tau_s", tilt_feedforward_tau_s),
            ("landing_ramp_s", landing_ramp_s),
        ):
            if value is not None and value <= 0:
                raise ValueError(f"{label} must be > 0 or None; got {value}")
        self.allocation: Allocation = allocation
        self.twist_integral_s = twist_integral_s
        self.twist_integral_leak_s = twist_integral_leak_s
        self.tilt_feedforward_tau_s = tilt_feedforward_tau_s
        self.landing_ramp_s = landing_ramp_s
        g = self.robot.geometry
        self._pz_range = kinematics.pz_range_m(g)
        s = self.robot.layout.slices
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._s_len, self._s_arm, self._s_force = s["cylinder_length"], s["arm_angle"], s["wheel_force"]
        self._s_airborne = s["airborne_time"]
        #: Last target P_z (m), rise (m) and feasibility, for inspection.
        self.last_target_pz_m = np.zeros(4)
        self.last_rise_m = 0.0
        self.last_feasible = True
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._prev_target_pz: np.ndarray | None = None
        self._prev_feasible = False
        self._target_rate_m_s = np.zeros(4)
        #: Integral of the load-balancing twist: cylinder speed (m/s) per leg along DIAGONAL_SIGN.
        self.twist_integral_m_s = 0.0
        self._tilt_rate_pz_m_s = np.zeros(4)
        self._prev_tilt_target_pz: np.ndarray | None = None

    def twist_speed_m_s(
        self, wheel_force_n: np.ndarray, dpz_dl: np.ndarray, airborne_time_s: float | None = None
    ) -> np.ndarray:
        """Cylinder speeds (m/s) of the load-balancing twist: removes ``twist_gain`` of the diagonal load
        difference ``D`` per ``tau_s``, at most ``twist_share`` of the speed limit per leg. With a wheel off the
        ground, the share towards landing it, ramped over ``landing_ramp_s`` of ``airborne_time_s`` (the longest
        airborne time of the four wheels; None = no ramp)."""
        diag_n = float(DIAGONAL_SIGN @ wheel_force_n)
        if self.twist_gain <= 0 or abs(diag_n) <= self.twist_deadband_n:
            return np.zeros(4)
        cap = self.twist_share * self.speed_limit_m_s
        if float(np.min(wheel_force_n)) < self.robot.force_threshold_n:
            # a wheel is off the ground: the stance has no twist stiffness until it lands, so the linear
            # estimate below would crawl; twist at the full share towards landing it (the virtual-leg rule)
            if self.landing_ramp_s is not None and airborne_time_s is not None:
                # ramped up over the airborne time: a short lift lands gently instead of being slammed down
                # (which unloads the other diagonal and starts a limit cycle)
                cap *= min(1.0, max(airborne_time_s, self.dt_s) / self.landing_ramp_s)
            return -np.sign(diag_n) * DIAGONAL_SIGN * cap
        # P_z twist sum_i s_i dP_z_i = -gain * D / k, spread evenly over the four legs
        per_leg_pz_m = -self.twist_gain * diag_n / self.twist_stiffness_n_m / 4.0
        speed = DIAGONAL_SIGN * per_leg_pz_m / dpz_dl / self.tau_s
        peak = float(np.abs(speed).max())
        return speed * (cap / peak) if peak > cap else speed

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        roll, pitch = float(obs[self._s_roll]), float(obs[self._s_pitch])
        L = np.clip(obs[self._s_len], self.length_min_m, self.length_max_m)
        if self.level_deadband_rad > 0 and max(abs(roll), abs(pitch)) < self.level_deadband_rad:
            return np.zeros(4)
        g = self.robot.geometry
        _, pz_now = kinematics.leg_position(L, g, check=False)
        k = kinematics.dpz_dlength(L, g)
        target, rise, feasible = level_pz_targets(
            L,
            obs[self._s_arm],
            roll,
            pitch,
            rise_mode=self.rise_mode,
            stroke_margin_m=self.stroke_margin_m,
            geometry=g,
            pz_range_m=self._pz_range,
            pz_now_m=pz_now,
            # a rise offset that the tracker turns into about recentre_speed_m_s of common cylinder speed
            recentre_m=self.recentre_speed_m_s * self.tau_s * float(k.mean()),
        )
        self.last_target_pz_m, self.last_rise_m, self.last_feasible = target, rise, feasible
        force = obs[self._s_force]
        twist = self.twist_speed_m_s(force, k, float(obs[self._s_airborne].max()))
        if self.twist_integral_s is not None:
            # integral action on the diagonal load: learns the terrain's twist rate (module docstring)
            q = float(DIAGONAL_SIGN @ twist) * 0.25
            cap = self.twist_share * self.speed_limit_m_s
            held = self.twist_integral_m_s
            if self.twist_integral_leak_s is not None:
                held *= math.exp(-self.dt_s / self.twist_integral_leak_s)
            self.twist_integral_m_s = min(max(held + self.dt_s / self.twist_integral_s * q, -cap), cap)
            twist = twist + self.twist_integral_m_s * DIAGONAL_SIGN
        # the straight line in P_z (heights), converted to cylinder length at the current leg slopes
        d = (target - pz_now) / k
        ff = np.zeros(4)
        if self.feedforward_tau_s is not None:
            if self._prev_target_pz is not None and self._prev_feasible:
                rate = (target - self._prev_target_pz) / self.dt_s
                alpha = self.dt_s / max(self.feedforward_tau_s, self.dt_s)
                self._target_rate_m_s += alpha * (rate - self._target_rate_m_s)
            self._prev_target_pz = target
            ff = self._target_rate_m_s / k
        self._prev_feasible = feasible
        if self.allocation == "uniform":
            v_level = self.speed_limit_m_s - float(np.abs(twist).max())
            return d / max(self.tau_s, float(np.abs(d).max()) / v_level) + ff + twist
        v = self.speed_limit_m_s
        lo = np.minimum(np.maximum((self.length_min_m - L) / self.dt_s, -v), 0.0)
        hi = np.maximum(np.minimum((self.length_max_m - L) / self.dt_s, v), 0.0)
        tilt_ff = None
        if self.tilt_feedforward_tau_s is not None:
            tilt_ff = self._tilt_feedforward(target, feasible and bool(force.min() >= self.robot.force_threshold_n))
        return allocate_speeds(target - pz_now, k, self.tau_s, lo, hi, twist * k, tilt_ff) + ff

    def _tilt_feedforward(self, target_pz_m: np.ndarray, measure: bool) -> np.ndarray:
        """The low-passed rate (P_z m/s) of the target's tilt component; measured only while ``measure`` (all
        wheels down, target feasible), held otherwise."""
        if not measure:
            self._prev_tilt_target_pz = None
            return self._tilt_rate_pz_m_s
        if self._prev_tilt_target_pz is not None:
            rate = (target_pz_m - self._prev_tilt_target_pz) / self.dt_s
            rate = rate - rate.sum() * 0.25 - DIAGONAL_SIGN * ((DIAGONAL_SIGN @ rate) * 0.25)
            alpha = self.dt_s / max(self.tilt_feedforward_tau_s, self.dt_s)
            self._tilt_rate_pz_m_s = self._tilt_rate_pz_m_s + alpha * (rate - self._tilt_rate_pz_m_s)
        self._prev_tilt_target_pz = target_pz_m
        return self._tilt_rate_pz_m_s
