"""Running a plan, resumably, through the executor (``crossdem.executor``): two batches of independent runs,
the preparations the unfinished points need, then those points.

Every point is its own run directory under ``OUT/points/<axis>/<engine>/<label>``; its result ``point.json``
is measured from the finished run and written into it before the run directory takes its place (the task's
``then``, on whichever worker ran it), so a point counts as finished only if ``point.json`` matches the
current plan and the run's ``meta.json`` says 'complete'. Anything else (a run 'running', 'interrupted' or
'failed', a missing or stale result) is run again; a completed run whose result was not yet written is read,
not rerun. A preparation (``OUT/prepare/<packing>``) is reused on the same terms. A point's wall time is its
own run's (``meta.json``), whatever else ran beside it; ``point.json`` records how many ran at once (``jobs``).
"""
from __future__ import annotations

import functools
import json
import os
import shutil
from pathlib import Path

import numpy as np

from reference_dem import quantities as Q
from reference_dem.case import branch_case, case_from_dict, dump_toml, read_state
from reference_dem.errors import CrossdemError, TimeStepError, UnsupportedEffectError
from reference_dem.fileio import atomic_json, read_json, temp_path
from reference_dem.progress import Progress
from reference_dem.timestep import critical_step

from ..progress import Batch

from .analysis import lateral_force_error, measure_point
from .plan import FORMAT, Plan, Point, Prep, apply_overrides, canon, sha

INDENT = 1                      # the JSON indent of spec.json, point.json, sweep.json


def status(run_dir: Path) -> str | None:
    """The run's status in its ``meta.json`` (None: no readable meta)."""
    meta = read_json(run_dir / "meta.json")
    return meta.get("status") if isinstance(meta, dict) else None


def run_time(meta: dict) -> float:
    """The wall time a run costs: for the reference, the sum of its stages' wall times (stepping and output;
    ``meta.json`` wall_time_s adds the set-up and, the first time a kernel is met, its numba compilation,
    several seconds that a second run does not pay); for an external engine wall_time_s, the whole process
    with its start-up."""
    st = meta.get("stages")
    if (meta.get("engine") or {}).get("name") == "reference" and st:
        return float(sum(x.get("wall_time_s", 0.0) for x in st))
    return float(meta.get("wall_time_s", float("nan")))


def load_average() -> float:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:                     # pragma: no cover
        return float("nan")


# ----------------------------------------------------------------------------- tasks
STATE = "initial_state.json"     # a preparation's saved state; a point's task carries it beside its case


def ship_packing(raw: dict, base_dir: Path, name: str | None = None) -> tuple[dict, tuple]:
    """A case's tables as a task runs them: a ``[particles] packing`` file goes with the task (its bytes), the
    case naming it by its bare name (``name``: another bare name); returns (tables, files)."""
    part = raw.get("particles", {})
    if "packing" not in part:
        return raw, ()
    src = Path(part["packing"])
    src = src if src.is_absolute() else base_dir / src
    bare = name or src.name
    return dict(raw, particles=dict(part, packing=bare)), ((bare, src.read_bytes()),)


def make_task(key: str, engine: str, raw: dict, out: Path, source: str, options: dict | None = None,
              files: tuple = (), then=None):
    """One run of the sweep as an executor task (``crossdem.executor.Task``); ``source``: the case file (what
    meta.case_file records, when no file goes with the task)."""
    from ..executor import Task
    return Task(key=key, engine=engine, case_text=dump_toml(raw), out=str(Path(out).resolve()),
                options=tuple(sorted((options or {}).items())), files=tuple(files),
                command=("crossdem", "sweep"), then=then, source=source)


def run_tasks(tasks: list, executor=None, progress=None) -> list:
    """The tasks' outcomes, in task order, through ``executor`` (``crossdem.executor``; None: one made here, in
    this process). ``progress``: a ``crossdem.progress.Batch``-like (``start(key, live)`` -> an item with
    ``finish()``)."""
    if not tasks:
        return []
    if executor is None:
        from ..executor import make_executor
        with make_executor(1) as ex:
            return ex.run(tasks, progress=progress)
    return executor.run(tasks, progress=progress)


