"""Named evaluation scenarios: which env to build, with which arguments, and the list of episodes to run.

============================  ==============================================================================
``course-paper``              ``WheelLeg-Course-v0`` on the paper's course (section 3.3), one episode
``course-diagonal``           the same profile laid at 30 deg to the driving direction (pitch and roll together)
``hills``                     random hills, one episode per terrain seed; default 20 seeds, 1000 ... 1019
``insitu-table3``             ``WheelLeg-InSitu-v0`` from the five starting attitudes of the paper's Table 3
``insitu-random``             in situ from random starts (pitch in +-20 deg, roll in +-10 deg); default 20
``field-suite``               the field suite (``wheelleg_env.terrain.fields``): terraces crossed at an angle,
                              furrows and ridges, a ditch and a curb at an angle, potholes under one track, a
                              cross slope with steps or rocks, a cross slope with potholes under its uphill track;
                              of ``n`` episodes the first ``n - n // 6`` cycle through the first five families
                              (episode ``i`` is family ``i mod 5`` with field seed ``1000 + seed + i // 5``), the
                              last ``n // 6`` are ``cross-slope-potholes`` fields with seeds ``1000 + seed + j``
                              (the family came later: appended, the first five's fields and seeds stay as they
                              were); default 12 (two fields of each family)
============================  ==============================================================================

A user's field (:func:`file_scenario`, ``wheelleg eval --terrain FILE``) is a course scenario of its own,
named ``file:<name>``: one episode on a :class:`~wheelleg_env.terrain.Terrain` (from
:meth:`~wheelleg_env.terrain.Terrain.from_file` or an array). In JSON (:func:`jsonable`) a terrain is recorded by
its name, shape, cell, extent and sha256, never by its heights.

Seeds: evaluation uses seeds from :data:`EVAL_SEED_BASE` (1000) up; **training uses terrain and start seeds
below 1000**, so the hills and random starts scored here are never seen in training. ``seed`` shifts them:
episode ``i`` of ``hills`` drives terrain seed ``1000 + seed + i``; episode ``i`` of ``insitu-random`` resets
with seed ``1000 + seed + i`` (which draws the start). Every episode's ``reset`` seed is ``seed + i``
otherwise. ``episodes`` is the number of seeds for ``hills``, ``insitu-random`` and ``field-suite``; for the fixed lists
(``course-paper``, ``course-diagonal``, ``insitu-table3``) it takes the first ``episodes`` of the list.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import hashlib

import gymnasium as gym
import numpy as np

import wheelleg_env  # noqa: F401  (registers the envs)
from wheelleg.eval.metrics import ScenarioKind
from wheelleg_env.envs.course_v0 import TRAIN_SEEDS_BELOW

#: First seed used by evaluation; training stays below it.
EVAL_SEED_BASE = TRAIN_SEEDS_BELOW
#: Default number of episodes of the seeded scenarios.
DEFAULT_SEEDED_EPISODES = 20
#: The five in-situ cases of the paper's Table 3, in order.
TABLE3_CASES: tuple[str, ...] = ("table3-1", "table3-2", "table3-3", "table3-4", "table3-5")

#: Default number of episodes of ``field-suite`` (two fields of each of the six families).
DEFAULT_FIELD_SUITE_EPISODES = 12
#: The field suite's first families (``FIELD_FAMILIES[:5]``), which its episodes cycle through first; those added
#: since follow them (:func:`get_scenario`), so that the first five's episodes keep their fields and reset seeds.
FIELD_SUITE_FIRST_FAMILIES = 5

SCENARIO_NAMES: tuple[str, ...] = (
    "course-paper", "course-diagonal", "hills", "insitu-table3", "insitu-random", "field-suite"
)
#: The scenarios whose episodes are seeds (their reports carry bootstrap intervals and per-seed win counts).
SEEDED_SCENARIOS: tuple[str, ...] = ("hills", "insitu-random", "field-suite")


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a scenario: its name, env arguments over the scenario's, and how to reset."""

    name: str
    reset_seed: int
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    reset_options: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Scenario:
    """A named scenario: env id and arguments, the kind of metrics it gets, and its episodes."""

    name: str
    kind: ScenarioKind
    env_id: str
    env_kwargs: Mapping[str, Any]
    episodes: tuple[EpisodeSpec, ...]
    description: str

    def env_kwargs_for(self, episode: EpisodeSpec) -> dict[str, Any]:
        """The env arguments of one episode (the scenario's, updated by the episode's)."""
        return {**self.env_kwargs, **episode.env_kwargs}

    def make_env(self, episode: EpisodeSpec, **overrides: Any) -> gym.Env:
        """A fresh env for ``episode`` (``overrides``: env arguments over the episode's, e.g. a render mode)."""
        return gym.make(self.env_id, **{**self.env_kwargs_for(episode), **overrides})

    def describe(self) -> dict[str, Any]:
        """JSON-ready description (name, kind, env id and arguments, episode names)."""
        return {
            "name": self.name,
            "kind": self.kind,
            "env_id": self.env_id,
            "env_kwargs": jsonable(self.env_kwargs),
            "description": self.description,
            "episodes": [e.name for e in self.episodes],
        }


