"""The paper's leveling controller: NSGA-II over the four cylinder adjustments, every control step (section 3.2).

Each control period (paper, "Leveling algorithm", section 3.2, Fig. 12):

1. **Wheel centres, held fixed.** From the IMU attitude, the cylinder lengths and the arm angles, the
   wheel-centre heights in the gravity-aligned frame (:func:`wheelleg_env.kinematics.wheel_heights_level_frame`,
   eqs. 5-7). "The wheel-centre positions are the same before and after leveling": the heights are held, the
   wheels' horizontal positions follow the legs.
2. **Decision variables.** The four cylinder adjustments ``dL`` (m) for this period, bounded by what the speed
   limit allows in one period intersected with the stroke, ``dL_i in [max(-v dt, L_min - L_i),
   min(v dt, L_max - L_i)]``, and by what the cylinders reach from their last speed under the acceleration
   limit :data:`ACCEL_LIMIT_M_S2` (reversing a cylinder within one period unloads its wheel in the simulation).
3. **Objectives** (all minimised), :class:`wheelleg.baselines.leveling.LevelingProblem`:

   * ``f1 = |pitch' - pitch*|`` and ``f2 = |roll' - roll*|`` (rad): the body attitude the new leg lengths give
     over the held wheel heights, against the period's target ``(pitch*, roll*)`` - zero in the paper; by
     default a first-order approach to zero with time constant ``tau_s`` (robust to observation delay). The
     attitude is the paper's attitude function G (eq. 20, Kabsch eqs. 12-15,
     :func:`wheelleg_env.kinematics.attitude_from_points`; :func:`wheelleg.baselines.attitude_prediction.predicted_attitude`). By default G is
     linearised in ``dL`` around the measured state (:func:`~wheelleg.baselines.attitude_prediction.attitude_jacobian`, 13 evaluations of G per step);
     ``dL`` is at most 0.6 mm per period, so the linearisation error, second order in ``dL``, stays below
     1e-3 deg even at 20 deg pitch (see the tests); ``predictor="kabsch"`` evaluates G on the whole population
     instead. The attitude is taken at the *stopping point*: after ``dL`` and the braking at the acceleration
     limit that must follow it (``brake_aware``), so the leveler slows down in time instead of overshooting.
   * ``f3`` (m): **ground-force balance**. The four-leg support is statically indeterminate; its free mode is
     the diagonal twist of the wheel heights, ``t(dL) = sum_i s_i (dP_z/dL)_i dL_i`` with ``s = (+1, -1, +1,
     -1)`` (rf + lr - lf - rr), which moves load between the diagonals and no rigid-body degree of freedom.
     From the measured diagonal load difference ``D = (F_rf + F_lr) - (F_lf + F_rr)`` the twist that removes
     a fraction ``twist_gain`` of it is
     ``t* = -twist_gain * D / k_twist`` (:data:`wheelleg.baselines.base.TWIST_STIFFNESS_N_M`);
     ``f3 = |t(dL) - t*| + rise_weight * |rise(dL)|`` where ``rise = mean_i(dP_z/dL_i * dL_i)`` is the body
     heave: a heave changes neither attitude nor loads, so the small weight picks the least motion among
     otherwise equal adjustments (without it the heave would random-walk).

4. **NSGA-II** (Deb et al. 2002), hand-vectorised (:func:`wheelleg.baselines.nsga2_algorithm.nsga2_minimize`): fast non-dominated sorting,
   crowding distance, crowded binary tournament, bounded simulated binary crossover and polynomial mutation
   with pymoo's defaults (SBX eta 15, probability 0.9, 0.5 per variable; PM eta 20, probability 1/4 per
   variable), duplicate replacement, elitist survival of the best half of parents + offspring. Warm start
   (the paper's "initial population from the current cylinder lengths"): the zero adjustment (hold the current
   lengths), the previous choice and the previous step's final population, clipped to the new bounds.
5. **One solution** from the final non-dominated front: the *compromise* solution, nearest the ideal point by
   ``hypot(f1, f2) / a + f3 / c`` with ``a = angle_scale_rad`` (1 deg) and ``c = support_scale_m`` (2 mm): the
   tilt magnitude first (hypot, so neither axis is favoured: no "largest factor first" as the paper's PID),
   then the loads at 1 deg per 2 mm of twist error.
6. Output: the speed commands ``dL / dt``.

Deviations from the paper, and why: real coding with SBX/PM instead of the paper's integer coding with roulette
selection (the continuous variables need no quantisation, and the crowded tournament is NSGA-II's own
selection); the ground-force objective is written as the twist against the measured diagonal load, and the
acceleration limit and stopping-point prediction are added, since the paper gives neither; the attitude target
approaches zero with ``tau_s`` (0.1 s) instead of in one period, for robustness to observation delay
(``tau_s=None`` restores the one-period version).

Backends: ``backend="numpy"`` (default), the hand version, population 32 x 12 generations, fits the 20 ms of a
50 Hz step; ``backend="pymoo"`` runs ``pymoo.algorithms.moo.nsga2.NSGA2`` on the same
:class:`~wheelleg.baselines.leveling.LevelingProblem` (:func:`~wheelleg.baselines.nsga2_algorithm.pymoo_minimize`), the test oracle,
several times slower. The tests check that the hand version reaches objectives as good as pymoo's on the same
problems. Solve times per step are in :attr:`Controller.solve_times_s` and ``wheelleg bench``; measured ones in
docs/baselines.md.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from wheelleg.baselines.base import Controller
from wheelleg.baselines.leveling import PREDICTORS, AttitudeModel, LevelingProblem, LevelingWeights, select_compromise
from wheelleg.baselines.nsga2_algorithm import nsga2_minimize, pymoo_minimize
from wheelleg_env.robot import RobotSpec

Backend = Literal["numpy", "pymoo"]
BACKENDS: tuple[str, ...] = ("numpy", "pymoo")

#: Cylinder acceleration limit (m/s^2) of the decision bounds: reversing a cylinder (+-30 mm/s) in one control
#: period unloads a wheel to ~0 N in the simulation (the leg snaps up faster than the body follows); over four
#: periods (0.75 m/s^2) the smallest wheel load stays above 60 % of the static load. Our choice.
ACCEL_LIMIT_M_S2: float = 0.75


#: The defaults of the leveling objectives' parameters (one home: :class:`wheelleg.baselines.leveling.LevelingWeights`).
_WEIGHTS = LevelingWeights()


class NSGA2Controller(Controller):
    """The paper's leveling controller (module docstring): NSGA-II over dL each step, output dL / dt.

    Parameters (keyword-only):

    ``backend`` ("numpy"): "numpy" (hand-vectorised) or "pymoo" (the oracle, too slow for the control period).
    ``pop_size`` (32), ``n_gen`` (12): population and generations per control step.
    ``seed`` (0): seed of the GA's random stream (re-seeded at every reset, so episodes are reproducible).
    ``predictor`` ("jacobian"): attitude model in the objectives, "jacobian" (G linearised in dL) or "kabsch".
    ``twist_gain`` (0.5), ``twist_stiffness_n_m``, ``twist_deadband_n`` (100 N): the ground-force objective.
    ``rise_weight`` (0.1): weight of the body heave in the support objective.
    ``angle_scale_rad`` (1 deg), ``support_scale_m`` (2 mm): scales of the compromise selection.
    ``engage_rad`` (0.0) / ``release_rad`` (0.0): leveling threshold with hysteresis on max(|pitch|, |roll|):
    leveling starts above ``engage_rad`` and holds the legs once the tilt is below ``release_rad``
    (both 0: always leveling).
    ``accel_limit_m_s2`` (:data:`ACCEL_LIMIT_M_S2`; None = off): cylinder acceleration limit of the bounds.
    ``brake_aware`` (True): attitude objectives at the stopping point (module docstring).
    ``tau_s`` (0.1): attitude target of each period = measured attitude x ``max(0, 1 - dt / tau_s)``, a
    first-order approach with time constant ``tau_s`` rather than the paper's one-period (deadbeat) leveling
    (``None``): deadbeat limit-cycles under the env's worst domain randomisation (2 periods of observation
    delay, 60 ms cylinder lag; docs/baselines.md).
    """

    name = "nsga2"
    PARAM_RANGES = {"twist_stiffness_n_m": (0.0, 1e9)}  # N/m: the stance is ~1e6

    def __init__(
        self,
        robot: RobotSpec | None = None,
        *,
        backend: Backend = "numpy",
        pop_size: int = 32,
        n_gen: int = 12,
        seed: int = 0,
        predictor: AttitudeModel = "jacobian",
        twist_gain: float = _WEIGHTS.twist_gain,
        twist_stiffness_n_m: float = _WEIGHTS.twist_stiffness_n_m,
        twist_deadband_n: float = _WEIGHTS.twist_deadband_n,
        rise_weight: float = _WEIGHTS.rise_weight,
        angle_scale_rad: float = _WEIGHTS.angle_scale_rad,
        support_scale_m: float = _WEIGHTS.support_scale_m,
        engage_rad: float = 0.0,
        release_rad: float = 0.0,
        accel_limit_m_s2: float | None = ACCEL_LIMIT_M_S2,
        brake_aware: bool = True,
        tau_s: float | None = 0.1,
    ) -> None:
        super().__init__(robot)
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; allowed: {list(BACKENDS)}")
        if predictor not in PREDICTORS:
            raise ValueError(f"unknown predictor {predictor!r}; allowed: {list(PREDICTORS)}")
        if pop_size < 4 or n_gen < 1:
            raise ValueError(f"pop_size must be >= 4 and n_gen >= 1; got {pop_size}, {n_gen}")
        if release_rad > engage_rad:
            raise ValueError(f"release_rad ({release_rad}) must not exceed engage_rad ({engage_rad})")
        self.backend: Backend = backend
        self.pop_size, self.n_gen, self.seed = int(pop_size), int(n_gen), int(seed)
        self.predictor: AttitudeModel = predictor
        self.problem_kwargs = dict(
            weights=LevelingWeights(
                twist_gain=twist_gain,
                twist_stiffness_n_m=twist_stiffness_n_m,
                twist_deadband_n=twist_deadband_n,
                rise_weight=rise_weight,
                angle_scale_rad=angle_scale_rad,
                support_scale_m=support_scale_m,
            ),
            predictor=predictor,
            brake_aware=brake_aware,
            tau_s=tau_s,
        )
        self.engage_rad, self.release_rad = float(engage_rad), float(release_rad)
        self.accel_limit_m_s2 = accel_limit_m_s2
        s = self.robot.layout.slices
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._s_len, self._s_arm, self._s_force = s["cylinder_length"], s["arm_angle"], s["wheel_force"]
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.rng = np.random.default_rng(self.seed)
        self.population: np.ndarray | None = None
        self.last_choice_m = np.zeros(4)
        self.leveling = False
        #: Last step's problem and chosen objectives, for inspection.
        self.last_problem: LevelingProblem | None = None
        self.last_objectives = np.zeros(3)
        self._calls = 0

    def engaged(self, roll_rad: float, pitch_rad: float) -> bool:
        """The leveling threshold with hysteresis (updates the internal on/off state)."""
        tilt = max(abs(roll_rad), abs(pitch_rad))
        if not self.leveling and tilt > self.engage_rad:
            self.leveling = True
        elif self.leveling and tilt < self.release_rad:
            self.leveling = False
        return self.leveling

    def solve(self, obs: np.ndarray) -> np.ndarray:
        """One NSGA-II solve on the measured state: the chosen adjustments dL (m), (4,)."""
        roll, pitch = float(obs[self._s_roll]), float(obs[self._s_pitch])
        problem = LevelingProblem.from_state(
            obs[self._s_len],
            obs[self._s_arm],
            roll,
            pitch,
            obs[self._s_force],
            self.robot,
            previous_m=self.last_choice_m,
            accel_limit_m_s2=self.accel_limit_m_s2,
            **self.problem_kwargs,
        )
        if self.population is None:
            X0 = np.zeros((1, 4))
        else:
            X0 = np.vstack([np.zeros((1, 4)), self.last_choice_m[None], self.population])
        if self.backend == "numpy":
            X, F, rank = nsga2_minimize(problem, X0, pop_size=self.pop_size, n_gen=self.n_gen, rng=self.rng)
        else:
            self._calls += 1
            X, F, rank = pymoo_minimize(
                problem, X0, pop_size=self.pop_size, n_gen=self.n_gen, seed=self.seed + self._calls
            )
        best = select_compromise(problem, X, F, rank)
        self.population = X
        self.last_choice_m = X[best].copy()
        self.last_problem, self.last_objectives = problem, F[best]
        return self.last_choice_m

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        if not self.engaged(float(obs[self._s_roll]), float(obs[self._s_pitch])):
            self.population = None
            self.last_choice_m = np.zeros(4)
            return np.zeros(4)
        return self.solve(obs) / self.dt_s