def outcome_error(outcome) -> str:
    """What went wrong with a task, on one line, as a run in this process said it: the executor's error without
    the task's name in front (a lost worker, a time limit: the executor's own words)."""
    text = str(outcome.error or outcome.status)
    head = outcome.task.describe() + ": "
    return (text[len(head):] if text.startswith(head) else text).splitlines()[0][:300]


# ----------------------------------------------------------------------------- preparations
def prep_done(d: Path, spec: dict) -> bool:
    return (status(d / "run") == "complete" and (d / STATE).exists()
            and read_json(d / "spec.json") == json.loads(canon(spec)))


def prep_task(plan: Plan, pr: Prep, out: Path, log=print):
    """The task of one packing's main stages on the reference (its branches are the points'), or None when it
    is done. Writes the preparation's spec.json (a finished run of another spec is never reused)."""
    d = out / "prepare" / pr.key
    spec = pr.spec()
    if prep_done(d, spec):
        return None
    (d / STATE).unlink(missing_ok=True)
    atomic_json(d / "spec.json", spec, indent=INDENT)
    src = Path(plan.case_path).resolve()
    case = case_from_dict(pr.raw, source=str(src))
    log(f"  prepare {pr.key}: {case.particles.n} discs, main stages by the reference engine")
    raw = {k: v for k, v in pr.raw.items() if k != "branches"}          # the main stages only
    raw, files = ship_packing(raw, src.parent)
    return make_task(f"sweep/prepare/{pr.key}", "reference", raw, d / "run", str(src), files=files)


def finish_prep(pr: Prep, out: Path) -> Path:
    """The saved initial state of a finished preparation, beside its run; returns its path."""
    d = out / "prepare" / pr.key
    saved = [st["name"] for st in pr.raw["stages"] if st.get("save_state")][-1]
    tmp = temp_path(d / STATE)
    shutil.copyfile(d / "run" / f"state_{saved}.json", tmp)
    os.replace(tmp, d / STATE)
    return d / STATE


def run_prep(plan: Plan, pr: Prep, out: Path, log=print, executor=None) -> Path:
    """The main stages of one packing, by the reference engine (reused when done); returns the saved initial
    state's path. CrossdemError when the run failed."""
    task = prep_task(plan, pr, out, log)
    if task is not None:
        (o,) = run_tasks([task], executor)
        if o.status != "complete":
            raise CrossdemError(outcome_error(o))
        return finish_prep(pr, out)
    return out / "prepare" / pr.key / STATE


# ----------------------------------------------------------------------------- points
def point_case(plan: Plan, p: Point, out: Path):
    """The case a point runs: the branch case from its packing's saved state with the point's overrides, or
    (a whole-protocol point) its own tables with the overrides."""
    src = str(Path(plan.case_path).resolve())
    if p.base is not None:
        return case_from_dict(apply_overrides(p.base, p.overrides), source=src, validate_branches=False)
    pr = plan.preps[p.prep]
    full = case_from_dict(pr.raw, source=src)
    state_path = (out / "prepare" / p.prep / STATE).resolve()
    b = next(x for x in full.branches if x.name == plan.branch)
    bc = branch_case(full, b, read_state(state_path), state_path=state_path)
    return case_from_dict(apply_overrides(json.loads(canon(dict(bc.raw))), p.overrides), source=src,
                          validate_branches=False)


def task_raw(plan: Plan, p: Point, case) -> tuple[dict, tuple]:
    """The point's case as its task runs it: the branch case names its packing's saved state by its bare name,
    the state going with the task (a worker needs no view of this machine's files)."""
    raw = json.loads(canon(dict(case.raw)))
    return ship_packing(raw, Path(plan.case_path).resolve().parent, STATE) if p.prep else (raw, ())


def prep_info(out: Path, p: Point) -> dict:
    """What a point's result takes from its preparation: its wall time and how its saved stage ended."""
    if not p.prep:
        return {"wall": 0.0, "reason": "", "saved": ""}
    pm = read_json(out / "prepare" / p.prep / "run" / "meta.json") or {}
    saved = [st["name"] for st in pm.get("case", {}).get("stages", []) if st.get("save_state")]
    reason = next((st["reason"] for st in pm.get("stages", []) if saved and st["name"] == saved[-1]), "")
    return {"wall": run_time(pm), "reason": reason, "saved": saved[-1] if saved else ""}


