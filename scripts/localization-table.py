#!/usr/bin/env python3
"""Localization on every shared gfs building at two odometry-corruption levels and three
seeds: `conegrid perturb` makes the raw log, `conegrid map --match` maps it, and this
script scores the result against the corrected log it came from.

Per run: ATE (RMS position error after the best rigid 2-D fit of the matched trajectory to
the true one, Umeyama without scale), RPE (`conegrid score-poses` against perturb's
relations: mean translation / rotation error), map F1 (the matched map's occupied cells
against the corrected log's map, within 2 cells, Chebyshev, after the same rigid fit),
scans matched / fell back, loops closed, and the mapping time.

Usage: scripts/localization-table.py [--bin BIN] [--out CSV] [--markdown MD]
       [--logs NAME,...] [--levels moderate,strong] [--seeds 1,2,3] [--jobs N]
Needs ../shared/datasets/*-gfs and numpy + scipy.
"""

import argparse
import concurrent.futures
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parent.parent
DATASETS = ROOT.parent / "shared" / "datasets"

LEVELS = {
    "moderate": ["--noise", "trans=0.05,rot=0.05,rot_per_m=0.5deg",
                 "--drift", "scale=1.02,rot_scale=1.01,bias=0.3deg"],
    "strong": ["--noise", "trans=0.10,rot=0.10,rot_per_m=1deg",
               "--drift", "scale=1.04,rot_scale=1.02,bias=0.6deg"],
}
# What the issue asks for, per level: ATE at most this (metres), F1 at least 0.9.
ATE_LIMIT = {"moderate": 0.2, "strong": 0.3}
F1_LIMIT = 0.9


def gfs_logs():
    logs = {}
    for folder in sorted(DATASETS.glob("*-gfs")):
        found = sorted(folder.glob("*.log"))
        if found:
            logs[folder.name.removesuffix("-gfs")] = found[0]
    return logs


def run(cmd):
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{done.stderr}")
    return done.stdout


def read_tum(path):
    rows = {}
    for line in Path(path).read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        t, x, y, _z, _qx, _qy, qz, qw = map(float, line.split())
        rows[round(t, 6)] = (x, y, 2.0 * math.atan2(qz, qw))
    return rows


def rigid_fit(src, dst):
    """The rotation and translation taking src (N×2) onto dst, least squares."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    h = (src - mu_s).T @ (dst - mu_d)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, mu_d - r @ mu_s


def read_map(prefix):
    """Occupied cells of a map_server map as world coordinates (cell centres), and the
    map's geometry."""
    import yaml

    meta = yaml.safe_load(Path(f"{prefix}.yaml").read_text())
    pgm = Path(prefix).parent / meta["image"]
    data = pgm.read_bytes()
    # Binary PGM (P5): header of four tokens, then the bytes.
    parts, pos = [], 0
    while len(parts) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos)
            continue
        start = pos
        while not data[pos:pos + 1].isspace():
            pos += 1
        parts.append(data[start:pos])
    width, height = int(parts[1]), int(parts[2])
    img = np.frombuffer(data[pos + 1:pos + 1 + width * height], np.uint8).reshape(height, width)
    occ = (255 - img.astype(np.float64)) / 255.0 > meta["occupied_thresh"]
    if meta.get("negate", 0):
        occ = img.astype(np.float64) / 255.0 > meta["occupied_thresh"]
    res = float(meta["resolution"])
    ox, oy = meta["origin"][0], meta["origin"][1]
    rows, cols = np.nonzero(occ)
    # Row 0 of the image is the top of the map.
    xs = ox + (cols + 0.5) * res
    ys = oy + (height - 1 - rows + 0.5) * res
    return np.stack([xs, ys], 1), (occ, res, ox, oy, height)


def f1_within(truth_geometry, truth_points, points, tolerance):
    occ, res, ox, oy, height = truth_geometry

    def near(mask, pts):
        # Chebyshev distance in cells to the nearest occupied cell of `mask`.
        dist = ndimage.distance_transform_cdt(~mask, metric="chessboard")
        c = np.floor((pts[:, 0] - ox) / res).astype(int)
        r = height - 1 - np.floor((pts[:, 1] - oy) / res).astype(int)
        inside = (r >= 0) & (r < mask.shape[0]) & (c >= 0) & (c < mask.shape[1])
        ok = np.zeros(len(pts), bool)
        ok[inside] = dist[r[inside], c[inside]] <= tolerance
        return ok

    if len(points) == 0 or len(truth_points) == 0:
        return 0.0, 0.0, 0.0
    precision = near(occ, points).mean()
    # Recall: the truth's occupied cells near the (fitted) map's, on the truth's grid.
    mine = np.zeros_like(occ)
    c = np.floor((points[:, 0] - ox) / res).astype(int)
    r = height - 1 - np.floor((points[:, 1] - oy) / res).astype(int)
    inside = (r >= 0) & (r < occ.shape[0]) & (c >= 0) & (c < occ.shape[1])
    mine[r[inside], c[inside]] = True
    recall = near(mine, truth_points).mean()
    f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return precision, recall, f1


