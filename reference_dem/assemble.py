"""Assembles the time step from the effects a case lists, as generated, numba-compiled source.

Each effect contributes its own block of code (below, next to the paper equation it
implements); an effect the case does not list contributes nothing, so it is not evaluated at
all: no branch, no zero-valued term. ``plan(case)`` says which blocks a case gets;
``step_source(plan)`` writes the module text; ``compile_step(plan)`` writes it to the kernel
cache (keyed by a hash of the text) and imports it, so numba's on-disk cache makes a second
start cheap. Parameter values are run-time arrays; only the set of effects shapes the code.

Order of one step (C10 leapfrog, C11 servo): servo velocities from F(n) -> kick
v(n+1/2) = v(n-1/2) + dt a(n) -> drift x(n+1) -> neighbour check -> forces F(n+1) at x(n+1)
with v(n+1/2) in the dashpots.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

# indices into the parameter array p
P_DT, P_G, P_KN, P_KT, P_CN, P_CT, P_TANPHI, P_COH, P_TANPHI_W, P_COH_W, P_SKIN = range(11)
N_PARAMS = 11
# indices into the accumulator array acc (energies, J)
A_DASH, A_SLIP, A_BREAK, A_WALLWORK = range(4)
N_ACC = 4
# columns of a contact-history row: state (FT, FN) and what the last force evaluation gave (out)
H_FT, H_FN, H_OUT_FN, H_OUT_FT, H_OUT_OV = range(5)
N_HIST = 5


@dataclass(frozen=True)
class Plan:
    """The blocks one case's step is made of."""
    gravity: bool
    normal_form: str          # 'total' | 'incremental'
    clip_tension: bool
    tangential: bool          # tangential spring with history (+ rotation)
    lever: str                # 'radius' | 'contact_point'
    dashpots: bool
    coulomb: bool
    wall_tangential: bool     # walls carry tangential force (friction or cohesion > 0, or no slip law)
    moving_walls: bool
    servo_walls: bool

    def effects(self) -> list[str]:
        """Human-readable list of what the step computes."""
        out = [f"normal_spring({self.normal_form}, tension={'clip' if self.clip_tension else 'allow'})"]
        if self.tangential:
            out.append(f"tangential_spring(lever={self.lever}) + rotation")
        if self.dashpots:
            out.append("dashpots")
        if self.coulomb:
            out.append("coulomb")
        if self.wall_tangential:
            out.append("wall tangential force")
        if self.gravity:
            out.append("gravity")
        if self.moving_walls:
            out.append("wall motion")
        if self.servo_walls:
            out.append("servo walls")
        return out


def plan(case, wall_motions=None) -> Plan:
    """The plan for a case; ``wall_motions`` (name -> WallMotion) is the stage's, default the case's."""
    motions = wall_motions if wall_motions is not None else {w.name: w.motion for w in case.walls}
    tangential = case.has("tangential_spring")
    coulomb = case.has("coulomb")
    wall_tangential = tangential and (not coulomb or case.param("coulomb", "wall_phi_deg") > 0
                                      or case.param("coulomb", "wall_cohesion") > 0)
    return Plan(
        gravity=case.has("gravity"),
        normal_form=case.param("normal_spring", "form"),
        clip_tension=case.param("normal_spring", "tension") == "clip",
        tangential=tangential,
        lever=case.param("tangential_spring", "lever") if tangential else "radius",
        dashpots=case.has("dashpots"),
        coulomb=coulomb,
        wall_tangential=wall_tangential,
        moving_walls=any(m.kind != "fixed" for m in motions.values()),
        servo_walls=any(m.kind == "servo" for m in motions.values()),
    )