def measure_result(p: Point, run_dir: Path, spec: dict, prep: dict, concurrency: dict) -> dict:
    """A completed point run read into its result (quantities, inertial number, wall time)."""
    from reference_dem.results import load_run
    run = load_run(run_dir)
    m = measure_point(run, whole_protocol=p.base is not None)
    meta = run.meta
    wall = float(meta.get("wall_time_s", float("nan")))
    warnings = []
    if prep["reason"] == "duration":
        warnings.append(f"the preparation's stage {prep['saved']} ended at its duration limit, not its criteria: "
                        "the initial state is not the protocol's")
    for st in meta.get("stages", []) or []:           # (the reference's stage log; YADE's meta has none)
        if st.get("reason") == "duration":
            warnings.append(f"stage {st['name']} ended at its duration limit, not its criteria")
    inertial = m.spec.inertial_number.to_numpy(dtype=float)
    inertial = inertial[np.isfinite(inertial)]
    en = meta.get("energy", {}) or {}
    return {"format": FORMAT, "status": "complete", "spec_sha": sha(spec), "axis": p.axis, "engine": p.engine,
            "label": p.label, "setting": p.setting, "q": Q.values(m),
            "inertial_number": float(np.median(inertial)) if inertial.size else float("nan"),
            "lateral_force_error": lateral_force_error(run),
            "wall_time_s": run_time(meta), "meta_wall_time_s": wall, "prep_wall_time_s": prep["wall"],
            "steps": int(meta.get("steps", 0)),
            "step_time_us": float(meta.get("step_time_us", float("nan"))), "dt": float(meta.get("dt", float("nan"))),
            "dt_crit": float(meta.get("dt_crit", float("nan"))), "n_particles": int(meta.get("n_particles", 0)),
            "energy_balance_rel": float(en.get("balance_error_rel", float("nan"))),
            "load_average_1min": load_average(), "warnings": warnings,
            "engine_version": (meta.get("engine") or {}).get("version"),
            "executable": (meta.get("engine") or {}).get("executable"), "finished": meta.get("finished"),
            **concurrency}


def point_result(plan: Plan, p: Point, out: Path, spec: dict, concurrency: dict | None = None) -> dict:
    """Read a completed point run (in ``OUT/<p.rel>``) into its result."""
    return measure_result(p, out / p.rel, spec, prep_info(out, p), concurrency or {})


def write_point(p: Point, spec: dict, prep: dict, concurrency: dict, staging, _metas) -> None:
    """The task's ``then``: spec.json and the measured point.json into the finished run, before it takes its
    place (so a run directory with a point.json is a complete one, wherever it ran)."""
    staging = Path(staging)
    atomic_json(staging / "spec.json", spec, indent=INDENT)
    atomic_json(staging / "point.json", measure_result(p, staging, spec, prep, concurrency), indent=INDENT)


def point_done(plan: Plan, p: Point, out: Path) -> dict | None:
    """The point's result if it is finished (result matches the plan and the run is 'complete'), else None."""
    d = out / p.rel
    res = read_json(d / "point.json")
    spec = p.spec(plan.preps)
    if p.prep and not prep_done(out / "prepare" / p.prep, plan.preps[p.prep].spec()):
        return None
    if isinstance(res, dict) and res.get("spec_sha") == sha(spec) and status(d) == "complete":
        return res
    return None


class RunProgress(Progress):
    """Relays the engine's progress to the sweep's callback and to the point's line (``crossdem.progress``)."""

    def __init__(self, label, line: Progress, callback=None):
        self.label, self.line, self.callback = label, line, callback

    def step(self, sim, stage, done, total):
        if self.callback is not None:
            self.callback({"event": "step", "point": self.label, "stage": stage.name, "done": done, "total": total})
        self.line.step(sim, stage, done, total)

    def warn(self, message):
        self.line.warn(message)

    def stage_done(self, sim, stage, reason):
        self.line.stage_done(sim, stage, reason)


class PointItem(RunProgress):
    """One point's task on the executor's progress: its line (a ``crossdem.progress.Item``) and the callback."""

    def __init__(self, label, line, callback, on_finish):
        super().__init__(label, line, callback)
        self.on_finish = on_finish

    def finish(self) -> None:
        self.line.finish()
        self.on_finish()


