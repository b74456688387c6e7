"""The suite: the hard-case directory, every case on every engine, one verdict per cell.

``suite_cases(suite_dir, pattern)`` lists the case files of a directory (the command's ``--suite``,
``cases/hard`` by default); ``run_suite(out, cases, engines)`` runs each case on each engine through
its ``Check`` and writes the table: each cell's first run through the executor with the others' (``plan_one``,
``run_cells``), then the cell judged here (``run_one``, which turns a check that breaks into an 'error' cell).
``exit_status``: 1 only when the reference fails a criterion, a check breaks or a run was lost.
"""
from __future__ import annotations

import sys
import time
import tomllib
import traceback
from pathlib import Path

from ..progress import Batch
from .checks import CHECKS
from .context import Context, Planned, memory_cap
from .table import write_table
from .verdict import Verdict, short


def suite_cases(suite_dir: Path, pattern: str | None = None) -> list[Path]:
    """The case files of ``suite_dir``, sorted; ``pattern``: comma-separated parts of their names."""
    files = sorted(Path(suite_dir).glob("*.toml"))
    if pattern:
        keys = [p.strip() for p in pattern.split(",") if p.strip()]
        files = [f for f in files if any(k in f.stem for k in keys)]
    return files


def case_name(path: Path) -> str:
    """The file's ``[case] name`` (its stem when it has none): the name of its check."""
    try:
        return tomllib.loads(Path(path).read_text())["case"]["name"]
    except (OSError, KeyError, ValueError):
        return Path(path).stem


def description(path: Path) -> str:
    try:
        return tomllib.loads(Path(path).read_text())["case"].get("description", "")
    except (OSError, KeyError, ValueError):
        return ""


def run_suite(out: Path, cases: list[Path], engines: list[str] | None = None, stream=None, quiet: bool = False,
              jobs: int | None = 1, max_stage_steps: int | None = None, scheduler: str | None = None) -> list[Verdict]:
    """Every case on every engine; writes the table; returns the verdicts (case-major order).

    Three passes: each cell's check is followed up to its first run (``plan_one``: what it refuses or misses
    is settled there, nothing written); those runs go to the executor (``crossdem.executor``: ``jobs`` at
    once on this machine, or the workers of ``scheduler``; with one job in this process, the reference's runs
    first under a memory cap, then the external engines'); then each cell is judged here, its first run read
    back, any further run (replays, runs with hooks) made here as before. ``max_stage_steps`` (quick mode) caps
    the fixed-duration stages of the external engines' runs. A cell's time is its own runs' (meta.json) plus
    its judging, not the batch's."""
    from adapters import ENGINES
    from ..executor import make_executor
    stream = stream or sys.stderr
    engines = list(engines or ENGINES)
    cases = [Path(c) for c in cases]
    out = Path(out)
    with make_executor(jobs, scheduler) as ex:      # (a bad --scheduler: refused before anything is written)
        out.mkdir(parents=True, exist_ok=True)
        return suite_with(ex, out, cases, engines, stream, quiet, max_stage_steps,
                          here=(jobs or 1) <= 1 and not scheduler, how=measured(jobs, scheduler))


def suite_with(ex, out: Path, cases: list[Path], engines: list[str], stream, quiet: bool, max_stage_steps,
               here: bool, how: str = "") -> list[Verdict]:
    """``run_suite`` on the executor ``ex`` (``here``: it runs in this process, one run at a time)."""
    cells = [(path, eng) for path in cases for eng in engines]
    order = [c for c in cells if c[1] == "reference"] + [c for c in cells if c[1] != "reference"]
    total = len(cells)
    batch = Batch(total, stream, quiet=quiet)      # [k/total], elapsed, what is left: on a terminal only
    tasks = {}
    for path, eng in order:
        task = plan_one(path, eng, out / "runs" / path.stem / eng, max_stage_steps=max_stage_steps)
        if task is not None:
            tasks[(path.stem, eng)] = task
    ran = run_cells(tasks, ex, here, stream=stream, quiet=quiet)
    done: dict[tuple[str, str], Verdict] = {}
    for path, eng in order:
        item = batch.start(f"{path.stem} on {eng}", live=False)     # the attempts draw their own lines
        v = run_one(path, eng, out / "runs" / path.stem / eng, stream=stream, quiet=quiet,
                    max_stage_steps=max_stage_steps, ran=ran.get((path.stem, eng)))
        item.finish()
        done[(path.stem, eng)] = v
        if not quiet:
            stream.write(f"[{len(done)}/{total}] {path.stem} on {eng}: {v.outcome} ({v.mark()}) in "
                         f"{v.wall_s:.1f} s ({batch.timing()}): {short(v.summary, 160)}\n")
            stream.flush()
    verdicts = [done[(p_.stem, e_)] for p_, e_ in cells]
    write_table(out, verdicts, engines,
                criteria={c.stem: CHECKS[case_name(c)].criterion if case_name(c) in CHECKS else "?" for c in cases},
                descriptions={c.stem: description(c) for c in cases},
                measured=how if tasks else None)
    return verdicts


