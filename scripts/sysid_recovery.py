"""The recovery experiment of ``wheelleg sysid`` (issue #40 section 4): hidden draws of the preset, recorded in the
loop, fitted, and the true values checked against the 95 % intervals.

    python scripts/sysid_recovery.py --seeds 100-109 --logs build/sysid-recovery \
        --json docs/realism/sysid-recovery.json --md docs/realism/sysid-recovery.md

Each draw: ``prototype`` randomised in the fitted parameters and the noises only (mass, centre of mass, droop,
friction, damping at their nominals: the fit keeps them at the prior's values), Table 3 case ``seed % 5 + 1``,
recorded by lock-step ``wheelleg deploy --controller exact --sim --excite quick`` over the virtual bus in this
process (the simulated robot sends the preset's sensor errors with its latency), then fitted by
:func:`wheelleg.sysid.fit.fit_log` with the ``prototype`` prior. A log already in ``--logs`` is reused (the
recording is deterministic: lock-step). One process, one core. ``tests/test_sysid.py`` runs the same functions.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

CASES = ("table3-1", "table3-2", "table3-3", "table3-4", "table3-5")
NOISE = ("imu_noise_rad", "imu_drift_rad", "imu_drift_tau_s", "gyro_noise_rad_s", "length_noise_m", "force_noise_n")


def hidden_preset():
    """The prototype, randomised in the fitted parameters and the noises only."""
    from wheelleg.sysid.fit import FITTED
    from wheelleg_env.realism import Param, Realism, prototype

    p = prototype()
    params = {k: (v if k in FITTED or k in NOISE else Param.fixed(v.value, v.source)) for k, v in p.params.items()}
    return Realism(name="hidden", randomize=True, params=params)


def case_of(seed: int) -> str:
    return CASES[seed % 5]


def record(log: Path, seed: int, case: str, sequential: bool = False) -> dict[str, Any]:
    """``wheelleg deploy --controller exact --sim --excite quick`` (lock-step, virtual bus) into ``log``; the
    runner's report (its frame statistics: ``frames_rejected``, ``rejected_by_reason``)."""
    from wheelleg.deploy.excite import ExcitationController, ExcitationScript
    from wheelleg.deploy.runner import RunnerConfig
    from wheelleg.deploy.sil import sil_session
    from wheelleg.deploy.sim_robot import EnvPlant
    from wheelleg.eval.cli import controller_spec
    from wheelleg_env.robot import RobotSpec

    script = ExcitationScript(sequential=sequential)
    robot = RobotSpec()
    level = controller_spec(argparse.Namespace(controller="exact", param=[], allow_pickle=False)).build(robot)
    ctrl = ExcitationController(script, level=level, robot=robot)
    log.parent.mkdir(parents=True, exist_ok=True)
    plant = EnvPlant(case=case, seed=seed, realism=hidden_preset())
    config = RunnerConfig(duration_s=script.duration_s(), handle_sigint=False)
    try:
        with sil_session(ctrl, channel=f"sysid-recovery-{seed}-{log.name}", case=case, seed=seed, config=config,
                         log_path=log, plant=plant) as s:
            report = s.run()
    finally:
        plant.close()
    if report["end_reason"] != "duration":
        raise RuntimeError(f"seed {seed}: the excitation run ended by {report['end_reason']}: {report['safe_stops']}")
    return report


def recover(log: Path, seed: int) -> tuple[dict[str, tuple[float, float, float, float, str]], dict[str, Any]]:
    """Fit ``log`` with the ``prototype`` prior: per instance (true, fit, low, high, method), and the diagnostics."""
    from wheelleg.sysid.fit import INSTANCES, fit_log, true_instances
    from wheelleg.sysid.log import read_log
    from wheelleg_env.realism import prototype

    res = fit_log(read_log(log), prototype())
    truth = true_instances(hidden_preset(), seed)
    rows = {k: (truth[k], res.estimates[k].value, res.estimates[k].low, res.estimates[k].high,
                res.estimates[k].method) for k in INSTANCES if k in res.estimates}
    return rows, res.diagnostics


def inside(t: float, lo: float, hi: float) -> bool:
    return lo - 1e-12 <= t <= hi + 1e-12


def table(rows: dict[int, dict[str, tuple]]) -> str:
    out = []
    for seed, r in rows.items():
        for k, (t, v, lo, hi, *_) in r.items():
            out.append(f"seed {seed} {k:22s} true {t:+.5g} fit {v:+.5g} [{lo:+.5g}, {hi:+.5g}] "
                       f"{'in' if inside(t, lo, hi) else 'OUT'}")
    return "\n".join(out)


