"""Blow-ups must be detected, never written as data: 01b (dt = 1.1 x the guard's estimate: refused;
forced, the blow-up is caught) and 11 (dt = 10 x: caught at the first non-finite step, naming it and
a disc). The reference is also replayed step by step and has NaN / inf injected into its state."""
from __future__ import annotations

import math

import numpy as np

from reference_dem.errors import EngineFailedError, ResultError, TimeStepError, UnsupportedEffectError

from ..context import Context, memory_cap
from ..diagnostics import box_clearance, nonfinite_data, snapshot_energy
from ..verdict import Attempt, parse_failure, short
from .base import Check, Judge


def _replay_first_nonfinite(case, max_steps: int) -> dict:
    """Reference only: run the case one step at a time. ``stop_step``: the step during which the engine
    stopped; ``engine_step``: the step its message names; ``first_nonfinite_step``: a step whose state
    (positions, velocities, spins, forces, torques) was non-finite and yet accepted (None: never)."""
    from reference_dem.engine import Simulation
    out = {"first_nonfinite_step": None, "stop_step": None, "engine_step": None, "engine_disc": None,
           "engine_error": None}
    with memory_cap():
        sim = Simulation(case, force_dt=True)
        for _ in range(max_steps):
            before = sim.step
            try:
                sim.advance(1)
            except EngineFailedError as e:
                f = parse_failure(str(e))
                out.update(stop_step=before + 1, engine_step=f["step"], engine_disc=f["disc"], engine_error=str(e))
                break
            except MemoryError as e:
                out.update(stop_step=before + 1, engine_error=f"MemoryError during step {before + 1}: {e}")
                break
            arrays = (sim.pos, sim.vel, sim.omega, sim.force, sim.torque)
            if out["first_nonfinite_step"] is None and not all(np.isfinite(a).all() for a in arrays):
                out["first_nonfinite_step"] = sim.step
    return out


def _replay_verdict(j: Judge, rep: dict) -> None:
    j.figures.update({"replay_stop_step": rep["stop_step"], "replay_engine_step": rep["engine_step"],
                      "replay_nonfinite_accepted_at": rep["first_nonfinite_step"]})
    j.need(rep["first_nonfinite_step"] is None, f"replay: a non-finite state was accepted at step "
           f"{rep['first_nonfinite_step']} (the engine stopped only during step {rep['stop_step']})")
    j.need(rep["stop_step"] is not None and rep["engine_step"] == rep["stop_step"],
           f"replay: the engine stopped during step {rep['stop_step']} but its message names step "
           f"{rep['engine_step']} ({short(rep['engine_error'] or '', 140)})")


def _forced_blow_up(ctx: Context, case, j: Judge, sub: str = "forced") -> Attempt:
    """Run forced; the blow-up must be detected: engine stops naming step and disc, run dir 'failed',
    load_run refuses it."""
    from reference_dem.results import load_run
    att = ctx.attempt(case, sub=sub, force=True)
    j.figures["forced_wall_s"] = round(att.wall_s, 3)
    if att.status in ("missing", "refused"):
        j.failures.append(f"forced run not run: {att.status}: {short(att.message)}")
        return att
    if att.status == "complete":
        run = att.run
        bad = nonfinite_data(run)
        _, e = snapshot_energy(run, case)
        figs = {"forced_status": "complete",
                "forced_E_max_over_E0": float(np.nanmax(np.abs(e)) / abs(e[0])) if len(e) and e[0] else None}
        figs.update({f"forced_{k}": v for k, v in box_clearance(run, case).items()})
        j.figures.update(figs)
        what = []
        if bad:
            what.append("non-finite " + ", ".join(bad))
        if figs["forced_min_wall_clearance_R"] < 0:
            what.append(f"disc {figs['forced_at_disc']} outside wall '{figs['forced_at_wall']}' "
                        f"({figs['forced_min_wall_clearance_R']:.3g} R) at step {figs['forced_at_step']}")
        if figs["forced_E_max_over_E0"] and figs["forced_E_max_over_E0"] > 10:
            what.append(f"energy x{figs['forced_E_max_over_E0']:.3g}")
        j.failures.append("forced: the blow-up was not detected: the run finished and was written as 'complete'"
                          + (f" ({'; '.join(what)})" if what else " (and it did not blow up)"))
        return att
    f = parse_failure(att.message)
    j.figures.update({"forced_status": att.disk_status, "forced_step": f["step"], "forced_disc": f["disc"],
                      "forced_error": short(att.message, 160)})
    j.need(att.status == "failed", f"forced: the engine crashed instead of stopping: {short(att.message, 200)}")
    j.need(f["step"] is not None, "forced: the failure does not name the step")
    j.need(f["disc"] is not None, "forced: the failure does not name the disc")
    j.need(att.disk_status == "failed", f"forced: run directory status is '{att.disk_status}', not 'failed'")
    try:
        load_run(att.run_dir)
        j.failures.append("forced: load_run read the failed run as data")
        j.figures["load_run_refuses"] = False
    except ResultError:
        j.figures["load_run_refuses"] = True
    except Exception as e:                         # noqa: BLE001  (a broken run dir: still not data)
        j.figures["load_run_refuses"] = f"{type(e).__name__}"
    return att




