"""Python's overhead per `Mapper.insert_scan` on the TurtleBot 4 stream, against the Rust
streaming latency of the same scans measured in the same run (`conegrid.time_stream`,
the measurement of `conegrid bench --stream`).

    python python/bench_overhead.py [BAG] [--repeat N] [--backend cpu|gpu]

BAG defaults to ../shared/datasets/turtlebot4-olin-mac-ros2bag/macfirst_floor_take_2 (the fixture
tests/fixtures/rosbag2/turtlebot60_sqlite3 works too). Both sides insert the bag's scans
one at a time into a fresh map after one untimed warm-up pass; the Python side times each
`insert_scan(**scan)` call from numpy arrays, so the difference of the medians is what
the binding adds per scan (argument checks, the float32 copy into a scan, releasing and
taking back the GIL). Prints one JSON line. Build the module with --release first
(`maturin develop --release` or `pip install .`) for figures worth reporting.
"""

import argparse
import json
import pathlib
import statistics
import time

import conegrid

ROOT = pathlib.Path(__file__).resolve().parents[1]


def percentile(samples, q):
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def python_stream(bag, scans, repeat, backend):
    """Per-scan latency of insert_scan from Python, ms, over `repeat` timed passes."""
    samples = []
    for timed in [False] + [True] * repeat:
        mapper = conegrid.Mapper(sensor=bag, backend=backend)
        for scan in scans:
            start = time.perf_counter()
            mapper.insert_scan(**scan)
            elapsed = time.perf_counter() - start
            if timed:
                samples.append(elapsed * 1e3)
    return samples


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", nargs="?",
                        default=str(ROOT.parent / "shared/datasets/turtlebot4-olin-mac-ros2bag/macfirst_floor_take_2"))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--backend", default="cpu")
    args = parser.parse_args()

    bag = conegrid.read_bag(args.bag)
    scans = bag.scans()
    rust = conegrid.time_stream(bag, repeat=args.repeat, backend=args.backend)
    py = python_stream(bag, scans, args.repeat, args.backend)
    py_p50 = statistics.median(py)
    print(json.dumps({
        "bag": args.bag,
        "scans": len(scans),
        "beams_per_scan": round(statistics.mean(len(s["ranges"]) for s in scans), 1),
        "backend": rust["backend"],
        "rust_p50_ms": round(rust["p50_ms"], 4),
        "rust_p99_ms": round(rust["p99_ms"], 4),
        "python_p50_ms": round(py_p50, 4),
        "python_p99_ms": round(percentile(py, 0.99), 4),
        "overhead_p50_us": round((py_p50 - rust["p50_ms"]) * 1e3, 1),
        "python_over_rust_p50": round(py_p50 / rust["p50_ms"], 3),
    }))


if __name__ == "__main__":
    main()
