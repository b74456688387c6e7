"""The suite: the hard-case directory, every case on every engine, one verdict per cell.

``suite_cases(suite_dir, pattern)`` lists the case files of a directory (the command's ``--suite``,
``cases/hard`` by default); ``run_suite(out, cases, engines)`` runs each case on each engine through
its ``Check`` and writes the table; ``run_one`` runs one cell and turns a check that breaks into an
'error' cell. ``exit_status``: 1 only when the reference fails a criterion or a check breaks.
"""
from __future__ import annotations

import sys
import time
import tomllib
import traceback
from pathlib import Path

from ..progress import Batch
from .checks import CHECKS
from .context import Context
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
              jobs: int = 1, max_stage_steps: int | None = None) -> list[Verdict]:
    """Every case on every engine; writes the table; returns the verdicts (case-major order).

    The reference's cells run first, one after the other, in this process (under a memory cap);
    the external engines' cells then run on ``jobs`` threads (each waits on its engine's process).
    ``max_stage_steps`` (quick mode) caps the fixed-duration stages of the external engines' runs."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from adapters import ENGINES
    stream = stream or sys.stderr
    engines = list(engines or ENGINES)
    cases = [Path(c) for c in cases]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cells = [(path, eng) for path in cases for eng in engines]
    total = len(cells)
    batch = Batch(total, stream, quiet=quiet)      # [k/total], elapsed, what is left: on a terminal only
    lock = threading.Lock()
    done: dict[tuple[str, str], Verdict] = {}

    def one(path, eng, live=True):
        item = batch.start(f"{path.stem} on {eng}", live=False)     # the attempts draw their own lines
        t0 = time.perf_counter()
        v = run_one(path, eng, out / "runs" / path.stem / eng, stream=stream, quiet=quiet or not live,
                    max_stage_steps=max_stage_steps)
        v.wall_s = time.perf_counter() - t0
        item.finish()
        with lock:
            done[(path.stem, eng)] = v
            if not quiet:
                stream.write(f"[{len(done)}/{total}] {path.stem} on {eng}: {v.outcome} ({v.mark()}) in "
                             f"{v.wall_s:.1f} s ({batch.timing()}): {short(v.summary, 160)}\n")
                stream.flush()

    for path, eng in cells:
        if eng == "reference":
            one(path, eng)
    rest = [(p_, e_) for p_, e_ in cells if e_ != "reference"]
    if jobs > 1 and len(rest) > 1:
        with ThreadPoolExecutor(max_workers=jobs) as pool:       # no live lines from concurrent runs
            for f in [pool.submit(one, p_, e_, False) for p_, e_ in rest]:
                f.result()
    else:
        for p_, e_ in rest:
            one(p_, e_)
    verdicts = [done[(p_.stem, e_)] for p_, e_ in cells]
    write_table(out, verdicts, engines,
                criteria={c.stem: CHECKS[case_name(c)].criterion if case_name(c) in CHECKS else "?" for c in cases},
                descriptions={c.stem: description(c) for c in cases})
    return verdicts


def run_one(path: Path, engine: str, out_dir: Path, stream=None, quiet: bool = True,
            max_stage_steps: int | None = None) -> Verdict:
    """One case on one engine; a check that breaks is an 'error' cell, never an exception."""
    from adapters import ENGINES
    path = Path(path)
    name = case_name(path)
    check = CHECKS.get(name)
    if check is None:
        return Verdict(path.stem, engine, "error", False, f"no check named '{name}' in crossdem/stability/checks")
    ctx = Context(path, engine, ENGINES[engine](), out_dir, stream=stream, quiet=quiet,
                  max_stage_steps=max_stage_steps)
    try:
        v = check().run(ctx)
    except Exception as e:                                   # noqa: BLE001  (a broken check is a finding)
        tb = traceback.format_exception(e)
        return Verdict(path.stem, engine, "error", False, f"the check broke: {type(e).__name__}: {e} | "
                       + short(" ".join(tb[-3:]), 300))
    if ctx.capped:
        v.figures["quick_capped_steps"] = dict(ctx.capped)
        v.summary += " [quick: " + ", ".join(f"{k} capped at {n} steps" for k, n in ctx.capped.items()) + "]"
    return v


def exit_status(verdicts: list[Verdict]) -> int:
    """1 if the reference failed any criterion (or a check broke), else 0; external findings do not count."""
    for v in verdicts:
        if v.engine == "reference" and v.passed is False:
            return 1
        if v.outcome == "error":
            return 1
    return 0
