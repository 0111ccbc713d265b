"""The robot as built: one model of every non-ideality, with its nominal value, its randomisation range and its
source.

The benchmark's ideal robot has perfect cylinders, a perfect attitude sensor and rigid ground. The paper's
prototype has none of these: stepper-driven ball-screw cylinders with play, a start speed and a speed that droops
under load, an attitude sensor with a bias it cannot see, and soil the wheels sink into. :class:`Realism` holds
each of those as a :class:`Param` (its value, the range it is drawn from when randomised, its unit and its
source), and presets name whole sets of them:

============  ==============================================================================================
``ideal``     every non-ideality off: the envs behave exactly as without a realism model
``prototype`` the paper's prototype as we model it (each value's source says what is datasheet class, paper,
              or an estimate still to be identified from the robot's own logs)
a YAML file   a preset a user writes, or that ``wheelleg sysid`` writes from a robot's CAN logs
============  ==============================================================================================

Each parameter is drawn from a stream of its own (seeded by the episode seed and the parameter's name), so
adding a parameter does not change any other parameter's draw. Every name carries its unit (``_s``, ``_m``,
``_m_s``, ``_n``, ``_rad``, ``_rad_s``, or ``_ratio`` for a dimensionless number).

============================  =======  ====================================================================
parameter                     unit     what
============================  =======  ====================================================================
``cylinder_delay_s``          s        dead time between a speed command and the cylinder's response
``cylinder_lag_s``            s        first-order lag of the cylinder speed (stepper driver's ramp)
``cylinder_backlash_m``       m        play between the screw and the rod: a reversal moves the rod only
                                       once the play is taken up
``cylinder_deadband_m_s``     m/s      commands slower than this do not move the cylinder (start speed)
``cylinder_quantum_m``        m        the rod's set-point moves in steps of this (steps per revolution
                                       and screw lead), and the length feedback reads in steps of it
``cylinder_droop_ratio``      1        share of the speed lost at the force limit (speed falls linearly
                                       with the load the cylinder pushes against)
``cylinder_friction_n``       N        Coulomb friction of the cylinder (tendon friction loss)
``imu_bias_rad``              rad      per-episode bias of the attitude sensor's roll and pitch (each drawn
                                       in [-high, high] when randomised; the nominal value when not)
``imu_noise_rad``             rad      white noise (standard deviation) of roll and pitch, each step
``imu_drift_rad``             rad      stationary standard deviation of a slow drift (Gauss-Markov)
``imu_drift_tau_s``           s        the drift's correlation time
``gyro_noise_rad_s``          rad/s    white noise of the body rates
``sensor_latency_s``          s        age of the observation when the controller reads it
``length_noise_m``            m        white noise of the cylinder length feedback
``force_noise_n``             N        white noise of the wheel load cells
``soil_sinkage_m``            m        static sinkage of a wheel under its share of the robot's weight
                                       (0 = rigid ground)
``soil_damping_ratio``        1        damping of the soil contact, as a ratio of critical
``tyre_friction_ratio``       1        sliding friction coefficient of tyre on ground
``rolling_resistance_ratio``  1        rolling resistance coefficient (loss torque = ratio x load x radius)
``mass_scale_ratio``          1        the body's mass against the nominal (load from empty to overloaded)
``com_offset_m``              m        the body's centre of mass offset, in x and y (each drawn in
                                       [-high, high] when randomised)
============================  =======  ====================================================================
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: The units a parameter's name may end in, and their words (a preset file names each parameter's unit).
UNITS: dict[str, str] = {"_m_s": "m/s", "_rad_s": "rad/s", "_s": "s", "_m": "m", "_n": "N", "_rad": "rad",
                         "_ratio": "1"}
#: Format version of a preset file.
FILE_VERSION = 1
#: The presets by name.
PRESET_NAMES: tuple[str, ...] = ("ideal", "prototype")


def unit_of(name: str) -> str:
    """The unit a parameter's name carries (``cylinder_delay_s`` -> ``s``); ValueError if it carries none."""
    for suffix, unit in UNITS.items():  # longest suffixes first (``_m_s`` before ``_s``)
        if name.endswith(suffix):
            return unit
    raise ValueError(f"parameter {name!r} carries no unit in its name; allowed endings: {', '.join(UNITS)}")


