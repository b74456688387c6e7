"""The strict reader of a YADE run (the generated script's native CSVs, adapters/yade_control.py) into
the common result format.

Nothing is read as complete unless it is whole: the done marker ``yade_done.txt`` must hold the JSON the
script writes at its end (final iteration and time, bodies, walls, rows and snapshots written, stage
ends, energy mode), and every file must agree with it: each CSV has its exact header, every row its
fields, numbers where numbers belong, finite values, a line end after its last row; the series and
the stage log reach the final iteration; every stage ran its length or met its criteria at a check
point; every snapshot holds every body once. Anything else raises ResultError("<file>: <what is
missing or wrong>"). The energy account (the reference's ENERGY_COLUMNS) comes from the script;
``e_balance_error`` = E - E0 - W_gravity - W_walls + D is computed here (NaN when the script kept the
light account).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from reference_dem.errors import ResultError
from reference_dem.stages import plan_stages, stage_reports

DONE = "yade_done.txt"
DONE_KEYS = {"iter": int, "t": float, "bodies": int, "walls": int, "series_rows": int, "snapshots": int,
             "stage_ends": int, "finished": bool, "energy": str}
ENERGY_RAW = ["e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls", "d_dashpot", "d_slip",
              "d_break"]
DISSIPATION = ["d_dashpot", "d_slip", "d_break"]
SNAPSHOT_COLUMNS = ["snapshot", "iter", "t", "stage", "label"]
BODY_COLUMNS = ["snapshot", "id", "x", "y", "r", "vx_half", "vy_half", "wz_half", "fx", "fy", "tz", "mass", "inertia",
                "theta"]
CONTACT_COLUMNS = ["snapshot", "id1", "id2", "nx", "ny", "pen", "fnx", "fny", "fsx", "fsy", "visc_x", "visc_y"]
STAGE_COLUMNS = ["stage", "iter", "met"]
SOURCE = ("computed by the generated YADE script every step (adapters/yade_control.py): kinetic with whole-step "
          "velocities, ViscElPhys' elastic energies, work of gravity and of the walls, dashpot, slip and break "
          "dissipation as Law2_ScGeom_ViscElPhys_Basic computes the forces")


def series_columns(nw: int, rotating=()) -> list[str]:
    """The script's series header; a wall whose index is in ``rotating`` also has its angle and torque."""
    cols = ["iter", "t", "stage"]
    for k in range(nw):
        cols += [f"w{k}_{c}" for c in ("x", "y", "fx", "fy")] + ([f"w{k}_angle", f"w{k}_torque"] if k in rotating
                                                                   else [])
    return cols + ["n_contacts"] + ENERGY_RAW


def rotating_indices(case) -> tuple[int, ...]:
    """The indices of the walls that rotate in the case's stages (``reference_dem.stages.rotating_walls``)."""
    from reference_dem.stages import rotating_walls
    rot = rotating_walls(case)
    return tuple(k for k, w in enumerate(case.walls) if w.name in rot)


def read_done(engine_dir: Path) -> dict:
    path = Path(engine_dir) / DONE
    if not path.exists():
        raise ResultError(f"{path}: YADE ended without finishing its stages (no done marker)")
    raw = path.read_text(errors="replace")
    text = raw.strip()
    if not text:
        raise ResultError(f"{path}: empty done marker (YADE did not finish writing it)")
    if not raw.endswith("\n"):
        raise ResultError(f"{path}: the done marker is cut (no line end)")
    try:
        info = json.loads(text)
    except ValueError:
        raise ResultError(f"{path}: the done marker is not the script's JSON line: {text[:60]!r}") from None
    if not isinstance(info, dict):
        raise ResultError(f"{path}: the done marker is not the script's JSON line: {text[:60]!r}")
    for key, kind in DONE_KEYS.items():
        v = info.get(key)
        ok = isinstance(v, bool) if kind is bool else (isinstance(v, (int, float)) and not isinstance(v, bool)
                                                       if kind is not str else isinstance(v, str))
        if not ok or (kind is int and v != int(v)):
            raise ResultError(f"{path}: the done marker lacks {key!r} (a {kind.__name__}), has {v!r}")
    if not info["finished"]:
        raise ResultError(f"{path}: YADE ended without finishing its stages (the done marker says so)")
    if info["energy"] not in ("full", "light"):
        raise ResultError(f"{path}: unknown energy mode {info['energy']!r} in the done marker")
    return info


