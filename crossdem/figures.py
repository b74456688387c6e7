"""Figures: matplotlib without a display, and saving that never leaves half a PNG.

``pyplot()`` imports matplotlib with the Agg backend; ``save_figure(fig, path, dpi)`` writes beside
the target (``name.tmp<pid>.png``) and renames, then closes the figure. ``on_two_cores(jobs)`` runs jobs
that each write their own files (the report's figures, ``crossdem.paraview``'s halves of a run's
snapshots) on two cores (a forked child runs every second one) where there are two and
``CROSSDEM_THREADS`` does not say 1 (the executor's workers set it): a file's bytes do not depend on the
process writing it. Import what the jobs use before (a child imports nothing the parent could share).
"""
from __future__ import annotations

import os
import traceback
from pathlib import Path

THREADS_ENV = "CROSSDEM_THREADS"      # as crossdem.executor's: 1 means one core for this process


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


COLORS = {"reference": "k", "yade": "tab:red", "liggghts": "tab:blue", "pymunk": "tab:green"}


def save_figure(fig, path, dpi: int = 100) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")   # savefig reads the suffix
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        pyplot().close(fig)
        if tmp.exists():
            tmp.unlink()
    return path


def _cores() -> int:
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        return min(n, int(os.environ.get(THREADS_ENV) or n))
    except ValueError:
        return n


def on_two_cores(jobs) -> None:
    """Call every zero-argument callable of ``jobs`` (each writes its own files). With two cores or more
    (``_cores``) and more than one job, jobs 1, 3, 5, ... run in a forked child process while this one runs
    0, 2, 4, ...; a job that fails in the child raises RuntimeError here with the child's traceback, after
    this process's own jobs (an error of those is raised first, once the child has ended)."""
    jobs = list(jobs)
    if len(jobs) < 2 or not hasattr(os, "fork") or _cores() < 2:
        for job in jobs:
            job()
        return
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                          # the child: its jobs, then out without the parent's exit handlers
        os.close(r)
        code = 0
        try:
            for job in jobs[1::2]:
                job()
        except BaseException:             # noqa: BLE001 - everything goes back to the parent
            code = 1
            try:
                os.write(w, traceback.format_exc().encode())
            except BaseException:         # noqa: BLE001
                pass
        finally:
            os._exit(code)
    os.close(w)
    try:
        for job in jobs[0::2]:
            job()
    finally:
        with os.fdopen(r, "rb") as pipe:
            err = pipe.read().decode(errors="replace")
        _, status = os.waitpid(pid, 0)
    if status != 0:
        raise RuntimeError(f"a job run in a child process failed (wait status {status}):\n{err}")
