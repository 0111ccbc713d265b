"""rl-baselines3-zoo's run layout, read by the policy loaders (``wheelleg.learned.policy``): where a zoo run keeps a
model's VecNormalize statistics and which observation filters it trained with.

A zoo run keeps its files as ``logs/<algo>/<env>_<n>/{<env>.zip, best_model.zip, rl_model_*_steps.zip}`` and its
VecNormalize statistics and config in the sub-folder ``<env>/`` (``vecnormalize.pkl``, ``config.yml``).
:func:`zoo_policy_files` finds both for a model zip, so ``wheelleg eval``/``deploy``/``export`` run a zoo model
with the normalisation and the filters it was trained with. The filters are zoo's ``vec_env_wrapper``
``wheelleg.train.zoo.ObservationHistory`` (``train/zoo.py`` spells the project's extras in zoo's keys). Nothing in a
config is evaluated or imported: it is read as data.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

#: The dotted name of the observation-history wrapper in zoo's ``vec_env_wrapper`` (``wheelleg.train.zoo``).
OBSERVATION_HISTORY = "wheelleg.train.zoo.ObservationHistory"
#: The dotted name of the residual-action wrapper in zoo's ``env_wrapper`` (``wheelleg.train.zoo``, ``wheelleg.learned.residual``).
RESIDUAL_WRAPPER = "wheelleg.train.zoo.ResidualOnController"
#: zoo writes its config.yml with ``yaml.dump`` of an OrderedDict: this tag, a list of [key, value] pairs
_ORDERED_DICT_TAG = "tag:yaml.org,2002:python/object/apply:collections.OrderedDict"


def entries(value: Any) -> list[tuple[str, dict[str, Any]]]:
    """zoo's wrapper / callback value (a name, {name: kwargs}, or a list of those) as (name, kwargs) pairs."""
    if value is None:
        return []
    out = []
    for item in value if isinstance(value, list) else [value]:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            out.append((str(name), dict(kwargs or {})))
        else:
            raise ValueError(f"a zoo wrapper/callback entry must be a dotted name or {{name: kwargs}}; got {item!r}")
    return out


def history_from_wrappers(value: Any, where: str) -> tuple[float, ...] | None:
    """The filter time constants of a zoo ``vec_env_wrapper`` value; other wrappers are refused (``wheelleg
    train`` builds its envs itself and supports only the project's)."""
    taus = None
    for name, kwargs in entries(value):
        if name != OBSERVATION_HISTORY:
            raise ValueError(f"{where}: vec_env_wrapper {name!r} is not supported by wheelleg train; allowed: "
                             f"{OBSERVATION_HISTORY} (or train with rl_zoo3)")
        if set(kwargs) != {"taus_s"}:
            raise ValueError(f"{where}: {OBSERVATION_HISTORY} takes exactly taus_s; got {sorted(kwargs)}")
        taus = tuple(float(t) for t in kwargs["taus_s"])
    return taus


