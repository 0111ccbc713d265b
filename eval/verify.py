"""``wheelleg verify-model``: the MuJoCo robot and the attitude model checked against the paper's numbers.

Two experiments, both on flat ground:

* **Table 2 in simulation** - the robot settled level with all four cylinders at extension e in
  {0, 30, ..., 150} mm; ground clearance at the four body corners (underside to ground), beside the paper's
  mean and the analytic model's value (P_z + the fitted clearance offset).
* **The validation manoeuvre of section 2.4** - arms and forks 0 -> 30 deg over 0-5 s, then cylinders
  right front +100, left front +70, left rear -20, right rear -50 mm over 5-15 s, both as ADAMS ``step()``
  (cubic) ramps. The attitude function G, fed with the simulated world wheel centres and with body-frame wheel
  centres from the *analytic* model of the simulated cylinder lengths and arm angles, is compared with the body
  attitude the simulation measures.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np

from wheelleg_env import kinematics
from wheelleg_env import model as robot_model
from wheelleg_env.geometry import GEOMETRY, TABLE2_CLEARANCE_MM, TABLE2_EXTENSION_MM, RobotGeometry
from wheelleg_env.sensors import quat_to_euler_zyx
from wheelleg_env.outputs import output_file

#: Section 2.4's cylinder moves from the nominal length, mm, legs rf, lf, lr, rr.
VALIDATION_MOVES_MM = (100.0, 70.0, -20.0, -50.0)
VALIDATION_ARM_DEG = 30.0
#: The paper's model-vs-ADAMS errors (deg) and our targets.
PAPER_VALIDATION = {"roll_err_mean_deg": -0.02332, "roll_err_std_deg": 0.07333, "pitch_err_mean_deg": 0.02228,
                    "pitch_err_std_deg": 0.07476, "max_abs_err_deg": 0.10}
TARGETS = {"table2_tol_mm": 3.0, "mean_deg": 0.02, "std_deg": 0.05, "max_deg": 0.10}


def adams_step(t: np.ndarray | float, t0: float, h0: float, t1: float, h1: float) -> np.ndarray:
    """ADAMS ``step(t, t0, h0, t1, h1)``: a cubic ramp from h0 to h1 over [t0, t1], flat outside."""
    s = np.clip((np.asarray(t, dtype=float) - t0) / (t1 - t0), 0.0, 1.0)
    return h0 + (h1 - h0) * s * s * (3.0 - 2.0 * s)


def adams_step_rate(t: float, t0: float, h0: float, t1: float, h1: float) -> float:
    s = (t - t0) / (t1 - t0)
    if s <= 0.0 or s >= 1.0:
        return 0.0
    return (h1 - h0) * 6.0 * s * (1.0 - s) / (t1 - t0)


class _Sim:
    """A bare MuJoCo robot on a plane with named read-outs, for the experiments below."""

    def __init__(self, geometry: RobotGeometry):
        self.g = geometry
        self.model = robot_model.build_model(geometry)
        self.data = mujoco.MjData(self.model)
        self.idx = robot_model.RobotIndex(self.model)

    def place_level(self, length_m: float) -> None:
        g, d, idx = self.g, self.data, self.idx
        mujoco.mj_resetDataKeyframe(self.model, d, 0)
        knee = float(kinematics.link_angle(length_m, g) - kinematics.link_angle(g.cylinder_nominal_m, g))
        d.qpos[idx.qpos_knee] = knee
        d.qpos[idx.qpos_fork] = -knee
        _, pz = kinematics.leg_position(length_m, g)
        d.qpos[2] = g.wheel_radius_m - g.leg_origin_z_m + float(pz)
        d.act[idx.act_cylinder_state] = length_m
        mujoco.mj_forward(self.model, d)

    def run(self, duration_s: float) -> None:
        mujoco.mj_step(self.model, self.data, nstep=int(round(duration_s / self.model.opt.timestep)))

    def lengths(self) -> np.ndarray:
        return self.data.sensordata[self.idx.cyl_len_idx].copy()

    def arm_angles(self) -> np.ndarray:
        return self.data.sensordata[self.idx.swing_idx].copy()

    def wheel_centres_world(self) -> np.ndarray:
        return self.data.sensordata[self.idx.wheel_pos_idx].copy()

    def body_attitude(self) -> tuple[float, float, float]:
        return quat_to_euler_zyx(*self.data.xquat[self.idx.base_body])

    def corner_clearance_m(self) -> np.ndarray:
        return self.data.site_xpos[self.idx.corner_sites][:, 2].copy()


@dataclass
class Table2Row:
    extension_mm: float
    paper_mm: float
    sim_mm: float
    model_mm: float
    sim_corners_mm: list[float]


def table2(geometry: RobotGeometry = GEOMETRY, settle_s: float = 1.5) -> list[Table2Row]:
    """Table 2 in simulation: settled level clearance at the four corners for each extension."""
    sim = _Sim(geometry)
    rows = []
    for ext_mm, paper_mm in zip(TABLE2_EXTENSION_MM, TABLE2_CLEARANCE_MM):
        L = geometry.cylinder_min_m + ext_mm / 1e3
        sim.place_level(L)
        sim.run(settle_s)
        mujoco.mj_forward(sim.model, sim.data)
        corners = sim.corner_clearance_m() * 1e3
        _, pz = kinematics.leg_position(L, geometry)
        rows.append(
            Table2Row(
                extension_mm=ext_mm,
                paper_mm=paper_mm,
                sim_mm=float(corners.mean()),
                model_mm=float((pz + geometry.clearance_offset_m) * 1e3),
                sim_corners_mm=[float(c) for c in corners],
            )
        )
    return rows


@dataclass
class ValidationResult:
    roll_err_mean_deg: float
    roll_err_std_deg: float
    pitch_err_mean_deg: float
    pitch_err_std_deg: float
    max_abs_err_deg: float
    fork_tilt_max_deg: float
    samples: int


def validation_manoeuvre(
    geometry: RobotGeometry = GEOMETRY, sample_dt_s: float = 0.02, trace: dict[str, list] | None = None
) -> ValidationResult:
    """Section 2.4's manoeuvre; errors of G (model) against the simulated body attitude over 0-15 s."""
    g = geometry
    sim = _Sim(g)
    sim.place_level(g.cylinder_nominal_m)
    sim.run(1.0)  # settle
    sim.data.time = 0.0
    m, d, idx = sim.model, sim.data, sim.idx
    L0 = g.cylinder_nominal_m
    moves = np.asarray(VALIDATION_MOVES_MM) / 1e3
    theta_end = math.radians(VALIDATION_ARM_DEG)
    errors, fork_tilt = [], []
    n_sub = int(round(sample_dt_s / m.opt.timestep))
    t = 0.0
    while t < 15.0 - 1e-9:
        for _ in range(n_sub):
            t = d.time
            theta = float(adams_step(t, 0.0, 0.0, 5.0, theta_end))
            d.ctrl[idx.act_swing] = theta
            # forks follow the arms so the wheels keep pointing along the body (steer = -arm in body yaw)
            d.ctrl[idx.act_steer] = -g.arm_axis_sign * theta
            d.ctrl[idx.act_wheel] = 0.0
            target = L0 + adams_step(t, 5.0, 0.0, 15.0, moves)
            rate = np.array([adams_step_rate(t, 5.0, 0.0, 15.0, mv) for mv in moves])
            act = d.act[idx.act_cylinder_state]
            d.ctrl[idx.act_cylinder] = np.clip(rate + 5.0 * (target - act), -g.cylinder_speed_limit_m_s,
                                               g.cylinder_speed_limit_m_s)
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        t = d.time
        L = np.clip(sim.lengths(), g.cylinder_min_m, g.cylinder_max_m)
        th = np.clip(sim.arm_angles(), -g.arm_range_rad, g.arm_range_rad)
        model_att = kinematics.attitude(L, th, sim.wheel_centres_world(), g)
        roll, pitch, _ = sim.body_attitude()
        err = np.degrees([model_att[0] - roll, model_att[1] - pitch])
        errors.append(err)
        zaxes = np.stack([d.sensordata[s] for s in idx.fork_zaxis])
        body_z = d.xmat[idx.base_body].reshape(3, 3)[:, 2]
        fork_tilt.append(np.degrees(np.arccos(np.clip(zaxes @ body_z, -1, 1))).max())
        if trace is not None:
            trace.setdefault("time_s", []).append(t)
            trace.setdefault("roll_deg", []).append(math.degrees(roll))
            trace.setdefault("pitch_deg", []).append(math.degrees(pitch))
            trace.setdefault("roll_err_deg", []).append(float(err[0]))
            trace.setdefault("pitch_err_deg", []).append(float(err[1]))
    e = np.asarray(errors)
    return ValidationResult(
        roll_err_mean_deg=float(e[:, 0].mean()),
        roll_err_std_deg=float(e[:, 0].std()),
        pitch_err_mean_deg=float(e[:, 1].mean()),
        pitch_err_std_deg=float(e[:, 1].std()),
        max_abs_err_deg=float(np.abs(e).max()),
        fork_tilt_max_deg=float(np.max(fork_tilt)),
        samples=len(e),
    )


