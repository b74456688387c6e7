"""Seeded placement of non-overlapping discs in a rectangular region (random sequential addition).

``generate_assembly`` places the largest discs first, each at the first of a stream of uniform
random candidates (numpy's PCG64 seeded by the case) that overlaps nothing already placed,
keeping ``gap * r_min`` clear between discs (C12: no pair starts exactly touching). A cell grid
keeps each test O(1). Too dense a request is a CaseError naming the region.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .errors import CaseError

MAX_CANDIDATES = 20000   # per disc, before the region is declared too small


@njit(cache=True)
def _first_free(cx, cy, r, clear, xs, ys, rs, head, nxt, x0, y0, cell, ncx, ncy, rmax):
    """Index of the first candidate (cx[k], cy[k]) that is clear of all placed discs, or -1."""
    reach = int(math.ceil((r + rmax + clear) / cell))
    for k in range(cx.shape[0]):
        ix = int((cx[k] - x0) / cell)
        iy = int((cy[k] - y0) / cell)
        ok = True
        for gx in range(max(ix - reach, 0), min(ix + reach + 1, ncx)):
            if not ok:
                break
            for gy in range(max(iy - reach, 0), min(iy + reach + 1, ncy)):
                j = head[gx * ncy + gy]
                while j >= 0:
                    dx = cx[k] - xs[j]
                    dy = cy[k] - ys[j]
                    lim = r + rs[j] + clear
                    if dx * dx + dy * dy < lim * lim:
                        ok = False
                        break
                    j = nxt[j]
                if not ok:
                    break
        if ok:
            return k
    return -1


def generate_assembly(radii, counts, seed, region, gap=0.0, key="particles.generate.region"):
    """Return x, y, r arrays, numbered in cell order (rows of cells, bottom to top)."""
    rng = np.random.default_rng(seed)
    r_all = np.repeat(np.asarray(radii, dtype=float), counts)
    r_all = r_all[rng.permutation(len(r_all))]
    r_all = r_all[np.argsort(-r_all, kind="stable")]
    xmin, ymin, xmax, ymax = region
    rmax, rmin = float(r_all.max()), float(r_all.min())
    clear = gap * rmin
    if 2 * rmax > xmax - xmin or 2 * rmax > ymax - ymin:
        raise CaseError(key, list(region), f"a region wider and taller than the largest disc diameter {2 * rmax:g} m")
    cell = 2 * rmax + clear
    ncx = max(1, int(math.ceil((xmax - xmin) / cell)))
    ncy = max(1, int(math.ceil((ymax - ymin) / cell)))
    head = -np.ones(ncx * ncy, dtype=np.int64)
    n = len(r_all)
    xs, ys, nxt = np.zeros(n), np.zeros(n), -np.ones(n, dtype=np.int64)
    batch = 64
    for i, r in enumerate(r_all):
        placed = False
        for _ in range(MAX_CANDIDATES // batch):
            cx = rng.uniform(xmin + r, xmax - r, batch)
            cy = rng.uniform(ymin + r, ymax - r, batch)
            k = _first_free(cx, cy, r, clear, xs, ys, r_all, head, nxt, xmin, ymin, cell, ncx, ncy, rmax)
            if k >= 0:
                xs[i], ys[i] = cx[k], cy[k]
                c = int((xs[i] - xmin) / cell) * ncy + int((ys[i] - ymin) / cell)
                nxt[i] = head[c]
                head[c] = i
                placed = True
                break
        if not placed:
            frac = float(np.sum(math.pi * r_all ** 2)) / ((xmax - xmin) * (ymax - ymin))
            raise CaseError(key, list(region),
                            f"a region large enough: disc {i} of {n} found no free place after {MAX_CANDIDATES} "
                            f"tries (requested area fraction {frac:.2f}; random placement jams near 0.5)")
    # number the discs in cell order (rows of cells of width 2 r_max, bottom to top): neighbours in space are
    # neighbours in memory, which keeps the contact loop cache-friendly for large assemblies
    order = np.lexsort((np.floor((xs - xmin) / cell), np.floor((ys - ymin) / cell)))
    return xs[order], ys[order], r_all[order]
