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
    assert code == 2 and err.count("\n") == 1 and f"{path}: the driving line from (-1000000.00, 1.00)" in err, err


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
