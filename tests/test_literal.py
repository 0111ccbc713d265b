"""No hyper-parameter string is ever run as code (issue #14, item 1)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from wheelleg_env.literal import LiteralError, parse_kv, parse_literal

ESCAPE = ("[c for c in ().__class__.__base__.__subclasses__() if c.__name__=='catch_warnings'][0]()"
          "._module.__builtins__['__import__']('os').system('touch {marker}')")


@pytest.mark.parametrize("text, value", [
    ("1", 1), ("-0.5", -0.5), ("'x'", "x"), ("[1, 2]", [1, 2]), ("(1,)", (1,)), ("None", None),
    ("dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0)",
     {"net_arch": {"pi": [256, 256], "vf": [128, 128]}, "log_std_init": -1.0}),
    ("dict({'a': 1}, b=2)", {"a": 1, "b": 2}), ("{'norm_obs': True, 'clip_obs': 10.0}", {"norm_obs": True, "clip_obs": 10.0}),
])
def test_literals_parse(text, value):
    assert parse_literal(text) == value


@pytest.mark.parametrize("text", [
    ESCAPE.format(marker="/tmp/never"), "__import__('os').system('true')", "dict(**x)", "open('f')", "a.b",
    "[x for x in (1,)]", "1 + 1", "lambda: 0", "dict(a=print)", "-'x'",
])
def test_code_is_refused_with_the_argument_named(text):
    with pytest.raises(LiteralError, match="policy_kwargs"):
        parse_literal(text, "policy_kwargs")


def test_cli_values_keep_bare_words_and_refuse_code():
    assert parse_kv(["policy=MirrorMlpPolicy", "terrain=paper", "n=3", "flag=true"], "hyperparams") == {
        "policy": "MirrorMlpPolicy", "terrain": "paper", "n": 3, "flag": True}
    with pytest.raises(LiteralError, match="--hyperparams policy_kwargs"):
        parse_kv([f"policy_kwargs={ESCAPE.format(marker='/tmp/never')}"], "hyperparams")


def test_the_payload_does_not_run_through_the_cli(tmp_path):
    marker = tmp_path / "pwned"
    cmd = [sys.executable, "-m", "wheelleg.cli", "train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0",
           "--timesteps", "64", "--run-dir", str(tmp_path / "runs"), "--no-progress",
           "--hyperparams", f"policy_kwargs={ESCAPE.format(marker=marker)}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=Path(__file__).parents[1])
    assert out.returncode == 2, out.stderr
    assert not marker.exists()
    assert "policy_kwargs" in out.stderr and "Traceback" not in out.stderr


def test_a_key_given_twice_is_refused_by_every_kv_flag():
    with pytest.raises(ValueError, match=r"--hyperparams given more than once for \['n_steps'\]"):
        parse_kv(["n_steps=64", "batch_size=32", "n_steps=128"], "hyperparams")
    with pytest.raises(ValueError, match="--env-kwargs takes K=V pairs"):
        parse_kv(["terrain"])
    # without bare words (eval --param) a word is not a value
    with pytest.raises(LiteralError, match="--param accel_weight"):
        parse_kv(["accel_weight=abc"], "param", bare_words=False)
    assert parse_kv(["accel_weight=0.03", "contact_shift=False"], "param", bare_words=False) == {
        "accel_weight": 0.03, "contact_shift": False}
