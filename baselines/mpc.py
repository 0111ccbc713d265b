"""``mpc``: a receding-horizon leveling controller that sees the terrain ahead of each wheel.

Every other controller here is causal: it reacts once the ground under a wheel has tilted. At 2 km/h the ground
1 m ahead arrives 1.8 s later, and with 30 mm/s cylinders the legs need seconds to follow a 29 deg bump, so the
lever left is to start moving before the wheel gets there. Each control period this controller plans the four
cylinder trajectories over the next ``horizon_s`` (3 s) against the terrain preview and applies the first move.

The model is the one of :mod:`wheelleg.bounds.speed_stroke` (the project's attitude model, linearised about the measured
state, small changes over the horizon):

* wheel-centre heights above the body origin in the level frame, ``h_i(P_z, pitch, roll)``
  (:func:`wheelleg_env.kinematics.heights_level_frame`, eqs. 5-7), and their partials at the measured state;
* each wheel on the ground: ``dZ_j + dh_i,j = dc_i(s_j)``, with ``dc_i(s)`` the rise of the tyre sphere's centre
  (its envelope over the preview, as in :func:`wheelleg.bounds.speed_stroke.wheel_envelope_height`, along the track)
  from where the wheel is to ``s_j = V t_j`` ahead, ``V`` the measured forward speed low-passed
  (``speed_filter_s``, 2 s: the body's speed swings by +-15 % as it pitches and its legs swing on a bump, while the
  wheels advance at its mean; on the paper course the raw speed put the ground 80 mm off at 1 s ahead);
* the contact's own move along the track (``contact_shift``): a leg's stroke swings its wheel fore and aft
  (``dw_x = tan(phi) dP_z``, eq. 4) and a pitch swings every wheel (``d x / d pitch ~ w_z``), so on a slope the
  ground under the wheel rises or falls with the plan; the envelope's slope at ``s_j`` adds that to the
  coefficients of ``dz`` and ``dpitch`` (on the paper course's 29 deg bumps, 200 mm of P_z moves the contact
  40-50 mm);
* the limits: the cylinder speed (``|dL/dt| <= v_max``, as ``|dP_z/dt| <= k_i v_max`` with ``k_i = dP_z/dL`` at the
  measured length) and the stroke (with ``stroke_margin_m``), hard; the contact hard too except for a twist of the
  ground that the legs cannot follow, which is a slack with a heavy weight (a noisy preview asks for twists no leg
  can follow; they must cost, not make the program infeasible);
* the body's ground clearance (``clearance_m``), where it comes near: ten points of the underside's long edges
  (:func:`clearance_points_body`: the corners and three between on each side) kept ``clearance_m`` above the
  ground under them at every knot up to ``clearance_horizon_s`` (1 s):
  ``dZ_j + a_k dpitch_j + b_k droll_j + e_j >= clearance_m - z_k + G_kj``, with ``z_k`` the point's height above the
  body origin in the level frame, ``a_k``, ``b_k`` its partials (as the wheels' ``a``, ``b``, for a rigid point)
  and ``G_kj`` the ground under it at knot ``j`` from the same preview (:meth:`MPCController.clearance`: each
  track's preview at the point's distance ahead of its wheel, on that wheel's ground, interpolated across the two
  tracks); soft, a slack ``e_j`` per knot at ``clearance_weight`` per m^2. The rows are added only on a step whose
  plan, solved without them, comes within ``clearance_trigger_m`` of the margin (now or at a knot up to
  ``clearance_horizon_s``): that step's QP is solved again with them, warm-started from that plan. Elsewhere the
  QP is the one without them, so where the body stays clear the controller is what it was without the constraint,
  bit for bit. (The far end of the horizon, which the next steps revise, is left out: there the plans on the field
  suite's pothole fields cross the ground for a knot or two, 2.5 s ahead, where the body never came within 55 mm
  of it.) Without the rows, on a cross slope pitted under its uphill track (the field suite's
  ``cross-slope-potholes``) the plan let the legs settle lower pothole by pothole (the heave is almost free) until
  the body struck the ground.

The program (a QP, solved by OSQP directly: the matrices' pattern is fixed at construction, each step only updates
values, and OSQP warm-starts from the last solution) minimises the time-weighted squared tilt over the horizon, a
weight on the horizon's max |pitch| and |roll| (the speed bound's first objective; off by default, see
``max_weight``), the cylinder accelerations and a pull of the horizon's end back to mid-stroke. Knots: five control periods, then 0.05 s up to 0.5 s, 0.1 s up to
1 s, 0.2 s beyond (``knot_times_s``).

The twist of the stance is balanced on the measured wheel loads exactly as ``exact`` does it (an embedded
:class:`~wheelleg.baselines.exact.ExactController` supplies the load-balancing twist speed and its integral), and the
plan's first move and that twist share the speed box by ``exact``'s priority allocation
(:func:`~wheelleg.baselines.exact.allocate_speeds`: twist, then tilt, then heave).

A QP that OSQP leaves unsolved within ``max_iter`` iterations goes to Clarabel (``backup_solver``), an
interior-point method: on the field suite's curbs warm-started OSQP crawls (20,000-68,000 iterations to converge on
QPs that Clarabel solves in 9-14, ~5 ms), so a low cap and the backup bound the step's time where a high cap did not
(counted: :attr:`MPCController.backup_count`, the evaluation JSON's ``mpc_backup_count``); on the step after a
backup OSQP gets ``retry_iter`` iterations, since on a curb such steps come in runs. Solver failure at run
time (neither solved): the move of the last feasible plan at this time is applied instead and counted
(:attr:`MPCController.fallback_count`, reported by :meth:`MPCController.run_stats`; the JSON's
``mpc_fallback_count``); with no plan yet, ``exact``'s command.

The preview is a real input, not a look into the simulator: the env's ``terrain_preview`` observation block
(:data:`PREVIEW_DISTANCES_M` ahead of each wheel, relative to the ground under it;
:meth:`MPCController.env_requirements` asks the evaluation to build the env with it), or in deployment a height
map localised by odometry.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from wheelleg.baselines.base import DIAGONAL_SIGN, Controller
from wheelleg.baselines.exact import ExactController, allocate_speeds
from wheelleg_env import kinematics
from wheelleg_env.geometry import LEG_SIGN_X, LEG_SIGN_Y
from wheelleg_env.robot import RobotSpec

#: The solvers a QP that OSQP leaves unsolved within ``max_iter`` can go to (``"none"``: straight to the fall-back).
BACKUP_SOLVERS: tuple[str, ...] = ("clarabel", "none")

#: Preview samples the controller asks for (m ahead of each wheel; the first behind it, for the tyre's envelope).
PREVIEW_DISTANCES_M: tuple[float, ...] = tuple(float(v) for v in np.round(np.arange(-0.2, 2.0 + 1e-9, 0.05), 3))


#: The body's lowest points, in the body frame, whose clearance the plan keeps (``clearance_m``): five along each long
#: edge of the underside (its corners, :attr:`~wheelleg_env.geometry.RobotGeometry.body_corners_underside_m`, and
#: three between), the right edge's then the left's. The underside is flat, so over ground that the preview sees as
#: linear across the body these are its lowest points; along the track the ground between the points may be higher
#: (a rock the size of a quarter of the body), which the margin has to cover.
def clearance_points_body(geometry: Any, per_edge: int = 5) -> np.ndarray:
    """(2 * per_edge, 3) points of the underside's long edges, body frame (right edge first, rear to front)."""
    xs = np.linspace(-geometry.body_length_m / 2, geometry.body_length_m / 2, per_edge)
    z = -geometry.body_height_m / 2
    return np.array([(x, side * geometry.body_width_m / 2, z) for side in (-1.0, 1.0) for x in xs])


