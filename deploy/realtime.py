"""Real-time helpers of the fixed-rate loops: the garbage collector kept out of the ticks, and timing figures.

**The collector.** CPython's cyclic collector runs whenever allocations pass a threshold, in whatever code is
running then; a full collection over the ~10^6 objects of a process that has imported torch, MuJoCo and
gymnasium takes tens of milliseconds (39 ms was measured in a tick), which is two control periods and most of
the 40 ms staleness slack. :class:`TickGc` therefore

1. collects once and ``gc.freeze()``\\ s everything alive after start-up (imports, the model, the env), so no
   later collection scans it;
2. turns automatic collection off;
3. collects between ticks (:meth:`TickGc.between_ticks`, called by the loop after its tick's work, before it
   sleeps): the youngest generation every tick, all of them every ``full_every`` ticks, and freezes what
   survives a full collection (objects made while warming up, e.g. compiled kernels on the first step, would
   otherwise be rescanned by every full collection: ~25 ms each was measured). What is left to scan is only
   what the loop allocated since the last full pass, so these collections are short; their times are
   reported (``timing.gc.collect_ms``).

It is a process-wide, reference-counted switch: the runner and a simulated robot on another thread of the same
process may both hold it; the collector is restored when the last one leaves.

**Timing.** :class:`Histogram` keeps a fixed-size histogram (bounded memory, any run length) of the tick
period, the lateness of each tick against its deadline and the compute time of each tick, from which the run
report gives p50 / p99 / max.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from typing import Any

import numpy as np


class TickGc:
    """The collector frozen after start-up and run between ticks (see the module docstring)."""

    _lock = threading.Lock()
    _holders = 0
    _was_enabled = True

    def __init__(self, full_every: int = 250):
        if not (isinstance(full_every, int) and full_every >= 1):
            raise ValueError(f"full_every must be an int >= 1 (ticks); got {full_every!r}")
        self.full_every = full_every
        self._ticks = 0
        self.collect_s = Histogram(bin_s=1e-5, max_s=0.2)
        self.collected = 0

    def __enter__(self) -> "TickGc":
        cls = type(self)
        with cls._lock:
            if cls._holders == 0:
                cls._was_enabled = gc.isenabled()
                gc.collect()
                gc.freeze()
                gc.disable()
            cls._holders += 1
        return self

    def __exit__(self, *exc: Any) -> None:
        cls = type(self)
        with cls._lock:
            cls._holders -= 1
            if cls._holders == 0:
                gc.unfreeze()
                if cls._was_enabled:
                    gc.enable()

    def freeze_now(self) -> None:
        """Collect everything and freeze what survives, now: for a loop whose start-up went on after the first
        holder froze the heap, so that its first full pass between ticks does not scan that start-up (the
        simulated robot's reset: 20-27 ms measured, a 31-37 ms period ~1.2 s into its run)."""
        gc.collect()
        gc.freeze()

    @classmethod
    def freeze_if_held(cls) -> None:
        """:meth:`freeze_now` where some loop holds the collector (a ``TickGc`` is entered); nothing otherwise."""
        with cls._lock:
            held = cls._holders > 0
        if held:
            gc.collect()
            gc.freeze()

    def between_ticks(self) -> None:
        """Collect the young generation (every ``full_every`` ticks: all of them) and time it."""
        self._ticks += 1
        full = self._ticks % self.full_every == 0
        t0 = time.perf_counter()
        self.collected += gc.collect(2 if full else 0)
        if full:
            gc.freeze()  # what survived a full collection is long-lived (warm-up, caches): no later pass rescans it
        self.collect_s.add(time.perf_counter() - t0)


class Histogram:
    """Non-negative durations (s) in fixed bins of ``bin_s`` up to ``max_s`` (larger ones in the last bin),
    with the exact maximum: bounded memory for a run of any length; quantiles to one bin."""

    def __init__(self, bin_s: float = 1e-5, max_s: float = 1.0):
        self.bin_s = float(bin_s)
        self.counts = np.zeros(int(math.ceil(max_s / bin_s)) + 1, dtype=np.int64)
        self.n = 0
        self.max_s = 0.0
        self.sum_s = 0.0

    def add(self, value_s: float) -> None:
        v = max(0.0, float(value_s))
        self.counts[min(int(v / self.bin_s), self.counts.size - 1)] += 1
        self.n += 1
        self.sum_s += v
        if v > self.max_s:
            self.max_s = v

    def quantile(self, q: float) -> float | None:
        """The upper edge of the bin holding the ``q`` quantile (s), capped at the maximum; None if empty."""
        if self.n == 0:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q * self.n)))
        return min((k + 1) * self.bin_s, self.max_s)

    def summary_ms(self) -> dict[str, float | int | None]:
        """``{"n", "p50", "p99", "max", "mean"}`` in ms (None when empty)."""
        def ms(v: float | None) -> float | None:
            return None if v is None else round(v * 1e3, 4)

        return {
            "n": self.n,
            "p50": ms(self.quantile(0.5)),
            "p99": ms(self.quantile(0.99)),
            "max": ms(self.max_s) if self.n else None,
            "mean": ms(self.sum_s / self.n) if self.n else None,
        }


