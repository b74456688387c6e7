"""Engines behind one contract: a case in, a run directory in the common result format out.

``ENGINES`` maps an engine name to its adapter class. Each adapter declares the effects it can
represent; ``check(case)`` refuses the others before anything is written.
"""
from .base import Adapter
from .reference import ReferenceAdapter
from .rigid import PymunkAdapter
from .liggghts import LiggghtsAdapter
from .yade import YadeAdapter

ENGINES: dict[str, type[Adapter]] = {"reference": ReferenceAdapter, "yade": YadeAdapter,
                                     "liggghts": LiggghtsAdapter, "pymunk": PymunkAdapter}


def get_adapter(name: str) -> Adapter:
    if name not in ENGINES:
        from reference_dem.errors import CaseError
        raise CaseError("--engine", name, "one of " + ", ".join(sorted(ENGINES)))
    return ENGINES[name]()
