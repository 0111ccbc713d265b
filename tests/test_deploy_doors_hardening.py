"""Hardening of what ``wheelleg deploy`` reads and reports: the map file (``--map``), a policy's ONNX metadata, and
the compute budget in lock-step (items 8, 9, 11 and 12 of the hardening issue), with a fuzz test per loader.

Every bad file must end in a ValueError on one short line that names the file (the CLI: exit 2, never
``internal error``), refused before its data is read where its header says it is too large, in bounded memory.
"""

from __future__ import annotations

import io
import itertools
import json
import os
import resource
import string
import struct
import subprocess
import sys
import time
import tracemalloc
import warnings
import zipfile
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from wheelleg.cli import main
from wheelleg.deploy.map_preview import MAP_KEYS, load_map, save_map
from wheelleg.learned.history import ONNX_METADATA_KEY
from wheelleg.learned.policy import load_policy, policy_env_requirements
from wheelleg_env.terrain import from_array
from wheelleg_env.terrain.grid import MAX_CELLS

HERE = Path(__file__).resolve().parent
_channels = itertools.count()


def channel() -> str:
    return f"test-doors-{os.getpid()}-{next(_channels)}"


def one_line_error(exc: BaseException, path: Path, limit: int = 1000) -> str:
    """The message of a refusal, checked: a ValueError naming the file, on one line, short."""
    msg = str(exc)
    assert isinstance(exc, ValueError), f"{type(exc).__name__}: {msg[:300]}"
    assert str(path) in msg, msg[:300]
    assert "\n" not in msg and "\r" not in msg, msg[:300]
    assert len(msg) - len(str(path)) <= limit, f"{len(msg)} characters: {msg[:300]}"
    return msg


def error_line(capsys) -> str:
    """The one error line the CLI wrote on stderr (an ``error:`` line, not ``internal error:``)."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err[-2000:]
    assert "internal error" not in lines[0], lines[0]
    return lines[0].split("error: ", 1)[1]


# ------------------------------------------------------------------------------------------------------
# map files: a small valid map, written member by member

#: A 4 m x 10 m flat field at 0.1 m: the robot's path from x = 2 m to 7 m along y = 0 lies on it.
GRID = np.zeros((40, 100))
VALID_MEMBERS = {
    "heights_m": GRID,
    "cell_size_m": np.float64(0.1),
    "origin_xy_m": np.array([0.0, -1.95]),
    "start_x_m": np.float64(2.0),
    "end_x_m": np.float64(7.0),
}


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asanyarray(arr), allow_pickle=True)
    return buf.getvalue()


def raw_npy(shape, descr: str = "<f8", data: bytes = b"", fortran: bool = False, version=(1, 0)) -> bytes:
    """A .npy member whose header says ``shape`` and ``descr``, followed by ``data`` (any length)."""
    buf = io.BytesIO()
    d = {"descr": descr, "fortran_order": fortran, "shape": tuple(shape)}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(buf, d)
    else:
        np.lib.format.write_array_header_2_0(buf, d)
    return buf.getvalue() + data


def write_zip(path: Path, members, compression=zipfile.ZIP_STORED) -> Path:
    """``members``: (name, bytes) pairs, names as stored (``heights_m.npy``); duplicates are written as given."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns on a duplicate name
        with zipfile.ZipFile(path, "w", compression) as zf:
            for name, data in members:
                zf.writestr(name, data)
    return path


def write_map(path: Path, compression=zipfile.ZIP_STORED, drop=(), **override) -> Path:
    """The valid map with members overridden (an array, or raw bytes of a .npy member) or dropped."""
    members = {**VALID_MEMBERS, **override}
    return write_zip(path, [(k + ".npy", v if isinstance(v, bytes) else npy(v))
                            for k, v in members.items() if k not in drop], compression)


def test_the_valid_map_loads_and_save_map_round_trips(tmp_path):
    t = load_map(write_map(tmp_path / "ok.npz"))
    assert t.heights_m.shape == GRID.shape and t.start_x_m == 2.0 and t.end_x_m == 7.0
    back = load_map(save_map(t, tmp_path / "again.npz"))
    np.testing.assert_array_equal(back.heights_m, t.heights_m)
    assert (back.cell_size_m, back.origin_xy_m, back.start_x_m, back.end_x_m) == (
        t.cell_size_m, t.origin_xy_m, t.start_x_m, t.end_x_m)
    assert load_map(write_map(tmp_path / "noend.npz", drop=("end_x_m",))).end_x_m == pytest.approx(7.9)


# ---- item 8: the size check before the data is read


