"""The CAN database: conventions, strict encoding, validated decoding, round trips, and cantools' own decoder."""

from __future__ import annotations

import math
import subprocess
import sys

import can
import numpy as np
import pytest

from wheelleg.deploy.dbc import (
    CHECKSUM_SUFFIX,
    COUNTER_SUFFIX,
    DBC_PATH,
    SENSOR_BINDINGS,
    SENSOR_MESSAGES,
    EncodeRefused,
    FrameRejected,
    crc8_sae_j1850,
    frame_checksum,
    load_dbc,
)
from wheelleg_env.sensors import SensorFrame

DBC = load_dbc()


def _mid_values(message: str) -> dict[str, float]:
    """Every payload signal at a representable value inside its range (0 where allowed)."""
    out = {}
    for s in DBC.payload_signals(message):
        lo, hi = float(s.minimum), float(s.maximum)
        out[s.name] = 0.0 if lo <= 0.0 <= hi else round((lo + hi) / 2 / s.scale) * s.scale
    return out


def test_conventions_ids_cycle_times_and_resolution():
    ids = [m.frame_id for m in DBC.messages]
    assert len(ids) == len(set(ids)) and max(ids) <= 0x7FF
    assert all(m.cycle_time and m.length == 8 for m in DBC.messages)
    assert DBC.cycle_time_s("IMU_Attitude") == pytest.approx(0.02)
    assert DBC.cycle_time_s("VCU_Status") == pytest.approx(0.1)
    # fine enough not to spoil leveling to 0.2 deg
    assert DBC.resolution("IMU_Attitude", "IMU_Pitch") <= 0.001  # deg
    assert DBC.resolution("ANG_Front", "ANG_RF_ArmAngle") <= 0.001  # deg
    assert DBC.resolution("CYL_RF_Status", "CYL_RF_Length") <= 0.01  # mm
    assert DBC.resolution("LOAD_Front", "LOAD_RF_WheelForce") <= 0.5  # N
    assert DBC.resolution("PC_CylinderCmd", "PC_CylSpeedCmd_RF") <= 0.01  # mm/s
    # the command range is the paper's saturation (section 3.3)
    assert DBC.limits("PC_CylinderCmd", "PC_CylSpeedCmd_RF") == (-30.0, 30.0)


def test_crc8_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value


@pytest.mark.parametrize("message", [m.name for m in DBC.messages])
def test_every_signal_round_trips_at_both_ends_of_its_range(message):
    for sig in DBC.payload_signals(message):
        for end in (float(sig.minimum), float(sig.maximum)):
            values = _mid_values(message)
            values[sig.name] = end
            msg = DBC.encode(message, values, counter=7)
            d = DBC.decode(msg)
            assert d.message == message and d.counter == 7
            for name, v in values.items():
                assert d.values[name] == pytest.approx(v, abs=DBC.signal(message, name).scale / 2), name


@pytest.mark.parametrize("message", ["PC_CylinderCmd", "IMU_Attitude", "CYL_LR_Status", "LOAD_Rear"])
def test_encode_refuses_out_of_range_nonfinite_missing_unknown(message):
    sig = DBC.payload_signals(message)[0]
    for bad in (float(sig.maximum) + sig.scale, float(sig.minimum) - sig.scale, math.nan, math.inf, -math.inf):
        values = _mid_values(message)
        values[sig.name] = bad
        with pytest.raises(EncodeRefused, match=sig.name):
            DBC.encode(message, values, counter=0)
    values = _mid_values(message)
    del values[sig.name]
    with pytest.raises(EncodeRefused, match="missing"):
        DBC.encode(message, values, counter=0)
    with pytest.raises(EncodeRefused, match="unknown"):
        DBC.encode(message, {**_mid_values(message), "Bogus": 1.0}, counter=0)
    with pytest.raises(EncodeRefused, match="counter"):
        DBC.encode(message, _mid_values(message), counter=16)


def test_decode_rejects_corruption_length_and_out_of_range_raw_values():
    msg = DBC.encode("CYL_RF_Status", _mid_values("CYL_RF_Status") | {"CYL_RF_Length": 500.0}, counter=1)
    flipped = bytearray(msg.data)
    flipped[1] ^= 0x08
    with pytest.raises(FrameRejected) as exc:
        DBC.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=flipped))
    assert exc.value.reason == "checksum"
    with pytest.raises(FrameRejected) as exc:
        DBC.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=msg.data[:6]))
    assert exc.value.reason == "length"
    # a sender that puts 655.35 mm (raw 0xFFFF) on the wire, with a valid checksum
    raw = bytearray(msg.data)
    raw[0:2] = b"\xff\xff"
    raw[7] = frame_checksum(msg.arbitration_id, raw)
    with pytest.raises(FrameRejected) as exc:
        DBC.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=raw))
    assert exc.value.reason == "out_of_range" and "CYL_RF_Length" in exc.value.detail
    # frames of no message of the database: rejected with the reason, never another exception
    for frame, reason in (
        (can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8)), "unknown_id"),
        (can.Message(arbitration_id=0x051, is_extended_id=True, data=bytes(8)), "extended_id"),  # python-can's default
        (can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=True, data=msg.data), "fd"),
    ):
        with pytest.raises(FrameRejected) as exc:
            DBC.decode(frame)
        assert exc.value.reason == reason


