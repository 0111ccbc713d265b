"""Turn a controller spec (``pid``, ``nsga2``, ``paper``, ``exact``, ``policy:PATH`` or an object) into a predictor.

Everything the runner scores answers the same ``predict(obs, state, episode_start, deterministic)`` call
(STYLE point 4). The scripted controllers come from ``baselines.make_controller``; learned policies from
``baselines.policy.load_policy``, imported only when a ``policy:`` spec is built (it pulls in onnxruntime). Specs
are checked (:func:`check_spec`) before anything runs, so a typo fails at once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Protocol, Union, runtime_checkable

import numpy as np

from baselines import CONTROLLER_NAMES, make_controller
from baselines.base import controller_class
from wheelleg_env.robot import RobotSpec

#: The scripted controllers of ``baselines`` (its registry is the one list of names).
BASELINE_NAMES: tuple[str, ...] = tuple(CONTROLLER_NAMES)
POLICY_PREFIX = "policy:"
ALLOWED_TEXT = (
    ", ".join(BASELINE_NAMES) + ", policy:PATH (PATH a policy file or directory, e.g. policies/<run>/model.onnx)"
)


@runtime_checkable
class Predictor(Protocol):
    """Anything that predicts (the SB3 ``PolicyPredictor`` shape)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


#: A controller spec: a name, ``policy:PATH``, a ready predictor, or a factory ``robot -> predictor``.
ControllerSpec = Union[str, Predictor, Callable[[RobotSpec], Predictor]]


def _is_predictor(spec: object) -> bool:
    return not isinstance(spec, (str, type)) and isinstance(spec, Predictor)


def check_spec(spec: ControllerSpec) -> None:
    """Raise ValueError (unknown name) or FileNotFoundError (missing policy file) before anything runs."""
    if not isinstance(spec, str):
        if _is_predictor(spec) or callable(spec):
            return
        raise ValueError(f"a controller must be a name, a predictor or a factory; got {type(spec).__name__}")
    if spec.startswith(POLICY_PREFIX):
        path = Path(spec[len(POLICY_PREFIX) :])
        if not str(path):
            raise ValueError(f"controller {spec!r} names no policy file; allowed: {ALLOWED_TEXT}")
        if not path.exists():
            raise FileNotFoundError(
                f"controller {spec!r}: policy file {str(path)!r} not found; allowed: {ALLOWED_TEXT}"
            )
        return
    if spec not in BASELINE_NAMES:
        raise ValueError(f"unknown controller {spec!r}; allowed: {ALLOWED_TEXT}")


def controller_name(spec: ControllerSpec) -> str:
    """A short name for tables and JSON: the spec string, or the object's ``name`` or class name."""
    if isinstance(spec, str):
        return spec
    return str(getattr(spec, "name", None) or getattr(spec, "__name__", None) or type(spec).__name__)


def make_predictor(spec: ControllerSpec, robot: RobotSpec, allow_pickle: bool = False, **params: Any) -> Predictor:
    """The predictor for ``spec`` on ``robot``.

    ``params`` go to ``baselines.make_controller``; ``allow_pickle`` to ``baselines.policy.load_policy`` (an SB3 zip
    is a pickle: loading it runs code from the file, so it is refused unless asked for).
    """
    check_spec(spec)
    if _is_predictor(spec):
        return spec  # type: ignore[return-value]
    if not isinstance(spec, str):
        return spec(robot)
    if spec.startswith(POLICY_PREFIX):
        from baselines.policy import load_policy  # late: it pulls in onnxruntime

        return load_policy(Path(spec[len(POLICY_PREFIX) :]), robot, allow_pickle=allow_pickle)
    return make_controller(spec, robot, **params)


def discover_policies(root: Path | str = "policies") -> list[str]:
    """``policy:`` specs of every committed ``<root>/*/model.onnx``, sorted."""
    return [f"{POLICY_PREFIX}{p.as_posix()}" for p in sorted(Path(root).glob("*/model.onnx"))]


def env_requirements(spec: ControllerSpec, params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Env arguments the controller needs beyond the scenario's (``mpc``: the terrain preview at its distances).

    A baseline's come from its class (``Controller.env_requirements``), an object's from its own
    ``env_requirements()`` if it has one, a policy's from its file (a preview policy's filter spec names its
    preview, ``baselines.policy.policy_env_requirements``; no code from the file runs).
    """
    if isinstance(spec, str):
        if spec in BASELINE_NAMES:
            return dict(controller_class(spec).env_requirements(**(params or {})))
        if spec.startswith(POLICY_PREFIX):
            from baselines.policy import policy_env_requirements  # late: it pulls in onnx

            return policy_env_requirements(spec[len(POLICY_PREFIX):])
        return {}
    fn = getattr(spec, "env_requirements", None)
    return dict(fn()) if callable(fn) else {}
