"""The cylinders' deadband and backlash compensation every scripted controller takes (``deadband_m_s``,
``backlash_m``; ``wheelleg.baselines.actuator``)."""

from __future__ import annotations

import numpy as np
import pytest

from wheelleg.baselines import make_controller
from wheelleg.baselines.actuator import ZERO_SHARE, ActuatorCompensation

VMAX, DT = 0.03, 0.02


def test_deadband_raises_slow_commands_to_the_start_speed_and_holds_tiny_ones():
    c = ActuatorCompensation(5e-4, 0.0, VMAX, DT)
    out = c(np.array([2e-4, -3e-4, 0.2 * ZERO_SHARE * 5e-4, 0.01]))
    np.testing.assert_allclose(out, [5e-4, -5e-4, 0.0, 0.01])  # fast commands pass as they are


def test_backlash_is_taken_up_once_per_reversal_and_tracked_through_the_play():
    play = 3e-4
    c = ActuatorCompensation(0.0, play, VMAX, DT)
    first = c(np.full(4, 0.001))  # from the middle of the play: half of it first
    np.testing.assert_allclose(first, 0.001 + 0.5 * play / DT)
    np.testing.assert_allclose(c(np.full(4, 0.001)), 0.001)  # in contact: as commanded
    back = c(np.full(4, -0.001))  # a reversal: the whole play the other way
    np.testing.assert_allclose(back, -0.001 - play / DT)
    np.testing.assert_allclose(c.gap_m, 0.0)
    big = ActuatorCompensation(0.0, 2e-3, VMAX, DT)  # more play than one period at the limit: spread over two
    a = big(np.full(4, -0.02))
    np.testing.assert_allclose(a, -VMAX)
    assert np.all(big.gap_m > 0)
    c.reset()
    np.testing.assert_allclose(c.gap_m, 0.5 * play)


def test_controllers_take_it_by_name_and_reset_it_with_themselves():
    plain = make_controller("pid")
    comp = make_controller("pid", deadband_m_s=5e-4, backlash_m=3e-4)
    assert plain.compensation is None and comp.compensation is not None
    comp.compensation.gap_m[:] = 0.0
    comp.reset()
    np.testing.assert_allclose(comp.compensation.gap_m, 1.5e-4)
    with pytest.raises(ValueError, match=r"parameter deadband_m_s = 0.5: out of range; takes a number in \[0, 0.01\]"):
        make_controller("exact", deadband_m_s=0.5)
    with pytest.raises(ValueError, match=r"parameter backlash_m = -1"):
        make_controller("mpc", backlash_m=-1)


def test_compensated_controller_levels_the_robot_as_built_with_the_stepper_play():
    """In situ on the prototype with its nominal play and start speed: the compensated controller's commands
    differ from the plain one's (the play is taken up at reversals) and it still levels the robot."""
    import gymnasium as gym

    import wheelleg_env  # noqa: F401
    from wheelleg_env.realism import resolve

    nominal = resolve("prototype").nominal()
    params = dict(attitude_source="legs", deadband_m_s=nominal["cylinder_deadband_m_s"],
                  backlash_m=nominal["cylinder_backlash_m"])
    env = gym.make("WheelLeg-InSitu-v0", case="table3-3", duration_s=4.0, realism="prototype")
    ctrl = make_controller("exact", env.unwrapped.robot, **params)
    plain = make_controller("exact", env.unwrapped.robot, attitude_source="legs")
    obs, _ = env.reset(seed=5)
    differs = False
    done = False
    while not done:
        a = ctrl.predict(obs)[0]
        differs |= bool(np.abs(a - plain.predict(obs)[0]).max() > 1e-3)
        obs, _, term, trunc, info = env.step(a)
        done = term or trunc
    assert differs
    assert np.abs(np.asarray(info["true_attitude"])[:2]).max() < np.radians(0.3)
