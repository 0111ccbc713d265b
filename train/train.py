"""Training of Stable-Baselines3 policies on the wheel-leg envs (``wheelleg train``).

Hyper-parameters come from ``train/hyperparams/<algo>.yml`` keyed by env id (rl-baselines3-zoo's format);
command-line values override them. A run directory ``{env}__{algo}__{seed}__{time}`` receives the model, the
VecNormalize statistics beside it, the best model by a deterministic EvalCallback on a separate env,
checkpoints, the exact command, the resolved config, package versions, and wall time and steps/s.
"""

from __future__ import annotations

import dataclasses
import re
import json
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from wheelleg.learned.policy import ALGOS, algo_class
from wheelleg.train.imitation import ImitationConfig
from wheelleg.train.zoo import SymmetriseObsRms
from wheelleg_env.literal import parse_literal

HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"
#: a command-line value that is taken as a plain string when it is not a literal (a name, a path, a dotted id)
#: zoo keys that are not model kwargs
_NON_MODEL_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "mix_envs", "noise_type",
                   "obs_history_s", "noise_std", "frame_stack", "env_wrapper", "vec_env_wrapper", "callback"}
#: the keys of the project file beside zoo's (``<algo>.extras.yml``, :mod:`wheelleg.train.zoo`)
EXTRA_KEYS = {"mix_envs", "obs_history_s"}


def load_hyperparams(algo: str, env_id: str, directory: Path | None = None) -> dict[str, Any]:
    """The entry of ``env_id`` in ``<algo>.yml`` (zoo's file) updated by its entry in ``<algo>.extras.yml`` (the
    project's keys zoo has none for: :data:`EXTRA_KEYS`), if that file has one."""
    directory = HYPERPARAMS_DIR if directory is None else Path(directory)
    path = directory / f"{algo}.yml"
    with open(path) as fh:
        table = yaml.safe_load(fh)
    if env_id not in table:
        raise ValueError(f"{path} has no entry for {env_id!r}; entries: {sorted(table)}")
    hp = dict(table[env_id])
    extras_path = directory / f"{algo}.extras.yml"
    if extras_path.exists():
        with open(extras_path) as fh:
            extras = (yaml.safe_load(fh) or {}).get(env_id) or {}
        unknown = sorted(set(extras) - EXTRA_KEYS)
        if unknown:
            raise ValueError(f"{extras_path} {env_id}: unknown key(s) {unknown}; allowed: {sorted(EXTRA_KEYS)} "
                             f"(everything else belongs in {path.name})")
        hp.update(extras)
    return hp


def _literal(value: Any, what: str) -> Any:
    """zoo writes some values as Python source strings (policy_kwargs, normalize): parsed as literals, never run."""
    if isinstance(value, str):
        return parse_literal(value, what)
    return value


@dataclass
class TrainConfig:
    """Everything a run needs; each field is a ``wheelleg train`` flag (``wheelleg.train.flags``: its docstring is the
    flag's help) and a key of a recipe (``train/recipes/<name>.yml``)."""

    algo: str = "ppo"
    """SB3 algorithm: ppo, sac, td3 or tqc (sb3-contrib)."""
    env_id: str = field(default="WheelLeg-Course-v0", metadata={"aliases": ("--env",)})
    """Gymnasium id of the main env (its hyper-parameter entry is used)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Overrides of the YAML env_kwargs for the main env; the reward's (its weights and scales, the training-only
    ``termination_penalty``) go to the mix workers too, so that one VecEnv has one reward."""
    realism: str | None = None
    """The robot as built in every training env: a preset (``ideal``, ``prototype``) or a preset file
    (``wheelleg_env.realism``); it replaces the YAML's ``domain_randomization`` (a randomised preset draws its
    own ranges at every reset). None: the YAML's envs as they are."""
    timesteps: int | None = None
    """Total env steps (default: the YAML's n_timesteps)."""
    seed: int = 0
    """Seed of the run (envs, policy init)."""
    n_envs: int | None = None
    """Workers of the main env (default: YAML); mix_envs workers come on top."""
    vec_env: str = field(default="dummy", metadata={"choices": ("dummy", "subproc")})
    """dummy (one process) or subproc (one process per worker)."""
    run_dir: str = "runs"
    """Parent folder of the run directory."""
    eval_freq: int = 25_000
    """Env steps between deterministic evaluations (EvalCallback)."""
    eval_episodes: int = 4
    """Episodes per evaluation."""
    checkpoint_freq: int = 100_000
    """Env steps between checkpoints."""
    tensorboard: bool = False
    """Write TensorBoard logs into the run dir's ``logs/`` (beside ``progress.csv``, always written)."""
    progress_bar: bool = field(default=True, metadata={"aliases": ("--progress",)})
    """SB3's progress bar."""
    no_mix: bool = False
    """Ignore the YAML's mix_envs (train on the main env only)."""
    no_residual: bool = False
    """Ignore the YAML's residual action (``env_wrapper: wheelleg.train.zoo.ResidualOnController``): the policy's output is
    the action itself. Imitation on the YAML's residual is refused: add this, or choose the residual (``residual``).
    """
    residual: dict[str, Any] | None = None
    """A residual action over the YAML's (``wheelleg.learned.residual.ResidualSpec``: ``base``, ``scale``, ``heave``,
    ``base_params``, ``part``), e.g. ``base=exact scale=2.0 heave=true``; None = the YAML's. Given here, imitation
    learns the residual that composes the expert's action on that base (``wheelleg.train.imitation``)."""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    """Overrides of model hyper-parameters (key=value)."""
    imitation: ImitationConfig | None = None
    """DAgger imitation of a baseline before RL (``wheelleg.train.imitation.ImitationConfig``; PPO only); None = none.
    Recorded in ``config.json`` under ``train_config.imitation``."""
    log_std_after_imitation: float = -2.5
    """PPO's action log-std after imitation (the exploration noise RL fine-tuning starts from)."""
    obs_history_s: tuple[float, ...] | None = field(default=None, metadata={"aliases": ("--obs-history",)})
    """Time constants (s) of exponential filters of the observation appended to it (``wheelleg.learned.history``),
    saved beside the model and in its ONNX; None = the YAML's ``obs_history_s`` (none if it has none), () (the
    flag with no value) = none."""
    obs_attitude_source: str = field(default="imu", metadata={"aliases": ("--obs-attitude",)})
    """The attitude estimate in front of the policy (``wheelleg.learned.history.FilterSpec.attitude_source``):
    ``imu`` (the sensor's roll and pitch as they arrive), ``legs`` or ``calibrated`` (the scripted controllers'
    estimates, ``wheelleg.baselines.attitude``); saved with the filters, so it runs wherever the policy does. An
    imitation expert then reads the same estimate (give it no ``attitude_source`` of its own)."""
    init_from: str | None = None
    """Start from this SB3 PPO model zip (its vecnormalize.pkl beside it), e.g. an imitation run."""
    critic_warmup_steps: int = 0
    """Env steps of RL with the actor frozen (value function only) at the start; for fine-tuning."""
    run_name: str | None = None
    """Name of the run directory under ``run_dir`` (default ``{env}__{algo}__{seed}__{time}``)."""
    resume: bool = False
    """Continue the run in ``run_dir/run_name`` from its latest checkpoint to ``timesteps`` (a run finished at
    that many is left as it is; one finished at fewer goes on from its last checkpoint). Needs ``run_name``; RL
    from scratch or ``init_from`` only (not imitation)."""
    torch_threads: int | None = None
    """torch intra-op threads (None: torch's default, one per core)."""


