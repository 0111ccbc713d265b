"""Every argument of the wheel-leg envs, and every reset option, checked by type and range at the door.

Each env module holds the one table of what each of its constructor arguments may be (``ARGUMENTS`` in
``envs/base.py``, ``envs/course_v0.py``, ``envs/insitu_v0.py``, built from the rules here); the envs call
:func:`check_arguments` first thing in ``__init__``, so a bad value raises :class:`EnvArgumentError` (a
``ValueError`` and a ``TypeError``) whose one-line message names the argument, the value and what is
allowed, before any model is built, instead of a ``ZeroDivisionError`` at ``reset()`` or a NaN reward at
every step. The terrain argument is checked by :func:`wheelleg_env.terrain.make_terrain`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


class EnvArgumentError(ValueError, TypeError):
    """A wheel-leg env argument or reset option of the wrong type or out of range (names it and the range)."""


@dataclass(frozen=True)
class Real:
    """A finite real number in an interval (``None`` too when ``optional``); ``unit`` for the message."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    optional: bool = False
    integer: bool = False

    def allowed(self) -> str:
        kind = "an int" if self.integer else "a finite number"
        rng = f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        return f"{kind} in {rng}{' ' + self.unit if self.unit else ''}{' or None' if self.optional else ''}"

    def ok(self, v: Any) -> bool:
        if v is None:
            return self.optional
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            return False
        if self.integer and not isinstance(v, numbers.Integral):
            return False
        f = float(v)
        if not math.isfinite(f):
            return False
        above = f > self.lo if self.lo_open else f >= self.lo
        below = f < self.hi if self.hi_open else f <= self.hi
        return above and below


@dataclass(frozen=True)
class Flag:
    """``True`` or ``False`` (a numpy bool too); ``also``: another allowed type, by name, e.g. a config object."""

    also: type | None = None

    def allowed(self) -> str:
        return "True or False" + (f" or a {self.also.__name__}" if self.also else "")

    def ok(self, v: Any) -> bool:
        import numpy as np

        return isinstance(v, (bool, np.bool_)) or (self.also is not None and isinstance(v, self.also))


@dataclass(frozen=True)
class Choice:
    """One of ``choices`` (compared with ``==``, type included)."""

    choices: tuple[Any, ...]

    def allowed(self) -> str:
        return "one of " + ", ".join(repr(c) for c in self.choices)

    def ok(self, v: Any) -> bool:
        return any(type(v) is type(c) and v == c for c in self.choices)


@dataclass(frozen=True)
class Instance:
    """An instance of ``cls`` (or None when ``optional``)."""

    cls: type | tuple[type, ...]
    optional: bool = False

    def allowed(self) -> str:
        classes = self.cls if isinstance(self.cls, tuple) else (self.cls,)
        return f"a {' or '.join(c.__name__ for c in classes)}" + (" or None" if self.optional else "")

    def ok(self, v: Any) -> bool:
        return (v is None and self.optional) or isinstance(v, self.cls)


def check_value(name: str, value: Any, rule: Any, what: str = "argument") -> None:
    """Raise :class:`EnvArgumentError` when ``value`` does not satisfy ``rule``."""
    if not rule.ok(value):
        raise EnvArgumentError(f"{what} {name}={value!r} ({type(value).__name__}): allowed {rule.allowed()}")


def check_arguments(rules: Mapping[str, Any], values: Mapping[str, Any]) -> None:
    """Check each of ``values`` (argument name -> value) against its rule in ``rules`` (an env's
    ``ARGUMENTS``); names without a rule are left to Python (``TypeError: unexpected keyword argument``)."""
    for name, value in values.items():
        rule = rules.get(name)
        if rule is not None:
            check_value(name, value, rule)


#: Reset options of WheelLeg-InSitu-v0 (the case is checked against its table separately).
START_ANGLE = Real(-45.0, 45.0, unit="deg", optional=True)


def check_seed(seed: Any) -> None:
    """``reset(seed=...)``: None or an int >= 0 (what numpy's generator takes)."""
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0):
        raise EnvArgumentError(f"reset seed={seed!r} ({type(seed).__name__}): allowed an int >= 0 or None")


__all__ = ["ENV_ARGUMENT_DOC", "Choice", "EnvArgumentError", "Flag", "Instance", "Real", "START_ANGLE", "check_arguments", "check_seed", "check_value",
           "env_arguments"]

#: Where the docstrings point for the ranges.
ENV_ARGUMENT_DOC = "wheelleg_env.envs.checks.env_arguments"
