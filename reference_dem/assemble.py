"""Assembles the time step from the effects a case lists, as generated, numba-compiled source.

The skeleton below holds the loops and the integrator (C10 leapfrog, C11 servo) and a fixed list of
named slots; each effect module (``reference_dem.effects``) fills the slots it needs with a few
lines, so an effect the case does not list is not in the code at all: no branch, no zero-valued
term. ``plan(case)`` says which effects (with their options) a case's step has; ``step_source(plan)``
writes the module text; ``compile_step(plan)`` writes it to the kernel cache (``load_step``: keyed by a
hash of the text and of the sources it imports) and imports it, so numba's on-disk cache makes a second
start cheap (``crossdem warm`` fills both caches for the shipped cases at install). The module's contact
code is one compiled function, ``contacts``, called by ``run_chunk`` each step and by ``forces``.
Parameter values are run-time arrays; only the set of effects shapes the code (``crossdem check CASE
--show-step``).

Order of one step (C10, C11): servo velocities from F(n) -> kick v(n+1/2) = v(n-1/2) + dt a(n)
-> drift x(n+1) -> walls move -> neighbour check -> forces F(n+1) at x(n+1) with v(n+1/2).
The slots, in that order: ``constants``, ``kick_constants``; disc pass: ``pass_begin``,
``accel_y``, ``kick_power``, ``spin_power``, ``clear_disc``, ``pass_end``; walls: ``wall_work``,
``rotation_work`` (rotating walls), ``clear_wall``; each contact (pairs, then walls): ``release``
(on separation), ``kinematics``, ``normal_elastic``, ``normal_viscous``, ``normal_limit``, ``dissipative_share``,
``tangential_elastic``, ``slip_cap``, ``tangential_limit`` (wraps ``tangential_store`` and
``tangential_viscous``, the sticking code), ``apply`` (torques and shares on the bodies).

Walls: a case with segment walls (``Plan.segments``) gets a wall loop that dispatches on the shape
(``walls.segment_contact``) and the arrays ``SEGMENT_ARRAYS`` after the others; one with rotating walls
(``Plan.rotating``) the wall's velocity at the contact point, the torques about the rotation centres and
the rotation in the wall drift. A case with planes only gets the step of before, text and arithmetic.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from .conventions import HIST as CONVENTION_HIST, for_case as conventions_for_case, in_step as conventions_in_step
from .conventions import n_hist as conventions_n_hist
from .effects import ARRAYS, INDEX, MODULES, N_ACC, N_HIST, N_PARAMS, in_step
from .effects.base import indent, line

globals().update(INDEX)          # assemble.P_KN etc., as the engine and the tests read them

# The slots of the skeleton, in the order their code runs in one step (C10, C11). An effect module
# fills a slot by defining a function of that name: slot(ctx) -> lines (tangential_limit wraps).
SLOTS = ("constants", "kick_constants",                                        # run-time values
         "pass_begin", "accel_y", "kick_power", "spin_power", "clear_disc", "pass_end",  # disc pass: kick, drift
         "wall_work", "rotation_work", "clear_wall",                             # walls move
         "release", "kinematics", "normal_elastic", "normal_viscous", "normal_limit",  # each contact
         "dissipative_share", "tangential_elastic", "slip_cap", "tangential_limit", "tangential_store",
         "tangential_viscous", "apply")
__all__ = ["SLOTS", "SEGMENT_ARRAYS", "Plan", "plan", "stage_plans", "step_source", "compile_step", "load_step",
           "kernel_cache_dir", "N_PARAMS", "N_ACC", "N_HIST", *INDEX]


@dataclass(frozen=True)
class Plan:
    """What one case's step is made of: the effects with their options, and the wall motions."""
    active: tuple            # ((effect name, ((option, value), ...)), ...) in registry order
    moving_walls: bool
    servo_walls: bool
    conventions: tuple = ()  # engine conventions the step reproduces (reference_dem.conventions); () = the model
    segments: bool = False   # the case has segment walls: the wall loop dispatches on the shape (walls.py)
    rotating: bool = False   # some wall rotates in some stage of the case: wall velocity at the contact point,
    #                          wall torques about the rotation centres, the rotation in the wall drift

    def has(self, name: str) -> bool:
        return any(n == name for n, _ in self.active)

    def opt(self, name: str, key: str):
        return dict(dict(self.active)[name])[key]

    def effects(self) -> list[str]:
        """Human-readable list of what the step computes."""
        out = []
        for name, opts in self.active:
            out += MODULES[name].describe(dict(opts))
        return out + (["wall motion"] if self.moving_walls else []) + (["servo walls"] if self.servo_walls else []) \
            + (["segment walls"] if self.segments else []) + (["rotating walls"] if self.rotating else []) \
            + [f"convention {c}" for c in self.conventions]

    def conv(self, name: str) -> bool:
        """Does the step reproduce this engine convention (reference_dem.conventions)?"""
        return name in self.conventions

    # what the engine and the time-step guard ask of a plan
    @property
    def rotation(self) -> bool:
        return any(MODULES[n].SPEC.torque for n, _ in self.active)

    @property
    def tangential(self) -> bool:
        return self.has("tangential_spring")

    @property
    def wall_tangential(self) -> bool:
        return self.tangential and self.opt("tangential_spring", "walls")

    @property
    def dashpots(self) -> bool:
        return self.has("dashpots")

    @property
    def normal_form(self) -> str:
        return self.opt("normal_spring", "form")