def _bad_cell(path: Path, columns: list[str], numeric: set) -> str:
    """Where a CSV's first non-numeric or missing field is (for the message)."""
    with open(path, newline="", errors="replace") as f:
        for k, row in enumerate(csv.reader(f)):
            if k == 0:
                continue
            if len(row) != len(columns):
                return f"row {k + 1} has {len(row)} fields, not {len(columns)}"
            for col, v in zip(columns, row):
                if col in numeric:
                    try:
                        float(v)
                    except ValueError:
                        return f"row {k + 1}: {col} = {v[:30]!r} is not a number"
    return "unreadable"


def read_table(path: Path, columns: list[str], text: tuple = (), may_be_nan: tuple = ()):
    """A native CSV as a DataFrame: exact header, a line end after the last row, every field present,
    numbers where numbers belong, finite unless in ``may_be_nan``."""
    import pandas as pd
    path = Path(path)
    if not path.exists():
        raise ResultError(f"{path}: missing")
    raw = path.read_bytes()
    if not raw:
        raise ResultError(f"{path}: empty (not even its header)")
    if not raw.endswith(b"\n"):
        raise ResultError(f"{path}: the last row is cut mid-line (no line end)")
    header = raw.split(b"\n", 1)[0].decode(errors="replace").rstrip("\r").split(",")
    if header != columns:
        raise ResultError(f"{path}: header {','.join(header)[:80]!r} is not the script's {','.join(columns)[:80]!r}")
    numeric = set(columns) - set(text)
    lines = raw.split(b"\n")[:-1]
    counts = ([len(r) for r in csv.reader(raw.decode(errors="replace").splitlines())] if b'"' in raw
              else [ln.count(b",") + 1 for ln in lines])
    short = [k for k, c in enumerate(counts) if c != len(columns)]
    if short:
        raise ResultError(f"{path}: row {short[0] + 1} has {counts[short[0]]} fields, not {len(columns)} "
                          "(a cut, merged or empty row)")
    try:
        df = pd.read_csv(path, dtype={c: (str if c in text else float) for c in columns}, keep_default_na=False,
                         na_values={c: ([] if c in text else ["nan", "-nan", "NaN"]) for c in columns})
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        raise ResultError(f"{path}: {_bad_cell(path, columns, numeric)}") from None
    if list(df.columns) != columns:
        raise ResultError(f"{path}: columns {list(df.columns)} are not the script's")
    for col in columns:
        if col in text:
            if (df[col] == "").any():
                raise ResultError(f"{path}: row {int(np.argmax((df[col] == '').to_numpy())) + 2}: {col} is empty")
            continue
        vals = df[col].to_numpy(dtype=float)
        bad = ~np.isfinite(vals)
        if col in may_be_nan:
            bad &= ~np.isnan(vals)
        if bad.any():
            k = int(np.argmax(bad))
            where = f"iter {int(df['iter'].iloc[k])}" if "iter" in df else f"row {k + 2}"
            if "id" in df:
                where += f", body {int(df['id'].iloc[k])}"
            raise ResultError(f"{path}: {col} = {vals[k]!r} at {where}: the run blew up or its output is garbage")
    return df


def _integers(path: Path, df, cols) -> None:
    for col in cols:
        v = df[col].to_numpy(dtype=float)
        if len(v) and not np.array_equal(v, np.round(v)):
            raise ResultError(f"{path}: {col} holds a non-integer value {v[np.argmax(v != np.round(v))]!r}")


