#!/usr/bin/env python3
"""The Python half of scripts/bench-distance: times OpenCV's and SciPy's exact transforms
on the masks distance_speed saved, in the same run as conegrid's timings, and prints the
comparison as a Markdown table (ratios > 1 mean conegrid is faster)."""
import json
import os
import sys
import time

import cv2
import numpy as np
from scipy import ndimage


def median_time(runs, f):
    f()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return sorted(times)[len(times) // 2]


def main():
    out = sys.argv[1]
    rows = [json.loads(line) for line in open(os.path.join(out, "conegrid.jsonl"))]
    print()
    print(f"threads: OpenCV {cv2.getNumThreads()}, CPU cores {os.cpu_count()}")
    print()
    print("| grid | cells | conegrid CPU (s) | OpenCV precise (s) | SciPy edt (s) | OpenCV / conegrid | SciPy / conegrid |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        if r.get("what") != "full" or r.get("backend") != "cpu":
            continue
        mask = np.load(os.path.join(out, r["grid"] + ".mask.npy"))
        free = (mask == 0).astype(np.uint8)
        runs = 3 if mask.size > 1e8 else 5
        ocv = median_time(runs, lambda: cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE))
        sci = median_time(1 if mask.size > 1e8 else 3, lambda: ndimage.distance_transform_edt(free))
        c = r["seconds"]
        print(f"| {r['grid']} {mask.shape[1]}x{mask.shape[0]} | {mask.size} | {c:.4f} | {ocv:.4f} | {sci:.4f} | {ocv / c:.2f} | {sci / c:.2f} |")
    for r in rows:
        if r.get("what") == "full" and r.get("backend") != "cpu":
            print(f"\nGPU {r['backend']}: {r['grid']} full transform {r['seconds'] * 1e3:.2f} ms "
                  f"(dispatches alone {r['kernel_seconds'] * 1e3:.2f} ms), equal to the CPU's")
        if r.get("what") == "full, sparse tiles":
            print(f"\ncampus as sparse tiles ({r['tiles']} tiles): full transform {r['seconds']:.4f} s")
        if r.get("what") == "incremental per scan":
            print(f"\nTurtleBot, {r['scans']} scans, map {r['width']}x{r['height']}: incremental update "
                  f"p50 {r['p50_seconds'] * 1e3:.3f} ms, p99 {r['p99_seconds'] * 1e3:.3f} ms; full transform "
                  f"{r['full_dense_seconds'] * 1e3:.3f} ms dense, {r['full_tiles_seconds'] * 1e3:.3f} ms as tiles; "
                  f"full / incremental p50 = {r['speedup_p50_vs_full_dense']:.1f}x")


if __name__ == "__main__":
    main()