def _env_factory(env_id: str, kwargs: dict[str, Any], seed: int, rank: int, residual: Any = None):
    def make():
        import gymnasium as gym
        from stable_baselines3.common.monitor import Monitor

        import wheelleg_env  # noqa: F401

        env = gym.make(env_id, **kwargs)
        if residual is not None:  # the residual action (zoo's env_wrapper wheelleg.train.zoo.ResidualOnController)
            from wheelleg.train.zoo import ResidualOnController

            env = ResidualOnController(env, **residual.to_dict())
        env = Monitor(env)
        env.reset(seed=seed + rank)
        env.action_space.seed(seed + rank)
        return env

    return make


def make_vec_env(specs: list[tuple[str, dict[str, Any], int]], seed: int, vec_env: str, residual: Any = None):
    """A VecEnv of ``specs`` (env id, kwargs, workers); ``residual`` (a ``wheelleg.learned.residual.ResidualSpec``) makes
    every worker's action a residual on its controller."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factories, rank = [], 0
    for env_id, kwargs, n in specs:
        for _ in range(n):
            factories.append(_env_factory(env_id, kwargs, seed, rank, residual))
            rank += 1
    if vec_env == "subproc":
        return SubprocVecEnv(factories, start_method="fork")
    if vec_env != "dummy":
        raise ValueError(f"--vec-env must be dummy or subproc; got {vec_env!r}")
    return DummyVecEnv(factories)


def versions() -> dict[str, str]:
    """Versions of what produced a run: the evaluation's (:func:`wheelleg.eval.runner.versions`) and the learning stack's."""
    import torch

    from wheelleg.eval.runner import versions as result_versions

    out = result_versions(("stable_baselines3", "sb3_contrib"))
    out["torch"] = torch.__version__  # the build too (+cpu), which the distribution's version leaves out
    return out


def SaveVecNormalizeOnBest(path: Path):  # noqa: N802 - a callback factory
    """An EvalCallback ``callback_on_new_best`` that saves the VecNormalize statistics beside the best model,
    so the best model is always paired with the normalisation it was scored with."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    class _Save(BaseCallback):
        def _on_step(self) -> bool:
            env = self.model.get_vec_normalize_env()
            if isinstance(env, VecNormalize):
                path.parent.mkdir(parents=True, exist_ok=True)
                env.save(str(path))
            return True

    return _Save()


