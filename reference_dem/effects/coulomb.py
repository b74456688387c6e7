"""Coulomb slip law: |Ft_el| <= Fn tan(phi) (+ C, see ``cohesion``); beyond it the elastic part (the
history) is rescaled to the cap and the tangential dashpot does not act (C9).

Slot: ``tangential_limit`` wraps the sticking code of the other effects (the history store, the
tangential dashpot) in the else-branch of the slip test. Energy: ``d_slip`` = work done on the
spring over the step minus the change of its stored energy. Time step: no stiffness.
"""
import math

from .base import EffectSpec, Engine, Param, indent, line

SPEC = EffectSpec(
    "coulomb", "paper slip law: Ft_max = Fn*tan(phi) + C (C9: elastic part capped, history rescaled)",
    {"phi_deg": Param(lo=0.0, hi=90.0, unit="deg", doc="inter-particle friction angle"),
     "cohesion": Param(default=0.0, lo=0.0, unit="N", doc="C (the cohesion effect)"),
     "wall_phi_deg": Param(default=0.0, lo=0.0, hi=90.0, unit="deg", doc="disc-wall friction (C4: 0)"),
     "wall_cohesion": Param(default=0.0, lo=0.0, unit="N", doc="disc-wall cohesion (C4: 0; the cohesion effect)")},
    requires=("tangential_spring",), p=("TANPHI", "TANPHI_W"), acc={"SLIP": "d_slip"},
    stiffness="none",
    engines={"yade": Engine("frictionAngle = phi (discs), wall_phi (walls), each pair's angle set by Ip2's frictAngle "
                            "MatchMaker; YADE's wall lever is R - overlap (the reference's with conventions=yade)"),
             "liggghts": Engine("coefficientFriction tan(phi) disc-disc, tan(wall_phi) disc-wall"),
             "pymunk": Engine("friction tan(phi) (Chipmunk's cap mu Fn)")})


def configure(case):
    return {}


def describe(o):
    return ["coulomb"]


def constants(ctx):
    return ["tanphi = p[P_TANPHI]"] + (["tanphi_w = p[P_TANPHI_W]"] if ctx.walls_tangential else [])


def tangential_limit(ctx, terms, store, stick):
    """The slip test around the sticking code; ``terms``: what other effects add to the cap."""
    tanphi = "tanphi_w" if ctx.wall else "tanphi"
    if ctx.conv("shear_rotation_first_order") and ctx.site_tangential:
        # YADE's cap tests the whole shear vector (its normal part fsn too) and rescales both parts
        return ([line(f"cap = {tanphi} * fn{''.join(terms)}", "slip law (convention: YADE's |S| <= tan(phi) Fn)"),
                 "if ft * ft + fsn * fsn > cap * cap:",
                 "    ratio = cap / np.sqrt(ft * ft + fsn * fsn)",
                 "    ft1 = ft * ratio",
                 "    acc[A_SLIP] += 0.5 * (ft0 + ft1) * vt * dt - 0.5 * (ft1 * ft1 - ft0 * ft0) / kt",
                 "    ft = ft1", "    fsn = fsn * ratio"]
                + indent(store) + ["else:"] + indent(store + stick))
    return ([line(f"cap = {tanphi} * fn{''.join(terms)}", "slip law: Fn tan(phi) (+ C) (C9)"),
             "if abs(ft) > cap:",
             line("    ft = cap if ft > 0.0 else -cap", "elastic part (the history) rescaled to the cap"),
             "    # dissipated = work done on the spring over the step - change of its stored energy",
             "    acc[A_SLIP] += 0.5 * (ft0 + ft) * vt * dt - 0.5 * (ft * ft - ft0 * ft0) / kt"]
            + indent(store) + ["else:"] + indent(store + stick))


def values(case):
    return {"TANPHI": math.tan(math.radians(case.param("coulomb", "phi_deg"))),
            "TANPHI_W": math.tan(math.radians(case.param("coulomb", "wall_phi_deg")))}