#: The largest clearance margin and trigger distance ``MPCParams`` takes (m): the body's clearance at mid-stroke on
#: flat ground is 0.21 m.
CLEARANCE_MAX_M: float = 0.2


#: The constraint matrix's entries as they are collected: (rows, columns, values).
_Triplets = tuple[list[int], list[int], list[float]]


class _Measured(NamedTuple):
    """One step's measured state and the attitude model's partials at it (:meth:`MPCController._measure`)."""

    roll: float
    pitch: float
    L: np.ndarray  # (4,) cylinder lengths (m), clipped to the stroke
    pz: np.ndarray  # (4,) P_z of each leg
    k: np.ndarray  # (4,) dP_z / dL
    w: np.ndarray  # (4, 3) wheel centres in the body frame
    cp: float  # cos / sin of the pitch and the roll
    sp: float
    cr: float
    sr: float
    a: np.ndarray  # (4,) dh / dpitch
    b: np.ndarray  # (4,) dh / droll
    cz: float  # -dh / dP_z


def knot_times_s(horizon_s: float, dt_s: float) -> np.ndarray:
    """The plan's knot times after now (s): 5 control periods, then 0.05 s to 0.5 s, 0.1 s to 1 s, 0.2 s beyond."""
    t = list(dt_s * np.arange(1, 6))
    for step, until in ((0.05, 0.5), (0.1, 1.0), (0.2, math.inf)):
        while t[-1] + step <= min(until, horizon_s) + 1e-9:
            t.append(t[-1] + step)
    if t[-1] < horizon_s - 1e-9:
        t.append(horizon_s)
    return np.array([v for v in t if v <= horizon_s + 1e-9])


@dataclasses.dataclass(frozen=True)
class MPCParams:
    """The parameters of :class:`MPCController` (what each does: the class docstring), checked when made.
    ``wheelleg eval --param K=V`` and the recipes set the same fields."""

    horizon_s: float = 3.0
    preview_distances_m: tuple[float, ...] = PREVIEW_DISTANCES_M
    max_weight: float = 0.0
    accel_weight: float = 1e-3
    centre_weight: float = 1e-3
    contact_weight: float = 1e4
    stroke_margin_m: float = 0.002
    max_iter: int = 500
    preview_filter: float = 1.0
    contact_shift: bool = True
    speed_filter_s: float = 2.0
    shift_slope_max_deg: float = 25.0
    track_weight: float = 0.3
    roll_weight: float = 3.0
    backup_solver: str = "clarabel"
    retry_iter: int = 50
    anticipate_demand: float | None = None
    anticipate_weight: float = 0.03
    anticipate_per_axis: bool = True
    clearance_m: float | None = 0.002
    clearance_trigger_m: float = 0.001
    clearance_weight: float = 1e5
    clearance_horizon_s: float = 1.0

    def __post_init__(self) -> None:
        if not (1.0 <= self.horizon_s <= 3.0):
            raise ValueError(f"horizon_s must be in [1, 3] s; got {self.horizon_s}")
        d = np.asarray(self.preview_distances_m, dtype=float).ravel()
        if d.size < 2 or np.any(np.diff(d) <= 0) or not np.all(np.isfinite(d)):
            raise ValueError(f"preview_distances_m must be >= 2 increasing finite distances (m); "
                             f"got {self.preview_distances_m!r}")
        for label in ("max_weight", "accel_weight", "centre_weight", "contact_weight", "track_weight", "roll_weight",
                      "anticipate_weight"):
            v = getattr(self, label)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{label} must be a finite number >= 0; got {v}")
        a = self.anticipate_demand
        if a is not None and not (math.isfinite(a) and a > 0):
            raise ValueError(f"anticipate_demand must be None (off) or a finite number > 0 (the preview's demand, "
                             f"in units of the legs' speed limit); got {a}")
        c = self.clearance_m
        if c is not None and not (isinstance(c, (int, float, np.integer, np.floating)) and not isinstance(c, bool)
                                  and math.isfinite(c) and 0.0 <= c <= CLEARANCE_MAX_M):
            raise ValueError(f"clearance_m must be None or 0 (off) or a margin in (0, {CLEARANCE_MAX_M:g}] m between "
                             f"the body's underside and the ground under it; got {c!r}")
        if not (math.isfinite(self.clearance_weight) and self.clearance_weight > 0):
            raise ValueError(f"clearance_weight must be a finite number > 0 (per m^2 of the clearance's slack); got "
                             f"{self.clearance_weight}")
        if not (math.isfinite(self.clearance_horizon_s) and 0.0 < self.clearance_horizon_s <= self.horizon_s):
            raise ValueError(f"clearance_horizon_s must be in (0, horizon_s = {self.horizon_s:g}] s (how far ahead "
                             f"the plan keeps its clearance); got {self.clearance_horizon_s}")
        t = self.clearance_trigger_m
        if not (math.isfinite(t) and 0.0 < t <= CLEARANCE_MAX_M):
            raise ValueError(f"clearance_trigger_m must be in (0, {CLEARANCE_MAX_M:g}] m (how near the margin the "
                             f"predicted clearance comes before the plan gets the clearance rows); got {t}")
        for label in ("anticipate_per_axis", "contact_shift"):
            if not isinstance(getattr(self, label), (bool, np.bool_)):
                raise ValueError(f"{label} must be True or False; got {getattr(self, label)!r}")
        m = self.max_iter
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ValueError(f"max_iter must be an integer >= 1; got {m!r}")
        if self.backup_solver not in BACKUP_SOLVERS:
            raise ValueError(f"backup_solver must be one of {BACKUP_SOLVERS}; got {self.backup_solver!r}")
        r = self.retry_iter
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 1 <= r <= m:
            raise ValueError(f"retry_iter must be an integer in [1, max_iter = {m}]; got {r!r}")
        if not (0.0 < self.preview_filter <= 1.0):
            raise ValueError(f"preview_filter must be in (0, 1]; got {self.preview_filter}")
        if not (math.isfinite(self.speed_filter_s) and self.speed_filter_s >= 0):
            raise ValueError(f"speed_filter_s must be a finite time constant >= 0 s (0 = the raw measured speed); "
                             f"got {self.speed_filter_s}")
        if not (math.isfinite(self.shift_slope_max_deg) and 0.0 <= self.shift_slope_max_deg < 90.0):
            raise ValueError(f"shift_slope_max_deg must be in [0, 90) deg; got {self.shift_slope_max_deg}")


