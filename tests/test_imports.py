"""The floors of the code hold: ``lint-imports`` checks pyproject.toml's import-linter contracts.

A layers contract (each floor imports only from those below it), the env kept apart from the controllers, and
no import cycle inside a package. Run here so that the default test command enforces them.
"""

import shutil
import subprocess
import sys
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: import-linter's own TOML reader
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def installed_layout(dest: Path) -> Path:
    """The Python files laid out as the wheel installs them (pyproject's ``package-dir``: ``baselines/`` as
    ``wheelleg/baselines/``, ...), under ``dest``: import-linter reads packages from one directory tree."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for package, folder in config["package-dir"].items():
        target = dest.joinpath(*package.split("."))
        for src in (ROOT / folder).glob("*.py"):
            target.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target / src.name)
    for package in config["packages"]:  # subpackages that follow their parent's folder (wheelleg_env.envs, ...)
        parent, _, child = package.rpartition(".")
        if parent and package not in config["package-dir"] and parent in config["package-dir"]:
            src_dir = ROOT / config["package-dir"][parent] / child
            target = dest.joinpath(*package.split("."))
            target.mkdir(parents=True, exist_ok=True)
            for src in src_dir.glob("*.py"):
                shutil.copy2(src, target / src.name)
    return dest


def lint_imports(tree: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` with pyproject.toml's contracts on the packages laid out under ``tree``."""
    return subprocess.run(
        [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); "
         "from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())",
         str(tree), "--no-cache", "--config", str(ROOT / "pyproject.toml")],
        cwd=tree, capture_output=True, text=True, timeout=300,
    )


def test_import_contracts_are_kept(tmp_path):
    tree = installed_layout(tmp_path / "site")
    proc = lint_imports(tree)
    assert proc.returncode == 0, f"lint-imports found imports that break the floors:\n{proc.stdout}\n{proc.stderr}"
    assert "0 broken" in proc.stdout


def test_every_module_of_the_env_package_has_a_floor():
    """A new module of wheelleg_env/ must be named in the layers contract, or no contract would look at it."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in config["contracts"] if c["type"] == "layers")["layers"]
    named = {m.strip() for layer in layers for m in layer.replace(":", "|").split("|")}
    package = ROOT / "wheelleg_env"
    modules = {f"wheelleg_env.{p.stem}" for p in package.glob("*.py") if p.stem != "__init__"}
    modules |= {f"wheelleg_env.{p.parent.name}" for p in package.glob("*/__init__.py")}
    assert modules - named == set(), f"modules without a floor in pyproject.toml's layers: {sorted(modules - named)}"
    assert set(config["root_packages"]) == {"wheelleg", "wheelleg_env"}
    rooms = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"])
    code_rooms = {r for r in rooms if r.count(".") == 1 and r not in ("wheelleg.policies", "wheelleg.data")}
    code_rooms |= {"wheelleg.cli"}
    assert code_rooms - named == set(), f"rooms without a floor in pyproject.toml's layers: {sorted(code_rooms - named)}"


def test_a_broken_floor_is_caught(tmp_path):
    """The contract check sees the mapped rooms: a controller that imports the evaluation breaks it."""
    tree = installed_layout(tmp_path / "site")
    (tree / "wheelleg" / "baselines" / "pid.py").write_text("import wheelleg.eval.runner\n")
    proc = lint_imports(tree)
    assert proc.returncode != 0 and "wheelleg.baselines.pid -> wheelleg.eval.runner" in proc.stdout, proc.stdout
