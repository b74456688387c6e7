"""What an effect module declares (the vocabulary of ``reference_dem.effects``).

An effect module holds ``SPEC = EffectSpec(...)``: its case parameters (``Param``), the run-time
values it reads (``p``: names in the parameter array), the energies it books (``acc``: names in
the accumulator array, each with the series column it enters), the contact-history columns it
keeps (``hist``), the per-disc arrays it keeps (``arrays``), its time-step stiffness, and one ``Engine`` declaration per adapter (mapped, with
how, or refused, with the reason). The code it contributes to the step is a set of module-level
functions named after the slots of the skeleton (``assemble.SLOTS``); a slot it does not define
gets nothing from it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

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
class Engine:
    """How one engine represents an effect. ``how``: the mapping, in words (empty: not represented).
    ``refuse(case) -> [(key, reason), ...]``: what of the case's use of the effect it cannot run
    (an empty list: it runs)."""
    how: str = ""
    refuse: Callable | None = None

    def refusals(self, case) -> list[tuple[str, str]]:
        return list(self.refuse(case)) if self.refuse is not None else []


def refused(key: str, reason: str) -> Engine:
    """An engine that cannot represent the effect at all."""
    return Engine("", lambda case: [(key, reason)])


@dataclass(frozen=True)
class EffectSpec:
    name: str
    source: str                                   # the paper equation or the project choice
    params: dict                                  # case parameter -> Param
    requires: tuple[str, ...] = ()
    table: str | None = None                      # the [effects.<table>] holding the parameters (default: name)
    p: tuple[str, ...] = ()                       # run-time values in the parameter array (P_<name>)
    acc: dict = field(default_factory=dict)       # accumulator (A_<name>) -> the energy column it books into
    hist: tuple[str, ...] = ()                    # contact-history columns (H_<name>)
    arrays: tuple[str, ...] = ()                  # per-disc float arrays it keeps (passed to the step by name)
    torque: bool = False                          # contributes torques: the step integrates rotation
    stiffness: str = ""                           # what it adds to the time-step guard, in words
    engines: dict = field(default_factory=dict)   # adapter name -> Engine


def line(code: str, comment: str = "") -> str:
    """One generated line, its comment (the equation it implements) aligned in column 49."""
    return f"{code:<48} # {comment}" if comment else code


def indent(lines: list[str], n: int = 4) -> list[str]:
    return [" " * n + s if s else s for s in lines]
