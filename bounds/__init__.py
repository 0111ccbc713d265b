"""The bounds no controller can beat, computed from the robot's geometry and limits alone (no simulation).

=====================  ===================================================================================
:mod:`.stroke`          the stroke bound: the least body tilt any leg lengths within stroke can reach over
                        the ground under the wheels, and the speed-limited minimum in-situ levelling time
:mod:`.speed_stroke`    the speed-and-stroke bound: the least max tilt over a whole course run that any
                        cylinder trajectory within both stroke and speed limits can reach (an SCP over the
                        driver's path)
=====================  ===================================================================================

Their use on a scenario's runs (computed per episode, cached, replayed open-loop in MuJoCo to show the plan is
achievable, swept, the pitch-roll frontier) is evaluation's: :mod:`wheelleg.eval.course_bounds`, which drives
the envs through the evaluation loop and so sits a floor above.
"""

from wheelleg.bounds.stroke import insitu_min_time_s, min_tilt_rad

__all__ = ["insitu_min_time_s", "min_tilt_rad"]