def check_stages(path: Path, case, st, done: dict) -> list[tuple[int, bool]]:
    """(end iteration, criteria met) per stage, each checked against its plan."""
    plans = plan_stages(case)
    _integers(path, st, STAGE_COLUMNS)
    if len(st) != done["stage_ends"]:
        raise ResultError(f"{path}: {len(st)} stage ends, the done marker says {done['stage_ends']}")
    if len(st) > len(plans) or len(st) == 0:
        raise ResultError(f"{path}: {len(st)} stage ends for {len(plans)} stages")
    ends, start = [], 0
    for k, r in enumerate(st.itertuples()):
        plan, end, met = plans[k], int(r.iter), int(r.met)
        if int(r.stage) != k or met not in (0, 1):
            raise ResultError(f"{path}: row {k + 2} is not the end of stage {k} (stage {r.stage}, met {r.met})")
        n = end - start
        if met and not (0 < n <= plan.steps and n % plan.check_every == 0 and plan.checks):
            raise ResultError(f"{path}: stage '{plan.name}' met its criteria after {n} steps, not at a check point "
                              f"within its {plan.steps}")
        if not met and n != plan.steps:
            raise ResultError(f"{path}: stage '{plan.name}' ended after {n} of its {plan.steps} steps without "
                              "meeting its criteria")
        ends.append((end, bool(met)))
        start = end
    if len(st) < len(plans) and not (plans[len(st) - 1].fails_on_timeout and not ends[-1][1]):
        raise ResultError(f"{path}: only {len(st)} of {len(plans)} stages ended")
    if ends[-1][0] != done["iter"]:
        raise ResultError(f"{path}: the last stage ends at iter {ends[-1][0]}, the done marker says {done['iter']}")
    return ends


def check_series(path: Path, ser, case, done: dict, ends) -> None:
    _integers(path, ser, ["iter", "n_contacts"])
    if len(ser) != done["series_rows"]:
        raise ResultError(f"{path}: {len(ser)} rows, the done marker says {done['series_rows']}")
    it = ser.iter.to_numpy(dtype=float)
    if len(it) == 0 or it[0] != 0:
        raise ResultError(f"{path}: no row at iter 0")
    if np.any(np.diff(it) <= 0):
        raise ResultError(f"{path}: iterations not increasing at row {int(np.argmax(np.diff(it) <= 0)) + 3}")
    if it[-1] != done["iter"]:
        raise ResultError(f"{path}: the series stops at iter {int(it[-1])} of {done['iter']}")
    if not np.allclose(ser.t.to_numpy(dtype=float), it * case.dt, rtol=1e-12, atol=0.0):
        raise ResultError(f"{path}: t is not iter * dt")
    missing = sorted(set(e for e, _ in ends) - set(it.astype(int)))
    if missing:
        raise ResultError(f"{path}: no row at the stage end iter {missing[0]}")
    names = {p.name for p in plan_stages(case)}
    if not set(ser.stage).issubset(names):
        raise ResultError(f"{path}: unknown stage {sorted(set(ser.stage) - names)[0]!r}")
    if math.isclose(done["t"], done["iter"] * case.dt, rel_tol=1e-12) is False:
        raise ResultError(f"{path.parent / DONE}: t = {done['t']!r} is not iter * dt")


def check_snapshots(engine_dir: Path, snaps, bodies, cons, n: int, nw: int, done: dict, ends, fails: bool) -> None:
    sp, bp, cp = (engine_dir / f"yade_{k}.csv" for k in ("snapshots", "bodies", "contacts"))
    _integers(sp, snaps, ["snapshot", "iter"])
    _integers(bp, bodies, ["snapshot", "id"])
    _integers(cp, cons, ["snapshot", "id1", "id2"])
    k = len(snaps)
    if k != done["snapshots"]:
        raise ResultError(f"{sp}: {k} snapshots, the done marker says {done['snapshots']}")
    if not np.array_equal(snaps.snapshot.to_numpy(dtype=float), np.arange(k)):
        raise ResultError(f"{sp}: snapshots not numbered 0 .. {k - 1}")
    if k == 0 or snaps.iter.iloc[0] != 0 or snaps.iter.iloc[-1] > done["iter"]:
        raise ResultError(f"{sp}: no initial snapshot, or one after the final iter {done['iter']}")
    labelled = {(int(r.iter), r.label) for r in snaps.itertuples()}
    for end, _ in ends[:len(ends) - 1] if fails else ends:
        if not any(it == end and lab.startswith("end of ") for it, lab in labelled):
            raise ResultError(f"{sp}: no snapshot at the stage end iter {end}")
    want = np.arange(nw, nw + n)
    counts = bodies.groupby("snapshot").id.apply(lambda s: np.array_equal(np.sort(s.to_numpy(dtype=int)), want))
    for s in range(k):
        if not bool(counts.get(s, False)):
            got = int((bodies.snapshot == s).sum())
            raise ResultError(f"{bp}: snapshot {s} holds {got} body rows, not each of the {n} discs once")
    if len(counts) != k:
        raise ResultError(f"{bp}: body rows of a snapshot {sorted(set(counts.index) - set(range(k)))[0]} "
                          "that yade_snapshots.csv does not list")
    if (bodies.r <= 0).any() or (bodies.mass <= 0).any() or (bodies.inertia <= 0).any():
        raise ResultError(f"{bp}: a radius, mass or inertia <= 0")
    if len(cons):
        s = cons.snapshot.to_numpy(dtype=int)
        ids = np.concatenate([cons.id1.to_numpy(dtype=int), cons.id2.to_numpy(dtype=int)])
        if s.min() < 0 or s.max() >= k or ids.min() < 0 or ids.max() >= nw + n:
            raise ResultError(f"{cp}: a contact of an unknown snapshot or body")


