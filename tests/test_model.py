"""The MuJoCo robot: generated from the geometry, healthy under random commands, and true to the paper."""

import mujoco
import numpy as np
import pytest

from wheelleg_env import model as M
from wheelleg_env.geometry import GEOMETRY as G
from wheelleg_env.geometry import GRAVITY_M_S2, RobotGeometry
from wheelleg.eval.verify import TARGETS, verify_model


def test_asset_files_are_the_generator_output():
    assert (M.ASSET_DIR / "robot.xml").read_text() == M.robot_xml(G)
    assert (M.ASSET_DIR / "scene.xml").read_text() == M.scene_xml(G)


def test_model_mass_and_names_come_from_the_geometry():
    m = M.build_model()
    assert float(m.body_subtreemass[1]) == pytest.approx(G.total_mass_kg, abs=1e-9)
    idx = M.RobotIndex(m)
    np.testing.assert_allclose(m.actuator_ctrlrange[idx.act_cylinder], [[-0.03, 0.03]] * 4)
    np.testing.assert_allclose(m.actuator_actrange[idx.act_cylinder], [[0.422, 0.572]] * 4)
    g2 = G.replace(cylinder_speed_limit_m_s=0.05)
    m2 = M.build_model(g2)
    np.testing.assert_allclose(m2.actuator_ctrlrange[idx.act_cylinder], [[-0.05, 0.05]] * 4)


def test_asset_readme_lists_every_dimension():
    text = (M.ASSET_DIR / "README.md").read_text()
    for name in G.sources():
        assert f"`{name}`" in text, name


def test_unknown_geometry_field_is_rejected():
    with pytest.raises(ValueError, match="unknown geometry field"):
        G.replace(wheel_radius=0.3)


def _assert_healthy(data):
    assert all(w.number == 0 for w in data.warning), [(i, w.number) for i, w in enumerate(data.warning) if w.number]
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))


@pytest.mark.parametrize("ends", ["random", "short", "long"])
def test_one_second_of_pseudo_random_commands_without_warnings(ends):
    m = M.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    idx = M.RobotIndex(m)
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange.T
    for step in range(int(1.0 / m.opt.timestep)):
        if step % 10 == 0:
            d.ctrl[:] = rng.uniform(lo, hi)
            if ends == "short":
                d.ctrl[idx.act_cylinder] = -0.03  # driven into the short stop
            elif ends == "long":
                d.ctrl[idx.act_cylinder] = 0.03
        if ends != "random" and step == 0:
            d.act[idx.act_cylinder_state] = G.cylinder_min_m if ends == "short" else G.cylinder_max_m
        mujoco.mj_step(m, d)
    _assert_healthy(d)
    L = d.sensordata[idx.cyl_len_idx]
    assert np.all(L > G.cylinder_min_m - 2e-3) and np.all(L < G.cylinder_max_m + 2e-3)


def test_standing_wheel_loads_sum_to_weight():
    m = M.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    idx = M.RobotIndex(m)
    mujoco.mj_step(m, d, nstep=1000)  # 2 s, wheels held by their servos
    from wheelleg_env.sensors import read_mujoco

    loads = read_mujoco(d, idx).wheel_force_n
    assert loads.sum() == pytest.approx(G.total_mass_kg * GRAVITY_M_S2, rel=0.02)
    assert np.all(loads > 0)


def test_parallelogram_keeps_the_fork_vertical():
    m = M.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    idx = M.RobotIndex(m)
    d.ctrl[idx.act_cylinder] = [0.03, -0.03, 0.03, -0.03]
    mujoco.mj_step(m, d, nstep=1000)
    mujoco.mj_forward(m, d)
    body_z = d.xmat[idx.base_body].reshape(3, 3)[:, 2]
    tilt = [np.degrees(np.arccos(np.clip(d.sensordata[s] @ body_z, -1, 1))) for s in idx.fork_zaxis]
    assert max(tilt) < 0.1


@pytest.fixture(scope="module")
def verification():
    return verify_model()


#: The paper's Table 2, typed here (not imported from the code under test): cylinder extension (mm) -> ground
#: clearance (mm), body level on flat ground.
PAPER_TABLE2_MM = {0.0: 24.6, 30.0: 134.7, 60.0: 244.3, 90.0: 354.1, 120.0: 464.3, 150.0: 574.3}
#: The paper's targets for the model (section 2.4 and Table 2), typed here.
PAPER_TARGETS = {"table2_tol_mm": 3.0, "mean_deg": 0.02, "std_deg": 0.05, "max_deg": 0.10}


def test_verify_model_holds_the_papers_targets_and_numbers():
    assert TARGETS == PAPER_TARGETS


def test_table2_in_simulation(verification):
    rows = verification["table2"]
    assert {r["extension_mm"]: r["paper_mm"] for r in rows} == PAPER_TABLE2_MM
    for row in rows:
        err = row["sim_mm"] - row["paper_mm"]
        assert abs(err) <= PAPER_TARGETS["table2_tol_mm"], row  # the paper's tolerance
        # regression bound: the README's claim, 1.0 mm (measured -0.80 .. -0.99 mm: the simulated robot sits
        # systematically below the paper's means, by 0.9 mm on average)
        assert abs(err) <= 1.0, row
        assert abs(row["model_mm"] - row["paper_mm"]) <= 0.1, row


def test_validation_manoeuvre_meets_targets(verification):
    v = verification["validation"]
    # the paper's targets
    assert abs(v["roll_err_mean_deg"]) <= 0.02 and abs(v["pitch_err_mean_deg"]) <= 0.02
    assert v["roll_err_std_deg"] <= 0.05 and v["pitch_err_std_deg"] <= 0.05
    assert v["max_abs_err_deg"] <= 0.10
    # regression bounds near what the code gives (measured: roll -0.00014 +- 0.00053, pitch -0.00001 +- 0.00041,
    # max 0.0062 deg, the README's figures): about 2x, so a 10x regression fails while the paper's targets pass
    assert abs(v["roll_err_mean_deg"]) <= 5e-4 and abs(v["pitch_err_mean_deg"]) <= 5e-4
    assert v["roll_err_std_deg"] <= 1.1e-3 and v["pitch_err_std_deg"] <= 1.1e-3
    assert v["max_abs_err_deg"] <= 0.0125
    assert v["samples"] == 750  # 15 s sampled every 20 ms


def test_verify_json_keys(verification):
    assert set(verification) >= {"table2", "validation", "pz_range_mm", "length_range_mm"}
    assert set(verification["table2"][0]) >= {"extension_mm", "paper_mm", "sim_mm", "model_mm"}
    assert set(verification["validation"]) >= {"roll_err_mean_deg", "roll_err_std_deg", "pitch_err_mean_deg",
                                               "pitch_err_std_deg", "max_abs_err_deg"}
    assert verification["pass"] is True


def test_a_different_geometry_changes_the_model():
    g = RobotGeometry().replace(wheel_radius_m=0.25)
    m = M.build_model(g)
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "rf_tyre")
    assert m.geom_size[gid, 0] == pytest.approx(0.25)


def test_asset_readme_table_is_generated_from_the_geometry():
    text = (M.ASSET_DIR / "README.md").read_text()
    assert M.dimension_table(G) in text