def residual_from_wrappers(value: Any, where: str) -> Any:
    """The ``wheelleg.learned.residual.ResidualSpec`` of a zoo ``env_wrapper`` value, or None; other wrappers are refused
    (``wheelleg train`` builds its envs itself and supports only the project's)."""
    from wheelleg.learned.residual import ResidualSpec

    spec = None
    for name, kwargs in entries(value):
        if name != RESIDUAL_WRAPPER:
            raise ValueError(f"{where}: env_wrapper {name!r} is not supported by wheelleg train; allowed: "
                             f"{RESIDUAL_WRAPPER} (or train with rl_zoo3)")
        if spec is not None:
            raise ValueError(f"{where}: {RESIDUAL_WRAPPER} given twice")
        try:
            spec = ResidualSpec.from_dict(kwargs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {RESIDUAL_WRAPPER}: {exc}") from None
    return spec


class _ConfigLoader(yaml.SafeLoader):
    """A safe loader that reads zoo's OrderedDict config as a plain list of pairs (nothing is constructed)."""


_ConfigLoader.add_constructor(_ORDERED_DICT_TAG, lambda loader, node: loader.construct_sequence(node, deep=True))


def read_zoo_config(path: str | Path) -> dict[str, Any]:
    """zoo's ``config.yml`` (the hyper-parameters a run used) as a dict, read safely."""
    with open(path) as fh:
        data = yaml.load(fh, Loader=_ConfigLoader)  # noqa: S506 - a SafeLoader subclass with one data-only tag
    if isinstance(data, list) and len(data) == 1 and isinstance(data[0], list):  # OrderedDict's one argument
        data = data[0]
    if isinstance(data, list):  # [[key, value], ...]
        data = {str(k): v for k, v in data}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a zoo config (a mapping of hyper-parameters); got {type(data).__name__}")
    return data


@dataclass(frozen=True)
class ZooRun:
    """The files of a zoo run that belong to a model: its params folder, VecNormalize statistics (if the run
    normalised), filter time constants (if it had ``ObservationHistory``), the terrain preview's distances (if its
    ``env_kwargs`` turned the preview on), the residual action (if it had ``ResidualOnController``)."""

    params_dir: Path
    vecnormalize: Path | None
    history_taus_s: tuple[float, ...] | None
    normalize: bool
    preview_distances_m: tuple[float, ...] | None = None
    residual: Any = None


def preview_from_env_kwargs(env_kwargs: Any, where: str) -> tuple[float, ...] | None:
    """The terrain preview's distances (m) that env arguments ask for, or None without a preview."""
    if env_kwargs is None:
        return None
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"{where}: env_kwargs must be a mapping; got {type(env_kwargs).__name__}")
    if not env_kwargs.get("terrain_preview", False):
        return None
    from wheelleg_env.sensors import PREVIEW_AHEAD_M

    distances = env_kwargs.get("terrain_preview_distances_m")
    return tuple(float(d) for d in (PREVIEW_AHEAD_M if distances is None else distances))


def zoo_run_files(model_path: str | Path) -> ZooRun | None:
    """zoo's params folder for a model zip in a zoo run folder (``<run>/<env>/config.yml`` beside the zip's
    folder), or None when the zip is not in one. Several env folders: the one named like the zip, else refused."""
    model = Path(model_path)
    candidates = sorted(p.parent for p in model.parent.glob("*/config.yml"))
    if not candidates:
        return None
    if len(candidates) > 1:
        named = [c for c in candidates if c.name == model.stem]
        if len(named) != 1:
            raise ValueError(f"{model}: several zoo params folders beside it ({[c.name for c in candidates]}) and "
                             "none named like the model")
        candidates = named
    params = candidates[0]
    cfg = read_zoo_config(params / "config.yml")
    normalize = cfg.get("normalize", False)  # zoo's spellings: a bool, a dict, or Python source of one (not run)
    normalize = normalize.strip().lower() not in ("", "false", "none", "{}") if isinstance(normalize, str) \
        else bool(normalize)
    vn = params / "vecnormalize.pkl"
    taus = history_from_wrappers(cfg.get("vec_env_wrapper"), str(params / "config.yml")) \
        if cfg.get("vec_env_wrapper") else None
    preview = preview_from_env_kwargs(cfg.get("env_kwargs"), str(params / "config.yml"))
    residual = residual_from_wrappers(cfg.get("env_wrapper"), str(params / "config.yml"))
    return ZooRun(params, vn if vn.exists() else None, taus, normalize, preview, residual)


def zoo_policy_files(model_path: str | Path, dt_s: float) -> tuple[Path | None, Any]:
    """(VecNormalize statistics, observation FilterSpec or None) of a model zip in a zoo run folder, or (None,
    None) when it is not in one. A run that normalised but whose statistics are missing is refused: the model
    would run unnormalised."""
    run = zoo_run_files(model_path)
    if run is None:
        return None, None
    if run.normalize and run.vecnormalize is None:
        raise FileNotFoundError(f"{model_path}: its zoo run normalised observations ({run.params_dir / 'config.yml'}) "
                                f"but {run.params_dir / 'vecnormalize.pkl'} is missing")
    from wheelleg.learned.history import FilterSpec

    if run.history_taus_s is None and run.preview_distances_m is None and run.residual is None:
        return run.vecnormalize, None
    return run.vecnormalize, FilterSpec(run.history_taus_s or (), dt_s, run.preview_distances_m, run.residual)
