"""One control step's leveling problem (section 3.2): four cylinder adjustments -> three objectives.

Objectives (all minimised; :mod:`wheelleg.baselines.nsga2` explains each): ``|pitch' - pitch*|`` and ``|roll' - roll*|``
(rad), the body attitude the adjustments give (:mod:`wheelleg.baselines.attitude_prediction`) against the period's
target, and the ground-force balance ``|t(dL) - t*| + rise_weight * |rise(dL)|`` (m). :func:`select_compromise`
picks the one solution of a final population.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from wheelleg.baselines.attitude_prediction import attitude_jacobian, predicted_attitude
from wheelleg.baselines.base import DIAGONAL_SIGN, TWIST_STIFFNESS_N_M
from wheelleg_env import kinematics
from wheelleg_env.robot import RobotSpec

#: How the objectives evaluate the attitude: G linearised in dL (``"jacobian"``) or G itself (``"kabsch"``).
AttitudeModel = Literal["jacobian", "kabsch"]
PREDICTORS: tuple[str, ...] = ("jacobian", "kabsch")


@dataclass(frozen=True)
class LevelingWeights:
    """The objectives' parameters: the ground-force target and the scales of the compromise selection."""

    twist_gain: float = 0.5
    """Fraction of the measured diagonal load difference the twist target removes."""
    twist_stiffness_n_m: float = TWIST_STIFFNESS_N_M
    """Diagonal load per m of P_z twist (N/m)."""
    twist_deadband_n: float = 100.0
    """Diagonal load differences below this (N) ask for no twist."""
    rise_weight: float = 0.1
    """Weight of the body heave in the support objective (picks the least motion among equal adjustments)."""
    angle_scale_rad: float = math.radians(1.0)
    """Tilt scale of the compromise selection."""
    support_scale_m: float = 0.002
    """Support-objective scale of the compromise selection."""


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
    weights: LevelingWeights = LevelingWeights()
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
        weights: LevelingWeights = LevelingWeights(),
        predictor: AttitudeModel = "jacobian",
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
        w = weights
        twist = 0.0 if abs(diag_n) <= w.twist_deadband_n else -w.twist_gain * diag_n / w.twist_stiffness_n_m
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
            weights=weights,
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
        F[:, 2] = np.abs(twist - self.twist_target_m) + self.weights.rise_weight * np.abs(rise)
        return F

    def compromise_score(self, F: np.ndarray) -> np.ndarray:
        """Scaled distance of each objective vector (n, 3) to the ideal point (0, 0, 0): the selection rule."""
        return np.hypot(F[:, 0], F[:, 1]) / self.weights.angle_scale_rad + F[:, 2] / self.weights.support_scale_m


def select_compromise(problem: LevelingProblem, X: np.ndarray, F: np.ndarray, rank: np.ndarray) -> int:
    """Index of the chosen solution: the front member nearest the ideal point in scaled objectives."""
    score = problem.compromise_score(F)
    score = np.where(rank == 0, score, np.inf)
    return int(np.argmin(score))
