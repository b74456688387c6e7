"""The effects a case may list: one module per effect (the registry).

Each module (``normal_spring``, ``tangential_spring``, ``dashpots``, ``coulomb``, ``cohesion``,
``gravity``, ``rolling_resistance``) declares ``SPEC`` (parameters, run-time values, energies,
history, time-step stiffness, engine mappings; see ``base``) and the code it contributes to the
slots of the step (``assemble``). An effect a case does not list contributes nothing.

The indices of the run-time arrays are allocated here from the declarations, in registry order
after the step's own entries: ``P_<name>`` in the parameter array, ``A_<name>`` in the energy
accumulators, ``H_<name>`` in a contact-history row.
"""
from __future__ import annotations

from . import cohesion, coulomb, dashpots, gravity, normal_spring, rolling_resistance, tangential_spring
from .base import REQUIRED, EffectSpec, Engine, Param

__all__ = ["EFFECTS", "MODULES", "REQUIRED", "EffectSpec", "Engine", "Param", "WALL_MOTIONS", "INDEX",
           "N_PARAMS", "N_ACC", "N_HIST", "ARRAYS", "in_step", "refusals", "energy_columns"]

MODULES = {m.SPEC.name: m for m in (normal_spring, tangential_spring, dashpots, coulomb, cohesion, gravity,
                                    rolling_resistance)}
# the effects a case file names as [effects.<name>] (cohesion's parameters live in [effects.coulomb])
EFFECTS: dict[str, EffectSpec] = {n: m.SPEC for n, m in MODULES.items() if m.SPEC.table is None}

# Wall motions are effects too: a servo or a prescribed velocity is in the step only if a wall has it.
WALL_MOTIONS = ("fixed", "velocity", "servo", "rotate")

# entries of the step itself: time step and skin; wall work and released spring energy; what the
# last force evaluation gave (normal and tangential force, overlap: the contacts table and C12)
_STEP_P, _STEP_A, _STEP_H = ("DT", "SKIN"), ("WALLWORK", "BREAK"), ("OUT_FN", "OUT_FT", "OUT_OV")


def _allocate(prefix: str, step: tuple, field: str) -> dict[str, int]:
    names = list(step)
    for m in MODULES.values():
        names += list(getattr(m.SPEC, field))
    return {f"{prefix}{n}": k for k, n in enumerate(names)}


_P = _allocate("P_", _STEP_P, "p")
_A = _allocate("A_", _STEP_A, "acc")
_H = _allocate("H_", _STEP_H, "hist")
INDEX: dict[str, int] = {**_P, **_A, **_H}
N_PARAMS, N_ACC, N_HIST = len(_P), len(_A), len(_H)
globals().update(INDEX)         # effects.P_KN, effects.A_DASH, effects.H_FT, ...
# per-disc arrays the effects keep (e.g. rolling resistance's torques for the energy account): the engine
# allocates them and the step takes them, by these names, after its own arguments
ARRAYS: tuple[str, ...] = tuple(a for m in MODULES.values() for a in m.SPEC.arrays)


def in_step(case) -> dict[str, dict]:
    """The effects of a case that are part of its step, in registry order: name -> options."""
    out = {}
    for name, m in MODULES.items():
        if case.has(m.SPEC.table or name):
            opts = m.configure(case)
            if opts is not None:
                out[name] = opts
    return out


def refusals(case, engine: str) -> list[tuple[str, str]]:
    """Every (key, reason) for which ``engine`` cannot run this case's effects (all of them, in order)."""
    out = []
    for name in in_step(case):
        spec = MODULES[name].SPEC
        decl = spec.engines.get(engine)
        if decl is None:
            out.append((name, f"no mapping of '{name}' is declared for {engine}"))
        else:
            out += decl.refusals(case)
    return out


def energy_columns(active) -> dict[str, list[str]]:
    """Series energy column -> the accumulators (A_ names) booked into it by the active effects."""
    cols: dict[str, list[str]] = {}
    for name in active:
        for acc, col in MODULES[name].SPEC.acc.items():
            cols.setdefault(col, []).append(f"A_{acc}")
    return cols


def check_engine(case, engine: str, more: list[tuple[str, str]] = ()) -> None:
    """Raise one UnsupportedEffectError naming every refusal (the effects' declarations for ``engine``, then
    ``more`` from the adapter), before any file is written; nothing to refuse: return."""
    from ..errors import UnsupportedEffectError
    reasons = refusals(case, engine) + list(more)
    if len(reasons) == 1:
        raise UnsupportedEffectError(engine, *reasons[0])
    if reasons:
        raise UnsupportedEffectError(engine, ", ".join(k for k, _ in reasons),
                                     "; ".join(f"{k}: {why}" for k, why in reasons))
