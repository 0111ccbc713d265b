"""The round trip of ``wheelleg sysid`` (issue #40 section 4): record a hidden robot, fit it, train a policy on the
fit and one on the truth, and score both on the hidden robot.

    python scripts/sysid_round_trip.py --seed 100 --work build/sysid-round-trip \
        --json docs/realism/sysid-round-trip.json --md docs/realism/sysid-round-trip.md

1. record: the hidden draw of ``seed`` (``scripts/sysid_recovery.py``: the prototype randomised in the fitted
   parameters and the noises), ``deploy --controller exact --sim --excite quick`` in lock-step over the virtual
   bus (a log already in ``--work`` is reused);
2. fit: ``wheelleg sysid`` with the ``prototype`` prior -> ``fitted.yml`` (each fitted parameter at its estimate,
   the rest at the prior's nominal values);
3. the truth: ``true.yml``, every parameter at the hidden draw's value (the sensor's bias at the larger of its two
   components' magnitudes: a preset holds one);
4. train: the same DAgger recipe on each (``--realism fitted.yml`` / ``--realism true.yml``): a student of
   ``exact`` in situ, behind the calibrated attitude estimate (``--obs-attitude calibrated``), ``--rounds`` x
   ``--steps`` env steps;
5. score: both policies (and ``exact[attitude_source=calibrated]`` for reference) on Table 3's five starts under
   ``true.yml`` at ``--eval-seeds`` evaluation seeds each (``wheelleg benchmark --track realistic``, seeds from 3000,
   disjoint from training's), with 95 % bootstrap intervals; the fitted preset's policy is within the true one's
   interval when the two intervals of a metric overlap.

Each step is a ``wheelleg`` command run in a subprocess (printed before it runs); nothing here scores by itself.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
METRICS = ("final_window_abs_pitch_deg", "final_window_abs_roll_deg", "settle_time_1deg_s", "leveled_by_3s")


def _recovery():
    sys.path.insert(0, str(HERE))
    import sysid_recovery

    return sysid_recovery


def true_preset(seed: int):
    """The hidden draw of ``seed`` as a fixed preset (what the env draws in the episode of that seed)."""
    import numpy as np
    from gymnasium.utils import seeding

    from wheelleg_env.realism import Param, Realism, signed_components

    hidden = _recovery().hidden_preset()
    rng, _ = seeding.np_random(seed)
    episode = int(rng.integers(0, 2**63 - 1))
    values = hidden.draw(episode)
    bias = signed_components(episode, "imu_bias_rad", hidden["imu_bias_rad"], hidden.randomize)
    values["imu_bias_rad"] = float(np.abs(bias).max())
    params = {k: Param.fixed(float(values[k]), f"the hidden draw of seed {seed}") for k in hidden.params}
    return Realism(name=f"hidden-{seed}", randomize=False, params=params)


def run(cmd: list[str]) -> None:
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True)


def wheelleg(*args: str) -> list[str]:
    return [sys.executable, "-m", "wheelleg", *args]


def train_command(preset: Path, run_dir: Path, name: str, seed: int, rounds: int, steps: int) -> list[str]:
    return wheelleg("train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--no-mix", "--no-residual",
                    "--timesteps", "0", "--seed", str(seed), "--run-dir", str(run_dir), "--run-name", name,
                    "--vec-env", "subproc", "--no-progress", "--realism", str(preset), "--obs-history", "0.2", "0.5",
                    "1.0", "--obs-attitude", "calibrated", "--env-kwargs", "case=random",
                    "--imitate", "exact", "--imitation-expert-params", "twist_integral_leak_s=1.0",
                    "--imitation-rounds", str(rounds), "--imitation-steps", str(steps),
                    "--imitation-saturated-weight", "5", "--imitation-antisymmetric-weight", "10",
                    "--imitation-counterfactual", "1.0", "--imitation-counterfactual-held", "0.5",
                    "--imitation-pairs", "0.5", "--imitation-pair-weight", "3",
                    "--hyperparams", "policy_kwargs=dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), "
                    "log_std_init=-1.0)")


def compare(results: list[dict[str, Any]], fitted: str, true: str) -> dict[str, Any]:
    """Per metric: each entry's mean and 95 % interval, and whether the fitted preset's policy is within the true
    one's interval (the intervals overlap)."""
    by = {r["controller"]: r["intervals"] for r in results}
    out: dict[str, Any] = {"entries": {c: {m: by[c].get(m) for m in METRICS} for c in by}, "within": {}}
    for m in METRICS:
        f, t = by[fitted].get(m), by[true].get(m)
        if f and t:
            out["within"][m] = bool(f["low"] <= t["high"] and t["low"] <= f["high"])
    return out