def one(binary, name, log, level, seed, work, truth_prefix, extra):
    d = Path(work) / f"{name}-{level}-{seed}" / "-".join(a.lstrip("-") for a in extra)
    d.mkdir(parents=True, exist_ok=True)
    raw, truth_tum, rel = d / "raw.log", d / "truth.tum", d / "rel.txt"
    if not rel.exists():
        run([binary, "perturb", str(log), "--seed", str(seed), *LEVELS[level], "-o", raw,
             "--truth-out", truth_tum, "--relations-out", rel])
    t0 = time.monotonic()
    summary = json.loads(run([binary, "map", raw, "--out", d / "m", "--match",
                              "--poses-out", d / "m.tum", "--json", *extra]).strip().splitlines()[-1])
    seconds = time.monotonic() - t0
    (d / "summary.json").write_text(json.dumps(summary))
    truth, est = read_tum(truth_tum), read_tum(d / "m.tum")
    stamps = sorted(set(truth) & set(est))
    a = np.array([est[t][:2] for t in stamps])
    b = np.array([truth[t][:2] for t in stamps])
    r, tr = rigid_fit(a, b)
    fitted = a @ r.T + tr
    ate = float(np.sqrt(((fitted - b) ** 2).sum(1).mean()))
    scored = json.loads(run([binary, "score-poses", rel, d / "m.tum", "--json"]).strip())
    truth_points, geometry = truth_prefix
    points, _ = read_map(d / "m")
    _, _, f1 = f1_within(geometry, truth_points, points @ r.T + tr, 2)
    matching = summary.get("matching") or {}
    loops = summary.get("loop_closure") or {}
    return {
        "log": name, "level": level, "seed": seed, "scans": matching.get("scans"),
        "ate_m": round(ate, 4),
        "rpe_trans_m": round(scored["translation_m"]["mean"], 4),
        "rpe_rot_deg": round(scored["rotation_deg"]["mean"], 3),
        "f1": round(float(f1), 4),
        "matched": matching.get("matched"), "fell_back": matching.get("fell_back"),
        "loops": loops.get("loops"), "seconds": round(seconds, 2),
        "pass": bool(ate <= ATE_LIMIT[level] and f1 >= F1_LIMIT),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bin", default=str(ROOT / "target" / "release" / "conegrid"))
    p.add_argument("--out", help="CSV to write")
    p.add_argument("--markdown", help="Markdown table to write")
    p.add_argument("--logs", help="comma-separated building names (default: all)")
    p.add_argument("--levels", default="moderate,strong")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--keep", help="keep the runs' files in this folder")
    p.add_argument("extra", nargs="*", help="more `map` flags, after --")
    args = p.parse_args()
    if not DATASETS.is_dir():
        print(f"skipped: {DATASETS} is absent", file=sys.stderr)
        return 0
    logs = gfs_logs()
    if args.logs:
        logs = {k: v for k, v in logs.items() if k in args.logs.split(",")}
    levels, seeds = args.levels.split(","), [int(s) for s in args.seeds.split(",")]
    work = args.keep or tempfile.mkdtemp(prefix="localization-")
    Path(work).mkdir(parents=True, exist_ok=True)
    truths = {}
    for name, log in logs.items():
        prefix = Path(work) / f"{name}-truth"
        if not Path(f"{prefix}.yaml").exists():
            run([args.bin, "map", log, "--out", prefix])
        truths[name] = read_map(prefix)
    rows = []
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(one, args.bin, name, log, level, seed, work, truths[name], args.extra)
                   for name, log in logs.items() for level in levels for seed in seeds]
        for f in futures:
            row = f.result()
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.out:
        with open(args.out, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    if args.markdown:
        lines = ["| building | level | seed | ATE (m) | RPE (m / °) | map F1 | matched / fell back | loops | time (s) | meets |",
                 "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            lines.append(f"| {r['log']} | {r['level']} | {r['seed']} | {r['ate_m']:.3f} | "
                         f"{r['rpe_trans_m']:.3f} / {r['rpe_rot_deg']:.2f} | {r['f1']:.3f} | "
                         f"{r['matched']} / {r['fell_back']} | {r['loops']} | {r['seconds']:.1f} | "
                         f"{'yes' if r['pass'] else 'no'} |")
        Path(args.markdown).write_text("\n".join(lines) + "\n")
    passed = sum(r["pass"] for r in rows)
    print(f"{passed} of {len(rows)} runs meet ATE <= 0.2 m (moderate) / 0.3 m (strong) and F1 >= 0.9",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
