"""The controller protocol: anything that answers an SB3-style ``predict`` on the robot's observation.

PID, the paper's NSGA-II leveling, the paper's full pose-control system and the exact inverse all subclass
:class:`Controller`, so one evaluation loop scores them and a trained SB3 policy alike.

A controller sees only what a deployed one would: the observation vector (read by name through
``robot.layout``) and the :class:`~wheelleg_env.robot.RobotSpec` (geometry, speed limit, control period,
virtual-leg and CoM-height limits). The control period is the injected clock: no controller reads the wall
clock to integrate, only to *measure* its own solve time (:attr:`Controller.solve_times_s`).

Controllers never import the env (ARCHITECTURE.md): they sit on ``wheelleg_env.geometry``, ``kinematics``,
``sensors`` and ``robot`` only.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import inspect
import time
from typing import Any, ClassVar

import numpy as np

from wheelleg.baselines.actuator import COMPENSATION_PARAMS
from wheelleg_env.robot import RobotSpec

#: Controllers :func:`make_controller` knows, in the order the evaluation reports them.
CONTROLLER_NAMES: tuple[str, ...] = ("pid", "nsga2", "paper", "exact", "mpc")

#: name -> "module:Class", imported on demand so that ``import baselines`` stays light (no pymoo import).
_REGISTRY: dict[str, str] = {
    "pid": "wheelleg.baselines.pid:PIDController",
    "nsga2": "wheelleg.baselines.nsga2:NSGA2Controller",
    "paper": "wheelleg.baselines.paper:PaperController",
    "exact": "wheelleg.baselines.exact:ExactController",
    "mpc": "wheelleg.baselines.mpc:MPCController",
}

#: Legs' diagonal pattern (rf, lf, lr, rr): +1 on the rf-lr diagonal, -1 on the lf-rr one. A leg extension in
#: this pattern is the *twist* of the four-leg support: it moves no rigid-body degree of freedom of a
#: symmetric stance (orthogonal to heave, pitch and roll) and only shifts load between the diagonals.
DIAGONAL_SIGN: np.ndarray = np.array([1.0, -1.0, 1.0, -1.0])

#: Diagonal load stiffness of the simulated stance: N of diagonal load difference per m of P_z twist
#: ``sum_i DIAGONAL_SIGN_i * dP_z_i``. Measured on WheelLeg-InSitu-v0 standing level: a commanded twist of
#: 0.24 mm of cylinder length (0.88 mm of P_z) moved about 970 N between the diagonals within one period (the
#: cylinder servo is the compliance; the ground is rigid). A real tyre is softer; an overestimate only slows
#: the load balancing down.
TWIST_STIFFNESS_N_M: float = 1.1e6


def controller_class(name: str) -> type["Controller"]:
    """The class registered under ``name``, or a ValueError listing the allowed names."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown controller {name!r}; allowed: {list(CONTROLLER_NAMES)}")
    module_name, _, class_name = _REGISTRY[name].partition(":")
    return getattr(importlib.import_module(module_name), class_name)


#: Largest magnitude a numeric controller parameter may take unless its class declares a range
#: (:attr:`Controller.PARAM_RANGES`): past it a value is a typo (``1e300``), not a setting.
PARAM_MAGNITUDE_MAX: float = 1e6
#: Longest text a string parameter may hold (the names of backends and modes are a few characters).
PARAM_TEXT_MAX: int = 64


#: The parameter every scripted controller takes besides its own: where its attitude comes from
#: (:mod:`wheelleg.baselines.attitude`).
ATTITUDE_PARAM = "attitude_source"
#: Every parameter that all scripted controllers take (their attitude, their cylinders' compensation).
COMMON_PARAMS: tuple[str, ...] = (ATTITUDE_PARAM, *COMPENSATION_PARAMS)


def param_fields(name: str) -> dict[str, tuple[Any, str]]:
    """The keyword parameters of controller ``name``: parameter -> (default, annotation as written); the last are
    those every controller takes: :data:`ATTITUDE_PARAM` and the cylinders' compensation
    (:data:`wheelleg.baselines.actuator.COMPENSATION_PARAMS`)."""
    cls = controller_class(name)
    params_class = getattr(cls, "Params", None)  # a controller whose parameters are one frozen dataclass
    if params_class is not None:
        own = {f.name: (f.default if f.default is not dataclasses.MISSING else None, str(f.type))
               for f in dataclasses.fields(params_class)}
    else:
        own = {
            p.name: (p.default, str(p.annotation))
            for p in inspect.signature(cls.__init__).parameters.values()
            if p.name not in ("self", "robot") and p.kind is inspect.Parameter.KEYWORD_ONLY
        }
    return {**own, ATTITUDE_PARAM: ("imu", "AttitudeSource"), **{k: (0.0, "float") for k in COMPENSATION_PARAMS}}


