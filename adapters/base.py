"""The adapter contract (after ASE's Template / Profile / facade).

An adapter turns a validated ``Case`` into a finished run directory in the common result
format (``reference_dem.results``). ``supported_effects`` is the set of effect names the
engine represents exactly; ``check`` raises UnsupportedEffectError before any file is written;
``run`` writes, executes and reads (a case with branches gives one run directory per branch). External engines add a template (pure text) and a profile
(the only code that starts a process).
"""
from __future__ import annotations

from reference_dem.errors import UnsupportedEffectError


class Adapter:
    name = "?"
    supported_effects: frozenset[str] = frozenset()

    def check(self, case) -> None:
        for effect in case.effects:
            if effect not in self.supported_effects:
                raise UnsupportedEffectError(self.name, effect, "not in the engine's supported set "
                                             + "{" + ", ".join(sorted(self.supported_effects)) + "}")

    def run(self, case, out_dir, **options) -> dict:
        """Write, execute, read: one run directory per run of the case; returns {run name: meta}."""
        raise NotImplementedError
