"""Packings under load, friction and gravity: 02 (Kn = 1e8, small discs), 04 (radii 1 to 10), 06 (dense,
high pressure), 07a-c (phi = 0, phi = 89 deg, cohesion), 09 (rest under gravity), 10a-b (servo with a
large error, a target that drops): discs stay in the box, no centre inside another disc, stages end by
their criteria, the energy account balances."""
from __future__ import annotations

import math

import numpy as np

from reference_dem.errors import UnsupportedEffectError

from ..diagnostics import balance, box_clearance, centre_inside, ended_by_criteria, kinetic, overlaps, stage_steps
from ..verdict import Attempt, short
from .base import Check, Judge


def _common_packing(j: Judge, att: Attempt, case, max_overlap: float | None = None, ke_end: float | None = None,
                    balance_bound: float | None = None, stages: bool = False, inside: bool = True,
                    centres: bool = True):
    run = att.run
    if stages:
        ok, figs = ended_by_criteria(run, case)
        j.figures.update(figs)
        j.need(ok, "a stage ended by its duration, not by its criteria")
    if inside:
        bc = box_clearance(run, case)
        j.figures["min_wall_clearance_R"] = bc["min_wall_clearance_R"]
        j.need(bc["min_wall_clearance_R"] > 0, f"disc {bc.get('at_disc')} outside wall '{bc.get('at_wall')}' at step "
               f"{bc.get('at_step')}")
    if centres:
        ci = centre_inside(run)
        j.figures.update(ci)
        j.need(ci["min_centre_dist_over_Rmax"] > 1.0, "a disc centre inside another disc "
               f"(distance {ci['min_centre_dist_over_Rmax']:.3g} x R_max)")
    ov = overlaps(run, case)
    j.figures["max_overlap_R"] = ov["max_overlap_R"]
    if max_overlap is not None:
        j.need(ov["max_overlap_R"] < max_overlap, f"overlap {ov['max_overlap_R']:.3g} R >= {max_overlap:g} R")
    if ke_end is not None:
        ke = float(kinetic(run)[-1])
        j.figures["KE_end_J"] = ke
        j.need(ke < ke_end, f"kinetic energy at the end {ke:.3g} J >= {ke_end:g} J")
    b = balance(run)
    j.figures["energy_balance_error_rel"] = b
    if balance_bound is not None and b is not None:
        j.need(b < balance_bound, f"energy balance error {b:.3g} >= {balance_bound:g}")


class StiffSmallDiscs(Check):
    name = "02_kn1e8_small_discs"
    criterion = ("completes; discs in the box; no centre inside another disc; max overlap < 1 % R; KE at the end "
                 "< 1e-6 J")

    def judge(self, j, case, att):
        _common_packing(j, att, case, max_overlap=0.01, ke_end=1e-6)
        j.notes.append(f"max overlap {j.figures['max_overlap_R']:.2g} R, KE end {j.figures['KE_end_J']:.2g} J")


class Polydisperse1to10(Check):
    name = "04_polydisperse_1to10"
    criterion = ("settles: translational KE at the end < 1e-7 J; discs in the box; no centre inside another disc; "
                 "max overlap < 50 % of the smaller radius")

    def judge(self, j, case, att):
        _common_packing(j, att, case, max_overlap=0.5)
        s = att.run.series
        j.figures.update(stage_steps(att.run))
        j.figures["KE_trans_end_J"] = float(s.e_kin_trans.iloc[-1])
        j.figures["KE_rot_end_J"] = float(s.e_kin_rot.iloc[-1])
        j.need(j.figures["KE_trans_end_J"] < 1e-7, f"not settled: translational KE {j.figures['KE_trans_end_J']:.3g} J "
               "at the end")
        j.notes.append(f"max overlap {j.figures['max_overlap_R']:.2g} R_small, settled after "
                       f"{j.figures.get('deposition')} steps (KE rot left {j.figures['KE_rot_end_J']:.2g} J)")


