"""The effects a case may list, each with the parameters it needs (the registry).

An effect that a case does not list is not part of the assembled time step at all (see
``assemble``). This module holds only the declarations: names, parameters, units, ranges and
the paper equation or project choice each one comes from. Validation happens at load time.
"""
from __future__ import annotations

from dataclasses import dataclass

REQUIRED = object()


@dataclass(frozen=True)
class Param:
    """One parameter of an effect: a float in [lo, hi) / [lo, hi], or one of ``choices``."""
    default: object = REQUIRED
    lo: float | None = None          # lower bound (inclusive unless lo_open)
    hi: float | None = None          # upper bound (exclusive unless hi_closed)
    lo_open: bool = False
    hi_closed: bool = False
    choices: tuple[str, ...] | None = None
    unit: str = ""
    doc: str = ""

    def expectation(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        left = "(" if (self.lo is None or self.lo_open) else "["
        right = "]" if self.hi_closed else ")"
        return f"a number in {left}{lo}, {hi}{right}" + (f" {self.unit}" if self.unit else "")


@dataclass(frozen=True)
class EffectSpec:
    name: str
    source: str
    params: dict
    requires: tuple[str, ...] = ()


EFFECTS: dict[str, EffectSpec] = {
    "gravity": EffectSpec(
        "gravity", "paper eq. (5): M x'' = sum F + M g, g = (0, -g)",
        {"g": Param(lo=0.0, lo_open=True, unit="m/s^2", doc="magnitude, acting along -y")}),
    "normal_spring": EffectSpec(
        "normal_spring", "paper eq. (1) (form='incremental') or total overlap Kn*delta (C8, default)",
        {"kn": Param(lo=0.0, lo_open=True, unit="N/m", doc="normal stiffness Kn"),
         "form": Param(default="total", choices=("total", "incremental"), doc="C8"),
         "tension": Param(default="clip", choices=("clip", "allow"),
                          doc="C9 clips the normal force at zero; 'allow' keeps the textbook attractive dashpot")}),
    "tangential_spring": EffectSpec(
        "tangential_spring", "paper eq. (2) with history per contact, and eq. (6) rotation",
        {"kt": Param(lo=0.0, lo_open=True, unit="N/m", doc="tangential stiffness Kt"),
         "lever": Param(default="radius", choices=("radius", "contact_point"),
                        doc="lever arm of eq. (6): R (the paper) or R - overlap/2 (YADE, LIGGGHTS)")},
        requires=("normal_spring",)),
    "dashpots": EffectSpec(
        "dashpots", "paper eqs. (3), (4): Cn = beta*Kn, Ct = beta*Kt (Rayleigh, stiffness-proportional)",
        {"beta": Param(lo=0.0, unit="s", doc="Rayleigh coefficient")},
        requires=("normal_spring",)),
    "coulomb": EffectSpec(
        "coulomb", "paper slip law: Ft_max = Fn*tan(phi) + C (C9: elastic part capped, history rescaled)",
        {"phi_deg": Param(lo=0.0, hi=90.0, unit="deg", doc="inter-particle friction angle"),
         "cohesion": Param(default=0.0, lo=0.0, unit="N", doc="C"),
         "wall_phi_deg": Param(default=0.0, lo=0.0, hi=90.0, unit="deg", doc="disc-wall friction (C4: 0)"),
         "wall_cohesion": Param(default=0.0, lo=0.0, unit="N", doc="disc-wall cohesion (C4: 0)")},
        requires=("tangential_spring",)),
}

# Wall motions are effects too: a servo or a prescribed velocity is in the step only if a wall has it.
WALL_MOTIONS = ("fixed", "velocity", "servo")
