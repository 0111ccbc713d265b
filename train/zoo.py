"""rl-baselines3-zoo compatibility: the names ``train/hyperparams/<algo>.yml`` gives zoo for the project's extras.

The YAML files are zoo's format and load in ``rl_zoo3.train`` unchanged::

    python -m rl_zoo3.train --algo ppo --env WheelLeg-Course-v0 --gym-packages wheelleg_env \\
        -conf train/hyperparams/ppo.yml

The project's extras are spelt in keys zoo understands:

=================================  ===========================================================================
what                               zoo key (and what ``wheelleg train`` makes of it)
=================================  ===========================================================================
the symmetric policy               ``policy: wheelleg.train.symmetric.MirrorActorCriticPolicy`` (PPO; SAC, TD3, TQC:
                                   ``...MirrorSACPolicy``, ``...MirrorTD3Policy``, ``...MirrorTQCPolicy``; zoo
                                   imports a dotted class path; ``wheelleg train`` maps the name, it imports
                                   nothing)
a decaying schedule                ``learning_rate: lin_3e-4`` (also ``clip_range``, ``clip_range_vf``): zoo's
                                   linear decay from the value to 0 over the run's ``n_timesteps``
                                   (:func:`schedules`; SB3's ``LinearSchedule``)
observation filters                ``vec_env_wrapper: [{wheelleg.train.zoo.ObservationHistory: {taus_s: [..]}}]``
                                   (``wheelleg.learned.history``; zoo wraps before its VecNormalize, as we do)
symmetric normalisation            ``callback: wheelleg.train.zoo.SymmetriseObsRms`` (``MirrorActorCriticPolicy``'s exact
                                   equivariance needs mirror-symmetric VecNormalize statistics)
a residual action                  ``env_wrapper: [{wheelleg.train.zoo.ResidualOnController: {base: pid, scale: 1.0}}]``
                                   (``wheelleg.learned.residual``: the policy's output added to a controller's, built
                                   with ``base_params: {..}`` if given; every worker, the mix workers too, and
                                   the policy loaders compose the same)
=================================  ===========================================================================

Workers of other env ids in the same VecEnv (``mix_envs``) have no zoo key: zoo builds one env id per VecEnv.
They live in the project file beside zoo's, ``train/hyperparams/<algo>.extras.yml`` (same keys by env id),
which only ``wheelleg train`` reads; under zoo the run trains on the keyed env alone.

A zoo run keeps its files as ``logs/<algo>/<env>_<n>/{<env>.zip, best_model.zip, rl_model_*_steps.zip}`` and
its VecNormalize statistics and config in the sub-folder ``<env>/`` (``vecnormalize.pkl``, ``config.yml``).
:func:`wheelleg.learned.zoo_run.zoo_policy_files` finds both for a model zip, so ``wheelleg eval``/``deploy``/
``export`` run a zoo model with the normalisation and the filters it was trained with.
"""

from __future__ import annotations

from typing import Any

from wheelleg.learned.zoo_run import (  # noqa: F401 - wheelleg.train.train uses them
    OBSERVATION_HISTORY, RESIDUAL_WRAPPER, entries, history_from_wrappers, residual_from_wrappers)

#: The dotted name of the symmetrising callback the YAML files use (zoo imports it; ``wheelleg train`` adds it).
SYMMETRISE_CALLBACK = "wheelleg.train.zoo.SymmetriseObsRms"


def ObservationHistory(venv: Any, taus_s: list[float] | tuple[float, ...]):  # noqa: N802 - zoo calls it a class
    """zoo's ``vec_env_wrapper``: the observation filters of ``wheelleg.learned.history`` with these time constants (s),
    at the control period of the wrapped envs."""
    from wheelleg.learned.history import FilterSpec, VecObservationFilter

    spec = FilterSpec.for_env(venv, taus_s)
    if spec is None:
        raise ValueError("wheelleg.train.zoo.ObservationHistory needs taus_s: one or more filter time constants (s)")
    return VecObservationFilter(venv, spec)