def _deflated_bomb(path: Path, n: int) -> Path:
    """A real decompression bomb: n x n float64 zeros, deflated (n = 4100: 134 MB in about 130 kB)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("heights_m.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (n, n)})
            row = bytes(8 * n * 64)
            for i in range(0, n, 64):
                f.write(row[: 8 * n * min(64, n - i)])
        for k in ("cell_size_m", "origin_xy_m", "start_x_m"):
            zf.writestr(k + ".npy", npy(VALID_MEMBERS[k]))
    return path


@pytest.mark.parametrize("kind", ["header-claims-20000x20000", "deflated-4100x4100"])
def test_a_too_large_map_is_refused_from_its_header_before_its_data(tmp_path, kind):
    """Item 8: a map whose heights expand past the grid's limits is refused from the member's header, in
    milliseconds and without allocating the array (before: 18.5 s and 3.4 GB for 20000^2 cells)."""
    if kind.startswith("header"):
        path = write_map(tmp_path / "claims.npz", heights_m=raw_npy((20000, 20000), data=bytes(4096)))
    else:
        path = _deflated_bomb(tmp_path / "bomb.npz", 4100)
        assert path.stat().st_size < 1_000_000
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(ValueError) as info:
            load_map(path)
        elapsed = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    msg = one_line_error(info.value, path)
    assert "too large" in msg and "(not read)" in msg, msg
    assert elapsed < 1.0
    assert peak < 8 * 2**20, f"{peak / 2**20:.0f} MB traced"  # the array is 134 MB / 3.2 GB


def test_a_map_file_past_the_byte_limit_is_refused_before_it_is_opened(tmp_path):
    from wheelleg.deploy.map_preview import MAX_MAP_BYTES

    path = tmp_path / "huge.npz"
    with open(path, "wb") as f:
        f.truncate(MAX_MAP_BYTES + 1)  # sparse: no disk used
    msg = one_line_error(pytest.raises(ValueError, load_map, path).value, path)
    assert "too large" in msg and str(MAX_MAP_BYTES) in msg


# ---- item 9: members of the wrong shape or type


BAD_MEMBERS = [
    ("start-as-text", {"start_x_m": np.array("0")}, "start_x_m"),
    ("start-of-shape-3", {"start_x_m": np.zeros(3)}, "start_x_m"),
    ("start-as-date", {"start_x_m": np.array("2020-01-01", dtype="datetime64[D]")}, "start_x_m"),
    ("cell-of-shape-2", {"cell_size_m": np.array([0.1, 0.1])}, "cell_size_m"),
    ("cell-as-bool", {"cell_size_m": np.array(True)}, "cell_size_m"),
    ("cell-as-object", {"cell_size_m": np.array([0.1], dtype=object)}, "cell_size_m"),
    ("origin-of-shape-3", {"origin_xy_m": np.zeros(3)}, "origin_xy_m"),
    ("origin-as-text", {"origin_xy_m": np.array(["0", "-1.95"])}, "origin_xy_m"),
    ("origin-scalar", {"origin_xy_m": np.float64(0.0)}, "origin_xy_m"),
    ("end-as-text", {"end_x_m": np.array("7")}, "end_x_m"),
    ("end-misspelt", {"end_x": np.float64(7.0)}, "end_x"),
    ("heights-1d", {"heights_m": np.zeros(100)}, "heights_m"),
    ("heights-complex", {"heights_m": GRID.astype(complex)}, "heights_m"),
    ("heights-structured", {"heights_m": np.zeros((40, 100), dtype=[("z", "<f8")])}, "heights_m"),
]


@pytest.mark.parametrize("override,fragment", [b[1:] for b in BAD_MEMBERS], ids=[b[0] for b in BAD_MEMBERS])
def test_map_members_of_the_wrong_shape_or_type_are_refused_naming_the_file_and_member(tmp_path, override, fragment):
    """Item 9: each member's shape and dtype come from its header: real numbers only (no text, bool, date,
    object), scalars as scalars, the origin as two numbers; an unknown member (a misspelt ``end_x_m``) is refused
    rather than ignored (before: TypeError, AttributeError, or ``start_x_m='0'`` accepted)."""
    path = write_map(tmp_path / "bad.npz", **override)
    msg = one_line_error(pytest.raises(ValueError, load_map, path).value, path)
    assert fragment in msg, msg


def test_a_npy_file_named_npz_and_a_file_that_is_no_zip_are_refused(tmp_path):
    npy_file = tmp_path / "heights.npz"
    npy_file.write_bytes(npy(GRID))  # np.load returns an array, not an archive: its .files was an AttributeError
    text = tmp_path / "text.npz"
    text.write_text("heights_m,0,0\n")
    for path in (npy_file, text):
        msg = one_line_error(pytest.raises(ValueError, load_map, path).value, path)
        assert "not a .npz archive" in msg


@pytest.mark.parametrize("override", [
    {"start_x_m": np.zeros(3)},  # internal error: TypeError before
    {"start_x_m": np.array("2")},  # accepted before
    {"cell_size_m": np.array([0.1, 0.1])},  # internal error: TypeError before
], ids=["start-shape-3", "start-text", "cell-shape-2"])
def test_deploy_refuses_a_bad_map_on_one_line_with_exit_2(tmp_path, capsys, override):
    path = write_map(tmp_path / "bad.npz", **override)
    rc = main(["deploy", "--controller", "mpc", "--map", str(path), "--sim", "--duration", "0.1",
               "--channel", channel()])
    line = error_line(capsys)
    assert rc == 2 and str(path) in line and next(iter(override)) in line


def test_deploy_refuses_a_npy_named_npz_on_one_line(tmp_path, capsys):
    path = tmp_path / "heights.npz"
    path.write_bytes(npy(GRID))
    rc = main(["deploy", "--controller", "mpc", "--map", str(path), "--sim", "--duration", "0.1",
               "--channel", channel()])
    assert rc == 2 and "not a .npz archive" in error_line(capsys)


# ------------------------------------------------------------------------------------------------------
# ONNX policies: a tiny graph with chosen metadata


def tiny_onnx_model(in_dim: int, meta=()) -> onnx.ModelProto:
    """obs (n, in_dim) -> zeros (n, 4): a policy that holds the cylinders, with metadata ``meta`` (key, value)."""
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "W"], ["action"])], "tiny",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["n", in_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["n", 4])],
        initializer=[numpy_helper.from_array(np.zeros((in_dim, 4), np.float32), "W")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    for key, value in meta:
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    return model


def tiny_onnx(path: Path, in_dim: int, meta=()) -> Path:
    path.write_bytes(tiny_onnx_model(in_dim, meta).SerializeToString())
    return path


def spec_onnx(path: Path, spec: dict, in_dim: int | None = None, key: str = ONNX_METADATA_KEY) -> Path:
    """A tiny policy with ``spec`` as its filter metadata, its input as wide as the spec makes it."""
    if in_dim is None:
        n_preview = 4 * len(spec.get("preview_distances_m") or ())
        in_dim = 30 * (1 + len(spec["taus_s"])) + n_preview
    return tiny_onnx(path, in_dim, [(key, json.dumps(spec))])


def both_refuse(path: Path) -> str:
    """The policy refused by the evaluation's and the deployment's loaders alike, with the same message."""
    a = pytest.raises(ValueError, load_policy, path).value
    b = pytest.raises(ValueError, policy_env_requirements, path).value
    assert str(a) == str(b)
    return one_line_error(a, path)


# ---- item 11: one check of a policy's metadata for eval and deploy


FAR_PREVIEW = {"taus_s": [], "dt_s": 0.02, "preview_distances_m": [-1e9, 1e9]}


def test_a_policys_preview_distances_are_checked_alike_for_eval_and_deploy(tmp_path, capsys):
    """Item 11: preview distances of +-1e9 m: eval refused them (the env's +-10 m) but deploy ran the same file
    with rc 0; now the policy's loader refuses them for both, with the same line."""
    path = spec_onnx(tmp_path / "far.onnx", FAR_PREVIEW)
    assert "within +-10 m" in both_refuse(path)
    flat = write_map(tmp_path / "flat.npz")
    rc = main(["deploy", "--controller", f"policy:{path}", "--map", str(flat), "--sim", "--duration", "0.1",
               "--channel", channel()])
    deploy_line = error_line(capsys)
    assert rc == 2
    rc = main(["eval", "--controller", f"policy:{path}", "--scenario", "course-paper", "--max-episode-s", "0.2"])
    assert rc == 2 and error_line(capsys) == deploy_line


def test_the_preview_limits_are_the_envs(tmp_path):
    """The policy's check and the env's accept and refuse the same distances at the limits."""
    import gymnasium as gym

    import wheelleg_env  # noqa: F401
    from wheelleg.learned.history import MAX_PREVIEW_DISTANCE_M, MAX_PREVIEW_POINTS, check_preview_distances

    cases = [([-MAX_PREVIEW_DISTANCE_M, MAX_PREVIEW_DISTANCE_M], True), ([0.5, MAX_PREVIEW_DISTANCE_M + 0.01], False),
             (list(np.linspace(0, 2, MAX_PREVIEW_POINTS)), True),
             (list(np.linspace(0, 2, MAX_PREVIEW_POINTS + 1)), False), ([0.5, float("nan")], False)]
    for distances, ok in cases:
        try:
            gym.make("WheelLeg-InSitu-v0", terrain_preview=True, terrain_preview_distances_m=distances).close()
            env_ok = True
        except ValueError:
            env_ok = False
        try:
            check_preview_distances(distances)
            mine = True
        except ValueError:
            mine = False
        assert env_ok == mine == ok, (distances[:3], len(distances))


def test_map_preview_refuses_distances_the_env_refuses():
    from wheelleg.deploy.map_preview import MapPreview

    terrain = from_array(GRID, 0.1, (0.0, -1.95), start_x_m=2.0, end_x_m=7.0)
    MapPreview(object(), terrain, (0.25, 0.5))
    for bad in ((-1e9, 1e9), (), (0.5, float("inf")), ("0.5",)):
        with pytest.raises(ValueError, match="within"):
            MapPreview(object(), terrain, bad)


def test_a_huge_metadata_array_gets_a_short_error(tmp_path, capsys):
    """Item 11: a metadata array of 2e6 values was quoted whole (a 21.5 MB line); now the spec's size is checked
    before it is parsed and every quotation is capped."""
    text = '{"taus_s": [], "dt_s": 0.02, "preview_distances_m": [' + ",".join(["0.5"] * 2_000_000) + "]}"
    path = tiny_onnx(tmp_path / "huge.onnx", 38, [(ONNX_METADATA_KEY, text)])
    msg = both_refuse(path)
    assert "characters (not parsed)" in msg and len(msg) < 500
    rc = main(["deploy", "--controller", f"policy:{path}", "--sim", "--duration", "0.1", "--channel", channel()])
    assert rc == 2 and len(error_line(capsys)) < 500


RESIDUAL_ON_PID = {"taus_s": [], "dt_s": 0.02, "residual": {"base": "pid", "scale": 0.5, "heave": False}}


@pytest.mark.parametrize("key", ["wheelleg.obs_filters", "wheelleg.obsfilter", "Wheelleg.obs_filter",
                                 "wheelleg.residual"])
def test_an_unknown_wheelleg_metadata_key_is_refused(tmp_path, key):
    """Item 11: a residual policy (its input is the robot's 30 values either way) whose key is misspelt ran as
    the bare network, without its base controller; now any ``wheelleg*`` key but the one written is refused."""
    good = spec_onnx(tmp_path / "good.onnx", RESIDUAL_ON_PID)
    assert load_policy(good).residual is not None
    path = spec_onnx(tmp_path / "misspelt.onnx", RESIDUAL_ON_PID, key=key)
    msg = both_refuse(path)
    assert "unknown metadata key" in msg and key in msg and ONNX_METADATA_KEY in msg


@pytest.mark.parametrize("spec,fragment", [
    ({**RESIDUAL_ON_PID, "residual": None, "residuals": RESIDUAL_ON_PID["residual"]}, "unknown key"),
    ({"taus_s": [0.2], "dt_s": "0.02"}, "control period"),
    ({"taus_s": ["0.2"], "dt_s": 0.02}, "time constants"),
    ({"taus_s": [0.2], "dt_s": 0.02, "preview_distances_m": ["0.5"]}, "preview distances"),
    ({"taus_s": [0.2], "dt_s": True}, "control period"),
], ids=["misspelt-residual", "period-as-text", "tau-as-text", "preview-as-text", "period-as-bool"])
def test_a_spec_with_an_unknown_key_or_numbers_as_text_is_refused(tmp_path, spec, fragment):
    spec = {k: v for k, v in spec.items() if v is not None}
    in_dim = 30 * 2 + (4 if "preview_distances_m" in spec else 0) if spec["taus_s"] else 30
    path = spec_onnx(tmp_path / "bad.onnx", spec, in_dim=in_dim)
    assert fragment in both_refuse(path)


def test_a_spec_key_given_twice_is_refused(tmp_path):
    text = '{"taus_s": [0.2], "dt_s": 0.02, "taus_s": [0.5]}'
    path = tiny_onnx(tmp_path / "twice.onnx", 60, [(ONNX_METADATA_KEY, text)])
    assert "given twice" in both_refuse(path)
    path = tiny_onnx(tmp_path / "twice-key.onnx", 60, [(ONNX_METADATA_KEY, '{"taus_s": [0.2], "dt_s": 0.02}')] * 2)
    assert "given twice" in both_refuse(path)


# ---- item 12: the compute budget in lock-step


class SlowHold:
    """A predictor that holds the cylinders after ``delay_s`` of compute (a slow policy, without the policy)."""

    def __init__(self, delay_s: float):
        self.delay_s = delay_s

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        time.sleep(self.delay_s)
        return np.zeros(4, np.float32), state


def test_lockstep_checks_and_reports_the_compute_budget():
    """Item 12: in lock-step a tick never makes the loop late (simulated time waits), so a controller of 25 ms
    per 20 ms tick reported "overruns 0"; the compute per tick is now counted against the period."""
    from wheelleg.deploy.runner import RunnerConfig
    from wheelleg.deploy.sil import sil_session

    with sil_session(SlowHold(0.025), channel=channel(), config=RunnerConfig(duration_s=0.3, handle_sigint=False)
                     ) as session:
        r = session.run()
    assert r["end_reason"] == "duration" and r["sim_mode"] == "lockstep"
    assert r["loop_overruns"] == 0  # lock-step cannot show it
    assert r["compute_overruns"] >= r["controlled_ticks"] == 15
    assert r["compute_p99_ms"] > 25.0 and r["compute_budget_ms"] == 20.0
    assert r["timing"]["controller_ms"]["n"] == 15 and r["timing"]["controller_ms"]["p50"] >= 25.0
    warning = r["compute_warning"]
    assert "p99" in warning and "20 ms control period" in warning and "\n" not in warning


def test_deploy_sim_warns_on_one_line_when_the_compute_p99_exceeds_the_period(tmp_path, capsys, monkeypatch):
    from wheelleg.learned.policy import OnnxPolicy

    policy = tiny_onnx(tmp_path / "hold.onnx", 30)
    fast = OnnxPolicy.model_action

    def slow(self, features):
        time.sleep(0.025)
        return fast(self, features)

    monkeypatch.setattr(OnnxPolicy, "model_action", slow)
    report = tmp_path / "run.json"
    rc = main(["deploy", "--controller", f"policy:{policy}", "--sim", "--duration", "0.3", "--channel", channel(),
               "--json", str(report)])
    out, err = capsys.readouterr()
    assert rc == 0
    warnings_ = [ln for ln in err.splitlines() if "warning:" in ln]
    assert len(warnings_) == 1 and "compute p99" in warnings_[0] and "20 ms control period" in warnings_[0], err
    assert "compute overruns" in out
    r = json.loads(report.read_text())
    assert r["compute_overruns"] >= 15 and r["compute_p99_ms"] > 20.0 and r["compute_warning"]


# ------------------------------------------------------------------------------------------------------
# fuzz: >= 1,000 generated bad files per loader


def _edit(rng: np.random.Generator, word: str, alphabet: str = string.ascii_lowercase + "_.") -> str:
    """``word`` with one random edit (insert, delete, substitute, swap, case) - never ``word`` itself."""
    while True:
        i = int(rng.integers(0, len(word)))
        op = int(rng.integers(0, 5))
        c = alphabet[int(rng.integers(0, len(alphabet)))]
        if op == 0:
            out = word[:i] + c + word[i:]
        elif op == 1 and len(word) > 1:
            out = word[:i] + word[i + 1:]
        elif op == 2:
            out = word[:i] + c + word[i + 1:]
        elif op == 3 and i + 1 < len(word):
            out = word[:i] + word[i + 1] + word[i] + word[i + 2:]
        else:
            out = word[:i] + word[i].upper() + word[i + 1:]
        if out != word:
            return out


def _pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(0, len(seq)))]


