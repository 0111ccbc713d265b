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
a grid over every dead time (whole periods), lag, play and start speed, then Nelder-Mead from the grid's best
distinct points (the cost is piecewise constant on a fine scale: the rod's steps, the threshold; a
finite-difference gradient sees nothing there), and **profile intervals** (each parameter scanned outwards on a
fine grid, the others and the dead time re-fitted, the ends where the cost rises by chi2(1, 0.95) times the
residual variance times n / n_eff, the residual's integrated autocorrelation: :func:`_ess_factor`).

Only the dead time from command to feedback, ``cylinder_delay_s + sensor_latency_s``, is seen in a log: every
sensor on the bus shares the one latency, so a command's effect shows up after their sum whatever the split. The
fit reports the sum (``dead_time_s``); the split is not identifiable and not fitted: the preset keeps the prior's
latency (inside what the sum allows) and says so in both parameters' sources.

**B. the smooth whole-robot terms** (``soil_sinkage_m``, the attitude sensor's bias in roll and pitch) over full
MuJoCo re-simulations of the attitude (its bias and slow drift taken out: a piecewise-linear curve) and the
wheel loads with stage A's command path, each signal over its own residual noise. The loads follow the start
attitude chaotically (the tyres' stick and slip under the legs), and the start is known only to the noise of the
lengths at rest: the start is drawn :data:`START_DRAWS` times from that, at each draw a profile over a grid of
sinkages gives a vertex and a curvature (or :func:`mujoco.sysid.calculate_intervals`' Gauss-Newton variance, the
wider, times n / n_eff of the score), and Rubin's rules combine the draws (:func:`_rubin`). Stage A's intervals
are propagated (the vertex's shift at each edge). The bias is the attitude residual's mean, combined the same
way; its interval adds the prior's slow drift (``imu_drift_rad``, its range's top) in quadrature: over a log
shorter than the drift's correlation time a bias and a drift look the same.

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
#: The fitted quantities' instances (a signed parameter per component). ``dead_time_s`` is
#: ``cylinder_delay_s + sensor_latency_s`` in the whole control periods the env applies: a bus log identifies
#: only their sum (every sensor shares the one latency), so the split is not fitted (the preset keeps the prior's
#: split, its source says so).
INSTANCES: tuple[str, ...] = ("dead_time_s", "cylinder_lag_s", "cylinder_backlash_m", "cylinder_deadband_m_s",
                              "imu_bias_rad/roll", "imu_bias_rad/pitch", "soil_sinkage_m")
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
        self.restart(self.start_lengths)
        self.limit = float(self.u.robot.cylinder_speed_limit_m_s)
        self.kp = float(self.u.geometry.cylinder_servo_stiffness_n_m)
        self.rollouts = 0

    def restart(self, lengths_m: np.ndarray) -> None:
        """Start the re-simulations at the attitude these cylinder lengths stand at on flat ground."""
        roll, pitch = initial_attitude(np.asarray(lengths_m, dtype=float))
        self.start = (math.degrees(pitch), math.degrees(roll))

    def close(self) -> None:
        self.env.close()

    def run(self, values: dict[str, float], dead_steps: int, start_offset_deg: tuple[float, float] = (0.0, 0.0),
            ) -> dict[str, np.ndarray]:
        """One re-simulation: the log's commands ``dead_steps`` periods late, the realism at ``values``, the start
        (pitch, roll) moved by ``start_offset_deg``; per sample (after reset, after each step): lengths, attitude,
        loads, and the cylinders' set-points and forces."""
        from wheelleg_env.sensors import read_mujoco

        realism = self.base.replace(**values)
        u = self.u
        # the env has no public way to swap its realism between episodes (asked for: docs/sysid.md): both of
        # its holders
        u.realism = realism
        if getattr(u, "_real", None) is not None:
            u._real.realism = realism
        self.env.reset(seed=0, options={"pitch_deg": self.start[0] + float(start_offset_deg[0]),
                                        "roll_deg": self.start[1] + float(start_offset_deg[1])})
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


def _ess_factor(r: np.ndarray) -> float:
    """n / n_eff of a residual (per column, the largest): ``1 + 2 sum_k rho_k``, the autocorrelations summed over
    Geyer's initial positive sequence (pairs of lags while their sum stays positive). The factor by which
    correlated residuals (what the model misses is slow: it is correlated over many samples) widen an interval
    computed as if they were white; 1 for white residuals. A lag-1 (AR(1)) factor undercounts a residual whose
    correlation decays slower than geometrically."""
    r = r.reshape(-1, 1) if r.ndim == 1 else r
    worst = 1.0
    for j in range(r.shape[1]):
        c = r[:, j] - np.mean(r[:, j])
        n = c.size
        den = float(np.dot(c, c))
        if den <= 0 or n < 8:
            continue
        f = np.fft.rfft(c, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[: n // 2] / den
        tau = -1.0  # 1 + 2 sum_{k>=1} rho_k = -rho_0 + 2 sum_{k>=0} rho_k, summed in pairs (Geyer)
        for k in range(0, acf.size - 1, 2):
            pair = acf[k] + acf[k + 1]
            if pair <= 0:
                break
            tau += 2.0 * pair
        worst = max(worst, min(float(n) / 4.0, tau))
    return worst


def _minimize(f: Any, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, float]:
    """Nelder-Mead in the box (scaled to [0, 1]): the cost has steps on a fine scale (the rod's set-point moves in
    steps, the deadband is a threshold), where a finite-difference gradient sees nothing or noise."""
    span = np.maximum(hi - lo, 1e-12)

    def g(z: np.ndarray) -> float:
        return f(lo + np.clip(z, 0.0, 1.0) * span)

    z0 = np.clip((np.asarray(x0, dtype=float) - lo) / span, 0.0, 1.0)
    simplex = [z0] + [np.clip(z0 + np.where(np.arange(z0.size) == i, 0.06 if z0[i] < 0.5 else -0.06, 0.0), 0, 1)
                      for i in range(z0.size)]
    res = scipy.optimize.minimize(g, z0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * z0.size,
                                  options={"initial_simplex": np.array(simplex), "xatol": 2e-3, "fatol": 1e-3,
                                           "maxfev": 300 * z0.size})
    z = np.clip(res.x, 0.0, 1.0)
    fz = float(res.fun)
    if g(z0) < fz:
        z, fz = z0, g(z0)
    return lo + z * span, fz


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

    def cost(x: np.ndarray, D: int) -> float:
        r = cp.residual(np.asarray(x, dtype=float), D)
        return 0.5 * float(np.dot(r, r))

    # the grid: every dead time, lag, play and start speed (the non-smooth ones need it: a gradient sees little)
    grid = np.empty((d_hi + 1, *(a.size for a in axes)))
    for D in range(d_hi + 1):
        for i, lag in enumerate(axes[0]):
            for j, play in enumerate(axes[1]):
                for k, band in enumerate(axes[2]):
                    grid[D, i, j, k] = cost(np.array([lag, play, band]), D)

    def starts(D: int, count: int) -> list[np.ndarray]:
        order = np.argsort(grid[D], axis=None)
        out: list[np.ndarray] = []
        for flat in order:
            at = np.unravel_index(int(flat), grid[D].shape)
            x = np.array([axes[m][at[m]] for m in range(3)])
            if all(np.max(np.abs(x - y) / hi) > 0.2 for y in out):  # distinct basins, not grid neighbours
                out.append(x)
            if len(out) == count:
                break
        return out

    # each dead time's optimum: Nelder-Mead from its grid's best distinct points
    best: dict[int, tuple[np.ndarray, float]] = {}
    for D in range(d_hi + 1):
        cands = [_minimize(lambda x, D=D: cost(x, D), x0, lo, hi) for x0 in starts(D, 4)]
        best[D] = min(cands, key=lambda c: c[1])
    D = min(best, key=lambda d: best[d][1])
    x_best, c_best = best[D]
    if not np.isfinite(c_best):
        raise FitError("the command path's fit did not converge (a non-finite cost: the log's lengths)")
    r = cp.residual(x_best, D)
    m = r.size
    s2 = 2 * c_best / max(1, m - 8)
    ess = _ess_factor(r.reshape(-1, 4))
    threshold = CHI2_95 * s2 * ess  # on the sum of squares (cost = half of it)
    # the dead time: every D whose best cost lies within the threshold (each D's own optimum is a profile's)
    d_set = [d for d in best if 2 * (best[d][1] - c_best) <= threshold]
    est: dict[str, Estimate] = {}
    ess_j: dict[str, float] = {}
    # profiles of the three continuous ones: each scanned outwards from the optimum on a fine grid, the others
    # re-fitted at every dead time of the set (a profile never falls below a dead time's own optimum, so the
    # dead times outside the set cannot enter it), warm-started from the neighbouring value
    for j, name in enumerate(cp.PARAMS if intervals else ()):
        free = [i for i in range(3) if i != j]
        h = (hi[j] - lo[j]) / 48
        # this parameter's own effective sample size: its score's (the residual's slope in it, times the residual,
        # per sample) integrated autocorrelation; a parameter seen in a few stretches of the log (the start
        # speed: the slow ramps) has its information there, where what the model misses is correlated
        xp, xm = x_best.copy(), x_best.copy()
        xp[j], xm[j] = min(hi[j], x_best[j] + h), max(lo[j], x_best[j] - h)
        slope = (cp.residual(xp, D) - cp.residual(xm, D)) / max(xp[j] - xm[j], 1e-15)
        ess_j[name] = max(ess, _ess_factor((slope * r).reshape(-1, 4).sum(axis=1)))
        thr = CHI2_95 * s2 * ess_j[name]
        seen: dict[float, float] = {float(x_best[j]): c_best}

        def prof(v: float, warm: dict[int, np.ndarray]) -> float:
            out = math.inf
            for d in d_set:
                def f(z: np.ndarray, d: int = d) -> float:
                    x = np.empty(3)
                    x[free], x[j] = z, v
                    return cost(x, d)
                x0 = warm.get(d, best[d][0])[free]
                z, c = _minimize(f, x0, lo[free], hi[free])
                k = int(np.argmin(np.abs(axes[j] - v)))
                g = np.take(grid[d], [k], axis=j)
                at = np.unravel_index(int(np.argmin(g)), g.shape)
                zg = np.array([axes[mm][at[mm]] for mm in free])
                if f(zg) < c + 1e-9 or c > c_best + threshold:  # a second start where the warm one is poor
                    z2, c2 = _minimize(f, zg, lo[free], hi[free])
                    if c2 < c:
                        z, c = z2, c2
                x = np.empty(3)
                x[free], x[j] = z, v
                warm[d] = x
                out = min(out, c)
            return out

        for sgn in (-1.0, 1.0):
            warm = {d: best[d][0].copy() for d in d_set}
            v, misses = float(x_best[j]), 0
            while misses < 3:
                v = v + sgn * h
                if v < lo[j] - 1e-15 or v > hi[j] + 1e-15:
                    break
                v = float(np.clip(v, lo[j], hi[j]))
                c = prof(v, warm)
                seen[v] = c
                c_min = min(seen.values())
                misses = misses + 1 if 2 * (c - c_min) > thr else 0
        vs = np.array(sorted(seen))
        cs = np.array([seen[v] for v in vs])
        c_min = float(cs.min())
        ok = 2 * (cs - c_min) <= thr
        v_hat = float(vs[int(np.argmin(cs))])
        idx = np.flatnonzero(ok)
        a, b = int(idx.min()), int(idx.max())

        # the ends: the cost has steps (a threshold, the rod's steps), so the crossing between the last value
        # inside and the first outside is found by bisection (evaluated, not interpolated), and the end is the
        # outside value it leaves (the interval errs by at most 1/16 of the grid's step, outwards)
        def end(v_in: float, v_out: float) -> float:
            for _ in range(4):
                mid = 0.5 * (v_in + v_out)
                c = prof(mid, {d: best[d][0].copy() for d in d_set})
                if 2 * (c - c_min) <= thr:
                    v_in = mid
                else:
                    v_out = mid
            return v_out

        low = end(float(vs[a]), float(vs[a - 1])) if a > 0 else float(vs[0])
        high = end(float(vs[b]), float(vs[b + 1])) if b < vs.size - 1 else float(vs[-1])
        est[name] = Estimate(name, v_hat, float(max(lo[j], min(low, v_hat))), float(min(hi[j], max(high, v_hat))),
                             "grid + Nelder-Mead, profile interval (dead time re-fitted; effective sample size)")
        if c_min < c_best - 1e-9:  # the profile found a better optimum: the others follow it
            c_best = c_min
    sol_x = x_best
    # the dead time: only the sum of the cylinder's delay and the sensors' latency is seen (module docstring); a
    # value acts in whole periods (rounded), so the interval holds the whole rounding bin of each period in the set
    est["dead_time_s"] = Estimate("dead_time_s", D * dt, max(0.0, (min(d_set) - 0.5) * dt), (max(d_set) + 0.5) * dt,
                                  f"dead-time grid ({D} periods; the set within the threshold {d_set})")
    diag = {"dead_time_periods": D, "dead_time_set": d_set, "length_residual_sd": math.sqrt(s2) * cp.sd,
            "length_rms_m": float(np.sqrt(np.mean((r * cp.sd) ** 2))), "ess_factor_a": ess,
            "ess_factor_a_by_parameter": ess_j,
            "grid_costs": {str(d): float(best[d][1]) for d in best}, "converged_a": True}
    return est, diag, cp, D, sol_x


# -- stage B: the smooth whole-robot terms (mujoco.sysid) -----------------------------------------------------------
#: The attitude sensor's slow drift (a Gauss-Markov process, ``imu_drift_tau_s`` >= 5 s in the prototype) is taken
#: out of the attitude residual as a piecewise-linear curve with knots this far apart (its constant part is the
#: bias): left in, a drift of 0.1 deg pulls the sinkage to fit it.
DRIFT_KNOT_S = 2.5
#: Draws of the start attitude from what the lengths at rest tell of it (multiple imputation): the loads follow
#: the start chaotically (the tyres' stick and slip under the legs), so its uncertainty is carried by draws.
START_DRAWS = 8
START_SEED = 40
#: The sinkage profile of each draw: this many points over +-SINK_SPAN_MM (or 15 %) about stage A's soil.
SINK_POINTS = 9
SINK_SPAN_MM = 0.8


class SmoothModel:
    """Stage B's residuals: the attitude, its bias (the mean) and its slow drift (:data:`DRIFT_KNOT_S`) taken out,
    and the wheel loads, each over its own noise (estimated from the residuals: feasible generalised least
    squares), at ``theta`` = (sinkage mm, start pitch and roll offsets deg)."""

    def __init__(self, log: ExcitationLog, prior: Realism, resim: Resim, command: dict[str, float], dead_steps: int):
        self.log, self.resim, self.command, self.dead = log, resim, dict(command), int(dead_steps)
        self.att = np.column_stack([log.roll_rad, log.pitch_rad])
        self.att_ok = np.all(np.isfinite(self.att), axis=1)
        self.load_ok = np.all(np.isfinite(log.load_n), axis=1)
        t = log.t_s[self.att_ok]
        knots = np.arange(0.0, float(t.max()) + DRIFT_KNOT_S, DRIFT_KNOT_S) if t.size else np.zeros(1)
        hats = np.clip(1.0 - np.abs(t[:, None] - knots[None, :]) / DRIFT_KNOT_S, 0.0, None)
        hats = hats[:, hats.sum(axis=0) > 1e-9]
        self.Q = np.linalg.qr(hats)[0] if hats.size else np.ones((t.size, 1)) / math.sqrt(max(1, t.size))
        self.sd_att = max(prior["imu_noise_rad"].value, 1e-5)
        self.sd_load = max(prior["force_noise_n"].value, 1e-3)
        self.cache: dict[tuple, dict[str, np.ndarray]] = {}
        # the residual's rows as samples of the log (for the score's autocorrelation and the blocks)
        self.rows = np.concatenate([np.repeat(np.flatnonzero(self.att_ok), 2),
                                    np.repeat(np.flatnonzero(self.load_ok), 4)])

    def sim(self, theta: np.ndarray, command: dict[str, float] | None = None, dead: int | None = None,
            ) -> dict[str, np.ndarray]:
        command = self.command if command is None else command
        dead = self.dead if dead is None else dead
        key = (round(float(theta[0]), 9), round(float(theta[1]), 9), round(float(theta[2]), 9), dead,
               tuple(sorted((k, round(v, 12)) for k, v in command.items())))
        if key not in self.cache:
            self.cache[key] = self.resim.run({**command, "soil_sinkage_m": max(float(theta[0]) * 1e-3, 1e-5)}, dead,
                                             (float(theta[1]), float(theta[2])))
        return self.cache[key]

    def parts(self, theta: np.ndarray, **kw: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(bias (2,), the attitude residual less bias and drift (rad), the load residual (N), the re-simulation)."""
        sim = self.sim(theta, **kw)
        e = (self.att - sim["att"])[self.att_ok]
        hp = e - self.Q @ (self.Q.T @ e)
        return e.mean(axis=0), hp, (self.log.load_n - sim["load"])[self.load_ok], sim

    def residual(self, theta: np.ndarray, **kw: Any) -> np.ndarray:
        _, hp, rl, _ = self.parts(theta, **kw)
        return np.concatenate([(hp / self.sd_att).ravel(), (rl / self.sd_load).ravel()])

    @property
    def dof_lost(self) -> int:
        return 2 * self.Q.shape[1]


def start_draws(log: ExcitationLog, resim: Resim, length_sd_m: float, count: int) -> np.ndarray:
    """``count`` draws of the start attitude (pitch, roll offsets in deg from ``resim.start``) from what the log
    knows of it: the mean of the cylinder lengths at rest, to their noise over the samples at rest."""
    k0 = max(1, log.first_motion())
    n_rest = int(np.sum(np.all(np.isfinite(log.length_m[:k0]), axis=1)))
    sd = length_sd_m / math.sqrt(max(1, n_rest))
    rng = np.random.default_rng(START_SEED)  # fixed: a log's fit is reproducible
    out = np.empty((count, 2))
    for k in range(count):
        roll, pitch = initial_attitude(resim.start_lengths + sd * rng.standard_normal(4))
        out[k] = (math.degrees(pitch) - resim.start[0], math.degrees(roll) - resim.start[1])
    return out


def _parabola(s: np.ndarray, c: np.ndarray) -> tuple[float, float, int]:
    """The vertex and curvature ``a`` (c ~ c_min + a (s - vertex)^2) of a quadratic through the five grid points
    about the lowest (the cost is rough on a fine scale: a quadratic over a stretch smooths it), and the centre."""
    i = int(np.argmin(c))
    a0 = int(np.clip(i - 2, 0, max(0, s.size - 5)))
    sel = slice(a0, a0 + 5)
    a, b, _ = np.polyfit(s[sel], c[sel], 2)
    if a <= 0:
        a, b, _ = np.polyfit(s, c, 2)
    if a <= 0:
        return float(s[i]), 0.0, i
    return float(np.clip(-b / (2 * a), s[0], s[-1])), float(a), i


def _rubin(q: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Rubin's rules over ``m`` draws of a nuisance: the estimate (the mean of ``q``) and its 95 % half-width from
    the total variance W + (1 + 1/m) B (``w`` each draw's own variance, B the variance between the draws), with
    the t quantile of Rubin's degrees of freedom."""
    m = q.size
    qbar, wbar = float(np.mean(q)), float(np.mean(w))
    b = float(np.var(q, ddof=1)) if m > 1 else 0.0
    t = wbar + (1 + 1 / m) * b
    if b <= 0 or m < 2:
        return qbar, Z_95 * math.sqrt(t)
    nu = (m - 1) * (1 + wbar / ((1 + 1 / m) * b)) ** 2
    return qbar, float(scipy.stats.t.ppf(0.5 + LEVEL / 2, nu)) * math.sqrt(t)


def fit_smooth(log: ExcitationLog, prior: Realism, resim: Resim, command: dict[str, float], dead_steps: int,
               length_sd_m: float | None = None, alternatives: dict[str, tuple[dict[str, float], int]] | None = None,
               centre_mm: float | None = None,
               ) -> tuple[dict[str, Estimate], dict[str, Any], dict[str, np.ndarray]]:
    """Stage B (module docstring). Without ``length_sd_m``: only the coarse grid's best sinkage (no intervals),
    for stage A's second pass. With it: the start drawn :data:`START_DRAWS` times from the lengths at rest, at
    each a sinkage profile over a grid about ``centre_mm`` and its quadratic's vertex and curvature (the interval
    over the effective sample size of the score), the draws combined by Rubin's rules; ``alternatives``: stage
    A's command paths at its intervals' edges (:func:`_alternatives`), each one's shift of the vertex added."""
    from mujoco import sysid

    model = SmoothModel(log, prior, resim, command, dead_steps)
    sink = prior["soil_sinkage_m"]
    s_lo = 1e3 * max(1e-4, 0.5 * sink.low)
    s_hi = 1e3 * min(PLAUSIBLE["soil_sinkage_m"][1], 2.0 * sink.high)
    if centre_mm is None:
        grid = np.geomspace(1.5 * s_lo, s_hi / 1.5, 8)
        costs = [float(np.sum(model.residual(np.array([v, 0.0, 0.0])) ** 2)) for v in grid]
        centre_mm = float(grid[int(np.argmin(costs))])
    s0 = float(np.clip(centre_mm, s_lo, s_hi))
    # each signal's noise from its own residual (then fixed: feasible generalised least squares)
    b0, hp, rl, sim0 = model.parts(np.array([s0, 0.0, 0.0]))
    model.sd_att = max(math.sqrt(float(np.sum(hp**2)) / max(1, hp.size - model.dof_lost)), 1e-6)
    model.sd_load = max(float(np.sqrt(np.mean(rl**2))), 1e-3)
    if length_sd_m is None:
        est = {"soil_sinkage_m": Estimate("soil_sinkage_m", s0 * 1e-3, s0 * 1e-3, s0 * 1e-3, "coarse grid")}
        return est, {"rollouts": resim.rollouts}, sim0
    span = max(SINK_SPAN_MM, 0.15 * s0)
    h = 2 * span / (SINK_POINTS - 1)
    draws = start_draws(log, resim, length_sd_m, START_DRAWS)
    n_r = model.residual(np.array([s0, 0.0, 0.0])).size
    dof = max(1, n_r - 1 - model.dof_lost)

    def profile(dp: float, dr: float, centre: float) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        """The grid about ``centre`` (moved, at most 4 times, while its least lies at an edge inside the bounds)."""
        for _ in range(5):
            lo_g = float(np.clip(centre - span, s_lo, s_hi - 2 * span))
            grid = lo_g + h * np.arange(SINK_POINTS)
            res = [model.residual(np.array([s, dp, dr])) for s in grid]
            c = np.array([float(np.dot(r, r)) for r in res])
            i = int(np.argmin(c))
            if (i == 0 and grid[0] > s_lo + 1e-9) or (i == grid.size - 1 and grid[-1] < s_hi - 1e-9):
                centre = float(grid[i])
                continue
            return grid, res, c
        raise FitError(f"the soil sinkage's profile has no least inside {s_lo:.2f}-{s_hi:.2f} mm (the loads do "
                       "not identify it); record the whole `wheelleg deploy --excite` manoeuvre")

    q, w, qb, wb, tau = [], [], [], [], []
    centre = s0
    for dp, dr in draws:
        grid, res, c = profile(dp, dr, centre)
        v, a, i = _parabola(grid, c)
        centre = v
        if a <= 0:
            raise FitError("the soil sinkage's profile has no curvature (the log's loads do not identify it): "
                           "record the whole `wheelleg deploy --excite` manoeuvre")
        s2 = float(c[i]) / dof
        # the score of the sinkage over the log's samples (the residual's slope across the grid's neighbours)
        j0, j1 = max(0, i - 1), min(grid.size - 1, i + 1)
        slope = (res[j1] - res[j0]) / (grid[j1] - grid[j0])
        score = np.zeros(log.n)
        np.add.at(score, model.rows, slope * res[i])
        ess = _ess_factor(score)
        # the within-draw variance: the quadratic's curvature, or mujoco.sysid's Gauss-Newton interval from the
        # residual's slope (its t quantile taken back out), the wider, times n / n_eff
        sigma_gn, _ = sysid.calculate_intervals([res[i]], slope[:, None])
        q.append(v)
        w.append(max(s2 / a, float(sigma_gn[0, 0])) * ess)
        tau.append(ess)
        # the bias at this draw: the attitude residual's mean at the nearest grid sinkage, its slope in sinkage
        k = int(np.argmin(np.abs(grid - v)))
        bk, hpk, *_ = model.parts(np.array([grid[k], dp, dr]))
        bj0, *_ = model.parts(np.array([grid[j0], dp, dr]))
        bj1, *_ = model.parts(np.array([grid[j1], dp, dr]))
        dbds = (bj1 - bj0) / (grid[j1] - grid[j0])
        qb.append(bk + dbds * (v - grid[k]))
        white = np.array([model.sd_att**2 * _ess_factor(hpk[:, m]) / max(1, hpk.shape[0]) for m in range(2)])
        wb.append(white + dbds**2 * w[-1])
    q, w = np.array(q), np.array(w)
    s_hat, half = _rubin(q, w)
    # stage A's intervals: each edge's shift of the vertex (the last draw's start, the same three grid points)
    dp, dr = draws[-1]
    k = int(np.clip(np.argmin(np.abs(grid - q[-1])), 1, grid.size - 2))
    pts = grid[k - 1: k + 2]

    def vertex3(cmd: dict[str, float] | None, dead: int | None) -> tuple[float, np.ndarray]:
        c3 = np.array([float(np.sum(model.residual(np.array([s, dp, dr]), command=cmd, dead=dead) ** 2))
                       for s in pts])
        bb, *_ = model.parts(np.array([pts[1], dp, dr]), command=cmd, dead=dead)
        den = c3[0] - 2 * c3[1] + c3[2]
        return (float(pts[1] + 0.5 * h * (c3[0] - c3[2]) / den) if den > 0 else float(pts[1])), bb

    shifts: dict[str, float] = {}
    extra_b = np.zeros(2)
    if alternatives:
        v0, bb0 = vertex3(None, None)
        for label, (values, dead) in alternatives.items():
            va, bba = vertex3(values, dead)
            shifts[label] = float(np.clip(va - v0, -span, span))
            extra_b += (bba - bb0) ** 2
    half = math.sqrt(half**2 + sum(x**2 for x in shifts.values()))
    if not math.isfinite(half):
        raise FitError("the soil sinkage's interval is not finite; record the whole `wheelleg deploy --excite` "
                       "manoeuvre")
    est = {"soil_sinkage_m": Estimate("soil_sinkage_m", s_hat * 1e-3, max(0.0, s_hat - half) * 1e-3,
                                      (s_hat + half) * 1e-3,
                                      f"profile over a grid at {START_DRAWS} draws of the start (Rubin's rules; "
                                      "effective sample size) + stage A's intervals")}
    # the bias: the attitude residual's mean, combined over the draws the same way, stage A's edges and the
    # prior's drift (over a log shorter than the drift's correlation time a bias and a drift look the same)
    drift = Z_95 * prior["imu_drift_rad"].high
    qb, wb = np.array(qb), np.array(wb)
    for m, c in enumerate(("roll", "pitch")):
        bm, hb = _rubin(qb[:, m], wb[:, m])
        hb = math.sqrt(hb**2 + extra_b[m] + drift**2)
        est[f"imu_bias_rad/{c}"] = Estimate(f"imu_bias_rad/{c}", bm, bm - hb, bm + hb,
                                            "attitude residual's mean (drift curve out) over the start's draws "
                                            "(Rubin's rules) + stage A's intervals + the prior's drift")
    sim = model.sim(np.array([s_hat, 0.0, 0.0]))
    diag = {"rollouts": resim.rollouts, "attitude_rms_rad": float(np.sqrt(np.mean(hp**2))),
            "load_rms_n": float(np.sqrt(np.mean(rl**2))), "sd_attitude_rad": model.sd_att,
            "sd_load_n": model.sd_load, "sinkage_draws_mm": q.tolist(), "sinkage_within_sd_mm": np.sqrt(w).tolist(),
            "ess_factor_b": tau, "start_draws_deg": draws.tolist(), "propagated_shifts_mm": shifts}
    return est, diag, sim


def _alternatives(est_a: dict[str, Estimate], command: dict[str, float], dead: int, diag_a: dict[str, Any],
                  ) -> dict[str, tuple[dict[str, float], int]]:
    """Stage A's command paths at its intervals' edges: each continuous parameter moved by its interval's
    half-width (towards the wider side), and every other dead time of the set."""
    out: dict[str, tuple[dict[str, float], int]] = {}
    for name in CommandPath.PARAMS:
        e = est_a[name]
        up, down = e.high - e.value, e.value - e.low
        if max(up, down) <= 0:
            continue
        out[name] = ({**command, name: e.value + up if up >= down else e.value - down}, dead)
    for d in diag_a["dead_time_set"]:
        if d != dead:
            out[f"dead time {d}"] = (dict(command), int(d))
    return out


#: Contiguous blocks of the log for the cluster-robust intervals.
BLOCKS = 10


def _sandwich_half_widths(r: np.ndarray, jac: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """95 % half-widths of the cluster-robust covariance (J'J)^-1 (sum_b J_b' r_b r_b' J_b) (J'J)^-1, the blocks
    being BLOCKS contiguous stretches of the log (``rows``: each residual's sample; t quantile with BLOCKS - 1
    degrees of freedom)."""
    blocks = (rows * BLOCKS) // max(1, n)
    H = jac.T @ jac
    Hi = np.linalg.pinv(H)
    meat = np.zeros_like(H)
    for b in range(BLOCKS):
        sel = blocks == b
        if np.any(sel):
            g = jac[sel].T @ r[sel]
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
        command = dict(zip(CommandPath.PARAMS, (float(v) for v in xa)))
        # stage B with that command path: the intervals, stage A's propagated
        est_b, diag_b, sim_b = fit_smooth(log, prior, resim, command, D, diag_a["length_residual_sd"],
                                          _alternatives(est_a, command, D, diag_a),
                                          centre_mm=est_b["soil_sinkage_m"].value * 1e3)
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

    for key in ("cylinder_lag_s", "cylinder_backlash_m", "cylinder_deadband_m_s", "soil_sinkage_m"):
        e = est[key]
        put(key, e.value, e.low, e.high, f"95 % interval [{e.low:.4g}, {e.high:.4g}] ({e.method})")
    # the dead time's split: not identifiable from a bus log; the prior's latency (inside what the sum allows),
    # each part's range every split of the interval that the prior's ranges allow
    dead = est["dead_time_s"]
    d_lat, d_del = prior["sensor_latency_s"], prior["cylinder_delay_s"]
    latency = float(np.clip(d_lat.value, max(d_lat.low, dead.value - d_del.high), min(d_lat.high, dead.value)))
    latency = min(max(latency, 0.0), dead.value)
    delay = dead.value - latency
    why = (f"only the sum with {{other}} is identified from a bus log (every sensor shares the one latency): dead "
           f"time {dead.value * 1e3:.0f} ms, 95 % [{dead.low * 1e3:.0f}, {dead.high * 1e3:.0f}] ms; this part is "
           "the prior's split, not fitted")
    put("cylinder_delay_s", delay, max(0.0, dead.low - d_lat.high), min(d_del.high, dead.high),
        why.format(other="sensor_latency_s"))
    put("sensor_latency_s", latency, max(0.0, dead.low - d_del.high), min(d_lat.high, dead.high),
        why.format(other="cylinder_delay_s"))
    br, bp = est["imu_bias_rad/roll"], est["imu_bias_rad/pitch"]
    mag = max(abs(br.value), abs(bp.value))
    top = max(abs(br.low), abs(br.high), abs(bp.low), abs(bp.high))
    put("imu_bias_rad", mag, 0.0, top, f"roll {math.degrees(br.value):+.3f} deg [{math.degrees(br.low):+.3f}, "
        f"{math.degrees(br.high):+.3f}], pitch {math.degrees(bp.value):+.3f} deg [{math.degrees(bp.low):+.3f}, "
        f"{math.degrees(bp.high):+.3f}]; a preset holds one magnitude")
    return Realism(name=name[:64] or "sysid", randomize=False, params=params)


def true_instances(realism: Realism, seed: int, env_seed_draw: bool = True, period_s: float = 0.02,
                   ) -> dict[str, float]:
    """The fitted instances' true values in the episode an env seeded with ``seed`` draws from ``realism`` (the
    recovery tests' hidden draw): the env draws its realism from its own generator's first integer. The dead time
    is what the env applies: the delay and the latency each in whole periods of ``period_s``."""
    if env_seed_draw:
        from gymnasium.utils import seeding

        rng, _ = seeding.np_random(seed)
        episode = int(rng.integers(0, 2**63 - 1))
    else:
        episode = seed
    v = realism.draw(episode)
    out = {k: float(v[k]) for k in FITTED if k not in SIGNED}
    out["dead_time_s"] = period_s * (int(round(out["cylinder_delay_s"] / period_s))
                                     + int(round(out["sensor_latency_s"] / period_s)))
    bias = signed_components(episode, "imu_bias_rad", realism["imu_bias_rad"], realism.randomize)
    out["imu_bias_rad/roll"], out["imu_bias_rad/pitch"] = float(bias[0]), float(bias[1])
    return out


__all__ = ["Estimate", "FITTED", "FitError", "FitResult", "INSTANCES", "check_log", "fit_log", "make_preset",
           "true_instances"]
