"""Observation history for learned policies: exponential filters of the observation appended to it.

A policy that sees one observation cannot reproduce a controller with internal state. ``exact`` carries two
filters (a 0.5 s twist integral and a 0.2 s low-passed tilt feedforward); without them it levels the hills'
hardest seeds ~1 deg worse, which is where its DAgger students land. :class:`ObservationFilter` gives the
policy that memory in a compact, generic form: for each time constant ``tau`` an exponential moving average of
the whole observation,

    z_k = z_(k-1) + alpha (o_k - z_(k-1)),   alpha = dt / (tau + dt),   z_0 = o_0 (at every episode start),

so the policy input is ``[o_k, z_k(tau_1), ...]`` (30 x (1 + len(taus)) values). The filter is linear and acts
per value, so it commutes with the left-right mirror (``wheelleg_env.sensors.mirror_map`` mirrors each block).

A preview policy (one trained on the env's ``terrain_preview``, e.g. a DAgger student of ``mpc``) also sees the
ground ahead of each wheel: the spec then names the preview's distances (``preview_distances_m``), the observation
it takes is the robot's 30 values followed by the 4 x n preview heights (what the env gives with
``terrain_preview=True``, or ``wheelleg.deploy.map_preview.MapPreview`` from a map), and the preview passes through the
filters unfiltered, last: ``[o_k, z_k(tau_1), ..., preview_k]``. A filtered copy of the ground ahead says
nothing the preview does not (the ground moves under the robot), and it would double the input per filter.

The same class runs everywhere the policy does: :class:`VecObservationFilter` in training (before
VecNormalize), ``wheelleg.learned.policy.SB3Policy`` / ``OnnxPolicy`` at evaluation and deployment (their ``reset()``
starts a new episode). The time constants and the control period travel with the policy: ``obs_filter.json``
beside an SB3 zip, metadata ``wheelleg.obs_filter`` in an exported ONNX file.
"""

from __future__ import annotations

import json
import math
import reprlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env.sensors import MAX_PREVIEW_DISTANCE_M, MAX_PREVIEW_POINTS, same_preview

#: File beside an SB3 model zip; ONNX metadata key.
FILTER_FILE = "obs_filter.json"
ONNX_METADATA_KEY = "wheelleg.obs_filter"
#: The keys of a spec's JSON (any other is refused: a misspelt optional key would be dropped silently).
SPEC_KEYS: tuple[str, ...] = ("taus_s", "dt_s", "preview_distances_m", "residual", "attitude_source")
#: Longest spec text read (characters), checked before it is parsed: a spec of 200 preview distances, 16 filters and
#: a residual is under 10,000.
MAX_SPEC_CHARS = 65_536
#: Most observation filters in a spec (each adds a copy of the observation to the model's input).
MAX_FILTERS = 16
#: The terrain preview's limits, the env's (``terrain_preview_distances_m``: 1 to 200 finite distances within
#: +-10 m, ``wheelleg_env.envs.base``): a policy's spec, its evaluation and its deployment through a map
#: (``wheelleg.deploy.map_preview.MapPreview``) all run :func:`check_preview_distances`.
#: Longest quotation of a value in an error message (characters).
QUOTE_CHARS = 200

_REPR = reprlib.Repr()
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8
_REPR.maxstring = _REPR.maxother = QUOTE_CHARS
_REPR.maxlevel = 3


def short_repr(value: Any, limit: int = QUOTE_CHARS) -> str:
    """``value`` quoted for an error message: one line, at most about ``limit`` characters, never built in full
    (a list of two million numbers is quoted by its first few and its length)."""
    if isinstance(value, (list, tuple)) and len(value) > _REPR.maxlist:
        text = f"{_REPR.repr(value)} ({len(value)} values)"
    else:
        text = _REPR.repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def one_line(text: Any, limit: int = 2 * QUOTE_CHARS) -> str:
    """``text`` (an exception's message, say) on one line, cut to at most ``limit`` characters."""
    out = " ".join(str(text).split())
    return out if len(out) <= limit else out[: limit - 3] + "..."