_BAD_DTYPES = [np.bool_, np.complex64, np.complex128, "<U4", "S4", "datetime64[s]", "timedelta64[ms]", object,
               [("a", "<f8"), ("b", "<i4")], "V8"]
_SCALAR_SHAPES = [(1,), (3,), (2, 2), (0,), (1, 1)]
_ORIGIN_SHAPES = [(), (1,), (3,), (2, 1), (0,), (1, 2)]
_HEIGHT_SHAPES = [(), (5,), (2, 3, 4), (1, 50), (50, 1), (0, 50), (10001, 2)]


def _array_of(rng, shape, dtype) -> np.ndarray:
    if dtype is object:
        a = np.empty(shape, dtype=object)
        a[...] = 1.0
        return a
    return np.zeros(shape, dtype=dtype)


def _bad_map_case(rng: np.random.Generator):
    """One bad map file: (category, members as (name, bytes) pairs or whole-file bytes, compression)."""
    members = {k + ".npy": npy(v) for k, v in VALID_MEMBERS.items()}  # by the name stored in the zip
    keys = list(VALID_MEMBERS)
    compression = _pick(rng, [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED])
    cat = _pick(rng, ["missing", "unknown", "dtype", "shape", "claimed", "header", "size", "values", "zip"])
    key = _pick(rng, keys)
    if cat == "missing":
        for k in rng.choice(MAP_KEYS, size=int(rng.integers(1, 5)), replace=False):
            del members[f"{k}.npy"]
    elif cat == "unknown":
        name = _pick(rng, [_edit(rng, key), _edit(rng, key) + ".npy", "x/", "heights_m.npy/", "meta.json",
                           key + ".npz", "__MACOSX/" + key + ".npy"])
        members[name] = npy(np.float64(1.0))
    elif cat == "dtype":
        shape = {"heights_m": GRID.shape, "origin_xy_m": (2,)}.get(key, ())
        members[key + ".npy"] = npy(_array_of(rng, shape, _pick(rng, _BAD_DTYPES)))
    elif cat == "shape":
        shapes = {"heights_m": _HEIGHT_SHAPES, "origin_xy_m": _ORIGIN_SHAPES}.get(key, _SCALAR_SHAPES)
        members[key + ".npy"] = npy(np.zeros(_pick(rng, shapes)))
    elif cat == "claimed":  # the header claims far more than the file holds (and than a map may)
        if key == "heights_m":
            big = int(rng.integers(10_001, 10**6))
            shape = _pick(rng, [(big, int(rng.integers(2, 10**6))), (int(rng.integers(2001, 10_000)),) * 2,
                                (int(rng.integers(2, 10**6)), big)])
        else:
            shape = (int(10 ** rng.uniform(3, 12)),)
        members[key + ".npy"] = raw_npy(shape, _pick(rng, ["<f8", "<f4", ">i8"]), bytes(int(rng.integers(0, 4096))),
                               fortran=bool(rng.integers(0, 2)), version=_pick(rng, [(1, 0), (2, 0)]))
    elif cat == "header":
        key += ".npy"
        good = members[key]
        magic_len = 8
        choice = int(rng.integers(0, 7))
        if choice == 0:  # not the magic string
            members[key] = bytes(rng.integers(0, 256, 6, dtype=np.uint8)) + good[6:]
        elif choice == 1:  # an unknown format version
            v = _pick(rng, [(3, 0), (0, 1), (9, 9), (1, 1), (2, 5)])
            members[key] = good[:6] + bytes(v) + good[magic_len:]
        elif choice == 2:  # a header length past what numpy reads
            members[key] = good[:magic_len] + struct.pack("<H", 0xFFFF) + b"{" * 200
        elif choice == 3:  # a header that is no Python literal
            text = "".join(_pick(rng, list(string.printable[:94])) for _ in range(int(rng.integers(1, 80))))
            hdr = text.encode("latin1").ljust(118) + b"\n"
            members[key] = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr
        elif choice == 4:  # a dict with a key missing or extra
            d = _pick(rng, ["{'descr': '<f8', 'fortran_order': False}", "{'descr': '<f8', 'shape': ()}",
                            "{'descr': '<f8', 'fortran_order': False, 'shape': (), 'x': 1}",
                            "{'descr': '<f8', 'fortran_order': 'no', 'shape': ()}"])
            hdr = d.encode().ljust(118) + b"\n"
            members[key] = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr + bytes(8)
        elif choice == 5:  # a descr numpy does not know, or a shape that is no tuple of ints
            d = _pick(rng, ["{'descr': '<f9', 'fortran_order': False, 'shape': ()}",
                            "{'descr': 'nonsense', 'fortran_order': False, 'shape': ()}",
                            "{'descr': '<f8', 'fortran_order': False, 'shape': [2]}",
                            "{'descr': '<f8', 'fortran_order': False, 'shape': (2.5,)}",
                            "{'descr': '<f8', 'fortran_order': False, 'shape': 'x'}"])
            hdr = d.encode().ljust(118) + b"\n"
            members[key] = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr + bytes(16)
        else:  # a negative dimension
            members[key] = raw_npy((-int(rng.integers(1, 10**6)),) + ((3,) if key == "heights_m.npy" else ()),
                                   data=bytes(64))
    elif cat == "size":  # the member holds fewer or more bytes than its header says
        key += ".npy"
        good = members[key]
        k = int(rng.integers(1, 9))
        members[key] = good[:-k] if rng.integers(0, 2) else good + bytes(rng.integers(0, 256, k, dtype=np.uint8))
    elif cat == "values":  # well-formed members whose values from_array refuses
        choice = int(rng.integers(0, 6))
        if choice == 0:
            h = GRID.copy()
            h[int(rng.integers(0, 40)), int(rng.integers(0, 100))] = _pick(rng, [np.nan, np.inf, -np.inf, 500.0])
            members["heights_m.npy"] = npy(h)
        elif choice == 1:
            members["cell_size_m.npy"] = npy(np.float64(_pick(rng, [0.0, -0.1, np.nan, np.inf, 11.0, 0.001, 1e308])))
        elif choice == 2:
            o = np.array([0.0, -1.95])
            o[int(rng.integers(0, 2))] = _pick(rng, [np.nan, np.inf, -np.inf])
            members["origin_xy_m.npy"] = npy(o)
        elif choice == 3:  # the start off the field (or not a number)
            members["start_x_m.npy"] = npy(np.float64(_pick(rng, [-5.0, 100.0, np.nan, np.inf, 9.0])))
        elif choice == 4:  # the end before the start, or off the field
            members["end_x_m.npy"] = npy(np.float64(_pick(rng, [1.0, 50.0, np.nan, -np.inf])))
        else:  # the driving line y = 0 off the field: the robot's path does not lie on it
            members["origin_xy_m.npy"] = npy(np.array([0.0, _pick(rng, [0.5, 3.0, -10.0])]))
    else:  # zip-level damage
        data = io.BytesIO()
        write_zip(data, list(members.items()), compression)
        whole = data.getvalue()
        choice = int(rng.integers(0, 8))
        if choice == 0:
            return cat, whole[: int(rng.integers(0, len(whole)))], compression
        if choice == 1:
            return cat, bytes(rng.integers(0, 256, int(rng.integers(0, 2000)), dtype=np.uint8)), compression
        if choice == 2:
            return cat, npy(_pick(rng, [GRID, np.float64(1.0), np.zeros(3)])), compression  # a .npy, not a zip
        if choice == 3:  # a member twice
            return cat, [*members.items(), (key + ".npy", members[key + ".npy"])], compression
        if choice == 4:  # more members than a map has
            extra = [(f"{_edit(rng, key)}{i}.npy", npy(np.float64(i))) for i in range(int(rng.integers(12, 40)))]
            return cat, [*members.items(), *extra], compression
        # the central directory's compression method (unsupported) or flags (encrypted), or its size
        cd = whole.rfind(b"PK\x01\x02", 0, len(whole) - 22)
        b = bytearray(whole)
        if choice == 5:
            b[cd + 10:cd + 12] = struct.pack("<H", _pick(rng, [99, 7, 6, 1, 97]))
        elif choice == 6:
            b[cd + 8:cd + 10] = struct.pack("<H", 0x1 | int.from_bytes(b[cd + 8:cd + 10], "little"))
        else:
            eocd = whole.rfind(b"PK\x05\x06")
            b[eocd + 12:eocd + 16] = struct.pack("<I", int(rng.integers(2**16 + 1, 2**32)))
        return cat, bytes(b), compression
    return cat, list(members.items()), compression


