"""Fit the realism preset's parameters to an identification log, by re-simulating the log's commands.

The re-simulation is ``WheelLeg-InSitu-v0`` itself with a candidate :class:`~wheelleg_env.realism.Realism`
(noise-free: the sensors' white noise, drift and bias are what the fit leaves as residual or solves for), started
at the attitude the log's first cylinder lengths stand at on flat ground and driven by the log's commands. It
runs in two stages, as the parameters' nature asks:

**A. the command path** (``cylinder_delay_s`` + ``sensor_latency_s``, ``cylinder_lag_s``,
``cylinder_backlash_m``, ``cylinder_deadband_m_s``): non-smooth (whole control periods, a play, a threshold)
and applied in our own command path (:func:`wheelleg_env.envs.realistic.cylinder_command`), which MuJoCo's
toolbox cannot express (it identifies an MjSpec's parameters through ``mujoco.rollout``, open loop). The
cylinder lengths are re-simulated by that very kernel, fed with the cylinder forces and the servos' deflection
(length minus set-point) of a full MuJoCo re-simulation, which makes the fit cost microseconds per candidate:
a grid over the dead time (whole periods), ``scipy.optimize.least_squares`` over the three others from a grid
of starts, and **profile intervals** (each parameter scanned, the others re-fitted, the 95 % set where the cost
rises by less than chi2(1, 0.95) times the residual variance, widened by the residual's autocorrelation).

Only the dead time from command to feedback, ``cylinder_delay_s + sensor_latency_s``, is seen in a log: every
sensor on the bus shares the one latency, so a command's effect shows up after their sum whatever the split.
The preset gets a split inside the prior's ranges, and each of the two an interval that holds every split the
prior allows (for a controller only the loop's total dead time matters).

**B. the smooth whole-robot terms** (``soil_sinkage_m``, the attitude sensor's bias in roll and pitch) by
MuJoCo's toolbox: :func:`mujoco.sysid.optimize` (its scipy backend) over full MuJoCo re-simulations of the
attitude and the wheel loads with stage A's command path, and :func:`mujoco.sysid.calculate_intervals` (the
Jacobian at the optimum), widened by the residuals' autocorrelation. The bias's interval adds the prior's slow
drift (``imu_drift_rad``, its range's top) in quadrature: over a log shorter than the drift's correlation time a
bias and a drift look the same.

Not fitted (they keep the prior's values, and a log's fit is only as good as they are): mass and centre of
mass, tyre friction, rolling resistance, the cylinders' droop and friction, the soil's damping, the noises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import scipy.optimize
import scipy.stats

from wheelleg.sysid.log import ExcitationLog, LogError
from wheelleg_env.envs.realistic import cylinder_command
from wheelleg_env.realism import PLAUSIBLE, SIGNED, Param, Realism, signed_components

#: What the fit identifies (the preset's names), in the report's order.
FITTED: tuple[str, ...] = ("cylinder_delay_s", "sensor_latency_s", "cylinder_lag_s", "cylinder_backlash_m",
                           "cylinder_deadband_m_s", "imu_bias_rad", "soil_sinkage_m")
#: The fitted quantities' instances (a signed parameter per component).
INSTANCES: tuple[str, ...] = ("cylinder_delay_s", "sensor_latency_s", "cylinder_lag_s", "cylinder_backlash_m",
                              "cylinder_deadband_m_s", "imu_bias_rad/roll", "imu_bias_rad/pitch", "soil_sinkage_m")
#: Which of the log's signal groups each parameter needs (sysid.log.GROUPS).
NEEDS: dict[str, tuple[str, ...]] = {
    "cylinder_delay_s": ("commands", "lengths", "vcu"),
    "sensor_latency_s": ("commands", "lengths", "vcu"),
    "cylinder_lag_s": ("commands", "lengths", "vcu"),
    "cylinder_backlash_m": ("commands", "lengths", "vcu"),
    "cylinder_deadband_m_s": ("commands", "lengths", "vcu"),
    "imu_bias_rad": ("attitude", "lengths"),
    "soil_sinkage_m": ("loads", "attitude", "commands"),
}
#: The least a log must hold to identify the command path and the soil.
MIN_MOTION_S = 3.0
MIN_REVERSALS = 2
MIN_SLOW_SAMPLES = 10
MIN_REST_SAMPLES = 5
#: The 95 % level of every interval.
LEVEL = 0.95
CHI2_95 = float(scipy.stats.chi2.ppf(LEVEL, 1))
Z_95 = float(scipy.stats.norm.ppf(0.5 + LEVEL / 2))


class FitError(RuntimeError):
    """The fit did not converge (or an interval could not be computed): no preset is written."""


@dataclass
class Estimate:
    """One fitted instance: its value, its 95 % interval and how it was found."""

    name: str
    value: float
    low: float
    high: float
    method: str
    true: float | None = None

    def covers(self, x: float, tol: float = 1e-12) -> bool:
        return self.low - tol <= x <= self.high + tol

    def as_dict(self) -> dict[str, Any]:
        d = {"value": self.value, "low": self.low, "high": self.high, "method": self.method}
        if self.true is not None:
            d["true"] = self.true
            d["covered"] = self.covers(self.true)
        return d


@dataclass
class FitResult:
    """The fit of one log: the estimates, the preset to write, the series for the report, the diagnostics."""

    log: ExcitationLog
    prior: Realism
    estimates: dict[str, Estimate]
    preset: Realism
    series: dict[str, np.ndarray]
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"log": self.log.path, "samples": self.log.n, "period_s": self.log.dt_s,
                "prior": self.prior.name, "level": LEVEL,
                "estimates": {k: e.as_dict() for k, e in self.estimates.items()},
                "diagnostics": self.diagnostics}


# -- the log's checks ----------------------------------------------------------------------------------------------
def check_log(log: ExcitationLog, prior: Realism) -> None:
    """Refuse a log lacking a signal a parameter needs, or too short to identify one (LogError, one line)."""
    from wheelleg.sysid.log import GROUPS

    for param in FITTED:
        for group in NEEDS[param]:
            if not log.present.get(group):
                message, signals = GROUPS[group]
                raise LogError(f"{log.path}: no {group} ({message}: {', '.join(signals)}); {param} needs them. "
                               "Accepted: a log of the whole bus, as `wheelleg deploy --excite --log FILE` writes it")
    moving = int(np.sum(np.any(log.cmd_m_s != 0, axis=1)))
    if moving * log.dt_s < MIN_MOTION_S:
        raise LogError(f"{log.path}: {moving * log.dt_s:.2f} s of armed cylinder commands (PC_CylinderCmd); "
                       f"cylinder_lag_s and cylinder_delay_s need >= {MIN_MOTION_S:g} s: record the whole "
                       "`wheelleg deploy --excite` manoeuvre")
    rev = log.reversals()
    if np.any(rev < MIN_REVERSALS):
        raise LogError(f"{log.path}: the cylinders' commands reverse {dict(zip(('rf', 'lf', 'lr', 'rr'), rev.tolist()))} "
                       f"times; cylinder_backlash_m needs >= {MIN_REVERSALS} reversals of each (PC_CylSpeedCmd_xx): "
                       "record the whole `wheelleg deploy --excite` manoeuvre")
    slow_top = 2.0 * max(prior["cylinder_deadband_m_s"].high, 1e-4)
    a = np.abs(log.cmd_m_s)
    slow = np.sum((a > 0) & (a <= slow_top), axis=0)
    if np.any(slow < MIN_SLOW_SAMPLES):
        raise LogError(f"{log.path}: {slow.min()} commands slower than {slow_top * 1e3:g} mm/s on a cylinder; "
                       f"cylinder_deadband_m_s needs >= {MIN_SLOW_SAMPLES} per cylinder (PC_CylSpeedCmd_xx, the "
                       "excitation's slow ramps)")
    k0 = log.first_motion()
    rest = np.sum(np.isfinite(log.roll_rad[:k0]) & np.all(np.isfinite(log.length_m[:k0]), axis=1))
    if rest < MIN_REST_SAMPLES and k0 < log.n:
        raise LogError(f"{log.path}: {rest} samples of IMU_Attitude and CYL_xx_Length before the first command; "
                       f"the start needs >= {MIN_REST_SAMPLES} (the robot at rest: start the log before arming)")


# -- the re-simulation ---------------------------------------------------------------------------------------------
#: The prior's parameters the re-simulation sets to zero (what the fit leaves as residual, or solves for itself).
_NOISE_OFF = ("imu_bias_rad", "imu_noise_rad", "imu_drift_rad", "gyro_noise_rad_s", "length_noise_m", "force_noise_n",
              "cylinder_delay_s", "sensor_latency_s")


def initial_attitude(lengths_m: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) in rad at which these cylinder lengths hold the body with four wheels on flat ground."""
    from wheelleg_env.envs.insitu_v0 import stance_lengths

    def res(x: np.ndarray) -> np.ndarray:
        try:
            return (stance_lengths(x[0], x[1]) - lengths_m) * 1e3
        except ValueError:
            return np.full(4, 1e3)

    sol = scipy.optimize.least_squares(res, np.zeros(2), bounds=([-0.5, -0.6], [0.5, 0.6]), x_scale=0.1)
    return float(sol.x[0]), float(sol.x[1])


