"""Hardening of the tools around training and evaluation (issue items 13-22, and the speed bound's cache key):
``tune`` checks its storage and every argument before it makes a study; ``speed-bound`` checks its settings and
outputs before the cache or any computation, and keys its cache on every input; ``dataset`` writes the in-situ
scenarios and refuses a malformed id or root before it makes a folder; ``export`` says a missing or foreign
``--policy`` is that (nothing was unpickled); ``rl-benchmark --merge`` refuses one run held with two values."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest


def _run_cli(argv, capsys):
    from wheelleg.cli import main

    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


def _one_line_usage_error(rc: int, err: str) -> None:
    assert rc == 2, err
    assert "internal error" not in err and len(err.strip().splitlines()) == 1, err


def _tree(path: Path) -> list[str]:
    return sorted(p.relative_to(path).as_posix() for p in path.rglob("*"))


# --------------------------------------------------------------------------------------------------
# tune (items 13, 14)
# --------------------------------------------------------------------------------------------------
def _storage_cases(tmp: Path) -> list[tuple[str, str]]:
    (tmp / "folder").mkdir()
    (tmp / "text.db").write_text("not a database\n")
    (tmp / "text.log").write_text("not a journal\n")
    return [
        (f"sqlite:///{tmp}/missing/x.db", "does not exist"),
        (f"sqlite:///{tmp}/folder", "is a directory"),
        (f"sqlite:///{tmp}/text.db", "is not an SQLite database"),
        ("foo://bar", "unknown database scheme 'foo'; allowed: a journal file"),
        ("journal:", "needs a file path"),
        ("journal:/dev/null", "not a regular file"),
        (f"journal:{tmp}/folder", "is a directory"),
        (f"{tmp}/text.log", "is not an Optuna journal file"),
        ("sqlite://", "in memory"),
        ("sqlite:///:memory:", "in memory"),
        ("postgresql://user:secret@localhost:1/db", "postgresql"),
    ]


def test_tune_refuses_each_bad_storage_in_one_line_and_makes_nothing(tmp_path, capsys):
    """Item 13: a missing folder, a directory, a file that is no database or journal, an unknown scheme, a
    device, ``journal:`` alone: each one line (exit 2), never ``internal error: OperationalError`` or ``[Errno
    21]``; nothing is created, and the password of a URL is not shown."""
    cases = _storage_cases(tmp_path)
    before = _tree(tmp_path)
    for url, says in cases:
        rc, err = _run_cli(["tune", "--storage", url, "--trials", "0"], capsys)
        _one_line_usage_error(rc, err)
        assert says in err and "secret" not in err, (url, err)
    assert _tree(tmp_path) == before
    from wheelleg.train.tune import check_storage

    for url, says in cases:
        with pytest.raises(ValueError, match=says):
            check_storage(url)


def test_tune_checks_every_argument_before_it_touches_the_storage(tmp_path, capsys, monkeypatch):
    """Item 14: ``--show`` never makes a study (a name that is not there, a storage that is not there);
    ``--trials 0`` still checks ``--env`` and ``--hyperparams``; an ``--env-kwargs`` value the env refuses is
    refused before the study exists (no failed trial in the shared study)."""
    import optuna

    from wheelleg.train.tune import make_storage

    monkeypatch.chdir(tmp_path)
    log = tmp_path / "s.log"
    rc, err = _run_cli(["tune", "--storage", str(log), "--trials", "0", "--study-name", "real"], capsys)
    assert rc == 0, err
    studies = lambda: sorted(s.study_name for s in make_storage(str(log)).get_all_studies())  # noqa: E731
    assert studies() == ["real"]
    text = log.read_text()
    bad = [
        (["--show", "--study-name", "typo"], "no study 'typo'"),
        (["--show"], "no study 'ppo-WheelLeg-InSitu-v0'"),
        (["--trials", "0", "--env", "Bad-v0"], "has no entry for 'Bad-v0'"),
        (["--trials", "0", "--hyperparams", "nonsense"], "K=V"),
        (["--trials", "0", "--hyperparams", "foo=1"], "['foo'] not hyper-parameters of ppo"),
        (["--trials", "1", "--env-kwargs", "bogus=1"], "unexpected keyword argument 'bogus'"),
        (["--trials", "1", "--env-kwargs", "duration_s=-1"], "duration_s=-1"),
        (["--trials", "1", "--timesteps", "64", "--eval-freq", "128"], "no evaluation"),
        (["--trials", "0", "--study-name", " "], "--study-name is empty"),
    ]
    for argv, says in bad:
        rc, err = _run_cli(["tune", "--storage", str(log), *argv], capsys)
        _one_line_usage_error(rc, err)
        assert says in err, (argv, err)
    assert log.read_text() == text and studies() == ["real"]  # nothing written: no study, no failed trial
    # a storage that is not there: --show refuses it, and a bad argument leaves it unmade
    for argv in (["--show"], ["--trials", "0", "--env", "Bad-v0"]):
        rc, err = _run_cli(["tune", "--storage", str(tmp_path / "new.log"), *argv], capsys)
        _one_line_usage_error(rc, err)
        rc, err = _run_cli(["tune", "--storage", f"sqlite:///{tmp_path}/new.db", *argv], capsys)
        _one_line_usage_error(rc, err)
    assert not (tmp_path / "new.log").exists() and not (tmp_path / "new.db").exists()
    rc, err = _run_cli(["tune", "--storage", str(log), "--show", "--study-name", "real"], capsys)
    assert rc == 0, err
    assert optuna.load_study(study_name="real", storage=make_storage(str(log))).trials == []


def test_tune_puts_a_fixed_policy_keyword_into_policy_kwargs():
    """A fixed ``log_std_init`` goes where a sampled one goes (policy_kwargs), not to the model's constructor
    (PPO has no such argument); TD3's space holds no ``noise_std`` (wheelleg train takes it from the YAML only)."""
    from optuna.trial import FixedTrial

    from wheelleg.train.tune import SPACES, sample

    params = {k: (spec[1] if spec[0] != "cat" else spec[1][0]) for k, spec in SPACES["ppo"].items()}
    out = sample(FixedTrial(params), "ppo", {"log_std_init": -1.0}, {"net_arch": [64]})
    assert "log_std_init" not in out and out["policy_kwargs"] == {"net_arch": [64], "log_std_init": -1.0}
    assert "noise_std" not in SPACES["td3"]


