"""One check of a comparison, and the case's verdict from its checks.

Verdict of a case: AGREE when every decisive check passes and at least one of them compares two engines;
DIFFER when a decisive check fails; NOT JUDGED when no check comparing two engines is decisive (a case
with nothing that can differ, or a single engine), never AGREE. Exit status of ``crossdem compare``:
0 AGREE, 3 DIFFER, 4 NOT JUDGED (1: a run failed, 2: bad input).
"""
from __future__ import annotations

from dataclasses import dataclass

EXIT_AGREE, EXIT_DISAGREE, EXIT_NOT_JUDGED = 0, 3, 4
EXIT_FAILED = 1                                # a run failed or was lost (the report says which)
EXIT_CODES = {"AGREE": EXIT_AGREE, "DIFFER": EXIT_DISAGREE, "NOT JUDGED": EXIT_NOT_JUDGED}
SINGLE_ENGINE_KINDS = ("energy balance",)      # checks of one engine's own account, not of a pair


@dataclass
class Verdict:
    kind: str              # 'divergence', 'wall', 'energy', 'energy balance', 'event', 'same-start', 'ensemble',
                           # 'run' (a run of the pair failed: not judged)
    branch: str
    quantity: str
    engines: str
    values: str
    difference: float
    tolerance: float
    passed: bool | None    # None: informational (not decisive)
    note: str = ""


def overall(verdicts: list[Verdict]) -> tuple[str, int, int]:
    """(verdict, decisive checks passed, decisive checks) of a case."""
    decisive = [v for v in verdicts if v.passed is not None]
    pairs = [v for v in decisive if v.kind not in SINGLE_ENGINE_KINDS]
    passed = sum(bool(v.passed) for v in decisive)
    if any(not v.passed for v in decisive):
        return "DIFFER", passed, len(decisive)
    if not pairs:
        return "NOT JUDGED", passed, len(decisive)
    return "AGREE", passed, len(decisive)
