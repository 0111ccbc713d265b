"""Field files under hostile input (the hardening issue, items 1-7, and a fuzz test): every bad .npy / .npz / .csv /
GeoTIFF is refused with one line naming the file (a ValueError), within bounded memory, never an internal error;
``--origin`` takes any float (``-1e6``); ``--fill-nodata`` never fills an infinite height."""

from __future__ import annotations

import io
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from wheelleg_env.terrain import files as F

#: The loader's own accepted limit (bytes): MAX_FILE_SAMPLES heights as float64. Memory is bounded by twice it.
ACCEPTED_BYTES = F.MAX_FILE_SAMPLES * 8


def _ridges(nrow: int = 60, ncol: int = 200) -> np.ndarray:
    x = np.linspace(0.0, 20.0, ncol)
    return np.tile(0.05 * np.sin(x), (nrow, 1))


def _npy_bytes(header: dict, data: bytes = b"") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + data


def _refusal(path: Path, **kwargs) -> str:
    """The one-line refusal of ``path``: a TerrainFileError naming it, no newline, no pickle advice."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.TerrainWarning)
        with pytest.raises(F.TerrainFileError) as info:
            F.from_file(path, **kwargs)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg and "allow_pickle" not in msg, msg
    return msg


def _peak_bytes(fn) -> int:
    """Peak bytes allocated (tracemalloc, numpy's arrays included) while ``fn`` runs."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def _cli(capsys, *argv: str) -> tuple[int, str]:
    from wheelleg.cli import main

    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


# --- 1. a .npy the header of which numpy cannot map --------------------------------------------------------------


@pytest.mark.parametrize("shape", [(-5, 10), (-60, -200), (2**70, -1)])
def test_npy_with_a_negative_shape_is_not_a_readable_npy(tmp_path, shape):
    path = tmp_path / "neg.npy"
    path.write_bytes(_npy_bytes({"descr": "<f8", "fortran_order": False, "shape": shape}, bytes(400)))
    msg = _refusal(path, cell_size_m=0.2)
    assert "not a readable .npy (" in msg and "negative" in msg


def test_empty_npy_is_not_a_readable_npy(tmp_path):
    path = tmp_path / "empty.npy"
    path.write_bytes(b"")
    msg = _refusal(path, cell_size_m=0.2)
    assert "not a readable .npy (" in msg and "empty" in msg


def test_cli_reports_a_bad_npy_as_the_users_mistake(tmp_path, capsys):
    neg, empty = tmp_path / "neg.npy", tmp_path / "empty.npy"
    neg.write_bytes(_npy_bytes({"descr": "<f8", "fortran_order": False, "shape": (-5, 10)}, bytes(400)))
    empty.write_bytes(b"")
    for path in (neg, empty):
        code, err = _cli(capsys, "eval", "--controller", "pid", "--terrain", str(path), "--cell-size", "0.2")
        assert code == 2, err
        assert err.count("\n") == 1 and "internal error" not in err and f"{path}: not a readable .npy (" in err


# --- 2. an .npz member's header is checked before any member's data is read -------------------------------------


def _npz_with_big_cell_member(path: Path, n_cell: int, heights: np.ndarray) -> Path:
    """A deflated .npz: ``heights_m`` and a ``cell_size_m`` member of ``n_cell`` values (streamed: small on disk)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("cell_size_m.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (n_cell,)})
            chunk = np.full(1 << 17, 0.2).tobytes()
            for i in range(0, n_cell, 1 << 17):
                f.write(chunk[: 8 * min(1 << 17, n_cell - i)])
        with zf.open("heights_m.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array(f, heights)
    return path


def test_npz_members_are_refused_from_their_headers(tmp_path):
    # 160 MB of cell sizes and 32 MB of heights decompressed, a few hundred kB on disk
    path = _npz_with_big_cell_member(tmp_path / "cells.npz", 20_000_000, np.zeros((2000, 2000)))
    assert path.stat().st_size < 2e6
    box: dict = {}
    peak = _peak_bytes(lambda: box.update(msg=_refusal(path)))
    assert "cell_size_m of shape (20000000,)" in box["msg"]
    assert peak < 5e6, f"{peak / 1e6:.0f} MB allocated: a member's data was read before every header was checked"


def test_npz_cell_member_of_a_huge_declared_size_is_never_allocated(tmp_path):
    # the header says 2e8 values (1.6 GB), the member holds none of them
    head = _npy_bytes({"descr": "<f8", "fortran_order": False, "shape": (200_000_000,)})
    path = tmp_path / "liar.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("heights_m.npy", _npy_bytes({"descr": "<f8", "fortran_order": False, "shape": (60, 200)},
                                                _ridges().tobytes()))
        zf.writestr("cell_size_m.npy", head)
    box: dict = {}
    peak = _peak_bytes(lambda: box.update(msg=_refusal(path)))
    assert "cell_size_m of shape (200000000,)" in box["msg"] and peak < 5e6


# --- 3. a CSV is read only up to the size limit ------------------------------------------------------------------


def test_csv_read_is_bounded_not_the_estimate(tmp_path, monkeypatch):
    monkeypatch.setattr(F, "MAX_FILE_SAMPLES", 10_000)
    path = tmp_path / "padded.csv"
    row = ",".join(["0"] * 100) + "\n"
    with open(path, "w") as f:  # the first line padded so that a size estimate from it passes
        f.write(row[:-1] + " " * 400_000 + "\n")
        f.write(row * 20_000)  # 2,000,000 samples (16 MB as float64)
    box: dict = {}
    peak = _peak_bytes(lambda: box.update(msg=_refusal(path, cell_size_m=0.2)))
    msg = box["msg"]
    assert "too large" in msg and "not read" not in msg and "more than 100 rows of 100" in msg, msg
    assert peak < 4e6, f"{peak / 1e6:.1f} MB allocated: the CSV was read past the limit"


def test_csv_at_the_limit_is_still_accepted(tmp_path, monkeypatch):
    monkeypatch.setattr(F, "MAX_FILE_SAMPLES", 60 * 200)
    path = tmp_path / "ok.csv"
    np.savetxt(path, _ridges(), delimiter=",")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.TerrainWarning)
        t = F.from_file(path, cell_size_m=0.2)
    assert t.source["file_shape"] == [60, 200]
    monkeypatch.setattr(F, "MAX_FILE_SAMPLES", 60 * 200 - 1)
    assert "too large: more than 59 rows of 200" in _refusal(path, cell_size_m=0.2)


def test_csv_with_one_endless_line_is_refused_without_reading_it_whole(tmp_path, monkeypatch):
    monkeypatch.setattr(F, "MAX_FILE_SAMPLES", 10_000)
    path = tmp_path / "line.csv"
    path.write_text(",".join(["0"] * 2_000_000))  # 4 MB, no newline
    box: dict = {}
    peak = _peak_bytes(lambda: box.update(msg=_refusal(path, cell_size_m=0.2)))
    assert "too large" in box["msg"] and "first row" in box["msg"] and peak < 4e6


# --- 4. every message names the file --------------------------------------------------------------------------


def _save_npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def test_npz_text_cell_size_names_the_file(tmp_path):
    msg = _refusal(_save_npz(tmp_path / "text.npz", heights_m=_ridges(), cell_size_m=np.array("abc")))
    assert "cell_size_m 'abc' is not a number" in msg


def test_npz_text_cell_size_that_is_a_number_is_still_read(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.TerrainWarning)
        t = F.from_file(_save_npz(tmp_path / "text.npz", heights_m=_ridges(), cell_size_m=np.array("0.2")))
    assert t.source["file_cell_size_m"] == 0.2


@pytest.mark.parametrize("member", ["cell_size_m", "heights_m"])
def test_npz_object_arrays_name_the_file_and_never_suggest_pickle(tmp_path, member):
    arrays = {"heights_m": _ridges(), "cell_size_m": np.array(0.2)}
    arrays[member] = arrays[member].astype(object)
    msg = _refusal(_save_npz(tmp_path / "obj.npz", **arrays))
    assert "dtype object" in msg


def test_npy_object_array_and_pickle_name_the_file(tmp_path):
    path = tmp_path / "obj.npy"
    np.save(path, _ridges().astype(object), allow_pickle=True)
    assert "dtype object" in _refusal(path, cell_size_m=0.2)
    import pickle

    path.write_bytes(pickle.dumps(_ridges()))  # np.load's pickle fallback: "load it unsafely using allow_pickle"
    assert "not a readable .npy (" in _refusal(path, cell_size_m=0.2)


@pytest.mark.parametrize("cut", ["member data", "archive end"])
def test_truncated_or_corrupt_npz_names_the_file(tmp_path, cut):
    good = io.BytesIO()
    np.savez_compressed(good, heights_m=_ridges(), cell_size_m=0.2)
    data = bytearray(good.getvalue())
    if cut == "member data":  # the central directory intact, the deflated heights damaged
        data[200:260] = bytes(60)
    else:
        data = data[: len(data) // 2]
    path = tmp_path / "cut.npz"
    path.write_bytes(bytes(data))
    assert "not a readable .npz" in _refusal(path) or "is not a readable .npy" in _refusal(path)


def test_npz_crc_error_in_stored_data_names_the_file(tmp_path):
    path = tmp_path / "crc.npz"
    np.savez(path, heights_m=_ridges(), cell_size_m=0.2)  # stored, not deflated
    data = bytearray(path.read_bytes())
    data[5000] ^= 0xFF  # inside the heights' data
    path.write_bytes(bytes(data))
    assert "CRC" in _refusal(path)


@pytest.mark.parametrize("header", [
    b"\x93NUMPY\x01\x00\x10\x00garbage garbage\n",
    b"\x93NUMPY\x01\x00\x20\x00{'descr': '<f8', 'shape': (3, \n",  # numpy's Python-2 header fallback: TokenError
    b"hello, this is not a .npy file at all",
    b"\x93NUMPY\x02\x00\xff\xff\xff\x7f",  # a 2 GB header length
    b"\x93NUMPY\x07\x00\x10\x00",
])
def test_garbage_npy_names_the_file(tmp_path, header):
    path = tmp_path / "garbage.npy"
    path.write_bytes(header)
    msg = _refusal(path, cell_size_m=0.2)
    assert "not a readable .npy (" in msg and "pickle" not in msg.lower()


# --- 5. heights too far from any datum ---------------------------------------------------------------------------


def test_constant_grid_of_2_to_the_63_names_the_height(tmp_path):
    path = tmp_path / "high.npy"
    np.save(path, np.full((60, 200), 2.0**63))
    msg = _refusal(path, cell_size_m=0.2)
    assert "height range" not in msg and "9.22337e+18 m at row 0, column 0" in msg
    assert f"within +-{F.MAX_ABS_HEIGHT_M:g} m" in msg


def test_a_high_but_flat_field_is_still_accepted(tmp_path):
    path = tmp_path / "plateau.npy"
    np.save(path, _ridges() + 0.99 * F.MAX_ABS_HEIGHT_M)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.TerrainWarning)
        t = F.from_file(path, cell_size_m=0.2)
    assert np.ptp(t.heights_m) < 0.2


# --- 6. --origin takes any float ---------------------------------------------------------------------------------


@pytest.mark.parametrize("values, expected", [(["-1e6", "1"], [-1e6, 1.0]), (["-2.5", "3"], [-2.5, 3.0]),
                                              (["1", "-2E-3"], [1.0, -0.002]), (["-.5", "-7"], [-0.5, -7.0])])
def test_origin_parses_negative_numbers_in_any_form(values, expected):
    from wheelleg.cli import build_parser

    args = build_parser().parse_args(["eval", "--controller", "pid", "--terrain", "f.npy", "--origin", *values])
    assert args.origin == expected


@pytest.mark.parametrize("values", [["abc", "1"], ["inf", "1"], ["1", "-nan"], ["1"]])
def test_origin_bad_value_is_one_line_naming_the_flag(capsys, values):
    from wheelleg.cli import build_parser

    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(["eval", "--controller", "pid", "--terrain", "f.npy", "--origin", *values])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "argument --origin" in err, err


def test_cli_origin_in_exponent_form_reaches_the_file_checks(tmp_path, capsys):
    path = tmp_path / "f.npy"
    np.save(path, _ridges())
    code, err = _cli(capsys, "eval", "--controller", "pid", "--terrain", str(path), "--cell-size", "0.2",
                     "--origin", "-1e6", "1")
    # parsed (not "expected 2 arguments"): the start 1000 km before the field makes too long a course
    assert code == 2 and err.count("\n") == 1 and f"{path}: the course would need" in err, err


# --- 7. inf is an invalid height, not a missing one --------------------------------------------------------------


@pytest.mark.parametrize("value", [np.inf, -np.inf])
@pytest.mark.parametrize("fill", [False, True])
def test_infinite_heights_are_refused_even_with_fill_nodata(tmp_path, value, fill):
    h = _ridges()
    h[30, 50] = value
    h[10, 20] = np.nan  # a real no-data sample beside it
    path = tmp_path / "inf.npy"
    np.save(path, h)
    msg = _refusal(path, cell_size_m=0.2, fill_nodata=fill)
    assert "1 infinite sample(s)" in msg and "row 30, column 50" in msg and "not a missing one" in msg


def test_fill_nodata_still_fills_nan(tmp_path):
    h = _ridges()
    h[30, 50] = np.nan
    path = tmp_path / "nan.npy"
    np.save(path, h)
    assert "1 nodata / NaN sample(s), first at row 30, column 50" in _refusal(path, cell_size_m=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.TerrainWarning)
        assert F.from_file(path, cell_size_m=0.2, fill_nodata=True).source["nodata_filled"] == 1


def test_env_file_path_refuses_a_bad_file_naming_it(tmp_path):
    import gymnasium as gym

    import wheelleg_env  # noqa: F401

    path = tmp_path / "neg.npy"
    path.write_bytes(_npy_bytes({"descr": "<f8", "fortran_order": False, "shape": (-5, 10)}, bytes(400)))
    with pytest.raises(ValueError, match="not a readable .npy") as info:
        gym.make("WheelLeg-Course-v0", terrain=str(path), terrain_kwargs={"cell_size_m": 0.2})
    assert str(path) in str(info.value)


# --- fuzz: >= 1,000 generated bad field files -------------------------------------------------------------------

FUZZ_SEED = 20240611
#: The loader's per-file peak when nothing is allocated from a declared size: the generated files are < 100 kB.
FUZZ_PEAK_BYTES = 32e6


def _base_grid() -> np.ndarray:
    return _ridges(20, 64)  # 3.8 m x 12.6 m at 0.2 m cells: accepted as it is


def _npy_of(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _npz_of(compress: bool, **arrays) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    return buf.getvalue()


def _zip_of(members: dict[str, bytes], method: int = zipfile.ZIP_STORED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", method) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _flip(rng: np.random.Generator, data: bytes, n: int, lo: int = 0, hi: int | None = None) -> bytes:
    out = bytearray(data)
    hi = len(out) if hi is None else min(hi, len(out))
    for pos in rng.integers(lo, max(hi, lo + 1), n):
        if pos < len(out):
            out[pos] = int(rng.integers(256)) if rng.random() < 0.5 else out[pos] ^ (1 << int(rng.integers(8)))
    return bytes(out)


def _cut(rng: np.random.Generator, data: bytes) -> bytes:
    return data[: int(rng.integers(0, len(data)))]


_SHAPES = [(-5, 10), (-1, -1), (2**70, -1), (0, 64), (1, 64), (64,), (20, 64, 2), (), (2**31, 2**31),
           (10**30, 2), (5000, 5000), (F.MAX_FILE_SAMPLES, 2), (True, 64), (20, 64)]
_DESCRS = ["<f8", ">f8", "<f4", "<f2", "<i2", "|u1", "<i8", ">u8", "|b1", "<c16", "|O", "<U3", "|V8", "<M8[s]",
           "<m8[D]", [("a", "<f8")], ("<f8", (3,)), np.dtype(np.longdouble).str]


def _npy_header_cases(rng: np.random.Generator):
    """.npy files whose header was rewritten: shapes, dtypes and orders of every kind, with the base data."""
    data = _base_grid().tobytes()
    for i in range(220):
        shape = _SHAPES[int(rng.integers(len(_SHAPES)))]
        descr = _DESCRS[int(rng.integers(len(_DESCRS)))]
        fortran = bool(rng.random() < 0.3)
        header = {"descr": descr, "fortran_order": fortran, "shape": shape}
        text = repr(header)
        if rng.random() < 0.15:  # numpy's own checks: keys, types
            text = text.replace("fortran_order", "fortran") if i % 3 == 0 else text.replace(
                f"'fortran_order': {fortran}", "'fortran_order': 'yes'") if i % 3 == 1 else text.replace(
                repr(shape), "'abc'")
        body = (text + " " * (-(len(text) + 11) % 64) + "\n").encode("latin-1")
        tail = data[: int(rng.integers(0, len(data) + 1))] if rng.random() < 0.3 else data
        yield f"npy/header#{i} {text[:60]}", ".npy", b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body + tail


def _npy_cases(rng: np.random.Generator):
    good = _npy_of(_base_grid())
    for i in range(130):
        yield f"npy/truncated#{i}", ".npy", _cut(rng, good)
    for i in range(160):
        yield f"npy/header-flip#{i}", ".npy", _flip(rng, good, int(rng.integers(1, 4)), 0, 128)
    for i in range(60):
        yield f"npy/flip#{i}", ".npy", _flip(rng, good, int(rng.integers(1, 8)))
    yield from _npy_header_cases(rng)
    for i in range(50):
        body = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        yield f"npy/garbage-header#{i}", ".npy", b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body
    for i in range(20):
        version = bytes(rng.integers(0, 5, 2, dtype=np.uint8))
        yield f"npy/version#{i} {tuple(version)}", ".npy", good[:6] + version + good[8:]
        length = int(rng.integers(0, 2**32))
        yield f"npy/v2-length#{i} {length}", ".npy", b"\x93NUMPY\x02\x00" + length.to_bytes(4, "little") + good[10:]
    values = {"all-nan": np.nan, "inf": np.inf, "-inf": -np.inf, "2**63": 2.0**63, "1e300": 1e300, "-1e7": -1e7,
              "range-1000": None}
    for i in range(60):
        name = list(values)[i % len(values)]
        h = _base_grid()
        if name == "range-1000":
            h[5, 5] = 1000.0
        elif name == "all-nan":
            h[:] = np.nan
        else:
            h[rng.integers(0, 20), rng.integers(0, 64)] = values[name]
        with np.errstate(over="ignore"):  # 1e300 as float32: inf, also a bad file
            data = _npy_of(h.astype(np.float32) if i % 2 else h)
        yield f"npy/values#{i} {name}", ".npy", data
    import pickle

    for i, data in enumerate([pickle.dumps(_base_grid()), pickle.dumps({"a": 1}), _npz_of(False, heights_m=_base_grid()),
                              b"1,2,3\n4,5,6\n", b"", b"\x93NUMPY", b"\x93NUMPY\x01\x00", bytes(1000)]):
        yield f"npy/not-npy#{i}", ".npy", data
    for i in range(8):
        buf = io.BytesIO()
        np.save(buf, _base_grid().astype(object), allow_pickle=True)
        yield f"npy/object#{i}", ".npy", _flip(rng, buf.getvalue(), i)


def _npz_cases(rng: np.random.Generator):
    h = _base_grid()
    stored, deflated = _npz_of(False, heights_m=h, cell_size_m=0.2), _npz_of(True, heights_m=h, cell_size_m=0.2)
    for i in range(120):
        yield f"npz/truncated#{i}", ".npz", _cut(rng, stored if i % 2 else deflated)
    for i in range(180):
        yield f"npz/flip#{i}", ".npz", _flip(rng, stored if i % 2 else deflated, int(rng.integers(1, 5)))
    npy_mutants = list(_npy_cases(np.random.default_rng(int(rng.integers(2**32)))))
    for i in range(150):
        label, _, member = npy_mutants[int(rng.integers(len(npy_mutants)))]
        cell = _npy_of(np.array(0.2))
        members = {"heights_m.npy": member, "cell_size_m.npy": cell} if i % 3 else {"cell_size_m.npy": cell,
                                                                                      "heights_m.npy": member}
        yield f"npz/member#{i} {label}", ".npz", _zip_of(members, zipfile.ZIP_DEFLATED if i % 2 else zipfile.ZIP_STORED)
    cells = [np.array("abc"), np.array("0.2"), np.array(b"xyz"), np.array(0.2, dtype=object), np.zeros(3),
             np.zeros((1, 1)), np.array(np.nan), np.array(np.inf), np.array(-1.0), np.array(0.0), np.array(1e9),
             np.array(0.2 + 1j), np.array(True), np.array("9" * 60), np.array("9" * 100), np.array(0.2, "<f2"),
             np.array(2**63, dtype=np.uint64), np.array(np.datetime64("2024-01-01"))]
    for i, cell in enumerate(cells):
        yield f"npz/cell#{i} {cell.dtype} {cell.shape}", ".npz", _zip_of(
            {"heights_m.npy": _npy_of(h), "cell_size_m.npy": _npy_of(cell) if cell.dtype != object else
             _flip(rng, _npy_of(np.array(0.2)), 0).replace(b"'<f8'", b"'|O' ")})
        yield f"npz/cell-given#{i}", ".npz", _zip_of({"heights_m.npy": _npy_of(h), "cell_size_m.npy": _npy_of(
            np.array(0.3))})
    big = _npy_bytes({"descr": "<f8", "fortran_order": False, "shape": (200_000_000,)})
    structural = {
        "empty-zip": _zip_of({}), "no-npy": _zip_of({"readme.txt": b"hello"}),
        "two-arrays": _zip_of({"a.npy": _npy_of(h), "b.npy": _npy_of(h)}),
        "only-cell": _zip_of({"cell_size_m.npy": _npy_of(np.array(0.2))}),
        "huge-cell": _zip_of({"heights_m.npy": _npy_of(h), "cell_size_m.npy": big}),
        "huge-heights": _zip_of({"heights_m.npy": _npy_bytes({"descr": "<f8", "fortran_order": False,
                                                                "shape": (5000, 5000)})}),
        "bz2": _zip_of({"heights_m.npy": _npy_of(h)[:300]}, zipfile.ZIP_BZIP2),
        "lzma": _zip_of({"heights_m.npy": _npy_of(h)[:300]}, zipfile.ZIP_LZMA),
        "many-members": _zip_of({f"m{k}.npy": b"" for k in range(300)}),
        "weird-name": _zip_of({"../../heights_m.npy": _npy_of(h)}),
        "not-a-zip": b"PK\x05\x06" + bytes(18), "random": rng.integers(0, 256, 500, dtype=np.uint8).tobytes(),
    }
    for name, data in structural.items():
        yield f"npz/{name}", ".npz", data
    for i in range(12):  # a member that says it is larger than it is: its header asks for 25M samples
        head = _npy_bytes({"descr": "<f8", "fortran_order": False, "shape": (5000, 5000)})
        data = bytearray(_zip_of({"heights_m.npy": head + bytes(64)}, zipfile.ZIP_DEFLATED if i % 2 else
                                 zipfile.ZIP_STORED))
        for sig in (b"PK\x03\x04", b"PK\x01\x02"):  # local and central headers: the uncompressed size field
            at = data.find(sig)
            off = at + (22 if sig == b"PK\x03\x04" else 24)
            data[off:off + 4] = (200_000_128 + i).to_bytes(4, "little")
        yield f"npz/liar#{i}", ".npz", bytes(data)
    for i, flag in enumerate((0x1, 0x41)):  # encrypted members
        data = bytearray(stored)
        for sig, off in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
            at = -1
            while (at := data.find(sig, at + 1)) >= 0:
                data[at + off] |= flag
        yield f"npz/encrypted#{i}", ".npz", bytes(data)
        data = bytearray(stored)
        for sig, off in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):
            at = data.find(sig)
            data[at + off] = 99  # an unknown compression method
        yield f"npz/method#{i}", ".npz", bytes(data)


def _csv_cases(rng: np.random.Generator):
    good = "\n".join(",".join(f"{v:.4f}" for v in row) for row in _base_grid()).encode() + b"\n"
    for i in range(60):
        text = "".join(rng.choice(list("0123456789.,-+e \n#nanif\r\t;x"), int(rng.integers(0, 400))))
        yield f"csv/text#{i}", ".csv", text.encode()
    for i in range(40):
        yield f"csv/bytes#{i}", ".csv", rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
    for i in range(120):
        yield f"csv/flip#{i}", ".csv", _flip(rng, good, int(rng.integers(1, 6)))
    for i in range(60):
        yield f"csv/truncated#{i}", ".csv", _cut(rng, good)
    rows = good.split(b"\n")
    special = {
        "ragged": b"\n".join(rows[:5] + [rows[5] + b",1"] + rows[6:]), "x": good.replace(b"0.0", b"x.0", 1),
        "nan": good.replace(b"0.0", b"nan", 3), "inf": good.replace(b"0.0", b"inf", 1),
        "-inf": good.replace(b"0.0", b"-inf", 1), "1e400": good.replace(b"0.0", b"1e400", 1),
        "empty": b"", "comments": b"# a\n#b,c\n\n", "blank-lines": b"\n\r\n\n", "one-row": rows[0],
        "one-column": b"\n".join(r.split(b",")[0] for r in rows), "semicolons": good.replace(b",", b";"),
        "tabs": good.replace(b",", b"\t"), "bom": b"\xef\xbb\xbf" + good, "utf16": good.decode().encode("utf-16"),
        "cr-only": good.replace(b"\n", b"\r"), "crlf": good.replace(b"\n", b"\r\n"), "nul": good.replace(b",", b"\0", 2),
        "spaces-line": b"   \n" + good, "quoted": good.replace(b"0.0", b'"0.0"', 2),
        "padded-first": rows[0] + b" " * 50_000 + b"\n" + b"\n".join(rows[1:]), "commas-only": b",,,,\n,,,,\n",
        "huge-range": good.replace(b"0.0", b"5000.0", 1), "2**63": good.replace(b"0.0", str(2.0**63).encode(), 1),
        "comment-then-data": b"# x,y\n" + good, "hash-mid": good.replace(b"\n", b"#c\n"),
    }
    for name, data in special.items():
        yield f"csv/{name}", ".csv", data


def _tif_cases(rng: np.random.Generator, tmp: Path):
    try:
        import rasterio
        from rasterio.transform import from_origin
    except ImportError:  # pragma: no cover - a declared dependency
        return
    path = tmp / "base.tif"
    h = _base_grid().astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=h.shape[0], width=h.shape[1], count=1, dtype="float32",
                       crs="EPSG:32633", transform=from_origin(500_000.0, 5_000_000.0, 0.2, 0.2), nodata=-9999.0) as ds:
        ds.write(h, 1)
    good = path.read_bytes()
    for i in range(40):
        yield f"tif/truncated#{i}", ".tif", _cut(rng, good)
    for i in range(60):
        yield f"tif/flip#{i}", ".tif", _flip(rng, good, int(rng.integers(1, 6)), 0, 600 if i % 2 else None)
    for i in range(10):
        yield f"tif/random#{i}", ".tif", rng.integers(0, 256, int(rng.integers(0, 2000)), dtype=np.uint8).tobytes()


def _fuzz(out_json: str, tmp_dir: str) -> None:
    """The fuzz run (in a fresh process, so that its memory is its own): every generated file loaded once, its
    outcome, its peak allocation (tracemalloc) and the process's peak RSS written to ``out_json``."""
    tmp = Path(tmp_dir)
    rng = np.random.default_rng(FUZZ_SEED)
    cases = [*_npy_cases(rng), *_npz_cases(rng), *_csv_cases(rng), *_tif_cases(rng, tmp)]
    paths = []
    for i, (label, suffix, data) in enumerate(cases):
        p = tmp / f"f{i:04d}{suffix}"
        p.write_bytes(data)
        paths.append(p)
    warm = tmp / "warm.npy"  # the loader's lazy imports (scipy.ndimage) before anything is measured
    warm.write_bytes(_npy_of(_base_grid()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.TerrainWarning)
        F.from_file(warm, cell_size_m=0.2)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    failures, refused, accepted, peak_max, peak_case = [], 0, 0, 0, ""
    start = time.perf_counter()
    tracemalloc.start()
    for (label, suffix, _), p in zip(cases, paths):
        kwargs = {"fill_nodata": bool(len(label) % 2)}
        if suffix in (".npy", ".csv"):
            kwargs["cell_size_m"] = 0.2
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                F.from_file(p, **kwargs)
                accepted += 1
            except ValueError as exc:
                msg = str(exc)
                refused += 1
                if str(p) not in msg or "\n" in msg or "allow_pickle" in msg:
                    failures.append(f"{label}: unclear message {msg[:300]!r}")
            except Exception as exc:  # noqa: BLE001 - what the fuzz is for: an internal error
                failures.append(f"{label}: internal error {type(exc).__name__}: {str(exc)[:200]}")
        peak = tracemalloc.get_traced_memory()[1] - base
        if peak > peak_max:
            peak_max, peak_case = peak, label
        stray = [f"{w.category.__name__}: {w.message}" for w in caught if not issubclass(w.category, F.TerrainWarning)]
        if stray:
            failures.append(f"{label}: stray warning {stray[0][:200]}")
    tracemalloc.stop()
    seconds = time.perf_counter() - start
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    Path(out_json).write_text(json.dumps({
        "files": len(cases), "refused": refused, "accepted": accepted, "failures": failures, "seconds": seconds,
        "peak_bytes": peak_max, "peak_case": peak_case, "rss_growth_bytes": rss_after - rss_before,
        "by_kind": {k: sum(1 for c in cases if c[1] == k) for k in (".npy", ".npz", ".csv", ".tif")},
    }))


def test_fuzz_bad_field_files_are_refused_in_one_line_within_bounded_memory(tmp_path):
    out = tmp_path / "fuzz.json"
    files = tmp_path / "files"
    files.mkdir()
    run = subprocess.run([sys.executable, __file__, "--fuzz", str(out), str(files)], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    assert run.returncode == 0, run.stderr[-3000:]
    r = json.loads(out.read_text())
    assert not r["failures"], f"{len(r['failures'])} of {r['files']} files:\n" + "\n".join(r["failures"][:40])
    assert r["refused"] >= 1000, r
    assert r["peak_bytes"] <= 2 * ACCEPTED_BYTES and r["rss_growth_bytes"] <= 2 * ACCEPTED_BYTES, r
    assert r["peak_bytes"] <= FUZZ_PEAK_BYTES, f"{r['peak_case']}: {r['peak_bytes'] / 1e6:.0f} MB allocated"
    print(f"fuzz: {r['files']} files ({r['by_kind']}), {r['refused']} refused, {r['accepted']} accepted in "
          f"{r['seconds']:.1f} s; peak {r['peak_bytes'] / 1e6:.2f} MB ({r['peak_case']}), RSS growth "
          f"{r['rss_growth_bytes'] / 1e6:.1f} MB")


if __name__ == "__main__" and sys.argv[1:2] == ["--fuzz"]:
    _fuzz(sys.argv[2], sys.argv[3])