class Resim:
    """``WheelLeg-InSitu-v0`` with candidate realism values, driven by a log's commands from its start."""

    def __init__(self, prior: Realism, log: ExcitationLog):
        import gymnasium as gym

        import wheelleg_env  # noqa: F401  (registers the envs)

        params = dict(prior.params)
        for k in _NOISE_OFF:
            params[k] = Param.fixed(0.0, "sysid: off in the re-simulation")
        s = prior["soil_sinkage_m"]
        params["soil_sinkage_m"] = Param(s.value, 0.0, max(s.high, PLAUSIBLE["soil_sinkage_m"][1]), s.source)
        self.base = Realism(name="sysid-resim", randomize=False, params=params)
        self.env = gym.make("WheelLeg-InSitu-v0", duration_s=120.0, realism=self.base)
        self.u = self.env.unwrapped
        self.log = log
        k0 = max(1, log.first_motion())
        self.start_lengths = np.nanmean(log.length_m[:k0], axis=0)
        roll, pitch = initial_attitude(self.start_lengths)
        self.start = (math.degrees(pitch), math.degrees(roll))
        self.limit = float(self.u.robot.cylinder_speed_limit_m_s)
        self.kp = float(self.u.geometry.cylinder_servo_stiffness_n_m)
        self.rollouts = 0

    def close(self) -> None:
        self.env.close()

    def run(self, values: dict[str, float], dead_steps: int) -> dict[str, np.ndarray]:
        """One re-simulation: the log's commands ``dead_steps`` periods late, the realism at ``values``; per sample
        (after reset, after each step): lengths, attitude, loads, and the cylinders' set-points and forces."""
        from wheelleg_env.sensors import read_mujoco

        realism = self.base.replace(**values)
        u = self.u
        # the env has no public way to swap its realism between episodes (hook asked for): both of its holders
        u.realism = realism
        if getattr(u, "_real", None) is not None:
            u._real.realism = realism
        self.env.reset(seed=0, options={"pitch_deg": self.start[0], "roll_deg": self.start[1]})
        n = self.log.n
        cmd = np.zeros((n, 4))
        if dead_steps < n:
            cmd[dead_steps:] = self.log.cmd_m_s[: n - dead_steps]
        out = {k: np.empty((n, w)) for k, w in (("length", 4), ("att", 2), ("load", 4), ("act", 4), ("force", 4))}
        act, fid = u.index.act_cylinder_state, u.index.act_cylinder

        def record(k: int) -> None:
            f = read_mujoco(u.data, u.index)
            out["length"][k] = f.cylinder_length_m
            out["att"][k] = (f.roll_rad, f.pitch_rad)
            out["load"][k] = f.wheel_force_n
            out["act"][k] = u.data.act[act]
            out["force"][k] = u.data.actuator_force[fid]

        record(0)
        for k in range(n - 1):
            self.env.step(np.clip(cmd[k] / self.limit, -1.0, 1.0))
            record(k + 1)
        self.rollouts += 1
        return out


