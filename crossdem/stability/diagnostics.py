"""What the checks measure in a run, read from the common result format only (``reference_dem.results``),
so that every engine is judged by the same code.

Energies per snapshot and per series row, non-finite values, discs outside the box or with a centre
inside another disc, overlaps (reported and geometric), steps per stage and how each stage ended,
the energy balance where an engine keeps an account.
"""
from __future__ import annotations

import math

import numpy as np


def masses(case) -> tuple[np.ndarray, np.ndarray]:
    m = case.mass()
    return m, 0.5 * m * case.particles.r ** 2


def nonfinite_data(run) -> list[str]:
    """Columns of a run's data where a NaN or an infinity appeared: any inf, or NaN in a column that
    also holds numbers (a column that is NaN throughout is one the engine does not provide, e.g. the
    energy account of an external engine)."""
    bad = []
    frames = ((run.particles, ("x", "y", "vx", "vy", "omega")), (run.contacts, ("fn", "ft", "overlap")),
              (run.series, tuple(c for c in run.series.columns if c.startswith(("e_", "w_", "d_", "wall_")))))
    for frame, cols in frames:
        for c in cols:
            if c not in frame or not len(frame):
                continue
            a = frame[c].to_numpy(dtype=float)
            nan = np.isnan(a)
            if np.isinf(a).any() or (nan.any() and not nan.all()):
                bad.append(c)
    return bad


def kinetic(run) -> np.ndarray:
    s = run.series
    return (s.e_kin_trans.fillna(0.0) + s.e_kin_rot.fillna(0.0)).to_numpy()


def snapshot_energy(run, case) -> tuple[np.ndarray, np.ndarray]:
    """(steps, E) per snapshot: kinetic + 1/2 Kn delta^2 over contacts + m g y, from particles and contacts."""
    p, c = run.particles, run.contacts
    m, inertia = masses(case)
    ids = p.id.to_numpy(dtype=int)
    ke = 0.5 * m[ids] * (p.vx ** 2 + p.vy ** 2) + 0.5 * inertia[ids] * p.omega.fillna(0.0) ** 2
    g = case.param("gravity", "g") if case.has("gravity") else 0.0
    e = ke + m[ids] * g * p.y
    per = e.groupby(p.snapshot).sum()
    kn = case.param("normal_spring", "kn")
    if len(c):
        per = per.add((0.5 * kn * c.overlap ** 2).groupby(c.snapshot).sum(), fill_value=0.0)
    steps = run.snapshots.set_index("snapshot").loc[per.index, "step"].to_numpy()
    return steps, per.to_numpy()


