"""The per-control-step arithmetic, compiled with numba: sensing, the observation, the attitude model G, reward.

A control step of ``WheelLeg-Course-v0`` is ten physics steps; the same step's arithmetic written as numpy calls
on 4-element arrays cost half as much again as the physics (each numpy call has a fixed cost of about a
microsecond; ``wheelleg bench`` measures what is left: ``docs/benchmark/bench.json``). These kernels do the same arithmetic as the readable numpy reference in :mod:`wheelleg_env.kinematics` and
:mod:`wheelleg_env.sensors` in one compiled call, and ``tests/test_hotpath.py`` holds the two to 1e-12.

They are the one code path: :class:`wheelleg_env.sensors.ObservationBuilder` (the CAN runner's observation)
and the environments both call :func:`observe`; :func:`wheelleg_env.sensors.read_mujoco` and the
environments both call :func:`sense_mujoco`.

Layouts (all float64 unless said):

* ``raw`` (:data:`RAW_SIZE` = 21): one :class:`~wheelleg_env.sensors.SensorFrame` in field order: roll, pitch,
  roll rate, pitch rate, cylinder lengths (4), cylinder speeds (4), arm angles (4), wheel loads (4), forward
  speed.
* ``gp`` (:func:`geometry_params`): linkage and limits, see :data:`GP_FIELDS`.
* ``sidx`` (int64, :func:`wheelleg_env.model.RobotIndex.hot_sensor_index`): sensordata addresses, see there.
* ``out`` (:data:`OUT_SIZE`): one step's results, named by the ``OUT_*`` slices below.

Compiled with ``cache=True`` (the first use on a new machine compiles, a few seconds; later ones load the cache)
and without ``fastmath``, so the floating-point operations happen in the order written.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from wheelleg_env.geometry import LEG_SIGN_X, LEG_SIGN_Y, RobotGeometry

_JIT = {"cache": True, "nogil": True}

RAW_SIZE = 21
#: raw-vector offsets (a 4-value field starts at its offset, legs rf, lf, lr, rr)
RAW_ROLL, RAW_PITCH, RAW_ROLL_RATE, RAW_PITCH_RATE = 0, 1, 2, 3
RAW_LENGTH, RAW_SPEED, RAW_ARM, RAW_FORCE, RAW_FORWARD = 4, 8, 12, 16, 20

#: observation offsets (``wheelleg_env.sensors.OBS_LAYOUT``, held equal by ``tests/test_hotpath.py``): the raw
#: readings roll .. wheel loads (the first ``OBS_RAW_COPIED`` values, as in ``raw``), then the derived signals
OBS_RAW_COPIED = RAW_FORCE + 4
OBS_VIRTUAL_LEG, OBS_AIRBORNE, OBS_COM_HEIGHT, OBS_FORWARD = 20, 24, 28, 29
OBS_SIZE = 30

#: ``sidx`` offsets (:attr:`wheelleg_env.model.RobotIndex.hot_sensor_index`): IMU quaternion, gyro, forward
#: velocity, then per leg the cylinder lengths, speeds, arm angles, wheel contact forces and wheel centres, then
#: the body's contact sensor
SIDX_QUAT, SIDX_GYRO, SIDX_FORWARD = 0, 1, 2
SIDX_LENGTH, SIDX_SPEED, SIDX_ARM, SIDX_CONTACT, SIDX_WHEEL_POS = 3, 7, 11, 15, 19
SIDX_BASE_CONTACT = 23
SIDX_SIZE = 24

#: ``xmat_base`` (the body's rotation matrix, 9 values row-major): the body z axis is its third column, the
#: entries at this offset and 3 and 6 after it
XMAT_BODY_Z = 2

#: geometry-parameter vector, in order
GP_FIELDS = (
    "link_ch_m",
    "link_he_m",
    "anchor_c_angle_rad",
    "arm_length_ah_m",
    "fork_eg_m",
    "cylinder_min_m",
    "cylinder_max_m",
    "arm_range_rad",
    "wheel_radius_m",
    "force_threshold_n",
    "airborne_time_limit_s",
)
#: ``gp`` offsets: the scalars of :data:`GP_FIELDS`, then the leg origins (4 x 3, leg-major) and leg signs x, y
(
    GP_LINK_CH,
    GP_LINK_HE,
    GP_ANCHOR_C,
    GP_ARM_AH,
    GP_FORK_EG,
    GP_CYLINDER_MIN,
    GP_CYLINDER_MAX,
    GP_ARM_RANGE,
    GP_WHEEL_RADIUS,
    GP_FORCE_THRESHOLD,
    GP_AIRBORNE_LIMIT,
) = range(len(GP_FIELDS))
GP_LEG_ORIGIN = len(GP_FIELDS)
GP_SIGN_X = GP_LEG_ORIGIN + 12
GP_SIGN_Y = GP_SIGN_X + 4
_GP_SIZE = GP_SIGN_Y + 4

#: ``reward_params`` offsets (:func:`reward_params`): the five term weights in :data:`REWARD_TERMS` order, then
#: the level term's scale squared (rad^2), the CoM danger height (m), the CoM term's scale (m), the tip-over
#: angle (rad)
RP_LEVEL, RP_TILT, RP_VIRTUAL_LEG, RP_COM_HEIGHT, RP_ACTION_RATE = 0, 1, 2, 3, 4
RP_LEVEL_SCALE2, RP_COM_DANGER, RP_COM_SCALE, RP_TIP_OVER = 5, 6, 7, 8
RP_SIZE = 9

#: ``out`` vector: offsets of its fields (``OUT_AT_*``, what the kernels index by), their slices (``OUT_*``)
OUT_AT_TRUE_ATTITUDE, OUT_AT_ATTITUDE_MODEL, OUT_AT_WHEEL_FORCE, OUT_AT_VIRTUAL_LEG, OUT_AT_AIRBORNE = 0, 3, 6, 10, 14
OUT_AT_REWARD_TERMS = 19
OUT_TRUE_ATTITUDE = slice(OUT_AT_TRUE_ATTITUDE, OUT_AT_TRUE_ATTITUDE + 3)  # roll, pitch, yaw
OUT_ATTITUDE_MODEL = slice(OUT_AT_ATTITUDE_MODEL, OUT_AT_ATTITUDE_MODEL + 3)
OUT_WHEEL_FORCE = slice(OUT_AT_WHEEL_FORCE, OUT_AT_WHEEL_FORCE + 4)
OUT_VIRTUAL_LEG = slice(OUT_AT_VIRTUAL_LEG, OUT_AT_VIRTUAL_LEG + 4)
OUT_AIRBORNE = slice(OUT_AT_AIRBORNE, OUT_AT_AIRBORNE + 4)
OUT_COM_HEIGHT = 18
OUT_REWARD_TERMS = slice(OUT_AT_REWARD_TERMS, OUT_AT_REWARD_TERMS + 5)  # level, tilt, virtual_leg, com_height, action_rate
OUT_REWARD = 24
OUT_TERMINATION = 25  # 0 running, 1 tip-over, 2 body strike
OUT_FORWARD_SPEED = 26
OUT_SIZE = 27

REWARD_TERMS = ("level", "tilt", "virtual_leg", "com_height", "action_rate")
TERMINATION_REASONS = ("", "tip_over", "body_strike")


def geometry_params(geometry: RobotGeometry, force_threshold_n: float, airborne_time_limit_s: float) -> np.ndarray:
    """The ``gp`` vector the kernels read: the linkage, limits, leg origins and signs of one robot."""
    values = [getattr(geometry, name) for name in GP_FIELDS[:-2]] + [force_threshold_n, airborne_time_limit_s]
    gp = np.concatenate([np.asarray(values, float), geometry.leg_origins_m.ravel(), LEG_SIGN_X, LEG_SIGN_Y])
    assert gp.shape == (_GP_SIZE,)
    return gp


def reward_params(
    level_weight: float,
    tilt_weight: float,
    virtual_leg_weight: float,
    com_height_weight: float,
    action_rate_weight: float,
    level_scale_rad: float,
    com_height_danger_m: float,
    com_height_scale_m: float,
    tip_over_rad: float,
) -> np.ndarray:
    """The ``reward_params`` vector :func:`env_outputs` and :func:`reward` read (``RP_*`` layout)."""
    rp = np.empty(RP_SIZE)
    rp[RP_LEVEL], rp[RP_TILT], rp[RP_VIRTUAL_LEG] = level_weight, tilt_weight, virtual_leg_weight
    rp[RP_COM_HEIGHT], rp[RP_ACTION_RATE] = com_height_weight, action_rate_weight
    rp[RP_LEVEL_SCALE2] = level_scale_rad**2
    rp[RP_COM_DANGER], rp[RP_COM_SCALE], rp[RP_TIP_OVER] = com_height_danger_m, com_height_scale_m, tip_over_rad
    return rp


# --------------------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------------------
@numba.njit(**_JIT)
def wheel_centres(raw, gp, centres):  # pragma: no cover - compiled
    """Body-frame wheel centres (4, 3) from the sensed lengths and arm angles, clipped to their ranges
    (eqs. 1-6; :func:`wheelleg_env.kinematics.wheel_centres_body`)."""
    a, b, anchor, ah, eg = gp[GP_LINK_CH], gp[GP_LINK_HE], gp[GP_ANCHOR_C], gp[GP_ARM_AH], gp[GP_FORK_EG]
    lo, hi, arm = gp[GP_CYLINDER_MIN], gp[GP_CYLINDER_MAX], gp[GP_ARM_RANGE]
    for i in range(4):
        L = min(max(raw[RAW_LENGTH + i], lo), hi)
        th = min(max(raw[RAW_ARM + i], -arm), arm)
        cos_che = min(max((a * a + b * b - L * L) / (2.0 * a * b), -1.0), 1.0)
        phi = anchor - math.acos(cos_che)
        px = ah + b * math.cos(phi)
        pz = eg - b * math.sin(phi)
        o = GP_LEG_ORIGIN + 3 * i
        centres[i, 0] = gp[o] + gp[GP_SIGN_X + i] * px * math.cos(th)
        centres[i, 1] = gp[o + 1] + gp[GP_SIGN_Y + i] * px * math.sin(th)
        centres[i, 2] = gp[o + 2] - pz


@numba.njit(**_JIT)
def observe(raw, airborne, gp, dt, obs, centres):  # pragma: no cover - compiled
    """The observation (30 values, :data:`wheelleg_env.sensors.OBSERVATION_FIELDS` order) from one raw frame.

    Advances the virtual-leg detector (``airborne``: per-wheel airborne time, updated in place) by ``dt``,
    writes the body-frame wheel centres into ``centres`` and returns the centre-of-mass height.
    """
    threshold, limit = gp[GP_FORCE_THRESHOLD], gp[GP_AIRBORNE_LIMIT]
    wheel_centres(raw, gp, centres)
    roll, pitch = raw[RAW_ROLL], raw[RAW_PITCH]
    cp = math.cos(pitch)
    s0, s1, s2 = -math.sin(pitch), cp * math.sin(roll), cp * math.cos(roll)
    h = 0.0
    for i in range(4):  # heights in the gravity-aligned frame (kinematics.heights_level_frame)
        h += s0 * centres[i, 0] + s1 * centres[i, 1] + s2 * centres[i, 2]
    com = gp[GP_WHEEL_RADIUS] - h / 4.0
    for k in range(OBS_RAW_COPIED):  # roll .. wheel loads: the raw readings
        obs[k] = raw[k]
    for i in range(4):
        t = airborne[i] + dt if raw[RAW_FORCE + i] < threshold else 0.0
        airborne[i] = t
        obs[OBS_VIRTUAL_LEG + i] = 1.0 if t > limit else 0.0
        obs[OBS_AIRBORNE + i] = t
    obs[OBS_COM_HEIGHT] = com
    obs[OBS_FORWARD] = raw[RAW_FORWARD]
    return com


@numba.njit(**_JIT)
def quat_to_euler(w, x, y, z):  # pragma: no cover - compiled
    """(roll, pitch, yaw), Z-Y-X, of a unit quaternion (as :func:`wheelleg_env.sensors.quat_to_euler_zyx`)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@numba.njit(**_JIT)
