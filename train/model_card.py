"""Packaging a trained policy under ``policies/NAME``: zip, normalisation, ONNX export and a model card.

The card is written from the run directory's records (command, config, versions, wall time) and from a
``wheelleg benchmark --json`` file (the evaluation table against every baseline, including where it loses).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from wheelleg.train.export import export_onnx
from wheelleg.learned.history import FILTER_FILE

CARD_METRICS = (
    ("max_abs_pitch_deg", "max pitch"), ("max_abs_roll_deg", "max roll"), ("rms_pitch_deg", "RMS pitch"),
    ("rms_roll_deg", "RMS roll"), ("virtual_leg_time_s", "virtual-leg s"), ("final_abs_pitch_deg", "final pitch"),
    ("final_abs_roll_deg", "final roll"), ("settle_time_0p2deg_s", "t 0.2 deg"),
)


def load_results(paths: list[str | Path]) -> list[dict[str, Any]]:
    """wheelleg-eval/1 results from ``wheelleg benchmark --json`` files (their ``results``) or ``eval --json`` files."""
    out: list[dict[str, Any]] = []
    for p in paths:
        doc = json.loads(Path(p).read_text())
        results = doc.get("results", [doc]) if isinstance(doc, dict) else None
        if not isinstance(results, list) or not all(
                isinstance(r, dict) and {"scenario", "controller"} <= r.keys() for r in results):
            raise ValueError(f"{p}: not an evaluation result (a `wheelleg eval --json` or `wheelleg benchmark "
                             "--json` file, whose results each name a scenario and a controller)")
        out.extend(results)
    return out


def _table(results: list[dict[str, Any]]) -> str:
    by_scen: dict[str, dict[str, Any]] = {}
    for r in results:
        by_scen.setdefault(r["scenario"], {})[r["controller"]] = r
    lines = []
    for scen, by_ctrl in by_scen.items():
        metrics = [(k, t) for k, t in CARD_METRICS
                   if any(r.get("summary", {}).get(k) is not None for r in by_ctrl.values())]
        lines += [f"### {scen}", "", "| controller | " + " | ".join(t for _, t in metrics) + " |",
                  "|---|" + "---|" * len(metrics)]
        for ctrl, res in by_ctrl.items():
            s = res.get("summary", {})
            cells = [("-" if s.get(k) is None else f"{s[k]:.3f}") for k, _ in metrics]
            lines.append(f"| {ctrl} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


EVALUATION_HEADING = "## Evaluation (`wheelleg benchmark`)"


def evaluation_section(results: list[dict[str, Any]], provenance: str = "") -> str:
    """The card's evaluation: a heading, where the numbers come from, and a table per scenario."""
    lines = [EVALUATION_HEADING, ""]
    if provenance:
        lines += [provenance, ""]
    lines += [_table(results) if results else "(no evaluation given)", ""]
    return "\n".join(lines)


def refresh_evaluation(card_path: str | Path, result_jsons: list[str | Path], provenance: str = "") -> Path:
    """Rewrite a model card's evaluation section from benchmark / eval JSON files, keeping everything above it.

    A card's table is written when the policy is packaged; a baseline that changes since (``mpc`` did) leaves its
    rows stale. This puts today's figures in their place; the sections after it (from the next ``## ``) stay.
    """
    card_path = Path(card_path)
    text = card_path.read_text()
    at = text.find(EVALUATION_HEADING)
    if at < 0:
        raise ValueError(f"{card_path}: no '{EVALUATION_HEADING}' section to refresh")
    results = load_results(list(result_jsons))
    if not results:
        raise ValueError(f"{card_path}: no results in {', '.join(map(str, result_jsons)) or 'no files'}")
    end = text.find("\n## ", at + len(EVALUATION_HEADING))
    rest = "" if end < 0 else text[end + 1:]
    card_path.write_text(text[:at] + evaluation_section(results, provenance) + ("\n" + rest if rest else ""))
    return card_path


def _residual_text(residual: dict[str, Any]) -> str:
    heave = "with" if residual.get("heave") else "without"
    params = [f"`{k}={v if isinstance(v, bool) else format(v, 'g')}`"
              for k, v in (residual.get("base_params") or {}).items()]
    base = f"`{residual['base']}`" + (" with " + ", ".join(params) if params else "")
    command = f"{residual['base']}'s command"
    if residual.get("part", "all") == "antisymmetric":
        command = f"the left-right antisymmetric part (roll and twist) of {command}"
    return (f"a residual on {base} (`wheelleg.learned.residual`): its output x {residual['scale']:g} of the "
            f"speed limit, {heave} heave, added to {command}")


def package_policy(run_dir: str | Path, name: str, result_jsons: list[str | Path] = (),
                   notes: str = "", root: str | Path = "policies", use_best: bool = False) -> Path:
    """Copy the model and its statistics into ``root/name``, export ONNX, write MODEL_CARD.md."""
    run_dir = Path(run_dir)
    out = Path(root) / name
    out.mkdir(parents=True, exist_ok=True)
    src = run_dir / "best" if use_best else run_dir
    model_src = src / ("best_model.zip" if use_best else "model.zip")
    shutil.copy(model_src, out / "model.zip")
    if (src / "vecnormalize.pkl").exists():
        shutil.copy(src / "vecnormalize.pkl", out / "vecnormalize.pkl")
    filt = src / FILTER_FILE if (src / FILTER_FILE).exists() else run_dir / FILTER_FILE
    if filt.exists():  # the observation filters the model was trained with travel beside it
        shutil.copy(filt, out / FILTER_FILE)
    elif (out / FILTER_FILE).exists():  # a stale one from an earlier policy of this name
        (out / FILTER_FILE).unlink()
    export_onnx(out / "model.zip", out / "model.onnx")
    command = (run_dir / "command.txt").read_text().strip()
    config = json.loads((run_dir / "config.json").read_text())
    stats = json.loads((run_dir / "train_stats.json").read_text())
    results = load_results(list(result_jsons))
    sizes = {p.name: p.stat().st_size for p in out.iterdir() if p.is_file()}
    card = [
        f"# {name}", "",
        notes, "",
        "## Training", "",
        f"- command: `{command}`",
        f"- seed: {config['train_config']['seed']}; algorithm: {config['train_config']['algo']}; "
        f"policy: {config.get('policy', 'MlpPolicy')}; observation history: "
        + (json.dumps(config["obs_history"]) if config.get("obs_history") else "none"),
        "- action: " + (_residual_text(config["residual"]) if config.get("residual") else "the policy's own"),
        f"- env steps: {stats.get('env_steps_total', stats['timesteps'])} (of which RL: {stats['timesteps']}); "
        f"wall time {stats['wall_time_s'] / 60:.1f} min on this 2-core machine ({stats['steps_per_s']:.0f} steps/s)",
        f"- envs: {json.dumps(config['envs'])}",
        f"- versions: {json.dumps(config['versions'])}",
        "- files: " + ", ".join(f"`{k}` ({v / 1024:.0f} KiB)" for k, v in sorted(sizes.items())), "",
        evaluation_section(results),
    ]
    (out / "MODEL_CARD.md").write_text("\n".join(card))
    return out
