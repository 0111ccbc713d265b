"""The robot as MJCF, generated from :data:`wheelleg_env.geometry.GEOMETRY`, and named read-outs of it.

Each wheel-leg is the paper's chain (Fig. 2-3): swing arm about a vertical axis at A -> lower side HE of the
parallelogram about H -> the fork at E, held vertical by a joint equality (the parallelogram's constraint: fork
angle = -HE angle) -> steering about a vertical axis through the wheel centre -> the driven wheel at G.
The electric cylinder C-E is a spatial tendon between site C (on the arm's upright BH) and site E, so its
length *is* L; an integrated-velocity servo on it takes speed commands, clamps its set-point to the stroke
and is limited in force, like a screw-driven electric cylinder.

Only the four tyres and the body box collide (with the terrain); the robot's own parts never collide with each
other, which keeps the physics lean. ``robot_xml()`` is also written to ``assets/wheelleg/robot.xml`` for users
who want the MJCF itself; a test checks that the file and the generator agree.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from wheelleg_env import hotpath, kinematics
from wheelleg_env import names as N
from wheelleg_env.geometry import GEOMETRY, LEG_NAMES, LEG_SIGN_X, RobotGeometry
from wheelleg_env.terrain.grid import HeightfieldSpec  # the terrain floor fills it; re-exported here

ASSET_DIR = Path(__file__).parent / "assets" / "wheelleg"

#: Physics options: 2 ms step, implicit-in-velocity integration (servo damping), Newton solver, few iterations.
PHYSICS_TIMESTEP_S = 0.002
TYRE_FRICTION = 0.9  # rubber on dry soil; tan(30 deg) = 0.58 < 0.9, so the 30 deg slope is climbable


def _v(*xs: float) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (
        mass * (sy * sy + sz * sz) / 12.0,
        mass * (sx * sx + sz * sz) / 12.0,
        mass * (sx * sx + sy * sy) / 12.0,
    )


def _rod_inertial(mass: float, start: np.ndarray, end: np.ndarray, radius: float = 0.03) -> str:
    """An <inertial> for a slender rod from start to end (in the body frame)."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    centre = (start + end) / 2
    length = float(np.linalg.norm(end - start)) + 1e-3
    axial = 0.5 * mass * radius * radius
    transverse = mass * (3 * radius * radius + length * length) / 12.0
    d = (end - start) / length
    # inertia tensor of the rod, full matrix in the body frame
    inertia = transverse * np.eye(3) + (axial - transverse) * np.outer(d, d)
    full = _v(inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])
    return f'<inertial pos="{_v(*centre)}" mass="{mass:.9g}" fullinertia="{full}"/>'


class _LegFrame(NamedTuple):
    """One leg's points in its link frames at the nominal cylinder length, and the knee's range about it."""

    knee_range: tuple[float, float]  # knee joint range (rad) about the nominal HE angle, with a small margin
    h: np.ndarray  # H in the arm frame
    c: np.ndarray  # C in the arm frame
    e_ref: np.ndarray  # E in the link frame (HE at the nominal cylinder length)
    fork: np.ndarray  # the wheel centre G in the fork frame


def _leg_frame(g: RobotGeometry) -> _LegFrame:
    """The points of a leg's chain and its knee range, shared by the four legs."""
    phi_ref = float(kinematics.link_angle(g.cylinder_nominal_m, g))
    phi_lo = float(kinematics.link_angle(g.cylinder_max_m, g))  # longest cylinder: lowest HE
    phi_hi = float(kinematics.link_angle(g.cylinder_min_m, g))
    knee_margin = np.deg2rad(0.5)
    knee_range = (phi_lo - phi_ref - knee_margin, phi_hi - phi_ref + knee_margin)
    h = np.array([g.arm_length_ah_m, 0.0, 0.0])
    c = h + g.link_ch_m * np.array([np.cos(g.anchor_c_angle_rad), 0.0, np.sin(g.anchor_c_angle_rad)])
    e_ref = g.link_he_m * np.array([np.cos(phi_ref), 0.0, np.sin(phi_ref)])
    fork = np.array([0.0, 0.0, -g.fork_eg_m])
    return _LegFrame(knee_range, h, c, e_ref, fork)