def _kind_of(annotation: str, default: Any) -> tuple[str, bool]:
    """(kind, may be None) of a parameter from its annotation: ``bool``, ``int``, ``float``, ``str``,
    ``tuple`` (a sequence of numbers) or ``dict``."""
    text = annotation.replace(" ", "")
    optional = "None" in text.split("|") or default is None
    for kind, marks in (("tuple", ("tuple[",)), ("dict", ("dict[", "Mapping")), ("bool", ("bool",)),
                        ("int", ("int",)), ("float", ("float",))):
        if any(text.startswith(m) or f"|{m}" in text for m in marks):
            return kind, optional
    return ("str" if isinstance(default, str) or "Literal" in text or text[:1].isupper() else "any"), optional


def _check_value(controller: str, key: str, value: Any, kind: str, optional: bool,
                 bounds: tuple[float, float] | None) -> Any:
    """``value`` of parameter ``key`` checked against its kind and range; ValueError names both."""
    lo, hi = bounds if bounds is not None else (-PARAM_MAGNITUDE_MAX, PARAM_MAGNITUDE_MAX)
    where = f"controller {controller!r} parameter {key}"
    shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
    if value is None:
        if optional:
            return None
        raise ValueError(f"{where} may not be None; it takes {kind_text(kind, lo, hi)}")
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where} = {shown}: takes True or False")
    elif kind in ("int", "float"):
        if not number or (kind == "int" and not isinstance(value, (int, np.integer))):
            raise ValueError(f"{where} = {shown}: takes {kind_text(kind, lo, hi, optional)}")
        if not (np.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{where} = {shown}: out of range; takes {kind_text(kind, lo, hi, optional)}")
    elif kind == "str":
        if not isinstance(value, str) or len(value) > PARAM_TEXT_MAX:
            raise ValueError(f"{where} = {shown}: takes a name (text of at most {PARAM_TEXT_MAX} characters)")
    elif kind == "tuple":
        arr = np.asarray(value, dtype=object).ravel() if isinstance(value, (list, tuple)) else None
        if arr is None or arr.size > 1000 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and lo <= v <= hi
                for v in arr):
            raise ValueError(f"{where} = {shown}: takes a list of at most 1000 finite numbers in [{lo:g}, {hi:g}]")
        value = tuple(float(v) for v in arr)
    elif kind == "dict":
        if not isinstance(value, dict):
            raise ValueError(f"{where} = {shown}: takes a dict of parameters")
    return value


def kind_text(kind: str, lo: float, hi: float, optional: bool = False) -> str:
    """A parameter's kind and range in words (``an integer in [1, 1e+06]``)."""
    text = {"int": "an integer", "float": "a number"}.get(kind, kind)
    return f"{text} in [{lo:g}, {hi:g}]" + (" or None" if optional else "")


def check_params(name: str, params: dict[str, Any]) -> dict[str, Any]:
    """``params`` of controller ``name`` checked at the door: each a known parameter, of its kind (from the
    annotation) and within its range (the class's :attr:`Controller.PARAM_RANGES`, else a magnitude of at most
    :data:`PARAM_MAGNITUDE_MAX`). A controller whose parameters are one dataclass (``Params``) also has that
    dataclass's own checks run. Returns the checked values; ValueError names the parameter and what it takes."""
    cls = controller_class(name)
    fields = param_fields(name)
    unknown = sorted(set(params) - set(fields))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for controller {name!r}; allowed: {list(fields)}")
    ranges = {**COMPENSATION_PARAMS, **getattr(cls, "PARAM_RANGES", {})}
    out = {}
    if ATTITUDE_PARAM in params:
        from wheelleg.baselines.attitude import check_source

        try:
            check_source(params[ATTITUDE_PARAM])
        except ValueError as exc:
            raise ValueError(f"controller {name!r} parameter {exc}") from None
    for key, value in params.items():
        default, annotation = fields[key]
        kind, optional = _kind_of(annotation, default)
        out[key] = _check_value(name, key, value, kind, optional, ranges.get(key))
    params_class = getattr(cls, "Params", None)
    if params_class is not None:
        try:
            params_class(**{k: v for k, v in out.items() if k not in COMMON_PARAMS})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"controller {name!r}: {exc}") from None
    return out


