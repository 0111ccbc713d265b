"""Output paths checked before a run starts: a report that cannot be written is refused at the door.

:func:`check_output_file` and :func:`check_output_dir` raise :class:`OutputPathError` (a ``ValueError``, one
line naming the flag, the path and why) when the path could not be written: a directory where a file is
wanted, a file on the way (``/etc/passwd/x.json``), a parent without write permission, a wrong suffix. They
create nothing. :func:`output_file` and :func:`output_dir` wrap them as argparse ``type=`` callables, so the
``wheelleg`` command refuses the path while parsing (exit 2), before any simulation or training runs.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Sequence
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that could not be written (one line: the flag, the path, why)."""


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_parent(path: Path, flag: str) -> None:
    ancestor = _first_existing(path.parent if str(path.parent) else Path("."))
    if not ancestor.is_dir():
        raise OutputPathError(f"{flag} {str(path)!r}: {str(ancestor)!r} is a file, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputPathError(f"{flag} {str(path)!r}: directory {str(ancestor)!r} is not writable")


def check_output_file(path: str | os.PathLike, flag: str = "output", suffixes: Sequence[str] = ()) -> Path:
    """``path`` as a Path if a file could be written there (its missing parents would be created); else
    :class:`OutputPathError`. ``suffixes``: the allowed endings (case-insensitive), if any."""
    p = Path(path)
    if not str(path):
        raise OutputPathError(f"{flag}: an empty path")
    if suffixes and p.suffix.lower() not in {s.lower() for s in suffixes}:
        raise OutputPathError(f"{flag} {str(p)!r}: suffix {p.suffix or '(none)'!r}; allowed: {', '.join(suffixes)}")
    if p.is_dir():
        raise OutputPathError(f"{flag} {str(p)!r} is a directory; give a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"{flag} {str(p)!r} exists and is not writable")
    _check_parent(p, flag)
    return p


def check_output_dir(path: str | os.PathLike, flag: str = "output directory") -> Path:
    """``path`` as a Path if it is, or could be made, a writable directory; else :class:`OutputPathError`."""
    p = Path(path)
    if not str(path):
        raise OutputPathError(f"{flag}: an empty path")
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{flag} {str(p)!r} is a file, not a directory")
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputPathError(f"{flag} {str(p)!r} is not writable")
        return p
    _check_parent(p / "x", flag)
    return p


def output_file(flag: str, suffixes: Sequence[str] = (), stdout: bool = False) -> Callable[[str], Path | str]:
    """An argparse ``type=`` for an output file (``stdout=True``: ``-`` passes through as the string ``"-"``)."""

    def parse(text: str) -> Path | str:
        if stdout and text == "-":
            return text
        try:
            return check_output_file(text, flag, suffixes)
        except OutputPathError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix(f"{flag} ")) from None

    parse.__name__ = "output file"  # argparse names the type in its message
    return parse


def output_dir(flag: str) -> Callable[[str], Path]:
    """An argparse ``type=`` for an output directory."""

    def parse(text: str) -> Path:
        try:
            return check_output_dir(text, flag)
        except OutputPathError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix(f"{flag} ")) from None

    parse.__name__ = "output directory"
    return parse


__all__ = ["OutputPathError", "check_output_dir", "check_output_file", "output_dir", "output_file"]