def sense_mujoco(sd, xmat_base, sidx, raw):  # pragma: no cover - compiled
    """Fill ``raw`` from MuJoCo's sensordata; returns the IMU's (roll, pitch, yaw).

    ``xmat_base`` is the body's rotation matrix (9 values, row-major): the load cells measure along the fork,
    the body's z axis, and the contact sensors report the force on the tyre in the world frame. A load cell
    measures compression only: the reading is the tyre's contact force projected on the fork's axis (up),
    clipped at 0 (a contact force with a component along the fork pulling the wheel down, e.g. friction on a
    pothole's rim, cannot show as a negative load).
    """
    q = sidx[SIDX_QUAT]
    roll, pitch, yaw = quat_to_euler(sd[q], sd[q + 1], sd[q + 2], sd[q + 3])
    g = sidx[SIDX_GYRO]
    p, qr, r = sd[g], sd[g + 1], sd[g + 2]
    sr, cr = math.sin(roll), math.cos(roll)
    tp = math.tan(max(-1.5, min(1.5, pitch)))
    raw[RAW_ROLL] = roll
    raw[RAW_PITCH] = pitch
    raw[RAW_ROLL_RATE] = p + (qr * sr + r * cr) * tp  # Euler-angle rates from body rates
    raw[RAW_PITCH_RATE] = qr * cr - r * sr
    bx, by, bz = xmat_base[XMAT_BODY_Z], xmat_base[XMAT_BODY_Z + 3], xmat_base[XMAT_BODY_Z + 6]
    for i in range(4):
        raw[RAW_LENGTH + i] = sd[sidx[SIDX_LENGTH + i]]
        raw[RAW_SPEED + i] = sd[sidx[SIDX_SPEED + i]]
        raw[RAW_ARM + i] = sd[sidx[SIDX_ARM + i]]
        f = sidx[SIDX_CONTACT + i]
        # a load cell along the fork reads compression only: a force pulling the tyre away reads 0
        raw[RAW_FORCE + i] = max(0.0, -(sd[f] * bx + sd[f + 1] * by + sd[f + 2] * bz))
    raw[RAW_FORWARD] = sd[sidx[SIDX_FORWARD]]
    return roll, pitch, yaw


