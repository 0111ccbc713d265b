"""``wheelleg deploy`` / ``wheelleg sim-robot`` end to end, and the policy loaders (ONNX safe, SB3 opt-in)."""

from __future__ import annotations

import itertools
import json
import os

import can
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from wheelleg.learned.policy import PolicyLoadError, load_policy
from wheelleg.deploy.controller import check_controller, nominal_observation
from wheelleg.deploy.dbc import load_dbc
from wheelleg.cli import main
from wheelleg_env.geometry import LEG_SIGN_X, LEG_SIGN_Y
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import OBS_LAYOUT

ROBOT = RobotSpec()
_channels = itertools.count()


def channel() -> str:
    return f"test-deploy-cli-{os.getpid()}-{next(_channels)}"


def leveler_onnx(path, width: int = 30, out: int = 4, gain_per_rad: float = 20.0):
    """A proportional leveler as an ONNX graph: obs (n, width) -> clip(obs @ W, -1, 1) (n, out)."""
    W = np.zeros((width, out), dtype=np.float32)
    if out == 4 and width >= 2:
        W[OBS_LAYOUT.slices["roll"].start] = -gain_per_rad * LEG_SIGN_Y
        W[OBS_LAYOUT.slices["pitch"].start] = gain_per_rad * LEG_SIGN_X
    graph = helper.make_graph(
        [
            helper.make_node("MatMul", ["obs", "W"], ["raw"]),
            helper.make_node("Clip", ["raw", "lo", "hi"], ["actions"]),
        ],
        "leveler",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["n", width])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["n", out])],
        initializer=[
            numpy_helper.from_array(W, "W"),
            numpy_helper.from_array(np.array(-1.0, np.float32), "lo"),
            numpy_helper.from_array(np.array(1.0, np.float32), "hi"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def test_deploy_onnx_policy_with_sim_json_log_and_rerun(tmp_path):
    policy = leveler_onnx(tmp_path / "leveler.onnx")
    report_path, log, rrd = tmp_path / "run.json", tmp_path / "run.blf", tmp_path / "run.rrd"
    rc = main([
        "deploy", "--controller", f"policy:{policy}", "--interface", "virtual", "--channel", channel(),
        "--rate", "50", "--sim", "--sim-case", "table3-2", "--duration", "2", "--json", str(report_path),
        "--log", str(log), "--rerun", str(rrd),
    ])
    assert rc == 0
    r = json.loads(report_path.read_text())
    for key in ("final_abs_pitch_deg", "final_abs_roll_deg", "frames_sent", "frames_received", "frames_rejected",
                "loop_overruns", "safe_stops", "controller", "sim"):
        assert key in r, key
    assert r["end_reason"] == "duration" and r["safe_stops"] == [] and r["sim_mode"] == "lockstep"
    assert r["final_abs_pitch_deg"] < 0.5 and r["final_abs_roll_deg"] < 0.5  # from (3.2, 9.6) deg
    assert abs(r["sim"]["true_final_pitch_deg"] - r["final_pitch_deg"]) < 0.01
    frames = list(can.BLFReader(str(log)))
    assert len(frames) == r["frames_sent"] + r["sim"]["frames_sent"]  # the tap saw both sides of the bus
    assert rrd.stat().st_size > 1000


def test_deploy_passes_a_scripted_controllers_params_and_reports_them(tmp_path, monkeypatch):
    """``--param`` reaches the controller as ``wheelleg eval --param`` does, and the report names it."""
    from wheelleg.baselines.exact import ExactController

    seen = []
    init = ExactController.__init__

    def spy(self, *args, **kwargs):
        seen.append(kwargs.get("twist_integral_leak_s"))
        init(self, *args, **kwargs)

    monkeypatch.setattr(ExactController, "__init__", spy)
    report_path = tmp_path / "run.json"
    rc = main(["deploy", "--controller", "exact", "--interface", "virtual", "--channel", channel(), "--sim",
               "--duration", "0.3", "--param", "twist_integral_leak_s=2.0", "--json", str(report_path)])
    assert rc == 0 and seen.count(2.0) == 1  # --param is checked at the door without a build: one controller ran
    r = json.loads(report_path.read_text())
    assert r["controller"] == "exact" and r["controller_params"] == {"twist_integral_leak_s": 2.0}


def test_onnx_policy_that_does_not_fit_the_bus_is_refused(tmp_path, capsys):
    wide = leveler_onnx(tmp_path / "wide.onnx", width=31)
    rc = main(["deploy", "--controller", f"policy:{wide}", "--sim", "--duration", "0.1", "--channel", channel()])
    assert rc == 2 and "(n, 30)" in capsys.readouterr().err
    narrow = leveler_onnx(tmp_path / "three.onnx", out=3)
    with pytest.raises(PolicyLoadError, match="cylinder speed actions"):
        load_policy(narrow)


def test_onnx_policy_predicts_like_the_graph(tmp_path):
    policy = load_policy(leveler_onnx(tmp_path / "p.onnx"))
    obs = nominal_observation(ROBOT).copy()
    obs[OBS_LAYOUT.slices["pitch"]] = 0.01
    action, _ = policy.predict(obs)
    assert action.shape == (4,) and np.allclose(action, 0.2 * LEG_SIGN_X, atol=1e-6)
    check_controller(policy, ROBOT)


def test_sb3_zip_needs_allow_pickle(tmp_path, capsys):
    zip_path = tmp_path / "model.zip"
    zip_path.write_bytes(b"not even read")
    rc = main(["deploy", "--controller", f"policy:{zip_path}", "--sim", "--duration", "0.1", "--channel", channel()])
    err = capsys.readouterr().err
    assert rc == 2 and "--allow-pickle" in err and "runs code" in err


def test_controller_with_the_wrong_spaces_is_refused():
    class Wrong:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(6), state

    with pytest.raises(ValueError, match="shape"):
        check_controller(Wrong(), ROBOT)

    class Declares:
        observation_space = type("S", (), {"shape": (31,)})()

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(4), state

    with pytest.raises(ValueError, match="observation_space"):
        check_controller(Declares(), ROBOT)


def test_unknown_controller_and_interface_are_usage_errors(capsys):
    assert main(["deploy", "--controller", "magic", "--sim", "--channel", channel()]) == 2
    assert "allowed" in capsys.readouterr().err
    assert main(["sim-robot", "--interface", "nonsense", "--duration", "0.1"]) == 2
    assert "python-can knows" in capsys.readouterr().err


def test_sim_robot_command_publishes_at_the_cycle_times(tmp_path):
    ch = channel()
    dbc = load_dbc()
    with can.Bus(interface="virtual", channel=ch) as tap:
        rc = main(["sim-robot", "--interface", "virtual", "--channel", ch, "--case", "table3-3", "--duration", "0.5",
                   "--json", str(tmp_path / "sim.json")])
        assert rc == 0
        counts: dict[str, int] = {}
        while (msg := tap.recv(timeout=0.0)) is not None:
            name = dbc.message_by_id(msg.arbitration_id).name
            counts[name] = counts.get(name, 0) + 1
    r = json.loads((tmp_path / "sim.json").read_text())
    assert r["vcu_state"] == "DISABLED"  # nobody armed it
    steps = r["steps"]  # control periods simulated in 0.5 s of wall time
    assert 15 <= steps <= 26
    assert set(counts) == set(dbc.messages_from(exclude="PC"))
    for name in dbc.messages_from(exclude="PC"):  # one frame at the start, then one per cycle time
        per_cycle = round(dbc.cycle_time_s(name) / 0.02)
        assert counts[name] == steps // per_cycle + 1, name


def test_deploy_sim_realtime_runs_on_the_wall_clock(tmp_path):
    policy = leveler_onnx(tmp_path / "leveler.onnx")
    rc = main(["deploy", "--controller", f"policy:{policy}", "--sim", "--sim-realtime", "--duration", "0.6",
               "--channel", channel(), "--json", str(tmp_path / "rt.json")])
    r = json.loads((tmp_path / "rt.json").read_text())
    assert r["clock"] == "monotonic" and r["sim_mode"] == "realtime"
    # on a loaded machine a stale frame may legitimately stop the run; it must then be a clean safe stop
    if rc == 0:
        assert r["end_reason"] == "duration" and r["controlled_ticks"] == 30
    else:
        assert rc == 3 and r["safe_stops"][0]["cause"] in ("stale", "vcu_heartbeat_lost", "vcu_disarmed")
    assert "loop_overruns" in r


def test_policy_rate_other_than_the_envs_is_refused(tmp_path, capsys):
    policy = leveler_onnx(tmp_path / "leveler.onnx")
    assert main(["deploy", "--controller", f"policy:{policy}", "--rate", "100", "--sim", "--channel", channel()]) == 2
    assert "--rate 50" in capsys.readouterr().err


@pytest.mark.slow
def test_sb3_zip_with_allow_pickle_and_vecnormalize(tmp_path):
    """Loads torch and SB3 (slow): a PPO saved for the env's spaces, with VecNormalize statistics beside it."""
    import gymnasium as gym
    import pickle
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    class Spaces(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (30,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(30, np.float32), {}

        def step(self, action):
            return np.zeros(30, np.float32), 0.0, False, False, {}

    venv = VecNormalize(DummyVecEnv([Spaces]))
    venv.obs_rms.mean[:] = 1.0
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8, device="cpu")
    model.save(tmp_path / "model.zip")
    with open(tmp_path / "vecnormalize.pkl", "wb") as fh:
        pickle.dump(venv, fh)
    policy = load_policy(tmp_path / "model.zip", allow_pickle=True)
    assert policy.obs_rms is not None
    check_controller(policy, ROBOT)
    rc = main(["deploy", "--controller", f"policy:{tmp_path / 'model.zip'}", "--allow-pickle", "--sim",
               "--duration", "0.2", "--channel", channel(), "--json", str(tmp_path / "r.json")])
    assert rc == 0 and json.loads((tmp_path / "r.json").read_text())["controlled_ticks"] == 10
