"""The Gymnasium environments."""

from wheelleg_env.envs.course_v0 import WheelLegCourseEnv
from wheelleg_env.envs.insitu_v0 import WheelLegInSituEnv

__all__ = ["WheelLegCourseEnv", "WheelLegInSituEnv"]