class MPCController(Controller):
    """Receding-horizon leveling with terrain preview (module docstring).

    Parameters (keyword-only, the fields of :class:`MPCParams`; ``--param K=V``):

    - ``horizon_s`` (3.0, in [1, 3]): the plan's horizon. Against 2 s, 3 s brings the diagonal course nearer the
      speed bound's Pareto frontier and lowers the hills' RMS a little, at a cost on the paper course's max pitch.
    - ``preview_distances_m`` (:data:`PREVIEW_DISTANCES_M`): where the preview samples; must match the env's.
    - ``max_weight`` (0 = off): the weight of the horizon's max |pitch| + max |roll| against the time-averaged
      squared tilt (both in rad). It makes OSQP hit its iteration cap far more often, and on the paper course the
      max pitch came out higher with it, so it is off.
    - ``accel_weight`` (1e-3): the cylinder accelerations; ``centre_weight`` (1e-3): the horizon end's pull to
      mid-stroke; ``contact_weight`` (1e4): the soft contact, per m^2 of ground twist the legs cannot follow;
      ``stroke_margin_m`` (0.002, in P_z).
    - ``max_iter`` (500, an integer >= 1): OSQP's iteration cap per step, beyond which the step's QP goes to
      ``backup_solver`` (``"clarabel"``, or ``"none"``: a cap reached is then a solver failure). A high cap
      without the backup let the field suite's curbs take the step past the 20 ms budget; the low cap and the
      backup bound it.
    - ``retry_iter`` (50, an integer in [1, ``max_iter``]): OSQP's cap on the step after one that went to the
      backup: on a curb such steps come in runs, and OSQP warm-started from Clarabel's solution of the last QP
      rarely converges on the next within ``max_iter`` either.
    - ``preview_filter`` (1.0 = off, in (0, 1]): the new preview's weight in a running estimate of the ground
      ahead, carried along the track by the odometry (:meth:`_filtered_preview`), for a noisy map. It costs a
      little on a clean map, so it is off.
    - ``contact_shift`` (True): the contact's move along the track with the plan (module docstring).
    - ``speed_filter_s`` (2.0, >= 0; 0 = the raw measured speed): the time constant of the forward-speed
      estimate that maps the horizon's times to distances along the track.
    - ``shift_slope_max_deg`` (25, in [0, 90)): the steepest ground slope the contact shift uses, a clip for the
      edges of curbs and potholes, where a linearisation along the track does not hold.
    - ``track_weight`` (0.3, >= 0): the weight of the first knot's squared tilt (one control period ahead) beside
      the horizon's time-weighted mean, whose weights sum to 1: feedback on the tilt now, which a plan that
      spreads its correction over the horizon otherwise defers, step after step, while the model's small errors
      keep the tilt at a few hundredths of a degree. It halves the hills' RMS and costs the bump courses.
    - ``roll_weight`` (3.0, >= 0): the roll's weight against the pitch's in the tilt costs (where the two compete
      for the legs' speed, a larger share to the roll).
    - ``clearance_m`` (0.002 m, in [0, 0.2]; 0 or None = off), ``clearance_trigger_m`` (0.001 m, in (0, 0.2]) and
      ``clearance_weight`` (1e5, > 0, per m^2 of slack): the body's ground clearance (module docstring), the margin
      it keeps, how near the margin a plan comes before the step gets the clearance rows, and the rows' slack weight
      (counted: :attr:`MPCController.clearance_count`); ``clearance_horizon_s`` (1.0 s, in (0, ``horizon_s``]):
      the knots that get the rows and that the trigger reads. The margin is small because the benchmark's own runs
      come close: on the paper course the body passes 9 mm over the ground and a plan comes within 4.7 mm of it
      within 1 s (the diagonal course 16 mm, Table 3's fourth start 18.5 mm, the hills 24 mm, the field suite's first
      ten fields 36 mm), and a margin plus trigger above that would change those runs; 2 mm keeps the body off the
      ground on the ``cross-slope-potholes`` fields where without it mpc strikes.
    - ``anticipate_demand`` (None = off, else a number > 0), ``anticipate_weight`` (0.03, >= 0) and
      ``anticipate_per_axis`` (True): on a step whose preview asks the legs for at least ``anticipate_demand``
      times their speed limit (:meth:`demand`; per axis, the pitch's and the roll's parts each, or else the legs'
      as a whole for both), that axis's first-knot weight is ``anticipate_weight`` instead of ``track_weight``,
      so the plan's anticipation goes before the tilt now where the legs will be short of speed (counted: the
      JSON's ``mpc_anticipate_count``). Off by default: it brings the paper course to its bound but raises the
      hills' and the field suite's max roll.

    What each setting was measured to do, with the command that measures it (``wheelleg eval --controller mpc
    --param K=V``), is in ``docs/benchmark/mpc_model.md``; the defaults' figures are the benchmark's
    (``docs/benchmark/REPORT.md``). OSQP stops on a tolerance, so a rounding difference between machines can
    change a solve's iteration count and, carried by the closed loop, a course maximum by about 0.01 deg of pitch
    and 0.1 deg of roll.
    """

    name = "mpc"

    Params = MPCParams
    #: ``check_params``' ranges of the clearance's lengths (m; MPCParams checks the rest of what they take).
    PARAM_RANGES = {"clearance_m": (0.0, CLEARANCE_MAX_M), "clearance_trigger_m": (0.0, CLEARANCE_MAX_M)}

    def __init__(self, robot: RobotSpec | None = None, params: MPCParams | None = None, **overrides: Any) -> None:
        super().__init__(robot)
        self.params: MPCParams = dataclasses.replace(params or MPCParams(), **overrides)
        p = self.params
        d = np.asarray(p.preview_distances_m, dtype=float).ravel()
        self.horizon_s = float(p.horizon_s)
        self.preview_distances_m = d
        self.max_weight = float(p.max_weight)
        self.accel_weight = float(p.accel_weight)
        self.centre_weight = float(p.centre_weight)
        self.contact_weight = float(p.contact_weight)
        self.track_weight = float(p.track_weight)
        self.anticipate_demand = None if p.anticipate_demand is None else float(p.anticipate_demand)
        self.anticipate_weight = float(p.anticipate_weight)
        self.anticipate_per_axis = bool(p.anticipate_per_axis)
        self.roll_weight = float(p.roll_weight)
        self.stroke_margin_m = float(p.stroke_margin_m)
        self.max_iter = int(p.max_iter)
        self.backup_solver = p.backup_solver
        self.retry_iter = int(p.retry_iter)
        self.preview_filter = float(p.preview_filter)
        self.contact_shift = bool(p.contact_shift)
        self.speed_filter_s = float(p.speed_filter_s)
        self.shift_slope_max = math.tan(math.radians(p.shift_slope_max_deg))
        self.clearance_m = float(p.clearance_m) if p.clearance_m else None  # None: off (0 or None)
        self.clearance_trigger_m = float(p.clearance_trigger_m)
        self.clearance_weight = float(p.clearance_weight)
        g = self.robot.geometry
        self._cl_points = clearance_points_body(g)
        self._pz_lo, self._pz_hi = kinematics.pz_range_m(g)
        self._radius = g.wheel_radius_m
        s = self.robot.layout.slices
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._s_len, self._s_arm, self._s_force = s["cylinder_length"], s["arm_angle"], s["wheel_force"]
        self._s_air, self._s_speed = s["airborne_time"], s["forward_speed"].start
        self._preview_slice = slice(self.robot.layout.size, self.robot.layout.size + 4 * d.size)
        self._t = knot_times_s(self.horizon_s, self.dt_s)
        self._n_cl = max(1, int(np.sum(self._t <= p.clearance_horizon_s + 1e-9)))  # knots with clearance rows
        self._dt_k = np.diff(np.r_[0.0, self._t])
        u = np.linspace(-self._radius, self._radius, 9)
        self._env_u, self._env_dz = u, np.sqrt(np.maximum(self._radius**2 - u * u, 0.0))
        self._exact = ExactController(self.robot)
        self.reset()

    #: The state one control period leaves for the next (besides OSQP's warm start): what a copy carries over.
    _STATE = ("_exact", "_plan_t_s", "_plan_pz", "_clock_s", "_preview_est", "_speed_est", "fallback_count",
              "solve_count", "backup_count", "_after_backup", "anticipate_count", "clearance_count",
              "clearance_predicted_m")

    def __deepcopy__(self, memo: dict) -> "MPCController":
        """A controller with the same parameters and state (the embedded ``exact``'s integrals, the last feasible
        plan, the clock, the filtered preview, the counts): ``Controller.counterfactual`` answers from it. The
        OSQP workspace cannot be copied, so the copy gets a new one, with the same QP; it is warm-started from the last solution, as the controller is."""
        twin = type(self)(self.robot, self.params)
        for name in self._STATE:
            setattr(twin, name, copy.deepcopy(getattr(self, name), memo))
        if self._last_xy is not None:  # OSQP's warm start: the last solution and its duals
            twin._solver.warm_start(x=self._last_xy[0], y=self._last_xy[1])
            twin._last_xy = self._last_xy
        return twin

    # -- the evaluation's hook: which env arguments this controller needs ------------------------------------
    @classmethod
    def env_requirements(cls, **params: Any) -> dict[str, Any]:
        """The env arguments the controller needs: the terrain preview at its distances."""
        d = params.get("preview_distances_m", PREVIEW_DISTANCES_M)
        return {"terrain_preview": True, "terrain_preview_distances_m": tuple(float(v) for v in d)}

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "_exact"):
            self._exact.reset()
            self._build_qp()  # a fresh OSQP workspace: an episode's first solve starts cold, as a new controller's
        self._plan_t_s: np.ndarray | None = None  # absolute times of the last feasible plan
        self._plan_pz: np.ndarray | None = None  # (N + 1, 4) its P_z, from now
        self._clock_s = 0.0
        self._last_xy: tuple[np.ndarray, np.ndarray] | None = None  # the last solution (OSQP's warm start)
        self._preview_est: np.ndarray | None = None  # the filtered preview (4, n), relative to the ground here
        self._speed_est: float | None = None  # the low-passed forward speed (m/s)
        #: Steps whose QP was not solved (the last feasible plan's move was applied), and steps solved.
        self.fallback_count = 0
        self.solve_count = 0
        self.backup_count = 0
        self.anticipate_count = 0  # steps whose first knot had the anticipation weight
        self._after_backup = False  # the last step's QP went to the backup: this one gives OSQP retry_iter
        #: Steps whose plan came within ``clearance_trigger_m`` of ``clearance_m`` and was solved again with the
        #: clearance rows, and the last step's least planned clearance (m, over the body points, now and the plan's
        #: knots; None before a step, with clearance off or without a plan).
        self.clearance_count = 0
        self.clearance_predicted_m: float | None = None
        self._cl: SimpleNamespace | None = None  # the QP with the clearance rows, built on the episode's first need

    def run_stats(self) -> dict[str, int]:
        """Counts of this episode for the evaluation JSON."""
        stats = {"mpc_fallback_count": int(self.fallback_count), "mpc_solve_count": int(self.solve_count),
                 "mpc_backup_count": int(self.backup_count)}
        if self.anticipate_demand is not None:
            stats["mpc_anticipate_count"] = int(self.anticipate_count)
        return stats

    # -- the QP --------------------------------------------------------------------------------------------
    # x = [per knot j = 1..N: dz_1..4 (P_z change from now), dpitch, droll, dZ] + [twist slack per knot (N)] + [t_p, t_r]
    def _build_qp(self) -> None:
        """The QP's fixed pattern and constant values, and a fresh OSQP workspace set up on them: the variables'
        layout, the constraint matrix A (with where the per-step contact coefficients sit in it), the cost P and q,
        and the bounds l, u (open until the first step fills them)."""
        self._lay_out_variables()
        self._build_constraints()
        self._map_contact_coefficients()
        w = self._tilt_weights()
        self._build_cost(w)
        self._w = w
        self._setup_osqp()

    def _lay_out_variables(self) -> None:
        """The sizes of x (the layout above): ``_N`` knots, ``_n`` variables, ``_it_p`` and ``_it_r`` the max bounds'
        columns (a knot's: :meth:`_idx`)."""
        N = len(self._t)
        self._N = N
        nk = 7 * N
        ns = N
        n = nk + ns + 2
        self._n = n
        self._it_p, self._it_r = nk + ns, nk + ns + 1

    @staticmethod
    def _idx(j: int, f: int) -> int:
        """The column of knot ``j``'s field ``f`` (knot j from 0 = first knot after now; f: 0-3 dz, 4 p, 5 r, 6 Z)."""
        return 7 * j + f

    def _build_constraints(self) -> None:
        """The constraint matrix A (CSC, indices sorted), in four blocks of rows: contact, speed, stroke, max; the
        blocks' row ranges (``_n_contact``, ``_row_speed``, ``_row_stroke``, ``_row_max``) and ``_m`` rows in all."""
        triplets: _Triplets = ([], [], [])
        r = self._n_contact = self._add_contact_rows(triplets, 0)
        s0, r = r, self._add_speed_rows(triplets, r)
        self._row_speed = slice(s0, r)
        s0, r = r, self._add_stroke_rows(triplets, r)
        self._row_stroke = slice(s0, r)
        s0, r = r, self._add_max_rows(triplets, r)
        self._row_max = slice(s0, r)
        self._m = r
        rows, cols, vals = triplets
        A = sp.csc_matrix((vals, (rows, cols)), shape=(r, self._n))
        A.sort_indices()
        self._A = A

    def _add_contact_rows(self, triplets: _Triplets, r: int) -> int:
        """Contact rows from row ``r``, per knot and wheel: dZ - cz_i dz_i + a_i dp + b_i dr + sign_i s_j = dc_ij (cz,
        a, b updated per step); the slack s_j is a twist of the ground (DIAGONAL_SIGN): the one thing a rigid body on
        four legs cannot absorb. Returns the next row."""
        rows, cols, vals = triplets
        idx, nk = self._idx, 7 * self._N
        for j in range(self._N):
            for i in range(4):
                for col, val in ((idx(j, 6), 1.0), (idx(j, i), -1.0), (idx(j, 4), 1.0), (idx(j, 5), 1.0),
                                 (nk + j, float(DIAGONAL_SIGN[i]))):
                    rows.append(r); cols.append(col); vals.append(val)  # noqa: E702
                r += 1
        return r

    def _add_speed_rows(self, triplets: _Triplets, r: int) -> int:
        """Speed rows from row ``r``, per knot and leg: dz_ij - dz_i(j-1). Returns the next row."""
        rows, cols, vals = triplets
        idx = self._idx
        for j in range(self._N):
            for i in range(4):
                rows.append(r); cols.append(idx(j, i)); vals.append(1.0)  # noqa: E702
                if j > 0:
                    rows.append(r); cols.append(idx(j - 1, i)); vals.append(-1.0)  # noqa: E702
                r += 1
        return r

    def _add_stroke_rows(self, triplets: _Triplets, r: int) -> int:
        """Stroke rows from row ``r``, per knot and leg: dz_ij. Returns the next row."""
        rows, cols, vals = triplets
        idx = self._idx
        for j in range(self._N):
            for i in range(4):
                rows.append(r); cols.append(idx(j, i)); vals.append(1.0)  # noqa: E702
                r += 1
        return r

    def _add_max_rows(self, triplets: _Triplets, r: int) -> int:
        """Max rows from row ``r``, per knot: dp_j - t_p <= -p0 ; dp_j + t_p >= -p0 ; the same for roll. Returns the
        next row."""
        rows, cols, vals = triplets
        idx = self._idx
        for j in range(self._N):
            for f, it in ((4, self._it_p), (5, self._it_r)):
                rows += [r, r]; cols += [idx(j, f), it]; vals += [1.0, -1.0]  # noqa: E702
                r += 1
                rows += [r, r]; cols += [idx(j, f), it]; vals += [1.0, 1.0]  # noqa: E702
                r += 1
        return r

    def _map_contact_coefficients(self) -> None:
        """Where the contact coefficients (cz, a, b) sit in A.data (column-major storage): ``_pos_cz``, ``_pos_a``,
        ``_pos_b``, each (N, 4), per knot and wheel."""
        A, N, idx = self._A, self._N, self._idx
        col_of = np.repeat(np.arange(self._n), np.diff(A.indptr))  # column of each stored entry
        row_of = A.indices
        self._pos_cz = np.empty((N, 4), dtype=int)
        self._pos_a = np.empty((N, 4), dtype=int)
        self._pos_b = np.empty((N, 4), dtype=int)
        lookup = {(int(rr), int(cc)): k for k, (rr, cc) in enumerate(zip(row_of, col_of))}
        for j in range(N):
            for i in range(4):
                rr = 4 * j + i
                self._pos_cz[j, i] = lookup[(rr, idx(j, i))]
                self._pos_a[j, i] = lookup[(rr, idx(j, 4))]
                self._pos_b[j, i] = lookup[(rr, idx(j, 5))]

    def _tilt_weights(self) -> np.ndarray:
        """The knots' weights on the squared tilt: each knot's share of the horizon's time, the first's
        ``track_weight`` instead (the tilt one control period ahead: feedback on the tilt now, class docstring)."""
        w = self._dt_k / self._dt_k.sum()
        w[0] = self.track_weight
        return w

    def _build_cost(self, w: np.ndarray) -> None:
        """The cost: time-weighted tilt (knot weights ``w``), accelerations, centring, contact slack (the quadratic
        ``_P``, upper triangle) and the max weights (the linear ``_q``); with the first knot's tilt weights' positions
        in ``_P.data`` (``_pos_track``) and their values as set (``_track_set``)."""
        P = sp.diags(self._cost_diagonal(w)).tolil()
        P = (P.tocsc() + self._acceleration_cost() + sp.diags(self._centring_cost())).tocsc()
        # the first knot's pitch and roll weights are stored in P even at 0 (the anticipation switch updates them)
        idx = self._idx
        P = sp.triu(P, format="coo")
        first = [idx(0, 4), idx(0, 5)]
        P = sp.coo_matrix((np.r_[P.data, 0.0, 0.0], (np.r_[P.row, first], np.r_[P.col, first])), shape=P.shape)
        self._P = P.tocsc()  # the duplicates summed, explicit zeros kept
        self._P.sort_indices()
        self._pos_track = np.array([self._P.indptr[c] + int(np.flatnonzero(
            self._P.indices[self._P.indptr[c] : self._P.indptr[c + 1]] == c)[0]) for c in first])
        self._P_data = self._P.data  # one array: what OSQP is given and what Clarabel's backup reads
        self._track_set = (self.track_weight, self.track_weight)  # the first knot's weights as OSQP holds them
        self._q = np.zeros(self._n)
        self._q[self._it_p] = self._q[self._it_r] = self.max_weight

    def _cost_diagonal(self, w: np.ndarray) -> np.ndarray:
        """P's diagonal: the knots' squared pitch and roll (weights ``w``, the roll's times ``roll_weight``), a small
        weight on dZ, and the contact slack's ``contact_weight``."""
        N, idx = self._N, self._idx
        nk, ns = 7 * N, N
        Pd = np.zeros(self._n)
        for j in range(N):
            Pd[idx(j, 4)] = 2.0 * w[j]
            Pd[idx(j, 5)] = 2.0 * w[j] * self.roll_weight
            Pd[idx(j, 6)] = 2e-6
        Pd[nk : nk + ns] = 2.0 * self.contact_weight
        return Pd

    def _acceleration_cost(self) -> sp.spmatrix:
        """P's acceleration part: (rate_j - rate_{j-1}) per leg and knot, with rate_j = (dz_j - dz_{j-1}) / dt_j,
        scaled to mm/s per 0.1 s per (k v)^2 (a dimensionless weight, ``accel_weight``)."""
        acc = []
        for j in range(self._N):
            for i in range(4):
                row = np.zeros(self._n)
                for c, v in self._rate_coefficients(j, i).items():
                    row[c] += v
                if j > 0:
                    for c, v in self._rate_coefficients(j - 1, i).items():
                        row[c] -= v
                acc.append(row)
        Dacc = sp.csr_matrix(np.array(acc))
        scale = self.accel_weight / (self.speed_limit_m_s * 3.6) ** 2 * 1e-4  # per (k v)^2: dimensionless weight
        return 2.0 * scale * (Dacc.T @ Dacc)

    def _rate_coefficients(self, j: int, i: int) -> dict[int, float]:
        """Leg ``i``'s rate over knot ``j``'s interval, (dz_ij - dz_i(j-1)) / dt_j, as {column: coefficient}."""
        idx = self._idx
        return {idx(j, i): 1.0 / self._dt_k[j], **({idx(j - 1, i): -1.0 / self._dt_k[j]} if j > 0 else {})}

    def _centring_cost(self) -> np.ndarray:
        """P's centring part (a diagonal): the last knot's (pz_i + dz_iN - mid)^2 / stroke^2, ``centre_weight``."""
        stroke_pz = self._pz_hi - self._pz_lo
        Pc = np.zeros(self._n)
        for i in range(4):
            Pc[self._idx(self._N - 1, i)] = 2.0 * self.centre_weight / stroke_pz**2
        return Pc

    def _setup_osqp(self) -> None:
        """The OSQP workspace on P, q, A and open bounds l, u (warm-started, capped at ``max_iter``); ``_A_data`` the
        copy of A's values that each step updates."""
        import osqp

        self._l = np.full(self._m, -np.inf)
        self._u = np.full(self._m, np.inf)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=self._P, q=self._q, A=self._A, l=self._l, u=self._u, verbose=False, warm_starting=True,
            max_iter=self.max_iter, eps_abs=1e-5, eps_rel=1e-5, polish=False,
        )
        self._A_data = self._A.data.copy()
        self._cap_set = self.max_iter  # OSQP's iteration cap as set (max_iter, or retry_iter after a backup)

    def _solve_clarabel(self, cl: SimpleNamespace | None = None) -> np.ndarray | None:
        """The step's QP (as OSQP holds it) solved by Clarabel, an interior-point method whose iteration count does not
        hang on a warm start or the problem's conditioning (on the field suite's curbs, 9-14 iterations, ~5 ms, where
        warm-started OSQP needed 20,000-68,000). ``l == u`` rows are equalities (the zero cone), the finite sides
        of the others inequalities. On success OSQP is warm-started from Clarabel's primal and dual solution (the
        duals mapped to OSQP's sign convention) and the solution returned; on failure None."""
        import clarabel

        ws: Any = self if cl is None else cl  # the QP with the clearance rows on a step that has them
        A = sp.csc_matrix((ws._A_data, ws._A.indices, ws._A.indptr), shape=ws._A.shape)  # this step's values
        l, u = ws._l, ws._u
        eq = l == u
        hi = ~eq & np.isfinite(u)
        lo = ~eq & np.isfinite(l)
        A_cl = sp.vstack([A[eq], A[hi], -A[lo]], format="csc")
        b = np.concatenate([u[eq], u[hi], -l[lo]])
        n_eq, n_hi = int(eq.sum()), int(hi.sum())
        cones = [clarabel.ZeroConeT(n_eq), clarabel.NonnegativeConeT(n_hi + int(lo.sum()))]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        sol = clarabel.DefaultSolver(ws._P, ws._q, A_cl, b, cones, settings).solve()
        if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            return None
        x, z = np.array(sol.x), np.array(sol.z)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
            return None
        # KKT: P x + q + A_cl' z = 0; OSQP's: P x + q + A' y = 0, so y = z on an equality or an upper side, -z on a lower
        y = np.zeros(ws._m)
        y[eq] = z[:n_eq]
        y[hi] += z[n_eq : n_eq + n_hi]
        y[lo] -= z[n_eq + n_hi :]
        ws._solver.warm_start(x=x, y=y)
        ws._last_xy = (x, y)
        self.backup_count += 1
        return x

    # -- the clearance rows (``clearance_m``): a second QP, the first's rows and variables and then these ---------
    # x = [the QP's x (n)] + [clearance slack per knot (N_c)]; rows = [the QP's (m)] + [per knot and point (N_c * P)],
    # N_c the knots within clearance_horizon_s
    def _build_clearance_qp(self) -> SimpleNamespace:
        """The workspace of the QP with the clearance rows: the QP's matrices (this step's values copied in through
        the position map ``pos_A``; P's first ``n_P`` values are the QP's) and, per knot ``j`` up to
        ``clearance_horizon_s`` and body point ``k``, the row ``dZ_j + a_k dp_j + b_k dr_j + e_j >= clearance_m - z_k +
        G_kj`` (:meth:`_with_clearance` sets ``a_k``, ``b_k`` and the bound), a slack ``e_j`` per knot of weight
        ``clearance_weight`` per m^2; and its OSQP."""
        import osqp

        N, n, m = self._n_cl, self._n, self._m  # N: the knots within clearance_horizon_s
        npts = len(self._cl_points)
        n_cl, m_cl = n + N, m + N * npts
        base = self._A.tocoo()  # in CSC storage order: entry e is _A_data[e]
        rows, cols = [base.row], [base.col]
        r = np.arange(N * npts) + m  # the clearance rows, knot-major
        j = np.repeat(np.arange(N), npts)
        for c in (7 * j + 6, 7 * j + 4, 7 * j + 5, n + j):  # dZ_j, dp_j, dr_j, e_j
            rows.append(r)
            cols.append(c)
        rows_all, cols_all = np.concatenate(rows), np.concatenate(cols)
        ids = np.arange(1, rows_all.size + 1, dtype=float)
        A = sp.csc_matrix((ids, (rows_all, cols_all)), shape=(m_cl, n_cl))
        A.sort_indices()
        pos = np.empty(rows_all.size, dtype=int)
        pos[A.data.astype(int) - 1] = np.arange(rows_all.size)  # entry id -> its place in A.data
        nb, nr = base.nnz, N * npts
        A_data = np.zeros(A.nnz)
        A_data[pos[nb : nb + nr]] = 1.0  # dZ
        A_data[pos[nb + 3 * nr :]] = 1.0  # the slack
        A.data = A_data.copy()
        P0 = self._P
        P = sp.csc_matrix((np.r_[self._P_data, np.full(N, 2.0 * self.clearance_weight)],
                           np.r_[P0.indices, n + np.arange(N)], np.r_[P0.indptr, P0.indptr[-1] + np.arange(1, N + 1)]),
                          shape=(n_cl, n_cl))
        l, u, q = np.full(m_cl, -np.inf), np.full(m_cl, np.inf), np.zeros(n_cl)
        solver = osqp.OSQP()
        solver.setup(P=P, q=q, A=A, l=l, u=u, verbose=False, warm_starting=True, max_iter=self.max_iter, eps_abs=1e-5,
                     eps_rel=1e-5, polish=False)
        return SimpleNamespace(
            _solver=solver, _A=A, _A_data=A_data, _P=P, _P_data=P.data, _q=q, _l=l, _u=u, _m=m_cl, _n=n_cl,
            _cap_set=self.max_iter, _after_backup=False, _last_xy=None, pos_A=pos[:nb],
            pos_a=pos[nb + nr : nb + 2 * nr].reshape(N, npts), pos_b=pos[nb + 2 * nr : nb + 3 * nr].reshape(N, npts),
            n_P=self._P_data.size, P_set=self._P_data.copy(),
        )

    def clearance(self, m: _Measured, preview: np.ndarray, V: float, x: np.ndarray | None = None
                  ) -> dict[str, np.ndarray]:
        """The body points' (:func:`clearance_points_body`) clearance over the horizon from the preview, as the
        clearance rows see it. For point ``k`` (level frame, from the body origin: ``x_k``, ``y_k``, height ``z_k``)
        the ground under it at knot ``j`` is ``G_kj``: each wheel's preview, read at the point's distance ahead of
        that wheel plus ``V t_j`` and put on the wheel's ground (its centre's height less the tyre's envelope there),
        the rear wheels' where their preview reaches, else the front wheels', interpolated across the two tracks at
        ``y_k``. Returned: ``z`` (P,), ``a``, ``b`` (P,) (dz_k / dpitch, / droll), ``G`` (P, N_c + 1; column 0
        now, then the knots up to ``clearance_horizon_s``) and with a plan ``x`` ``planned`` (P, N_c + 1):
        ``z_k + dZ_j + a_k dp_j + b_k dr_j - G_kj``."""
        pts, d = self._cl_points, self.preview_distances_m
        cp, sp_, cr, sr = m.cp, m.sp, m.cr, m.sr

        def level(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            return (cp * b[:, 0] + sp_ * sr * b[:, 1] + sp_ * cr * b[:, 2], cr * b[:, 1] - sr * b[:, 2],
                    -sp_ * b[:, 0] + cp * sr * b[:, 1] + cp * cr * b[:, 2])

        xk, yk, zk = level(pts)
        xw, yw, zw = level(m.w)
        s = np.r_[0.0, V * self._t[: self._n_cl]]
        ahead = xk[None, :, None] - xw[:, None, None] + s[None, None, :]  # (4, P, N + 1)
        ground = np.empty_like(ahead)
        for i in range(4):
            e0 = float((np.interp(self._env_u, d, preview[i]) + self._env_dz).max())  # the tyre centre's height
            ground[i] = zw[i] - e0 + np.interp(ahead[i], d, preview[i])
        rear = (ahead[2] <= d[-1]) & (ahead[3] <= d[-1])  # legs rf, lf, lr, rr: left lf / lr, right rf / rr
        g_l, g_r = np.where(rear, ground[2], ground[1]), np.where(rear, ground[3], ground[0])
        y_l, y_r = np.where(rear, yw[2], yw[1]), np.where(rear, yw[3], yw[0])
        G = g_r + (yk[:, None] - y_r) / (y_l - y_r) * (g_l - g_r)
        a = -cp * pts[:, 0] - sp_ * sr * pts[:, 1] - sp_ * cr * pts[:, 2]
        b = cp * cr * pts[:, 1] - cp * sr * pts[:, 2]
        out = {"z": zk, "a": a, "b": b, "G": G}
        if x is not None:
            k = np.asarray(x[: 7 * self._n_cl]).reshape(self._n_cl, 7)
            dp, dr, dZ = np.r_[0.0, k[:, 4]], np.r_[0.0, k[:, 5]], np.r_[0.0, k[:, 6]]
            out["planned"] = zk[:, None] + dZ[None, :] + a[:, None] * dp[None, :] + b[:, None] * dr[None, :] - G
        return out

    def _with_clearance(self, m: _Measured, preview: np.ndarray, V: float, x: np.ndarray) -> np.ndarray:
        """The plan ``x`` if its clearance (:meth:`clearance`, now and at the knots up to ``clearance_horizon_s``)
        stays ``clearance_trigger_m`` clear of ``clearance_m``: the step's QP is then the one without the rows, as
        if there were none. Otherwise the step's QP with the clearance rows (:meth:`_build_clearance_qp`,
        warm-started from ``x``), counted (:attr:`MPCController.clearance_count`), and its solution; ``x`` if that
        goes unsolved."""
        c = self.clearance(m, preview, V, x)
        least = float(c["planned"].min())
        self.clearance_predicted_m = least
        if not least < self.clearance_m + self.clearance_trigger_m:
            return x
        if self._cl is None:
            self._cl = self._build_clearance_qp()
        cl, N, n = self._cl, self._n_cl, self._n
        cl._A_data[cl.pos_A] = self._A_data
        cl._A_data[cl.pos_a] = np.broadcast_to(c["a"], (N, len(c["a"])))
        cl._A_data[cl.pos_b] = np.broadcast_to(c["b"], (N, len(c["b"])))
        if not np.array_equal(cl.P_set, self._P_data):  # the first knot's weights changed (anticipation)
            cl._P_data[: cl.n_P] = self._P_data
            cl._solver.update(Px=cl._P_data)
            cl.P_set = self._P_data.copy()
        cl._q[:n] = self._q
        cl._l[: self._m], cl._u[: self._m] = self._l, self._u
        cl._l[self._m :] = (self.clearance_m - c["z"][None, :] + c["G"][:, 1:].T).ravel()
        x0, y0 = self._last_xy  # this step's solution without the rows (OSQP's or the backup's)
        cl._solver.warm_start(x=np.r_[x0, np.zeros(cl._n - n)], y=np.r_[y0, np.zeros(cl._m - self._m)])
        self.clearance_count += 1
        x_cl = self._solve(cl)
        return x if x_cl is None else x_cl

    def demand(self, rise: np.ndarray, k: np.ndarray) -> dict[str, float]:
        """The ground's demand on the legs over the horizon, in units of their speed limit: for each wheel and knot,
        the height a leg must take to keep the body level over the time to that knot, against the leg's limit
        ``k_i v_max``, at its largest. ``"legs"``: each wheel's rise ``rise`` (4, N) less the four wheels' mean (a
        common rise is the body's heave, which costs no leg); ``"pitch"`` and ``"roll"``: only its front-rear and
        left-right parts (the rise projected on the legs' pitch and roll patterns). Above 1 the legs cannot follow
        that part of the ground ahead at full speed from now."""
        per_time = self._t[None, :] * (k * self.speed_limit_m_s)[:, None]
        out = {"legs": float(np.max(np.abs(rise - rise.mean(axis=0, keepdims=True)) / per_time))}
        for axis, sign in (("pitch", LEG_SIGN_X), ("roll", LEG_SIGN_Y)):
            part = sign[:, None] * (sign[:, None] * rise).mean(axis=0, keepdims=True)
            out[axis] = float(np.max(np.abs(part) / per_time))
        return out

    def _filtered_preview(self, preview: np.ndarray, moved_m: float) -> np.ndarray:
        """The preview blended with the last estimate carried along the track (``preview_filter`` = the new
        sample's weight; 1 = no filter). The wheels moved ``moved_m`` since: the old profile, re-read at
        ``d + moved`` and referred to the ground under the wheels now, is where the same ground was seen before;
        samples beyond the old profile's reach are taken as they come."""
        a = self.preview_filter
        if a >= 1.0 or self._preview_est is None:
            self._preview_est = preview
            return preview
        d = self.preview_distances_m
        shifted = np.empty_like(preview)
        for i in range(4):
            old = self._preview_est[i]
            shifted[i] = np.interp(d + moved_m, d, old) - np.interp(moved_m, d, old)
        seen = (d + moved_m) <= d[-1]
        est = np.where(seen[None, :], (1.0 - a) * shifted + a * preview, preview)
        self._preview_est = est
        return est

    def _envelope_rise(
        self, preview: np.ndarray, ahead_m: np.ndarray, with_slope: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(4, N) rise (m) of each tyre sphere's centre from where the wheel is to ``ahead_m`` along its track, and
        with ``with_slope`` its slope d(rise)/ds there (central difference over +-2 cm; else None)."""
        d = self.preview_distances_m
        s = np.r_[0.0, ahead_m]
        if with_slope:
            s = np.r_[s, ahead_m - 0.02, ahead_m + 0.02]
        pts = s[:, None] + self._env_u[None, :]  # (M, 9)
        out = np.empty((4, len(s)))
        for i in range(4):
            h = np.interp(pts, d, preview[i])
            out[i] = (h + self._env_dz).max(axis=1)
        n = len(ahead_m)
        rise = out[:, 1 : n + 1] - out[:, :1]
        slope = (out[:, 2 * n + 1 :] - out[:, n + 1 : 2 * n + 1]) / 0.04 if with_slope else None
        return rise, slope

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        """Cylinder speed commands for one observation: the QP linearised about the measured state and the preview
        ahead, solved, and its first move shared with ``exact``'s load-balancing twist (module docstring)."""
        self._check_preview_in(obs)
        self._clock_s += self.dt_s
        m = self._measure(obs)
        V_now, V = self._forward_speed(obs)
        preview = self._filtered_preview(obs[self._preview_slice].reshape(4, -1).astype(float), V_now * self.dt_s)
        rise, slope = self._envelope_rise(preview, V * self._t, with_slope=self.contact_shift)  # (4, N) each
        self._update_contact_coefficients(m, slope)
        self._update_bounds(m, rise)
        w0r = self._update_first_knot_weights(rise, m.k)
        self._update_linear_cost(m, w0r)
        x = self._solve()
        if self.clearance_m is not None and x is not None:  # the plan again, with the clearance rows, if it comes near
            x = self._with_clearance(m, preview, V, x)
        dz_first = self._first_move(x, m.pz)
        if dz_first is None:  # no plan yet
            return self._exact.compute_speeds(obs)
        return self._allocate(obs, m, dz_first)

    def _check_preview_in(self, obs: np.ndarray) -> None:
        """Raise ValueError if ``obs`` lacks the terrain preview block."""
        if obs.shape[0] < self._preview_slice.stop:
            raise ValueError(
                f"mpc needs the terrain preview in its observation ({self._preview_slice.stop} values: build the env "
                f"with {self.env_requirements()}); got {obs.shape[0]}"
            )

    def _measure(self, obs: np.ndarray) -> _Measured:
        """The measured state and the model's partials at it (the wheel-centre heights' ``a``, ``b``, ``cz``)."""
        roll, pitch = float(obs[self._s_roll]), float(obs[self._s_pitch])
        g = self.robot.geometry
        L = np.clip(obs[self._s_len], self.length_min_m, self.length_max_m)
        theta = obs[self._s_arm]
        _, pz = kinematics.leg_position(L, g, check=False)
        k = kinematics.dpz_dlength(L, g)
        w = kinematics.wheel_centres_body(L, theta, g, check=False)
        cp, sp_, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
        a = -cp * w[:, 0] - sp_ * sr * w[:, 1] - sp_ * cr * w[:, 2]  # dh/dpitch
        b = cp * cr * w[:, 1] - cp * sr * w[:, 2]  # dh/droll
        cz = cp * cr  # -dh/dP_z
        return _Measured(roll, pitch, L, pz, k, w, cp, sp_, cr, sr, a, b, cz)

    def _forward_speed(self, obs: np.ndarray) -> tuple[float, float]:
        """The measured forward speed (>= 0) and its low-passed estimate (``speed_filter_s``; updated here)."""
        V_now = max(float(obs[self._s_speed]), 0.0)
        if self._speed_est is None or self.speed_filter_s <= 0:
            self._speed_est = V_now
        else:  # the body's speed swings as it pitches and the legs swing; the wheels advance at its mean
            self._speed_est += (V_now - self._speed_est) * min(1.0, self.dt_s / self.speed_filter_s)
        return V_now, self._speed_est

    def _update_contact_coefficients(self, m: _Measured, slope: np.ndarray | None) -> None:
        """The contact rows' coefficients in ``_A_data``: ``cz``, ``a``, ``b``, and with ``slope`` (the envelope's,
        (4, N); None without ``contact_shift``) the contact's move along the track."""
        data = self._A_data
        if slope is not None:
            # the contact moves along the track as the leg swings (dw_x = s_i tan(phi) dP_z, eq. 4) and the body
            # pitches (d x_world / d pitch): on a slope that changes the ground height under the wheel. The
            # linearisation along the track holds on slopes, not at a curb's edge, where the envelope turns through
            # tens of degrees within a tyre's move (clipped: shift_slope_max_deg)
            slope = np.clip(slope, -self.shift_slope_max, self.shift_slope_max)
            phi = kinematics.link_angle(m.L, self.robot.geometry, check=False)
            e = m.cp * LEG_SIGN_X * np.tan(phi) - m.sp * m.cr  # d x_world / d P_z
            f = -m.sp * m.w[:, 0] + m.cp * m.sr * m.w[:, 1] + m.cp * m.cr * m.w[:, 2]  # d x_world / d pitch
            data[self._pos_cz] = -m.cz - (slope * e[:, None]).T
            data[self._pos_a] = m.a[None, :] - (slope * f[:, None]).T
        else:
            data[self._pos_cz] = -m.cz
            data[self._pos_a] = np.broadcast_to(m.a, (self._N, 4))
        data[self._pos_b] = np.broadcast_to(m.b, (self._N, 4))

    def _update_bounds(self, m: _Measured, rise: np.ndarray) -> None:
        """The bounds ``_l``, ``_u``: the contact rows at the ground's ``rise`` (4, N), the legs' speed per interval,
        the stroke left from the measured P_z (with ``stroke_margin_m``), and the max rows at the tilt now."""
        N = self._N
        l, u = self._l, self._u
        l[: self._n_contact] = u[: self._n_contact] = rise.T.ravel()
        step = (m.k * self.speed_limit_m_s)[None, :] * self._dt_k[:, None]  # (N, 4) P_z per interval
        l[self._row_speed], u[self._row_speed] = -step.ravel(), step.ravel()
        lo = np.minimum(self._pz_lo + self.stroke_margin_m - m.pz, 0.0)
        hi = np.maximum(self._pz_hi - self.stroke_margin_m - m.pz, 0.0)
        l[self._row_stroke], u[self._row_stroke] = np.tile(lo, N), np.tile(hi, N)
        pitch, roll = m.pitch, m.roll
        # rows are, per knot: (p, -), (p, +), (r, -), (r, +)
        lmax = np.column_stack([np.full(N, -np.inf), np.full(N, -pitch), np.full(N, -np.inf), np.full(N, -roll)])
        umax = np.column_stack([np.full(N, -pitch), np.full(N, np.inf), np.full(N, -roll), np.full(N, np.inf)])
        l[self._row_max], u[self._row_max] = lmax.ravel(), umax.ravel()

    def _update_first_knot_weights(self, rise: np.ndarray, k: np.ndarray) -> float:
        """The first knot's pitch and roll weights: ``track_weight``, or ``anticipate_weight`` on an axis whose
        :meth:`demand` reaches ``anticipate_demand`` (counted); the pitch's goes to ``_w[0]``, both to OSQP's P when
        they change. Returns the roll's."""
        w0 = w0r = self.track_weight  # the first knot's pitch and roll weights
        if self.anticipate_demand is not None:  # the plan's anticipation before the tilt now where legs fall short
            d, lim = self.demand(rise, k), self.anticipate_demand
            hit_p, hit_r = ((d["pitch"] >= lim, d["roll"] >= lim) if self.anticipate_per_axis
                            else (d["legs"] >= lim,) * 2)
            w0 = self.anticipate_weight if hit_p else w0
            w0r = self.anticipate_weight if hit_r else w0r
            self.anticipate_count += int(hit_p or hit_r)
        self._w[0] = w0
        if (w0, w0r) != self._track_set:
            self._P_data[self._pos_track] = 2.0 * np.array([w0, w0r * self.roll_weight])
            self._solver.update(Px=self._P_data)
            self._track_set = (w0, w0r)
        return w0r

    def _update_linear_cost(self, m: _Measured, w0r: float) -> None:
        """The linear cost ``_q``: the knots' tilt weights (the first knot's roll weight ``w0r``) at the tilt now, and
        the last knot's pull to mid-stroke from the measured P_z."""
        N, q, idx = self._N, self._q, self._idx
        pitch, roll = m.pitch, m.roll
        for j in range(N):
            q[idx(j, 4)] = 2.0 * self._w[j] * pitch
            q[idx(j, 5)] = 2.0 * (self._w[j] if j else w0r) * roll * self.roll_weight
        stroke_pz = self._pz_hi - self._pz_lo
        mid = 0.5 * (self._pz_lo + self._pz_hi)
        for i in range(4):
            q[idx(N - 1, i)] = 2.0 * self.centre_weight * (m.pz[i] - mid) / stroke_pz**2

    def _solve(self, cl: SimpleNamespace | None = None) -> np.ndarray | None:
        """This step's QP given to OSQP (capped at ``max_iter``, ``retry_iter`` on the step after a backup) and, if
        OSQP leaves it unsolved, to the backup solver. The finite solution, or None. ``cl``: the workspace of the QP
        with the clearance rows (:meth:`_with_clearance`), else the QP without them (``self``)."""
        ws: Any = self if cl is None else cl
        ws._solver.update(q=ws._q, l=ws._l, u=ws._u, Ax=ws._A_data)
        cap = self.retry_iter if ws._after_backup else self.max_iter
        if cap != ws._cap_set:
            ws._solver.update_settings(max_iter=cap)
            ws._cap_set = cap
        res = ws._solver.solve(raise_error=False)
        status = getattr(res.info, "status_val", None)
        solved = status in (1, 2) if status is not None else str(res.info.status).startswith("solved")
        x = res.x if solved and res.x is not None and np.all(np.isfinite(res.x)) else None
        if x is not None:
            ws._last_xy = (np.array(x), np.array(res.y))
        ws._after_backup = False
        if x is None and self.backup_solver == "clarabel":
            x = self._solve_clarabel() if cl is None else self._solve_clarabel(cl)  # finite or None; it keeps its
            # own solution for the warm start
            ws._after_backup = x is not None
        return x

    def _first_move(self, x: np.ndarray | None, pz: np.ndarray) -> np.ndarray | None:
        """The P_z move (4,) for this period: the solution ``x``'s first knot (kept as the last feasible plan), or
        without one the last plan's move at this time (counted as a fall-back). None with no plan yet."""
        N = self._N
        if x is not None:
            self.solve_count += 1
            dz = x[: 7 * N].reshape(N, 7)[:, :4]
            self._plan_t_s = self._clock_s - self.dt_s + np.r_[0.0, self._t]
            self._plan_pz = pz[None, :] + np.r_[np.zeros((1, 4)), dz]
            return dz[0]
        self.fallback_count += 1
        if self._plan_t_s is None:
            return None
        t_next = self._clock_s  # the end of this period
        target = np.array([np.interp(t_next, self._plan_t_s, self._plan_pz[:, i]) for i in range(4)])
        return target - pz

    def _allocate(self, obs: np.ndarray, m: _Measured, dz_first: np.ndarray) -> np.ndarray:
        """The twist that balances the loads (exact's), then exact's priority allocation of it and ``dz_first``
        within the speed box and the stroke."""
        twist = self._exact.balancing_twist_m_s(obs[self._s_force], m.k, float(obs[self._s_air].max()))
        v = self.speed_limit_m_s
        lo_s = np.minimum(np.maximum((self.length_min_m - m.L) / self.dt_s, -v), 0.0)
        hi_s = np.maximum(np.minimum((self.length_max_m - m.L) / self.dt_s, v), 0.0)
        return allocate_speeds(dz_first, m.k, self.dt_s, lo_s, hi_s, twist * m.k)
