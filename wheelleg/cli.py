"""The ``wheelleg`` command: one entry point, one subcommand per job.

Each job lives in its own module and contributes ``add_parser(subparsers)``; this module only assembles them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: (module, description) of every subcommand provider, in the order ``wheelleg --help`` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "eval.verify",  # verify-model
    "eval.bench",  # bench
    "eval.cli",  # eval, benchmark, dataset
    "train.cli",  # train, export
    "deploy.cli",  # sim-robot, deploy
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wheelleg",
        description="Posture control of wheel-legged agricultural robots: model checks, evaluation, training, "
        "deployment.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a provider not installed in this checkout
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = ["wheelleg", *(sys.argv[1:] if argv is None else argv)]  # the exact command, for run records
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"wheelleg {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