def _write_case(path: Path, content, compression) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        write_zip(path, content, compression)
    return path


def test_fuzz_map_files(tmp_path):
    """1,200 generated bad maps (seeded): each refused with a one-line ValueError naming the file, none an
    internal error, and none holding more than 2x the largest map accepted (MAX_CELLS float64 heights) while it
    is refused (tracemalloc's peak)."""
    rng = np.random.default_rng(8)
    limit = 2 * 8 * MAX_CELLS
    peaks, counts = [], {}
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TerrainWarning of a steep cell is not the point here
        tracemalloc.start()
        try:
            for i in range(1200):
                cat, content, compression = _bad_map_case(rng)
                path = _write_case(tmp_path / f"bad-{i:04d}-{cat}.npz", content, compression)
                tracemalloc.reset_peak()
                base = tracemalloc.get_traced_memory()[0]
                try:
                    load_map(path)
                except Exception as exc:  # noqa: BLE001 - what it is, is the test
                    one_line_error(exc, path, limit=700)
                else:
                    pytest.fail(f"case {i} ({cat}) loaded")
                peaks.append(tracemalloc.get_traced_memory()[1] - base)
                counts[cat] = counts.get(cat, 0) + 1
                path.unlink()
        finally:
            tracemalloc.stop()
    elapsed = time.perf_counter() - t0
    print(f"map fuzz: {len(peaks)} files in {elapsed:.1f} s, peak {max(peaks) / 2**20:.2f} MB traced, {counts}")
    assert len(peaks) >= 1000 and len(counts) == 9
    assert max(peaks) <= limit
    assert elapsed < 45


