"""Evaluation of posture controllers: scenarios, the one evaluation loop, metrics, reports, plots, rerun files.

``evaluate(controller, scenario)`` scores anything that predicts (a baseline by name, ``policy:PATH``, or an
object) on a named scenario (:data:`wheelleg.eval.scenarios.SCENARIO_NAMES`); ``wheelleg.eval.benchmark.run_benchmark`` scores
them all and writes a markdown report. The ``wheelleg eval`` and ``wheelleg benchmark`` commands are in
:mod:`wheelleg.eval.cli`.
"""

from wheelleg.eval.runner import Bounds, EvalResult, evaluate
from wheelleg.eval.scenarios import SCENARIO_NAMES, get_scenario

__all__ = ["evaluate", "EvalResult", "Bounds", "get_scenario", "SCENARIO_NAMES"]
