"""``wheelleg bench``: throughput of the env against raw MuJoCo on the same model, and of the hot paths.

The env's overhead ratio is (env time) / (raw ``mj_step`` time) for the same number of physics steps on the same
compiled model, along the same trajectory: the raw loop starts from the env's reset state and replays the
controls the env applied (its driver's wheel and steering commands included), so both pay the same contacts.
Both are timed in interleaved blocks in one run (the machines are shared and noisy), and the median of the
per-block ratios is reported. ``python_overhead_us_per_step`` is what a control step costs beyond the physics:
the env's per-step arithmetic is one compiled call (:mod:`wheelleg_env.hotpath`), the rest is Gymnasium's
wrappers, the action check, the driver and the info dict.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from wheelleg_env.outputs import output_file


def bench_env(env_id: str = "WheelLeg-Course-v0", steps: int = 500, blocks: int = 5, **env_kwargs: Any) -> dict:
    import wheelleg_env  # noqa: F401  (registers the envs)

    env = gym.make(env_id, **env_kwargs)
    env.reset(seed=0)
    inner = env.unwrapped
    model, frame_skip = inner.model, inner.frame_skip
    raw_data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, 4)).astype(np.float32) * 0.3
    env_times, raw_times = [], []
    ctrls = np.zeros((steps, model.nu))
    for _ in range(blocks):
        env.reset(seed=0)
        mujoco.mj_copyData(raw_data, model, inner.data)  # the raw run starts from the same state ...
        t0 = time.perf_counter()
        for i, a in enumerate(actions):
            _, _, terminated, truncated, _ = env.step(a)
            ctrls[i] = inner.data.ctrl  # ... and replays the controls the env applied (same trajectory)
            if terminated or truncated:
                raise RuntimeError(f"{env_id} ended after {i + 1} bench steps; use fewer steps")
        env_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for c in ctrls:
            raw_data.ctrl[:] = c
            mujoco.mj_step(model, raw_data, nstep=frame_skip)
        raw_times.append(time.perf_counter() - t0)
    # the env's own Python work alone: the same steps with the physics taken out (mj_step with nstep=0 does
    # nothing); the difference to python_overhead_us_per_step is the physics running slower after it (caches)
    env.reset(seed=0)
    inner.frame_skip = 0
    python_only = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        python_only.append(time.perf_counter() - t0)
    inner.frame_skip = frame_skip
    env.close()
    env_t, raw_t = np.asarray(env_times), np.asarray(raw_times)
    ratios = env_t / raw_t
    physics_steps = steps * frame_skip
    return {
        "env_id": env_id,
        "env_kwargs": {k: str(v) for k, v in env_kwargs.items()},
        "control_steps_per_block": steps,
        "blocks": blocks,
        "frame_skip": frame_skip,
        "physics_timestep_s": float(model.opt.timestep),
        "env_overhead_ratio": float(np.median(ratios)),
        "env_overhead_ratio_min": float(ratios.min()),
        "env_steps_per_s": float(steps / np.median(env_t)),
        "raw_physics_steps_per_s": float(physics_steps / np.median(raw_t)),
        "env_physics_steps_per_s": float(physics_steps / np.median(env_t)),
        "python_overhead_us_per_step": float(np.median(env_t - raw_t) / steps * 1e6),
        "python_only_us_per_step": float(np.min(python_only) / steps * 1e6),
    }


def bench_reset(env_id: str, n: int = 20, **env_kwargs: Any) -> dict:
    """Time of ``env.reset`` from random starts (in situ: a random tilt, whose stance lengths are solved; the
    course: a random start along the terrain), p50 / max in ms over ``n`` resets with seeds 0..n-1. A reset per
    episode of 300 control steps (in situ) is charged to every step of a training run."""
    import wheelleg_env  # noqa: F401

    env = gym.make(env_id, **env_kwargs)
    env.reset(seed=0)  # one-off costs (the compiled hot path's first call) out of the timing
    times = []
    for seed in range(n):
        t0 = time.perf_counter()
        env.reset(seed=seed)
        times.append(time.perf_counter() - t0)
    env.close()
    t = np.asarray(times) * 1e3
    return {"reset_ms_p50": float(np.median(t)), "reset_ms_max": float(t.max()), "resets": int(n)}


def bench_attitude(n: int = 2000) -> dict:
    """Time of the attitude function G: the numpy API single pose and batched (per pose), and the env's compiled
    fit (:func:`wheelleg_env.hotpath.kabsch_attitude`)."""
    from wheelleg_env import kinematics

    rng = np.random.default_rng(0)
    L = rng.uniform(0.43, 0.56, (n, 4))
    th = rng.uniform(-0.5, 0.5, (n, 4))
    att = rng.uniform(-0.3, 0.3, (n, 3))
    W = kinematics.forward_model(L, th, att, np.zeros((n, 3)))
    t0 = time.perf_counter()
    for i in range(200):
        kinematics.attitude(L[i], th[i], W[i])
    single = (time.perf_counter() - t0) / 200
    t0 = time.perf_counter()
    kinematics.attitude(L, th, W)
    batched = (time.perf_counter() - t0) / n
    from wheelleg_env import hotpath

    w = kinematics.wheel_centres_body(L, th)
    out = np.empty(3)
    hotpath.kabsch_attitude(w[0], W[0], out)  # compiled or loaded from the cache before timing
    t0 = time.perf_counter()
    for i in range(n):
        hotpath.kabsch_attitude(w[i], W[i], out)
    fit = (time.perf_counter() - t0) / n
    return {"attitude_single_us": single * 1e6, "attitude_batched_us_per_pose": batched * 1e6,
            "attitude_fit_kernel_us": fit * 1e6}


def bench_controllers(steps: int = 200) -> dict:
    """Solve time per control step of the scripted controllers on an in-situ episode (p50/p95, ms)."""
    try:
        from wheelleg.baselines import make_controller
    except ImportError:  # pragma: no cover
        return {}
    import wheelleg_env  # noqa: F401

    out = {}
    for name in ("exact", "nsga2", "pid"):
        env = gym.make("WheelLeg-InSitu-v0", case="table3-1")
        obs, _ = env.reset(seed=0)
        ctrl = make_controller(name, env.unwrapped.robot)
        t = np.asarray(_timed_predicts(env, obs, ctrl, steps, time.perf_counter)) * 1e3
        env.close()
        out[f"{name}_step_time_p50_ms"] = float(np.percentile(t, 50))
        out[f"{name}_step_time_p95_ms"] = float(np.percentile(t, 95))
    return out


def _timed_predicts(env: Any, obs: Any, ctrl: Any, steps: int, clock: Any) -> list[float]:
    """Run ``ctrl`` on ``env`` from ``obs`` for ``steps`` control periods, or until the episode ends; each
    ``predict``'s duration on ``clock``."""
    times = []
    for _ in range(steps):
        t0 = clock()
        action, _ = ctrl.predict(obs, deterministic=True)
        times.append(clock() - t0)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return times


