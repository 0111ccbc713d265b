"""The one evaluation loop: run a controller on a scenario's episodes, record every step, compute the metrics.

:func:`evaluate` scores anything that predicts (STYLE point 4): a baseline by name, a learned policy
(``policy:PATH``), a predictor object or a factory ``robot -> predictor``. Per step it records the sim time,
distance, true pitch and roll, the attitude model's output, wheel loads, virtual-leg flags, CoM height,
cylinder lengths, the action and the wall time of ``predict`` (``time.perf_counter`` around the call only), and
after the episode the tilt bound: the smallest |pitch| and |roll| the cylinder stroke allows on the ground
under the four wheels (``wheelleg.bounds.stroke``), from the terrain height under each wheel centre
(``env.ground_height`` at ``data.site_xpos[index.wheel_sites]``) and the body-frame wheel centres of the
attitude model (``kinematics.wheel_centres_body`` at the measured lengths and arm angles).

JSON (:meth:`EvalResult.to_json`, ``wheelleg eval --json``), schema ``wheelleg-eval/1``; NaN is written null::

    {"schema": "wheelleg-eval/1",
     "controller": "pid", "scenario": "insitu-table3", "seed": 0,
     "scenario_info": {"name", "kind": "course"|"insitu", "env_id", "env_kwargs", "description", "episodes"},
     "versions": {"python", "platform", "wheelleg", "numpy", "mujoco", "gymnasium"},
     "wall_time_s": 1.7,
     "aggregation": {"max_abs_pitch_deg": "max", "rms_pitch_deg": "mean", ...},   # wheelleg.eval.metrics.AGGREGATION
     "summary": {<every metric of wheelleg.eval.metrics, aggregated>, "episodes_count", "tip_over_count",
                 "body_strike_count", and in situ "settle_time_*_max_s", "unsettled_*_count",
                 "final_abs_*_max_deg"},
     "intervals": {<metric>: {"mean", "low", "high", "n"}, ...},   # seeded scenarios only (wheelleg.eval.intervals)
     "episodes": [{"name", "reset_seed", "env_kwargs", "reset_options", "termination", "truncated",
                   <every metric of wheelleg.eval.metrics for this episode>}, ...]}
"""

from __future__ import annotations

import math
import platform
import sys
import time
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, Callable

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import wheelleg_env
from wheelleg.bounds import stroke as bound
from wheelleg.learned.predictor import ControllerSpec, Predictor, SpecLike
from wheelleg.eval.metrics import AGGREGATION, episode_metrics, summarize
from wheelleg.eval.intervals import intervals
from wheelleg.eval.scenarios import SEEDED_SCENARIOS, EpisodeSpec, Scenario, get_scenario, jsonable, kwargs_key
from wheelleg.eval.trace import Trace, TraceRecorder
from wheelleg_env import kinematics
from wheelleg_env.geometry import RobotGeometry
from wheelleg_env.robot import RobotSpec

#: Version tag of the JSON written by :meth:`EvalResult.to_json`.
JSON_SCHEMA = "wheelleg-eval/1"

#: (ground height under each wheel (T, 4) m, body-frame wheel centres (T, 4, 3) m, geometry)
#: -> (pitch bound (T,) rad, roll bound (T,) rad).
TiltBoundFn = Callable[[np.ndarray, np.ndarray, RobotGeometry], tuple[np.ndarray, np.ndarray]]
#: (cylinder lengths at the start (4,) m, cylinder speed limit m/s) -> shortest leveling time (s).
MinTimeFn = Callable[[np.ndarray, float], float]
#: (course scenario, episode) -> its speed-and-stroke bound (``wheelleg.eval.course_bounds.EpisodeBound``).
SpeedBoundFn = Callable[[Scenario, EpisodeSpec], Any]


@dataclass(frozen=True)
class Bounds:
    """What the hardware allows: the tilt bound per step, the in-situ minimum time and, on courses, the
    speed-and-stroke bound of the whole run (None = not computed)."""

    tilt: TiltBoundFn | None = None
    insitu_min_time: MinTimeFn | None = None
    speed: SpeedBoundFn | None = None

    @classmethod
    def from_baselines(cls) -> "Bounds":
        """The bounds of ``wheelleg.bounds.stroke``: ``min_tilt_rad`` and ``insitu_min_time_s``. The speed-and-stroke
        bound of course runs is added by :func:`wheelleg.eval.course_bounds.default_bounds` (``wheelleg eval``, ``benchmark``).
        Module-level functions, so the bounds pickle (``wheelleg benchmark --workers`` sends them to its workers)."""
        return cls(tilt=baseline_tilt_bound, insitu_min_time=baseline_insitu_min_time)