def _is_real(v: Any) -> bool:
    """A real number (int or float, numpy's included), not a bool and not text."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _real(v: Any) -> float:
    try:
        return float(v)
    except OverflowError:  # an integer past float's range
        return math.inf


def check_preview_distances(distances_m: Any, what: str = "terrain preview distances", increasing: bool = True
                            ) -> tuple[float, ...]:
    """``distances_m`` as a tuple of floats, checked as the env checks ``terrain_preview_distances_m``: 1 to
    :data:`MAX_PREVIEW_POINTS` real numbers (no text, no bools), finite and within +-:data:`MAX_PREVIEW_DISTANCE_M`
    m; ``increasing``: strictly increasing too (a policy reads its preview by position). The one check of a
    policy's preview for evaluation and deployment alike; ValueError naming what is allowed."""
    items: list[Any] | None
    if isinstance(distances_m, (str, bytes, dict)):
        items = None
    else:
        try:
            n = len(distances_m)
            items = list(distances_m) if 1 <= n <= MAX_PREVIEW_POINTS else None
        except TypeError:
            items = None
    values = tuple(_real(v) for v in items) if items is not None and all(_is_real(v) for v in items) else None
    if (values is None or not all(math.isfinite(v) and abs(v) <= MAX_PREVIEW_DISTANCE_M for v in values)
            or (increasing and any(b <= a for a, b in zip(values, values[1:])))):
        order = ", strictly increasing" if increasing else ""
        raise ValueError(f"{what} must be 1 to {MAX_PREVIEW_POINTS} finite numbers within +-"
                         f"{MAX_PREVIEW_DISTANCE_M:g} m{order} (the env's terrain_preview_distances_m); got "
                         f"{short_repr(distances_m)}")
    return values


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's members; a key given twice is refused (JSON would keep the last one silently)."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"key {short_repr(k)} given twice")
        out[k] = v
    return out


