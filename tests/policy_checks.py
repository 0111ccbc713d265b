"""Checks shared by the tests of the committed policies (tests/test_train.py, tests/test_preview_policy.py)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import wheelleg_env  # noqa: F401  (registers the envs)


def final_attitude_in_situ(policy: Any, case: str, steps: int = 300, **env_kwargs: Any) -> tuple[bool, float, float]:
    """Run ``policy`` on an in-situ case: (terminated early, final pitch deg, final roll deg)."""
    env = gym.make("WheelLeg-InSitu-v0", case=case, **env_kwargs)
    obs, _ = env.reset(seed=0)
    terminated = False
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        if terminated or truncated:
            break
    env.close()
    roll, pitch = np.degrees(info["true_attitude"][:2])
    return bool(terminated), float(pitch), float(roll)


def random_course_observations(n: int, seed: int = 0, **env_kwargs: Any) -> np.ndarray:
    """``n`` observations of the course env ("mix" terrain, random starts) under random actions, float32."""
    env = gym.make("WheelLeg-Course-v0", terrain="mix", random_start=True, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    rng, observations = np.random.default_rng(seed), []
    while len(observations) < n:
        observations.append(obs)
        obs, _, te, tr, _ = env.step(rng.uniform(-1, 1, 4))
        if te or tr:
            obs, _ = env.reset()
    env.close()
    return np.asarray(observations, np.float32)
