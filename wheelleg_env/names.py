"""Element names of the MJCF, in one place: joints, actuators, sensors and sites by leg.

Everything that reads the simulation goes through these names (dm_control's named read-outs), never through
bare indices; :class:`wheelleg_env.model.RobotIndex` resolves them to addresses once per model.
"""

from __future__ import annotations

from wheelleg_env.geometry import LEG_NAMES

BASE_BODY = "base"
ROOT_JOINT = "root"
BASE_GEOM = "base_collision"
TERRAIN_GEOM = "terrain"
TERRAIN_HFIELD = "terrain"
IMU_SITE = "imu"
TRACK_CAMERA = "track"

# sensors on the body
IMU_QUAT = "imu_quat"
IMU_GYRO = "imu_gyro"
BASE_VEL = "base_vel"
COM_POS = "com_pos"
BASE_CONTACT = "base_contact"


def arm_body(leg: str) -> str:
    return f"{leg}_arm"


def link_body(leg: str) -> str:
    return f"{leg}_link"


def fork_body(leg: str) -> str:
    return f"{leg}_fork"


def steer_body(leg: str) -> str:
    return f"{leg}_steer"


def wheel_body(leg: str) -> str:
    return f"{leg}_wheel"


def swing_joint(leg: str) -> str:
    return f"{leg}_swing"


def knee_joint(leg: str) -> str:
    return f"{leg}_knee"


def fork_joint(leg: str) -> str:
    return f"{leg}_fork"


def steer_joint(leg: str) -> str:
    return f"{leg}_steer"


def wheel_joint(leg: str) -> str:
    return f"{leg}_wheel"


def wheel_sink_joint(leg: str) -> str:
    """The vertical slide of a wheel into compliant soil (only in a model built with ``wheel_compliance``)."""
    return f"{leg}_wheel_sink"


def cylinder_tendon(leg: str) -> str:
    return f"{leg}_cylinder"


def cylinder_actuator(leg: str) -> str:
    return f"{leg}_cylinder"


def swing_actuator(leg: str) -> str:
    return f"{leg}_swing"


def steer_actuator(leg: str) -> str:
    return f"{leg}_steer"


def wheel_actuator(leg: str) -> str:
    return f"{leg}_wheel"


def wheel_geom(leg: str) -> str:
    return f"{leg}_tyre"


def wheel_site(leg: str) -> str:
    return f"{leg}_wheel_centre"


def corner_site(leg: str) -> str:
    """The body's underside corner nearest this leg (Table 2 measures clearance there)."""
    return f"{leg}_corner"


def cylinder_length_sensor(leg: str) -> str:
    return f"{leg}_cylinder_length"


def cylinder_speed_sensor(leg: str) -> str:
    return f"{leg}_cylinder_speed"


def swing_angle_sensor(leg: str) -> str:
    return f"{leg}_swing_angle"


def wheel_contact_sensor(leg: str) -> str:
    return f"{leg}_wheel_contact"


def wheel_pos_sensor(leg: str) -> str:
    return f"{leg}_wheel_pos"


def fork_tilt_sensor(leg: str) -> str:
    return f"{leg}_fork_zaxis"


ALL_LEGS = LEG_NAMES


def leg_site_c(leg: str) -> str:
    """Cylinder anchor C on the arm's upright BH."""
    return f"{leg}_C"


def leg_site_e(leg: str) -> str:
    """Cylinder rod end E on the parallelogram's lower side HE."""
    return f"{leg}_E"


def fork_tilt_site(leg: str) -> str:
    return f"{leg}_fork_site"
