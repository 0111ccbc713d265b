"""Values given as text (command-line ``K=V`` pairs, hyper-parameter strings): literals, never code.

One parser for every ``K=V`` flag of the command (``wheelleg train --hyperparams``, ``--env-kwargs``, ``wheelleg eval
--param``, ``--preview-error``, ...): :func:`parse_kv` splits the pairs, parses each value with :func:`parse_value`
(a literal or a bare word) or :func:`parse_literal` (a literal only), and refuses a key given twice rather than
keeping the last.

rl-baselines3-zoo writes some values as Python source (``policy_kwargs: "dict(net_arch=[64, 64])"``) and
evaluates them; those strings travel in YAML files, run records and CI jobs, so evaluating them is a code
execution path. :func:`parse_literal` accepts what :func:`ast.literal_eval` accepts (numbers, strings, bytes,
booleans, ``None``, tuples, lists, dicts, sets, signed numbers) and, in addition, calls of the name ``dict``
with keyword arguments (and at most one literal mapping before them), nested anywhere. Everything else (names,
attributes, subscripts, comprehensions, other calls, operators) is refused with :class:`LiteralError`, which
names the argument and the offending construct.
"""

from __future__ import annotations

import ast
import re
from collections import Counter
from typing import Any, Iterable

ALLOWED = ("numbers, strings, True/False/None, tuples, lists, dicts, sets, and dict(key=value, ...) "
           "with literal values")


class LiteralError(ValueError):
    """A string that is not a literal (or ``dict(...)`` of literals)."""


def _convert(node: ast.AST, what: str, text: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        items = [_convert(e, what, text) for e in node.elts]
        return tuple(items) if isinstance(node, ast.Tuple) else (set(items) if isinstance(node, ast.Set) else items)
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise LiteralError(f"{what}: '**' unpacking is not allowed in {text!r}; allowed: {ALLOWED}")
        return {_convert(k, what, text): _convert(v, what, text) for k, v in zip(node.keys, node.values)}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _convert(node.operand, what, text)
        if isinstance(value, (int, float, complex)) and not isinstance(value, bool):
            return -value if isinstance(node.op, ast.USub) else +value
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict"
            and len(node.args) <= 1 and all(kw.arg is not None for kw in node.keywords)):
        out: dict[Any, Any] = {}
        if node.args:
            base = _convert(node.args[0], what, text)
            if not isinstance(base, dict):
                raise LiteralError(f"{what}: dict() takes a literal mapping before its keywords in {text!r}")
            out.update(base)
        out.update({kw.arg: _convert(kw.value, what, text) for kw in node.keywords})
        return out
    snippet = ast.get_source_segment(text, node) or type(node).__name__
    raise LiteralError(f"{what}: {snippet[:80]!r} is not a literal in {text[:120]!r}; allowed: {ALLOWED}")


def parse_literal(text: str, what: str = "value") -> Any:
    """The value of ``text`` as a literal (see the module docstring); ``what`` names the argument in errors."""
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise LiteralError(f"{what}: {text[:120]!r} does not parse ({exc.msg}); allowed: {ALLOWED}") from None
    return _convert(tree.body, what, text.strip())


_BARE_WORD = re.compile(r"[A-Za-z0-9_.:/+-]+")


def parse_value(text: str, what: str = "value") -> Any:
    """A command-line value: a literal when it parses (1, 0.5, True, 'x', [1, 2], dict(a=1)), else a bare word.

    Never evaluated as code (:func:`parse_literal`). A word without brackets or quotes (``MirrorMlpPolicy``,
    ``paper``) is the string itself; anything else that is not a literal is refused with an error naming ``what``.
    """
    try:
        return parse_literal(text, what)
    except LiteralError:
        word = {"true": True, "false": False, "none": None}.get(text.lower(), text)
        if isinstance(word, str) and not _BARE_WORD.fullmatch(text):
            raise
        return word


def split_pair(item: str, what: str) -> tuple[str, str]:
    """``K=V`` as (name, value text); ``what`` is the flag without its dashes, for the error."""
    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise ValueError(f"--{what} takes K=V pairs (a name, '=', a value); got {item!r}")
    return key, value.strip()


def once_each(pairs: Iterable[tuple[str, Any]], what: str) -> dict[str, Any]:
    """The pairs of a repeatable flag as a dict; a key given twice is refused, not silently overwritten."""
    pairs = list(pairs)
    twice = sorted(k for k, n in Counter(k for k, _ in pairs).items() if n > 1)
    if twice:
        raise ValueError(f"--{what} given more than once for {twice}; give each key once")
    return dict(pairs)


def parse_pair(item: str, what: str, *, bare_words: bool = True) -> tuple[str, Any]:
    """One ``K=V``: the name and its value (:func:`parse_value`, or :func:`parse_literal` without bare words)."""
    key, text = split_pair(item, what)
    return key, (parse_value if bare_words else parse_literal)(text, f"--{what} {key}")


def parse_kv(items: Iterable[str] | None, what: str = "env-kwargs", *, bare_words: bool = True) -> dict[str, Any]:
    """``K=V`` items of the flag ``--what`` as a dict (each key once)."""
    return once_each((parse_pair(item, what, bare_words=bare_words) for item in items or []), what)