@numba.njit(**_JIT)
def _centroid(P):  # pragma: no cover - compiled
    """The mean (x, y, z) of points ``P`` (n, 3)."""
    n = P.shape[0]
    c0 = c1 = c2 = 0.0
    for i in range(n):
        c0 += P[i, 0]
        c1 += P[i, 1]
        c2 += P[i, 2]
    return c0 / n, c1 / n, c2 / n


@numba.njit(**_JIT)
def _cross_covariance(A, B, ca, cb):  # pragma: no cover - compiled
    """The cross-covariance sum (a - ca)(b - cb)^T of ``A`` and ``B`` (n, 3) about their centroids ``ca``, ``cb``
    (eq. 13), as its entries (sxx, sxy, sxz, syx, syy, syz, szx, szy, szz)."""
    sxx = sxy = sxz = syx = syy = syz = szx = szy = szz = 0.0
    for i in range(A.shape[0]):
        ax, ay, az = A[i, 0] - ca[0], A[i, 1] - ca[1], A[i, 2] - ca[2]
        bx, by, bz = B[i, 0] - cb[0], B[i, 1] - cb[1], B[i, 2] - cb[2]
        sxx += ax * bx
        sxy += ax * by
        sxz += ax * bz
        syx += ay * bx
        syy += ay * by
        syz += ay * bz
        szx += az * bx
        szy += az * by
        szz += az * bz
    return sxx, sxy, sxz, syx, syy, syz, szx, szy, szz


