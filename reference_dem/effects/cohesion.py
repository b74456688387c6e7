"""Cohesion: the slip law's cap grows by a constant, Ft_max = Fn tan(phi) + C (paper slip law).

Its parameters stay in the case's ``[effects.coulomb]`` table (``cohesion``, ``wall_cohesion``),
so that case files keep their format: the effect is in the step when ``coulomb`` is listed and
C > 0 (pairs) or C_wall > 0 (walls). Slot: ``slip_cap`` (the term added to the cap). Energy: the
slip dissipation of ``coulomb``. Time step: no stiffness.
"""
from .base import EffectSpec, Engine

SPEC = EffectSpec(
    "cohesion", "paper slip law: Ft_max = Fn*tan(phi) + C", {}, table="coulomb",
    p=("COH", "COH_W"), stiffness="none",
    engines={"yade": Engine("", lambda case: [
                 (f"coulomb.{k}", "ViscElPhys has no cohesion C")
                 for k in ("cohesion", "wall_cohesion") if case.param("coulomb", k) > 0]),
             "liggghts": Engine("", lambda case: [("coulomb.cohesion",
                                                   "tangential history has no cohesion C in the slip law")]),
             "pymunk": Engine("", lambda case: [
                 (f"coulomb.{k} > 0", "refused: Chipmunk's friction cap is mu Fn, without a cohesion term")
                 for k in ("cohesion", "wall_cohesion") if case.param("coulomb", k) > 0])})


def configure(case):
    if not case.has("coulomb"):
        return None
    pairs, walls = case.param("coulomb", "cohesion") > 0, case.param("coulomb", "wall_cohesion") > 0
    return {"pairs": pairs, "walls": walls} if (pairs or walls) else None


def describe(o):
    return ["cohesion" + ("" if o["pairs"] else " (walls only)") + (" + wall cohesion" if o["pairs"] and o["walls"]
                                                                   else "")]


def constants(ctx):
    return (["coh = p[P_COH]"] if ctx.opt("cohesion", "pairs") else []) + \
        (["coh_w = p[P_COH_W]"] if ctx.opt("cohesion", "walls") and ctx.walls_tangential else [])


def slip_cap(ctx):
    if ctx.wall:
        return [" + coh_w"] if ctx.opt("cohesion", "walls") else []
    return [" + coh"] if ctx.opt("cohesion", "pairs") else []


def values(case):
    return {"COH": case.param("coulomb", "cohesion"), "COH_W": case.param("coulomb", "wall_cohesion")}
