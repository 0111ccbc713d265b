"""``wheelleg attribute``: which observation fields drive a learned policy (eval/attribution.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wheelleg.eval.attribution import input_names, jacobians, shares
from wheelleg_env.sensors import OBS_LAYOUT

ROOT = Path(__file__).resolve().parents[1]
ROLL = OBS_LAYOUT.slices["roll"].start
PITCH = OBS_LAYOUT.slices["pitch"].start
FORCE = OBS_LAYOUT.slices["wheel_force"]


class Linear:
    """A stand-in policy: ``clip(x @ W)``, 30 inputs, no filters."""

    filter_spec = None
    input_size = OBS_LAYOUT.size

    def __init__(self, w: np.ndarray):
        self.w = w

    def model_action(self, features: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(features) @ self.w, -1.0, 1.0)


def _states(n: int = 40) -> np.ndarray:
    return np.random.default_rng(0).normal(scale=0.01, size=(n, OBS_LAYOUT.size))


def test_the_jacobian_of_a_linear_policy_is_its_matrix():
    w = np.random.default_rng(1).normal(size=(OBS_LAYOUT.size, 4))
    x = _states(3)
    jac = jacobians(Linear(w), x, np.full(OBS_LAYOUT.size, 1e-6))
    assert jac.shape == (3, 4, OBS_LAYOUT.size)
    assert np.allclose(jac, w.T[None], atol=1e-6)


def test_shares_name_what_drives_the_output_and_its_antisymmetric_part():
    w = np.zeros((OBS_LAYOUT.size, 4))
    w[ROLL] = [1.0, -1.0, -1.0, 1.0]  # a roll answer (legs rf, lf, lr, rr): left-right antisymmetric
    w[PITCH] = [1.0, 1.0, -1.0, -1.0]  # a pitch answer: symmetric
    w[FORCE.start] = [0.0, 0.0, 0.0, 3e-3]  # a one-sided load answer: half of it antisymmetric
    x = _states()
    x[:, FORCE] = np.random.default_rng(2).normal(scale=30.0, size=(len(x), 4))
    every = shares(Linear(w), x, "all")
    assert sum(every["by_field"].values()) == pytest.approx(1.0)
    assert set(k for k, v in every["by_field"].items() if v > 1e-9) == {"roll", "pitch", "wheel_force"}
    anti = shares(Linear(w), x, "antisymmetric")
    # a symmetric input has no antisymmetric part: pitch drives none of the roll and twist
    assert anti["by_field"]["pitch"] == 0.0 and anti["by_field"]["roll"] > 0.0
    assert anti["by_field"]["wheel_force"] > anti["by_field"]["roll"]  # ~17 N x 3e-3 against ~0.008 rad x 4
    w[FORCE.start] = 0.0
    w[ROLL] = 0.0
    assert all(v == 0.0 for v in shares(Linear(w), x, "antisymmetric")["by_field"].values())  # nothing moves it
    with pytest.raises(ValueError, match="part must be one of"):
        shares(Linear(w), x, "twist")


def test_the_committed_preview_policy_rolls_the_paper_course_on_its_wheel_loads(tmp_path):
    """The shipped command on the committed preview student: its roll and twist on the level-across paper course
    come from the wheel-load inputs (model card, 'Why it rolls the paper course')."""
    out = tmp_path / "a.json"
    run = subprocess.run(
        [sys.executable, "-m", "wheelleg", "attribute", "--controller",
         "policy:policies/ppo-dagger-mpc-preview/model.onnx", "--scenario", "course-paper", "--part",
         "antisymmetric", "--max-episode-s", "6", "--stride", "10", "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stderr
    a = json.loads(out.read_text())
    assert a["states"] == 30 and sum(a["by_field"].values()) == pytest.approx(1.0)
    assert max(a["by_field"], key=a["by_field"].get) == "wheel_force"
    assert a["by_field"]["pitch"] == 0.0
    names = input_names_of_committed()
    assert names[0] == "roll" and "wheel_force@0.2s" in a["by_input"] and "terrain_preview" in a["by_input"]
    bad = subprocess.run([sys.executable, "-m", "wheelleg", "attribute", "--controller", "exact"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "needs a learned policy, policy:PATH" in bad.stderr


def input_names_of_committed() -> list[str]:
    from wheelleg.learned.policy import load_policy

    return input_names(load_policy(ROOT / "policies/ppo-dagger-mpc-preview/model.onnx"))[1]