# -- stage A: the command path -------------------------------------------------------------------------------------
class CommandPath:
    """The cylinder lengths of a candidate command path, re-simulated by the env's own kernel with the forces and
    servo deflections of a full re-simulation (:meth:`Resim.run`)."""

    PARAMS = ("cylinder_lag_s", "cylinder_backlash_m", "cylinder_deadband_m_s")

    def __init__(self, log: ExcitationLog, prior: Realism, sim: dict[str, np.ndarray], geometry: Any):
        self.log, self.prior, self.g = log, prior, geometry
        self.force = sim["force"]
        self.deflection = sim["length"] - sim["act"]  # the servo's: length minus its set-point
        self.act0 = sim["act"][0].copy()
        self.mask = np.all(np.isfinite(log.length_m), axis=1)
        self.sd = max(prior["length_noise_m"].value, 1e-5)
        self.scale = np.array([max(PLAUSIBLE[p][1], 1e-9) for p in self.PARAMS])

    def lengths(self, x: np.ndarray, dead_steps: int) -> np.ndarray:
        lag, play, deadband = (float(v) for v in x)
        g, dt, v = self.g, self.log.dt_s, self.prior
        k = np.array([1.0 if lag <= 0 else 1.0 - math.exp(-dt / lag), deadband, v["cylinder_droop_ratio"].value,
                      float(g.cylinder_force_limit_n), play, v["cylinder_quantum_m"].value, g.cylinder_min_m,
                      g.cylinder_max_m, dt, float(g.cylinder_speed_limit_m_s)])
        n = self.log.n
        cmd = np.zeros((n, 4))
        if dead_steps < n:
            cmd[dead_steps:] = self.log.cmd_m_s[: n - dead_steps]
        pred = np.empty((n, 4))
        _command_path(cmd, k, self.force, self.act0.copy(), pred)
        return pred + self.deflection

    def residual(self, x: np.ndarray, dead_steps: int) -> np.ndarray:
        """Normalised length residuals, each cylinder's constant offset taken out (the start's length is known
        only to the noise of the samples at rest, and the re-simulation starts from the attitude they imply)."""
        r = (self.log.length_m - self.lengths(x, dead_steps))[self.mask]
        r = r - r.mean(axis=0)
        return (r / self.sd).ravel()

    def offsets(self, x: np.ndarray, dead_steps: int) -> np.ndarray:
        return np.mean((self.log.length_m - self.lengths(x, dead_steps))[self.mask], axis=0)


