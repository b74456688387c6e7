"""The Python API: build a case, run it on any engine, load its results as DataFrames, compare engines.

    from crossdem import case_from_dict, case_from_toml, load_case, with_overrides, run, load_run, compare_engines

Thin wrappers over the loader (``reference_dem.case``), the adapters (``adapters``), the result format
(``reference_dem.results``) and the comparison (``crossdem.compare``), with the checks ``crossdem run``
makes before anything is written (``engine_ready``, which the command line calls too). Errors are
those of ``reference_dem.errors``: ``CaseError`` (bad input), ``UnsupportedEffectError`` (the engine
refuses the case), ``TimeStepError``, ``EngineMissingError`` (all before anything is written),
``EngineFailedError`` (during the run), ``ResultError`` (reading results).
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Mapping

from reference_dem.case import Case, apply_override, case_from_dict, dump_toml, load_case, parse_override
from reference_dem.errors import CaseError
from reference_dem.results import RunResult, load_run

__all__ = ["Case", "RunResult", "case_from_dict", "case_from_toml", "compare_engines", "engine_ready", "load_case",
           "load_run", "run", "run_directories", "with_overrides"]


def _apply(data: dict, overrides) -> dict:
    """``overrides``: {"dotted.key": value} or ["dotted.key=value", ...] (the --set syntax: TOML values)."""
    items = overrides.items() if isinstance(overrides, Mapping) else (parse_override(o) for o in overrides)
    for key, value in items:
        apply_override(data, key, value)
    return data


def case_from_toml(text: str, overrides=(), source: str = "") -> Case:
    """A case from TOML text (the content of a case file), with ``overrides`` applied ({"dotted.key": value} or
    ["dotted.key=value", ...]). ``source``: a path that relative file names (a packing) are read against."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError("case text", text[:40], f"valid TOML ({e})") from None
    return case_from_dict(_apply(data, overrides), source=source)


def with_overrides(case: Case, overrides) -> Case:
    """A new case: ``case``'s tables with ``overrides`` set ({"dotted.key": value} or ["dotted.key=value"]; walls,
    stages and branches addressed by name, as ``--set``), validated again."""
    return case_from_dict(_apply(copy.deepcopy(dict(case.raw)), overrides), source=case.source)


def engine_ready(case: Case, engine: str = "reference", options: Mapping | None = None, force: bool = False):
    """The adapter of ``engine`` once it accepts the case: known engine options, the estimate of output and time
    within its limits (``reference_dem.estimate``; ``force``: run beyond them), the engine's refusals (all named
    in one UnsupportedEffectError), the time-step guard (``force``: run above it), the executable. Nothing
    is written; ``crossdem run`` makes the same checks."""
    from adapters import check_engine_options, get_adapter
    from reference_dem.estimate import check_estimate
    from reference_dem.timestep import check_time_step
    adapter = get_adapter(engine)
    options = check_engine_options(engine, dict(options or {}))
    check_estimate(case, engine, force)         # output and time within the limits (force: run anyway)
    # an adapter whose refusals depend on engine options names them in check_options (LIGGGHTS: protocol)
    adapter.check(case, **{k: options[k] for k in getattr(adapter, "check_options", ()) if k in options})
    check_time_step(case, force)
    adapter.profile(**options).which()
    return adapter


def run_directories(case: Case, out, metas: Mapping) -> dict[str, Path]:
    """{run name: run directory} of a finished ``run`` (a case with branches: one directory per run in ``out``)."""
    out = Path(out)
    return {name: (out / name if case.branches else out) for name in metas}


def run(case: Case, engine: str = "reference", out=None, *, options: Mapping | None = None, force: bool = False,
        progress=None, load: bool = False) -> dict:
    """Run ``case`` on ``engine`` into ``out`` (default ``runs/<case name>``; a case with branches gives
    ``out/prepare`` and ``out/<branch>``). ``options``: the engine options (``crossdem engines`` lists them,
    e.g. {"np": 2} for LIGGGHTS, {"precision": "float128"} for YADE); ``progress``: a
    ``reference_dem.progress.Progress`` (default silent). Returns {run name: meta}, or with ``load`` {run
    name: RunResult} (``series``, ``snapshots``, ``particles``, ``contacts``: pandas DataFrames). ``out`` is
    locked while the run writes (a second writer: ``reference_dem.rundir.RunLockedError``) and replaced whole
    at its end (``adapters.run_into``); a bad ``out`` is a CaseError before anything runs."""
    from adapters import run_into
    from reference_dem.rundir import check_out
    options = dict(options or {})
    adapter = engine_ready(case, engine, options, force)
    out = Path(out) if out is not None else Path("runs") / case.name
    check_out(out, "out")
    metas = run_into(adapter, case, out, force_dt=force, progress=progress, command=["crossdem.api.run", engine],
                     case_text=dump_toml(case.raw), **options)
    if not load:
        return metas
    return {name: load_run(d) for name, d in run_directories(case, out, metas).items()}


def compare_engines(case: Case, engines=("reference", "liggghts"), out=None, *, overrides=(), cases_dir="cases",
            quiet: bool = True, jobs: int | None = 1, scheduler: str | None = None):
    """``crossdem compare`` from Python: run ``case`` (any case; a biaxial one with branches and a [specimen] adds
    the specimen quantities) on each engine (the first is the reference of the pairs; finished runs are
    reused), judge every pair on the case's own runs (``crossdem.compare``) and write the report (report.md,
    report.html, verdicts.csv, verification.csv) to ``out`` (default ``runs/compare/<case name>``). The
    ensemble's packings ([compare] seeds) are read from the case's file (``case.source``) with ``overrides``
    (the --set items that made ``case`` from it). ``cases_dir`` holds the contact-level verification cases.
    ``jobs``: independent runs at once on this machine (default 1: one after the other in this process; None:
    one per core); ``scheduler``: a dask.distributed scheduler's address, or 'local' (``crossdem.executor``).
    Returns (exit status: 0 AGREE, 3 DIFFER, 4 NOT JUDGED, 1 a run failed; the verdicts, a DataFrame)."""
    import pandas as pd
    from .compare import compare as judge
    engines = list(engines)
    for e in engines:
        engine_ready(case, e)
    out = Path(out) if out is not None else Path("runs") / "compare" / case.name
    code, verdicts = judge(case, engines, out, list(overrides), cases_dir=cases_dir, quiet=quiet,
                           log=lambda *_: None, jobs=jobs, scheduler=scheduler)
    return code, pd.DataFrame([v.__dict__ for v in verdicts])
