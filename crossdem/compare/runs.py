"""Running a case on an engine for compare, or reusing a finished run of it; measuring a specimen branch.

Every run goes through ``adapters.run_into`` (lock, staging directory, swap): one at a time in this process
(:func:`run_or_reuse`), or as one batch of independent runs (:class:`Request`, :func:`submit`) through
``crossdem.executor`` (``--jobs N`` here, or the workers of a dask.distributed scheduler). A run directory
is reused only if it holds finished runs of the same case text on the same engine version, made with the
same engine options (``<dir>.options.json`` beside it).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reference_dem import quantities
from reference_dem.fileio import atomic_text, jsonable, read_json

from ..progress import Batch



def options_path(out: Path) -> Path:
    """Where the engine options the runs in ``out`` were made with are kept: beside it (a run directory holds
    only the run's own files)."""
    return out.parent / f"{out.name}.options.json"


def rigid_limit_quantities(engine: str):
    """None for an engine with the case's contact law; for a rigid-contact engine (pymunk: no Kn, Kt, dashpots)
    the quantities it is compared on, those that do not depend on the contact stiffness (the registry's
    ``rigid`` ones)."""
    from adapters import ENGINES
    cls = ENGINES.get(engine)
    return quantities.names("compare", rigid_limit=True) if getattr(cls, "rigid_limit", False) else None


def engine_label(engine: str) -> str:
    return f"{engine} (rigid limit)" if rigid_limit_quantities(engine) is not None else engine


def declared_options(engine: str, wanted: dict) -> dict:
    """The options of ``wanted`` that ``engine``'s adapter declares (``engine_options``); the others are left out
    (an option another helper has not added yet: today's behaviour)."""
    from adapters import get_adapter
    valid = get_adapter(engine).engine_options
    return {k: v for k, v in wanted.items() if k in valid}


# ----------------------------------------------------------------------------- running (or reusing)
def same_run(meta_path: Path, case, engine: str, version: str | None) -> bool:
    """Whether ``meta_path`` is the meta of a complete run of this case (as run) on this engine and version
    (None: any version)."""
    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        return False
    same_case = json.loads(json.dumps(dict(case.raw), default=jsonable)) == meta.get("case")
    return (meta.get("status") == "complete" and same_case and meta.get("engine", {}).get("name") == engine
            and (version is None or meta.get("engine", {}).get("version") == version))


def same_packing(a, b) -> bool:
    """Whether cases ``a`` and ``b`` are the same run: the same case text (so the same generated packing,
    seed included, and the same everything else) and, as a check of the generator, the same discs."""
    from reference_dem.case import dump_toml
    pa, pb = a.particles, b.particles
    return (dump_toml(a.raw) == dump_toml(b.raw) and pa.n == pb.n
            and all(np.array_equal(getattr(pa, c), getattr(pb, c)) for c in ("x", "y", "r", "vx", "vy", "omega")))


def finished_runs(case, engine: str, out: Path, options: dict | None = None) -> bool:
    """Whether ``out`` holds finished runs of this case (as run: ``meta.case``) on this engine and version, made
    with the engine options ``options`` (default none): with branches, the reference's preparation and every
    branch from its saved state."""
    from adapters import get_adapter
    from reference_dem.case import branch_case, read_state
    if (read_json(options_path(out)) if options_path(out).exists() else {}) != json.loads(
            json.dumps(options or {}, default=str)):
        return False
    if engine != "reference":
        version = get_adapter(engine).profile().version()
    else:
        from reference_dem import __version__ as version
    if not case.branches:
        return same_run(out / "meta.json", case, engine, version)
    if not same_run(out / "prepare" / "meta.json", case, "reference", None):
        return False
    state = read_state(out / "initial_state.json")
    return all(same_run(out / b.name / "meta.json",
                        branch_case(case, b, state, state_path=(out / "initial_state.json").resolve()), engine, version)
               for b in case.branches)


def run_case_into(engine: str, case, out: Path, progress=None, **options) -> dict:
    """Run ``case`` on ``engine`` into ``out`` through ``adapters.run_into`` (lock, staging, swap)."""
    from adapters import run_into
    from reference_dem.case import dump_toml
    return run_into(engine, case, out, command=["crossdem", "compare"], case_text=dump_toml(case.raw),
                    progress=progress, **options)


def run_or_reuse(case, engine: str, out: Path, log=print, batch: Batch | None = None, options: dict | None = None
                 ) -> dict:
    """Run a case (with branches) on an engine into ``out`` with the engine ``options``, or reuse a finished run
    of the same case, engine version and options. Returns {run name: run directory}. ``batch`` counts it
    (crossdem.progress)."""
    options = dict(options or {})
    names = ["prepare"] + [b.name for b in case.branches] if case.branches else [case.name]
    dirs = {n: (out / n if case.branches else out) for n in names}
    batch = batch if batch is not None else Batch(0, quiet=True)
    if finished_runs(case, engine, out, options):
        log(f"  {engine}: reusing the finished runs in {out}")
        batch.skip()
        return dirs
    opts = "".join(f", {k}={v}" for k, v in options.items())
    log(f"  {engine}: running {case.name} into {out}{opts}")
    with batch.start(f"{engine} {case.name} ({'/'.join(out.parts[-2:])})") as progress:
        run_case_into(engine, case, out, progress=progress, **options)
    atomic_text(options_path(out), json.dumps(options, default=str, sort_keys=True))
    return dirs


# ----------------------------------------------------------------------------- a batch of runs
@dataclass
class Request:
    """One run a command needs: ``case`` (with its branches) on ``engine`` into the run directory ``out`` with
    the engine ``options``. ``key`` names it in the batch and in a failure ("compare/seed3/yade");
    ``command`` is recorded in its meta."""
    key: str
    case: object
    engine: str
    out: Path
    options: dict = field(default_factory=dict)
    command: tuple = ("crossdem", "compare")

    def dirs(self) -> dict:
        """{run name: run directory} once it has run (a case with branches: ``out/prepare``, ``out/<branch>``)."""
        if self.case.branches:
            return {n: Path(self.out) / n for n in ["prepare"] + [b.name for b in self.case.branches]}
        return {self.case.name: Path(self.out)}


def as_run(case):
    """The case as a task runs it: read back from its text (``Task.case_text``; the same as ``case`` wherever
    ``dump_toml`` reads back equal, which a branch's dotted ``set`` keys did not always)."""
    import tomllib
    from reference_dem.case import case_from_dict, dump_toml
    return case_from_dict(tomllib.loads(dump_toml(case.raw)), source=case.source)


def submit(requests, executor, log=print, batch: Batch | None = None, options_file: bool = True) -> dict:
    """Run ``requests`` as one batch through ``executor`` (``crossdem.executor.make_executor``): each that is
    not already finished (:func:`finished_runs`: same case text, engine version and options) becomes a task,
    and the engine options of each completed one are recorded beside it (``options_file``). A failed or lost
    task does not stop the others. Returns {key: None (complete or reused), or what went wrong: one line that
    starts with the key, the engine and the case (``Task.describe``)}."""
    from reference_dem.case import dump_toml
    from ..executor import Task
    batch = batch if batch is not None else Batch(0, quiet=True)
    status: dict = {r.key: None for r in requests}
    todo = []
    for r in requests:
        if finished_runs(r.case, r.engine, Path(r.out), r.options) or finished_runs(
                as_run(r.case), r.engine, Path(r.out), r.options):
            log(f"  {r.engine}: reusing the finished runs in {r.out}")
            batch.skip()
            continue
        log(f"  {r.engine}: running {r.case.name} into {r.out}" + "".join(f", {k}={v}" for k, v in r.options.items()))
        todo.append(r)
    if not todo:
        return status
    tasks = [Task(key=r.key, engine=r.engine, case_text=dump_toml(r.case.raw), out=str(Path(r.out).absolute()),
                  options=tuple(sorted(r.options.items())), command=tuple(r.command), source=str(r.case.source or ""))
             for r in todo]
    for r, outcome in zip(todo, executor.run(tasks, progress=batch)):
        if outcome.status == "complete":
            if options_file:
                atomic_text(options_path(Path(r.out)), json.dumps(r.options, default=str, sort_keys=True))
        else:
            status[r.key] = (outcome.error or f"{r.key}: {r.engine} on case '{r.case.name}': {outcome.status}"
                             ).splitlines()[0]
            log(f"  {outcome.status}: {status[r.key]}")
    return status


def run_all(requests, log=print, batch: Batch | None = None, jobs: int | None = 1, scheduler: str | None = None,
            options_file: bool = True) -> dict:
    """:func:`submit` through an executor of its own (``jobs=1``: one after the other, in this process)."""
    from ..executor import make_executor
    with make_executor(jobs, scheduler) as executor:
        return submit(requests, executor, log, batch, options_file)


# ----------------------------------------------------------------------------- measuring a specimen branch
def branch_results(run_dir: Path) -> dict:
    """Specimen curves, the six points and the compared quantities of one branch run (its compression stage,
    measured in memory by ``reference_dem.quantities.measure``)."""
    from reference_dem.results import load_run
    m = quantities.measure(load_run(run_dir))
    return {"run": m.run, "spec": m.spec, "points": m.points, "measures": m.measures, "q": quantities.values(m)}


def keep_read_snapshots(run_dir: Path, r: dict) -> dict:
    """Cut an ensemble member's branch run down to the snapshots compare reads of it, once measured (``r``:
    its ``branch_results``): the six points of Figs. 4-5 (the quantities read the stage's first and the
    peak's) and those not labelled periodic (initial, stage ends). Which snapshot is nearest a point cannot be known
    before the run (the peak is the stage's largest stress ratio), so the run writes the case's snapshots
    and the rest are dropped here; every snapshot a point chose is kept, so it stays the nearest and the
    quantities measured again are the same. Rows are kept as written; ``meta.snapshots_kept`` records it,
    and large files (native engine output included) are stored compressed. Returns ``r`` measured again."""
    import gzip
    from reference_dem.errors import ResultError
    from reference_dem.results import COMPRESSED, compress_large, result_path, seal
    meta = read_json(run_dir / "meta.json")
    if "snapshots_kept" in meta:           # a run kept so before: reused as it is
        compress_engine_output(run_dir)
        return r
    snaps = r["run"].snapshots
    keep = set(r["points"].values()) | set(snaps.snapshot[snaps.label != "periodic"])
    for name in ("snapshots.csv",) + COMPRESSED:
        path = result_path(run_dir, name)
        with (gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="")) as f:
            lines = f.readlines()
        kept = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) in keep]
        atomic_text(run_dir / name, "".join(kept))
        if path.name != name:
            path.unlink()
    meta["snapshots_kept"] = {"by": "crossdem compare (ensemble member)", "kept": len(keep), "of": len(snaps)}
    compress_large(run_dir, COMPRESSED)
    problems = seal(run_dir, meta)                  # verified again, and the manifest of the files as kept
    if problems:
        raise ResultError(f"{run_dir}: the run cut to the snapshots compare reads: {problems[0]}")
    compress_engine_output(run_dir)
    return branch_results(run_dir)


ENGINE_OUTPUT_COMPRESS_ABOVE = 2 ** 18     # bytes: native engine files over this are stored as NAME.gz


def compress_engine_output(run_dir: Path) -> None:
    """Store the files of an external engine's native output (``engine/``: dumps, logs, stdout; read only by
    the adapter's reader when the run ends) over ENGINE_OUTPUT_COMPRESS_ABOVE gzip-compressed."""
    from reference_dem.results import compress_large
    if (run_dir / "engine").is_dir():
        compress_large(run_dir / "engine", sorted(p.name for p in (run_dir / "engine").iterdir()),
                       ENGINE_OUTPUT_COMPRESS_ABOVE)
