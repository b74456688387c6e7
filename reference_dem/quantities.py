"""The quantities measured on a biaxial run: one registry, read by compare, stiffness, sweep and the report.

A :class:`Quantity` is everything the tools need to know about one number: its ``name`` (a column
of every table), its ``label`` for figures and its ``unit``; how it is ``extract``-ed from a
measured stage (:class:`reference_dem.specimen.Measured`, in memory); how engines are judged on it
(``tolerance``: ``"rel"`` |a - b| / |a| or ``"abs"`` |a - b|, against the ``[compare]`` key ``key``,
whose default is in ``reference_dem.case.COMPARE_DEFAULTS``; ``None``: reported, not compared); the
``floor`` of its relative error in the sweep (|q - q*| / max(|q*|, floor): a strain near zero does
not make a huge relative error); the ``scene`` it needs (``"specimen"``: four walls bounding a
specimen and a compression stage); whether it is stiffness-independent (``rigid``: it has a rigid
limit, so a rigid-contact engine such as pymunk is compared on it); whether ``crossdem compare``
judges it on one packing from the shared start (``single_decisive``; the others are decided by the
ensemble); and which tools read it (``uses``).

To add a quantity: one ``Quantity(...)`` entry below (its extractor reads ``Measured``: ``spec``,
``measures``, ``at_peak``, ``peak_row``); if it is compared, its tolerance key with a default in
``COMPARE_DEFAULTS``. Each tool's list is ``names(use)``, in the registry's order unless ``ORDER``
gives the tool's own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

USES = ("compare", "sweep", "stiffness", "report")
SCENES = {"specimen": "a specimen bounded by four walls ([specimen], default bottom/top, left/right) and the "
                      "stage it is measured over (compression)"}


@dataclass(frozen=True)
class Quantity:
    name: str
    label: str
    unit: str
    extract: Callable[["object"], float]
    tolerance: str | None = None          # "rel", "abs" or None (not compared)
    key: str | None = None                # the [compare] key of the tolerance
    floor: float = 0.0                    # of the relative error |q - q*| / max(|q*|, floor)
    scene: str = "specimen"
    rigid: bool = False                   # stiffness-independent: compared with a rigid-limit engine
    single_decisive: bool = False         # compare: judged on one packing from the shared start
    uses: frozenset = frozenset()

    def __post_init__(self):
        if (self.tolerance is None) != (self.key is None) or self.tolerance not in (None, "rel", "abs"):
            raise ValueError(f"quantity {self.name}: tolerance {self.tolerance!r} with key {self.key!r}")
        if self.scene not in SCENES or not set(self.uses) <= set(USES):
            raise ValueError(f"quantity {self.name}: scene {self.scene!r}, uses {sorted(self.uses)}")

    def difference(self, a: float, b: float) -> float:
        """How far b is from a in the quantity's tolerance kind: |a - b| / |a| (rel) or |a - b| (abs)."""
        if self.tolerance == "rel":
            return abs(a - b) / max(abs(a), self.floor)
        return abs(a - b)

    def limit(self, tol) -> float:
        """The tolerance from a case's ``[compare]`` mapping."""
        return tol[self.key]


def _peak(column: str):
    return lambda m: float(m.spec[column].iloc[m.peak_row])


def _at_peak(column: str):
    return lambda m: float(m.at_peak[column])


def _dilatancy_rate(m) -> float:
    """-d eps_v / d eps1 (positive: dilation), least squares over the last two thirds of the eps1 range."""
    e1, ev = m.spec.eps1.to_numpy(dtype=float), m.spec.eps_v.to_numpy(dtype=float)
    sel = np.isfinite(e1) & np.isfinite(ev) & (e1 >= np.nanmax(e1) / 3.0)
    if sel.sum() < 3:
        return float("nan")
    return float(-np.polyfit(e1[sel], ev[sel], 1)[0])


_C, _SW, _ST, _R = "compare", "sweep", "stiffness", "report"