@dataclass(frozen=True)
class Param:
    """One non-ideality: its nominal ``value``, the range [``low``, ``high``] it is drawn from when randomised,
    and its ``source`` (datasheet class, paper, or an estimate still to be identified)."""

    value: float
    low: float
    high: float
    source: str

    def __post_init__(self) -> None:
        for k in ("value", "low", "high"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{k} must be a finite number; got {v!r}")
            object.__setattr__(self, k, float(v))
        if not self.low <= self.value <= self.high:
            raise ValueError(f"value {self.value:g} must lie in its range [{self.low:g}, {self.high:g}]")

    @classmethod
    def fixed(cls, value: float, source: str) -> "Param":
        """A parameter that is not randomised (its range is its value)."""
        return cls(value, value, value, source)


#: Each parameter's physically plausible bounds: a preset outside them is refused (a typo, or a unit mistake).
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "cylinder_delay_s": (0.0, 0.2),
    "cylinder_lag_s": (0.0, 0.5),
    "cylinder_backlash_m": (0.0, 0.005),
    "cylinder_deadband_m_s": (0.0, 0.01),
    "cylinder_quantum_m": (0.0, 0.001),
    "cylinder_droop_ratio": (0.0, 0.9),
    "cylinder_friction_n": (0.0, 2000.0),
    "imu_bias_rad": (0.0, math.radians(5.0)),
    "imu_noise_rad": (0.0, math.radians(2.0)),
    "imu_drift_rad": (0.0, math.radians(5.0)),
    "imu_drift_tau_s": (0.1, 3600.0),
    "gyro_noise_rad_s": (0.0, math.radians(10.0)),
    "sensor_latency_s": (0.0, 0.2),
    "length_noise_m": (0.0, 0.005),
    "force_noise_n": (0.0, 500.0),
    "soil_sinkage_m": (0.0, 0.1),
    "soil_damping_ratio": (0.05, 5.0),
    "tyre_friction_ratio": (0.1, 2.0),
    "rolling_resistance_ratio": (0.0, 0.3),
    "mass_scale_ratio": (0.5, 2.0),
    "com_offset_m": (0.0, 0.3),
}

_IDEAL_SOURCE = "ideal: off"


def _ideal_params() -> dict[str, Param]:
    from wheelleg_env.model import TYRE_FRICTION

    off = {k: Param.fixed(0.0, _IDEAL_SOURCE) for k in PLAUSIBLE}
    off["imu_drift_tau_s"] = Param.fixed(10.0, _IDEAL_SOURCE)
    off["soil_damping_ratio"] = Param.fixed(1.0, _IDEAL_SOURCE)
    off["tyre_friction_ratio"] = Param.fixed(float(TYRE_FRICTION), "the model's tyre friction (wheelleg_env.model)")
    off["mass_scale_ratio"] = Param.fixed(1.0, _IDEAL_SOURCE)
    return off


