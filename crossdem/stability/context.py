"""Running one hard case on one engine: the ``Context`` a check is given.

``Context.load(overrides)`` loads the case (quick mode caps an external engine's fixed-duration
stages); ``Context.attempt(case)`` applies the harness's time-step guard and the adapter's check,
runs the engine and reads the result back, and never raises for what an engine does: refused,
missing, failed and crashed runs come back as an ``Attempt``. In-process reference runs are under a
memory cap (``memory_cap``) so that a runaway allocation fails fast instead of swapping.

The suite runs a cell's first run through the executor (``crossdem.executor``), with the other cells'
runs: a ``Context`` made with ``planning=True`` stops the check at its first attempt that would run and
raises ``Planned`` with that run's ``Task`` (the checks before it, guard, adapter and engine, are made
for real); a ``Context`` given ``ran`` (the tasks and their outcomes by (sub, force)) turns that outcome
into the ``Attempt`` instead of running it again. Every later attempt (a replay, a run with hooks) runs
in this process as before.
"""
from __future__ import annotations

import contextlib
import math
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

from reference_dem.errors import (CaseError, CrossdemError, EngineFailedError, EngineMissingError, ResultError,
                                  TimeStepError, UnsupportedEffectError)
from reference_dem.fileio import read_json

from ..progress import RunLine
from .verdict import Attempt

# In-process reference runs get this much address space beyond what the process already uses, so
# that a runaway allocation (a blown-up packing's cell grid, case 11) fails fast instead of swapping.
MEMORY_CAP_BYTES = 4 << 30


@contextlib.contextmanager
def memory_cap(extra_bytes: int = MEMORY_CAP_BYTES):
    """Cap the address space at (current size + extra) while an engine runs in-process (Linux)."""
    try:
        import resource
        with open("/proc/self/statm") as f:
            vm = int(f.read().split()[0]) * resource.getpagesize()
        old = resource.getrlimit(resource.RLIMIT_AS)
        new = vm + extra_bytes
        if old[0] != resource.RLIM_INFINITY and old[0] < new:
            new = old[0]
        resource.setrlimit(resource.RLIMIT_AS, (new, old[1]))
    except (ImportError, OSError, ValueError):
        yield
        return
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, old)


class StepProgress(RunLine):
    """The progress line of one attempt (``crossdem.progress.RunLine``, labelled and indented: on a
    terminal only, at most once a second); ``hooks`` are called with the engine after each chunk (a
    check uses one to inject a NaN into a running reference case)."""

    def __init__(self, label: str, stream, every: float = 1.0, quiet: bool = False):
        super().__init__(stream, quiet=quiet, every=every, prefix=f"    {label} ")
        self.label = label
        self.hooks: list[Callable] = []

    def step(self, sim, stage, done, total):
        for h in self.hooks:
            h(sim)
        super().step(sim, stage, done, total)


class Planned(Exception):
    """Raised by a planning ``Context`` at a check's first attempt that would run: ``task`` is that run (None:
    it cannot be a task, e.g. it has hooks: the cell runs in this process)."""

    def __init__(self, task):
        super().__init__(task.key if task is not None else "in-process")
        self.task = task


# how a task's outcome reads as an attempt: the run's own exception classes that mean 'failed' (the rest crashed)
FAILED_TYPES = frozenset({"CrossdemError", "EngineFailedError", "ResultError", "CaseError", "TimeStepError",
                          "UnsupportedEffectError", "RunLockedError", "EngineMissingError"})


