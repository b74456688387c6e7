"""The threaded step: the same effects' lines as the serial step (``assemble``), run on every core for large N,
with results that do not depend on the number of threads.

From ``THREADS_FROM`` discs the engine uses this kernel (whatever the thread count, so that a case's results
are one and the same on any machine); below it the serial step of ``assemble`` runs, unchanged. The discs are
cut into blocks of ``block_size(N)`` consecutive discs (fixed by N; discs are numbered in cell order, so a
block is a strip of space). One step:

1. the disc pass (kick, drift, clear) over the blocks in parallel; each block sums its own energy terms
   (dashpot and rolling power), finiteness check and largest displacement; the sums are added in block order;
2. walls move (serial); the neighbour check: the disc list rebuilt in parallel when a disc moved skin/2
   (``neighbours.build_verlet_blocks``, the same list as ``build_verlet``), the wall candidates when a disc
   and a wall together closed in by skin/2 (``build_wall_candidates_blocks``);
3. forces, two parallel passes. Cross pass: the pairs whose j lies in a later block (~3 %, the last entries
   of a row) each write their force and per-disc shares into their own row of ``pout`` (a local two-row view
   named as the per-disc arrays takes the effects' lines unchanged). Own pass: each block takes its discs'
   cross pairs as j (in pair order), then walks its rows in pair order: a cross pair's share of i from
   ``pout``, every other pair (both discs in the block) computed with the serial step's text. No two threads
   write one place, and every disc adds its forces in the serial loop's order; then the walls (serial text).

So forces, positions and velocities are the serial step's bit for bit (except with rolling resistance: its
torque and the spring's are summed per cross pair first); the energy accumulators differ from the serial
step's by rounding only (summed per block), never with the thread count. Threads: ``CROSSDEM_THREADS``
(default: every core numba sees) or ``Simulation(case, threads=...)``; meta['engine'] records them.
"""
from __future__ import annotations

import os
import re

import numba
import numpy as np

from . import assemble as asm
from .effects import ARRAYS, N_ACC
from .effects.base import indent

THREADS_FROM = 10_000      # discs: from here the threaded kernel (decided by N only, never by the thread count)
BLOCK_RANGE = (2048, 65536)  # discs per block: N // 16 within this range (set by N: never by the thread count)
# per-disc arrays a pair's lines may add to (components), beside the skeleton's own force
DISC_ARRAYS = {"torque": 1, "fdamp": 2, "tdamp": 1, **{a: 1 for a in ARRAYS}}
_READ = {"hist", "acc", "omega"}      # what else a pair's lines may index (its own history row, its block's acc)

__all__ = ["THREADS_FROM", "uses_threads", "block_size", "thread_count", "threaded_source", "compile_threaded",
           "Scratch"]