def plan(case, wall_motions=None, conventions=()) -> Plan:
    """The plan for a case; ``wall_motions`` (name -> WallMotion) is the stage's, default the case's;
    ``conventions``: names of reference_dem.conventions the step reproduces (default none: the model); those
    that do not apply to the case (``conventions.for_case``) are dropped."""
    from .stages import rotating_walls
    motions = wall_motions if wall_motions is not None else {w.name: w.motion for w in case.walls}
    active = tuple((name, tuple(sorted(opts.items()))) for name, opts in in_step(case).items())
    rotating = bool(rotating_walls(case)) or any(m.kind == "rotate" for m in motions.values())
    return Plan(active, moving_walls=any(m.kind != "fixed" for m in motions.values()),
                servo_walls=any(m.kind == "servo" for m in motions.values()),
                conventions=conventions_in_step(conventions_for_case(conventions, case)),
                segments=any(w.shape == "segment" for w in case.walls), rotating=rotating)


class Ctx:
    """What an effect's slot sees: the plan, and the site (pairs or walls) being written."""

    def __init__(self, pl: Plan, wall: bool):
        self.plan, self.wall = pl, wall
        self.hist = "whist" if wall else "hist"
        self.rotation = pl.rotation
        self.walls_tangential = pl.wall_tangential
        self.site_tangential = pl.wall_tangential if wall else pl.tangential
        self.conv = pl.conv
        self.rotating = pl.rotating       # wall sites: rqx, rqy (contact point - rotation centre) in scope

    def has(self, name: str) -> bool:
        return self.plan.has(name)

    def opt(self, name: str, key: str):
        return self.plan.opt(name, key)


def _slot(pl: Plan, name: str, wall: bool = False) -> list:
    """The lines the active effects contribute to one slot, in registry order."""
    ctx = Ctx(pl, wall)
    out = []
    for effect, _ in pl.active:
        fn = getattr(MODULES[effect], name, None)
        if fn is not None:
            out += fn(ctx)
    return out


def _limit(pl: Plan, wall: bool, store: list[str], stick: list[str]) -> list[str]:
    """``tangential_limit``: the one effect that bounds the tangential force wraps the sticking code."""
    ctx = Ctx(pl, wall)
    for effect, _ in pl.active:
        fn = getattr(MODULES[effect], "tangential_limit", None)
        if fn is not None:
            return fn(ctx, _slot(pl, "slip_cap", wall), store, stick)
    return store + stick


