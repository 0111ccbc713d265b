"""Loading a learned policy as a predict-style controller: ONNX by default, an SB3 zip only when asked.

ONNX files carry only a graph (no code runs on load). An SB3 ``.zip`` and its ``vecnormalize.pkl`` are
pickles: loading them runs code from the file, so :func:`load_policy` refuses them unless
``allow_pickle=True`` (the CLI's ``--allow-pickle``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env.sensors import OBS_LAYOUT

OBS_DIM = OBS_LAYOUT.size
ACT_DIM = 4
#: The Stable-Baselines3 algorithms a policy zip may come from (training uses the same list).
ALGOS = ("ppo", "sac", "td3", "tqc")


def algo_class(algo: str):
    algo = algo.lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; allowed: {list(ALGOS)}")
    if algo == "tqc":
        from sb3_contrib import TQC

        return TQC
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


class PolicyLoadError(ValueError):
    """A policy file that cannot be used on this robot (with what was wrong and what is allowed)."""


#: Said by every load failure after a pickle was opened: by then the file's code has run.
RAN_WARNING = ("note: it was unpickled (--allow-pickle), so any code the file carried HAS ALREADY RUN in this "
               "process; do not trust it")


#: Largest ONNX policy file read (bytes), checked before it is parsed: the committed policies are under 5 MB.
MAX_POLICY_BYTES = 64 * 2**20


def onnx_filter_spec(path: str | Path) -> Any:
    """The observation filter spec (``wheelleg.learned.history.FilterSpec``) in an ONNX policy's metadata, or None
    without one: the one check of a policy's metadata for :class:`OnnxPolicy` (evaluation, deployment) and
    :func:`policy_env_requirements` (the env the evaluation builds), so both refuse the same file with the same
    message. Checked: the file's size (at most :data:`MAX_POLICY_BYTES`, before it is read), that it parses as
    ONNX, that every metadata key starting ``wheelleg`` is one this project writes (a misspelt
    ``wheelleg.obs_filters`` would run the policy without its filters) and is given once, and the spec itself
    (:meth:`FilterSpec.from_json`: its size before it is parsed, its keys, types and limits, the terrain preview's
    as the env's). Raises :class:`PolicyLoadError` on one line naming the file."""
    from wheelleg.learned.history import ONNX_METADATA_KEY, FilterSpec, one_line, short_repr

    p = Path(path)
    size = p.stat().st_size
    if size > MAX_POLICY_BYTES:
        raise PolicyLoadError(f"{p}: too large for a policy: {size} bytes (not read); allowed at most "
                              f"{MAX_POLICY_BYTES} bytes")
    try:
        import onnx

        props = onnx.load(str(p), load_external_data=False).metadata_props
        meta = [(e.key, e.value) for e in props]
    except Exception as exc:  # noqa: BLE001 - onnx and protobuf raise their own types for a broken file
        raise PolicyLoadError(f"{p}: not a loadable ONNX model: {one_line(exc)}") from None
    text = None
    for key, value in meta:
        if not key.lower().startswith("wheelleg"):
            continue  # another tool's metadata (a producer's, say)
        if key != ONNX_METADATA_KEY:
            raise PolicyLoadError(f"{p}: unknown metadata key {short_repr(key)}; allowed wheelleg keys: "
                                  f"[{ONNX_METADATA_KEY!r}] (a misspelt key would be ignored, and the policy run "
                                  "without what it says)")
        if text is not None:
            raise PolicyLoadError(f"{p}: metadata key {ONNX_METADATA_KEY!r} given twice; allowed once")
        text = value
    if text is None:
        return None
    try:
        return FilterSpec.from_json(text)
    except ValueError as exc:
        raise PolicyLoadError(f"{p}: bad {ONNX_METADATA_KEY} metadata: {one_line(exc, 800)}") from None


def _last_dim(shape: Any) -> int | None:
    d = shape[-1] if shape else None
    return d if isinstance(d, int) else None


class _History:
    """The observation filters of a policy with history (``wheelleg.learned.history``), one stream per batch row: a new
    batch size starts fresh streams, ``reset()`` starts a new episode. Without a spec, observations pass as
    they are. A preview policy (its spec names ``preview_distances_m``) takes the robot's 30 values followed by
    the terrain preview; :meth:`env_requirements` says how to build the env that gives it (the evaluation asks,
    as it does ``mpc``), and ``wheelleg deploy --map`` appends it from a map."""

    filter_spec: Any = None
    _filter: Any = None
    _residual: Any = None
    #: the RobotSpec a residual policy's base controller runs on (load_policy's ``robot``; the paper's if None)
    robot: Any = None

    @property
    def preview_distances_m(self) -> tuple[float, ...] | None:
        """Where the policy's terrain preview samples (m ahead of each wheel), or None without one."""
        return None if self.filter_spec is None else self.filter_spec.preview_distances_m

    @property
    def obs_size(self) -> int:
        """Values :meth:`predict` takes: the robot's observation, and the terrain preview of a preview policy."""
        return OBS_DIM + (0 if self.filter_spec is None else self.filter_spec.preview_size)

    def env_requirements(self) -> dict[str, Any]:
        """Env arguments the policy needs beyond the scenario's: the terrain preview at its distances, or none."""
        return {} if self.filter_spec is None else self.filter_spec.env_requirements()

    @property
    def input_size(self) -> int:
        """Values the model itself takes: the observation, and its filtered copies if it has filters."""
        return self.obs_size if self.filter_spec is None else self.filter_spec.features(self.obs_size)

    def _check_obs(self, obs: np.ndarray) -> None:
        if obs.shape[-1] != self.obs_size:
            preview = self.preview_distances_m
            raise ValueError(f"observation must have {self.obs_size} values"
                             + ("" if preview is None else f" (the robot's {OBS_DIM} and a terrain preview of "
                                f"{len(preview)} points per wheel: build the env with {self.env_requirements()})")
                             + f"; got shape {obs.shape}")

    #: the model's input of the last :meth:`predict` (n, :attr:`input_size`): what ``wheelleg.eval.attribution`` reads
    last_features: np.ndarray | None = None

    def _features(self, batch: np.ndarray) -> np.ndarray:
        if self.filter_spec is None:
            out = batch
        else:
            from wheelleg.learned.history import ObservationFilter

            if self._filter is None or self._filter.n != batch.shape[0]:
                self._filter = ObservationFilter(self.filter_spec, self.obs_size, batch.shape[0])
            out = self._filter(batch)
        self.last_features = out
        return out

    @property
    def residual(self) -> Any:
        """The ``wheelleg.learned.residual.ResidualSpec`` of a residual policy (its output is added to a controller's
        action, which :meth:`predict` computes), or None."""
        return None if self.filter_spec is None else self.filter_spec.residual

    def _compose(self, batch: np.ndarray, act: np.ndarray, episode_start: Any) -> np.ndarray:
        """The action to send for the model's output ``act`` (n, 4) on observations ``batch`` (n, obs_size):
        ``act`` itself, or for a residual policy the base controller's action plus the residual."""
        if self.residual is None:
            return act
        if self._residual is None:
            from wheelleg.learned.residual import ResidualAction

            self._residual = ResidualAction(self.residual, robot=self.robot)
        return self._residual.compose(batch, act, episode_start)

    def reset(self) -> None:
        if self._filter is not None:
            self._filter.reset()
        if self._residual is not None:
            self._residual.reset()


class OnnxPolicy(_History):
    """An exported policy (normalisation folded in): :meth:`predict` takes the robot's 30 observations (n, 30)
    and returns actions (n, 4) in [-1, 1].

    onnxruntime only parses the graph: no code runs on load. The graph must have one float32 input named
    ``obs`` and an output of shape (n, 4), as ``wheelleg export`` writes it. Its input is (n, 30) for a policy
    without observation history; with history (metadata ``wheelleg.obs_filter``, e.g. the committed policy)
    it is (n, 30 x (1 + k)), the observation and its k filtered copies, which this loader computes from the 30
    observations it is given (the same filters as evaluation and deployment).
    """

    def __init__(self, path: str | Path):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ONNX policy {self.path} not found")
        from wheelleg.learned.history import one_line

        self.filter_spec = onnx_filter_spec(self.path)  # the file's size and its metadata, before the session
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
            raise PolicyLoadError(f"{self.path}: not a loadable ONNX model: {one_line(exc)}") from None
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or inputs[0].name != "obs":
            raise PolicyLoadError(
                f"{self.path}: expected one input named 'obs'; got {[(i.name, i.shape) for i in inputs]}"
            )
        if inputs[0].type != "tensor(float)":
            raise PolicyLoadError(f"{self.path}: input 'obs' must be float32; got {inputs[0].type}")
        want = self.input_size
        if len(inputs[0].shape) != 2 or _last_dim(inputs[0].shape) != want:
            raise PolicyLoadError(
                f"{self.path}: input 'obs' has shape {inputs[0].shape}; the robot gives (n, {OBS_DIM}) observations"
                + ("" if self.filter_spec is None else f" and the policy's {len(self.filter_spec.taus_s)} "
                   f"observation filters make (n, {want})")
            )
        if not outputs or len(outputs[0].shape) != 2 or _last_dim(outputs[0].shape) not in (ACT_DIM, None):
            raise PolicyLoadError(
                f"{self.path}: output shape {outputs[0].shape if outputs else None}; the robot takes (n, {ACT_DIM}) "
                "cylinder speed actions"
            )
        self.input_name = "obs"
        self.output_name = outputs[0].name
        self.observation_shape = (self.obs_size,)
        self.action_shape = (ACT_DIM,)

    def model_action(self, features: np.ndarray) -> np.ndarray:
        """The model's output (n, 4) in [-1, 1] for inputs ``features`` (n, :attr:`input_size`): the observation
        and its filtered copies, as :meth:`predict` computes them (a residual policy's residual, before it is
        composed with its base)."""
        act = self.session.run([self.output_name], {self.input_name: np.asarray(features, dtype=np.float32)})[0]
        if act.shape[-1] != ACT_DIM:
            raise PolicyLoadError(f"{self.path}: the graph returned {act.shape[-1]} actions; the robot takes {ACT_DIM}")
        return np.clip(act, -1.0, 1.0)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        self._check_obs(batch)
        act = self._compose(batch, self.model_action(self._features(batch)), episode_start)
        return (act[0] if single else act), state


#: Module names of classes pickled in SB3 zips saved before the rooms were installed under one namespace: an
#: old zip's ``policy_class`` (e.g. ``train.symmetric.MirrorActorCriticPolicy``) is read under its new name.
LEGACY_MODULES: dict[str, str] = {f"{old}.{m}": f"wheelleg.{old}.{m}" for old, mods in (
    ("train", ("symmetric", "imitation", "train")),
    ("baselines", ("base", "mpc", "exact", "pid", "nsga2", "paper")),
) for m in mods}
LEGACY_MODULES.update({"baselines.policy": "wheelleg.learned.policy", "baselines.history": "wheelleg.learned.history",
                       "baselines.residual": "wheelleg.learned.residual"})


def legacy_custom_objects(path: str | Path) -> dict[str, Any]:
    """SB3 ``custom_objects`` for a zip whose pickled entries name a module of :data:`LEGACY_MODULES`: each such
    entry unpickled with the module renamed (the pickle would run anyway: the caller allowed it). Empty for a
    zip that names none, or that is not a readable SB3 zip (the load then says what is wrong)."""
    import base64
    import io
    import json
    import pickle
    import zipfile

    class _Renamed(pickle.Unpickler):
        def find_class(self, module: str, name: str) -> Any:
            return super().find_class(LEGACY_MODULES.get(module, module), name)

    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except Exception:  # noqa: BLE001 - not an SB3 zip: the load itself reports it
        return {}
    out: dict[str, Any] = {}
    for key, entry in data.items():
        if not (isinstance(entry, dict) and entry.get("__module__") in LEGACY_MODULES and ":serialized:" in entry):
            continue
        out[key] = _Renamed(io.BytesIO(base64.b64decode(entry[":serialized:"]))).load()  # noqa: S301
    return out


class SB3Policy(_History):
    """An SB3 model (zip) with its VecNormalize observation statistics applied, if any, and its observation
    filters (``obs_filter.json`` beside the zip, ``wheelleg.learned.history``) run on the observations, if it has them."""

    def __init__(self, path: str | Path, vecnormalize_path: str | Path | None = None):
        self.path = Path(path)
        self.model = None
        errors = []
        for algo in ALGOS:
            try:
                self.model = algo_class(algo).load(str(path), device="cpu",
                                                   custom_objects=legacy_custom_objects(path) or None)
                self.algo = algo
                break
            except Exception as exc:  # noqa: BLE001 - try the next algorithm class
                errors.append(f"{algo}: {type(exc).__name__}")
        if self.model is None:
            raise PolicyLoadError(f"{path} is not an SB3 model of any of {list(ALGOS)} ({'; '.join(errors)}); "
                                  f"{RAN_WARNING}")
        vn = Path(vecnormalize_path) if vecnormalize_path else self.path.parent / "vecnormalize.pkl"
        zoo_spec = None
        if not vecnormalize_path and not vn.exists():  # an rl_zoo3 run keeps them in <run>/<env>/ (zoo_run)
            from wheelleg.learned.zoo_run import zoo_policy_files
            from wheelleg_env.geometry import GEOMETRY

            zoo_vn, zoo_spec = zoo_policy_files(self.path, GEOMETRY.control_period_s)
            vn = zoo_vn or vn
        self.obs_rms = None
        if vn.exists():
            import pickle

            try:
                with open(vn, "rb") as fh:
                    venv = pickle.load(fh)  # noqa: S301 - allowed explicitly by the caller
                self.obs_rms, self.clip_obs, self.epsilon = venv.obs_rms, venv.clip_obs, venv.epsilon
                self.norm_obs = bool(venv.norm_obs)
            except Exception as exc:  # noqa: BLE001 - whatever the pickle was, say what it did
                raise PolicyLoadError(f"{vn} is not an SB3 VecNormalize ({type(exc).__name__}: {exc}); "
                                      f"{RAN_WARNING}") from None
        from wheelleg.learned.history import FilterSpec

        try:
            self.filter_spec = FilterSpec.beside(self.path) or zoo_spec
        except ValueError as exc:
            from wheelleg.learned.history import one_line

            raise PolicyLoadError(f"{self.path}: bad observation filter file beside it: {one_line(exc, 800)}") from None
        obs_dim = self.model.observation_space.shape[0]
        want = self.input_size
        if obs_dim != want or self.model.action_space.shape[0] != ACT_DIM:
            raise PolicyLoadError(f"{path}: policy spaces ({obs_dim} -> {self.model.action_space.shape[0]}) do not "
                                  f"match the robot ({want} -> {ACT_DIM}"
                                  + ("" if self.filter_spec is None else " with its observation filters") + f"); "
                                  f"{RAN_WARNING}")
        # what predict() takes: the robot's observations (the filters above make the model's wider input)
        from gymnasium import spaces

        self.observation_space = spaces.Box(-np.inf, np.inf, (self.obs_size,), np.float32)
        self.observation_shape = (self.obs_size,)
        self.action_space = self.model.action_space

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None or not self.norm_obs:
            return obs
        return np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                       -self.clip_obs, self.clip_obs).astype(np.float32)

    def model_action(self, features: np.ndarray) -> np.ndarray:
        """The model's deterministic output (n, 4) in [-1, 1] for inputs ``features`` (n, :attr:`input_size`),
        before normalisation (as :meth:`OnnxPolicy.model_action`)."""
        act, _ = self.model.predict(self.normalize(np.asarray(features, dtype=np.float32)), deterministic=True)
        return np.clip(act, -1.0, 1.0)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        raw = np.asarray(observation, dtype=np.float32)
        self._check_obs(raw)
        obs = self.normalize(self._features(raw.reshape(-1, self.obs_size)).reshape(*raw.shape[:-1], -1))
        act, state = self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        act = np.clip(act, -1.0, 1.0)
        act = self._compose(raw.reshape(-1, self.obs_size), act.reshape(-1, ACT_DIM), episode_start).reshape(act.shape)
        return act.astype(np.float32), state


