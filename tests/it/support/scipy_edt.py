#!/usr/bin/env python3
"""Checks conegrid's squared distance field against SciPy's exact transform.

Usage: scipy_edt.py MASK.npy SQUARED.npy CAP [--signed]

MASK is uint8 (1 = obstacle), SQUARED conegrid's int32 field. SciPy's
distance_transform_edt gives, with return_indices, the nearest site of every cell, from
which the squared distance is an exact integer; values are capped at CAP squared as
conegrid caps them. Prints one JSON line (cells, mismatches, first mismatch) and exits 1
on any mismatch.
"""
import json
import sys

import numpy as np
from scipy import ndimage


def squared_to_nearest(sites):
    """Squared distance from every cell to the nearest True cell (exact integers)."""
    if not sites.any():
        return None
    _, (iy, ix) = ndimage.distance_transform_edt(~sites, return_indices=True)
    y, x = np.indices(sites.shape)
    return (iy - y).astype(np.int64) ** 2 + (ix - x).astype(np.int64) ** 2


def main():
    mask = np.load(sys.argv[1]).astype(bool)
    ours = np.load(sys.argv[2]).astype(np.int64)
    cap2 = int(sys.argv[3]) ** 2
    signed = "--signed" in sys.argv[4:]
    full = np.full(mask.shape, cap2, dtype=np.int64)
    outside = squared_to_nearest(mask)
    truth = np.minimum(outside if outside is not None else full, cap2)
    truth[mask] = 0
    if signed:
        inside = squared_to_nearest(~mask)
        inside = np.minimum(inside if inside is not None else full, cap2)
        truth[mask] = -inside[mask]
    bad = np.argwhere(truth != ours)
    first = None
    if len(bad):
        y, x = bad[0]
        first = {"row": int(y), "column": int(x), "scipy": int(truth[y, x]), "conegrid": int(ours[y, x])}
    print(json.dumps({"cells": int(mask.size), "mismatches": int(len(bad)), "first": first}))
    sys.exit(1 if len(bad) else 0)


if __name__ == "__main__":
    main()
