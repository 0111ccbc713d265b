"""``wheelleg deploy --excite``: a safe identification manoeuvre of the cylinders, in situ, over the bus.

The manoeuvre is a :class:`~wheelleg.learned` style predictor like any controller (the runner gives it the bus's
30 observations, and its commands pass the runner's limiter: speed limit, stroke ends, the DBC's step), so with
``--sim`` it drives the simulated robot and with ``--log`` the bus log records it. It runs in phases:

0. **start** (``start_s``): zero commands, the robot at rest as it stands (the fit's start);
1. **level** (``level_s``): a levelling controller (``--controller``, default ``exact``) brings the body level
   from wherever it stands; the phase ends early once roll and pitch have stayed within 0.5 deg for 0.5 s;
2. **hold** (``hold_s``): zero commands, the robot at rest (the fit's reference for the sensor offsets);
3. **steps**: each cylinder in turn (or all four at once in the twist pattern, ``sequential=False``), a speed step out, a hold, a step back through a reversal (backlash), a
   hold, then a slow ramp through the start speed (deadband) and back;
4. **twist**: the diagonals against each other (rf and lr out, lf and rr in), held, then back: the load moves
   between the diagonals, which the soil's stiffness answers (sinkage);
5. **chirp**: all four cylinders in the twist pattern with a speed sine whose frequency sweeps
   ``chirp_hz`` over ``chirp_s`` (amplitude ``speed_m_s``), ending where it started (lag, delay);
6. **sweep**: all four cylinders together (the body rises and falls: no load moves between the diagonals) to
   ``-excursion_m``, then up to ``+excursion_m`` and back down with a speed that never reverses nor falls near
   the start speed, ``sweep_mean_m_s`` +- ``sweep_amp_m_s`` at a frequency sweeping ``sweep_hz``, then back to
   the start. A pure delay and a first-order lag shift a speed step alike (the same lost distance, speed x
   time); they part at higher frequencies, where the lag's gain falls (1 / sqrt(1 + (2 pi f tau)^2): 0.66 at
   6 Hz for 30 ms) and its phase saturates while the delay's grows. Without a reversal the play and the start
   speed stay out of it;
7. **rest**: zero commands until the run's ``--duration`` ends it.

Every excursion is planned in position (``excursion_m`` from the length each cylinder had when the manoeuvre
started, at most 20 mm; ``twist_m`` for the twist and the chirp) and speed (``speed_m_s`` <= the 30 mm/s limit), so the manoeuvre stays inside the stroke
by construction; the limiter stays the last guard. :meth:`ExcitationScript.duration_s` is how long the run's
``--duration`` must be for the whole manoeuvre.

The simulated robot as built (:class:`~wheelleg.deploy.sim_robot.EnvPlant` with a realism preset) sends the
realism model's sensor errors on the bus (the attitude sensor's bias, drift and noise, the length steps and
noise, the load cells' noise) with its sensor latency, as the robot would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import ObservationLayout

#: The phases, in order (the report's ``excite.phases``).
PHASES = ("start", "level", "hold", "steps", "twist", "chirp", "sweep", "rest")
#: The twist pattern: rf and lr out, lf and rr in (legs rf, lf, lr, rr).
TWIST = np.array([1.0, -1.0, 1.0, -1.0])
#: Level: |roll| and |pitch| below this (rad) for LEVEL_HOLD_S ends the levelling phase early.
LEVEL_TOL_RAD = math.radians(0.5)
LEVEL_HOLD_S = 0.5


@dataclass(frozen=True)
class ExcitationScript:
    """The manoeuvre's shape (module docstring). All speeds in m/s, lengths in m, times in s."""

    start_s: float = 0.5  # zero commands first: the robot at rest, the fit's reference for its start
    level_s: float = 3.0
    hold_s: float = 1.0
    speed_m_s: float = 0.02
    excursion_m: float = 0.012
    twist_m: float = 0.006  # the twist's and the chirp's excursion (the diagonals against each other: load moves)
    step_hold_s: float = 0.3
    ramp_peak_m_s: float = 0.004
    ramp_s: float = 1.0
    twist_hold_s: float = 0.8
    chirp_hz: tuple[float, float] = (0.3, 2.0)
    chirp_s: float = 3.0
    sweep_hz: tuple[float, float] = (1.0, 6.0)
    sweep_mean_m_s: float = 0.012
    sweep_amp_m_s: float = 0.008  # the sweep's speed stays in [mean - amp, mean + amp]: one direction, never slow
    rest_s: float = 0.5
    period_s: float = 0.02
    sequential: bool = True  # the steps one cylinder at a time; False: all four at once in the twist pattern

    def __post_init__(self) -> None:
        limit = RobotSpec().cylinder_speed_limit_m_s
        if not 0 < self.speed_m_s <= limit:
            raise ValueError(f"excitation speed_m_s must be in (0, {limit:g}] m/s (the cylinders' limit); "
                             f"got {self.speed_m_s:g}")
        if not 0 < self.excursion_m <= 0.02:
            raise ValueError(f"excitation excursion_m must be in (0, 0.02] m; got {self.excursion_m:g}")
        if not 0 < self.twist_m <= self.excursion_m:
            raise ValueError(f"excitation twist_m must be in (0, excursion_m]; got {self.twist_m:g}")
        if not 0 < self.ramp_peak_m_s <= self.speed_m_s:
            raise ValueError(f"excitation ramp_peak_m_s must be in (0, speed_m_s]; got {self.ramp_peak_m_s:g}")
        lo, hi = self.chirp_hz
        if not 0 < lo < hi <= 5.0:
            raise ValueError(f"excitation chirp_hz must be 0 < low < high <= 5 Hz; got {self.chirp_hz}")
        lo, hi = self.sweep_hz
        if not 0 < lo < hi <= 10.0:
            raise ValueError(f"excitation sweep_hz must be 0 < low < high <= 10 Hz; got {self.sweep_hz}")
        if not (0 <= self.sweep_amp_m_s < self.sweep_mean_m_s and self.sweep_mean_m_s + self.sweep_amp_m_s
                <= self.speed_m_s + 1e-12):
            raise ValueError(f"excitation sweep_mean_m_s +- sweep_amp_m_s must stay in (0, speed_m_s]; got "
                             f"{self.sweep_mean_m_s:g} +- {self.sweep_amp_m_s:g}")
        for k in ("start_s", "level_s", "hold_s", "step_hold_s", "ramp_s", "twist_hold_s", "chirp_s", "rest_s"):
            if not (math.isfinite(getattr(self, k)) and getattr(self, k) >= 0):
                raise ValueError(f"excitation {k} must be a finite number >= 0 s; got {getattr(self, k)}")

    # -- the plan: speed per tick (4,) after the level phase -------------------------------------------------
    def plan(self) -> tuple[np.ndarray, list[tuple[str, int]]]:
        """The scripted speeds (ticks x 4, m/s) from the end of levelling, and each phase's first tick."""
        dt = self.period_s
        rows: list[np.ndarray] = []
        marks: list[tuple[str, int]] = []

        def hold(seconds: float) -> None:
            rows.extend([np.zeros(4)] * int(round(seconds / dt)))

        def move(direction: np.ndarray, distance_m: float) -> None:
            """At speed_m_s along ``direction`` for ``distance_m`` (whole ticks; the last one shortened)."""
            n_full, rest = divmod(distance_m / (self.speed_m_s * dt), 1.0)
            rows.extend([direction * self.speed_m_s] * int(n_full))
            if rest > 1e-9:
                rows.append(direction * self.speed_m_s * rest)

        marks.append(("hold", 0))
        hold(self.hold_s)
        marks.append(("steps", len(rows)))
        for i in range(4 if self.sequential else 1):
            e = np.zeros(4)
            e[i] = 1.0
            if not self.sequential:
                e = TWIST.copy()
            move(e, self.excursion_m)
            hold(self.step_hold_s)
            move(-e, 2 * self.excursion_m)  # through the reversal, to the other side
            hold(self.step_hold_s)
            move(e, self.excursion_m)  # back through a second reversal
            hold(self.step_hold_s)
            # a slow triangle of speed through the start speed: out and back by the same distance
            n = max(2, int(round(self.ramp_s / dt)))
            tri = self.ramp_peak_m_s * (1.0 - np.abs(np.linspace(-1.0, 1.0, n)))
            for s in (1.0, -1.0):
                rows.extend(e * s * v for v in tri)
            hold(self.step_hold_s)
        marks.append(("twist", len(rows)))
        for s in (1.0, -1.0):
            move(s * TWIST, self.twist_m)
            hold(self.twist_hold_s)
            move(-s * TWIST, self.twist_m)
            hold(self.twist_hold_s)
        marks.append(("chirp", len(rows)))
        n = int(round(self.chirp_s / dt))
        t = np.arange(n) * dt
        f0, f1 = self.chirp_hz
        phase = 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / max(self.chirp_s, dt) * t * t)
        v = self.speed_m_s * np.sin(phase)
        # the sweep's excursion: never past excursion_m (the lowest frequency moves furthest)
        x = np.cumsum(v) * dt
        scale = min(1.0, self.twist_m / max(1e-12, float(np.max(np.abs(x)))))
        v *= scale
        rows.extend(TWIST * vi for vi in v)
        back = -float(np.sum(v)) * dt  # end where it started: the sweep's net excursion, moved back at speed
        if abs(back) > 1e-9:
            move(math.copysign(1.0, back) * TWIST, abs(back))
        marks.append(("sweep", len(rows)))
        up = np.ones(4)
        move(-up, self.excursion_m)
        f0, f1 = self.sweep_hz
        for sgn in (1.0, -1.0):  # up through the whole excursion, then down
            left, phase, t = 2 * self.excursion_m, 0.0, 0.0
            while left > 1e-12:
                # the frequency sweeps f0..f1 over the nominal travel time (2 excursion_m / mean)
                f = f0 + (f1 - f0) * min(1.0, t * self.sweep_mean_m_s / (2 * self.excursion_m))
                v = self.sweep_mean_m_s + self.sweep_amp_m_s * math.sin(phase)
                step = min(v * dt, left)
                rows.append(sgn * up * step / dt)
                left -= step
                phase += 2 * math.pi * f * dt
                t += dt
        move(up, self.excursion_m)
        marks.append(("rest", len(rows)))
        hold(self.rest_s)
        plan = np.array(rows) if rows else np.zeros((0, 4))
        return np.clip(plan, -self.speed_m_s, self.speed_m_s), marks

    def duration_s(self) -> float:
        """The run's ``--duration`` that holds the whole manoeuvre (the level phase at its longest)."""
        return self.start_s + self.level_s + len(self.plan()[0]) * self.period_s