@numba.njit(cache=True, nogil=True)
def _command_path(cmd, k, force, act, pred):  # pragma: no cover - compiled
    """The servos' set-points (``pred``, samples x 4) under the env's command path (its own kernel), the
    integrator of each cylinder's servo advanced by the speed it is commanded each period."""
    lag = np.zeros(4)
    screw = act.copy()
    rod = act.copy()
    out = np.empty(4)
    lo, hi, dt = k[6], k[7], k[8]
    pred[0, :] = act
    for i in range(cmd.shape[0] - 1):
        cylinder_command(cmd[i], k, lag, screw, rod, force[i], act, out)
        for j in range(4):
            act[j] = min(hi, max(lo, act[j] + out[j] * dt))
            pred[i + 1, j] = act[j]


def _ar1_inflation(r: np.ndarray) -> float:
    """sqrt((1 + rho) / (1 - rho)) of a residual's lag-1 autocorrelation (per column, the largest): the factor by
    which correlated residuals widen an interval computed as if they were white."""
    r = np.atleast_2d(r.T).T if r.ndim == 1 else r
    worst = 1.0
    for j in range(r.shape[1]):
        c = r[:, j] - np.mean(r[:, j])
        den = float(np.dot(c, c))
        if den <= 0 or c.size < 3:
            continue
        rho = float(np.clip(np.dot(c[1:], c[:-1]) / den, 0.0, 0.95))
        worst = max(worst, math.sqrt((1 + rho) / (1 - rho)))
    return worst


