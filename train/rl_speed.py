"""``wheelleg rl-speed``: where an SB3 training run's time goes, and what the knobs buy, measured in one run.

For each variant (an algorithm, its env workers, vec env kind, torch threads, hyper-parameter overrides) it runs
``model.learn`` for ``--steps`` env steps on the YAML's config (``wheelleg.train.train``'s envs: mix workers, filters,
VecNormalize) and splits the wall time into

- **env**: the VecEnv's ``step`` (physics, observation, reward; for ``subproc`` also the pipes to the workers);
- **policy**: the rest of rollout collection (the forward pass, buffer writes, callbacks);
- **update**: everything outside rollouts (PPO's epochs; SAC's gradient steps).

Off-policy algorithms are measured in their steady state: ``learning_starts`` is set to one batch (unless
``--hyperparams learning_starts=N`` says otherwise), so every profiled step pays its share of gradient steps.

Variants run one after another in the same process (after a short unreported warm-up run) so their ratios share
the machine's load; the speed-up of each is given against the first. A JSON report goes to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

#: The variants measured by default for each algorithm family: (label, n_envs, vec_env, torch_threads, overrides).
DEFAULT_VARIANTS: dict[str, list[tuple[str, int | None, str, int | None, dict[str, Any]]]] = {
    "ppo": [
        ("yaml (dummy, torch default threads)", None, "dummy", None, {}),
        ("torch 1 thread", None, "dummy", 1, {}),
        ("torch 1 thread, subproc", None, "subproc", 1, {}),
        ("torch 1 thread, 8 workers subproc", 8, "subproc", 1, {}),
        ("torch 1 thread, n_epochs 5", None, "dummy", 1, {"n_epochs": 5}),
    ],
    "off": [
        ("yaml (dummy, torch default threads)", None, "dummy", None, {}),
        ("torch 1 thread", None, "dummy", 1, {}),
        ("torch 1 thread, train_freq 4", None, "dummy", 1, {"train_freq": 4}),
        ("torch 1 thread, train_freq 8, batch 128", None, "dummy", 1, {"train_freq": 8, "batch_size": 128}),
        ("torch 1 thread, subproc 8 workers, train_freq 2", 8, "subproc", 1, {"train_freq": 2}),
    ],
}


def TimedVecEnv(venv: Any):  # noqa: N802 - a wrapper factory
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _Timed(VecEnvWrapper):
        env_s = 0.0

        def reset(self):
            return self.venv.reset()

        def step_async(self, actions):
            self._t = time.perf_counter()
            self.venv.step_async(actions)

        def step_wait(self):
            out = self.venv.step_wait()
            self.env_s += time.perf_counter() - self._t
            return out

    return _Timed(venv)


def RolloutTimer():  # noqa: N802 - a callback factory
    from stable_baselines3.common.callbacks import BaseCallback

    class _Timer(BaseCallback):
        rollout_s = 0.0

        def _on_rollout_start(self) -> None:
            self._t = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self._t

        def _on_step(self) -> bool:
            return True

    return _Timer()


def measure(algo: str, env_id: str, steps: int, n_envs: int | None, vec_env: str, threads: int | None,
            overrides: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """One variant: env steps/s end to end and the env / policy / update split."""
    import torch as th
    from stable_baselines3.common.vec_env import VecNormalize

    from wheelleg.train.train import (_NON_MODEL_KEYS, TrainConfig, _literal, algo_class, load_hyperparams, make_vec_env,
                             resolve_policy, worker_specs)
    from wheelleg.learned.history import FilterSpec, VecObservationFilter
    from wheelleg.train.zoo import history_from_wrappers, residual_from_wrappers, schedules

    default_threads = th.get_num_threads()
    th.set_num_threads(threads or default_threads)
    try:
        hp = load_hyperparams(algo, env_id)
        hp.update(overrides)
        if algo != "ppo" and "learning_starts" not in overrides:
            # the steady state of a long run: gradient steps from the first batch on (a few thousand random steps
            # before learning are a sliver of a 100k-step run, but most of a profile's few thousand)
            hp["learning_starts"] = int(hp.get("batch_size", 256))
        # training's workers: the mix workers see the main env's terrain preview (one VecEnv, one observation)
        specs = worker_specs(TrainConfig(algo=algo, env_id=env_id), hp, int(n_envs or hp.get("n_envs", 1)))
        venv = make_vec_env(specs, seed, vec_env, residual_from_wrappers(hp.get("env_wrapper"), algo))
        timed = TimedVecEnv(venv)
        env: Any = timed
        taus = history_from_wrappers(hp.get("vec_env_wrapper"), algo) or hp.get("obs_history_s")
        spec = FilterSpec.for_env(venv, taus or ())
        if spec is not None:
            env = VecObservationFilter(env, spec)
        normalize = _literal(hp.get("normalize", False), "normalize")
        if normalize:
            env = VecNormalize(env, gamma=float(hp.get("gamma", 0.99)), **(normalize if isinstance(normalize, dict)
                                                                          else {}))
        kwargs = {k: v for k, v in hp.items() if k not in _NON_MODEL_KEYS}
        if "policy_kwargs" in kwargs:
            kwargs["policy_kwargs"] = _literal(kwargs["policy_kwargs"], "policy_kwargs")
        model = algo_class(algo)(resolve_policy(hp.get("policy", "MlpPolicy"), algo), env, seed=seed, verbose=0,
                                 **schedules(kwargs, f"{algo}.yml {env_id}"))
        timer = RolloutTimer()
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps, callback=timer)
        wall = time.perf_counter() - t0
        done = int(model.num_timesteps)
        env.close()
    finally:
        th.set_num_threads(default_threads)
    env_s = timed.env_s
    return {"algo": algo, "env_id": env_id, "n_envs_total": sum(n for _, _, n in specs), "vec_env": vec_env,
            "torch_threads": threads or default_threads, "overrides": overrides, "env_steps": done,
            "wall_s": wall, "steps_per_s": done / wall, "env_share": env_s / wall,
            "policy_share": max(0.0, timer.rollout_s - env_s) / wall, "update_share": (wall - timer.rollout_s) / wall}


def _cli(args: argparse.Namespace) -> int:
    from wheelleg_env.literal import parse_kv

    family = "ppo" if args.algo == "ppo" else "off"
    variants = DEFAULT_VARIANTS[family]
    if args.variant:
        variants = [("given", args.n_envs, args.vec_env, args.torch_threads, parse_kv(args.hyperparams))]
    rows = []
    # one short run first, not reported: the first learn() in a process also pays one-off costs (imports, the
    # compiled hot path's first call, torch's first kernels) that would be charged to the first variant
    label, n_envs, vec_env, threads, overrides = variants[0]
    measure(args.algo, args.env, min(args.steps, 512), n_envs, "dummy", threads, overrides)
    for label, n_envs, vec_env, threads, overrides in variants:
        r = measure(args.algo, args.env, args.steps, n_envs, vec_env, threads, overrides)
        r["variant"] = label
        r["speedup"] = r["steps_per_s"] / rows[0]["steps_per_s"] if rows else 1.0
        rows.append(r)
        print(f"{label:48s} {r['steps_per_s']:7.0f} steps/s  x{r['speedup']:.2f}  env {r['env_share']:.0%}  "
              f"policy {r['policy_share']:.0%}  update {r['update_share']:.0%}", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        report = {"created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "steps": args.steps,
                  "variants": rows}
        Path(args.json).write_text(json.dumps(report, indent=1, default=str))
        print(f"wrote {args.json}")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("rl-speed", help="profile SB3 training: env / policy / update time, variants' ratios")
    p.add_argument("--algo", default="ppo", help="ppo, sac, td3 or tqc")
    p.add_argument("--env", default="WheelLeg-InSitu-v0")
    p.add_argument("--steps", type=int, default=8192, help="env steps per variant (default 8192)")
    p.add_argument("--variant", action="store_true", help="measure only the variant the flags below give")
    p.add_argument("--n-envs", type=int)
    p.add_argument("--vec-env", choices=["dummy", "subproc"], default="dummy")
    p.add_argument("--torch-threads", type=int)
    p.add_argument("--hyperparams", nargs="*", metavar="K=V")
    p.add_argument("--json", help="write the report here")
    p.set_defaults(func=_cli)
