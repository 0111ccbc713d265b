"""``wheelleg tune``: hyper-parameter sweeps with Optuna on shared storage, one machine or many.

Every worker runs the same command; they join one study through its storage, and each takes the next trial:

    # a laptop: a journal file (two workers on one machine: run the command twice)
    wheelleg tune --algo ppo --env WheelLeg-InSitu-v0 --storage runs/tune/ppo-insitu.log --trials 20
    # many machines: the same command, changed only by the storage URL (an RDB Optuna can reach)
    wheelleg tune --algo ppo --env WheelLeg-InSitu-v0 --storage postgresql://user:pw@db/optuna --trials 20

Storage: a path ending in ``.log`` (or ``journal:PATH``) is Optuna's journal file, safe for several processes
on one machine (and on a shared file system with the lock it supports); a URL (``SCHEME://...``) is an RDB URL
(``sqlite:///f.db``, ``postgresql://...``, ``mysql+pymysql://...``), passed to Optuna as it is. Both are checked
before anything is made (:func:`check_storage`: an SQLite file in memory or in a missing folder, a directory, a
file that is not a journal or a database, an unknown scheme are refused), and so is every argument a trial takes
(:func:`prepare`: ``--hyperparams``, ``--env``, ``--env-kwargs``), also with ``--trials 0``; ``--show`` reads a
study that exists and never makes one. Each trial is one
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
import sys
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
# TD3 as SAC: its exploration noise (``noise_std``) is the YAML's (``wheelleg train`` takes it from there, never
# from the hyper-parameters, which all go to the model, and TD3 has no such argument: every trial failed on it)
SPACES["td3"] = dict(SPACES["sac"])
#: Sampled names that go into ``policy_kwargs`` rather than the model's keyword arguments.
POLICY_KWARGS = {"log_std_init"}


#: What ``--storage`` may be, for the messages.
STORAGE_ALLOWED = ("a journal file (PATH.log or journal:PATH; its folder is made if missing) or an RDB URL "
                   "(sqlite:///FILE.db in an existing folder, postgresql://..., mysql+pymysql://...)")
_SQLITE_HEADER = b"SQLite format 3\x00"


def _hide_password(url: str) -> str:
    try:
        from sqlalchemy.engine import make_url

        parsed = make_url(url)
        return parsed.render_as_string(hide_password=True) if parsed.password else url
    except Exception:  # noqa: BLE001 - only for a message
        return url


def _check_journal(path_text: str, must_exist: bool) -> Path:
    if not path_text:
        raise ValueError(f"--storage journal: needs a file path (journal:PATH); allowed: {STORAGE_ALLOWED}")
    path = Path(path_text)
    if path.is_dir():
        raise ValueError(f"--storage {path_text!r} is a directory; give the journal file (PATH.log or journal:PATH)")
    if path.exists():
        if not path.is_file():
            raise ValueError(f"--storage {path_text!r} is not a regular file (a device or a pipe); give a journal file")
        if not os.access(path, os.R_OK | os.W_OK):
            raise ValueError(f"--storage {path_text!r} is not readable and writable")
        with open(path, "rb") as fh:
            first = fh.readline(1 << 20)
        if first.strip():
            try:
                op = json.loads(first)
            except ValueError:  # not JSON, or a line another worker is writing right now
                op = {"op_code": None} if first.lstrip().startswith(b'{"op_code"') else None
            if not (isinstance(op, dict) and "op_code" in op):
                raise ValueError(f"--storage {path_text!r} is not an Optuna journal file (its first line is not a "
                                 "journal record); give a new file or the journal a tune run wrote")
    elif must_exist:
        raise ValueError(f"--storage {path_text!r}: no such journal file (--show reads a study that exists)")
    else:
        ancestor = path.parent if str(path.parent) else Path(".")
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise ValueError(f"--storage {path_text!r}: {str(ancestor)!r} is a file, not a directory")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise ValueError(f"--storage {path_text!r}: directory {str(ancestor)!r} is not writable")
    return path


def _check_rdb(url: str, must_exist: bool) -> None:
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError

    shown = _hide_password(url)
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise ValueError(f"--storage {shown!r} is not a database URL; allowed: {STORAGE_ALLOWED}") from None
    try:
        dialect = parsed.get_dialect()
    except NoSuchModuleError:
        raise ValueError(f"--storage {shown!r}: unknown database scheme {parsed.drivername!r}; allowed: "
                         f"{STORAGE_ALLOWED}") from None
    if parsed.get_backend_name() != "sqlite":
        try:
            dialect.import_dbapi()
        except ImportError as exc:
            raise ValueError(f"--storage {shown!r}: the driver of {parsed.drivername!r} is not installed "
                             f"({exc})") from None
        return
    database = parsed.database or ""
    if database in ("", ":memory:") or parsed.query.get("mode") == "memory" or "uri" in parsed.query:
        raise ValueError(f"--storage {shown!r} is an SQLite database in memory (or a URI): the study would be lost "
                         f"when the command ends, and no other worker could join it; give a file, "
                         f"sqlite:///FILE.db")
    path = Path(database)
    if path.is_dir():
        raise ValueError(f"--storage {shown!r}: {database!r} is a directory; give the database file "
                         "(sqlite:///DIR/FILE.db)")
    if path.exists():
        if not path.is_file():
            raise ValueError(f"--storage {shown!r}: {database!r} is not a regular file")
        with open(path, "rb") as fh:
            head = fh.read(len(_SQLITE_HEADER))
        if head and head != _SQLITE_HEADER:
            raise ValueError(f"--storage {shown!r}: {database!r} is not an SQLite database; give a new file or the "
                             "database a tune run wrote")
        if not os.access(path, os.R_OK | os.W_OK):
            raise ValueError(f"--storage {shown!r}: {database!r} is not readable and writable")
    elif must_exist:
        raise ValueError(f"--storage {shown!r}: no such database file {database!r} (--show reads a study that "
                         "exists)")
    else:
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise ValueError(f"--storage {shown!r}: the folder {str(parent)!r} of the database does not exist (SQLite "
                             "makes the file, not its folder): make it first, or give another path")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ValueError(f"--storage {shown!r}: the folder {str(parent)!r} is not writable")


def _storage_folder(url: str) -> list[tuple[str, str]]:
    """The folder of a study kept in a file (a journal, an SQLite database), which every node of ``--ray`` must
    share (checked like the storage path); none for a database server."""
    kind, where = check_storage(url)
    if kind == "journal":
        return [("--storage", str(where.parent))]
    from sqlalchemy.engine import make_url

    parsed = make_url(where)
    return [("--storage", str(Path(parsed.database or ".").parent))] if parsed.get_backend_name() == "sqlite" else []


def check_storage(url: str, must_exist: bool = False) -> tuple[str, Any]:
    """``("journal", Path)`` or ``("rdb", url)`` for ``--storage url``, checked without creating anything: a
    journal file that is a directory, a device, or an existing file that is not a journal, an RDB URL that does
    not parse, of an unknown scheme or without its driver, an SQLite database in memory, in a missing folder, a
    directory, or a file that is not an SQLite database: ``ValueError`` (one line, with what is allowed).
    ``must_exist`` (``--show``): the file must be there."""
    if not url:
        raise ValueError(f"--storage is empty; allowed: {STORAGE_ALLOWED}")
    if url.startswith("journal:"):
        return "journal", _check_journal(url[len("journal:"):], must_exist)
    if "://" in url:
        _check_rdb(url, must_exist)
        return "rdb", url
    if url.endswith(".log"):
        return "journal", _check_journal(url, must_exist)
    raise ValueError(f"--storage {url!r} is neither a journal file (PATH.log or journal:PATH) nor an RDB URL "
                     "(sqlite:///f.db, postgresql://..., mysql+pymysql://...)")


def make_storage(url: str, must_exist: bool = False) -> Any:
    """Optuna storage for ``url`` (:func:`check_storage` first): a journal file (``*.log`` or ``journal:PATH``,
    its folder made if missing) or an RDB URL; a database that will not open: ``ValueError``, one line."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    kind, where = check_storage(url, must_exist)
    if kind == "journal":
        where.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(where)))
    from sqlalchemy.exc import SQLAlchemyError

    try:
        return optuna.storages.RDBStorage(url)
    except SQLAlchemyError as exc:
        first = " ".join(str(getattr(exc, "orig", None) or exc).split())
        raise ValueError(f"--storage {_hide_password(url)!r} will not open: {type(exc).__name__}: "
                         f"{first[:300]}") from None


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
    for name in POLICY_KWARGS & set(fixed):  # a fixed policy keyword goes where a sampled one goes
        policy_kwargs[name] = fixed[name]
    if policy_kwargs != yaml_policy_kwargs:
        out["policy_kwargs"] = policy_kwargs
    out.update({k: v for k, v in fixed.items() if k not in POLICY_KWARGS})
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


