"""Tangential spring with history per contact, dFt = Kt vt dt (paper eq. 2), and the rotation it
drives, torque -c Ft on each body (eq. 6), with lever c = R (paper) or R - overlap/2 (YADE, LIGGGHTS).

The history is a scalar along t, so it turns with the contact exactly. Walls carry tangential
force only if they can: frictional or cohesive walls, or no slip law at all. Slots:
``kinematics`` (levers, rotational part of the contact velocity), ``tangential_elastic``,
``tangential_store`` (the history), ``apply`` (torques), ``release``. Energy: stored 1/2 Ft^2/Kt;
released with energy left: ``d_break``. Time step: tangential modes with rotation, m_e = m_pair/3.
"""
from .base import EffectSpec, Engine, Param, line

SPEC = EffectSpec(
    "tangential_spring", "paper eq. (2) with history per contact, and eq. (6) rotation",
    {"kt": Param(lo=0.0, lo_open=True, unit="N/m", doc="tangential stiffness Kt"),
     "lever": Param(default="radius", choices=("radius", "contact_point"),
                    doc="lever arm of eq. (6): R (the paper) or R - overlap/2 (YADE, LIGGGHTS)")},
    requires=("normal_spring",), p=("KT",), hist=("FT",), torque=True,
    stiffness="tangential modes with rotation: Kt, m_e = m_pair / 3 (I = m R^2 / 2), disc-disc and, if walls "
              "carry tangential force, disc-wall",
    engines={"yade": Engine("ks = 2 Kt per body (pair Kt); YADE's lever is R - overlap/2 for pairs, R - overlap for "
                            "walls (the reference's convention wall_lever_full_overlap)",
                            lambda case: _lever(case, "YADE") + _yade_walls(case)),
             "liggghts": Engine("kt per type pair; LIGGGHTS' lever is R - overlap/2 for pairs and walls",
                                lambda case: _lever(case, "LIGGGHTS") + _liggghts_no_slip_law(case)),
             "pymunk": Engine("dropped: sticking contacts are rigid; the lever is R (Chipmunk's contact point "
                              "on the disc is c + R n)")})


def _lever(case, engine):
    if case.has("tangential_spring") and case.param("tangential_spring", "lever") != "contact_point":
        return [("tangential_spring.lever = radius",
                 f"{engine}'s lever arm is R - overlap/2 (set lever = \"contact_point\")")]
    return []


def _yade_walls(case):
    # not the wall lever (a convention the reference reproduces), but YADE's cap: without a slip law the
    # script sets 90 deg, and tan(90 deg) abs(Fn) is 0 where the clip zeroes Fn, so YADE releases the spring
    # there (measured on a sticking wall impact: 9 % of the disc's travel), which the case does not do
    if not case.has("coulomb") and case.walls:
        return [("tangential_spring without coulomb, with walls",
                 "YADE always caps the tangential force at tan(phi) abs(Fn): where the clip zeroes Fn it releases "
                 "the spring, which the case does not do")]
    return []


def _liggghts_no_slip_law(case):
    if not case.has("coulomb") and case.param("normal_spring", "tension") == "clip" and case.has("dashpots"):
        return [("tangential_spring without coulomb",
                 "LIGGGHTS always caps the tangential force at mu abs(Fn): where the dashpot clips Fn to 0 it would "
                 "release the spring, which the case does not do")]
    return []


def configure(case):
    coulomb = case.has("coulomb")
    walls = (not coulomb or case.param("coulomb", "wall_phi_deg") > 0 or case.param("coulomb", "wall_cohesion") > 0)
    return {"lever": case.param("tangential_spring", "lever"), "walls": walls}


def describe(o):
    return [f"tangential_spring(lever={o['lever']}) + rotation"] + (["wall tangential force"] if o["walls"] else [])


def constants(ctx):
    return ["kt = p[P_KT]"]


def on_site(ctx) -> bool:
    """Does this site (pairs, or walls) carry a tangential force?"""
    return ctx.has("tangential_spring") and (ctx.opt("tangential_spring", "walls") if ctx.wall else True)


def lever(ctx, r: str) -> str:
    return r if ctx.opt("tangential_spring", "lever") == "radius" else f"({r} - 0.5 * delta)"