def FirstRewardsLog(path: Path, n: int = 1000):  # noqa: N802 - a callback factory
    """Saves the first ``n`` rewards the training envs return (all workers, in order), for determinism checks."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Log(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rewards: list[float] = []

        def _on_step(self) -> bool:
            if len(self.rewards) < n:
                self.rewards.extend(float(r) for r in self.locals["rewards"])
                if len(self.rewards) >= n:
                    np.save(path, np.asarray(self.rewards[:n]))
            return True

    return _Log()


def resolve_policy(name: Any, algo: str) -> Any:
    """A policy of the YAML (``policy:``): SB3's own aliases as they are, or one of ``wheelleg.train.symmetric``'s, by its
    alias (``MirrorMlpPolicy``: the run's algorithm's) or its dotted class path
    (``wheelleg.train.symmetric.MirrorActorCriticPolicy``, ``...MirrorSACPolicy``: the spelling zoo imports). Nothing is
    imported by name."""
    if isinstance(name, str) and "." in name:
        from wheelleg.train.symmetric import DOTTED_POLICY_CLASSES, MIRROR_POLICIES

        if name not in DOTTED_POLICY_CLASSES:
            raise ValueError(f"unknown policy {name!r}; allowed dotted paths: {sorted(DOTTED_POLICY_CLASSES)}")
        if DOTTED_POLICY_CLASSES[name] != algo:
            want = MIRROR_POLICIES.get(algo)
            hint = f"use {want.__module__}.{want.__name__} (or MirrorMlpPolicy)" if want else \
                f"algorithms: {sorted(MIRROR_POLICIES)}"
            raise ValueError(f"policy {name!r} is {DOTTED_POLICY_CLASSES[name]}'s, not {algo}'s: {hint}")
        return MIRROR_POLICIES[algo]
    if isinstance(name, str) and name.startswith("Mirror"):
        from wheelleg.train.symmetric import POLICY_CLASSES

        if name not in POLICY_CLASSES:
            raise ValueError(f"unknown policy {name!r}; allowed: MlpPolicy and SB3's aliases, {list(POLICY_CLASSES)}")
        if algo not in POLICY_CLASSES[name]:
            raise ValueError(f"policy {name!r} has no {algo} version; algorithms: {sorted(POLICY_CLASSES[name])}")
        return POLICY_CLASSES[name][algo]
    return name


def CriticWarmup(steps: int):  # noqa: N802 - a callback factory
    """Freezes the actor (policy net, action net, log-std) for the first ``steps`` env steps of RL.

    After imitation the actor is good and the critic is untrained; PPO's first updates would otherwise follow
    advantages from a random value function and undo the imitation. Separate pi/vf nets make this clean.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class _Warmup(BaseCallback):
        def _actor_params(self):
            p = self.model.policy
            return [*p.mlp_extractor.policy_net.parameters(), *p.action_net.parameters(), p.log_std]

        def _set(self, trainable: bool) -> None:
            for param in self._actor_params():
                param.requires_grad_(trainable)

        def _on_training_start(self) -> None:
            self._set(False)

        def _on_step(self) -> bool:
            if self.num_timesteps >= steps:
                self._set(True)
            return True

    return _Warmup()


#: Env arguments that shape the observation (the terrain preview): the mix workers take the main env's.
PREVIEW_ENV_KEYS = ("terrain_preview", "terrain_preview_distances_m", "preview_error")
#: Env arguments that define the reward: given on the command line (``--env-kwargs``), every worker takes them, over
#: what a YAML mix entry sets (its own values stand when the command line gives none).
REWARD_ENV_KEYS = ("level_weight", "level_scale_deg", "tilt_weight", "virtual_leg_weight", "com_height_weight",
                   "com_height_scale_m", "action_rate_weight", "termination_penalty")


def worker_specs(cfg: TrainConfig, hp: dict[str, Any], n_envs: int) -> list[tuple[str, dict[str, Any], int]]:
    """The training VecEnv's workers, (env id, env kwargs, count) each: the main env's (the YAML's env_kwargs with
    the command line's over them), then, unless ``no_mix``, the YAML's mix workers with the main env's preview
    (:data:`PREVIEW_ENV_KEYS`) and the command line's reward (:data:`REWARD_ENV_KEYS`)."""
    env_kwargs = {**hp.get("env_kwargs", {}), **cfg.env_kwargs}
    specs = [(cfg.env_id, env_kwargs, n_envs)]
    if not cfg.no_mix:
        # one VecEnv gives one observation: the main env's terrain preview goes to every worker (in situ: flat)
        same_obs = {k: v for k, v in env_kwargs.items() if k in PREVIEW_ENV_KEYS}
        reward = {k: v for k, v in cfg.env_kwargs.items() if k in REWARD_ENV_KEYS}
        for mix in hp.get("mix_envs", []) or []:
            specs.append((mix["id"], {**same_obs, **dict(mix.get("env_kwargs", {})), **reward},
                          int(mix.get("n_envs", 1))))
    if cfg.realism is not None:  # every worker on the robot as built, instead of the YAML's randomisation
        from wheelleg_env.realism import resolve

        resolve(cfg.realism)  # an unknown preset or a bad file is refused before any env is built
        specs = [(env_id, {**kwargs, "domain_randomization": False, "realism": cfg.realism}, n)
                 for env_id, kwargs, n in specs]
    return specs


