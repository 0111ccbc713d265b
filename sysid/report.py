"""The fit's report: measured against re-simulated signals (lengths, attitude, loads) and the estimates' table."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

LEGS = ("rf", "lf", "lr", "rr")


def write_report(result: Any, out_dir: str | Path) -> list[Path]:
    """Write ``signals.png`` (measured vs re-simulated), ``estimates.md`` and ``fit.json`` into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = result.series
    t = s["t_s"]
    fig, ax = plt.subplots(4, 1, figsize=(11, 12), sharex=True)
    for i, leg in enumerate(LEGS):
        ax[0].plot(t, s["length_meas_m"][:, i] * 1e3, ".", ms=1.5, label=f"{leg} measured")
        ax[0].plot(t, s["length_sim_m"][:, i] * 1e3, "-", lw=0.8, label=f"{leg} re-simulated")
    ax[0].set_ylabel("cylinder length (mm)")
    ax[1].plot(t, s["cmd_m_s"] * 1e3, lw=0.8)
    ax[1].set_ylabel("speed command (mm/s)")
    for j, name in enumerate(("roll", "pitch")):
        ax[2].plot(t, np.degrees(s["att_meas_rad"][:, j]), ".", ms=1.5, label=f"{name} measured")
        ax[2].plot(t, np.degrees(s["att_sim_rad"][:, j]), "-", lw=0.8, label=f"{name} re-simulated + bias")
    ax[2].set_ylabel("attitude (deg)")
    for i, leg in enumerate(LEGS):
        ax[3].plot(t, s["load_meas_n"][:, i], ".", ms=1.5, label=f"{leg} measured")
        ax[3].plot(t, s["load_sim_n"][:, i], "-", lw=0.8, label=f"{leg} re-simulated")
    ax[3].set_ylabel("wheel load (N)")
    ax[3].set_xlabel("time (s)")
    for a in (ax[0], ax[2], ax[3]):
        a.legend(fontsize=6, ncol=4)
    fig.suptitle(f"wheelleg sysid: {Path(result.log.path).name}")
    fig.tight_layout()
    png = out / "signals.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    lines = [f"# wheelleg sysid: {Path(result.log.path).name}", "",
             f"{result.log.n} samples at {result.log.dt_s * 1e3:.0f} ms; prior `{result.prior.name}`; 95 % intervals.", "",
             "| parameter | value | 95 % interval | method |", "|---|---|---|---|"]
    for k, e in result.estimates.items():
        scale, unit = (180 / math.pi, "deg") if k.startswith("imu_bias") else (1.0, "")
        lines.append(f"| `{k}` | {e.value * scale:.5g} {unit} | [{e.low * scale:.5g}, {e.high * scale:.5g}] | {e.method} |")
    lines += ["", "![measured vs re-simulated](signals.png)", ""]
    md = out / "estimates.md"
    md.write_text("\n".join(lines))
    js = out / "fit.json"
    js.write_text(json.dumps(result.as_dict(), indent=2, default=json_default) + "\n")
    return [png, md, js]


def json_default(o: Any) -> Any:
    """``json.dumps``'s ``default`` for the fit's records: numpy scalars and arrays as Python's, anything else as text."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
