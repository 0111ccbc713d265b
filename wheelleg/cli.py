"""The ``wheelleg`` command: one entry point, one subcommand per job.

Each job lives in its own module and contributes ``add_parser(subparsers)``; this module only assembles them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import NoReturn

#: (module, description) of every subcommand provider, in the order ``wheelleg --help`` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "wheelleg.eval.catalog",  # list
    "wheelleg.eval.verify",  # verify-model
    "wheelleg.eval.timing",  # bench
    "wheelleg.eval.cli",  # eval, benchmark, dataset
    "wheelleg.eval.course_bounds",  # speed-bound
    "wheelleg.eval.attribution",  # attribute
    "wheelleg.eval.prototype_fit",  # prototype-fit
    "wheelleg.eval.track",  # tracks
    "wheelleg.eval.manual",  # report
    "wheelleg.train.cli",  # train, export
    "wheelleg.train.rl_benchmark",  # rl-benchmark
    "wheelleg.train.tune",  # tune
    "wheelleg.train.rl_speed",  # rl-speed
    "wheelleg.deploy.cli",  # sim-robot, deploy
    "wheelleg.sysid.cli",  # sysid
)


class OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line (``wheelleg deploy: error: ...``) and exit 2; the subcommands inherit it."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def version() -> str:
    """The installed distribution's version (pyproject.toml's)."""
    from importlib.metadata import PackageNotFoundError, version as dist_version

    try:
        return dist_version("wheelleg")
    except PackageNotFoundError:  # a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="wheelleg",
        description="Posture control of wheel-legged agricultural robots: model checks, evaluation, training, "
        "deployment.",
    )
    parser.add_argument("--version", action="version", version=f"wheelleg {version()}")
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


#: Exit status of a usage error (bad argument, missing file, a bus that will not open) and of an unexpected one.
EXIT_USAGE = 2
EXIT_INTERNAL = 1
#: Set to 1 to see the traceback of an unexpected error.
TRACEBACK_ENV = "WHEELLEG_TRACEBACK"


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. Every error ends in one line on stderr, never a traceback: exit 2 for what the user
    can fix (a bad value, a missing or unwritable file, a bus that will not open), 1 for anything else."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = ["wheelleg", *(sys.argv[1:] if argv is None else argv)]  # the exact command, for run records
    where = f"wheelleg {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{where}: interrupted", file=sys.stderr)
        return 130
    except KeyError as exc:  # str(KeyError) quotes its message
        print(f"{where}: error: {_one_line(exc.args[0] if exc.args else exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, OSError, LookupError, ImportError) as exc:
        text = _one_line(exc)
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
            text = f"{exc.filename}: {text}"
        print(f"{where}: error: {text}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - a bug: still one line, the traceback on request
        if os.environ.get(TRACEBACK_ENV) == "1":
            raise
        print(f"{where}: internal error: {type(exc).__name__}: {_one_line(exc)} (set {TRACEBACK_ENV}=1 for the "
              "traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