def fit_command_path(log: ExcitationLog, prior: Realism, sim: dict[str, np.ndarray], geometry: Any,
                     intervals: bool = True) -> tuple[dict[str, Estimate], dict[str, Any], CommandPath, int, np.ndarray]:
    """Stage A (module docstring): the estimates, diagnostics, the model, the dead time and the optimum."""
    cp = CommandPath(log, prior, sim, geometry)
    dt = log.dt_s
    d_hi = int(round(prior["cylinder_delay_s"].high / dt)) + int(round(prior["sensor_latency_s"].high / dt))
    lo = np.zeros(3)
    hi = np.array([PLAUSIBLE[p][1] for p in cp.PARAMS])
    hi = np.minimum(hi, [max(2 * prior[p].high, 1e-6) for p in cp.PARAMS])
    axes = [np.linspace(lo[j], hi[j], n) for j, n in enumerate((13, 9, 9))]
    # the grid: every dead time, lag, play and start speed (the non-smooth ones need it: a gradient sees little)
    grid = np.empty((d_hi + 1, *(a.size for a in axes)))
    for D in range(d_hi + 1):
        for i, lag in enumerate(axes[0]):
            for j, play in enumerate(axes[1]):
                for k, band in enumerate(axes[2]):
                    r = cp.residual(np.array([lag, play, band]), D)
                    grid[D, i, j, k] = 0.5 * float(np.dot(r, r))
    step = 0.01 * hi  # least_squares' finite-difference step, absolute (scipy's for |x| < 1)

    def polish(x0: np.ndarray, D: int, free: list[int], fixed: dict[int, float]) -> Any:
        def res(z: np.ndarray) -> np.ndarray:
            x = np.array(x0, dtype=float)
            x[free] = z
            for j, v in fixed.items():
                x[j] = v
            return cp.residual(x, D)

        return scipy.optimize.least_squares(res, np.clip(np.asarray(x0)[free], lo[free], hi[free]),
                                            bounds=(lo[free], hi[free]), x_scale=hi[free], diff_step=step[free],
                                            max_nfev=100)

    def grid_start(D: int, j: int | None = None, v: float | None = None) -> np.ndarray:
        g = grid[D]
        if j is not None:
            idx = int(np.argmin(np.abs(axes[j] - v)))
            g = np.take(g, [idx], axis=j)
        at = np.unravel_index(int(np.argmin(g)), g.shape)
        x = np.array([axes[m][at[m]] for m in range(3)])
        if j is not None:
            x[j] = v
        return x

    best: dict[int, Any] = {}
    for D in range(d_hi + 1):
        best[D] = polish(grid_start(D), D, [0, 1, 2], {})
    D = min(best, key=lambda d: best[d].cost)
    sol = best[D]
    if not sol.success:
        raise FitError(f"the command path's fit did not converge ({sol.message})")
    r = cp.residual(sol.x, D)
    m = r.size
    s2 = 2 * sol.cost / max(1, m - 8)
    infl = _ar1_inflation(r.reshape(-1, 4))
    threshold = CHI2_95 * s2 * infl**2  # on the sum of squares (cost = half of it)
    # the dead time: every D whose best cost lies within the threshold
    d_set = [d for d in best if 2 * (best[d].cost - sol.cost) <= threshold]
    est: dict[str, Estimate] = {}
    # profiles of the three continuous ones: each scanned, the others (and the dead time) re-fitted
    for j, name in enumerate(cp.PARAMS if intervals else ()):
        values = np.unique(np.concatenate([np.linspace(lo[j], hi[j], 25), [sol.x[j]]]))
        free = [i for i in range(3) if i != j]
        ok = []
        for v in values:
            c = min(polish(grid_start(d, j, v), d, free, {j: v}).cost for d in d_set)
            ok.append(2 * (c - sol.cost) <= threshold)
        ok_v = values[np.array(ok)]
        pad = (hi[j] - lo[j]) / 24
        est[name] = Estimate(name, float(sol.x[j]), float(max(lo[j], ok_v.min() - pad)),
                             float(min(hi[j], ok_v.max() + pad)), "grid + least_squares, profile interval")
    # the split of the dead time into the cylinder's delay and the sensors' latency (module docstring)
    kd_hi = int(round(prior["cylinder_delay_s"].high / dt))
    kl_hi = int(round(prior["sensor_latency_s"].high / dt))
    kl_prior = int(round(prior["sensor_latency_s"].value / dt))
    kl = int(np.clip(kl_prior, max(0, D - kd_hi), min(D, kl_hi)))
    kd = D - kl
    d_lo, d_hi_set = min(d_set), max(d_set)
    for name, value, own_hi, other_hi in (("cylinder_delay_s", kd, kd_hi, kl_hi),
                                          ("sensor_latency_s", kl, kl_hi, kd_hi)):
        k_lo = max(0, d_lo - other_hi)
        k_hi = min(own_hi, d_hi_set)
        p = prior[name]
        # a value acts in whole periods (rounded), so the interval holds the whole rounding bin
        est[name] = Estimate(name, float(np.clip(value * dt, p.low, max(p.high, value * dt))),
                             max(0.0, (k_lo - 0.5) * dt), (k_hi + 0.5) * dt,
                             f"dead-time grid (total {D} periods, set {d_set}), split by the prior's ranges")
    diag = {"dead_time_periods": D, "dead_time_set": d_set, "length_residual_sd": math.sqrt(s2) * cp.sd,
            "length_rms_m": float(np.sqrt(np.mean((r * cp.sd) ** 2))), "autocorrelation_inflation_a": infl,
            "grid_costs": {str(d): float(best[d].cost) for d in best}, "converged_a": bool(sol.success)}
    return est, diag, cp, D, sol.x