# ----------------------------------------------------------------------------- skeleton
def _contact(pl: Plan, wall: bool) -> list[str]:
    """Force of one contact, on body j along n (from i to j) and t = n rotated +90 deg.

    In scope: delta (overlap), nx, ny, vrx, vry (velocity of i minus j at the centres), h (history
    row). Out: fn, ft, fx, fy."""
    hist = "whist" if wall else "hist"
    site_tangential = pl.wall_tangential if wall else pl.tangential
    L = [line("vn = vrx * nx + vry * ny", "overlap rate, > 0 when approaching")]
    L += _slot(pl, "normal_elastic", wall)
    L += _slot(pl, "normal_viscous", wall) or ["fn = fe"]
    L += _slot(pl, "normal_limit", wall)
    L += _slot(pl, "dissipative_share", wall)
    if site_tangential:
        L += _slot(pl, "tangential_elastic", wall)
        L += _limit(pl, wall, _slot(pl, "tangential_store", wall), _slot(pl, "tangential_viscous", wall))
    else:
        L.append("ft = 0.0")
    L += [f"{hist}[h, H_OUT_FN] = fn", f"{hist}[h, H_OUT_FT] = ft", f"{hist}[h, H_OUT_OV] = delta"]
    if site_tangential and pl.conv("shear_rotation_first_order"):
        # YADE applies the normal part of its turned shear vector too (force = normalForce + shearForce + visc)
        return L + [line("fx = (fn + fsn) * nx - ft * ny", "force on j (convention: YADE's shear vector)"),
                    "fy = (fn + fsn) * ny + ft * nx"]
    return L + [line("fx = fn * nx - ft * ny", "force on j"), "fy = fn * ny + ft * nx"]


def _separation(pl: Plan, wall: bool) -> list[str]:
    """Out of contact (C12: in contact while overlap > 0): release and clear the history once."""
    hist = "whist" if wall else "hist"
    release = _slot(pl, "release", wall) + [f"{hist}[h, H_OUT_FN] = 0.0", f"{hist}[h, H_OUT_FT] = 0.0",
                                            f"{hist}[h, H_OUT_OV] = 0.0"]
    if wall and pl.conv("wall_onset_at_zero"):
        # a contact at zero overlap leaves H_OUT_OV at 0: release (clear) on every separated step
        return [line("if delta < 0.0:", "convention: YADE and LIGGGHTS count a wall contact at overlap 0"),
                *indent(release), "    continue"]
    return [line("if delta <= 0.0:", "C12: in contact while overlap > 0"), f"    if {hist}[h, H_OUT_OV] > 0.0:",
            *indent(release, 8), "    continue"]


def _pairs(pl: Plan) -> list[str]:
    # One pass over the pairs of the Verlet list (pair h joins pair_i[h] < nbr[h]), not row by row: the loop has
    # no branch on how many neighbours a disc has, so the processor can keep loads in flight (at 10^5 discs in a
    # gas, half the time of a row-by-row loop).
    body = _pair_body(pl)
    return ["# disc-disc contacts from the Verlet list; n from i to j. Indices read from arrays are made unsigned",
            "# so that numba does not emit its negative-index wrap-around on every access (10 % of the loop).",
            "for h in range(np.uint64(start[n])):", "    i = np.uint64(pair_i[h])", "    j = np.uint64(nbr[h])",
            *indent(body)]


def _pair_body(pl: Plan) -> list[str]:
    """The force of pair h (discs i < j), added to both discs."""
    return ["dx = pos[j, 0] - pos[i, 0]", "dy = pos[j, 1] - pos[i, 1]", "dist = np.sqrt(dx * dx + dy * dy)",
            "ri = rad[i]", "rj = rad[j]", "delta = ri + rj - dist", *_separation(pl, False),
            "nx = dx / dist", "ny = dy / dist", "vrx = vel[i, 0] - vel[j, 0]", "vry = vel[i, 1] - vel[j, 1]",
            *_slot(pl, "kinematics"), *_contact(pl, False),
            "force[i, 0] -= fx", "force[i, 1] -= fy", "force[j, 0] += fx", "force[j, 1] += fy",
            *_slot(pl, "apply")]


_PLANE = "delta = rad[i] - ((pos[i, 0] - wpoint[w, 0]) * wnormal[w, 0] + (pos[i, 1] - wpoint[w, 1]) * wnormal[w, 1])"