REGISTRY: dict[str, Quantity] = {q.name: q for q in (
    Quantity("peak_stress_ratio", r"peak $\sigma_1/\sigma_3$", "", _peak("ratio"), "rel", "peak_ratio_rtol",
             floor=0.0, rigid=True, uses=frozenset({_C, _SW, _ST, _R})),
    Quantity("eps1_at_peak", r"$\varepsilon_1$ at peak", "", _peak("eps1"), "abs", "eps1_at_peak_atol",
             floor=0.01, uses=frozenset({_C, _SW, _ST, _R})),
    Quantity("eps_v_at_peak", r"$\varepsilon_v$ at peak", "", _peak("eps_v"), "abs", "eps_v_atol",
             floor=0.01, uses=frozenset({_C, _SW, _ST, _R})),
    Quantity("eps_v_end", r"$\varepsilon_v$ at the end", "", lambda m: float(m.spec.eps_v.iloc[-1]), "abs",
             "eps_v_atol", floor=0.01, uses=frozenset({_C, _SW, _ST, _R})),
    Quantity("void_ratio_start", "void ratio e at the start (C7)", "", lambda m: float(m.spec.void_ratio.iloc[0]),
             uses=frozenset({_R})),
    Quantity("coordination_start", "coordination at the start", "",
             lambda m: float(m.measures.coordination.iloc[0]), "abs", "coordination_atol", single_decisive=True,
             uses=frozenset({_C, _ST, _R})),
    Quantity("fabric_a_start", "fabric anisotropy a at the start", "", lambda m: float(m.measures.a.iloc[0]),
             uses=frozenset({_R})),
    Quantity("fabric_a_peak", "fabric anisotropy a at peak", "", _at_peak("a"), "abs", "fabric_a_atol",
             floor=0.01, rigid=True, uses=frozenset({_C, _SW, _ST, _R})),
    Quantity("fabric_theta_peak_deg", r"fabric direction $\theta_a$ at peak", "deg", _at_peak("theta_a"), "abs",
             "fabric_theta_atol_deg", rigid=True, uses=frozenset({_C, _R})),
    Quantity("a_n_peak", r"normal-force anisotropy $a_n$ at peak", "", _at_peak("a_n"), "abs", "fabric_a_atol",
             uses=frozenset({_C, _R})),
    Quantity("a_t_peak", r"tangential-force anisotropy $a_t$ at peak", "", _at_peak("a_t"), "abs",
             "fabric_a_atol", uses=frozenset({_C, _R})),
    Quantity("sff_max_abs_diff", "max |q/p (SFF) - q/p (Love)|", "",
             lambda m: float(np.nanmax(np.abs(m.measures.q_over_p_sff - m.measures.q_over_p_love))),
             uses=frozenset({_R})),
    Quantity("inertial_number_median", "inertial number I (median over the stage)", "",
             lambda m: float(np.nanmedian(m.spec.inertial_number.to_numpy())), uses=frozenset({_R})),
    Quantity("dilatancy_rate", r"dilatancy rate $-d\varepsilon_v/d\varepsilon_1$", "", _dilatancy_rate, "abs",
             "dilatancy_rate_atol", rigid=True, uses=frozenset({_C, _ST})),
)}

# a tool's own order where it differs from the registry's (its table columns)
ORDER = {"stiffness": ("peak_stress_ratio", "eps1_at_peak", "eps_v_at_peak", "eps_v_end", "dilatancy_rate",
                       "fabric_a_peak", "coordination_start")}
for _use, _names in ORDER.items():
    if {n for n in _names} != {n for n, q in REGISTRY.items() if _use in q.uses}:
        raise ValueError(f"ORDER[{_use!r}] lists other quantities than those whose uses name it")


def get(name: str) -> Quantity:
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"no quantity '{name}'; known: {', '.join(REGISTRY)}") from None


def names(use: str, rigid_limit: bool = False) -> tuple[str, ...]:
    """The quantities a tool reads (``use`` one of USES), in its order; ``rigid_limit``: only the
    stiffness-independent ones (for a rigid-contact engine)."""
    if use not in USES:
        raise ValueError(f"use {use!r}: expected one of {', '.join(USES)}")
    order = ORDER.get(use) or tuple(n for n, q in REGISTRY.items() if use in q.uses)
    return tuple(n for n in order if not rigid_limit or REGISTRY[n].rigid)


COMPARED = names("compare")
SWEPT = names("sweep")


def stiffness_independent() -> tuple[str, ...]:
    """The compared quantities with a rigid limit (what pymunk is compared on)."""
    return names("compare", rigid_limit=True)


def label(name: str) -> str:
    return get(name).label


def floor(name: str) -> float:
    return get(name).floor


def tolerance_keys() -> tuple[str, ...]:
    """The [compare] keys the quantities' tolerances are read from (each once, in registry order)."""
    return tuple(dict.fromkeys(q.key for q in REGISTRY.values() if q.key))


def rel_error(value: float, ref: float, name: str) -> float:
    """|value - ref| / max(|ref|, floor of the quantity); NaN if either is not finite."""
    den = max(abs(ref), floor(name))
    if not (math.isfinite(value) and math.isfinite(ref)):
        return float("nan")
    return abs(value - ref) / den if den > 0 else (0.0 if value == ref else float("inf"))


def measure(run, stage: str | None = "compression"):
    """The run's stage (None: its last) measured in memory: a :class:`reference_dem.specimen.Measured`."""
    from .specimen import measure_stage
    return measure_stage(run, stage)


def values(measured, which=None) -> dict[str, float]:
    """{name: value} of the quantities ``which`` (default COMPARED) of a measured stage."""
    return {n: get(n).extract(measured) for n in (COMPARED if which is None else which)}


def extract(run, which=None, stage: str | None = "compression") -> dict[str, float]:
    """``values(measure(run, stage), which)``."""
    return values(measure(run, stage), which)
