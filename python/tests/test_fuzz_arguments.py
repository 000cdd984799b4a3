"""Seeded fuzzing of the Python module's arguments (issue 25's rule for every input: no
panic, no hang, no allocation out of proportion, no partial output): random settings,
dtypes, shapes and values go to every entry point, and each call either works or raises
one of the documented exceptions (TypeError, ValueError, OSError, RuntimeError, or
OverflowError for an int beyond its argument's type) — never
a Rust panic (pyo3's PanicException is a BaseException, not an Exception) or another
error type. A failing case prints its seed and call; CONEGRID_FUZZ_CASES sets how many
(default 300)."""

import math
import os
import random
import sys

import numpy as np

import conegrid

# OverflowError: an int beyond the argument's integer type, as Python's own APIs raise.
DOCUMENTED = (TypeError, ValueError, OSError, RuntimeError, OverflowError)
CASES = int(os.environ.get("CONEGRID_FUZZ_CASES", "300"))

NASTY_FLOATS = [0.0, -0.0, 1e-300, -1.0, 1.0, 0.05, 1e9, -1e9, 1e308, math.inf, -math.inf,
                math.nan, 2**31, -(2**31) - 1]


def nasty_value(rng):
    choice = rng.randrange(9)
    if choice == 0:
        return rng.choice(NASTY_FLOATS)
    if choice == 1:
        return rng.randint(-(2**40), 2**40)
    if choice == 2:
        return rng.choice(["", "lidar", "sonar16", "cpu", "gpu", "auto", "max", "sum",
                           "fuzzy", "bayes", "\x00", "é" * 50, "/nonexistent.toml"])
    if choice == 3:
        return None
    if choice == 4:
        return (rng.choice(NASTY_FLOATS), rng.choice(NASTY_FLOATS))
    if choice == 5:
        return [rng.choice(NASTY_FLOATS) for _ in range(rng.randrange(5))]
    if choice == 6:
        return rng.random() < 0.5
    if choice == 7:
        return nasty_array(rng)
    return object()


def nasty_array(rng):
    dtype = rng.choice([np.float32, np.float64, np.int32, np.int8, np.uint8, np.complex64,
                        object])
    ndim = rng.randrange(4)
    shape = tuple(rng.choice([0, 1, 2, 3, 4, 17, 360]) for _ in range(ndim))
    a = np.zeros(shape, dtype=dtype)
    if a.size and dtype is not object:
        flat = a.reshape(-1)
        for i in range(min(flat.size, 64)):
            v = rng.choice(NASTY_FLOATS)
            try:
                with np.errstate(all="ignore"):
                    flat[rng.randrange(flat.size)] = v
            except (OverflowError, ValueError):
                pass
    if rng.random() < 0.2 and a.ndim >= 2:
        a = a.T  # not C-contiguous
    return a


SETTINGS = ["sensor", "resolution", "backend", "fusion", "filter", "p_hit", "p_miss",
            "clamp_min", "clamp_max", "prior", "max_range", "window", "decay",
            "occupied_threshold", "batch", "matching"]


def scan_args(rng):
    n = rng.choice([0, 1, 3, 180, 360])
    ranges = np.full(n, rng.choice([1.0, 5.0, math.inf, math.nan, -1.0, 1e9]), np.float32)
    if rng.random() < 0.5:
        ranges = nasty_value(rng)
    pose = rng.choice([(0.0, 0.0, 0.0), (1e9, 0.0, 0.0), (math.nan, 0, 0), [0.0, 0.0],
                       nasty_value(rng)])
    kwargs = {}
    for key in ["angle_min", "angle_increment", "time", "sensor", "max_range"]:
        if rng.random() < 0.4:
            kwargs[key] = nasty_value(rng)
    return ranges, pose, kwargs


TRACE = os.environ.get("CONEGRID_FUZZ_TRACE") == "1"


def call(seed, what, fn, *args, **kwargs):
    if TRACE:  # an abort leaves no exception to read: the last line names the call
        print(f"seed {seed}: {what}({args!r}, {kwargs!r})", file=sys.stderr, flush=True)
    try:
        return fn(*args, **kwargs)
    except DOCUMENTED:
        return None
    except BaseException as e:  # noqa: BLE001 - the point is to catch what leaks
        raise AssertionError(
            f"seed {seed}: {what}({args!r}, {kwargs!r}) raised {type(e).__name__}: {e}"
        ) from e


def test_random_arguments_raise_only_documented_errors(tmp_path):
    for case in range(CASES):
        seed = 0x636F6E65 + case
        rng = random.Random(seed)
        settings = {"backend": "cpu"}
        # Half the cases a valid mapper, so the calls on it get fuzzed too.
        for key in rng.sample(SETTINGS, rng.randrange(4) if rng.random() < 0.5 else 0):
            settings[key] = nasty_value(rng)
        if isinstance(settings.get("backend"), str):
            settings["backend"] = "cpu"  # the GPU legs are the module tests' own
        mapper = call(seed, "Mapper", conegrid.Mapper, **settings)
        if mapper is None:
            continue
        for _ in range(rng.randrange(1, 4)):
            action = rng.randrange(5)
            if action == 0:
                ranges, pose, kwargs = scan_args(rng)
                call(seed, "insert_scan", mapper.insert_scan, ranges, pose, **kwargs)
            elif action == 1:
                points = nasty_array(rng) if rng.random() < 0.7 else np.zeros((5, 3), np.float32)
                pose = nasty_array(rng) if rng.random() < 0.5 else np.eye(4)
                call(seed, "insert_cloud", mapper.insert_cloud, points, pose)
            elif action == 2:
                args = [rng.choice([0, -1, 2**31 - 1, -(2**31), 5, 10**12]) for _ in range(4)]
                call(seed, "read_region", mapper.read_region, *args)
            elif action == 3:
                x, y = rng.choice(NASTY_FLOATS), rng.choice(NASTY_FLOATS)
                call(seed, "cell_at", mapper.cell_at, x, y)
            else:
                target = rng.choice([tmp_path / "m", tmp_path / "no" / "such" / "m",
                                     tmp_path, "", "\x00"])
                call(seed, "save", mapper.save, target)
        call(seed, "log_odds", mapper.log_odds)
        call(seed, "take_changed_tiles", mapper.take_changed_tiles)
