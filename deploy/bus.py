"""Opening a CAN bus by interface and channel (python-can), as a context manager.

``virtual`` is python-can's in-process bus: every bus opened on the same channel *in the same process* sees
the others' frames (tests, ``wheelleg deploy --sim``). Between processes use python-can's ``udp_multicast``
interface (any machine; needs ``msgpack``), or ``socketcan`` on a ``vcan`` device where the kernel has it
(``ip link add dev vcan0 type vcan``). A bus that cannot be opened raises :class:`BusOpenError` (a
``ValueError``) with one line saying why.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Protocol

import can


class BusLike(Protocol):
    """What the runner and the simulated robot use of a bus (a can.BusABC or a wrapper of one)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    def recv(self, timeout: float | None = None) -> can.Message | None: ...

    def shutdown(self) -> None: ...


#: The channel each interface gets when none is given: any name for the in-process virtual bus, python-can's
#: multicast group for udp_multicast (two processes on one machine or a LAN), the first vcan device.
DEFAULT_CHANNELS: dict[str, str] = {"virtual": "wheelleg", "udp_multicast": "239.74.163.2", "socketcan": "vcan0"}


def default_channel(interface: str) -> str:
    """The channel :func:`make_bus` uses for ``interface`` when none is given."""
    return DEFAULT_CHANNELS.get(interface, "can0")


class BusOpenError(ValueError):
    """A bus that could not be opened (one line: the interface, the channel, the reason, what to try)."""


def _check_interface(interface: str) -> None:
    known = sorted(can.VALID_INTERFACES)
    if interface not in known:
        raise ValueError(f"unknown CAN interface {interface!r}; python-can knows: {known}")


def make_bus(
    interface: str,
    channel: str | None,
    *,
    bitrate: int | None = None,
    preserve_timestamps: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """A python-can bus. ``preserve_timestamps`` (virtual only) keeps the sender's timestamps, so a lock-step
    run logs simulated time."""
    _check_interface(interface)
    if channel is None:
        channel = default_channel(interface)
    if not channel:
        raise ValueError("a CAN channel is required (e.g. vcan0, can0, or any name for the virtual bus)")
    if interface == "udp_multicast":
        # GROUP or GROUP:PORT (IPv4): Linux delivers a port's datagrams of every group joined on the host to
        # every socket bound to that port, so separate set-ups on one machine need separate ports
        group, _, port = channel.partition(":") if channel.count(":") == 1 else (channel, "", "")
        try:
            group_ok = ipaddress.ip_address(group).is_multicast
        except ValueError:
            group_ok = False
        if not group_ok or (port and not (port.isdigit() and 1024 <= int(port) <= 65535)):
            raise BusOpenError(f"udp_multicast channel {channel!r} is not an IP multicast group (optionally "
                               f":PORT, 1024-65535); e.g. {DEFAULT_CHANNELS['udp_multicast']} (the default)")
        channel = group
        if port:
            kwargs["port"] = int(port)
    if interface == "virtual":
        kwargs["preserve_timestamps"] = preserve_timestamps
    if bitrate is not None:
        kwargs["bitrate"] = int(bitrate)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except ImportError as exc:
        raise BusOpenError(f"CAN interface {interface!r} needs a package that is not installed: {exc}") from None
    except (can.CanError, OSError, ValueError, TypeError) as exc:
        hint = {
            "socketcan": "; socketcan needs Linux with CAN support (modprobe vcan; ip link add dev vcan0 type vcan; "
            "ip link set up vcan0); without it use --interface udp_multicast",
            "udp_multicast": f"; the channel must be a multicast group, e.g. {DEFAULT_CHANNELS['udp_multicast']}",
        }.get(interface, "")
        raise BusOpenError(f"cannot open CAN bus {interface}:{channel}: {type(exc).__name__}: {exc}{hint}") from None


@contextmanager
def open_bus(interface: str, channel: str, **kwargs: Any) -> Iterator[can.BusABC]:
    """:func:`make_bus` as a context manager that always shuts the bus down."""
    bus = make_bus(interface, channel, **kwargs)
    try:
        yield bus
    finally:
        bus.shutdown()
