"""The paper's leveling controller: NSGA-II over the four cylinder adjustments, every control step (section 3.2).

Each control period (paper, "Leveling algorithm", section 3.2, Fig. 12):

1. **Wheel centres, held fixed.** From the IMU attitude, the cylinder lengths and the arm angles, the
   wheel-centre heights in the gravity-aligned frame (:func:`wheelleg_env.kinematics.wheel_heights_level_frame`,
   eqs. 5-7). "The wheel-centre positions are the same before and after leveling": the heights are held, the
   wheels' horizontal positions follow the legs.
2. **Decision variables.** The four cylinder adjustments ``dL`` (m) for this period, bounded by what the speed
   limit allows in one period intersected with the stroke, ``dL_i in [max(-v dt, L_min - L_i),
   min(v dt, L_max - L_i)]``, and by what the cylinders reach from their last speed under the acceleration
   limit :data:`ACCEL_LIMIT_M_S2` (reversing a cylinder within one period unloads its wheel in the simulation).
3. **Objectives** (all minimised), :class:`LevelingProblem`:

   * ``f1 = |pitch' - pitch*|`` and ``f2 = |roll' - roll*|`` (rad): the body attitude the new leg lengths give
     over the held wheel heights, against the period's target ``(pitch*, roll*)`` - zero in the paper; by
     default a first-order approach to zero with time constant ``tau_s`` (robust to observation delay). The
     attitude is the paper's attitude function G (eq. 20, Kabsch eqs. 12-15,
     :func:`wheelleg_env.kinematics.attitude_from_points`; :func:`predicted_attitude`). By default G is
     linearised in ``dL`` around the measured state (:func:`attitude_jacobian`, 13 evaluations of G per step);
     ``dL`` is at most 0.6 mm per period, so the linearisation error, second order in ``dL``, stays below
     1e-3 deg even at 20 deg pitch (see the tests); ``predictor="kabsch"`` evaluates G on the whole population
     instead. The attitude is taken at the *stopping point*: after ``dL`` and the braking at the acceleration
     limit that must follow it (``brake_aware``), so the leveler slows down in time instead of overshooting.
   * ``f3`` (m): **ground-force balance**. The four-leg support is statically indeterminate; its free mode is
     the diagonal twist of the wheel heights, ``t(dL) = sum_i s_i (dP_z/dL)_i dL_i`` with ``s = (+1, -1, +1,
     -1)`` (rf + lr - lf - rr), which moves load between the diagonals and no rigid-body degree of freedom.
     From the measured diagonal load difference ``D = (F_rf + F_lr) - (F_lf + F_rr)`` the twist that removes
     a fraction ``twist_gain`` of it is
     ``t* = -twist_gain * D / k_twist`` (:data:`baselines.exact.TWIST_STIFFNESS_N_M`);
     ``f3 = |t(dL) - t*| + rise_weight * |rise(dL)|`` where ``rise = mean_i(dP_z/dL_i * dL_i)`` is the body
     heave: a heave changes neither attitude nor loads, so the small weight picks the least motion among
     otherwise equal adjustments (without it the heave would random-walk).

4. **NSGA-II** (Deb et al. 2002), hand-vectorised (:func:`nsga2_minimize`): fast non-dominated sorting,
   crowding distance, crowded binary tournament, bounded simulated binary crossover and polynomial mutation
   with pymoo's defaults (SBX eta 15, probability 0.9, 0.5 per variable; PM eta 20, probability 1/4 per
   variable), duplicate replacement, elitist survival of the best half of parents + offspring. Warm start
   (the paper's "initial population from the current cylinder lengths"): the zero adjustment (hold the current
   lengths), the previous choice and the previous step's final population, clipped to the new bounds.
5. **One solution** from the final non-dominated front: the *compromise* solution, nearest the ideal point by
   ``hypot(f1, f2) / a + f3 / c`` with ``a = angle_scale_rad`` (1 deg) and ``c = support_scale_m`` (2 mm): the
   tilt magnitude first (hypot, so neither axis is favoured: no "largest factor first" as the paper's PID),
   then the loads at 1 deg per 2 mm of twist error.
6. Output: the speed commands ``dL / dt``.

Deviations from the paper, and why: real coding with SBX/PM instead of the paper's integer coding with roulette
selection (the continuous variables need no quantisation, and the crowded tournament is NSGA-II's own
selection); the ground-force objective is written as the twist against the measured diagonal load, and the
acceleration limit and stopping-point prediction are added, since the paper gives neither; the attitude target
approaches zero with ``tau_s`` (0.1 s) instead of in one period, for robustness to observation delay
(``tau_s=None`` restores the one-period version).

Backends, per-step solve time measured in situ here (Table 3 runs, one core shared with other work):
``backend="numpy"`` (default), the hand version, population 32 x 12 generations: p50 4.6 ms, p95 6.4 ms (64 x 30:
11 ms) - inside the 20 ms of a 50 Hz step; ``backend="pymoo"`` runs ``pymoo.algorithms.moo.nsga2.NSGA2`` on the
same :class:`LevelingProblem` (:func:`pymoo_minimize`), the test oracle: 34 ms for 32 x 12, 90 ms for 64 x 30,
over the budget. The tests check that the hand version reaches objectives as good as pymoo's on the same
problems. Solve times per step are in :attr:`Controller.solve_times_s`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from baselines.base import DIAGONAL_SIGN, Controller
from baselines.exact import TWIST_STIFFNESS_N_M
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry
from wheelleg_env.robot import RobotSpec

Backend = Literal["numpy", "pymoo"]
Predictor = Literal["jacobian", "kabsch"]
BACKENDS: tuple[str, ...] = ("numpy", "pymoo")
PREDICTORS: tuple[str, ...] = ("jacobian", "kabsch")

#: Cylinder acceleration limit (m/s^2) of the decision bounds: reversing a cylinder (+-30 mm/s) in one control
#: period unloads a wheel to ~0 N in the simulation (the leg snaps up faster than the body follows); over four
#: periods (0.75 m/s^2) the smallest wheel load stays above 60 % of the static load. Our choice.
ACCEL_LIMIT_M_S2: float = 0.75

#: Fixed-point passes of :func:`predicted_attitude` (each shrinks the error of the horizontal guess 3-10x;
#: eight leave < 1e-4 deg over one period's adjustments at 20 deg pitch).
PREDICT_ITERATIONS: int = 8

#: Central-difference step (m of cylinder length) for the Jacobian of the attitude function.
JACOBIAN_STEP_M: float = 1e-4


# --------------------------------------------------------------------------------------------------
# the attitude model over fixed wheel heights
# --------------------------------------------------------------------------------------------------
def _fit_pass(
    w_new: np.ndarray, heights_m: np.ndarray, roll_guess: np.ndarray, pitch_guess: np.ndarray
) -> np.ndarray:
    """One pass of the fixed point: world points from the new legs at the guessed attitude, with the held
    heights; their Kabsch fit (G) gives the next guess. Returns (roll, pitch, yaw) (..., 3)."""
    R = kinematics.rotation_zyx(roll_guess, pitch_guess, np.zeros_like(roll_guess))
    W = w_new @ np.swapaxes(R, -1, -2)
    W[..., 2] = heights_m
    return kinematics.attitude_from_points(w_new, W)  # G, eqs. (12)-(19)


def predicted_attitude(
    length_m: np.ndarray,
    theta_rad: np.ndarray,
    roll_rad: float,
    pitch_rad: float,
    delta_length_m: np.ndarray,
    geometry: RobotGeometry = GEOMETRY,
    iterations: int = PREDICT_ITERATIONS,
) -> np.ndarray:
    """(pitch, roll) in rad, shape ``(..., 2)``, of the body after the adjustments ``delta_length_m`` (..., 4).

    The wheel-centre heights stay where the measured state puts them (section 3.2); the wheels' horizontal
    positions are wherever the new legs put them at the new attitude. The attitude is the paper's G (eq. 20):
    the Kabsch fit of the new body-frame wheel centres to those world points. Since the horizontal positions
    depend on the attitude being sought, the fit is iterated from the measured attitude (a fixed point: each
    pass shrinks the error 3-10x here; at the fixed point the horizontal residuals vanish and only the
    held heights decide). At ``dL = 0`` it returns the measured (pitch, roll) exactly.
    """
    L = np.asarray(length_m, dtype=float)
    dL = np.asarray(delta_length_m, dtype=float)
    th = np.asarray(theta_rad, dtype=float)
    heights = kinematics.wheel_heights_level_frame(L, th, roll_rad, pitch_rad, geometry, check=False)
    w_new = kinematics.wheel_centres_body(L + dL, th, geometry, check=False)
    roll = np.full(dL.shape[:-1], float(roll_rad))
    pitch = np.full(dL.shape[:-1], float(pitch_rad))
    for _ in range(max(1, iterations)):
        rpy = _fit_pass(w_new, heights, roll, pitch)
        roll, pitch = rpy[..., 0], rpy[..., 1]
    return np.stack([pitch, roll], axis=-1)


def attitude_jacobian(
    length_m: np.ndarray,
    theta_rad: np.ndarray,
    roll_rad: float,
    pitch_rad: float,
    geometry: RobotGeometry = GEOMETRY,
    step_m: float = JACOBIAN_STEP_M,
) -> tuple[np.ndarray, np.ndarray]:
    """``(attitude0, J)``: (pitch, roll) at ``dL = 0`` (2,) and d(pitch, roll)/d(dL) (2, 4) in rad/m.

    The derivative of the fixed point of :func:`predicted_attitude`, by the implicit-function theorem: with
    one pass ``a' = g(dL, a)``, ``J = (I - dg/da)^-1 dg/d(dL)``; both partials by central differences in one
    batched pass (13 evaluations of G), so no iteration is needed.
    """
    L = np.asarray(length_m, dtype=float)
    th = np.asarray(theta_rad, dtype=float)
    heights = kinematics.wheel_heights_level_frame(L, th, roll_rad, pitch_rad, geometry, check=False)
    dL = np.zeros((13, 4))
    dL[1:5] = np.eye(4) * step_m
    dL[5:9] = -np.eye(4) * step_m
    w_new = kinematics.wheel_centres_body(L + dL, th, geometry, check=False)
    da = step_m  # rad: perturbation of the guessed attitude
    roll = np.full(13, float(roll_rad))
    pitch = np.full(13, float(pitch_rad))
    pitch[9], pitch[10], roll[11], roll[12] = pitch_rad + da, pitch_rad - da, roll_rad + da, roll_rad - da
    rpy = _fit_pass(w_new, heights, roll, pitch)
    out = np.stack([rpy[:, 1], rpy[:, 0]], axis=-1)  # (pitch, roll)
    dg_ddl = (out[1:5] - out[5:9]).T / (2.0 * step_m)  # (2, 4)
    # (2, 2), columns d/d(pitch guess), d/d(roll guess)
    dg_da = np.stack([out[9] - out[10], out[11] - out[12]], axis=-1) / (2.0 * da)
    J = np.linalg.solve(np.eye(2) - dg_da, dg_ddl)
    return out[0], J


# --------------------------------------------------------------------------------------------------
# the multi-objective problem of one control step
# --------------------------------------------------------------------------------------------------
@dataclass
class LevelingProblem:
    """One control step's leveling problem: four cylinder adjustments ``dL`` (m) -> three objectives.

    Objectives (module docstring): ``|pitch' - pitch*|`` (rad), ``|roll' - roll*|`` (rad), support
    ``|t(dL) - t*| + rise_weight |rise(dL)|`` (m). ``evaluate`` is vectorised over a population ``(n, 4)``.
    """

    lower_m: np.ndarray  # (4,) lower bounds on dL
    upper_m: np.ndarray  # (4,) upper bounds on dL
    attitude0_rad: np.ndarray  # (2,) measured (pitch, roll)
    jacobian_rad_m: np.ndarray  # (2, 4) d(pitch, roll)/d(dL)
    dpz_dlength: np.ndarray  # (4,) dP_z/dL per leg
    twist_target_m: float = 0.0  # wanted P_z twist sum_i s_i dP_z_i (m)
    #: (pitch, roll) the adjustment aims for this period (rad): 0, or a first-order approach to 0 (``tau_s``).
    attitude_target_rad: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    rise_weight: float = 0.1
    angle_scale_rad: float = math.radians(1.0)
    support_scale_m: float = 0.002
    #: Per-period reach of the acceleration limit (m); when set, the attitude objectives are taken at the
    #: *stopping point*: after dL and the braking at the acceleration limit that follows it.
    brake_reach_m: float | None = None
    #: Optional exact model: dL (n, 4) -> (pitch, roll) (n, 2); replaces the linearisation when set.
    attitude_fn: Callable[[np.ndarray], np.ndarray] | None = None

    n_var: int = 4
    n_obj: int = 3

    @classmethod
    def from_state(
        cls,
        length_m: np.ndarray,
        theta_rad: np.ndarray,
        roll_rad: float,
        pitch_rad: float,
        wheel_force_n: np.ndarray,
        robot: RobotSpec,
        *,
        twist_gain: float = 0.5,
        twist_stiffness_n_m: float = TWIST_STIFFNESS_N_M,
        twist_deadband_n: float = 100.0,
        rise_weight: float = 0.1,
        angle_scale_rad: float = math.radians(1.0),
        support_scale_m: float = 0.002,
        predictor: Predictor = "jacobian",
        previous_m: np.ndarray | None = None,
        accel_limit_m_s2: float | None = None,
        brake_aware: bool = True,
        tau_s: float | None = None,
    ) -> "LevelingProblem":
        """The problem of the measured state (section 3.2): bounds from speed limit x period and stroke.

        With ``previous_m`` (the last period's adjustments) and ``accel_limit_m_s2``, the bounds are also
        limited to what the cylinders reach from their last speed under that acceleration (never tighter than
        the stroke clamp, which wins). With ``tau_s`` the attitude target of the period is the measured
        attitude times ``max(0, 1 - dt / tau_s)`` (a first-order approach; ``None`` or ``tau_s <= dt``: level).
        """
        g = robot.geometry
        L = np.clip(np.asarray(length_m, dtype=float), g.cylinder_min_m, g.cylinder_max_m)
        th = np.asarray(theta_rad, dtype=float)
        dt = robot.control_period_s
        step = robot.cylinder_speed_limit_m_s * dt
        lower = np.minimum(0.0, np.maximum(-step, g.cylinder_min_m - L))
        upper = np.maximum(0.0, np.minimum(step, g.cylinder_max_m - L))
        reach = None if accel_limit_m_s2 is None else accel_limit_m_s2 * dt * dt
        if previous_m is not None and reach is not None:
            prev = np.clip(np.asarray(previous_m, dtype=float), lower, upper)
            lower = np.maximum(lower, prev - reach)
            upper = np.minimum(upper, prev + reach)
        att0, J = attitude_jacobian(L, th, roll_rad, pitch_rad, g)
        diag_n = float(DIAGONAL_SIGN @ np.asarray(wheel_force_n, dtype=float))
        twist = 0.0 if abs(diag_n) <= twist_deadband_n else -twist_gain * diag_n / twist_stiffness_n_m
        fn = None
        if predictor == "kabsch":
            fn = lambda dL: predicted_attitude(L, th, roll_rad, pitch_rad, dL, g)  # noqa: E731
        elif predictor != "jacobian":
            raise ValueError(f"unknown predictor {predictor!r}; allowed: {list(PREDICTORS)}")
        return cls(
            lower_m=lower,
            upper_m=upper,
            attitude0_rad=att0,
            attitude_target_rad=att0 * (0.0 if tau_s is None else max(0.0, 1.0 - dt / tau_s)),
            jacobian_rad_m=J,
            dpz_dlength=kinematics.dpz_dlength(L, g),
            twist_target_m=float(twist),
            rise_weight=rise_weight,
            angle_scale_rad=angle_scale_rad,
            support_scale_m=support_scale_m,
            attitude_fn=fn,
            brake_reach_m=reach if brake_aware else None,
        )

    def stopping_adjustment(self, dL: np.ndarray) -> np.ndarray:
        """dL plus the travel while braking from the speed dL / dt at the acceleration limit (discrete sum)."""
        if self.brake_reach_m is None:
            return dL
        a = np.abs(dL)
        return dL + np.sign(dL) * np.maximum(0.0, a * a / (2.0 * self.brake_reach_m) - 0.5 * a)

    def attitude(self, dL: np.ndarray) -> np.ndarray:
        """Predicted (pitch, roll) (n, 2) after the adjustments ``dL`` (n, 4) (at the stopping point if
        :attr:`brake_reach_m` is set)."""
        dL = self.stopping_adjustment(dL)
        if self.attitude_fn is not None:
            return self.attitude_fn(dL)
        return self.attitude0_rad + dL @ self.jacobian_rad_m.T

    def evaluate(self, dL: np.ndarray) -> np.ndarray:
        """Objectives (n, 3) of a population ``dL`` (n, 4)."""
        att = self.attitude(dL)
        twist = dL @ (DIAGONAL_SIGN * self.dpz_dlength)
        rise = dL @ self.dpz_dlength * 0.25
        F = np.empty((dL.shape[0], 3))
        F[:, 0] = np.abs(att[:, 0] - self.attitude_target_rad[0])
        F[:, 1] = np.abs(att[:, 1] - self.attitude_target_rad[1])
        F[:, 2] = np.abs(twist - self.twist_target_m) + self.rise_weight * np.abs(rise)
        return F

    def compromise_score(self, F: np.ndarray) -> np.ndarray:
        """Scaled distance of each objective vector (n, 3) to the ideal point (0, 0, 0): the selection rule."""
        return np.hypot(F[:, 0], F[:, 1]) / self.angle_scale_rad + F[:, 2] / self.support_scale_m


# --------------------------------------------------------------------------------------------------
# hand-vectorised NSGA-II
# --------------------------------------------------------------------------------------------------
def dominance_matrix(F: np.ndarray) -> np.ndarray:
    """``dom[i, j]``: row i of F (n, m) Pareto-dominates row j (no worse in all objectives, better in one)."""
    le = F[:, None, 0] <= F[None, :, 0]
    for k in range(1, F.shape[1]):  # per objective: far faster than a reduction over a short last axis
        le &= F[:, None, k] <= F[None, :, k]
    return le & ~le.T  # i <= j everywhere and not j <= i everywhere


def nondominated_rank(F: np.ndarray, n_stop: int | None = None) -> np.ndarray:
    """Fast non-dominated sorting (Deb et al. 2002): front index (0 = Pareto front) of each row of F (n, m).

    With ``n_stop``, sorting stops once at least ``n_stop`` rows are ranked (what survival needs); the rest get
    the rank ``n``.
    """
    n = F.shape[0]
    dom = dominance_matrix(F)
    count = dom.sum(axis=0)  # how many rows dominate each row
    rank = np.full(n, n, dtype=int)
    current = np.flatnonzero(count == 0)
    r, done = 0, 0
    while current.size:
        rank[current] = r
        done += current.size
        if n_stop is not None and done >= n_stop:
            break
        count -= dom[current].sum(axis=0)
        count[current] = -1  # ranked rows leave the count
        current = np.flatnonzero(count == 0)
        r += 1
    return rank


def crowding_distance(F: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """Crowding distance of each row of F (n, m) within its front (inf at a front's extremes).

    Vectorised over rows and objectives: one argsort of ``rank + normalised objective`` orders every column by
    front, then by the objective within the front (so the front boundaries are the same in every column).
    """
    n, m = F.shape
    lo = F.min(axis=0)
    width = F.max(axis=0) - lo
    order = np.argsort(rank[:, None] + (F - lo) / (width * 1.0001 + 1e-300), axis=0, kind="stable")
    cols = np.arange(m)
    fs = F[order, cols]
    rs = np.sort(rank)
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(rs[1:], rs[:-1], out=new[1:])
    last = np.empty(n, dtype=bool)
    last[-1] = True
    last[:-1] = new[1:]
    group = np.cumsum(new) - 1
    span = (fs[last] - fs[new])[group]  # (n, m): objective range of each row's front
    gap = np.zeros((n, m))
    gap[1:-1] = fs[2:] - fs[:-2]
    contrib = np.divide(gap, span, out=np.zeros((n, m)), where=span > 0)
    contrib[new | last] = np.inf
    out = np.empty((n, m))
    out[order, cols] = contrib
    return out.sum(axis=1)


def _sbx(p1: np.ndarray, p2: np.ndarray, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator,
         eta: float, prob: float) -> tuple[np.ndarray, np.ndarray]:
    """Simulated binary crossover with bounds (Deb & Agrawal 1995; the arithmetic of pymoo's SBX).

    A pair is crossed with probability ``prob``, each variable of a crossed pair with probability 0.5; the
    spread factor's distribution is truncated at the bounds so that children stay inside.
    """
    n, d = p1.shape
    r = rng.random((4, n, d))
    do = (r[0][:, :1] < prob) & (r[1] < 0.5) & (np.abs(p1 - p2) > 1e-14)
    y1, y2 = np.minimum(p1, p2), np.maximum(p1, p2)
    dy = np.where(do, y2 - y1, 1.0)
    u, e1 = r[2], 1.0 / (eta + 1.0)

    def betaq(beta: np.ndarray) -> np.ndarray:
        alpha = 2.0 - beta ** -(eta + 1.0)
        ua = u * alpha
        return np.where(ua <= 1.0, np.maximum(ua, 0.0) ** e1, (1.0 / np.maximum(2.0 - ua, 1e-300)) ** e1)

    ch1 = 0.5 * (y1 + y2 - betaq(1.0 + 2.0 * (y1 - lo) / dy) * dy)
    ch2 = 0.5 * (y1 + y2 + betaq(1.0 + 2.0 * (hi - y2) / dy) * dy)
    ch1 = np.minimum(np.maximum(ch1, lo), hi)
    ch2 = np.minimum(np.maximum(ch2, lo), hi)
    swap = r[3] < 0.5
    c1 = np.where(do, np.where(swap, ch2, ch1), p1)
    c2 = np.where(do, np.where(swap, ch1, ch2), p2)
    return c1, c2


def _polynomial_mutation(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator,
                         eta: float, prob: float) -> np.ndarray:
    """Bounded polynomial mutation (Deb & Goyal 1996; the arithmetic of pymoo's PM), per variable w.p. ``prob``."""
    width = hi - lo
    w = np.where(width > 0, width, 1.0)
    r = rng.random((2,) + x.shape)
    u, mpow = r[0], 1.0 / (eta + 1.0)
    left = u < 0.5
    xy = np.where(left, (hi - x) / w, (x - lo) / w)  # 1 - delta_1 (left) or 1 - delta_2 (right)
    xy_pow = xy ** (eta + 1.0)
    val = np.where(left, 2.0 * u + (1.0 - 2.0 * u) * xy_pow, 2.0 * (1.0 - u) + 2.0 * (u - 0.5) * xy_pow)
    vp = val**mpow
    deltaq = np.where(left, vp - 1.0, 1.0 - vp)
    y = np.minimum(np.maximum(x + deltaq * width, lo), hi)
    return np.where((r[1] < prob) & (width > 0), y, x)


def _tournament(rank: np.ndarray, crowd: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Binary tournament on (rank, crowding distance): ``n`` winners; competitors drawn from random
    permutations, so every individual competes equally often (as pymoo's TournamentSelection)."""
    k = rank.size
    reps = -(-2 * n // k)
    perm = np.concatenate([rng.permutation(k) for _ in range(reps)])[: 2 * n]
    a, b = perm[:n], perm[n:]
    a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & (crowd[a] >= crowd[b]))
    return np.where(a_wins, a, b)


def _replace_duplicates(Y: np.ndarray, X: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """Offspring equal to a parent or to an earlier offspring are replaced by uniform samples (pymoo
    eliminates duplicates too; copies and clipping at the bounds make exact duplicates common)."""
    n = Y.shape[0]
    same_parent = Y[:, None, 0] == X[None, :, 0]
    same_child = Y[:, None, 0] == Y[None, :, 0]
    for k in range(1, Y.shape[1]):  # per column: far faster than a reduction over a short last axis
        same_parent &= Y[:, None, k] == X[None, :, k]
        same_child &= Y[:, None, k] == Y[None, :, k]
    same_parent = same_parent.any(axis=1)
    same_child &= np.tri(n, n, -1, dtype=bool)
    dup = same_parent | same_child.any(axis=1)
    if dup.any():
        Y = Y.copy()
        Y[dup] = lo + rng.random((int(dup.sum()), Y.shape[1])) * (hi - lo)
    return Y


def nsga2_minimize(
    problem: LevelingProblem,
    initial_population: np.ndarray | None,
    *,
    pop_size: int,
    n_gen: int,
    rng: np.random.Generator,
    eta_crossover: float = 15.0,
    prob_crossover: float = 0.9,
    eta_mutation: float = 20.0,
    prob_mutation: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand-vectorised NSGA-II on ``problem``; returns the final population ``(X, F, rank)``.

    ``initial_population`` (k, 4) is clipped to the bounds and topped up with uniform samples to ``pop_size``.
    Per generation: crowded binary tournament, SBX, polynomial mutation, duplicate replacement, then elitist
    survival of the best ``pop_size`` of parents + offspring by (rank, crowding distance).
    """
    lo, hi = problem.lower_m, problem.upper_m
    d = lo.size
    pm = 1.0 / d if prob_mutation is None else prob_mutation
    X = np.empty((0, d)) if initial_population is None else np.clip(np.asarray(initial_population, float), lo, hi)
    X = X[:pop_size]
    if X.shape[0] < pop_size:
        X = np.concatenate([X, lo + rng.random((pop_size - X.shape[0], d)) * (hi - lo)])
    F = problem.evaluate(X)
    rank = nondominated_rank(F)
    crowd = crowding_distance(F, rank)
    half = (pop_size + 1) // 2
    for _ in range(n_gen):
        parents = _tournament(rank, crowd, 2 * half, rng)
        c1, c2 = _sbx(X[parents[:half]], X[parents[half:]], lo, hi, rng, eta_crossover, prob_crossover)
        Y = _polynomial_mutation(np.concatenate([c1, c2])[:pop_size], lo, hi, rng, eta_mutation, pm)
        Y = _replace_duplicates(Y, X, lo, hi, rng)
        XY = np.concatenate([X, Y])
        FY = np.concatenate([F, problem.evaluate(Y)])
        r = nondominated_rank(FY, n_stop=pop_size)
        cd = crowding_distance(FY, r)
        keep = np.lexsort((-cd, r))[:pop_size]
        # survivors keep the crowding of their full front (as pymoo's RankAndCrowding survival)
        X, F, rank, crowd = XY[keep], FY[keep], r[keep], cd[keep]
    return X, F, rank


def pymoo_minimize(
    problem: LevelingProblem,
    initial_population: np.ndarray | None,
    *,
    pop_size: int,
    n_gen: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same problem solved by ``pymoo.algorithms.moo.nsga2.NSGA2`` (the oracle); returns ``(X, F, rank)``."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.optimize import minimize
    from pymoo.operators.sampling.rnd import FloatRandomSampling

    lo, hi = problem.lower_m, problem.upper_m
    # pymoo needs xl < xu; a variable pinned at a stroke end gets a sliver of room, clipped back afterwards
    xu = np.where(hi - lo > 1e-12, hi, lo + 1e-12)

    class _Problem(Problem):
        def __init__(self) -> None:
            super().__init__(n_var=lo.size, n_obj=3, xl=lo, xu=xu)

        def _evaluate(self, x, out, *args, **kwargs):  # noqa: ANN001 - pymoo's signature
            out["F"] = problem.evaluate(np.clip(x, lo, hi))

    if initial_population is None:
        sampling = FloatRandomSampling()
    else:
        rng = np.random.default_rng(seed)
        X0 = np.clip(np.asarray(initial_population, float), lo, xu)[:pop_size]
        if X0.shape[0] < pop_size:
            X0 = np.vstack([X0, lo + rng.random((pop_size - X0.shape[0], lo.size)) * (xu - lo)])
        sampling = X0
    algorithm = NSGA2(pop_size=pop_size, sampling=sampling, eliminate_duplicates=True)
    res = minimize(_Problem(), algorithm, ("n_gen", n_gen), seed=seed, verbose=False)
    X = np.clip(res.pop.get("X"), lo, hi)
    F = problem.evaluate(X)
    return X, F, nondominated_rank(F)


def select_compromise(problem: LevelingProblem, X: np.ndarray, F: np.ndarray, rank: np.ndarray) -> int:
    """Index of the chosen solution: the front member nearest the ideal point in scaled objectives."""
    score = problem.compromise_score(F)
    score = np.where(rank == 0, score, np.inf)
    return int(np.argmin(score))


# --------------------------------------------------------------------------------------------------
# the controller
# --------------------------------------------------------------------------------------------------
class NSGA2Controller(Controller):
    """The paper's leveling controller (module docstring): NSGA-II over dL each step, output dL / dt.

    Parameters (keyword-only):

    ``backend`` ("numpy"): "numpy" (hand-vectorised) or "pymoo" (oracle; ~0.2 s per step).
    ``pop_size`` (32), ``n_gen`` (12): population and generations per control step.
    ``seed`` (0): seed of the GA's random stream (re-seeded at every reset, so episodes are reproducible).
    ``predictor`` ("jacobian"): attitude model in the objectives, "jacobian" (G linearised in dL) or "kabsch".
    ``twist_gain`` (0.5), ``twist_stiffness_n_m``, ``twist_deadband_n`` (100 N): the ground-force objective.
    ``rise_weight`` (0.1): weight of the body heave in the support objective.
    ``angle_scale_rad`` (1 deg), ``support_scale_m`` (2 mm): scales of the compromise selection.
    ``engage_rad`` (0.0) / ``release_rad`` (0.0): leveling threshold with hysteresis on max(|pitch|, |roll|):
    leveling starts above ``engage_rad`` and holds the legs once the tilt is below ``release_rad``
    (both 0: always leveling).
    ``accel_limit_m_s2`` (:data:`ACCEL_LIMIT_M_S2`; None = off): cylinder acceleration limit of the bounds.
    ``brake_aware`` (True): attitude objectives at the stopping point (module docstring).
    ``tau_s`` (0.1): attitude target of each period = measured attitude x ``max(0, 1 - dt / tau_s)``, a
    first-order approach with time constant ``tau_s`` rather than the paper's one-period (deadbeat) leveling
    (``None``): deadbeat limit-cycles at +-1.3 deg of roll under the env's worst domain randomisation (2
    periods of observation delay, 60 ms cylinder lag); 0.1 s costs 0.03 s of leveling time nominally.
    """

    name = "nsga2"

    def __init__(
        self,
        robot: RobotSpec | None = None,
        *,
        backend: Backend = "numpy",
        pop_size: int = 32,
        n_gen: int = 12,
        seed: int = 0,
        predictor: Predictor = "jacobian",
        twist_gain: float = 0.5,
        twist_stiffness_n_m: float = TWIST_STIFFNESS_N_M,
        twist_deadband_n: float = 100.0,
        rise_weight: float = 0.1,
        angle_scale_rad: float = math.radians(1.0),
        support_scale_m: float = 0.002,
        engage_rad: float = 0.0,
        release_rad: float = 0.0,
        accel_limit_m_s2: float | None = ACCEL_LIMIT_M_S2,
        brake_aware: bool = True,
        tau_s: float | None = 0.1,
    ) -> None:
        super().__init__(robot)
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; allowed: {list(BACKENDS)}")
        if predictor not in PREDICTORS:
            raise ValueError(f"unknown predictor {predictor!r}; allowed: {list(PREDICTORS)}")
        if pop_size < 4 or n_gen < 1:
            raise ValueError(f"pop_size must be >= 4 and n_gen >= 1; got {pop_size}, {n_gen}")
        if release_rad > engage_rad:
            raise ValueError(f"release_rad ({release_rad}) must not exceed engage_rad ({engage_rad})")
        self.backend: Backend = backend
        self.pop_size, self.n_gen, self.seed = int(pop_size), int(n_gen), int(seed)
        self.predictor: Predictor = predictor
        self.problem_kwargs = dict(
            twist_gain=twist_gain,
            twist_stiffness_n_m=twist_stiffness_n_m,
            twist_deadband_n=twist_deadband_n,
            rise_weight=rise_weight,
            angle_scale_rad=angle_scale_rad,
            support_scale_m=support_scale_m,
            predictor=predictor,
            brake_aware=brake_aware,
            tau_s=tau_s,
        )
        self.engage_rad, self.release_rad = float(engage_rad), float(release_rad)
        self.accel_limit_m_s2 = accel_limit_m_s2
        s = self.robot.layout.slices
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._s_len, self._s_arm, self._s_force = s["cylinder_length"], s["arm_angle"], s["wheel_force"]
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.rng = np.random.default_rng(self.seed)
        self.population: np.ndarray | None = None
        self.last_choice_m = np.zeros(4)
        self.leveling = False
        #: Last step's problem and chosen objectives, for inspection.
        self.last_problem: LevelingProblem | None = None
        self.last_objectives = np.zeros(3)
        self._calls = 0

    def engaged(self, roll_rad: float, pitch_rad: float) -> bool:
        """The leveling threshold with hysteresis (updates the internal on/off state)."""
        tilt = max(abs(roll_rad), abs(pitch_rad))
        if not self.leveling and tilt > self.engage_rad:
            self.leveling = True
        elif self.leveling and tilt < self.release_rad:
            self.leveling = False
        return self.leveling

    def solve(self, obs: np.ndarray) -> np.ndarray:
        """One NSGA-II solve on the measured state: the chosen adjustments dL (m), (4,)."""
        roll, pitch = float(obs[self._s_roll]), float(obs[self._s_pitch])
        problem = LevelingProblem.from_state(
            obs[self._s_len],
            obs[self._s_arm],
            roll,
            pitch,
            obs[self._s_force],
            self.robot,
            previous_m=self.last_choice_m,
            accel_limit_m_s2=self.accel_limit_m_s2,
            **self.problem_kwargs,
        )
        if self.population is None:
            X0 = np.zeros((1, 4))
        else:
            X0 = np.vstack([np.zeros((1, 4)), self.last_choice_m[None], self.population])
        if self.backend == "numpy":
            X, F, rank = nsga2_minimize(problem, X0, pop_size=self.pop_size, n_gen=self.n_gen, rng=self.rng)
        else:
            self._calls += 1
            X, F, rank = pymoo_minimize(
                problem, X0, pop_size=self.pop_size, n_gen=self.n_gen, seed=self.seed + self._calls
            )
        best = select_compromise(problem, X, F, rank)
        self.population = X
        self.last_choice_m = X[best].copy()
        self.last_problem, self.last_objectives = problem, F[best]
        return self.last_choice_m

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        if not self.engaged(float(obs[self._s_roll]), float(obs[self._s_pitch])):
            self.population = None
            self.last_choice_m = np.zeros(4)
            return np.zeros(4)
        return self.solve(obs) / self.dt_s
