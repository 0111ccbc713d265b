"""Opening a CAN bus by interface and channel (python-can), as a context manager.

``virtual`` is python-can's in-process bus: every bus opened on the same channel *in the same process* sees
the others' frames (tests, ``wheelleg deploy --sim``). Between processes use ``socketcan`` on a ``vcan``
device (``ip link add dev vcan0 type vcan``) or python-can's ``udp_multicast`` interface.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Protocol

import can


class BusLike(Protocol):
    """What the runner and the simulated robot use of a bus (a can.BusABC or a wrapper of one)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    def recv(self, timeout: float | None = None) -> can.Message | None: ...

    def shutdown(self) -> None: ...


def _check_interface(interface: str) -> None:
    known = sorted(can.VALID_INTERFACES)
    if interface not in known:
        raise ValueError(f"unknown CAN interface {interface!r}; python-can knows: {known}")


def make_bus(
    interface: str,
    channel: str,
    *,
    bitrate: int | None = None,
    preserve_timestamps: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """A python-can bus. ``preserve_timestamps`` (virtual only) keeps the sender's timestamps, so a lock-step
    run logs simulated time."""
    _check_interface(interface)
    if not channel:
        raise ValueError("a CAN channel is required (e.g. vcan0, can0, or any name for the virtual bus)")
    if interface == "virtual":
        kwargs["preserve_timestamps"] = preserve_timestamps
    if bitrate is not None:
        kwargs["bitrate"] = int(bitrate)
    return can.Bus(interface=interface, channel=channel, **kwargs)


@contextmanager
def open_bus(interface: str, channel: str, **kwargs: Any) -> Iterator[can.BusABC]:
    """:func:`make_bus` as a context manager that always shuts the bus down."""
    bus = make_bus(interface, channel, **kwargs)
    try:
        yield bus
    finally:
        bus.shutdown()
