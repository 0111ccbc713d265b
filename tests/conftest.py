"""Shared fixtures; tests run headless."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import tempfile  # noqa: E402

# the speed bound's cache (wheelleg.eval.course_bounds): a fresh folder per test session, never the user's ~/.cache
os.environ.setdefault("WHEELLEG_CACHE_DIR", tempfile.mkdtemp(prefix="wheelleg-cache-"))