def jsonable(value: Any) -> Any:
    """``value`` with every terrain recorded by name, shape, cell, extent and sha256 and every array by its shape
    and sha256: what a JSON record of env arguments keeps (never the heights themselves)."""
    from wheelleg_env.terrain import Terrain

    if isinstance(value, Terrain):
        return value.describe()
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        return {"array_shape": list(value.shape), "dtype": str(value.dtype),
                "sha256": hashlib.sha256(data.tobytes()).hexdigest()}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) and len(value) > 64:
        return jsonable(np.asarray(value))
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def kwargs_key(kwargs: Mapping[str, Any]) -> str:
    """A key that is equal for equal env arguments, arrays and terrains compared by content (sha256)."""
    return repr(sorted((k, repr(jsonable(v))) for k, v in kwargs.items()))


def file_scenario(
    terrain: Any, episodes: int | None = None, seed: int = 0, max_episode_s: float | None = None
) -> Scenario:
    """A course scenario on a user's field (a :class:`~wheelleg_env.terrain.Terrain`, e.g. from
    ``Terrain.from_file``), named ``file:<terrain name>``: one episode (``episodes`` may only be 1)."""
    from wheelleg_env.terrain import Terrain

    if not isinstance(terrain, Terrain):
        raise ValueError(f"file_scenario needs a Terrain (e.g. Terrain.from_file(path)); got {type(terrain).__name__}")
    _count(episodes, 1)
    kwargs: dict[str, Any] = {"terrain": terrain}
    if max_episode_s is not None:
        kwargs["max_episode_s"] = float(max_episode_s)
    desc = f"a user's field, {terrain.description}, at 2 km/h"
    return Scenario(f"file:{terrain.name}", "course", "WheelLeg-Course-v0", kwargs,
                    (EpisodeSpec(terrain.name, reset_seed=int(seed)),), desc)


def _count(episodes: int | None, default: int) -> int:
    if episodes is None:
        return default
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a whole number >= 1; got {episodes}")
    return int(episodes)


def hills_scenario(terrain_seeds: Any, seed: int = 0, max_episode_s: float | None = None,
                   name: str = "hills") -> Scenario:
    """Random hills, one episode per terrain seed of ``terrain_seeds`` (episode ``i`` resets with seed
    ``seed + i``), at 2 km/h: ``hills`` of :func:`get_scenario` with seeds from :data:`EVAL_SEED_BASE`, or a
    validation set of training's own seeds (below it) under another ``name`` (``wheelleg.train.selection``)."""
    terrain_seeds = [int(s) for s in terrain_seeds]
    if not terrain_seeds or any(s < 0 for s in terrain_seeds):
        raise ValueError(f"hills need at least one terrain seed, each >= 0; got {terrain_seeds}")
    kwargs: dict[str, Any] = {"terrain": "hills"}
    if max_episode_s is not None:
        kwargs["max_episode_s"] = float(max_episode_s)
    eps = tuple(
        EpisodeSpec(f"seed-{s}", reset_seed=int(seed) + i, env_kwargs={"terrain_kwargs": {"seed": s}})
        for i, s in enumerate(terrain_seeds)
    )
    span = (f"{terrain_seeds[0]}..{terrain_seeds[-1]}" if terrain_seeds == list(range(terrain_seeds[0],
            terrain_seeds[-1] + 1)) else ", ".join(map(str, terrain_seeds)))
    desc = f"random hills, terrain seeds {span}, at 2 km/h"
    return Scenario(name, "course", "WheelLeg-Course-v0", kwargs, eps, desc)


