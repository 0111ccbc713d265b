"""Closed-loop choice among an imitation run's candidate policies (its final refits).

Two fits of the same DAgger samples that differ only in the minibatch order leave the action error the same to
a few percent and the closed loop not: on the paper course they differ by 0.5 deg of max pitch (the preview
policy's model card). The action error cannot tell them apart, so a :class:`Selection` runs each candidate in
closed loop on **validation scenarios drawn from training's own terrains** and keeps the best, as DAgger's
analysis has it (Ross et al., 2011: return the best policy of the sequence on validation). The evaluation's
unseen terrains (hills and fields from seed 1000 up) stay unseen; the validation's may have been trained on.

=====================  =====================================================================================
``course-paper``       the paper's course (training's ``mix`` drives it)
``course-diagonal``    its profile at 30 deg (also in the ``mix``)
``hills-train``        random hills on :data:`VALIDATION_HILLS_SEEDS` (980-999: training's hills)
=====================  =====================================================================================

Each candidate's figures (:data:`FIGURES` on every scenario) are read against a reference controller's
(``exact`` by default) on the same scenarios, each floored at :data:`FLOOR_DEG` (0.05 deg: the paper course's
roll target), so that a figure the reference holds to hundredths of a degree (the paper course's roll, a
contact transient) asks for 0.05, not for the hundredths. The best candidate is, first, the one above the
reference on the fewest figures (:func:`misses`: the learnt policies' targets ask a policy to beat ``exact`` on
every figure), and among those the one with the lowest :func:`score`, the mean of ``log(candidate / max(reference,
floor))`` (the geometric mean of the ratios). A candidate that tips over or strikes its body is never kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from wheelleg.eval.scenarios import Scenario, get_scenario, hills_scenario
from wheelleg.learned.predictor import ControllerSpec

#: The figures a candidate is scored on (``wheelleg eval`` summary keys, degrees).
FIGURES: tuple[str, ...] = ("max_abs_pitch_deg", "max_abs_roll_deg", "rms_pitch_deg", "rms_roll_deg")
#: Terrain seeds of ``hills-train``: twenty of training's hills (below 1000), none of the evaluation's; as many
#: as the evaluation's ``hills`` has, since its max is a tail figure (the first run's five validation seeds put a
#: candidate's max pitch 0.05 deg below exact's, and the twenty unseen ones 0.5 deg above it).
VALIDATION_HILLS_SEEDS: tuple[int, ...] = tuple(range(980, 1000))
#: Smallest reference value a figure is divided by, degrees.
FLOOR_DEG = 0.05
#: The validation scenarios :func:`validation_scenario` builds.
VALIDATION_SCENARIOS: tuple[str, ...] = ("course-paper", "course-diagonal", "hills-train")


def validation_scenario(name: str, max_episode_s: float | None = None) -> Scenario:
    """The validation scenario called ``name`` (one of :data:`VALIDATION_SCENARIOS`); ``max_episode_s``
    shortens its episodes (smoke tests)."""
    check_scenarios((name,))
    if name == "hills-train":
        return hills_scenario(VALIDATION_HILLS_SEEDS, max_episode_s=max_episode_s, name="hills-train")
    return get_scenario(name, max_episode_s=max_episode_s)


def check_scenarios(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` as a tuple, each checked (ValueError names the unknown one and the allowed), none twice."""
    names = tuple(names)
    for n in names:
        if n not in VALIDATION_SCENARIOS:
            raise ValueError(f"unknown validation scenario {n!r}; allowed: {', '.join(VALIDATION_SCENARIOS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a validation scenario is named twice: {list(names)}")
    return names


def figures(controller: str, scenarios: Sequence[str], controller_params: dict[str, Any] | None = None,
            evaluate: Callable[..., Any] | None = None, max_episode_s: float | None = None
            ) -> dict[str, dict[str, Any]]:
    """``controller``'s :data:`FIGURES` on each validation scenario, with ``failed`` (tip-over or body strike)."""
    if evaluate is None:  # (an injected one, a test's, gets the spec as given)
        from wheelleg.eval.runner import evaluate

        controller, controller_params = ControllerSpec.of(controller, controller_params), None  # parsed once
    out: dict[str, dict[str, Any]] = {}
    for name in check_scenarios(scenarios):
        res = evaluate(controller, validation_scenario(name, max_episode_s), progress=False,
                       controller_params=controller_params)
        s = res.summary
        out[name] = {k: float(s[k]) for k in FIGURES}
        out[name]["failed"] = bool(s.get("tip_over") or s.get("body_strike"))
    return out