def _wall_geometry(pl: Plan) -> list[str]:
    """Overlap delta, contact normal nx, ny (disc -> wall) and, where walls rotate, the contact point qx, qy."""
    if not pl.segments:
        return [_PLANE, *_separation(pl, True), "nx = -wnormal[w, 0]", "ny = -wnormal[w, 1]"]
    plane = [_PLANE, "nx = -wnormal[w, 0]", "ny = -wnormal[w, 1]"]
    if pl.rotating:
        plane += [line("qx = pos[i, 0] + (rad[i] - delta) * nx", "the contact point on the plane"),
                  "qy = pos[i, 1] + (rad[i] - delta) * ny"]
    return [line("if wshape[w] == 0:", "an infinite plane"), *indent(plane),
            line("else:", "a segment: interior or end point (walls.segment_contact)"),
            "    delta, nx, ny, qx, qy = segment_contact(pos[i, 0], pos[i, 1], rad[i], wpoint[w, 0], wpoint[w, 1],",
            "                                            wend[w, 0], wend[w, 1])",
            *_separation(pl, True)]


def _wall_velocity(pl: Plan) -> list[str]:
    if not pl.rotating:
        return ["vrx = vel[i, 0] - wvel[w, 0]", "vry = vel[i, 1] - wvel[w, 1]"]
    if pl.conv("wall_velocity_mid_overlap"):       # YADE's box contact point: the middle of the overlap
        arm = [line("rqx = qx + 0.5 * delta * nx - wcentre[w, 0]", "convention: YADE's contact point, mid-overlap"),
               "rqy = qy + 0.5 * delta * ny - wcentre[w, 1]"]
    else:
        arm = [line("rqx = qx - wcentre[w, 0]", "contact point from the rotation centre"), "rqy = qy - wcentre[w, 1]"]
    return [*arm,
            line("vrx = vel[i, 0] - (wvel[w, 0] - womega[w, 0] * rqy)", "v_w(Q) = v_w + omega x (Q - centre)"),
            "vry = vel[i, 1] - (wvel[w, 1] + womega[w, 0] * rqx)"]


def _walls(pl: Plan) -> list[str]:
    body = [*_wall_geometry(pl), *_wall_velocity(pl),
            *_slot(pl, "kinematics", True), *_contact(pl, True),
            "force[i, 0] -= fx", "force[i, 1] -= fy", "wforce[w, 0] += fx", "wforce[w, 1] += fy",
            *([line("wtorque[w] += rqx * fy - rqy * fx", "torque on the wall about its rotation centre")]
              if pl.rotating else []),
            *_slot(pl, "apply", True)]
    return ["# disc-wall contacts, over the candidates within r + skin: i = disc, j = wall, n from the disc to the wall",
            "for c in range(wcount[0]):", "    i = np.uint64(wcand[c, 0])", "    w = np.uint64(wcand[c, 1])",
            "    h = i * np.uint64(nw) + w", *indent(body)]


def _clear(pl: Plan) -> tuple[list[str], list[str]]:
    """F(n) is spent: the per-disc and per-wall arrays cleared for F(n+1)."""
    disc = ["force[i, 0] = 0.0", "force[i, 1] = 0.0"] + (["torque[i] = 0.0"] if pl.rotation else [])
    disc += _slot(pl, "clear_disc")
    rot = ["wtorque[w] = 0.0"] if pl.rotating else []
    wall = ["for w in range(nw):",
            *indent(["wforce[w, 0] = 0.0", "wforce[w, 1] = 0.0", *rot, *_slot(pl, "clear_wall")])]
    return disc, wall


def _disc_pass(pl: Plan) -> list[str]:
    """One pass over the discs per step: kick with F(n), drift, then clear the force arrays for F(n+1)."""
    begin, body, end = disc_pass_parts(pl)
    return [*begin, "for i in range(n):", *indent(body), *end]


