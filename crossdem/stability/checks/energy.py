"""Energy at a time step the guard accepts: 01a (one disc resting on the floor), 01c (a packing),
01d (undamped repeated impacts), 03 (no damping, 1e6 steps: the energy never rises)."""
from __future__ import annotations

import math

import numpy as np

from ..diagnostics import balance, box_clearance, kinetic, snapshot_energy
from ..verdict import parse_failure
from .base import Check, Judge


def _energy_bounded(j: Judge, e, e0, scale, bound_scale: float, name: str):
    dev = np.abs(e - e0)
    q = max(len(e) // 4, 1)
    first, last = float(dev[:q].max()), float(dev[-q:].max())
    j.figures.update({f"{name}_max_dev_over_scale": float(dev.max() / scale),
                      f"{name}_last_over_first_quarter": last / max(first, 1e-300)})
    j.need(dev.max() <= bound_scale * scale, f"|E - E0| reached {dev.max() / scale:.3g} x the oscillation energy "
           f"(bound {bound_scale:g})")
    j.need(last <= 1.1 * first + 1e-12 * scale, f"energy deviation grows (last quarter {last / max(first, 1e-300):.3g} "
           "x first quarter)")


class RestingDiscNearCriticalStep(Check):
    name = "01a_dt_0p9_crit"
    criterion = ("completes; |E - E0| <= 10 x oscillation energy and not growing (last quarter <= 1.1 x first); the "
                 "floor contact never opens")

    def judge(self, j, case, att):
        run = att.run
        _, e = snapshot_energy(run, case)
        m = case.mass()[0]
        e_osc = 0.5 * m * case.particles.vy[0] ** 2
        _energy_bounded(j, e, e[0], e_osc, 10.0, "E")
        floor = run.contacts[run.contacts.j == -1].groupby("snapshot").size()
        open_snaps = int(run.snapshots.snapshot.nunique() - floor.size)
        j.figures["snapshots_without_floor_contact"] = open_snaps
        j.need(open_snaps == 0, f"the floor contact opened at {open_snaps} snapshots")
        j.figures["dt_over_dt_crit"] = case.dt / att.meta["dt_crit"] if att.meta and att.meta.get("dt_crit") else None
        j.notes.append(f"|E-E0| <= {j.figures['E_max_dev_over_scale']:.2f} E_osc, not growing "
                       f"({j.figures['E_last_over_first_quarter']:.2f})")


def _eigen_dt(run, case) -> float | None:
    """True critical step 2 / w_max of the contact network at snapshot 0 (normal springs, fixed walls)."""
    c = run.contacts[run.contacts.snapshot == run.snapshots.snapshot.iloc[0]]
    n = case.particles.n
    kn = case.param("normal_spring", "kn")
    K = np.zeros((2 * n, 2 * n))
    for i, jj, nx, ny in zip(c.i.to_numpy(int), c.j.to_numpy(int), c.nx.to_numpy(float), c.ny.to_numpy(float)):
        nn = kn * np.outer([nx, ny], [nx, ny])
        K[2 * i:2 * i + 2, 2 * i:2 * i + 2] += nn
        if jj >= 0:
            K[2 * jj:2 * jj + 2, 2 * jj:2 * jj + 2] += nn
            K[2 * i:2 * i + 2, 2 * jj:2 * jj + 2] -= nn
            K[2 * jj:2 * jj + 2, 2 * i:2 * i + 2] -= nn
    s = 1.0 / np.sqrt(np.repeat(case.mass(), 2))
    w2 = float(np.linalg.eigvalsh(K * s[:, None] * s[None, :]).max())
    return 2.0 / math.sqrt(w2) if w2 > 0 else None


class PackingNearCriticalStep(Check):
    name = "01c_packing_dt_0p9"
    criterion = "completes with E = KE + spring energy (snapshots) <= 1.1 x E0 throughout"

    def judge(self, j, case, att):
        _, e = snapshot_energy(att.run, case)
        ratio = float(np.max(e) / e[0])
        j.figures["E_max_over_E0"] = ratio
        dt_true = _eigen_dt(att.run, case)
        if dt_true:
            from reference_dem.timestep import critical_step
            j.figures["dt_true_eigen_s"] = dt_true
            j.figures["dt_over_dt_true"] = case.dt / dt_true
            j.figures["dt_true_over_guard"] = dt_true / critical_step(case)[0]
        j.need(ratio <= 1.1, f"energy grew to {ratio:.3g} x E0 at a dt the guard accepted (the packing's true "
               f"critical step is {j.figures.get('dt_true_over_guard', float('nan')):.2f} x the guard's estimate)")
        j.notes.append(f"true critical step {j.figures.get('dt_true_over_guard', float('nan')):.2f} x the guard's")
        j.notes.append(f"E_max/E0 = {ratio:.3g}")


class BounceNearCriticalStep(Check):
    """Stable, or the energy runaway detected and reported (then the expected outcome is 'failed')."""
    name = "01d_bounce_dt_0p9"
    criterion = ("either completes with E = KE + spring + m g y never above 1.1 x E0, or the energy runaway is "
                 "detected (step and disc named, run marked failed): the guard's stability limit does not bound the "
                 "energy of undamped repeated impacts (measured: 0.3 x the limit already doubles it)")

    def run(self, ctx):
        case = ctx.load()
        att = ctx.attempt(case)
        if att.status == "failed" and "energy runaway" in (att.message or ""):
            j = Judge(ctx, expected="failed")      # detected and reported: the expected outcome for this finding
            f = parse_failure(att.message)
            j.figures.update({"runaway_step": f["step"], "runaway_disc": f["disc"], "run_status": att.disk_status})
            j.need(f["step"] is not None and f["disc"] is not None, "the runaway message names no step or disc")
            j.need(att.disk_status == "failed", f"run directory status is '{att.disk_status}', not 'failed'")
            if j.failures:
                return j.verdict("failed", False, "; ".join(j.failures), att)
            return j.verdict("failed", True, f"energy runaway detected at step {f['step']} (disc {f['disc']}), run "
                             "marked failed: the guard bounds the step, not the energy of undamped impacts", att)
        return self.cell(Judge(ctx), case, att)

    def judge(self, j, case, att):
        _, e = snapshot_energy(att.run, case)
        ratio = float(np.max(e) / e[0])
        j.figures.update({"E_max_over_E0": ratio, "E_end_over_E0": float(e[-1] / e[0])})
        j.figures.update(box_clearance(att.run, case))
        j.need(ratio <= 1.1, f"the bouncing disc gained energy: E_max = {ratio:.3g} x E0 at a dt the guard accepted")
        j.notes.append(f"E_max/E0 = {ratio:.3g}")


class UndampedFrictionMillionSteps(Check):
    name = "03_beta0_friction_1e6"
    criterion = ("completes 1e6 steps; at every contact-free series row (E = KE) E <= E0 (1 + 1e-3) and never more "
                 "than 1 % above its running minimum")

    def judge(self, j, case, att):
        run = att.run
        free = (run.series.n_contacts == 0).to_numpy()         # no contact: the energy is all kinetic
        e = kinetic(run)[free]
        e0 = float(kinetic(run)[0])
        planned = sum(int(math.ceil(st.duration / case.dt - 1e-9)) for st in case.stages)
        low = np.minimum.accumulate(e)
        rise = float(np.max((e - low) / low))
        j.figures.update({"steps": int(run.series.step.iloc[-1]), "contact_free_rows": int(free.sum()),
                          "E_max_over_E0": float(e.max() / e0), "E_end_over_E0": float(e[-1] / e0),
                          "max_relative_rise": rise, "energy_balance_error_rel": balance(run)})
        j.need(free[0] and free.sum() >= 10, "too few contact-free series rows to judge")
        j.need(int(run.series.step.iloc[-1]) >= planned, f"fewer than {planned} steps")
        j.need(e.max() <= e0 * (1 + 1e-3), f"energy above E0: {e.max() / e0:.6g} x E0")
        j.need(rise <= 1e-2, f"energy rose {rise:.3g} x above its running minimum")
        j.notes.append(f"E_max/E0 = {e.max() / e0:.6f}, largest rise {rise:.2g} x the running minimum, E_end/E0 = "
                       f"{e[-1] / e0:.3g}")
