"""One controller specification (``wheelleg.learned.predictor.ControllerSpec``), the registry ``wheelleg list``
prints, and parameters checked at the door by kind and range."""

from __future__ import annotations

import json
import math

import pytest

from wheelleg.baselines.base import COMMON_PARAMS, PARAM_MAGNITUDE_MAX, check_params, param_fields
from wheelleg.cli import main
from wheelleg.learned import predictor
from wheelleg.learned.predictor import ControllerSpec

COMMITTED = ("ppo-dagger-exact", "ppo-dagger-exact-realistic", "ppo-dagger-mpc-preview", "ppo-residual-mpc-preview")


def test_a_committed_policy_resolves_by_name_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec = ControllerSpec.parse("policy:ppo-dagger-exact")
    assert spec.kind == "policy" and spec.label == "policy:ppo-dagger-exact"
    assert spec.path == predictor.committed_policies_dir() / "ppo-dagger-exact" / "model.onnx"
    assert not spec.needs_pickle and not spec.needs_preview
    assert ControllerSpec.parse("policy:ppo-dagger-mpc-preview").needs_preview


def test_a_name_that_is_also_a_path_takes_the_path_and_says_so(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ppo-dagger-exact").mkdir()
    said = []
    spec = ControllerSpec.parse("policy:ppo-dagger-exact", say=said.append)
    assert spec.path.resolve() == (tmp_path / "ppo-dagger-exact").resolve()
    assert len(said) == 1 and "both a committed policy and a path" in said[0] and "took the path" in said[0]


def test_the_spec_is_parsed_once_and_reads_its_policy_file_once(monkeypatch):
    from wheelleg.learned import policy

    calls = []
    real = policy.policy_env_requirements
    monkeypatch.setattr(policy, "policy_env_requirements", lambda p: calls.append(p) or real(p))
    spec = ControllerSpec.parse("policy:ppo-dagger-mpc-preview")
    for _ in range(3):
        assert spec.env_requirements()["terrain_preview"] is True
    assert len(calls) == 1
    assert ControllerSpec.of(spec) is spec  # an object passes through unchanged


@pytest.mark.parametrize("spec, params, match", [
    ("pdi", {}, "unknown controller 'pdi'; allowed: pid, nsga2, paper, exact, mpc; a committed policy"),
    ("policy:", {}, "names no policy"),
    ("policy:ppo-dagger-exact", {"tau_s": 1.0}, r"parameters \(tau_s\) are for a scripted controller"),
    ("mpc", {"acel_weight": 1.0}, r"unknown parameter\(s\) \['acel_weight'\] for controller 'mpc'; allowed:"),
    ("mpc", {"accel_weight": "abc"}, "parameter accel_weight = 'abc': takes a number"),
    ("mpc", {"accel_weight": 1e300}, "accel_weight = 1e\\+300: out of range"),
    ("mpc", {"accel_weight": -1.0}, "accel_weight must be a finite number >= 0"),
    ("mpc", {"max_iter": 2.5}, "max_iter = 2.5: takes an integer"),
    ("mpc", {"contact_shift": 1}, "contact_shift = 1: takes True or False"),
    ("mpc", {"backup_solver": "x" * 50_000}, r"takes a name \(text of at most 64 characters\)"),
    ("mpc", {"preview_distances_m": [0.1, float("nan")]}, "takes a list of at most 1000 finite numbers"),
    ("exact", {"twist_integral_leak_s": [1, 2]}, "twist_integral_leak_s = \\[1, 2\\]: takes a number .* or None"),
    ("exact", {"rise_mode": "highest"}, "unknown rise_mode 'highest'"),
])
def test_bad_specs_and_parameters_are_refused_at_the_door(spec, params, match):
    with pytest.raises(ValueError, match=match):
        ControllerSpec.parse(spec, params)


def test_an_error_quotes_a_long_value_shortened():
    with pytest.raises(ValueError) as info:
        check_params("pid", {"kp_pitch": "9" * 50_000})
    assert len(str(info.value)) < 300


@pytest.mark.parametrize("name", ["pid", "nsga2", "paper", "exact", "mpc"])
def test_every_default_passes_its_own_check(name):
    defaults = {k: d for k, (d, _) in param_fields(name).items()}
    assert check_params(name, defaults).keys() == defaults.keys()
    numbers = [v for v in defaults.values() if isinstance(v, float) and math.isfinite(v)]
    assert all(abs(v) <= max(PARAM_MAGNITUDE_MAX, 1e9) for v in numbers)


def test_mpc_takes_a_config_dataclass_and_its_fields_as_keywords():
    from wheelleg.baselines.mpc import MPCController, MPCParams

    a = MPCController(None, MPCParams(accel_weight=2e-3))
    b = MPCController(None, accel_weight=2e-3)
    assert a.params == b.params and a.accel_weight == 2e-3
    # its own fields, and the attitude source every scripted controller takes (wheelleg.baselines.attitude)
    assert set(param_fields("mpc")) == set(MPCParams.__dataclass_fields__) | set(COMMON_PARAMS)
    with pytest.raises(ValueError, match="horizon_s must be in"):
        MPCParams(horizon_s=5.0)


def test_wheelleg_list_names_what_the_commands_accept(capsys):
    assert main(["list", "--json"]) == 0
    cat = json.loads(capsys.readouterr().out)
    assert [c["name"] for c in cat["controllers"]] == ["pid", "nsga2", "paper", "exact", "mpc"]
    assert [p["name"] for p in cat["policies"]] == [f"policy:{n}" for n in COMMITTED]
    assert [s["name"] for s in cat["scenarios"]] == ["course-paper", "course-diagonal", "hills", "insitu-table3",
                                                      "insitu-random", "field-suite"]
    terrains = {t["name"]: t for t in cat["terrains"]}
    assert terrains["paper"]["aliases"] == ["course-paper"] and terrains["field"]["needs"]
    assert {"mix", "mix-fields", "field-suite"} <= set(terrains)
    assert main(["list", "controllers"]) == 0 and "mpc" in capsys.readouterr().out
    assert main(["list", "robots"]) == 2 and "unknown kind(s) ['robots']" in capsys.readouterr().err


def test_every_listed_terrain_is_accepted_by_the_env_and_the_refusal_lists_them():
    import gymnasium as gym

    import wheelleg_env  # noqa: F401 - registers the envs

    cat_terrains = [("paper", {}), ("course-paper", {}), ("course-diagonal", {}), ("mix", {}), ("field-suite", {}),
                    ("field", {"terrain_kwargs": {"family": "terraces", "seed": 0}}), ("slope", {})]
    for name, kw in cat_terrains:
        gym.make("WheelLeg-Course-v0", terrain=name, **kw).close()
    with pytest.raises(ValueError) as info:
        gym.make("WheelLeg-Course-v0", terrain="course-papr")
    text = str(info.value)
    for name in ("paper (or course-paper)", "field (needs terrain_kwargs family and seed)", "mix (draws", "field-suite"):
        assert name in text


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.startswith("wheelleg ")