def _run_mpc(steps: int, clock: Any, terrain: str,
             options: dict[str, Any] | None = None) -> tuple[Any, list[float]] | None:
    """``mpc`` (its defaults, with the preview it needs) run on a course of ``terrain`` (reset ``options``) for
    ``steps`` control periods or until the episode ends: the controller (its ``solve_times_s`` and counts) and
    each ``predict``'s duration on ``clock``; None where the baselines cannot be imported."""
    try:
        from wheelleg.baselines import make_controller
        from wheelleg.baselines.mpc import MPCController
    except ImportError:  # pragma: no cover
        return None
    import wheelleg_env  # noqa: F401  (registers the envs)

    env = gym.make("WheelLeg-Course-v0", terrain=terrain, **MPCController.env_requirements())
    try:
        obs, _ = env.reset(seed=0, options=options)
        ctrl = make_controller("mpc", env.unwrapped.robot)
        return ctrl, _timed_predicts(env, obs, ctrl, steps, clock)
    finally:
        env.close()


def bench_mpc(steps: int = 1500) -> dict:
    """Solve time per control step of ``mpc`` (p50/p95, ms) on the paper course's first ``steps`` control periods
    (the run-in and the arc bump's entry: the plans that work hardest), with the preview it needs."""
    run = _run_mpc(steps, time.thread_time, "paper")
    if run is None:  # pragma: no cover
        return {}
    ctrl, cpu = run
    t = np.asarray(ctrl.solve_times_s) * 1e3
    c = np.asarray(cpu) * 1e3
    # wall time as every controller's; the thread's CPU time too: on a shared machine the wall time also counts
    # the waits for a core, the CPU time only the work on one
    return {"mpc_step_time_p50_ms": float(np.percentile(t, 50)), "mpc_step_time_p95_ms": float(np.percentile(t, 95)),
            "mpc_step_cpu_time_p50_ms": float(np.percentile(c, 50)),
            "mpc_step_cpu_time_p95_ms": float(np.percentile(c, 95)),
            "mpc_fallback_count": int(ctrl.fallback_count), "mpc_backup_count": int(ctrl.backup_count),
            "mpc_bench_steps": int(steps)}


