"""Sphinx extension of the wheelleg manual.

- Docstrings are Markdown (Gymnasium's style: ``## Description``, tables, `code`) with Sphinx roles written the
  reST way (:func:`x`). :func:`docstring_to_myst` turns each into MyST (roles as ``{func}`x```, a heading as a
  rubric) and wraps it in the ``wheelleg-markdown`` directive, which parses it with MyST.
- ``wheelleg-api PACKAGE``: ``automodule`` of every module of a package (found by walking it, so a new module
  appears without editing a page).
- ``wheelleg-cli``: the reference of every ``wheelleg`` subcommand, from the argparse parsers
  (:func:`wheelleg.cli.build_parser`).
- ``wheelleg-params CONTROLLER``: a scripted controller's parameters, defaults and types
  (:func:`wheelleg.baselines.base.param_fields`).
- A generated block (``wheelleg report``) that differs from what its sources render now is a warning naming the
  page and the line of the block.
- A cross-reference into the project's own namespace (``wheelleg``, ``wheelleg_env``) that resolves to nothing
  is a warning naming the file and line; so is a link from a page to a file of the repository that does not
  exist. With ``-W`` both fail the build.
"""

from __future__ import annotations

import argparse
import builtins
import importlib
import pkgutil
import re
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from docutils.utils import get_source_line, new_document
from sphinx.application import Sphinx
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

LOG = logging.getLogger(__name__)
#: The repository root (docs/ is beside the code).
ROOT = Path(__file__).resolve().parents[2]
#: Top-level names whose unresolved references are errors.
OWN_NAMESPACES = ("wheelleg", "wheelleg_env")

_ROLE = re.compile(r"(?<![\w`{}]):((?:py:)?[a-z]+):`([^`]+)`")
_HEADING = re.compile(r"^(#{1,6})\s+(.+?)\s*#*\s*$")
_FENCE = re.compile(r"^\s*(```|~~~)")


def docstring_to_myst(lines: list[str]) -> list[str]:
    """A docstring's lines (as autodoc hands them, dedented) in MyST: reST roles as MyST roles, headings as
    rubrics (a docstring holds no sections), a paragraph's reST ``::`` literal-block marker as ``:``."""
    out: list[str] = []
    fence = None
    for i, line in enumerate(lines):
        m = _FENCE.match(line)
        if m:
            fence = None if fence == m.group(1) else (fence or m.group(1))
            out.append(line)
            continue
        if fence:
            out.append(line)
            continue
        h = _HEADING.match(line)
        if h:
            out.extend([f"```{{rubric}} {h.group(2)}", "```"])
            continue
        if line.rstrip().endswith("::") and not line.rstrip().endswith(":::"):
            nxt = next((x for x in lines[i + 1:] if x.strip()), "")
            if nxt.startswith((" ", "\t")):
                stripped = line.rstrip()[:-2].rstrip()
                line = f"{stripped}:" if stripped else ""
        out.append(_ROLE.sub(lambda r: f"{{{r.group(1)}}}`{r.group(2)}`", line))
    return out


