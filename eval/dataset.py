"""``wheelleg dataset``: a controller's rollouts on a scenario as a Minari dataset (offline RL and imitation).

``wheelleg dataset --controller exact --scenario field-suite --episodes 10 [--dataset-id ID] [--root DIR]`` runs the
controller on the scenario's episodes (the reset seeds and options of :mod:`wheelleg.eval.scenarios`) and writes the episodes
with ``minari.create_dataset_from_buffers`` (Arrow format) under ``DIR`` (default: Minari's ``MINARI_DATASETS_PATH``
or ``~/.minari/datasets``) as ``wheelleg/<scenario>/<controller>-v0`` unless named. Each step stores the
observation, the action, the reward, termination and truncation, and the env's ``info`` signals (the attitude
model's and the true attitude, wheel loads, virtual-leg flags, airborne times, CoM height, distance, x, time and
every ``reward_<term>``, scalars as arrays of one element; the termination reason, a string, is left out:
``terminations`` carry it). The dataset's env spec is the scenario's env, so
``minari.load_dataset(ID).recover_environment()`` builds it again (import ``wheelleg_env`` first, which registers
the ids).

What it is for: an **offline-RL and imitation benchmark**. The baselines are experts of different quality
(``exact`` leads nearly every metric, ``pid`` trails), so a dataset per controller gives expert, medium and
poor data on the same fields; a policy learnt from it is scored by ``wheelleg eval`` on unseen seeds (the
datasets use the evaluation seeds of the scenario shifted by ``--seed``; train on seeds below 1000, score on
1000 up, as the scenarios do).

Episodes whose env differs (``hills``' per-episode terrain seed) are recorded with one env whose terrain is
drawn from the reset seed (``terrain="hills"`` without a seed), which drives the same fields.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg.learned.predictor import ControllerSpec
from wheelleg.eval.scenarios import EpisodeSpec, Scenario, get_scenario, kwargs_key

#: The info keys left out of each step: the strings (``termination``, which ``terminations`` carry, and the in-situ
#: env's ``case``, which each episode's reset options carry). Any other string an env's info holds is left out too.
INFO_KEYS_DROPPED: tuple[str, ...] = ("termination", "case")
#: Minari's rule for a dataset id (``minari.dataset.minari_dataset.DATASET_ID_RE``), in words.
DATASET_ID_RULE = ("[NAMESPACE/]NAME[-vVERSION]: NAME of letters, digits, '_' and '-'; NAMESPACE (optional) of at "
                   "least two characters, letters, digits, '_', '-' and '/' (not at its ends); VERSION an integer")


def dataset_plan(scenario: Scenario) -> tuple[dict[str, Any], list[EpisodeSpec]]:
    """One env's arguments and the episodes (reset seed and options) that reproduce ``scenario`` in it."""
    keys = {kwargs_key(scenario.env_kwargs_for(e)) for e in scenario.episodes}
    if len(keys) == 1:
        return scenario.env_kwargs_for(scenario.episodes[0]), list(scenario.episodes)
    if scenario.name == "hills":  # the per-episode terrain seed becomes the reset seed of bare hills
        kwargs = dict(scenario.env_kwargs)
        eps = [EpisodeSpec(e.name, int(e.env_kwargs["terrain_kwargs"]["seed"])) for e in scenario.episodes]
        return kwargs, eps
    raise ValueError(
        f"scenario {scenario.name!r} builds a different env per episode; a dataset needs one env (allowed: the "
        f"built-in scenarios)"
    )


def _info_row(info: dict[str, Any]) -> dict[str, np.ndarray]:
    # scalars as 1-element arrays: Minari 0.5's Arrow storage writes a scalar's shape as "" and cannot read it back
    return {k: np.atleast_1d(np.asarray(v, dtype=np.float64)) for k, v in info.items()
            if k not in INFO_KEYS_DROPPED and not isinstance(v, (str, bytes))}


