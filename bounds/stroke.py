"""Lower bounds on the leveling error and time that pure geometry allows (what no controller can beat).

Two bounds, both independent of any controller:

:func:`min_tilt_rad` - the smallest body tilt the **stroke limits** allow over given terrain. Small-angle
model (documented linearisation of :func:`wheelleg_env.kinematics.wheel_heights_level_frame`): the wheel-centre
height relative to the body origin is ``(O1_z - P_z_i) - x_i * pitch + y_i * roll``
(pitch positive = nose down, roll positive = left side up, x forward, y left); every wheel on the ground, its
centre one wheel radius above the terrain height ``g_i`` under it; ``P_z_i`` in the reachable range
(:func:`wheelleg_env.kinematics.pz_range_m`); the body height ``Z`` free. So for each leg

    P_z_i = Z + (O1_z - g_i - r) - x_i * pitch + y_i * roll   in [P_z_min, P_z_max].

Eliminating ``Z`` leaves, for every ordered pair of legs (i, j),

    (g_j - g_i) - (x_i - x_j) * pitch + (y_i - y_j) * roll  <=  P_z_max - P_z_min,

twelve half-planes whose intersection is the convex polygon of reachable (pitch, roll). The bound is the point
of that polygon nearest the origin (minimum ``pitch^2 + roll^2``), found exactly by enumerating the candidate
active sets: the origin, the foot of the perpendicular on each edge line, each vertex (pairs of lines); the
nearest feasible candidate is the projection. Vectorised over time steps. When the polygon is empty (the
terrain twists more than the stroke can follow, so no attitude keeps all four wheels down), the point is the
minimiser of the largest stroke violation (a small linear program per such step) and ``feasible`` is False.

Errors of the linearisation: ``sin`` ~ angle (0.6 % at 20 deg in the tilt), the terrain taken under the wheel
centre's vertical (on a slope the contact point sits slightly downhill), and the wheel's horizontal position
taken at the nominal leg length unless given.

:func:`insitu_min_time_s` - the shortest in-situ leveling time the **speed limit** allows on flat ground. Level
on flat ground with equal arm angles means four equal cylinder lengths (identical legs, equal wheel heights);
the common final length minimising the largest travel is the middle of the start lengths, so the time is
``(max L - min L) / (2 v_max)``.
"""

from __future__ import annotations

import itertools

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry

#: Ordered leg pairs (i, j), i != j: one half-plane each.
_PAIRS: np.ndarray = np.array([(i, j) for i in range(4) for j in range(4) if i != j])


def nominal_wheel_xy_m(geometry: RobotGeometry = GEOMETRY) -> np.ndarray:
    """(4, 2) body-frame horizontal wheel-centre positions at the nominal cylinder length and zero arm angle."""
    w = kinematics.wheel_centres_body(np.full(4, geometry.cylinder_nominal_m), np.zeros(4), geometry)
    return w[:, :2]


def tilt_constraints(
    ground_heights_m: np.ndarray, wheel_xy_m: np.ndarray | None = None, geometry: RobotGeometry = GEOMETRY
) -> tuple[np.ndarray, np.ndarray]:
    """The reachable-attitude half-planes ``A @ (pitch, roll) <= b``: ``A`` (..., 12, 2), ``b`` (..., 12).

    ``ground_heights_m``: (..., 4) terrain height under each wheel (legs rf, lf, lr, rr); ``wheel_xy_m``:
    (..., 4, 2) body-frame wheel positions (default :func:`nominal_wheel_xy_m`).
    """
    g = np.asarray(ground_heights_m, dtype=float)
    xy = nominal_wheel_xy_m(geometry) if wheel_xy_m is None else np.asarray(wheel_xy_m, dtype=float)
    xy = np.broadcast_to(xy, g.shape + (2,))
    pz_lo, pz_hi = kinematics.pz_range_m(geometry)
    i, j = _PAIRS[:, 0], _PAIRS[:, 1]
    dx = xy[..., i, 0] - xy[..., j, 0]
    dy = xy[..., i, 1] - xy[..., j, 1]
    A = np.stack([-dx, dy], axis=-1)
    b = (pz_hi - pz_lo) - (g[..., j] - g[..., i])
    return A, b