# --------------------------------------------------------------------------------------------------
# speed-bound (items 15, 16) and its cache key
# --------------------------------------------------------------------------------------------------
def _no_computation(monkeypatch):
    """Make any reference run, cache read or SCP of the speed bound fail loudly (an internal error, exit 1)."""
    from wheelleg.eval import course_bounds as cb

    def boom(*args, **kwargs):
        raise AssertionError("the speed bound was looked up or computed before the arguments were checked")

    for name in ("_scenario_reference", "_load", "_bound_rounds", "episode_bound", "sweep", "frontier",
                 "scenario_bounds"):
        monkeypatch.setattr(cb, name, boom, raising=False)


@pytest.mark.parametrize("argv, says", [
    (["--knot-s", "0"], "knot_s (--knot-s) must be"),
    (["--knot-s", "-1"], "knot_s (--knot-s) must be"),
    (["--knot-s", "nan"], "knot_s (--knot-s) must be"),
    (["--knot-s", "inf"], "knot_s (--knot-s) must be"),
    (["--knot-s", "1e9"], "knot_s (--knot-s) must be"),
    (["--max-iterations", "0"], "max_iterations (--max-iterations) must be an integer from 1"),
    (["--max-iterations", "-3"], "max_iterations (--max-iterations) must be an integer from 1"),
])
def test_speed_bound_settings_are_checked_before_the_cache_is_read(argv, says, capsys, monkeypatch):
    """Item 15 (and 16's first part): ``--knot-s 0`` (-1, nan, inf, 1e9) and ``--max-iterations 0`` returned the
    cached result with exit 0 (recording knot_s 0.02), or with an empty cache reported "infeasible"; now refused,
    before the cache is read or exact's reference run is made."""
    _no_computation(monkeypatch)
    rc, err = _run_cli(["speed-bound", "--scenario", "course-paper", *argv], capsys)
    _one_line_usage_error(rc, err)
    assert says in err