def _base_height(g: RobotGeometry) -> float:
    """The body's height (m) in the home keyframe: the four wheels on flat ground at z = 0, cylinders nominal."""
    _, pz_nom = kinematics.leg_position(g.cylinder_nominal_m, g)
    return g.wheel_radius_m - g.leg_origin_z_m + float(pz_nom)


def _leg_xml(g: RobotGeometry, i: int, leg: str, lf: _LegFrame, wheel_compliance: bool = False) -> str:
    """Leg ``i``'s body tree: swing arm -> lower side HE -> fork -> steering -> wheel, with its sites."""
    knee_range, h, c, e_ref, fork = lf
    r, w = g.wheel_radius_m, g.wheel_width_m
    wheel_i_axle = 0.5 * g.wheel_mass_kg * r * r
    wheel_i_tr = g.wheel_mass_kg * (3 * r * r + w * w) / 12.0
    o1 = g.leg_origins_m[i]
    quat = "1 0 0 0" if LEG_SIGN_X[i] > 0 else "0 0 0 1"  # rear arms point backward: 180 deg about z
    axis = g.arm_axis_sign[i]
    return f"""
      <body name="{N.arm_body(leg)}" pos="{_v(*o1)}" quat="{quat}">
        <joint name="{N.swing_joint(leg)}" class="swing" axis="0 0 {axis:.0f}"/>
        {_rod_inertial(g.arm_mass_kg, np.zeros(3), c)}
        <geom class="visual" type="capsule" size="0.035" fromto="{_v(0, 0, 0.05)} {_v(*h)}" material="frame"/>
        <geom class="visual" type="capsule" size="0.03" fromto="{_v(*h)} {_v(*c)}" material="frame"/>
        <site name="{N.leg_site_c(leg)}" pos="{_v(*c)}" size="0.02"/>
        <body name="{N.link_body(leg)}" pos="{_v(*h)}">
          <joint name="{N.knee_joint(leg)}" class="knee" range="{_v(*knee_range)}"/>
          {_rod_inertial(g.link_mass_kg, np.zeros(3), e_ref)}
          <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 {_v(*e_ref)}" material="link"/>
          <geom class="visual" type="capsule" size="0.025" fromto="{_v(*(c - h))} {_v(*(e_ref + c - h))}"
                material="link"/>
          <site name="{N.leg_site_e(leg)}" pos="{_v(*e_ref)}" size="0.02"/>
          <body name="{N.fork_body(leg)}" pos="{_v(*e_ref)}">
            <joint name="{N.fork_joint(leg)}" class="fork"/>
            {_rod_inertial(g.fork_mass_kg, np.zeros(3), fork)}
            <geom class="visual" type="capsule" size="0.03" fromto="0 0 {c[2] - h[2]:.9g} {_v(*fork)}"
                  material="fork"/>
            <site name="{N.fork_tilt_site(leg)}" size="0.01"/>
            <body name="{N.steer_body(leg)}" pos="{_v(*fork)}">
              <joint name="{N.steer_joint(leg)}" class="steer"/>
              <inertial pos="0 0 0" mass="{g.steer_mass_kg:.9g}" diaginertia="0.01 0.01 0.01"/>
              <body name="{N.wheel_body(leg)}">
{_sink_joint_xml(leg) if wheel_compliance else ""}                <joint name="{N.wheel_joint(leg)}" class="wheel"/>
                <inertial pos="0 0 0" mass="{g.wheel_mass_kg:.9g}"
                          diaginertia="{_v(wheel_i_tr, wheel_i_axle, wheel_i_tr)}"/>
                <geom name="{N.wheel_geom(leg)}" class="tyre" size="{r:.9g}"/>
                <geom class="visual" type="cylinder" size="{r:.9g} {w / 2:.9g}" zaxis="0 1 0" material="tyre"/>
                <geom class="visual" type="box" size="{r * 0.7:.9g} {w / 2 + 0.002:.9g} 0.02" material="hub"/>
                <site name="{N.wheel_site(leg)}" size="0.03"/>
              </body>
            </body>
          </body>
        </body>
      </body>"""