# ----------------------------------------------------------------------------- blocks
def _contact_block(pl: Plan, wall: bool) -> str:
    """Force of one contact, on body j along n (from i to j) and t = n rotated +90 deg.

    Inputs in scope: delta (overlap), nx, ny, vrx, vry (velocity of i minus j at the centres),
    wsum (the rotational part R_i w_i + R_j w_j, only if tangential), h (history row), and the
    run-time parameters. Outputs: fn, ft.
    """
    tang = pl.tangential and (pl.wall_tangential if wall else True)
    tanphi, coh = ("tanphi_w", "coh_w") if wall else ("tanphi", "coh")
    L = []
    L.append("vn = vrx * nx + vry * ny                      # overlap rate, > 0 when approaching")
    if pl.normal_form == "total":
        L.append("fe = kn * delta                                # C8: spring on the total overlap")
    else:
        L.append("hist[h, H_FN] += kn * vn * dt                  # eq. (1): incremental normal spring")
        L.append("fe = hist[h, H_FN]")
    if pl.dashpots:
        L.append("fn = fe + cn * vn                              # eq. (3): normal dashpot")
    else:
        L.append("fn = fe")
    if pl.clip_tension:
        L.append("if fn < 0.0:                                   # C9: never tensile")
        L.append("    fn = 0.0")
    if pl.dashpots:
        L.append("fdn = fn - fe                                  # what the dashpot (and the clip) applies")
        L.append("fdt = 0.0")
    if tang:
        L.append("vt = vrx * (-ny) + vry * nx + wsum             # tangential relative velocity")
        L.append("ft0 = hist[h, H_FT]")
        L.append("ft = ft0 + kt * vt * dt                        # eq. (2): incremental tangential spring")
        if pl.coulomb:
            L.append(f"cap = {tanphi} * fn + {coh}                # slip law: Fn tan(phi) + C (C9)")
            L.append("if abs(ft) > cap:")
            L.append("    ft = cap if ft > 0.0 else -cap             # elastic part (the history) rescaled to the cap")
            L.append("    # dissipated = work done on the spring over the step - change of its stored energy")
            L.append("    acc[A_SLIP] += 0.5 * (ft0 + ft) * vt * dt - 0.5 * (ft * ft - ft0 * ft0) / kt")
            L.append("    hist[h, H_FT] = ft")
            if pl.dashpots:
                L.append("else:")
                L.append("    hist[h, H_FT] = ft")
                L.append("    fdt = ct * vt                              # eq. (4): tangential dashpot, while sticking")
                L.append("    ft += fdt")
            else:
                L.append("else:")
                L.append("    hist[h, H_FT] = ft")
        else:
            L.append("hist[h, H_FT] = ft")
            if pl.dashpots:
                L.append("fdt = ct * vt                                  # eq. (4): tangential dashpot")
                L.append("ft += fdt")
    else:
        L.append("ft = 0.0")
    L.append("hist[h, H_OUT_FN] = fn")
    L.append("hist[h, H_OUT_FT] = ft")
    L.append("hist[h, H_OUT_OV] = delta")
    L.append("fx = fn * nx - ft * ny                         # force on j")
    L.append("fy = fn * ny + ft * nx")
    return "\n".join(L)


def _separation_block(pl: Plan, wall: bool) -> str:
    """A pair out of contact: its history is released (energy accounted) and cleared."""
    tang = pl.tangential and (pl.wall_tangential if wall else True)
    L = []
    if pl.normal_form == "incremental":
        L.append("acc[A_BREAK] += 0.5 * hist[h, H_FN] * hist[h, H_FN] / kn")
        L.append("hist[h, H_FN] = 0.0")
    if tang:
        L.append("acc[A_BREAK] += 0.5 * hist[h, H_FT] * hist[h, H_FT] / kt")
        L.append("hist[h, H_FT] = 0.0")
    L.append("hist[h, H_OUT_FN] = 0.0")
    L.append("hist[h, H_OUT_FT] = 0.0")
    L.append("hist[h, H_OUT_OV] = 0.0")
    return "\n".join(L)


def _lever(pl: Plan, r: str) -> str:
    return r if pl.lever == "radius" else f"({r} - 0.5 * delta)"


def _ind(text: str, n: int) -> str:
    return textwrap.indent(text, " " * n)