class GuardRefusesAboveCriticalStep(Check):
    name = "01b_dt_1p1_crit"
    criterion = ("refused by the guard with both numbers; forced: blow-up detected (step and disc), run dir "
                 "'failed', load_run refuses it")
    expected = "refused"

    def run(self, ctx):
        from reference_dem.timestep import critical_step
        case = ctx.load()
        j = Judge(ctx, expected=self.expected)
        att = ctx.attempt(case)
        dt_crit = critical_step(case)[0]
        if att.status == "missing" or isinstance(att.error, UnsupportedEffectError):
            return j.not_run(att)
        if att.status != "refused" or not isinstance(att.error, TimeStepError):
            j.failures.append(f"not refused by the guard ({att.status}: {short(att.message, 120)})")
            refused = False
        else:
            refused = True
            e = att.error
            both = f"{case.dt:.6g}" in att.message and f"{dt_crit:.6g}" in att.message
            j.figures.update({"guard_dt": e.dt, "guard_dt_crit": e.dt_crit, "ratio": e.dt / e.dt_crit})
            j.need(both, "the guard's message lacks one of the two numbers")
            j.need(not att.written, "the guard let something be written")
        fatt = _forced_blow_up(ctx, case, j)
        if ctx.is_reference and fatt.status == "failed" and "non-finite" in (fatt.message or ""):
            _replay_verdict(j, _replay_first_nonfinite(case, int(math.ceil(case.stages[0].duration / case.dt))))
        if j.failures:
            return j.verdict("refused" if refused else "failed", False, "; ".join(j.failures), fatt)
        return j.verdict("refused", True, f"guard: dt {case.dt:.4g} > dt_crit {dt_crit:.4g} s; forced: blow-up "
                         f"detected at step {j.figures.get('forced_step')} (disc {j.figures.get('forced_disc')}), "
                         "run marked failed, load_run refuses it", fatt)


POISONS = (
    ("pos", 1, np.nan), ("vel", 2, np.inf), ("force", 0, np.nan), ("omega", 1, np.nan),
)


def _poison_run(case, what: str, disc: int, value: float, at: int = 50, then: int = 200) -> dict:
    """Reference only: run `at` steps, put `value` into sim.<what>[disc], run on; what the engine says."""
    from reference_dem.engine import Simulation
    sim = Simulation(case)
    sim.advance(at)
    arr = getattr(sim, what)
    if arr.ndim == 2:
        arr[disc, 0] = value
    else:
        arr[disc] = value
    try:
        sim.advance(then)
    except EngineFailedError as e:
        f = parse_failure(str(e))
        return {"caught": True, "step": f["step"], "disc": f["disc"], "ok": f["step"] == at + 1 and f["disc"] == disc}
    return {"caught": False, "step": None, "disc": None, "ok": False,
            "state_finite": bool(all(np.isfinite(a).all() for a in (sim.pos, sim.vel, sim.omega, sim.theta)))}


def _poison_through_run_case(ctx: Context, case) -> dict:
    """Reference only: a NaN spin put into the state through the progress hook of a normal run_case; does
    the run end 'failed', or is the NaN written as a complete result?"""
    def hook(sim, done=[False]):           # noqa: B006  (once, when the discs have drifted apart)
        if not done[0] and sim.step >= 50:
            sim.omega[1] = np.nan
            done[0] = True
    att = ctx.attempt(case, sub="poisoned_omega", hooks=[hook])
    out = {"status": att.disk_status or att.status}
    if att.status == "complete":
        out["nonfinite_written"] = nonfinite_data(att.run)
    return out

class NanDetection(Check):
    name = "11_nan_detection"
    criterion = ("stopped no later than the first non-finite step, that step and a disc named; run marked failed; "
                 "load_run refuses it; (reference) no non-finite state accepted in a step-by-step replay; injected "
                 "NaN/inf caught at the next step naming the disc; a NaN spin injected into run_case ends it 'failed'")
    expected = "failed"

    def run(self, ctx):
        case = ctx.load()
        j = Judge(ctx, expected=self.expected)
        att = _forced_blow_up(ctx, case, j, sub="run")
        if att.status == "missing" or isinstance(att.error, UnsupportedEffectError):
            j.failures.clear()
            return j.not_run(att)
        if ctx.is_reference and j.figures.get("forced_step") is not None:
            _replay_verdict(j, _replay_first_nonfinite(case, int(math.ceil(case.stages[0].duration / case.dt))))
        if ctx.is_reference:
            calm = ctx.load(["time.dt=1e-4", "time.force=false", "stages.blow_up.duration=0.05"])
            for what, disc, value in POISONS:
                r = _poison_run(calm, what, disc, value)
                j.figures[f"poison_{what}[{disc}]={value}"] = ("caught at step %s, disc %s" % (r["step"], r["disc"])
                                                              if r["caught"] else "NOT caught")
                j.need(r["ok"], f"{value} put into sim.{what}[{disc}] after step 50: "
                       + (f"caught at step {r['step']} naming disc {r['disc']}" if r["caught"] else
                          "never caught (" + ("state finite again" if r.get("state_finite") else
                                              "the non-finite value stays in the state") + ")"))
            pr = _poison_through_run_case(ctx, calm)
            j.figures["poisoned_omega_run_status"] = pr["status"]
            if pr.get("nonfinite_written"):
                j.failures.append("a NaN spin put into a run through its progress hook was written as a 'complete' "
                                  f"run (non-finite: {', '.join(pr['nonfinite_written'])})")
        if j.failures:
            return j.verdict("failed", False, "; ".join(j.failures), att)
        return j.verdict("failed", True, f"blow-up detected at step {j.figures.get('forced_step')} (disc "
                         f"{j.figures.get('forced_disc')}), run marked failed, load_run refuses it", att)