class ExcitationController:
    """The manoeuvre as a predictor (``predict(obs) -> (action, state)``, actions in [-1, 1] of the speed limit).

    ``level``: the predictor that levels the robot first (its ``predict`` gets the same observation), or None to
    skip the level phase."""

    def __init__(self, script: ExcitationScript | None = None, level: Any = None, robot: RobotSpec | None = None):
        self.script = script or ExcitationScript()
        self.robot = robot or RobotSpec()
        self.level = level
        self.layout = ObservationLayout.default()
        self._plan, self._marks = self.script.plan()
        self.observation_space = getattr(level, "observation_space", None)
        self.action_space = getattr(level, "action_space", None)
        self.reset()

    def reset(self) -> None:
        self.tick = 0
        self._level_state: Any = None
        self._level_ok = 0
        self._level_first = True
        self._start: int | None = None if self.level is not None else int(round(self.script.start_s / self.script.period_s))
        self.phase_ticks: dict[str, int] = {"level": 0}
        reset = getattr(self.level, "reset", None)
        if callable(reset):
            reset()

    def phase(self) -> str:
        if self._start is None:
            return "level"
        k = self.tick - self._start
        name = "level"
        for n, first in self._marks:
            if k >= first:
                name = n
        return name

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=float).reshape(-1)
        dt = self.script.period_s
        limit = self.robot.cylinder_speed_limit_m_s
        if self.tick * dt < self.script.start_s - 1e-9:  # at rest first
            self.tick += 1
            return np.zeros(4), state
        if self._start is None:
            roll, pitch = float(self.layout.get(obs, "roll")[0]), float(self.layout.get(obs, "pitch")[0])
            level = abs(roll) < LEVEL_TOL_RAD and abs(pitch) < LEVEL_TOL_RAD
            self._level_ok = self._level_ok + 1 if level else 0
            if self._level_ok * dt >= LEVEL_HOLD_S or self.tick * dt >= self.script.start_s + self.script.level_s - 1e-9:
                self._start = self.tick
                self.phase_ticks["level"] = self.tick
            else:
                action, self._level_state = self.level.predict(obs, state=self._level_state,
                                                               episode_start=np.array([self._level_first]),
                                                               deterministic=True)
                self._level_first = False
                self.tick += 1
                return np.clip(np.asarray(action, dtype=float).reshape(4), -1.0, 1.0), state
        k = self.tick - self._start
        self.tick += 1
        speeds = self._plan[k] if k < len(self._plan) else np.zeros(4)
        return speeds / limit, state

    def run_stats(self) -> dict[str, Any]:
        """The manoeuvre as run (the report's ``controller_stats``)."""
        start = self._start
        return {"excite_phase": self.phase(), "excite_level_ticks": self.phase_ticks["level"],
                "excite_plan_ticks": len(self._plan),
                "excite_phases": {n: (None if start is None else (start + first) * self.script.period_s)
                                  for n, first in self._marks}}


__all__ = ["ExcitationController", "ExcitationScript", "PHASES"]