def test_fuzz_map_byte_flips_load_or_fail_cleanly(tmp_path):
    """Random bytes flipped in valid maps (which may leave one valid): a Terrain, or a clean one-line refusal."""
    rng = np.random.default_rng(9)
    good = [write_map(tmp_path / f"good-{c}.npz", c).read_bytes() for c in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED)]
    refused = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(300):
            b = bytearray(_pick(rng, good))
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
            path = tmp_path / f"flip-{i:03d}.npz"
            path.write_bytes(bytes(b))
            try:
                load_map(path)
            except Exception as exc:  # noqa: BLE001
                one_line_error(exc, path, limit=700)
                refused += 1
    assert refused > 150


# ---- ONNX metadata


BASE_SPECS = [
    ({"taus_s": [0.2], "dt_s": 0.02}, 60),
    ({"taus_s": [], "dt_s": 0.02, "preview_distances_m": [0.25, 0.5, 1.0]}, 42),
    ({"taus_s": [0.2, 0.5], "dt_s": 0.02, "preview_distances_m": [-0.2, 0.0, 0.5, 1.0]}, 106),
]
_BAD_VALUES = {
    "taus_s": ['"0.2"', "0.2", '{"a": 1}', "[[0.2]]", "[true]", '["0.2"]', "null", "[" + ",".join(["0.2"] * 17) + "]",
               "[-0.1]", "[0]", "[NaN]", "[Infinity]", "[1e400]", "[" + "9" * 400 + "]", "true", "[]"],
    "dt_s": ['"0.02"', "true", "[0.02]", "null", "0", "-0.02", "NaN", "Infinity", "{}", "1e400", "-" + "9" * 400],
    "preview_distances_m": ["[]", '"0.5"', "[0.5, 0.25]", "[0.5, 0.5]", "[11.0]", "[-1e9, 1e9]", "[NaN]",
                            "[" + ",".join(str(0.01 * i) for i in range(201)) + "]", '["0.5"]', "[true]", "[[0.5]]",
                            '{"a": 1}', "0.5", "[-10.5, 0]", "[1e400]"],
    "residual": ['"mpc"', "1", "[]", '{"base": "magic"}', '{"base": "pid", "scale": 0}', '{"base": "pid", "scal": 1}',
                 '{"base": "pid", "heave": "yes"}', '{"base": "pid", "base_params": {"nope": 1}}', '{"base": "mpc"}',
                 '{"base": "pid", "scale": "0.5"}', '{"base": "pid", "part": "left"}', '{"base": ["pid"]}'],
}


