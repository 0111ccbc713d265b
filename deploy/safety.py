"""Safety layer of the deploy runner: staleness, counters, plausibility, and the command limiter.

- :class:`StalenessMonitor`: each required message must have been *accepted* within its limit (default 3
  cycle times of its GenMsgCycleTime); the runner checks every control period and safe-stops on the first
  stale one, so a stale signal is acted on within one control period.
- :class:`CounterTracker`: a repeated alive counter means a frozen sender (frame rejected); a gap counts lost
  frames.
- :class:`Plausibility`: decoded values inside their DBC range can still be physically impossible (a length
  outside the stroke by more than a margin, a jump faster than the hardware can move); such a frame is
  rejected and counted, never used.
- :class:`CommandLimiter`: whatever the controller returns (NaN, inf, huge, wrong shape) becomes four finite
  speeds within the speed limit that never drive a cylinder past a stroke end.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from wheelleg.deploy.dbc import SENSOR_BINDINGS, FrameRejected, WheelLegDbc
from wheelleg_env.geometry import GRAVITY_M_S2
from wheelleg_env.realism import prototype
from wheelleg_env.robot import RobotSpec

#: Default staleness limit, in cycle times of each message.
STALE_CYCLES = 3.0


# --------------------------------------------------------------------------------------------------
# staleness and counters
# --------------------------------------------------------------------------------------------------
class StalenessMonitor:
    """Age of the last accepted frame of each required message against its limit (s)."""

    def __init__(self, limits_s: Mapping[str, float]):
        self.limits_s = dict(limits_s)
        self.last_s: dict[str, float] = {}

    @classmethod
    def from_dbc(cls, dbc: WheelLegDbc, messages: Iterable[str], stale_cycles: float = STALE_CYCLES) -> "StalenessMonitor":
        if not stale_cycles > 1.0:
            raise ValueError(f"stale_cycles must be > 1 (a frame is due every cycle); got {stale_cycles}")
        return cls({m: stale_cycles * dbc.cycle_time_s(m) for m in messages})

    def mark(self, message: str, t_s: float) -> None:
        if message in self.limits_s:
            self.last_s[message] = t_s

    def missing(self) -> list[str]:
        """Required messages never accepted."""
        return [m for m in self.limits_s if m not in self.last_s]

    def age_s(self, message: str, now_s: float) -> float:
        return now_s - self.last_s[message] if message in self.last_s else math.inf

    def stale(self, now_s: float) -> list[tuple[str, float]]:
        """(message, age in s) of every required message older than its limit (never-seen ones included)."""
        return [(m, self.age_s(m, now_s)) for m, lim in self.limits_s.items() if self.age_s(m, now_s) > lim + 1e-9]


class CounterTracker:
    """Alive-counter check per message: a repeat is rejected, a gap is counted as lost frames."""

    def __init__(self, modulo: int = 16):
        self.modulo = modulo
        self.last: dict[str, int] = {}
        self.lost_frames = 0

    def check(self, message: str, counter: int) -> int:
        """Number of frames lost before this one; raises FrameRejected on a repeated counter."""
        prev = self.last.get(message)
        if prev is not None and counter == prev:
            raise FrameRejected("counter_repeat", message, f"alive counter {counter} repeated (frozen sender)")
        return 0 if prev is None else (counter - prev - 1) % self.modulo

    def accept(self, message: str, counter: int) -> int:
        lost = self.check(message, counter)
        self.last[message] = counter
        self.lost_frames += lost
        return lost


# --------------------------------------------------------------------------------------------------
# plausibility
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldLimit:
    """Plausible band (SI) of one SensorFrame field and how fast it can physically change."""

    low: float
    high: float
    max_rate_per_s: float = math.inf  # SI unit per second
    jump_margin: float = 0.0  # SI: allowance on top of max_rate * dt (noise, quantisation)


#: The cylinders' length feedback: its white noise at the top of its datasheet class (the ``prototype`` realism
#: preset's ``length_noise_m`` range, 0.2-1 mm) and the DBC's resolution (0.01 mm).
LENGTH_NOISE_TOP_M = prototype()["length_noise_m"].high
LENGTH_RESOLUTION_M = 1e-5
#: The allowance for noise in a jump between two length readings: their difference has a standard deviation of
#: sqrt(2) x the noise, and a healthy sensor may be refused a frame but once in 10^6 (the two-sided normal
#: quantile, 4.89): 6.9 mm. The former 1 mm (2 standard deviations at the top of the class) refused 3-5 % of the
#: frames of a sensor that noisy (`wheelleg deploy --sim --excite` against draws of `prototype`: 25-85 a run).
LENGTH_JUMP_MARGIN_M = (NormalDist().inv_cdf(1 - 0.5e-6) * math.sqrt(2.0) * LENGTH_NOISE_TOP_M
                        + LENGTH_RESOLUTION_M)


def default_field_limits(robot: RobotSpec) -> dict[str, FieldLimit]:
    """What the robot can physically report (our choice, from the geometry; see each comment)."""
    g = robot.geometry
    deg = math.pi / 180.0
    weight_n = g.total_mass_kg * GRAVITY_M_S2
    v_max = robot.cylinder_speed_limit_m_s
    return {
        # the body tips over at 45 deg; 60 deg leaves room to see it happen
        "roll_rad": FieldLimit(-60 * deg, 60 * deg, max_rate_per_s=300 * deg, jump_margin=0.5 * deg),
        "pitch_rad": FieldLimit(-60 * deg, 60 * deg, max_rate_per_s=300 * deg, jump_margin=0.5 * deg),
        "roll_rate_rad_s": FieldLimit(-250 * deg, 250 * deg),
        "pitch_rate_rad_s": FieldLimit(-250 * deg, 250 * deg),
        # the stroke with 10 mm of margin; a cylinder moves at most 3x its speed limit, and two readings differ by
        # the feedback's noise on top (LENGTH_JUMP_MARGIN_M)
        "cylinder_length_m": FieldLimit(g.cylinder_min_m - 0.010, g.cylinder_max_m + 0.010, 3 * v_max,
                                        LENGTH_JUMP_MARGIN_M),
        "cylinder_speed_m_s": FieldLimit(-3 * v_max, 3 * v_max),
        "arm_angle_rad": FieldLimit(-(g.arm_range_rad + 5 * deg), g.arm_range_rad + 5 * deg, 120 * deg, 0.5 * deg),
        # a load cell can pull a little (tyre spring-back) and carry at most 4x the full-load weight
        "wheel_force_n": FieldLimit(-0.3 * weight_n, 4.0 * weight_n),
        "forward_speed_m_s": FieldLimit(-3.0, 3.0),
    }


class Plausibility:
    """Rejects a decoded frame whose values the robot cannot physically produce."""

    def __init__(self, dbc: WheelLegDbc, robot: RobotSpec, limits: Mapping[str, FieldLimit] | None = None):
        self.limits = dict(limits or default_field_limits(robot))
        self._by_message: dict[str, list[tuple[str, float, FieldLimit]]] = {}
        for b in SENSOR_BINDINGS:
            lim = self.limits[b.field]
            self._by_message.setdefault(b.message, []).append((b.signal, dbc.si_per_unit(b.message, b.signal), lim))
        self._last: dict[str, tuple[float, dict[str, float]]] = {}

    def check(self, message: str, values: Mapping[str, float], t_s: float) -> None:
        """Raise FrameRejected("implausible") when a value is outside its band or jumped too fast."""
        checks = self._by_message.get(message)
        if not checks:
            return
        last = self._last.get(message)
        for signal, si, lim in checks:
            v = values[signal] * si
            if not (lim.low <= v <= lim.high):
                raise FrameRejected(
                    "implausible", message, f"{signal} = {values[signal]:g} outside the plausible band "
                    f"[{lim.low / si:g}, {lim.high / si:g}]"
                )
            if last is not None and math.isfinite(lim.max_rate_per_s):
                dt = max(0.0, t_s - last[0])
                jump = abs(v - last[1][signal] * si)
                allowed = lim.max_rate_per_s * dt + lim.jump_margin
                if jump > allowed:
                    raise FrameRejected(
                        "implausible", message, f"{signal} jumped by {jump / si:g} in {dt * 1e3:.0f} ms; "
                        f"allowed {allowed / si:g}"
                    )

    def accept(self, message: str, values: Mapping[str, float], t_s: float) -> None:
        self._last[message] = (t_s, dict(values))


# --------------------------------------------------------------------------------------------------
# command limiter
# --------------------------------------------------------------------------------------------------
@dataclass
class LimitResult:
    """The speeds to send (m/s) and what the limiter had to do to get them."""

    speeds_m_s: np.ndarray
    invalid: bool = False  # the action was not four numbers: all zero
    nonfinite: int = 0  # components that were NaN/inf: zeroed
    saturated: int = 0  # components clamped to the speed limit
    stroke_limited: int = 0  # components cut to stay inside the stroke
    detail: str = ""


@dataclass
class CommandLimiter:
    """Action in [-1, 1]^4 -> cylinder speeds that respect the speed limit and the stroke ends.

    A component is cut so that the cylinder, moving at it for ``lookahead_s`` (the next command arrives one
    control period later), stays inside the stroke; at or past an end the component pushing further out is
    zero (a command back into the stroke is kept). The runner then rounds towards zero onto the DBC's step
    (:func:`quantize_toward_zero`), so quantisation can never increase a speed.
    """

    robot: RobotSpec
    bus_limit_m_s: float = math.inf  # the DBC's range of the speed command
    lookahead_s: float | None = None
    speed_limit_m_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.speed_limit_m_s = min(self.robot.cylinder_speed_limit_m_s, self.bus_limit_m_s)
        if self.lookahead_s is None:
            self.lookahead_s = self.robot.control_period_s
        if not (self.speed_limit_m_s > 0 and self.lookahead_s > 0):
            raise ValueError(
                f"speed limit {self.speed_limit_m_s} m/s and look-ahead {self.lookahead_s} s must be > 0"
            )

    def limit(self, action: object, lengths_m: np.ndarray) -> LimitResult:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            return LimitResult(np.zeros(4), invalid=True, detail=f"action is not numeric: {exc}")
        if a.size == 4 and a.shape != (4,) and a.ndim > 1 and all(n == 1 for n in a.shape[:-1]):
            a = a.reshape(4)  # a batch of one, as SB3 returns for a (1, 30) observation
        if a.shape != (4,):
            return LimitResult(np.zeros(4), invalid=True, detail=f"action shape {a.shape}; expected (4,)")
        finite = np.isfinite(a)
        a = np.where(finite, a, 0.0)
        v = a * self.speed_limit_m_s  # before clipping, so a huge action saturates
        saturated = int(np.count_nonzero(np.abs(v) > self.speed_limit_m_s))
        v = np.clip(v, -self.speed_limit_m_s, self.speed_limit_m_s)
        g = self.robot.geometry
        L = np.asarray(lengths_m, dtype=np.float64).reshape(4)
        hi = np.maximum(0.0, (g.cylinder_max_m - L) / self.lookahead_s)  # 0 at/after the top end
        lo = np.minimum(0.0, (g.cylinder_min_m - L) / self.lookahead_s)  # 0 at/after the bottom end
        hi = np.where(np.isfinite(L), hi, 0.0)
        lo = np.where(np.isfinite(L), lo, 0.0)
        cut = np.clip(v, lo, hi)
        stroke_limited = int(np.count_nonzero(cut != v))
        return LimitResult(
            cut, nonfinite=int(np.count_nonzero(~finite)), saturated=saturated, stroke_limited=stroke_limited
        )


def quantize_toward_zero(x: np.ndarray, step: float) -> np.ndarray:
    """``x`` on a grid of ``step``, rounded to the nearest step unless that would increase ``|x|``."""
    steps = np.round(np.asarray(x, dtype=np.float64) / step)
    over = np.abs(steps * step) > np.abs(x) + 1e-9 * step
    steps = np.where(over, steps - np.sign(steps), steps)
    return steps * step
