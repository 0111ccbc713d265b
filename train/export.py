"""Export of a trained SB3 policy to ONNX, deterministic, with the observation normalisation folded in.

The graph maps raw observations (n, 30) float32 (with observation history, ``wheelleg.learned.history``: the
observation and its filtered copies, (n, 30 x (1 + filters)), the filters' time constants in the metadata
``wheelleg.obs_filter``) to cylinder commands (n, 4) in [-1, 1] (the env's action units):
``clip((obs - mean) / sqrt(var + eps), -clip_obs, clip_obs)`` -> actor -> deterministic action ->
clip to [-1, 1]. Uses torch's classic exporter (``dynamo=False``), which handles SB3's policies.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wheelleg.learned.policy import SB3Policy


def _module(policy: SB3Policy):
    import torch as th

    model = policy.model
    if policy.obs_rms is not None and policy.norm_obs:
        mean = th.as_tensor(policy.obs_rms.mean, dtype=th.float32)
        std = th.as_tensor(np.sqrt(policy.obs_rms.var + policy.epsilon), dtype=th.float32)
        clip = float(policy.clip_obs)
    else:
        n = model.observation_space.shape[0]
        mean, std, clip = th.zeros(n), th.ones(n), float("inf")

    class Exported(th.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("mean", mean)
            self.register_buffer("std", std)
            self.clip = clip
            if policy.algo == "ppo":
                self.net = model.policy
            else:
                self.net = model.policy.actor

        def forward(self, obs):
            x = (obs - self.mean) / self.std
            if self.clip != float("inf"):
                x = th.clamp(x, -self.clip, self.clip)
            if policy.algo == "ppo":
                act = self.net._predict(x, deterministic=True)
            elif policy.algo == "td3":
                act = self.net(x)
            else:
                act = self.net(x, deterministic=True)
            return th.clamp(act, -1.0, 1.0)

    return Exported().eval()


def check_policy_zip(policy_path: str | Path) -> Path:
    """``policy_path`` (or ``policy_path.zip``, as SB3 reads it) if it is a zip archive with SB3's members;
    else ``FileNotFoundError`` / ``ValueError`` saying so, before any of it is unpickled (so no code has run)."""
    import zipfile

    p = Path(policy_path)
    if not p.exists() and p.suffix != ".zip" and Path(f"{p}.zip").exists():
        p = Path(f"{p}.zip")
    untouched = "nothing was loaded from it"
    if not p.exists():
        raise FileNotFoundError(f"--policy {policy_path}: no such file (an SB3 model zip written by wheelleg train); "
                                f"{untouched}")
    if p.is_dir():
        raise ValueError(f"--policy {policy_path} is a directory; give the model zip in it (e.g. best_model.zip); "
                         f"{untouched}")
    if p.suffix.lower() == ".onnx":
        raise ValueError(f"--policy {policy_path} is an ONNX file: export reads an SB3 model zip and writes the ONNX "
                         f"(--onnx); {untouched}")
    if not zipfile.is_zipfile(p):
        raise ValueError(f"--policy {policy_path} is not an SB3 model zip (not a zip archive at all); {untouched}")
    with zipfile.ZipFile(p) as archive:
        names = set(archive.namelist())
    if not {"data", "policy.pth"} <= names:
        raise ValueError(f"--policy {policy_path} is a zip archive but not an SB3 model (it has no 'data' and "
                         f"'policy.pth'); {untouched}")
    return p


def export_onnx(policy_path: str | Path, onnx_path: str | Path) -> Path:
    """Write ``onnx_path`` from an SB3 zip (and its ``vecnormalize.pkl`` beside it); a path that is missing or is
    no SB3 zip is refused before anything is unpickled (:func:`check_policy_zip`)."""
    import torch as th

    policy = SB3Policy(check_policy_zip(policy_path))
    module = _module(policy)
    onnx_path = Path(onnx_path)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    dummy = th.zeros(1, policy.model.observation_space.shape[0], dtype=th.float32)
    with th.no_grad():
        th.onnx.export(module, dummy, str(onnx_path), input_names=["obs"], output_names=["action"],
                       dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}}, opset_version=17,
                       dynamo=False)
    if policy.filter_spec is not None:  # the observation filters travel in the file's metadata
        import onnx

        from wheelleg.learned.history import ONNX_METADATA_KEY

        graph = onnx.load(str(onnx_path))
        entry = graph.metadata_props.add()
        entry.key, entry.value = ONNX_METADATA_KEY, policy.filter_spec.to_json()
        onnx.save(graph, str(onnx_path))
    return onnx_path


def parity(policy_path: str | Path, onnx_path: str | Path, observations: np.ndarray) -> float:
    """Largest |ONNX - SB3 predict| over the observations."""
    from wheelleg.learned.policy import OnnxPolicy

    sb3, onx = SB3Policy(check_policy_zip(policy_path)), OnnxPolicy(onnx_path)
    a, _ = sb3.predict(observations, deterministic=True)
    b, _ = onx.predict(observations)
    return float(np.max(np.abs(a - b)))
