"""The speed-and-stroke bound of an evaluation episode: its path, the cache, and the open-loop MuJoCo replay.

:func:`wheelleg.bounds.speed_stroke.speed_bound` needs the course (the env's terrain), the path the built-in driver
follows and the limits; this module gets them from an episode of a course scenario and proves the plan:

1. **Path**: one reference run of the episode with the ``exact`` controller (it keeps four wheels down), whose body
   (x, y, yaw) over time is the driver's path at the scenario's speed.
2. **Bound**: the SCP on that path (``wheelleg.bounds.speed_stroke``).
3. **Replay**: the plan's cylinder trajectory fed open-loop to the same env (:class:`ReplayPredictor`: each step's
   command is the plan's next length less its last, over the control period); the simulated max |pitch| / |roll|
   must come within 0.3 deg of the bound (:data:`ACHIEVABILITY_TOL_DEG`). The replay's own path becomes the path
   of one more SCP round when it differs from the reference path by more than :data:`PATH_TOL_M`.

The result is cached per question (never per controller): a JSON file named ``<run key>-<settings key>.json``,
the run key the SHA-256 of everything the question is made of (the terrain's heights and placement, the driving
speed, the episode limit, the robot's declared geometry and limits, the problem settings and exact's reference run,
:func:`cache_key`), the settings key that of the solver's accuracy settings and the path rounds
(:func:`settings_key`), in ``$WHEELLEG_CACHE_DIR`` (default ``~/.cache/wheelleg/speed_bound``). Every setting is
checked before the cache is read; a call that asks for settings gets a result computed with them, and one that
asks for none the run's committed (or cached) result, whatever settings it needed (:func:`episode_bound`). The
built-in courses' results are committed in ``data/speed_bound/`` (:mod:`wheelleg.data`) and read first; a miss anywhere recomputes
(minutes: the paper course is ~2.5 min of SCP on this machine). The key needs exact's run of the episode (seconds;
once per process and episode).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg.bounds import speed_stroke as sb
from wheelleg.eval.metrics import virtual_leg_time_s
from wheelleg.eval.scenarios import EpisodeSpec, Scenario

#: The replay must reach the bound within this (deg) for the plan to count as achieved (issue #16).
ACHIEVABILITY_TOL_DEG = 0.3
#: The replay's path must match the path the plan was made for within this (m), or one more round is run.
PATH_TOL_M = 0.05
#: Bumped whenever the model or the cache layout changes: old cache files then miss.
#: 2: the nonlinear check holds the path's yaw and x, y (wheelleg.bounds.speed_stroke, item 2); 3: SCP goes on after a step
#: its trust region cut (item 6); 4: the key's layout: every input (exact's reference run, the geometry's declared
#: fields only, every setting, :func:`bound_key`), the model that of 3 (the committed results were re-keyed, not
#: recomputed: ``rekeyed_from`` in each file names its key under 3).
CACHE_VERSION = "speed-bound/4"
#: Committed results of the built-in courses.
#: (``data/speed_bound/`` beside this package: in a checkout, the repository's data folder; installed, the package
#: data of ``wheelleg.data``, which the build puts beside ``wheelleg.eval`` the same way)
COMMITTED_CACHE_DIR = Path(__file__).resolve().parents[1] / "data" / "speed_bound"


def cache_dir() -> Path:
    """The user's cache of speed bounds: ``$WHEELLEG_CACHE_DIR`` or ``$XDG_CACHE_HOME/wheelleg/speed_bound``."""
    env = os.environ.get("WHEELLEG_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "wheelleg" / "speed_bound"


class ReplayPredictor:
    """Open-loop replay of planned cylinder lengths (T, 4) on the control grid: step k commands
    ``(L[k+1] - L[k]) / dt`` as a fraction of the speed limit, whatever the observation says."""

    name = "speed-bound-replay"

    def __init__(self, lengths_m: np.ndarray, dt_s: float, speed_limit_m_s: float) -> None:
        L = np.asarray(lengths_m, dtype=float)
        self._actions = np.clip(np.diff(L, axis=0) / dt_s / speed_limit_m_s, -1.0, 1.0).astype(np.float32)
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        if episode_start is not None and bool(np.any(episode_start)):
            self._k = 0
        a = self._actions[min(self._k, len(self._actions) - 1)] if self._k < len(self._actions) else np.zeros(4, np.float32)
        self._k += 1
        return a.copy(), state


@dataclass
class EpisodeBound:
    """The bound of one episode, its replay in MuJoCo, and where it came from."""

    key: str
    summary: dict[str, Any]  # SpeedBoundResult.summary() plus the replay's numbers
    lengths_m: np.ndarray  # (T, 4) the plan on the control grid
    pitch_rad: np.ndarray  # (T,) the plan's pitch in the model
    roll_rad: np.ndarray

    def metrics(self) -> dict[str, Any]:
        """The four ``bound_speed_*`` metrics of ``wheelleg.eval.metrics`` (None where infeasible)."""
        s = self.summary
        return {
            "bound_speed_max_abs_pitch_deg": s.get("max_abs_pitch_deg"),
            "bound_speed_max_abs_roll_deg": s.get("max_abs_roll_deg"),
            "bound_speed_rms_pitch_deg": s.get("rms_pitch_deg"),
            "bound_speed_rms_roll_deg": s.get("rms_roll_deg"),
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "version": CACHE_VERSION,
            "key": self.key,
            "summary": self.summary,
            "lengths_mm": np.round(self.lengths_m * 1e3, 4).tolist(),
            "pitch_deg": np.round(np.degrees(self.pitch_rad), 5).tolist(),
            "roll_deg": np.round(np.degrees(self.roll_rad), 5).tolist(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "EpisodeBound":
        return cls(
            key=d["key"],
            summary=d["summary"],
            lengths_m=np.asarray(d["lengths_mm"], dtype=float).reshape(-1, 4) * 1e-3,
            pitch_rad=np.radians(np.asarray(d["pitch_deg"], dtype=float)),
            roll_rad=np.radians(np.asarray(d["roll_deg"], dtype=float)),
        )


#: The reference run's path and cylinder lengths enter the key rounded to this (m, rad, s): far finer than any
#: change of ``exact`` that moves its path, far coarser than the last-bit differences of one build's floating point
#: on another processor (a perturbation of 1e-6 of one action moved the paper course's path by 3e-8 m at most).
REFERENCE_QUANTUM = 1e-5
#: Settings that change the question (the bound of another program), so they key the run: the joint program's
#: roll-minus-pitch offset (``wheelleg speed-bound --frontier``) and the stroke's margin. The others only set the
#: accuracy of its answer (knots, tolerance, iterations, trust region, path rounds): the key's second part.
PROBLEM_SETTINGS: tuple[str, ...] = ("joint_roll_offset_deg", "stroke_margin_m")
#: :func:`episode_bound`'s own default number of path rounds (an accuracy setting like the solver's).
DEFAULT_MAX_ROUNDS = 2


def _quantized(a: Any) -> bytes:
    return np.rint(np.asarray(a, dtype=np.float64) / REFERENCE_QUANTUM).astype(np.int64).tobytes()


def _declared_fields(obj: Any) -> list[tuple[str, Any]]:
    """A dataclass's declared fields and their values, in order: never its cached properties (which land in
    ``vars()`` once read, so that a key over ``vars()`` depended on what had been read before)."""
    return [(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj)]


def cache_key(env: Any, reference: Any, problem: dict[str, Any] | None = None) -> str:
    """The run key: SHA-256 (24 hex digits) over every input of the question the bound answers, ``env`` reset to
    its episode: the terrain (its heights and placement), the geometry's declared fields (limits included), the
    driving speed, episode limit and control period, the problem settings (:data:`PROBLEM_SETTINGS`, defaults
    filled in) and the reference run ``reference`` (exact's trace: its time, x, y, yaw and cylinder lengths, which
    are the SCP's path, start and first guess; rounded to :data:`REFERENCE_QUANTUM`), so that a change to exact
    changes the key. The accuracy settings are the key's second part (:func:`settings_key`, :func:`bound_key`)."""
    u = env.unwrapped
    h = hashlib.sha256()
    h.update(CACHE_VERSION.encode())
    t = u.terrain
    if t is None:
        h.update(b"flat")
    else:
        h.update(np.ascontiguousarray(t.heights_m, dtype=np.float64).tobytes())
        h.update(repr((t.cell_size_m, tuple(float(v) for v in t.origin_xy_m), t.start_x_m, t.end_x_m)).encode())
    h.update(repr(_declared_fields(u.geometry)).encode())
    h.update(repr((getattr(u, "speed_m_s", None), u.max_episode_s, u.dt, u.robot.cylinder_speed_limit_m_s)).encode())
    defaults = _solver_defaults()
    h.update(repr(sorted(({k: defaults[k] for k in PROBLEM_SETTINGS} | dict(problem or {})).items())).encode())
    for series in (reference.time_s, reference.body_position_m[:, 0], reference.body_position_m[:, 1],
                   reference.yaw_rad, reference.cylinder_length_m):
        h.update(_quantized(series))
    return h.hexdigest()[:24]


def settings_key(accuracy: dict[str, Any], max_rounds: int = DEFAULT_MAX_ROUNDS) -> str:
    """The key's second part: SHA-256 (12 hex digits) over the accuracy settings, defaults filled in, and the
    path rounds."""
    resolved = {k: v for k, v in _solver_defaults().items() if k not in _SET_BY_EPISODE and k not in PROBLEM_SETTINGS}
    resolved.update(accuracy)
    resolved["max_rounds"] = int(max_rounds)
    return hashlib.sha256(repr(sorted(resolved.items())).encode()).hexdigest()[:12]


def reference_run(env: Any, episode: EpisodeSpec) -> Any:
    """Exact's run of ``episode`` in ``env`` (its trace): the path the bound is computed on."""
    from wheelleg.baselines import make_controller
    from wheelleg.eval.runner import Bounds, run_episode

    return run_episode(env, make_controller("exact", env.unwrapped.robot), episode, Bounds())


#: Reference runs of this process by (env id, env arguments, reset seed and options): a benchmark asks for the
#: bound of one episode once per controller, and each ask needs the key (exact's run, seconds on a course).
_REFERENCE_RUNS: dict[tuple, Any] = {}


def _scenario_reference(scenario: Scenario, episode: EpisodeSpec, env: Any) -> Any:
    from wheelleg.eval.scenarios import kwargs_key

    memo = (scenario.env_id, kwargs_key(scenario.env_kwargs_for(episode)), episode.reset_seed,
            kwargs_key(dict(episode.reset_options or {})))
    if memo not in _REFERENCE_RUNS:
        if len(_REFERENCE_RUNS) >= 16:
            _REFERENCE_RUNS.pop(next(iter(_REFERENCE_RUNS)))
        _REFERENCE_RUNS[memo] = reference_run(env, episode)
    # the env is reset to the episode as the run left it (a field-suite episode chooses its field at reset)
    env.reset(seed=episode.reset_seed, options=None if episode.reset_options is None else dict(episode.reset_options))
    return _REFERENCE_RUNS[memo]


def episode_key(env: Any, episode: EpisodeSpec, **problem: Any) -> str:
    """The run key (:func:`cache_key`) of ``env`` driving ``episode``: exact's run of it, and the terrain its reset
    drives (a field-suite episode chooses its field at reset, so the env as built holds another). Its bounds,
    whatever their accuracy settings, are the files ``<run key>-<settings key>.json`` (:func:`_load`)."""
    ref = reference_run(env, episode)
    env.reset(seed=episode.reset_seed, options=None if episode.reset_options is None else dict(episode.reset_options))
    return cache_key(env, ref, problem)


def bound_key(scenario: Scenario, episode: EpisodeSpec, *, max_rounds: int | None = None, **settings: Any) -> str:
    """The full cache key ``<run key>-<settings key>`` of the bound of ``episode`` with these settings (checked
    first, :func:`check_settings`; a setting not given has its default)."""
    check_settings(settings, max_rounds)
    env = scenario.make_env(episode)
    try:
        rounds = DEFAULT_MAX_ROUNDS if max_rounds is None else int(max_rounds)
        return _full_key(env, _scenario_reference(scenario, episode, env), settings, rounds)[1]
    finally:
        env.close()


def _split(settings: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    problem = {k: v for k, v in settings.items() if k in PROBLEM_SETTINGS}
    return problem, {k: v for k, v in settings.items() if k not in PROBLEM_SETTINGS}


def _full_key(env: Any, reference: Any, settings: dict[str, Any], max_rounds: int) -> tuple[str, str]:
    problem, accuracy = _split(settings)
    run = cache_key(env, reference, problem)
    return run, f"{run}-{settings_key(accuracy, max_rounds)}"


def _read_file(f: Path, key: str) -> dict[str, Any] | None:
    """The cache file ``f`` if it is of this version and holds ``key``, else None."""
    if not f.is_file():
        return None
    try:
        data = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    if isinstance(data, dict) and data.get("version") == CACHE_VERSION and data.get("key") == key:
        return data
    return None


def _read_cached(name: str, key: str) -> dict[str, Any] | None:
    """The cache file ``name`` of this version and ``key`` (the user's cache, then the committed one), or None."""
    for d in (cache_dir(), COMMITTED_CACHE_DIR):
        data = _read_file(d / name, key)
        if data is not None:
            return data
    return None


def _write_cached(name: str, data: dict[str, Any], directory: Path | None = None) -> Path | None:
    d = directory or cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
        f = d / name
        f.write_text(json.dumps(_json_safe(data)))
        return f
    except OSError:
        return None  # a read-only cache only costs recomputation


def _load(key: str) -> EpisodeBound | None:
    """The cached bound of ``key``. A full key ``<run key>-<settings key>`` (:func:`bound_key`) names one file: the
    user's cache, then the committed one. A run key alone (:func:`episode_key`) takes the run's bound whatever
    its accuracy settings: the committed files first, then the user's, a converged one before one that did not
    converge (then by name), so that an experiment in the user's cache never replaces a committed result."""
    if "-" in key:
        data = _read_cached(f"{key}.json", key)
        return None if data is None else EpisodeBound.from_json(data)
    for d in (COMMITTED_CACHE_DIR, cache_dir()):
        found = []
        for f in sorted(d.glob(f"{key}-*.json")) if d.is_dir() else ():
            data = _read_file(f, f.stem)
            if data is not None:
                found.append(data)
        found.sort(key=lambda data: not converged(data.get("summary") or {}))  # stable: then by name
        if found:
            return EpisodeBound.from_json(found[0])
    return None


def _store(b: EpisodeBound, directory: Path | None = None) -> Path | None:
    return _write_cached(f"{b.key}.json", b.to_json(), directory)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def _path_of(trace: Any) -> sb.DriverPath:
    return sb.DriverPath(trace.time_s, trace.body_position_m[:, 0], trace.body_position_m[:, 1], trace.yaw_rad)


#: Scenarios whose episodes get the speed-and-stroke bound by default (their results are committed); others
#: (hills, the field suite: minutes of SCP per episode on a miss) when asked for by name.
DEFAULT_SPEED_BOUND_SCENARIOS: tuple[str, ...] = ("course-paper", "course-diagonal")


def default_bounds(speed: bool = True, scenarios: tuple[str, ...] | None = DEFAULT_SPEED_BOUND_SCENARIOS) -> Any:
    """The evaluation's bounds (``wheelleg.eval.runner.Bounds.from_baselines``) with, unless ``speed`` is False, the
    speed-and-stroke bound (:func:`episode_bound`, cached) of the episodes of ``scenarios`` (None = every course
    scenario)."""
    from dataclasses import replace

    from wheelleg.eval.runner import Bounds

    b = Bounds.from_baselines()
    if not speed:
        return b
    return replace(b, speed=ScenarioSpeedBound(None if scenarios is None else tuple(scenarios)))


@dataclass(frozen=True)
class ScenarioSpeedBound:
    """:func:`default_bounds`'s speed bound: :func:`episode_bound` of the episodes of ``scenarios`` (None = every
    course scenario), None elsewhere. A class, not a closure, so the bounds pickle (``benchmark --workers``)."""

    scenarios: tuple[str, ...] | None = None

    def __call__(self, sc: Scenario, ep: EpisodeSpec) -> EpisodeBound | None:
        return episode_bound(sc, ep) if self.scenarios is None or sc.name in self.scenarios else None


def converged(summary: dict[str, Any]) -> bool:
    """Whether a bound's SCP converged (its linear and nonlinear models agree within the tolerance): the summary's
    ``converged`` flag; a file written before the flag existed says it only in its message, which is read then."""
    if "converged" in summary:
        return bool(summary["converged"])
    return str(summary.get("message", "")).startswith("converged")


def _solver_defaults() -> dict[str, Any]:
    """The keyword settings of :func:`wheelleg.bounds.speed_stroke.speed_bound` and their defaults."""
    params = inspect.signature(sb.speed_bound).parameters.values()
    return {p.name: p.default for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY}


#: Keywords of :func:`wheelleg.bounds.speed_stroke.speed_bound` that :func:`episode_bound` passes itself, from the episode (the
#: robot's speed limit, exact's run as the start) and its own ``log`` argument: not settings.
_SET_BY_EPISODE = ("speed_limit_m_s", "start_lengths_m", "initial_lengths_m", "log")


def _real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _integer(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


#: What each setting may be: (test, the rule in words). Every setting is checked before any cache is read or
#: anything is computed (``--knot-s 0`` or ``--max-iterations 0`` is refused, not answered from the cache).
_SETTING_RULES: dict[str, tuple[Any, str]] = {
    "knot_s": (lambda v, dt: _real(v) and dt <= v <= 10.0,
               "a number of seconds from the control period ({dt:g} s: finer knots than the commands) to 10"),
    "fine_dt_s": (lambda v, dt: v is None or (_real(v) and 1e-3 <= v <= 1.0),
                  "None (the control period) or a number of seconds from 0.001 to 1"),
    "tol_deg": (lambda v, dt: _real(v) and 0.0 < v <= 10.0, "a number of degrees > 0 and <= 10"),
    "max_iterations": (lambda v, dt: _integer(v) and 1 <= v <= 100, "an integer from 1 to 100"),
    "stroke_margin_m": (lambda v, dt: _real(v) and 0.0 <= v <= 0.05, "a number of metres from 0 to 0.05"),
    "trust_length_m": (lambda v, dt: _real(v) and 0.0 < v <= 1.0, "a number of metres > 0 and <= 1"),
    "trust_angle_rad": (lambda v, dt: _real(v) and 0.0 < v <= math.pi / 2, "a number of radians > 0 and <= pi/2"),
    "joint_roll_offset_deg": (lambda v, dt: _real(v) and -45.0 <= v <= 45.0,
                              "a finite number of degrees from -45 to 45"),
}


def check_settings(asked: dict[str, Any], max_rounds: int | None = None, control_period_s: float | None = None) -> None:
    """Refuse (``ValueError``, one line) an unknown setting, one the episode sets, and a value outside its rule
    (:data:`_SETTING_RULES`; NaN and infinities too), and ``max_rounds`` other than None or an integer 1 to 10."""
    from wheelleg_env.geometry import GEOMETRY

    dt = GEOMETRY.control_period_s if control_period_s is None else float(control_period_s)
    defaults = _solver_defaults()
    allowed = [k for k in defaults if k not in _SET_BY_EPISODE]
    for k in asked:
        if k in _SET_BY_EPISODE:
            raise ValueError(f"speed-bound setting {k!r} is set by the episode (the robot's speed limit, exact's run "
                             f"as the start), not a setting; allowed: {allowed}")
        if k not in defaults:
            raise ValueError(f"unknown speed-bound setting {k!r}; allowed: {allowed}")
    for k, v in asked.items():
        if k not in _SETTING_RULES:  # a keyword speed_bound gained after this table: its own checks
            continue
        test, rule = _SETTING_RULES[k]
        ok = test(v, dt)
        if ok and _real(v) and not math.isfinite(float(v)):
            ok = False
        if not ok:
            flag = f" (--{k.replace('_', '-')})" if k in ("knot_s", "max_iterations") else ""
            raise ValueError(f"speed-bound setting {k}{flag} must be {rule.format(dt=dt)}; got {v!r}")
    if max_rounds is not None and not (_integer(max_rounds) and 1 <= max_rounds <= 10):
        raise ValueError(f"max_rounds (path rounds of the bound) must be an integer from 1 to 10; got {max_rounds!r}")


def _record_replay(summary: dict[str, Any], replay: Any, n: int) -> None:
    """Add the replay's attitude, wheel loads and termination over its first ``n`` steps to ``summary``, and how
    far it is from the plan (``replay_gap_deg``, ``achieved``)."""
    summary.update(
        replay_max_abs_pitch_deg=float(np.degrees(np.abs(replay.pitch_rad[:n]).max())),
        replay_max_abs_roll_deg=float(np.degrees(np.abs(replay.roll_rad[:n]).max())),
        replay_rms_pitch_deg=float(np.degrees(np.sqrt(np.mean(replay.pitch_rad[:n] ** 2)))),
        replay_rms_roll_deg=float(np.degrees(np.sqrt(np.mean(replay.roll_rad[:n] ** 2)))),
        replay_min_wheel_force_n=float(replay.wheel_force_n[1:n].min()),
        replay_termination=replay.termination,
        replay_virtual_leg_time_s=virtual_leg_time_s(replay.time_s, replay.virtual_leg),
    )
    summary["replay_gap_deg"] = max(
        summary["replay_max_abs_pitch_deg"] - summary["plan_max_abs_pitch_deg"],
        summary["replay_max_abs_roll_deg"] - summary["plan_max_abs_roll_deg"],
    )
    summary["achieved"] = bool(abs(summary["replay_gap_deg"]) <= ACHIEVABILITY_TOL_DEG)


def _path_drift_m(path: sb.DriverPath, new_path: sb.DriverPath) -> float:
    """The largest difference (m) in x between two paths over the times of ``path`` that ``new_path`` covers."""
    t_common = path.time_s[path.time_s <= new_path.time_s[-1]]
    new_x = np.interp(t_common, new_path.time_s, new_path.x_m)
    return float(np.abs(new_x - np.interp(t_common, path.time_s, path.x_m)).max())


def _bound_rounds(env: Any, episode: EpisodeSpec, ref: Any, max_rounds: int, log: Any,
                  settings: dict[str, Any]) -> tuple[dict[str, Any], sb.SpeedBoundResult]:
    """The bound's rounds on ``env``: SCP on the path of exact's run ``ref``, the plan replayed in MuJoCo, and while
    the replay's path drifts from the one planned for by more than :data:`PATH_TOL_M`, SCP again on the replay's
    path from the last plan (at most ``max_rounds`` rounds). Returns the last round's summary and result."""
    from wheelleg.eval.runner import Bounds, run_episode

    u = env.unwrapped
    path = _path_of(ref)
    start = ref.cylinder_length_m[0]
    v_lim = u.robot.cylinder_speed_limit_m_s
    summary: dict[str, Any] = {}
    result = None
    init = ref.cylinder_length_m  # SCP starts from exact's run, then from the last plan
    for rnd in range(1, max_rounds + 1):
        result = sb.speed_bound(
            u.terrain, path, u.geometry, speed_limit_m_s=v_lim, start_lengths_m=start, log=log,
            initial_lengths_m=init, **settings
        )
        summary = result.summary()
        summary["path_rounds"] = rnd
        summary["settings"] = {**_resolved_settings(settings), "max_rounds": max_rounds}
        if not result.feasible:
            break
        replay = run_episode(env, ReplayPredictor(result.lengths_m, u.dt, v_lim), episode, Bounds())
        _record_replay(summary, replay, min(len(replay.time_s), len(result.pitch_rad)))
        new_path = _path_of(replay)
        drift = _path_drift_m(path, new_path)
        summary["path_drift_m"] = drift
        if log is not None:
            log(f"round {rnd}: plan {summary['plan_max_abs_pitch_deg']:.3f} / {summary['plan_max_abs_roll_deg']:.3f}, "
                f"replay {summary['replay_max_abs_pitch_deg']:.3f} / {summary['replay_max_abs_roll_deg']:.3f} deg, "
                f"path drift {drift * 1e3:.0f} mm")
        if drift <= PATH_TOL_M:
            break
        init = np.stack(
            [np.interp(new_path.time_s, path.time_s[0] + result.time_s, result.lengths_m[:, i]) for i in range(4)],
            axis=1,
        )
        path = new_path
    assert result is not None
    return summary, result


def _resolved_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """Every setting of :func:`wheelleg.bounds.speed_stroke.speed_bound` the bound is computed with (defaults
    filled in)."""
    return {**{k: v for k, v in _solver_defaults().items() if k not in _SET_BY_EPISODE}, **settings}


def episode_bound(
    scenario: Scenario,
    episode: EpisodeSpec,
    *,
    use_cache: bool = True,
    log: Any = None,
    max_rounds: int | None = None,
    **settings: Any,
) -> EpisodeBound:
    """The speed-and-stroke bound of ``episode`` of a course scenario, replayed in MuJoCo (module docstring).

    ``settings`` go to :func:`wheelleg.bounds.speed_stroke.speed_bound` (e.g. ``knot_s``, ``tol_deg``,
    ``max_iterations``); ``max_rounds`` (default :data:`DEFAULT_MAX_ROUNDS`) bounds the path rounds. All are
    checked first (:func:`check_settings`), before the cache is read, and every one is in the cache key
    (:func:`bound_key`): a cached result is used only for the settings it was computed with. Where no accuracy
    setting is asked for (neither the solver's nor ``max_rounds``), the run's bound is the committed one (or the
    cached one) whatever settings it was computed with: the run's best (:func:`_load`), else one computed with the
    defaults. Exact's reference run (the path) is part of the key, so a change to exact misses the cache.
    """
    if scenario.kind != "course":
        raise ValueError(f"the speed bound is for course scenarios; {scenario.name!r} is {scenario.kind!r}")
    check_settings(settings, max_rounds)
    asked_accuracy = max_rounds is not None or bool(_split(settings)[1])
    rounds = DEFAULT_MAX_ROUNDS if max_rounds is None else int(max_rounds)
    env = scenario.make_env(episode)
    try:
        check_settings(settings, rounds, env.unwrapped.geometry.control_period_s)
        ref = _scenario_reference(scenario, episode, env)
        run, key = _full_key(env, ref, settings, rounds)
        if use_cache:
            hit = _load(key) or (None if asked_accuracy else _load(run))
            if hit is not None:
                return hit
        summary, result = _bound_rounds(env, episode, ref, rounds, log, settings)
        b = EpisodeBound(key, summary, result.lengths_m, result.pitch_rad, result.roll_rad)
        if use_cache:
            _store(b)
        return b
    finally:
        env.close()


# --------------------------------------------------------------------------------------------------
# every episode of a scenario (hills, the field suite)
# --------------------------------------------------------------------------------------------------
#: What a row of :func:`scenario_bounds` keeps of an episode's summary.
ROW_KEYS: tuple[str, ...] = (
    "feasible", "max_abs_pitch_deg", "max_abs_roll_deg", "rms_pitch_deg", "rms_roll_deg", "plan_max_abs_pitch_deg",
    "plan_max_abs_roll_deg", "replay_max_abs_pitch_deg", "replay_max_abs_roll_deg", "replay_virtual_leg_time_s",
    "achieved", "solve_time_s", "message",
)


def _episode_row(name: str, episodes: int, max_episode_s: float | None, index: int,
                 settings: dict[str, Any]) -> dict[str, Any]:
    """The bound of episode ``index`` of scenario ``name`` as a row (a worker process's task: it rebuilds the
    scenario by name)."""
    import time

    from wheelleg.eval.scenarios import get_scenario

    sc = get_scenario(name, episodes=episodes, max_episode_s=max_episode_s)
    ep = sc.episodes[index]
    t0 = time.perf_counter()
    s = episode_bound(sc, ep, **settings).summary
    row = {"episode": ep.name, "wall_s": round(time.perf_counter() - t0, 1)}
    row.update({k: s.get(k) for k in ROW_KEYS})
    row["converged"] = converged(s)
    return row


def aggregate_rows(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The scenario's summary over its episodes' rows: counts (feasible, converged, achieved), the worst episode
    of each axis' minimum, of the one-trajectory plan's and of the replay's max, and the mean of the plans' least
    RMS (the feasible episodes only; the infeasible ones are named)."""
    ok = [r for r in rows if r.get("feasible")]

    def values(key: str) -> list[float]:
        return [r[key] for r in ok if r.get(key) is not None]

    def worst(key: str) -> float | None:
        return max(values(key), default=None)

    def mean(key: str) -> float | None:
        vals = values(key)
        return float(np.mean(vals)) if vals else None

    out: dict[str, Any] = {
        "episodes": len(rows), "feasible": len(ok), "converged": sum(bool(r.get("converged")) for r in ok),
        "achieved": sum(bool(r.get("achieved")) for r in ok),
        "infeasible": [r["episode"] for r in rows if not r.get("feasible")],
    }
    for key in ("max_abs_pitch_deg", "max_abs_roll_deg", "plan_max_abs_pitch_deg", "plan_max_abs_roll_deg",
                "replay_max_abs_pitch_deg", "replay_max_abs_roll_deg"):
        out[key] = worst(key)
    out["rms_pitch_deg_mean"], out["rms_roll_deg_mean"] = mean("rms_pitch_deg"), mean("rms_roll_deg")
    out["solve_time_s_total"] = float(sum(r.get("solve_time_s") or 0.0 for r in rows))
    return out


def scenario_bounds(name: str, episodes: int | None = None, *, max_episode_s: float | None = None, workers: int = 1,
                    log: Any = None, **settings: Any) -> dict[str, Any]:
    """The speed-and-stroke bound of every episode of scenario ``name`` (:func:`episode_bound`, each cached, so an
    interrupted run resumes), ``workers`` episodes at a time in processes of their own: ``{"what", "how",
    "summary", "rows"}`` (:func:`aggregate_rows`; one row per episode, :data:`ROW_KEYS`)."""
    from concurrent.futures import ProcessPoolExecutor

    from wheelleg.eval.scenarios import get_scenario

    check_settings({k: v for k, v in settings.items() if k != "max_rounds"}, settings.get("max_rounds"))
    sc = get_scenario(name, episodes=episodes, max_episode_s=max_episode_s)
    if sc.kind != "course":
        raise ValueError(f"the speed bound is for course scenarios; {name!r} is {sc.kind!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1; got {workers!r}")
    n = len(sc.episodes)
    args = [(name, n, max_episode_s, i, dict(settings)) for i in range(n)]
    rows: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=min(workers, n)) if workers > 1 else contextlib.nullcontext() as pool:
        for row in (pool.map if pool is not None else map)(_episode_row, *zip(*args)):
            rows.append(row)
            if log is not None:
                log(_row_line(row))
    return {
        "what": (f"the speed-and-stroke bound (wheelleg.bounds.speed_stroke, cache {CACHE_VERSION}) of the {n} episodes of "
                 f"{name} ({sc.description}), each replayed open-loop in MuJoCo; the summary holds the worst episode "
                 f"of each axis' minimum, of the one-trajectory plan's and of the replay's max, and the mean of the "
                 f"plans' RMS"),
        "how": (f"wheelleg speed-bound --scenario {name} --episodes {n}"
                + (f" --max-episode-s {max_episode_s:g}" if max_episode_s is not None else "")
                + "".join(f" --{k.replace('_', '-')} {v}" for k, v in settings.items())),
        "summary": aggregate_rows(rows),
        "rows": rows,
    }


def _row_line(r: dict[str, Any]) -> str:
    if not r.get("feasible"):
        return f"{r['episode']}: {r.get('message')}"
    return (f"{r['episode']}: max |pitch| >= {r['max_abs_pitch_deg']:.3f}, |roll| >= {r['max_abs_roll_deg']:.3f} deg; "
            f"one trajectory {r['plan_max_abs_pitch_deg']:.3f} / {r['plan_max_abs_roll_deg']:.3f}, replay "
            f"{r['replay_max_abs_pitch_deg']:.3f} / {r['replay_max_abs_roll_deg']:.3f} ({r['wall_s']:.0f} s)")


# --------------------------------------------------------------------------------------------------
# the sweep over cylinder speed limits and driving speeds, and the `wheelleg speed-bound` command
# --------------------------------------------------------------------------------------------------
#: The sweep of issue #16: cylinder speed limits (mm/s) and driving speeds (km/h).
SWEEP_LIMITS_MM_S: tuple[float, ...] = (30.0, 45.0, 60.0, 90.0)
SWEEP_SPEEDS_KMH: tuple[float, ...] = (1.0, 2.0, 3.0)


def scenario_with(scenario: Scenario, **env_kwargs: Any) -> Scenario:
    """``scenario`` with some env arguments replaced (e.g. ``speed_kmh``, ``cylinder_speed_limit_mm_s``)."""
    from dataclasses import replace

    return replace(scenario, env_kwargs={**scenario.env_kwargs, **env_kwargs})


def sweep(
    scenario: Scenario,
    limits_mm_s: tuple[float, ...] = SWEEP_LIMITS_MM_S,
    speeds_kmh: tuple[float, ...] = SWEEP_SPEEDS_KMH,
    log: Any = None,
    ray: Any = None,
    **settings: Any,
) -> list[dict[str, Any]]:
    """The bound of the scenario's first episode for every (limit, speed) pair: one row each, cached as any.
    ``ray``: a :class:`wheelleg.eval.executor.RayOptions`, every pair then one Ray task (the same rows)."""
    if ray is not None:
        from wheelleg.eval.executor import Job, run_jobs

        pairs = [(kmh, lim) for kmh in speeds_kmh for lim in limits_mm_s]
        jobs = [Job(f"sweep/{scenario.name}-{kmh:g}kmh-{lim:g}mms", _sweep_row, (scenario, kmh, lim, dict(settings)),
                    label=f"{scenario.name} {kmh:g} km/h, {lim:g} mm/s") for kmh, lim in pairs]
        return run_jobs(jobs, ray=ray)
    rows = []
    for kmh in speeds_kmh:
        for lim in limits_mm_s:
            sc = scenario_with(scenario, speed_kmh=float(kmh), cylinder_speed_limit_mm_s=float(lim))
            b = episode_bound(sc, sc.episodes[0], log=log, **settings)
            rows.append({"speed_kmh": kmh, "cylinder_speed_limit_mm_s": lim, **b.summary})
            if log is not None:
                log(f"{kmh:g} km/h, {lim:g} mm/s: pitch {b.summary.get('max_abs_pitch_deg')}, roll "
                    f"{b.summary.get('max_abs_roll_deg')}")
    return rows


def _sweep_row(scenario: Scenario, kmh: float, lim: float, settings: dict[str, Any]) -> dict[str, Any]:
    """One (speed, limit) row of :func:`sweep` (a Ray task of ``--sweep --ray``: cached on its node as any)."""
    sc = scenario_with(scenario, speed_kmh=float(kmh), cylinder_speed_limit_mm_s=float(lim))
    return {"speed_kmh": kmh, "cylinder_speed_limit_mm_s": lim, **episode_bound(sc, sc.episodes[0], **settings).summary}


#: Roll-minus-pitch offsets (deg) of the joint program's caps that ``wheelleg speed-bound --frontier`` sweeps by
#: default: the frontier from a plan that gives up more on the pitch (-2) to one that gives up more on the roll (+2).
FRONTIER_OFFSETS_DEG: tuple[float, ...] = (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)


def frontier(
    scenario: Scenario,
    offsets_deg: tuple[float, ...] = FRONTIER_OFFSETS_DEG,
    log: Any = None,
    **settings: Any,
) -> list[dict[str, Any]]:
    """The Pareto frontier of (max |pitch|, max |roll|) that one cylinder trajectory reaches on the scenario's first
    episode: one SCP bound per ``joint_roll_offset_deg`` in ``offsets_deg`` (``wheelleg.bounds.speed_stroke``), each plan
    replayed in MuJoCo. Rows (sorted by offset): ``joint_roll_offset_deg`` and the bound's summary (its per-axis
    minima, the plan's ``plan_max_abs_*`` point of the frontier, the replay's). Every row has the same accuracy
    settings (those given, else the defaults) and is cached under its own key (the offset is part of the question);
    the rows are cached together under the key of the run's bound (offset 0) with those settings
    (:func:`load_frontier`). Each plan is solved on its own replay's path (:func:`episode_bound`'s rounds), so the
    per-axis minima of the rows differ by the paths' small differences."""
    offsets = sorted(float(o) for o in offsets_deg)
    if not offsets or not all(math.isfinite(o) for o in offsets):
        raise ValueError(f"frontier offsets must be one or more finite numbers (deg); got {list(offsets_deg)}")
    if "joint_roll_offset_deg" in settings:
        raise ValueError("the frontier sets joint_roll_offset_deg itself (one bound per offset): give the offsets")
    max_rounds = settings.pop("max_rounds", None)
    check_settings({**settings, "joint_roll_offset_deg": offsets[0]}, max_rounds)
    check_settings({**settings, "joint_roll_offset_deg": offsets[-1]}, max_rounds)
    # every row with the same accuracy settings, given or the defaults: never a cached offset-0 row computed with
    # others (the run's committed bound, which a call without settings takes, may have other knots)
    problem, accuracy = _split(settings)
    fixed = {**{k: v for k, v in _resolved_settings({}).items() if k not in PROBLEM_SETTINGS}, **accuracy, **problem}
    rounds = DEFAULT_MAX_ROUNDS if max_rounds is None else int(max_rounds)
    rows = []
    for off in offsets:  # each offset its own question, cached under its own key
        b = episode_bound(scenario, scenario.episodes[0], log=log, max_rounds=rounds, joint_roll_offset_deg=off,
                          **fixed)
        rows.append({"joint_roll_offset_deg": off, **b.summary})
        if log is not None:
            log(f"offset {off:+g} deg: plan {b.summary.get('plan_max_abs_pitch_deg')} / "
                f"{b.summary.get('plan_max_abs_roll_deg')}, replay {b.summary.get('replay_max_abs_pitch_deg')} / "
                f"{b.summary.get('replay_max_abs_roll_deg')} deg")
    # under the key of the run's bound (offset 0) with these settings, which the benchmark's report looks up
    store_frontier(bound_key(scenario, scenario.episodes[0], max_rounds=rounds, **fixed), rows)
    return rows


def store_frontier(key: str, rows: list[dict[str, Any]], directory: Path | None = None) -> Path | None:
    """Cache a frontier (:func:`frontier`'s rows) under the run's bound key (beside the bounds)."""
    return _write_cached(f"frontier-{key}.json", {"version": CACHE_VERSION, "key": key, "rows": rows}, directory)


def load_frontier(key: str) -> list[dict[str, Any]] | None:
    """The cached frontier of the run with bound key ``key`` (the user's cache, then the committed one), or None."""
    data = _read_cached(f"frontier-{key}.json", key)
    return None if data is None else list(data["rows"])


def frontier_points(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], float, float]:
    """The frontier's feasible rows, by their plan's max |roll|, and the per-axis minima (P*, R*, deg) over them
    (NaN without a feasible row)."""
    ok = sorted((r for r in rows if r.get("feasible") and r.get("plan_max_abs_pitch_deg") is not None),
                key=lambda r: r["plan_max_abs_roll_deg"])
    if not ok:
        return [], math.nan, math.nan
    return ok, min(r["max_abs_pitch_deg"] for r in ok), min(r["max_abs_roll_deg"] for r in ok)


def frontier_gap_deg(rows: list[dict[str, Any]], max_pitch_deg: float, max_roll_deg: float) -> float | None:
    """How far a controller's (max |pitch|, max |roll|) lies beyond the frontier of :func:`frontier` (deg): the
    ``d`` with (pitch - d, roll - d) on the frontier, the frontier's plan points interpolated linearly along their
    offset at the controller's own offset ``(roll - R*) - (pitch - P*)``. 0 or less: on or inside the frontier
    (within the model's error); None when the controller's offset lies outside the rows' range or no row is
    feasible."""
    ok, P, R = frontier_points(rows)
    if not ok:
        return None
    offs = np.array([(r["plan_max_abs_roll_deg"] - R) - (r["plan_max_abs_pitch_deg"] - P) for r in ok])
    order = np.argsort(offs)
    offs, pitch = offs[order], np.array([ok[i]["plan_max_abs_pitch_deg"] for i in order])
    off_c = (max_roll_deg - R) - (max_pitch_deg - P)
    if not offs[0] - 1e-6 <= off_c <= offs[-1] + 1e-6:
        return None
    return float(max_pitch_deg - np.interp(off_c, offs, pitch))


def _new_figure(size: tuple[float, float], ncols: int = 1) -> tuple[Any, Any]:
    """A matplotlib figure drawn off-screen (Agg) and its axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, ncols)


def _save_figure(fig: Any, path: Any) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out


#: What ``--plot`` writes (matplotlib's Agg canvas, by the file's suffix).
PLOT_SUFFIXES: tuple[str, ...] = (".png", ".pdf", ".svg")


def plot_frontier(rows: list[dict[str, Any]], path: Any, points: dict[str, tuple[float, float]] | None = None,
                  title: str = "") -> Any:
    """The frontier's plan and replay points (max |pitch| against max |roll|), the per-axis minima, and the
    controllers' ``points`` ({name: (max pitch, max roll)}) beside it (PNG)."""
    ok, P, R = frontier_points(rows)
    fig, ax = _new_figure((6.4, 4.8))
    if ok:
        ax.plot([r["plan_max_abs_roll_deg"] for r in ok], [r["plan_max_abs_pitch_deg"] for r in ok], "o-", color="C0",
                label="frontier: one trajectory (plan)")
        ax.plot([r["replay_max_abs_roll_deg"] for r in ok], [r["replay_max_abs_pitch_deg"] for r in ok], "x",
                color="C0", label="its MuJoCo replay")
        ax.plot([R], [P], "*", color="k", ms=10, label=f"each axis alone ({P:.2f} / {R:.2f})")
    for k, (name, (p, r)) in enumerate((points or {}).items()):
        ax.plot([r], [p], "s", color=f"C{k + 1}", label=f"{name} ({p:.2f} / {r:.2f})")
    ax.set_xlabel("max |roll| (deg)")
    ax.set_ylabel("max |pitch| (deg)")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "speed-and-stroke frontier")
    return _save_figure(fig, path)


def plot_sweep(rows: list[dict[str, Any]], path: Any, title: str = "") -> Any:
    """The sweep's max |pitch| and |roll| bounds against the speed limit, one line per driving speed (PNG)."""
    fig, axes = _new_figure((9.0, 3.8), 2)
    for ax, key, label in zip(axes, ("max_abs_pitch_deg", "max_abs_roll_deg"), ("max |pitch|", "max |roll|")):
        for kmh in sorted({r["speed_kmh"] for r in rows}):
            sel = sorted((r for r in rows if r["speed_kmh"] == kmh), key=lambda r: r["cylinder_speed_limit_mm_s"])
            ax.plot([r["cylinder_speed_limit_mm_s"] for r in sel], [r.get(key) or float("nan") for r in sel],
                    marker="o", label=f"{kmh:g} km/h")
        if key == "max_abs_pitch_deg":
            ax.axhline(1.08, color="0.4", ls=":", lw=1, label="paper NSGA-II 1.08 (pitch)")
        else:
            ax.axhline(1.19, color="0.4", ls=":", lw=1, label="paper NSGA-II 1.19 (roll)")
        ax.set_xlabel("cylinder speed limit (mm/s)")
        ax.set_ylabel(f"speed-and-stroke bound, {label} (deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title or "speed-and-stroke bound")
    return _save_figure(fig, path)


def _run(args: Any) -> int:
    from wheelleg.eval.scenarios import get_scenario
    from wheelleg_env.outputs import check_output_file

    # everything checked before anything is computed (a bound takes minutes): the settings, the modes, the outputs
    settings: dict[str, Any] = {} if args.knot_s is None else {"knot_s": args.knot_s}
    if args.max_iterations is not None:
        settings["max_iterations"] = args.max_iterations
    check_settings(settings)
    if args.sweep and args.frontier is not None:
        raise ValueError("--sweep and --frontier are two different runs: give one")
    if args.episodes is not None and (args.sweep or args.frontier is not None):
        raise ValueError("--episodes bounds every episode of the scenario as it is; --sweep and --frontier take its "
                         "first: give one of them")
    if args.episodes is not None and (args.episodes < 1 or args.workers < 1):
        raise ValueError(f"--episodes and --workers must be >= 1; got {args.episodes} and {args.workers}")
    if args.frontier and not all(math.isfinite(o) for o in args.frontier):
        raise ValueError(f"frontier offsets must be one or more finite numbers (deg); got {args.frontier}")
    if args.plot and not (args.sweep or args.frontier is not None):
        raise ValueError("--plot draws the --sweep or the --frontier: give one of them, or leave --plot out")
    if args.plot:
        check_output_file(args.plot, "--plot", PLOT_SUFFIXES)
    if args.json:
        check_output_file(args.json, "--json")
    sc = get_scenario(args.scenario, episodes=1, max_episode_s=args.max_episode_s)
    if sc.kind != "course":
        raise ValueError(f"--scenario must be a course scenario (course-paper, course-diagonal, hills, field-suite); "
                         f"got {args.scenario!r}")
    from wheelleg.eval.executor import prepare_ray, ray_options

    ray = ray_options(args, str(cache_dir() / "ray-jobs"))
    if ray is not None and not args.sweep:
        raise ValueError("--ray runs the --sweep's (speed, limit) pairs as Ray tasks: give --sweep, or leave --ray out")
    if ray is not None:
        prepare_ray(ray)
    log = (lambda m: print(m, flush=True)) if args.verbose else None
    if args.episodes is not None:
        out = scenario_bounds(args.scenario, args.episodes, max_episode_s=args.max_episode_s, workers=args.workers,
                              log=lambda m: print(m, flush=True), **settings)
        s = out["summary"]
        f = {k: ("-" if v is None else f"{v:.3f}") for k, v in s.items() if v is None or isinstance(v, float)}
        print(f"{args.scenario}, {s['episodes']} episodes ({s['feasible']} feasible, {s['converged']} converged, "
              f"{s['achieved']} replays within {ACHIEVABILITY_TOL_DEG} deg): worst episode max |pitch| >= "
              f"{f['max_abs_pitch_deg']}, max |roll| >= {f['max_abs_roll_deg']} deg; one trajectory "
              f"{f['plan_max_abs_pitch_deg']} / {f['plan_max_abs_roll_deg']}, replay {f['replay_max_abs_pitch_deg']} / "
              f"{f['replay_max_abs_roll_deg']}; the plans' mean RMS {f['rms_pitch_deg_mean']} / "
              f"{f['rms_roll_deg_mean']} deg"
              + (f"; infeasible: {', '.join(s['infeasible'])}" if s["infeasible"] else ""))
    elif args.frontier is not None:
        rows = frontier(sc, tuple(args.frontier) or FRONTIER_OFFSETS_DEG, log=log, **settings)
        for r in rows:
            print(f"offset {r['joint_roll_offset_deg']:+g} deg: one trajectory {r.get('plan_max_abs_pitch_deg')} / "
                  f"{r.get('plan_max_abs_roll_deg')} deg, replay {r.get('replay_max_abs_pitch_deg')} / "
                  f"{r.get('replay_max_abs_roll_deg')}  ({r['message']})")
        if args.plot:
            plot_frontier(rows, args.plot, title=f"{args.scenario}: speed-and-stroke frontier")
        out: Any = rows
    elif args.sweep:
        rows = sweep(sc, log=log, ray=ray, **settings)
        for r in rows:
            print(f"{r['speed_kmh']:g} km/h, {r['cylinder_speed_limit_mm_s']:g} mm/s: max |pitch| "
                  f"{r.get('max_abs_pitch_deg')}, max |roll| {r.get('max_abs_roll_deg')}  ({r['message']})")
        if args.plot:
            plot_sweep(rows, args.plot, f"{args.scenario}: speed-and-stroke bound")
        out = rows
    else:
        b = episode_bound(sc, sc.episodes[0], log=log, **settings)
        s = b.summary
        print(s["message"] if not s.get("feasible") else
              f"{args.scenario}: max |pitch| >= {s['max_abs_pitch_deg']:.3f} deg, max |roll| >= {s['max_abs_roll_deg']:.3f} "
              f"deg; one trajectory reaches {s['plan_max_abs_pitch_deg']:.3f} / {s['plan_max_abs_roll_deg']:.3f} deg "
              f"(RMS {s['rms_pitch_deg']:.3f} / {s['rms_roll_deg']:.3f}), MuJoCo replay "
              f"{s['replay_max_abs_pitch_deg']:.3f} / {s['replay_max_abs_roll_deg']:.3f} deg; {s['message']}")
        out = s
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(_json_safe(out), indent=1))
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "speed-bound",
        help="the speed-and-stroke bound of a course run (SCP), replayed in MuJoCo; --sweep over limits and speeds",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--scenario", default="course-paper", help="a course scenario (default course-paper)")
    p.add_argument("--sweep", action="store_true",
                   help=f"every cylinder speed limit {SWEEP_LIMITS_MM_S} mm/s x driving speed {SWEEP_SPEEDS_KMH} km/h")
    p.add_argument("--knot-s", type=float, default=None, help="knot spacing of the plan (s; default the control period)")
    p.add_argument("--max-episode-s", type=float, default=None, help="shorten the run (s)")
    p.add_argument("--episodes", type=int, default=None, metavar="N",
                   help="bound every one of the scenario's first N episodes (hills' seeds, the field suite's fields; "
                        "one row each, and their worst and mean); without it, its first episode")
    p.add_argument("--workers", type=int, default=1, help="with --episodes: episodes bounded at once (processes)")
    p.add_argument("--json", metavar="FILE", help="write the result(s) as JSON")
    p.add_argument("--frontier", nargs="*", type=float, metavar="DEG", default=None,
                   help="the Pareto frontier of (max |pitch|, max |roll|) one trajectory reaches: one bound per "
                        "roll-minus-pitch offset of the joint caps (deg; default "
                        f"{' '.join(map(str, FRONTIER_OFFSETS_DEG))})")
    p.add_argument("--max-iterations", type=int, default=None, help="SCP iterations per program (default 8)")
    p.add_argument("--plot", metavar="PNG",
                   help="with --sweep: the bound against the limit and speed; with --frontier: the frontier")
    p.add_argument("--verbose", action="store_true", help="one line per SCP iteration")
    from wheelleg.eval.executor import add_ray_arguments

    add_ray_arguments(p, "the bound cache's ray-jobs folder ($WHEELLEG_CACHE_DIR/ray-jobs)")
    p.set_defaults(func=_run)