@pytest.mark.parametrize(
    "frame_id, extended, fd, pc_reason, robot_reason",
    [
        (0x050, True, False, "extended_id", "extended_id"),  # the PC's own IDs as 29-bit IDs
        (0x051, True, False, "extended_id", "extended_id"),
        (0x052, True, False, "extended_id", "extended_id"),
        (0x0A0, True, False, "extended_id", "extended_id"),
        (0x0A0, False, True, "fd", "fd"),
        (0x7AB, False, False, "unknown_id", "unknown_id"),
        (0x050, False, False, "not_addressed", None),  # the PC's command: the robot reads it, the PC does not
        (0x0A0, False, False, None, "not_addressed"),  # the IMU: the PC reads it, the robot does not
    ],
)
def test_each_end_says_why_it_ignores_a_frame(frame_id, extended, fd, pc_reason, robot_reason):
    msg = can.Message(arbitration_id=frame_id, is_extended_id=extended, is_fd=fd, data=bytes(8))
    assert DBC.ignore_reason(msg, pc=True) == pc_reason
    assert DBC.ignore_reason(msg, pc=False) == robot_reason


def test_sensor_frame_round_trip_in_si():
    rng = np.random.default_rng(0)
    frame = SensorFrame(
        roll_rad=math.radians(-7.3),
        pitch_rad=math.radians(15.7),
        roll_rate_rad_s=math.radians(12.0),
        pitch_rate_rad_s=math.radians(-3.0),
        cylinder_length_m=rng.uniform(0.422, 0.572, 4),
        cylinder_speed_m_s=rng.uniform(-0.03, 0.03, 4),
        arm_angle_rad=rng.uniform(-0.7, 0.7, 4),
        wheel_force_n=rng.uniform(0, 3000, 4),
        forward_speed_m_s=0.55,
    )
    signals = DBC.sensor_frame_to_signals(frame)
    assert set(signals) == set(SENSOR_MESSAGES)
    latest = {}
    for name, values in signals.items():
        full = _mid_values(name) | values
        latest[name] = DBC.decode(DBC.encode(name, full, counter=0)).values
    back = DBC.signals_to_sensor_frame(latest)
    for b in SENSOR_BINDINGS:
        step_si = DBC.resolution(b.message, b.signal) * DBC.si_per_unit(b.message, b.signal)
        v0, v1 = getattr(frame, b.field), getattr(back, b.field)
        if b.leg is not None:
            v0, v1 = v0[b.leg], v1[b.leg]
        assert abs(v1 - v0) <= step_si / 2 + 1e-12, b


def test_every_message_has_counter_and_checksum():
    for m in DBC.messages:
        names = {s.name for s in m.signals}
        assert m.name + COUNTER_SUFFIX in names and m.name + CHECKSUM_SUFFIX in names


def _record_short_run(path, channel):
    """A short lock-step run (zero commands) recorded to ``path``."""
    from wheelleg.deploy.runner import RunnerConfig
    from wheelleg.deploy.sil import sil_session

    class Hold:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(4), state

    with sil_session(Hold(), channel=channel, log_path=path, config=RunnerConfig(duration_s=0.2, handle_sigint=False)) as s:
        s.run()


def test_cantools_command_line_decodes_a_recorded_log(tmp_path):
    log = tmp_path / "run.log"  # candump -L format (python-can's CanutilsLogWriter)
    _record_short_run(log, "test-dbc-cantools")
    text = log.read_text()
    assert text.startswith("(") and "#" in text.splitlines()[0]
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
        input=text, capture_output=True, text=True, check=True, timeout=120,
    ).stdout
    for name in ("IMU_Attitude(", "CYL_RF_Status(", "VCU_Status(", "PC_CylinderCmd(", "PC_Control("):
        assert name in out, name
    assert "IMU_Pitch: 15.7" in out  # Table 3 case 1 starts at 15.7 deg pitch
    assert "Unknown frame id" not in out


def test_asc_log_converts_to_candump_for_cantools(tmp_path):
    asc, log = tmp_path / "run.asc", tmp_path / "run_converted.log"
    _record_short_run(asc, "test-dbc-asc")
    assert asc.read_text().startswith("date ")  # a Vector ASC file
    subprocess.run([sys.executable, "-m", "can.logconvert", str(asc), str(log)], check=True, timeout=120,
                   capture_output=True)
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
        input=log.read_text(), capture_output=True, text=True, check=True, timeout=120,
    ).stdout
    assert "IMU_Attitude(" in out and "PC_CylinderCmd(" in out
