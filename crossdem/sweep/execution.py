"""Running a plan, resumably: the preparations, then every point not already finished.

Every point is its own run directory under ``OUT/points/<axis>/<engine>/<label>``; its result ``point.json``
is written (atomically) only after its run completed, and a point counts as finished only if ``point.json``
matches the current plan and the run's ``meta.json`` says 'complete'. Anything else (a run 'running',
'interrupted' or 'failed', a missing or stale result) is run again; a completed run whose result was not yet
written is read, not rerun. A preparation (``OUT/prepare/<packing>``) is reused on the same terms.
"""
from __future__ import annotations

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


# ----------------------------------------------------------------------------- preparations
def prep_done(d: Path, spec: dict) -> bool:
    return (status(d / "run") == "complete" and (d / "initial_state.json").exists()
            and read_json(d / "spec.json") == json.loads(canon(spec)))


def run_prep(plan: Plan, pr: Prep, out: Path, log, progress=None) -> Path:
    """The main stages of one packing, by the reference engine; returns the saved initial state's path."""
    from reference_dem.engine import run_case
    from reference_dem.rundir import run_in
    d = out / "prepare" / pr.key
    spec = pr.spec()
    if prep_done(d, spec):
        return d / "initial_state.json"
    (d / "initial_state.json").unlink(missing_ok=True)
    atomic_json(d / "spec.json", spec, indent=INDENT)
    case = case_from_dict(pr.raw, source=str(Path(plan.case_path).resolve()))
    log(f"  prepare {pr.key}: {case.particles.n} discs, main stages by the reference engine")
    command = ["crossdem", "sweep"]            # the main stages only (run_case), under the run directory's lock
    run_in(d / "run", lambda staging: run_case(case, staging, command=command, progress=progress,
                                               case_text=dump_toml(case.raw)), command=command)
    saved = [st for st in case.stages if st.save_state][-1]
    tmp = temp_path(d / "initial_state.json")
    shutil.copyfile(d / "run" / f"state_{saved.name}.json", tmp)
    os.replace(tmp, d / "initial_state.json")
    return d / "initial_state.json"


# ----------------------------------------------------------------------------- points
def point_case(plan: Plan, p: Point, out: Path):
    """The case a point runs: the branch case from its packing's saved state with the point's overrides, or
    (a whole-protocol point) its own tables with the overrides."""
    src = str(Path(plan.case_path).resolve())
    if p.base is not None:
        return case_from_dict(apply_overrides(p.base, p.overrides), source=src, validate_branches=False)
    pr = plan.preps[p.prep]
    full = case_from_dict(pr.raw, source=src)
    state_path = (out / "prepare" / p.prep / "initial_state.json").resolve()
    b = next(x for x in full.branches if x.name == plan.branch)
    bc = branch_case(full, b, read_state(state_path), state_path=state_path)
    return case_from_dict(apply_overrides(json.loads(canon(dict(bc.raw))), p.overrides), source=src,
                          validate_branches=False)


def point_result(plan: Plan, p: Point, out: Path, spec: dict) -> dict:
    """Read a completed point run into its result (quantities, inertial number, wall time)."""
    from reference_dem.results import load_run
    d = out / p.rel
    run = load_run(d)
    m = measure_point(run, whole_protocol=p.base is not None)
    meta = run.meta
    wall = float(meta.get("wall_time_s", float("nan")))
    prep_wall = 0.0
    prep_reason = ""
    if p.prep:
        pm = read_json(out / "prepare" / p.prep / "run" / "meta.json") or {}
        prep_wall = run_time(pm)
        saved = [st["name"] for st in pm.get("case", {}).get("stages", []) if st.get("save_state")]
        prep_reason = next((st["reason"] for st in pm.get("stages", []) if saved and st["name"] == saved[-1]), "")
    warnings = []
    if prep_reason == "duration":
        warnings.append(f"the preparation's stage {saved[-1]} ended at its duration limit, not its criteria: the "
                        "initial state is not the protocol's")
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
            "wall_time_s": run_time(meta), "meta_wall_time_s": wall, "prep_wall_time_s": prep_wall,
            "steps": int(meta.get("steps", 0)),
            "step_time_us": float(meta.get("step_time_us", float("nan"))), "dt": float(meta.get("dt", float("nan"))),
            "dt_crit": float(meta.get("dt_crit", float("nan"))), "n_particles": int(meta.get("n_particles", 0)),
            "energy_balance_rel": float(en.get("balance_error_rel", float("nan"))),
            "load_average_1min": load_average(), "warnings": warnings,
            "engine_version": (meta.get("engine") or {}).get("version"),
            "executable": (meta.get("engine") or {}).get("executable"), "finished": meta.get("finished")}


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


