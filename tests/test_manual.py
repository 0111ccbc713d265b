"""The manual: the README's and the docs pages' commands run, their generated tables are current, the docs build.

- Every command line of a fenced ``bash`` block of the README and the manual's pages runs, in the page's order
  (a page's commands build on each other: train, then export, then eval) in a temporary directory, with a
  short budget appended per subcommand (:func:`budget`); every ``python`` block runs too. A command that cannot
  run in a test is listed in :data:`NOT_RUN` with the reason, and the list is held to the pages (an entry no
  page shows any more fails).
- ``wheelleg report --check``: every generated block is what the committed result files render.
- The Sphinx build with warnings as errors (skipped only where the docs extra is not installed, never in CI),
  and a broken link, a reference to a name that does not exist and a stale block each fail a build with a
  message naming the file and line.
- The committed result files carry no path of the machine that made them; ``CITATION.cff`` cites the paper.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The pages whose commands run: the README and the manual's own pages (the committed reports under docs/ are
#: records of runs, not instructions).
PAGES: tuple[str, ...] = (
    "README.md", "docs/installation.md", "docs/quickstart.md", "docs/envs.md", "docs/scenarios.md",
    "docs/bound.md", "docs/results.md", "docs/own-field.md", "docs/deployment.md", "docs/training.md",
    "docs/controllers/index.md", "docs/cli.md", "docs/citing.md", "docs/ros2.md",
    "docs/realistic.md", "docs/cluster.md",
)
#: Pages whose commands train for minutes even at the shortest budget: the `slow` set runs them.
SLOW_PAGES: frozenset[str] = frozenset({"docs/training.md"})

#: Commands a test cannot run, as the page shows them (less ``.venv/bin/``), each with the reason.
NOT_RUN: dict[str, str] = {
    "bash scripts/venv.sh": "builds the virtual environment the tests run in (.ci/run runs it first)",
    "python -m pytest -q -n 2": "the test suite itself (.ci/run runs it)",
    "pip install -e '.[docs]'": "installs packages (.ci/run installs the docs extra)",
    "pip install -e .": "installs packages (scripts/venv.sh does, with the test extras)",
    "pip install -e '.[rl]'": "installs packages (the test extras include these)",
    "pip install -e '.[test]'": "installs packages (scripts/venv.sh does)",
    "pip install -e '.[tensorboard]'": "installs packages (an optional extra no test needs)",
    "sphinx-build -W --keep-going -b html docs build/docs": "test_docs_build runs this build",
    "wheelleg sim-robot --interface udp_multicast --rt-priority 50 &":
        "a second process on a multicast route under SCHED_FIFO (tests/test_deploy_realtime.py runs that set-up)",
    "wheelleg deploy --controller policy:ppo-dagger-exact --interface udp_multicast --duration 600 --arm-timeout 10 "
    "--rt-priority 50 --json run.json": "needs the sim-robot process above (tests/test_deploy_realtime.py)",
    "wheelleg deploy --controller policy:ppo-dagger-exact --interface socketcan --channel can0 --log run.blf":
        "needs the robot's CAN interface",
    "pip install -e '.[ros2]'": "installs packages (.ci/run installs the ros2 extra)",
    "wheelleg sim-robot --ros2 --case table3-2 &":
        "a second process on DDS (tests/test_deploy_ros2.py runs the two in a loopback-only network namespace)",
    "wheelleg deploy --controller exact --ros2 --duration 5 --arm-timeout 10 --json run.json":
        "needs the sim-robot process above (tests/test_deploy_ros2.py)",
    "wheelleg ros2-topics": "joins the DDS graph of the default domain, which would reach the network "
        "(tests/test_deploy_ros2.py runs it in its namespace)",
}


def bash_blocks(text: str) -> list[tuple[str, list[str]]]:
    """The fenced blocks of a page as (language, lines), ``bash``/``sh`` and ``python`` only."""
    blocks, lang, lines = [], None, []
    for line in text.splitlines():
        m = re.match(r"^\s*```\s*([\w-]*)", line)
        if m and lang is None:
            lang, lines = m.group(1) or "text", []
        elif line.strip().startswith("```") and lang is not None:
            if lang in ("bash", "sh", "python"):
                blocks.append((lang, lines))
            lang = None
        elif lang is not None:
            lines.append(line)
    return blocks


def commands(text: str) -> list[tuple[str, str]]:
    """Each command of a page's blocks, in order, as ("sh", command) or ("python", source); continuation lines
    joined, comments dropped, ``A && B`` split."""
    out: list[tuple[str, str]] = []
    for lang, lines in bash_blocks(text):
        if lang == "python":
            out.append(("python", "\n".join(lines)))
            continue
        joined, buf = [], ""
        for line in lines:
            if line.rstrip().endswith("\\"):
                buf += line.rstrip()[:-1] + " "
                continue
            joined.append(buf + line)
            buf = ""
        for line in joined:
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            for part in line.split("&&"):
                part = re.sub(r"\s+#.*$", "", part).strip() if not part.strip().startswith("python -c") else \
                    part.strip()
                part = part.replace(".venv/bin/", "")
                if part:
                    out.append(("sh", " ".join(part.split()) if not part.startswith("python -c") else part))
    return out


def page_commands(page: str) -> list[tuple[str, str]]:
    return commands((ROOT / page).read_text())


def _value(argv: list[str], flag: str) -> str | None:
    return argv[argv.index(flag) + 1] if flag in argv and argv.index(flag) + 1 < len(argv) else None


def _recipe(name: str) -> dict:
    import yaml

    return yaml.safe_load((ROOT / "train" / "recipes" / f"{name}.yml").read_text())


def budget(argv: list[str]) -> list[str]:
    """The flags appended to a ``wheelleg`` command so that it runs in seconds (argparse keeps the last value of a
    flag given twice); the command's own flags and files stay as the page shows them."""
    cmd = argv[0]
    if cmd in ("eval", "dataset", "attribute"):
        extra = ["--episodes", "1", "--max-episode-s", "1"]
        return extra + (["--no-progress", "--no-speed-bound"] if cmd == "eval" else [])
    if cmd == "benchmark":
        extra = ["--controllers", "pid", "--episodes", "1", "--max-episode-s", "1", "--no-progress",
                 "--no-speed-bound", "--no-policies", "--workers", "1", "--out", "benchmark-out",
                 "--realistic-seeds", "1"]
        return extra + ([] if "--terrain" in argv else ["--scenarios", "insitu-table3"])
    if cmd == "deploy":
        return ["--duration", "1"]
    if cmd == "speed-bound":
        return ["--max-episode-s", "1", "--knot-s", "0.2", "--max-iterations", "1"]
    if cmd == "train":
        recipe = _recipe(_value(argv, "--recipe")) if "--recipe" in argv else {}
        algo = _value(argv, "--algo") or recipe.get("algo", "ppo")
        extra = ["--n-envs", "1", "--no-mix", "--vec-env", "dummy", "--eval-freq", "1000000", "--no-progress"]
        if recipe.get("imitation"):
            return extra + ["--imitation-rounds", "1", "--imitation-steps-per-round", "32", "--imitation-fit-steps",
                            "2", "--imitation-final-fit-steps", "2", "--imitation-batch-size", "16"]
        extra += ["--timesteps", "64"]
        if algo == "ppo":
            return extra + ["--hyperparams", "n_steps=32", "batch_size=32"]
        return extra + ["--hyperparams", "learning_starts=16", "batch_size=16", "buffer_size=1000"]
    if cmd == "rl-benchmark":
        extra = ["--seeds", "0", "--final-episodes", "1", "--eval-freq", "1000000", "--checkpoint-freq", "32",
                 "--no-curves", "--root", "rl-root", "--out", "rl-out"]
        if "--no-train" in argv:
            return extra + ["--envs", "WheelLeg-InSitu-v0", "--at-steps", "32"]
        return extra + ["--envs", "WheelLeg-InSitu-v0", "--timesteps", "64", "--hyperparams", "learning_starts=16",
                        "batch_size=16", "buffer_size=1000"]
    if cmd == "tune":
        return ["--trials", "1", "--timesteps", "64", "--n-envs", "1", "--no-mix", "--eval-freq", "32",
                "--eval-episodes", "1"]
    return []