def test_episode_bound_checks_its_settings_first(monkeypatch):
    from wheelleg.eval import course_bounds as cb
    from wheelleg.eval.scenarios import get_scenario

    sc = get_scenario("course-paper")
    for bad, says in (({"knot_s": 0.0}, "knot_s"), ({"knot_s": math.nan}, "knot_s"), ({"max_iterations": 0}, "1 to"),
                      ({"max_iterations": 2.5}, "integer"), ({"tol_deg": -1.0}, "tol_deg"),
                      ({"joint_roll_offset_deg": math.inf}, "joint_roll_offset_deg"), ({"max_rounds": 0}, "max_rounds"),
                      ({"fine_dt_s": 0.0}, "fine_dt_s"), ({"stroke_margin_m": -0.01}, "stroke_margin_m")):
        monkeypatch.setattr(cb, "_scenario_reference", lambda *a: pytest.fail("looked up before the check"),
                            raising=False)
        monkeypatch.setattr(cb, "_load", lambda *a: pytest.fail("looked up before the check"))
        with pytest.raises(ValueError, match=says):
            cb.episode_bound(sc, sc.episodes[0], **bad)


def test_speed_bound_outputs_are_checked_before_the_computation(tmp_path, capsys, monkeypatch):
    """Item 16: ``--json DIR`` and ``--sweep --plot x.txt`` failed only after the computation (17 s, or minutes
    on a miss); now refused first. ``--plot`` without ``--sweep`` or ``--frontier`` is refused (it drew nothing)."""
    _no_computation(monkeypatch)
    blocked = tmp_path / "file"
    blocked.write_text("")
    for argv, says in (
        (["--json", str(tmp_path)], "is a directory"),
        (["--json", str(blocked / "x.json")], "is a file, not a directory"),
        (["--sweep", "--plot", str(tmp_path / "x.txt")], "suffix '.txt'"),
        (["--frontier", "--plot", str(tmp_path / "x.txt")], "suffix '.txt'"),
        (["--sweep", "--plot", str(tmp_path)], "allowed: .png"),
        (["--plot", str(tmp_path / "x.png")], "--plot draws the --sweep or the --frontier"),
        (["--frontier", "nan"], "finite numbers"),
    ):
        rc, err = _run_cli(["speed-bound", "--scenario", "course-paper", *argv], capsys)
        _one_line_usage_error(rc, err)
        assert says in err, (argv, err)


def _fake_env(geometry, terrain=None):
    u = SimpleNamespace(terrain=terrain, geometry=geometry, speed_m_s=0.5, max_episode_s=10.0, dt=0.02,
                        robot=SimpleNamespace(cylinder_speed_limit_m_s=geometry.cylinder_speed_limit_m_s))
    return SimpleNamespace(unwrapped=u)


def _fake_reference(n=200, dx=0.0, dL=0.0):
    t = np.arange(n) * 0.02
    pos = np.stack([0.5 * t + dx, 0.01 * np.sin(t), np.zeros(n)], axis=1)
    return SimpleNamespace(time_s=t, body_position_m=pos, yaw_rad=0.001 * t,
                           cylinder_length_m=np.full((n, 4), 0.472 + dL))


def test_the_cache_key_is_every_input_and_nothing_else():
    """The key once left out the reference path (a change to exact kept a stale bound) and hashed
    ``vars(geometry)``, which holds the cached arrays once read (the key depended on what had been read). Now:
    the geometry's declared fields, exact's run (rounded far below any real change, far above floating-point
    noise), the problem settings in the run key, the accuracy settings and path rounds in the second part."""
    from wheelleg.eval.course_bounds import cache_key, settings_key
    from wheelleg_env.geometry import RobotGeometry

    g = RobotGeometry()
    env, ref = _fake_env(g), _fake_reference()
    k0 = cache_key(env, ref)
    before = len(vars(g))
    _ = g.leg_origins_m, g.arm_axis_sign, g.body_corners_underside_m  # cached properties land in vars()
    assert len(vars(g)) > before and cache_key(env, ref) == k0
    assert cache_key(_fake_env(RobotGeometry()), ref) == k0
    assert cache_key(env, _fake_reference(dx=1e-13)) == k0  # floating-point noise
    assert cache_key(env, _fake_reference(dx=1e-3)) != k0  # exact drove another path
    assert cache_key(env, _fake_reference(dL=1e-3)) != k0  # or with other lengths (the SCP's start)
    assert cache_key(env, _fake_reference(n=199)) != k0
    assert cache_key(_fake_env(g.replace(cylinder_speed_limit_m_s=0.045)), ref) != k0
    assert cache_key(env, ref, {"joint_roll_offset_deg": 1.0}) != k0
    assert cache_key(env, ref, {"joint_roll_offset_deg": 0.0}) == k0  # the default given is the default
    s0 = settings_key({})
    assert settings_key({"knot_s": 0.02}) == s0 and settings_key({"knot_s": 0.05}) != s0
    assert settings_key({}, max_rounds=1) != s0 and settings_key({"max_iterations": 12}) != s0