#: The field of the field suite where ``mpc``'s QPs are hardest (OSQP's tail, the Clarabel backup): the curb.
MPC_HARD_FIELD: dict[str, Any] = {"family": "ditch-curb", "field_seed": 1000}


def bench_mpc_hard_field(max_steps: int = 2000) -> dict:
    """Solve time per control step of ``mpc`` over the whole of :data:`MPC_HARD_FIELD` (a ditch and a curb at an
    angle; the field suite's seed 1000), where warm-started OSQP runs to its iteration cap and hands the QP to
    Clarabel: the p50 / p95 / max, and how many steps went to the backup and to the fall-back."""
    run = _run_mpc(max_steps, time.perf_counter, "field-suite", dict(MPC_HARD_FIELD))
    if run is None:  # pragma: no cover
        return {}
    ctrl, times = run
    steps = len(times)
    t = np.asarray(ctrl.solve_times_s) * 1e3
    return {"mpc_curb_step_time_p50_ms": float(np.percentile(t, 50)),
            "mpc_curb_step_time_p95_ms": float(np.percentile(t, 95)),
            "mpc_curb_step_time_max_ms": float(t.max()),
            "mpc_curb_backup_count": int(ctrl.backup_count), "mpc_curb_fallback_count": int(ctrl.fallback_count),
            "mpc_curb_bench_steps": int(steps)}


def bench_realism(steps: int = 300, blocks: int = 5, env_id: str = "WheelLeg-Course-v0") -> dict:
    """An env step under the ``prototype`` realism against the ``ideal`` one, the two envs' blocks interleaved in
    one process (a shared machine's load falls on both alike): the ratio of their fastest blocks, the budget's
    figure (at most 1.15), and of their medians. The course env runs the paper's terrain, the in-situ env its
    flat ground (keys with the suffix ``_insitu``)."""
    import wheelleg_env  # noqa: F401  (registers the envs)

    where = {"terrain": "paper"} if env_id == "WheelLeg-Course-v0" else {"case": "table3-1", "duration_s": 120.0}
    envs = {name: gym.make(env_id, realism=name, **where).unwrapped for name in ("ideal", "prototype")}
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, 4)) * 0.3
    times: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(blocks):
        for name, env in envs.items():
            env.reset(seed=0)
            t0 = time.perf_counter()
            for a in actions:
                env.step(a)
            times[name].append((time.perf_counter() - t0) / steps)
    for env in envs.values():
        env.close()
    best = {k: min(v) for k, v in times.items()}
    median = {k: float(np.median(v)) for k, v in times.items()}
    return {"realism_step_us": {k: v * 1e6 for k, v in best.items()},
            "realism_prototype_step_ratio": best["prototype"] / best["ideal"],
            "realism_prototype_step_ratio_median": median["prototype"] / median["ideal"]}


