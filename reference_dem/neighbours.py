"""Neighbour search: a Verlet list with skin, built with a cell list (O(N)).

Pairs (i < j) whose centre distance is below r_i + r_j + skin are listed in CSR form
(``start[i] .. start[i+1]`` index ``nbr``; ``pair_i[h]`` is the i of pair h), with j sorted inside
each row so that a rebuild can carry each pair's contact history (``hist`` rows) over by a linear
merge. The list is rebuilt when any disc has moved more than skin/2 since the last build (then no
contact can be missed).
All arrays are preallocated; a build that needs more room reports it instead of allocating.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .effects import A_BREAK, H_FN, H_FT, H_OUT_FN, H_OUT_FT, H_OUT_OV
from .walls import segment_contact

# info[] slots written by build_verlet
INFO_STATUS, INFO_NEED_PAIRS, INFO_NEED_CELLS, INFO_BUILDS = 0, 1, 2, 3
STATUS_OK, STATUS_GROW, STATUS_NONFINITE = 0, 1, 2


@njit(cache=True, error_model="numpy")
def needs_rebuild(pos, ref_pos, half_skin):
    lim = half_skin * half_skin
    for i in range(pos.shape[0]):
        dx = pos[i, 0] - ref_pos[i, 0]
        dy = pos[i, 1] - ref_pos[i, 1]
        if dx * dx + dy * dy > lim:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _cell_grid(pos, rad, skin, cell_head, cell_next, info):
    """The discs sorted into square cells 2 r_max + skin wide over their bounding box (linked lists cell_head,
    cell_next). Returns (ok, x0, y0, cell, ncx, ncy); not ok: info says why (a non-finite position, or
    more cells needed than cell_head holds)."""
    n = pos.shape[0]
    rmax = 0.0
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for i in range(n):
        rmax = max(rmax, rad[i])
        x0 = min(x0, pos[i, 0])
        y0 = min(y0, pos[i, 1])
        x1 = max(x1, pos[i, 0])
        y1 = max(y1, pos[i, 1])
    if not (np.isfinite(x0) and np.isfinite(x1) and np.isfinite(y0) and np.isfinite(y1)):
        info[INFO_STATUS] = STATUS_NONFINITE
        return False, 0.0, 0.0, 0.0, 0, 0
    cell = 2.0 * rmax + skin
    ncx = int((x1 - x0) / cell) + 1
    ncy = int((y1 - y0) / cell) + 1
    if ncx * ncy > cell_head.shape[0]:
        info[INFO_STATUS] = STATUS_GROW
        info[INFO_NEED_CELLS] = ncx * ncy
        return False, 0.0, 0.0, 0.0, 0, 0
    for c in range(ncx * ncy):
        cell_head[c] = -1
    for i in range(n):
        c = int((pos[i, 0] - x0) / cell) * ncy + int((pos[i, 1] - y0) / cell)
        cell_next[i] = cell_head[c]
        cell_head[c] = i
    return True, x0, y0, cell, ncx, ncy


@njit(cache=True, error_model="numpy")
def build_verlet(pos, rad, skin, start, nbr, pair_i, hist, start2, nbr2, hist2, cell_head, cell_next, ref_pos, info):
    """Rebuild the list in place. Returns True on success; False (info says what size is needed) otherwise."""
    n = pos.shape[0]
    ok, x0, y0, cell, ncx, ncy = _cell_grid(pos, rad, skin, cell_head, cell_next, info)
    if not ok:
        return False
    cap = nbr2.shape[0]
    count = 0
    for i in range(n):
        start2[i] = count
        ix = int((pos[i, 0] - x0) / cell)
        iy = int((pos[i, 1] - y0) / cell)
        for gx in range(max(ix - 1, 0), min(ix + 2, ncx)):
            for gy in range(max(iy - 1, 0), min(iy + 2, ncy)):
                j = cell_head[gx * ncy + gy]
                while j >= 0:
                    if j > i:
                        dx = pos[j, 0] - pos[i, 0]
                        dy = pos[j, 1] - pos[i, 1]
                        lim = rad[i] + rad[j] + skin
                        if dx * dx + dy * dy < lim * lim:
                            if count < cap:
                                # insertion keeps the row sorted by j
                                k = count
                                while k > start2[i] and nbr2[k - 1] > j:
                                    nbr2[k] = nbr2[k - 1]
                                    k -= 1
                                nbr2[k] = j
                            count += 1
                    j = cell_next[j]
    start2[n] = count
    if count > cap:
        info[INFO_STATUS] = STATUS_GROW
        info[INFO_NEED_PAIRS] = count
        return False
    # carry history over: both rows are sorted by j
    ncol = hist.shape[1]
    for i in range(n):
        ko = start[i]
        ko_end = start[i + 1]
        for k in range(start2[i], start2[i + 1]):
            j = nbr2[k]
            while ko < ko_end and nbr[ko] < j:
                ko += 1
            if ko < ko_end and nbr[ko] == j:
                for c in range(ncol):
                    hist2[k, c] = hist[ko, c]
            else:
                for c in range(ncol):
                    hist2[k, c] = 0.0
    for i in range(n + 1):
        start[i] = start2[i]
    for i in range(n):
        for k in range(start2[i], start2[i + 1]):
            pair_i[k] = i
    for k in range(count):
        nbr[k] = nbr2[k]
        for c in range(ncol):
            hist[k, c] = hist2[k, c]
    for i in range(n):
        ref_pos[i, 0] = pos[i, 0]
        ref_pos[i, 1] = pos[i, 1]
    info[INFO_BUILDS] += 1
    info[INFO_STATUS] = STATUS_OK
    return True


@njit(cache=True, error_model="numpy")
def build_wall_candidates(pos, rad, skin, wpoint, wnormal, wref, whist, wcand, wcount, kn, kt, acc):
    """List the disc-wall pairs (i, w) closer than r_i + skin (the wall loop visits only these); their history
    rows are whist[i * nw + w].

    A pair that leaves the list while its history still says 'in contact' is released here (its spring
    energy booked as d_break), so that the history of every pair off the list is zero.
    """
    nw = wpoint.shape[0]
    m = 0
    for i in range(pos.shape[0]):
        for w in range(nw):
            h = i * nw + w
            d = (pos[i, 0] - wpoint[w, 0]) * wnormal[w, 0] + (pos[i, 1] - wpoint[w, 1]) * wnormal[w, 1]
            if d < rad[i] + skin:
                wcand[m, 0] = i
                wcand[m, 1] = w
                m += 1
            elif whist[h, H_OUT_OV] > 0.0:
                if kn > 0.0:
                    acc[A_BREAK] += 0.5 * whist[h, H_FN] * whist[h, H_FN] / kn
                if kt > 0.0:
                    acc[A_BREAK] += 0.5 * whist[h, H_FT] * whist[h, H_FT] / kt
                for c in (H_FN, H_FT, H_OUT_FN, H_OUT_FT, H_OUT_OV):
                    whist[h, c] = 0.0
    wcount[0] = m
    for w in range(nw):
        wref[w, 0] = wpoint[w, 0]
        wref[w, 1] = wpoint[w, 1]


@njit(cache=True, error_model="numpy")
def _release(whist, h, kn, kt, acc):
    """A disc-wall pair off the candidate list while its history says 'in contact': its spring energy is
    booked as d_break and its history cleared."""
    if kn > 0.0:
        acc[A_BREAK] += 0.5 * whist[h, H_FN] * whist[h, H_FN] / kn
    if kt > 0.0:
        acc[A_BREAK] += 0.5 * whist[h, H_FT] * whist[h, H_FT] / kt
    for c in (H_FN, H_FT, H_OUT_FN, H_OUT_FT, H_OUT_OV):
        whist[h, c] = 0.0


@njit(cache=True, error_model="numpy")
def build_segment_candidates(pos, rad, skin, wpoint, wnormal, wend, wshape, wref, wendref, whist, wcand, wcount, kn,
                             kt, acc):
    """``build_wall_candidates`` for a case with segment walls (wshape[w] = 1): a segment's candidates are the
    discs closer than r_i + skin to the segment; both end points are the references of the rebuild test."""
    nw = wpoint.shape[0]
    m = 0
    for i in range(pos.shape[0]):
        for w in range(nw):
            h = i * nw + w
            if wshape[w] == 0:
                near = ((pos[i, 0] - wpoint[w, 0]) * wnormal[w, 0] + (pos[i, 1] - wpoint[w, 1]) * wnormal[w, 1]
                        < rad[i] + skin)
            else:
                near = segment_contact(pos[i, 0], pos[i, 1], rad[i], wpoint[w, 0], wpoint[w, 1], wend[w, 0],
                                       wend[w, 1])[0] > -skin
            if near:
                wcand[m, 0] = i
                wcand[m, 1] = w
                m += 1
            elif whist[h, H_OUT_OV] > 0.0:
                _release(whist, h, kn, kt, acc)
    wcount[0] = m
    for w in range(nw):
        wref[w, 0] = wpoint[w, 0]
        wref[w, 1] = wpoint[w, 1]
        wendref[w, 0] = wend[w, 0]
        wendref[w, 1] = wend[w, 1]


@njit(parallel=True, cache=True, error_model="numpy")
def build_cross(start, nbr, block, cross_h, cstart, tcstart, tclist, cursor):
    """The pairs that join two blocks of ``block`` discs (i // block < j // block), for the threaded kernel:
    cross_h[c] = h for the c-th of them in increasing h, cstart[b] .. cstart[b+1] those of block b's rows (in a
    row they come last: j is sorted); tclist[tcstart[k] .. tcstart[k+1]] the c in which disc k is j, in
    increasing c (= h). ``cursor``: scratch of n + 1 entries (the rebuild's start2). Returns their number."""
    n = start.shape[0] - 1
    nb = (n + block - 1) // block
    for b in prange(nb):
        kend = min(n, (b + 1) * block)
        k = 0
        for h in range(start[b * block], start[kend]):
            if nbr[h] >= kend:
                k += 1
        cstart[b + 1] = k
    cstart[0] = 0
    for b in range(nb):
        cstart[b + 1] += cstart[b]
    for b in prange(nb):
        kend = min(n, (b + 1) * block)
        c = cstart[b]
        for h in range(start[b * block], start[kend]):
            if nbr[h] >= kend:
                cross_h[c] = h
                c += 1
    c = cstart[nb]
    for k in range(n + 1):
        tcstart[k] = 0
    for q in range(c):
        tcstart[nbr[cross_h[q]] + 1] += 1
    for k in range(n):
        tcstart[k + 1] += tcstart[k]
    for k in range(n):
        cursor[k] = tcstart[k]
    for q in range(c):
        k = nbr[cross_h[q]]
        tclist[cursor[k]] = q
        cursor[k] += 1
    return c


@njit(parallel=True, cache=True, error_model="numpy")
def build_wall_candidates_blocks(pos, rad, skin, wpoint, wnormal, wref, whist, wcand, wcount, kn, kt, acc, block,
                                 bscr, bacc):
    """``build_wall_candidates`` with the discs of each block of ``block`` in parallel (each block lists its
    candidates in its own region of wcand, then the regions are packed: the same list, in the same order); the
    break energy of released pairs is summed per block (bacc[b, A_BREAK], zero on entry) and added in block
    order. bscr: scratch (3, blocks + 1) as for build_verlet_blocks."""
    n = pos.shape[0]
    nw = wpoint.shape[0]
    nb = (n + block - 1) // block
    cnt = bscr[1]
    for b in prange(nb):
        m = b * block * nw
        e = 0.0
        for i in range(b * block, min(n, (b + 1) * block)):
            for w in range(nw):
                h = i * nw + w
                d = (pos[i, 0] - wpoint[w, 0]) * wnormal[w, 0] + (pos[i, 1] - wpoint[w, 1]) * wnormal[w, 1]
                if d < rad[i] + skin:
                    wcand[m, 0] = i
                    wcand[m, 1] = w
                    m += 1
                elif whist[h, H_OUT_OV] > 0.0:
                    if kn > 0.0:
                        e += 0.5 * whist[h, H_FN] * whist[h, H_FN] / kn
                    if kt > 0.0:
                        e += 0.5 * whist[h, H_FT] * whist[h, H_FT] / kt
                    for c in (H_FN, H_FT, H_OUT_FN, H_OUT_FT, H_OUT_OV):
                        whist[h, c] = 0.0
        cnt[b] = m - b * block * nw
        bacc[b, A_BREAK] = e
    m = 0
    for b in range(nb):
        for k in range(b * block * nw, b * block * nw + cnt[b]):
            wcand[m, 0] = wcand[k, 0]
            wcand[m, 1] = wcand[k, 1]
            m += 1
        if bacc[b, A_BREAK] != 0.0:
            acc[A_BREAK] += bacc[b, A_BREAK]
            bacc[b, A_BREAK] = 0.0
    wcount[0] = m
    for w in range(nw):
        wref[w, 0] = wpoint[w, 0]
        wref[w, 1] = wpoint[w, 1]


@njit(cache=True, error_model="numpy")
def _fill_rows(k0, k1, pos, rad, skin, x0, y0, cell, ncx, ncy, cell_head, cell_next, start2, nbr2, at, cap):
    """Rows k0 .. k1-1 of the list (j > i, sorted by j) written from nbr2[at] on, start2[i] absolute; returns
    the count, or -1 when more than ``cap`` entries would be needed."""
    count = at
    for i in range(k0, k1):
        start2[i] = count
        ix = int((pos[i, 0] - x0) / cell)
        iy = int((pos[i, 1] - y0) / cell)
        for gx in range(max(ix - 1, 0), min(ix + 2, ncx)):
            for gy in range(max(iy - 1, 0), min(iy + 2, ncy)):
                j = cell_head[gx * ncy + gy]
                while j >= 0:
                    if j > i:
                        dx = pos[j, 0] - pos[i, 0]
                        dy = pos[j, 1] - pos[i, 1]
                        lim = rad[i] + rad[j] + skin
                        if dx * dx + dy * dy < lim * lim:
                            if count >= at + cap:
                                return -1
                            k = count
                            while k > start2[i] and nbr2[k - 1] > j:
                                nbr2[k] = nbr2[k - 1]
                                k -= 1
                            nbr2[k] = j
                            count += 1
                    j = cell_next[j]
    return count - at


@njit(parallel=True, cache=True, error_model="numpy")
def build_verlet_blocks(pos, rad, skin, block, start, nbr, pair_i, hist, start2, nbr2, hist2, cell_head, cell_next,
                        ref_pos, info, bscr):
    """``build_verlet`` with the rows of each block of ``block`` discs searched in parallel, each block into its
    own region of nbr2 (sized from its present rows), then packed: the same list, history and result as
    ``build_verlet``, which it calls on the first build or when a region would overflow. bscr: scratch (3,
    blocks + 1): the regions' offsets, their counts, the blocks' final offsets."""
    n = pos.shape[0]
    nb = (n + block - 1) // block
    off, cnt, fin = bscr[0], bscr[1], bscr[2]
    total = 0
    for b in range(nb):
        off[b] = total
        old = start[min(n, (b + 1) * block)] - start[b * block]
        total += old + old // 4 + 64
    off[nb] = total
    if start[n] == 0 or total > nbr2.shape[0]:
        return build_verlet(pos, rad, skin, start, nbr, pair_i, hist, start2, nbr2, hist2, cell_head, cell_next,
                            ref_pos, info)
    ok, x0, y0, cell, ncx, ncy = _cell_grid(pos, rad, skin, cell_head, cell_next, info)
    if not ok:
        return False
    for b in prange(nb):
        cnt[b] = _fill_rows(b * block, min(n, (b + 1) * block), pos, rad, skin, x0, y0, cell, ncx, ncy, cell_head,
                            cell_next, start2, nbr2, off[b], off[b + 1] - off[b])
    total = 0
    for b in range(nb):
        if cnt[b] < 0:         # a region too small: the serial build (the same result)
            return build_verlet(pos, rad, skin, start, nbr, pair_i, hist, start2, nbr2, hist2, cell_head,
                                cell_next, ref_pos, info)
        fin[b] = total
        total += cnt[b]
    ncol = hist.shape[1]
    for b in prange(nb):       # carry history over row by row (both rows sorted by j), inside the regions
        k1 = min(n, (b + 1) * block)
        for i in range(b * block, k1):
            end = start2[i + 1] if i + 1 < k1 else off[b] + cnt[b]
            ko = start[i]
            ko_end = start[i + 1]
            for k in range(start2[i], end):
                j = nbr2[k]
                while ko < ko_end and nbr[ko] < j:
                    ko += 1
                if ko < ko_end and nbr[ko] == j:
                    for c in range(ncol):
                        hist2[k, c] = hist[ko, c]
                else:
                    for c in range(ncol):
                        hist2[k, c] = 0.0
    for b in prange(nb):       # pack the regions in block order (the old list is no longer read)
        k0 = b * block
        k1 = min(n, (b + 1) * block)
        shift = off[b] - fin[b]
        for i in range(k0, k1):
            end = start2[i + 1] if i + 1 < k1 else off[b] + cnt[b]
            start[i] = start2[i] - shift
            for k in range(start2[i], end):
                nbr[k - shift] = nbr2[k]
                pair_i[k - shift] = i
                for c in range(ncol):
                    hist[k - shift, c] = hist2[k, c]
            ref_pos[i, 0] = pos[i, 0]
            ref_pos[i, 1] = pos[i, 1]
    start[n] = total
    info[INFO_BUILDS] += 1
    info[INFO_STATUS] = STATUS_OK
    return True