def check_dataset_id(dataset_id: str, root: Path) -> Path:
    """The folder the dataset ``dataset_id`` goes to under ``root``; a malformed id (Minari's rule,
    :data:`DATASET_ID_RULE`) or one that leads out of ``root`` is refused (``ValueError``) before anything is made."""
    from minari.dataset.minari_dataset import DATASET_ID_RE

    if not isinstance(dataset_id, str) or DATASET_ID_RE.fullmatch(dataset_id) is None:
        raise ValueError(f"--dataset-id {dataset_id!r} is malformed; allowed: {DATASET_ID_RULE}")
    parts = dataset_id.split("/")
    target = (root / dataset_id).resolve()
    if any(p in ("", ".", "..") for p in parts) or root.resolve() not in target.parents:
        raise ValueError(f"--dataset-id {dataset_id!r} leads out of the datasets folder {str(root)!r}; allowed: "
                         f"{DATASET_ID_RULE}")
    return target


def check_root(root: Path) -> Path:
    """The datasets folder ``root`` if it is, or could be made, a writable directory (else ``ValueError``)."""
    from wheelleg_env.outputs import check_output_dir

    return check_output_dir(root, "--root")


def rollout_episode(env: Any, predictor: Any, episode: EpisodeSpec, episode_id: int) -> Any:
    """One episode of ``predictor`` in ``env`` as a ``minari.EpisodeBuffer`` (observations and infos include the
    reset's: one more row than actions and rewards, as Minari stores them)."""
    from minari.data_collector import EpisodeBuffer

    options = None if episode.reset_options is None else dict(episode.reset_options)
    obs, info = env.reset(seed=episode.reset_seed, options=options)
    if hasattr(predictor, "reset"):
        predictor.reset()
    observations, infos = [obs], [_info_row(info)]
    actions, rewards, terminations, truncations = [], [], [], []
    state: Any = None
    for k in range(1_000_000):
        action, state = predictor.predict(obs, state=state, episode_start=np.array([k == 0]), deterministic=True)
        action = np.asarray(action, dtype=np.float32).reshape(4)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        infos.append(_info_row(info))
        actions.append(action)
        rewards.append(float(reward))
        terminations.append(bool(terminated))
        truncations.append(bool(truncated))
        if terminated or truncated:
            break
    if not terminations[-1]:
        truncations[-1] = True  # cut by the step cap: Minari wants every episode to end
    return EpisodeBuffer(
        id=episode_id,
        seed=episode.reset_seed,
        options=options,
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        rewards=rewards,
        terminations=terminations,
        truncations=truncations,
        infos={key: np.stack([row[key] for row in infos]) for key in infos[0]},
    )


