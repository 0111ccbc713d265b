"""Headless rendering: choose MuJoCo's OpenGL back-end before MuJoCo loads, so that ``render_mode="rgb_array"``
and ``wheelleg eval --video`` work on a machine without a display.

MuJoCo reads ``MUJOCO_GL`` (and PyOpenGL ``PYOPENGL_PLATFORM``) once, when it is first imported. Importing
:mod:`wheelleg_env` calls :func:`choose_gl_backend`, which leaves both alone when the user has set
``MUJOCO_GL``, on macOS and Windows, and where a display is named (``DISPLAY`` or ``WAYLAND_DISPLAY``: MuJoCo's
default GLFW back-end then works). Otherwise it picks the first back-end whose library the system has: **EGL**
(a GPU, or Mesa's software EGL), then **OSMesa** (software; ``scripts/venv.sh`` installs ``libosmesa6`` on
Debian). Import :mod:`wheelleg_env` before ``mujoco`` (or set ``MUJOCO_GL`` yourself) for the choice to count.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

#: The back-ends tried in order, with the shared library each needs.
BACKENDS: tuple[tuple[str, str], ...] = (("egl", "EGL"), ("osmesa", "OSMesa"))


def choose_gl_backend(environ: "os._Environ[str] | dict[str, str]" = os.environ) -> str | None:
    """Set ``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` for a headless machine (see the module docstring); returns the
    back-end chosen, or None when nothing was changed."""
    if environ.get("MUJOCO_GL") or sys.platform in ("darwin", "win32"):
        return None
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    for backend, lib in BACKENDS:
        if ctypes.util.find_library(lib):
            environ["MUJOCO_GL"] = backend
            environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None