def run_bench(quick: bool = False) -> dict:
    steps, blocks = (200, 3) if quick else (500, 5)
    result = bench_env("WheelLeg-Course-v0", steps=steps, blocks=blocks)
    result["insitu"] = bench_env("WheelLeg-InSitu-v0", steps=steps, blocks=blocks, case="table3-1", duration_s=120.0)
    result.update(bench_reset("WheelLeg-Course-v0", n=10 if quick else 20, terrain="mix", random_start=True))
    result["insitu"].update(bench_reset("WheelLeg-InSitu-v0", n=10 if quick else 20, case="random"))
    result.update(bench_attitude())
    result.update(bench_controllers(steps=100 if quick else 200))
    result.update(bench_mpc(steps=500 if quick else 1500))
    result.update(bench_mpc_hard_field())
    result.update(bench_realism(steps=150 if quick else 300, blocks=3 if quick else 5))
    insitu = bench_realism(steps=150 if quick else 300, blocks=3 if quick else 5, env_id="WheelLeg-InSitu-v0")
    result.update({f"{k}_insitu": v for k, v in insitu.items()})
    return result


def _run(args: argparse.Namespace) -> int:
    result = run_bench(quick=args.quick)
    if args.json:
        text = json.dumps(result, indent=2)
        if args.json == "-":
            print(text)
            return 0
        with open(args.json, "w") as fh:
            fh.write(text)
    print(f"WheelLeg-Course-v0 (paper terrain): {result['env_steps_per_s']:.0f} control steps/s, "
          f"{result['env_physics_steps_per_s']:.0f} physics steps/s through the env, "
          f"{result['raw_physics_steps_per_s']:.0f} raw mj_step/s")
    print(f"  env overhead ratio (env / raw physics): {result['env_overhead_ratio']:.3f} "
          f"({result['python_overhead_us_per_step']:.0f} us per control step beyond the raw physics, of which "
          f"{result['python_only_us_per_step']:.1f} us is the env's Python alone)")
    ins = result["insitu"]
    print(f"WheelLeg-InSitu-v0 (flat plane): {ins['env_steps_per_s']:.0f} control steps/s, overhead ratio "
          f"{ins['env_overhead_ratio']:.3f}")
    print(f"reset from a random start (p50): course {result['reset_ms_p50']:.2f} ms, "
          f"in situ {ins['reset_ms_p50']:.2f} ms")
    print(f"attitude function G (numpy API, checked inputs): {result['attitude_single_us']:.1f} us single pose, "
          f"{result['attitude_batched_us_per_pose']:.2f} us per pose batched; the env's compiled fit "
          f"{result['attitude_fit_kernel_us']:.2f} us")
    print(f"an env step with the prototype realism: {result['realism_prototype_step_ratio']:.3f} x the ideal step "
          f"(fastest blocks; medians {result['realism_prototype_step_ratio_median']:.3f}) on the paper course, "
          f"{result['realism_prototype_step_ratio_insitu']:.3f} in situ (medians "
          f"{result['realism_prototype_step_ratio_median_insitu']:.3f})")
    for k, v in result.items():
        if k.endswith("_ms"):
            print(f"  {k}: {v:.3f}")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bench", help="measure env throughput against raw MuJoCo, and hot-path timings",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", type=output_file("--json", stdout=True),
                   help="JSON to FILE (or stdout)")
    p.add_argument("--quick", action="store_true", help="fewer, shorter blocks")
    p.set_defaults(func=_run)