class PointBatch:
    """The executor's ``progress`` for the points' batch (``start(key, live)`` -> an item, ``finish()``): the
    sweep's counter and lines (``crossdem.progress.Batch``), its callback's 'point' event when a point's task
    starts (once, also when the executor reruns it) and ``finished(index)`` when it ends."""

    def __init__(self, batch: Batch, index_of: dict, plan: Plan, callback, started, finished):
        self.batch, self.index_of, self.plan, self.callback = batch, index_of, plan, callback
        self.started_cb, self.finished_cb = started, finished
        self.seen: set = set()

    def start(self, key: str, live: bool = True) -> PointItem:
        i = self.index_of[key]
        p = self.plan.points[i]
        if i not in self.seen:
            self.seen.add(i)
            self.started_cb(i)
        line = self.batch.start(f"{p.axis} {p.engine} {p.label}", live=live)
        return PointItem(p.rel.split("/", 1)[1], line, self.callback, lambda: self.finished_cb(i))


def same_case(d: Path, raw: dict) -> bool:
    """Whether the run in ``d`` ran the case of these tables (its ``meta.json`` records them)."""
    meta = read_json(d / "meta.json") or {}
    return json.loads(canon(raw)) == json.loads(canon(meta.get("case", {})))


def point_task(plan: Plan, p: Point, out: Path, force_dt: bool = False, concurrency: dict | None = None):
    """The task that runs one point (its preparation must be done), or, with nothing to run, its result:
    (task, None) or (None, result). A refused point (the adapter's check, above the critical step) is a record
    with status 'refused', nothing written; a completed run whose result was not written is read."""
    from adapters import get_adapter
    d = out / p.rel
    spec = p.spec(plan.preps)
    concurrency = concurrency or {}
    (d / "point.json").unlink(missing_ok=True)          # a stale result never outlives a new run
    same_spec = read_json(d / "spec.json") == json.loads(canon(spec))
    try:
        case = point_case(plan, p, out)
        adapter = get_adapter(p.engine)
        adapter.check(case)
        dtc = critical_step(case)[0]
        if case.dt > dtc and not force_dt:
            raise TimeStepError(case.dt, dtc, "the sweep runs no point above the estimated critical step")
    except (UnsupportedEffectError, TimeStepError, CrossdemError) as e:
        return None, dict(failed_point(p, str(e)), status="refused")
    raw, files = task_raw(plan, p, case)
    if same_spec and status(d) == "complete" and same_case(d, raw):
        res = point_result(plan, p, out, spec, concurrency)  # the run completed, only its result was not written
        atomic_json(d / "point.json", res, indent=INDENT)
        return None, res
    then = functools.partial(write_point, p, spec, prep_info(out, p), concurrency)
    # (run_into: d is replaced whole at the run's end, spec.json and point.json written into it)
    return make_task(f"sweep/{p.rel}", p.engine, raw, d, str(Path(plan.case_path).resolve()),
                     {**p.options, "force_dt": force_dt}, files, then), None


def failed_point(p: Point, error: str) -> dict:
    return {"format": FORMAT, "axis": p.axis, "engine": p.engine, "label": p.label, "setting": p.setting,
            "status": "failed", "error": error}


def point_outcome(plan: Plan, p: Point, out: Path, outcome, concurrency: dict | None = None) -> dict:
    """A point's result from its task's outcome: the point.json its run wrote (measured here if the run came
    back without one), or a 'failed' record with what went wrong."""
    if outcome.status != "complete":
        return failed_point(p, outcome_error(outcome))
    res = read_json(out / p.rel / "point.json")
    if isinstance(res, dict) and res.get("status") == "complete":
        return res
    res = point_result(plan, p, out, p.spec(plan.preps), concurrency)
    atomic_json(out / p.rel / "point.json", res, indent=INDENT)
    return res


def execute_point(plan: Plan, p: Point, out: Path, force_dt: bool = False, executor=None) -> dict:
    """Run one point (its preparation must be done) and write its result; returns the result, or a
    record with status 'failed' / 'refused' (nothing written but the run directory's own meta)."""
    conc = {"jobs": getattr(executor, "jobs", 1), "scheduler": None}
    task, res = point_task(plan, p, out, force_dt, conc)
    if task is None:
        return res
    (o,) = run_tasks([task], executor)
    return point_outcome(plan, p, out, o, conc)