def verify_model(geometry: RobotGeometry = GEOMETRY, trace: dict[str, list] | None = None) -> dict[str, Any]:
    """Both experiments and the linkage's ranges, as the ``--json`` document."""
    rows = table2(geometry)
    val = validation_manoeuvre(geometry, trace=trace)
    pz_lo, pz_hi = kinematics.pz_range_m(geometry)
    table_ok = all(abs(r.sim_mm - r.paper_mm) <= TARGETS["table2_tol_mm"] for r in rows)
    val_ok = (
        abs(val.roll_err_mean_deg) <= TARGETS["mean_deg"]
        and abs(val.pitch_err_mean_deg) <= TARGETS["mean_deg"]
        and val.roll_err_std_deg <= TARGETS["std_deg"]
        and val.pitch_err_std_deg <= TARGETS["std_deg"]
        and val.max_abs_err_deg <= TARGETS["max_deg"]
    )
    return {
        "table2": [asdict(r) for r in rows],
        "validation": asdict(val),
        "paper_validation": PAPER_VALIDATION,
        "pz_range_mm": [pz_lo * 1e3, pz_hi * 1e3],
        "length_range_mm": [geometry.cylinder_min_m * 1e3, geometry.cylinder_max_m * 1e3],
        "targets": TARGETS,
        "pass": bool(table_ok and val_ok),
    }


