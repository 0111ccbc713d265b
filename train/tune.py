"""``wheelleg tune``: hyper-parameter sweeps with Optuna on shared storage, one machine or many.

Every worker runs the same command; they join one study through its storage, and each takes the next trial:

    # a laptop: a journal file (two workers on one machine: run the command twice)
    wheelleg tune --algo ppo --env WheelLeg-InSitu-v0 --storage runs/tune/ppo-insitu.log --trials 20
    # many machines: the same command, changed only by the storage URL (an RDB Optuna can reach)
    wheelleg tune --algo ppo --env WheelLeg-InSitu-v0 --storage postgresql://user:pw@db/optuna --trials 20

Storage: a path ending in ``.log`` (or ``journal:PATH``) is Optuna's journal file, safe for several processes
on one machine (and on a shared file system with the lock it supports); anything else is an RDB URL
(``sqlite:///f.db``, ``postgresql://...``, ``mysql+pymysql://...``), passed to Optuna as it is. Each trial is one
``wheelleg train`` run (``wheelleg.train.train.train``) in ``<run-dir>/<study>/trial-<n>/`` with the sampled
hyper-parameters over the YAML's (:func:`sample`); its value is the mean deterministic eval return of its last
evaluation (the env's documented reward, on the YAML's env kwargs), reported at each evaluation so Optuna's
median pruner can stop a poor trial early. ``--hyperparams K=V`` fixes a value (and takes it out of the search).
The best trial's parameters: ``wheelleg tune ... --show`` (or ``optuna`` itself on the same storage).
rl-baselines3-zoo's ``-optimize --storage URL --study-name NAME`` works the same way on the same YAML.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

#: The search space of each algorithm: name -> ("log", lo, hi) | ("float", lo, hi) | ("cat", choices).
SPACES: dict[str, dict[str, tuple]] = {
    "ppo": {
        "learning_rate": ("log", 1e-4, 1e-3),
        "n_steps": ("cat", [256, 512, 1024]),
        "batch_size": ("cat", [64, 128, 256, 512]),
        "n_epochs": ("cat", [5, 10, 20]),
        "gamma": ("cat", [0.98, 0.99, 0.995]),
        "gae_lambda": ("cat", [0.9, 0.95, 0.98]),
        "clip_range": ("cat", [0.1, 0.2, 0.3]),
        "ent_coef": ("log", 1e-8, 1e-2),
        "log_std_init": ("float", -2.0, 0.0),
    },
    "sac": {
        "learning_rate": ("log", 1e-4, 2e-3),
        "batch_size": ("cat", [64, 128, 256, 512]),
        "gamma": ("cat", [0.98, 0.99, 0.995]),
        "tau": ("cat", [0.005, 0.01, 0.02, 0.05]),
        "train_freq": ("cat", [1, 2, 4, 8]),
        "gradient_steps": ("cat", [1, 2, 4]),
    },
}
SPACES["tqc"] = dict(SPACES["sac"])
SPACES["td3"] = {**SPACES["sac"], "noise_std": ("float", 0.05, 0.3)}
#: Sampled names that go into ``policy_kwargs`` rather than the model's keyword arguments.
POLICY_KWARGS = {"log_std_init"}


def make_storage(url: str) -> Any:
    """Optuna storage for ``url``: a journal file (``*.log`` or ``journal:PATH``) or an RDB URL."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if not url:
        raise ValueError("--storage is empty; give a journal file (PATH.log or journal:PATH) or an RDB URL")
    if url.startswith("journal:") or url.endswith(".log"):
        path = Path(url[len("journal:"):] if url.startswith("journal:") else url)
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    if "://" not in url:
        raise ValueError(f"--storage {url!r} is neither a journal file (PATH.log or journal:PATH) nor an RDB URL "
                         "(sqlite:///f.db, postgresql://..., mysql+pymysql://...)")
    return optuna.storages.RDBStorage(url)


