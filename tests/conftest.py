"""Shared fixtures; tests run headless."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