def disc_pass_parts(pl: Plan) -> tuple[list[str], list[str], list[str]]:
    """The disc pass as (lines before the loop over the discs, the loop's body for disc i, lines after it); the
    threaded kernel (``reference_dem.threads``) runs the same body over fixed blocks of discs."""
    terms = _slot(pl, "accel_y")
    ay = "ay = force[i, 1] * inv_m[i]" + "".join(t for t, _ in terms)
    kick = ["ax = force[i, 0] * inv_m[i]", line(ay, "; ".join(c for _, c in terms))]
    kick += _slot(pl, "kick_power")
    kick += ["vel[i, 0] += dt * ax", "vel[i, 1] += dt * ay"]
    drift = ["pos[i, 0] += dt * vel[i, 0]", "pos[i, 1] += dt * vel[i, 1]", "check += pos[i, 0] + pos[i, 1]",
             "mx = pos[i, 0] - ref_pos[i, 0]", "my = pos[i, 1] - ref_pos[i, 1]",
             line("moved = max(moved, mx * mx + my * my)", "for the Verlet-list check")]
    if pl.rotation:
        kick += [line("alpha = torque[i] * inv_I[i]", "eq. (6)"), *_slot(pl, "spin_power"), "omega[i] += dt * alpha"]
        drift += ["theta[i] += dt * omega[i]", line("check += omega[i]", "a non-finite spin stops the run too")]
    clear_disc, _ = _clear(pl)
    return ([*_slot(pl, "pass_begin"), "check = 0.0", "moved = 0.0"],
            ["# kick: v(n+1/2) = v(n-1/2) + dt F(n)/m", *kick, "# drift: x(n+1) = x(n) + dt v(n+1/2)", *drift,
             "# F(n) is spent: clear it for F(n+1)", *clear_disc], _slot(pl, "pass_end"))


def _servo(pl: Plan) -> list[str]:
    if not pl.servo_walls:
        return []
    return ["# C11: v = G (F_target - |F|) along the wall's normal, clipped to v_max, from F(n)",
            "for s in range(servo.shape[0]):",
            "    w = servo[s]",
            "    fnorm = abs(wforce[w, 0] * wnormal[w, 0] + wforce[w, 1] * wnormal[w, 1])",
            "    target = starget[s]",
            "    if sscale[s, 0] >= 0:          # target_scale: F * span(a, b) / span(c, d)",
            "        target *= span(wpoint, wnormal, sscale[s, 0], sscale[s, 1]) / span(wpoint, wnormal, sscale[s, 2],",
            "                                                                           sscale[s, 3])",
            "    v = sgain[s] * (target - fnorm)",
            "    if v > svmax[s]:",
            "        v = svmax[s]",
            "    elif v < -svmax[s]:",
            "        v = -svmax[s]",
            "    wvel[w, 0] = v * wnormal[w, 0]",
            "    wvel[w, 1] = v * wnormal[w, 1]"]


def _wall_drift(pl: Plan) -> list[str]:
    if not pl.moving_walls:
        return []
    return ["wmoved = 0.0", "for s in range(moving.shape[0]):", *indent([
        "w = moving[s]",
        "# work of the wall on the discs: -(force of the discs on the wall) . v_wall(n) dt",
        "vx = 0.5 * (wvel[w, 0] + wvel_prev[w, 0])",
        "vy = 0.5 * (wvel[w, 1] + wvel_prev[w, 1])",
        "acc[A_WALLWORK] -= (wforce[w, 0] * vx + wforce[w, 1] * vy) * dt",
        *_slot(pl, "wall_work"),
        "wvel_prev[w, 0] = wvel[w, 0]", "wvel_prev[w, 1] = wvel[w, 1]",
        "wpoint[w, 0] += dt * wvel[w, 0]", "wpoint[w, 1] += dt * wvel[w, 1]",
        "ax = wpoint[w, 0] - wref[w, 0]", "ay = wpoint[w, 1] - wref[w, 1]",
        *(_segment_drift() if pl.segments else ["wmoved = max(wmoved, ax * ax + ay * ay)"])]), *_rotation(pl)]


def _segment_drift() -> list[str]:
    """A segment's second end point moves with the first; the largest displacement of its points is at an end."""
    return ["wend[w, 0] += dt * wvel[w, 0]", "wend[w, 1] += dt * wvel[w, 1]",
            "bx = wend[w, 0] - wendref[w, 0]", "by = wend[w, 1] - wendref[w, 1]",
            "wmoved = max(wmoved, ax * ax + ay * ay, bx * bx + by * by)"]