def _min_violation_point(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """argmin over (pitch, roll) of max_k (A_k v - b_k): the least-violating attitude (LP, one step)."""
    from scipy.optimize import linprog

    # variables (pitch, roll, t): minimise t s.t. A v - t <= b
    n = A.shape[0]
    res = linprog(
        c=[0.0, 0.0, 1.0],
        A_ub=np.c_[A, -np.ones(n)],
        b_ub=b,
        bounds=[(None, None), (None, None), (None, None)],
        method="highs",
    )
    return res.x[:2] if res.success else np.full(2, np.nan)


def min_tilt_rad(
    ground_heights_m: np.ndarray,
    wheel_xy_m: np.ndarray | None = None,
    geometry: RobotGeometry = GEOMETRY,
    *,
    tol_m: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The smallest (pitch, roll) the stroke allows over the terrain, exactly for the small-angle model.

    ``ground_heights_m``: (4,) or (T, 4) terrain heights under the wheels (m), legs rf, lf, lr, rr.
    ``wheel_xy_m``: (4, 2) or (T, 4, 2) body-frame horizontal wheel positions (m); default nominal.
    Returns ``(pitch_rad, roll_rad, feasible)``, each of shape ``()`` or ``(T,)``: the reachable attitude of
    minimum ``pitch^2 + roll^2`` (module docstring), ``feasible`` False where no attitude keeps all wheels down
    within the stroke (then the least-violating attitude).
    """
    A, b = tilt_constraints(ground_heights_m, wheel_xy_m, geometry)
    scalar = A.ndim == 2
    if scalar:
        A, b = A[None], b[None]
    T = A.shape[0]
    # candidates: origin, foot of perpendicular on each line, each pairwise vertex
    norm2 = np.einsum("tkd,tkd->tk", A, A)
    safe = np.where(norm2 > 0, norm2, 1.0)
    feet = A * (b / safe)[..., None]  # (T, 12, 2)
    k, m = np.array(list(itertools.combinations(range(A.shape[1]), 2))).T
    a1, a2, b1, b2 = A[:, k], A[:, m], b[:, k], b[:, m]
    det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
    ok = np.abs(det) > 1e-12
    sdet = np.where(ok, det, 1.0)
    vx = (b1 * a2[..., 1] - b2 * a1[..., 1]) / sdet
    vy = (a1[..., 0] * b2 - a2[..., 0] * b1) / sdet
    verts = np.stack([vx, vy], axis=-1)
    cand = np.concatenate([np.zeros((T, 1, 2)), feet, verts], axis=1)  # (T, C, 2)
    valid = np.concatenate([np.ones((T, 1), bool), norm2 > 0, ok], axis=1)
    viol = np.einsum("tkd,tcd->tck", A, cand) - b[:, None, :]
    slack = tol_m * (1.0 + np.abs(b)).max(axis=1)[:, None]
    feasible_c = valid & (viol.max(axis=2) <= slack)
    dist2 = np.where(feasible_c, np.einsum("tcd,tcd->tc", cand, cand), np.inf)
    best = np.argmin(dist2, axis=1)
    point = cand[np.arange(T), best]
    feasible = np.isfinite(dist2[np.arange(T), best])
    for t in np.nonzero(~feasible)[0]:
        point[t] = _min_violation_point(A[t], b[t])
    pitch, roll = point[:, 0], point[:, 1]
    if scalar:
        return pitch[0], roll[0], feasible[0]
    return pitch, roll, feasible


def insitu_min_time_s(
    lengths_start_m: np.ndarray, speed_limit_m_s: float = GEOMETRY.cylinder_speed_limit_m_s
) -> np.ndarray:
    """Shortest in-situ leveling time on flat ground (s): ``(max L - min L) / (2 v_max)`` (module docstring).

    ``lengths_start_m``: (4,) or (..., 4) start cylinder lengths (m); ``speed_limit_m_s``: cylinder speed limit.
    """
    if speed_limit_m_s <= 0:
        raise ValueError(f"speed_limit_m_s must be > 0; got {speed_limit_m_s}")
    L = np.asarray(lengths_start_m, dtype=float)
    return (L.max(axis=-1) - L.min(axis=-1)) / (2.0 * speed_limit_m_s)
