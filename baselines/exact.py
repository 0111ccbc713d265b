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
:data:`wheelleg.baselines.base.DIAGONAL_SIGN`), moves no rigid-body degree of freedom; it is used to balance the
ground loads: a measured diagonal load difference ``D = (F_rf + F_lr) - (F_lf + F_rr)`` asks for a P_z twist
``-twist_gain * D / twist_stiffness`` per ``tau_s``, added as its own speed (at most ``twist_share`` of the
limit) so that it acts even while the leveling motion is saturated; re-evaluated every step, it is an
integral action on D.

The rise is chosen (``rise_mode``) within the interval that keeps every leg inside the stroke with
``stroke_margin_m``:

* ``"fastest"`` (default): the middle of the required P_z changes, so the largest cylinder travel - hence the
  leveling time at the speed limit - is smallest; on flat ground this is the "middle" target of
  :func:`wheelleg.bounds.stroke.insitu_min_time_s`;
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
randomisation (2 periods of observation delay plus a 60 ms cylinder lag), where a shorter one limit-cycles
(docs/baselines.md).

Speed allocation under saturation. When the terrain asks for more than the speed limit, scaling the whole
straight line down (the earlier tracker, kept as :class:`wheelleg.baselines.ablations.UniformTrackerExact`) shrinks its twist
component with it: the stance falls behind the terrain's twist, a wheel unloads, and the load-balancing twist then
takes its share from every leg (docs/baselines.md has the hills seed where this showed). :func:`allocate_speeds`
splits the P_z error into heave, twist and tilt (pitch and roll; the orthogonal leg patterns of the symmetric
stance) and gives them the speed box in order: the twist first (the load balancing and the target's twist, so that
all four wheels stay down), the tilt next, scaled as one vector (so pitch and roll keep their ratio and fall
together) by the largest factor that some heave fits into the box, the heave last (its wanted value clipped to what
is left). The box is the speed limit intersected with what each cylinder can do before its stroke end in one
period. In closed form: each ordered leg pair bounds the tilt factor by a linear inequality (12 of them).
Unsaturated, the result is the straight line.

Twist integral (``twist_integral_s``, 0.5 s): the level target has (nearly) no twist component of its own - the
held wheel heights are those of the legs - so on ground that twists as the robot drives, the twist follows only
the loads. A proportional load loop lags a twist ramp by ``D = rate * k * tau / gain`` (on a twisting hill far beyond
the wheel loads), i.e. a wheel lifts; an integral of the load-balancing twist speed (clipped to
``twist_share`` of the limit) learns the terrain's twist rate. While a wheel is off the ground the twist towards
landing it ramps up over ``landing_ramp_s`` (0.1 s) of airborne time instead of jumping to the full share, which
on the symmetric paper course set off a diagonal limit cycle.

Tilt feedforward (``tilt_feedforward_tau_s``, 0.2 s): the rate of the target's *tilt* component (heave and twist
removed), low-passed, added to the tilt before the allocation. The target jumps when a wheel lifts or lands, so
the rate is only measured while all four wheels carry load (the filter holds otherwise).

A feedforward of the whole target's rate (not only its tilt) was tried and dropped: the target jumps when a
wheel lands or lifts, and on twisted ground its filtered rate drove the body over (docs/baselines.md).