def step_source(pl: Plan) -> str:
    tang = pl.tangential
    wtang = pl.tangential and pl.wall_tangential

    # One pass over the pairs of the Verlet list (pair h joins pair_i[h] < nbr[h]), not row by row: the
    # loop has no branch on how many neighbours a disc has, so the processor can keep loads in flight
    # (at 10^5 discs in a gas, half the time of a row-by-row loop).
    pair = [_separation_guard(_separation_block(pl, False)),
            "nx = dx / dist", "ny = dy / dist",
            "vrx = vel[i, 0] - vel[j, 0]", "vry = vel[i, 1] - vel[j, 1]"]
    if tang:
        pair += [f"ci = {_lever(pl, 'ri')}", f"cj = {_lever(pl, 'rj')}",
                 "wsum = omega[i] * ci + omega[j] * cj"]
    pair += [_contact_block(pl, False),
             "force[i, 0] -= fx", "force[i, 1] -= fy", "force[j, 0] += fx", "force[j, 1] += fy"]
    if tang:
        pair += ["torque[i] -= ci * ft                           # eq. (6)", "torque[j] -= cj * ft"]
    if pl.dashpots:   # the dashpot share of the force, for the energy account (paired with v(n) at the kick)
        pair += ["dfx = fdn * nx - fdt * ny", "dfy = fdn * ny + fdt * nx",
                 "fdamp[i, 0] -= dfx", "fdamp[i, 1] -= dfy", "fdamp[j, 0] += dfx", "fdamp[j, 1] += dfy"]
        if tang:
            pair += ["tdamp[i] -= ci * fdt", "tdamp[j] -= cj * fdt"]

    wall = [_separation_guard(_separation_block(pl, True)),
            "nx = -wnormal[w, 0]", "ny = -wnormal[w, 1]",
            "vrx = vel[i, 0] - wvel[w, 0]", "vry = vel[i, 1] - wvel[w, 1]"]
    if wtang:
        wall += [f"ci = {_lever(pl, 'rad[i]')}", "wsum = omega[i] * ci"]
    wall += [_contact_block(pl, True),
             "force[i, 0] -= fx", "force[i, 1] -= fy", "wforce[w, 0] += fx", "wforce[w, 1] += fy"]
    if wtang:
        wall += ["torque[i] -= ci * ft"]
    if pl.dashpots:
        wall += ["dfx = fdn * nx - fdt * ny", "dfy = fdn * ny + fdt * nx",
                 "fdamp[i, 0] -= dfx", "fdamp[i, 1] -= dfy", "wdamp[w, 0] += dfx", "wdamp[w, 1] += dfy"]
        if wtang:
            wall += ["tdamp[i] -= ci * fdt"]
    wall_body = "\n".join(wall).replace("hist[", "whist[")

    # one pass over the discs per step: kick with F(n), drift, then clear the force arrays for F(n+1)
    kick = ["ax = force[i, 0] * inv_m[i]",
            "ay = force[i, 1] * inv_m[i] - g                        # eq. (5) with gravity" if pl.gravity else
            "ay = force[i, 1] * inv_m[i]"]
    if pl.dashpots:   # dissipation = -(work of the dashpot forces) with the whole-step velocity v(n)
        kick.append("dash += fdamp[i, 0] * (vel[i, 0] + 0.5 * dt * ax) + fdamp[i, 1] * (vel[i, 1] + 0.5 * dt * ay)")
    kick += ["vel[i, 0] += dt * ax", "vel[i, 1] += dt * ay"]
    if tang:
        kick.append("alpha = torque[i] * inv_I[i]                         # eq. (6)")
        if pl.dashpots:
            kick.append("dash += tdamp[i] * (omega[i] + 0.5 * dt * alpha)")
        kick.append("omega[i] += dt * alpha")
    drift = ["pos[i, 0] += dt * vel[i, 0]", "pos[i, 1] += dt * vel[i, 1]",
             "check += pos[i, 0] + pos[i, 1]",
             "mx = pos[i, 0] - ref_pos[i, 0]", "my = pos[i, 1] - ref_pos[i, 1]",
             "moved = max(moved, mx * mx + my * my)          # for the Verlet-list check"]
    if tang:
        drift.append("theta[i] += dt * omega[i]")
        drift.append("check += omega[i]                               # a non-finite spin stops the run too")
    zero_disc = ["force[i, 0] = 0.0", "force[i, 1] = 0.0"]
    if tang:
        zero_disc.append("torque[i] = 0.0")
    if pl.dashpots:
        zero_disc += ["fdamp[i, 0] = 0.0", "fdamp[i, 1] = 0.0"] + (["tdamp[i] = 0.0"] if tang else [])
    zero_wall = ["for w in range(nw):", "    wforce[w, 0] = 0.0", "    wforce[w, 1] = 0.0"]
    if pl.dashpots:
        zero_wall += ["    wdamp[w, 0] = 0.0", "    wdamp[w, 1] = 0.0"]
    zero = ["for i in range(n):"] + _ind("\n".join(zero_disc), 4).split("\n") + zero_wall
    disc_pass = (["dash = 0.0"] if pl.dashpots else []) + ["check = 0.0", "moved = 0.0", "for i in range(n):",
                 "    # kick: v(n+1/2) = v(n-1/2) + dt F(n)/m"] + _ind("\n".join(kick), 4).split("\n") + \
                ["    # drift: x(n+1) = x(n) + dt v(n+1/2)"] + _ind("\n".join(drift), 4).split("\n") + \
                ["    # F(n) is spent: clear it for F(n+1)"] + _ind("\n".join(zero_disc), 4).split("\n")
    if pl.dashpots:
        disc_pass.append("acc[A_DASH] -= dt * dash")
    servo = ""
    if pl.servo_walls:
        servo = textwrap.dedent("""\
            # C11: v = G (F_target - |F|) along the wall's normal, clipped to v_max, from F(n)
            for s in range(servo.shape[0]):
                w = servo[s]
                fnorm = abs(wforce[w, 0] * wnormal[w, 0] + wforce[w, 1] * wnormal[w, 1])
                target = starget[s]
                if sscale[s, 0] >= 0:          # target_scale: F * span(a, b) / span(c, d)
                    target *= span(wpoint, wnormal, sscale[s, 0], sscale[s, 1]) / span(wpoint, wnormal, sscale[s, 2],
                                                                                       sscale[s, 3])
                v = sgain[s] * (target - fnorm)
                if v > svmax[s]:
                    v = svmax[s]
                elif v < -svmax[s]:
                    v = -svmax[s]
                wvel[w, 0] = v * wnormal[w, 0]
                wvel[w, 1] = v * wnormal[w, 1]""")
    rebuild = "moved > half_skin * half_skin"
    wall_drift = ""
    if pl.moving_walls:
        # a contact can be missed only if a disc and a wall together closed in by more than the skin
        rebuild = "np.sqrt(moved) + np.sqrt(wmoved) > half_skin"
        wall_drift = textwrap.dedent("""\
            for s in range(moving.shape[0]):
                w = moving[s]
                # work of the wall on the discs: -(force of the discs on the wall) . v_wall(n) dt
                vx = 0.5 * (wvel[w, 0] + wvel_prev[w, 0])
                vy = 0.5 * (wvel[w, 1] + wvel_prev[w, 1])
                acc[A_WALLWORK] -= (wforce[w, 0] * vx + wforce[w, 1] * vy) * dt
                DAMP
                wvel_prev[w, 0] = wvel[w, 0]
                wvel_prev[w, 1] = wvel[w, 1]
                wpoint[w, 0] += dt * wvel[w, 0]
                wpoint[w, 1] += dt * wvel[w, 1]
                ax = wpoint[w, 0] - wref[w, 0]
                ay = wpoint[w, 1] - wref[w, 1]
                wmoved = max(wmoved, ax * ax + ay * ay)""")
        wall_drift = "wmoved = 0.0\n" + wall_drift
        wall_drift = wall_drift.replace(
            "DAMP", "acc[A_DASH] -= (wdamp[w, 0] * vx + wdamp[w, 1] * vy) * dt" if pl.dashpots else "")

    body = "\n".join([
        "# disc-disc contacts from the Verlet list; n from i to j. Indices read from arrays are made unsigned",
        "# so that numba does not emit its negative-index wrap-around on every access (10 % of the loop).",
        "for h in range(np.uint64(start[n])):",
        "    i = np.uint64(pair_i[h])",
        "    j = np.uint64(nbr[h])",
        "    dx = pos[j, 0] - pos[i, 0]",
        "    dy = pos[j, 1] - pos[i, 1]",
        "    dist = np.sqrt(dx * dx + dy * dy)",
        "    ri = rad[i]",
        "    rj = rad[j]",
        "    delta = ri + rj - dist",
        _ind("\n".join(pair), 4),
        "# disc-wall contacts, over the candidates within r + skin: i = disc, j = wall, n from the disc to the wall",
        "for c in range(wcount[0]):",
        "    i = np.uint64(wcand[c, 0])",
        "    w = np.uint64(wcand[c, 1])",
        "    h = i * np.uint64(nw) + w",
        "    delta = rad[i] - ((pos[i, 0] - wpoint[w, 0]) * wnormal[w, 0]"
        " + (pos[i, 1] - wpoint[w, 1]) * wnormal[w, 1])",
        _ind(wall_body, 4)])
    consts = ["dt = p[P_DT]", "kn = p[P_KN]"]       # run-time parameters of the listed effects only
    if tang:
        consts.append("kt = p[P_KT]")
    if pl.dashpots:
        consts += ["cn = p[P_CN]"] + (["ct = p[P_CT]"] if tang else [])
    if pl.coulomb and tang:
        consts += ["tanphi = p[P_TANPHI]", "coh = p[P_COH]"]
        if wtang:
            consts += ["tanphi_w = p[P_TANPHI_W]", "coh_w = p[P_COH_W]"]
    consts = "\n".join(consts)

    return f'''\
# Generated by reference_dem.assemble; do not edit. Effects in this step:
#   {"; ".join(pl.effects())}
import numpy as np
from numba import njit
from reference_dem.neighbours import build_verlet, build_wall_candidates, STATUS_OK, STATUS_NONFINITE, INFO_STATUS
from reference_dem.walls import span
from reference_dem.assemble import (P_DT, P_G, P_KN, P_KT, P_CN, P_CT, P_TANPHI, P_COH, P_TANPHI_W, P_COH_W,
                                    P_SKIN, A_DASH, A_SLIP, A_BREAK, A_WALLWORK, H_FT, H_FN, H_OUT_FN,
                                    H_OUT_FT, H_OUT_OV)


# No fast-math: with fused multiply-adds (fastmath={{"contract"}}) the step is 15 % faster, but the
# reference then rounds differently from LIGGGHTS and YADE, and the same-start comparison of a dense
# packing drifts apart about 30 times faster (6.5e-8 m instead of 2.2e-9 m after 0.05 s at phi = 15 deg).
@njit(cache=True, error_model="numpy")
def forces(p, pos, vel, omega, force, torque, rad, start, nbr, pair_i, hist, wpoint, wnormal, wvel, wforce, whist,
           acc, fdamp, tdamp, wdamp, wcand, wcount):
    """F(n+1) and torques at x(n+1) with v(n+1/2); wforce is the force of the discs on each wall."""
    n = pos.shape[0]
    nw = wpoint.shape[0]
{_ind(consts, 4)}
{_ind(chr(10).join(zero), 4)}
{_ind(body, 4)}


@njit(cache=True, error_model="numpy")
def run_chunk(nsteps, p, pos, vel, theta, omega, force, torque, rad, inv_m, inv_I,
              start, nbr, pair_i, hist, start2, nbr2, hist2, cell_head, cell_next, ref_pos, info,
              wpoint, wnormal, wvel, wvel_prev, wforce, whist, moving, servo, starget, sgain, svmax, sscale, acc,
              fdamp, tdamp, wdamp, wcand, wcount, wref):
    """Advance up to nsteps steps. Returns the number of whole steps done; info[INFO_STATUS] says why it stopped.

    The force evaluation is written out here (the same text as forces()) so that one step is one loop
    over the discs and one over the contacts, with no call in between."""
    n = pos.shape[0]
    nw = wpoint.shape[0]
{_ind(consts, 4)}
    g = p[P_G]
    half_skin = 0.5 * p[P_SKIN]
    info[INFO_STATUS] = STATUS_OK
    for step in range(nsteps):
{_ind(servo, 8)}
{_ind(chr(10).join(disc_pass), 8)}
{_ind(wall_drift, 8)}
{_ind(chr(10).join(zero_wall), 8)}
        if not np.isfinite(check):
            info[INFO_STATUS] = STATUS_NONFINITE
            return step
        if {rebuild}:
            if not build_verlet(pos, rad, p[P_SKIN], start, nbr, pair_i, hist, start2, nbr2, hist2,
                                cell_head, cell_next, ref_pos, info):
                return step
            build_wall_candidates(pos, rad, p[P_SKIN], wpoint, wnormal, wref, whist, wcand, wcount, p[P_KN],
                                  p[P_KT], acc)
        # forces F(n+1) at x(n+1) with v(n+1/2)
{_ind(body, 8)}
    return nsteps
'''


def _separation_guard(release: str) -> str:
    """Out of contact: release and clear the history once, on the first step after the contact ended."""
    return ("if delta <= 0.0:                                    # C12: in contact while overlap > 0\n"
            "    if hist[h, H_OUT_OV] > 0.0:\n" + _ind(release, 8) + "\n    continue")


# ----------------------------------------------------------------------------- compile & cache
def kernel_cache_dir() -> Path:
    base = os.environ.get("CROSSDEM_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "crossdem")
    d = Path(base) / "kernels"
    d.mkdir(parents=True, exist_ok=True)
    return d


_LOADED: dict[str, object] = {}


def compile_step(pl: Plan):
    """Import (compiling on first use) the generated module for this plan; returns the module."""
    src = step_source(pl)
    key = hashlib.sha256(src.encode()).hexdigest()[:16]
    if key in _LOADED:
        return _LOADED[key]
    path = kernel_cache_dir() / f"step_{key}.py"
    if not path.exists() or path.read_text() != src:
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(src)
        os.replace(tmp, path)
    name = f"crossdem_step_{key}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    mod.SOURCE = src
    mod.PLAN = pl
    _LOADED[key] = mod
    return mod