def get_scenario(
    name: str, episodes: int | None = None, seed: int = 0, max_episode_s: float | None = None
) -> Scenario:
    """The scenario called ``name`` (one of :data:`SCENARIO_NAMES`), with its episode list.

    ``max_episode_s`` shortens every episode (for smoke tests); None keeps the env's own limit (the course
    length at 2 km/h x1.5, or the in-situ 6 s). Raises ValueError for an unknown name, listing the allowed.
    """
    if name not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {name!r}; allowed: {', '.join(SCENARIO_NAMES)}")
    seed = int(seed)
    if name in ("course-paper", "course-diagonal"):
        terrain = "paper" if name == "course-paper" else "paper-diagonal"
        kwargs: dict[str, Any] = {"terrain": terrain}
        if max_episode_s is not None:
            kwargs["max_episode_s"] = float(max_episode_s)
        eps = (EpisodeSpec(terrain, reset_seed=seed),)[: _count(episodes, 1)]
        desc = (
            "the paper's course (sec. 3.3: arc bump, 15 and 30 deg trapezoids, arc pit) at 2 km/h"
            if name == "course-paper"
            else "the paper's course profile at 30 deg to the driving direction, at 2 km/h"
        )
        return Scenario(name, "course", "WheelLeg-Course-v0", kwargs, eps, desc)
    if name == "hills":
        n = _count(episodes, DEFAULT_SEEDED_EPISODES)
        return hills_scenario(range(EVAL_SEED_BASE + seed, EVAL_SEED_BASE + seed + n), seed, max_episode_s)
    if name == "field-suite":
        from wheelleg_env.terrain import FIELD_FAMILIES

        kwargs = {"terrain": "field-suite"}  # one env; each episode's reset options choose its field
        if max_episode_s is not None:
            kwargs["max_episode_s"] = float(max_episode_s)
        n = _count(episodes, DEFAULT_FIELD_SUITE_EPISODES)
        first, later = FIELD_FAMILIES[:FIELD_SUITE_FIRST_FAMILIES], FIELD_FAMILIES[FIELD_SUITE_FIRST_FAMILIES:]
        n_later = n * len(later) // len(FIELD_FAMILIES)
        picks = [(first[i % len(first)], i // len(first)) for i in range(n - n_later)]
        picks += [(later[j % len(later)], j // len(later)) for j in range(n_later)]
        eps = tuple(
            EpisodeSpec(
                f"{family}-{EVAL_SEED_BASE + seed + r}",
                reset_seed=seed + i,
                reset_options={"family": family, "field_seed": EVAL_SEED_BASE + seed + r},
            )
            for i, (family, r) in enumerate(picks)
        )
        last = max(r for _, r in picks)
        desc = (f"the field suite ({', '.join(FIELD_FAMILIES)}), field seeds {EVAL_SEED_BASE + seed}.."
                f"{EVAL_SEED_BASE + seed + last}, {n} fields, at 2 km/h")
        return Scenario(name, "course", "WheelLeg-Course-v0", kwargs, eps, desc)
    kwargs = {} if max_episode_s is None else {"duration_s": float(max_episode_s)}
    if name == "insitu-table3":
        n = min(_count(episodes, len(TABLE3_CASES)), len(TABLE3_CASES))
        eps = tuple(
            EpisodeSpec(case, reset_seed=seed + i, reset_options={"case": case})
            for i, case in enumerate(TABLE3_CASES[:n])
        )
        desc = "in-situ leveling from the five starting attitudes of Table 3 (flat ground)"
        return Scenario(name, "insitu", "WheelLeg-InSitu-v0", {"case": "table3-1", **kwargs}, eps, desc)
    n = _count(episodes, DEFAULT_SEEDED_EPISODES)
    eps = tuple(
        EpisodeSpec(f"seed-{EVAL_SEED_BASE + seed + i}", reset_seed=EVAL_SEED_BASE + seed + i) for i in range(n)
    )
    desc = f"in-situ leveling from {n} random starts (pitch +-20 deg, roll +-10 deg, flat ground)"
    return Scenario(name, "insitu", "WheelLeg-InSitu-v0", {"case": "random", **kwargs}, eps, desc)