def _field_files(where: Path) -> None:
    """The height files the own-field page drives on: a gentle 40 m x 12 m field, as GeoTIFF and as .npy."""
    import rasterio
    from rasterio.transform import from_origin

    cell = 0.25
    x = np.arange(160) * cell
    heights = (0.15 * np.sin(x / 3.0))[None, :] * np.ones((48, 1))
    np.save(where / "field.npy", heights.astype(np.float64))
    with rasterio.open(where / "my_field.tif", "w", driver="GTiff", height=heights.shape[0], width=heights.shape[1],
                       count=1, dtype="float32", crs="EPSG:32650",
                       transform=from_origin(500000.0, 4000000.0, cell, cell)) as f:
        f.write(heights.astype(np.float32), 1)


def _run(kind: str, command: str, where: Path) -> None:
    if kind == "python":
        code = compile(command, "<page block>", "exec")
        exec(code, {"__name__": "__page__"})  # noqa: S102 - the page's own example
        return
    argv = shlex.split(command)
    if argv[0] == "wheelleg":
        from wheelleg.cli import main

        full = argv[1:] + budget(argv[1:])
        rc = main(full)
        assert rc == 0, f"`{command}` (run as wheelleg {shlex.join(full)}) exited {rc}"
        return
    if argv[0] == "python":
        if argv[1:3] == ["-m", "rl_zoo3.train"]:
            argv = argv + ["-n", "64", "--eval-freq", "-1", "--save-freq", "-1", "-params", "n_steps:32",
                           "batch_size:32"]
        res = subprocess.run([sys.executable, *argv[1:]], cwd=where, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, f"`{command}` exited {res.returncode}: {res.stderr[-2000:]}"
        return
    raise AssertionError(f"`{command}`: not a wheelleg or python command; run it here or add it to NOT_RUN")


@pytest.mark.parametrize("page", [pytest.param(p, marks=pytest.mark.slow) if p in SLOW_PAGES else p
                                  for p in PAGES])
def test_page_commands_run(page, tmp_path, monkeypatch):
    """Every command of the page, in order, in one temporary directory (with the repository's train/ for the
    zoo's -conf path), each with a short budget."""
    cmds = page_commands(page)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    (tmp_path / "train").symlink_to(ROOT / "train")
    _field_files(tmp_path)
    ran = []
    for kind, command in cmds:
        if kind == "sh" and command in NOT_RUN:
            continue
        _run(kind, command, tmp_path)
        ran.append(command)
    assert len(ran) + sum(1 for k, c in cmds if k == "sh" and c in NOT_RUN) == len(cmds)


def test_every_manual_page_has_its_commands_run():
    """Each page of the manual's toctrees (docs/index.md) is in PAGES, so a command added to any of them runs."""
    text = (ROOT / "docs" / "index.md").read_text()
    trees = "\n".join(re.findall(r"```\{toctree\}(.*?)```", text, flags=re.S))
    entries = re.findall(r"^([\w/.-]+)$", trees, flags=re.M)
    pages = {f"docs/{e}.md" for e in entries if (ROOT / "docs" / f"{e}.md").exists()}
    assert pages, "no toctree entries found in docs/index.md"
    assert not pages - set(PAGES) - {"docs/model-cards.md", "docs/api/index.md", "docs/reports.md",
                                     "docs/changelog.md"}, sorted(pages - set(PAGES))


def test_not_run_commands_are_shown():
    """Each entry of NOT_RUN is a command some page shows (a command removed from the pages leaves no excuse)."""
    shown = {c for page in PAGES for kind, c in page_commands(page) if kind == "sh"}
    assert not set(NOT_RUN) - shown, sorted(set(NOT_RUN) - shown)


def test_every_page_command_is_a_known_kind():
    """A page's shell command is a wheelleg or python command, or one listed as not run."""
    for page in PAGES:
        for kind, command in page_commands(page):
            if kind == "sh" and command not in NOT_RUN:
                assert shlex.split(command)[0] in ("wheelleg", "python"), (page, command)


def test_commands_are_extracted():
    text = "```bash\n# a comment\n.venv/bin/wheelleg eval --controller pid \\\n  --scenario hills  # why\n" \
           "bash scripts/venv.sh && .venv/bin/wheelleg list\n```\n```python\nx = 1\n```\n```text\nwheelleg no\n```\n"
    assert commands(text) == [("sh", "wheelleg eval --controller pid --scenario hills"),
                              ("sh", "bash scripts/venv.sh"), ("sh", "wheelleg list"), ("python", "x = 1")]


# ---- wheelleg report -------------------------------------------------------------------------------------------

def test_report_check_passes_on_the_committed_pages(capsys):
    from wheelleg.cli import main

    assert main(["report", "--check", "--root", str(ROOT)]) == 0, capsys.readouterr().err


def _fake_root(tmp_path: Path, page: str) -> Path:
    (tmp_path / "docs" / "benchmark").mkdir(parents=True)
    (tmp_path / "docs" / "benchmark" / "bench.json").write_text((ROOT / "docs/benchmark/bench.json").read_text())
    (tmp_path / "docs" / "page.md").write_text(page)
    return tmp_path


def test_report_check_names_the_file_and_line_of_a_stale_block(tmp_path, capsys):
    from wheelleg.cli import main

    root = _fake_root(tmp_path, "# A page\n\n<!-- wheelleg:begin bench -->\nold figures\n<!-- wheelleg:end bench -->\n")
    assert main(["report", "--check", "--root", str(root)]) == 1
    err = capsys.readouterr().err
    assert "docs/page.md:3: block 'bench' differs" in err, err
    assert "old figures" in (root / "docs" / "page.md").read_text()  # --check writes nothing
    assert main(["report", "--root", str(root)]) == 0
    assert main(["report", "--check", "--root", str(root)]) == 0
    text = (root / "docs" / "page.md").read_text()
    assert "control steps/s" in text and "docs/benchmark/bench.json" in text


@pytest.mark.parametrize("page, message", [
    ("<!-- wheelleg:begin bench -->\n", "docs/page.md:1: block 'bench' has no end marker"),
    ("x\n<!-- wheelleg:end bench -->\n", "docs/page.md:2: end of block 'bench' without its begin marker"),
    ("<!-- wheelleg:begin nope -->\n<!-- wheelleg:end nope -->\n", "docs/page.md:1: unknown block 'nope'"),
])
def test_report_refuses_bad_markers_naming_file_and_line(tmp_path, capsys, page, message):
    from wheelleg.cli import main

    root = _fake_root(tmp_path, page)
    assert main(["report", "--check", "--root", str(root)]) == 2
    assert message in capsys.readouterr().err


def test_report_names_a_missing_source(tmp_path, capsys):
    from wheelleg.cli import main

    root = _fake_root(tmp_path, "<!-- wheelleg:begin verify-model -->\n<!-- wheelleg:end verify-model -->\n")
    assert main(["report", "--check", "--root", str(root)]) == 2
    assert "docs/verify-model.json: missing (written by `wheelleg verify-model --json" in capsys.readouterr().err


def test_committed_verify_model_json_is_what_the_command_writes(tmp_path):
    """docs/verify-model.json, which the README's check table reads, is verify-model's output today."""
    from wheelleg.cli import main

    assert main(["verify-model", "--json", str(tmp_path / "v.json")]) == 0
    got, committed = json.loads((tmp_path / "v.json").read_text()), json.loads(
        (ROOT / "docs" / "verify-model.json").read_text())
    assert got.keys() == committed.keys()
    assert got["pass"] == committed["pass"]
    assert got["validation"] == pytest.approx(committed["validation"], rel=1e-6, abs=1e-9)


# ---- the docs build ----------------------------------------------------------------------------------------------

def _sphinx_or_skip() -> None:
    try:
        import furo  # noqa: F401
        import myst_parser  # noqa: F401
        import sphinx  # noqa: F401
    except ImportError as exc:
        if os.environ.get("CI"):
            raise AssertionError(f"the docs extra is not installed in CI ({exc}); .ci/run installs it") from exc
        pytest.skip(f"the docs extra is not installed ({exc.name}): pip install -e '.[docs]'")


def _sphinx(src: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(src),
                           str(out)], capture_output=True, text=True, timeout=900, cwd=ROOT)


