"""``exact``'s ride height (``ride_offset_m``): where its drift back to mid-stroke goes."""

from __future__ import annotations

import numpy as np
import pytest

from wheelleg.baselines import make_controller
from wheelleg.baselines.exact import level_pz_targets
from wheelleg_env import kinematics
from wheelleg_env.robot import RobotSpec


def _targets(offset: float):
    g = RobotSpec().geometry
    L = np.full(4, 0.5 * (g.cylinder_min_m + g.cylinder_max_m))
    theta = kinematics.leg_position(L, g, check=False)[0] * 0.0  # the arm angles do not matter on level ground
    return level_pz_targets(L, theta, 0.0, 0.0, geometry=g, recentre_m=1.0, centre_offset_m=offset)


def test_zero_offset_is_mid_stroke_and_an_offset_raises_the_stance_within_the_stroke():
    _, rise0, ok0 = _targets(0.0)
    _, rise1, ok1 = _targets(0.01)
    assert ok0 and ok1
    assert rise1 - rise0 == pytest.approx(0.01, abs=1e-9)  # the body 10 mm higher (P_z positive down)
    _, rise_big, _ = _targets(10.0)  # past the stroke: clipped to the highest stance the margin allows
    _, rise_big2, _ = _targets(20.0)
    assert rise_big == rise_big2 > rise1


def test_the_parameter_is_checked_at_the_door():
    assert make_controller("exact", ride_offset_m=0.01).params.ride_offset_m == 0.01
    with pytest.raises(ValueError, match=r"ride_offset_m = 0.5: out of range; takes a number in \[-0.1, 0.1\]"):
        make_controller("exact", ride_offset_m=0.5)
