"""Ablations of ``exact``: earlier designs kept so that the measurements of docs/baselines.md can be rerun.

Not registered with :func:`wheelleg.baselines.make_controller` (nothing scores them by default); build them directly,
``UniformTrackerExact(robot, twist_integral_s=None, tilt_feedforward_tau_s=None, landing_ramp_s=None)`` being
the earlier exact controller in full.
"""

from __future__ import annotations

import numpy as np

from wheelleg.baselines.exact import ExactController


class UniformTrackerExact(ExactController):
    """``exact`` with the earlier tracker: under saturation the whole straight line in P_z is scaled down to
    the speed the load-balancing twist leaves, instead of giving the speed box to the twist, the tilt and the
    heave in that order (:func:`wheelleg.baselines.exact.allocate_speeds`). Scaling the line shrinks its twist with it,
    so the stance falls behind a terrain that twists (docs/baselines.md, hills seed 1010)."""

    name = "exact-uniform"

    def _allocate(
        self, target_pz_m: np.ndarray, pz_now_m: np.ndarray, dpz_dl: np.ndarray, length_m: np.ndarray,
        twist_m_s: np.ndarray, measure_tilt: bool,
    ) -> np.ndarray:
        d = (target_pz_m - pz_now_m) / dpz_dl
        v_level = self.speed_limit_m_s - float(np.abs(twist_m_s).max())
        return d / max(self.tau_s, float(np.abs(d).max()) / v_level) + twist_m_s