def test_docs_build(tmp_path):
    """The manual builds with warnings as errors: every link, docstring reference and generated table holds."""
    _sphinx_or_skip()
    res = _sphinx(ROOT / "docs", tmp_path / "html")
    assert res.returncode == 0, res.stderr[-6000:]
    assert (tmp_path / "html" / "cli.html").read_text().count('id="cli-') >= 10
    assert "Observation Space" in (tmp_path / "html" / "envs.html").read_text()


def test_docs_build_fails_on_bad_input_naming_file_and_line(tmp_path):
    """A broken link, a reference to a name the project does not have and a stale generated block each fail the
    build with the page and the line."""
    _sphinx_or_skip()
    src = tmp_path / "src"
    src.mkdir()
    (src / "conf.py").write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(ROOT / 'docs' / '_ext')!r})\n"
        "extensions = ['myst_parser', 'sphinx.ext.autodoc', 'wheelleg_docs']\n"
        "html_theme = 'furo'\n")
    (src / "index.md").write_text(
        "# Bad page\n\n"
        "See [the report](nowhere/REPORT.md).\n\n"
        "And {func}`wheelleg.eval.manual.no_such_function`.\n\n"
        "<!-- wheelleg:begin bench -->\nstale\n<!-- wheelleg:end bench -->\n")
    res = _sphinx(src, tmp_path / "html")
    assert res.returncode != 0
    err = res.stderr
    assert re.search(r"index\.md:3: WARNING: link to nowhere/REPORT\.md: no such file", err), err
    assert re.search(r"index\.md:5: WARNING: unresolved reference 'wheelleg\.eval\.manual\.no_such_function'", err), err
    assert re.search(r"index\.md:7: WARNING: generated block 'bench' differs", err), err


