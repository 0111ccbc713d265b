"""The realism model at work in an env: one episode's draw of a :class:`~wheelleg_env.realism.Realism`, applied
to the MuJoCo model at reset, to the cylinder commands at each step and to the sensors at each observation.

What each parameter does here (the parameters themselves: :mod:`wheelleg_env.realism`):

* **the cylinder's command path** (:meth:`RealRobot.command`), from the policy's speed command to the servo's
  set-point: a dead time (``cylinder_delay_s``, whole control periods), a first-order lag, the start-speed
  deadband, the speed droop with the load the cylinder pushes against (the actuator's force against its limit),
  then the screw's motion is integrated and passed through the play between screw and rod (backlash: a
  reversal moves the rod only once the play is taken up) and rounded to the stepper's steps; the servo is
  commanded to reach that set-point within the period (never faster than the speed limit);
* **the model** at reset (:meth:`RealRobot.apply_model`): body mass and centre of mass, tyre friction, the
  cylinders' friction (force the motor spends before it moves the load: the servo's force range shrinks by it),
  rolling resistance (a torque against each wheel's spin of ratio x static load x radius, set each period), and
  compliant soil: a vertical slide under each wheel, a spring that a wheel's share of the weight sinks by the
  sinkage asked for, with its damping (a soft contact through MuJoCo's ``solref`` would give the same sinkage, but
  a wheel deep in a heightfield touches three times as many of its cells, and the step cost half as much again);
* **the sensors** (:meth:`RealRobot.sensor_noise`): the attitude sensor's per-episode bias, white noise and a
  Gauss-Markov drift on roll and pitch, gyro noise, cylinder length noise and the length read in steps, load
  cell noise; ``sensor_latency_s`` sets the observation's delay in whole control periods.

The ideal preset never builds one of these: the env then runs its original code path, bit for bit.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import mujoco
import numba
import numpy as np

from wheelleg_env import hotpath
from wheelleg_env import names as N
from wheelleg_env.geometry import LEG_NAMES
from wheelleg_env.realism import Realism, signed_components, stream

#: Gravity (m/s^2) for the soil's stiffness from the sinkage asked for.
G = 9.81
#: The soil's stiffness (N/m) of an episode drawn at no sinkage, in a model that has the slides.
RIGID_SOIL_N_M = 1e8
#: Wheel spin (rad/s) over which the rolling resistance's torque rises from 0 to its full value (a smooth sign).
ROLLING_SPIN_RAD_S = 0.1


class RealRobot:
    """One env's realism: the preset, and the state of the current episode (queues, screw positions, drift)."""

    def __init__(self, realism: Realism, env: Any) -> None:
        self.realism = realism
        m = env.model
        self.dt = float(env.dt)
        self.speed_limit = float(env.geometry.cylinder_speed_limit_m_s)
        self.force_limit = float(env.geometry.cylinder_force_limit_n)
        self.tendons = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, N.cylinder_tendon(leg))
                                 for leg in LEG_NAMES])
        self.wheel_dofs = np.array([int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT,
                                                                         N.wheel_joint(leg))]) for leg in LEG_NAMES])
        self.act_state = np.asarray(env.index.act_cylinder_state)
        self.act = np.asarray(env.index.act_cylinder)
        #: the wheels' slides into the soil (a model built with ``wheel_compliance``), or none
        try:
            sink = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, N.wheel_sink_joint(leg)) for leg in LEG_NAMES]
        except ValueError:
            sink = [-1]
        self.sink_joints = np.array(sink if min(sink) >= 0 else [], dtype=int)
        self.sink_dofs = np.array([int(m.jnt_dofadr[j]) for j in self.sink_joints], dtype=int)
        self.nominal_forcerange = m.actuator_forcerange[self.act].copy()
        self.model = m  # the model these addresses belong to (a new terrain builds a new one)
        self.geometry = env.geometry
        self._k = np.zeros(10)
        self._sd = np.zeros(4)
        self.rolling_torque_nm = 0.0
        self.wheel_load_n = float(np.sum(m.body_mass)) * G / 4.0  # a wheel's share of the weight, on the ground
        #: a slide's share of the weight: all but the wheels' own mass, which lies below the slides
        self.sprung_load_n = (float(np.sum(m.body_mass)) - 4 * float(env.geometry.wheel_mass_kg)) * G / 4.0
        self.values: dict[str, float] = realism.nominal()
        self.delay_steps = 0
        self.latency_steps = 0
        self._commands: deque[np.ndarray] = deque()
        self._lag = np.zeros(4)
        self._screw = np.zeros(4)
        self._rod = np.zeros(4)
        self._bias = np.zeros(2)
        self._drift = np.zeros(2)
        self._drift_a = 0.0
        self._rng = stream(0, "sensor-noise")

    # -- reset ---------------------------------------------------------------------------------------------------
    def draw(self, seed: int) -> dict[str, float]:
        """This episode's parameter values (each from its own stream, :meth:`Realism.draw`)."""
        self.values = self.realism.draw(seed)
        v, r = self.values, self.realism.randomize
        self._bias = signed_components(seed, "imu_bias_rad", self.realism["imu_bias_rad"], r)
        self.com_offset_m = signed_components(seed, "com_offset_m", self.realism["com_offset_m"], r)
        self._rng = stream(seed, "sensor-noise")
        self.delay_steps = int(round(v["cylinder_delay_s"] / self.dt))
        self.latency_steps = int(round(v["sensor_latency_s"] / self.dt))
        lag = v["cylinder_lag_s"]
        g = self.geometry
        self._k = np.array([1.0 if lag <= 0 else 1.0 - math.exp(-self.dt / lag), v["cylinder_deadband_m_s"],
                            v["cylinder_droop_ratio"], self.force_limit, v["cylinder_backlash_m"],
                            v["cylinder_quantum_m"], g.cylinder_min_m, g.cylinder_max_m, self.dt,
                            self.speed_limit])
        self._sd = np.array([v["imu_noise_rad"], v["gyro_noise_rad_s"], v["length_noise_m"], v["force_noise_n"]])
        tau = v["imu_drift_tau_s"]
        self._drift_a = math.exp(-self.dt / tau) if tau > 0 else 0.0
        sd = v["imu_drift_rad"]
        self._drift = self._rng.normal(0.0, sd, 2) if sd > 0 else np.zeros(2)
        return self.values

    def apply_model(self, env: Any) -> None:
        """Write this episode's values into the MuJoCo model (after the env restored its nominals)."""
        m, v, idx = env.model, self.values, env.index
        m.body_mass[idx.base_body] = env._nominal["body_mass"] * v["mass_scale_ratio"]
        m.body_ipos[idx.base_body, :2] = env._nominal["body_ipos"][:2] + self.com_offset_m
        m.geom_friction[env._tyre_geoms, 0] = v["tyre_friction_ratio"]
        # the screw's friction is force the motor spends before it moves the load: the servo's force range shrinks
        m.actuator_forcerange[self.act] = self.nominal_forcerange * max(0.0, 1.0 - v["cylinder_friction_n"]
                                                                        / self.force_limit)
        self.rolling_torque_nm = v["rolling_resistance_ratio"] * self.wheel_load_n * float(env.geometry.wheel_radius_m)
        env.data.qfrc_applied[self.wheel_dofs] = 0.0
        sink = v["soil_sinkage_m"]
        if self.sink_joints.size:
            # the soil as a spring and damper under each wheel: a wheel's share of the weight sinks it by the
            # sinkage asked for; the damping at its ratio of critical for the robot's share on that spring
            k = self.sprung_load_n / sink if sink > 0 else RIGID_SOIL_N_M
            b = 2.0 * v["soil_damping_ratio"] * math.sqrt(k * self.sprung_load_n / G)
            m.jnt_stiffness[self.sink_joints] = k
            m.dof_damping[self.sink_dofs] = b
        elif sink > 0:
            raise ValueError("soil_sinkage_m > 0 needs the model built with wheel_compliance (the env does it when "
                             "the preset's range of soil_sinkage_m reaches above 0)")

    def start(self, env: Any) -> None:
        """The episode's command-path state, from the cylinders as they stand after the settle."""
        rod = env.data.act[self.act_state].copy()
        self._screw, self._rod = rod.copy(), rod.copy()
        self._lag = np.zeros(4)
        self._commands = deque([np.zeros(4)] * self.delay_steps)

    # -- each step -----------------------------------------------------------------------------------------------
    def command(self, env: Any, clipped: np.ndarray) -> np.ndarray:
        """The servo's speed commands (m/s) for the policy's clipped action (in [-1, 1]) this period; also sets
        this period's rolling resistance on the wheels (a torque against their spin, smooth through zero)."""
        d = env.data
        if self.rolling_torque_nm > 0:
            d.qfrc_applied[self.wheel_dofs] = -self.rolling_torque_nm * np.tanh(d.qvel[self.wheel_dofs]
                                                                                / ROLLING_SPIN_RAD_S)
        cmd = clipped * self.speed_limit
        if self.delay_steps:
            self._commands.append(cmd)
            cmd = self._commands.popleft()
        out = np.empty(4)
        cylinder_command(cmd, self._k, self._lag, self._screw, self._rod, d.actuator_force[self.act],
                         d.act[self.act_state], out)
        return out

    def sensor_noise(self, env: Any, noise: np.ndarray) -> None:
        """This observation's sensor errors, added to the raw frame (:data:`wheelleg_env.hotpath.RAW_SIZE`)."""
        fill_sensor_noise(self._rng.standard_normal(14), self._bias, self._drift, self._drift_a,
                          self.values["imu_drift_rad"], self._sd, self._k[5], env.data.ten_length[self.tendons],
                          noise)