def resolve_policy_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():
        for name in ("model.onnx", "best_model.zip", "model.zip"):
            if (p / name).exists():
                return p / name
        raise FileNotFoundError(f"no model.onnx, best_model.zip or model.zip in {p}")
    if not p.exists():
        raise FileNotFoundError(f"policy file {p} does not exist (give an .onnx file, an SB3 .zip or a policy dir)")
    return p


def _check_period(policy: Any, robot: Any) -> Any:
    """A policy with observation filters runs them at the control period it was trained at: refuse another.
    A residual policy's base controller runs on ``robot``."""
    policy.robot = robot
    spec = policy.filter_spec
    period = getattr(robot, "control_period_s", None)
    if spec is not None and period is not None and abs(spec.dt_s - float(period)) > 1e-9:
        raise PolicyLoadError(f"{policy.path}: its observation filters were trained at a {spec.dt_s * 1000:g} ms "
                              f"control period; this robot runs at {float(period) * 1000:g} ms")
    return policy


def policy_env_requirements(path: str | Path) -> dict[str, Any]:
    """The env arguments a policy file needs (a preview policy's terrain preview), read from its filter spec
    (ONNX metadata, ``obs_filter.json`` beside a zip, or a zoo run's ``config.yml``) without loading the model:
    nothing is unpickled."""
    from wheelleg.learned.history import FilterSpec, one_line

    p = resolve_policy_path(path)
    if p.suffix == ".onnx":  # the same check as OnnxPolicy's
        spec = onnx_filter_spec(p)
        return {} if spec is None else spec.env_requirements()
    try:
        spec = FilterSpec.beside(p)
        if spec is None:  # a zoo run's model: its config.yml (read as data) says
            from wheelleg.learned.zoo_run import zoo_policy_files

            spec = zoo_policy_files(p, 1.0)[1]  # the period does not change what the env must give
    except ValueError as exc:
        raise PolicyLoadError(f"{p}: bad observation filter spec: {one_line(exc, 800)}") from None
    except FileNotFoundError as exc:  # a zoo run's statistics missing (zoo_policy_files says which)
        raise PolicyLoadError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - a config.yml that does not parse, say
        raise PolicyLoadError(f"{p}: unreadable observation filter spec: {type(exc).__name__}: "
                              f"{one_line(exc)}") from None
    return {} if spec is None else spec.env_requirements()


def load_policy(path: str | Path, robot: Any = None, allow_pickle: bool = False):
    """A predict-style controller from an ONNX file, an SB3 zip (``allow_pickle=True`` only) or a directory."""
    p = resolve_policy_path(path)
    if p.suffix == ".onnx":
        return _check_period(OnnxPolicy(p), robot)
    if p.suffix == ".zip":
        if not allow_pickle:
            raise PolicyLoadError(
                f"{p} is a Stable-Baselines3 zip, which is a pickle: loading it runs code from the file. Export it "
                f"to ONNX (`wheelleg export`) or pass --allow-pickle (allow_pickle=True) if you trust it"
            )
        return _check_period(SB3Policy(p), robot)
    raise PolicyLoadError(f"unknown policy format {p.suffix!r}; allowed: .onnx (safe), .zip (SB3, --allow-pickle)")