# ---- the committed files ---------------------------------------------------------------------------------------

_MACHINE_PATH = re.compile(r'"(/(?:work|tmp|home|root|mnt|opt|Users)/[^"]*)"')


def test_committed_results_carry_no_machine_paths():
    files = [*(ROOT / "docs").rglob("*.json"), *(ROOT / "policies").glob("*/config.json"),
             *(ROOT / "policies").glob("*/command.txt"), *(ROOT / "policies").glob("*/MODEL_CARD.md")]
    found = {}
    for f in files:
        text = f.read_text()
        hits = _MACHINE_PATH.findall(text) + re.findall(r"(?<![\w.])(/(?:work|tmp)/[\w./-]+)", text)
        if hits:
            found[str(f.relative_to(ROOT))] = hits[:3]
    assert not found, found


def test_nothing_points_outside_the_repository():
    pattern = re.compile(r"\.\./shared|DIGEST\.md")
    hits = []
    for f in [ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "docs" / "controllers").glob("*.md")]:
        hits += [f"{f.relative_to(ROOT)}:{i}" for i, line in enumerate(f.read_text().splitlines(), 1)
                 if pattern.search(line)]
    for package in ("wheelleg_env", "baselines", "learned", "bounds", "eval", "train", "deploy", "wheelleg"):
        for f in (ROOT / package).rglob("*.py"):
            hits += [f"{f.relative_to(ROOT)}:{i}" for i, line in enumerate(f.read_text().splitlines(), 1)
                     if pattern.search(line)]
    assert not hits, hits