def format_report(result: dict[str, Any]) -> str:
    lines = ["Table 2 - ground clearance, body level on flat ground (mean of the four corners)",
             f"{'extension mm':>13} {'paper mm':>9} {'sim mm':>9} {'model mm':>9} {'sim-paper':>10}"]
    for r in result["table2"]:
        lines.append(f"{r['extension_mm']:13.0f} {r['paper_mm']:9.1f} {r['sim_mm']:9.2f} {r['model_mm']:9.2f} "
                     f"{r['sim_mm'] - r['paper_mm']:+10.2f}")
    v, p = result["validation"], result["paper_validation"]
    lines += ["", "Section 2.4 validation manoeuvre - attitude model G vs simulated body attitude (deg)",
              f"{'':>18} {'ours':>10} {'paper':>10} {'target':>10}",
              f"{'roll mean':>18} {v['roll_err_mean_deg']:+10.5f} {p['roll_err_mean_deg']:+10.5f} {'|.|<=0.02':>10}",
              f"{'roll std':>18} {v['roll_err_std_deg']:10.5f} {p['roll_err_std_deg']:10.5f} {'<=0.05':>10}",
              f"{'pitch mean':>18} {v['pitch_err_mean_deg']:+10.5f} {p['pitch_err_mean_deg']:+10.5f} {'|.|<=0.02':>10}",
              f"{'pitch std':>18} {v['pitch_err_std_deg']:10.5f} {p['pitch_err_std_deg']:10.5f} {'<=0.05':>10}",
              f"{'max |error|':>18} {v['max_abs_err_deg']:10.5f} {p['max_abs_err_deg']:10.5f} {'<=0.10':>10}",
              f"{'fork tilt max':>18} {v['fork_tilt_max_deg']:10.5f} {'(parallelogram constraint)':>21}",
              "",
              f"P_z range: {result['pz_range_mm'][0]:.1f} .. {result['pz_range_mm'][1]:.1f} mm (paper -78.5 .. 471.1)",
              f"cylinder length range: {result['length_range_mm'][0]:.0f} .. {result['length_range_mm'][1]:.0f} mm",
              f"result: {'PASS' if result['pass'] else 'FAIL'}"]
    return "\n".join(lines)


def plot(result: dict[str, Any], trace: dict[str, list], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    ext = [r["extension_mm"] for r in result["table2"]]
    a1.plot(ext, [r["paper_mm"] for r in result["table2"]], "ko", label="paper (Table 2, prototype)")
    a1.plot(ext, [r["sim_mm"] for r in result["table2"]], "C0s-", mfc="none", label="MuJoCo")
    a1.plot(ext, [r["model_mm"] for r in result["table2"]], "C1--", label="analytic model")
    a1.set(xlabel="cylinder extension (mm)", ylabel="ground clearance (mm)", title="Table 2")
    a1.legend()
    t = trace["time_s"]
    a2.plot(t, trace["roll_err_deg"], label="roll error")
    a2.plot(t, trace["pitch_err_deg"], label="pitch error")
    a2.axhline(0.1, color="k", lw=0.6, ls=":")
    a2.axhline(-0.1, color="k", lw=0.6, ls=":", label="paper: all below 0.10 deg")
    a2b = a2.twinx()
    a2b.plot(t, trace["roll_deg"], "C2", alpha=0.35, label="roll")
    a2b.plot(t, trace["pitch_deg"], "C3", alpha=0.35, label="pitch")
    a2b.set_ylabel("body attitude (deg)")
    a2.set(xlabel="time (s)", ylabel="model - simulation (deg)", title="Section 2.4 manoeuvre")
    a2.legend(loc="upper left")
    a2b.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _run(args: argparse.Namespace) -> int:
    trace: dict[str, list] = {}
    result = verify_model(trace=trace)
    if args.json:
        text = json.dumps(result, indent=2)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w") as fh:
                fh.write(text)
    if not args.json or args.json != "-":
        print(format_report(result))
    if args.plot:
        plot(result, trace, args.plot)
    return 0 if result["pass"] else 1


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("verify-model", help="check the robot model and attitude model against the paper",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", type=output_file("--json", stdout=True),
                   help="write the result as JSON to FILE (or stdout when no FILE is given)")
    p.add_argument("--plot", metavar="FILE.png", type=output_file("--plot"), help="write a figure of both experiments")
    p.set_defaults(func=_run)
