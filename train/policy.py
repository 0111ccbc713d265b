"""Loading a learned policy as a predict-style controller: ONNX by default, an SB3 zip only when asked.

ONNX files carry only a graph (no code runs on load). An SB3 ``.zip`` and its ``vecnormalize.pkl`` are
pickles: loading them runs code from the file, so :func:`load_policy` refuses them unless
``allow_pickle=True`` (the CLI's ``--allow-pickle``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env.sensors import OBS_LAYOUT

OBS_DIM = OBS_LAYOUT.size
ACT_DIM = 4


class OnnxPolicy:
    """An exported policy (normalisation folded in): obs (n, 30) float32 -> actions (n, 4) in [-1, 1]."""

    def __init__(self, path: str | Path):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.path = Path(path)
        self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        inp, out = self.session.get_inputs()[0], self.session.get_outputs()[0]
        self.input_name = inp.name
        self.obs_dim = inp.shape[-1]
        self.act_dim = out.shape[-1]
        if self.obs_dim != OBS_DIM or self.act_dim != ACT_DIM:
            raise ValueError(
                f"{path}: the policy maps {self.obs_dim} observations to {self.act_dim} actions; the robot has "
                f"{OBS_DIM} observations and {ACT_DIM} cylinder commands"
            )

    def reset(self) -> None:
        pass

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        if batch.shape[-1] != OBS_DIM:
            raise ValueError(f"observation must have {OBS_DIM} values; got shape {obs.shape}")
        act = self.session.run(None, {self.input_name: batch})[0]
        act = np.clip(act, -1.0, 1.0).astype(np.float32)
        return (act[0] if single else act), state


class SB3Policy:
    """An SB3 model (zip) with its VecNormalize observation statistics applied, if any."""

    def __init__(self, path: str | Path, vecnormalize_path: str | Path | None = None):
        from train.train import ALGOS, algo_class

        self.path = Path(path)
        self.model = None
        errors = []
        for algo in ALGOS:
            try:
                self.model = algo_class(algo).load(str(path), device="cpu")
                self.algo = algo
                break
            except Exception as exc:  # noqa: BLE001 - try the next algorithm class
                errors.append(f"{algo}: {type(exc).__name__}")
        if self.model is None:
            raise ValueError(f"{path} is not an SB3 model of any of {list(ALGOS)} ({'; '.join(errors)})")
        vn = Path(vecnormalize_path) if vecnormalize_path else self.path.parent / "vecnormalize.pkl"
        self.obs_rms = None
        if vn.exists():
            import pickle

            with open(vn, "rb") as fh:
                venv = pickle.load(fh)  # noqa: S301 - allowed explicitly by the caller
            self.obs_rms, self.clip_obs, self.epsilon = venv.obs_rms, venv.clip_obs, venv.epsilon
            self.norm_obs = venv.norm_obs
        obs_dim = self.model.observation_space.shape[0]
        if obs_dim != OBS_DIM or self.model.action_space.shape[0] != ACT_DIM:
            raise ValueError(f"{path}: policy spaces ({obs_dim} -> {self.model.action_space.shape[0]}) do not "
                             f"match the robot ({OBS_DIM} -> {ACT_DIM})")

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None or not self.norm_obs:
            return obs
        return np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                       -self.clip_obs, self.clip_obs).astype(np.float32)

    def reset(self) -> None:
        pass

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = self.normalize(np.asarray(observation, dtype=np.float32))
        act, state = self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        return np.clip(act, -1.0, 1.0).astype(np.float32), state


def resolve_policy_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():
        for name in ("model.onnx", "best_model.zip", "model.zip"):
            if (p / name).exists():
                return p / name
        raise FileNotFoundError(f"no model.onnx, best_model.zip or model.zip in {p}")
    if not p.exists():
        raise FileNotFoundError(f"policy file {p} does not exist (give an .onnx file, an SB3 .zip or a policy dir)")
    return p


def load_policy(path: str | Path, robot: Any = None, allow_pickle: bool = False):
    """A predict-style controller from an ONNX file, an SB3 zip (``allow_pickle=True`` only) or a directory."""
    p = resolve_policy_path(path)
    if p.suffix == ".onnx":
        return OnnxPolicy(p)
    if p.suffix == ".zip":
        if not allow_pickle:
            raise ValueError(
                f"{p} is an SB3 zip, which is a pickle: loading it runs code from the file. Export it to ONNX "
                f"(`wheelleg export`) or pass --allow-pickle if you trust it"
            )
        return SB3Policy(p)
    raise ValueError(f"unknown policy format {p.suffix!r}; allowed: .onnx, .zip (SB3, with --allow-pickle)")
