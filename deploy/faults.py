"""Fault injection for software-in-the-loop tests: a bus wrapper that drops, corrupts or fails frames.

:class:`FaultyBus` wraps a bus; each rule is a callable ``rule(msg, t_s) -> msg | None`` applied to every
frame sent (``on_send``) or received (``on_recv``), in order: return the frame (possibly a modified copy),
``None`` to drop it, or raise (e.g. ``can.CanOperationError``) to make the call fail. Put it on the simulated
robot's bus to change what is on the wire (the bus log sees it), or on the runner's bus to make its own
sends and receives fail.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence

import can

from wheelleg.deploy.bus import BusLike
from wheelleg.deploy.clock import Clock
from wheelleg.deploy.dbc import CHECKSUM_BYTE, frame_checksum

Rule = Callable[[can.Message, float], "can.Message | None"]


class FaultyBus:
    """A bus whose frames pass through fault rules (see the module docstring)."""

    def __init__(self, bus: BusLike, clock: Clock, on_send: Sequence[Rule] = (), on_recv: Sequence[Rule] = ()):
        self.bus = bus
        self.clock = clock
        self.on_send = list(on_send)
        self.on_recv = list(on_recv)
        self.dropped = 0
        self.modified = 0

    def _apply(self, rules: Sequence[Rule], msg: can.Message) -> can.Message | None:
        t = self.clock.now_s()
        for rule in rules:
            out = rule(msg, t)
            if out is None:
                self.dropped += 1
                return None
            if out is not msg:
                self.modified += 1
            msg = out
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        out = self._apply(self.on_send, msg)
        if out is not None:
            self.bus.send(out, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while True:
            msg = self.bus.recv(timeout)
            if msg is None:
                return None
            out = self._apply(self.on_recv, msg)
            if out is not None:
                return out

    def shutdown(self) -> None:
        self.bus.shutdown()


def _copy(msg: can.Message, data: bytes | bytearray) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        data=bytes(data),
        timestamp=msg.timestamp,
        channel=msg.channel,
    )


def _matches(msg: can.Message, frame_ids: Sequence[int] | None) -> bool:
    return frame_ids is None or msg.arbitration_id in frame_ids


def drop_random(rate: float, seed: int = 0, frame_ids: Sequence[int] | None = None) -> Rule:
    """Drop each (matching) frame with probability ``rate``."""
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"drop rate must be in [0, 1]; got {rate}")
    rng = random.Random(seed)

    def rule(msg: can.Message, t_s: float) -> can.Message | None:
        return None if _matches(msg, frame_ids) and rng.random() < rate else msg

    return rule


def silence(frame_id: int, from_s: float, until_s: float = float("inf")) -> Rule:
    """Drop every frame of ``frame_id`` in [from_s, until_s) (a sensor that stopped)."""

    def rule(msg: can.Message, t_s: float) -> can.Message | None:
        return None if msg.arbitration_id == frame_id and from_s <= t_s + 1e-9 < until_s else msg

    return rule


def flip_bit(frame_id: int, at_s: float, byte: int = 1, bit: int = 3) -> Rule:
    """Flip one data bit of the first frame of ``frame_id`` at or after ``at_s`` (checksum left as sent)."""
    state = {"done": False}

    def rule(msg: can.Message, t_s: float) -> can.Message | None:
        if state["done"] or msg.arbitration_id != frame_id or t_s + 1e-9 < at_s:
            return msg
        state["done"] = True
        data = bytearray(msg.data)
        data[byte] ^= 1 << bit
        return _copy(msg, data)

    return rule


def patch_bytes(
    frame_id: int, from_s: float, patch: dict[int, int], until_s: float = float("inf"), fix_checksum: bool = True
) -> Rule:
    """Overwrite bytes of every frame of ``frame_id`` in [from_s, until_s), re-computing the checksum, e.g. a
    raw value outside the signal's range that a broken sender could put on the wire."""

    def rule(msg: can.Message, t_s: float) -> can.Message | None:
        if msg.arbitration_id != frame_id or not (from_s <= t_s + 1e-9 < until_s):
            return msg
        data = bytearray(msg.data)
        for index, value in patch.items():
            data[index] = value & 0xFF
        if fix_checksum:
            data[CHECKSUM_BYTE] = frame_checksum(msg.arbitration_id, data)
        return _copy(msg, data)

    return rule


