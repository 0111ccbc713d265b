"""What a controller knows about the robot beyond the observation: geometry, limits, control period, layout.

Reachable from every env as ``env.unwrapped.robot`` and rebuilt by the CAN runner from the same values, so a
scripted controller and a deployed one use exactly the same sensor data and constants as a policy does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wheelleg_env.geometry import GEOMETRY, RobotGeometry
from wheelleg_env.sensors import (
    AIRBORNE_FORCE_FRACTION,
    AIRBORNE_TIME_LIMIT_S,
    COM_HEIGHT_DANGER_M,
    OBS_LAYOUT,
    ObservationLayout,
    static_wheel_load_n,
)


@dataclass(frozen=True)
class RobotSpec:
    """The robot as a controller sees it. Actions are cylinder speeds normalised to [-1, 1] of the limit.

    The control period and the speed limit are the geometry's (one home for each number): a robot with other
    ones is ``RobotSpec(geometry=GEOMETRY.replace(...))``.
    """

    geometry: RobotGeometry = GEOMETRY
    force_threshold_n: float = AIRBORNE_FORCE_FRACTION * static_wheel_load_n(GEOMETRY)
    airborne_time_limit_s: float = AIRBORNE_TIME_LIMIT_S
    com_height_danger_m: float = COM_HEIGHT_DANGER_M
    layout: ObservationLayout = field(default=OBS_LAYOUT)

    @property
    def control_period_s(self) -> float:
        """The control period (s): ``geometry.control_period_s``."""
        return self.geometry.control_period_s

    @property
    def cylinder_speed_limit_m_s(self) -> float:
        """The cylinder speed limit (m/s) that an action of 1 means: ``geometry.cylinder_speed_limit_m_s``."""
        return self.geometry.cylinder_speed_limit_m_s

    @property
    def stroke_m(self) -> tuple[float, float]:
        return self.geometry.cylinder_min_m, self.geometry.cylinder_max_m

    def speeds_to_action(self, speed_m_s: np.ndarray) -> np.ndarray:
        """Cylinder speeds (m/s) -> normalised action in [-1, 1], saturated at the speed limit."""
        return np.clip(np.asarray(speed_m_s, dtype=float) / self.cylinder_speed_limit_m_s, -1.0, 1.0)

    def action_to_speeds(self, action: np.ndarray) -> np.ndarray:
        """Normalised action -> cylinder speeds (m/s)."""
        return np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * self.cylinder_speed_limit_m_s
