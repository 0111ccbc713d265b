"""Injected clocks for the deploy runner and the simulated robot (STYLE: the clock is injected).

- :class:`MonotonicClock`: ``time.monotonic`` and ``time.sleep``: real time, for hardware and ``sim-robot``.
- :class:`LockstepClock`: simulated time that moves only when the runner sleeps; each ``sleep_until`` first
  runs the registered hooks (the simulated robot stepping its physics up to that time), so a whole
  software-in-the-loop run is deterministic and runs as fast as the CPU allows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now_s(self) -> float:
        """Monotonic time (s)."""

    def sleep_until(self, t_s: float) -> None:
        """Return at (or after) time ``t_s``."""


class MonotonicClock:
    """Real time from ``time.monotonic``."""

    name = "monotonic"

    def now_s(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class LockstepClock:
    """Simulated time; ``sleep_until`` advances it and runs the hooks (e.g. ``SimRobot.advance_to``)."""

    name = "lockstep"

    def __init__(self, start_s: float = 0.0):
        self._t = float(start_s)
        self.hooks: list[Callable[[float], None]] = []

    def add_hook(self, hook: Callable[[float], None]) -> None:
        self.hooks.append(hook)

    def now_s(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t:
            self._t = float(t_s)
        for hook in self.hooks:
            hook(self._t)

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` pass (e.g. a slow controller in a test)."""
        self.sleep_until(self._t + dt_s)