@dataclass(frozen=True)
class FilterSpec:
    """Time constants (s, each > 0) of the observation filters and the control period (s) they run at; for a
    preview policy, the terrain preview's distances (m ahead of each wheel, the env's
    ``terrain_preview_distances_m``), whose 4 x n heights end the observation and pass the filters unfiltered.
    A residual policy (``residual``, a :class:`wheelleg.learned.residual.ResidualSpec`) adds its output to a base
    controller's action; the loaders compose the two. A preview or residual policy may have no filters (``taus_s``
    empty); any other spec has at least one.

    ``attitude_source`` puts the scripted controllers' attitude estimate (:mod:`wheelleg.baselines.attitude`) in
    front of the policy: ``imu`` (the default) gives it the attitude sensor's roll and pitch as they arrive;
    ``legs`` or ``calibrated`` replaces them, in the observation and so in its filtered copies, by the estimate
    from the legs' model or by the sensor calibrated against it at rest and filtered with the gyro. The estimate
    is computed from the observation alone, so it runs where the policy runs (training, evaluation, the robot),
    and it restarts (calibrates again) with every episode. A policy with an estimate but no filters is allowed."""

    taus_s: tuple[float, ...]
    dt_s: float
    preview_distances_m: tuple[float, ...] | None = None
    residual: Any = None
    attitude_source: str = "imu"

    def __post_init__(self) -> None:
        try:
            taus = tuple(self.taus_s)
        except TypeError:
            taus = (math.nan,)
        if len(taus) > MAX_FILTERS or not all(_is_real(t) for t in taus):
            taus = (math.nan,)
        taus = tuple(_real(t) for t in taus)
        preview = None if self.preview_distances_m is None else check_preview_distances(self.preview_distances_m)
        if self.residual is not None:
            from wheelleg.learned.residual import ResidualSpec

            if not isinstance(self.residual, ResidualSpec):
                object.__setattr__(self, "residual", ResidualSpec.from_dict(self.residual))
            self.residual.check_preview(preview, "the policy's observation")
        from wheelleg.baselines.attitude import check_source

        check_source(self.attitude_source)
        if self.residual is not None and self.attitude_source != "imu":
            raise ValueError(f"attitude_source {self.attitude_source!r} with a residual policy: its base controller "
                             "reads the observation as it arrives; give the base its own attitude_source instead")
        if ((not taus and preview is None and self.residual is None and self.attitude_source == "imu")
                or not all(np.isfinite(t) and t > 0 for t in taus)):
            raise ValueError(f"observation filter time constants must be up to {MAX_FILTERS} finite numbers > 0 s; "
                             f"got {short_repr(self.taus_s)}")
        dt = _real(self.dt_s) if _is_real(self.dt_s) else math.nan
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"observation filter control period must be a number > 0 s; got {short_repr(self.dt_s)}")
        object.__setattr__(self, "taus_s", taus)
        object.__setattr__(self, "dt_s", dt)
        object.__setattr__(self, "preview_distances_m", preview)

    @property
    def alphas(self) -> np.ndarray:
        return np.array([self.dt_s / (t + self.dt_s) for t in self.taus_s])

    @property
    def preview_size(self) -> int:
        """Values of the terrain preview at the end of the observation (4 x its points; 0 without one)."""
        return 0 if self.preview_distances_m is None else 4 * len(self.preview_distances_m)

    def features(self, base_size: int) -> int:
        """The policy input's size for observations of ``base_size`` values (the preview's included)."""
        p = self.preview_size
        return (base_size - p) * (1 + len(self.taus_s)) + p

    def env_requirements(self) -> dict[str, Any]:
        """The env arguments that give this spec's observation (``{}`` without a preview)."""
        if self.preview_distances_m is None:
            return {}
        return {"terrain_preview": True, "terrain_preview_distances_m": self.preview_distances_m}

    def to_json(self) -> str:
        d: dict[str, Any] = {"taus_s": list(self.taus_s), "dt_s": self.dt_s}
        if self.preview_distances_m is not None:
            d["preview_distances_m"] = list(self.preview_distances_m)
        if self.residual is not None:
            d["residual"] = self.residual.to_dict()
        if self.attitude_source != "imu":  # the default is left out: the files of earlier policies are unchanged
            d["attitude_source"] = self.attitude_source
        return json.dumps(d)

    @classmethod
    def from_json(cls, text: str) -> "FilterSpec":
        """The spec in ``text`` (:meth:`to_json`'s), checked: at most :data:`MAX_SPEC_CHARS` characters (before it
        is parsed), a JSON object of :data:`SPEC_KEYS` (``taus_s`` and ``dt_s`` required, each key once), numbers as
        numbers (not text). ValueError on one line, quoting at most :data:`QUOTE_CHARS` characters of it."""
        fmt = ("allowed: JSON {'taus_s': [..], 'dt_s': .., 'preview_distances_m': [..] (optional), 'residual': "
               "{'base', 'scale', 'heave', ...} (optional), 'attitude_source': 'imu' | 'legs' | 'calibrated' (optional)}, "
               "each key once")
        if not isinstance(text, str):
            raise ValueError(f"observation filter spec of type {type(text).__name__}; {fmt}")
        if len(text) > MAX_SPEC_CHARS:
            raise ValueError(f"observation filter spec {short_repr(text, 80)} is {len(text)} characters (not parsed); "
                             f"allowed at most {MAX_SPEC_CHARS}")
        try:
            d = json.loads(text, object_pairs_hook=_unique_keys)
            if not isinstance(d, dict):
                raise ValueError(f"a JSON {type(d).__name__}, not an object")
            unknown = [k for k in d if k not in SPEC_KEYS]
            if unknown:
                raise ValueError(f"unknown key(s) {short_repr(unknown)}")
            missing = [k for k in ("taus_s", "dt_s") if k not in d]
            if missing:
                raise ValueError(f"missing {missing}")
            for key in ("taus_s", "preview_distances_m"):
                if d.get(key) is not None and not isinstance(d[key], list):
                    raise ValueError(f"{key} must be a list of numbers; got {short_repr(d[key])}")
            if not isinstance(d.get("attitude_source", "imu"), str):
                raise ValueError(f"attitude_source must be text; got {short_repr(d['attitude_source'])}")
            preview = d.get("preview_distances_m")
            return cls(tuple(d["taus_s"]), d["dt_s"], None if preview is None else tuple(preview), d.get("residual"),
                       d.get("attitude_source", "imu"))
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
            reason = one_line(exc if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}")
            raise ValueError(f"observation filter spec {short_repr(text)}: {reason}; {fmt}") from None

    @classmethod
    def for_env(cls, venv: Any, taus_s: Any = (), attitude_source: str = "imu") -> "FilterSpec | None":
        """The spec of filters ``taus_s`` on a VecEnv's observations, at its envs' control period, with their
        terrain preview if they have one (``observation_structure["terrain_preview"]``) and the attitude estimate
        ``attitude_source``; None for no filters, no preview and the sensor's attitude as it arrives."""
        taus = tuple(float(t) for t in (taus_s or ()))
        preview = env_preview_distances(venv)
        residual = env_residual(venv)
        if not taus and preview is None and residual is None and attitude_source == "imu":
            return None
        return cls(taus, float(venv.get_attr("dt")[0]), preview, residual, attitude_source)

    def write_to(self, directory: str | Path) -> None:
        """Save the spec as ``directory/obs_filter.json``, where :meth:`beside` finds it for a model there."""
        (Path(directory) / FILTER_FILE).write_text(self.to_json() + "\n")

    @classmethod
    def beside(cls, model_path: str | Path) -> "FilterSpec | None":
        """The spec saved beside a model (``obs_filter.json``), or None if the model has no history."""
        p = Path(model_path).parent / FILTER_FILE
        if not p.exists():
            return None
        if p.stat().st_size > 4 * MAX_SPEC_CHARS:  # before it is read (from_json counts the characters)
            raise ValueError(f"{p} is {p.stat().st_size} bytes; an observation filter spec is at most "
                             f"{MAX_SPEC_CHARS} characters")
        return cls.from_json(p.read_text())


