"""MuJoCo's warnings routed to Python: a :class:`MujocoWarning` and a log record, counted; no file in the cwd.

MuJoCo's default warning handler prints and appends to ``MUJOCO_LOG.TXT`` in the current working directory,
the user's, whatever it is. :func:`install_warning_handler` (called by every wheel-leg env) replaces it
process-wide with :func:`mujoco.set_mju_user_warning`: each warning is issued with :func:`warnings.warn`
(category :class:`MujocoWarning`, so ``warnings.filterwarnings`` and pytest see it), logged on the
``wheelleg_env.mujoco`` logger and counted (:func:`warning_count`, in every step's ``info["mujoco_warnings"]``).
"""

from __future__ import annotations

import logging
import threading
import warnings

import mujoco

LOGGER = logging.getLogger("wheelleg_env.mujoco")


class MujocoWarning(RuntimeWarning):
    """A warning raised by MuJoCo (e.g. ``Nan, Inf or huge value in QACC``: the simulation was reset)."""


_lock = threading.Lock()
_count = 0
_installed = False


def _on_warning(message: str) -> None:
    global _count
    with _lock:
        _count += 1
    text = str(message).strip()
    LOGGER.warning("MuJoCo: %s", text)
    warnings.warn(f"MuJoCo: {text}", MujocoWarning, stacklevel=2)


def install_warning_handler() -> None:
    """Route MuJoCo's warnings to Python (idempotent)."""
    global _installed
    with _lock:
        if _installed:
            return
        mujoco.set_mju_user_warning(_on_warning)
        _installed = True


def warning_count() -> int:
    """MuJoCo warnings raised in this process since the handler was installed."""
    return _count


__all__ = ["LOGGER", "MujocoWarning", "install_warning_handler", "warning_count"]