def balance(ser) -> tuple[np.ndarray, dict]:
    """e_balance_error per row (NaN where a dissipation term is) and meta['energy']."""
    e = {c: ser[c].to_numpy(dtype=float) for c in ENERGY_RAW}
    total = e["e_kin_trans"] + e["e_kin_rot"] + e["e_spring_n"] + e["e_spring_t"]
    given = total - total[0] - e["w_gravity"] - e["w_walls"]          # energy created (dissipation >= 0)
    d = e["d_dashpot"] + e["d_slip"] + e["d_break"]
    err = given + d
    scale = max(abs(total[0]), abs(total[-1]), abs(e["w_gravity"][-1]), abs(e["w_walls"][-1]),
                0.0 if math.isnan(d[-1]) else abs(d[-1]), 1e-300)
    terms = [c for c in ENERGY_RAW if not np.isnan(e[c]).any()] + (["e_balance_error"] if not np.isnan(d).any()
                                                                     else [])
    meta = {"balance_error_J": float(err[-1]), "balance_error_rel": float(err[-1] / scale), "terms": terms,
            "source": SOURCE if "d_dashpot" in terms else SOURCE.split(", dashpot")[0]
            + " (light account: no dissipation, engine option energy=light or a large run)",
            "max_created_J": float(np.max(given)), "e0_J": float(total[0])}
    return err, meta


