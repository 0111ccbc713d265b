"""The package as a user installs it: a wheel, in a fresh virtual environment outside the repository.

The wheel must put one import namespace into site-packages (``wheelleg``, with ``wheelleg_env`` beside it, and no
generic name such as ``train`` or ``eval``), ship the committed policies so that ``policy:NAME`` resolves from any
directory, and run ``wheelleg list``, an ``eval`` of a committed policy and ``deploy --sim`` from a temporary
directory. The fresh environment reaches the dependencies through a path file pointing at this environment's
site-packages (read as a plain path: this environment's editable install of the project is not activated there),
so the test installs nothing from the network.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: What may sit at the top of the wheel: the namespace, the env package, and the distribution's metadata.
TOP_LEVEL = {"wheelleg", "wheelleg_env"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the tree (a build folder left in the checkout could add stale files)."""
    out = tmp_path_factory.mktemp("dist")
    src = tmp_path_factory.mktemp("src") / "wheelleg"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "runs", "*.egg-info",
                                                              "__pycache__", ".pytest_cache", ".hypothesis"))
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(src)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (path,) = out.glob("wheelleg-*.whl")
    return path


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed (no dependencies from the network); returns its bin folder."""
    env_dir = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    target = Path(subprocess.check_output([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                          text=True).strip())
    (target / "wheelleg-deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
                           "-q", str(wheel)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return env_dir / "bin"


def _run(bin_dir: Path, args: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    return subprocess.run([str(bin_dir / "wheelleg"), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_the_wheel_holds_one_namespace_and_the_policies(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert top == TOP_LEVEL, f"the wheel puts {sorted(top - TOP_LEVEL)} into site-packages"
    for name in ("ppo-dagger-exact", "ppo-dagger-mpc-preview", "ppo-residual-mpc-preview"):
        assert f"wheelleg/policies/{name}/model.onnx" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "wheelleg/deploy/wheelleg.dbc" in names and "wheelleg/train/recipes/ppo-dagger-exact.yml" in names
    assert sum(n.startswith("wheelleg/data/speed_bound/") and n.endswith(".json") for n in names) == 3


def test_installed_outside_the_repository(installed, tmp_path):
    where = subprocess.check_output([installed / "python", "-c", "import wheelleg.eval, wheelleg_env; "
                                     "print(wheelleg.eval.__file__); print(wheelleg_env.__file__)"],
                                    cwd=tmp_path, text=True).split()
    assert all(str(ROOT) not in w and str(installed.parent) in w for w in where), where

    version = _run(installed, ["--version"], tmp_path)
    assert version.returncode == 0 and version.stdout.startswith("wheelleg "), version.stderr

    listed = _run(installed, ["list", "--json"], tmp_path)
    assert listed.returncode == 0, listed.stderr[-2000:]
    cat = json.loads(listed.stdout)
    assert [p["name"] for p in cat["policies"]] == [
        "policy:ppo-dagger-exact", "policy:ppo-dagger-exact-realistic", "policy:ppo-dagger-mpc-preview",
        "policy:ppo-residual-mpc-preview"]
    assert {c["name"] for c in cat["controllers"]} == {"pid", "nsga2", "paper", "exact", "mpc"}

    out = tmp_path / "eval.json"
    ev = _run(installed, ["eval", "--controller", "policy:ppo-dagger-exact", "--scenario", "insitu-table3",
                          "--episodes", "1", "--no-progress", "--json", str(out)], tmp_path)
    assert ev.returncode == 0, ev.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["controller"] == "policy:ppo-dagger-exact"
    assert result["summary"]["final_abs_roll_deg"] < 0.05  # it levels Table 3 case 1

    report = tmp_path / "deploy.json"
    dep = _run(installed, ["deploy", "--controller", "policy:ppo-dagger-exact", "--sim", "--sim-case", "table3-2",
                           "--duration", "2", "--json", str(report)], tmp_path)
    assert dep.returncode == 0, dep.stderr[-2000:]
    rep = json.loads(report.read_text())
    assert rep["controller"] == "policy:ppo-dagger-exact" and rep["safe_stops"] == [], rep
    assert rep["end_reason"] == "duration" and rep["final_abs_roll_deg"] < 0.5
    found = subprocess.check_output([installed / "python", "-c", "from wheelleg.eval import course_bounds as c; "
                                     "print(len(list(c.COMMITTED_CACHE_DIR.glob('*.json'))))"], cwd=tmp_path, text=True)
    assert found.strip() == "3"  # the committed bounds ship with the wheel and are found where it installs them