def test_readme_fits_on_a_few_screens():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250


def test_citation_cites_the_paper_and_the_project():
    import yaml

    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["title"].startswith("wheelleg") and cff["authors"]
    paper = cff["preferred-citation"]
    assert paper["title"] == "Pose Control of Biomimetic Wheel-legged Robots in Complex Terrain"
    assert paper["year"] == 2024 and paper["authors"][0]["family-names"] == "Zhang"


def test_changelog_keeps_a_changelog():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert text.startswith("# Changelog")
    dates = re.findall(r"^## (\d{4}-\d{2}-\d{2})$", text, flags=re.M)
    assert dates and dates == sorted(dates, reverse=True), "dated entries, newest first"
    assert text.index("## [Unreleased]") < text.index(f"## {dates[0]}")


def test_model_card_commands_parse():
    """The training commands a model card shows use flags `wheelleg train` has (the parser takes them; nothing
    runs)."""
    from wheelleg.cli import build_parser

    parser = build_parser()
    seen = 0
    for card in (ROOT / "policies").glob("*/MODEL_CARD.md"):
        for i, line in enumerate(card.read_text().splitlines(), 1):
            for command in re.findall(r"`(wheelleg train [^`]+)`", line):
                argv = shlex.split(command)[1:]
                if "--help" in argv:
                    continue
                try:
                    parser.parse_args(argv)
                except SystemExit as exc:
                    raise AssertionError(f"{card.relative_to(ROOT)}:{i}: `{command}` does not parse") from exc
                seen += 1
    assert seen >= 3