class Context:
    """What a check needs: the case file, the engine, a place for its runs."""

    def __init__(self, case_path: Path, engine: str, adapter, out_dir: Path, stream=None, quiet: bool = True,
                 max_stage_steps: int | None = None, planning: bool = False, ran: dict | None = None):
        self.case_path, self.engine, self.adapter = Path(case_path), engine, adapter
        self.out_dir = Path(out_dir)
        self.stream = stream or sys.stderr
        self.quiet = quiet
        # quick mode (external engines only): fixed-duration stages (no 'until') capped at this many steps
        self.max_stage_steps = None if engine == "reference" else max_stage_steps
        self.capped: dict[str, int] = {}
        self.planning = planning
        self.ran = dict(ran or {})         # (sub, force) -> (task, outcome): runs made by the executor
        self.ran_s = 0.0                   # their own wall times (meta.json), part of the cell's time
        self.task_problems: list[str] = [] # outcome statuses that are the executor's (lost, refused by a worker)

    def task(self, case, sub: str = "run", force: bool = False):
        """The run of ``attempt(case, sub, force)`` as an executor task (``crossdem.executor.Task``)."""
        from reference_dem.case import dump_toml
        from ..executor import Task
        return Task(key=f"stability/{self.case_path.stem}/{self.engine}/{sub}", engine=self.engine,
                    case_text=dump_toml(case.raw), out=str((self.out_dir / sub).resolve()),
                    options=(("force_dt", bool(force)),), command=("crossdem", "stability", str(self.case_path)),
                    source=str(case.source or self.case_path))

    @property
    def is_reference(self) -> bool:
        return self.engine == "reference"

    def load(self, overrides=()):
        from reference_dem.case import load_case
        case = load_case(self.case_path, list(overrides))
        if not self.max_stage_steps:
            return case
        extra = []
        for st in case.stages:
            n = int(math.ceil(st.duration / case.dt - 1e-9))
            if not st.until and n > self.max_stage_steps:
                extra.append(f"stages.{st.name}.duration={self.max_stage_steps * case.dt!r}")
                self.capped[st.name] = self.max_stage_steps
        return load_case(self.case_path, list(overrides) + extra) if extra else case

    def attempt(self, case, sub: str = "run", force: bool = False, hooks=()) -> Attempt:
        """Guard, adapter check, run; never raises for what an engine does."""
        from adapters import run_into
        from reference_dem.case import dump_toml
        from reference_dem.results import load_run
        from reference_dem.timestep import check_time_step
        run_dir = self.out_dir / sub
        t0 = time.perf_counter()
        try:
            self.adapter.check(case)
            check_time_step(case, force)
        except (UnsupportedEffectError, TimeStepError, CaseError) as e:
            return Attempt("refused", str(e), e, wall_s=time.perf_counter() - t0,
                           written=run_dir.exists())
        profile = getattr(self.adapter, "profile", None)
        if profile is not None:
            try:
                profile().which()
            except EngineMissingError as e:
                return Attempt("missing", str(e), e)
        if self.planning:
            raise Planned(None if hooks else self.task(case, sub, force))
        done = None if hooks else self.ran.pop((sub, bool(force)), None)
        if done is not None and done[0].case_text == dump_toml(case.raw):
            return self.attempt_of(done[1], run_dir, t0)
        progress = StepProgress(f"{case.name} on {self.engine}", self.stream, quiet=self.quiet)
        progress.hooks.extend(hooks)
        status, msg, err = "complete", "", None
        cap = memory_cap() if self.is_reference else contextlib.nullcontext()
        try:
            with cap:
                run_into(self.adapter, case, run_dir, force_dt=force, progress=progress,
                         command=["crossdem", "stability", str(self.case_path)], case_text=dump_toml(case.raw))
        except (EngineFailedError, ResultError) as e:
            status, msg, err = "failed", str(e), e
        except CrossdemError as e:
            status, msg, err = "failed", str(e), e
        except (MemoryError, Exception) as e:       # an engine crash: recorded, never raised
            status, msg, err = "crashed", f"{type(e).__name__}: {e}", e
            msg += " | " + " / ".join(traceback.format_exception(e)[-3:-1]).replace("\n", " ")[:400]
            _release(e)
        progress.close()                            # a line left open by a run that stopped mid-stage
        att = Attempt(status, msg, err, run_dir, wall_s=time.perf_counter() - t0, written=run_dir.exists())
        meta_path = run_dir / "meta.json"
        if meta_path.exists():
            att.meta = read_json(meta_path)
        if status == "complete":
            try:
                att.run = load_run(run_dir)
            except ResultError as e:
                att.status, att.message, att.error = "failed", f"result refused: {e}", e
        return att


    def attempt_of(self, outcome, run_dir: Path, t0: float) -> Attempt:
        """The ``Attempt`` of a run the executor made (``crossdem.executor.Outcome``), as ``attempt`` would have
        made it here: complete (read back), failed (the run's own error), crashed; a lost task or one a worker
        refused is recorded in ``task_problems``. Its wall time is the run's own (meta.json), plus reading it."""
        from reference_dem.results import load_run
        meta = read_json(run_dir / "meta.json") if (run_dir / "meta.json").exists() else None
        detail = getattr(outcome, "detail", None) or task_error(outcome)
        kind = getattr(outcome, "exc_type", None) or crash_kind(meta, detail)
        if outcome.status == "complete":
            status, msg = "complete", ""
        elif outcome.status == "refused" and (kind == "EngineMissingError" or "not found on PATH" in detail):
            status, msg = "missing", str(detail)    # (installed here: checked before the batch) a worker lacks it
            self.task_problems.append("refused")
        elif outcome.status in ("failed", "refused") and (kind is None or kind in FAILED_TYPES):
            status, msg = "failed", str(detail)     # (a refusal inside run_into: a failed run, as in this process)
        elif outcome.status in ("failed", "refused"):
            status, msg = "crashed", f"{kind}: {detail}"
        else:                                       # lost, interrupted: the executor's
            status, msg = "crashed", f"{outcome.status}: {outcome.error or detail}"
            self.task_problems.append(outcome.status)
        att = Attempt(status, msg, None, run_dir, written=run_dir.exists())
        att.meta = meta
        if status == "complete":
            try:
                att.run = load_run(run_dir)
            except ResultError as e:
                att.status, att.message, att.error = "failed", f"result refused: {e}", e
        own = float((att.meta or {}).get("wall_time_s") or getattr(outcome, "wall_s", None) or 0.0)
        self.ran_s += own
        att.wall_s = own + time.perf_counter() - t0
        return att


def task_error(outcome) -> str:
    """A task's error as the run said it (``crossdem.executor`` puts the task, engine and case in front)."""
    text = str(outcome.error or outcome.status)
    head = outcome.task.describe() + ": "
    return text[len(head):] if text.startswith(head) else text


def crash_kind(meta: dict | None, detail: str) -> str | None:
    """The exception class of a run that crashed (not a CrossdemError: its meta.json error reads 'Name: ...',
    ``reference_dem.rundir.reason_of``), else None."""
    import re
    import reference_dem.errors as errors
    said = str((meta or {}).get("error") or "")
    m = re.match(r"([A-Za-z_]\w*(?:Error|Exception|Exit)): ", said)
    if m is None or not str(detail).startswith(said[m.end():][:60]):
        return None
    known = getattr(errors, m.group(1), None)
    return None if isinstance(known, type) and issubclass(known, errors.CrossdemError) else m.group(1)


def _release(e: BaseException) -> None:
    """Drop the frames of a crashed engine run (they hold its open result files: run_case closes them only
    on EngineFailedError) and let them be finalised here, their ResourceWarnings silenced."""
    import gc
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResourceWarning)
        e.__traceback__ = None                 # the frames go here (reference counting) ...
        gc.collect()                           # ... or here (cycles)