def same_case(d: Path, case) -> bool:
    """Whether the run in ``d`` ran this case (its ``meta.json`` records the case's tables)."""
    meta = read_json(d / "meta.json") or {}
    return json.loads(canon(dict(case.raw))) == json.loads(canon(meta.get("case", {})))


def execute_point(plan: Plan, p: Point, out: Path, progress=None, force_dt: bool = False) -> dict:
    """Run one point (its preparation must be done) and write its result; returns the result, or a
    record with status 'failed' / 'refused' (nothing written but the run directory's own meta)."""
    from adapters import get_adapter, run_into
    d = out / p.rel
    spec = p.spec(plan.preps)
    (d / "point.json").unlink(missing_ok=True)          # a stale result never outlives a new run
    same_spec = read_json(d / "spec.json") == json.loads(canon(spec))
    fail = {"format": FORMAT, "axis": p.axis, "engine": p.engine, "label": p.label, "setting": p.setting}
    try:
        case = point_case(plan, p, out)
        adapter = get_adapter(p.engine)
        adapter.check(case)
        dtc = critical_step(case)[0]
        if case.dt > dtc and not force_dt:
            raise TimeStepError(case.dt, dtc, "the sweep runs no point above the estimated critical step")
    except (UnsupportedEffectError, TimeStepError, CrossdemError) as e:
        return dict(fail, status="refused", error=str(e))
    if same_spec and status(d) == "complete" and same_case(d, case):
        pass                                              # the run completed, only its result was not written
    else:                   # (run_into: d is replaced whole at the run's end, its spec.json written into it)
        try:
            run_into(adapter, case, d, command=["crossdem", "sweep"], case_text=dump_toml(case.raw),
                     force_dt=force_dt, progress=progress,
                     then=lambda staging, _: atomic_json(staging / "spec.json", spec, indent=INDENT), **p.options)
        except CrossdemError as e:
            return dict(fail, status="failed", error=str(e).splitlines()[0][:300])
    res = point_result(plan, p, out, spec)
    atomic_json(d / "point.json", res, indent=INDENT)
    return res


def run_sweep(plan: Plan, out: Path, log=print, callback=None, quiet: bool = False, force_dt: bool = False) -> list:
    """Run (or reuse) every preparation and point; returns the points' results in plan order.
    ``callback(event)`` gets {'event': 'point', ...} before each point and {'event': 'done', ...} after; an
    exception it raises (e.g. KeyboardInterrupt) stops the sweep, leaving every finished point reusable."""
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
    ran = 0
    preps_ok: dict[str, bool] = {}
    for i, p in enumerate(plan.points):
        if results[i] is not None:
            continue
        if callback is not None:
            callback({"event": "point", "index": i, "total": n, "axis": p.axis, "engine": p.engine,
                      "label": p.label})
        item = batch.start(f"{p.axis} {p.engine} {p.label}")
        prog = RunProgress(f"{p.axis}/{p.engine}/{p.label}", item, callback)
        if p.prep and p.prep not in preps_ok:
            try:
                run_prep(plan, plan.preps[p.prep], out, log, progress=prog)
                preps_ok[p.prep] = True
            except CrossdemError as e:
                preps_ok[p.prep] = False
                log(f"  prepare {p.prep}: FAILED: {str(e).splitlines()[0]}")
        if p.prep and not preps_ok[p.prep]:
            res = {"format": FORMAT, "axis": p.axis, "engine": p.engine, "label": p.label, "setting": p.setting,
                   "status": "failed", "error": f"preparation {p.prep} failed"}
        else:
            res = execute_point(plan, p, out, progress=prog, force_dt=force_dt)
        item.finish()
        ran += 1
        results[i] = res
        msg = f"{res.get('wall_time_s', float('nan')):.2f} s" if res["status"] == "complete" else \
            f"{res['status'].upper()}: {res.get('error', '')[:160]}"
        log(f"{batch.counter()} {p.axis} {p.engine} {p.label}: {msg}  ({batch.timing()})")
        if callback is not None:
            callback({"event": "done", "index": i, "total": n, "axis": p.axis, "engine": p.engine,
                      "label": p.label, "status": res["status"]})
    log(f"sweep: {ran} point(s) run, {n - ran} reused")
    return results
