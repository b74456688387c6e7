"""One object per hard case: a ``Check`` subclass holds the case's pass criterion.

A check names its case (``name``: the case file's ``[case] name``), states its ``criterion`` in one
line (shown in the table) and writes ``judge``: given a complete run, it records figures and the
criteria that do not hold on the ``Judge``. ``Check.run`` does the rest, the same for every check:
load the case, run it on the engine, turn a refused, missing, stopped or crashed run into its cell
and a complete one into stable or failed (with a failure for any non-finite value it holds).
A check whose expected outcome is not a stable run (a refusal, a detected blow-up) overrides ``run``.
Defining the subclass registers it in ``CHECKS``.
"""
from __future__ import annotations

from ..context import Context
from ..diagnostics import nonfinite_data
from ..verdict import Attempt, Verdict, parse_failure, short

CHECKS: dict[str, type["Check"]] = {}


class Judge:
    """Collects criteria for one cell."""

    def __init__(self, ctx: Context, expected: str = "stable"):
        self.ctx, self.expected = ctx, expected
        self.figures: dict = {}
        self.failures: list[str] = []
        self.notes: list[str] = []

    def need(self, ok: bool, what: str):
        if not ok:
            self.failures.append(what)
        return ok

    def verdict(self, outcome: str, passed, summary: str, att: Attempt | None = None) -> Verdict:
        return Verdict(self.ctx.case_path.stem, self.ctx.engine, outcome, passed, summary, self.figures,
                       self.expected, att.wall_s if att else 0.0, str(att.run_dir) if att and att.run_dir else None)

    def not_run(self, att: Attempt) -> Verdict | None:
        """The cell for an attempt that did not produce a complete run (None when it did)."""
        if att.status == "complete":
            return None
        if att.status == "missing":
            return self.verdict("missing", None, att.message, att)
        if att.status == "refused":
            return self.verdict("refused", None, short(att.message), att)
        self.figures.update({k: v for k, v in parse_failure(att.message).items() if v is not None})
        self.figures["run_dir_status"] = att.disk_status
        what = "crashed" if att.status == "crashed" else "engine stopped"
        return self.verdict("failed", False, f"{what}: {short(att.message)}", att)

    def finish(self, att: Attempt) -> Verdict:
        """The cell for a complete run: stable if every criterion held."""
        bad = nonfinite_data(att.run)
        if bad:
            self.failures.append("non-finite values in " + ", ".join(bad))
        if self.failures:
            return self.verdict("failed", False, "; ".join(self.failures)
                                + " (written as a 'complete' run: the engine did not detect it)", att)
        return self.verdict("stable", True, "; ".join(self.notes) or "criteria hold", att)


class Check:
    """A hard case's criterion. Subclass, set ``name`` and ``criterion``, write ``judge``."""

    name: str = ""                   # the case's [case] name (= its file's stem)
    criterion: str = ""              # one line, shown in the table
    expected: str = "stable"         # the outcome the criterion expects

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" not in cls.__dict__:           # a shared base of several checks
            return
        if cls.name in CHECKS:
            raise TypeError(f"two checks for case '{cls.name}': {CHECKS[cls.name].__name__} and {cls.__name__}")
        if not cls.criterion:
            raise TypeError(f"check {cls.__name__} ('{cls.name}') states no criterion")
        CHECKS[cls.name] = cls

    def run(self, ctx: Context) -> Verdict:
        """Load, run, judge: the cell of this case on ``ctx.engine``."""
        case = ctx.load()
        att = ctx.attempt(case)
        return self.cell(Judge(ctx, self.expected), case, att)

    def cell(self, j: Judge, case, att: Attempt) -> Verdict:
        """The cell of an attempt: not run (refused, missing, stopped, crashed), or judged."""
        v = j.not_run(att)
        if v is not None:
            return v
        self.judge(j, case, att)
        return j.finish(att)

    def judge(self, j: Judge, case, att: Attempt) -> None:
        """Record figures and failed criteria of a complete run (``att.run``) on ``j``."""
        raise NotImplementedError(f"{type(self).__name__}.judge")