def _json_with(spec: dict, key: str, raw: str) -> str:
    """``spec`` as JSON with ``key``'s value replaced by the raw JSON text ``raw``."""
    parts = [f"{json.dumps(k)}: {raw if k == key else json.dumps(v)}" for k, v in spec.items()]
    if key not in spec:
        parts.append(f"{json.dumps(key)}: {raw}")
    return "{" + ", ".join(parts) + "}"


def _bad_onnx_case(rng: np.random.Generator):
    """One bad policy: (category, input width, metadata pairs, whether policy_env_requirements refuses it too)."""
    spec, width = _pick(rng, BASE_SPECS)
    good = json.dumps(spec)
    cat = _pick(rng, ["key", "json", "type", "member", "unknown", "missing", "twice", "size", "graph"])
    meta = [(ONNX_METADATA_KEY, good)]
    if cat == "key":  # a misspelt or unknown wheelleg key, with or without the right one
        key = _pick(rng, ["wheelleg." + _edit(rng, "obs_filter"), "WHEELLEG.obs_filter", "Wheelleg.obs_filter",
                          "wheelleg_obs_filter", "wheelleg.version", "wheelleg.residual", "wheelleg.",
                          "wheelleg.obs_filter ", "wheelleg.obs_filters"])
        meta = [(key, good)] + (meta if rng.integers(0, 2) else [])
        rng.shuffle(meta)
    elif cat == "json":  # not JSON
        choice = int(rng.integers(0, 4))
        if choice == 0:
            text = good[: int(rng.integers(0, len(good)))]
        elif choice == 1:
            text = "".join(_pick(rng, list(string.printable)) for _ in range(int(rng.integers(1, 200))))
            text = "#" + text  # never valid JSON
        elif choice == 2:
            text = "[" * int(rng.integers(50, 60_000))
        else:
            text = good.replace(":", _pick(rng, ["=", " ", ";"]), 1)
        meta = [(ONNX_METADATA_KEY, text)]
    elif cat == "type":  # JSON, but not an object
        meta = [(ONNX_METADATA_KEY, _pick(rng, ["[]", "1", '"x"', "null", "true", json.dumps([spec]),
                                              json.dumps(good)]))]
    elif cat == "member":  # one member of the wrong type or out of its limits
        key = _pick(rng, list(_BAD_VALUES))
        raw = _pick(rng, _BAD_VALUES[key])
        if key == "taus_s" and raw == "[]" and ("preview_distances_m" in spec):
            raw = "[0]"  # an empty list is a preview policy's right
        meta = [(ONNX_METADATA_KEY, _json_with(spec, key, raw))]
    elif cat == "unknown":  # a key inside the JSON that the spec does not have
        key = _pick(rng, [_edit(rng, _pick(rng, ["taus_s", "dt_s", "preview_distances_m", "residual"])), "x", "",
                          "comment", "TAUS_S"])
        meta = [(ONNX_METADATA_KEY, _json_with(spec, key, _pick(rng, ["1", "[0.2]", "null", '"x"'])))]
    elif cat == "missing":
        drop = _pick(rng, ["taus_s", "dt_s"])
        meta = [(ONNX_METADATA_KEY, json.dumps({k: v for k, v in spec.items() if k != drop}))]
    elif cat == "twice":
        key = _pick(rng, list(spec))
        meta = [(ONNX_METADATA_KEY, good[:-1] + f", {json.dumps(key)}: {json.dumps(spec[key])}}}")]
    elif cat == "size":  # past the spec's size limit (one of them two million values)
        n = int(rng.integers(17_000, 40_000))
        meta = [(ONNX_METADATA_KEY, _json_with(spec, "preview_distances_m", "[" + ",".join(["0.5"] * n) + "]"))]
    else:  # a valid spec the graph does not take: only the policy's loader sees the graph
        other = _pick(rng, [s for s in BASE_SPECS if s[1] != width])[0]
        return cat, width, [(ONNX_METADATA_KEY, json.dumps(other))], False
    return cat, width, meta, True


