"""The cylinders' deadband and backlash, handled in front of them, as a practitioner fields a stepper-driven
ball-screw cylinder: every scripted controller takes ``deadband_m_s`` and ``backlash_m`` (both 0 by default:
the plain controller, its commands sent as they are).

``deadband_m_s`` (m/s, the stepper's start speed ``d``: a slower command does not move the cylinder, a faster
    one moves it at its speed)
    a command slower than ``d`` is raised to ``d`` (in its direction), so that it moves the rod rather than
    nothing; the controller's feedback takes back what that over-delivers. A command under :data:`ZERO_SHARE`
    of ``d`` stays 0 (the controller holds: the sensors' noise must not chatter the cylinder between +-``d``).
``backlash_m`` (m, the play between the screw and the rod: a reversal moves the rod only once the screw has
    crossed it)
    the backlash inverse with a model of where the screw is in the play (its start: the middle, where the
    robot as built starts it, ``wheelleg_env.envs.realistic``): a command that moves the rod one way first
    takes up what is left of the play that way, at up to the speed limit (a few periods at most: 0.3 mm at
    30 mm/s is one 20 ms period), then moves on at the commanded speed.

Both take the preset's values (``wheelleg_env.realism``: ``cylinder_deadband_m_s``, ``cylinder_backlash_m``), its
nominal ones or what ``wheelleg sysid`` fitted for the robot at hand: a compensation for more play than the robot
has over-drives each reversal, and one for less leaves the rest of it. Its state (where the screw is in the play)
restarts with the controller.
"""

from __future__ import annotations

import numpy as np

#: The parameters (and their allowed ranges) every scripted controller takes for its cylinders' compensation.
COMPENSATION_PARAMS: dict[str, tuple[float, float]] = {
    "deadband_m_s": (0.0, 0.01),
    "backlash_m": (0.0, 0.005),
}
#: A command below this share of the deadband stays 0 (held) rather than being raised to the start speed.
ZERO_SHARE = 0.1


class ActuatorCompensation:
    """The compensation of one controller copy's four cylinders (its own state, reset with it)."""

    def __init__(self, deadband_m_s: float, backlash_m: float, speed_limit_m_s: float, dt_s: float) -> None:
        self.deadband_m_s, self.backlash_m = float(deadband_m_s), float(backlash_m)
        self.speed_limit_m_s, self.dt_s = float(speed_limit_m_s), float(dt_s)
        if not 0.0 <= self.deadband_m_s < self.speed_limit_m_s:
            raise ValueError(f"deadband_m_s must be in [0, the speed limit {self.speed_limit_m_s:g} m/s); got "
                             f"{deadband_m_s!r}")
        self.reset()

    def reset(self) -> None:
        """A new episode: the screws in the middle of their play."""
        #: where each screw is in its play (m): 0 at the rod's lower contact, ``backlash_m`` at its upper one
        self.gap_m = np.full(4, 0.5 * self.backlash_m)

    def __call__(self, speed_m_s: np.ndarray) -> np.ndarray:
        """The speeds (m/s) to send for the wanted rod speeds ``speed_m_s`` (4,), within the speed limit."""
        v = np.asarray(speed_m_s, dtype=float)
        vmax, dt = self.speed_limit_m_s, self.dt_s
        if self.backlash_m > 0.0:
            # the screw first crosses what is left of the play in the direction of the command
            v = v + np.where(v > 0, self.backlash_m - self.gap_m, np.where(v < 0, -self.gap_m, 0.0)) / dt
        if self.deadband_m_s > 0.0:
            d = self.deadband_m_s
            mag = np.abs(v)
            v = np.where(mag < ZERO_SHARE * d, 0.0, np.sign(v) * np.maximum(mag, d))
        v = np.clip(v, -vmax, vmax)
        if self.backlash_m > 0.0:  # the screw moves by what is sent: inside the play it moves the gap
            self.gap_m = np.clip(self.gap_m + v * dt, 0.0, self.backlash_m)
        return v