#: The sink joint's travel (m), either way (the soil's plausible sinkage is at most 0.1 m).
SINK_RANGE_M: tuple[float, float] = (-0.15, 0.15)


def _sink_joint_xml(leg: str) -> str:
    """A wheel's vertical slide into the soil: a spring and damper in series with the tyre (stiffness and damping
    are set per episode; the placeholders here are a stiff, damped default)."""
    lo, hi = SINK_RANGE_M
    return (f'                <joint name="{N.wheel_sink_joint(leg)}" type="slide" axis="0 0 1" '
            f'stiffness="1e7" damping="1e4" limited="true" range="{lo:g} {hi:g}" armature="1"/>\n')


def _worldbody_xml(g: RobotGeometry, base_z: float, wheel_compliance: bool = False) -> str:
    """The <worldbody>: the body box (IMU site, camera, underside corner sites) carrying the four legs."""
    bx, by, bz = _box_inertia(g.body_mass_kg, g.body_length_m, g.body_width_m, g.body_height_m)
    lf = _leg_frame(g)
    legs = [_leg_xml(g, i, leg, lf, wheel_compliance) for i, leg in enumerate(LEG_NAMES)]
    corners = "\n".join(
        f'      <site name="{N.corner_site(leg)}" pos="{_v(*g.body_corners_underside_m[i])}" size="0.015"/>'
        for i, leg in enumerate(LEG_NAMES)
    )
    return f"""  <worldbody>
    <body name="{N.BASE_BODY}" pos="0 0 {base_z:.9g}">
      <freejoint name="{N.ROOT_JOINT}"/>
      <inertial pos="0 0 0" mass="{g.body_mass_kg:.9g}" diaginertia="{_v(bx, by, bz)}"/>
      <geom name="{N.BASE_GEOM}" type="box" size="{_v(g.body_length_m / 2, g.body_width_m / 2, g.body_height_m / 2)}"
            contype="2" conaffinity="0" group="3" rgba="0.2 0.4 0.3 0.3" solref="0.005 1"/>
      <geom class="visual" type="box" size="{_v(g.body_length_m / 2, g.body_width_m / 2, g.body_height_m / 2)}"
            material="body"/>
      <site name="{N.IMU_SITE}" pos="0 0 {g.imu_height_m:.9g}" size="0.03"/>
      <camera name="{N.TRACK_CAMERA}" mode="trackcom" pos="-3.2 -4.2 2.4" xyaxes="0.8 -0.6 0 0.25 0.33 0.91"/>
{corners}{"".join(legs)}
    </body>
  </worldbody>"""


def _tendons_xml() -> str:
    """One spatial tendon C-E per leg: the electric cylinder, whose length is L."""
    return "\n".join(
        f'    <spatial name="{N.cylinder_tendon(leg)}" width="0.02" material="cylinder">'
        f'<site site="{N.leg_site_c(leg)}"/><site site="{N.leg_site_e(leg)}"/></spatial>'
        for leg in LEG_NAMES
    )


def _equalities_xml() -> str:
    """The parallelogram's constraint per leg: fork angle = -HE angle."""
    return "\n".join(
        f'    <joint name="{leg}_parallelogram" joint1="{N.fork_joint(leg)}" joint2="{N.knee_joint(leg)}" '
        f'polycoef="0 -1 0 0 0" solref="0.002 1"/>'
        for leg in LEG_NAMES
    )


