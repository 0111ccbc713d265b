"""Bad input to the ``wheelleg`` command: one line on stderr, exit 2, never a traceback, and nothing run first.

Each case is a command line a careless or hostile user might type. Output paths are refused while the
arguments are parsed (before any simulation or training), a bus that will not open (socketcan without
kernel support, a udp_multicast channel that is not a group) names the interface and what to try.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from wheelleg.cli import main

ROOT = Path(__file__).resolve().parents[1]
ZIP = ROOT / "policies" / "ppo-dagger-exact" / "model.zip"
ONNX = ROOT / "policies" / "ppo-dagger-exact" / "model.onnx"
PAYLOAD = ("policy_kwargs=[c for c in ().__class__.__base__.__subclasses__() if c.__name__=='catch_warnings'][0]()"
           "._module.__builtins__['__import__']('os').system('touch /tmp/x')")
FILE = "/etc/hostname" if Path("/etc/hostname").is_file() else sys.executable  # an existing file


def cases(tmp: Path) -> list[tuple[str, list[str], str]]:
    """(id, argv, a piece of the expected message)."""
    not_onnx = tmp / "not.onnx"
    not_onnx.write_text("hello")
    blocked = f"{FILE}/x.json"  # a file on the way
    return [
        ("no-subcommand", [], "required"),
        ("eval-param-not-literal", ["eval", "--controller", "mpc", "--scenario", "insitu-table3", "--param",
                                    "accel_weight=abc"], "is not a literal"),
        ("eval-param-unknown", ["eval", "--controller", "mpc", "--scenario", "insitu-table3", "--max-episode-s", "0.1",
                                "--param", "bogus=1"], "allowed: ['horizon_s'"),
        ("eval-preview-error-without-preview", ["eval", "--controller", "exact", "--scenario", "course-paper",
                                                "--preview-error", "height_sd_m=0.01"], "reads none"),
        ("eval-preview-error-unknown", ["eval", "--controller", "mpc", "--scenario", "course-paper",
                                        "--preview-error", "height_sd=0.01"], "allowed height_sd_m"),
        ("eval-preview-error-twice", ["eval", "--controller", "mpc", "--scenario", "course-paper", "--preview-error",
                                      "height_sd_m=0.01", "--preview-error", "height_sd_m=0.02"], "more than once"),
        ("eval-speed-in-situ", ["eval", "--controller", "exact", "--scenario", "insitu-table3", "--speed-kmh", "2"],
         "does not drive"),
        ("eval-speed-zero", ["eval", "--controller", "exact", "--scenario", "course-paper", "--speed-kmh", "0"],
         "--speed-kmh 0: argument speed_kmh"),
        ("eval-cylinder-limit-negative", ["eval", "--controller", "exact", "--scenario", "hills",
                                          "--cylinder-speed-limit-mm-s", "-3"], "allowed a finite number in (0, 200]"),
        ("deploy-param-unknown", ["deploy", "--controller", "exact", "--sim", "--param", "bogus=1"], "bogus"),
        ("deploy-param-for-a-policy", ["deploy", "--controller", f"policy:{ONNX}", "--sim", "--param", "a=1"],
         "a policy takes none"),
        ("eval-param-for-a-policy", ["eval", "--controller", f"policy:{ONNX}", "--scenario", "insitu-table3",
                                     "--param", "a=1"], "a policy takes none"),
        ("unknown-subcommand", ["fly"], "invalid choice"),
        ("attribute-a-scripted-controller", ["attribute", "--controller", "exact"], "needs a learned policy"),
        ("attribute-stride-zero", ["attribute", "--controller", f"policy:{ONNX}", "--stride", "0"], "stride must be"),
        ("attribute-json-suffix", ["attribute", "--controller", f"policy:{ONNX}", "--json", str(tmp / "a.txt")],
         ".json"),
        ("attribute-top-zero", ["attribute", "--controller", f"policy:{ONNX}", "--top", "0"], "--top must be"),
        ("attribute-missing-policy", ["attribute", "--controller", "policy:missing.onnx"], "not found, and no committed policy has that name"),
        ("speed-bound-sweep-and-frontier", ["speed-bound", "--sweep", "--frontier", "0"], "two different runs"),
        ("speed-bound-frontier-nan", ["speed-bound", "--scenario", "course-diagonal", "--frontier", "nan"],
         "finite numbers"),
        ("deploy-no-controller", ["deploy", "--sim"], "--controller"),
        ("deploy-json-under-a-file", ["deploy", "--controller", "exact", "--sim", "--json", blocked], "not a directory"),
        ("deploy-json-is-a-dir", ["deploy", "--controller", "exact", "--sim", "--json", str(tmp)], "is a directory"),
        ("deploy-log-suffix", ["deploy", "--controller", "exact", "--sim", "--log", str(tmp / "x.txt")], ".asc"),
        ("deploy-rerun-suffix", ["deploy", "--controller", "exact", "--sim", "--rerun", str(tmp / "x.png")], ".rrd"),
        ("deploy-socketcan", ["deploy", "--controller", "exact", "--interface", "socketcan", "--channel", "nosuchcan9",
                              "--duration", "1"], "socketcan"),
        ("deploy-multicast-channel", ["deploy", "--controller", "exact", "--interface", "udp_multicast", "--channel",
                                      "not-a-group", "--duration", "1"], "multicast group"),
        ("deploy-unknown-interface", ["deploy", "--controller", "exact", "--interface", "nonsense"], "python-can knows"),
        ("deploy-unknown-controller", ["deploy", "--controller", "magic", "--sim"], "allowed"),
        ("deploy-missing-policy", ["deploy", "--controller", "policy:missing.onnx", "--sim"], "not found"),
        ("deploy-zip-without-pickle", ["deploy", "--controller", f"policy:{ZIP}", "--sim"], "--allow-pickle"),
        ("deploy-not-onnx", ["deploy", "--controller", f"policy:{not_onnx}", "--sim"], "not a loadable ONNX"),
        ("deploy-rate-zero", ["deploy", "--controller", "exact", "--sim", "--rate", "0"], "--rate"),
        ("deploy-rate-text", ["deploy", "--controller", "exact", "--sim", "--rate", "fast"], "invalid float"),
        ("deploy-duration-negative", ["deploy", "--controller", "exact", "--sim", "--duration", "-1"], "--duration"),
        ("deploy-duration-nan", ["deploy", "--controller", "exact", "--sim", "--duration", "nan"], "finite"),
        ("deploy-arm-timeout-zero", ["deploy", "--controller", "exact", "--sim", "--arm-timeout", "0"], "--arm-timeout"),
        ("deploy-sim-case", ["deploy", "--controller", "exact", "--sim", "--sim-case", "table9-9"], "table3-1"),
        ("sim-robot-case", ["sim-robot", "--case", "bogus", "--duration", "0.1"], "allowed"),
        ("sim-robot-duration", ["sim-robot", "--duration", "0"], "--duration"),
        ("sim-robot-json", ["sim-robot", "--duration", "0.1", "--json", blocked], "not a directory"),
        ("eval-json", ["eval", "--controller", "pid", "--scenario", "hills", "--json", blocked], "not a directory"),
        ("eval-scenario", ["eval", "--controller", "pid", "--scenario", "moon"], "invalid choice"),
        ("eval-controller", ["eval", "--controller", "magic", "--scenario", "hills"], "allowed"),
        ("benchmark-out-is-a-file", ["benchmark", "--out", FILE], "is a file"),
        ("train-hyperparams-malformed", ["train", "--hyperparams", "policy_kwargs=dict(", "--timesteps", "8"],
         "does not parse"),
        ("train-hyperparams-payload", ["train", "--hyperparams", PAYLOAD, "--timesteps", "8"], "policy_kwargs"),
        ("train-run-dir-is-a-file", ["train", "--run-dir", FILE, "--timesteps", "8"], "is a file"),
        ("train-env-kwargs-range", ["train", "--env-kwargs", "level_scale_deg=0", "--timesteps", "8",
                                    "--run-dir", str(tmp / "runs")], "level_scale_deg"),
        ("export-onnx-suffix", ["export", "--policy", str(ZIP), "--onnx", str(tmp / "x.txt")], ".onnx"),
        ("export-missing-policy", ["export", "--policy", str(tmp / "missing.zip"), "--onnx", str(tmp / "x.onnx"),
                                   "--allow-pickle"], "missing.zip"),
        ("export-without-allow-pickle", ["export", "--policy", str(ZIP), "--onnx", str(tmp / "x.onnx")],
         "--allow-pickle"),
        ("train-init-from-pickle", ["train", "--init-from", str(ZIP), "--timesteps", "8"], "--allow-pickle"),
        ("verify-json", ["verify-model", "--json", blocked], "not a directory"),
        ("bench-json", ["bench", "--json", blocked], "not a directory"),
    ]


CASE_IDS = [c[0] for c in cases(Path("/tmp"))]


def run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's usage errors
        return exc.code


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_bad_input_is_one_line_exit_2_no_traceback(case_id, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _, argv, expected = next(c for c in cases(tmp_path) if c[0] == case_id)
    rc = run(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert expected in lines[0], lines[0]
    assert not (tmp_path / "runs").exists() or case_id == "train-env-kwargs-range"  # nothing was started