def ResidualOnController(env: Any, base: str = "pid", scale: float = 1.0, heave: bool = False,  # noqa: N802
                         base_params: dict[str, Any] | None = None, part: str = "all"):
    """zoo's ``env_wrapper``: the env's action becomes a residual on controller ``base`` (``wheelleg.learned.residual``):
    the policy's action ``r`` is sent as ``clip(B base(obs) + scale * P r, -1, 1)`` (``B``: all of the base's
    command, or its antisymmetric ``part``). ``info["residual_base_action"]`` is the base's whole command. The spec
    is the wrapper's ``residual_spec`` (the policy's ``FilterSpec`` records it)."""
    import gymnasium as gym

    from wheelleg.learned.residual import ResidualAction, ResidualSpec

    spec = ResidualSpec(base=base, scale=scale, heave=heave, base_params=dict(base_params or {}), part=part)
    unwrapped = env.unwrapped
    has_preview = bool(getattr(unwrapped, "observation_structure", {}).get("terrain_preview"))
    spec.check_preview(unwrapped.preview_distances_m if has_preview else None)

    class _Residual(gym.Wrapper):
        def __init__(self) -> None:
            super().__init__(env)
            self.residual_spec = spec
            self._composer = ResidualAction(spec, robot=getattr(env.unwrapped, "robot", None))
            self._obs = None

        def reset(self, **kwargs: Any):
            obs, info = self.env.reset(**kwargs)
            self._composer.reset()
            self._obs = obs
            return obs, info

        def step(self, action: Any):
            if self._obs is None:
                raise RuntimeError("step() before reset()")
            sent = self._composer.compose(self._obs, action)
            obs, reward, terminated, truncated, info = self.env.step(sent)
            info["residual_base_action"] = self._composer.last_base_action
            self._obs = obs
            return obs, reward, terminated, truncated, info

    return _Residual()


def SymmetriseObsRms():  # noqa: N802 - a callback factory (zoo's ``callback`` calls it a class)
    """Keeps the VecNormalize observation statistics mirror-symmetric after every step (for
    ``MirrorMlpPolicy``: its exact equivariance in raw observations needs symmetric statistics). Put it first
    in the callback list so evaluations and saves see the symmetrised statistics."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from wheelleg.train.symmetric import symmetrise_rms

    class _Sym(BaseCallback):
        def _on_step(self) -> bool:
            env = self.model.get_vec_normalize_env()
            if isinstance(env, VecNormalize):
                symmetrise_rms(env.obs_rms, preview_size=getattr(self.model.policy, "preview_size", 0))
            return True

    return _Sym()


# --------------------------------------------------------------------------------------------------
# reading the zoo keys (wheelleg train)
# --------------------------------------------------------------------------------------------------
#: The hyper-parameters zoo reads a schedule string for (``lin_<value>``; rl_zoo3's ``_preprocess_schedules``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")


def schedules(model_kwargs: dict[str, Any], where: str) -> dict[str, Any]:
    """``model_kwargs`` with zoo's schedule strings made SB3 schedules: ``lin_<v>`` (for :data:`SCHEDULE_KEYS`)
    is ``v`` times the progress remaining, from ``v`` at the start of the run to 0 at its ``n_timesteps``. A run
    resumed to more steps than it was started with goes on at ``v`` times the new total's progress remaining.
    Any other string there is refused, naming the form allowed."""
    from stable_baselines3.common.utils import LinearSchedule

    out = dict(model_kwargs)
    for key in SCHEDULE_KEYS:
        value = out.get(key)
        if not isinstance(value, str):
            continue
        kind, _, number = value.partition("_")
        try:
            start = float(number)
        except ValueError:
            start = float("nan")
        if kind != "lin" or not start > 0.0 or start == float("inf"):
            raise ValueError(f"{where}: {key} {value!r} is not a schedule; allowed: a number, or lin_<v> (a linear "
                             f"decay from v > 0 to 0 over the run, e.g. lin_3e-4)")
        out[key] = LinearSchedule(start, 0.0, 1.0)
    return out


def check_callbacks(value: Any, where: str) -> None:
    """``wheelleg train`` adds the symmetrising callback itself for a mirror policy; any other zoo callback is
    refused rather than silently dropped."""
    for name, _ in entries(value):
        if name != SYMMETRISE_CALLBACK:
            raise ValueError(f"{where}: callback {name!r} is not supported by wheelleg train; allowed: "
                             f"{SYMMETRISE_CALLBACK}")