def _rotation(pl: Plan) -> list[str]:
    """Rotating segments: the work of the torque T_w(n) omega(n) dt, then A, B and n turn by omega dt about the
    centre."""
    if not pl.rotating:
        return []
    return ["for s in range(rotors.shape[0]):", *indent([
        "w = rotors[s]",
        line("om = 0.5 * (womega[w, 0] + womega[w, 1])", "omega(n)"),
        line("acc[A_WALLWORK] -= wtorque[w] * om * dt", "work of the wall: -(F_w . v_w(Q)) dt = -T_w omega dt"),
        *_slot(pl, "rotation_work"),
        "womega[w, 1] = womega[w, 0]",
        line("dth = womega[w, 0] * dt", "omega(n+1/2) dt"),
        "cs = np.cos(dth)", "sn = np.sin(dth)", "cx = wcentre[w, 0]", "cy = wcentre[w, 1]",
        "ax = wpoint[w, 0] - cx", "ay = wpoint[w, 1] - cy",
        "wpoint[w, 0] = cx + (cs * ax - sn * ay)", "wpoint[w, 1] = cy + (sn * ax + cs * ay)",
        "bx = wend[w, 0] - cx", "by = wend[w, 1] - cy",
        "wend[w, 0] = cx + (cs * bx - sn * by)", "wend[w, 1] = cy + (sn * bx + cs * by)",
        "ax = wnormal[w, 0]", "ay = wnormal[w, 1]",
        "wnormal[w, 0] = cs * ax - sn * ay", "wnormal[w, 1] = sn * ax + cs * ay",
        "wangle[w] += dth",
        "ax = wpoint[w, 0] - wref[w, 0]", "ay = wpoint[w, 1] - wref[w, 1]",
        "bx = wend[w, 0] - wendref[w, 0]", "by = wend[w, 1] - wendref[w, 1]",
        "wmoved = max(wmoved, ax * ax + ay * ay, bx * bx + by * by)"])]


def _rebuild_test(pl: Plan) -> str:
    # with moving walls, a contact can be missed only if a disc and a wall together closed in by more than the skin
    return "np.sqrt(moved) + np.sqrt(wmoved) > half_skin" if pl.moving_walls else "moved > half_skin * half_skin"


def _imports() -> list[str]:
    names, out, cur = list(INDEX), [], "from reference_dem.effects import ("
    for k, name in enumerate(names):
        piece = name + (", " if k < len(names) - 1 else ")")
        if len(cur) + len(piece) > 110:
            out.append(cur.rstrip())
            cur = " " * 33
        cur += piece
    return out + [cur]


def _convention_imports(pl: Plan) -> list[str]:
    """The extra history columns of the conventions that need them (none without conventions)."""
    if conventions_n_hist(pl.conventions) == N_HIST:
        return []
    return [f"from reference_dem.conventions import {', '.join(CONVENTION_HIST)}"]


_EXTRA = "".join(", " + a for a in ARRAYS)           # the effects' own arrays (effects.ARRAYS), always passed
_SIGNATURE_FORCES = ("p, pos, vel, omega, force, torque, rad, start, nbr, pair_i, hist, wpoint, wnormal, wvel, "
                     "wforce, whist,\n           acc, fdamp, tdamp, wdamp, wcand, wcount" + _EXTRA)
# the arrays of a step with segment walls (Simulation.SEGMENT_ARRAYS), after the others
SEGMENT_ARRAYS = ("wend", "wshape", "wendref", "wcentre", "womega", "wtorque", "wtdamp", "wroll", "wangle", "rotors")
_SEGMENT = ",\n           " + ", ".join(SEGMENT_ARRAYS)
_SIGNATURE_CHUNK = ("nsteps, p, pos, vel, theta, omega, force, torque, rad, inv_m, inv_I,\n"
                    "              start, nbr, pair_i, hist, start2, nbr2, hist2, cell_head, cell_next, ref_pos, info,\n"
                    "              wpoint, wnormal, wvel, wvel_prev, wforce, whist, moving, servo, starget, sgain, "
                    "svmax, sscale, acc,\n              fdamp, tdamp, wdamp, wcand, wcount, wref" + _EXTRA)


