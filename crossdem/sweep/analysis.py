"""What the sweep measures and how it judges it: a point's run measured, the Pareto front of error against
cost, the observed order of convergence, and the table of points.

The quantities swept are ``reference_dem.quantities.SWEPT``; the error of q against the converged q* is
``quantities.rel_error``: ``|q - q*| / max(|q*|, floor)``, the quantity's floor (0.01 for the strains, so
that a strain near zero does not make a huge relative error, and for fabric_a_peak; none for the stress
ratio). "Within 1 %" means this error <= ``WITHIN``. The axes (``crossdem.sweep.axes``) say which point is
the converged one and how an ensemble is read; this module holds what they share.
"""
from __future__ import annotations

import math

import numpy as np

from reference_dem import quantities as Q

WITHIN = 0.01                                     # "within 1 % of converged"
RESULT_KEYS = ("wall_time_s", "meta_wall_time_s", "prep_wall_time_s", "steps", "step_time_us", "dt", "dt_crit",
               "n_particles", "inertial_number", "lateral_force_error", "energy_balance_rel", "executable",
               "load_average_1min")             # what a completed point's result gives its row of sweep.csv


def measure_point(run, whole_protocol: bool):
    """A point's run measured in memory (``reference_dem.quantities.measure``): a branch run over its
    compression stage, a whole-protocol run (the form axis) over its last stage, cut as a branch run would be
    (series and snapshots from the end of the previous stage), so that its quantities are the comparison's."""
    return Q.measure(run, stage=None) if whole_protocol else Q.measure(run)


def lateral_force_error(run) -> float:
    """Median relative deviation of the lateral walls' mean force from their servo target (compression)."""
    try:
        st = run.meta["case"]["stages"][-1]
        lat = (run.meta.get("specimen") or {}).get("lateral", ["left", "right"])
        tgt = [st["walls"][w]["target_force"] for w in lat if st["walls"].get(w, {}).get("motion") == "servo"]
        if not tgt:
            return float("nan")
        ser = run.series[run.series.stage == st["name"]]
        nrm = {w["name"]: w["normal"] for w in run.meta["walls"]}
        f = np.mean([-(ser[f"wall_{w}_fx"] * nrm[w][0] + ser[f"wall_{w}_fy"] * nrm[w][1]).to_numpy() for w in lat],
                    axis=0)
        return float(np.median(f / np.mean(tgt) - 1.0))
    except (KeyError, IndexError, ValueError):
        return float("nan")


def pareto(costs, errors) -> list[bool]:
    """Non-dominated points: no other point is at most as costly and at most as wrong, better in one."""
    c = np.asarray(costs, float)
    e = np.asarray(errors, float)
    ok = np.isfinite(c) & np.isfinite(e)
    front = []
    for i in range(len(c)):
        if not ok[i]:
            front.append(False)
            continue
        dom = ok & (c <= c[i]) & (e <= e[i]) & ((c < c[i]) | (e < e[i]))
        front.append(not bool(dom.any()))
    return front


def observed_order(h, err, h0: float) -> tuple[float, float]:
    """Fit |q(h) - q(h0)| = C (h^p - h0^p) (the converged run h0 has an error of its own): (p, C)."""
    h, err = np.asarray(h, float), np.asarray(err, float)
    sel = np.isfinite(err) & (err > 0) & (h > h0)
    if sel.sum() < 2:
        return float("nan"), float("nan")
    h, le = h[sel] / h0, np.log(err[sel])
    best = (float("inf"), float("nan"), float("nan"))
    for p in np.arange(0.2, 4.001, 0.01):
        base = np.log(h ** p - 1.0)
        lc = float(np.mean(le - base))
        r = float(np.sum((le - base - lc) ** 2))
        if r < best[0]:
            best = (r, float(p), math.exp(lc) / h0 ** p)
    return best[1], best[2]


def point_frame(plan, results: list):
    """One row per point: axis, engine, label, status, its setting, its result (or error message), and empty
    error, converged, Pareto and cost columns for the axes to fill."""
    import pandas as pd
    rows = []
    for p, r in zip(plan.points, results):
        row = {"axis": p.axis, "engine": p.engine, "label": p.label, "status": r["status"] if r else "not run"}
        row.update({k: v for k, v in p.setting.items()})
        if r and r["status"] == "complete":
            for k in RESULT_KEYS:
                row[k] = r.get(k)
            row["warnings"] = "; ".join(r.get("warnings", []))
            for q, v in r["q"].items():
                row[q] = v
        elif r:
            row["error_message"] = r.get("error", "")
        rows.append(row)
    df = pd.DataFrame(rows) if rows else pd.DataFrame(columns=["axis", "engine", "label", "status"])
    for q in Q.SWEPT:
        if q not in df:
            df[q] = np.nan
        df[f"err_{q}"] = np.nan
    if "wall_time_s" not in df:
        df["wall_time_s"] = np.nan
    df["converged"] = False
    for q in Q.SWEPT:
        df[f"pareto_{q}"] = False
    df["cost_s"] = df["wall_time_s"]
    return df