def _resolve_residual(cfg: TrainConfig, hp: dict[str, Any], where: str) -> Any:
    """The run's residual action (a ``wheelleg.learned.residual.ResidualSpec``, or None): the YAML's (its
    ``env_wrapper``, checked even when it is not used), none with ``no_residual``, or ``cfg.residual``. Refuses
    the two flags together, and imitation on the YAML's residual."""
    from wheelleg.train import zoo

    residual = zoo.residual_from_wrappers(hp.get("env_wrapper"), where)  # checked even when it is not used
    if cfg.no_residual and cfg.residual is not None:
        raise ValueError("no_residual and residual contradict each other: give one of them")
    if cfg.no_residual:
        residual = None
    elif cfg.residual is not None:
        from wheelleg.learned.residual import ResidualSpec

        residual = ResidualSpec.from_dict(dict(cfg.residual))
    elif residual is not None and cfg.imitation is not None:
        raise ValueError(f"{where}: its action is a residual on {residual.base} (env_wrapper {zoo.RESIDUAL_WRAPPER}); "
                         f"imitation would learn the residual on it: add --no-residual (recipe key no_residual: "
                         f"true) to learn the expert's actions themselves, or choose the residual with --residual "
                         f"base=NAME scale=S heave=BOOL")
    return residual


def _resolve_observation_history(hp: dict[str, Any], where: str) -> None:
    """Refuses the YAML's ``frame_stack``; the time constants of its observation-history ``vec_env_wrapper``
    become ``hp["obs_history_s"]`` (refused beside an ``obs_history_s`` of its own)."""
    from wheelleg.train import zoo

    if hp.get("frame_stack"):
        raise ValueError(f"{where}: frame_stack is not supported by wheelleg train; use obs_history_s / "
                         f"{zoo.OBSERVATION_HISTORY} (exponential filters of the observation)")
    wrapper_history = zoo.history_from_wrappers(hp.get("vec_env_wrapper"), where)
    if wrapper_history is not None and hp.get("obs_history_s") is not None:
        raise ValueError(f"{where}: observation filters given twice (obs_history_s and {zoo.OBSERVATION_HISTORY})")
    if wrapper_history is not None:
        hp["obs_history_s"] = list(wrapper_history)


def _normalize_kwargs(cfg: TrainConfig, hp: dict[str, Any]) -> dict[str, Any] | None:
    """VecNormalize's arguments from the YAML's ``normalize`` (None: no normalisation)."""
    normalize = _literal(hp.get("normalize", False), f"{cfg.algo}.yml {cfg.env_id} normalize")
    return normalize if isinstance(normalize, dict) else ({} if normalize else None)


def _model_kwargs(cfg: TrainConfig, hp: dict[str, Any], where: str) -> dict[str, Any]:
    """The model's keyword arguments: the YAML's model keys with ``cfg.hyperparams`` over them (a ``policy`` there
    replaces the YAML's in ``hp``); a bad schedule string is refused here, before any env is built."""
    from wheelleg.train import zoo

    overrides = dict(cfg.hyperparams)
    if "policy" in overrides:  # --hyperparams policy=NAME chooses the policy class like the YAML's key
        hp["policy"] = overrides.pop("policy")
    model_kwargs = {k: v for k, v in hp.items() if k not in _NON_MODEL_KEYS}
    model_kwargs.update(overrides)
    if "policy_kwargs" in model_kwargs:
        model_kwargs["policy_kwargs"] = _literal(model_kwargs["policy_kwargs"], "policy_kwargs")
    zoo.schedules(model_kwargs, where)  # a bad schedule string is refused before any env is built
    return model_kwargs


def _run_directory(cfg: TrainConfig) -> Path:
    """``run_dir/run_name``, or ``run_dir/{env}__{algo}__{seed}__{time}`` without a run name."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(cfg.run_dir) / (cfg.run_name or f"{cfg.env_id}__{cfg.algo}__{cfg.seed}__{stamp}")


def _finished(run_dir: Path, timesteps: int) -> bool:
    """Whether ``run_dir`` holds a run finished at ``timesteps`` steps or more (nothing to continue)."""
    done = run_dir / "train_stats.json"
    return (done.exists() and (run_dir / "model.zip").exists()
            and int(json.loads(done.read_text())["timesteps"]) >= timesteps)


def _check_obs_attitude(cfg: TrainConfig, residual: Any) -> None:
    """Refuses an unknown ``obs_attitude_source``, one beside a residual action (its base reads the raw
    observation) and an imitation expert with an estimate of its own on top of the policy's (it would apply
    twice), before any env is built."""
    from wheelleg.baselines.attitude import check_source

    try:
        check_source(cfg.obs_attitude_source)
    except ValueError as exc:
        raise ValueError(f"--obs-attitude: {exc}") from None
    if cfg.obs_attitude_source == "imu":
        return
    if residual is not None:
        raise ValueError(f"--obs-attitude {cfg.obs_attitude_source}: the action is a residual on {residual.base}, "
                         "whose base reads the observation as it arrives; use --no-residual or give the base its "
                         "own attitude_source")
    expert_source = (cfg.imitation.expert_params or {}).get("attitude_source") if cfg.imitation else None
    if expert_source not in (None, "imu"):
        raise ValueError(f"--obs-attitude {cfg.obs_attitude_source}: the imitation expert reads the policy's "
                         f"estimate already; drop its attitude_source={expert_source!r}")


def _make_envs(cfg: TrainConfig, hp: dict[str, Any], specs: list[tuple[str, dict[str, Any], int]], residual: Any,
               norm_kwargs: dict[str, Any] | None, model_kwargs: dict[str, Any], run_dir: Path) -> tuple[Any, Any, Any]:
    """The training VecEnv of ``specs`` and a one-worker evaluation env of the main env (seeds from ``seed +
    10000``), both with the observation filters (their spec written to the run dir and its ``best/``) and, with
    ``norm_kwargs``, VecNormalize (the evaluation's statistics frozen, its rewards raw); returns the two and the
    filters' ``FilterSpec`` (None: none)."""
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_vec_env(specs, cfg.seed, cfg.vec_env, residual)
    eval_env = make_vec_env([(cfg.env_id, specs[0][1], 1)], cfg.seed + 10_000, "dummy", residual)
    history = cfg.obs_history_s if cfg.obs_history_s is not None else hp.get("obs_history_s")
    from wheelleg.learned.history import FilterSpec, VecObservationFilter

    # the filters, and a terrain preview if the env has one (it passes them unfiltered; the spec records it)
    filter_spec = FilterSpec.for_env(venv, history or (), cfg.obs_attitude_source)
    if filter_spec is not None:
        venv, eval_env = VecObservationFilter(venv, filter_spec), VecObservationFilter(eval_env, filter_spec)
        for d in (run_dir, run_dir / "best"):
            d.mkdir(parents=True, exist_ok=True)
            filter_spec.write_to(d)
    if norm_kwargs is not None:
        venv = VecNormalize(venv, gamma=float(model_kwargs.get("gamma", 0.99)), **norm_kwargs)
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                norm_obs=norm_kwargs.get("norm_obs", True))
    return venv, eval_env, filter_spec


