"""Scripted controllers for the wheel-leg benchmark behind one SB3-style ``predict``: PID, NSGA-II, the paper's
full pose-control system and the exact inverse, plus the geometric bounds no controller can beat.

``make_controller(name, robot, **params)`` builds one of :data:`CONTROLLER_NAMES`; :mod:`baselines.bound`
gives the stroke-limited minimum tilt over terrain and the speed-limited minimum in-situ leveling time.
"""

from baselines.base import CONTROLLER_NAMES, Controller, controller_class, make_controller, percentile_stats
from baselines.bound import insitu_min_time_s, min_tilt_rad

__all__ = [
    "CONTROLLER_NAMES",
    "Controller",
    "controller_class",
    "make_controller",
    "percentile_stats",
    "insitu_min_time_s",
    "min_tilt_rad",
]