def wall_points(run, case, step: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point, normal) of every wall at a step (from the series; the case's for a run without rows)."""
    s = run.series
    k = int(np.searchsorted(s.step.to_numpy(), step, side="right")) - 1
    out = []
    for w in case.walls:
        if k >= 0 and f"wall_{w.name}_x" in s:
            pt = np.array([s[f"wall_{w.name}_x"].iloc[k], s[f"wall_{w.name}_y"].iloc[k]], dtype=float)
        else:
            pt = np.array(w.point, dtype=float)
        out.append((pt, np.array(w.normal, dtype=float)))
    return out


def box_clearance(run, case) -> dict:
    """Smallest signed distance of a disc centre from a wall, in radii (< 0: the centre is outside), and
    where it happened; with the snapshot step of the last snapshot."""
    worst = (math.inf, None, None, None)
    if not case.walls:
        return {"min_wall_clearance_R": math.inf}
    for snap, grp in run.particles.groupby("snapshot"):
        step = int(run.snapshots.step[run.snapshots.snapshot == snap].iloc[0])
        xy = grp[["x", "y"]].to_numpy(dtype=float)
        r = grp.r.to_numpy(dtype=float)
        for (pt, n), w in zip(wall_points(run, case, step), case.walls):
            d = ((xy - pt) @ n) / r
            d = np.where(np.isfinite(d), d, -np.inf)
            k = int(np.argmin(d))
            if d[k] < worst[0]:
                worst = (float(d[k]), int(grp.id.iloc[k]), w.name, step)
    return {"min_wall_clearance_R": worst[0], "at_disc": worst[1], "at_wall": worst[2], "at_step": worst[3]}


def centre_inside(run) -> dict:
    """Smallest centre distance over the larger radius of each pair (< 1: a centre inside the other disc)."""
    worst = math.inf
    for _, grp in run.particles.groupby("snapshot"):
        if len(grp) < 2:
            continue
        xy = grp[["x", "y"]].to_numpy(dtype=float)
        r = grp.r.to_numpy(dtype=float)
        d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        rm = np.maximum(r[:, None], r[None, :])
        ratio = d / rm
        np.fill_diagonal(ratio, np.inf)
        ratio[np.isnan(ratio)] = -np.inf          # a non-finite position counts as the worst case
        worst = min(worst, float(ratio.min()))
    return {"min_centre_dist_over_Rmax": worst}


def overlaps(run, case) -> dict:
    """Largest and mean contact overlap over the smaller radius of the pair (walls: the disc's radius)."""
    c = run.contacts
    if not len(c):
        return {"max_overlap_R": 0.0}
    r = np.asarray(case.particles.r)
    i, j = c.i.to_numpy(dtype=int), c.j.to_numpy(dtype=int)
    rr = np.where(j >= 0, np.minimum(r[i], r[np.maximum(j, 0)]), r[i])
    rel = c.overlap.to_numpy(dtype=float) / rr
    k = int(np.nanargmax(np.where(np.isfinite(rel), rel, np.inf)))
    return {"max_overlap_R": float(rel[k]), "max_overlap_m": float(c.overlap.iloc[k]),
            "max_overlap_step": int(run.snapshots.step[run.snapshots.snapshot == c.snapshot.iloc[k]].iloc[0])}


def wall_geometry(run, case) -> dict:
    """The overlap an engine reports for each wall contact against the geometric one, R - (x - p).n
    (signed: it keeps growing when the centre is past the wall line); and the deepest geometric
    penetration of any disc into any wall, contact or not."""
    p = run.particles.merge(run.snapshots[["snapshot", "step"]], on="snapshot")
    worst_geo, worst_mis, at = 0.0, 0.0, None
    reported = {(int(s_), int(i), int(j)): ov for s_, i, j, ov in
                zip(run.contacts.snapshot, run.contacts.i, run.contacts.j, run.contacts.overlap) if j < 0}
    for snap, grp in p.groupby("snapshot"):
        step = int(grp.step.iloc[0])
        xy = grp[["x", "y"]].to_numpy(dtype=float)
        r = grp.r.to_numpy(dtype=float)
        ids = grp.id.to_numpy(dtype=int)
        for k, (pt, n) in enumerate(wall_points(run, case, step)):
            geo = r - (xy - pt) @ n
            worst_geo = max(worst_geo, float(np.max(geo / r)))
            for d, g, rr in zip(ids, geo, r):
                if g > 0:
                    rep_ov = reported.get((int(snap), int(d), -k - 1), 0.0)
                    mis = abs(rep_ov - g) / rr
                    if mis > worst_mis:
                        worst_mis, at = mis, {"step": step, "disc": int(d), "wall": case.walls[k].name,
                                              "reported_R": rep_ov / rr, "geometric_R": g / rr}
    return {"max_geometric_overlap_R": worst_geo, "overlap_mismatch_R": worst_mis, "mismatch_at": at}


def stage_steps(run) -> dict:
    """Steps run in each stage, from the series (the last row of a stage is written at its end)."""
    s = run.series
    out, prev = {}, 0
    for name in dict.fromkeys(s.stage.dropna()):
        last = int(s.step[s.stage == name].max())
        out[name] = last - prev
        prev = last
    return out


def ended_by_criteria(run, case) -> tuple[bool, dict]:
    steps = stage_steps(run)
    figs, ok = {}, True
    for st in case.stages:
        limit = int(math.ceil(st.duration / case.dt - 1e-9))
        n = steps.get(st.name)
        figs[f"steps_{st.name}"] = n
        if not st.until:
            continue
        if n is None or n >= limit:
            ok = False
            figs[f"{st.name}_ended_by"] = "duration"
        else:
            figs[f"{st.name}_ended_by"] = "criteria"
    return ok, figs


def balance(run) -> float | None:
    """Largest |energy balance error| over the energy scale, where the engine keeps an account."""
    e = run.series.e_balance_error.to_numpy(dtype=float)
    if not len(e) or not np.isfinite(e).all():
        return None
    rel = (run.meta.get("energy") or {}).get("balance_error_rel")
    scale = abs(run.meta["energy"]["balance_error_J"] / rel) if rel else None
    if not scale or not math.isfinite(scale):
        return None
    return float(np.max(np.abs(e)) / scale)