# -- stage B: the smooth whole-robot terms (mujoco.sysid) -----------------------------------------------------------
def fit_smooth(log: ExcitationLog, prior: Realism, resim: Resim, command: dict[str, float], dead_steps: int,
               ) -> tuple[dict[str, Estimate], dict[str, Any], dict[str, np.ndarray]]:
    """Stage B (module docstring) with MuJoCo's toolbox."""
    from mujoco import sysid

    sd_att = max(prior["imu_noise_rad"].value, 1e-5)
    sd_load = max(prior["force_noise_n"].value, 1e-3)
    att_meas = np.column_stack([log.roll_rad, log.pitch_rad])
    att_ok = np.all(np.isfinite(att_meas), axis=1)
    load_ok = np.all(np.isfinite(log.load_n), axis=1)
    cache: dict[float, dict[str, np.ndarray]] = {}

    def simulate(sinkage: float) -> dict[str, np.ndarray]:
        key = round(float(sinkage), 12)
        if key not in cache:
            cache[key] = resim.run({**command, "soil_sinkage_m": max(float(sinkage), 1e-5)}, dead_steps)
        return cache[key]

    sink = prior["soil_sinkage_m"]
    s_lo, s_hi = max(1e-4, 0.5 * sink.low), min(PLAUSIBLE["soil_sinkage_m"][1], 2.0 * sink.high)
    b_top = min(PLAUSIBLE["imu_bias_rad"][1], 2.0 * prior["imu_bias_rad"].high + math.radians(0.5))

    def grid_cost(sinkage: float) -> tuple[float, np.ndarray]:
        sim = simulate(sinkage)
        b = np.nanmean(att_meas[att_ok] - sim["att"][att_ok], axis=0)  # the bias at this soil, in closed form
        ra = (att_meas - sim["att"] - b)[att_ok] / sd_att
        rl = (log.load_n - sim["load"])[load_ok] / sd_load
        return float(np.sum(ra**2) + np.sum(rl**2)), b

    # a coarse grid first (the contact makes the cost rough on a fine scale), then the toolbox's optimizer
    starts = np.geomspace(1.5 * s_lo, s_hi / 1.5, 8)
    costs = [grid_cost(float(v)) for v in starts]
    i0 = int(np.argmin([c for c, _ in costs]))
    s0, b0 = float(starts[i0]), costs[i0][1]
    params = sysid.ParameterDict()
    params.add(sysid.Parameter("soil_sinkage_m", s0, s_lo, s_hi))
    params.add(sysid.Parameter("imu_bias_rad/roll", float(np.clip(b0[0], -b_top, b_top)), -b_top, b_top))
    params.add(sysid.Parameter("imu_bias_rad/pitch", float(np.clip(b0[1], -b_top, b_top)), -b_top, b_top))

    def residuals(x: np.ndarray) -> list[np.ndarray]:
        s, br, bp = (float(v) for v in x)
        sim = simulate(s)
        ra = ((att_meas - sim["att"] - [br, bp])[att_ok] / sd_att).ravel()
        rl = ((log.load_n - sim["load"])[load_ok] / sd_load).ravel()
        return [ra, rl]

    def residual_fn(x: np.ndarray, _params: Any = None, **_: Any) -> tuple[list[np.ndarray], None, None]:
        x = np.asarray(x, dtype=float)
        if x.ndim == 2:  # the mujoco backend's batched columns
            cols = [np.concatenate(residuals(x[:, i])) for i in range(x.shape[1])]
            return [np.column_stack(cols)], None, None
        return residuals(x), None, None

    x_scale = np.array([s_hi - s_lo, b_top, b_top])
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # the scipy backend prints its iterations (verbose=2)
        opt_params, result = sysid.optimize(params, residual_fn, optimizer="scipy", verbose=False, x_scale=x_scale,
                                            diff_step=np.array([0.02, 0.01, 0.01]), max_iters=40)
    if not getattr(result, "success", False):
        raise FitError(f"the soil and attitude fit (mujoco.sysid.optimize) did not converge: "
                       f"{' '.join(str(getattr(result, 'message', 'no message')).split())}")
    x = opt_params.as_vector()
    r = residuals(x)
    # intervals from the Jacobian at the optimum (mujoco.sysid's, as if the residuals were white), and a
    # cluster-robust (sandwich) one over contiguous blocks of the log, which holds for correlated residuals
    # and a model that misses a little: the wider of the two
    jac = np.asarray(result.jac)
    _, half = sysid.calculate_intervals(r, jac)
    sim = simulate(x[0])
    ra = (att_meas - sim["att"] - x[1:3])[att_ok]
    rl = (log.load_n - sim["load"])[load_ok]
    infl = max(_ar1_inflation(ra), _ar1_inflation(rl))
    half_s = _sandwich_half_widths(r, jac, [np.flatnonzero(att_ok), np.flatnonzero(load_ok)], (2, 4), log.n)
    half = np.maximum(np.asarray(half, dtype=float) * infl, half_s)
    if not np.all(np.isfinite(half)):
        raise FitError("the soil and attitude fit's intervals are not finite (a parameter the log does not "
                       "identify); record the whole `wheelleg deploy --excite` manoeuvre")
    drift = Z_95 * prior["imu_drift_rad"].high
    est = {"soil_sinkage_m": Estimate("soil_sinkage_m", float(x[0]), float(max(0.0, x[0] - half[0])),
                                      float(x[0] + half[0]), "mujoco.sysid.optimize, Jacobian interval")}
    for j, c in ((1, "roll"), (2, "pitch")):
        h = math.hypot(half[j], drift)
        est[f"imu_bias_rad/{c}"] = Estimate(f"imu_bias_rad/{c}", float(x[j]), float(x[j] - h), float(x[j] + h),
                                            "mujoco.sysid.optimize, Jacobian interval + the prior's drift")
    diag = {"_jac": jac, "_x": x, "rollouts": resim.rollouts, "attitude_rms_rad": float(np.sqrt(np.mean(ra**2))),
            "load_rms_n": float(np.sqrt(np.mean(rl**2))), "autocorrelation_inflation_b": infl,
            "converged_b": bool(result.success), "nfev_b": int(getattr(result, "nfev", 0))}
    return est, diag, sim


