"""Scripted controllers for the wheel-leg benchmark behind one SB3-style ``predict``: PID, NSGA-II, the paper's
full pose-control system, the exact inverse and the model-predictive controller.

``make_controller(name, robot, **params)`` builds one of :data:`CONTROLLER_NAMES`. The bounds no controller can
beat are in :mod:`wheelleg.bounds`; learned policies and controller specs in :mod:`wheelleg.learned`.
"""

from wheelleg.baselines.base import CONTROLLER_NAMES, Controller, controller_class, make_controller, percentile_stats

__all__ = [
    "CONTROLLER_NAMES",
    "Controller",
    "controller_class",
    "make_controller",
    "percentile_stats",
]
