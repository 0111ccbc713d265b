"""``wheelleg deploy --excite`` and ``wheelleg sysid``: the excitation, the log's checks, and the recovery of a
hidden draw of the preset in the loop (lock-step ``deploy --sim --excite`` over the virtual bus, then the fit)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wheelleg.deploy.excite import ExcitationScript
from wheelleg_env.realism import Realism, prototype

import mujoco.sysid  # noqa: E402,F401 - the test extra installs it: missing is a failure, not a skip
from wheelleg.sysid.fit import INSTANCES, FitError, fit_log  # noqa: E402
from wheelleg.sysid.log import LogError, read_log  # noqa: E402


def _experiment():
    """scripts/sysid_recovery.py: the recovery experiment these tests run (the hidden draws, the recording, the
    fit), the script that regenerates docs/realism/sysid-recovery.md."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "sysid_recovery.py"
    spec = importlib.util.spec_from_file_location("sysid_recovery", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


RECOVERY = _experiment()
#: The quick manoeuvre of the tests (all four cylinders at once)
QUICK = ExcitationScript(sequential=False)


def hidden_preset() -> Realism:
    return RECOVERY.hidden_preset()


def record(tmp_path: Path, seed: int, case: str, suffix: str = ".asc") -> Path:
    """``wheelleg deploy --controller exact --sim --excite quick`` in this process (lock-step, virtual bus); the
    runner refuses none of the simulated robot's frames (its plausibility checks allow for the sensors' noise)."""
    log = tmp_path / f"excite-{seed}{suffix}"
    report = RECOVERY.record(log, seed, case)
    assert report["frames_rejected"] == 0, report["rejected_by_reason"]
    return log


def test_excitation_plan_stays_inside_the_limits():
    for script in (ExcitationScript(), QUICK):
        plan, marks = script.plan()
        assert np.max(np.abs(plan)) <= 0.03 + 1e-12
        x = np.cumsum(plan, axis=0) * script.period_s
        assert np.max(np.abs(x)) <= script.excursion_m + 1e-9
        assert np.allclose(x[-1], 0.0, atol=1e-9)  # ends where it started
        assert [m for m, _ in marks] == ["hold", "steps", "twist", "chirp", "sweep", "rest"]
        # the sweep never reverses and never comes near the start speed (lag against dead time, without the play)
        first, last = marks[4][1], marks[5][1]
        sweep = plan[first:last, 0]
        ramp = int(round(script.excursion_m / (script.speed_m_s * script.period_s)))
        body = sweep[ramp:-ramp]
        assert np.sum(np.diff(np.sign(body)) != 0) == 1 and body[0] > 0 > body[-1]  # one turn: up, then down
        slow = np.abs(body) < script.sweep_mean_m_s - script.sweep_amp_m_s - 1e-12
        assert np.sum(slow) <= 2  # only each direction's last tick, shortened to end on the excursion
        assert np.all(plan[first:last] == plan[first:last, :1])  # all four together: the body rises and falls
    with pytest.raises(ValueError, match="speed_m_s"):
        ExcitationScript(speed_m_s=0.05)
    with pytest.raises(ValueError, match="sweep_mean_m_s"):
        ExcitationScript(sweep_mean_m_s=0.015, sweep_amp_m_s=0.01)


def test_the_runner_refuses_no_frame_of_a_length_sensor_as_noisy_as_its_class():
    """The plausibility check's jump allowance covers two readings' noise at the top of the length feedback's class
    (the prototype's length_noise_m range): 20,000 readings at the speed limit, none refused; a 10 mm glitch is."""
    from wheelleg.deploy.dbc import FrameRejected, WheelLegDbc
    from wheelleg.deploy.safety import Plausibility
    from wheelleg_env.robot import RobotSpec

    robot = RobotSpec()
    p = Plausibility(WheelLegDbc(), robot)
    sd = prototype()["length_noise_m"].high
    rng = np.random.default_rng(0)
    ok = {"CYL_RF_Speed": 0.0, "CYL_RF_Enabled": 1, "CYL_RF_Fault": 0, "CYL_RF_AtMin": 0, "CYL_RF_AtMax": 0}
    dt, v = 0.02, robot.cylinder_speed_limit_m_s
    refused = 0
    for k in range(20_000):
        true = 0.5 + 0.01 * math.sin(k * dt * v / 0.01)  # 10 mm either way, at the speed limit at the centre
        frame = ok | {"CYL_RF_Length": round((true + sd * rng.standard_normal()) * 1e5) / 100}  # mm, 0.01 mm steps
        try:
            p.check("CYL_RF_Status", frame, k * dt)
        except FrameRejected:
            refused += 1
            continue
        p.accept("CYL_RF_Status", frame, k * dt)
    assert refused == 0
    with pytest.raises(FrameRejected, match="jumped"):
        p.check("CYL_RF_Status", frame | {"CYL_RF_Length": frame["CYL_RF_Length"] + 10.0 + 3 * v * dt * 1e3},
                20_000 * dt)


def _recover(tmp_path: Path, seed: int, case: str) -> dict[str, tuple[float, float, float, float]]:
    rows, _ = RECOVERY.recover(record(tmp_path, seed, case), seed)
    return {k: tuple(v[:4]) for k, v in rows.items()}


def _table(rows: dict[int, dict[str, tuple[float, float, float, float]]]) -> str:
    out = []
    for seed, r in rows.items():
        for k, (t, v, lo, hi) in r.items():
            out.append(f"seed {seed} {k:22s} true {t:+.5g} fit {v:+.5g} [{lo:+.5g}, {hi:+.5g}] "
                       f"{'in' if lo - 1e-12 <= t <= hi + 1e-12 else 'OUT'}")
    return "\n".join(out)


def test_recovery_two_hidden_draws(tmp_path):
    rows = {seed: _recover(tmp_path, seed, case) for seed, case in ((11, "table3-2"), (12, "table3-5"))}
    inside = [lo - 1e-12 <= t <= hi + 1e-12 for r in rows.values() for t, _, lo, hi in r.values()]
    print(_table(rows))
    # two draws, 7 instances each. Measured (lock-step, so reproducible): 12 of 14 inside; the misses are seed 11's
    # start speed (fitted 0.98 mm/s [0.62, 1.32] against 0.25: docs/sysid.md, "what is not done") and its sinkage
    # (7.36 mm [7.08, 7.63] against 7.69)
    assert sum(inside) >= len(inside) - 2, _table(rows)
    dead_time_and_bias = [k for k in INSTANCES if k.startswith(("dead_time", "imu_bias"))]
    for r in rows.values():
        for k in dead_time_and_bias:
            t, _, lo, hi = r[k]
            assert lo - 1e-12 <= t <= hi + 1e-12, _table(rows)


@pytest.mark.slow
def test_recovery_coverage_ten_draws(tmp_path):
    """The issue's target (#40 section 4): over 10 hidden draws the true value inside the 95 % interval for at
    least 90 % of the instances (7 per draw: the dead time, lag, play, start speed, the bias's roll and pitch, the
    sinkage). docs/realism/sysid-recovery.md is this run's table (scripts/sysid_recovery.py)."""
    rows = {seed: _recover(tmp_path, seed, RECOVERY.case_of(seed)) for seed in range(100, 110)}
    inside = [lo - 1e-12 <= t <= hi + 1e-12 for r in rows.values() for t, _, lo, hi in r.values()]
    print(_table(rows))
    print(f"coverage {sum(inside)}/{len(inside)} = {sum(inside) / len(inside):.1%}")
    assert len(inside) == 70
    assert sum(inside) >= 0.90 * len(inside), _table(rows)


# -- bad input ------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick_log(tmp_path_factory) -> Path:
    return record(tmp_path_factory.mktemp("sysid"), 3, "table3-2", suffix=".log")


def _filtered(src: Path, dst: Path, drop_ids: set[int] = frozenset(), until_s: float | None = None) -> Path:
    import can

    with can.Logger(str(dst)) as w:
        for msg in can.LogReader(str(src)):
            if msg.arbitration_id in drop_ids or (until_s is not None and msg.timestamp > until_s):
                continue
            w.on_message_received(msg)
    return dst


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wheelleg.cli", *args], capture_output=True, text=True, timeout=300)


def test_log_without_attitude_is_refused_in_one_line(quick_log, tmp_path):
    bad = _filtered(quick_log, tmp_path / "no-imu.log", drop_ids={0xA0})
    out = tmp_path / "p.yml"
    r = _cli("sysid", str(bad), "--out", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "IMU_Attitude" in r.stderr and "imu_bias_rad" in r.stderr
    assert not out.exists() and not Path(str(out) + ".tmp").exists()


def test_log_too_short_is_refused_in_one_line(quick_log, tmp_path):
    short = _filtered(quick_log, tmp_path / "short.log", until_s=2.0)
    with pytest.raises(LogError, match="PC_CylinderCmd|reversals|cylinder_"):
        fit_log(read_log(short), prototype())
    r = _cli("sysid", str(short), "--out", str(tmp_path / "p.yml"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert not (tmp_path / "p.yml").exists()


def test_not_a_log_and_missing_file(tmp_path):
    r = _cli("sysid", str(tmp_path / "none.asc"), "--out", str(tmp_path / "p.yml"))
    assert r.returncode == 2 and "no such file" in r.stderr and r.stderr.count("\n") == 1
    txt = tmp_path / "x.csv"
    txt.write_text("a,b\n")
    r = _cli("sysid", str(txt), "--out", str(tmp_path / "p.yml"))
    assert r.returncode == 2 and ".asc" in r.stderr and r.stderr.count("\n") == 1


def test_a_fit_that_does_not_converge_writes_nothing(quick_log, tmp_path, monkeypatch, capsys):
    import wheelleg.sysid.fit as fit
    from wheelleg.cli import main

    def boom(*a, **k):
        raise FitError("the command path's fit did not converge (max_nfev)")

    monkeypatch.setattr(fit, "fit_log", boom)
    out = tmp_path / "p.yml"
    assert main(["sysid", str(quick_log), "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "did not converge" in err and "no preset written" in err and err.count("\n") == 1
    assert not out.exists()


def test_cli_writes_a_loadable_preset_and_report(quick_log, tmp_path):
    out, rep = tmp_path / "robot.yml", tmp_path / "report"
    r = _cli("sysid", str(quick_log), "--out", str(out), "--report", str(rep), "--json", str(tmp_path / "f.json"))
    assert r.returncode == 0, r.stderr
    preset = Realism.from_yaml(out)
    for k in ("cylinder_lag_s", "cylinder_backlash_m", "soil_sinkage_m"):
        assert preset[k].low <= preset[k].value <= preset[k].high
        assert preset[k].source.startswith("sysid")
    assert (rep / "signals.png").stat().st_size > 10_000 and (rep / "estimates.md").exists()
    import gymnasium as gym

    import wheelleg_env  # noqa: F401

    env = gym.make("WheelLeg-InSitu-v0", realism=str(out))
    env.reset(seed=0)
    env.close()
