"""Which inputs drive a learned policy: gradient x input per observation field, on the states a scenario visits.

``wheelleg attribute --controller policy:PATH --scenario S`` runs the policy on the scenario (as ``wheelleg eval``
does), keeps the model's input at every ``stride``-th step (the observation, its filtered copies and a preview
policy's terrain preview, :attr:`wheelleg.learned.policy.OnnxPolicy.last_features`), and there takes the Jacobian of the
model's output (the clipped command in [-1, 1]; a residual policy's residual) by central differences. Input ``j``'s
share of the output at a state is ``sum_i |J_ij| |x_j - c_j|``:

- ``part="all"``: ``c`` is the inputs' mean over the kept states (what moves the command about its mean);
- ``part="antisymmetric"``: both sides are the left-right antisymmetric parts, ``J`` of ``(u - M u) / 2`` and
  ``x - c = (x - mirror(x)) / 2`` (``wheelleg_env.sensors.mirror_map``): what drives the policy's roll and twist
  (on a course that is level across, what makes it roll).

Shares are summed over the states and reported per observation field (``wheel_force``, ...), per field and
filter block (``wheel_force`` now, ``wheel_force@0.2s`` its 0.2 s filtered copy, ...), the preview as one
``terrain_preview``, each as a fraction of the total. A first-order reading: inputs that act only together, or
only past a saturation, are undercounted; a saturated output has no gradient (the clip), which is right for the
command the robot receives.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env.outputs import output_file
from wheelleg_env.sensors import OBS_LAYOUT, mirror_action, mirror_map, observation_block

PARTS = ("all", "antisymmetric")
#: central-difference step, as a fraction of each input's spread over the kept states
STEP_FRACTION = 1e-3


def input_names(policy: Any) -> tuple[list[str], list[str]]:
    """Per model input: its observation field (``terrain_preview`` for the preview) and field@block label."""
    spec = policy.filter_spec
    preview = 0 if spec is None else spec.preview_size
    size = policy.input_size
    body = size - preview
    block = OBS_LAYOUT.size if preview else observation_block(body)
    taus = () if spec is None else spec.taus_s
    fields, labels = [], []
    for k in range(size):
        if k >= body or k % block >= OBS_LAYOUT.size:
            fields.append("terrain_preview")
            labels.append("terrain_preview")
            continue
        b, j = divmod(k, block)
        name = next(n for n, sl in OBS_LAYOUT.slices.items() if sl.start <= j < sl.stop)
        fields.append(name)
        labels.append(name if b == 0 else f"{name}@{taus[b - 1]:g}s")
    return fields, labels


class _Recording:
    """The policy as a predictor that keeps the model's input of every ``stride``-th step."""

    def __init__(self, policy: Any, stride: int):
        self.policy, self.stride, self.rows, self._k = policy, stride, [], 0

    def env_requirements(self) -> dict[str, Any]:
        return self.policy.env_requirements()

    def reset(self) -> None:
        self.policy.reset()

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        out = self.policy.predict(observation, state, episode_start, deterministic)
        if self._k % self.stride == 0:
            self.rows.append(np.array(self.policy.last_features, dtype=np.float64).reshape(-1))
        self._k += 1
        return out


def _check_part(part: str) -> None:
    if part not in PARTS:
        raise ValueError(f"part must be one of {list(PARTS)}; got {part!r}")


def jacobians(policy: Any, x: np.ndarray, step: np.ndarray) -> np.ndarray:
    """d model_action / d input at each row of ``x`` (m, n): (m, 4, n), central differences of ``step`` (n,)."""
    m, n = x.shape
    out = np.empty((m, 4, n))
    eye = np.diag(step)
    for i in range(m):
        batch = np.concatenate([x[i] + eye, x[i] - eye])
        u = policy.model_action(batch).astype(np.float64)
        out[i] = ((u[:n] - u[n:]) / (2.0 * step)[:, None]).T
    return out


