"""The floors of the code hold: ``lint-imports`` checks pyproject.toml's import-linter contracts.

A layers contract (each floor imports only from those below it), the env kept apart from the controllers, and
no import cycle inside a package. Run here so that the default test command enforces them.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())",
         "--no-cache", "--config", str(ROOT / "pyproject.toml")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, f"lint-imports found imports that break the floors:\n{proc.stdout}\n{proc.stderr}"
    assert "0 broken" in proc.stdout