def fail(from_s: float, error: type[Exception] = can.CanOperationError, frame_ids: Sequence[int] | None = None) -> Rule:
    """Raise ``error`` for every (matching) frame from ``from_s`` on (a bus-off controller, a failed send)."""

    def rule(msg: can.Message, t_s: float) -> can.Message | None:
        if t_s + 1e-9 >= from_s and _matches(msg, frame_ids):
            raise error(f"injected bus error at t = {t_s:.3f} s")
        return msg

    return rule


# --------------------------------------------------------------------------------------------------
# random frames (fuzzing)
# --------------------------------------------------------------------------------------------------
#: The kinds of frame :func:`random_frames` draws, in equal shares.
FUZZ_KINDS: tuple[str, ...] = (
    "dbc_id_random_payload",  # an 11-bit ID of the DBC, random DLC 0-8 and bytes (checksum almost never right)
    "dbc_id_valid_checksum",  # the same with a correct checksum (and so a random alive counter)
    "dbc_id_extended",  # a DBC ID, the PC's 0x050-0x052 included, as a 29-bit ID (python-can's default)
    "random_standard_id",  # any 11-bit ID
    "random_extended_id",  # any 29-bit ID
    "valid_frame",  # a well-formed frame of a DBC message: in-range random values, counter and checksum right
)


def random_frames(n: int, seed: int = 0, dbc=None, remote_share: float = 0.05, fd_share: float = 0.05):
    """``n`` random frames for fuzzing (:data:`FUZZ_KINDS`; a share of them remote or CAN FD) as a list of
    ``(kind, can.Message)``. Deterministic for a seed."""
    from wheelleg.deploy.dbc import load_dbc

    dbc = dbc or load_dbc()
    rng = random.Random(seed)
    messages = dbc.messages
    ids = [m.frame_id for m in messages]
    counters = {m.name: rng.randrange(16) for m in messages}
    out = []
    for i in range(n):
        kind = FUZZ_KINDS[i % len(FUZZ_KINDS)]
        extended, remote, fd = False, False, False
        if kind == "valid_frame":
            m = rng.choice(messages)
            values = {s.name: rng.uniform(float(s.minimum), float(s.maximum)) for s in dbc.payload_signals(m.name)}
            values = {k: round(v / dbc.resolution(m.name, k)) * dbc.resolution(m.name, k) for k, v in values.items()}
            values = dbc.saturate(m.name, values)
            counters[m.name] = (counters[m.name] + 1) % 16
            msg = dbc.encode(m.name, values, counters[m.name])
        else:
            if kind == "random_standard_id":
                frame_id = rng.randrange(0x800)
            elif kind == "random_extended_id":
                frame_id, extended = rng.randrange(1 << 29), True
            else:
                frame_id = rng.choice(ids + [0x050, 0x051, 0x052] * 2)
                extended = kind == "dbc_id_extended"
            dlc = rng.randrange(9)
            data = bytearray(rng.randrange(256) for _ in range(dlc))
            if kind == "dbc_id_valid_checksum" and dlc > CHECKSUM_BYTE:
                data[CHECKSUM_BYTE] = frame_checksum(frame_id, data)
            r = rng.random()
            remote = r < remote_share
            fd = remote_share <= r < remote_share + fd_share
            msg = can.Message(arbitration_id=frame_id, is_extended_id=extended, is_remote_frame=remote, is_fd=fd,
                              dlc=dlc, data=None if remote else bytes(data), check=False)
        out.append((kind, msg))
    return out