def markdown(meta: dict[str, Any], cmp: dict[str, Any], labels: dict[str, str]) -> str:
    lines = ["# `wheelleg sysid`: the round trip (record, fit, train, score)", "",
             f"Generated by `python scripts/sysid_round_trip.py --seed {meta['seed']}` (docs/sysid.md); hidden draw of "
             f"seed {meta['seed']}, {meta['rounds']} x {meta['steps']} DAgger steps per policy, scored on Table 3 under "
             f"the hidden robot at {meta['eval_seeds']} evaluation seeds (mean [95 % bootstrap interval]).", "",
             "| entry | " + " | ".join(METRICS) + " |", "|---|" + "---|" * len(METRICS)]
    for c, row in cmp["entries"].items():
        cells = []
        for m in METRICS:
            v = row.get(m)
            cells.append("-" if not v else f"{v['mean']:.3g} [{v['low']:.3g}, {v['high']:.3g}]")
        lines.append(f"| {labels.get(c, c)} | " + " | ".join(cells) + " |")
    lines += ["", "Fitted preset's policy within the true preset's interval: "
              + ", ".join(f"{m} {'yes' if w else '**no**'}" for m, w in cmp["within"].items()) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=100, help="the hidden draw (default 100)")
    ap.add_argument("--work", type=Path, default=Path("build/sysid-round-trip"), help="logs, presets, runs")
    ap.add_argument("--rounds", type=int, default=2, help="DAgger rounds after the first (default 2)")
    ap.add_argument("--steps", type=int, default=20000, help="env steps per DAgger round (default 20000)")
    ap.add_argument("--train-seed", type=int, default=21)
    ap.add_argument("--eval-seeds", type=int, default=20)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--md", type=Path, default=None)
    a = ap.parse_args(argv)
    t0 = time.time()
    rec = _recovery()
    a.work.mkdir(parents=True, exist_ok=True)
    log = a.work / f"excite-{a.seed}.asc"
    if not log.exists():
        rec.record(log, a.seed, rec.case_of(a.seed))
    fitted, true = a.work / "fitted.yml", a.work / "true.yml"
    run(wheelleg("sysid", str(log), "--out", str(fitted), "--json", str(a.work / "fit.json")))
    true_preset(a.seed).to_yaml(true)
    policies = {}
    for label, preset in (("fitted", fitted), ("true", true)):
        run_dir = a.work / "runs" / label
        if not (run_dir / "model.zip").exists():
            run(train_command(preset, a.work / "runs", label, a.train_seed, a.rounds, a.steps))
        onnx = a.work / f"policy-{label}.onnx"
        run(wheelleg("export", "--policy", str(run_dir / "model.zip"), "--onnx", str(onnx), "--allow-pickle"))
        policies[label] = f"policy:{onnx}"
    reference = "exact[attitude_source=calibrated]"
    scored = a.work / "scored.json"
    run(wheelleg("benchmark", "--track", "realistic", "--realism", str(true), "--scenarios", "insitu-table3",
                 "--no-policies", "--no-progress", "--realistic-seeds", str(a.eval_seeds),
                 "--controllers", policies["fitted"], policies["true"], reference, "--json", str(scored),
                 "--out", str(a.work / "benchmark")))
    results = json.loads(scored.read_text())["results"]
    cmp = compare(results, policies["fitted"], policies["true"])
    labels = {policies["fitted"]: "policy trained on the fitted preset", policies["true"]: "policy trained on the "
              "true preset", reference: reference}
    meta = {"seed": a.seed, "rounds": a.rounds, "steps": a.steps, "eval_seeds": a.eval_seeds,
            "fit": json.loads((a.work / "fit.json").read_text()).get("estimates"), "run_s": time.time() - t0}
    text = markdown(meta, cmp, labels)
    print(text)
    if a.json:
        a.json.write_text(json.dumps({"meta": meta, "comparison": {**cmp, "entries": {labels.get(k, k): v for k, v in
                                                                                     cmp["entries"].items()}}},
                                     indent=1) + "\n")
    if a.md:
        a.md.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
