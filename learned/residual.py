"""Residual actions: a learned policy's output added to a scripted controller's command.

The action a residual policy sends to the robot is

    u = clip(B u_base(o) + scale * P r, -1, 1)

where ``u_base`` is a registered controller's action for the same observation (``pid`` by default, in units of the
speed limit like every action), ``B`` the part of it that is kept (all of it, or with ``part="antisymmetric"`` only
its left-right antisymmetric part ``(u - M u) / 2``, ``M`` the mirror that swaps the left and right legs: the
base's roll and twist, so the policy owns pitch and heave), ``r`` in [-1, 1]^4 the policy's output and ``P`` the
projection that removes the residual's *heave* (its mean over the four legs: ``P r = r - mean(r)``) unless
``heave=True``. The policy then
learns a correction on top of a controller that already levels, and with the terrain preview, what to do before
the ground under a wheel tilts; a residual without heave moves only pitch, roll and the twist, so (like pid, whose
mixing has no heave) it cannot lower the body onto the ground by levelling with one end's legs
(``docs/rl-design.md``, section 11).

It is an action parameterisation, not imitation: nothing is learnt from the base controller's labels, and a
policy whose output is zero is the base controller. The base and its parameters travel with the policy
(:class:`ResidualSpec`, inside the policy's ``wheelleg.learned.history.FilterSpec``), so evaluation and deployment run
the same composition as training did: :class:`ResidualAction` is the one implementation, used by training's
wrapper (``wheelleg.train.zoo.ResidualOnController``) and by the policy loaders (``wheelleg.learned.policy``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from wheelleg_env.sensors import antisymmetric_action, same_preview

#: Controllers a residual may sit on: the cheap causal ones, and ``mpc`` (a residual is trained through millions of
#: steps; mpc's step is ~1.6 ms at p95, ``wheelleg bench``), which reads the terrain preview from the observation,
#: so its policy's env must have exactly mpc's preview (:meth:`ResidualSpec.check_preview`).
RESIDUAL_BASES: tuple[str, ...] = ("pid", "exact", "mpc")
#: The largest residual scale (1 lets the residual cancel a saturated base command).
MAX_SCALE = 2.0
#: Which part of the base's command a residual sits on: all of it, or its left-right antisymmetric part.
RESIDUAL_PARTS: tuple[str, ...] = ("all", "antisymmetric")


@dataclass(frozen=True)
class ResidualSpec:
    """What a residual policy's output is added to: the base controller's registry name, the residual's scale (in
    units of the speed limit per unit of policy output, in (0, 2]), whether the residual may move the legs'
    mean (``heave``), the base controller's parameters (``base_params``, keyword arguments of
    :func:`wheelleg.baselines.base.make_controller`; numbers and booleans; empty = its defaults) and the ``part`` of its
    command that is kept (``"all"``, or ``"antisymmetric"``: its roll and twist only, see the module)."""

    base: str = "pid"
    scale: float = 1.0
    heave: bool = False
    base_params: dict[str, Any] = field(default_factory=dict, hash=False)
    part: str = "all"

    def __post_init__(self) -> None:
        if self.base not in RESIDUAL_BASES:
            raise ValueError(f"residual base must be one of {list(RESIDUAL_BASES)}; got {self.base!r}")
        scale = float(self.scale) if isinstance(self.scale, (int, float)) and not isinstance(self.scale, bool) \
            else math.nan
        if not (0.0 < scale <= MAX_SCALE):
            raise ValueError(f"residual scale must be a number in (0, {MAX_SCALE:g}]; got {self.scale!r}")
        if not isinstance(self.heave, bool):
            raise ValueError(f"residual heave must be true or false; got {self.heave!r}")
        if self.part not in RESIDUAL_PARTS:
            raise ValueError(f"residual part must be one of {list(RESIDUAL_PARTS)}; got {self.part!r}")
        object.__setattr__(self, "scale", scale)
        params = self.base_params
        if not isinstance(params, dict) or not all(
            isinstance(k, str) and isinstance(v, (int, float, bool)) and (isinstance(v, bool) or math.isfinite(v))
            for k, v in params.items()
        ):
            raise ValueError(f"residual base_params must map parameter names to finite numbers or booleans; "
                             f"got {params!r}")
        from wheelleg.baselines.base import make_controller

        make_controller(self.base, **params)  # unknown or bad parameters raise here, naming what is allowed
        object.__setattr__(self, "base_params", dict(sorted(params.items())))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"base": self.base, "scale": self.scale, "heave": self.heave}
        if self.base_params:  # absent when empty: the files of the policies trained before it read the same
            d["base_params"] = dict(self.base_params)
        if self.part != "all":  # likewise
            d["part"] = self.part
        return d

    @classmethod
    def from_dict(cls, d: Any) -> "ResidualSpec":
        if not isinstance(d, dict):
            raise ValueError(f"a residual spec must be a mapping {{base, scale, heave, base_params, part}}; got {d!r}")
        allowed = sorted(f.name for f in fields(cls))
        unknown = sorted(set(d) - set(allowed))
        if unknown:
            raise ValueError(f"unknown residual key(s) {unknown}; allowed: {allowed}")
        return cls(**d)

    def env_requirements(self) -> dict[str, Any]:
        """The env arguments the base controller needs (``mpc``'s terrain preview; ``{}`` for the causal bases)."""
        from wheelleg.baselines.base import controller_class

        return dict(controller_class(self.base).env_requirements(**self.base_params))

    def check_preview(self, distances_m: Any, where: str = "the env") -> None:
        """Raise a ValueError unless ``distances_m`` (the preview distances of ``where``'s observation, or None for
        none) are the ones the base controller reads: a base such as ``mpc`` reads its preview by position, so
        another preview of the same length would be read as the wrong ground."""
        need = self.env_requirements()
        if "terrain_preview_distances_m" in need and not same_preview(distances_m,
                                                                      need["terrain_preview_distances_m"]):
            got = "none" if distances_m is None else tuple(float(d) for d in np.ravel(distances_m))
            raise ValueError(f"a residual on {self.base!r} needs its terrain preview in the observation: "
                             f"{where} has {got}; build it with {need}")

    def project(self, residual: np.ndarray) -> np.ndarray:
        """``P r``: the residual (..., 4) without its mean over the legs unless ``heave``."""
        r = np.asarray(residual, dtype=np.float64)
        return r if self.heave else r - r.mean(axis=-1, keepdims=True)

    def kept(self, base_action: np.ndarray) -> np.ndarray:
        """``B u``: the part of the base controller's command (..., 4) the residual sits on (see the module)."""
        u = np.asarray(base_action, dtype=np.float64)
        return u if self.part == "all" else antisymmetric_action(u)

    def residual_for(self, action: np.ndarray, base_action: np.ndarray) -> np.ndarray:
        """The policy output ``r`` in [-1, 1]^4 (..., 4) whose composition with ``base_action`` (the base
        controller's whole command) comes nearest to ``action``: ``clip(P (action - B base_action) / scale, -1,
        1)``. Exact (the composition is ``action``) where that lies inside the clip, always with ``heave`` and scale
        2; without ``heave`` the legs' mean stays the base's. An imitation label of a residual policy
        (``wheelleg.train.imitation``)."""
        diff = (np.asarray(action, np.float64) - self.kept(base_action)) / self.scale
        return np.clip(self.project(diff), -1.0, 1.0)


class ResidualAction:
    """The composition of one residual policy on one robot: ``compose(obs, r)`` is the action to send.

    Holds the base controller (one copy per batch row, as every ``Controller`` does); ``reset()`` (or
    ``episode_start``) starts a new episode on it. ``robot``: the ``RobotSpec`` the base controller runs on (the
    paper's robot by default).
    """

    def __init__(self, spec: ResidualSpec, robot: Any = None):
        from wheelleg.baselines.base import make_controller

        self.spec = spec
        self.base = make_controller(spec.base, robot=robot, **spec.base_params)
        #: the base controller's whole command for the last composed action (before ``ResidualSpec.kept``)
        self.last_base_action: np.ndarray | None = None

    def reset(self) -> None:
        self.base.reset()

    def base_action(self, observation: np.ndarray, episode_start: Any = None) -> np.ndarray:
        """The base controller's action for ``observation`` ((obs,) or (n, obs)); advances its state."""
        return self.base.predict(observation, episode_start=episode_start)[0]

    def compose(self, observation: np.ndarray, residual: np.ndarray, episode_start: Any = None) -> np.ndarray:
        """The action (float32, shape of ``residual``): the base's for ``observation`` plus the scaled, projected
        residual, clipped to [-1, 1]. Advances the base controller by one control period."""
        r = np.clip(np.asarray(residual, dtype=np.float64), -1.0, 1.0)
        base = np.asarray(self.base_action(observation, episode_start), dtype=np.float64).reshape(r.shape)
        self.last_base_action = base.astype(np.float32)
        return np.clip(self.spec.kept(base) + self.spec.scale * self.spec.project(r), -1.0, 1.0).astype(np.float32)