def _actuator_lines(g: RobotGeometry) -> list[str]:
    """The actuators, each kind's four together: cylinder servos, arm swing, steering, then wheel drives."""
    v, f = g.cylinder_speed_limit_m_s, g.cylinder_force_limit_n
    actuators = []
    for leg in LEG_NAMES:
        actuators.append(
            f'    <intvelocity name="{N.cylinder_actuator(leg)}" tendon="{N.cylinder_tendon(leg)}" '
            f'kp="{g.cylinder_servo_stiffness_n_m:.9g}" kv="{g.cylinder_servo_damping_n_s_m:.9g}" '
            f'ctrlrange="{-v:.9g} {v:.9g}" forcerange="{-f:.9g} {f:.9g}" '
            f'actrange="{g.cylinder_min_m:.9g} {g.cylinder_max_m:.9g}"/>'
        )
    for leg in LEG_NAMES:
        actuators.append(
            f'    <position name="{N.swing_actuator(leg)}" joint="{N.swing_joint(leg)}" '
            f'kp="{g.arm_servo_stiffness_nm_rad:.9g}" kv="{2 * np.sqrt(g.arm_servo_stiffness_nm_rad * 10):.9g}" '
            f'ctrlrange="{-g.arm_range_rad:.9g} {g.arm_range_rad:.9g}" '
            f'forcerange="{-g.arm_torque_limit_nm:.9g} {g.arm_torque_limit_nm:.9g}"/>'
        )
    for leg in LEG_NAMES:
        actuators.append(
            f'    <position name="{N.steer_actuator(leg)}" joint="{N.steer_joint(leg)}" '
            f'kp="{g.steer_servo_stiffness_nm_rad:.9g}" kv="{2 * np.sqrt(g.steer_servo_stiffness_nm_rad * 0.3):.9g}" '
            f'ctrlrange="{-g.steer_range_rad:.9g} {g.steer_range_rad:.9g}" '
            f'forcerange="{-g.steer_torque_limit_nm:.9g} {g.steer_torque_limit_nm:.9g}"/>'
        )
    for leg in LEG_NAMES:
        actuators.append(
            f'    <velocity name="{N.wheel_actuator(leg)}" joint="{N.wheel_joint(leg)}" '
            f'kv="{g.wheel_speed_gain_nm_s:.9g}" ctrlrange="-60 60" '
            f'forcerange="{-g.wheel_torque_limit_nm:.9g} {g.wheel_torque_limit_nm:.9g}"/>'
        )
    return actuators


def _sensor_lines() -> list[str]:
    """The sensors: the body's (IMU, velocity, centre of mass, contact), then each leg's six."""
    sensors = [
        f'    <framequat name="{N.IMU_QUAT}" objtype="site" objname="{N.IMU_SITE}"/>',
        f'    <gyro name="{N.IMU_GYRO}" site="{N.IMU_SITE}"/>',
        f'    <velocimeter name="{N.BASE_VEL}" site="{N.IMU_SITE}"/>',
        f'    <subtreecom name="{N.COM_POS}" body="{N.BASE_BODY}"/>',
        f'    <contact name="{N.BASE_CONTACT}" geom1="{N.BASE_GEOM}" data="found force" reduce="netforce"/>',
    ]
    for leg in LEG_NAMES:
        sensors += [
            f'    <tendonpos name="{N.cylinder_length_sensor(leg)}" tendon="{N.cylinder_tendon(leg)}"/>',
            f'    <tendonvel name="{N.cylinder_speed_sensor(leg)}" tendon="{N.cylinder_tendon(leg)}"/>',
            f'    <jointpos name="{N.swing_angle_sensor(leg)}" joint="{N.swing_joint(leg)}"/>',
            f'    <contact name="{N.wheel_contact_sensor(leg)}" geom1="{N.wheel_geom(leg)}" data="found force" '
            f'reduce="netforce"/>',
            f'    <framepos name="{N.wheel_pos_sensor(leg)}" objtype="site" objname="{N.wheel_site(leg)}"/>',
            f'    <framezaxis name="{N.fork_tilt_sensor(leg)}" objtype="site" objname="{N.fork_tilt_site(leg)}"/>',
        ]
    return sensors