def _status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            return next((int(ln.split()[1]) for ln in f if ln.startswith(field + ":")), None)
    except OSError:
        return None


def _peak_rss_from_now() -> int:
    """Start measuring the process's peak resident memory from now; its resident memory now (bytes). On Linux the
    peak (VmHWM) is reset to it; elsewhere the peak so far stays, and :func:`_peak_rss` overstates."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    now = _status_kb("VmRSS")
    return now * 1024 if now is not None else _peak_rss()


def _peak_rss() -> int:
    """The process's peak resident memory (bytes) since :func:`_peak_rss_from_now`, or since it started."""
    peak = _status_kb("VmHWM")
    return peak * 1024 if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def onnx_fuzz(directory: str, n: int = 1200, seed: int = 11) -> dict:
    """Generate ``n`` bad policies in ``directory`` and load each with both loaders: the figures and the first
    failures (run in its own process by the test, so that its peak memory is the loaders')."""
    from wheelleg.learned.policy import OnnxPolicy

    d = Path(directory)
    # warm up both loaders and onnxruntime on valid files first: the peak after is what the bad files cost
    for spec, width in BASE_SPECS:
        ok = tiny_onnx(d / "ok.onnx", width, [(ONNX_METADATA_KEY, json.dumps(spec))])
        OnnxPolicy(ok), policy_env_requirements(ok)
    rss0 = _peak_rss_from_now()
    rng = np.random.default_rng(seed)
    huge = _json_with(BASE_SPECS[0][0], "preview_distances_m", "[" + ",".join(["0.5"] * 2_000_000) + "]")
    cases = [("size", BASE_SPECS[0][1], [(ONNX_METADATA_KEY, huge)], True)]  # the 2e6 values, once
    failures, counts, longest = [], {}, 0
    t0 = time.perf_counter()
    for i in range(n):
        cat, width, meta, both = cases.pop() if cases else _bad_onnx_case(rng)
        path = tiny_onnx(d / f"bad-{i:04d}-{cat}.onnx", width, meta)
        try:
            messages = []
            for fn in (OnnxPolicy, policy_env_requirements) if both else (OnnxPolicy,):
                try:
                    fn(path)
                except Exception as exc:  # noqa: BLE001 - what it is, is the test
                    messages.append(one_line_error(exc, path))
                else:
                    raise AssertionError(f"{fn.__name__} accepted it: {meta[0][0]!r} {meta[0][1][:200]!r}")
            if both and messages[0] != messages[1]:
                raise AssertionError(f"the loaders differ: {messages}")
            longest = max(longest, *(len(m) - len(str(path)) for m in messages))
        except AssertionError as exc:
            failures.append(f"{i} {cat}: {str(exc)[:400]}")
        counts[cat] = counts.get(cat, 0) + 1
        path.unlink()
    return {"files": n, "seconds": time.perf_counter() - t0, "counts": counts, "failures": failures[:10],
            "n_failures": len(failures), "longest_message": longest,
            "rss_growth_bytes": _peak_rss() - rss0}


def test_fuzz_onnx_metadata(tmp_path):
    """1,200 generated policies with bad metadata keys, JSON text, types, limits and sizes (seeded), and valid
    specs the graph does not take: each refused by OnnxPolicy and, for the metadata, by policy_env_requirements
    with the same one-line ValueError naming the file; no internal error; the process's peak memory grows by at
    most 2x the largest policy file accepted (its own process: onnxruntime's memory is not Python's)."""
    from wheelleg.learned.policy import MAX_POLICY_BYTES

    code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); import test_deploy_doors_hardening as t; "
            f"print(json.dumps(t.onnx_fuzz({str(tmp_path)!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"onnx fuzz: {r['files']} files in {r['seconds']:.1f} s, peak RSS growth "
          f"{r['rss_growth_bytes'] / 2**20:.1f} MB, longest message {r['longest_message']} + path, {r['counts']}")
    assert r["n_failures"] == 0, r["failures"]
    assert r["files"] >= 1000 and len(r["counts"]) == 9
    assert r["rss_growth_bytes"] <= 2 * MAX_POLICY_BYTES
    assert r["seconds"] < 45
