"""``wheelleg train`` and ``wheelleg export``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wheelleg.train.train import ALGOS, TrainConfig
from wheelleg_env.literal import parse_kv
from wheelleg_env.outputs import check_output_dir, output_file


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The run's config: the dataclass defaults, under the recipe (``--recipe``), under the flags given."""
    from wheelleg.train.flags import config_from_dict, given_values, load_recipe, merge

    recipe = load_recipe(args.recipe) if args.recipe else {}
    given = given_values(args, TrainConfig, parse_kv)
    if "imitation" in given and "expert" not in given["imitation"] and not isinstance(recipe.get("imitation"), dict):
        first = next(iter(given["imitation"]))
        raise ValueError(f"--imitation-{first.replace('_', '-')} needs --imitate CONTROLLER (or a recipe with "
                         "an imitation section)")
    values = merge(recipe, given)
    if isinstance(values.get("imitation"), dict) and "expert" not in values["imitation"]:
        raise ValueError(f"recipe {args.recipe!r}: its imitation section needs an expert")
    return config_from_dict(TrainConfig, values, "config")


def _train(args: argparse.Namespace) -> int:
    from wheelleg.train.train import train

    cfg = train_config(args)
    if cfg.algo not in ALGOS:
        raise ValueError(f"unknown algorithm {cfg.algo!r}; allowed: {list(ALGOS)}")
    check_output_dir(cfg.run_dir, "--run-dir")  # before anything is built or trained
    if cfg.init_from:
        init = Path(cfg.init_from)
        if not init.is_file():
            raise FileNotFoundError(f"--init-from {init}: no such model file")
        stats = init.parent / "vecnormalize.pkl"
        if stats.exists() and not args.allow_pickle:
            raise ValueError(f"--init-from {init}: {stats} beside it is a pickle: loading it runs code from the file; "
                             "pass --allow-pickle if you trust it (the model's parameters load without pickle)")
    run_dir = train(cfg, command=getattr(args, "argv", ["wheelleg", *sys.argv[1:]]))
    stats = json.loads((run_dir / "train_stats.json").read_text())
    print(f"run dir: {run_dir}")
    print(f"trained: {stats['env_steps_total']} env steps ({stats['timesteps']} RL) in {stats['wall_time_s']:.0f} s "
          f"({stats['steps_per_s']:.0f} steps/s)")
    return 0


def _export(args: argparse.Namespace) -> int:
    import numpy as np

    from wheelleg.train.export import export_onnx, parity

    if not args.allow_pickle:
        raise ValueError(f"--policy {args.policy}: an SB3 zip (and its vecnormalize.pkl) is a pickle: loading it runs "
                         "code from the file; pass --allow-pickle if you trust it (e.g. your own run)")
    out = export_onnx(args.policy, args.onnx)
    rng = np.random.default_rng(0)
    from wheelleg.learned.policy import OnnxPolicy

    # the observations the policy takes: the robot's 30 values (and a preview policy's terrain preview)
    obs = rng.normal(size=(256, OnnxPolicy(out).obs_size)).astype(np.float32)
    print(f"wrote {out}; parity on 256 random observations: max |onnx - sb3| = {parity(args.policy, out, obs):.2e}")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from wheelleg.train.flags import add_dataclass_arguments, recipe_names

    p = subparsers.add_parser(
        "train", help="train an SB3 policy (PPO, SAC, TD3, TQC)",
        description="Train an SB3 policy. Every option is a field of wheelleg.train.train.TrainConfig (and of "
        "wheelleg.train.imitation.ImitationConfig for --imitation-*); a recipe file sets any of them, and the options given "
        "override it.",
    )
    p.add_argument("--recipe", metavar="NAME", default=None,
                   help=f"a training recipe: train/recipes/NAME.yml ({', '.join(recipe_names())}) or a .yml path")
    add_dataclass_arguments(p, TrainConfig)
    p.add_argument("--allow-pickle", action="store_true",
                   help="allow --init-from to load the vecnormalize.pkl beside the model (unpickling RUNS CODE from "
                   "the file; the model's parameters themselves load without pickle)")
    p.set_defaults(func=_train)
    e = subparsers.add_parser("export", help="export an SB3 policy to ONNX (normalisation folded in)")
    e.add_argument("--policy", required=True, help="SB3 model zip (vecnormalize.pkl beside it is folded in)")
    e.add_argument("--onnx", required=True, type=output_file("--onnx", (".onnx",)), help="output .onnx file")
    e.add_argument("--allow-pickle", action="store_true",
                   help="required: an SB3 zip and its vecnormalize.pkl are pickles, loading them RUNS CODE from the "
                   "files; only for files you trust (your own runs)")
    e.set_defaults(func=_export)