def sample(trial: Any, algo: str, fixed: dict[str, Any], yaml_policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Hyper-parameter overrides for one trial: the space of ``algo`` less the ``fixed`` names, plus ``fixed``."""
    out: dict[str, Any] = {}
    policy_kwargs = dict(yaml_policy_kwargs)
    for name, spec in SPACES[algo].items():
        if name in fixed:
            continue
        if spec[0] == "log":
            value = trial.suggest_float(name, spec[1], spec[2], log=True)
        elif spec[0] == "float":
            value = trial.suggest_float(name, spec[1], spec[2])
        else:
            value = trial.suggest_categorical(name, spec[1])
        if name in POLICY_KWARGS:
            policy_kwargs[name] = value
        else:
            out[name] = value
    if "batch_size" in out and "n_steps" in out:  # PPO: a minibatch no larger than one worker's rollout
        out["batch_size"] = min(out["batch_size"], out["n_steps"])
    if policy_kwargs != yaml_policy_kwargs:
        out["policy_kwargs"] = policy_kwargs
    out.update(fixed)
    return out


def PruneOnEval(trial: Any):  # noqa: N802 - a callback factory
    """An EvalCallback ``callback_after_eval``: reports the mean eval return to the trial and stops the run when
    the pruner says so (the trial is then marked pruned)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Prune(BaseCallback):
        pruned = False

        def _on_step(self) -> bool:
            trial.report(float(self.parent.last_mean_reward), int(self.parent.num_timesteps))
            if trial.should_prune():
                self.pruned = True
                return False
            return True

    return _Prune()


def objective_factory(args: argparse.Namespace, study_name: str):
    import numpy as np
    import optuna

    from wheelleg.train.train import TrainConfig, load_hyperparams, train
    from wheelleg_env.literal import parse_kv, parse_literal

    fixed = parse_kv(args.hyperparams, "hyperparams")
    hp = load_hyperparams(args.algo, args.env)
    yaml_pk = hp.get("policy_kwargs") or {}
    yaml_pk = parse_literal(yaml_pk, "policy_kwargs") if isinstance(yaml_pk, str) else dict(yaml_pk)

    def objective(trial: optuna.Trial) -> float:
        overrides = sample(trial, args.algo, fixed, yaml_pk)
        cfg = TrainConfig(algo=args.algo, env_id=args.env, seed=args.seed + trial.number, timesteps=args.timesteps,
                          n_envs=args.n_envs, run_dir=str(Path(args.run_dir) / study_name),
                          run_name=f"trial-{trial.number}", eval_freq=args.eval_freq,
                          eval_episodes=args.eval_episodes, checkpoint_freq=10**12, progress_bar=False,
                          no_mix=args.no_mix, hyperparams=overrides, env_kwargs=parse_kv(args.env_kwargs),
                          torch_threads=args.torch_threads)
        prune = PruneOnEval(trial)
        run = train(cfg, command=["wheelleg", "tune", study_name, f"trial {trial.number}"], after_eval=prune)
        trial.set_user_attr("run_dir", run.as_posix())
        trial.set_user_attr("worker", os.getpid())
        if prune.pruned:
            raise optuna.TrialPruned()
        data = np.load(run / "eval" / "evaluations.npz")
        if len(data["timesteps"]) == 0:
            raise ValueError(f"trial {trial.number} made no evaluation: --eval-freq {args.eval_freq} is more than "
                             f"--timesteps {args.timesteps}")
        return float(np.mean(data["results"][-1]))

    return objective


def _show(study: Any) -> None:
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    print(f"study {study.study_name}: {len(study.trials)} trials, {len(done)} complete")
    for t in sorted(done, key=lambda t: -t.value)[:10]:
        print(f"  trial {t.number}: {t.value:.2f}  {json.dumps(t.params)}  (worker {t.user_attrs.get('worker')})")


def _cli(args: argparse.Namespace) -> int:
    import optuna

    from wheelleg.train.train import ALGOS

    if args.algo not in SPACES:
        raise ValueError(f"unknown algorithm {args.algo!r}; allowed: {list(ALGOS)}")
    if args.trials < 0:
        raise ValueError(f"--trials must be >= 0; got {args.trials}")
    name = args.study_name or f"{args.algo}-{args.env}"
    storage = make_storage(args.storage)
    sampler = optuna.samplers.TPESampler(seed=args.sampler_seed, n_startup_trials=args.startup_trials)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=args.startup_trials, n_warmup_steps=args.eval_freq)
    study = optuna.create_study(study_name=name, storage=storage, sampler=sampler, pruner=pruner,
                                direction="maximize", load_if_exists=True)
    if args.trials and not args.show:
        study.optimize(objective_factory(args, name), n_trials=args.trials, catch=())
    _show(study)
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("tune", help="Optuna sweep on shared storage (workers on one or many machines)")
    p.add_argument("--algo", default="ppo", help="ppo, sac, td3 or tqc")
    p.add_argument("--env", default="WheelLeg-InSitu-v0", help="env id (its entry in train/hyperparams/<algo>.yml)")
    p.add_argument("--storage", required=True,
                   help="journal file (PATH.log or journal:PATH) or RDB URL (sqlite:///f.db, postgresql://...)")
    p.add_argument("--study-name", help="default <algo>-<env>")
    p.add_argument("--trials", type=int, default=10, help="trials this worker runs (default 10)")
    p.add_argument("--timesteps", type=int, default=100_000, help="env steps per trial (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="trial n trains with seed + n")
    p.add_argument("--sampler-seed", type=int, default=None, help="TPE sampler seed (default random per worker)")
    p.add_argument("--startup-trials", type=int, default=5, help="random trials before TPE, and before pruning")
    p.add_argument("--n-envs", type=int, help="workers of the main env (default: the YAML's)")
    p.add_argument("--no-mix", action="store_true", help="ignore the YAML's mix_envs")
    p.add_argument("--eval-freq", type=int, default=10_240, help="env steps between evaluations (pruning points)")
    p.add_argument("--eval-episodes", type=int, default=4)
    p.add_argument("--run-dir", default="runs/tune", help="trial runs go to RUN_DIR/<study>/trial-<n>")
    p.add_argument("--hyperparams", nargs="*", metavar="K=V", help="fixed values (taken out of the search)")
    p.add_argument("--env-kwargs", nargs="*", metavar="K=V", help="env kwargs over the YAML's")
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads per worker (default 1)")
    p.add_argument("--show", action="store_true", help="only print the study's best trials")
    p.set_defaults(func=_cli)
