"""Render the README's still of the field suite: ``python scripts/field_still.py [OUT.png]``.

The ``exact`` controller drives field-suite field ``ditch-curb-1000`` for 13 s (into the ditch crossed at an
angle); the last frame of the env's tracking camera is written as a PNG (headless: see wheelleg_env/headless.py).
"""

from __future__ import annotations

import sys

import imageio.v2 as imageio
import numpy as np

from wheelleg.eval.runner import evaluate
from wheelleg.eval.scenarios import get_scenario


class _Last:
    """An ``on_step`` hook that keeps the last rendered frame (``wheelleg.eval.runner.run_episode``)."""

    frame = None

    def on_step(self, env, k):
        if k % 5 == 0:
            self.frame = env.render()


def main(out: str = "docs/field-suite-still.png") -> None:
    from wheelleg.eval.video import VideoRequest

    sc = get_scenario("field-suite", episodes=3, max_episode_s=13.0)
    sc = type(sc)(sc.name, sc.kind, sc.env_id, sc.env_kwargs, sc.episodes[2:3], sc.description)
    last = _Last()
    req = VideoRequest("unused.mp4", width=800, height=450)
    req.on_step = last.on_step  # type: ignore[method-assign]
    req.close = lambda: None  # type: ignore[method-assign]
    evaluate("exact", sc, progress=False, video=req)
    imageio.imwrite(out, np.asarray(last.frame))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
