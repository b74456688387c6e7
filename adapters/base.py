"""The adapter contract (after ASE's Template / Profile / facade).

An adapter turns a validated ``Case`` into a finished run directory in the common result
format (``reference_dem.results``). ``supported_effects`` is the set of effect names the
engine represents exactly; ``refusals`` lists every reason the engine cannot run a case, ``check``
raises them in one UnsupportedEffectError before any file is written; the class attributes
``wall_geometry``, ``engine_options``, ``precisions``, ``mpi`` declare the rest of what
``crossdem engines`` shows (``adapters.capabilities``);
``run`` writes, executes and reads (a case with branches gives one run directory per branch). External engines add a template (pure text) and a profile
(the only code that starts a process).
"""
from __future__ import annotations

from reference_dem.errors import UnsupportedEffectError


class Adapter:
    name = "?"
    supported_effects: frozenset[str] = frozenset()
    # What the engine offers beyond effects, declared once per adapter (``crossdem engines`` reads these; the
    # effects' own declarations are in reference_dem/effects/*.py, SPEC.engines, the stage options'
    # in ``unsupported_stage_options``):
    model = False                       # True: the engine is the model itself (every effect, option, value)
    wall_geometry = ("infinite lines of any orientation (a point and a unit normal) and finite segments (two end "
                     "points), fixed, moving, servo-controlled or rotating")
    engine_options: dict[str, str] = {}    # --engine-opt NAME -> what it sets (its values)
    precisions: dict[str, str | None] = {"double": None}   # precision -> its executable (None: the engine's own)
    mpi: tuple[str, str] | None = None  # (the engine option that sets the ranks, the launcher executable)

    def refusals(self, case) -> list[tuple[str, str]]:
        """Every (what, why) for which the engine cannot run the case, in order; empty: it accepts the case."""
        return [(effect, "not in the engine's supported set {" + ", ".join(sorted(self.supported_effects)) + "}")
                for effect in case.effects if effect not in self.supported_effects]

    def check(self, case) -> None:
        """Raise UnsupportedEffectError before anything is written (ExternalAdapter.check names every reason)."""
        reasons = self.refusals(case)
        if reasons:
            raise UnsupportedEffectError(self.name, ", ".join(w for w, _ in reasons),
                                         "; ".join(f"{w}: {why}" for w, why in reasons))

    def run(self, case, out_dir, **options) -> dict:
        """Write, execute, read: one run directory per run of the case; returns {run name: meta}."""
        raise NotImplementedError
