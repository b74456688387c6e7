"""Normal spring: Fn = Kn delta on the total overlap (C8, default) or incremental, dFn = Kn vn dt
(paper eq. 1, with history); C9 clips a tensile normal force at zero unless ``tension = allow``.

Slots: ``normal_elastic`` (fe), ``normal_limit`` (the clip), ``release`` (the incremental history).
Energy: stored 1/2 Kn delta^2 (total) or 1/2 fe^2/Kn (incremental); a history released with spring
energy left is booked as ``d_break``. Time step: the normal modes, disc-disc (m_e = m1 m2/(m1+m2))
and disc-wall (m_e = m).
"""
from .base import EffectSpec, Engine, Param, line

SPEC = EffectSpec(
    "normal_spring", "paper eq. (1) (form='incremental') or total overlap Kn*delta (C8, default)",
    {"kn": Param(lo=0.0, lo_open=True, unit="N/m", doc="normal stiffness Kn"),
     "form": Param(default="total", choices=("total", "incremental"), doc="C8"),
     "tension": Param(default="clip", choices=("clip", "allow"),
                      doc="C9 clips the normal force at zero; 'allow' keeps the textbook attractive dashpot")},
    p=("KN",), hist=("FN",),
    stiffness="normal modes: Kn, disc-disc (m1 m2/(m1+m2)) and disc-wall (m)",
    engines={"yade": Engine("ViscElMat(kn = 2 Kn) per body: pairs combine in series to Kn; total overlap, clipped",
                            lambda case: _total_and_clip(case, "ViscElPhys", clip_always=True)),
             "liggghts": Engine("hooke/stiffness kn per type pair; clip: limitForce on",
                                lambda case: _total_and_clip(case, "hooke/stiffness", clip_always=False)),
             "pymunk": Engine("dropped: contacts are rigid (no normal stiffness; overlaps are the solver's residual)",
                              lambda case: _total_and_clip(case, "", clip_always=True, rigid=True))})


def _total_and_clip(case, law, clip_always, rigid=False):
    out = []
    if not rigid and case.param("normal_spring", "form") != "total":
        out.append(("normal_spring.form = incremental", f"{law} uses the total overlap"))
    if case.param("normal_spring", "tension") != "clip":
        if rigid:
            out.append(("normal_spring.tension = allow", "refused: a rigid contact only pushes"))
        elif clip_always:
            out.append(("normal_spring.tension = allow", f"{law} always clips a tensile normal force"))
        elif case.has("coulomb"):
            out.append(("normal_spring.tension = allow with coulomb",
                        "with limitForce off LIGGGHTS caps the tangential force at mu abs(Fn), so a tensile "
                        "contact still has friction"))
    return out


def configure(case):
    return {"form": case.param("normal_spring", "form"), "clip": case.param("normal_spring", "tension") == "clip"}


def describe(o):
    return [f"normal_spring({o['form']}, tension={'clip' if o['clip'] else 'allow'})"]


def constants(ctx):
    return ["kn = p[P_KN]"]


def normal_elastic(ctx):
    if ctx.opt("normal_spring", "form") == "total":
        return [line("fe = kn * delta", "C8: spring on the total overlap")]
    return [line(f"{ctx.hist}[h, H_FN] += kn * vn * dt", "eq. (1): incremental normal spring"),
            f"fe = {ctx.hist}[h, H_FN]"]


def normal_limit(ctx):
    if not ctx.opt("normal_spring", "clip"):
        return []
    return [line("if fn < 0.0:", "C9: never tensile"), "    fn = 0.0"]


def release(ctx):
    if ctx.opt("normal_spring", "form") != "incremental":
        return []
    return [f"acc[A_BREAK] += 0.5 * {ctx.hist}[h, H_FN] * {ctx.hist}[h, H_FN] / kn", f"{ctx.hist}[h, H_FN] = 0.0"]


def stiffness_modes(case, m, walls_tangential):
    """(mode, k, effective mass) of the normal springs for the lightest bodies (sorted masses m)."""
    kn = case.param("normal_spring", "kn")
    modes = []
    if len(m) >= 2:
        modes.append(("disc-disc normal", kn, m[0] * m[1] / (m[0] + m[1])))
    if case.walls:
        modes.append(("disc-wall normal", kn, m[0]))
    return modes


def values(case):
    return {"KN": case.param("normal_spring", "kn")}
