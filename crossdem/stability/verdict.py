"""What the suite records: one ``Attempt`` per engine run, one ``Verdict`` per cell (case x engine).

A verdict's ``outcome`` is stable / refused / failed / missing / error, its ``passed`` whether the
engine met the case's criterion (None: the engine did not run the case). ``parse_failure`` reads
the step and disc an engine's failure message names; ``short`` makes any message one table line.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Verdict:
    case: str
    engine: str
    outcome: str                     # stable | refused | failed | missing | error
    passed: bool | None              # criterion met; None: the engine did not run the case
    summary: str                     # one line: the reason, or what failed
    figures: dict = field(default_factory=dict)
    expected: str = "stable"
    wall_s: float = 0.0
    run_dir: str | None = None

    def mark(self) -> str:
        return {True: "pass", False: "FAIL", None: "n/a"}[self.passed]


@dataclass
class Attempt:
    """One run of one case on one engine."""
    status: str                      # refused | missing | failed | crashed | complete
    message: str = ""
    error: BaseException | None = None
    run_dir: Path | None = None
    meta: dict | None = None
    run: object = None               # reference_dem.results.RunResult when complete
    wall_s: float = 0.0
    written: bool = False            # a run directory was written

    @property
    def disk_status(self) -> str | None:
        return (self.meta or {}).get("status")


STEP_RE = re.compile(r"at step (\d+)")
DISC_RE = re.compile(r"disc (\d+)")


def parse_failure(msg: str) -> dict:
    """The step and disc an engine's failure message names (None when it names none)."""
    s, d = STEP_RE.search(msg or ""), DISC_RE.search(msg or "")
    return {"step": int(s.group(1)) if s else None, "disc": int(d.group(1)) if d else None}


def short(msg: str, n: int = 300) -> str:
    """A message on one line of at most ``n`` characters, an engine's own 'ERROR' line first."""
    text = str(msg)
    errors = [ln.strip() for ln in text.splitlines() if "ERROR" in ln]
    if errors:                                     # an engine's own error line first (LIGGGHTS: 'ERROR: ...')
        text = errors[0] + " | " + text
    msg = " ".join(text.split())
    return msg if len(msg) <= n else msg[:n - 3] + "..."