@numba.njit(**_JIT)
def _horn_matrix(s):  # pragma: no cover - compiled
    """Horn's symmetric 4 x 4 matrix of the cross-covariance entries ``s`` (:func:`_cross_covariance`): the
    eigenvector of its largest eigenvalue is the best rotation's unit quaternion (w, x, y, z)."""
    sxx, sxy, sxz, syx, syy, syz, szx, szy, szz = s
    N = np.empty((4, 4))
    N[0, 0], N[0, 1], N[0, 2], N[0, 3] = sxx + syy + szz, syz - szy, szx - sxz, sxy - syx
    N[1, 1], N[1, 2], N[1, 3] = sxx - syy - szz, sxy + syx, szx + sxz
    N[2, 2], N[2, 3] = -sxx + syy - szz, syz + szy
    N[3, 3] = -sxx - syy + szz
    for i in range(4):
        for j in range(i):
            N[i, j] = N[j, i]
    return N


@numba.njit(**_JIT)
def _jacobi_eigenvectors(N):  # pragma: no cover - compiled
    """The eigenvectors (columns) of the symmetric 4 x 4 ``N`` by cyclic Jacobi sweeps; ``N`` is diagonalised in
    place, its diagonal the eigenvalues in the columns' order."""
    V = np.eye(4)
    scale = 0.0
    for i in range(4):
        for j in range(4):
            scale += N[i, j] * N[i, j]
    for _sweep in range(30):  # cyclic Jacobi: converges quadratically, a handful of sweeps in practice
        off = 0.0
        for p in range(3):
            for q in range(p + 1, 4):
                off += N[p, q] * N[p, q]
        if off <= 1e-32 * scale:
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = N[p, q]
                if apq == 0.0:
                    continue
                theta = (N[q, q] - N[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(4):  # N <- J^T N J
                    akp, akq = N[k, p], N[k, q]
                    N[k, p] = c * akp - sn * akq
                    N[k, q] = sn * akp + c * akq
                for k in range(4):
                    apk, aqk = N[p, k], N[q, k]
                    N[p, k] = c * apk - sn * aqk
                    N[q, k] = sn * apk + c * aqk
                for k in range(4):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - sn * vkq
                    V[k, q] = sn * vkp + c * vkq
    return V


@numba.njit(**_JIT)
def _quaternion_attitude(w, x, y, z, out):  # pragma: no cover - compiled
    """(roll, pitch, yaw) of the rotation of quaternion (w, x, y, z), normalised here, into ``out``."""
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    # the rotation matrix's third row and first column, as the SVD path reads them (eqs. 17-19)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r10 = 2.0 * (x * y + w * z)
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    out[0] = math.atan2(r21, r22)
    out[1] = math.atan2(-r20, math.hypot(r21, r22))
    out[2] = math.atan2(r10, r00)


@numba.njit(**_JIT)
def kabsch_attitude(A, B, out):  # pragma: no cover - compiled
    """(roll, pitch, yaw) of the least-squares rigid fit of body points ``A`` (n, 3) onto world points ``B``
    into ``out`` (eqs. 12-20; :func:`wheelleg_env.kinematics.attitude_from_points`).

    The same optimum as the paper's SVD fit with the reflection guard, the best *proper* rotation, found by
    Horn's closed form (1987): the unit quaternion is the eigenvector of the largest eigenvalue of a symmetric
    4 x 4 matrix built from the cross-covariance, here by cyclic Jacobi sweeps (no LAPACK call, no allocation
    on the heap beyond two small arrays). ``tests/test_hotpath.py`` holds it to the numpy SVD fit.
    """
    N = _horn_matrix(_cross_covariance(A, B, _centroid(A), _centroid(B)))
    V = _jacobi_eigenvectors(N)
    best = 0
    for i in range(1, 4):
        if N[i, i] > N[best, best]:
            best = i
    _quaternion_attitude(V[0, best], V[1, best], V[2, best], V[3, best], out)


@numba.njit(**_JIT)
def reward(roll, pitch, obs, com, action, prev_action, rp, out):  # pragma: no cover - compiled
    """The reward terms (:data:`REWARD_TERMS` order) into ``out[OUT_REWARD_TERMS]``, their sum into
    ``out[OUT_REWARD]``, and the termination (tip-over past ``rp[RP_TIP_OVER]``) into ``out[OUT_TERMINATION]``.

    The compiled form of :func:`wheelleg_env.envs.base.reward_terms` (the readable one, which
    ``tests/test_hotpath.py`` holds this to). ``obs`` is the step's observation (its virtual-leg flags count).
    """
    n_virtual = 0.0
    for i in range(4):
        n_virtual += obs[OBS_VIRTUAL_LEG + i]
    tilt2 = roll * roll + pitch * pitch
    da2 = 0.0
    for i in range(4):
        da = action[i] - prev_action[i]
        da2 += da * da
    t = OUT_AT_REWARD_TERMS
    out[t] = rp[RP_LEVEL] * math.exp(-tilt2 / rp[RP_LEVEL_SCALE2])
    out[t + 1] = -rp[RP_TILT] * math.degrees(math.sqrt(tilt2))
    out[t + 2] = -rp[RP_VIRTUAL_LEG] * n_virtual
    out[t + 3] = -rp[RP_COM_HEIGHT] * max(0.0, com - rp[RP_COM_DANGER]) / rp[RP_COM_SCALE]
    out[t + 4] = -rp[RP_ACTION_RATE] * da2
    out[OUT_REWARD] = out[t] + out[t + 1] + out[t + 2] + out[t + 3] + out[t + 4]
    tip = rp[RP_TIP_OVER]
    out[OUT_TERMINATION] = 1.0 if abs(roll) > tip or abs(pitch) > tip else 0.0


@numba.njit(**_JIT)
def env_outputs(
    sd, xmat_base, sidx, noise, airborne, gp, dt, action, prev_action, rp, raw, centres, obs64, obs32, out
):  # pragma: no cover - compiled
    """Everything an env step returns after the physics: observation, attitudes, reward terms, termination.

    ``noise`` (21, added to the raw frame: domain randomisation's sensor noise, zeros without it); ``rp``: the
    reward parameters (:func:`reward_params`). The true attitude is the IMU's without noise.
    """
    roll, pitch, yaw = sense_mujoco(sd, xmat_base, sidx, raw)
    for k in range(RAW_SIZE):
        raw[k] += noise[k]
    com = observe(raw, airborne, gp, dt, obs64, centres)
    for k in range(obs64.shape[0]):
        obs32[k] = obs64[k]
    a = OUT_AT_TRUE_ATTITUDE
    out[a], out[a + 1], out[a + 2] = roll, pitch, yaw
    W = np.empty((4, 3))
    for i in range(4):
        w = sidx[SIDX_WHEEL_POS + i]
        for j in range(3):
            W[i, j] = sd[w + j]
    kabsch_attitude(centres, W, out[OUT_AT_ATTITUDE_MODEL : OUT_AT_ATTITUDE_MODEL + 3])
    for i in range(4):
        out[OUT_AT_WHEEL_FORCE + i] = raw[RAW_FORCE + i]
        out[OUT_AT_VIRTUAL_LEG + i] = obs64[OBS_VIRTUAL_LEG + i]
        out[OUT_AT_AIRBORNE + i] = obs64[OBS_AIRBORNE + i]
    out[OUT_COM_HEIGHT] = com
    reward(roll, pitch, obs64, com, action, prev_action, rp, out)
    if out[OUT_TERMINATION] == 0.0 and sd[sidx[SIDX_BASE_CONTACT]] > 0.0:
        out[OUT_TERMINATION] = 2.0
    out[OUT_FORWARD_SPEED] = raw[RAW_FORWARD]


@numba.njit(**_JIT)
def clip_action(action, clipped):  # pragma: no cover - compiled
    """Clip a 4-action into [-1, 1]; False if any entry is not finite."""
    for i in range(4):
        a = action[i]
        if not math.isfinite(a):
            return False
        clipped[i] = min(max(a, -1.0), 1.0)
    return True


@numba.njit(**_JIT)
def apply_action(action, lag_alpha, lag_state, speed_limit, ctrl_cylinder, clipped):  # pragma: no cover
    """Clip the action into ``clipped`` and write the cylinder speed commands (m/s) into ``ctrl_cylinder``.

    With ``lag_alpha < 1`` (domain randomisation's cylinder lag) the command is the first-order lagged action,
    ``lag_state += lag_alpha * (action - lag_state)``. Returns False, writing nothing, if an entry is not finite.
    """
    if not clip_action(action, clipped):
        return False
    for i in range(4):
        cmd = clipped[i]
        if lag_alpha < 1.0:
            lag_state[i] += lag_alpha * (cmd - lag_state[i])
            cmd = lag_state[i]
        ctrl_cylinder[i] = cmd * speed_limit
    return True


@numba.njit(**_JIT)
def course_drive(ctrl_wheel, ctrl_steer, ctrl_swing, sign_x, speed, yaw, y, speed_ref, wheel_radius):  # pragma: no cover
    """The course env's driver: wheel speed servo with speed feedback, four-wheel steering on yaw and y.

    ``speed`` is the sensed forward speed (m/s), ``yaw`` the IMU's (rad), ``y`` the lateral offset (m).
    """
    omega = (speed_ref + 0.5 * (speed_ref - speed)) / wheel_radius
    delta = min(0.2, max(-0.2, -1.0 * yaw - 0.5 * y))
    for i in range(4):
        ctrl_wheel[i] = sign_x[i] * omega
        ctrl_steer[i] = sign_x[i] * delta
        ctrl_swing[i] = 0.0