def _preamble_xml(g: RobotGeometry) -> str:
    """Compiler, physics options, visual settings, materials and the default classes of geoms and joints."""
    return f"""  <compiler angle="radian" autolimits="true"/>
  <option timestep="{PHYSICS_TIMESTEP_S}" integrator="implicitfast" solver="Newton" iterations="20"
          ls_iterations="8" cone="pyramidal">
    <flag energy="disable"/>
  </option>
  <visual>
    <global offwidth="960" offheight="540"/>
    <quality shadowsize="2048"/>
  </visual>
  <asset>
    <material name="frame" rgba="0.85 0.45 0.1 1"/>
    <material name="body" rgba="0.15 0.35 0.2 1"/>
    <material name="link" rgba="0.6 0.6 0.65 1"/>
    <material name="fork" rgba="0.35 0.35 0.4 1"/>
    <material name="cylinder" rgba="0.9 0.8 0.1 1"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1"/>
    <material name="hub" rgba="0.7 0.7 0.7 1"/>
  </asset>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="tyre">
      <geom type="sphere" contype="1" conaffinity="0" group="3" friction="{TYRE_FRICTION} 0.01 0.001"
            condim="3" solref="0.005 1" solimp="0.95 0.99 0.001" rgba="0.1 0.1 0.1 0.3"/>
    </default>
    <default class="swing">
      <joint type="hinge" range="{-g.arm_range_rad:.9g} {g.arm_range_rad:.9g}" armature="0.5" damping="5"/>
    </default>
    <default class="knee">
      <joint type="hinge" axis="0 -1 0" armature="0.1" damping="2"/>
    </default>
    <default class="fork">
      <joint type="hinge" axis="0 -1 0" armature="0.05" damping="1"/>
    </default>
    <default class="steer">
      <joint type="hinge" axis="0 0 1" range="{-g.steer_range_rad:.9g} {g.steer_range_rad:.9g}" armature="0.05"
             damping="2"/>
    </default>
    <default class="wheel">
      <joint type="hinge" axis="0 1 0" armature="0.05" damping="0.5"/>
    </default>
  </default>"""


def robot_xml(geometry: RobotGeometry = GEOMETRY, wheel_compliance: bool = False) -> str:
    """The robot's MJCF <mujoco> document (robot only, no terrain): bodies, tendons, actuators, sensors.

    ``wheel_compliance`` adds a vertical slide under each wheel (:func:`_sink_joint_xml`), the soil's compliance
    that the realism model sets at every reset (``wheelleg_env.envs.realistic``); without it the document is the
    committed asset's."""
    g = geometry
    base_z = _base_height(g)
    home_act = _v(*([g.cylinder_nominal_m] * 4))
    return f"""<mujoco model="wheelleg">
  <!-- Generated by wheelleg_env.model.robot_xml() from wheelleg_env.geometry.GEOMETRY; do not edit by hand. -->
{_preamble_xml(g)}
{_worldbody_xml(g, base_z, wheel_compliance)}
  <tendon>
{_tendons_xml()}
  </tendon>
  <equality>
{_equalities_xml()}
  </equality>
  <actuator>
{chr(10).join(_actuator_lines(g))}
  </actuator>
  <sensor>
{chr(10).join(_sensor_lines())}
  </sensor>
  <keyframe>
    <key name="home" qpos="0 0 {base_z:.9g} 1 0 0 0{" 0" * (24 if wheel_compliance else 20)}" act="{home_act}"/>
  </keyframe>
</mujoco>
"""


