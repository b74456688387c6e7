"""The sweep's axes, one ``Axis`` subclass each; ``ALL`` is the registry, in the order of the plan, the
figures and the report.

To add an axis: one module here with its class (see ``base.Axis`` for what it may say), and its instance
in ``ALL``. No code outside this package branches on an axis: the plan, the analysis, the report and the
command line read the registry through ``ALL``, ``names()``, ``get(name)`` and ``options()``.
"""
from __future__ import annotations

from .base import Axis, number_label
from .count import Count, parse_counts, scale_raw
from .dt import Dt, parse_dt_values
from .form import Form, continuous_raw
from .precision import Precision
from .rate import Rate

ALL: tuple[Axis, ...] = (Dt(), Rate(), Count(), Form(), Precision())


def names() -> tuple[str, ...]:
    """The registered axes' names (``--axes``), in order."""
    return tuple(a.name for a in ALL)


def get(name: str) -> Axis:
    for a in ALL:
        if a.name == name:
            return a
    raise KeyError(f"no sweep axis '{name}'; known: {', '.join(names())}")


def options() -> dict:
    """Every axis's ``make_plan`` keywords with their defaults."""
    return {k: v for a in ALL for k, v in a.options.items()}


__all__ = ["ALL", "Axis", "Count", "Dt", "Form", "Precision", "Rate", "continuous_raw", "get", "names",
           "number_label", "options", "parse_counts", "parse_dt_values", "scale_raw"]