def read_yade(case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
    """Convert YADE's native CSVs into the common result format (reference_dem.results), strictly."""
    engine_dir = Path(engine_dir)
    nw, n = len(case.walls), case.particles.n
    done = read_done(engine_dir)
    if done["bodies"] != n or done["walls"] != nw:
        raise ResultError(f"{engine_dir / DONE}: {done['bodies']} discs and {done['walls']} walls, the case has "
                          f"{n} and {nw}")
    path = {k: engine_dir / f"yade_{k}.csv" for k in ("series", "snapshots", "bodies", "contacts", "stages")}
    st = read_table(path["stages"], STAGE_COLUMNS)
    ends = check_stages(path["stages"], case, st, done)
    # meta.stages; a stage that timed out with on_timeout = 'fail' fails the run here (EngineFailedError)
    stages = stage_reports(case, ends)
    light = DISSIPATION if done["energy"] == "light" else ()
    ser = read_table(path["series"], series_columns(nw, rotating_indices(case)), text=("stage",), may_be_nan=light)
    check_series(path["series"], ser, case, done, ends)
    snaps = read_table(path["snapshots"], SNAPSHOT_COLUMNS, text=("stage", "label"))
    bodies = read_table(path["bodies"], BODY_COLUMNS)
    cons = read_table(path["contacts"], CONTACT_COLUMNS)
    fails = len(ends) < len(plan_stages(case))
    check_snapshots(engine_dir, snaps, bodies, cons, n, nw, done, ends, fails)
    err, energy = balance(ser)
    return write_run(case, out_dir, meta, ser, snaps, bodies, cons, err, stages, energy)


def write_run(case, out_dir, meta, ser, snaps, bodies, cons, err, stages, energy) -> dict:
    """The checked native tables as the common result files; finish('complete')."""
    from reference_dem.results import RunWriter
    from reference_dem.walls import wall_table
    nw = len(case.walls)
    rot = rotating_indices(case)
    g = case.param("gravity", "g") if case.has("gravity") else 0.0
    dt = case.dt
    names = [w.name for w in case.walls]
    case_text = (Path(out_dir) / "case.toml").read_text()
    meta = dict(meta)
    for key, value in (("dt", dt), ("n_particles", case.particles.n), ("case", case.raw),   # what the completion
                       ("effects", {k: dict(v.params) for k, v in case.effects.items()}),   # contract reads (a
                       ("thickness", case.thickness), ("density", case.density),            # bare meta too)
                       ("walls", [{"name": w.name, "point": w.point, "normal": w.normal} for w in case.walls])):
        meta.setdefault(key, value)
    if rot or any(w.shape == "segment" for w in case.walls):     # what resultfiles reads the series columns from
        meta["walls"] = [dict(wall_table(w), **({"rotates": True} if k in rot else {}))
                         for k, w in enumerate(case.walls)]
    writer = RunWriter(out_dir, {k: v for k, v in meta.items() if k != "status"}, case_text, names,
                       rotating=tuple(names[k] for k in rot))
    nan = float("nan")
    for k, r in enumerate(ser.itertuples(index=False)):
        rec = r._asdict()
        row = [int(rec["iter"]), float(rec["t"]), rec["stage"]]
        for w in range(nw):
            row += [rec[f"w{w}_x"], rec[f"w{w}_y"], rec[f"w{w}_fx"], rec[f"w{w}_fy"]]
            if w in rot:
                row += [rec[f"w{w}_angle"], rec[f"w{w}_torque"]]
        writer.series(row + [int(rec["n_contacts"])] + [rec[c] for c in ENERGY_RAW] + [float(err[k])])
    groups_b = dict(tuple(bodies.groupby("snapshot")))
    groups_c = dict(tuple(cons.groupby("snapshot"))) if len(cons) else {}
    for s in snaps.itertuples(index=False):
        b = groups_b[s.snapshot].sort_values("id")
        particles = {"id": (b.id.astype(int) - nw).to_numpy(), "x": b.x.to_numpy(), "y": b.y.to_numpy(),
                     "r": b.r.to_numpy(),
                     # YADE's state.vel is v(n-1/2): whole-step v(n) = v(n-1/2) + a(n) dt/2
                     "vx": (b.vx_half + 0.5 * dt * b.fx / b.mass).to_numpy(),
                     "vy": (b.vy_half + 0.5 * dt * (b.fy / b.mass - g)).to_numpy(),
                     "omega": (b.wz_half + 0.5 * dt * b.tz / b.inertia).to_numpy(), "theta": b.theta.to_numpy()}
        c = groups_c.get(s.snapshot, cons.iloc[0:0])
        id1, id2 = c.id1.to_numpy(dtype=int), c.id2.to_numpy(dtype=int)
        wall = id1 < nw
        nx, ny = c.nx.to_numpy(), c.ny.to_numpy()
        tx, ty = -ny, nx
        fn = c.fnx.to_numpy() * nx + c.fny.to_numpy() * ny            # normalForce acts on id2 along n
        ft = (c.fsx + c.visc_x).to_numpy() * tx + (c.fsy + c.visc_y).to_numpy() * ty
        i = np.where(wall, id2 - nw, id1 - nw)
        j = np.where(wall, -(id1 + 1), id2 - nw)
        # wall contacts: YADE's n points wall -> disc; ours disc -> wall, and the force is the one on the wall:
        # fn is unchanged, t flips with n and the force flips too, so ft is unchanged
        contacts = {"i": i, "j": j, "nx": np.where(wall, -nx, nx), "ny": np.where(wall, -ny, ny), "fn": fn,
                    "ft": ft, "overlap": c.pen.to_numpy()}
        writer.snapshot(int(s.iter), float(s.t), s.stage, s.label, particles, contacts)
    run = meta.get("engine_run", {})
    steps = int(ser.iter.iloc[-1])
    writer.finish("complete", steps=steps, t_end=float(ser.t.iloc[-1]), wall_time_s=run.get("wall_time_s", nan),
                  step_time_us=1e6 * run.get("wall_time_s", nan) / max(steps, 1), stages=stages, energy=energy)
    return writer.meta
