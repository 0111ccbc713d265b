"""``wheelleg list``: what exists, from the registries every command checks its names against.

Envs (the Gymnasium ids), terrains (``gym.make(..., terrain=NAME)``), scenarios (``wheelleg eval --scenario``),
controllers (``--controller``) and the committed policies (``--controller policy:NAME``). An unknown name given to
any command is refused with the same lists, since they come from the same places:
:data:`wheelleg_env.ENV_IDS`, :data:`wheelleg_env.terrain.TERRAIN_NAMES` (and the course env's drawn terrains),
:data:`wheelleg.eval.scenarios.SCENARIO_NAMES`, :data:`wheelleg.baselines.CONTROLLER_NAMES` and
:func:`wheelleg.learned.predictor.committed_policies`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any


#: The kinds of name :func:`catalog` lists, in its order.
KINDS: tuple[str, ...] = ("envs", "terrains", "scenarios", "controllers", "policies")


def _first_line(text: str | None) -> str:
    """The first sentence of a docstring's first paragraph (a Markdown heading skipped), without pointers such
    as "(module docstring)"."""
    paragraphs = ["\n".join(line for line in p.splitlines() if not line.strip().startswith("#"))
                  for p in (text or "").strip().split("\n\n")]
    paragraphs = [p for p in paragraphs if p.strip()]
    words = " ".join(paragraphs[0].split()) if paragraphs else ""
    words = words.replace(" (module docstring)", "")
    end = words.find(". ")
    return words if end < 0 else words[: end + 1]


def catalog() -> dict[str, list[dict[str, Any]]]:
    """Every name a command accepts, by kind, each with a one-line description (JSON-ready)."""
    import gymnasium as gym

    import wheelleg_env
    from wheelleg.baselines.base import controller_class, param_fields
    from wheelleg.eval.scenarios import SCENARIO_NAMES, get_scenario
    from wheelleg.learned.predictor import BASELINE_NAMES, committed_policies
    from wheelleg_env.envs.course_v0 import DRAWN_TERRAINS
    from wheelleg_env.terrain import TERRAIN_ALIASES, TERRAIN_NAMES, TERRAIN_NEEDS

    envs = [{"name": env_id, "about": _first_line(gym.spec(env_id).entry_point and
                                                  _entry_doc(gym.spec(env_id).entry_point))}
            for env_id in wheelleg_env.ENV_IDS]
    alias_of = {v: k for k, v in TERRAIN_ALIASES.items()}
    terrains = [{"name": n, "aliases": [alias_of[n]] if n in alias_of else [], "needs": TERRAIN_NEEDS.get(n),
                 "envs": list(wheelleg_env.ENV_IDS[:1]) if n != "flat" else list(wheelleg_env.ENV_IDS)}
                for n in TERRAIN_NAMES]
    terrains += [{"name": n, "aliases": [], "needs": None, "envs": [wheelleg_env.ENV_IDS[0]],
                  "about": f"drawn at every reset: {what}"} for n, what in DRAWN_TERRAINS.items()]
    scenarios = []
    for n in SCENARIO_NAMES:
        sc = get_scenario(n)
        scenarios.append({"name": n, "kind": sc.kind, "env": sc.env_id, "episodes": len(sc.episodes),
                          "about": sc.description})
    controllers = [{"name": n, "about": _first_line(controller_class(n).__doc__),
                    "parameters": list(param_fields(n))} for n in BASELINE_NAMES]
    policies = []
    for name, model in committed_policies().items():
        card = model.parent / "MODEL_CARD.md"
        about = _first_line(card.read_text()) if card.exists() else ""
        policies.append({"name": f"policy:{name}", "file": str(model), "about": about})
    return {"envs": envs, "terrains": terrains, "scenarios": scenarios, "controllers": controllers,
            "policies": policies}


def _entry_doc(entry_point: Any) -> str:
    import importlib

    if callable(entry_point):
        return entry_point.__doc__ or ""
    module, _, attr = str(entry_point).partition(":")
    return getattr(importlib.import_module(module), attr).__doc__ or ""


def _print(cat: dict[str, list[dict[str, Any]]]) -> None:
    for kind, rows in cat.items():
        print(f"{kind}:")
        for r in rows:
            extra = []
            if r.get("aliases"):
                extra.append(f"also {', '.join(r['aliases'])}")
            if r.get("needs"):
                extra.append(f"needs {r['needs']}")
            if kind == "terrains" and r.get("envs"):
                extra.append(", ".join(r["envs"]))
            if kind == "scenarios":
                extra.append(f"{r['kind']}, {r['episodes']} episode(s)")
            about = r.get("about") or ""
            tail = f" [{'; '.join(extra)}]" if extra else ""
            print(f"  {r['name']:<28} {about}{tail}" if about else f"  {r['name']:<28}{tail}")
        print()


def run_list(args: argparse.Namespace) -> int:
    unknown = [k for k in args.kind if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown kind(s) {unknown}; allowed: {', '.join(KINDS)}")
    cat = catalog()
    if args.kind:
        cat = {k: v for k, v in cat.items() if k in args.kind}
    if args.json:
        print(json.dumps(cat, indent=1))
    else:
        _print(cat)
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "list", help="what exists: envs, terrains, scenarios, controllers, committed policies",
        description="List every name the commands accept (the same registries they check names against).",
    )
    p.add_argument("kind", nargs="*", metavar="KIND", help=f"only these kinds, of: {', '.join(KINDS)}")
    p.add_argument("--json", action="store_true", help="as JSON on stdout")
    p.set_defaults(func=run_list)
