"""Seeded placement of non-overlapping discs in a rectangular region (random sequential addition).

``generate_assembly`` places the largest discs first, each at the first of a stream of uniform
random candidates (numpy's PCG64 seeded by the case) that overlaps nothing already placed,
keeping ``gap * r_min`` clear between discs (C12: no pair starts exactly touching). A cell grid
keeps each test O(1). Too dense a request is a CaseError naming the region. ``check_placement`` is the
loader's check of any placement (discs inside the walls, overlaps within the tolerance), on a cell grid too.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from numba import njit

from .errors import CaseError

MAX_CANDIDATES = 20000   # per disc, before the region is declared too small
PROGRESS_FROM = 500_000  # from this many discs a progress line on stderr (a terminal only) while they are placed
PROGRESS_CHUNK = 250_000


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


@njit(cache=True)
def _place(rng, r_all, start, stop, xs, ys, head, nxt, clear, xmin, ymin, xmax, ymax, cell, ncx, ncy, rmax, tries,
           batch):
    """Place discs start..stop-1 in turn (compiled, drawing from the case's generator the same stream as numpy:
    per try ``batch`` x then ``batch`` y candidates) into xs, ys and the cell lists head, nxt: -1, or the index
    of the first disc that found no place."""
    for i in range(start, stop):
        r = r_all[i]
        placed = False
        for _ in range(tries):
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
            return i
    return -1


def generate_assembly(radii, counts, seed, region, gap=0.0, key="particles.generate.region"):
    """Return x, y, r arrays, numbered in cell order (rows of cells, bottom to top)."""
    rng = np.random.default_rng(seed)
    r_all = np.repeat(np.asarray(radii, dtype=float), counts)
    r_all = r_all[rng.permutation(len(r_all))]
    r_all = r_all[np.argsort(-r_all, kind="stable")]
    xmin, ymin, xmax, ymax = (float(v) for v in region)
    rmax, rmin = float(r_all.max()), float(r_all.min())
    clear = gap * rmin
    if 2 * rmax > xmax - xmin or 2 * rmax > ymax - ymin:
        raise CaseError(key, list(region), f"a region wider and taller than the largest disc diameter {2 * rmax:g} m")
    cell = 2 * rmax + clear
    ncx = max(1, int(math.ceil((xmax - xmin) / cell)))
    ncy = max(1, int(math.ceil((ymax - ymin) / cell)))
    n = len(r_all)
    head = -np.ones(ncx * ncy, dtype=np.int64)
    xs, ys, nxt = np.zeros(n), np.zeros(n), -np.ones(n, dtype=np.int64)
    shown = n >= PROGRESS_FROM and sys.stderr.isatty()
    t0, failed = time.monotonic(), -1
    for start in range(0, n, PROGRESS_CHUNK):
        failed = _place(rng, r_all, start, min(start + PROGRESS_CHUNK, n), xs, ys, head, nxt, clear, xmin, ymin, xmax,
                        ymax, cell, ncx, ncy, rmax, MAX_CANDIDATES // 64, 64)
        if shown:
            sys.stderr.write(f"\rplacing discs: {min(start + PROGRESS_CHUNK, n):,} / {n:,} "
                             f"({time.monotonic() - t0:.0f} s)\x1b[K")
            sys.stderr.flush()
        if failed >= 0:
            break
    if shown:
        sys.stderr.write("\r\x1b[K")
    if failed >= 0:
        frac = float(np.sum(math.pi * r_all ** 2)) / ((xmax - xmin) * (ymax - ymin))
        raise CaseError(key, list(region),
                        f"a region large enough: disc {failed} of {n} found no free place after {MAX_CANDIDATES} "
                        f"tries (requested area fraction {frac:.2f}; random placement jams near 0.5)")
    # number the discs in cell order (rows of cells of width 2 r_max, bottom to top): neighbours in space are
    # neighbours in memory, which keeps the contact loop cache-friendly for large assemblies
    order = np.lexsort((np.floor((xs - xmin) / cell), np.floor((ys - ymin) / cell)))
    return xs[order], ys[order], r_all[order]


# ----------------------------------------------------------------------------- placement check
MAX_SPAN_RADII = 1.0e9   # the scene's extent in smallest radii (beyond it a double cannot resolve 1e-7 r of overlap)


@njit(cache=True)
def _lower(keys, key, lo, hi):
    """First index in [lo, hi) of the sorted ``keys`` that is >= key."""
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _first_overlap(keys, row, xs, ys, rs, ids, tol):
    """Over discs sorted by cell key (ix * row + iy; cells 2 r_max wide, so that overlapping discs are in
    neighbouring cells), the overlapping pair (i, j, overlap), i < j in the case's numbering, with the smallest
    (i, j); (-1, -1, 0) if none. Each pair of neighbouring cells is visited once: O(N) after the sort."""
    n = keys.shape[0]
    bi, bj, bov = -1, -1, 0.0
    start = 0
    while start < n:
        end = start + 1
        while end < n and keys[end] == keys[start]:
            end += 1
        # the cell itself, then (ix, iy + 1), (ix + 1, iy - 1), (ix + 1, iy), (ix + 1, iy + 1)
        for c in range(5):
            if c == 0:
                lo, hi = start, end
            else:
                want = keys[start] + (1 if c == 1 else row + c - 3)
                lo = _lower(keys, want, end, n)
                hi = lo
                while hi < n and keys[hi] == want:
                    hi += 1
            for p in range(start, end):
                for q in range(lo if c else p + 1, hi):
                    dx = xs[q] - xs[p]
                    dy = ys[q] - ys[p]
                    ov = rs[p] + rs[q] - math.sqrt(dx * dx + dy * dy)
                    if ov > tol * min(rs[p], rs[q]):
                        i, j = min(ids[p], ids[q]), max(ids[p], ids[q])
                        if bi < 0 or i < bi or (i == bi and j < bj):
                            bi, bj, bov = i, j, ov
        start = end
    return bi, bj, bov


def _check_segment(x, y, r, w, tol: float) -> None:
    """No disc overlapping the segment ``w`` by more than tol * its radius (walls.segment_contact)."""
    from .walls import segment_contacts
    delta = segment_contacts(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                             np.asarray(r, dtype=np.float64), *w.point, *w.end)[0]
    over = np.nonzero(delta > tol * r)[0]
    if over.size:
        i = int(over[0])
        raise CaseError(f"particles[{i}]", {"r": float(r[i]), "overlap": float(delta[i])},
                        f"an overlap with wall '{w.name}' (a segment) of at most {tol:g} x radius "
                        f"(particles.overlap_tolerance)")


def check_placement(x, y, r, walls, tol: float, check_pairs: bool = True) -> None:
    """Discs inside every wall; no disc-disc or disc-wall overlap beyond tol * (smaller radius). The pair check
    sorts the discs by cells of 2 r_max (numpy) and compares neighbouring cells only (compiled): O(N) after the
    O(N log N) sort, about 1 s for 10^6 discs. CaseError names the first offending disc."""
    for w in walls:
        if w.shape == "segment":            # two-sided: a disc may start on either side, within the tolerance
            _check_segment(x, y, r, w, tol)
            continue
        d = (x - w.point[0]) * w.normal[0] + (y - w.point[1]) * w.normal[1]
        outside = np.nonzero(d <= 0.0)[0]
        if outside.size:
            i = int(outside[0])
            raise CaseError(f"particles[{i}]", {"x": float(x[i]), "y": float(y[i])},
                            f"a disc centre inside wall '{w.name}' (on the side its normal points to)")
        over = np.nonzero(r - d > tol * r)[0]
        if over.size:
            i = int(over[0])
            raise CaseError(f"particles[{i}]", {"r": float(r[i]), "overlap": float(r[i] - d[i])},
                            f"an overlap with wall '{w.name}' of at most {tol:g} x radius "
                            f"(particles.overlap_tolerance)")
    if not check_pairs or len(r) < 2:
        return
    x0, y0, rmin = float(x.min()), float(y.min()), float(r.min())
    span = max(float(x.max()) - x0, float(y.max()) - y0)
    if not span <= MAX_SPAN_RADII * rmin:
        i = int(np.argmax(np.maximum(np.abs(x - x0), np.abs(y - y0))))
        raise CaseError(f"particles[{i}]", {"x": float(x[i]), "y": float(y[i])},
                        f"disc centres within {MAX_SPAN_RADII:g} smallest radii ({MAX_SPAN_RADII * rmin:g} m) of each "
                        f"other (here {span:g} m: double precision cannot resolve the overlaps of such a scene)")
    cell = 2.0 * float(r.max()) * (1.0 + 1e-9)
    ix = np.floor((x - x0) / cell).astype(np.int64)        # at most 5e8 cells a side (MAX_SPAN_RADII)
    iy = np.floor((y - y0) / cell).astype(np.int64)
    row = int(iy.max()) + 2                                  # iy + 1 and iy - 1 stay inside a row's keys
    keys = ix * row + iy + 1
    order = np.argsort(keys, kind="stable")
    i, j, overlap = _first_overlap(keys[order], row, x[order], y[order], r[order], order.astype(np.int64), float(tol))
    if i >= 0:
        raise CaseError(f"particles[{i}]", {"with": int(j), "overlap": float(overlap)},
                        f"discs overlapping by at most {tol:g} x the smaller radius (particles.overlap_tolerance)")


# ----------------------------------------------------------------------------- dense packings at scale
def dense_packing(n: int, seed: int = 1, r: float = 0.008, spread: float = 0.01, jitter: float = 0.001) -> dict:
    """A dense packing of ``n`` discs for scale tests, in O(N) and deterministic from ``seed``: a triangular
    lattice of spacing a = 2 r (rows along x, every other row shifted by a/2, about as many rows as columns),
    each centre moved by up to ``jitter`` a, radii a/2 (1 + spread/3 - spread u), u uniform in [0, 1): about
    half the lattice neighbours overlap, by at most ~spread a (a packing under load; area fraction ~0.89).
    Four walls touch the outer discs (left, right, bottom, top). Returns a state document (``case.read_state``
    format: particles with zero velocities, walls) any engine can start from; not a specimen prepared by a
    protocol, but one with a dense packing's pairs and contacts per disc (about 3 and 1.5) at any N."""
    from .case import STATE_FORMAT
    rng = np.random.default_rng(seed)
    a = 2.0 * r
    ncol = max(2, int(math.ceil(math.sqrt(n * math.sqrt(3.0) / 2.0))))
    k = np.arange(n)
    row, col = k // ncol, k % ncol
    x = a / 2 + col * a + (row % 2) * (a / 2) + jitter * a * rng.uniform(-1.0, 1.0, n)
    y = a / 2 + row * a * math.sqrt(3.0) / 2 + jitter * a * rng.uniform(-1.0, 1.0, n)
    rad = a / 2 * (1.0 + spread / 3 - spread * rng.uniform(0.0, 1.0, n))
    width, height = (ncol + 0.5) * a, float(y.max() + a / 2)
    walls = [{"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
             {"name": "right", "point": [width, 0.0], "normal": [-1.0, 0.0]},
             {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
             {"name": "top", "point": [0.0, height], "normal": [0.0, -1.0]}]
    zero = [0.0] * n
    return {"format": STATE_FORMAT, "case": f"dense{n}", "stage": "generated", "step": 0, "t": 0.0,
            "particles": {"x": x.tolist(), "y": y.tolist(), "r": rad.tolist(), "vx": zero, "vy": zero, "omega": zero},
            "walls": walls, "note": f"reference_dem.packing.dense_packing({n}, seed={seed}): jittered triangular "
                                    f"lattice, a = {a:g} m, spread {spread:g}, jitter {jitter:g}"}


def dense_compression(state_path: str, n: int, width: float, height: float, duration: float = 0.1) -> dict:
    """The biaxial protocol's compression stage on a ``dense_packing`` state (a case as a raw dict): the effects
    and stresses of cases/biaxial10k.toml (confining force 20 N per 0.128 m of height on servo sides, the top
    platen at its strain rate 0.078 /s but at most its speed 0.14 m/s: beyond 10^4 discs the strain rate falls,
    to 0.01 /s at 10^6, as the discs under the platen would otherwise move a skin's width every few steps;
    phi = 30 deg, frictionless walls) but no gravity (the lattice carries no weight: under gravity its start
    would be a collapse, not a compression), ``duration`` seconds."""
    side = 20.0 * height / 0.128
    # biaxial10k's gain 1e-3 m/(s N) at 10^4 discs; the wall's stiffness grows with its contacts (~sqrt(N))
    servo = {"motion": "servo", "target_force": side, "gain": 1e-3 * math.sqrt(1e4 / max(n, 1)), "v_max": 0.1}
    return {"case": {"name": f"dense{n}"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
            "particles": {"packing": str(state_path), "overlap_tolerance": 0.1},
            "walls": [{"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
                      {"name": "right", "point": [width, 0.0], "normal": [-1.0, 0.0]},
                      {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
                      {"name": "top", "point": [0.0, height], "normal": [0.0, -1.0]}],
            "effects": {"normal_spring": {"kn": 1.0e4},
                        "tangential_spring": {"kt": 5.0e3, "lever": "contact_point"}, "dashpots": {"beta": 5.0e-4},
                        "coulomb": {"phi_deg": 30.0}},
            "time": {"dt": 1.0e-4}, "output": {"series_every": 1000000, "snapshot_every": 0},
            "stages": [{"name": "compression", "duration": duration,
                        "walls": {"left": servo, "right": dict(servo),
                                  "top": {"motion": "velocity", "velocity": [0.0, -min(0.078 * height, 0.14)]}}}]}