def _write_run_record(run_dir: Path, cfg: TrainConfig, hp: dict[str, Any], model_kwargs: dict[str, Any],
                      specs: list[tuple[str, dict[str, Any], int]], norm_kwargs: dict[str, Any] | None,
                      filter_spec: Any, residual: Any, timesteps: int, command: list[str] | None) -> None:
    """``config.json`` (the resolved configuration and the package versions) and ``command.txt`` (the command,
    ``sys.argv`` by default)."""
    config = {
        "train_config": dataclasses.asdict(cfg),
        "policy": str(hp.get("policy", "MlpPolicy")),
        "hyperparams": {k: (repr(v) if k == "action_noise" else v) for k, v in model_kwargs.items()},
        "envs": [{"id": e, "env_kwargs": k, "n_envs": n} for e, k, n in specs],
        "normalize": norm_kwargs,
        "obs_history": None if filter_spec is None else json.loads(filter_spec.to_json()),
        "residual": None if residual is None else residual.to_dict(),
        "timesteps": timesteps,
        "versions": versions(),
    }
    (run_dir / "config.json").write_text(json.dumps(config, indent=2, default=str))
    cmd = command if command is not None else sys.argv
    (run_dir / "command.txt").write_text(shlex.join(cmd) + "\n")


def _make_model(Algo: Any, cfg: TrainConfig, hp: dict[str, Any], model_kwargs: dict[str, Any], venv: Any,  # noqa: N803
                filter_spec: Any, where: str, resume_from: Checkpoint | None) -> tuple[Any, Any]:
    """The model on ``venv`` (with ``resume_from``, that checkpoint's) and its policy (a class, or SB3's alias of
    one); a mirror policy is told the size of the trailing terrain preview."""
    from wheelleg.train import zoo

    policy = resolve_policy(hp.get("policy", "MlpPolicy"), cfg.algo)
    from wheelleg.train.symmetric import MIRROR_POLICIES

    if filter_spec is not None and filter_spec.preview_size and policy in MIRROR_POLICIES.values():
        # the mirror permutes the trailing preview by wheel (wheelleg_env.sensors.mirror_map)
        model_kwargs["policy_kwargs"] = {**model_kwargs.get("policy_kwargs", {}), "preview_size": filter_spec.preview_size}
    model = Algo(policy, venv, seed=cfg.seed, verbose=0, **zoo.schedules(model_kwargs, where))
    if resume_from is not None:
        model = resume_model(Algo, resume_from, venv, cfg.seed)
    return model, policy


def _set_run_logger(model: Any, cfg: TrainConfig, run_dir: Path, resume_from: Checkpoint | None) -> None:
    """Training logs (progress.csv, TensorBoard events) go to the run dir's ``logs/`` (``logs-from-<steps>/`` for
    a resumed segment); SB3's default logger would make a fresh SB3-<time> folder in the system's temp dir on
    every learn()."""
    from stable_baselines3.common.logger import configure as configure_logger

    logs = run_dir / ("logs" if resume_from is None else f"logs-from-{resume_from.steps}")  # one per segment
    model.set_logger(configure_logger(str(logs), ["csv", "tensorboard"] if cfg.tensorboard else ["csv"]))