def write_dataset(
    controller_spec: Any,
    scenario: str,
    episodes: int | None = None,
    seed: int = 0,
    *,
    dataset_id: str | None = None,
    root: Path | str | None = None,
    max_episode_s: float | None = None,
    controller_params: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> Any:
    """Roll out ``controller_spec`` on ``scenario`` and write a Minari dataset; returns the ``MinariDataset``."""
    import gymnasium as gym
    import minari

    spec = ControllerSpec.of(controller_spec, controller_params)  # parsed and checked once
    sc = get_scenario(scenario, episodes, seed, max_episode_s)
    env_kwargs, eps = dataset_plan(sc)
    env_kwargs = {**env_kwargs, **spec.env_requirements()}  # mpc's preview, a preview policy's
    label = spec.label.replace(":", "-").replace("/", "-").replace(".", "-")
    dataset_id = dataset_id or f"wheelleg/{sc.name}/{label}-v0"
    # the folder and the id checked before anything is made or run (Minari makes the folders before it checks)
    folder = check_root(Path(root) if root is not None else Path(_root()))
    target = check_dataset_id(dataset_id, folder)
    if (target / "data").exists() and not overwrite:
        raise ValueError(f"dataset {dataset_id!r} exists under {folder}; allowed: a new --dataset-id, or --overwrite")
    if target.exists() and not (target / "data").is_dir() and any(target.iterdir()):
        raise ValueError(f"--dataset-id {dataset_id!r}: {target} exists and is not a Minari dataset (a namespace, or "
                         "something else); give another id")
    saved = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(folder.resolve())  # Minari takes its folder from the environment only
    try:
        return _write(minari, gym, spec, sc, env_kwargs, eps, dataset_id, target, overwrite)
    finally:
        if saved is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = saved


def _write(minari, gym, spec, sc, env_kwargs, eps, dataset_id, target, overwrite) -> Any:
    import shutil

    made = [p for p in (target, *target.parents) if not p.exists()]  # what a failure below must not leave behind
    env = gym.make(sc.env_id, **env_kwargs)
    try:
        predictor = spec.build(env.unwrapped.robot)
        buffers = [rollout_episode(env, predictor, ep, i) for i, ep in enumerate(eps)]
        if overwrite and target.exists():
            shutil.rmtree(target)  # only now: a run that fails keeps the old dataset
        try:
            return minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=env,
                algorithm_name=f"wheelleg controller {spec.label}",
                code_permalink="eval/dataset.py of the wheelleg repository",
                author="wheelleg",
                author_email="see the wheelleg repository",
                description=(
                    f"{spec.label} on {sc.name} ({sc.description}); {len(eps)} episode(s), "
                    f"reset seeds {[e.reset_seed for e in eps]}; observations, actions, rewards and the env's info "
                    f"signals. Made by `wheelleg dataset`."
                ),
                data_format="arrow",
                eval_env=env.spec,
            )
        except BaseException:
            for p in made:  # the folders this call made, innermost first: no half dataset breaks the next call
                shutil.rmtree(p, ignore_errors=True)
            raise
    finally:
        env.close()


def _root() -> str:
    return os.environ.get("MINARI_DATASETS_PATH") or str(Path.home() / ".minari" / "datasets")


def add_parser(subparsers: Any) -> None:
    """Add ``dataset`` to the ``wheelleg`` command."""
    from wheelleg.learned.predictor import ALLOWED_TEXT
    from wheelleg.eval.scenarios import SCENARIO_NAMES

    p = subparsers.add_parser(
        "dataset",
        help="a controller's rollouts on a scenario as a Minari dataset (offline RL, imitation)",
        description="Roll out one controller on one scenario and write a Minari dataset (observations, actions, "
        "rewards, the info signals); minari.load_dataset(ID) loads it and recover_environment() rebuilds the env.",
    )
    p.add_argument("--controller", required=True, metavar="NAME", help=f"one of: {ALLOWED_TEXT}")
    p.add_argument("--scenario", required=True, choices=SCENARIO_NAMES)
    p.add_argument("--episodes", type=int, default=None, metavar="N", help="episodes (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="shifts the scenario's seeds (default 0)")
    p.add_argument("--max-episode-s", type=float, default=None, metavar="S", help="cut every episode at S seconds")
    p.add_argument("--dataset-id", default=None, metavar="ID", help="default wheelleg/<scenario>/<controller>-v0")
    p.add_argument("--root", type=Path, default=None, metavar="DIR",
                   help="datasets folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    p.add_argument("--overwrite", action="store_true", help="replace a dataset of the same id")
    p.add_argument("--allow-pickle", action="store_true", help="allow policy:PATH to load an SB3 .zip (a pickle)")
    p.set_defaults(func=run_dataset_cli)


def run_dataset_cli(args: argparse.Namespace) -> int:
    ds = write_dataset(
        args.controller, args.scenario, args.episodes, args.seed, dataset_id=args.dataset_id, root=args.root,
        max_episode_s=args.max_episode_s, controller_params={"allow_pickle": True} if args.allow_pickle else None,
        overwrite=args.overwrite,
    )  # fmt: skip
    where = args.root if args.root is not None else _root()
    print(f"wrote Minari dataset {ds.spec.dataset_id} ({ds.total_episodes} episodes, {ds.total_steps} steps) "
          f"under {where}")
    return 0