def process_docstring(app: Sphinx, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    if not any(line.strip() for line in lines):
        return
    body = docstring_to_myst(lines)
    lines[:] = ["", ".. wheelleg-markdown::", ""] + [f"   {x}" if x.strip() else "" for x in body] + [""]


class MarkdownBlock(SphinxDirective):
    """Its content parsed as MyST Markdown (a docstring, wrapped by :func:`process_docstring`)."""

    has_content = True

    def run(self) -> list[nodes.Node]:
        from myst_parser.mdit_to_docutils.sphinx_ import SphinxRenderer
        from myst_parser.parsers.mdit import create_md_parser

        source, offset = (self.content.items[0] if self.content.items else self.get_source_info())
        doc = new_document(str(source), self.state.document.settings)
        doc.reporter = self.state.document.reporter
        parser = create_md_parser(self.env.myst_config, SphinxRenderer)
        parser.options["document"] = doc
        # blank lines first, so that a warning's line is the docstring's own
        parser.render("\n" * int(offset or 0) + "\n".join(self.content))
        return list(doc.children)


def package_modules(package: str) -> list[str]:
    """``package`` and every module below it, in name order (private ``_x`` modules left out)."""
    pkg = importlib.import_module(package)
    names = [package]
    for info in pkgutil.walk_packages(pkg.__path__, prefix=f"{package}."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


class ApiPackage(SphinxDirective):
    """``automodule`` of each module of the package named, a section each (for a reST page)."""

    required_arguments = 1
    option_spec = {"exclude": directives.unchanged}

    def run(self) -> list[nodes.Node]:
        exclude = set((self.options.get("exclude") or "").split())
        source, line = self.get_source_info()
        text = StringList()
        for module in package_modules(self.arguments[0]):
            if module in exclude:
                continue
            for row in (f"``{module}``", "-" * (len(module) + 4), "", f".. automodule:: {module}", "   :members:", ""):
                text.append(row, source, line)
        node = nodes.section()
        node.document = self.state.document
        nested_parse_with_titles(self.state, text, node)
        return list(node.children)


def _help_text(formatter: argparse.HelpFormatter, action: argparse.Action) -> str:
    if not action.help or action.help == argparse.SUPPRESS:
        return ""
    return " ".join(formatter._expand_help(action).split())  # noqa: SLF001  (argparse's own %(default)s expansion)


def _option_label(action: argparse.Action) -> str:
    if not action.option_strings:
        return action.metavar or action.dest
    if action.nargs == 0:
        return ", ".join(action.option_strings)
    metavar = action.metavar or action.dest.upper()
    if isinstance(metavar, tuple):
        metavar = " ".join(metavar)
    if action.nargs in ("*", "+"):
        metavar = f"{metavar} ..."
    elif action.nargs == "?":
        metavar = f"[{metavar}]"
    return ", ".join(f"{o} {metavar}" for o in action.option_strings)


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The parser's subcommands, in the order ``--help`` lists them."""
    for action in parser._actions:  # noqa: SLF001
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            return dict(action.choices.items())
    return {}


class CliReference(SphinxDirective):
    """Every ``wheelleg`` subcommand: its description, usage and options, from the parsers themselves."""

    def run(self) -> list[nodes.Node]:
        from wheelleg.cli import build_parser

        out: list[nodes.Node] = []
        for name, sub in subcommands(build_parser()).items():
            section = nodes.section(ids=[f"cli-{name}"], names=[f"cli-{name}"])
            section += nodes.title(text=f"wheelleg {name}")
            if sub.description:
                for para in str(sub.description).split("\n\n"):
                    section += nodes.paragraph(text=" ".join(para.split()))
            usage = sub.format_usage().strip()
            section += nodes.literal_block(usage, usage)
            formatter = sub._get_formatter()  # noqa: SLF001
            for group in sub._action_groups:  # noqa: SLF001
                actions = [a for a in group._group_actions if a.help != argparse.SUPPRESS]  # noqa: SLF001
                if not actions:
                    continue
                section += nodes.rubric(text=group.title or "options")
                dl = nodes.definition_list()
                for action in actions:
                    item = nodes.definition_list_item()
                    term = nodes.term()
                    term += nodes.literal(text=_option_label(action))
                    item += term
                    definition = nodes.definition()
                    help_text = _help_text(formatter, action)
                    choices = getattr(action, "choices", None)
                    if choices and not isinstance(choices, dict):
                        help_text = f"{help_text} (one of: {', '.join(map(str, choices))})".strip()
                    definition += nodes.paragraph(text=help_text or "-")
                    item += definition
                    dl += item
                section += dl
            self.state.document.note_implicit_target(section)
            out.append(section)
        return out


class ControllerParams(SphinxDirective):
    """A table of a scripted controller's parameters (``--param K=V``): name, default, type."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        from wheelleg.baselines.base import param_fields

        rows = [("parameter", "default", "type")]
        for key, (default, annotation) in param_fields(self.arguments[0]).items():
            rows.append((key, repr(default), annotation))
        table = nodes.table()
        group = nodes.tgroup(cols=3)
        table += group
        for _ in range(3):
            group += nodes.colspec(colwidth=1)
        head, body = nodes.thead(), nodes.tbody()
        group += head
        group += body
        for i, row in enumerate(rows):
            tr = nodes.row()
            for cell in row:
                entry = nodes.entry()
                entry += nodes.paragraph("", "", nodes.literal(text=cell) if i else nodes.Text(cell))
                tr += entry
            (head if i == 0 else body).append(tr)
        return [table]


def _lookup(dotted: str) -> tuple[Any, str] | None:
    """The object a dotted name of the project names, and the module it was found in; None if it names none."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj: Any = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        module = ".".join(parts[:i])
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj, module
    return None


def missing_reference(app: Sphinx, env: Any, node: nodes.Element, contnode: nodes.Node) -> nodes.Node | None:
    """A reference into the project's own namespace that Sphinx did not resolve: a name re-exported by a package
    (``wheelleg_env.terrain.Terrain``) resolves to where it is defined; a name that exists but has no entry of
    its own (an undocumented constant, a private helper) links to its module; a name that exists nowhere (renamed,
    removed, misspelt) is a warning naming the file and line. Other projects' names stay text."""
    if node.get("refdomain") != "py":
        return None
    target = str(node.get("reftarget", "")).lstrip("~.")
    if target.split(".")[0] in vars(builtins):
        return None
    module, cls = node.get("py:module") or "", node.get("py:class") or ""
    candidates = [target] if target.split(".")[0] in OWN_NAMESPACES else []
    if module.split(".")[0] in OWN_NAMESPACES:
        candidates += [f"{module}.{cls}.{target}"] if cls else []
        candidates += [f"{module}.{target}"]
    if not candidates:
        return None
    domain = env.domains["py"]
    builder, fromdoc = app.builder, node.get("refdoc", env.docname)
    for name in candidates:
        found = _lookup(name)
        if found is None:
            continue
        obj, owner = found
        canonical = [f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}", name, owner]
        for ref in canonical:
            for typ in ("obj", "mod"):
                hit = domain.resolve_xref(env, fromdoc, builder, typ, ref, node, contnode)
                if hit is not None:
                    return hit
        return None  # it exists, but in no documented place: text, as other projects' names
    # a name, not a piece of a signature's annotation (``dict[str``, a quoted forward reference)
    if re.fullmatch(r"[A-Za-z_][\w.]*", target) and (target.split(".")[0] in OWN_NAMESPACES or "." not in target):
        LOG.warning("unresolved reference %r: no such object in %s", target, module or "the project",
                    location=node, type="wheelleg", subtype="ref")
    return None


_LINK = re.compile(r"\]\(([^)\s]+)\)")


def check_repository_links(app: Sphinx, docname: str, source: list[str]) -> None:
    """A page's relative links to files outside docs/ must name a file that exists (MyST keeps them as plain
    links and does not look)."""
    page = Path(app.env.doc2path(docname))
    for lineno, line in enumerate(source[0].splitlines(), 1):
        for target in _LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.exists():
                LOG.warning("link to %s: no such file", target, location=(docname, lineno),
                            type="wheelleg", subtype="link")
            elif ROOT not in path.parents and path != ROOT:
                LOG.warning("link to %s: outside the repository", target, location=(docname, lineno),
                            type="wheelleg", subtype="link")


def check_generated_blocks(app: Sphinx, docname: str, source: list[str]) -> None:
    """A page's generated blocks must be what ``wheelleg report`` renders from the committed result files now."""
    from wheelleg.eval.manual import Sources, find_blocks, render_page

    page = Path(app.env.doc2path(docname))
    try:
        find_blocks(page, source[0].split("\n"))
        if not hasattr(app, "_wheelleg_sources"):
            app._wheelleg_sources = Sources(ROOT)  # type: ignore[attr-defined]
        _, stale = render_page(page, app._wheelleg_sources)  # type: ignore[attr-defined]
    except (ValueError, OSError) as exc:
        LOG.warning("%s", exc, location=(docname, None), type="wheelleg", subtype="report")
        return
    for block in stale:
        LOG.warning("generated block %r differs from what its sources render (run `wheelleg report`)", block.name,
                    location=(docname, block.line), type="wheelleg", subtype="report")


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("wheelleg-markdown", MarkdownBlock)
    app.add_directive("wheelleg-api", ApiPackage)
    app.add_directive("wheelleg-cli", CliReference)
    app.add_directive("wheelleg-params", ControllerParams)
    app.connect("autodoc-process-docstring", process_docstring)
    app.connect("missing-reference", missing_reference)
    app.connect("source-read", check_repository_links)
    app.connect("source-read", check_generated_blocks)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
