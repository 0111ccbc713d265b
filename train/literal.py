"""A literal parser for hyper-parameter strings: Python literals plus ``dict(key=value, ...)``, never code.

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
from typing import Any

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
