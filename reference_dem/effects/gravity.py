"""Gravity (paper eq. 5): M x'' = sum F + M g, g = (0, -g), added to the acceleration at the kick.

Slots: ``accel_y`` (the term), ``kick_constants``. Energy: ``w_gravity`` = sum m g (y0 - y), from the
positions (no accumulator). Time step: no stiffness.
"""
from .base import EffectSpec, Engine, Param

SPEC = EffectSpec(
    "gravity", "paper eq. (5): M x'' = sum F + M g, g = (0, -g)",
    {"g": Param(lo=0.0, lo_open=True, unit="m/s^2", doc="magnitude, acting along -y")},
    p=("G",), stiffness="none",
    engines={"yade": Engine("NewtonIntegrator(gravity = (0, -g, 0)); damping = 0 always"),
             "liggghts": Engine("fix gravity"),
             "pymunk": Engine("space.gravity = (0, -g)")})


def configure(case):
    return {}


def describe(o):
    return ["gravity"]


def kick_constants(ctx):
    return ["g = p[P_G]"]


def accel_y(ctx):
    return [(" - g", "eq. (5) with gravity")]


def values(case):
    return {"G": case.param("gravity", "g")}
