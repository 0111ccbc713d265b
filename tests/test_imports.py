"""The floors of the code hold: ``lint-imports`` checks pyproject.toml's import-linter contracts.

A layers contract (each floor imports only from those below it), the env kept apart from the controllers, and
no import cycle inside a package. Run here so that the default test command enforces them.
"""

import subprocess
import sys
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: import-linter's own TOML reader
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())",
         "--no-cache", "--config", str(ROOT / "pyproject.toml")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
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
    assert set(config["root_packages"]) <= named | {"wheelleg_env"}
