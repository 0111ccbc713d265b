"""Fuzz of the realism preset file loader (``Realism.from_yaml``): generated bad files each get one clear line
naming the file, within bounded memory, and never an internal error."""

from __future__ import annotations

import copy
import random
import tracemalloc

import pytest
import yaml

from wheelleg_env.realism import PLAUSIBLE, Realism, prototype

#: Largest preset file the loader reads (bytes): the memory bound is twice that, plus the parser's own.
MAX_PRESET_BYTES = 1_000_000


def _mutations(rng: random.Random, good: dict) -> str:
    """One bad preset file's text, from a valid preset's content."""
    d = copy.deepcopy(good)
    names = list(PLAUSIBLE)
    k = rng.choice(names)
    kind = rng.randrange(16)
    if kind == 0:
        d["parameters"][k]["value"] = rng.choice(["abc", None, [1, 2], {"a": 1}, True, float("nan"), float("inf")])
    elif kind == 1:
        d["parameters"][k]["unit"] = rng.choice(["ms", "mm", "deg", "", None, 3])
    elif kind == 2:
        del d["parameters"][k]["unit"]
    elif kind == 3:
        d["parameters"][k + rng.choice(["x", "_", "s"])] = d["parameters"].pop(k)
    elif kind == 4:
        lo, hi = PLAUSIBLE[k]
        d["parameters"][k].update(value=hi * 10 + 1, high=hi * 10 + 1)
    elif kind == 5:
        d["parameters"][k].update(low=d["parameters"][k]["value"] + 1.0)
    elif kind == 6:
        d["parameters"][k]["colour"] = "red"
    elif kind == 7:
        d["realism"] = rng.choice([0, 2, "1", None, [1]])
    elif kind == 8:
        d[rng.choice(["Parameters", "seed", "version"])] = 1
    elif kind == 9:
        d["name"] = rng.choice(["", 3, None, "x" * 100])
    elif kind == 10:
        d["randomize"] = rng.choice(["yes", 1, None, [True]])
    elif kind == 11:
        d["parameters"] = rng.choice([[1, 2], "none", 3])
    elif kind == 12:
        d["parameters"][k] = rng.choice([0.01, "0.01", [0.01], None])
    elif kind == 13:
        text = _dump(d)
        cut = rng.randrange(1, len(text))
        return text[:cut] + rng.choice(["{", "[", ": :", "\t", "\x00", "&a *b"]) + text[cut:]
    elif kind == 14:
        return rng.choice(["[1, 2", "{a: [}", "- - -\n  : x", "\x89PNG\r\n", ": ", "*alias", "!!python/object:os.system"])
    else:
        d = rng.choice([[1, 2, 3], "text", 42, None])
    return _dump(d)


def _dump(data: object) -> str:
    return yaml.dump(data, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper))


def test_fuzz_bad_preset_files_are_refused_in_one_line_naming_the_file(tmp_path):
    good = prototype().to_dict()
    rng = random.Random(20261225)
    refused = accepted = 0
    peak = 0
    for i in range(1200):
        path = tmp_path / f"bad-{i}.yml"
        path.write_text(_mutations(rng, good), encoding="utf-8", errors="surrogateescape")
        traced = i % 20 == 0  # memory traced on every 20th file (tracing slows the parser several-fold)
        if traced:
            tracemalloc.start()
        try:
            Realism.from_yaml(path)
            accepted += 1  # a mutation that left a valid preset (e.g. a value changed within its range)
        except ValueError as exc:
            msg = str(exc)
            assert "\n" not in msg and str(path) in msg and len(msg) < 600, msg
            refused += 1
        if traced:
            peak = max(peak, tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
    assert refused >= 1000 and peak < 2 * MAX_PRESET_BYTES, (refused, accepted, peak)


def test_a_preset_file_over_the_size_limit_is_refused_unread(tmp_path):
    path = tmp_path / "big.yml"
    path.write_text("# " + "x" * (MAX_PRESET_BYTES + 10))
    with pytest.raises(ValueError, match=r"too large for a realism preset"):
        Realism.from_yaml(path)