def baseline_tilt_bound(ground_m: np.ndarray, wheel_body_m: np.ndarray, geometry: RobotGeometry):
    """:meth:`Bounds.from_baselines`'s tilt bound: ``wheelleg.bounds.stroke.min_tilt_rad``'s pitch and roll."""
    pitch, roll, _feasible = bound.min_tilt_rad(ground_m, wheel_body_m[..., :2], geometry)
    return pitch, roll


def baseline_insitu_min_time(lengths_m: np.ndarray, v: float) -> float:
    """:meth:`Bounds.from_baselines`'s in-situ minimum time: ``wheelleg.bounds.stroke.insitu_min_time_s``."""
    return float(bound.insitu_min_time_s(lengths_m, v))


@dataclass
class EpisodeResult:
    """One evaluated episode: its spec, the trace, the metrics, and the terrain it ran on (None = flat)."""

    spec: EpisodeSpec
    trace: Trace
    metrics: dict[str, Any]
    terrain: Any = None  # wheelleg_env.terrain.Terrain or None
    speed_bound: Any = None  # wheelleg.eval.course_bounds.EpisodeBound of a course episode, or None

    @property
    def features(self) -> tuple[Any, ...]:
        """The terrain's marked features (name, x_start_m, x_end_m), for plots; empty on flat ground."""
        return tuple(getattr(self.terrain, "features", ()) or ())

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.spec.name,
            "reset_seed": self.spec.reset_seed,
            "env_kwargs": jsonable(self.spec.env_kwargs),
            "reset_options": None if self.spec.reset_options is None else dict(self.spec.reset_options),
            "termination": self.trace.termination,
            "truncated": self.trace.truncated,
            **self.metrics,
            **({"speed_bound": self.speed_bound.summary} if self.speed_bound is not None else {}),
        }