def _call(name: str, signature: str, indent_to: int) -> list[str]:
    """``name(args)`` with the arguments of ``signature``, wrapped at 120 characters."""
    out, cur = [], f"{name}("
    args = [a.strip() for a in signature.split(",")]
    for k, a in enumerate(args):
        piece = a + (", " if k < len(args) - 1 else ")")
        if len(cur) + len(piece) > 120 - indent_to:
            out.append(cur.rstrip())
            cur = " " * (len(name) + 1)
        cur += piece
    return out + [cur]


def _candidates(pl: Plan) -> list[str]:
    if pl.segments:
        return ["    build_segment_candidates(pos, rad, p[P_SKIN], wpoint, wnormal, wend, wshape, wref, wendref,",
                "                             whist, wcand, wcount, p[P_KN], p[P_KT], acc)"]
    return ["    build_wall_candidates(pos, rad, p[P_SKIN], wpoint, wnormal, wref, whist, wcand, wcount, p[P_KN],",
            "                          p[P_KT], acc)"]


def step_source(pl: Plan) -> str:
    consts = ["dt = p[P_DT]", *_slot(pl, "constants")]      # run-time parameters of the listed effects only
    clear_disc, clear_wall = _clear(pl)
    contacts = ["n = pos.shape[0]", "nw = wpoint.shape[0]", *consts, *_pairs(pl), *_walls(pl)]
    sig_forces = _SIGNATURE_FORCES + (_SEGMENT if pl.segments else "")
    forces = ["n = pos.shape[0]", "nw = wpoint.shape[0]", "for i in range(n):", *indent(clear_disc), *clear_wall,
              *_call("contacts", sig_forces, 4)]
    step = [*_servo(pl), *_disc_pass(pl), *_wall_drift(pl), *clear_wall,
            "if not np.isfinite(check):", "    info[INFO_STATUS] = STATUS_NONFINITE", "    return step",
            f"if {_rebuild_test(pl)}:",
            "    if not build_verlet(pos, rad, p[P_SKIN], start, nbr, pair_i, hist, start2, nbr2, hist2,",
            "                        cell_head, cell_next, ref_pos, info):",
            "        return step", *_candidates(pl),
            "# forces F(n+1) at x(n+1) with v(n+1/2)", *_call("contacts", sig_forces, 8)]
    chunk = ["n = pos.shape[0]", "nw = wpoint.shape[0]", *consts, *_slot(pl, "kick_constants"),
             "half_skin = 0.5 * p[P_SKIN]", "info[INFO_STATUS] = STATUS_OK", "for step in range(nsteps):",
             *indent(step), "return nsteps"]
    head = ["# Generated by reference_dem.assemble; do not edit. Effects in this step:",
            "#   " + "; ".join(pl.effects()),
            "import numpy as np",
            "from numba import njit",
            "from reference_dem.neighbours import build_verlet, build_wall_candidates, STATUS_OK, STATUS_NONFINITE, "
            "INFO_STATUS",
            *(["from reference_dem.neighbours import build_segment_candidates"] if pl.segments else []),
            "from reference_dem.walls import span" + (", segment_contact" if pl.segments else ""),
            *_imports(), *_convention_imports(pl), "", "",
            "# No fast-math: with fused multiply-adds (fastmath={\"contract\"}) the step is 15 % faster, but the",
            "# reference then rounds differently from LIGGGHTS and YADE, and the same-start comparison of a dense",
            "# packing drifts apart about 30 times faster (6.5e-8 m instead of 2.2e-9 m after 0.05 s at phi = 15 deg).",
            "@njit(cache=True, error_model=\"numpy\")",
            f"def contacts({sig_forces}):",
            "    \"\"\"Adds the contact forces F(n+1) and torques at x(n+1) with v(n+1/2) to the cleared arrays; wforce: the",
            "    force of the discs on each wall. Compiled once, called by run_chunk (each step) and forces().\"\"\"",
            *indent(contacts), "", "",
            "@njit(cache=True, error_model=\"numpy\")",
            f"def forces({sig_forces}):",
            "    \"\"\"F(n+1) and torques at x(n+1) with v(n+1/2): the arrays cleared, then contacts() (the start-up, after",
            "    a list grows).\"\"\"",
            *indent(forces), "", "",
            "@njit(cache=True, error_model=\"numpy\")",
            f"def run_chunk({_SIGNATURE_CHUNK}{_SEGMENT if pl.segments else ''}):",
            "    \"\"\"Advance up to nsteps steps. Returns the number of whole steps done; info[INFO_STATUS] says why "
            "it stopped.\"\"\"",
            *indent(chunk)]
    return "\n".join(head) + "\n"