class DenseHighPressure(Check):
    name = "06_dense_high_pressure"
    criterion = ("servo within 1 % and at rest by criteria; mean disc-disc overlap 3-20 % of the smaller radius, max "
                 "< 30 %; discs in the box; no centre inside another disc; balance error < 1e-2")

    def judge(self, j, case, att):
        run = att.run
        _common_packing(j, att, case, max_overlap=0.3, stages=True, balance_bound=1e-2)
        c = run.contacts[(run.contacts.snapshot == run.snapshots.snapshot.iloc[-1]) & (run.contacts.j >= 0)]
        r = np.asarray(case.particles.r)
        rel = c.overlap.to_numpy(float) / np.minimum(r[c.i.to_numpy(int)], r[c.j.to_numpy(int)])
        mean = float(rel.mean()) if len(rel) else 0.0
        j.figures.update({"mean_overlap_R_end": mean, "n_contacts_end": int(len(rel))})
        s = run.series.iloc[-1]
        for w in case.walls:
            f = s[f"wall_{w.name}_fx"] * w.normal[0] + s[f"wall_{w.name}_fy"] * w.normal[1]
            j.figures[f"F_{w.name}_N"] = float(abs(f))
        j.need(0.03 <= mean <= 0.20, f"mean overlap {mean:.3g} R outside 3-20 %")
        j.notes.append(f"mean overlap {100 * mean:.1f} % R, max {100 * j.figures['max_overlap_R']:.1f} %, "
                       f"{len(rel)} contacts")


class FrictionAtRest(Check):
    """A packing comes to rest under a friction law: phi = 0, phi = 89 deg or with cohesion (which the
    engines without cohesion must refuse)."""
    exact_zero_ft = False            # phi = 0: the tangential force must be exactly zero

    def run(self, ctx):
        case = ctx.load()
        coh = case.param("coulomb", "cohesion") > 0
        j = Judge(ctx, expected="stable" if ctx.is_reference or not coh else "refused")
        att = ctx.attempt(case)
        if att.status == "refused" and coh and not ctx.is_reference:
            ok = isinstance(att.error, UnsupportedEffectError) and "cohesion" in att.message and not att.written
            return j.verdict("refused", ok, short(att.message), att)
        return self.cell(j, case, att)

    def judge(self, j, case, att):
        if case.param("coulomb", "cohesion") > 0 and not j.ctx.is_reference:
            j.failures.append("an engine without cohesion ran a case with C > 0")
        run = att.run
        _common_packing(j, att, case, stages=True, balance_bound=1e-2)
        c = run.contacts
        tanphi = math.tan(math.radians(case.param("coulomb", "phi_deg")))
        cap = tanphi * c.fn.clip(lower=0.0) + case.param("coulomb", "cohesion")
        j.figures["max_abs_ft_N"] = float(c.ft.abs().max()) if len(c) else 0.0
        if len(c) and (cap > 0).any():
            j.figures["max_ft_over_cap"] = float((c.ft.abs()[cap > 0] / cap[cap > 0]).max())
        if self.exact_zero_ft:
            j.need(j.figures["max_abs_ft_N"] <= 1e-12, f"tangential force {j.figures['max_abs_ft_N']:.3g} N at phi = 0")
        ds = run.series.d_slip.to_numpy(float)
        if np.isfinite(ds).all() and len(ds):
            j.figures["d_slip_min_J"] = float(ds.min())
            j.need(ds.min() >= -1e-12, f"negative slip dissipation {ds.min():.3g} J")
        j.notes.append(f"at rest after {j.figures.get('steps_deposition')} steps, max |ft| "
                       f"{j.figures['max_abs_ft_N']:.2g} N")


class FrictionlessAtRest(FrictionAtRest):
    name = "07a_phi0"
    criterion = ("comes to rest by its criterion; discs in the box; |ft| <= 1e-12 N; balance error < 1e-2; slip "
                 "dissipation >= 0")
    exact_zero_ft = True


class NearlyRoughAtRest(FrictionAtRest):
    name = "07b_phi89"
    criterion = "comes to rest by its criterion; discs in the box; balance error < 1e-2; slip dissipation >= 0"


class CohesiveAtRest(FrictionAtRest):
    name = "07c_cohesion"
    criterion = ("engines without cohesion refuse it; the reference comes to rest by its criterion, discs in the box, "
                 "balance error < 1e-2, slip dissipation >= 0")