def _ratios(candidate: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]],
            floor_deg: float) -> list[float] | None:
    """``candidate / max(reference, floor_deg)`` for every scenario and figure; None where the candidate failed
    a scenario or a figure is not finite."""
    if not (floor_deg > 0 and math.isfinite(floor_deg)):
        raise ValueError(f"floor_deg must be a finite number > 0; got {floor_deg}")
    missing = sorted(set(candidate) ^ set(reference))
    if missing:
        raise ValueError(f"candidate and reference figures cover different scenarios: {missing}")
    out = []
    for name, figs in candidate.items():
        if figs.get("failed"):
            return None
        for k in FIGURES:
            c, r = figs[k], reference[name][k]
            if not (math.isfinite(c) and math.isfinite(r)):
                return None
            out.append(max(c, 1e-9) / max(r, floor_deg))
    if not out:
        raise ValueError("no figures to score: name at least one validation scenario")
    return out


def misses(candidate: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]],
           floor_deg: float = FLOOR_DEG) -> int | None:
    """How many figures of ``candidate`` lie above ``max(reference, floor_deg)``; None where it failed."""
    ratios = _ratios(candidate, reference, floor_deg)
    return None if ratios is None else sum(r > 1.0 for r in ratios)


def score(candidate: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]],
          floor_deg: float = FLOOR_DEG) -> float:
    """Mean over the scenarios and :data:`FIGURES` of ``log(candidate / max(reference, floor_deg))``; infinity
    where the candidate failed a scenario (or a figure is not finite). Lower is better; 0 = the reference's."""
    ratios = _ratios(candidate, reference, floor_deg)
    return math.inf if ratios is None else sum(math.log(r) for r in ratios) / len(ratios)


def json_entry(entry: dict[str, Any]) -> dict[str, Any]:
    """A candidate's record for JSON: an infinite score (a failed candidate) as null."""
    return {**entry, "score": entry["score"] if math.isfinite(entry["score"]) else None}


@dataclass
class Selection:
    """The running record of a closed-loop choice: the reference's figures, then each candidate's."""

    scenarios: tuple[str, ...]
    reference: str = "exact"
    floor_deg: float = FLOOR_DEG
    max_episode_s: float | None = None
    evaluate: Callable[..., Any] | None = None
    reference_figures: dict[str, dict[str, Any]] | None = None
    candidates: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.scenarios = check_scenarios(self.scenarios)
        if not self.scenarios:
            raise ValueError(f"a selection needs at least one validation scenario; allowed: "
                             f"{', '.join(VALIDATION_SCENARIOS)}")

    def add(self, index: int, controller: str, controller_params: dict[str, Any] | None = None) -> dict[str, Any]:
        """Run candidate ``index`` (a controller spec, e.g. ``policy:DIR/model.onnx``) and record its score."""
        if self.reference_figures is None:
            self.reference_figures = figures(self.reference, self.scenarios, evaluate=self.evaluate,
                                             max_episode_s=self.max_episode_s)
        figs = figures(controller, self.scenarios, controller_params, self.evaluate, self.max_episode_s)
        entry = {"fit": int(index), "controller": controller, "figures": figs,
                 "misses": misses(figs, self.reference_figures, self.floor_deg),
                 "score": score(figs, self.reference_figures, self.floor_deg)}
        self.candidates.append(entry)
        return entry

    def best(self) -> int:
        """The index of the candidate above the reference on the fewest figures, and among those with the lowest
        score (the first among equals); ValueError if none ran or every one failed."""
        finite = [c for c in self.candidates if math.isfinite(c["score"])]
        if not finite:
            raise ValueError(f"no candidate to keep: {len(self.candidates)} ran, every one failed a validation "
                             f"scenario")
        return int(min(finite, key=lambda c: (c["misses"], c["score"]))["fit"])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``imitation.json``'s ``selection``): scenarios, reference, floor, figures, scores, and the
        kept fit (None where every candidate failed)."""
        kept = self.best() if any(math.isfinite(c["score"]) for c in self.candidates) else None
        return {"scenarios": list(self.scenarios), "hills_train_seeds": list(VALIDATION_HILLS_SEEDS),
                "reference": self.reference, "floor_deg": self.floor_deg, "figures": list(FIGURES),
                "max_episode_s": self.max_episode_s,
                "reference_figures": self.reference_figures,
                "candidates": [json_entry(c) for c in self.candidates],
                "kept": kept}
