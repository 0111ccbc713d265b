"""Controller specifications: a name (``pid``, ``nsga2``, ``paper``, ``exact``, ``mpc``), ``policy:NAME`` (a
committed policy), ``policy:PATH`` (a policy file or folder) or an object, parsed and checked once into a
:class:`ControllerSpec` that knows what it needs and builds the predictor.

Everything the runner scores answers the same ``predict(obs, state, episode_start, deterministic)`` call
(the SB3 ``PolicyPredictor`` shape). The scripted controllers come from ``wheelleg.baselines.make_controller``;
learned policies from :func:`wheelleg.learned.policy.load_policy`, imported only when a policy is built (it pulls
in onnxruntime). ``wheelleg eval``, ``benchmark``, ``dataset``, ``deploy`` and training's closed-loop selection
all parse their ``--controller`` here, so a typo, an unknown parameter or a missing file fails at once, with the
same words everywhere.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Union, runtime_checkable

import numpy as np

from wheelleg.baselines import CONTROLLER_NAMES, make_controller
from wheelleg.baselines.base import check_params, controller_class
from wheelleg_env.robot import RobotSpec

#: The scripted controllers of ``wheelleg.baselines`` (its registry is the one list of names).
BASELINE_NAMES: tuple[str, ...] = tuple(CONTROLLER_NAMES)
POLICY_PREFIX = "policy:"
#: The file each committed policy runs from (``policies/<name>/model.onnx``): graphs only, no pickle.
COMMITTED_MODEL = "model.onnx"


def committed_policies_dir() -> Path:
    """The folder of the committed policies (package data of ``wheelleg.policies``, wherever it is installed)."""
    import wheelleg.policies

    return Path(wheelleg.policies.__file__).resolve().parent


def committed_policies() -> dict[str, Path]:
    """Committed policy name -> its ``model.onnx``, sorted by name."""
    root = committed_policies_dir()
    return {p.parent.name: p for p in sorted(root.glob(f"*/{COMMITTED_MODEL}"))}


def split_variant(spec: str) -> tuple[str, dict[str, Any]]:
    """A scripted controller's variant as typed, ``NAME[K=V,K=V]`` (e.g. ``exact[attitude_source=legs]``): the
    name and the parameters (literals, or bare words as text, :func:`wheelleg_env.literal.parse_pair`). A name
    without brackets has none. ValueError for a bracket that does not close or a pair without ``=``."""
    if "[" not in spec and "]" not in spec:
        return spec, {}
    if not (spec.endswith("]") and spec.count("[") == 1 and spec.index("[") > 0):
        raise ValueError(f"controller {spec!r}: a variant is NAME[K=V,...] (e.g. exact[attitude_source=legs])")
    from wheelleg_env.literal import once_each, parse_pair

    name, _, inner = spec[:-1].partition("[")
    items = [t.strip() for t in inner.split(",") if t.strip()]
    if not items:
        raise ValueError(f"controller {spec!r}: the brackets name no parameter (NAME[K=V,...])")
    return name, once_each((parse_pair(t, f"controller {name}") for t in items), f"controller {name}")


def variant_label(name: str, params: Mapping[str, Any]) -> str:
    """The label of a variant: ``NAME[K=V,...]`` with the parameters in the order given, text bare."""
    return f"{name}[" + ",".join(f"{k}={v if isinstance(v, str) else repr(v)}" for k, v in params.items()) + "]"


def allowed_text() -> str:
    """What ``--controller`` accepts, in words (the one list every refusal quotes)."""
    names = ", ".join(f"policy:{n}" for n in committed_policies()) or "none committed"
    return (f"{', '.join(BASELINE_NAMES)}; a committed policy ({names}); or policy:PATH (an .onnx file, an SB3 "
            f".zip, or a policy folder)")


#: Kept for the callers that print it once (``--help`` texts).
ALLOWED_TEXT = allowed_text()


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


#: What :meth:`ControllerSpec.of` accepts: a spec, a name, ``policy:...``, a ready predictor, or a factory
#: ``robot -> predictor``.
SpecLike = Union["ControllerSpec", str, Predictor, Callable[[RobotSpec], Predictor]]


def _is_predictor(spec: object) -> bool:
    return not isinstance(spec, (str, type)) and isinstance(spec, Predictor)


def resolve_policy(text: str, *, say: Callable[[str], None] | None = None) -> Path:
    """The policy file or folder that ``policy:TEXT`` names: a committed policy by name, or a path.

    A text that is both (a folder called like a committed policy in the working directory) takes the path, and
    ``say`` (stderr by default) is told which was taken. FileNotFoundError names what is allowed."""
    committed = committed_policies()
    path = Path(text)
    if text in committed:
        if path.exists():
            (say or (lambda m: print(m, file=sys.stderr)))(
                f"note: policy:{text} is both a committed policy and a path here; took the path {path} (the "
                f"committed one is {committed[text].parent})")
            return path
        return committed[text]
    if not path.exists():
        raise FileNotFoundError(f"controller 'policy:{text}': policy file {text!r} not found, and no committed "
                                f"policy has that name; allowed: {allowed_text()}")
    return path


@dataclass(frozen=True, eq=False)
class ControllerSpec:
    """One controller, parsed and checked once (:meth:`parse`): what it is, its parameters, what it needs of the
    env, and how to build it (:meth:`build`).

    ``kind`` is ``"scripted"`` (one of :data:`BASELINE_NAMES`, with ``params`` checked against its parameter
    dataclass), ``"policy"`` (``path`` a policy file or folder; ``allow_pickle`` to load an SB3 zip, which runs
    code from the file) or ``"object"`` (a predictor or a factory ``robot -> predictor``). ``label`` names it in
    tables and JSON: the name, ``policy:NAME`` for a committed policy, ``policy:PATH`` otherwise, or the object's
    ``name``.
    """

    kind: str
    label: str
    name: str | None = None
    path: Path | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    allow_pickle: bool = False
    obj: Any = None
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    # -- parsing ------------------------------------------------------------------------------------------------
    @classmethod
    def parse(cls, spec: SpecLike, params: Mapping[str, Any] | None = None, *, allow_pickle: bool = False,
              say: Callable[[str], None] | None = None) -> "ControllerSpec":
        """Check ``spec`` and its ``params`` and return the spec object. ValueError (an unknown name, parameter
        or value; parameters for a policy) or FileNotFoundError (a missing policy) names what is allowed."""
        params = dict(params or {})
        if isinstance(spec, ControllerSpec):
            if params or allow_pickle:
                if spec.kind == "scripted" and "[" in spec.label:  # a variant: its brackets say all it takes
                    return cls.parse(variant_label(spec.name, {**spec.params, **params}), say=say)
                return cls.parse(spec.obj if spec.kind == "object" else spec.text, {**spec.params, **params},
                                 allow_pickle=allow_pickle or spec.allow_pickle, say=say)
            return spec
        if not isinstance(spec, str):
            if not (_is_predictor(spec) or callable(spec)):
                raise ValueError(f"a controller must be a name, a predictor or a factory; got {type(spec).__name__}")
            if params:
                raise ValueError("parameters are for a scripted controller given by name; an object takes none")
            label = str(getattr(spec, "name", None) or getattr(spec, "__name__", None) or type(spec).__name__)
            return cls("object", label, obj=spec)
        if spec.startswith(POLICY_PREFIX):
            text = spec[len(POLICY_PREFIX):]
            if not text:
                raise ValueError(f"controller {spec!r} names no policy; allowed: {allowed_text()}")
            if params:
                raise ValueError(f"parameters ({', '.join(sorted(params))}) are for a scripted controller "
                                 f"({', '.join(BASELINE_NAMES)}); a policy takes none")
            return cls("policy", spec, path=resolve_policy(text, say=say), allow_pickle=bool(allow_pickle))
        name, inline = split_variant(spec)
        if name not in BASELINE_NAMES:
            raise ValueError(f"unknown controller {spec!r}; allowed: {allowed_text()}")
        if inline:
            clash = sorted(set(inline) & set(params))
            if clash:
                raise ValueError(f"controller {spec!r}: {', '.join(clash)} given both in brackets and as --param")
            params = {**inline, **params}
        label = spec if not inline else variant_label(name, inline)
        return cls("scripted", label, name=name, params=check_params(name, params))

    @classmethod
    def of(cls, spec: SpecLike, params: Mapping[str, Any] | None = None) -> "ControllerSpec":
        """``spec`` as a :class:`ControllerSpec`; ``params`` are a scripted controller's keyword parameters, or
        ``{"allow_pickle": True}`` for a policy (the older keyword form of :func:`make_predictor`)."""
        params = dict(params or {})
        allow = bool(params.pop("allow_pickle", False))
        return cls.parse(spec, params, allow_pickle=allow)

    @property
    def text(self) -> str:
        """The spec as a user would type it (``mpc``, ``policy:...``)."""
        return self.label

    # -- what it needs ------------------------------------------------------------------------------------------
    def env_requirements(self) -> dict[str, Any]:
        """Env arguments the controller needs beyond the scenario's (``mpc``: the terrain preview at its distances;
        a preview policy's from its file, read once, with no code from the file run)."""
        if "env" not in self._cache:
            if self.kind == "scripted":
                req = dict(controller_class(self.name).env_requirements(**dict(self.params)))
            elif self.kind == "policy":
                from wheelleg.learned.policy import policy_env_requirements  # late: it pulls in onnx

                req = policy_env_requirements(self.path)
            else:
                fn = getattr(self.obj, "env_requirements", None)
                req = dict(fn()) if callable(fn) else {}
            self._cache["env"] = req
        return dict(self._cache["env"])

    @property
    def needs_preview(self) -> bool:
        """Whether it reads the terrain preview (mpc, a preview policy, a residual on mpc)."""
        return bool(self.env_requirements().get("terrain_preview"))

    @property
    def needs_pickle(self) -> bool:
        """Whether building it unpickles a file (an SB3 zip): refused unless ``allow_pickle``."""
        if self.kind != "policy":
            return False
        from wheelleg.learned.policy import resolve_policy_path

        return resolve_policy_path(self.path).suffix != ".onnx"

    @property
    def is_policy(self) -> bool:
        return self.kind == "policy"

    # -- building -----------------------------------------------------------------------------------------------
    def build(self, robot: RobotSpec) -> Predictor:
        """The predictor on ``robot`` (a fresh one each call)."""
        if self.kind == "object":
            return self.obj if _is_predictor(self.obj) else self.obj(robot)
        if self.kind == "policy":
            from wheelleg.learned.policy import load_policy  # late: it pulls in onnxruntime

            return load_policy(self.path, robot, allow_pickle=self.allow_pickle)
        return make_controller(self.name, robot, **dict(self.params))

    def __str__(self) -> str:
        return self.label


def check_spec(spec: SpecLike) -> ControllerSpec:
    """``spec`` parsed (:meth:`ControllerSpec.parse`): ValueError or FileNotFoundError before anything runs."""
    return ControllerSpec.parse(spec)


def controller_name(spec: SpecLike) -> str:
    """A short name for tables and JSON (:attr:`ControllerSpec.label`)."""
    return ControllerSpec.of(spec).label


def make_predictor(spec: SpecLike, robot: RobotSpec, allow_pickle: bool = False, **params: Any) -> Predictor:
    """The predictor for ``spec`` on ``robot``; ``params`` a scripted controller's, ``allow_pickle`` a policy's."""
    return ControllerSpec.parse(spec, params, allow_pickle=allow_pickle).build(robot)


def env_requirements(spec: SpecLike, params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """:meth:`ControllerSpec.env_requirements` of ``spec`` with ``params``."""
    return ControllerSpec.of(spec, params).env_requirements()


def discover_policies() -> list[str]:
    """``policy:NAME`` specs of every committed policy, sorted."""
    return [f"{POLICY_PREFIX}{name}" for name in committed_policies()]