def scene_xml(geometry: RobotGeometry = GEOMETRY, heightfield: "HeightfieldSpec | None" = None,
              wheel_compliance: bool = False) -> str:
    """Robot plus ground: a plane when ``heightfield`` is None, else a MuJoCo hfield of that size."""
    robot = robot_xml(geometry, wheel_compliance)
    if heightfield is None:
        ground = (
            f'<geom name="{N.TERRAIN_GEOM}" type="plane" size="0 0 0.05" material="ground" contype="0" '
            f'conaffinity="3"/>'
        )
        hasset = ""
    else:
        hs = heightfield
        ground = (
            f'<geom name="{N.TERRAIN_GEOM}" type="hfield" hfield="{N.TERRAIN_HFIELD}" '
            f'pos="{_v(hs.centre_x_m, hs.centre_y_m, hs.base_z_m)}" material="ground" contype="0" conaffinity="3"/>'
        )
        hasset = (
            f'<hfield name="{N.TERRAIN_HFIELD}" nrow="{hs.nrow}" ncol="{hs.ncol}" '
            f'size="{_v(hs.half_x_m, hs.half_y_m, hs.elevation_m, hs.depth_m)}"/>'
        )
    ground_assets = (
        '<texture name="grid" type="2d" builtin="checker" rgb1="0.42 0.5 0.32" rgb2="0.36 0.44 0.27" '
        'width="256" height="256"/>\n    <material name="ground" texture="grid" texrepeat="2 2" texuniform="true"/>'
        '\n    <texture type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.2 0.3 0.4" width="64" height="64"/>'
    )
    robot = robot.replace("  <asset>\n", f"  <asset>\n    {ground_assets}\n    {hasset}\n", 1)
    light = '<light name="sun" pos="0 0 20" dir="0.3 0.3 -1" directional="true" castshadow="true"/>'
    return robot.replace("  <worldbody>\n", f"  <worldbody>\n    {light}\n    {ground}\n", 1)


def build_model(geometry: RobotGeometry = GEOMETRY, terrain=None, wheel_compliance: bool = False) -> mujoco.MjModel:
    """Compile the scene; with a terrain, its heights are written into the model's hfield."""
    if terrain is None:
        return mujoco.MjModel.from_xml_string(scene_xml(geometry, wheel_compliance=wheel_compliance))
    spec = terrain.hfield_spec()
    model = mujoco.MjModel.from_xml_string(scene_xml(geometry, spec, wheel_compliance))
    model.hfield_data[:] = terrain.normalised_heights().ravel()
    return model


README_TABLE_BEGIN = "<!-- dimensions: generated by wheelleg_env.model.dimension_table() -->"
README_TABLE_END = "<!-- end of dimensions -->"


def dimension_table(geometry: RobotGeometry = GEOMETRY) -> str:
    """The asset README's table of every dimension with its value and source (generated, never typed)."""
    rows = ["| field | value | source |", "|---|---|---|"]
    for name, (value, source) in geometry.sources().items():
        rows.append(f"| `{name}` | {value:.10g} | {source} |")
    rows.append(f"| `body_mass_kg` (derived) | {geometry.body_mass_kg:.10g} | total mass less four legs |")
    rows.append(f"| `leg_origin_z_m` (derived) | {geometry.leg_origin_z_m:.10g} | wheel radius - clearance "
                f"offset - body half height |")
    return "\n".join(rows)


def write_assets(geometry: RobotGeometry = GEOMETRY) -> Path:
    """Regenerate ``assets/wheelleg/robot.xml``, ``scene.xml`` and the README's dimension table."""
    ASSET_DIR.mkdir(parents=True, exist_ok=True)
    (ASSET_DIR / "robot.xml").write_text(robot_xml(geometry))
    (ASSET_DIR / "scene.xml").write_text(scene_xml(geometry))
    readme = ASSET_DIR / "README.md"
    if readme.exists():
        text = readme.read_text()
        head, rest = text.split(README_TABLE_BEGIN, 1)
        _, tail = rest.split(README_TABLE_END, 1)
        readme.write_text(f"{head}{README_TABLE_BEGIN}\n{dimension_table(geometry)}\n{README_TABLE_END}{tail}")
    return ASSET_DIR