# OpenMP first: its threads wait spinning between the step's parallel loops (a launch ~2 us against ~40 us for
# numba's workqueue); an explicit NUMBA_THREADING_LAYER(_PRIORITY) wins
if not ({"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ)):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


def block_size(n: int) -> int:
    """Discs per block for N discs: 16 blocks (two threads share them evenly), within BLOCK_RANGE (a block
    costs ~1 us, and its cross pairs, computed apart, grow as it shrinks). The energy sums' rounding depends
    on it; the forces do not."""
    return max(BLOCK_RANGE[0], min(BLOCK_RANGE[1], n // 16))


def thread_count(threads=None) -> int:
    """The threads a threaded run uses: ``threads``, else ``CROSSDEM_THREADS``, else every core numba sees."""
    most = numba.config.NUMBA_NUM_THREADS
    value = threads if threads is not None else os.environ.get("CROSSDEM_THREADS") or most
    try:
        t = int(value)
    except (TypeError, ValueError):
        t = 0
    if not 1 <= t <= most:
        raise ValueError(f"threads = {value!r}: expected a whole number from 1 to {most} (the cores numba sees; "
                         f"CROSSDEM_THREADS or the engine's threads option)")
    return t


def _outputs(lines: list[str]) -> list[tuple[str, int]]:
    """(array, components) of the per-disc arrays the pair lines write, in DISC_ARRAYS order; refuses any other
    array a pair line indexes (the threaded kernel would not gather it)."""
    used = set(re.findall(r"\b([A-Za-z_]\w*)\[", "\n".join(lines)))
    other = used - set(DISC_ARRAYS) - _READ
    if other:
        raise NotImplementedError(f"threaded kernel: a pair's lines index {sorted(other)}, which it does not gather")
    return [(a, k) for a, k in DISC_ARRAYS.items() if a in used]


def _columns(outs) -> list[tuple[str, int | None, int]]:
    """The columns of ``pout`` after fx, fy: (array, component or None, side 0 = i / 1 = j)."""
    cols = []
    for a, k in outs:
        for side in (0, 1):
            cols += [(a, c, side) for c in range(k)] if k > 1 else [(a, None, side)]
    return cols


def _local(a: str, c, side) -> str:
    return f"{a}[{side}, {c}]" if c is not None else f"{a}[{side}]"


def _cross_block(pl, consts) -> tuple[list[str], int, list]:
    """Phase 1: the pairs that join two disc blocks, each into its own row of pout (fx, fy, then the per-disc
    shares of i and j, computed on a local two-row view named as the per-disc arrays: i, j are rows 0, 1)."""
    sk = asm.skeleton_lines(pl)
    mid = [*asm.slot_lines(pl, "kinematics"), *sk["contact"]]
    apply = asm.slot_lines(pl, "apply")
    release = sk["separation"]
    outs = _outputs(mid + apply + release)
    cols = _columns(outs)
    alloc = [f"{a} = np.zeros({'(2, %d)' % k if k > 1 else 2})" for a, k in outs]
    if pl.rotation:
        alloc.append("omega = np.zeros(2)")
    zero = [f"{_local(a, c, s)} = 0.0" for a, c, s in cols]
    store = [f"pout[c, {2 + q}] = {_local(a, c, s)}" for q, (a, c, s) in enumerate(cols)]
    sep = [release[0], "    flag[c] = 0", *release[1:]]          # the serial text, the pair marked first
    body = ["h = np.uint64(cross_h[c])", "ii = np.uint64(pair_i[h])", "jj = np.uint64(nbr[h])",
            "dx = pos[jj, 0] - pos[ii, 0]", "dy = pos[jj, 1] - pos[ii, 1]", "dist = np.sqrt(dx * dx + dy * dy)",
            "ri = rad_g[ii]", "rj = rad_g[jj]", "delta = ri + rj - dist", *sep,
            "nx = dx / dist", "ny = dy / dist", "vrx = vel[ii, 0] - vel[jj, 0]", "vry = vel[ii, 1] - vel[jj, 1]",
            *(["omega[0] = omega_g[ii]", "omega[1] = omega_g[jj]"] if pl.rotation else []), *zero,
            *mid, "pout[c, 0] = fx", "pout[c, 1] = fy", *apply, *store, "flag[c] = 1"]
    fn = ["@njit(cache=True, error_model=\"numpy\")",
          "def cross_block(c0, c1, p, pos, vel, omega_g, rad_g, pair_i, nbr, hist, cross_h, acc, pout, flag):",
          "    \"\"\"Cross pairs c0 .. c1-1 (one block's); acc: this block's accumulators.\"\"\"",
          *indent([*consts, *alloc, "i = np.uint64(0)", "j = np.uint64(1)",
                   "for c in range(np.uint64(c0), np.uint64(c1)):",
                   *indent(body)])]
    return fn, 2 + len(cols), cols


def _own_block(pl, consts, cols) -> list[str]:
    """Phase 2: a block's discs take their cross pairs as j (in pair order), then the block's rows in pair order:
    a cross pair's share of i from pout, every other pair computed here with the serial text (i and j are both
    the block's). So each disc adds its forces in the serial loop's order."""
    var = lambda a, c: f"{a}[k, {c}]" if c is not None else f"{a}[k]"
    as_j = ["force[k, 0] += pout[c, 0]", "force[k, 1] += pout[c, 1]",
            *(f"{var(a, c)} += pout[c, {2 + q}]" for q, (a, c, s) in enumerate(cols) if s == 1)]
    as_i = ["force[i, 0] -= pout[c, 0]", "force[i, 1] -= pout[c, 1]",
            *(f"{var(a, c).replace('[k', '[i')} += pout[c, {2 + q}]" for q, (a, c, s) in enumerate(cols) if s == 0)]
    # the block's cross pairs as j: tclist holds them grouped by disc, in disc order, each disc's in pair order
    body = ["for q in range(np.uint64(tcstart[k0]), np.uint64(tcstart[k1])):", "    c = np.uint64(tclist[q])",
            "    if flag[c]:", "        k = np.uint64(nbr[cross_h[c]])", *indent(as_j, 8),
            # the rows: a pair whose j is beyond the block is a cross pair, the next one in pair order
            "c = np.uint64(c0)", "kend = np.uint64(k1)",
            "for h in range(np.uint64(start[k0]), np.uint64(start[k1])):", "    j = np.uint64(nbr[h])",
            "    if j >= kend:", "        if flag[c]:", "            i = np.uint64(pair_i[h])", *indent(as_i, 12),
            "        c += np.uint64(1)",
            "        continue", "    i = np.uint64(pair_i[h])", *indent(asm.skeleton_lines(pl)["pair_body"])]
    return ["@njit(cache=True, error_model=\"numpy\")",
            "def own_block(k0, k1, c0, p, pos, vel, omega, force, torque, rad, start, nbr, pair_i, hist, fdamp, tdamp, "
            f"cross_h, tcstart, tclist, acc, pout, flag{_EXTRA}):",
            "    \"\"\"Discs k0 .. k1-1 and their rows; acc: this block's accumulators.\"\"\"",
            *indent([*consts, *body])]


def _disc_block(pl, consts) -> list[str]:
    begin, body, end = asm.disc_pass_parts(pl)
    return ["@njit(cache=True, error_model=\"numpy\")",
            "def disc_block(i0, i1, p, pos, vel, theta, omega, force, torque, inv_m, inv_I, ref_pos, fdamp, tdamp, "
            f"acc, red{_EXTRA}):",
            "    \"\"\"Discs i0 .. i1-1: kick, drift, clear; acc: this block's accumulators; red: its check sum and",
            "    largest squared displacement.\"\"\"",
            *indent([*consts, *asm.skeleton_lines(pl)["kick_constants"], *begin,
                     "for i in range(np.uint64(i0), np.uint64(i1)):",
                     *indent(body), *end, "red[0] = check", "red[1] = moved"])]


_EXTRA = "".join(", " + a for a in ARRAYS)
_SCRATCH = "block, bscr, wstate, cross_h, cstart, tcstart, tclist, pout, flag, pacc, dacc, dred"


def _rebuilds(pl) -> list[str]:
    """The neighbour check. The disc-disc list is rebuilt when a disc moved more than skin/2 since its build; the
    wall candidates also when a disc and a wall together closed in by more than skin/2 since theirs (the disc's
    move since then bounded by its moves since the list's build, now and at the candidates' build: wstate[0]).
    Unlike the serial step, a moving wall alone does not rebuild the disc list (at 10^6 discs the biaxial
    platen would rebuild it every ~17 steps); the forces are the same, as any list holding every pair within
    reach gives them."""
    verlet = ["if not build_verlet_blocks(pos, rad, p[P_SKIN], block, start, nbr, pair_i, hist, start2, nbr2, hist2,",
              "                           cell_head, cell_next, ref_pos, info, bscr):", "    return step",
              "build_cross(start, nbr, block, cross_h, cstart, tcstart, tclist, start2)"]
    walls = ["build_wall_candidates_blocks(pos, rad, p[P_SKIN], wpoint, wnormal, wref, whist, wcand, wcount, p[P_KN],",
             "                             p[P_KT], acc, block, bscr, dacc)"]
    if not pl.moving_walls:
        return ["if moved > half_skin * half_skin:", *indent(verlet + walls)]
    return ["if moved > half_skin * half_skin:", *indent(verlet + walls), "    wstate[0] = 0.0",
            "elif np.sqrt(moved) + wstate[0] + np.sqrt(wmoved) > half_skin:", *indent(walls),
            "    wstate[0] = np.sqrt(moved)"]


def _combine(blocks: str, src: str) -> list[str]:
    """Blocks' accumulators added to the run's in block order (a zero adds nothing), then cleared."""
    return [f"for b in range({blocks}):", "    for a in range(N_ACC):", f"        v = {src}[b, a]",
            "        if v != 0.0:", "            acc[a] += v", f"            {src}[b, a] = 0.0"]


def threaded_source(pl) -> str:
    sk = asm.skeleton_lines(pl)
    consts = sk["constants"]
    cross_fn, n_out, cols = _cross_block(pl, consts)
    sig_forces = sk["signature_forces"][0] + ",\n             " + _SCRATCH
    sig_chunk = sk["signature_chunk"][0] + ",\n              " + _SCRATCH
    blocks = "(n + block - 1) // block"
    contacts = ["n = pos.shape[0]", "nw = wpoint.shape[0]", *consts, f"nb = {blocks}",
                "cross_pass(nb, p, pos, vel, omega, rad, pair_i, nbr, hist, cross_h, cstart, pacc, pout, flag)",
                "own_pass(n, block, p, pos, vel, omega, force, torque, rad, start, nbr, pair_i, hist, fdamp, tdamp, "
                f"cstart, cross_h, tcstart, tclist, pacc[nb:], pout, flag{_EXTRA})",
                *_combine("2 * nb", "pacc"), *sk["walls"]]
    forces = ["n = pos.shape[0]", "nw = wpoint.shape[0]", "for i in range(n):", *indent(sk["clear_disc"]),
              *sk["clear_wall"], f"contacts({_args(sig_forces)})"]
    step = [*sk["servo"],
            "disc_pass(n, block, p, pos, vel, theta, omega, force, torque, inv_m, inv_I, ref_pos, fdamp, tdamp, dacc, "
            f"dred{_EXTRA})",
            "check = 0.0", "moved = 0.0", f"for b in range({blocks}):",
            "    check += dred[b, 0]", "    moved = max(moved, dred[b, 1])",
            *_combine(blocks, "dacc"),
            *sk["wall_drift"], *sk["clear_wall"],
            "if not np.isfinite(check):", "    info[INFO_STATUS] = STATUS_NONFINITE", "    return step",
            *_rebuilds(pl),
            "# forces F(n+1) at x(n+1) with v(n+1/2)", f"contacts({_args(sig_forces)})"]
    chunk = ["n = pos.shape[0]", "nw = wpoint.shape[0]", *consts, *sk["kick_constants"],
             "half_skin = 0.5 * p[P_SKIN]", "info[INFO_STATUS] = STATUS_OK", "for step in range(nsteps):",
             *indent(step), "return nsteps"]
    par = "@njit(parallel=True, cache=True, error_model=\"numpy\")"
    head = ["# Generated by reference_dem.threads; do not edit. Effects in this step:",
            "#   " + "; ".join(pl.effects()),
            "import numpy as np", "from numba import njit, prange",
            "from reference_dem.neighbours import (build_verlet_blocks, build_cross, build_wall_candidates_blocks,",
            "                                      STATUS_OK, STATUS_NONFINITE, INFO_STATUS)", "from reference_dem.walls import span", *sk["imports"],
            f"N_OUT = {n_out}", f"N_ACC = {N_ACC}", "", "",
            *cross_fn, "", "", *_own_block(pl, consts, cols), "", "", *_disc_block(pl, consts), "", "",
            par, "def cross_pass(nb, p, pos, vel, omega, rad, pair_i, nbr, hist, cross_h, cstart, pacc, pout, flag):",
            "    for b in prange(nb):",
            "        cross_block(cstart[b], cstart[b + 1], p, pos, vel, omega, rad, pair_i, nbr, hist, cross_h,",
            "                    pacc[b], pout, flag)", "", "",
            par, "def own_pass(n, block, p, pos, vel, omega, force, torque, rad, start, nbr, pair_i, hist, fdamp,",
            f"             tdamp, cstart, cross_h, tcstart, tclist, pacc, pout, flag{_EXTRA}):",
            f"    for b in prange({blocks}):",
            "        own_block(b * block, min(n, (b + 1) * block), cstart[b], p, pos, vel, omega, force, torque, rad,",
            "                  start, nbr, pair_i, hist, fdamp, tdamp, cross_h, tcstart, tclist, pacc[b], pout,",
            f"                  flag{_EXTRA})",
            "", "",
            par, "def disc_pass(n, block, p, pos, vel, theta, omega, force, torque, inv_m, inv_I, ref_pos, fdamp,",
            f"              tdamp, dacc, dred{_EXTRA}):",
            f"    for b in prange({blocks}):",
            "        disc_block(b * block, min(n, (b + 1) * block), p, pos, vel, theta, omega, force, torque,",
            f"                   inv_m, inv_I, ref_pos, fdamp, tdamp, dacc[b], dred[b]{_EXTRA})", "", "",
            "@njit(cache=True, error_model=\"numpy\")", f"def contacts({sig_forces}):",
            "    \"\"\"Adds F(n+1) at x(n+1) with v(n+1/2) to the cleared arrays: the blocks' pairs in parallel,",
            "    then the walls.\"\"\"",
            *indent(contacts), "", "",
            "@njit(cache=True, error_model=\"numpy\")", f"def forces({sig_forces}):",
            "    \"\"\"F(n+1) from cleared arrays (the start-up, after a list grows).\"\"\"", *indent(forces), "", "",
            "@njit(cache=True, error_model=\"numpy\")", f"def run_chunk({sig_chunk}):",
            "    \"\"\"Advance up to nsteps steps (as the serial run_chunk); returns the number of whole steps",
            "    done.\"\"\"",
            *indent(chunk)]
    return "\n".join(head) + "\n"


def _args(signature: str) -> str:
    return ", ".join(a.strip() for a in signature.split(","))


def compile_threaded(pl):
    """The threaded module for a plan (compiled on first use, cached as the serial step is)."""
    return asm.load_step(threaded_source(pl), pl, prefix="threads")


class Scratch:
    """The threaded kernel's own arrays: the cross pairs (``neighbours.build_cross``), their rows of outputs and
    contact flags, the blocks' accumulators (cross pass, then own pass) and reductions. For ``pairs`` list
    entries and ``n`` discs."""

    def __init__(self, n: int, pairs: int, n_out: int = 2):
        self.n, self.pairs, self.n_out = n, pairs, n_out
        self.block = block_size(n)
        nb = (n + self.block - 1) // self.block
        self.bscr = np.zeros((3, nb + 1), dtype=np.int64)
        self.wstate = np.zeros(1)          # the list's displacement bound at the last wall-candidate build
        self.cross_h = np.zeros(pairs, dtype=np.int64)
        self.cstart = np.zeros(nb + 1, dtype=np.int64)
        self.tcstart = np.zeros(n + 1, dtype=np.int64)
        self.tclist = np.zeros(pairs, dtype=np.int64)
        self.pout = np.zeros((pairs, n_out))
        self.flag = np.zeros(pairs, dtype=np.uint8)
        self.pacc = np.zeros((2 * nb, N_ACC))
        self.dacc = np.zeros((nb, N_ACC))
        self.dred = np.zeros((nb, 2))

    def size_outputs(self, n_out: int) -> None:
        """Columns of ``pout`` for a kernel (a stage's plan may have other effects; the rows are scratch)."""
        if self.pout.shape[1] != n_out:
            self.n_out = n_out
            self.pout = np.zeros((self.pairs, n_out))

    def args(self) -> tuple:
        return (self.block, self.bscr, self.wstate, self.cross_h, self.cstart, self.tcstart, self.tclist, self.pout,
                self.flag, self.pacc, self.dacc, self.dred)


def uses_threads(case) -> bool:
    """Whether a case runs on the threaded kernel: THREADS_FROM discs or more, and only plane walls (the threaded
    kernel's wall loop is the plane one; a case with segment walls runs the serial kernel at any N)."""
    return case.particles.n >= THREADS_FROM and not any(w.shape == "segment" for w in case.walls)