class RestUnderGravity(Check):
    name = "09_rest_under_gravity"
    criterion = ("after the deposition KE < 1e-9 J and decays; no disc moves more than 1e-4 R_min during the 2e5 "
                 "rest steps; balance error < 1e-2")

    def judge(self, j, case, att):
        run = att.run
        ok, figs = ended_by_criteria(run, case)
        j.figures.update(figs)
        j.need(figs.get("deposition_ended_by") == "criteria",
               "the deposition did not reach its kinetic-energy criterion")
        s = run.series
        after = (s.stage != "deposition").to_numpy() & s.stage.notna().to_numpy()
        ke = kinetic(run)
        start_k = int(np.nonzero(after)[0][0]) - 1      # the last row of the deposition
        ke_rest = ke[start_k:]
        j.figures.update({"KE_deposition_end_J": float(ke_rest[0]), "KE_after_max_J": float(ke_rest.max()),
                          "KE_end_J": float(ke_rest[-1])})
        j.need(ke_rest.max() < 1e-9, f"kinetic energy rose to {ke_rest.max():.3g} J at rest")
        j.need(ke_rest[-1] <= ke_rest[0], "kinetic energy did not decay after the deposition")
        snaps = run.snapshots
        a = snaps[snaps.label == "end of settle"].snapshot
        b = snaps[snaps.label == "end of rest"].snapshot
        if len(a) and len(b):
            pa = run.particles[run.particles.snapshot == a.iloc[0]].set_index("id")
            pb = run.particles[run.particles.snapshot == b.iloc[0]].set_index("id")
            disp = np.hypot(pb.x - pa.x, pb.y - pa.y)
            rmin = float(np.min(case.particles.r))
            j.figures["max_drift_over_Rmin"] = float(disp.max() / rmin)
            j.need(disp.max() <= 1e-4 * rmin, f"drift: disc {int(disp.idxmax())} moved {disp.max():.3g} m "
                   f"({disp.max() / rmin:.3g} R_min) at rest")
        else:
            j.failures.append("no snapshots at the ends of the stages")
        b_ = balance(run)
        j.figures["energy_balance_error_rel"] = b_
        if b_ is not None:
            j.need(b_ < 1e-2, f"energy balance error {b_:.3g}")
        j.notes.append(f"KE at rest <= {j.figures['KE_after_max_J']:.2g} J, drift "
                       f"{j.figures.get('max_drift_over_Rmin', 0):.2g} R_min")


class ServoConverges(Check):
    """Servo-controlled walls: every stage converges by its criteria, no wall faster than its v_max."""

    def judge(self, j, case, att):
        run = att.run
        _common_packing(j, att, case, stages=True, balance_bound=1e-2)
        s = run.series
        t = s.t.to_numpy(float)
        worst = 0.0
        for w in case.walls:
            vmax = max(st.walls[w.name].v_max for st in case.stages)
            x, y = s[f"wall_{w.name}_x"].to_numpy(float), s[f"wall_{w.name}_y"].to_numpy(float)
            dt = np.diff(t)
            sp = np.hypot(np.diff(x), np.diff(y))[dt > 0] / dt[dt > 0]
            worst = max(worst, float(sp.max() / vmax) if len(sp) else 0.0)
        j.figures["max_wall_speed_over_vmax"] = worst
        j.need(worst <= 1 + 1e-9, f"a wall moved at {worst:.6g} x v_max")
        last = s.iloc[-1]
        st = case.stages[-1]
        errs = []
        for w in case.walls:
            m = st.walls[w.name]
            if m.kind == "servo":
                f = abs(last[f"wall_{w.name}_fx"] * w.normal[0] + last[f"wall_{w.name}_fy"] * w.normal[1])
                errs.append(abs(f - m.target_force) / m.target_force)
        j.figures["final_servo_error"] = max(errs) if errs else None
        j.notes.append(", ".join(f"{k[6:]} {v} steps" for k, v in j.figures.items() if k.startswith("steps_"))
                       + f"; wall speed <= {worst:.3f} v_max")


class ServoLargeError(ServoConverges):
    name = "10a_servo_large_error"
    criterion = ("converges within 1 % and at rest by criteria; wall speed <= v_max; discs in the box; no centre "
                 "inside another disc")


class ServoTargetDrop(ServoConverges):
    name = "10b_servo_target_drop"
    criterion = ("both stages converge by criteria; wall speed <= v_max; discs in the box; no centre inside another "
                 "disc")
