"""Rolling resistance, constant-torque model (CDT; LIGGGHTS' ``rolling_friction cdt``).

On each body of a contact in which the bodies roll relative to each other, a torque of constant
magnitude opposes the relative spin:  M_i = -mu_r R_eff |Fn| sign(w_i - w_j),  M_j = -M_i
(a fixed or moving wall does not spin: w_rel = w_i; a rotating one: w_rel = w_i - omega_w, and M_j acts
on it, so that its torque and work include the couple). R_eff = R_i R_j / (R_i + R_j) for a pair
(LIGGGHTS); for a wall R (``wall_radius = "radius"``, default: what LIGGGHTS 3.8.0 does, measured on
cases/rolling_disc.toml, 2e-11 relative in the deceleration) or R - overlap/2 (``"contact_point"``,
the lever of its tangential force). mu_r is dimensionless (a length ratio). |Fn|: the elastic part
Kn delta (``normal_force = "elastic"``, LIGGGHTS' CDT) or the contact's normal force after the
dashpot and the clip (``"total"``). At w_rel = 0 exactly there is no torque (LIGGGHTS); near rest
the torque flips sign from step to step (the explicit model's chatter, |dw| <= dt M / I).

``model = "viscous"`` follows YADE 2023.02a instead: its ViscElPhys ``mR`` with ``mRtype = 1`` is
meant as this model, but the law discards the result of ``relAngVel.normalized()``, so its torque is
M_i = -mR |Fn| (w_i - w_j), viscous, with mR in m s and no R_eff (measured: the torque doubles with
the spin). With it, mu_r is that mR (m s) and R_eff is not used; it is a rotational damper
c = mu_r |Fn|, stable for dt < 2 I / c (not in the time-step guard: with YADE's usual mR, 1e-4 m s,
that limit is seconds).

Slots: ``constants``, ``apply`` (the torque), the disc pass (``pass_begin``, ``spin_power``,
``clear_disc``, ``pass_end``). Energy: dissipated -M . w_rel, booked at the kick with the whole-step
spin w(n), as the dashpots (accumulator ROLL, series column ``d_slip``, ``energies()['d_rolling']``);
reading the account adds F(n)'s power over the half step since the last kick (``energy``).
Time step: no stiffness (a constant torque has none), so dt_crit is unchanged.
Engines: LIGGGHTS maps the constant model (a contact on a mesh triangle's edge gets the torque once per
triangle: see cases/rolling_disc.toml), YADE the viscous one, pymunk neither.
"""
from .base import EffectSpec, Engine, Param, line

SPEC = EffectSpec(
    "rolling_resistance", "constant-torque (CDT) rolling resistance: M = -mu_r R_eff |Fn| sign(w_rel)",
    {"mu_r": Param(lo=0.0, unit="(dimensionless; m s for model viscous)", doc="disc-disc coefficient"),
     "wall_mu_r": Param(default=0.0, lo=0.0, unit="(as mu_r)", doc="disc-wall coefficient"),
     "wall_radius": Param(default="radius", choices=("radius", "contact_point"),
                          doc="R_eff of a disc-wall contact: R (LIGGGHTS) or R - overlap/2"),
     "model": Param(default="constant", choices=("constant", "viscous"),
                    doc="constant torque (CDT, LIGGGHTS) or YADE 2023.02a's mRtype 1 as it computes: -mu_r |Fn| w_rel"),
     "normal_force": Param(default="elastic", choices=("elastic", "total"),
                           doc="|Fn| = Kn delta (LIGGGHTS cdt) or the normal force after dashpot and clip")},
    requires=("tangential_spring",), p=("MUR", "MUR_W"), acc={"ROLL": "d_slip"}, arrays=("troll",), torque=True,
    stiffness="none (a constant torque adds no stiffness)",
    engines={"yade": Engine("model = viscous: ViscElMat(mR, mRtype = 1), discs mR = mu_r, walls mR from "
                            "2/(1/mR_disc + 1/mR_wall) = wall_mu_r (YADE's combination); |Fn| after dashpot and clip",
                            lambda case: _yade(case)),
             "liggghts": Engine("rolling_friction cdt, coefficientRollingFriction mu_r (disc-disc), wall_mu_r "
                                "(disc-wall) per type pair; |Fn| = Kn delta, R_eff = R1 R2/(R1+R2), walls R",
                                lambda case: _liggghts(case)),
             "pymunk": Engine("", lambda case: [("rolling_resistance",
                                                 "refused: Chipmunk has no rolling-resistance torque (a rigid "
                                                 "contact rolls freely)")])})


def _yade(case):
    out = []
    if case.param("rolling_resistance", "model") != "viscous":
        out.append(("rolling_resistance.model = constant",
                    "YADE 2023.02a's ViscElPhys mR (mRtype 1) is not a constant torque: the law discards the result "
                    "of relAngVel.normalized(), so its torque is -mR |Fn| w_rel (model = \"viscous\")"))
    if case.param("rolling_resistance", "normal_force") != "total":
        out.append(("rolling_resistance.normal_force = elastic", "YADE uses the normal force after dashpot and clip"))
    if case.walls and yade_wall_mr(case) is None:
        out.append(("rolling_resistance.wall_mu_r", "YADE combines mR as 2/(1/mR1 + 1/mR2): with disc mR = mu_r a "
                    "wall can give only 0 < wall_mu_r < 2 mu_r (or any, if mu_r = 0)"))
    return out


def yade_wall_mr(case):
    """The wall material's mR that gives the case's wall_mu_r under YADE's combination, or None."""
    mu, mu_w = case.param("rolling_resistance", "mu_r"), case.param("rolling_resistance", "wall_mu_r")
    if mu == 0.0:
        return 0.5 * mu_w                  # 2/(1/mR_w) = 2 mR_w
    if 0.0 < mu_w < 2.0 * mu:
        return 1.0 / (2.0 / mu_w - 1.0 / mu)
    return None