def _callbacks(cfg: TrainConfig, policy: Any, eval_env: Any, total_envs: int, run_dir: Path, filter_spec: Any,
               resume_from: Checkpoint | None, after_eval: Any) -> tuple[list[Any], float]:
    """The training callbacks (the mirror-symmetric statistics for a policy class of the project's, the
    deterministic evaluation, timed checkpoints, the first rewards' log) and the wall time the run had spent
    before ``resume_from`` (its evaluations carried over)."""
    from stable_baselines3.common.callbacks import EvalCallback

    callbacks = [SymmetriseObsRms()] if not isinstance(policy, str) else []
    evaluation = EvalCallback(eval_env, best_model_save_path=str(run_dir / "best"), log_path=str(run_dir / "eval"),
                              eval_freq=max(1, cfg.eval_freq // total_envs), n_eval_episodes=cfg.eval_episodes,
                              deterministic=True, verbose=0, callback_after_eval=after_eval,
                              callback_on_new_best=SaveVecNormalizeOnBest(run_dir / "best" / "vecnormalize.pkl"))
    prior_wall_s = 0.0
    if resume_from is not None:
        prior_wall_s = _restore_history(evaluation, run_dir, resume_from)
    if filter_spec is not None:  # the checkpoints are policies too (rl-benchmark's learning curves load them)
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        filter_spec.write_to(run_dir / "checkpoints")
    callbacks += [
        evaluation,
        TimedCheckpoint(save_freq=max(1, cfg.checkpoint_freq // total_envs), save_path=str(run_dir / "checkpoints"),
                        prior_wall_s=prior_wall_s),
        FirstRewardsLog(run_dir / "first_rewards.npy"),
    ]
    return callbacks, prior_wall_s


def _load_initial_model(model: Any, venv: Any, init: Path) -> None:
    """The parameters of the model zip ``init`` into ``model``, and its VecNormalize statistics (beside it, if
    there are any) into ``venv``."""
    from stable_baselines3.common.vec_env import VecNormalize

    model.set_parameters(str(init), exact_match=True, device="cpu")
    stats_path = init.parent / "vecnormalize.pkl"
    if isinstance(venv, VecNormalize) and stats_path.exists():
        loaded = VecNormalize.load(str(stats_path), venv.venv)
        venv.obs_rms, venv.ret_rms = loaded.obs_rms, loaded.ret_rms


def _set_log_std(model: Any, value: float) -> None:
    """PPO's action log-std (the exploration noise) set to ``value``."""
    import torch as th

    with th.no_grad():
        model.policy.log_std.fill_(value)


def _imitation_selection(icfg: ImitationConfig) -> Any:
    """The closed-loop selection among the final fits (``select_on``; a ``wheelleg.train.selection.Selection``),
    checked now, not after the rollouts; None without ``select_on``."""
    if not icfg.select_on:
        return None
    from wheelleg.learned.predictor import check_spec
    from wheelleg.train.selection import Selection

    if icfg.final_fits < 2:
        raise ValueError(f"select_on chooses among the final fits: it needs final_fits >= 2; got {icfg.final_fits}")
    check_spec(icfg.select_reference)
    return Selection(icfg.select_on, icfg.select_reference, max_episode_s=icfg.select_max_episode_s)


def _save_candidate(j: int, model: Any, venv: Any, cfg: TrainConfig, filter_spec: Any, selection: Any,
                    run_dir: Path) -> None:
    """Final refit ``j`` as a policy of its own: ``candidates/fit-<j>/`` (model, statistics, filters,
    ONNX), ready for ``wheelleg benchmark --controllers policy:<dir>/model.onnx``; with a ``selection``, scored
    in closed loop (``selection.json`` beside it)."""
    from wheelleg.train.export import export_onnx
    from wheelleg.train.selection import FIGURES, json_entry

    out = run_dir / "candidates" / f"fit-{j}"
    out.mkdir(parents=True, exist_ok=True)
    _set_log_std(model, cfg.log_std_after_imitation)
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    if filter_spec is not None:
        filter_spec.write_to(out)
    export_onnx(out / "model.zip", out / "model.onnx")
    if selection is not None:
        entry = selection.add(j, f"policy:{out / 'model.onnx'}")
        (out / "selection.json").write_text(json.dumps(json_entry(entry), indent=2))
        if entry["misses"] is None:
            print(f"imitation final fit {j}: tipped over or struck its body on a validation scenario "
                  f"({', '.join(selection.scenarios)}): never kept", flush=True)
        else:
            print(f"imitation final fit {j}: above {selection.reference} on {entry['misses']} of "
                  f"{len(FIGURES) * len(selection.scenarios)} figures, closed-loop score {entry['score']:.4f} "
                  f"(0 = {selection.reference}'s figures on {', '.join(selection.scenarios)})", flush=True)


def _keep_selected(model: Any, selection: Any, kept: int | None, run_dir: Path) -> None:
    """The model takes the parameters of the final fit the selection kept; if it kept none, the model stays fit
    0, as without a selection, and the record says why."""
    if kept is None:
        print(f"imitation: every one of the {len(selection.candidates)} final fits failed a validation "
              "scenario; the model is fit 0, as without --imitation-select-on", flush=True)
    else:
        model.set_parameters(str(run_dir / "candidates" / f"fit-{kept}" / "model.zip"), exact_match=True,
                             device="cpu")
        entry = selection.candidates[[c["fit"] for c in selection.candidates].index(kept)]
        print(f"imitation: kept final fit {kept} of {len(selection.candidates)} (above "
              f"{selection.reference} on {entry['misses']} figures, closed-loop score {entry['score']:.4f})",
              flush=True)


def _imitate(cfg: TrainConfig, model: Any, venv: Any, filter_spec: Any, residual: Any, run_dir: Path) -> dict:
    """DAgger imitation before RL (``cfg.imitation``, :func:`wheelleg.train.imitation.pretrain`); the model after it
    (its log-std set to ``log_std_after_imitation``), its statistics and the record go into the run dir as
    ``imitation_*``; returns the record."""
    from stable_baselines3.common.vec_env import VecNormalize

    from wheelleg.train.imitation import pretrain

    if cfg.algo != "ppo" or not isinstance(venv, VecNormalize):
        raise ValueError("imitation needs --algo ppo and a normalised env (normalize in the YAML)")
    selection = _imitation_selection(cfg.imitation)

    def save_candidate(j: int) -> None:
        _save_candidate(j, model, venv, cfg, filter_spec, selection, run_dir)

    imitation = pretrain(model, venv, cfg.imitation, seed=cfg.seed, on_candidate=save_candidate, residual=residual)
    if selection is not None:
        imitation["selection"] = selection.to_dict()
        _keep_selected(model, selection, imitation["selection"]["kept"], run_dir)
    _set_log_std(model, cfg.log_std_after_imitation)
    model.save(run_dir / "imitation_model.zip")
    venv.save(str(run_dir / "imitation_vecnormalize.pkl"))
    (run_dir / "imitation.json").write_text(json.dumps(imitation, indent=2))
    return imitation


def _learn(model: Any, cfg: TrainConfig, callbacks: list[Any], timesteps: int,
           resume_from: Checkpoint | None) -> None:
    """RL up to ``timesteps`` env steps (a resumed run: from its checkpoint's count on; none when 0)."""
    from stable_baselines3.common.callbacks import CallbackList

    if resume_from is not None:
        model.learn(total_timesteps=max(0, timesteps - int(model.num_timesteps)), callback=CallbackList(callbacks),
                    progress_bar=cfg.progress_bar, reset_num_timesteps=False)
    elif timesteps > 0:
        model.learn(total_timesteps=timesteps, callback=CallbackList(callbacks), progress_bar=cfg.progress_bar)


def _save_results(model: Any, venv: Any, run_dir: Path, wall_s: float, imitation: dict | None, total_envs: int,
                  resume_from: Checkpoint | None) -> None:
    """The final model, its VecNormalize statistics and ``train_stats.json`` (wall time, steps, steps/s)."""
    from stable_baselines3.common.vec_env import VecNormalize

    model.save(run_dir / "model.zip")
    if isinstance(venv, VecNormalize):
        venv.save(str(run_dir / "vecnormalize.pkl"))
    env_steps = int(model.num_timesteps) + (imitation["env_steps"] if imitation else 0)
    stats = {"wall_time_s": wall_s, "timesteps": int(model.num_timesteps), "imitation": imitation,
             "env_steps_total": env_steps, "steps_per_s": env_steps / wall_s, "n_envs": total_envs,
             "resumed_from_steps": None if resume_from is None else resume_from.steps}
    (run_dir / "train_stats.json").write_text(json.dumps(stats, indent=2))


def train(cfg: TrainConfig, command: list[str] | None = None, after_eval: Any = None) -> Path:
    """Train one policy; returns the run directory. ``after_eval``: an SB3 callback run after each evaluation
    (its ``parent`` is the EvalCallback; returning False stops training), e.g. ``wheelleg tune``'s pruning."""
    Algo = algo_class(cfg.algo)
    hp = load_hyperparams(cfg.algo, cfg.env_id)
    where = f"{cfg.algo}.yml {cfg.env_id}"
    from wheelleg.train import zoo

    zoo.check_callbacks(hp.get("callback"), where)
    residual = _resolve_residual(cfg, hp, where)
    _resolve_observation_history(hp, where)
    _check_obs_attitude(cfg, residual)
    if cfg.torch_threads is not None:
        import torch as th

        th.set_num_threads(int(cfg.torch_threads))
    if cfg.resume and (cfg.run_name is None or cfg.imitation is not None):
        raise ValueError("resume needs a run name (the run directory to continue) and no imitation")
    n_envs = cfg.n_envs or int(hp.get("n_envs", 1))
    timesteps = int(hp["n_timesteps"] if cfg.timesteps is None else cfg.timesteps)
    specs = worker_specs(cfg, hp, n_envs)
    norm_kwargs = _normalize_kwargs(cfg, hp)
    model_kwargs = _model_kwargs(cfg, hp, where)

    run_dir = _run_directory(cfg)
    resume_from = None
    if cfg.resume:
        if _finished(run_dir, timesteps):
            return run_dir  # finished: nothing to continue
        # interrupted, or finished at fewer steps than asked (then it goes on from its last checkpoint)
        resume_from = latest_checkpoint(run_dir / "checkpoints")
    run_dir.mkdir(parents=True, exist_ok=True)

    venv, eval_env, filter_spec = _make_envs(cfg, hp, specs, residual, norm_kwargs, model_kwargs, run_dir)
    if hp.get("noise_type") == "normal":
        from stable_baselines3.common.noise import NormalActionNoise

        n_act = venv.action_space.shape[0]
        model_kwargs["action_noise"] = NormalActionNoise(mean=[0.0] * n_act, sigma=[float(hp["noise_std"])] * n_act)
    _write_run_record(run_dir, cfg, hp, model_kwargs, specs, norm_kwargs, filter_spec, residual, timesteps, command)

    model, policy = _make_model(Algo, cfg, hp, model_kwargs, venv, filter_spec, where, resume_from)
    _set_run_logger(model, cfg, run_dir, resume_from)
    total_envs = sum(n for _, _, n in specs)
    callbacks, prior_wall_s = _callbacks(cfg, policy, eval_env, total_envs, run_dir, filter_spec, resume_from,
                                         after_eval)
    if cfg.init_from and resume_from is None:  # a resumed run has its own parameters
        _load_initial_model(model, venv, Path(cfg.init_from))
    if cfg.critic_warmup_steps > 0:
        callbacks.append(CriticWarmup(cfg.critic_warmup_steps))
    t0 = time.perf_counter()
    imitation = None if cfg.imitation is None else _imitate(cfg, model, venv, filter_spec, residual, run_dir)
    _learn(model, cfg, callbacks, timesteps, resume_from)
    wall_s = time.perf_counter() - t0 + prior_wall_s
    _save_results(model, venv, run_dir, wall_s, imitation, total_envs, resume_from)
    venv.close()
    eval_env.close()
    return run_dir


# --------------------------------------------------------------------------------------------------
# checkpoints and resuming
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Checkpoint:
    """One checkpoint of a run: the model, its VecNormalize statistics, replay buffer (off-policy), and the
    wall time the run had spent when it was written."""

    steps: int
    model: Path
    vecnormalize: Path | None
    replay_buffer: Path | None
    wall_time_s: float


_CHECKPOINT = re.compile(r"rl_model_(\d+)_steps\.zip")


def checkpoints(directory: Path) -> list[Checkpoint]:
    """The checkpoints in ``directory`` (SB3's ``rl_model_<N>_steps.zip`` names), by step count."""
    out = []
    for p in sorted(Path(directory).glob("rl_model_*_steps.zip")):
        m = _CHECKPOINT.fullmatch(p.name)
        if not m:
            continue
        n = int(m.group(1))
        vn = p.parent / f"rl_model_vecnormalize_{n}_steps.pkl"
        rb = p.parent / f"rl_model_replay_buffer_{n}_steps.pkl"
        wall = p.parent / f"rl_model_{n}_steps.json"
        wall_s = float(json.loads(wall.read_text())["wall_time_s"]) if wall.exists() else float("nan")
        out.append(Checkpoint(n, p, vn if vn.exists() else None, rb if rb.exists() else None, wall_s))
    return sorted(out, key=lambda c: c.steps)


def latest_checkpoint(directory: Path) -> Checkpoint | None:
    found = [c for c in checkpoints(directory) if np.isfinite(c.wall_time_s)]
    return found[-1] if found else None


def TimedCheckpoint(save_freq: int, save_path: str, prior_wall_s: float = 0.0):  # noqa: N802 - a callback factory
    """SB3's CheckpointCallback (model, VecNormalize statistics, replay buffer for off-policy algorithms) that
    also writes ``rl_model_<N>_steps.json`` with the run's wall time so far, last: a checkpoint with its json
    is complete, and a resumed run adds its own time to that."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    class _Timed(CheckpointCallback):
        def _on_training_start(self) -> None:
            self._t0 = time.perf_counter()

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                super()._on_step()
                wall = prior_wall_s + time.perf_counter() - self._t0
                Path(self._checkpoint_path(extension="json")).write_text(
                    json.dumps({"steps": int(self.num_timesteps), "wall_time_s": wall}) + "\n")
            return True

    return _Timed(save_freq=save_freq, save_path=save_path, save_vecnormalize=True, save_replay_buffer=True,
                  verbose=0)


def resume_model(Algo: Any, ckpt: Checkpoint, venv: Any, seed: int) -> Any:  # noqa: N803 - a class
    """The model of ``ckpt`` on ``venv``, with its normalisation statistics and replay buffer restored."""
    from stable_baselines3.common.vec_env import VecNormalize

    model = Algo.load(str(ckpt.model), env=venv, device="cpu")
    model.set_random_seed(seed + ckpt.steps)  # a fresh stream from here: a resumed run is not bit-identical
    if isinstance(venv, VecNormalize):
        if ckpt.vecnormalize is None:
            raise ValueError(f"{ckpt.model}: no VecNormalize statistics beside this checkpoint to resume with")
        loaded = VecNormalize.load(str(ckpt.vecnormalize), venv.venv)
        venv.obs_rms, venv.ret_rms = loaded.obs_rms, loaded.ret_rms
    if ckpt.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(str(ckpt.replay_buffer))
    return model


def _restore_history(evaluation: Any, run_dir: Path, ckpt: Checkpoint) -> float:
    """Carry the evaluations up to the checkpoint into a resumed run's EvalCallback; the wall time spent."""
    path = run_dir / "eval" / "evaluations.npz"
    if path.exists():
        data = np.load(path)
        keep = data["timesteps"] <= ckpt.steps
        evaluation.evaluations_timesteps = data["timesteps"][keep].tolist()
        evaluation.evaluations_results = data["results"][keep].tolist()
        evaluation.evaluations_length = data["ep_lengths"][keep].tolist()
        if keep.any():
            evaluation.best_mean_reward = float(np.max(np.mean(data["results"][keep], axis=1)))
    return ckpt.wall_time_s
