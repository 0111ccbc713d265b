"""Sphinx configuration of the wheelleg manual (``sphinx-build -W --keep-going -b html docs build/docs``).

Sphinx with the furo theme and MyST Markdown, Gymnasium's own documentation stack, so that the pages, the
reports beside them and the docstrings (written in Markdown, as Gymnasium's env docstrings are) read the same.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

from wheelleg.cli import version as _version  # noqa: E402  (the installed distribution's version)

project = "wheelleg"
author = "the wheelleg authors"
copyright = "the wheelleg authors, MIT licence"  # noqa: A001
release = _version()
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "wheelleg_docs",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# The committed reports live beside the pages and are pages of the site too.
exclude_patterns = [
    "_ext",
    # two committed reports whose links point at files that were never committed (their plots; a wrong relative
    # path): they stay in the repository, out of the site, until their links are mended
    "benchmark/mujoco-4.2/REPORT.md",
    "rl-benchmark/sac-insitu-60k/README.md",
]

# A page someone adds under docs/ without listing it in a toctree is still built (and its links checked).
suppress_warnings = ["toc.not_included"]

myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3
# Links to files of the repository outside docs/ (source files, recipes, model cards) are kept as links to the
# file; wheelleg_docs checks that each one exists.
myst_url_schemes = ["http", "https", "mailto"]

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
# a method that overrides Gymnasium's or SB3's without a docstring of its own is not documented with theirs
autodoc_inherit_docstrings = False
autodoc_default_options = {"ignore-module-all": True}
# An unresolved cross-reference into this project's own namespace is an error (wheelleg_docs.missing_reference);
# references into other projects (numpy, gymnasium, SB3) are left as text.
nitpicky = False

html_theme = "furo"
html_title = f"wheelleg {release}"
html_static_path: list[str] = []
html_show_sourcelink = False