def kinematics(ctx):
    if not on_site(ctx):
        return []
    if ctx.wall:
        if ctx.conv("wall_lever_full_overlap") and ctx.opt("tangential_spring", "lever") == "contact_point":
            return [line("ci = (rad[i] - delta)", "convention: YADE's wall lever R - overlap"), "wsum = omega[i] * ci"]
        return [f"ci = {lever(ctx, 'rad[i]')}", "wsum = omega[i] * ci"]
    return [f"ci = {lever(ctx, 'ri')}", f"cj = {lever(ctx, 'rj')}", "wsum = omega[i] * ci + omega[j] * cj"]


def tangential_elastic(ctx):
    if not on_site(ctx):
        return []
    h = ctx.hist
    turn = []
    if ctx.conv("shear_rotation_first_order"):
        # YADE's ScGeom::rotate: the stored shear vector S -= S x (n_old x n_new); S = ft t + fsn n
        turn = [f"nxo = {h}[h, H_NXO]", f"nyo = {h}[h, H_NYO]", f"fa = {h}[h, H_FT]", f"fb = {h}[h, H_FSN]",
                line("sx = -fa * nyo + fb * nxo", "the stored vector S (world) in the old frame"),
                "sy = fa * nxo + fb * nyo", line("sr = nxo * ny - nyo * nx", "n_old x n_new (0 when fresh)"),
                line("ux = sx - sr * sy", "S - S x (0, 0, sr): first order, not unit"), "uy = sy + sr * sx",
                f"{h}[h, H_NXO] = nx", f"{h}[h, H_NYO] = ny",
                line("ft0 = ux * (-ny) + uy * nx", "its part along the new t"), line("fsn = ux * nx + uy * ny",
                                                                                   "and along the new n")]
    elif ctx.conv("shear_projection"):
        # LIGGGHTS' tangential history: shear -= (shear . n) n, no rescaling: ft times n_old . n_new
        turn = [line(f"ft0 = {h}[h, H_FT] * ({h}[h, H_NXO] * nx + {h}[h, H_NYO] * ny)",
                     "convention: LIGGGHTS' projection"), f"{h}[h, H_NXO] = nx", f"{h}[h, H_NYO] = ny"]
    return [line("vt = vrx * (-ny) + vry * nx + wsum", "tangential relative velocity"),
            *(turn or [f"ft0 = {h}[h, H_FT]"]),
            line("ft = ft0 + kt * vt * dt", "eq. (2): incremental tangential spring")]


def tangential_store(ctx):
    if not on_site(ctx):
        return []
    return [f"{ctx.hist}[h, H_FT] = ft"] + ([f"{ctx.hist}[h, H_FSN] = fsn"]
                                           if ctx.conv("shear_rotation_first_order") else [])


def apply(ctx):
    if not on_site(ctx):
        return []
    if ctx.wall:
        return ["torque[i] -= ci * ft"]
    return [line("torque[i] -= ci * ft", "eq. (6)"), "torque[j] -= cj * ft"]


def release(ctx):
    if not on_site(ctx):
        return []
    # the conventions' own history (reference_dem.conventions): the previous normal, YADE's normal part
    turned = ctx.conv("shear_projection") or ctx.conv("shear_rotation_first_order")
    extra = (["H_NXO", "H_NYO"] if turned else []) + (["H_FSN"] if ctx.conv("shear_rotation_first_order") else [])
    return [f"acc[A_BREAK] += 0.5 * {ctx.hist}[h, H_FT] * {ctx.hist}[h, H_FT] / kt", f"{ctx.hist}[h, H_FT] = 0.0",
            *(f"{ctx.hist}[h, {c}] = 0.0" for c in extra)]


def stiffness_modes(case, m, walls_tangential):
    kt = case.param("tangential_spring", "kt")
    modes = []
    if len(m) >= 2:
        modes.append(("disc-disc tangential", kt, m[0] * m[1] / (m[0] + m[1]) / 3.0))
    if case.walls and walls_tangential:
        modes.append(("disc-wall tangential", kt, m[0] / 3.0))
    return modes


def values(case):
    return {"KT": case.param("tangential_spring", "kt")}
