"""The completion contract: when a run directory of the common result format may be called 'complete'.

``verify(run_dir, meta)`` reads the written common files (series, snapshots, particles, contacts) the
same way for every engine and returns the problems found, one line each, naming the file, the step or
snapshot and the disc where there is one. ``RunWriter.finish('complete')`` calls it: any problem makes
the run 'failed' (its first problem is the error). What it asks:

- whole: every file has its header and every row its fields (a row cut mid-line, a file cut after its
  last end of line, a merged row: named by line); every number parses (a clear problem, no traceback);
- every stage of the case reached its end: ``meta['stages']`` holds one report per stage of
  ``meta['case']``, a stage that ended on its duration ran ceil(duration / dt) steps, one that met its
  criteria ran at most that; the series has the stage-end row of every stage (a series that stops at
  half a stage's duration is named), starts at step 0, ends at ``meta['steps']``, and has no gap
  longer than ``series_every``; the snapshots hold 'initial' and every 'end of <stage>' at its step;
- every snapshot holds every body: ``n_particles`` rows, each id 0 .. n-1 once; contacts name discs
  and walls that exist;
- finite: every value finite, except an energy column or theta that is NaN in every row (a term the
  engine does not give); NaN after finite values (a blow-up) and inf are problems;
- bodies inside the domain's reach (``reach``): for each plane wall k (unit normal n_k into the domain),
  x . n_k >= min(min over the series of p_k . n_k, min over the initial bodies of x . n_k) - r_max - j_k,
  j_k the wall's largest move between two series rows; and inside the box of the initial bodies
  (x +- r) and the wall points over the run (a segment's, two-sided: +- its length), grown on every side
  by V T + g T^2 / 2 + 2 r_max, where
  T is the run's duration, V = sqrt(2 E_in / m_min) + 2 v_wall,max, E_in = E_kin(0) + E_spring(0) +
  max(0, W_walls) + max(0, W_gravity) over the run (an unknown W_gravity: M g (H + g T^2 / 2), H the
  box's height; an unknown W_walls: only the 2 v_wall,max term);
- energy not created beyond a stated bound (``energy_problem``), at every series row where the terms
  are known: E_kin + E_spring - E_0 <= W_gravity + W_walls + tol and, where every dissipation term is
  known, the balance error E - E_0 - W + D <= tol and each dissipation term >= -tol, with
  tol = BOUND_REL x scale + floor: scale the running maximum of |E_0|, E, |W_gravity|, |W_walls|, D
  (the reference's ``energy_scale``), floor the spring energy of an overlap of FLOOR_OVERLAP x r_min on
  every disc (the reference's runaway floor; 0 without a normal spring). A NaN term is unknown, never a
  pass: a missing spring energy drops out (it is >= 0, so the check stays sound but weaker; E_0 then
  takes 1/2 kn overlap^2 of the first snapshot's contacts, or the run is not checked), a missing
  W_walls is 0 when no wall moved, a missing W_gravity is 0 without gravity; otherwise the row is not
  checked. ``report['energy']`` says which checks ran on how many rows and which terms were unknown.

BOUND_REL = 0.05: measured on the shipped cases (cases/*.toml, cases/hard/*.toml, biaxial46) with the
reference, the largest balance error above the floor is 5.3e-4 of the scale (05c_wall_impact_6x) and
E - E_0 - W never exceeds the floor (largest: -1.1e-5 of the scale); the forced impact at dt = 1e-3
creates 0.80 of its scale.

The files are read by ``resultfiles.read_table``, the strict reader ``load_run`` uses too.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import ResultError
from .resultfiles import TEXT_COLUMNS, read_table, tables

BOUND_REL = 0.05          # energy created above this share of the run's energy scale (+ floor): a blow-up
FLOOR_OVERLAP = 0.01      # floor: spring energy of an overlap of this fraction of r_min on every disc
MAX_LISTED = 20           # problems kept in meta['problems']
REQUIRED_META = {"dt": "the time step", "n_particles": "the bodies every snapshot holds",
                 "walls": "the walls of the series", "stages": "the report of each stage's end",
                 "steps": "the run's last step"}
INT_COLUMNS = {"series": ("step",), "snapshots": ("snapshot", "step"), "particles": ("snapshot", "id"),
               "contacts": ("snapshot", "i", "j")}


# ----------------------------------------------------------------------------- the contract
def verify(run_dir, meta: dict, report: dict | None = None) -> list[str]:
    """The problems of a finished run's common files (see the module's docstring); [] when it is complete.
    ``report`` (a dict) receives what was checked (``report['energy']``: checks, rows, unknown terms)."""
    report = {} if report is None else report
    problems = [f"meta.json: no '{k}' ({why})" for k, why in REQUIRED_META.items() if meta.get(k) is None]
    if not (meta.get("case") or {}).get("stages"):
        problems.append("meta.json: no 'case' with its stages (what the run had to reach)")
    if problems:
        return problems
    frames = {}
    from .results import result_path
    for k, (f, cols, text) in tables(meta).items():
        path = result_path(run_dir, f)
        try:
            frames[k] = read_table(path, cols, text, label=path.name)
        except ResultError as e:
            problems.append(str(e))
    if problems:
        return problems
    ser, snaps, parts, cons = (frames[k] for k in ("series", "snapshots", "particles", "contacts"))
    _integers(frames, problems)
    if problems:
        return problems
    _finite(frames, meta, problems)
    _stages(meta, ser, snaps, problems)
    n = _bodies(meta, snaps, parts, cons, problems)
    if n and not problems:
        report["energy"] = _energy(meta, ser, snaps, parts, cons, problems)     # the cause first, then where
        _reach(meta, ser, snaps, parts, problems, report)
    return problems


def _add(problems, first: str, more: int) -> None:
    problems.append(first + (f" (and {more} more)" if more > 0 else ""))


def _integers(frames, problems) -> None:
    for k, cols in INT_COLUMNS.items():
        df = frames[k]
        for c in cols:
            v = df[c].to_numpy(dtype=float)
            bad = ~np.isfinite(v) | (v != np.round(v))
            if bad.any():
                r = int(np.flatnonzero(bad)[0])
                _add(problems, f"{k}.csv: line {r + 2}, column '{c}' = {float(v[r])!r}: not an integer", int(bad.sum()) - 1)


def _finite(frames, meta, problems) -> None:
    from .results import ENERGY_COLUMNS
    unknown_ok = {"series": set(ENERGY_COLUMNS), "particles": {"theta"}}
    for k, df in frames.items():
        text = TEXT_COLUMNS.get(k, ())
        where = "step" if k in ("series", "snapshots") else "snapshot"
        for c in df.columns:
            if c in text:
                continue
            v = df[c].to_numpy(dtype=float)
            fin = np.isfinite(v)
            if fin.all() or (c in unknown_ok.get(k, ()) and np.isnan(v).all()):
                continue                      # all NaN: a term the engine does not give (unknown, checked nowhere)
            bad = ~fin
            r = int(np.flatnonzero(bad)[0])
            at = f"{where} {int(df[where].iloc[r])}"
            disc = f", disc {int(df['id'].iloc[r])}" if k == "particles" else (
                f", contact {int(df['i'].iloc[r])}-{int(df['j'].iloc[r])}" if k == "contacts" else "")
            why = ("NaN after finite values" if fin[:r].any() else "NaN") if np.isnan(v[r]) else f"{float(v[r])!r}"
            hot = _hottest(meta, frames["snapshots"], frames["particles"], int(df.step.iloc[r])) if k == "series" else ""
            _add(problems, f"{k}.csv at {at}{disc}: {c} is {why}: not finite{hot}", int(bad.sum()) - 1)


def _stage_plan(meta) -> list[tuple[str, int, bool, int]]:
    """(name, steps at its duration, has criteria, check_every) of each stage of ``meta['case']``."""
    dt = float(meta["dt"])
    out = []
    for st in (meta.get("case") or {}).get("stages") or []:
        n = int(math.ceil(float(st["duration"]) / dt - 1e-9))
        out.append((str(st["name"]), n, bool(st.get("until")), int(st.get("check_every", 100))))
    return out


def _stages(meta, ser, snaps, problems) -> None:
    plan = _stage_plan(meta)
    reps = meta.get("stages")
    if not isinstance(reps, list):
        problems.append("meta.json: no 'stages' (the report of each stage's end)")
        return
    if len(reps) != len(plan):
        problems.append(f"meta.json: {len(reps)} stage reports for the case's {len(plan)} stages "
                        f"({', '.join(p[0] for p in plan)})")
    steps = ser.step.to_numpy(dtype=np.int64)
    stage_col = ser.stage.astype(str).to_numpy()
    if len(steps) == 0:
        problems.append("series.csv: no rows")
        return
    first = int(meta.get("start_step") or 0)         # a run that continues a saved run (history = continue)
    if steps[0] != first:
        problems.append(f"series.csv: the first row is at step {steps[0]}, not step {first}")
    if np.any(np.diff(steps) <= 0):
        r = int(np.flatnonzero(np.diff(steps) <= 0)[0])
        problems.append(f"series.csv at step {steps[r + 1]}: steps not increasing (after step {steps[r]})")
    every = (meta.get("case") or {}).get("output", {}).get("series_every")
    if every and len(steps) > 1 and np.max(np.diff(steps)) > int(every):
        r = int(np.argmax(np.diff(steps)))
        problems.append(f"series.csv: no row from step {steps[r]} to step {steps[r + 1]} (series_every = {every})")
    snap_steps = snaps.step.to_numpy(dtype=np.int64)
    labels = snaps.label.astype(str).to_numpy()
    if not len(snap_steps) or snap_steps[0] != first or labels[0] != "initial":
        problems.append(f"snapshots.csv: no 'initial' snapshot at step {first} first")
    dt = float(meta["dt"])
    end = first
    for k, (name, n, until, check_every) in enumerate(plan):
        if k >= len(reps):
            problems.append(f"meta.json: stage '{name}' has no report: it never reached its end")
            break
        rep = reps[k]
        s, reason = int(rep.get("steps", -1)), str(rep.get("reason", ""))
        if rep.get("name") != name:
            problems.append(f"meta.json: stage report {k} is '{rep.get('name')}', the case's stage is '{name}'")
        if reason.startswith("criteria met"):
            if not until or not 0 < s <= n:
                problems.append(f"meta.json: stage '{name}' met criteria after {s} steps (limit {n}, "
                                f"criteria {'given' if until else 'none'})")
        elif reason.startswith("duration"):
            if s != n:
                problems.append(f"meta.json: stage '{name}' ended on its duration after {s} steps, not {n} "
                                f"(ceil(duration / dt))")
        else:
            problems.append(f"meta.json: stage '{name}' ended for an unknown reason {reason!r}")
        end += max(s, 0)
        t_end = end * dt
        rows = np.flatnonzero(steps == end)
        if not len(rows):
            last = int(steps[-1])
            problems.append(f"series.csv ends at step {last} (t = {last * dt:.6g} s) but stage '{name}' ends at "
                            f"step {end} (t = {t_end:.6g} s): no row at its end" if last < end else
                            f"series.csv: no row at step {end}, the end of stage '{name}'")
        elif stage_col[rows[0]] != name:
            problems.append(f"series.csv at step {end}: stage '{stage_col[rows[0]]}', expected '{name}' (its end)")
        elif abs(float(ser.t.iloc[rows[0]]) - t_end) > 0.5 * dt:
            problems.append(f"series.csv at step {end}: t = {float(ser.t.iloc[rows[0]]):.9g} s, expected "
                            f"{t_end:.9g} s (step x dt)")
        if not np.any((snap_steps == end) & (labels == f"end of {name}")):
            problems.append(f"snapshots.csv: no snapshot 'end of {name}' at step {end} (the end of stage '{name}')")
    if plan and len(reps) >= len(plan):
        if int(steps[-1]) != end:
            problems.append(f"series.csv ends at step {int(steps[-1])}, the stages end at step {end}")
        if meta.get("steps") is not None and int(meta["steps"]) != end:
            problems.append(f"meta.json: steps = {meta['steps']}, the stages end at step {end}")


def _bodies(meta, snaps, parts, cons, problems) -> int:
    n = int(meta.get("n_particles") or 0)
    if n <= 0:
        problems.append("meta.json: no n_particles")
        return 0
    ids = snaps.snapshot.to_numpy(dtype=np.int64)
    if len(np.unique(ids)) != len(ids) or np.any(np.diff(ids) <= 0):
        problems.append("snapshots.csv: snapshot numbers not increasing")
    if np.any(np.diff(snaps.step.to_numpy(dtype=np.int64)) < 0):
        problems.append("snapshots.csv: steps decrease")
    step_of = dict(zip(ids.tolist(), snaps.step.to_numpy(dtype=np.int64).tolist()))
    ps, pid = parts.snapshot.to_numpy(dtype=np.int64), parts.id.to_numpy(dtype=np.int64)
    stray = ~np.isin(ps, ids)
    if stray.any():
        r = int(np.flatnonzero(stray)[0])
        _add(problems, f"particles.csv: line {r + 2} belongs to snapshot {ps[r]}, which snapshots.csv does not "
             "list", int(stray.sum()) - 1)
    out = (pid < 0) | (pid >= n)
    if out.any():
        r = int(np.flatnonzero(out)[0])
        _add(problems, f"particles.csv snapshot {ps[r]}: disc {pid[r]} does not exist ({n} discs)", int(out.sum()) - 1)
    counts = {}
    if len(ps):
        order = np.lexsort((pid, ps))
        key_s, key_i = ps[order], pid[order]
        dup = (key_s[1:] == key_s[:-1]) & (key_i[1:] == key_i[:-1])
        if dup.any():
            r = int(np.flatnonzero(dup)[0])
            _add(problems, f"particles.csv snapshot {key_s[r]} (step {step_of.get(int(key_s[r]), '?')}): disc "
                 f"{key_i[r]} listed twice", int(dup.sum()) - 1)
        u, c = np.unique(ps, return_counts=True)
        counts = dict(zip(u.tolist(), c.tolist()))
    short = [k for k in ids.tolist() if counts.get(k, 0) != n]
    if short:
        k = short[0]
        have = set(pid[ps == k].tolist())
        missing = sorted(set(range(n)) - have)
        what = (f"disc {missing[0]} missing" + (f" ({len(missing)} discs missing)" if len(missing) > 1 else "")
                if missing else "extra rows")
        _add(problems, f"particles.csv snapshot {k} (step {step_of[k]}): {what}: {counts.get(k, 0)} rows for {n} "
             "discs", len(short) - 1)
    nw = len(meta.get("walls") or [])
    ci, cj, cs = (cons[c].to_numpy(dtype=np.int64) for c in ("i", "j", "snapshot"))
    bad = (ci < 0) | (ci >= n) | (cj >= n) | (cj < -nw) | (ci == cj) | ~np.isin(cs, ids)
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        _add(problems, f"contacts.csv snapshot {cs[r]}: contact {ci[r]}-{cj[r]} names a disc or wall that does not "
             f"exist ({n} discs, {nw} walls) or a snapshot not listed", int(bad.sum()) - 1)
    return 0 if problems else n


def _masses(meta, parts):
    r = parts.r.to_numpy(dtype=float)
    m = float(meta.get("density") or 0.0) * np.pi * r * r * float(meta.get("thickness") or 0.0)
    return m, 0.5 * m * r * r


def _effect(meta, name, key, default=0.0) -> float:
    try:
        return float((meta.get("effects") or {}).get(name, {}).get(key, default))
    except (TypeError, ValueError):
        return default


def _walls(meta, ser):
    """Wall points (rows x walls x 2) and unit normals (walls x 2) from the series and meta.walls."""
    walls = meta.get("walls") or []
    pts = np.stack([ser[[f"wall_{w['name']}_x", f"wall_{w['name']}_y"]].to_numpy(dtype=float) for w in walls],
                   axis=1) if walls else np.zeros((len(ser), 0, 2))
    nrm = np.array([w["normal"] for w in walls], dtype=float).reshape(len(walls), 2)
    nrm = nrm / np.maximum(np.hypot(nrm[:, 0], nrm[:, 1]), 1e-300)[:, None]
    return pts, nrm


def _reach(meta, ser, snaps, parts, problems, report) -> None:
    first = int(snaps.snapshot.iloc[0])
    p0 = parts[parts.snapshot == first]
    m0, i0 = _masses(meta, p0)
    r_max = float(parts.r.max())
    pts, nrm = _walls(meta, ser)
    t = ser.t.to_numpy(dtype=float)
    T = float(t[-1] - t[0])
    g = abs(_effect(meta, "gravity", "g"))
    x0 = p0[["x", "y"]].to_numpy(dtype=float)
    rr0 = p0.r.to_numpy(dtype=float)
    lo = (x0 - rr0[:, None]).min(axis=0)
    hi = (x0 + rr0[:, None]).max(axis=0)
    if pts.shape[1]:
        lo = np.minimum(lo, pts.reshape(-1, 2).min(axis=0))
        hi = np.maximum(hi, pts.reshape(-1, 2).max(axis=0))
    for k, w in enumerate(meta.get("walls") or []):     # a segment lies within its length of its point A
        if w.get("shape") == "segment":
            length = math.hypot(w["end"][0] - w["point"][0], w["end"][1] - w["point"][1])
            lo = np.minimum(lo, pts[:, k].min(axis=0) - length)
            hi = np.maximum(hi, pts[:, k].max(axis=0) + length)
    dts = np.diff(t)
    v_wall = 0.0
    if pts.shape[1] and len(t) > 1:
        moves = np.hypot(*np.moveaxis(np.diff(pts, axis=0), 2, 0))          # rows-1 x walls
        v_wall = float(np.max(moves / np.maximum(dts, 1e-300)[:, None], initial=0.0))
    v0 = p0[["vx", "vy"]].to_numpy(dtype=float)
    e_in = float(np.sum(0.5 * m0 * np.sum(v0 * v0, axis=1) + 0.5 * i0 * p0.omega.to_numpy(dtype=float) ** 2))
    s0 = float(ser.e_spring_n.iloc[0] + ser.e_spring_t.iloc[0])
    e_in += s0 if math.isfinite(s0) else 0.0
    ww = ser.w_walls.to_numpy(dtype=float)
    e_in += max(0.0, float(np.nanmax(ww))) if np.isfinite(ww).any() else 0.0
    wg = ser.w_gravity.to_numpy(dtype=float)
    if np.isfinite(wg).any():
        e_in += max(0.0, float(np.nanmax(wg)))
    elif g:
        e_in += float(np.sum(m0)) * g * (float(hi[1] - lo[1]) + 0.5 * g * T * T)
    m_min = float(np.min(m0)) if len(m0) and np.min(m0) > 0 else 0.0
    speed = (math.sqrt(2.0 * e_in / m_min) if m_min else math.inf) + 2.0 * v_wall
    grow = speed * T + 0.5 * g * T * T + 2.0 * r_max
    box_lo, box_hi = lo - grow, hi + grow
    report["reach"] = {"box": [float(box_lo[0]), float(box_lo[1]), float(box_hi[0]), float(box_hi[1])],
                       "speed_bound_m_s": speed, "duration_s": T}
    xy = parts[["x", "y"]].to_numpy(dtype=float)
    out = np.any((xy < box_lo) | (xy > box_hi), axis=1)
    walls = meta.get("walls") or []
    beyond = np.zeros(len(xy))
    which = np.full(len(xy), -1)
    for k in range(pts.shape[1]):
        if walls[k].get("shape") == "segment":           # two-sided: discs on either side; the box bounds them
            continue
        along = pts[:, k] @ nrm[k]
        jump = float(np.max(np.abs(np.diff(along)), initial=0.0))
        limit = min(float(along.min()), float((x0 @ nrm[k]).min())) - r_max - jump
        d = limit - xy @ nrm[k]
        worse = d > beyond
        beyond[worse], which[worse] = d[worse], k
    bad = out | (which >= 0)
    if not bad.any():
        return
    r = int(np.flatnonzero(bad)[0])
    k = int(parts.snapshot.iloc[r])
    step = int(snaps.step[snaps.snapshot == k].iloc[0])
    where = (f"beyond wall '{walls[which[r]]['name']}' by {beyond[r]:.3g} m (its outermost position over the run "
             f"+ r_max + its largest move between series rows)" if which[r] >= 0 else
             f"outside [{box_lo[0]:.3g}, {box_hi[0]:.3g}] x [{box_lo[1]:.3g}, {box_hi[1]:.3g}] m (the initial "
             f"discs and walls grown by V T + g T^2/2 + 2 r_max, V = {speed:.3g} m/s)")
    _add(problems, f"particles.csv snapshot {k} at step {step}: disc {int(parts.id.iloc[r])} at ({xy[r, 0]:.4g}, "
         f"{xy[r, 1]:.4g}) m is outside the domain's reach: {where}", int(bad.sum()) - 1)


def energy_problem(created: float, balance: float | None, dissipation: dict, scale: float, floor: float):
    """The energy account of one row: None when it holds, else (what, amount J, tolerance J).
    ``created`` = E_kin + E_spring - E_0 - W_gravity - W_walls (spring left out where unknown); ``balance`` the
    balance error E - E_0 - W + D where every term is known (else None); ``dissipation`` name -> J (known ones)."""
    tol = BOUND_REL * scale + floor
    if not math.isfinite(created) or created > tol:
        return "energy created: E_kin + E_spring - E_0 - W_gravity - W_walls", created, tol
    if balance is not None and (not math.isfinite(balance) or balance > tol):
        return "energy account: E - E_0 - W + D", balance, tol
    for name, d in dissipation.items():
        if not math.isfinite(d) or d < -tol:
            return f"negative dissipation {name}", d, tol
    return None


def _energy(meta, ser, snaps, parts, cons, problems) -> dict:
    cols = {c: ser[c].to_numpy(dtype=float) for c in
            ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls", "d_dashpot",
             "d_slip", "d_break")}
    rows = len(ser)
    known = {c: bool(np.isfinite(v).all()) for c, v in cols.items()}
    unknown = [c for c, k in known.items() if not k]
    zero = np.zeros(rows)
    if not known["w_walls"]:
        pts, _ = _walls(meta, ser)
        if pts.shape[1] == 0 or np.all(pts == pts[:1]):
            cols["w_walls"], known["w_walls"] = zero, True          # no wall moved: no work
    if not known["w_gravity"] and not _effect(meta, "gravity", "g"):
        cols["w_gravity"], known["w_gravity"] = zero, True
    out = {"checked": [], "unknown_terms": unknown, "bound_rel": BOUND_REL, "rows": rows}
    if not (known["e_kin_trans"] and known["w_walls"] and known["w_gravity"]):
        out["note"] = "not checked: kinetic energy or the work of gravity or walls unknown"
        return out
    kin = cols["e_kin_trans"] + (cols["e_kin_rot"] if known["e_kin_rot"] else 0.0)
    spring_known = known["e_spring_n"] and known["e_spring_t"]
    spring = cols["e_spring_n"] + cols["e_spring_t"] if spring_known else zero
    first = int(snaps.snapshot.iloc[0])
    e0 = kin[0] + (spring[0] if spring_known else _spring0(meta, cons[cons.snapshot == first]))
    if not math.isfinite(e0):
        out["note"] = "not checked: the initial spring energy is unknown"
        return out
    e = kin + spring
    w = cols["w_gravity"] + cols["w_walls"]
    diss_known = [c for c in ("d_dashpot", "d_slip", "d_break") if known[c]]
    all_diss = len(diss_known) == 3 and spring_known and known["e_kin_rot"]
    d = sum((cols[c] for c in diss_known), zero)
    if meta.get("start_step"):          # history = continue: the account runs on from the saved run's; from row 0
        w, d = w - w[0], d - d[0]
    scale = np.maximum.accumulate(np.maximum.reduce([np.full(rows, abs(e0)), np.abs(e), np.abs(cols["w_gravity"]),
                                                     np.abs(cols["w_walls"]), np.abs(d)]))
    kn = _effect(meta, "normal_spring", "kn")
    n = int(meta["n_particles"])
    floor = 0.5 * kn * (FLOOR_OVERLAP * float(parts.r.min())) ** 2 * n
    created = e - e0 - w
    balance = created + d
    out.update(floor_J=floor, checked=["creation: E_kin" + (" + E_kin_rot" if known["e_kin_rot"] else "")
                                       + (" + E_spring" if spring_known else "") + " - E_0 <= W_gravity + W_walls + tol"]
               + (["balance: E - E_0 - W + D <= tol"] if all_diss else [])
               + [f"{c} >= -tol" for c in diss_known])
    tol = np.maximum(BOUND_REL * scale + floor, 1e-300)
    out["max_created_over_tol"] = float(np.max(created / tol))
    if all_diss:
        out["max_balance_over_tol"] = float(np.max(balance / tol))
    for r in range(rows):
        bad = energy_problem(float(created[r]), float(balance[r]) if all_diss else None,
                             {c: float(cols[c][r]) for c in diss_known}, float(scale[r]), floor)
        if bad is None:
            continue
        what, amount, tl = bad
        step = int(ser.step.iloc[r])
        problems.append(f"series.csv: energy runaway at step {step} (t = {float(ser.t.iloc[r]):.6g} s): {what} = "
                        f"{amount:.3g} J "
                        f"exceeds the bound {tl:.3g} J ({BOUND_REL:g} x {float(scale[r]):.3g} J + floor {floor:.3g} J)"
                        + _hottest(meta, snaps, parts, step))
        break
    return out


def _spring0(meta, cons0) -> float:
    """The initial spring energy from the first snapshot's overlaps (0 without any; NaN when it has overlaps
    and the normal spring is not the total form with a known kn)."""
    ov = cons0.overlap.to_numpy(dtype=float)
    ov = ov[ov > 0]
    if not len(ov):
        return 0.0
    ns = (meta.get("effects") or {}).get("normal_spring", {})
    if ns.get("form", "total") != "total" or not ns.get("kn"):
        return math.nan
    return float(0.5 * float(ns["kn"]) * np.sum(ov * ov))


def _hottest(meta, snaps, parts, step: int) -> str:
    """'; disc K carries X J of kinetic energy at snapshot S (step N)': the first snapshot at or after ``step``
    (else the last), the disc with the largest kinetic energy there."""
    later = snaps[snaps.step >= step]
    row = later.iloc[0] if len(later) else snaps.iloc[-1]
    p = parts[parts.snapshot == int(row.snapshot)]
    if not len(p):
        return ""
    m, inertia = _masses(meta, p)
    with np.errstate(over="ignore", invalid="ignore"):
        ke = 0.5 * m * (p.vx.to_numpy(dtype=float) ** 2 + p.vy.to_numpy(dtype=float) ** 2) \
            + 0.5 * inertia * p.omega.to_numpy(dtype=float) ** 2
    ke = np.where(np.isnan(ke), np.inf, ke)
    k = int(np.argmax(ke))
    return (f"; disc {int(p.id.iloc[k])} carries {ke[k]:.3g} J of kinetic energy at snapshot {int(row.snapshot)} "
            f"(step {int(row.step)})")
