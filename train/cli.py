"""``wheelleg train`` and ``wheelleg export``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from train.train import ALGOS, TrainConfig, parse_kv
from wheelleg_env.outputs import output_dir, output_file


#: Defaults of the ``wheelleg train`` options (filled by :func:`add_parser`).
_TRAIN_DEFAULTS: dict[str, object] = {}


def _imitation_config(args: argparse.Namespace):
    """The ``--imitation-*`` options as an ``ImitationConfig`` (None without ``--imitate``)."""
    from train.imitation import ImitationConfig

    if not args.imitate:
        given = [k for k in vars(args) if "imitation" in k and getattr(args, k) != _TRAIN_DEFAULTS.get(k)]
        if given:  # not silently dropped
            raise ValueError(f"--{given[0].replace('_', '-')} needs --imitate CONTROLLER")
        return None
    return ImitationConfig(
        expert=args.imitate, rounds=args.imitation_rounds, steps_per_round=args.imitation_steps,
        mirror=not args.no_imitation_mirror, fit_steps=args.imitation_fit_steps,
        final_fit_steps=args.imitation_final_fit_steps, final_fits=args.imitation_final_fits,
        expert_params=parse_kv(args.imitation_expert_params, "imitation-expert-params"),
        saturated_weight=args.imitation_saturated_weight, bound_loss=not args.no_imitation_bound_loss,
        antisymmetric_weight=args.imitation_antisymmetric_weight, roll_weight=args.imitation_roll_weight,
        counterfactual_prob=args.imitation_counterfactual, counterfactual_held=args.imitation_counterfactual_held,
        pair_prob=args.imitation_pairs, pair_weight=args.imitation_pair_weight,
        pair_scale_min=args.imitation_pair_scale_min,
    )


def _train(args: argparse.Namespace) -> int:
    from train.train import train

    if args.algo not in ALGOS:
        raise ValueError(f"unknown algorithm {args.algo!r}; allowed: {list(ALGOS)}")
    if args.init_from:
        stats = Path(args.init_from).parent / "vecnormalize.pkl"
        if not Path(args.init_from).is_file():
            raise FileNotFoundError(f"--init-from {args.init_from}: no such model file")
        if stats.exists() and not args.allow_pickle:
            raise ValueError(f"--init-from {args.init_from}: {stats} beside it is a pickle: loading it runs code from "
                             "the file; pass --allow-pickle if you trust it")
    cfg = TrainConfig(
        algo=args.algo, env_id=args.env, env_kwargs=parse_kv(args.env_kwargs), timesteps=args.timesteps,
        seed=args.seed, n_envs=args.n_envs, vec_env=args.vec_env, run_dir=str(args.run_dir), eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes, checkpoint_freq=args.checkpoint_freq, tensorboard=args.tensorboard,
        progress_bar=not args.no_progress, no_mix=args.no_mix, hyperparams=parse_kv(args.hyperparams, "hyperparams"),
        imitation=_imitation_config(args),
        obs_history_s=() if args.no_obs_history else (tuple(args.obs_history) if args.obs_history else None),
        init_from=args.init_from, critic_warmup_steps=args.critic_warmup_steps,
    )
    run_dir = train(cfg, command=getattr(args, "argv", ["wheelleg", *sys.argv[1:]]))
    stats = json.loads((run_dir / "train_stats.json").read_text())
    print(f"run dir: {run_dir}")
    print(f"trained: {stats['env_steps_total']} env steps ({stats['timesteps']} RL) in {stats['wall_time_s']:.0f} s "
          f"({stats['steps_per_s']:.0f} steps/s)")
    return 0


def _export(args: argparse.Namespace) -> int:
    import numpy as np

    from train.export import export_onnx, parity

    if not args.allow_pickle:
        raise ValueError(f"--policy {args.policy}: an SB3 zip (and its vecnormalize.pkl) is a pickle: loading it runs "
                         "code from the file; pass --allow-pickle if you trust it (e.g. your own run)")
    out = export_onnx(args.policy, args.onnx)
    rng = np.random.default_rng(0)
    from wheelleg_env.sensors import OBS_LAYOUT

    obs = rng.normal(size=(256, OBS_LAYOUT.size)).astype(np.float32)
    print(f"wrote {out}; parity on 256 random observations: max |onnx - sb3| = {parity(args.policy, out, obs):.2e}")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train an SB3 policy (PPO, SAC, TD3, TQC)")
    p.add_argument("--algo", default="ppo", help=f"one of {', '.join(ALGOS)}")
    p.add_argument("--env", default="WheelLeg-Course-v0", help="env id (its entry in train/hyperparams/<algo>.yml)")
    p.add_argument("--env-kwargs", nargs="*", metavar="K=V", help="env kwargs overriding the YAML's")
    p.add_argument("--hyperparams", nargs="*", metavar="K=V", help="model hyper-parameters overriding the YAML's")
    p.add_argument("--timesteps", type=int, help="total env steps (default: the YAML's n_timesteps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, help="workers of the main env (mix_envs come on top)")
    p.add_argument("--vec-env", choices=["dummy", "subproc"], default="dummy")
    p.add_argument("--run-dir", default=Path("runs"), type=output_dir("--run-dir"), help="parent of the run directory")
    p.add_argument("--eval-freq", type=int, default=25_000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=4)
    p.add_argument("--checkpoint-freq", type=int, default=100_000)
    p.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs (needs tensorboard)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-mix", action="store_true", help="ignore the YAML's mix_envs")
    p.add_argument("--imitate", metavar="CONTROLLER", help="pre-train by DAgger imitation of a baseline (PPO)")
    p.add_argument("--imitation-rounds", type=int, default=4, help="DAgger rounds after the expert round")
    p.add_argument("--imitation-steps", type=int, default=20_000, help="env steps per DAgger round")
    p.add_argument("--imitation-expert-params", nargs="*", metavar="K=V",
                   help="keyword parameters of the imitated baseline, e.g. twist_integral_s=None")
    p.add_argument("--imitation-saturated-weight", type=float, default=1.0, metavar="W",
                   help="loss weight of imitation samples where the expert saturates a cylinder (default 1)")
    p.add_argument("--imitation-antisymmetric-weight", type=float, default=1.0, metavar="W",
                   help="loss weight of the left-right antisymmetric part of the imitation error (default 1)")
    p.add_argument("--imitation-roll-weight", type=float, default=None, metavar="W",
                   help="loss weight of the roll mode (right legs against left) of that antisymmetric part, apart "
                        "from its twist mode (default: the antisymmetric weight)")
    p.add_argument("--imitation-counterfactual", type=float, default=0.0, metavar="P",
                   help="probability per worker step of one more imitation sample: the observation with a random "
                        "left-right antisymmetric perturbation, labelled by what the expert would answer to it "
                        "(default 0)")
    p.add_argument("--imitation-counterfactual-held", type=float, default=0.0, metavar="F",
                   help="share of those samples whose perturbation also moves the filtered copies by its whole "
                        "size, as if it had lasted (default 0: they move by their filter's share)")
    p.add_argument("--imitation-pairs", type=float, default=0.0, metavar="P",
                   help="probability per worker step of one counterfactual pair: the visited observation and a "
                        "copy with a small antisymmetric perturbation; the fit matches how the policy's answer "
                        "changes between them to how the expert's does (default 0)")
    p.add_argument("--imitation-pair-weight", type=float, default=3.0, metavar="W",
                   help="loss weight of the pairs' derivative error (default 3)")
    p.add_argument("--imitation-pair-scale-min", type=float, default=0.05, metavar="S",
                   help="smallest scale of a pair's perturbation, as a share of the counterfactual sd "
                        "(log-uniform in [S, 1]; default 0.05)")
    p.add_argument("--no-imitation-bound-loss", action="store_true",
                   help="plain squared error also where the expert's command sits at a speed limit (default: "
                        "overshooting a limit the expert sits at costs nothing, since the cylinder clips)")
    p.add_argument("--imitation-fit-steps", type=int, default=3000, metavar="N",
                   help="gradient steps per intermediate DAgger refit")
    p.add_argument("--imitation-final-fit-steps", type=int, default=20_000, metavar="N",
                   help="gradient steps of the last DAgger refit (cosine learning-rate decay)")
    p.add_argument("--imitation-final-fits", type=int, default=1, metavar="K",
                   help="K final refits from the same start, each with its own minibatch order, each saved as a "
                        "candidate policy in <run>/candidates/fit-<j>/ (with its ONNX) to choose among by "
                        "wheelleg benchmark; the run's model is fit 0 (default 1: no candidates)")
    p.add_argument("--no-imitation-mirror", action="store_true",
                   help="do not add the left-right mirror image of each imitation sample")
    p.add_argument("--obs-history", type=float, nargs="+", metavar="TAU_S",
                   help="append exponential filters of the observation with these time constants (s) to the "
                        "policy input, e.g. 0.2 0.5 (train/history.py); saved beside the model and in its ONNX")
    p.add_argument("--no-obs-history", action="store_true",
                   help="no observation filters, whatever the YAML's obs_history_s says")
    p.add_argument("--init-from", metavar="MODEL.zip", help="start from this PPO model (and its vecnormalize.pkl, "
                   "a pickle: needs --allow-pickle)")
    p.add_argument("--allow-pickle", action="store_true",
                   help="allow --init-from to load the vecnormalize.pkl beside the model (unpickling RUNS CODE from "
                   "the file; the model's parameters themselves load without pickle)")
    p.add_argument("--critic-warmup-steps", type=int, default=0, help="RL steps with the actor frozen at the start")
    p.set_defaults(func=_train)
    _TRAIN_DEFAULTS.update(vars(p.parse_args([])))
    e = subparsers.add_parser("export", help="export an SB3 policy to ONNX (normalisation folded in)")
    e.add_argument("--policy", required=True, help="SB3 model zip (vecnormalize.pkl beside it is folded in)")
    e.add_argument("--onnx", required=True, type=output_file("--onnx", (".onnx",)), help="output .onnx file")
    e.add_argument("--allow-pickle", action="store_true",
                   help="required: an SB3 zip and its vecnormalize.pkl are pickles, loading them RUNS CODE from the "
                   "files; only for files you trust (your own runs)")
    e.set_defaults(func=_export)
