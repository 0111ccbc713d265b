"""Command-line flags and recipe files from the config dataclasses: each default and help text written once.

:func:`add_dataclass_arguments` walks a dataclass's fields and adds one flag per field, ``--<prefix><name>``
with dashes, its help the field's docstring (the string literal under it) and its default the field's; a
nested config dataclass (``TrainConfig.imitation``) gets its own prefix (``--imitation-rounds``). Flags leave
nothing in the namespace unless given, so :func:`given_values` returns only what the command line set, to be
laid over a recipe (:func:`load_recipe`, ``train/recipes/<name>.yml``) that is laid over the defaults;
:func:`config_from_dict` builds the dataclass from the result, checking every key and value type.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Callable, Union

import yaml

#: ``train/recipes/<name>.yml``
RECIPES_DIR = Path(__file__).parent / "recipes"
#: argparse dest of a nested field: ``<outer>__<inner>``
_SEP = "__"


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (``name: type = default`` then a string literal)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    """``X | None`` -> (X, True); anything else -> (tp, False)."""
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _nested_dataclass(tp: Any) -> type | None:
    inner, _ = _unwrap_optional(tp)
    return inner if dataclasses.is_dataclass(inner) and isinstance(inner, type) else None


def _scalar(tp: type, optional: bool, what: str) -> Callable[[str], Any]:
    """A parser of one command-line word into ``tp`` (``none`` -> None where the field may be None)."""

    def parse(text: str) -> Any:
        if optional and text.lower() == "none":
            return None
        try:
            return tp(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{what} takes {tp.__name__}{' or none' if optional else ''}; got {text!r}"
            ) from None

    return parse


def _default_text(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return repr(f.default)
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return repr(f.default_factory())  # type: ignore[misc]
    return "required"


def add_dataclass_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    prefix: str = "",
    dest_prefix: str = "",
    skip: tuple[str, ...] = (),
) -> None:
    """One flag per field of ``cls`` (nested config dataclasses recursively, their flags prefixed by the field's
    name). Field metadata ``aliases`` (a tuple of flags) adds other names, ``choices`` the allowed values."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        tp = hints[f.name]
        nested = _nested_dataclass(tp)
        flag = f"--{prefix}{f.name.replace('_', '-')}"
        dest = f"{dest_prefix}{f.name}"
        if nested is not None:
            add_dataclass_arguments(parser, nested, prefix=f"{prefix}{f.name.replace('_', '-')}-",
                                    dest_prefix=f"{dest}{_SEP}")
            continue
        names = [flag, *f.metadata.get("aliases", ())]
        help_text = f"{docs.get(f.name, '')} (default: {_default_text(f)})".strip()
        kw: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS, "help": help_text.replace("%", "%%")}
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        inner, optional = _unwrap_optional(tp)
        origin = typing.get_origin(inner)
        if inner is bool and f.name.startswith("no_") and f.default is False:
            parser.add_argument(*names, action="store_true", **kw)  # already a negation: --no-mix
        elif inner is bool:
            parser.add_argument(*names, action=argparse.BooleanOptionalAction, **kw)
        elif origin is tuple:
            item = typing.get_args(inner)[0]
            parser.add_argument(*names, nargs="*", type=_scalar(item, False, flag), metavar="X", **kw)
        elif inner is dict or origin is dict:
            parser.add_argument(*names, nargs="*", metavar="K=V", **kw)
        elif inner in (int, float, str):
            parser.add_argument(*names, type=_scalar(inner, optional, flag), metavar=inner.__name__.upper(), **kw)
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: no flag for type {tp!r}")


def given_values(
    args: argparse.Namespace, cls: type, parse_mapping: Callable[[list[str], str], dict[str, Any]], prefix: str = ""
) -> dict[str, Any]:
    """The fields of ``cls`` the command line set, nested as the dataclasses are (tuples made, the ``K=V`` words
    of a mapping field turned into a dict by ``parse_mapping(words, flag name)``)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        dest = f"{prefix}{f.name}"
        nested = _nested_dataclass(hints[f.name])
        if nested is not None:
            inner = given_values(args, nested, parse_mapping, f"{dest}{_SEP}")
            if inner:
                out[f.name] = inner
            continue
        if not hasattr(args, dest):
            continue
        value = getattr(args, dest)
        inner_tp, _ = _unwrap_optional(hints[f.name])
        if inner_tp is dict or typing.get_origin(inner_tp) is dict:
            value = parse_mapping(value, dest.replace(_SEP, "-").replace("_", "-"))
        elif typing.get_origin(inner_tp) is tuple:
            value = tuple(value)
        out[f.name] = value
    return out


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` laid over ``base``, nested mappings merged key by key (a flag's ``--hyperparams K=V`` overrides
    that key of the recipe's hyper-parameters and keeps the others)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _coerce(value: Any, tp: Any, what: str) -> Any:
    inner, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ValueError(f"{what} may not be null")
    if inner is bool:
        if isinstance(value, bool):
            return value
    elif inner is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif inner is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif inner is str:
        if isinstance(value, str):
            return value
    elif typing.get_origin(inner) is tuple:
        if isinstance(value, (list, tuple)):
            item = typing.get_args(inner)[0]
            return tuple(_coerce(v, item, f"{what}[{i}]") for i, v in enumerate(value))
    elif inner is dict or typing.get_origin(inner) is dict:
        if isinstance(value, dict):
            return dict(value)
    elif inner is Any:
        return value
    else:
        return value
    raise ValueError(f"{what} must be {getattr(inner, '__name__', inner)}; got {value!r}")


def config_from_dict(cls: type, values: dict[str, Any], what: str = "") -> Any:
    """``cls(**values)`` with nested config dataclasses built from nested dicts, every key checked (an unknown
    one is an error naming the allowed ones) and every value coerced to its field's type (5 -> 5.0 for a
    float field, a list -> a tuple)."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        where = f" in {what}" if what else ""
        raise ValueError(f"unknown key(s) {unknown}{where}; allowed: {names}")
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        path = f"{what}.{name}" if what else name
        nested = _nested_dataclass(hints[name])
        if nested is not None and isinstance(value, dict):
            kwargs[name] = config_from_dict(nested, value, path)
        else:
            kwargs[name] = _coerce(value, hints[name], path)
    return cls(**kwargs)


def recipe_names() -> list[str]:
    return sorted(p.stem for p in RECIPES_DIR.glob("*.yml"))


def load_recipe(name: str) -> dict[str, Any]:
    """The recipe ``name`` (``train/recipes/<name>.yml``) or a YAML file path, as a dict of config fields."""
    path = Path(name)
    if path.suffix not in (".yml", ".yaml"):
        path = RECIPES_DIR / f"{name}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"recipe {name!r} not found; allowed: {', '.join(recipe_names())} or a .yml path")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"recipe {path} must be a mapping of config fields; got {type(data).__name__}")
    return data
