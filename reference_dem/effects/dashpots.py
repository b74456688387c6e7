"""Dashpots (paper eqs. 3, 4): Cn = beta Kn, Ct = beta Kt (Rayleigh, stiffness-proportional); the
tangential one acts only while the contact sticks (C9).

Slots: ``normal_viscous`` (fn = fe + Cn vn), ``dissipative_share`` and ``tangential_viscous``
(what the dashpots apply, kept per disc and wall for the energy account), ``apply``, the disc
pass (``pass_begin``, ``kick_power``, ``spin_power``, ``clear_disc``, ``pass_end``: the power is
booked at the kick with the whole-step velocity v(n)), ``wall_work`` and ``clear_wall``.
Energy: ``d_dashpot`` (including what the tension clip removes). Time step: the damping ratio
z = beta w / 2 of every mode.
"""
from .base import EffectSpec, Engine, Param, line

SPEC = EffectSpec(
    "dashpots", "paper eqs. (3), (4): Cn = beta*Kn, Ct = beta*Kt (Rayleigh, stiffness-proportional)",
    {"beta": Param(lo=0.0, unit="s", doc="Rayleigh coefficient")},
    requires=("normal_spring",), p=("CN", "CT"), acc={"DASH": "d_dashpot"},
    stiffness="no stiffness; beta damps every mode: dt_crit = (2/w)(sqrt(1+z^2) - z), z = beta w/2",
    engines={"yade": Engine("cn = 2 beta Kn, cs = 2 beta Kt per body (pairs in series)"),
             "liggghts": Engine("absolute_damping on: gamman_abs = beta Kn, gammat_abs = beta Kt"),
             "pymunk": Engine("dropped: plastic impacts (elasticity 0) unless the engine option restitution is given")})


def configure(case):
    return {}


def describe(o):
    return ["dashpots"]


def constants(ctx):
    return ["cn = p[P_CN]"] + (["ct = p[P_CT]"] if ctx.rotation else [])


def normal_viscous(ctx):
    return [line("fn = fe + cn * vn", "eq. (3): normal dashpot")]


def dissipative_share(ctx):
    return [line("fdn = fn - fe", "what the dashpot (and the clip) applies"), "fdt = 0.0"]


def tangential_viscous(ctx):
    return [line("fdt = ct * vt", "eq. (4): tangential dashpot, while sticking"), "ft += fdt"]


def apply(ctx):
    tang = ctx.site_tangential
    out = ["dfx = fdn * nx - fdt * ny", "dfy = fdn * ny + fdt * nx", "fdamp[i, 0] -= dfx", "fdamp[i, 1] -= dfy"]
    if ctx.wall:
        rot = ["wtdamp[w] += rqx * dfy - rqy * dfx"] if ctx.rotating else []     # its torque about the centre
        return out + ["wdamp[w, 0] += dfx", "wdamp[w, 1] += dfy"] + rot + (["tdamp[i] -= ci * fdt"] if tang else [])
    return out + ["fdamp[j, 0] += dfx", "fdamp[j, 1] += dfy"] + (["tdamp[i] -= ci * fdt", "tdamp[j] -= cj * fdt"]
                                                               if tang else [])


def pass_begin(ctx):
    return ["dash = 0.0"]


def kick_power(ctx):
    # dissipation = -(work of the dashpot forces) with the whole-step velocity v(n)
    return ["dash += fdamp[i, 0] * (vel[i, 0] + 0.5 * dt * ax) + fdamp[i, 1] * (vel[i, 1] + 0.5 * dt * ay)"]


def spin_power(ctx):
    return ["dash += tdamp[i] * (omega[i] + 0.5 * dt * alpha)"]


def clear_disc(ctx):
    return ["fdamp[i, 0] = 0.0", "fdamp[i, 1] = 0.0"] + (["tdamp[i] = 0.0"] if ctx.rotation else [])


def pass_end(ctx):
    return ["acc[A_DASH] -= dt * dash"]


def wall_work(ctx):
    return ["acc[A_DASH] -= (wdamp[w, 0] * vx + wdamp[w, 1] * vy) * dt"]


def rotation_work(ctx):
    return ["acc[A_DASH] -= wtdamp[w] * om * dt"]        # the dashpots' share of a rotating wall's torque


def clear_wall(ctx):
    return ["wdamp[w, 0] = 0.0", "wdamp[w, 1] = 0.0"] + (["wtdamp[w] = 0.0"] if ctx.rotating else [])


def start_credit(sim, dt, g):
    """The first kick books F(0)'s dashpot power over a whole step with v(0); only the half step after
    t = 0 belongs to the run, so half of it is credited back (called by the engine's start-up)."""
    vbar = sim.vel.copy()
    vbar[:, 0] += 0.5 * dt * sim.force[:, 0] * sim.inv_m
    vbar[:, 1] += 0.5 * dt * (sim.force[:, 1] * sim.inv_m - g)
    p0 = float((sim.fdamp * vbar).sum())
    if sim.plan.rotation:
        p0 += float(sim.tdamp @ (sim.omega + 0.5 * dt * sim.torque * sim.inv_I))
    p0 += float((sim.wdamp[sim.moving] * sim.wvel[sim.moving]).sum())
    if sim.rotors.size:                   # rotating walls: the dashpots' torque about the centre times omega
        p0 += float(sim.wtdamp[sim.rotors] @ sim.womega[sim.rotors, 0])
    return 0.5 * dt * p0


def values(case):
    beta = case.param("dashpots", "beta")
    kt = case.param("tangential_spring", "kt") if case.has("tangential_spring") else 0.0
    return {"CN": beta * case.param("normal_spring", "kn"), "CT": beta * kt}