@numba.njit(cache=True, nogil=True)
def fill_sensor_noise(z, bias, drift, drift_a, drift_sd, sd, quantum, length, noise):  # pragma: no cover
    """The raw frame's errors from 14 standard normals ``z``: roll and pitch (bias + drift + white noise; the
    Gauss-Markov ``drift`` advanced in place), rates, cylinder lengths (white noise and the reading's steps of
    ``quantum``), wheel loads. ``sd``: the white noises' standard deviations (attitude, rate, length, load)."""
    if drift_sd > 0.0:
        w = math.sqrt(max(0.0, 1.0 - drift_a * drift_a)) * drift_sd
        drift[0] = drift_a * drift[0] + w * z[12]
        drift[1] = drift_a * drift[1] + w * z[13]
    noise[:] = 0.0
    for j in range(2):
        noise[j] = bias[j] + drift[j] + sd[0] * z[j]
        noise[2 + j] = sd[1] * z[2 + j]
    for i in range(4):
        n = sd[2] * z[4 + i]
        if quantum > 0.0:  # the length is read in steps
            n += np.round(length[i] / quantum) * quantum - length[i]
        noise[hotpath.RAW_LENGTH + i] = n
        noise[hotpath.RAW_FORCE + i] = sd[3] * z[8 + i]