def make_controller(name: str, robot: RobotSpec | None = None, **params: Any) -> "Controller":
    """Build the controller ``name`` (one of :data:`CONTROLLER_NAMES`) for ``robot`` with keyword ``params``.

    ``robot`` defaults to the paper's robot (:class:`RobotSpec()`); pass ``env.unwrapped.robot`` to match an
    env built with other limits. Unknown names or parameters, and values of the wrong kind or out of range
    (:func:`check_params`), raise ValueError naming what is allowed.
    """
    cls = controller_class(name)
    checked = check_params(name, params)
    source = checked.pop(ATTITUDE_PARAM, "imu")
    deadband, backlash = checked.pop("deadband_m_s", 0.0), checked.pop("backlash_m", 0.0)
    robot = robot if robot is not None else RobotSpec()
    ctrl = cls(robot, **checked)
    if source != "imu":
        from wheelleg.baselines.attitude import AttitudeEstimate

        ctrl.attitude = AttitudeEstimate(source, robot)
    if deadband > 0.0 or backlash > 0.0:
        from wheelleg.baselines.actuator import ActuatorCompensation

        ctrl.compensation = ActuatorCompensation(deadband, backlash, robot.cylinder_speed_limit_m_s,
                                                 robot.control_period_s)
    return ctrl


def percentile_stats(times_s: list[float] | np.ndarray) -> dict[str, float]:
    """p50 / p95 / max / mean (s) and the count of a list of solve times; NaN when empty."""
    t = np.asarray(times_s, dtype=float)
    if t.size == 0:
        nan = float("nan")
        return {"p50_s": nan, "p95_s": nan, "max_s": nan, "mean_s": nan, "n": 0}
    return {
        "p50_s": float(np.percentile(t, 50)),
        "p95_s": float(np.percentile(t, 95)),
        "max_s": float(t.max()),
        "mean_s": float(t.mean()),
        "n": int(t.size),
    }


