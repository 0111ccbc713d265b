"""The robot's CAN database (``wheelleg.dbc``): strict encoding, validated decoding, and its mapping to SI.

Every frame of the database is 8 bytes with a 4-bit alive counter (bits 52-55, ``<Message>_Counter``) and a
CRC-8 (byte 7, ``<Message>_Checksum``). :meth:`WheelLegDbc.encode` fills both and never encodes a value
outside its signal's ``[min, max]`` (cantools ``strict=True``, plus a finiteness check that cantools lacks);
:meth:`WheelLegDbc.decode` checks length, checksum, range and finiteness and raises :class:`FrameRejected`
naming the reason. Counter progression and plausibility are receiver state and live in
:mod:`wheelleg.deploy.safety`.

The sensor signals map one-to-one onto :class:`wheelleg_env.sensors.SensorFrame` fields
(:data:`SENSOR_BINDINGS`). The conversion from the DBC's units (deg, mm, N) to SI is read from each signal's
unit string, once, here; the rest of the code is SI.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import can
import cantools
import numpy as np

from wheelleg_env.geometry import LEG_NAMES
from wheelleg_env.sensors import SensorFrame

#: The database shipped with the package.
DBC_PATH: Path = Path(__file__).with_name("wheelleg.dbc")
#: The node name of the robot's computer (the deploy runner); every other node is the robot.
PC_NODE = "PC"
COUNTER_SUFFIX = "_Counter"
CHECKSUM_SUFFIX = "_Checksum"
#: Every frame is a full classic-CAN frame; the checksum is its last byte.
FRAME_LENGTH_BYTES = 8
CHECKSUM_BYTE = 7
#: Leg tags as the DBC spells them, in LEG_NAMES order (rf, lf, lr, rr).
LEG_TAGS: tuple[str, ...] = tuple(name.upper() for name in LEG_NAMES)

#: DBC unit -> factor to SI (the only place where degrees and millimetres are converted).
SI_PER_UNIT: dict[str, float] = {
    "deg": math.pi / 180.0,
    "deg/s": math.pi / 180.0,
    "mm": 1e-3,
    "mm/s": 1e-3,
    "N": 1.0,
    "m/s": 1.0,
}


class ModeRequest(IntEnum):
    """``PC_ModeRequest`` (the DBC's VAL_ table)."""

    DISABLE = 0
    ENABLE = 1
    ARM = 2


class VcuState(IntEnum):
    """``VCU_State`` (the DBC's VAL_ table)."""

    DISABLED = 0
    ENABLED = 1
    ARMED = 2
    FAULT = 3


class RunnerState(IntEnum):
    """``PC_RunnerState`` (the DBC's VAL_ table)."""

    WAIT_DATA = 0
    ARMING = 1
    RUNNING = 2
    SAFE_STOP = 3
    DONE = 4


#: VCU fault flags of ``VCU_Status``, in bit order.
VCU_FAULT_SIGNALS: tuple[str, ...] = (
    "VCU_FaultCmdTimeout",
    "VCU_FaultHeartbeatLost",
    "VCU_FaultBadFrame",
    "VCU_FaultCylinder",
    "VCU_FaultTipOver",
)

# message names, in one place
CMD_MESSAGE = "PC_CylinderCmd"
CONTROL_MESSAGE = "PC_Control"
HEARTBEAT_MESSAGE = "PC_Heartbeat"
VCU_STATUS_MESSAGE = "VCU_Status"


def cylinder_message(leg_tag: str) -> str:
    return f"CYL_{leg_tag}_Status"


def speed_command_signal(leg_tag: str) -> str:
    return f"PC_CylSpeedCmd_{leg_tag}"


#: The four speed-command signals, legs in LEG_NAMES order.
SPEED_COMMAND_SIGNALS: tuple[str, ...] = tuple(speed_command_signal(t) for t in LEG_TAGS)


@dataclass(frozen=True)
class Binding:
    """One DBC signal carrying one :class:`SensorFrame` value (``leg`` indexes the per-leg arrays)."""

    message: str
    signal: str
    field: str
    leg: int | None = None


#: Every observation input on the bus: DBC signal -> SensorFrame field.
SENSOR_BINDINGS: tuple[Binding, ...] = (
    Binding("IMU_Attitude", "IMU_Roll", "roll_rad"),
    Binding("IMU_Attitude", "IMU_Pitch", "pitch_rad"),
    Binding("IMU_Rates", "IMU_RollRate", "roll_rate_rad_s"),
    Binding("IMU_Rates", "IMU_PitchRate", "pitch_rate_rad_s"),
    *(Binding(cylinder_message(t), f"CYL_{t}_Length", "cylinder_length_m", i) for i, t in enumerate(LEG_TAGS)),
    *(Binding(cylinder_message(t), f"CYL_{t}_Speed", "cylinder_speed_m_s", i) for i, t in enumerate(LEG_TAGS)),
    *(Binding("ANG_Front" if i < 2 else "ANG_Rear", f"ANG_{t}_ArmAngle", "arm_angle_rad", i) for i, t in enumerate(LEG_TAGS)),
    *(Binding("LOAD_Front" if i < 2 else "LOAD_Rear", f"LOAD_{t}_WheelForce", "wheel_force_n", i) for i, t in enumerate(LEG_TAGS)),
    Binding("VCU_Odometry", "VCU_ForwardSpeed", "forward_speed_m_s"),
)
#: The messages an observation needs (each must be fresh for the runner to act).
SENSOR_MESSAGES: tuple[str, ...] = tuple(dict.fromkeys(b.message for b in SENSOR_BINDINGS))
_ARRAY_FIELDS = ("cylinder_length_m", "cylinder_speed_m_s", "arm_angle_rad", "wheel_force_n")


@dataclass
class IgnoredFrames:
    """Frames a bus end read but left alone (not its to read: :meth:`WheelLegDbc.ignore_reason`), by reason."""

    frames_ignored: int = 0
    ignored_by_reason: dict[str, int] = field(default_factory=dict)

    def ignore(self, reason: str) -> None:
        self.frames_ignored += 1
        self.ignored_by_reason[reason] = self.ignored_by_reason.get(reason, 0) + 1


class FrameRejected(Exception):
    """A received frame that must not be used; ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, message: str, detail: str):
        super().__init__(f"{message}: {reason}: {detail}")
        self.reason = reason
        self.message = message
        self.detail = detail


#: Why a frame can be rejected (decode here; counter and plausibility in safety.py; the flag in the runner).
REJECT_REASONS: tuple[str, ...] = (
    "length", "checksum", "decode", "out_of_range", "nonfinite", "counter_repeat", "implausible", "remote",
    "flagged_invalid", "extended_id", "fd", "unknown_id",
)
#: Why a received frame is ignored (not this node's to read): counted, never decoded, never a fault.
IGNORE_REASONS: tuple[str, ...] = (
    "extended_id",  # a 29-bit ID (the bus uses 11-bit IDs only; python-can's Message() defaults to extended)
    "fd",  # a CAN FD frame (the bus is classic CAN)
    "unknown_id",  # an 11-bit ID that is not in the database
    "not_addressed",  # a database message this node does not receive (its own messages, or another node's)
)
#: Messages whose sender flags its own data: message -> signal that is 1 when the values are valid.
VALIDITY_SIGNALS: dict[str, str] = {"IMU_Attitude": "IMU_AttitudeValid"}


class EncodeRefused(ValueError):
    """A value that may not go on the bus (out of its signal's range, not finite, unknown or missing)."""


@dataclass(frozen=True)
class Decoded:
    """A frame that passed :meth:`WheelLegDbc.decode`: physical values in the DBC's units."""

    message: str
    values: dict[str, float]
    counter: int
    frame_id: int


# --------------------------------------------------------------------------------------------------
# CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (check value of b"123456789" = 0x4B)
# --------------------------------------------------------------------------------------------------
def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_sae_j1850(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc = _CRC8[crc ^ byte]
    return crc ^ 0xFF


def frame_checksum(frame_id: int, data: bytes | bytearray) -> int:
    """The checksum byte of a frame: CRC-8 over the ID (low, high byte) and bytes 0-6."""
    return crc8_sae_j1850(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data[:CHECKSUM_BYTE]))


class WheelLegDbc:
    """The loaded database with the conventions above checked at load time."""

    def __init__(self, path: str | Path = DBC_PATH):
        self.path = Path(path)
        self.db = cantools.database.load_file(str(self.path), strict=True)
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._payload: dict[str, tuple] = {}
        for m in self.db.messages:
            self._check_conventions(m)
            self._payload[m.name] = tuple(
                s for s in m.signals if not s.name.endswith((COUNTER_SUFFIX, CHECKSUM_SUFFIX))
            )
        for enum, (msg, sig) in (
            (ModeRequest, (CONTROL_MESSAGE, "PC_ModeRequest")),
            (VcuState, (VCU_STATUS_MESSAGE, "VCU_State")),
            (RunnerState, (HEARTBEAT_MESSAGE, "PC_RunnerState")),
        ):
            choices = {int(k): str(v) for k, v in (self.signal(msg, sig).choices or {}).items()}
            if choices != {e.value: e.name for e in enum}:
                raise ValueError(f"{self.path}: {msg}.{sig} choices {choices} do not match {enum.__name__}")
        for b in SENSOR_BINDINGS:
            unit = self.signal(b.message, b.signal).unit
            if unit not in SI_PER_UNIT:
                raise ValueError(f"{self.path}: {b.message}.{b.signal} unit {unit!r}; known: {list(SI_PER_UNIT)}")

    def _check_conventions(self, m) -> None:
        where = f"{self.path}: message {m.name} (0x{m.frame_id:03X})"
        if m.is_extended_frame or m.frame_id > 0x7FF:
            raise ValueError(f"{where}: must use an 11-bit standard ID")
        if m.length != FRAME_LENGTH_BYTES:
            raise ValueError(f"{where}: must be {FRAME_LENGTH_BYTES} bytes; is {m.length}")
        if not m.cycle_time:
            raise ValueError(f"{where}: needs a GenMsgCycleTime attribute")
        names = {s.name: s for s in m.signals}
        counter, checksum = names.get(m.name + COUNTER_SUFFIX), names.get(m.name + CHECKSUM_SUFFIX)
        if counter is None or (counter.start, counter.length) != (52, 4):
            raise ValueError(f"{where}: needs {m.name + COUNTER_SUFFIX} at bits 52-55")
        if checksum is None or (checksum.start, checksum.length) != (56, 8):
            raise ValueError(f"{where}: needs {m.name + CHECKSUM_SUFFIX} in byte 7")
        for s in m.signals:
            if s.byte_order != "little_endian":
                raise ValueError(f"{where}: signal {s.name} must be little-endian")
            if s.minimum is None or s.maximum is None:
                raise ValueError(f"{where}: signal {s.name} needs a [min|max] range")

    # ----------------------------------------------------------------------------------------------
    # look-ups
    # ----------------------------------------------------------------------------------------------
    @property
    def messages(self) -> list:
        return list(self.db.messages)

    def message(self, name: str):
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            raise KeyError(f"no message {name!r} in {self.path.name}; messages: {[m.name for m in self.db.messages]}") from None

    def message_by_id(self, frame_id: int):
        """The message with this arbitration ID, or None."""
        return self._by_id.get(frame_id)

    def signal(self, message: str, signal: str):
        m = self.message(message)
        try:
            return m.get_signal_by_name(signal)
        except KeyError:
            raise KeyError(f"no signal {signal!r} in {message}; signals: {[s.name for s in m.signals]}") from None

    def payload_signals(self, message: str) -> tuple:
        """The message's signals other than its counter and checksum."""
        self.message(message)
        return self._payload[message]

    def cycle_time_s(self, message: str) -> float:
        """The message's GenMsgCycleTime (s)."""
        return self.message(message).cycle_time / 1e3

    def limits(self, message: str, signal: str) -> tuple[float, float]:
        """The signal's ``[min, max]`` in its DBC unit."""
        s = self.signal(message, signal)
        return float(s.minimum), float(s.maximum)

    def resolution(self, message: str, signal: str) -> float:
        """One raw step of the signal, in its DBC unit."""
        return float(self.signal(message, signal).scale)

    def si_per_unit(self, message: str, signal: str) -> float:
        return SI_PER_UNIT.get(self.signal(message, signal).unit or "", 1.0)

    def transmitter(self, message: str) -> str:
        return self.message(message).senders[0]

    def messages_from(self, node: str | None = None, exclude: str | None = None) -> tuple[str, ...]:
        """Names of the messages sent by ``node`` (or by every node but ``exclude``)."""
        return tuple(
            m.name
            for m in self.db.messages
            if (node is None or node in m.senders) and (exclude is None or exclude not in m.senders)
        )

    def ignore_reason(self, msg: can.Message, *, pc: bool) -> str | None:
        """Why this node ignores ``msg`` (one of :data:`IGNORE_REASONS`), or None when it is one to decode.

        ``pc=True``: the robot's computer, which reads every message but its own; ``pc=False``: the robot's
        nodes, which read only the PC's messages. Error frames are the caller's (a bus fault, not a frame).
        """
        if msg.is_extended_id:
            return "extended_id"
        if getattr(msg, "is_fd", False):
            return "fd"
        m = self._by_id.get(msg.arbitration_id)
        if m is None:
            return "unknown_id"
        if (PC_NODE in m.senders) == pc:
            return "not_addressed"
        return None

    # ----------------------------------------------------------------------------------------------
    # encode / decode
    # ----------------------------------------------------------------------------------------------
    def encode(self, message: str, values: Mapping[str, float], counter: int, timestamp_s: float = 0.0) -> can.Message:
        """A frame of ``message`` with these physical values (DBC units), the alive counter and the checksum.

        Raises :class:`EncodeRefused` before anything is sent when a value is missing, unknown, not finite or
        outside its signal's ``[min, max]``.
        """
        m = self.message(message)
        payload = {s.name: s for s in self._payload[message]}
        unknown = sorted(set(values) - set(payload))
        if unknown:
            raise EncodeRefused(f"{message}: unknown signal(s) {unknown}; signals: {sorted(payload)}")
        missing = sorted(set(payload) - set(values))
        if missing:
            raise EncodeRefused(f"{message}: missing signal(s) {missing}")
        full: dict[str, float] = {}
        for name, sig in payload.items():
            v = values[name]
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise EncodeRefused(f"{message}.{name}: {v!r} is not a number") from None
            if not math.isfinite(fv):
                raise EncodeRefused(f"{message}.{name}: {fv} is not finite; allowed [{sig.minimum}, {sig.maximum}] {sig.unit or ''}")
            if not (sig.minimum <= fv <= sig.maximum):
                raise EncodeRefused(
                    f"{message}.{name}: {fv} out of range; allowed [{sig.minimum}, {sig.maximum}] {sig.unit or ''}"
                )
            full[name] = fv
        if not (0 <= int(counter) <= 15):
            raise EncodeRefused(f"{message}: counter {counter} out of range; allowed 0-15")
        full[message + COUNTER_SUFFIX] = int(counter)
        full[message + CHECKSUM_SUFFIX] = 0
        try:
            data = bytearray(m.encode(full, strict=True, scaling=True))
        except (cantools.database.EncodeError, ValueError, OverflowError) as exc:
            raise EncodeRefused(f"{message}: {exc}") from None
        data[CHECKSUM_BYTE] = frame_checksum(m.frame_id, data)
        return can.Message(
            arbitration_id=m.frame_id, is_extended_id=False, data=bytes(data), timestamp=timestamp_s
        )

    def decode(self, msg: can.Message) -> Decoded:
        """Decode and validate a received frame; raises :class:`FrameRejected` (never returns bad values).

        A frame that :meth:`ignore_reason` ignores (extended ID, FD, unknown ID) is rejected here too, with
        that reason, so no frame can make decoding raise anything else.
        """
        m = self._by_id.get(msg.arbitration_id)
        if m is None or msg.is_extended_id or getattr(msg, "is_fd", False):
            reason = "extended_id" if msg.is_extended_id else "fd" if getattr(msg, "is_fd", False) else "unknown_id"
            raise FrameRejected(reason, f"0x{msg.arbitration_id:X}", "not a frame of this database")
        if msg.is_remote_frame:
            raise FrameRejected("remote", m.name, "remote frame where data was expected")
        data = bytes(msg.data)
        if len(data) != FRAME_LENGTH_BYTES:
            raise FrameRejected("length", m.name, f"{len(data)} bytes; expected {FRAME_LENGTH_BYTES}")
        expected = frame_checksum(m.frame_id, data)
        if data[CHECKSUM_BYTE] != expected:
            raise FrameRejected("checksum", m.name, f"checksum 0x{data[CHECKSUM_BYTE]:02X}, expected 0x{expected:02X}")
        try:
            raw = m.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types on malformed data
            raise FrameRejected("decode", m.name, str(exc)) from None
        values: dict[str, float] = {}
        for sig in self._payload[m.name]:
            v = float(raw[sig.name])
            if not math.isfinite(v):
                raise FrameRejected("nonfinite", m.name, f"{sig.name} = {v}")
            tol = 1e-6 * float(sig.scale)
            if not (sig.minimum - tol <= v <= sig.maximum + tol):
                raise FrameRejected(
                    "out_of_range", m.name,
                    f"{sig.name} = {v:g} {sig.unit or ''}; allowed [{sig.minimum}, {sig.maximum}]",
                )
            values[sig.name] = v
        return Decoded(m.name, values, int(raw[m.name + COUNTER_SUFFIX]), m.frame_id)

    def saturate(self, message: str, values: Mapping[str, float]) -> dict[str, float]:
        """Values clipped to their signals' ranges (a sensor saturating at its measurement range); NaN -> min."""
        out = {}
        for sig in self._payload[message]:
            v = float(values[sig.name])
            out[sig.name] = float(np.clip(v if math.isfinite(v) else sig.minimum, sig.minimum, sig.maximum))
        return out

    # ----------------------------------------------------------------------------------------------
    # SensorFrame <-> signals
    # ----------------------------------------------------------------------------------------------
    def sensor_frame_to_signals(self, frame: SensorFrame) -> dict[str, dict[str, float]]:
        """The observation signals of every sensor message for this frame, in DBC units."""
        out: dict[str, dict[str, float]] = {name: {} for name in SENSOR_MESSAGES}
        for b in SENSOR_BINDINGS:
            v = getattr(frame, b.field)
            v = float(v[b.leg]) if b.leg is not None else float(v)
            out[b.message][b.signal] = v / self.si_per_unit(b.message, b.signal)
        return out

    def signals_to_sensor_frame(self, latest: Mapping[str, Mapping[str, float]], time_s: float = 0.0) -> SensorFrame:
        """A SensorFrame (SI) from the latest accepted values of every sensor message."""
        scalars: dict[str, float] = {}
        arrays = {f: np.zeros(4) for f in _ARRAY_FIELDS}
        for b in SENSOR_BINDINGS:
            try:
                v = float(latest[b.message][b.signal]) * self.si_per_unit(b.message, b.signal)
            except KeyError:
                raise KeyError(f"no value of {b.message}.{b.signal} yet") from None
            if b.leg is None:
                scalars[b.field] = v
            else:
                arrays[b.field][b.leg] = v
        return SensorFrame(**scalars, **arrays, time_s=time_s)


_DEFAULT: WheelLegDbc | None = None


def load_dbc(path: str | Path | None = None) -> WheelLegDbc:
    """The shipped database (cached) or the one at ``path``."""
    global _DEFAULT
    if path is not None:
        return WheelLegDbc(path)
    if _DEFAULT is None:
        _DEFAULT = WheelLegDbc()
    return _DEFAULT
