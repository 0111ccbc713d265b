"""Controllers for deployment: the baselines by name, learned policies from ONNX (safe) or an SB3 zip (pickle).

``make_deploy_controller(spec, robot)`` accepts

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

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import ObservationBuilder, SensorFrame, static_wheel_load_n

POLICY_PREFIX = "policy:"
ACTION_SIZE = 4
BASELINE_NAMES: tuple[str, ...] = ("pid", "nsga2", "paper", "exact")
SB3_ALGORITHMS: tuple[str, ...] = ("PPO", "SAC", "TD3", "TQC")


class PolicyLoadError(ValueError):
    """A policy file that cannot be used on this robot (with what was wrong and what is allowed)."""


class OnnxPolicy:
    """An ONNX policy: ``obs`` float32 (n, obs_size) -> actions (n, 4)."""

    def __init__(self, path: str | Path, obs_size: int):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ONNX policy {self.path} not found")
        try:
            self.session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise PolicyLoadError(f"{self.path}: not a loadable ONNX model: {exc}") from None
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or inputs[0].name != "obs":
            raise PolicyLoadError(
                f"{self.path}: expected one input named 'obs'; got {[(i.name, i.shape) for i in inputs]}"
            )
        if inputs[0].type != "tensor(float)":
            raise PolicyLoadError(f"{self.path}: input 'obs' must be float32; got {inputs[0].type}")
        width = _last_dim(inputs[0].shape)
        if len(inputs[0].shape) != 2 or width != obs_size:
            raise PolicyLoadError(
                f"{self.path}: input 'obs' has shape {inputs[0].shape}; the bus gives (n, {obs_size}) observations"
            )
        if not outputs:
            raise PolicyLoadError(f"{self.path}: the graph has no output")
        out_width = _last_dim(outputs[0].shape)
        if len(outputs[0].shape) != 2 or out_width not in (ACTION_SIZE, None):
            raise PolicyLoadError(
                f"{self.path}: output {outputs[0].name!r} has shape {outputs[0].shape}; the bus takes (n, {ACTION_SIZE}) "
                "cylinder speed actions"
            )
        self.output_name = outputs[0].name
        self.obs_size = obs_size
        self.observation_shape = (obs_size,)
        self.action_shape = (ACTION_SIZE,)

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        y = self.session.run([self.output_name], {"obs": x.reshape(-1, self.obs_size)})[0]
        return (y[0] if single else y), state

    def reset(self) -> None:
        pass


def _last_dim(shape: Any) -> int | None:
    if not shape:
        return None
    d = shape[-1]
    return d if isinstance(d, int) else None


class Sb3Policy:
    """A Stable-Baselines3 model (optionally with its VecNormalize statistics) behind ``predict``."""

    def __init__(self, path: str | Path, allow_pickle: bool = False):
        self.path = Path(path)
        if not allow_pickle:
            raise PolicyLoadError(
                f"{self.path} is a Stable-Baselines3 zip: loading it unpickles, which runs code from the file. "
                "Pass --allow-pickle (allow_pickle=True) if you trust it, or export the policy to ONNX."
            )
        if not self.path.is_file():
            raise FileNotFoundError(f"SB3 policy {self.path} not found")
        self.model = self._load(self.path)
        self.vecnormalize = None
        vn = self.path.with_name("vecnormalize.pkl")
        if vn.is_file():
            with vn.open("rb") as fh:
                self.vecnormalize = pickle.load(fh)  # noqa: S301 - allowed explicitly above
        self.observation_space = self.model.observation_space
        self.action_space = self.model.action_space

    @staticmethod
    def _load(path: Path):
        import stable_baselines3 as sb3

        classes = [getattr(sb3, name) for name in SB3_ALGORITHMS[:3]]
        try:
            import sb3_contrib

            classes.append(sb3_contrib.TQC)
        except ImportError:  # pragma: no cover - sb3_contrib is a dependency
            pass
        errors = []
        for cls in classes:
            try:
                return cls.load(str(path), device="cpu")
            except Exception as exc:  # each wrong algorithm fails in its own way
                errors.append(f"{cls.__name__}: {type(exc).__name__}: {str(exc)[:120]}")
        raise PolicyLoadError(f"{path}: not a model of {list(SB3_ALGORITHMS)}: " + "; ".join(errors))

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        x = np.asarray(obs, dtype=np.float32)
        if self.vecnormalize is not None:
            x = np.asarray(self.vecnormalize.normalize_obs(x), dtype=np.float32)
        return self.model.predict(x, state=state, episode_start=episode_start, deterministic=deterministic)

    def reset(self) -> None:
        pass


def load_policy(path: str | Path, robot: RobotSpec | None = None, allow_pickle: bool = False):
    """An ONNX (``.onnx``) or SB3 (``.zip``) policy as a predict-style controller."""
    robot = robot or RobotSpec()
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".onnx":
        return OnnxPolicy(p, robot.layout.size)
    if suffix == ".zip":
        return Sb3Policy(p, allow_pickle=allow_pickle)
    raise PolicyLoadError(f"policy {p}: unknown format {suffix!r}; allowed: .onnx (safe), .zip (SB3, needs --allow-pickle)")


def make_deploy_controller(spec: str, robot: RobotSpec | None = None, allow_pickle: bool = False):
    """``policy:PATH`` or a baseline name -> a controller for ``robot``."""
    robot = robot or RobotSpec()
    if spec.startswith(POLICY_PREFIX):
        return load_policy(spec[len(POLICY_PREFIX):], robot, allow_pickle=allow_pickle)
    if spec not in BASELINE_NAMES:
        raise ValueError(f"unknown controller {spec!r}; allowed: {list(BASELINE_NAMES)} or policy:PATH(.onnx|.zip)")
    make = _baselines_factory()
    return make(spec, robot)


def _baselines_factory():
    """``baselines.make_controller`` (or ``baselines.base.make_controller`` while the package is assembled)."""
    import importlib

    errors = []
    for module_name in ("baselines", "baselines.base"):
        try:
            make = getattr(importlib.import_module(module_name), "make_controller", None)
        except ImportError as exc:
            errors.append(f"{module_name}: {exc}")
            continue
        if callable(make):
            return make
        errors.append(f"{module_name} has no make_controller")
    raise ValueError(f"the baseline controllers need the baselines package: {'; '.join(errors)}")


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