class Controller:
    """Base class: an SB3-style predictor of the four cylinder speed commands.

    Subclasses implement :meth:`compute_speeds` (one observation -> cylinder speeds in m/s) and, if they keep
    state, :meth:`reset`. The base class handles batching, episode starts, the stroke-end clamp, saturation at
    the speed limit, normalisation to the action space and the solve-time record.

    Batched observations ``(n, obs_size)`` are served by ``n`` independent copies of the controller (one per
    row, made on first use), so integrators and populations never leak between environments;
    ``episode_start[i]`` resets copy ``i``. All copies append to the same :attr:`solve_times_s`.
    """

    #: Registry name.
    name: ClassVar[str] = ""
    #: Where the attitude the controller reads comes from (:class:`wheelleg.baselines.attitude.AttitudeEstimate`;
    #: None: the sensor's, as the observation has it). Reset with the controller.
    attitude: Any = None
    #: The cylinders' deadband and backlash compensation (:class:`wheelleg.baselines.actuator.ActuatorCompensation`;
    #: None: the commands go out as computed). Reset with the controller.
    compensation: Any = None
    #: Parameter -> (lowest, highest) allowed value, for the numeric keyword parameters whose range is narrower
    #: or wider than the default magnitude check (:func:`check_params`).
    PARAM_RANGES: ClassVar[dict[str, tuple[float, float]]] = {}

    def __init__(self, robot: RobotSpec | None = None) -> None:
        self.robot: RobotSpec = robot if robot is not None else RobotSpec()
        g = self.robot.geometry
        self.dt_s: float = float(self.robot.control_period_s)
        self.speed_limit_m_s: float = float(self.robot.cylinder_speed_limit_m_s)
        self.length_min_m: float = float(g.cylinder_min_m)
        self.length_max_m: float = float(g.cylinder_max_m)
        #: Wall-clock time (s) of every :meth:`compute_speeds` call: the per-step solve time.
        self.solve_times_s: list[float] = []
        self._workers: list[Controller] = []
        self._obs_size = self.robot.layout.size

    # -- to implement ---------------------------------------------------------------------------------------
    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        """Cylinder speed commands (m/s, legs rf, lf, lr, rr) for one observation (float64, 1-D)."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget all internal state (integrators, previous population, timers, the attitude's calibration)."""
        for w in self._workers:
            w.reset()
        self._reset_common()

    def _reset_common(self) -> None:
        """Restart what every controller carries besides its own state: the attitude estimate (its
        calibration) and the cylinders' compensation (where the screws are in their play)."""
        if self.attitude is not None:
            self.attitude.reset()
        if self.compensation is not None:
            self.compensation.reset()

    @classmethod
    def env_requirements(cls, **params: Any) -> dict[str, Any]:
        """Env arguments this controller needs beyond a scenario's (e.g. the terrain preview); none by default."""
        return {}

    def run_stats(self) -> dict[str, int]:
        """Counts of the episode so far that the evaluation adds to its metrics (e.g. solver fall-backs)."""
        return {}

    # -- the predict protocol -------------------------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action(s) for observation(s), like ``stable_baselines3`` ``BasePolicy.predict``.

        ``observation``: ``(obs_size,)`` or ``(n, obs_size)``; ``obs_size`` >= the 30 sensor values (extra
        values such as the terrain preview are ignored). Returns ``(action, state)`` with ``action`` float32 in
        [-1, 1], shape ``(4,)`` or ``(n, 4)``; ``state`` is passed through (the controllers keep their state
        internally). ``deterministic`` is accepted for compatibility: every controller here is deterministic
        given its seed.
        """
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim not in (1, 2) or obs.shape[-1] < self._obs_size:
            raise ValueError(
                f"observation must have shape ({self._obs_size},) or (n, {self._obs_size}) "
                f"(extra trailing values allowed); got {obs.shape}"
            )
        if obs.ndim == 1:
            if episode_start is not None and bool(np.any(episode_start)):
                self.reset()
            return self._act(obs), state
        n = obs.shape[0]
        starts = np.broadcast_to(np.asarray(False if episode_start is None else episode_start, dtype=bool), (n,))
        while len(self._workers) < n:
            self._workers.append(self._spawn())
        actions = np.empty((n, 4), dtype=np.float32)
        for i in range(n):
            worker = self._workers[i]
            if starts[i]:
                worker.reset()
            actions[i] = worker._act(obs[i])
        return actions, state

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """Shorthand for ``predict(observation)[0]``."""
        return self.predict(observation)[0]

    def counterfactual(self, observation: np.ndarray) -> np.ndarray:
        """The action (4,) this controller would give for one ``observation`` now, without advancing its state
        (integrators, filters): a copy of the controller answers it. An imitation label for an observation the
        rollout did not visit (``wheelleg.train.imitation``). Its solve time is not recorded."""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim != 1 or obs.shape[0] < self._obs_size:
            raise ValueError(f"observation must have shape ({self._obs_size},) (extra trailing values allowed); "
                             f"got {obs.shape}")
        twin = copy.deepcopy(self, memo={id(self.robot): self.robot, id(self.solve_times_s): [],
                                         id(self._workers): []})
        return twin._act(obs)

    # -- measurement ----------------------------------------------------------------------------------------
    def solve_time_stats(self) -> dict[str, float]:
        """p50 / p95 / max / mean of :attr:`solve_times_s` (s)."""
        return percentile_stats(self.solve_times_s)

    def clear_solve_times(self) -> None:
        """Empty :attr:`solve_times_s` (shared with the batch copies)."""
        self.solve_times_s.clear()

    # -- helpers for subclasses -----------------------------------------------------------------------------
    def clamp_speeds(self, speed_m_s: np.ndarray, length_m: np.ndarray) -> np.ndarray:
        """Saturate at the speed limit and never push a cylinder past a stroke end.

        A cylinder may move at most to its stroke end within the next control period; a command outward from
        a cylinder already at or beyond its end becomes zero (the clamp never *causes* motion).
        """
        v = self.speed_limit_m_s
        up = np.maximum(0.0, (self.length_max_m - length_m) / self.dt_s)
        down = np.minimum(0.0, (self.length_min_m - length_m) / self.dt_s)
        return np.clip(np.clip(speed_m_s, down, up), -v, v)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """A subclass's own :meth:`reset` also restarts the attitude estimate and the compensation
        (:meth:`_reset_common`)."""
        super().__init_subclass__(**kwargs)
        own = cls.__dict__.get("reset")
        if own is not None and not getattr(own, "_resets_attitude", False):
            def reset(self: "Controller") -> None:
                own(self)
                self._reset_common()

            reset.__doc__, reset.__name__, reset.__qualname__ = own.__doc__, own.__name__, own.__qualname__
            reset._resets_attitude = True  # type: ignore[attr-defined]
            cls.reset = reset  # type: ignore[method-assign]

    def _act(self, obs: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        if self.attitude is not None:
            obs = self.attitude(obs)
        speeds = self.compute_speeds(obs)
        self.solve_times_s.append(time.perf_counter() - t0)
        length = self.robot.layout.get(obs, "cylinder_length")
        speeds = self.clamp_speeds(np.asarray(speeds, dtype=float), length)
        if self.compensation is not None:
            speeds = self.compensation(speeds)
        return self.robot.speeds_to_action(speeds).astype(np.float32)

    def _spawn(self) -> "Controller":
        workers, self._workers = self._workers, []
        try:
            clone = copy.deepcopy(self)
        finally:
            self._workers = workers
        clone.solve_times_s = self.solve_times_s
        clone.reset()
        return clone