# ----------------------------------------------------------------------------- the sweep
def run_sweep(plan: Plan, out: Path, log=print, callback=None, quiet: bool = False, force_dt: bool = False,
              jobs: int | None = 1, scheduler: str | None = None, executor=None) -> list:
    """Run (or reuse) every preparation and point; returns the points' results in plan order. Two batches
    through one executor (``executor``, else ``crossdem.executor.make_executor(jobs, scheduler)``): the
    preparations the unfinished points need, then those points. ``callback(event)`` gets {'event': 'point', ...}
    before each point and {'event': 'done', ...} after (and, for runs in this process, {'event': 'step', ...});
    an exception it raises (e.g. KeyboardInterrupt) stops the sweep, leaving every finished point reusable."""
    if executor is None:
        from ..executor import make_executor
        with make_executor(jobs, scheduler) as ex:
            return run_sweep(plan, out, log, callback, quiet, force_dt, jobs, scheduler, ex)
    out.mkdir(parents=True, exist_ok=True)
    atomic_json(out / "sweep.json", plan.to_json(), indent=INDENT)
    n = len(plan.points)
    done = {i: r for i, p in enumerate(plan.points) if (r := point_done(plan, p, out)) is not None}
    log(f"sweep {plan.case_name}.{plan.branch}: {n} points ({len(done)} already finished), "
        f"axes {', '.join(plan.settings['axes'])}; results in {out}")
    results: list = [None] * n
    batch = Batch(n, quiet=quiet)          # [k/n], elapsed, what is left; on a terminal only
    for i, r in done.items():
        results[i] = r
        batch.skip()
    todo = [i for i in range(n) if results[i] is None]
    conc = {"jobs": int(getattr(executor, "jobs", None) or jobs or 1), "scheduler": scheduler}
    # batch 1: the preparations the unfinished points start from
    keys = list(dict.fromkeys(plan.points[i].prep for i in todo if plan.points[i].prep))
    preps = [(k, t) for k in keys if (t := prep_task(plan, plan.preps[k], out, log)) is not None]
    preps_ok = {k: True for k in keys}
    for (k, _), o in zip(preps, run_tasks([t for _, t in preps], executor, Batch(len(preps), quiet=quiet))):
        if o.status == "complete":
            finish_prep(plan.preps[k], out)
        else:
            preps_ok[k] = False
            log(f"  prepare {k}: FAILED: {outcome_error(o)}")
    # batch 2: the points (what needs no run is settled first: a refusal, a failed preparation, a result to read)
    def started(i):
        p = plan.points[i]
        if callback is not None:
            callback({"event": "point", "index": i, "total": n, "axis": p.axis, "engine": p.engine,
                      "label": p.label})

    def finished(i, res):
        p = plan.points[i]
        results[i] = res
        msg = f"{res.get('wall_time_s', float('nan')):.2f} s" if res["status"] == "complete" else \
            f"{res['status'].upper()}: {res.get('error', '')[:160]}"
        log(f"{batch.counter()} {p.axis} {p.engine} {p.label}: {msg}  ({batch.timing()})")
        if callback is not None:
            callback({"event": "done", "index": i, "total": n, "axis": p.axis, "engine": p.engine,
                      "label": p.label, "status": res["status"]})

    def ended(i):                          # a task's run ended: its result now if it has one (else after the batch)
        res = point_done(plan, plan.points[i], out)
        if res is not None and results[i] is None:
            finished(i, res)

    runs = []                              # (plan index, task)
    for i in todo:
        p = plan.points[i]
        if p.prep and not preps_ok[p.prep]:
            started(i)
            batch.start(f"{p.axis} {p.engine} {p.label}").finish()
            finished(i, failed_point(p, f"preparation {p.prep} failed"))
            continue
        task, res = point_task(plan, p, out, force_dt, conc)
        if task is None:
            started(i)
            batch.start(f"{p.axis} {p.engine} {p.label}").finish()
            finished(i, res)
        else:
            runs.append((i, task))
    relay = PointBatch(batch, {t.key: i for i, t in runs}, plan, callback, started, ended)
    for (i, _), o in zip(runs, run_tasks([t for _, t in runs], executor, relay)):
        if results[i] is None:
            finished(i, point_outcome(plan, plan.points[i], out, o, conc))
    log(f"sweep: {len(todo)} point(s) run, {n - len(todo)} reused")
    return results
