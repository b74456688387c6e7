"""LIGGGHTS reader: its own output (rows printed at the chunk ends, ``write_dump`` snapshots) into the
common format (see the package's docstring for how the contact forces are rebuilt)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from reference_dem.errors import ResultError

from reference_dem.results import ENERGY_COLUMNS
from reference_dem.stages import plan_stages, stage_reports

from . import strict
from .deck import PARTICLE_DUMP, contact_params, fixed_box, wall_kinds
from .energy import account
from . import walls as meshes

SLIP_TOL = 1e-12             # |kt shear| >= cap (1 - SLIP_TOL): the contact slid in its last step
VERSION_PREFIX = "LIGGGHTS (Version"


def _contact_force(P, delta, vn, vt, shear_t, shear_mag, mu, tangential):
    """The force on j as LIGGGHTS applied it: fn along n, ft along t (arrays)."""
    fn = P["kn"] * delta + P["cn"] * vn
    if P["clip"]:
        fn = np.maximum(fn, 0.0)
    if not tangential:
        return fn, np.zeros_like(fn)
    ft_el = P["kt"] * shear_t
    cap = mu * np.abs(fn)
    slid = P["kt"] * shear_mag >= cap * (1.0 - SLIP_TOL)
    ft = np.where(slid, ft_el, ft_el + P["ct"] * vt)
    return fn, ft


def read_liggghts(case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
    """Convert LIGGGHTS' native output into the common result format (reference_dem.results)."""
    from reference_dem.results import RunWriter
    from reference_dem.walls import wall_table
    d = Path(engine_dir)
    plans = plan_stages(case)
    n = case.particles.n
    if not (d / "lig_done.txt").exists():
        raise ResultError(f"{d / 'lig_done.txt'}: missing: LIGGGHTS ended without finishing its stages")
    # the stage log first: a stage that timed out with on_timeout = 'fail' fails the run (EngineFailedError)
    _, stage_rows = strict.read_csv(d / "lig_stages.csv", ["stage", "step", "reason"])
    logged = strict.stage_ends(d / "lig_stages.csv", stage_rows, plans)
    try:
        reports = stage_reports(case, logged)
    except ResultError as e:            # fewer ends than stages (an on_timeout = 'fail' stop is EngineFailedError)
        raise ResultError(f"{d / 'lig_stages.csv'}: {e}") from None
    ends = [e for e, _ in logged]
    strict.check_done(d / "lig_done.txt", ends[-1], n, len(ends) - 1, case.dt)
    cols, rows = strict.read_csv(d / "lig_series.csv")
    ser = {c: rows[:, i] for i, c in enumerate(cols)}
    need = ["step", "n_contacts", "e_kin_trans", "e_kin_rot", "sum_my", "w_walls_cum"]
    need += [f"w{k}_{c}" for k in range(len(case.walls)) for c in ("x", "y", "fx", "fy")]
    turning = [k for k, w in enumerate(case.walls) if meshes.rotating(case, w)]
    need += [f"w{k}_tq" for k in turning]
    missing = [c for c in need if c not in ser]
    if missing:
        raise ResultError(f"{d / 'lig_series.csv'}: no column {', '.join(missing)}")
    strict.check_series(d / "lig_series.csv", strict.integers(d / "lig_series.csv", ser["step"], "step"),
                        strict.series_steps(ends, case.series_every))
    strict.integers(d / "lig_series.csv", ser["n_contacts"], "n_contacts")
    snap_cols, snaps = strict.read_csv(d / "lig_snapshots.csv")
    strict.check_snapshots(d / "lig_snapshots.csv", snaps,
                           strict.snapshot_rows(ends, case.snapshot_every, plans[0].snapshot_steps if plans else ()))
    need = ["step", "stage", "code"] + [f"w{k}_{c}" for k in range(len(case.walls)) for c in ("x", "y")]
    need += [f"w{k}_{c}" for k in range(len(case.walls)) if wall_kinds(case)[k] == "servo" for c in ("ax", "ay")]
    missing = [c for c in need if c not in snap_cols]
    if missing:
        raise ResultError(f"{d / 'lig_snapshots.csv'}: no column {', '.join(missing)}")
    snaps = [dict(zip(snap_cols, r)) for r in snaps]
    pblocks = strict.read_dump(d / "lig_particles.dump", PARTICLE_DUMP.split())
    strict.check_atoms(d / "lig_particles.dump", pblocks, n)
    cblocks = strict.read_dump(d / "lig_pairs.dump", [f"c_pp[{i}]" for i in range(1, 8)])
    wblocks = (strict.read_dump(d / "lig_wallc.dump", [f"c_pw[{i}]" for i in range(1, 8)]) if case.walls else
               [(s["step"] + 1, [], None) for s in snaps])
    for name, blocks in (("lig_particles.dump", pblocks), ("lig_pairs.dump", cblocks), ("lig_wallc.dump", wblocks)):
        strict.check_frames(d / name, blocks, [s["step"] for s in snaps])
    P = contact_params(case)
    energies, energy_meta = account(case, d, ser, P, meshes.half_step_work(case, ser, ends))
    nw = len(case.walls)
    dt = case.dt
    names = [w.name for w in case.walls]
    stage_names = [st.name for st in case.stages]
    ends = np.asarray(ends)
    kinds = wall_kinds(case)
    case_text = (Path(out_dir) / "case.toml").read_text()
    meta = dict(meta)
    for key, value in (("dt", case.dt), ("n_particles", n), ("case", case.raw),      # what the completion contract
                       ("effects", {k: dict(v.params) for k, v in case.effects.items()})):   # reads (a bare meta)
        meta.setdefault(key, value)
    version = _log_version(d / "log.liggghts")
    if version:
        meta.setdefault("engine", {})["version"] = version
    if not meshes.legacy(case):     # segments: shape and end; rotating walls: "rotates" (resultfiles reads it)
        meta["walls"] = [dict(wall_table(w), **({"rotates": True} if k in turning else {}))
                         for k, w in enumerate(case.walls)]
    writer = RunWriter(out_dir, {k: v for k, v in meta.items() if k != "status"}, case_text, names,
                       rotating=tuple(names[k] for k in turning))
    nan = float("nan")

    def stage_of(step: int) -> int:
        return int(min(np.searchsorted(ends, step, side="left"), len(ends) - 1))

    for i, step in enumerate(ser["step"].astype(int)):
        row = [int(step), step * dt, stage_names[stage_of(step)]]
        for k in range(nw):
            row += [float(ser[f"w{k}_{c}"][i]) for c in ("x", "y", "fx", "fy")]
            if k in turning:
                row += [meshes.angle(case, case.walls[k], ends, int(step)), float(ser[f"w{k}_tq"][i])]
        writer.series(row + [int(round(ser["n_contacts"][i]))] + [float(energies[c][i]) for c in ENERGY_COLUMNS])
    legacy = meshes.legacy(case)
    box = None if legacy else fixed_box(case)
    for s in range(len(snaps)):
        srow = snaps[s]
        step, ks, code = int(srow["step"]), int(srow["stage"]), int(srow["code"])
        label = ("initial", "periodic", f"end of {stage_names[ks]}")[code]
        pstep, pcols, parr = pblocks[s]
        if pstep - 1 != step:       # LIGGGHTS' step 1 is the case's step 0
            raise ResultError(f"{d}: snapshot {s} is step {step} but the particle dump has step {pstep}")
        pt = {c: parr[:, i] for i, c in enumerate(pcols)}
        order = np.argsort(pt["id"])
        pt = {c: v[order] for c, v in pt.items()}
        ids = pt["id"].astype(int)
        n = len(ids)
        idx = np.full(int(ids.max()) + 1 if n else 1, -1)
        idx[ids] = np.arange(n)
        m, r = pt["mass"], pt["radius"]
        inertia = 0.5 * m * r * r
        # the step's force saw v(n-1/2) = v(n) - dt f(n) / 2m (f with gravity) and omega likewise
        vh = np.column_stack([pt["vx"] - 0.5 * dt * pt["fx"] / m, pt["vy"] - 0.5 * dt * pt["fy"] / m])
        wh = pt["omegaz"] - 0.5 * dt * pt["tqz"] / inertia
        x = np.column_stack([pt["x"], pt["y"]])
        if not legacy:
            far = meshes.past_plane_ends(case, box, x, pt["radius"], srow)
            if far:
                raise ResultError(f"{d / 'lig_particles.dump'}: snapshot {s}: {far}")
        particles = {"id": ids - 1, "x": pt["x"], "y": pt["y"], "r": r, "vx": pt["vx"], "vy": pt["vy"],
                     "omega": pt["omegaz"], "theta": np.full(n, nan)}    # no rotation angle in LIGGGHTS
        # ---- disc-disc contacts: c_pp = tag_i tag_j periodic shear(3) delta
        _, _, carr = cblocks[s]
        cons = {"i": [], "j": [], "nx": [], "ny": [], "fn": [], "ft": [], "overlap": []}
        if len(carr):
            carr = carr[carr[:, 6] > 0.0]
            ti, tj = carr[:, 0].astype(int), carr[:, 1].astype(int)
            swap = ti > tj
            a = idx[np.where(swap, tj, ti)]
            b = idx[np.where(swap, ti, tj)]
            # LIGGGHTS' shear belongs to the pair as (i, j) = (tag_i, tag_j): force on j is +kt shear
            sgn = np.where(swap, -1.0, 1.0)
            key = a * (n + 1) + b
            _, first = np.unique(key, return_index=True)       # MPI: a pair may be listed by two ranks
            sel = np.sort(first)
            a, b, sgn, carr = a[sel], b[sel], sgn[sel], carr[sel]
            dvec = x[b] - x[a]
            dist = np.hypot(dvec[:, 0], dvec[:, 1])
            nx, ny = dvec[:, 0] / dist, dvec[:, 1] / dist
            delta = carr[:, 6]
            vr = vh[a] - vh[b]
            vn = vr[:, 0] * nx + vr[:, 1] * ny
            shear = carr[:, 3:5] * sgn[:, None]
            shear_t = -shear[:, 0] * ny + shear[:, 1] * nx
            shear_mag = np.sqrt(carr[:, 3] ** 2 + carr[:, 4] ** 2 + carr[:, 5] ** 2)
            vt = -vr[:, 0] * ny + vr[:, 1] * nx
            if P["rot"]:
                vt = vt + wh[a] * (r[a] - 0.5 * delta) + wh[b] * (r[b] - 0.5 * delta)
            fn, ft = _contact_force(P, delta, vn, vt, shear_t, shear_mag, P["mu"], P["rot"])
            cons = {"i": a, "j": b, "nx": nx, "ny": ny, "fn": fn, "ft": ft, "overlap": delta}
        # ---- disc-wall contacts: c_pw = mesh tri tag shear(3) delta
        if nw and len(wblocks[s][2]):
            warr = wblocks[s][2]
            warr = warr[warr[:, 6] > 0.0]
            mesh = warr[:, 0].astype(int)
            disc = idx[warr[:, 2].astype(int)]
            order = np.lexsort((-warr[:, 6], mesh, disc))     # one row per disc and wall (the deepest)
            warr, mesh, disc = warr[order], mesh[order], disc[order]
            keep = np.ones(len(warr), bool)
            keep[1:] = (mesh[1:] != mesh[:-1]) | (disc[1:] != disc[:-1])
            warr, mesh, disc = warr[keep], mesh[keep], disc[keep]
            # each contact's own normal (disc -> wall: a segment's end point beyond its ends) and the wall's velocity
            # at its contact point (a rotating wall: omega x (Q - centre)), from the wall's position at the snapshot
            nx, ny, vw = meshes.contact_geometry(case, mesh, x[disc], r[disc], srow, ends, step,
                                                 _wall_velocities(case, kinds, srow, ks, code, dt), ks, code)
            delta = warr[:, 6]
            vr = vh[disc] - vw
            vn = vr[:, 0] * nx + vr[:, 1] * ny
            vt = -vr[:, 0] * ny + vr[:, 1] * nx
            if P["wall_tang"]:
                vt = vt + wh[disc] * (r[disc] - 0.5 * delta)
            # the wall is body j: the force on it is +kt shear (LIGGGHTS' shear is the particle's)
            shear_t = -warr[:, 3] * ny + warr[:, 4] * nx
            shear_mag = np.sqrt(warr[:, 3] ** 2 + warr[:, 4] ** 2 + warr[:, 5] ** 2)
            fn, ft = _contact_force(P, delta, vn, vt, shear_t, shear_mag, P["mu_w"], P["wall_tang"])
            order = np.lexsort((mesh, disc))
            for key, val in (("i", disc), ("j", -(mesh + 1)), ("nx", nx), ("ny", ny), ("fn", fn), ("ft", ft),
                             ("overlap", delta)):
                cons[key] = np.concatenate([np.asarray(cons[key], dtype=float), val[order]])
        cons = {k: np.asarray(v) for k, v in cons.items()}
        cons["i"] = cons["i"].astype(int)
        cons["j"] = cons["j"].astype(int)
        writer.snapshot(step, step * dt, stage_names[ks], label, particles, cons)
    run = meta.get("engine_run", {})
    steps = int(ser["step"][-1])
    wall = run.get("wall_time_s", nan)
    writer.finish("complete", steps=steps, t_end=steps * dt, wall_time_s=wall,
                  step_time_us=1e6 * wall / max(steps, 1), stages=reports, energy=energy_meta)
    return writer.meta


def _wall_velocities(case, kinds, srow, ks: int, code: int, dt: float) -> np.ndarray:
    """Velocity of each wall in the step that ended at this snapshot (what its contacts' dashpots saw)."""
    st = case.stages[ks]
    v = np.zeros((len(case.walls), 2))
    for k, w in enumerate(case.walls):
        m = st.walls[w.name]
        if kinds[k] == "servo":
            # the window holds the points of steps n-1 and n: v = (p(n) - p(n-1)) / dt
            v[k] = [2.0 * (srow[f"w{k}_x"] - srow[f"w{k}_ax"]) / dt, 2.0 * (srow[f"w{k}_y"] - srow[f"w{k}_ay"]) / dt]
        elif code == 0:           # the first step (to t = 0) ran with the wall's own motion, as the reference's F(0)
            v[k] = w.motion.velocity if w.motion.kind == "velocity" else (0.0, 0.0)
        elif m.kind == "velocity":
            v[k] = m.velocity
    return v


def _log_version(path: Path) -> str | None:
    try:
        with open(path, errors="replace") as fh:
            for line in fh:
                if line.startswith(VERSION_PREFIX):
                    return line.strip()
    except OSError:
        return None
    return None