def measured(jobs: int | None, scheduler: str | None) -> str:
    """How the cells' times were measured, for the table's text."""
    import os
    if scheduler == "local":
        return (f"on the {jobs} workers of a dask LocalCluster on {os.cpu_count()} cores: each cell's time is its own "
                "runs' (their meta.json) plus its judging, not the batch's; runs sharing the cores slow each other")
    if scheduler:
        return (f"each run's own time (its meta.json) on a worker of the dask scheduler {scheduler}, plus the cell's "
                "judging here")
    if (jobs or 1) <= 1:
        return ""                                      # one run at a time, as always: nothing to say
    return (f"with up to {jobs} runs at once on {os.cpu_count()} cores (--jobs {jobs}): each cell's time is its own "
            "runs' (their meta.json) plus its judging, not the batch's; runs sharing the cores slow each other")


def plan_one(path: Path, engine: str, out_dir: Path, max_stage_steps: int | None = None):
    """The first run the cell's check makes, as an executor task (None: it makes none, or only in this process:
    it refuses, the engine is missing, the run has hooks, the check breaks, which ``run_one`` then reports)."""
    from adapters import ENGINES
    check = CHECKS.get(case_name(path))
    if check is None:
        return None
    ctx = Context(path, engine, ENGINES[engine](), out_dir, quiet=True, max_stage_steps=max_stage_steps,
                  planning=True)
    try:
        check().run(ctx)
    except Planned as p:
        return p.task
    except Exception:                                        # noqa: BLE001  (run_one reports a broken check)
        return None
    return None


def run_cells(tasks: dict, ex, here: bool, stream=None, quiet: bool = False) -> dict:
    """The cells' first runs through the executor ``ex``: {cell: {(sub, force): (task, outcome)}}. ``here``
    (one job, in this process): the reference's runs first (under ``memory_cap``), then the external ones'."""
    import contextlib
    if not tasks:
        return {}
    stream = stream or sys.stderr
    keys = list(tasks)
    groups = ([[k for k in keys if k[1] == "reference"], [k for k in keys if k[1] != "reference"]] if here
              else [keys])
    ran: dict = {}
    if not quiet:
        stream.write(f"stability: the cells' {len(keys)} first run(s) {ex.where}\n")
        stream.flush()
    for group in groups:
        if not group:
            continue
        cap = memory_cap() if here and group[0][1] == "reference" else contextlib.nullcontext()
        with cap:
            outcomes = ex.run([tasks[k] for k in group], progress=Batch(len(group), stream, quiet=quiet))
        for k, o in zip(group, outcomes):
            force = dict(tasks[k].options).get("force_dt", False)
            ran[k] = {(Path(tasks[k].out).name, bool(force)): (tasks[k], o)}
    return ran


def run_one(path: Path, engine: str, out_dir: Path, stream=None, quiet: bool = True,
            max_stage_steps: int | None = None, ran: dict | None = None) -> Verdict:
    """One case on one engine; a check that breaks is an 'error' cell, never an exception. ``ran``: runs the
    executor already made for this cell ({(sub, force): (task, outcome)}), read back instead of run again.
    The verdict's ``wall_s`` is the cell's own time: its runs' (meta.json) and its judging."""
    from adapters import ENGINES
    path = Path(path)
    name = case_name(path)
    check = CHECKS.get(name)
    if check is None:
        return Verdict(path.stem, engine, "error", False, f"no check named '{name}' in crossdem/stability/checks")
    t0 = time.perf_counter()
    ctx = Context(path, engine, ENGINES[engine](), out_dir, stream=stream, quiet=quiet,
                  max_stage_steps=max_stage_steps, ran=ran)
    try:
        v = check().run(ctx)
    except Exception as e:                                   # noqa: BLE001  (a broken check is a finding)
        tb = traceback.format_exception(e)
        v = Verdict(path.stem, engine, "error", False, f"the check broke: {type(e).__name__}: {e} | "
                    + short(" ".join(tb[-3:]), 300))
    if ctx.capped:
        v.figures["quick_capped_steps"] = dict(ctx.capped)
        v.summary += " [quick: " + ", ".join(f"{k} capped at {n} steps" for k, n in ctx.capped.items()) + "]"
    if ctx.task_problems:
        v.figures["task_status"] = ",".join(ctx.task_problems)
    v.wall_s = time.perf_counter() - t0 + ctx.ran_s
    return v


def exit_status(verdicts: list[Verdict]) -> int:
    """1 if the reference failed any criterion, a check broke or a run was lost (a worker died, or refused it),
    else 0; external findings do not count."""
    for v in verdicts:
        if v.figures.get("task_status"):
            return 1
        if v.engine == "reference" and v.passed is False:
            return 1
        if v.outcome == "error":
            return 1
    return 0
