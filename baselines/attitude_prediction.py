"""The attitude the body will have after given cylinder adjustments, over wheel heights held fixed (section 3.2).

"The wheel-centre positions are the same before and after leveling": the heights of the wheel centres stay
where the measured state puts them, and the paper's attitude function G (eq. 20, the Kabsch fit of eqs. 12-19,
:func:`wheelleg_env.kinematics.attitude_from_points`) gives the attitude of the new legs over them.
:func:`predicted_attitude` solves that fixed point (the wheels' horizontal positions depend on the attitude
sought); :func:`attitude_jacobian` is its derivative in the adjustments, which the leveling problem
(:mod:`wheelleg.baselines.leveling`) linearises around.
"""

from __future__ import annotations

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry

#: Fixed-point passes of :func:`predicted_attitude` (each shrinks the error of the horizontal guess 3-10x;
#: eight leave < 1e-4 deg over one period's adjustments at 20 deg pitch).
PREDICT_ITERATIONS: int = 8

#: Central-difference step (m of cylinder length) for the Jacobian of the attitude function.
JACOBIAN_STEP_M: float = 1e-4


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
