"""Controllers for deployment: the baselines by name, learned policies from ONNX (safe) or an SB3 zip (pickle).

``make_deploy_controller(spec, robot)`` is the evaluation's resolver (:func:`baselines.predictor.make_predictor`,
with the policy loader :func:`baselines.policy.load_policy`): one code path from a spec to a controller. It accepts

- ``pid``, ``nsga2``, ``paper``, ``exact``: :func:`baselines.make_controller` (built for ``robot``);
- ``policy:PATH.onnx``: an ONNX graph with input ``obs`` float32 ``(n, 30)`` and one output ``(n, 4)`` in
  [-1, 1] (normalisation folded in). onnxruntime only parses the graph: **no code runs on load**;
- ``policy:PATH.zip``: a Stable-Baselines3 model (PPO, SAC, TD3, or sb3_contrib's TQC, tried in that order),
  with ``vecnormalize.pkl`` beside it applied to the observation when present. Both files are **pickles
  that run code when loaded**, so this needs ``allow_pickle=True`` (``--allow-pickle``).

Every controller answers ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action,
state)``. :func:`check_controller` refuses one whose observation or action space does not match the bus
(30 observations in :data:`wheelleg_env.sensors.OBSERVATION_FIELDS` order, 4 cylinder speeds).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.predictor import POLICY_PREFIX, make_predictor
from baselines.policy import PolicyLoadError, load_policy
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import ObservationBuilder, SensorFrame, static_wheel_load_n

ACTION_SIZE = 4


def make_deploy_controller(spec: str, robot: RobotSpec | None = None, allow_pickle: bool = False):
    """``policy:PATH`` or a baseline name -> a controller for ``robot`` (the evaluation's own resolver)."""
    return make_predictor(spec, robot or RobotSpec(), allow_pickle=allow_pickle)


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


__all__ = ["POLICY_PREFIX", "PolicyLoadError", "check_controller", "load_policy", "make_deploy_controller",
           "nominal_observation"]