def _propagate(log: ExcitationLog, prior: Realism, resim: Resim, est_a: dict[str, Estimate],
               est_b: dict[str, Estimate], diag_b: dict[str, Any], command: dict[str, float], dead_steps: int) -> None:
    """Widen stage B's intervals by stage A's: each command-path parameter moved by its interval's half-width
    (one re-simulation each), the stage-B optimum's linear shift (Gauss-Newton) added in quadrature."""
    jac, x = diag_b.pop("_jac"), diag_b.pop("_x")
    sd_att = max(prior["imu_noise_rad"].value, 1e-5)
    sd_load = max(prior["force_noise_n"].value, 1e-3)
    att = np.column_stack([log.roll_rad, log.pitch_rad])
    att_ok = np.all(np.isfinite(att), axis=1)
    load_ok = np.all(np.isfinite(log.load_n), axis=1)

    def res(values: dict[str, float]) -> np.ndarray:
        sim = resim.run({**values, "soil_sinkage_m": float(x[0])}, dead_steps)
        return np.concatenate([((att - sim["att"] - x[1:3])[att_ok] / sd_att).ravel(),
                               ((log.load_n - sim["load"])[load_ok] / sd_load).ravel()])

    base = res(command)
    pinv = np.linalg.pinv(jac)
    extra = np.zeros(3)
    for name in CommandPath.PARAMS:
        e = est_a[name]
        half = 0.5 * (e.high - e.low)
        if half <= 0:
            continue
        sign = 1.0 if e.value + half <= PLAUSIBLE[name][1] else -1.0
        shifted = res({**command, name: e.value + sign * half})
        extra += (pinv @ (shifted - base)) ** 2  # the optimum's shift for this parameter's half-width
    extra = np.sqrt(extra)
    for j, key in enumerate(("soil_sinkage_m", "imu_bias_rad/roll", "imu_bias_rad/pitch")):
        e = est_b[key]
        h = math.hypot(0.5 * (e.high - e.low), extra[j])
        e.low, e.high = (max(0.0, e.value - h) if key == "soil_sinkage_m" else e.value - h), e.value + h
        e.method += " + stage A's intervals propagated"
    diag_b["propagated_half_widths"] = extra.tolist()


#: Contiguous blocks of the log for the cluster-robust intervals.
BLOCKS = 10


