"""Impacts faster than the contact can stop in one step: 05a / 05c (a disc into a wall at 4 and 6 x the
speed that halves the overlap bound), 05b (a small disc into a large one): no tunnelling, no
pass-through, overlap within the undamped bound, momentum conserved."""
from __future__ import annotations

import math

import numpy as np

from ..diagnostics import overlaps, wall_geometry
from .base import Check


class WallImpact4x(Check):
    name = "05a_wall_impact_4x"
    criterion = ("turns back (vx < 0) and ends inside the box; contact overlap = geometric; max overlap <= "
                 "v sqrt(m/Kn) (x 1.02); rebound speed < impact speed")

    def judge(self, j, case, att):
        run = att.run
        m = case.mass()[0]
        kn = case.param("normal_spring", "kn")
        v0 = float(case.particles.vx[0])
        r = float(case.particles.r[0])
        bound = v0 * math.sqrt(m / kn)
        beta = case.param("dashpots", "beta") if case.has("dashpots") else 0.0
        w = math.sqrt(kn / m)
        z = 0.5 * beta * w
        damped = bound * math.exp(-z / math.sqrt(1 - z * z) * math.atan(math.sqrt(1 - z * z) / z)) if z > 0 else bound
        ov = overlaps(run, case)
        p = run.particles[run.particles.id == 0].sort_values("snapshot")
        last = p.iloc[-1]
        right = case.walls[[w_.name for w_ in case.walls].index("right")]
        clearance = (right.point[0] - float(last.x)) / r
        geo = wall_geometry(run, case)
        j.figures.update({"v_impact": v0, "v_rebound": float(-last.vx), "max_overlap_R": ov["max_overlap_R"],
                          "max_overlap_m": ov.get("max_overlap_m"), "bound_undamped_m": bound,
                          "linear_damped_max_m": damped, "end_clearance_from_right_wall_R": clearance,
                          "max_geometric_overlap_R": geo["max_geometric_overlap_R"],
                          "overlap_mismatch_R": geo["overlap_mismatch_R"]})
        if geo["mismatch_at"]:
            a = geo["mismatch_at"]
            j.figures["mismatch_at"] = (f"step {a['step']}: reported {a['reported_R']:.3f} R, geometric "
                                        f"{a['geometric_R']:.3f} R")
        j.need(geo["overlap_mismatch_R"] <= 1e-6, "the wall contact's overlap is not the geometric one (" +
               str(j.figures.get("mismatch_at")) + "): the repulsion weakens once the centre is past the wall line")
        j.need(float(last.vx) < 0, f"the disc did not turn back (vx at the end {float(last.vx):.3g} m/s): tunnelling")
        j.need(clearance > 1.0, f"the disc does not end inside the box (centre {clearance:.3g} R from the right wall)")
        j.need(ov.get("max_overlap_m", 0.0) <= 1.02 * bound, f"overlap {ov.get('max_overlap_m', 0):.4g} m above the "
               f"bound {bound:.4g} m")
        j.need(abs(float(last.vx)) < abs(v0), "rebound faster than the impact")
        j.notes.append(f"max overlap {ov['max_overlap_R']:.3f} R (linear damped {damped / r:.3f} R, bound "
                       f"{bound / r:.2f} R), rebound {-float(last.vx):.3g} m/s")


class WallImpact6x(WallImpact4x):
    name = "05c_wall_impact_6x"
    criterion = ("as 05a at 6 x v_half: turns back and ends inside the box; contact overlap = geometric; max overlap "
                 "<= v sqrt(m/Kn) (x 1.02); rebound speed < impact speed")


class DiscImpact4x(Check):
    name = "05b_disc_impact_4x"
    criterion = ("no pass-through (sides kept, apart at the end); max overlap <= v sqrt(m_e/Kn) (x 1.02); momentum "
                 "conserved to 1e-9; discs separate")

    def judge(self, j, case, att):
        run = att.run
        m = case.mass()
        kn = case.param("normal_spring", "kn")
        me = m[0] * m[1] / (m[0] + m[1])
        v0 = float(case.particles.vx[0])
        bound = v0 * math.sqrt(me / kn)
        p = run.particles
        a = p[p.id == 0].sort_values("snapshot")
        b = p[p.id == 1].sort_values("snapshot")
        sep = b.x.to_numpy() - a.x.to_numpy()
        mom = m[0] * a.vx.to_numpy() + m[1] * b.vx.to_numpy()
        ov = overlaps(run, case)
        gap_end = float(sep[-1] - case.particles.r[0] - case.particles.r[1])
        drift = float(np.max(np.abs(mom - mom[0])) / abs(mom[0]))
        j.figures.update({"max_overlap_m": ov.get("max_overlap_m", 0.0), "max_overlap_R_small": ov["max_overlap_R"],
                          "bound_m": bound, "min_centre_separation_m": float(sep.min()), "end_gap_m": gap_end,
                          "momentum_drift_rel": drift})
        j.need(bool(np.all(sep > 0)), "the small disc passed through the large one (centres crossed)")
        j.need(gap_end > 0 and float(b.vx.iloc[-1] - a.vx.iloc[-1]) > 0,
               "the discs are not apart and separating at the end")
        j.need(ov.get("max_overlap_m", 0.0) <= 1.02 * bound, f"overlap {ov.get('max_overlap_m', 0):.4g} m above "
               f"{bound:.4g} m")
        j.need(drift <= 1e-9, f"momentum drifted by {drift:.3g} (relative)")
        j.notes.append(f"max overlap {ov['max_overlap_R']:.3f} R_small (bound 2.00), momentum drift {drift:.1e}")