def check_fixed(algo: str, fixed: dict[str, Any]) -> None:
    """Refuse a ``--hyperparams`` name that the algorithm's model does not take (every trial would fail on it):
    allowed are its constructor's keywords less those ``wheelleg train`` sets itself (``seed``: each trial's is
    ``--seed`` + its number; ``verbose``), ``policy`` and the policy keywords of the search (``log_std_init``)."""
    import inspect

    from wheelleg.learned.policy import algo_class

    params = set(inspect.signature(algo_class(algo).__init__).parameters) - {"self", "env", "_init_setup_model",
                                                                             "seed", "verbose"}
    allowed = params | POLICY_KWARGS
    unknown = sorted(set(fixed) - allowed)
    if unknown:
        raise ValueError(f"--hyperparams: {unknown} not hyper-parameters of {algo}; allowed: {sorted(allowed)}")


def prepare(args: argparse.Namespace) -> dict[str, Any]:
    """Everything a trial needs from the command line, checked before any storage or study is touched: the
    numbers, ``--hyperparams`` (parsed, names the model takes), ``--env`` (its YAML entry), ``--env-kwargs``
    (parsed, and every training env built once with them: a value the env refuses is refused here, not in a
    trial of the shared study)."""
    import gymnasium as gym

    import wheelleg_env  # noqa: F401 - registers the ids
    from wheelleg.train.train import TrainConfig, load_hyperparams, worker_specs
    from wheelleg_env.literal import parse_kv, parse_literal

    for flag, value, least in (("--timesteps", args.timesteps, 1), ("--eval-freq", args.eval_freq, 1),
                               ("--eval-episodes", args.eval_episodes, 1), ("--startup-trials", args.startup_trials, 0),
                               ("--torch-threads", args.torch_threads, 1)):
        if value < least:
            raise ValueError(f"{flag} must be >= {least}; got {value}")
    if args.n_envs is not None and args.n_envs < 1:
        raise ValueError(f"--n-envs must be >= 1; got {args.n_envs}")
    if args.eval_freq > args.timesteps:
        raise ValueError(f"--eval-freq {args.eval_freq} is more than --timesteps {args.timesteps}: a trial would "
                         "make no evaluation, and have no value")
    fixed = parse_kv(args.hyperparams, "hyperparams")
    check_fixed(args.algo, fixed)
    hp = load_hyperparams(args.algo, args.env)
    yaml_pk = hp.get("policy_kwargs") or {}
    yaml_pk = parse_literal(yaml_pk, "policy_kwargs") if isinstance(yaml_pk, str) else dict(yaml_pk)
    env_kwargs = parse_kv(args.env_kwargs, "env-kwargs")
    cfg = TrainConfig(algo=args.algo, env_id=args.env, n_envs=args.n_envs, no_mix=args.no_mix, env_kwargs=env_kwargs)
    built: set[str] = set()
    for env_id, kwargs, _ in worker_specs(cfg, hp, 1):
        what = repr((env_id, sorted((k, repr(v)) for k, v in kwargs.items())))
        if what in built:
            continue
        built.add(what)
        try:
            gym.make(env_id, **kwargs).close()
        except (TypeError, ValueError, LookupError, gym.error.Error) as exc:
            raise ValueError(f"--env-kwargs: {env_id} refuses its arguments: {' '.join(str(exc).split())}") from None
    return {"fixed": fixed, "yaml_pk": yaml_pk, "env_kwargs": env_kwargs}