class TickTiming:
    """Per-tick timing of a fixed-rate loop: period between tick starts, lateness against the deadline, compute.

    A period longer than ``stall_factor`` nominal periods is a *stall*: counted, and the first ``max_stalls`` are
    kept with when they began and, where the loop passes them (``parts``, seconds), what the time went to (the
    simulated robot: its compute, its collector and how late its sleeps woke), so a report says whether a stall
    was the loop's own work or the scheduler's.
    """

    def __init__(self, period_s: float, stall_factor: float = 1.5, max_stalls: int = 20):
        self.period_s = float(period_s)
        self.period = Histogram(bin_s=1e-5, max_s=0.5)
        self.period_error = Histogram(bin_s=1e-5, max_s=0.5)  # |period - nominal|: the jitter
        self.lateness = Histogram(bin_s=1e-5, max_s=0.5)
        self.compute = Histogram(bin_s=1e-5, max_s=0.5)
        self._last_start: float | None = None
        self._first_start: float | None = None
        self.longest_period_at_s: float | None = None  # when the longest period began, from the first tick
        self.stall_s = float(stall_factor) * self.period_s
        self.max_stalls = int(max_stalls)
        self.stall_count = 0
        self.stalls: list[dict[str, float]] = []

    def tick(self, start_s: float, deadline_s: float, compute_s: float,
             parts: dict[str, float] | None = None) -> None:
        if self._first_start is None:
            self._first_start = start_s
        if self._last_start is not None:
            p = start_s - self._last_start
            if p > self.period.max_s:
                self.longest_period_at_s = self._last_start - self._first_start
            self.period.add(p)
            self.period_error.add(abs(p - self.period_s))
            if p > self.stall_s:
                self.stall_count += 1
                if len(self.stalls) < self.max_stalls:
                    entry = {"at_s": round(self._last_start - self._first_start, 3), "period_ms": round(p * 1e3, 3)}
                    entry.update({f"{k}_ms": round(v * 1e3, 3) for k, v in (parts or {}).items()})
                    self.stalls.append(entry)
        self._last_start = start_s
        self.lateness.add(start_s - deadline_s)
        self.compute.add(compute_s)

    def report(self) -> dict[str, Any]:
        return {
            "nominal_period_ms": round(self.period_s * 1e3, 4),
            "tick_period_ms": self.period.summary_ms(),
            "tick_jitter_ms": self.period_error.summary_ms(),
            "tick_lateness_ms": self.lateness.summary_ms(),
            "compute_ms": self.compute.summary_ms(),
            "longest_period_at_s": None if self.longest_period_at_s is None else round(self.longest_period_at_s, 3),
            "stalls": {"over_ms": round(self.stall_s * 1e3, 4), "count": self.stall_count, "first": list(self.stalls)},
        }





def set_realtime_priority(priority: int) -> None:
    """Run this thread (and the threads it starts later) under ``SCHED_FIFO`` at ``priority`` (1-99), so
    ordinary processes on the same cores cannot preempt the control loop. Needs root, ``CAP_SYS_NICE`` or an
    ``rtprio`` limit (``ulimit -r``) of at least ``priority``; the loops sleep between ticks, so they take only
    their compute time from the other processes (and the kernel keeps 5% for them: ``sched_rt_runtime_us``)."""
    import os

    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 99:
        raise ValueError(f"--rt-priority must be an int in [1, 99] (SCHED_FIFO); got {priority!r}")
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError("--rt-priority needs Linux (os.sched_setscheduler, SCHED_FIFO)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ValueError(f"--rt-priority {priority}: not permitted (needs root, CAP_SYS_NICE or `ulimit -r` >= "
                         f"{priority}); run without it, or under `chrt -f {priority}`") from None
__all__ = ["Histogram", "TickGc", "TickTiming", "set_realtime_priority"]