Solve time: the per-step math is four calls into :mod:`wheelleg_env.kinematics` on 4-vectors
(``wheel_heights_level_frame``, ``level_pz``, ``leg_position``, ``dpz_dlength``; the linkage inverse is not
even needed, the speed follows from the P_z error) plus a few scalar operations, with the P_z range
precomputed (``wheelleg bench`` times it; :attr:`Controller.solve_times_s`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from wheelleg.baselines.base import DIAGONAL_SIGN, TWIST_STIFFNESS_N_M, Controller
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry
from wheelleg_env.robot import RobotSpec

RiseMode = Literal["fastest", "lowest", "centred"]
RISE_MODES: tuple[str, ...] = ("fastest", "lowest", "centred")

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
    centre_offset_m: float = 0.0,
) -> tuple[np.ndarray, float, bool]:
    """P_z per leg (m, positive down) that levels the body over the current wheel-centre heights.

    With ``rise_mode="fastest"``, ``recentre_m`` moves the rise at most that far (P_z, m) from the fastest one
    towards the centred one, so that while it levels the body the stance also drifts back to the middle of
    the stroke, keeping travel in reserve both ways for the next feature; ``centre_offset_m`` (P_z, m, positive:
    the body higher) moves that centre (within the stroke), a ride height above mid-stroke.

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
            centre = min(max(0.5 * (rise_lo + rise_hi) + centre_offset_m, rise_lo), rise_hi)
            rise += min(max(centre - rise, -recentre_m), recentre_m)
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

    ``dz_m`` is split into heave ``h`` (mean), twist ``t`` (along :data:`~wheelleg.baselines.base.DIAGONAL_SIGN`) and tilt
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


@dataclass(frozen=True)
class ExactParams:
    """The parameters of :class:`ExactController` (module docstring), checked when made."""

    tau_s: float = 0.1
    """Tracking time constant near the target (s); at least one control period is used."""
    rise_mode: RiseMode = "fastest"
    """How the free body height is chosen: ``"fastest"``, ``"lowest"`` or ``"centred"`` (module docstring)."""
    stroke_margin_m: float = 0.002
    """P_z margin kept from the stroke ends (m)."""
    twist_gain: float = 0.5
    """Fraction of the measured diagonal load difference removed per ``tau_s`` (0 = off)."""
    twist_stiffness_n_m: float = TWIST_STIFFNESS_N_M
    """Diagonal load per m of P_z twist (N/m)."""
    twist_deadband_n: float = 100.0
    """Diagonal load differences below this (N) are left alone."""
    twist_share: float = 0.55
    """Largest share of the speed limit the load balancing may use, in [0, 1); while a wheel is off the ground
    the twist runs at this full share (the virtual-leg rule). A sweep is in docs/baselines.md."""
    level_deadband_rad: float = 0.0
    """Tilt below which the legs hold (0 = always track)."""
    recentre_speed_m_s: float = 0.006
    """Common cylinder speed (m/s, >= 0) of the drift back to mid-stroke in quiet stretches."""
    ride_offset_m: float = 0.0
    """Where that drift goes: the body this far (P_z, m; positive higher) above the stance at mid-stroke, within the
    stroke. On soft soil the wheels sink and the body comes that much nearer the ground; a ride height of about
    the sinkage gives the clearance back, at the cost of stroke in reserve downwards."""
    twist_integral_s: float | None = 0.5
    """Integral time (s) of the load-balancing twist (None = off)."""
    twist_integral_leak_s: float | None = None
    """Time constant (s) over which that integral decays (a leaky integrator; None = none), so it forgets an
    old twist rate instead of holding it inside the deadband. Its state then depends only on the last few time
    constants of the loads, which an imitation student with observation filters of similar time constants can
    read (``wheelleg.learned.history``); a pure integral's held value it cannot."""
    tilt_feedforward_tau_s: float | None = 0.2
    """Low-pass time constant (s) of the tilt feedforward (None = off)."""
    landing_ramp_s: float | None = 0.1
    """Airborne time (s) over which the landing twist ramps up to its share (None = at once)."""
    def __post_init__(self) -> None:
        if self.rise_mode not in RISE_MODES:
            raise ValueError(f"unknown rise_mode {self.rise_mode!r}; allowed: {list(RISE_MODES)}")
        if self.tau_s <= 0:
            raise ValueError(f"tau_s must be > 0; got {self.tau_s}")
        if not (0.0 <= self.twist_share < 1.0):
            raise ValueError(f"twist_share must be in [0, 1); got {self.twist_share}")
        if self.recentre_speed_m_s < 0:
            raise ValueError(f"recentre_speed_m_s must be >= 0; got {self.recentre_speed_m_s}")
        for label in ("twist_integral_s", "twist_integral_leak_s", "tilt_feedforward_tau_s", "landing_ramp_s"):
            value = getattr(self, label)
            if value is not None and value <= 0:
                raise ValueError(f"{label} must be > 0 or None; got {value}")