class RobotIndex:
    """Addresses of every named element in one compiled model, resolved once (named read-outs)."""

    def __init__(self, model: mujoco.MjModel):
        def sensor(name: str) -> slice:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if sid < 0:
                raise KeyError(f"sensor {name!r} not in the model")
            adr, dim = int(model.sensor_adr[sid]), int(model.sensor_dim[sid])
            return slice(adr, adr + dim)

        def actuator(name: str) -> int:
            return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name))

        def joint_qpos(name: str) -> int:
            return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)])

        def site(name: str) -> int:
            return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name))

        self.imu_quat = sensor(N.IMU_QUAT)
        self.imu_gyro = sensor(N.IMU_GYRO)
        self.base_vel = sensor(N.BASE_VEL)
        self.com_pos = sensor(N.COM_POS)
        self.base_contact = sensor(N.BASE_CONTACT)
        self.cyl_len = [sensor(N.cylinder_length_sensor(l)) for l in LEG_NAMES]
        self.cyl_vel = [sensor(N.cylinder_speed_sensor(l)) for l in LEG_NAMES]
        self.swing = [sensor(N.swing_angle_sensor(l)) for l in LEG_NAMES]
        self.wheel_contact = [sensor(N.wheel_contact_sensor(l)) for l in LEG_NAMES]
        self.wheel_pos = [sensor(N.wheel_pos_sensor(l)) for l in LEG_NAMES]
        self.fork_zaxis = [sensor(N.fork_tilt_sensor(l)) for l in LEG_NAMES]
        self.act_cylinder = np.array([actuator(N.cylinder_actuator(l)) for l in LEG_NAMES])
        self.act_swing = np.array([actuator(N.swing_actuator(l)) for l in LEG_NAMES])
        self.act_steer = np.array([actuator(N.steer_actuator(l)) for l in LEG_NAMES])
        self.act_wheel = np.array([actuator(N.wheel_actuator(l)) for l in LEG_NAMES])
        # activation (cylinder set-point) address of each cylinder actuator
        self.act_cylinder_state = np.array([int(model.actuator_actadr[a]) for a in self.act_cylinder])
        self.qpos_knee = np.array([joint_qpos(N.knee_joint(l)) for l in LEG_NAMES])
        self.qpos_fork = np.array([joint_qpos(N.fork_joint(l)) for l in LEG_NAMES])
        self.qpos_swing = np.array([joint_qpos(N.swing_joint(l)) for l in LEG_NAMES])
        self.qpos_steer = np.array([joint_qpos(N.steer_joint(l)) for l in LEG_NAMES])
        self.corner_sites = np.array([site(N.corner_site(l)) for l in LEG_NAMES])
        self.wheel_sites = np.array([site(N.wheel_site(l)) for l in LEG_NAMES])
        self.base_body = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, N.BASE_BODY))
        self.imu_site = site(N.IMU_SITE)
        # contiguous sensor blocks for one-slice reads in the hot path
        self.cyl_len_idx = np.array([s.start for s in self.cyl_len])
        self.cyl_vel_idx = np.array([s.start for s in self.cyl_vel])
        self.swing_idx = np.array([s.start for s in self.swing])
        self.wheel_force_idx = np.array([[s.start + 1, s.start + 2, s.start + 3] for s in self.wheel_contact])
        self.wheel_pos_idx = np.array([[s.start, s.start + 1, s.start + 2] for s in self.wheel_pos])
        #: sensordata addresses for :mod:`wheelleg_env.hotpath`, in order: IMU quaternion, gyro, forward
        #: velocity, cylinder lengths (4), cylinder speeds (4), arm angles (4), wheel contact forces (4, the
        #: force's x), wheel centres (4, the x), the body's contact sensor
        self.hot_sensor_index = np.array(
            [self.imu_quat.start, self.imu_gyro.start, self.base_vel.start]
            + list(self.cyl_len_idx)
            + list(self.cyl_vel_idx)
            + list(self.swing_idx)
            + [s.start + 1 for s in self.wheel_contact]
            + [s.start for s in self.wheel_pos]
            + [self.base_contact.start],
            dtype=np.int64,
        )
        assert self.hot_sensor_index.shape == (hotpath.SIDX_SIZE,)