@dataclass
class EvalResult:
    """A controller's result on a scenario: the summary over episodes and every episode."""

    controller: str
    scenario: Scenario
    seed: int
    episodes: list[EpisodeResult]
    summary: dict[str, Any]
    wall_time_s: float
    robot: RobotSpec = field(default_factory=RobotSpec)  # the env's robot (geometry and limits)
    versions: dict[str, str] = field(default_factory=lambda: versions())

    @property
    def seeded(self) -> bool:
        """Whether the scenario's episodes are seeds (then the JSON and reports carry bootstrap intervals)."""
        from wheelleg.eval.track import track_of

        return self.scenario.name in SEEDED_SCENARIOS or track_of(self.scenario) == "realistic"

    @property
    def interval_metrics(self) -> tuple[str, ...]:
        """The metrics that get intervals: :data:`~wheelleg.eval.intervals.INTERVAL_METRICS`, and in situ on the
        realistic track also its own (:data:`wheelleg.eval.track.TRACK_METRICS`: final error, time, success)."""
        from wheelleg.eval.intervals import INTERVAL_METRICS
        from wheelleg.eval.track import TRACK_METRICS, track_of

        if self.scenario.kind == "insitu" and track_of(self.scenario) == "realistic":
            return INTERVAL_METRICS + TRACK_METRICS["insitu"]
        return INTERVAL_METRICS

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (NaN -> null): schema, controller, scenario, seed, versions, summary, episodes; for a
        seeded scenario also ``intervals`` (per metric mean and 95% bootstrap CI, :mod:`wheelleg.eval.intervals`)."""
        return _json_safe(
            {
                "schema": JSON_SCHEMA,
                "controller": self.controller,
                "scenario": self.scenario.name,
                "scenario_info": self.scenario.describe(),
                "seed": self.seed,
                "versions": self.versions,
                "wall_time_s": self.wall_time_s,
                "aggregation": AGGREGATION,
                "summary": self.summary,
                **({"intervals": intervals(self, self.interval_metrics)} if self.seeded else {}),
                "episodes": [e.to_json() for e in self.episodes],
            }
        )


RESULT_PACKAGES = ("numpy", "scipy", "mujoco", "gymnasium", "osqp", "cvxpy", "clarabel", "pymoo", "onnxruntime")
"""The packages whose versions a result records: besides the simulator, the numerics that move a controller's
trajectory (``mpc``'s OSQP iterates, ``nsga2``'s pymoo, the speed bound's cvxpy / Clarabel, scipy's linear algebra,
a policy's onnxruntime). A change in any of them moves the chaotic contacts by hundredths of a degree."""


def _cpu_model() -> str:
    """The processor's model name (Linux's /proc/cpuinfo, else ``platform.processor()``): the same code and packages
    on another CPU move the optimiser-driven controllers' course figures in the hundredths (their solvers stop on tolerances, which rounding moves)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """Versions of what produced a result: Python, the platform, wheelleg, :data:`RESULT_PACKAGES` and ``extra``
    (distribution names; one not installed reads ``"not installed"``)."""
    out = {"python": platform.python_version(), "platform": platform.platform(), "cpu": _cpu_model(),
           "wheelleg": wheelleg_env.__version__}
    for pkg in RESULT_PACKAGES + tuple(extra):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    return x


# --------------------------------------------------------------------------------------------------
# the loop
# --------------------------------------------------------------------------------------------------
def _record(rec: TraceRecorder, env: Any, info: dict[str, Any], action: np.ndarray, step_time_s: float) -> None:
    u = env.unwrapped
    d, idx = u.data, u.index
    wheels = d.site_xpos[idx.wheel_sites]
    att = np.asarray(info["true_attitude"], dtype=float)
    rec.append(
        time_s=info["time"],
        x_m=info["x_position"],
        distance_m=info["distance"],
        roll_rad=att[0],
        pitch_rad=att[1],
        yaw_rad=att[2],
        attitude_model_rad=info["attitude_model"],
        wheel_force_n=info["wheel_force"],
        virtual_leg=info["virtual_leg"],
        com_height_m=info["com_height"],
        cylinder_length_m=d.sensordata[idx.cyl_len_idx],
        arm_angle_rad=d.sensordata[idx.swing_idx],
        action=action,
        step_time_s=step_time_s,
        body_position_m=d.xpos[idx.base_body],
        body_quat_wxyz=d.xquat[idx.base_body],
        wheel_centre_m=wheels,
        ground_height_m=u.ground_height(wheels[:, 0], wheels[:, 1]),
    )


def _expected_steps(env: Any) -> int:
    """Steps the episode lasts at most (for the progress bar): the course at its speed, or the time limit."""
    u = env.unwrapped
    limit_s = u.max_episode_s or 0.0
    if hasattr(u, "end_x_m") and hasattr(u, "speed_m_s"):
        course_s = (u.end_x_m - u.start_x_m) / u.speed_m_s
        limit_s = min(limit_s, course_s) if limit_s else course_s
    return max(int(math.ceil(limit_s / u.dt)), 1)


def expected_steps(scenario: Scenario) -> int:
    """Control steps the scenario's episodes last at most (builds each distinct env once, without stepping)."""
    total, seen = 0, {}
    for ep in scenario.episodes:
        key = kwargs_key(scenario.env_kwargs_for(ep))
        if key not in seen:
            env = scenario.make_env(ep)
            seen[key] = _expected_steps(env)
            env.close()
        total += seen[key]
    return total


def run_episode(
    env: Any,
    predictor: Predictor,
    episode: EpisodeSpec,
    bounds: Bounds,
    bar: Any = None,
    max_steps: int = 1_000_000,
    on_step: Callable[[Any, int], None] | None = None,
) -> Trace:
    """Run one episode of ``predictor`` in ``env`` and return its trace (bound included).

    ``on_step(env, k)`` is called after the reset (k = 0) and after each step k (e.g. to film it)."""
    options = None if episode.reset_options is None else dict(episode.reset_options)
    obs, info = env.reset(seed=episode.reset_seed, options=options)
    if hasattr(predictor, "reset"):
        predictor.reset()
    rec = TraceRecorder()
    _record(rec, env, info, np.full(4, np.nan), math.nan)
    if on_step is not None:
        on_step(env, 0)
    state: Any = None
    truncated = False
    for k in range(max_steps):
        t0 = time.perf_counter()
        action, state = predictor.predict(obs, state=state, episode_start=np.array([k == 0]), deterministic=True)
        step_time_s = time.perf_counter() - t0
        obs, _, terminated, truncated, info = env.step(action)
        _record(rec, env, info, np.asarray(action, dtype=float).reshape(4), step_time_s)
        if on_step is not None:
            on_step(env, k + 1)
        if bar is not None:
            bar.update(1)
        if terminated or truncated:
            break
    trace = rec.to_trace(
        bound_pitch_rad=np.full(len(rec), np.nan),
        bound_roll_rad=np.full(len(rec), np.nan),
        termination=str(info.get("termination", "")),
        truncated=bool(truncated),
    )
    if bounds.tilt is not None:
        g = env.unwrapped.geometry
        wheel_body = kinematics.wheel_centres_body(trace.cylinder_length_m, trace.arm_angle_rad, g, check=False)
        pitch_b, roll_b = bounds.tilt(trace.ground_height_m, wheel_body, g)
        trace.bound_pitch_rad = np.abs(np.asarray(pitch_b, dtype=float)).reshape(len(rec))
        trace.bound_roll_rad = np.abs(np.asarray(roll_b, dtype=float)).reshape(len(rec))
    return trace


def evaluate(
    controller_spec: SpecLike,
    scenario: str | Scenario,
    episodes: int | None = None,
    seed: int = 0,
    progress: bool = True,
    *,
    name: str | None = None,
    bounds: Bounds | None = None,
    max_episode_s: float | None = None,
    controller_params: dict[str, Any] | None = None,
    video: Any = None,
) -> EvalResult:
    """Run ``controller_spec`` on every episode of ``scenario`` and return traces, metrics and their summary.

    ``scenario``: a name of :data:`wheelleg.eval.scenarios.SCENARIO_NAMES` (built with ``episodes``, ``seed`` and
    ``max_episode_s``) or a :class:`Scenario`. ``name`` labels the controller in tables (default: the spec).
    ``bounds`` defaults to :meth:`Bounds.from_baselines` (without the speed-and-stroke bound, which
    :func:`wheelleg.eval.course_bounds.default_bounds` adds: computed on a cache miss, minutes per course).
    ``controller_params``: keyword arguments of
    :func:`~wheelleg.learned.predictor.make_predictor` (a baseline's parameters, or ``allow_pickle`` for a policy). The
    predictor is built once, on the first episode's env, and reset at every episode start. ``video``: an
    :class:`wheelleg.eval.video.VideoRequest` (the envs then render; its episode is filmed).
    """
    spec = ControllerSpec.of(controller_spec, controller_params)  # parsed and checked once
    sc = scenario if isinstance(scenario, Scenario) else get_scenario(scenario, episodes, seed, max_episode_s)
    bounds = Bounds.from_baselines() if bounds is None else bounds
    if video is not None and not 0 <= video.episode < len(sc.episodes):
        raise ValueError(f"video episode {video.episode} is not one of the {len(sc.episodes)} episode(s) of {sc.name}")
    label = name or spec.label
    # what the controller needs of the env beyond the scenario (mpc: the terrain preview)
    extra_kwargs = spec.env_requirements()
    t_start = time.perf_counter()
    results: list[EpisodeResult] = []
    env: Any = None
    env_key: str | None = None
    predictor: Predictor | None = None
    robot = RobotSpec()
    bar = tqdm(total=0, desc=f"{label} on {sc.name}", unit="step", disable=not progress, file=sys.stderr, leave=False)
    try:
        for ep in sc.episodes:
            key = kwargs_key({**sc.env_kwargs_for(ep), **extra_kwargs})  # arrays and terrains compare by content
            if env is None or key != env_key:
                if env is not None:
                    env.close()
                env, env_key = sc.make_env(ep, **extra_kwargs, **(video.env_kwargs() if video is not None else {})), key
            if predictor is None:
                robot = env.unwrapped.robot
                predictor = spec.build(robot)
                bar.total = _expected_steps(env) * len(sc.episodes)  # the first episode's length for each
                bar.refresh()
            filming = video is not None and len(results) == video.episode
            trace = run_episode(env, predictor, ep, bounds, bar, on_step=video.on_step if filming else None)
            if filming:
                video.close()
            stats = predictor.run_stats() if callable(getattr(predictor, "run_stats", None)) else {}
            min_time_s = None
            if sc.kind == "insitu" and bounds.insitu_min_time is not None:
                min_time_s = float(bounds.insitu_min_time(trace.cylinder_length_m[0], robot.cylinder_speed_limit_m_s))
            metrics = episode_metrics(trace, sc.kind, min_time_s)
            metrics.update(stats)
            speed_b = None
            if sc.kind == "course" and bounds.speed is not None:
                speed_b = bounds.speed(sc, ep)
                if speed_b is not None:
                    metrics.update(speed_b.metrics())
            results.append(EpisodeResult(ep, trace, metrics, env.unwrapped.terrain, speed_b))
    finally:
        bar.close()
        if video is not None:
            video.close()
        if env is not None:
            env.close()
    summary = summarize([r.metrics for r in results], [r.trace.step_time_s for r in results])
    return EvalResult(label, sc, int(seed), results, summary, time.perf_counter() - t_start, robot)
