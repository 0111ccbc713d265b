"""Every argument of the wheel-leg envs, and every reset option, checked by type and range at the door.

:data:`ENV_ARGUMENTS` is the one table of what each constructor argument may be; the envs call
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

    cls: type
    optional: bool = False

    def allowed(self) -> str:
        return f"a {self.cls.__name__}" + (" or None" if self.optional else "")

    def ok(self, v: Any) -> bool:
        return (v is None and self.optional) or isinstance(v, self.cls)


def _base_arguments() -> dict[str, Any]:
    from wheelleg_env.envs.base import DomainRandomization, WheelLegBaseEnv
    from wheelleg_env.geometry import RobotGeometry

    weight = Real(0.0, 1e3)
    return {
        "terrain_kwargs": Instance(dict, optional=True),
        "cylinder_speed_limit_mm_s": Real(0.0, 200.0, lo_open=True, unit="mm/s"),
        "airborne_force_fraction": Real(0.0, 1.0, lo_open=True, hi_open=True),
        "airborne_time_limit_s": Real(0.0, 10.0, unit="s"),
        "com_height_danger_m": Real(0.0, 3.0, lo_open=True, unit="m"),
        "level_weight": weight,
        "level_scale_deg": Real(0.0, 90.0, lo_open=True, unit="deg"),
        "tilt_weight": weight,
        "virtual_leg_weight": weight,
        "com_height_weight": weight,
        "com_height_scale_m": Real(0.0, 10.0, lo_open=True, unit="m"),
        "action_rate_weight": weight,
        "terrain_preview": Flag(),
        "domain_randomization": Flag(also=DomainRandomization),
        "max_episode_s": Real(0.0, 86400.0, lo_open=True, unit="s", optional=True),
        "settle_s": Real(0.0, 10.0, unit="s"),
        "render_mode": Choice((None, *WheelLegBaseEnv.metadata["render_modes"])),
        "width": Real(1, 8192, unit="px", integer=True),
        "height": Real(1, 8192, unit="px", integer=True),
        "geometry": Instance(RobotGeometry),
    }


def env_arguments(env: str) -> dict[str, Any]:
    """The checks of ``"base"``, ``"course"`` or ``"insitu"``'s own arguments and the base's."""
    base = _base_arguments()
    if env == "base":
        return base
    if env == "course":
        return {**base, "speed_kmh": Real(0.0, 10.0, lo_open=True, unit="km/h"), "random_start": Flag()}
    if env == "insitu":
        from wheelleg_env.envs.insitu_v0 import CASES

        return {**base, "case": Choice(tuple(CASES)), "duration_s": Real(0.0, 120.0, lo_open=True, unit="s")}
    raise ValueError(f"unknown env {env!r}; allowed: base, course, insitu")


def check_value(name: str, value: Any, rule: Any, what: str = "argument") -> None:
    """Raise :class:`EnvArgumentError` when ``value`` does not satisfy ``rule``."""
    if not rule.ok(value):
        raise EnvArgumentError(f"{what} {name}={value!r} ({type(value).__name__}): allowed {rule.allowed()}")


def check_arguments(env: str, values: Mapping[str, Any]) -> None:
    """Check each of ``values`` (argument name -> value) against ``env``'s table; unknown names are left to
    Python (``TypeError: unexpected keyword argument``)."""
    rules = env_arguments(env)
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
