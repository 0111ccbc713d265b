"""Closed-loop choice among an imitation run's final fits (wheelleg.train.selection, ``--imitation-select-on``)."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg.learned.policy import load_policy
from wheelleg.eval.scenarios import get_scenario
from wheelleg.train.selection import FIGURES, VALIDATION_HILLS_SEEDS, Selection, check_scenarios, misses, score, validation_scenario
from wheelleg.cli import main


def _figs(pitch=1.0, roll=0.5, rms_pitch=0.2, rms_roll=0.1, failed=False):
    return dict(zip(FIGURES, (pitch, roll, rms_pitch, rms_roll)), failed=failed)


def test_score_is_the_mean_log_ratio_with_the_reference_floored():
    ref = {"course-paper": _figs(roll=0.01, rms_roll=0.001)}
    assert score(ref, ref, floor_deg=1e-6) == pytest.approx(0.0) and misses(ref, ref) == 0
    cand = {"course-paper": _figs(pitch=2.0, roll=0.1, rms_pitch=0.2, rms_roll=0.05)}
    # the two roll figures divide by the 0.05 floor, not by the reference's hundredths
    expected = (math.log(2.0) + math.log(0.1 / 0.05) + 0.0 + math.log(0.05 / 0.05)) / 4
    assert score(cand, ref) == pytest.approx(expected)
    assert misses(cand, ref) == 2  # the max pitch and the max roll (0.1 > the 0.05 floor); not the RMS roll, 0.05
    assert misses({"course-paper": _figs(failed=True)}, ref) is None
    assert score({"course-paper": _figs(failed=True)}, ref) == math.inf
    assert score({"course-paper": _figs(pitch=float("nan"))}, ref) == math.inf
    with pytest.raises(ValueError, match="different scenarios"):
        score({"course-diagonal": _figs()}, ref)
    with pytest.raises(ValueError, match="floor_deg must be a finite number > 0"):
        score(ref, ref, floor_deg=0.0)


def test_the_best_candidate_is_the_lowest_finite_score():
    ref = {"hills-train": _figs()}
    # fit 3 has the lowest mean log ratio, but it is above the reference's roll where fit 1 is above nothing
    results = iter([_figs(pitch=2.0), _figs(pitch=0.5), _figs(pitch=0.1, failed=True), _figs(pitch=0.1, roll=1.0)])

    class Result:
        def __init__(self, figs):
            self.summary = {**figs, "tip_over": figs["failed"], "body_strike": False}

    def fake_evaluate(controller, scenario, **_):
        assert scenario.name == "hills-train"
        return Result(ref["hills-train"] if controller == "exact" else next(results))

    sel = Selection(("hills-train",), evaluate=fake_evaluate)
    for j in range(4):
        sel.add(j, f"policy:fit-{j}.onnx")
    assert [c["misses"] for c in sel.candidates] == [1, 0, None, 1]
    assert sel.candidates[3]["score"] < sel.candidates[1]["score"] < sel.candidates[0]["score"]
    assert sel.best() == 1
    record = sel.to_dict()
    assert record["kept"] == 1 and record["candidates"][2]["score"] is None
    json.dumps(record, allow_nan=False)  # a failed candidate's infinite score is JSON's null
    failed = Selection(("hills-train",), evaluate=lambda c, s, **_: Result(_figs(failed=c != "exact")))
    failed.add(0, "policy:x.onnx")
    with pytest.raises(ValueError, match="every one failed"):
        failed.best()
    assert failed.to_dict()["kept"] is None


def test_validation_scenarios_are_training_terrains_and_bad_names_are_refused():
    hills = validation_scenario("hills-train")
    seeds = [ep.env_kwargs["terrain_kwargs"]["seed"] for ep in hills.episodes]
    assert seeds == list(VALIDATION_HILLS_SEEDS) and max(seeds) < 1000  # training's hills, not the evaluation's
    assert validation_scenario("course-paper").episodes == get_scenario("course-paper").episodes
    with pytest.raises(ValueError, match="unknown validation scenario 'hills'; allowed: course-paper"):
        check_scenarios(["hills"])
    with pytest.raises(ValueError, match="named twice"):
        check_scenarios(["course-paper", "course-paper"])
    with pytest.raises(ValueError, match="at least one validation scenario"):
        Selection(())


def test_hills_scenario_keeps_the_evaluation_seeds():
    sc = get_scenario("hills", episodes=3, seed=2)
    assert [ep.name for ep in sc.episodes] == ["seed-1002", "seed-1003", "seed-1004"]
    assert [ep.reset_seed for ep in sc.episodes] == [2, 3, 4]
    assert sc.description == "random hills, terrain seeds 1002..1004, at 2 km/h"


def _train(root, *extra):
    return main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
                 "--timesteps", "0", "--seed", "3", "--run-dir", str(root), "--no-progress",
                 "--env-kwargs", "duration_s=1.0", "--imitate", "exact", "--imitation-rounds", "1",
                 "--imitation-steps", "200", "--imitation-fit-steps", "50", "--imitation-final-fit-steps", "100",
                 "--obs-history", "0.2", *extra, "--hyperparams", "n_steps=64", "batch_size=64"])


def test_training_keeps_the_final_fit_with_the_best_closed_loop_score(tmp_path):
    rc = _train(tmp_path, "--imitation-final-fits", "3", "--imitation-select-on", "course-paper", "course-diagonal",
                "--imitation-select-max-episode-s", "3")
    assert rc == 0
    (run_dir,) = tmp_path.iterdir()
    sel = json.loads((run_dir / "imitation.json").read_text())["selection"]
    scores = [c["score"] for c in sel["candidates"]]
    assert [c["fit"] for c in sel["candidates"]] == [0, 1, 2] and all(np.isfinite(scores))
    ranks = [(c["misses"], c["score"]) for c in sel["candidates"]]
    assert sel["kept"] == ranks.index(min(ranks)) and sel["reference"] == "exact"
    assert sel["reference_figures"]["course-paper"]["max_abs_pitch_deg"] > 0
    for j in range(3):
        saved = json.loads((run_dir / "candidates" / f"fit-{j}" / "selection.json").read_text())
        assert saved["score"] == pytest.approx(scores[j])
    env = gym.make("WheelLeg-InSitu-v0", duration_s=1.0)
    obs, _ = env.reset(seed=1)
    model = load_policy(run_dir / "model.zip", allow_pickle=True).predict(obs, deterministic=True)[0]
    acts = [load_policy(run_dir / "candidates" / f"fit-{j}" / "model.zip", allow_pickle=True)
            .predict(obs, deterministic=True)[0] for j in range(3)]
    np.testing.assert_allclose(model, acts[sel["kept"]], atol=1e-6)  # the run's model is the kept candidate


def test_when_every_fit_fails_validation_the_model_is_fit_0_and_the_record_says_so(tmp_path, monkeypatch, capsys):
    import wheelleg.eval.runner

    class Result:
        def __init__(self, failed):
            self.summary = {**_figs(), "tip_over": failed, "body_strike": False}

    monkeypatch.setattr(wheelleg.eval.runner, "evaluate", lambda controller, scenario, **_: Result(controller != "exact"))
    assert _train(tmp_path, "--imitation-final-fits", "2", "--imitation-select-on", "course-paper") == 0
    assert "every one of the 2 final fits failed a validation scenario" in capsys.readouterr().out
    (run_dir,) = tmp_path.iterdir()
    sel = json.loads((run_dir / "imitation.json").read_text())["selection"]
    assert sel["kept"] is None and [c["misses"] for c in sel["candidates"]] == [None, None]
    env = gym.make("WheelLeg-InSitu-v0", duration_s=1.0)
    obs, _ = env.reset(seed=1)
    model, fit0 = (load_policy(p, allow_pickle=True).predict(obs, deterministic=True)[0]
                   for p in (run_dir / "model.zip", run_dir / "candidates" / "fit-0" / "model.zip"))
    np.testing.assert_allclose(model, fit0, atol=1e-6)


@pytest.mark.parametrize("extra, message", [
    (("--imitation-select-on", "course-paper"), "needs final_fits >= 2; got 1"),
    (("--imitation-final-fits", "2", "--imitation-select-on", "hills"), "unknown validation scenario 'hills'"),
    (("--imitation-final-fits", "2", "--imitation-select-on", "course-paper", "--imitation-select-reference",
      "nope"), "nope"),
])
def test_a_bad_selection_is_refused_before_the_rollouts(tmp_path, capsys, extra, message):
    assert _train(tmp_path, *extra) == 2
    out = capsys.readouterr()
    assert message in out.err and "imitation round" not in out.out  # refused before any rollout