def _sandwich_half_widths(r: list[np.ndarray], jac: np.ndarray, samples: list[np.ndarray], widths: tuple[int, ...],
                          n: int) -> np.ndarray:
    """95 % half-widths of the cluster-robust covariance (J'J)^-1 (sum_b J_b' r_b r_b' J_b) (J'J)^-1, the blocks
    being BLOCKS contiguous stretches of the log (t quantile with BLOCKS - 1 degrees of freedom)."""
    block_of = []
    for idx, w in zip(samples, widths):
        block_of.append(np.repeat((idx * BLOCKS) // max(1, n), w))
    blocks = np.concatenate(block_of)
    rr = np.concatenate(r)
    H = jac.T @ jac
    Hi = np.linalg.pinv(H)
    meat = np.zeros_like(H)
    for b in range(BLOCKS):
        sel = blocks == b
        if np.any(sel):
            g = jac[sel].T @ rr[sel]
            meat += np.outer(g, g)
    cov = Hi @ meat @ Hi * BLOCKS / max(1, BLOCKS - 1)
    return np.sqrt(np.maximum(np.diag(cov), 0.0)) * float(scipy.stats.t.ppf(0.5 + LEVEL / 2, BLOCKS - 1))


# -- the whole fit -------------------------------------------------------------------------------------------------
def fit_log(log: ExcitationLog, prior: Realism, name: str = "sysid") -> FitResult:
    """Fit ``log`` (module docstring); FitError when it does not converge, LogError when the log cannot do."""
    check_log(log, prior)
    resim = Resim(prior, log)
    try:
        dt = log.dt_s
        nominal = {p: prior[p].value for p in CommandPath.PARAMS}
        d0 = int(round(prior["cylinder_delay_s"].value / dt)) + int(round(prior["sensor_latency_s"].value / dt))
        sim = resim.run({**nominal, "soil_sinkage_m": max(prior["soil_sinkage_m"].value, 1e-4)}, d0)
        est_a, diag_a, cp, D, xa = fit_command_path(log, prior, sim, resim.u.geometry, intervals=False)
        command = dict(zip(CommandPath.PARAMS, (float(v) for v in xa)))
        est_b, diag_b, sim_b = fit_smooth(log, prior, resim, command, D)
        # stage A once more with the fitted soil's forces and deflections (they depend on the load)
        est_a, diag_a, cp, D, xa = fit_command_path(log, prior, sim_b, resim.u.geometry)
        lengths = cp.lengths(xa, D) + cp.offsets(xa, D)
        _propagate(log, prior, resim, est_a, est_b, diag_b, dict(zip(CommandPath.PARAMS, (float(v) for v in xa))), D)
    finally:
        resim.close()
    est = {**est_a, **est_b}
    series = {"t_s": log.t_s, "cmd_m_s": log.cmd_m_s, "length_meas_m": log.length_m, "length_sim_m": lengths,
              "att_meas_rad": np.column_stack([log.roll_rad, log.pitch_rad]),
              "att_sim_rad": sim_b["att"] + [est["imu_bias_rad/roll"].value, est["imu_bias_rad/pitch"].value],
              "load_meas_n": log.load_n, "load_sim_n": sim_b["load"]}
    preset = make_preset(prior, est, name, log.path)
    return FitResult(log, prior, est, preset, series, {**diag_a, **diag_b})


def make_preset(prior: Realism, est: dict[str, Estimate], name: str, source: str) -> Realism:
    """The prior with each fitted parameter's value and, as its range, its 95 % interval (``randomize: true``
    then draws inside the intervals). The bias is one magnitude in a preset (both axes, positive sense, when not
    randomised): it gets the larger of the two components' magnitudes, and the range up to their intervals' top."""
    params = dict(prior.params)

    def put(key: str, value: float, low: float, high: float, what: str) -> None:
        lo_p, hi_p = PLAUSIBLE[key]
        low, high = max(lo_p, min(low, value)), min(hi_p, max(high, value))
        value = min(max(value, low), high)
        params[key] = Param(value, low, high, f"sysid {source}: {what}")

    for key in ("cylinder_delay_s", "sensor_latency_s", "cylinder_lag_s", "cylinder_backlash_m",
                "cylinder_deadband_m_s", "soil_sinkage_m"):
        e = est[key]
        put(key, e.value, e.low, e.high, f"95 % interval [{e.low:.4g}, {e.high:.4g}] ({e.method})")
    br, bp = est["imu_bias_rad/roll"], est["imu_bias_rad/pitch"]
    mag = max(abs(br.value), abs(bp.value))
    top = max(abs(br.low), abs(br.high), abs(bp.low), abs(bp.high))
    put("imu_bias_rad", mag, 0.0, top, f"roll {math.degrees(br.value):+.3f} deg [{math.degrees(br.low):+.3f}, "
        f"{math.degrees(br.high):+.3f}], pitch {math.degrees(bp.value):+.3f} deg [{math.degrees(bp.low):+.3f}, "
        f"{math.degrees(bp.high):+.3f}]; a preset holds one magnitude")
    return Realism(name=name[:64] or "sysid", randomize=False, params=params)


def true_instances(realism: Realism, seed: int, env_seed_draw: bool = True) -> dict[str, float]:
    """The fitted instances' true values in the episode an env seeded with ``seed`` draws from ``realism`` (the
    recovery tests' hidden draw): the env draws its realism from its own generator's first integer."""
    if env_seed_draw:
        from gymnasium.utils import seeding

        rng, _ = seeding.np_random(seed)
        episode = int(rng.integers(0, 2**63 - 1))
    else:
        episode = seed
    v = realism.draw(episode)
    out = {k: float(v[k]) for k in FITTED if k not in SIGNED}
    bias = signed_components(episode, "imu_bias_rad", realism["imu_bias_rad"], realism.randomize)
    out["imu_bias_rad/roll"], out["imu_bias_rad/pitch"] = float(bias[0]), float(bias[1])
    return out


__all__ = ["Estimate", "FITTED", "FitError", "FitResult", "INSTANCES", "check_log", "fit_log", "make_preset",
           "true_instances"]