@dataclass(frozen=True)
class Realism:
    """A set of non-idealities (module docstring). ``randomize``: draw each parameter in its range at every reset
    (from the reset's seed); otherwise every episode has the nominal values. ``name`` labels it in reports."""

    name: str = "ideal"
    randomize: bool = False
    params: Mapping[str, Param] = field(default_factory=_ideal_params)

    def __post_init__(self) -> None:
        params = dict(self.params)
        unknown = sorted(set(params) - set(PLAUSIBLE))
        if unknown:
            raise ValueError(f"realism {self.name!r}: unknown parameter(s) {unknown}; allowed: {', '.join(PLAUSIBLE)}")
        full = {**_ideal_params(), **params}
        for k, p in full.items():
            if not isinstance(p, Param):
                raise ValueError(f"realism {self.name!r}: {k} must be a Param; got {type(p).__name__}")
            lo, hi = PLAUSIBLE[k]
            if not (lo <= p.low and p.high <= hi):
                raise ValueError(f"realism {self.name!r}: {k} range [{p.low:g}, {p.high:g}] {unit_of(k)} is outside "
                                 f"the plausible [{lo:g}, {hi:g}] {unit_of(k)}")
        if not isinstance(self.randomize, bool):
            raise ValueError(f"realism {self.name!r}: randomize must be true or false; got {self.randomize!r}")
        object.__setattr__(self, "params", full)

    # -- values ---------------------------------------------------------------------------------------------------
    def __getitem__(self, name: str) -> Param:
        return self.params[name]

    @property
    def is_ideal(self) -> bool:
        """Whether every parameter is at its ideal value and nothing is drawn: the env then runs as without one."""
        ideal = _ideal_params()
        at_ideal = all(self.params[k].value == ideal[k].value for k in ideal)
        fixed = not self.randomize or all(p.low == p.high for p in self.params.values())
        return at_ideal and fixed

    def nominal(self) -> dict[str, float]:
        """Every parameter's nominal value."""
        return {k: p.value for k, p in self.params.items()}

    def draw(self, seed: int | None) -> dict[str, float]:
        """The values of one episode: each parameter from its own stream (seeded by ``seed`` and its name), uniform
        in its range when :attr:`randomize`, else its nominal value. The signed parameters (:data:`SIGNED`) are
        drawn per component by :func:`signed_components` (uniform in [-high, high]); here they keep their value."""
        if not self.randomize:
            return self.nominal()
        out = {}
        for k, p in self.params.items():
            out[k] = p.value if (p.high <= p.low or k in SIGNED) else float(stream(seed, k).uniform(p.low, p.high))
        return out

    def replace(self, **values: float) -> "Realism":
        """A copy with these parameters' nominal values (each range widened to hold it)."""
        params = dict(self.params)
        for k, v in values.items():
            if k not in params:
                raise ValueError(f"unknown realism parameter {k!r}; allowed: {', '.join(PLAUSIBLE)}")
            p = params[k]
            params[k] = Param(float(v), min(p.low, float(v)), max(p.high, float(v)), p.source)
        return dataclasses.replace(self, params=params)

    # -- files ----------------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The preset file's content (YAML-ready)."""
        return {"realism": FILE_VERSION, "name": self.name, "randomize": self.randomize,
                "parameters": {k: {"value": p.value, "low": p.low, "high": p.high, "unit": unit_of(k),
                                   "source": p.source} for k, p in self.params.items()}}

    def to_yaml(self, path: str | Path) -> Path:
        """Write the preset file (whole, or not at all: through a temporary file beside it)."""
        import yaml

        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
        tmp.replace(path)
        return path

    @classmethod
    def from_dict(cls, data: Any, where: str = "preset") -> "Realism":
        """A preset from a file's content; ValueError names the field and what is accepted."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: a realism preset is a mapping with keys realism, name, randomize, parameters")
        allowed = {"realism", "name", "randomize", "parameters"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {', '.join(sorted(allowed))}")
        if data.get("realism") != FILE_VERSION:
            raise ValueError(f"{where}: 'realism' must be the format version {FILE_VERSION}; got {data.get('realism')!r}")
        params_in = data.get("parameters") or {}
        if not isinstance(params_in, dict):
            raise ValueError(f"{where}: 'parameters' must be a mapping of parameter -> value, low, high, unit, source")
        params = {}
        for k, entry in params_in.items():
            if k not in PLAUSIBLE:
                raise ValueError(f"{where}: unknown parameter {k!r}; allowed: {', '.join(PLAUSIBLE)}")
            if not isinstance(entry, dict):
                raise ValueError(f"{where}: {k} must be a mapping with value, low, high, unit, source")
            keys = {"value", "low", "high", "unit", "source"}
            bad = sorted(set(entry) - keys)
            if bad:
                raise ValueError(f"{where}: {k}: unknown field(s) {bad}; allowed: {', '.join(sorted(keys))}")
            if "unit" not in entry:
                raise ValueError(f"{where}: {k}: missing unit (it is {unit_of(k)!r})")
            if entry["unit"] != unit_of(k):
                raise ValueError(f"{where}: {k}: unit {entry['unit']!r}, but the parameter is in {unit_of(k)!r}")
            if "value" not in entry:
                raise ValueError(f"{where}: {k}: missing value")
            value = entry["value"]
            try:
                params[k] = Param(value, entry.get("low", value), entry.get("high", value),
                                  str(entry.get("source", "user preset")))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{where}: {k}: {exc}") from None
        name = data.get("name", "preset")
        if not isinstance(name, str) or not name or len(name) > 64:
            raise ValueError(f"{where}: name must be text of 1-64 characters; got {name!r}")
        try:
            return cls(name=name, randomize=data.get("randomize", False), params=params)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> "Realism":
        import yaml

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"realism preset file {str(path)!r} not found")
        if path.stat().st_size > 1_000_000:
            raise ValueError(f"{path}: too large for a realism preset ({path.stat().st_size} bytes; at most 1 MB)")
        try:
            data = yaml.load(path.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # noqa: S506
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not readable YAML ({' '.join(str(exc).split())[:200]})") from None
        return cls.from_dict(data, str(path))


#: Parameters whose value bounds a signed quantity with components (roll and pitch; body x and y).
SIGNED: dict[str, tuple[str, ...]] = {"imu_bias_rad": ("roll", "pitch"), "com_offset_m": ("x", "y")}


def signed_components(seed: int | None, name: str, param: Param, randomize: bool) -> np.ndarray:
    """The components of signed parameter ``name`` (:data:`SIGNED`) in the episode of ``seed``: each uniform in
    [-high, high] (the range's top is the largest magnitude) from its own stream when randomised; otherwise the
    nominal value each (a fixed preset's bias or offset acts in the positive sense of each axis)."""
    parts = SIGNED[name]
    if not randomize:
        return np.full(len(parts), float(param.value))
    return np.array([stream(seed, f"{name}/{c}").uniform(-param.high, param.high) for c in parts])


def stream(seed: int | None, name: str) -> np.random.Generator:
    """The random stream of parameter ``name`` in the episode of ``seed``: its own, so that adding a parameter
    changes no other parameter's draws."""
    entropy = [zlib.crc32(name.encode())] + ([] if seed is None else [int(seed) & 0xFFFFFFFFFFFFFFFF])
    return np.random.default_rng(np.random.SeedSequence(entropy))


def prototype() -> Realism:
    """The paper's prototype as we model it. Values marked "estimate" are to be identified (``wheelleg sysid``)."""
    est = "estimate, to be identified"
    p = {
        "cylinder_delay_s": Param(0.02, 0.0, 0.04, f"{est}: the stepper driver's and the bus's command latency"),
        "cylinder_lag_s": Param(0.03, 0.0, 0.06, f"{est}: the stepper driver's acceleration ramp"),
        "cylinder_backlash_m": Param(3e-4, 0.0, 6e-4, "datasheet class: ball-screw cylinders 0.05-0.3 mm, plus "
                                     f"the clevis pins; {est}"),
        "cylinder_deadband_m_s": Param(5e-4, 0.0, 1e-3, f"{est}: the stepper's start speed"),
        "cylinder_quantum_m": Param(1.25e-5, 1.25e-5, 1.25e-5, "datasheet class: 5 mm screw lead, 200 steps per "
                                    "revolution, half steps"),
        "cylinder_droop_ratio": Param(0.3, 0.1, 0.5, f"datasheet class: a stepper's torque falls with speed; {est}"),
        "cylinder_friction_n": Param(100.0, 0.0, 200.0, f"{est}: screw and seal friction"),
        "imu_bias_rad": Param(math.radians(1.7), 0.0, math.radians(1.7), "paper: Table 3's final errors (-1.3 to "
                              "1.5 deg) are what a levelling controller leaves of a sensor bias it cannot see; fitted "
                              "to their means by `wheelleg prototype-fit --fit` (each axis uniform in +-1.7 deg; "
                              "docs/realism/prototype-fit.md)"),
        "imu_noise_rad": Param(math.radians(0.1), math.radians(0.05), math.radians(0.2),
                               "datasheet class: MEMS attitude sensor, 0.1 deg"),
        "imu_drift_rad": Param(math.radians(0.05), 0.0, math.radians(0.1), f"datasheet class; {est}"),
        "imu_drift_tau_s": Param(10.0, 5.0, 30.0, f"datasheet class; {est}"),
        "gyro_noise_rad_s": Param(math.radians(0.5), math.radians(0.2), math.radians(1.0), "datasheet class"),
        "sensor_latency_s": Param(0.02, 0.0, 0.04, f"{est}: one control period of the bus"),
        "length_noise_m": Param(5e-4, 2e-4, 1e-3, "datasheet class: the cylinders' position feedback"),
        "force_noise_n": Param(20.0, 10.0, 40.0, "datasheet class: wheel load cells"),
        "soil_sinkage_m": Param(0.005, 0.002, 0.01, "the tyres' deflection on the firm ground of the paper's in-situ "
                                "trials, 2-10 mm (field soil sinks a loaded wheel 5-40 mm: a preset file's range); "
                                + est),
        "soil_damping_ratio": Param(1.0, 0.5, 2.0, est),
        "tyre_friction_ratio": Param(0.8, 0.6, 1.1, "tyre on soil, the domain randomisation's range"),
        "rolling_resistance_ratio": Param(0.05, 0.02, 0.1, "tyre on soil, the literature's 0.02-0.1"),
        "mass_scale_ratio": Param(1.0, 0.85, 1.15, "load from empty to overloaded (the paper's 356 kg nominal)"),
        "com_offset_m": Param(0.0, 0.0, 0.08, "load placement on the deck"),
    }
    return Realism(name="prototype", randomize=True, params=p)


def resolve(spec: "str | Path | Realism | None") -> Realism:
    """A :class:`Realism` from a preset name (:data:`PRESET_NAMES`), a preset file's path, or one itself; None is
    ``ideal``. ValueError names what is allowed."""
    if spec is None:
        return Realism()
    if isinstance(spec, Realism):
        return spec
    if isinstance(spec, (str, Path)):
        text = str(spec)
        if text == "ideal":
            return Realism()
        if text == "prototype":
            return prototype()
        if text.lower().endswith((".yml", ".yaml")):
            return Realism.from_yaml(text)
        raise ValueError(f"unknown realism {text!r}; allowed: {', '.join(PRESET_NAMES)}, or a preset file (.yml)")
    raise ValueError(f"realism must be a preset name ({', '.join(PRESET_NAMES)}), a preset file or a Realism; "
                     f"got {type(spec).__name__}")