class ObservationFilter:
    """The filters of a :class:`FilterSpec` over ``n`` parallel streams of ``base_size`` observations (a preview
    spec's trailing preview included: it passes unfiltered, after the filtered copies)."""

    def __init__(self, spec: FilterSpec, base_size: int, n: int = 1):
        self.spec, self.base_size, self.n = spec, int(base_size), int(n)
        self.filtered_size = self.base_size - spec.preview_size
        if self.filtered_size <= 0:
            raise ValueError(f"observations of {base_size} values cannot hold the spec's terrain preview of "
                             f"{spec.preview_size} values and an observation before it")
        self._alpha = spec.alphas[:, None, None]  # (m, 1, 1)
        self._z = np.zeros((len(spec.taus_s), self.n, self.filtered_size))
        self._fresh = np.ones(self.n, dtype=bool)
        self._attitude: list[Any] = []
        if spec.attitude_source != "imu":
            from wheelleg.baselines.attitude import AttitudeEstimate
            from wheelleg_env.robot import RobotSpec

            robot = RobotSpec()
            if not math.isclose(robot.control_period_s, spec.dt_s, rel_tol=1e-9):
                raise ValueError(f"the attitude estimate runs at the robot's control period "
                                 f"({robot.control_period_s} s); the spec's is {spec.dt_s} s")
            if self.filtered_size < robot.layout.size:
                raise ValueError(f"the attitude estimate needs the robot's {robot.layout.size} observations; "
                                 f"got {self.filtered_size} before the preview")
            self._attitude = [AttitudeEstimate(spec.attitude_source, robot) for _ in range(self.n)]

    @property
    def size(self) -> int:
        return self.spec.features(self.base_size)

    def reset(self, which: Any = None) -> None:
        """Start a new episode on every stream (``which`` None) or on the streams selected by ``which``."""
        if which is None:
            self._fresh[:] = True
        else:
            self._fresh[which] = True
        if self._attitude:  # the estimates of those streams calibrate again
            mask = np.zeros(self.n, dtype=bool)
            mask[slice(None) if which is None else which] = True
            for i in np.flatnonzero(mask):
                self._attitude[i].reset()

    def _estimated(self, o: np.ndarray, advance: bool = True, stream: int | None = None) -> np.ndarray:
        """``o`` (n, base_size) with each stream's roll and pitch replaced by its attitude estimate (``o`` itself
        for the sensor's attitude); ``advance`` False: from copies of the estimates (nothing moves on)."""
        if not self._attitude:
            return o
        import copy

        out = o.copy()
        for i in range(self.n) if stream is None else (stream,):
            est = self._attitude[i] if advance else copy.deepcopy(self._attitude[i])
            out[i] = est(o[i])
        return out

    def _advanced(self, o: np.ndarray) -> np.ndarray:
        """The filter state (m, n, filtered_size) after one period with ``o`` (n, base_size); nothing is stored."""
        o = o[:, : self.filtered_size]
        return np.where(self._fresh[None, :, None], o[None], self._z + self._alpha * (o[None] - self._z))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Advance one control period with ``obs`` (n, base_size) and return the features (n, size) float32."""
        o = self._estimated(np.asarray(obs, dtype=np.float64).reshape(self.n, self.base_size))
        self._z = self._advanced(o)
        self._fresh = np.zeros(self.n, dtype=bool)
        f = self.filtered_size
        return np.concatenate([o[:, :f], *self._z, o[:, f:]], axis=1).astype(np.float32)

    def peek(self, obs: np.ndarray, stream: int) -> np.ndarray:
        """The features (size,) that ``obs`` (base_size,) would give on ``stream``, without advancing anything."""
        o = np.broadcast_to(np.asarray(obs, dtype=np.float64), (self.n, self.base_size))
        o = self._estimated(np.array(o), advance=False, stream=stream)
        f = self.filtered_size
        return np.concatenate([o[stream, :f], *self._advanced(o)[:, stream], o[stream, f:]]).astype(np.float32)

    def observation(self, features: np.ndarray) -> np.ndarray:
        """The observation (..., base_size) inside features (..., size): its first values and the preview."""
        x = np.asarray(features)
        f = self.filtered_size
        return np.concatenate([x[..., :f], x[..., x.shape[-1] - self.spec.preview_size:]], axis=-1)


def env_preview_distances(venv: Any) -> tuple[float, ...] | None:
    """The terrain preview's distances of a VecEnv's envs (``observation_structure["terrain_preview"]``), or None
    when they give no preview (or are not this project's envs)."""
    try:
        structure = venv.get_attr("observation_structure", indices=[0])[0]
    except AttributeError:
        return None
    if not structure.get("terrain_preview"):
        return None
    return tuple(float(d) for d in np.ravel(venv.get_attr("preview_distances_m", indices=[0])[0]))


def env_residual(venv: Any) -> Any:
    """The ``wheelleg.learned.residual.ResidualSpec`` a VecEnv's envs compose their actions with (their
    ``residual_spec`` attribute, set by ``wheelleg.train.zoo.ResidualOnController``), or None. Asked with ``has_attr``:
    a ``get_attr`` of a missing attribute kills a ``SubprocVecEnv``'s worker instead of raising."""
    if not venv.has_attr("residual_spec"):
        return None
    return venv.get_attr("residual_spec", indices=[0])[0]


def VecObservationFilter(venv: Any, spec: FilterSpec):  # noqa: N802 - a wrapper factory (SB3 is imported late)
    """An SB3 VecEnvWrapper that appends the filters to every observation; each worker's filter restarts with
    its episode. A terminal observation (``info["terminal_observation"]``, used to bootstrap time-outs) gets
    the features of the episode it ends."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _Filter(VecEnvWrapper):
        def __init__(self) -> None:
            base = venv.observation_space
            if not isinstance(base, gym.spaces.Box) or len(base.shape) != 1:
                raise ValueError(f"the observation filter needs flat Box observations; got {base}")
            self.base_size = int(base.shape[0])
            if spec.preview_size:
                got = env_preview_distances(venv)
                if not same_preview(got, spec.preview_distances_m):
                    raise ValueError(f"the filter spec's terrain preview ({spec.preview_distances_m} m) is not the env's "
                                     f"({got or 'none'}): build the env with {spec.env_requirements()}")
            self.filter = ObservationFilter(spec, self.base_size, venv.num_envs)
            self.preview_size = spec.preview_size
            space = gym.spaces.Box(-np.inf, np.inf, (self.filter.size,), np.float32)
            super().__init__(venv, observation_space=space)

        def reset(self):
            self.filter.reset()
            return self.filter(self.venv.reset())

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            for i in np.flatnonzero(dones):
                term = infos[i].get("terminal_observation")
                if term is not None:  # the last step of the episode, through the episode's own filter state
                    infos[i]["terminal_observation"] = self.filter.peek(term, int(i))
            self.filter.reset(dones.astype(bool))
            return self.filter(obs), rewards, dones, infos

    return _Filter()