def test_a_cached_bound_answers_only_the_settings_it_was_computed_with(tmp_path, monkeypatch):
    """Item 15's cache: a converged result was returned for any settings asked for (``--knot-s 0.05`` got the
    knot_s 0.02 result). Now each setting is in the key; without settings the run's cached result is used."""
    import functools

    from wheelleg.bounds import speed_stroke as sb
    from wheelleg.eval.course_bounds import converged, episode_bound
    from wheelleg.eval.scenarios import EpisodeSpec, Scenario
    from wheelleg_env.terrain import from_array

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "cache"))
    calls = []
    inner = sb.speed_bound

    @functools.wraps(inner)
    def counted(*args, **kwargs):
        calls.append((kwargs.get("knot_s"), kwargs.get("joint_roll_offset_deg")))
        return inner(*args, **kwargs)

    monkeypatch.setattr(sb, "speed_bound", counted)
    from wheelleg_env.terrain import DEFAULT_CELL_SIZE_M as cell

    xs = np.arange(-4.0, 9.0, cell)  # flat, a 10 deg ramp from 2.5 m to 3.5 m, flat (test_speed_bound's)
    ys = np.arange(-3 * cell * 7 / 2, 3 * cell * 7 / 2 + 1e-9, cell)
    h = np.tile(math.tan(math.radians(10.0)) * np.clip(xs - 2.5, 0.0, 1.0), (len(ys), 1))
    terrain = from_array(h, cell, (xs[0], ys[0]), name="ramp", start_x_m=0.0, end_x_m=5.0)
    sc = Scenario("key-ramp", "course", "WheelLeg-Course-v0", {"terrain": terrain, "max_episode_s": 4.0},
                  (EpisodeSpec("ramp", reset_seed=0),), "a short ramp")
    ep = sc.episodes[0]
    first = episode_bound(sc, ep, max_rounds=1)
    assert converged(first.summary), first.summary["message"]
    coarse = episode_bound(sc, ep, knot_s=0.1, max_rounds=1)  # other settings: computed, not the converged one
    assert len(calls) == 2 and coarse.summary["settings"]["knot_s"] == 0.1 and coarse.key != first.key
    assert coarse.key.split("-")[0] == first.key.split("-")[0]  # the same run, other accuracy settings
    assert episode_bound(sc, ep, knot_s=0.1, max_rounds=1).summary == coarse.summary and len(calls) == 2
    assert episode_bound(sc, ep, max_rounds=1).summary == first.summary and len(calls) == 2
    offset = episode_bound(sc, ep, max_rounds=1, joint_roll_offset_deg=0.5)  # another question: another run key
    assert len(calls) == 3 and offset.key.split("-")[0] != first.key.split("-")[0]


#: The committed bounds (data/speed_bound/), re-keyed from cache speed-bound/3, and the values they hold.
COMMITTED = {
    "course-paper": ("32be7130589578f518930fc3-e21332b7a11b", "5a63b0dd52ce0a63e1fa2d4c", 2.999163829595499),
    "course-diagonal": ("e5bb258de5de038907a54ab8-7972444bf00c", "0de2004903811ac507f1678c", 1.6859615833261659),
}


def test_the_committed_bounds_are_found_under_their_new_keys(tmp_path, monkeypatch):
    """The benchmark's committed bounds, re-keyed (not recomputed): asked for without settings, each course's is
    read back with its values as they were, under the key of the settings it records (knots, iterations, two
    path rounds) and exact's run of today; the diagonal's frontier under the same key."""
    from wheelleg.eval import course_bounds as cb
    from wheelleg.eval.scenarios import get_scenario

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "empty"))
    monkeypatch.setattr(cb, "_bound_rounds", lambda *a, **k: pytest.fail("recomputed a committed bound"))
    for name, (key, old_key, pitch) in COMMITTED.items():
        sc = get_scenario(name)
        b = cb.default_bounds().speed(sc, sc.episodes[0])
        assert b.key == key and (cb.COMMITTED_CACHE_DIR / f"{key}.json").is_file()
        assert b.summary["max_abs_pitch_deg"] == pitch
        settings = dict(b.summary["settings"])
        assert cb.bound_key(sc, sc.episodes[0], max_rounds=2, **settings) == key
        data = json.loads((cb.COMMITTED_CACHE_DIR / f"{key}.json").read_text())
        assert data["version"] == cb.CACHE_VERSION and data["rekeyed_from"] == f"speed-bound/3 {old_key}"
    assert len(cb.load_frontier(COMMITTED["course-diagonal"][0])) == 7
    assert sorted(p.name for p in cb.COMMITTED_CACHE_DIR.glob("*.json")) == sorted(
        [f"{k}.json" for k, _, _ in COMMITTED.values()] + [f"frontier-{COMMITTED['course-diagonal'][0]}.json"])