def attribute(controller: str, scenario: str, *, episodes: int | None = 1, part: str = "all", stride: int = 5,
              seed: int = 0, max_episode_s: float | None = None, allow_pickle: bool = False) -> dict[str, Any]:
    """The input attribution of ``controller`` (``policy:PATH``) on ``scenario`` (see the module)."""
    from wheelleg.learned.policy import load_policy
    from wheelleg.learned.predictor import POLICY_PREFIX, ControllerSpec
    from wheelleg.eval.runner import evaluate

    if not controller.startswith(POLICY_PREFIX):
        raise ValueError(f"attribution needs a learned policy, policy:PATH or policy:NAME; got {controller!r}")
    spec = ControllerSpec.parse(controller, allow_pickle=allow_pickle)
    _check_part(part)
    if stride < 1:
        raise ValueError(f"stride must be >= 1 step; got {stride}")
    policy = load_policy(spec.path, allow_pickle=allow_pickle)
    rec = _Recording(policy, stride)
    result = evaluate(rec, scenario, episodes, seed, progress=False, name=controller, max_episode_s=max_episode_s)
    out = shares(policy, np.array(rec.rows), part)
    return {"controller": controller, "scenario": scenario, "part": part, "states": int(len(rec.rows)),
            "stride": stride, "summary": result.summary, **out}


def shares(policy: Any, x: np.ndarray, part: str = "all") -> dict[str, dict[str, float]]:
    """The inputs' shares of ``policy``'s output at the model inputs ``x`` (m, n), per field (``by_field``) and per
    field and filter block (``by_input``), each summing to 1 (all 0 where the output does not move)."""
    _check_part(part)
    x = np.asarray(x, dtype=np.float64)
    step = STEP_FRACTION * np.maximum(x.std(axis=0), 1e-6 * np.maximum(np.abs(x).max(axis=0), 1e-3))
    jac = jacobians(policy, x, step)
    if part == "antisymmetric":
        preview = 0 if policy.filter_spec is None else policy.filter_spec.preview_size
        index, sign = mirror_map(x.shape[1], preview_size=preview)
        dev = 0.5 * (x - sign * x[:, index])
        jac = 0.5 * (jac - mirror_action(jac.transpose(0, 2, 1)).transpose(0, 2, 1))
    else:
        dev = x - x.mean(axis=0)
    share = (np.abs(jac) * np.abs(dev)[:, None, :]).sum(axis=(0, 1))
    total = float(share.sum())
    fields, labels = input_names(policy)

    def grouped(names: list[str]) -> dict[str, float]:
        acc: dict[str, float] = {}
        for name, v in zip(names, share):
            acc[name] = acc.get(name, 0.0) + float(v)
        return {k: (v / total if total > 0 else 0.0) for k, v in sorted(acc.items(), key=lambda kv: -kv[1])}

    return {"by_field": grouped(fields), "by_input": grouped(labels)}


def _run(args: argparse.Namespace) -> int:
    if args.top < 1:
        raise ValueError(f"--top must be a whole number of rows >= 1; got {args.top}")
    out = attribute(args.controller, args.scenario, episodes=args.episodes, part=args.part, stride=args.stride,
                    seed=args.seed, max_episode_s=args.max_episode_s, allow_pickle=args.allow_pickle)
    print(f"{out['controller']} on {out['scenario']}: what drives its {out['part']} output "
          f"(gradient x input, {out['states']} states)")
    for name, v in list(out["by_field"].items())[: args.top]:
        print(f"  {name:24s} {v:6.3f}")
    print("  by filter block:")
    for name, v in list(out["by_input"].items())[: args.top]:
        print(f"    {name:24s} {v:6.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from wheelleg.eval.scenarios import SCENARIO_NAMES

    p = subparsers.add_parser("attribute", help="which observation fields drive a learned policy (gradient x input)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--controller", required=True, metavar="policy:PATH", help="a learned policy")
    p.add_argument("--scenario", choices=SCENARIO_NAMES, default="course-paper")
    p.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes of the scenario (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--part", choices=PARTS, default="all",
                   help="all: the whole output about its mean; antisymmetric: its left-right antisymmetric part "
                        "(roll and twist)")
    p.add_argument("--stride", type=int, default=5, metavar="K", help="keep every K-th step's state (default 5)")
    p.add_argument("--max-episode-s", type=float, default=None, metavar="S", help="cut every episode at S s")
    p.add_argument("--top", type=int, default=12, metavar="N", help="rows printed (default 12)")
    p.add_argument("--json", metavar="FILE", type=output_file("--json", (".json",)), help="write the shares as JSON")
    p.add_argument("--allow-pickle", action="store_true", help="allow an SB3 .zip (a pickle: it runs code)")
    p.set_defaults(func=_run)
