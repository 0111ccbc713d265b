"""The controller a deployment runs: any ``Predictor`` that the caller builds and hands in, checked against the bus.

Deployment imports nothing from evaluation or training: ``wheelleg deploy`` builds the predictor from its
``--controller`` spec with the controllers' own resolver (``make_predictor``: the baselines by name, ONNX
policies, SB3 zips behind ``--allow-pickle``, each with its observation filters) and hands it to the runner.

Every controller answers ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action,
state)`` on the bus's 30 observations (:data:`wheelleg_env.sensors.OBSERVATION_FIELDS` order). A learned
policy with observation history runs its filters inside its loader, so it too takes the 30 robot observations.
:func:`check_controller` refuses one whose observation or action space does not match the bus.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import ObservationBuilder, SensorFrame, static_wheel_load_n

ACTION_SIZE = 4


def nominal_observation(robot: RobotSpec) -> np.ndarray:
    """A plausible observation (level, cylinders at their nominal length, static loads) for dry runs."""
    g = robot.geometry
    frame = SensorFrame(
        roll_rad=0.0,
        pitch_rad=0.0,
        roll_rate_rad_s=0.0,
        pitch_rate_rad_s=0.0,
        cylinder_length_m=np.full(4, g.cylinder_nominal_m),
        cylinder_speed_m_s=np.zeros(4),
        arm_angle_rad=np.zeros(4),
        wheel_force_n=np.full(4, static_wheel_load_n(g)),
        forward_speed_m_s=0.0,
    )
    builder = ObservationBuilder(g, robot.force_threshold_n, robot.airborne_time_limit_s, robot.layout)
    return builder(frame, robot.control_period_s)


def check_controller(controller: Any, robot: RobotSpec | None = None) -> None:
    """Refuse a controller whose observation or action space does not match the bus (ValueError).

    Checks the declared spaces where it has them, then predicts once on :func:`nominal_observation` and
    checks the action is 4 numbers; the controller is reset afterwards.
    """
    robot = robot or RobotSpec()
    n_obs = robot.layout.size
    for attr, expected, what in (
        ("observation_space", (n_obs,), f"{n_obs} observations"),
        ("action_space", (ACTION_SIZE,), f"{ACTION_SIZE} cylinder speed actions"),
    ):
        space = getattr(controller, attr, None)
        shape = getattr(space, "shape", None)
        if shape is not None and tuple(shape) != expected:
            raise ValueError(f"controller {attr} has shape {tuple(shape)}; the bus has {what} {expected}")
    try:
        action, _ = controller.predict(nominal_observation(robot), state=None, episode_start=np.array([True]), deterministic=True)
    except Exception as exc:
        raise ValueError(f"controller failed a dry run on a nominal observation: {type(exc).__name__}: {exc}") from exc
    a = np.asarray(action)
    if a.size != ACTION_SIZE or a.shape not in ((ACTION_SIZE,), (1, ACTION_SIZE)):
        raise ValueError(f"controller returned an action of shape {a.shape}; the bus takes ({ACTION_SIZE},)")
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()


__all__ = ["ACTION_SIZE", "check_controller", "nominal_observation"]