@pytest.mark.slow
def test_a_committed_bound_recomputes_to_what_its_file_holds(tmp_path, monkeypatch):
    """The cheapest committed bound (the paper course: one path round, ~3 min of SCP here) computed again with
    the settings its file records lands on its key and on its values (measured when re-keyed: max |pitch| 2e-11
    deg apart, the rest within 1e-4 deg, the plan's lengths within 0.06 mm)."""
    from wheelleg.eval import course_bounds as cb
    from wheelleg.eval.scenarios import get_scenario

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "empty"))
    key = COMMITTED["course-paper"][0]
    committed = cb.EpisodeBound.from_json(json.loads((cb.COMMITTED_CACHE_DIR / f"{key}.json").read_text()))
    sc = get_scenario("course-paper")
    b = cb.episode_bound(sc, sc.episodes[0], use_cache=False, max_rounds=2, **committed.summary["settings"])
    assert b.key == key
    s, c = b.summary, committed.summary
    assert s["feasible"] and s["converged"] and s["achieved"] and s["path_rounds"] == c["path_rounds"]
    for k in ("max_abs_pitch_deg", "max_abs_roll_deg", "plan_max_abs_pitch_deg", "plan_max_abs_roll_deg",
              "rms_pitch_deg", "rms_roll_deg"):
        assert s[k] == pytest.approx(c[k], abs=1e-3), k
    for k in ("replay_max_abs_pitch_deg", "replay_max_abs_roll_deg"):
        assert s[k] == pytest.approx(c[k], abs=1e-2), k
    assert np.abs(b.lengths_m - committed.lengths_m).max() < 5e-4


# --------------------------------------------------------------------------------------------------
# dataset (items 17-20)
# --------------------------------------------------------------------------------------------------
def test_a_dataset_of_the_in_situ_table3_scenario_is_written_and_read_back(tmp_path, monkeypatch):
    """Item 17: the in-situ env's info holds its case name (a string), which failed every in-situ dataset
    ("could not convert string to float: 'table3-1'"); strings are left out (the case is the episode's reset
    option)."""
    import minari

    from wheelleg.eval.dataset import write_dataset

    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    ds = write_dataset("pid", "insitu-table3", episodes=2, root=tmp_path, max_episode_s=0.2)
    assert ds.total_episodes == 2
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    loaded = minari.load_dataset("wheelleg/insitu-table3/pid-v0")
    episodes = list(loaded.iterate_episodes())
    assert len(episodes) == 2 and "case" not in episodes[0].infos and "termination" not in episodes[0].infos
    assert episodes[0].infos["start_attitude_deg"].shape[1] == 2