def objective_factory(args: argparse.Namespace, study_name: str, prepared: dict[str, Any] | None = None):
    import numpy as np
    import optuna

    from wheelleg.train.train import TrainConfig, train

    prepared = prepare(args) if prepared is None else prepared
    fixed, yaml_pk, env_kwargs = prepared["fixed"], prepared["yaml_pk"], prepared["env_kwargs"]

    def objective(trial: optuna.Trial) -> float:
        overrides = sample(trial, args.algo, fixed, yaml_pk)
        cfg = TrainConfig(algo=args.algo, env_id=args.env, seed=args.seed + trial.number, timesteps=args.timesteps,
                          n_envs=args.n_envs, run_dir=str(Path(args.run_dir) / study_name),
                          run_name=f"trial-{trial.number}", eval_freq=args.eval_freq,
                          eval_episodes=args.eval_episodes, checkpoint_freq=10**12, progress_bar=False,
                          no_mix=args.no_mix, hyperparams=overrides, env_kwargs=dict(env_kwargs),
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


# --------------------------------------------------------------------------------------------------
# --ray: the trials as Ray tasks, asked and told here (ask-and-tell), reported through the study's storage
# --------------------------------------------------------------------------------------------------
def _pruner(args: argparse.Namespace) -> Any:
    import optuna

    return optuna.pruners.MedianPruner(n_startup_trials=args.startup_trials, n_warmup_steps=args.eval_freq)


def ray_trial(args: dict[str, Any], study_name: str, trial_id: int, prepared: dict[str, Any]) -> tuple[str, Any]:
    """One trial as a Ray task: the study loaded from its storage (every node reaches it), the trial the driver
    asked (its parameters already sampled there, so ``sample`` reads them back) trained by the objective a local
    trial runs, its evaluations reported through the storage to the same median pruner. Returns ``("complete",
    value)`` or ``("pruned", None)``; the driver tells the study."""
    import optuna

    ns = argparse.Namespace(**args)
    study = optuna.load_study(study_name=study_name, storage=make_storage(ns.storage), pruner=_pruner(ns))
    trial = optuna.trial.Trial(study, trial_id)
    try:
        return "complete", objective_factory(ns, study_name, prepared)(trial)
    except optuna.TrialPruned:
        return "pruned", None


def ray_run_id(args: argparse.Namespace, study_name: str) -> str:
    """What makes "the same command" (the trials a restarted driver takes up again): the study and every option a
    trial reads, not where it runs."""
    import hashlib

    what = {k: v for k, v in sorted(vars(args).items()) if not k.startswith("ray") and k not in ("func", "argv")}
    return hashlib.sha256(json.dumps([study_name, what], sort_keys=True, default=str).encode()).hexdigest()[:16]


def optimize_on_ray(args: argparse.Namespace, study_name: str, study: Any, prepared: dict[str, Any], opts: Any,
                    shared: list[tuple[str, str]]) -> None:
    """``args.trials`` trials of this command as Ray tasks, at most as many at once as the cluster holds (or
    ``--ray-concurrency``). The driver asks each trial and samples its parameters (the study's seeded sampler, in
    the order a local run asks them: with one at a time, the same trials as a local run), a task trains it, the
    driver tells the result: each trial is told once, whatever Ray re-ran. The trials of this command are marked
    (``ray_run``) in the study: the same command started again counts those that finished and re-runs those a
    stopped driver left running, with their parameters."""
    import optuna

    from wheelleg.eval.executor import Job, RayRun

    run_id = ray_run_id(args, study_name)
    state = optuna.trial.TrialState
    mine = [t for t in study.get_trials(deepcopy=False) if t.user_attrs.get("ray_run") == run_id]
    finished = sum(t.state in (state.COMPLETE, state.PRUNED) for t in mine)
    again = [t for t in mine if t.state == state.RUNNING]
    run = RayRun(opts, total=args.trials, shared=shared)
    slots = opts.max_in_flight or run.cluster_slots()
    task_args = {k: v for k, v in vars(args).items() if k != "func"}
    print(f"tune on Ray: {finished} of this command's {args.trials} trials finished before, {len(again)} to run "
          f"again; {slots} at once", file=sys.stderr)

    def job(trial: Any) -> Job:
        return Job(f"tune/{study_name}/{run_id}/trial-{trial.number}", ray_trial,
                   (task_args, study_name, trial._trial_id, prepared), label=f"trial {trial.number}")

    asked = finished + len(again)
    try:
        while finished < args.trials:
            while run.in_flight() < slots and (again or asked < args.trials):
                if again:
                    trial = again.pop(0)
                else:
                    trial = study.ask()
                    trial.set_user_attr("ray_run", run_id)
                    sample(trial, args.algo, prepared["fixed"], prepared["yaml_pk"])  # here, by the study's sampler
                    asked += 1
                run.submit(trial.number, job(trial))
            try:
                number, (status, value) = run.next_done()
            except Exception:  # the trial's own error (or Ray's, once its retries are spent): told, then raised
                study.tell(run.failed_index, state=state.FAIL)
                raise
            if status == "complete":
                study.tell(number, value)
            else:
                study.tell(number, state=state.PRUNED)
            finished += 1
    finally:
        run.close()


def _show(study: Any) -> None:
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    print(f"study {study.study_name}: {len(study.trials)} trials, {len(done)} complete")
    for t in sorted(done, key=lambda t: -t.value)[:10]:
        print(f"  trial {t.number}: {t.value:.2f}  {json.dumps(t.params)}  (worker {t.user_attrs.get('worker')})")


def _cli(args: argparse.Namespace) -> int:
    import optuna

    from wheelleg.train.train import ALGOS

    # everything is checked before the storage is opened or a study made (workers share it)
    if args.algo not in SPACES:
        raise ValueError(f"unknown algorithm {args.algo!r}; allowed: {list(ALGOS)}")
    if args.trials < 0:
        raise ValueError(f"--trials must be >= 0; got {args.trials}")
    name = args.study_name if args.study_name is not None else f"{args.algo}-{args.env}"
    if not name.strip():
        raise ValueError("--study-name is empty; give a name (default <algo>-<env>)")
    check_storage(args.storage, must_exist=args.show)
    if args.show:
        storage = make_storage(args.storage, must_exist=True)
        names = sorted(s.study_name for s in storage.get_all_studies())
        if name not in names:
            raise ValueError(f"--show: no study {name!r} in {_hide_password(args.storage)}; studies there: "
                             f"{names or 'none'}")
        _show(optuna.load_study(study_name=name, storage=storage))
        return 0
    prepared = prepare(args)
    from wheelleg.eval.executor import prepare_ray, ray_options

    ray = ray_options(args, str(Path(args.run_dir) / name / "ray-jobs"), getattr(args, "ray_concurrency", None))
    shared = _storage_folder(args.storage)
    if ray is not None:  # the address, the storage path and the study's storage, before a study is touched
        prepare_ray(ray, shared)
    storage = make_storage(args.storage)
    sampler = optuna.samplers.TPESampler(seed=args.sampler_seed, n_startup_trials=args.startup_trials)
    pruner = _pruner(args)
    study = optuna.create_study(study_name=name, storage=storage, sampler=sampler, pruner=pruner,
                                direction="maximize", load_if_exists=True)
    if args.trials and ray is not None:
        optimize_on_ray(args, name, study, prepared, ray, shared)
    elif args.trials:
        study.optimize(objective_factory(args, name, prepared), n_trials=args.trials, catch=())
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
    from wheelleg.eval.executor import add_ray_arguments

    add_ray_arguments(p, "RUN_DIR/<study>/ray-jobs")
    p.add_argument("--ray-concurrency", type=int, default=None, metavar="N",
                   help="with --ray: trials at once (default: as many as the cluster's CPUs hold; 1 asks them as a "
                        "local run does, each after the last is told)")
    p.set_defaults(func=_cli)
