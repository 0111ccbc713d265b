"""The paper's spatial attitude model (section 2): leg linkage, forward model F and attitude function G.

Pure numpy, batched: every function takes arrays with any leading batch shape and loops over nothing in Python
(the per-step single-pose arithmetic is compiled in :mod:`wheelleg_env.hotpath`, held to these by the tests).
SI units (m, rad). The equations keep the paper's numbers; where we deviate, the line says why.

The conventions, where the paper leaves them open or contradicts itself:

* Euler angles Z-Y-X: the body-to-world rotation is ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``. Eq. (7) prints the
  product as ``rot_x rot_y rot_z``, which does not match its own extraction eqs. (17)-(19); we use Rz Ry Rx.
* P_z is positive *down* (section 1.2); the body frame's z is up, so a wheel centre sits at ``z - P_z``
  (eq. (5) prints ``z + P_z`` with the sign folded into P_z).
* The Kabsch fit carries the reflection guard that eq. (14) lacks.

Legs are in :data:`wheelleg_env.geometry.LEG_NAMES` order (rf, lf, lr, rr); arrays of per-leg values have the
leg on the last axis (shape ``(..., 4)``), point sets have shape ``(..., 4, 3)``.
"""

from __future__ import annotations

import math

import functools

import numpy as np

from wheelleg_env import hotpath
from wheelleg_env.geometry import GEOMETRY, LEG_SIGN_X, LEG_SIGN_Y, RobotGeometry

ArrayLike = np.ndarray | float


# --------------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------------
def _finite(name: str, value: ArrayLike) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite; got non-finite values in {arr!r}")
    return arr


def check_lengths(length_m: ArrayLike, geometry: RobotGeometry = GEOMETRY) -> np.ndarray:
    """Cylinder lengths as a float array, or a ValueError naming the allowed stroke."""
    arr = _finite("cylinder length", length_m)
    lo, hi = geometry.cylinder_min_m, geometry.cylinder_max_m
    if np.any(arr < lo - 1e-12) or np.any(arr > hi + 1e-12):
        bad = arr[(arr < lo - 1e-12) | (arr > hi + 1e-12)]
        raise ValueError(
            f"cylinder length {bad.ravel()[:4]} m outside the stroke; allowed [{lo:.3f}, {hi:.3f}] m "
            f"({lo * 1e3:.0f}-{hi * 1e3:.0f} mm)"
        )
    return arr


def check_arm_angles(theta_rad: ArrayLike, geometry: RobotGeometry = GEOMETRY) -> np.ndarray:
    """Swing-arm angles as a float array, or a ValueError naming the allowed range."""
    arr = _finite("arm angle", theta_rad)
    lim = geometry.arm_range_rad
    if np.any(np.abs(arr) > lim + 1e-12):
        raise ValueError(
            f"arm angle {arr[np.abs(arr) > lim + 1e-12].ravel()[:4]} rad outside the allowed "
            f"[-{lim:.4f}, {lim:.4f}] rad (+-{np.rad2deg(lim):.0f} deg)"
        )
    return arr


# --------------------------------------------------------------------------------------------------
# the leg linkage, eqs. (1)-(4)
# --------------------------------------------------------------------------------------------------
def link_angle(length_m: ArrayLike, geometry: RobotGeometry = GEOMETRY, *, check: bool = True) -> np.ndarray:
    """Angle phi of the parallelogram's lower side HE above the horizontal, from cylinder length L (eq. 1).

    Triangle C-H-E: l_CH and l_HE fixed, CE = L, so angle CHE follows from the law of cosines and
    phi = angle(HC) - angle CHE.
    """
    L = check_lengths(length_m, geometry) if check else np.asarray(length_m, dtype=float)
    a, b = geometry.link_ch_m, geometry.link_he_m
    cos_che = np.minimum(np.maximum((a * a + b * b - L * L) / (2.0 * a * b), -1.0), 1.0)
    return geometry.anchor_c_angle_rad - np.arccos(cos_che)


