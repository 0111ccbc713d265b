"""The paper's full pose-control system (section 3.1, Fig. 11): leveling + virtual-leg compensation + CoM height.

Three controllers, coupled into the four cylinder speed commands and saturated at the speed limit (+-30 mm/s):

1. **Body leveling controller**: the NSGA-II leveler of :mod:`wheelleg.baselines.nsga2`, switched on when the tilt
   ``max(|pitch|, |roll|)`` passes the *leveling threshold* ``level_engage_rad`` (0.5 deg) and off again once it
   is below ``level_release_rad`` (0.05 deg) - hysteresis, so the legs rest when level.
2. **Virtual-leg compensator**: a leg whose ``virtual_leg`` flag is set (its wheel load has been below the force
   threshold for longer than the airborne time limit, :class:`wheelleg_env.sensors.ObservationBuilder`) is
   extended at the base compensation speed ``compensation_fraction`` (of the limit) to put the wheel back on
   the ground. Coupling with leveling, per leg (section 3.1): where leveling and compensation *agree* (leveling
   also extends, or holds, that leg) the output is leveling + base compensation; where they *disagree* (leveling
   retracts it) compensation wins, amplified: ``compensation_amplification`` x base, replacing the leveling
   output for that leg.
3. **Centre-of-mass height controller**: when ``com_height`` exceeds ``robot.com_height_danger_m`` and neither
   controller above has asked for any motion for ``com_quiet_s`` (0.5 s), all four cylinders retract at
   ``com_fraction`` of the limit, until the CoM is ``com_hysteresis_m`` below the danger limit or another
   controller asks for motion.

The sum is saturated per leg at the limit and clamped at the stroke ends (:meth:`Controller.clamp_speeds`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wheelleg.baselines.base import Controller
from wheelleg.baselines.nsga2 import NSGA2Controller
from wheelleg_env.robot import RobotSpec


class PaperController(Controller):
    """Leveling (NSGA-II, with a threshold) + virtual-leg compensation + CoM height control (module docstring).

    Parameters (keyword-only):

    ``level_engage_rad`` (0.5 deg), ``level_release_rad`` (0.05 deg): the leveling threshold and release.
    ``compensation_fraction`` (0.3): base compensation speed, fraction of the speed limit.
    ``compensation_amplification`` (2.0): factor on the base when compensation overrides leveling.
    ``com_fraction`` (0.5): CoM-lowering speed, fraction of the limit.
    ``com_quiet_s`` (0.5): how long the other controllers must have been idle before the CoM is lowered (s).
    ``com_hysteresis_m`` (0.02): the CoM is lowered to this far below the danger limit (m).
    ``backend``, ``pop_size``, ``n_gen``, ``seed``: passed to the NSGA-II leveler; ``nsga2_params``: any other
    :class:`wheelleg.baselines.nsga2.NSGA2Controller` parameter.
    """

    name = "paper"

    def __init__(
        self,
        robot: RobotSpec | None = None,
        *,
        level_engage_rad: float = math.radians(0.5),
        level_release_rad: float = math.radians(0.05),
        compensation_fraction: float = 0.3,
        compensation_amplification: float = 2.0,
        com_fraction: float = 0.5,
        com_quiet_s: float = 0.5,
        com_hysteresis_m: float = 0.02,
        backend: str = "numpy",
        pop_size: int = 32,
        n_gen: int = 12,
        seed: int = 0,
        nsga2_params: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(robot)
        for name, value in (("compensation_fraction", compensation_fraction), ("com_fraction", com_fraction)):
            if not (0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be in [0, 1] (fraction of the speed limit); got {value}")
        if compensation_amplification < 1.0:
            raise ValueError(f"compensation_amplification must be >= 1; got {compensation_amplification}")
        self.leveler = NSGA2Controller(
            self.robot,
            backend=backend,  # type: ignore[arg-type]
            pop_size=pop_size,
            n_gen=n_gen,
            seed=seed,
            engage_rad=level_engage_rad,
            release_rad=level_release_rad,
            **(nsga2_params or {}),
        )
        self.compensation_fraction = float(compensation_fraction)
        self.compensation_amplification = float(compensation_amplification)
        self.com_fraction = float(com_fraction)
        self.com_quiet_s = float(com_quiet_s)
        self.com_hysteresis_m = float(com_hysteresis_m)
        self._get = self.robot.layout.get
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.leveler.reset()
        self.quiet_s = 0.0
        self.lowering = False
        #: Which controllers acted on the last step: "level", "compensate", "com".
        self.last_modes: tuple[str, ...] = ()

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        v = self.speed_limit_m_s
        # 1. leveling (zero below the threshold)
        u_level = self.leveler.compute_speeds(obs) / v
        leveling = bool(np.any(u_level != 0.0))
        # 2. virtual-leg compensation, coupled per leg
        virtual = self._get(obs, "virtual_leg") > 0.5
        u = u_level.copy()
        if virtual.any():
            base = self.compensation_fraction
            agree = u_level >= 0.0
            u = np.where(virtual & agree, u_level + base, u)
            u = np.where(virtual & ~agree, self.compensation_amplification * base, u)
        compensating = bool(virtual.any())
        # 3. CoM height: only after the other two have been idle for the quiet time
        if leveling or compensating:
            self.quiet_s, self.lowering = 0.0, False
        else:
            self.quiet_s += self.dt_s
        com = float(self._get(obs, "com_height")[0])
        danger = self.robot.com_height_danger_m
        if not self.lowering and com > danger and self.quiet_s >= self.com_quiet_s:
            self.lowering = True
        elif self.lowering and com < danger - self.com_hysteresis_m:
            self.lowering = False
        if self.lowering:
            u = u - self.com_fraction
        self.last_modes = tuple(
            m for m, on in (("level", leveling), ("compensate", compensating), ("com", self.lowering)) if on
        )
        return np.clip(u, -1.0, 1.0) * v