class ExactController(Controller):
    """Closed-form leveling (module docstring): exact targets, coordinated tracking at the speed limit.

    ``params`` (:class:`ExactParams`, its defaults when None), with keyword ``overrides`` of its fields
    (``ExactController(robot, twist_integral_leak_s=1.0)``, as :func:`wheelleg.baselines.make_controller` passes them).
    """

    name = "exact"
    Params = ExactParams
    PARAM_RANGES = {"twist_stiffness_n_m": (0.0, 1e9),  # N/m: the stance is ~1e6
                    "ride_offset_m": (-0.1, 0.1)}

    def __init__(self, robot: RobotSpec | None = None, params: ExactParams | None = None, **overrides: Any) -> None:
        super().__init__(robot)
        self.params: ExactParams = dataclasses.replace(params or ExactParams(), **overrides)
        #: The tracking time constant in use: ``params.tau_s``, at least one control period.
        self.tau_s = max(float(self.params.tau_s), self.dt_s)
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
        if self.params.twist_gain <= 0 or abs(diag_n) <= self.params.twist_deadband_n:
            return np.zeros(4)
        cap = self.params.twist_share * self.speed_limit_m_s
        if float(np.min(wheel_force_n)) < self.robot.force_threshold_n:
            # a wheel is off the ground: the stance has no twist stiffness until it lands, so the linear
            # estimate below would crawl; twist at the full share towards landing it (the virtual-leg rule)
            if self.params.landing_ramp_s is not None and airborne_time_s is not None:
                # ramped up over the airborne time: a short lift lands gently instead of being slammed down
                # (which unloads the other diagonal and starts a limit cycle)
                cap *= min(1.0, max(airborne_time_s, self.dt_s) / self.params.landing_ramp_s)
            return -np.sign(diag_n) * DIAGONAL_SIGN * cap
        # P_z twist sum_i s_i dP_z_i = -gain * D / k, spread evenly over the four legs
        per_leg_pz_m = -self.params.twist_gain * diag_n / self.params.twist_stiffness_n_m / 4.0
        speed = DIAGONAL_SIGN * per_leg_pz_m / dpz_dl / self.tau_s
        peak = float(np.abs(speed).max())
        return speed * (cap / peak) if peak > cap else speed

    def balancing_twist_m_s(self, wheel_force_n: np.ndarray, dpz_dl: np.ndarray, airborne_time_s: float) -> np.ndarray:
        """The load-balancing twist (cylinder m/s per leg) of one control period: :meth:`twist_speed_m_s` plus, with
        ``twist_integral_s``, its integral (advanced by one period here; ``mpc`` balances its stance with it too)."""
        twist = self.twist_speed_m_s(wheel_force_n, dpz_dl, airborne_time_s)
        if self.params.twist_integral_s is not None:
            # integral action on the diagonal load: learns the terrain's twist rate (module docstring)
            q = float(DIAGONAL_SIGN @ twist) * 0.25
            cap = self.params.twist_share * self.speed_limit_m_s
            held = self.twist_integral_m_s
            if self.params.twist_integral_leak_s is not None:
                held *= math.exp(-self.dt_s / self.params.twist_integral_leak_s)
            self.twist_integral_m_s = min(max(held + self.dt_s / self.params.twist_integral_s * q, -cap), cap)
            twist = twist + self.twist_integral_m_s * DIAGONAL_SIGN
        return twist

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        roll, pitch = float(obs[self._s_roll]), float(obs[self._s_pitch])
        L = np.clip(obs[self._s_len], self.length_min_m, self.length_max_m)
        if self.params.level_deadband_rad > 0 and max(abs(roll), abs(pitch)) < self.params.level_deadband_rad:
            return np.zeros(4)
        g = self.robot.geometry
        _, pz_now = kinematics.leg_position(L, g, check=False)
        k = kinematics.dpz_dlength(L, g)
        target, rise, feasible = level_pz_targets(
            L,
            obs[self._s_arm],
            roll,
            pitch,
            rise_mode=self.params.rise_mode,
            stroke_margin_m=self.params.stroke_margin_m,
            geometry=g,
            pz_range_m=self._pz_range,
            pz_now_m=pz_now,
            # a rise offset that the tracker turns into about recentre_speed_m_s of common cylinder speed
            recentre_m=self.params.recentre_speed_m_s * self.tau_s * float(k.mean()),
            centre_offset_m=self.params.ride_offset_m,
        )
        self.last_target_pz_m, self.last_rise_m, self.last_feasible = target, rise, feasible
        force = obs[self._s_force]
        twist = self.balancing_twist_m_s(force, k, float(obs[self._s_airborne].max()))
        all_down = bool(force.min() >= self.robot.force_threshold_n)
        return self._allocate(target, pz_now, k, L, twist, feasible and all_down)

    def _allocate(
        self, target_pz_m: np.ndarray, pz_now_m: np.ndarray, dpz_dl: np.ndarray, length_m: np.ndarray,
        twist_m_s: np.ndarray, measure_tilt: bool,
    ) -> np.ndarray:
        """The cylinder speeds along the straight line in P_z to the target, shared by priority
        (:func:`allocate_speeds`) inside the box of the speed limit and the stroke ends."""
        v = self.speed_limit_m_s
        lo = np.minimum(np.maximum((self.length_min_m - length_m) / self.dt_s, -v), 0.0)
        hi = np.maximum(np.minimum((self.length_max_m - length_m) / self.dt_s, v), 0.0)
        tilt_ff = None
        if self.params.tilt_feedforward_tau_s is not None:
            tilt_ff = self._tilt_feedforward(target_pz_m, measure_tilt)
        return allocate_speeds(target_pz_m - pz_now_m, dpz_dl, self.tau_s, lo, hi, twist_m_s * dpz_dl, tilt_ff)

    def _tilt_feedforward(self, target_pz_m: np.ndarray, measure: bool) -> np.ndarray:
        """The low-passed rate (P_z m/s) of the target's tilt component; measured only while ``measure`` (all
        wheels down, target feasible), held otherwise."""
        if not measure:
            self._prev_tilt_target_pz = None
            return self._tilt_rate_pz_m_s
        if self._prev_tilt_target_pz is not None:
            rate = (target_pz_m - self._prev_tilt_target_pz) / self.dt_s
            rate = rate - rate.sum() * 0.25 - DIAGONAL_SIGN * ((DIAGONAL_SIGN @ rate) * 0.25)
            alpha = self.dt_s / max(self.params.tilt_feedforward_tau_s, self.dt_s)
            self._tilt_rate_pz_m_s = self._tilt_rate_pz_m_s + alpha * (rate - self._tilt_rate_pz_m_s)
        self._prev_tilt_target_pz = target_pz_m
        return self._tilt_rate_pz_m_s
