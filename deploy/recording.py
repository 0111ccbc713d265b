"""Recording a deploy run: the bus (candump-compatible, via python-can's writers) and, optionally, rerun.

:class:`BusRecorder` opens its own bus on the channel (a tap: it sees every node's frames, as ``candump``
does) and feeds each frame to ``can.Logger(path)``, which picks the writer from the suffix: ``.asc``
(Vector ASC), ``.blf`` (Vector BLF), ``.log`` (``candump -L``: what ``python -m cantools decode`` reads) and
the others python-can knows. Convert between them with ``python -m can.logconvert in.asc out.log``. The
recorder is drained synchronously once per control period (no thread), so in lock-step runs the log holds
the simulated timestamps and is reproducible.

:class:`RerunRecorder` writes a rerun ``.rrd`` (rerun-sdk is imported only when asked for).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import can
import numpy as np

from wheelleg.deploy.bus import make_bus
from wheelleg_env.geometry import LEG_NAMES


class BusRecorder:
    """A tap on the bus writing every frame it sees to ``path``."""

    def __init__(self, path: str | Path, interface: str, channel: str, **bus_kwargs: Any):
        self.path = Path(path)
        if not self.path.suffix:
            raise ValueError(f"log file {self.path} needs a suffix (.asc, .blf, .log, ...) to choose the format")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.bus = make_bus(interface, channel, **bus_kwargs)
        try:
            self.writer = can.Logger(str(self.path))
        except ValueError:
            self.bus.shutdown()
            raise
        self.frames = 0

    def drain(self) -> int:
        """Write every frame received since the last call; returns how many."""
        n = 0
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            self.writer.on_message_received(msg)
            n += 1
        self.frames += n
        return n

    def close(self) -> None:
        try:
            self.drain()
        finally:
            self.writer.stop()
            self.bus.shutdown()

    def __enter__(self) -> "BusRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RerunRecorder:
    """Attitude, cylinder lengths and speed commands on the ``sim_time`` timeline of a rerun recording."""

    def __init__(self, path: str | Path, application_id: str = "wheelleg_deploy"):
        try:
            import rerun as rr
        except ImportError as exc:  # optional
            raise ValueError(f"--rerun needs rerun-sdk (pip install rerun-sdk): {exc}") from None
        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id)
        self.rec.save(str(self.path))

    def log_tick(
        self,
        t_s: float,
        roll_rad: float | None,
        pitch_rad: float | None,
        lengths_m: np.ndarray | None,
        speeds_m_s: np.ndarray,
        state: str,
    ) -> None:
        rr, rec = self._rr, self.rec
        rec.set_time("sim_time", duration=float(t_s))
        if roll_rad is not None and pitch_rad is not None:
            rec.log("attitude/pitch_deg", rr.Scalars(math.degrees(pitch_rad)))
            rec.log("attitude/roll_deg", rr.Scalars(math.degrees(roll_rad)))
        for i, leg in enumerate(LEG_NAMES):
            rec.log(f"command/speed_mm_s/{leg}", rr.Scalars(float(speeds_m_s[i]) * 1e3))
            if lengths_m is not None:
                rec.log(f"cylinder/length_mm/{leg}", rr.Scalars(float(lengths_m[i]) * 1e3))
        rec.log("runner/state", rr.TextLog(state))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