def slot_lines(pl: Plan, name: str, wall: bool = False) -> list[str]:
    """The lines the active effects contribute to one slot (for the threaded kernel, ``reference_dem.threads``)."""
    return _slot(pl, name, wall)


def skeleton_lines(pl: Plan) -> dict[str, list[str]]:
    """The serial skeleton's pieces that the threaded kernel (``reference_dem.threads``) reuses unchanged."""
    clear_disc, clear_wall = _clear(pl)
    return {"contact": _contact(pl, False), "pair_body": _pair_body(pl), "separation": _separation(pl, False),
            "walls": _walls(pl),
            "clear_disc": clear_disc, "clear_wall": clear_wall, "servo": _servo(pl), "wall_drift": _wall_drift(pl),
            "rebuild_test": [_rebuild_test(pl)], "imports": _imports() + _convention_imports(pl),
            "constants": ["dt = p[P_DT]", *_slot(pl, "constants")], "kick_constants": _slot(pl, "kick_constants"),
            "signature_forces": [_SIGNATURE_FORCES], "signature_chunk": [_SIGNATURE_CHUNK]}


# ----------------------------------------------------------------------------- compile & cache
def kernel_cache_dir() -> Path:
    base = os.environ.get("CROSSDEM_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "crossdem")
    d = Path(base) / "kernels"
    d.mkdir(parents=True, exist_ok=True)
    return d


_LOADED: dict[str, object] = {}
# the modules a generated step imports (and numba links into it): a change of any of them must give a new
# cache file, since numba's on-disk cache of a step is keyed by the step's own file only
_DEPENDS = ("neighbours.py", "walls.py", "conventions.py", "effects")
_DEPENDS_HASH: list[str] = []


def _depends_hash() -> str:
    if not _DEPENDS_HASH:
        here, h = Path(__file__).resolve().parent, hashlib.sha256()
        for name in _DEPENDS:
            for f in sorted((here / name).glob("*.py")) if (here / name).is_dir() else [here / name]:
                h.update(f.name.encode() + b"\0" + f.read_bytes())
        _DEPENDS_HASH.append(h.hexdigest())
    return _DEPENDS_HASH[0]


def load_step(src: str, pl: Plan, prefix: str = "step"):
    """Import (compiling on first use) a generated module of text ``src`` for plan ``pl``; returns the module.

    The file is ``<kernel_cache_dir>/<prefix>_<key>.py``, key = a hash of the text and of the sources the
    step imports (``_DEPENDS``), so a changed kernel or dependency never meets a stale numba cache, and an
    unchanged one is compiled once per machine (numba's on-disk cache next to it, or in NUMBA_CACHE_DIR)."""
    key = hashlib.sha256((src + _depends_hash()).encode()).hexdigest()[:16]
    name = f"crossdem_{prefix}_{key}"
    if name in _LOADED:
        return _LOADED[name]
    path = kernel_cache_dir() / f"{prefix}_{key}.py"
    if not path.exists() or path.read_text() != src:
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(src)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    mod.SOURCE = src
    mod.PLAN = pl
    _LOADED[name] = mod
    return mod


def compile_step(pl: Plan):
    """Import (compiling on first use) the generated serial step for this plan; returns the module."""
    return load_step(step_source(pl), pl)


def stage_plans(case, conventions=()) -> dict[str, Plan]:
    """The plan of every stage, named 'stage' for the main stages and 'branch/stage' for the branches'
    (a branch may change effects and wall motions). Stages with the same plan share one compiled step."""
    from .case import branch_case, state_of_case
    out = {st.name: plan(case, st.walls, conventions) for st in case.stages}
    for b in case.branches:
        bc = branch_case(case, b, state_of_case(case))
        out.update({f"{b.name}/{st.name}": plan(bc, st.walls, conventions) for st in bc.stages})
    return out
