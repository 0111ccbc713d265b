"""The speed-and-stroke bound: the smallest max |pitch| and |roll| that any cylinder trajectory allows on a known course.

:mod:`wheelleg.bounds.stroke` asks, one instant at a time, which attitude the **stroke** allows over the ground under the
wheels; it ignores how fast the legs can get there. On the paper course that bound is 2.9 deg while every controller
sits above 5 deg, because the 30 mm/s cylinder speed, not the stroke, decides. This module answers the question
with the speed limit in it: over **all** cylinder trajectories ``L(t)`` with ``|dL/dt| <= v_max``, inside the
stroke, keeping all four wheels on the ground, and knowing the whole terrain in advance, what is the smallest
max |pitch| and max |roll| along one course run, and (second objective, the maxima held) the smallest RMS?

The model (every approximation, numbered; each is checked by the MuJoCo replay, ``wheelleg.eval.course_bounds``):

1. **The path is given**: the body origin's world (x, y, yaw) over time, ``path`` (the built-in driver's path at
   the scenario speed, measured on a run; it depends on the legs only through the driver's speed servo, which
   holds the speed within a few per cent, so one path serves every cylinder trajectory).
2. **The project's attitude model**: body-frame wheel centres ``w_i(L_i)`` (eqs. 5-6, arm angles 0 as the driver
   holds them), the forward model ``W_i = R(roll, pitch, yaw) w_i + T`` (eqs. 7-11), and the attitude function G
   (the Kabsch fit, eqs. 12-20) for the nonlinear check, all from :mod:`wheelleg_env.kinematics`. The Kabsch fit
   leaves the yaw and the horizontal position free; the nonlinear check then holds them at the path's (item 1),
   as the linearised contact does, and refines roll, pitch and the body height to the least squares of the four
   wheels' heights by Gauss-Newton (:func:`pose_on_ground`). Kabsch's own yaw and x, y would not do: at the
   diagonal course's 7 deg of roll that pose differs from the linearisation's by up to 12 mm of wheel height, so
   the two models would disagree by 0.7 deg however small the step, and SCP would never converge there.
3. **Contact**: the tyre collides as a sphere of the wheel radius (``wheelleg_env.model``), so a wheel on the
   ground has its centre on the *envelope* of that sphere rolled over the heightfield,
   ``c(x, y) = max_{u^2 + s^2 <= r^2} h(x + u, y + s) + sqrt(r^2 - u^2 - s^2)`` (:func:`wheel_envelope_height`),
   sampled on a grid of ``r / 10``; ``h`` is the terrain's bilinear height (MuJoCo's triangles differ by at most
   the cell's twist / 4, sub-millimetre on the built-ins). The tyre is rigid: MuJoCo's soft contact sinks it a
   few millimetres, more under more load, which the model ignores.
4. **All four wheels on the ground** is the equality ``W_z,i = c(W_x,i, W_y,i)`` for every wheel at every knot:
   4 equations on 7 unknowns (4 lengths, roll, pitch, body height), so the twist of the stance follows the
   terrain's. The load distribution is not modelled (a wheel "on the ground" may carry little load).
5. **Time grid**: knots every ``knot_s`` (default the 0.02 s control period) with the lengths linear in between,
   so the speed limit holds exactly between knots; the contact is imposed at the knots and the nonlinear check
   runs on the control-period grid. (Knots of 0.1 s solve three times faster but leave up to 0.3 deg of pitch
   between knots unmodelled at the paper course's ramp corners.)
6. **Linearisation (sequential convex programming)**: at each iteration the contact equations are linearised
   about the last plan (Jacobians of F and of the envelope's slope by central differences), the convex programs
   below are solved (Clarabel through cvxpy) inside a trust region, and the nonlinear model (G on the envelope,
   :func:`pose_on_ground`) is evaluated at the new plan; while they disagree by more than ``tol_deg`` (0.05 deg)
   at some knot, the trust region is halved. The step is accepted (the next iteration linearises about the new
   plan) when the models agree or it lowers the program's objective in the nonlinear model (its max |pitch|, its
   max |roll|, or the joint excess); otherwise it is solved again about the same plan in the smaller region. A
   program stops when the models agree and its step stayed inside the trust region or no longer lowered the
   objective by 0.1 ``tol_deg``: a step the region cut is not the program's optimum yet, so SCP goes on from it in
   a region twice as large, up to its start size (stopping there would read the bound high on a run that starts
   far from its optimum: on a lateral slope, a roll bound of 2.30 deg where 0.02 is reachable,
   ``tests/test_speed_bound.py``).
7. **Start state**: the lengths at the first knot are the run's start lengths (the env starts every cylinder at
   472 mm).

The programs, each its own SCP run (linearised about its own plan): (a) minimise ``t_p`` with ``|pitch_k| <= t_p``:
the smallest max |pitch|, roll free; (b) the same for roll; (c) the smallest common excess ``s`` with
``|pitch| <= t_p* + s`` and ``|roll| <= t_r* + s`` (0 when the two axes do not compete for the legs' speed), then,
with those maxima held, the least ``sum(pitch^2 + roll^2)``: the plan that is reported and replayed. (a), (b) and
the first step of (c) are LPs, the second a QP. The reported maxima are (a) and (b), each a lower bound for its
axis alone; (c) says what one trajectory reaches on both (``plan_max_abs_*``). Where the axes compete, (c) is one
point of the Pareto frontier of what one trajectory reaches; ``joint_roll_offset_deg`` moves it along the frontier
(caps ``t_r* + offset``), and ``wheelleg.eval.course_bounds.frontier`` sweeps it to trace the frontier that a controller's
(max |pitch|, max |roll|) is read against.

It is a bound of the model, local to SCP's start (the problem is nonconvex only through the small terms above);
``wheelleg.eval.course_bounds`` replays plan (d) open-loop in MuJoCo to show it is achievable.

A course on which no trajectory keeps all four wheels on the ground (the terrain twists more than the stroke
allows, or faster than the speed limit can follow) gives a result with ``feasible=False`` and a one-line
``message`` saying where, not a solver traceback.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from wheelleg.bounds import stroke as bound
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry

#: Solver of the convex programs (cvxpy's interface name).
SOLVER = "CLARABEL"
#: Agreement of the linear and nonlinear models at which SCP stops (deg).
DEFAULT_TOL_DEG = 0.05
#: Knot spacing of the planned trajectory (s).
DEFAULT_KNOT_S = 0.02
#: Sample spacing of the tyre sphere in the envelope, as a fraction of the wheel radius.
ENVELOPE_SAMPLE_FRACTION = 0.1


@dataclass(frozen=True)
class DriverPath:
    """The body origin's path in the world: time (s), x, y (m) and yaw (rad), each (T,), time increasing."""

    time_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray

    def __post_init__(self) -> None:
        arrays = [np.asarray(a, dtype=float).ravel() for a in (self.time_s, self.x_m, self.y_m, self.yaw_rad)]
        n = arrays[0].size
        if n < 2 or any(a.size != n for a in arrays):
            raise ValueError(f"path needs time_s, x_m, y_m, yaw_rad of one length >= 2; got {[a.size for a in arrays]}")
        if not all(np.all(np.isfinite(a)) for a in arrays) or np.any(np.diff(arrays[0]) <= 0):
            raise ValueError("path must be finite with strictly increasing time_s")
        for name, a in zip(("time_s", "x_m", "y_m", "yaw_rad"), arrays):
            object.__setattr__(self, name, a)

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) at times ``t_s``, linear in between."""
        return tuple(np.interp(t_s, self.time_s, a) for a in (self.x_m, self.y_m, self.yaw_rad))  # type: ignore

    @classmethod
    def straight(cls, x0_m: float, speed_m_s: float, duration_s: float, dt_s: float = 0.02) -> "DriverPath":
        """A straight path along +x at constant speed from ``x0_m`` (y = 0, yaw = 0)."""
        t = np.arange(0.0, duration_s + 0.5 * dt_s, dt_s)
        return cls(t, x0_m + speed_m_s * t, np.zeros_like(t), np.zeros_like(t))


@dataclass
class SpeedBoundResult:
    """The bound of one course run (see the module docstring). Angles in degrees at the edges, rad in arrays.

    ``max_abs_pitch_deg`` / ``max_abs_roll_deg``: the smallest max |pitch| (roll free) and max |roll| (pitch
    free), each in the nonlinear model at its own plan: no trajectory does better on that axis. ``joint_excess_deg``:
    how much both must give up to be reached by one trajectory (0 when they do not compete; with a
    ``joint_roll_offset_deg``, the pitch's excess, the roll's being that less the offset). ``rms_*``: of the
    reported plan (d). Arrays on the control-period grid: ``time_s``, ``lengths_m`` (T, 4) of plan (d), and its
    ``pitch_rad`` / ``roll_rad`` in the nonlinear model. ``converged``: SCP ended with the linear and nonlinear
    models within the tolerance and no program cut short by its trust region (``message`` says it in words).
    """

    feasible: bool
    message: str
    converged: bool = False
    max_abs_pitch_deg: float | None = None
    max_abs_roll_deg: float | None = None
    rms_pitch_deg: float | None = None
    rms_roll_deg: float | None = None
    joint_excess_deg: float | None = None
    plan_max_abs_pitch_deg: float | None = None
    plan_max_abs_roll_deg: float | None = None
    model_error_deg: float | None = None
    twist_residual_mm: float | None = None
    iterations: int = 0
    solve_time_s: float = 0.0
    solver: str = SOLVER
    time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lengths_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    pitch_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    roll_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self) -> dict[str, Any]:
        """The scalar fields, JSON-ready."""
        return {k: v for k, v in asdict(self).items() if not isinstance(v, np.ndarray)}


# --------------------------------------------------------------------------------------------------
# contact: the tyre sphere's envelope over the terrain
# --------------------------------------------------------------------------------------------------
def _sphere_offsets(radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    step = ENVELOPE_SAMPLE_FRACTION * radius_m
    g = np.arange(-radius_m, radius_m + 0.5 * step, step)
    u, s = np.meshgrid(g, g, indexing="ij")
    inside = u * u + s * s <= radius_m * radius_m + 1e-15
    u, s = u[inside], s[inside]
    return u, s, np.sqrt(np.maximum(radius_m * radius_m - u * u - s * s, 0.0))


def wheel_envelope_height(terrain: Any, x_m: np.ndarray, y_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Height (m) of a sphere's centre of radius ``radius_m`` resting on the terrain at world (x, y) (item 3).

    ``terrain``: a :class:`wheelleg_env.terrain.Terrain` or None (flat ground at height 0).
    """
    x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
    if terrain is None:
        return np.full(x.shape, float(radius_m))
    u, s, dz = _sphere_offsets(radius_m)
    flat_x, flat_y = x.ravel(), y.ravel()
    out = np.empty(flat_x.size)
    chunk = max(1, 200_000 // u.size)
    for a in range(0, flat_x.size, chunk):
        xs = flat_x[a : a + chunk, None] + u
        ys = flat_y[a : a + chunk, None] + s
        out[a : a + chunk] = (np.asarray(terrain.height_at(xs, ys)) + dz).max(axis=1)
    return out.reshape(x.shape)


def _envelope_slope(terrain: Any, x: np.ndarray, y: np.ndarray, r: float, d: float = 0.005) -> tuple[np.ndarray, ...]:
    if terrain is None:
        z = np.zeros(x.shape)
        return z, z
    cx = (wheel_envelope_height(terrain, x + d, y, r) - wheel_envelope_height(terrain, x - d, y, r)) / (2 * d)
    cy = (wheel_envelope_height(terrain, x, y + d, r) - wheel_envelope_height(terrain, x, y - d, r)) / (2 * d)
    return cx, cy


# --------------------------------------------------------------------------------------------------
# the nonlinear model: the pose of the body on the ground for given cylinder lengths (G on the envelope)
# --------------------------------------------------------------------------------------------------
def pose_on_ground(
    terrain: Any,
    path: DriverPath,
    time_s: np.ndarray,
    lengths_m: np.ndarray,
    geometry: RobotGeometry = GEOMETRY,
    iterations: int = 4,
    refine: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch (rad), body height Z (m) and the wheels' height residual (m, (T, 4)) for lengths (T, 4).

    The attitude function G (Kabsch, eqs. 12-20) fitted to the four wheel centres on the envelope under them, the
    wheels' horizontal positions taken from the forward model at the last pose (fixed point, ``iterations``
    rounds), then with the yaw and horizontal position held at the path's, ``refine`` Gauss-Newton steps on roll,
    pitch and Z to the least squares of the four wheels' heights (module docstring, item 2). The residual is each
    wheel centre's fitted height less the envelope's: the twist the rigid body cannot follow (positive = that wheel
    would hang above the ground); it is the residual of the linearised contact at this pose.
    """
    L = np.asarray(lengths_m, dtype=float)
    x0, y0, yaw = path.at(time_s)
    w = kinematics.wheel_centres_body(L, np.zeros_like(L), geometry, check=False)
    r = geometry.wheel_radius_m
    roll = np.zeros(len(time_s))
    pitch = np.zeros(len(time_s))
    z = np.zeros(len(time_s))
    # a first Z: the body's height with level attitude over the mean envelope
    R = kinematics.rotation_zyx(roll, pitch, yaw)
    for _ in range(iterations):
        W = np.einsum("tij,tkj->tki", R, w) + np.stack([x0, y0, z], axis=-1)[:, None, :]
        c = wheel_envelope_height(terrain, W[..., 0], W[..., 1], r)
        target = np.concatenate([W[..., :2], c[..., None]], axis=-1)
        R, T = kinematics.kabsch(w, target)
        att = kinematics.euler_zyx(R)
        roll, pitch = att[:, 0], att[:, 1]
        z = T[:, 2]
    # the body's yaw and horizontal position are the path's (item 1), as in the linearised contact: Gauss-Newton on
    # roll, pitch and Z from Kabsch's fit, whose own yaw and x, y are free, to the least squares with them held
    for _ in range(refine):
        e, _, jr, jp, jz = _contact_linearisation(terrain, x0, y0, yaw, L, roll, pitch, z, geometry, need_lengths=False)
        J = np.stack([jr, jp, jz], axis=-1)  # (T, 4, 3)
        d = np.linalg.solve(np.einsum("tki,tkj->tij", J, J), -np.einsum("tki,tk->ti", J, e)[..., None])[..., 0]
        roll, pitch, z = roll + d[:, 0], pitch + d[:, 1], z + d[:, 2]
    return roll, pitch, z, _contact_residual(terrain, _wheels_world(x0, y0, yaw, L, roll, pitch, z, geometry), geometry)


# --------------------------------------------------------------------------------------------------
# the linearised contact equations
# --------------------------------------------------------------------------------------------------
def _wheels_world(
    x0: np.ndarray, y0: np.ndarray, yaw: np.ndarray, L: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
    z: np.ndarray, geometry: RobotGeometry,
) -> np.ndarray:
    """World wheel centres (K, 4, 3) with the body at the path's (x, y, yaw) and the given roll, pitch, Z."""
    w = kinematics.wheel_centres_body(L, np.zeros_like(L), geometry, check=False)
    R = kinematics.rotation_zyx(roll, pitch, yaw)
    return np.einsum("tij,tkj->tki", R, w) + np.stack([x0, y0, z], axis=-1)[:, None, :]


def _contact_residual(terrain: Any, W: np.ndarray, geometry: RobotGeometry) -> np.ndarray:
    """Each wheel centre's height less the envelope's under it (K, 4): the contact equations' residual."""
    return W[..., 2] - wheel_envelope_height(terrain, W[..., 0], W[..., 1], geometry.wheel_radius_m)


def _contact_linearisation(
    terrain: Any, x0: np.ndarray, y0: np.ndarray, yaw: np.ndarray, L: np.ndarray, roll: np.ndarray,
    pitch: np.ndarray, z: np.ndarray, geometry: RobotGeometry, need_lengths: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """Residual e (K, 4) and its partials along L_i (None without ``need_lengths``), roll, pitch, Z (each (K, 4))
    at the given knots."""

    def world(L_, roll_, pitch_, z_):
        return _wheels_world(x0, y0, yaw, L_, roll_, pitch_, z_, geometry)

    W = world(L, roll, pitch, z)
    e = _contact_residual(terrain, W, geometry)
    cx, cy = _envelope_slope(terrain, W[..., 0], W[..., 1], geometry.wheel_radius_m)

    def de(dW: np.ndarray) -> np.ndarray:
        return dW[..., 2] - cx * dW[..., 0] - cy * dW[..., 1]

    hL, ha = 1e-5, 1e-6
    jL = None
    if need_lengths:  # wheel i moves with L_i only
        jL = de((world(L + hL, roll, pitch, z) - world(L - hL, roll, pitch, z)) / (2 * hL))
    dW_r = (world(L, roll + ha, pitch, z) - world(L, roll - ha, pitch, z)) / (2 * ha)
    dW_p = (world(L, roll, pitch + ha, z) - world(L, roll, pitch - ha, z)) / (2 * ha)
    return e, jL, de(dW_r), de(dW_p), np.ones_like(e)


# --------------------------------------------------------------------------------------------------
# the bound
# --------------------------------------------------------------------------------------------------
def _stroke_check(terrain: Any, path: DriverPath, t: np.ndarray, L0: np.ndarray, geometry: RobotGeometry) -> str:
    """'' when the stroke alone can keep four wheels down at every knot, else a sentence saying where not."""
    x0, y0, yaw = path.at(t)
    w = kinematics.wheel_centres_body(np.broadcast_to(L0, (len(t), 4)), np.zeros((len(t), 4)), geometry, check=False)
    R = kinematics.rotation_zyx(np.zeros_like(t), np.zeros_like(t), yaw)
    W = np.einsum("tij,tkj->tki", R, w) + np.stack([x0, y0, np.zeros_like(t)], axis=-1)[:, None, :]
    c = wheel_envelope_height(terrain, W[..., 0], W[..., 1], geometry.wheel_radius_m) - geometry.wheel_radius_m
    _, _, ok = bound.min_tilt_rad(c, None, geometry)
    if np.all(ok):
        return ""
    k = int(np.flatnonzero(~ok)[0])
    return (
        f"infeasible: at t = {t[k]:.1f} s (body x = {x0[k]:.2f} m) the ground under the wheels twists more than the "
        f"{geometry.stroke_m * 1e3:.0f} mm stroke can follow ({int((~ok).sum())} of {len(t)} knots): no trajectory "
        "keeps all four wheels on the ground"
    )


def _merit(stage: str, caps: tuple[float, float] | None, pitch: np.ndarray, roll: np.ndarray) -> float:
    """SCP's merit of a plan in the nonlinear model (rad): the max |pitch| ("pitch"), the max |roll| ("roll"), or
    the larger excess of the two over ``caps`` ("joint"). A step is accepted when it lowers it (or the models agree)."""
    p, r = float(np.abs(pitch).max()), float(np.abs(roll).max())
    if stage == "pitch":
        return p
    if stage == "roll":
        return r
    cp_, cr_ = caps  # type: ignore[misc]
    return max(0.0, p - cp_, r - cr_)


class _Programs:
    """The convex programs of one run, set up once: the knot grid, the variables' layout, the speed-limit rows and
    the stroke box, and the SCP settings. The plan vector is the lengths (K, 4) row-major, then roll, pitch and Z
    (each (K,)) at the knots."""

    def __init__(
        self, terrain: Any, path: DriverPath, geometry: RobotGeometry, tk: np.ndarray, tf: np.ndarray,
        L_start: np.ndarray, v_max: float, knot_s: float, stroke_margin_m: float, tol_deg: float,
        max_iterations: int, trust_length_m: float, trust_angle_rad: float, log: Any, t0_wall: float,
    ) -> None:
        self.terrain, self.path, self.geometry = terrain, path, geometry
        self.tk, self.tf, self.L_start = tk, tf, L_start
        self.tol_deg, self.max_iterations, self.log, self.t0_wall = tol_deg, max_iterations, log, t0_wall
        self.trust_length_m, self.trust_angle_rad = trust_length_m, trust_angle_rad
        K = self.K = len(tk)
        lo = geometry.cylinder_min_m + stroke_margin_m
        hi = geometry.cylinder_max_m - stroke_margin_m
        dt_k = np.diff(tk)
        self.x0, self.y0, self.yaw = path.at(tk)
        self.nL, self.iR, self.iP = nL, iR, iP = 4 * K, 4 * K, 5 * K
        iZ = 6 * K
        self.n = 7 * K
        self.rows = np.repeat(np.arange(4 * K), 4)
        k_idx = np.repeat(np.arange(K), 4)
        self.cols = np.stack([np.arange(4 * K), iR + k_idx, iP + k_idx, iZ + k_idx], axis=1).ravel()
        # the speed limit: L[k+1, i] - L[k, i] in +-v dt_k
        Dl = sp.kron(sp.diags([-np.ones(K - 1), np.ones(K - 1)], [0, 1], shape=(K - 1, K)), sp.eye(4), format="csr")
        self.Dl = sp.hstack([Dl, sp.csr_matrix((4 * (K - 1), 3 * K))], format="csr")
        self.dmax = np.repeat(v_max * dt_k, 4)
        self.Sp = sp.hstack([sp.csr_matrix((K, iP)), sp.eye(K), sp.csr_matrix((K, K))], format="csr")
        self.Sr = sp.hstack([sp.csr_matrix((K, iR)), sp.eye(K), sp.csr_matrix((K, 2 * K))], format="csr")
        self.lb = np.r_[np.full(nL, lo), np.full(3 * K, -np.inf)]
        self.ub = np.r_[np.full(nL, hi), np.full(3 * K, np.inf)]
        self.smooth = 1e-4 / max(v_max * knot_s, 1e-9) ** 2 * math.radians(1.0) ** 2

    def _pose(self, L: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nonlinear model's roll, pitch, Z and residual at the knots for lengths L (K, 4)."""
        return pose_on_ground(self.terrain, self.path, self.tk, L, self.geometry)

    def _grown(self, tl: float, ta: float) -> tuple[float, float]:
        """The trust region twice as large, up to its start size."""
        return min(2.0 * tl, self.trust_length_m), min(2.0 * ta, self.trust_angle_rad)

    def _linearised_program(self, lin: tuple[np.ndarray, ...], L: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
                            z: np.ndarray, tl: float, ta: float) -> tuple[Any, list[Any], np.ndarray, np.ndarray]:
        """The plan variable and the constraints every program shares, about the plan (L, roll, pitch, z): the
        linearised four-wheel contact ``lin``, the speed limit, the stroke and the trust region (half sizes ``tl`` on
        the lengths, ``ta`` on the angles), the start knot pinned. Returns (variable, constraints, box lo, box hi)."""
        import cvxpy as cp

        K, nL, n = self.K, self.nL, self.n
        e, jL, jr, jp, jz = lin
        vals = np.stack([jL.ravel(), jr.ravel(), jp.ravel(), jz.ravel()], axis=1).ravel()
        A = sp.csr_matrix((vals, (self.rows, self.cols)), shape=(4 * K, n))
        q0 = np.r_[L.ravel(), roll, pitch, z]
        b = A @ q0 - e.ravel()
        xv = cp.Variable(n)
        tr_w = np.r_[np.full(nL, tl), np.full(2 * K, ta), np.full(K, 10 * tl)]
        box_lo, box_hi = np.maximum(self.lb, q0 - tr_w), np.minimum(self.ub, q0 + tr_w)
        box_lo[:4], box_hi[:4] = self.L_start, self.L_start  # the start knot is pinned
        base = [A @ xv == b, self.Dl @ xv <= self.dmax, self.Dl @ xv >= -self.dmax, xv >= box_lo, xv <= box_hi]
        return xv, base, box_lo, box_hi

    @staticmethod
    def _solve(xv: Any, objective: Any, constraints: list[Any]) -> np.ndarray | None:
        """The optimal ``xv`` of one convex program, or None where the solver finds none."""
        import cvxpy as cp

        prob = cp.Problem(objective, constraints)
        try:
            prob.solve(solver=SOLVER)
        except cp.SolverError:
            return None
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or xv.value is None:
            return None
        return np.asarray(xv.value, dtype=float).copy()

    def _solve_stage(self, stage: str, caps: tuple[float, float] | None, xv: Any,
                     base: list[Any]) -> tuple[np.ndarray | None, tuple[float, ...] | None]:
        """The program of ``stage`` under the shared constraints ``base``: (its plan vector, its linear objective
        value), or (None, None) where it has none. "pitch" / "roll": the LP of that axis' max, the other free;
        "joint": the LP of the common excess over ``caps``, then the QP of the least squares with it held (the LP's
        plan where the QP has none)."""
        import cvxpy as cp

        K, iP, iR, Sp, Sr = self.K, self.iP, self.iR, self.Sp, self.Sr
        t_ = cp.Variable()
        if stage in ("pitch", "roll"):
            S_ax, i_ax = (Sp, iP) if stage == "pitch" else (Sr, iR)  # the other axis free
            xd = self._solve(xv, cp.Minimize(t_), base + [S_ax @ xv <= t_, S_ax @ xv >= -t_])
            return xd, None if xd is None else (float(np.abs(xd[i_ax : i_ax + K]).max()),)
        cp_, cr_ = caps  # type: ignore[misc]
        xs = self._solve(
            xv,
            cp.Minimize(t_),
            base + [Sp @ xv <= cp_ + t_, Sp @ xv >= -cp_ - t_, Sr @ xv <= cr_ + t_, Sr @ xv >= -cr_ - t_, t_ >= 0],
        )
        if xs is None:
            return None, None
        s_ = _merit(stage, caps, xs[iP : iP + K], xs[iR : iR + K])  # the linear plan's common excess
        hp, hr = cp_ + s_ + 1e-6, cr_ + s_ + 1e-6
        xd = self._solve(
            xv,
            cp.Minimize(cp.sum_squares(Sp @ xv) + cp.sum_squares(Sr @ xv) + self.smooth * cp.sum_squares(self.Dl @ xv)),
            base + [Sp @ xv <= hp, Sp @ xv >= -hp, Sr @ xv <= hr, Sr @ xv >= -hr],
        )
        return (xs if xd is None else xd), (s_,)

    def _cut_by_trust_region(self, xd: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray) -> bool:
        """Whether the step ran into the trust region somewhere (where the region is tighter than the stroke): the
        plan is not yet the program's optimum, however well the models agree there."""
        eps = 1e-7
        xf, lo_f, hi_f = xd[4:], box_lo[4:], box_hi[4:]  # the start knot's lengths are pinned, not cut
        at_lo = (xf <= lo_f + eps) & (lo_f > self.lb[4:] + eps)
        at_hi = (xf >= hi_f - eps) & (hi_f < self.ub[4:] - eps)
        return bool(np.any(at_lo | at_hi))

    def _log_step(self, stage: str, it: int, objective: tuple[float, ...], pitch_n: np.ndarray, roll_n: np.ndarray,
                  err: float, accepted: bool, cut: bool) -> None:
        """One line on an SCP iteration's step to ``log``."""
        self.log(
            f"SCP {stage} {it}: objective {math.degrees(objective[0]):.3f} deg, nonlinear max |pitch| "
            f"{math.degrees(float(np.abs(pitch_n).max())):.3f}, |roll| {math.degrees(float(np.abs(roll_n).max())):.3f}; "
            f"models agree to {err:.3f} deg; step {'accepted' if accepted else 'rejected'}"
            f"{', cut by the trust region' if cut else ''} "
            f"({time.perf_counter() - self.t0_wall:.1f} s)"
        )

    def scp(self, stage: str, caps: tuple[float, float] | None, L: np.ndarray):
        """One SCP run: ``stage`` "pitch" / "roll" (the smallest max of that axis, the other free), or "joint" (the
        smallest common excess over ``caps`` = (pitch, roll) minima, then the least squares with it held), from the
        lengths L (K, 4). Returns (plan vector, linear objective values, models' disagreement deg, iterations, whether
        its last step was cut by the trust region and still improving) or None if infeasible."""
        K, iP, iR, tol_deg = self.K, self.iP, self.iR, self.tol_deg
        roll, pitch, z, _ = self._pose(L)
        tl, ta = self.trust_length_m, self.trust_angle_rad
        out = None
        best = math.inf  # the merit (nonlinear) of the accepted plan
        lin = None  # the linearisation about the accepted plan: kept while steps are rejected
        for it in range(1, self.max_iterations + 1):
            if lin is None:
                lin = _contact_linearisation(self.terrain, self.x0, self.y0, self.yaw, L, roll, pitch, z, self.geometry)
            xv, base, box_lo, box_hi = self._linearised_program(lin, L, roll, pitch, z, tl, ta)
            xd, objective = self._solve_stage(stage, caps, xv, base)
            if xd is None:
                if out is None or (tl >= self.trust_length_m and ta >= self.trust_angle_rad):
                    return out
                # no plan inside the trust region meets the linearised four-wheel contact about the accepted plan
                # (the region, halved after a step whose models disagreed, is too small to close the twist that
                # plan leaves): solve again about it in a larger region, up to the start size
                tl, ta = self._grown(tl, ta)
                if self.log is not None:
                    self.log(f"SCP {stage} {it}: no plan in the trust region meets the contact; solved again in a "
                             "larger one")
                continue
            L_new = np.clip(xd[: self.nL].reshape(K, 4), self.geometry.cylinder_min_m, self.geometry.cylinder_max_m)
            roll_n, pitch_n, z_n, _ = self._pose(L_new)
            err = float(np.degrees(max(np.abs(roll_n - xd[iR : iR + K]).max(), np.abs(pitch_n - xd[iP : iP + K]).max())))
            merit = _merit(stage, caps, pitch_n, roll_n)
            accepted = out is None or err <= tol_deg or merit < best
            cut = self._cut_by_trust_region(xd, box_lo, box_hi)
            if self.log is not None:
                self._log_step(stage, it, objective, pitch_n, roll_n, err, accepted, cut)  # type: ignore[arg-type]
            if accepted:
                # a cut step that no longer lowers the merit cut only directions the objective ignores (an LP's
                # free axis, a slack): the optimum
                improving = cut and best - merit > math.radians(0.1 * tol_deg)
                L, roll, pitch, z, best, lin = L_new, roll_n, pitch_n, z_n, merit, None
                out = (xd, objective, err, it, improving)
                if err <= tol_deg:
                    if not improving:
                        break
                    # the models agree: go on from the new plan, in a region grown back towards its start size
                    tl, ta = self._grown(tl, ta)
                    continue
            # the plan moved further than the linearisation holds (or its step made the true objective worse): a
            # smaller step next time (SCP's trust region); a rejected step is solved again about the same plan
            tl, ta = 0.5 * tl, 0.5 * ta
        return out

    def on_control_grid(self, xplan: np.ndarray) -> tuple[np.ndarray, ...]:
        """The plan on the control-period grid: lengths, the nonlinear model's roll and pitch, the wheels' height
        residual, and the linear model's disagreement with it per axis."""
        K, tk, tf, iP, iR = self.K, self.tk, self.tf, self.iP, self.iR
        Lk = np.clip(xplan[: self.nL].reshape(K, 4), self.geometry.cylinder_min_m, self.geometry.cylinder_max_m)
        Lf = np.stack([np.interp(tf, tk, Lk[:, i]) for i in range(4)], axis=1)
        r_, p_, _, res = pose_on_ground(self.terrain, self.path, tf, Lf, self.geometry)
        err_p = np.abs(np.interp(tf, tk, xplan[iP : iP + K]) - p_)
        err_r = np.abs(np.interp(tf, tk, xplan[iR : iR + K]) - r_)
        return Lf, r_, p_, res, err_p, err_r


def _time_grids(path: DriverPath, knot_s: float, fine_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The knots (item 5) and the nonlinear check's grid (every ``fine_dt``, up to the last knot) along ``path``."""
    t_end = float(path.time_s[-1] - path.time_s[0])
    K = max(2, int(round(t_end / knot_s)) + 1)
    tk = path.time_s[0] + np.linspace(0.0, t_end, K)
    tf = path.time_s[0] + np.arange(0.0, t_end + 0.5 * fine_dt, fine_dt)
    tf = tf[tf <= tk[-1] + 1e-9]
    return tk, tf


def _initial_plan(path: DriverPath, tk: np.ndarray, L_start: np.ndarray, initial_lengths_m: np.ndarray | None,
                  geometry: RobotGeometry) -> np.ndarray:
    """Where SCP starts, on the knots (K, 4): ``initial_lengths_m`` (on ``path.time_s``) inside the stroke with the
    start knot at ``L_start``, or ``L_start`` held."""
    L_init = np.broadcast_to(L_start, (len(tk), 4)).copy()
    if initial_lengths_m is not None:
        L0 = np.asarray(initial_lengths_m, dtype=float)
        if L0.shape != (len(path.time_s), 4):
            raise ValueError(f"initial_lengths_m must have shape ({len(path.time_s)}, 4) (path.time_s, legs); got {L0.shape}")
        L_init = np.stack([np.interp(tk, path.time_s, L0[:, i]) for i in range(4)], axis=1)
        L_init = np.clip(L_init, geometry.cylinder_min_m, geometry.cylinder_max_m)
        L_init[0] = L_start
    return L_init


def _infeasible(v_max: float, t0_wall: float) -> SpeedBoundResult:
    """The result where SCP finds no trajectory that keeps all four wheels on the ground."""
    return SpeedBoundResult(
        False,
        f"infeasible: no cylinder trajectory within +-{v_max * 1e3:.0f} mm/s and the stroke keeps all four wheels on "
        "the ground along this run (the terrain twists faster than the speed limit can follow)",
        solve_time_s=time.perf_counter() - t0_wall,
    )


def _feasible_result(
    prog: _Programs, runs: dict[str, tuple], joint: tuple, P_star: float, R_star: float, err_p: np.ndarray,
    err_r: np.ndarray, max_iterations: int, tol_deg: float, t0_wall: float,
) -> SpeedBoundResult:
    """The result from the three programs' runs: the per-axis minima ``P_star``, ``R_star`` (with their plans'
    disagreement on the control grid ``err_p``, ``err_r``), and the joint plan, reported on the control grid."""
    Lf, r_f, p_f, res_f, err_fp, err_fr = prog.on_control_grid(joint[0])
    model_err = float(np.degrees(max(err_p.max(), err_r.max(), err_fp.max(), err_fr.max())))
    knot_err = max(runs["pitch"][2], runs["roll"][2], joint[2])
    iterations = runs["pitch"][3] + runs["roll"][3] + joint[3]
    deg = math.degrees
    unfinished = [name for name, r in (("pitch", runs["pitch"]), ("roll", runs["roll"]), ("joint", joint)) if r[4]]
    converged = knot_err <= tol_deg and not unfinished
    return SpeedBoundResult(
        feasible=True,
        converged=converged,
        message=(
            f"converged ({iterations} SCP iterations over the pitch, roll and joint programs): linear and nonlinear "
            f"models agree to {knot_err:.3f} deg at the knots, {model_err:.3f} deg on the control grid"
            if converged
            else f"not converged within {max_iterations} SCP iterations per program: models agree to {knot_err:.3f} deg "
            f"(tolerance {tol_deg})"
            + (f"; the last step of the {', '.join(unfinished)} program(s) was cut by the trust region and still "
               "improving (the bound may read high)" if unfinished else "")
        ),
        max_abs_pitch_deg=deg(P_star),
        max_abs_roll_deg=deg(R_star),
        rms_pitch_deg=deg(float(np.sqrt(np.mean(p_f**2)))),
        rms_roll_deg=deg(float(np.sqrt(np.mean(r_f**2)))),
        joint_excess_deg=deg(joint[1][0]),
        plan_max_abs_pitch_deg=deg(float(np.abs(p_f).max())),
        plan_max_abs_roll_deg=deg(float(np.abs(r_f).max())),
        model_error_deg=model_err,
        twist_residual_mm=float(np.abs(res_f).max() * 1e3),
        iterations=iterations,
        solve_time_s=time.perf_counter() - t0_wall,
        time_s=prog.tf - prog.path.time_s[0],
        lengths_m=Lf,
        pitch_rad=p_f,
        roll_rad=r_f,
    )


def speed_bound(
    terrain: Any,
    path: DriverPath,
    geometry: RobotGeometry = GEOMETRY,
    *,
    speed_limit_m_s: float | None = None,
    start_lengths_m: np.ndarray | None = None,
    knot_s: float = DEFAULT_KNOT_S,
    fine_dt_s: float | None = None,
    tol_deg: float = DEFAULT_TOL_DEG,
    max_iterations: int = 8,
    stroke_margin_m: float = 0.001,
    trust_length_m: float = 0.06,
    trust_angle_rad: float = math.radians(6.0),
    initial_lengths_m: np.ndarray | None = None,
    joint_roll_offset_deg: float = 0.0,
    log: Any = None,
) -> SpeedBoundResult:
    """The speed-and-stroke bound of one run along ``path`` over ``terrain`` (module docstring).

    ``speed_limit_m_s`` defaults to the geometry's cylinder speed limit; ``start_lengths_m`` to the nominal
    472 mm; ``fine_dt_s`` (the nonlinear check's grid) to the control period. ``initial_lengths_m`` (T, 4) on
    ``path.time_s``: where SCP starts (e.g. a controller's run; it saves iterations), default the start lengths
    held. ``joint_roll_offset_deg``: the joint program's caps are (P*, R* + offset) for the per-axis minima P*, R*,
    so its plan is the point of the Pareto frontier of (max |pitch|, max |roll|) on the line pitch - P* = roll -
    R* - offset: 0 gives up as much on both axes, a positive offset more on the roll (``wheelleg.eval.course_bounds.frontier``
    sweeps it). ``log``: a callable that gets one line per SCP iteration.
    """
    import cvxpy  # noqa: F401  (the programs' solver: without it, fail before any work)

    t0_wall = time.perf_counter()
    v_max = float(geometry.cylinder_speed_limit_m_s if speed_limit_m_s is None else speed_limit_m_s)
    if not v_max > 0:
        raise ValueError(f"speed_limit_m_s must be > 0; got {speed_limit_m_s}")
    if not knot_s > 0:
        raise ValueError(f"knot_s must be > 0; got {knot_s}")
    if not math.isfinite(joint_roll_offset_deg):
        raise ValueError(f"joint_roll_offset_deg must be a finite number (deg); got {joint_roll_offset_deg}")
    fine_dt = float(geometry.control_period_s if fine_dt_s is None else fine_dt_s)
    L_start = np.full(4, geometry.cylinder_nominal_m) if start_lengths_m is None else np.asarray(start_lengths_m, float)
    tk, tf = _time_grids(path, knot_s, fine_dt)
    msg = _stroke_check(terrain, path, tk, L_start, geometry)
    if msg:
        return SpeedBoundResult(False, msg, solve_time_s=time.perf_counter() - t0_wall)
    L_init = _initial_plan(path, tk, L_start, initial_lengths_m, geometry)
    prog = _Programs(terrain, path, geometry, tk, tf, L_start, v_max, knot_s, stroke_margin_m, tol_deg,
                     max_iterations, trust_length_m, trust_angle_rad, log, t0_wall)
    runs = {}
    for stage in ("pitch", "roll"):
        r = prog.scp(stage, None, L_init)
        if r is None:
            return _infeasible(v_max, t0_wall)
        runs[stage] = r
    # the per-axis minima in the nonlinear model, each at its own plan
    _, _, p_only, _, err_p, _ = prog.on_control_grid(runs["pitch"][0])
    _, r_only, _, _, _, err_r = prog.on_control_grid(runs["roll"][0])
    P_star, R_star = float(np.abs(p_only).max()), float(np.abs(r_only).max())
    joint = prog.scp("joint", (P_star, R_star + math.radians(joint_roll_offset_deg)),
                     runs["pitch"][0][: prog.nL].reshape(prog.K, 4))
    if joint is None:
        return _infeasible(v_max, t0_wall)
    return _feasible_result(prog, runs, joint, P_star, R_star, err_p, err_r, max_iterations, tol_deg, t0_wall)