def leg_position(
    length_m: ArrayLike, geometry: RobotGeometry = GEOMETRY, *, check: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Wheel centre G in the leg frame O1: ``(P_x, P_z)`` in metres, P_z positive down (eq. 4; P_y = 0)."""
    phi = link_angle(length_m, geometry, check=check)
    px = geometry.arm_length_ah_m + geometry.link_he_m * np.cos(phi)
    pz = geometry.fork_eg_m - geometry.link_he_m * np.sin(phi)
    return px, pz


@functools.lru_cache(maxsize=16)
def pz_range_m(geometry: RobotGeometry = GEOMETRY) -> tuple[float, float]:
    """P_z at the two stroke ends (m, positive down); cached per geometry (a frozen, hashable dataclass)."""
    _, pz = leg_position(np.array([geometry.cylinder_min_m, geometry.cylinder_max_m]), geometry)
    return float(pz[0]), float(pz[1])


def length_from_pz(pz_m: ArrayLike, geometry: RobotGeometry = GEOMETRY, *, check: bool = True) -> np.ndarray:
    """Inverse of the linkage: cylinder length L (m) that puts the wheel centre at P_z (m, positive down).

    P_z increases monotonically with L over the stroke, so the inverse is unique. Raises ValueError for P_z
    outside what the stroke reaches (unless ``check=False``, which clips).
    """
    pz = _finite("P_z", pz_m)
    lo, hi = pz_range_m(geometry)
    if check and (np.any(pz < lo - 1e-12) or np.any(pz > hi + 1e-12)):
        raise ValueError(
            f"P_z {pz[(pz < lo - 1e-12) | (pz > hi + 1e-12)].ravel()[:4]} m outside the reachable "
            f"[{lo:.4f}, {hi:.4f}] m ({lo * 1e3:.1f} to {hi * 1e3:.1f} mm)"
        )
    pz = np.clip(pz, lo, hi)
    a, b = geometry.link_ch_m, geometry.link_he_m
    phi = np.arcsin(np.clip((geometry.fork_eg_m - pz) / b, -1.0, 1.0))
    che = geometry.anchor_c_angle_rad - phi
    return np.sqrt(a * a + b * b - 2.0 * a * b * np.cos(che))


def dpz_dlength(length_m: ArrayLike, geometry: RobotGeometry = GEOMETRY) -> np.ndarray:
    """dP_z/dL (dimensionless): how far the wheel centre drops per metre of cylinder extension."""
    L = np.asarray(length_m, dtype=float)
    a = geometry.link_ch_m
    phi = link_angle(L, geometry, check=False)
    che = geometry.anchor_c_angle_rad - phi
    # d(CHE)/dL = L / (a b sin CHE); dP_z/dphi = -b cos(phi); dphi = -d(CHE)
    return L * np.cos(phi) / (a * np.maximum(np.sin(che), 1e-9))


# --------------------------------------------------------------------------------------------------
# wheel centres in the body frame, eqs. (5)-(6)
# --------------------------------------------------------------------------------------------------
def wheel_centres_body(
    length_m: ArrayLike, theta_rad: ArrayLike, geometry: RobotGeometry = GEOMETRY, *, check: bool = True
) -> np.ndarray:
    """Body-frame wheel centres w_i(L_i, theta_i), shape ``(..., 4, 3)`` (eqs. 5-6).

    Right front, as printed: ``[x + P_x cos(theta), y - P_x sin(theta), z - P_z]``; the others mirror it
    (the robot is symmetric front-back and left-right, section 2.1), so theta > 0 swings every arm outward.
    """
    L = np.asarray(length_m, dtype=float)
    th = check_arm_angles(theta_rad, geometry) if check else np.asarray(theta_rad, dtype=float)
    px, pz = leg_position(L, geometry, check=check)
    origin = geometry.leg_origins_m
    out = np.empty(np.broadcast_shapes(px.shape, th.shape) + (3,))
    out[..., 0] = origin[:, 0] + LEG_SIGN_X * px * np.cos(th)
    out[..., 1] = origin[:, 1] + LEG_SIGN_Y * px * np.sin(th)
    out[..., 2] = origin[:, 2] - pz
    return out


# --------------------------------------------------------------------------------------------------
# body pose and the forward model F, eqs. (7)-(11)
# --------------------------------------------------------------------------------------------------
def rotation_zyx(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> np.ndarray:
    """Body-to-world rotation ``Rz(yaw) Ry(pitch) Rx(roll)``, shape ``(..., 3, 3)`` (eq. 7, Z-Y-X order)."""
    r, p, y = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (roll_rad, pitch_rad, yaw_rad)))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty(r.shape + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def euler_zyx(rotation: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) from a body-to-world rotation, shape ``(..., 3)`` (eqs. 17-19, with atan2)."""
    R = np.asarray(rotation, dtype=float)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arctan2(-R[..., 2, 0], np.hypot(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def forward_model(
    length_m: ArrayLike,
    theta_rad: ArrayLike,
    attitude_rad: ArrayLike,
    position_m: ArrayLike,
    geometry: RobotGeometry = GEOMETRY,
) -> np.ndarray:
    """World wheel centres W_i = F_i(L, theta, R, P, Y, X, Y*, Z), shape ``(..., 4, 3)`` (eqs. 8-11).

    ``attitude_rad`` is ``(..., 3)`` roll, pitch, yaw; ``position_m`` is ``(..., 3)`` the body origin T1.
    """
    att = _finite("attitude", attitude_rad)
    pos = _finite("position", position_m)
    w = wheel_centres_body(length_m, theta_rad, geometry)
    R = rotation_zyx(att[..., 0], att[..., 1], att[..., 2])
    # eq. (10): W = T2 w, with T2 = [[R, T1], [0, 1]]
    return np.einsum("...ij,...kj->...ki", R, w) + pos[..., None, :]


# --------------------------------------------------------------------------------------------------
# the attitude function G, eqs. (12)-(20)
# --------------------------------------------------------------------------------------------------
def kabsch(body_points: np.ndarray, world_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best rigid transform ``world = R @ body + T`` by SVD (eqs. 12-15), batched over leading axes.

    The paper writes B = R A + T with A the world points; we fit the body-to-world direction directly so
    that R is the body's attitude (eq. 7) rather than its inverse. The reflection guard
    ``d = sign(det(V U^T))`` (missing from eq. 14) keeps R a proper rotation for degenerate point sets.
    """
    A = np.asarray(body_points, dtype=float)
    B = np.asarray(world_points, dtype=float)
    n = A.shape[-2]
    ca = A.sum(axis=-2, keepdims=True) / n
    cb = B.sum(axis=-2, keepdims=True) / n
    H = np.swapaxes(A - ca, -1, -2) @ (B - cb)  # eq. (13): sum (a - ca)(b - cb)^T
    U, _, Vt = np.linalg.svd(H)
    R = np.swapaxes(U @ Vt, -1, -2)  # eq. (14): R = V U^T
    # reflection guard: R = V diag(1, 1, d) U^T = V U^T - (1 - d) v3 u3^T, d = sign(det(V U^T))
    d = np.sign(np.linalg.det(R))
    fix = (1.0 - np.where(d == 0, 1.0, d))[..., None, None]
    R = R - fix * (Vt[..., 2, :, None] * U[..., None, :, 2])
    T = cb[..., 0, :] - np.einsum("...ij,...j->...i", R, ca[..., 0, :])  # eq. (15)
    return R, T


def attitude(
    length_m: ArrayLike,
    theta_rad: ArrayLike,
    world_wheel_centres_m: np.ndarray,
    geometry: RobotGeometry = GEOMETRY,
    *,
    check: bool = True,
) -> np.ndarray:
    """The attitude function G: (roll, pitch, yaw) in rad, shape ``(..., 3)`` (eq. 20)."""
    W = _finite("wheel centres", world_wheel_centres_m) if check else np.asarray(world_wheel_centres_m, float)
    if W.shape[-2:] != (4, 3):
        raise ValueError(f"wheel centres must have shape (..., 4, 3); got {W.shape}")
    w = wheel_centres_body(length_m, theta_rad, geometry, check=check)
    return attitude_from_points(w, W)


def attitude_on_level_ground(length_m: ArrayLike, theta_rad: ArrayLike, geometry: RobotGeometry = GEOMETRY
                             ) -> tuple[float, float]:
    """(roll, pitch) in rad of the body over four wheels standing on one level plane: the attitude model from the
    cylinder lengths and arm angles alone (the least-squares plane through the body-frame wheel centres, whose
    normal is the world's vertical). A second estimate of the attitude, independent of the attitude sensor (its
    bias does not reach it), exact on level ground; on a slope it reads the body against the ground."""
    w = wheel_centres_body(length_m, theta_rad, geometry, check=False)
    _, _, vt = np.linalg.svd(w - w.mean(axis=0))
    n = vt[-1] if vt[-1][2] > 0 else -vt[-1]  # the plane's normal, toward the body: R^T e_z
    return float(math.atan2(n[1], n[2])), float(-math.asin(max(-1.0, min(1.0, n[0]))))


def attitude_from_points(body_points_m: np.ndarray, world_points_m: np.ndarray) -> np.ndarray:
    """G's last step: (roll, pitch, yaw) of the Kabsch fit of body-frame onto world wheel centres.

    A single pose (shape ``(n, 3)``) goes to the compiled :func:`wheelleg_env.hotpath.kabsch_attitude` (it runs
    every control step); batches to :func:`kabsch`, the numpy form the tests hold it to.
    """
    A = np.asarray(body_points_m, dtype=float)
    B = np.asarray(world_points_m, dtype=float)
    if A.ndim == 2 and B.ndim == 2:
        out = np.empty(3)
        hotpath.kabsch_attitude(np.ascontiguousarray(A), np.ascontiguousarray(B), out)
        return out
    R, _ = kabsch(A, B)
    return euler_zyx(R)


# --------------------------------------------------------------------------------------------------
# the leveling inverse: leg lengths that level the body over fixed wheel centres
# --------------------------------------------------------------------------------------------------
def wheel_heights_level_frame(
    length_m: ArrayLike,
    theta_rad: ArrayLike,
    roll_rad: ArrayLike,
    pitch_rad: ArrayLike,
    geometry: RobotGeometry = GEOMETRY,
    *,
    check: bool = True,
) -> np.ndarray:
    """Height of each wheel centre above the body origin in a gravity-aligned frame, shape ``(..., 4)``.

    This is what the paper's leveling step holds fixed (section 3.2): the measured attitude and the
    body-frame wheel centres give where the wheels are, whatever the legs do next. Yaw does not change heights.
    """
    w = wheel_centres_body(length_m, theta_rad, geometry, check=check)
    return heights_level_frame(w, roll_rad, pitch_rad)


def heights_level_frame(body_points_m: np.ndarray, roll_rad: ArrayLike, pitch_rad: ArrayLike) -> np.ndarray:
    """Heights of body-frame points above the body origin in the gravity-aligned frame, shape ``(..., n)``.

    The third row of ``Rz Ry Rx`` is ``[-sin P, cos P sin R, cos P cos R]``; yaw does not enter.
    """
    w = np.asarray(body_points_m, dtype=float)
    r = np.asarray(roll_rad, dtype=float)[..., None]
    p = np.asarray(pitch_rad, dtype=float)[..., None]
    cp = np.cos(p)
    return -np.sin(p) * w[..., 0] + cp * np.sin(r) * w[..., 1] + cp * np.cos(r) * w[..., 2]


def level_pz(
    wheel_heights_m: ArrayLike, rise_m: ArrayLike = 0.0, geometry: RobotGeometry = GEOMETRY
) -> np.ndarray:
    """P_z per leg (m, positive down, unchecked) that puts the level body over wheel centres at these heights.

    With the body level, a wheel centre sits at ``O1_z - P_z`` above the body origin; ``rise_m`` is the free
    body-height change (positive up), the one freedom left once roll and pitch are fixed at zero.
    """
    h = np.asarray(wheel_heights_m, dtype=float)
    return geometry.leg_origin_z_m - h + np.asarray(rise_m, dtype=float)[..., None]