def test_a_malformed_dataset_id_or_root_is_refused_before_any_folder_is_made(tmp_path, monkeypatch, capsys):
    """Items 18-20: a one-letter namespace failed with Minari's words and left ``R/a/h-v0/data``, which broke
    every later call on that root; ``../../escape/x-v0`` made a folder outside the root before it was refused;
    a root that is a file said "[Errno 17] File exists". Now: the rule in the message, nothing made, and a
    leftover of the old code no longer breaks the root."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    (tmp_path / "sub").mkdir()
    (tmp_path / "file").write_text("")
    base = ["dataset", "--controller", "pid", "--scenario", "field-suite", "--episodes", "1", "--max-episode-s", "0.2"]
    for argv, says in (
        (["--root", "R", "--dataset-id", "a/h-v0"], "NAMESPACE (optional) of at least two characters"),
        (["--root", "sub/R2", "--dataset-id", "../../escape/x-v0"], "is malformed"),
        (["--root", "R", "--dataset-id", "wheelleg//x-v0"], "--dataset-id"),
        (["--root", "R", "--dataset-id", "name with space-v0"], "is malformed"),
        (["--root", "file"], "--root 'file' is a file, not a directory"),
        (["--root", "file/R"], "is a file, not a directory"),
    ):
        rc, err = _run_cli([*base, *argv], capsys)
        _one_line_usage_error(rc, err)
        assert says in err, (argv, err)
    assert _tree(tmp_path) == ["file", "sub"]  # no R, no R/a/h-v0/data, no escape
    (tmp_path / "R" / "a" / "h-v0" / "data").mkdir(parents=True)  # what the old code left behind
    rc, err = _run_cli([*base, "--root", "R"], capsys)
    assert rc == 0, err
    rc, err = _run_cli([*base, "--root", "R"], capsys)  # the same id again: refused, kept
    _one_line_usage_error(rc, err)
    assert "exists" in err and "--overwrite" in err


# --------------------------------------------------------------------------------------------------
# export (item 21)
# --------------------------------------------------------------------------------------------------
def test_export_says_a_missing_or_foreign_policy_is_that_and_that_nothing_ran(tmp_path, capsys):
    """Item 21: ``export --allow-pickle --policy missing.zip`` (or a .py, an .onnx) said "it was unpickled ...
    code HAS ALREADY RUN", which was false, and never said the file was missing."""
    (tmp_path / "p.py").write_text("print('hello')\n")
    (tmp_path / "p.onnx").write_bytes(b"\x08\x07")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("readme.txt", "not a model")
    (tmp_path / "folder").mkdir()
    for policy, says in (("missing.zip", "no such file"), ("p.py", "not a zip archive"), ("p.onnx", "an ONNX file"),
                         ("other.zip", "not an SB3 model"), ("folder", "is a directory")):
        rc, err = _run_cli(["export", "--allow-pickle", "--policy", str(tmp_path / policy), "--onnx",
                            str(tmp_path / "out.onnx")], capsys)
        _one_line_usage_error(rc, err)
        assert says in err and "nothing was loaded" in err and "HAS ALREADY RUN" not in err, err
    assert not (tmp_path / "out.onnx").exists()


# --------------------------------------------------------------------------------------------------
# rl-benchmark --merge (item 22)
# --------------------------------------------------------------------------------------------------
def _results(tmp: Path, name: str, runs: list[dict]) -> str:
    path = tmp / name
    path.write_text(json.dumps({"schema_version": 1, "created": "2026-12-25T00:00:00Z", "config": {}, "runs": runs,
                                "aggregates": {}}))
    return str(path)


def _run(seed: int, value: float) -> dict:
    return {"algo": "ppo", "env_id": "WheelLeg-InSitu-v0", "seed": seed, "imitation": None, "env_steps": 256,
            "wall_time_s": 10.0, "steps_per_s": 25.6, "run_dir": f"runs/seed-{seed}",
            "final": {"insitu-table3": {"episodes_count": 5, "final_abs_pitch_max_deg": value}}}


def test_merge_refuses_one_run_held_with_two_values(tmp_path):
    """Item 22: two files that held the same run with different values silently kept the first, so the report
    depended on the order of the files; now refused, naming the run and both files. A copy (the same values,
    one file's marked ``merged_from`` or its run folder moved) is no conflict."""
    from wheelleg.train.rl_benchmark import merged_runs

    a = _results(tmp_path, "a.json", [_run(0, 1.0), _run(1, 2.0)])
    b = _results(tmp_path, "b.json", [_run(1, 2.5)])
    for order in ((a, b), (b, a)):
        with pytest.raises(ValueError, match=r"ppo WheelLeg-InSitu-v0 seed 1 is in .* with different values"):
            merged_runs(order)
    copy = _results(tmp_path, "copy.json", [{**_run(1, 2.0), "merged_from": "elsewhere/results.json",
                                             "run_dir": "/elsewhere/runs/seed-1"}])
    merged = merged_runs([a, copy])
    assert sorted(merged) == [("ppo", "WheelLeg-InSitu-v0", 0), ("ppo", "WheelLeg-InSitu-v0", 1)]
    assert merged_runs([copy, a])[("ppo", "WheelLeg-InSitu-v0", 1)]["final"] == _run(1, 2.0)["final"]
    twice = _results(tmp_path, "twice.json", [_run(3, 1.0), _run(3, 1.5)])
    with pytest.raises(ValueError, match="seed 3"):
        merged_runs([twice])
