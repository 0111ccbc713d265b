"""``wheelleg sysid LOG --out preset.yml``: fit the realism preset's parameters from an identification log.

Examples::

    wheelleg deploy --controller exact --sim --excite --realism prototype --log excite.asc   # record (docs/sysid.md)
    wheelleg sysid excite.asc --out robot.yml --report sysid-report/ --json fit.json
    wheelleg eval --controller exact --env WheelLeg-InSitu-v0 --env-kwarg realism=robot.yml   # use it

The preset is written only after a converged fit (whole, through a temporary file); a log lacking a signal a
parameter needs, or too short to identify one, is refused in one line naming the field (exit 2); a fit that does
not converge says so and writes nothing (exit 3).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from wheelleg_env.outputs import output_file

#: Exit status of a fit that did not converge (nothing written).
EXIT_NOT_CONVERGED = 3


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sysid",
        help="fit the robot-as-built preset (realism) from a CAN log of `wheelleg deploy --excite`",
        description="Decodes the log (commands, cylinder lengths, attitude, loads) and fits, by re-simulating its "
        "commands in WheelLeg-InSitu-v0: the cylinders' dead time (delay + sensor latency: only their sum is "
        "identifiable), lag, backlash and deadband (grid + Nelder-Mead, profile intervals), the soil's sinkage "
        "and the attitude sensor's bias (profiles over draws of the start attitude, Rubin's rules), each with a "
        "95 % interval; writes the preset (value = the estimate, range = its interval) only after a converged "
        "fit. docs/sysid.md",
    )
    p.add_argument("log", type=Path, help="the CAN log (.asc, .blf, .log = candump -L)")
    p.add_argument("--out", type=output_file("--out", (".yml", ".yaml")), required=True, metavar="PRESET.yml",
                   help="the preset file to write")
    p.add_argument("--prior", default="prototype", metavar="PRESET",
                   help="the prior: the preset whose ranges bound the fit and whose values the unfitted parameters "
                   "keep (prototype, or a preset file); default prototype")
    p.add_argument("--name", default=None, help="the preset's name (default sysid-<log stem>)")
    p.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="write the report (signals.png: measured vs re-simulated; estimates.md; fit.json)")
    p.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE", help="write the fit as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wheelleg.sysid.fit import FitError, fit_log
    from wheelleg.sysid.log import read_log
    from wheelleg_env.realism import resolve

    prior = resolve(args.prior)
    log = read_log(args.log)  # LogError (a ValueError): one line, exit 2
    name = args.name or f"sysid-{args.log.stem}"[:64]
    try:
        result = fit_log(log, prior, name=name)
    except FitError as exc:
        print(f"wheelleg sysid: the fit did not converge: {' '.join(str(exc).split())}; no preset written",
              file=sys.stderr)
        return EXIT_NOT_CONVERGED
    if args.report is not None:
        from wheelleg.sysid.report import write_report

        write_report(result, args.report)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        from wheelleg.sysid.report import json_default

        args.json.write_text(json.dumps(result.as_dict(), indent=2, default=json_default) + "\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result.preset.to_yaml(args.out)  # whole or not at all (a temporary file, renamed)
    for k, e in result.estimates.items():
        scale, unit = (180 / math.pi, " deg") if k.startswith("imu_bias") else (1.0, "")
        print(f"{k:22s} {e.value * scale:11.5g}{unit}  95 % [{e.low * scale:.5g}, {e.high * scale:.5g}]")
    print(f"sysid: wrote {args.out}" + (f", report in {args.report}" if args.report else ""))
    return 0