@numba.njit(cache=True, nogil=True)
def cylinder_command(cmd, k, lag, screw, rod, force, act_now, out):  # pragma: no cover - compiled
    """The command path of :meth:`RealRobot.command` after the dead time, for the four cylinders: ``cmd`` (m/s)
    through the lag (``lag`` its state), the start-speed deadband and the droop under load, integrated into the
    screw's position (``screw``), through the play into the rod's set-point (``rod``) and its steps; ``out`` the
    servo's speed to reach that set-point within the period. ``k``: lag factor, deadband (m/s), droop ratio,
    force limit (N), play (m), step (m), stroke ends (m), period (s), speed limit (m/s)."""
    alpha, deadband, droop, force_limit, play, quantum, lo, hi, dt, vmax = (
        k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8], k[9])
    for i in range(4):
        v = cmd[i]
        if alpha < 1.0:
            lag[i] += alpha * (v - lag[i])
            v = lag[i]
        if abs(v) < deadband:
            v = 0.0
        if droop > 0.0 and v != 0.0:
            against = (force[i] if v > 0 else -force[i]) / force_limit
            v *= 1.0 - droop * min(1.0, max(0.0, against))
        screw[i] = min(hi + play, max(lo - play, screw[i] + v * dt))
        if play > 0.0:  # the rod follows the screw only once the play is taken up
            rod[i] = min(screw[i] + 0.5 * play, max(screw[i] - 0.5 * play, rod[i]))
        else:
            rod[i] = screw[i]
        target = np.round(rod[i] / quantum) * quantum if quantum > 0.0 else rod[i]
        target = min(hi, max(lo, target))
        out[i] = min(vmax, max(-vmax, (target - act_now[i]) / dt))