def _liggghts(case):
    out = []
    if case.param("rolling_resistance", "model") != "constant":
        out.append(("rolling_resistance.model = viscous", "LIGGGHTS' cdt is a constant torque"))
    if case.param("rolling_resistance", "normal_force") != "elastic":
        out.append(("rolling_resistance.normal_force = total", "LIGGGHTS' cdt uses the elastic force Kn delta"))
    if case.param("rolling_resistance", "wall_radius") != "radius":
        out.append(("rolling_resistance.wall_radius = contact_point", "LIGGGHTS' cdt uses R on walls"))
    return out


def configure(case):
    pairs = case.param("rolling_resistance", "mu_r") > 0
    walls = case.param("rolling_resistance", "wall_mu_r") > 0
    if not (pairs or walls):
        return None
    return {"pairs": pairs, "walls": walls, "normal_force": case.param("rolling_resistance", "normal_force"),
            "wall_radius": case.param("rolling_resistance", "wall_radius"),
            "model": case.param("rolling_resistance", "model")}


def describe(o):
    where = "pairs and walls" if o["pairs"] and o["walls"] else ("pairs" if o["pairs"] else "walls")
    model = "cdt" if o["model"] == "constant" else "viscous"
    return [f"rolling_resistance({model}, {where}, |Fn| {o['normal_force']})"]


def constants(ctx):
    return (["mur = p[P_MUR]"] if ctx.opt("rolling_resistance", "pairs") else []) + \
        (["mur_w = p[P_MUR_W]"] if ctx.opt("rolling_resistance", "walls") else [])


def apply(ctx):
    if not ctx.opt("rolling_resistance", "walls" if ctx.wall else "pairs"):
        return []
    fabs = "abs(fe)" if ctx.opt("rolling_resistance", "normal_force") == "elastic" else "abs(fn)"
    mur = "mur_w" if ctx.wall else "mur"
    body = ["torque[i] -= mr", "troll[i] -= mr"] if ctx.wall else \
        ["torque[i] -= mr", "torque[j] += mr", "troll[i] -= mr", "troll[j] += mr"]
    wrel = line("wrel = omega[i]", "relative spin (walls do not spin)") if ctx.wall else \
        line("wrel = omega[i] - omega[j]", "relative spin")
    if ctx.wall and ctx.rotating:        # a rotating wall spins: the couple acts on it too
        wrel = line("wrel = omega[i] - womega[w, 0]", "relative spin (the wall's omega)")
        body += ["wtorque[w] += mr", "wroll[w] += mr"]
    if ctx.opt("rolling_resistance", "model") == "viscous":
        return [wrel, line(f"mr = {mur} * {fabs} * wrel", "YADE's mRtype 1 as computed: mR |Fn| w_rel"), *body]
    if ctx.wall:
        r_eff = "rad[i]" if ctx.opt("rolling_resistance", "wall_radius") == "radius" else "(rad[i] - 0.5 * delta)"
        head = line(f"    mr = {mur} * {r_eff} * {fabs}", "mu_r R_eff |Fn|")
    else:
        head = line(f"    mr = {mur} * (ri * rj / (ri + rj)) * {fabs}", "mu_r R_eff |Fn|, R_eff = Ri Rj/(Ri+Rj)")
    return [wrel, line("if wrel != 0.0:", "CDT: none at w_rel = 0 exactly"), head, "    if wrel < 0.0:",
            "        mr = -mr", *["    " + s for s in body]]


def pass_begin(ctx):
    return ["roll = 0.0"]


def spin_power(ctx):
    return ["roll += troll[i] * (omega[i] + 0.5 * dt * alpha)"]


def clear_disc(ctx):
    return ["troll[i] = 0.0"]


def pass_end(ctx):
    return ["acc[A_ROLL] -= dt * roll"]


def rotation_work(ctx):
    # the couple on a rotating wall: dissipated mr (w_i - omega_w), the -mr omega_w part booked here
    return ["acc[A_ROLL] -= wroll[w] * om * dt"] if ctx.opt("rolling_resistance", "walls") else []


def clear_wall(ctx):
    return ["wroll[w] = 0.0"] if ctx.rotating and ctx.opt("rolling_resistance", "walls") else []


def start_credit(sim, dt, g):
    """Half of F(0)'s rolling power is credited back, as for the dashpots (a rotating wall's share too)."""
    credit = 0.5 * dt * float(sim.troll @ (sim.omega + 0.5 * dt * sim.torque * sim.inv_I))
    if sim.rotors.size:
        credit += 0.5 * dt * float(sim.wroll[sim.rotors] @ sim.womega[sim.rotors, 0])
    return credit


def values(case):
    return {"MUR": case.param("rolling_resistance", "mu_r"), "MUR_W": case.param("rolling_resistance", "wall_mu_r")}


def energy(sim, e):
    """Read the account at step n: F(n)'s rolling power over the half step n-1/2 -> n is booked only at the
    next kick; it is added here (with the whole-step spin), so that the balance error stays second order."""
    from . import INDEX           # the allocation, made once every effect module is loaded
    _, w = sim.whole_step_velocity()
    pending = -0.5 * sim.case.dt * float(sim.troll @ w)
    if sim.rotors.size:                   # the rotating walls' share of the couple
        om = 0.5 * (sim.womega[sim.rotors, 0] + sim.womega[sim.rotors, 1])
        pending -= 0.5 * sim.case.dt * float(sim.wroll[sim.rotors] @ om)
    e["d_rolling"] = sim.acc[INDEX["A_ROLL"]] + pending
    e["d_slip"] = e["d_slip"] + pending