def summary(rows: dict[int, dict[str, tuple]]) -> dict[str, Any]:
    per: dict[str, list[int]] = {}
    for r in rows.values():
        for k, (t, _, lo, hi, *_) in r.items():
            per.setdefault(k, []).append(int(inside(t, lo, hi)))
    n = sum(len(v) for v in per.values())
    k = sum(sum(v) for v in per.values())
    return {"instances": n, "inside": k, "coverage": k / max(1, n),
            "per_parameter": {p: {"instances": len(v), "inside": sum(v)} for p, v in per.items()}}


def _unit(k: str) -> tuple[float, str]:
    if k.startswith("imu_bias"):
        return 180 / math.pi, "deg"
    if k.endswith("_m_s"):
        return 1e3, "mm/s"
    if k.endswith("_m"):
        return 1e3, "mm"
    return 1e3, "ms"


def markdown(rows: dict[int, dict[str, tuple]], meta: dict[str, Any]) -> str:
    s = summary(rows)
    lines = ["# `wheelleg sysid`: recovery of hidden draws in the loop", "",
             "Generated by `python scripts/sysid_recovery.py` (docs/sysid.md, \"Recovery in the loop\"); "
             f"{meta['draws']} draws, seeds {meta['seeds']}, `deploy --sim --excite quick`, prior `prototype`.", "",
             f"**{s['inside']} of {s['instances']} instances inside their 95 % intervals "
             f"({s['coverage']:.1%}).**", "", "| parameter | instances | inside |", "|---|---|---|"]
    for p, c in s["per_parameter"].items():
        lines.append(f"| `{p}` | {c['instances']} | {c['inside']} |")
    lines += ["", "| seed | case | parameter | true | fit | 95 % interval | inside |", "|---|---|---|---|---|---|---|"]
    for seed, r in rows.items():
        for k, (t, v, lo, hi, *_) in r.items():
            sc, u = _unit(k)
            lines.append(f"| {seed} | {case_of(seed)} | `{k}` | {t * sc:.3f} {u} | {v * sc:.3f} | "
                         f"[{lo * sc:.3f}, {hi * sc:.3f}] | {'yes' if inside(t, lo, hi) else '**no**'} |")
    rej = meta.get("frames_rejected", {})
    if rej:
        lines += ["", "Frames the runner rejected per run (its plausibility checks): "
                  + ", ".join(f"seed {k}: {v}" for k, v in rej.items()) + "."]
    return "\n".join(lines) + "\n"


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def run(seeds: list[int], logs: Path, rerecord: bool = False) -> tuple[dict[int, dict], dict[str, Any]]:
    rows: dict[int, dict] = {}
    rejected: dict[int, Any] = {}
    diags: dict[int, Any] = {}
    t0 = time.time()
    for seed in seeds:
        log = logs / f"excite-{seed}.asc"
        if rerecord or not log.exists():
            report = record(log, seed, case_of(seed))
            rejected[seed] = {"total": report.get("frames_rejected"), "by_reason": report.get("rejected_by_reason"),
                              "lost": report.get("frames_lost")}
            (logs / f"excite-{seed}.report.json").write_text(json.dumps(rejected[seed]) + "\n")
        elif (logs / f"excite-{seed}.report.json").exists():
            rejected[seed] = json.loads((logs / f"excite-{seed}.report.json").read_text())
        rows[seed], diags[seed] = recover(log, seed)
        print(f"seed {seed}: {sum(inside(t, lo, hi) for t, _, lo, hi, _ in rows[seed].values())}/{len(rows[seed])} "
              f"inside ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    meta = {"draws": len(seeds), "seeds": f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1))
            else ",".join(map(str, seeds)), "frames_rejected": {k: v.get("total") for k, v in rejected.items()},
            "run_s": time.time() - t0, "diagnostics": diags}
    return rows, meta


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100-109", help="seeds, e.g. 100-109 or 11,12 (default 100-109)")
    ap.add_argument("--logs", type=Path, default=Path("build/sysid-recovery"), help="where the logs are kept")
    ap.add_argument("--rerecord", action="store_true", help="record the logs again even if present")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--md", type=Path, default=None)
    a = ap.parse_args(argv)
    from wheelleg.sysid.report import json_default

    rows, meta = run(parse_seeds(a.seeds), a.logs, a.rerecord)
    print(table(rows))
    s = summary(rows)
    print(f"coverage {s['inside']}/{s['instances']} = {s['coverage']:.1%}; {meta['run_s']:.0f} s")
    if a.json:
        a.json.write_text(json.dumps({"summary": s, "meta": meta, "rows": {str(k): {p: dict(zip(
            ("true", "fit", "low", "high", "method"), v)) for p, v in r.items()} for k, r in rows.items()}},
            indent=1, default=json_default) + "\n")
    if a.md:
        a.md.write_text(markdown(rows, meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
