"""Measurements of the example scenes (issue 15): pure functions of a run in the common result format.

A scene is named by the first word of its case name (``scene_of``): ``incline`` (one disc on a tilted
plane: its acceleration against the analytic rolling / sliding answer), ``slope`` (a pile deposited on a
tilted floor against a retaining wall: the walls carry the weight; the retaining wall's share),
``hopper`` (discharge through an outlet: the rate over the steady part, Beverloo's 2D law across widths),
``drum`` (a rotating polygon: the dynamic angle of repose). Each measurement reads only
``reference_dem.results.load_run``'s tables and ``meta`` (the case as run), so it is the same for every
engine. Quantities that come from a flow (hopper rate, drum angle) are time averages over a steady window
and carry their own uncertainty (the hopper: the spread of block slopes; the drum: ``mean_error``, from the
autocorrelation time of the angle), which is what ``crossdem.compare.scenes`` judges two engines against.
"""
from __future__ import annotations

import math
import re

import numpy as np

SCENES = {
    "incline": "one disc released on a tilted frictional plane: down-slope acceleration against the analytic value",
    "slope": "discs deposited on a tilted floor against a retaining wall: wall load = weight, retaining force",
    "hopper": "a closed hopper opened (gate moved away) discharging into a bin: discharge rate (discs/s, kg/s)",
    "drum": "a polygon of segments rotating about its centre, partly filled: dynamic angle of repose",
}

# the quantities each scene's measurement gives, for tables and the compare report: {scene: ((key, label, unit), ...)}
QUANTITIES = {
    "incline": (("a", "down-slope acceleration", "m/s^2"), ("analytic", "analytic acceleration", "m/s^2"),
                ("rel_error", "relative error against the analytic value", "")),
    "slope": (("load_rel_error", "|sum of wall forces + M g e_y| / M g at rest", ""),
              ("retaining_ratio", "retaining wall force / (M g tan theta)", ""),
              ("extent", "pile extent along the slope", "m")),
    "hopper": (("rate", "discharge rate", "discs/s"), ("rate_err", "its standard error", "discs/s"),
               ("mass_rate", "discharge rate", "kg/s"), ("width", "outlet width D", "m")),
    "drum": (("angle", "dynamic angle of repose", "deg"), ("angle_err", "its standard error", "deg"),
             ("angle_std", "snapshot-to-snapshot spread", "deg")),
}

INCLINE_T_FROM = 0.05      # s: the fit starts after the start transient (the tangential spring loads and rings)
HOPPER_WINDOW = (0.2, 0.8)  # fraction discharged: the steady part (after the start, before the hopper empties)
DRUM_SPINUP = 0.5          # s of rotation before the angle is averaged (past the first avalanche)
BLOCKS = 4                 # blocks of the hopper's steady window: its rate's error from their slopes


def scene_of(name: str) -> str | None:
    """The scene of a case name (its leading letters: 'slope30_rough' -> 'slope'), or None."""
    m = re.match(r"[A-Za-z]+", name or "")
    word = m.group(0).lower() if m else ""
    return word if word in SCENES else None


def _tables(run) -> dict:
    return run.meta.get("case") or {}


def _param(run, effect: str, key: str, default=None):
    return (_tables(run).get("effects", {}).get(effect) or {}).get(key, default)


def _walls(run) -> dict:
    """{name: the wall's table as run} (point / ends, normal, motion ...)."""
    return {w["name"]: w for w in _tables(run).get("walls", [])}


def masses(run, particles) -> np.ndarray:
    """C1: m = rho pi r^2 t of the given particle rows."""
    r = particles.r.to_numpy(dtype=float)
    return float(run.meta["density"]) * math.pi * r ** 2 * float(run.meta["thickness"])


def mean_error(values) -> tuple[float, float, float]:
    """(mean, its standard error, tau) of a correlated time series: std sqrt(2 tau / n) with tau the integrated
    autocorrelation time in samples, 1/2 + the sum of the autocorrelation up to its first zero (Sokal's
    window); NaN error with fewer than 4 samples or no variation."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = len(v)
    if n < 4:
        return (float(np.mean(v)) if n else float("nan")), float("nan"), float("nan")
    d = v - v.mean()
    c0 = float(np.dot(d, d)) / n
    if c0 <= 0.0:
        return float(v.mean()), float("nan"), float("nan")
    tau = 0.5
    for k in range(1, n):
        rho = float(np.dot(d[:-k], d[k:])) / n / c0
        if rho <= 0.0:
            break
        tau += rho
    return float(v.mean()), float(np.std(v, ddof=1) * math.sqrt(2.0 * tau / n)), tau


# ---- incline: one disc on a tilted plane ------------------------------------------------------------------

def slope_axes(normal) -> tuple[float, np.ndarray]:
    """(theta, the down-slope unit vector) of a plane with unit normal ``normal`` (into the domain, upward)."""
    nx, ny = float(normal[0]), float(normal[1])
    theta = math.atan2(abs(nx), abs(ny))
    t = np.array([ny, -nx])
    return theta, (t if t[1] <= 0 else -t)


def incline_analytic(theta: float, mu: float, g: float, radius: float, lever: float) -> tuple[float, str]:
    """(acceleration down the slope, 'rolling' | 'sliding') of a solid disc (I = m R^2 / 2) released at rest on
    an incline at ``theta`` with friction ``mu``, its tangential force acting at the lever ``lever`` from the
    centre: rolling without slip needs a friction force m g sin(theta) / (1 + m c^2 / I), i.e. tan(theta) <=
    mu (1 + 2 c^2 / R^2) (= 3 mu for c = R); then a = g sin(theta) / (1 + I / (m c^2)) (= 2/3 g sin(theta));
    above it the disc slides with a = g (sin(theta) - mu cos(theta))."""
    k = 0.5 * radius ** 2 / lever ** 2            # I / (m c^2)
    if math.tan(theta) <= mu * (1.0 + 1.0 / k):
        return g * math.sin(theta) / (1.0 + k), "rolling"
    return g * (math.sin(theta) - mu * math.cos(theta)), "sliding"


def incline_acceleration(run, t_from: float = INCLINE_T_FROM, disc: int = 0) -> dict:
    """The down-slope acceleration of ``disc`` (least-squares slope of its down-slope velocity over the
    snapshots from ``t_from`` on) and the analytic value (``incline_analytic`` with the case's g, wall
    friction, radius and lever: R - overlap/2 for lever 'contact_point', overlap m g cos(theta) / Kn). The
    plane is the case's one wall. Keys: a, analytic, rel_error, regime, theta_deg, mu, snapshots, fit_rms."""
    walls = list(_walls(run).values())
    if len(walls) != 1 or walls[0].get("shape", "plane") != "plane":
        raise ValueError("incline: the case must have exactly one wall, a plane")
    theta, down = slope_axes(walls[0]["normal"])
    p = run.particles[run.particles.id == disc].merge(run.snapshots[["snapshot", "t"]], on="snapshot")
    sel = p[p.t >= t_from]
    if len(sel) < 3:
        raise ValueError(f"incline: fewer than 3 snapshots from t = {t_from} s")
    t = sel.t.to_numpy(dtype=float)
    v = sel.vx.to_numpy(dtype=float) * down[0] + sel.vy.to_numpy(dtype=float) * down[1]
    coef = np.polyfit(t, v, 1)
    g = float(_param(run, "gravity", "g", 0.0))
    mu = math.tan(math.radians(float(_param(run, "coulomb", "wall_phi_deg", 0.0))))
    r = float(sel.r.iloc[0])
    m = float(masses(run, sel.iloc[:1])[0])
    kn = float(_param(run, "normal_spring", "kn"))
    overlap = m * g * math.cos(theta) / kn
    lever = r - overlap / 2 if _param(run, "tangential_spring", "lever", "radius") == "contact_point" else r
    a_an, regime = incline_analytic(theta, mu, g, r, lever)
    return {"a": float(coef[0]), "analytic": a_an, "rel_error": abs(float(coef[0]) - a_an) / abs(a_an),
            "regime": regime, "theta_deg": math.degrees(theta), "mu": mu, "snapshots": int(len(sel)),
            "fit_rms": float(np.sqrt(np.mean((np.polyval(coef, t) - v) ** 2)))}


# ---- slope: a pile on a tilted floor against a retaining wall --------------------------------------------

def wall_load(run, stage: str = "rest") -> dict:
    """The discs' forces on all walls, averaged over the series rows of ``stage`` (the last row if the run has
    no such stage), against their weight: at rest they sum to (0, -M g). Keys: weight (M g, N), fx, fy (the
    sum), rel_error |F + M g e_y| / (M g), walls {name: (fx, fy)}, rows."""
    rows = run.series[run.series.stage == stage]
    rows = rows if len(rows) else run.series.iloc[-1:]
    names = [w["name"] for w in run.meta["walls"]]
    first = run.particles[run.particles.snapshot == run.particles.snapshot.min()]
    weight = float(masses(run, first).sum()) * float(_param(run, "gravity", "g", 0.0))
    per = {n: (float(rows[f"wall_{n}_fx"].mean()), float(rows[f"wall_{n}_fy"].mean())) for n in names}
    fx = sum(f[0] for f in per.values())
    fy = sum(f[1] for f in per.values())
    return {"weight": weight, "fx": fx, "fy": fy, "rel_error": math.hypot(fx, fy + weight) / weight, "walls": per,
            "rows": int(len(rows))}


def retaining_ratio(run, floor: str = "floor", wall: str = "foot", stage: str = "rest") -> float:
    """The retaining wall's normal force over M g tan(theta) (theta: the floor's tilt). With frictionless walls
    the pile is statically determinate: the floor pushes along its normal only and the retaining wall
    horizontally, so the ratio is 1 at rest whatever the packing; floor friction carries part of the
    down-slope load and makes it smaller."""
    w = _walls(run)
    theta, _ = slope_axes(w[floor]["normal"])
    load = wall_load(run, stage)
    n = np.asarray(w[wall]["normal"], dtype=float)
    fx, fy = load["walls"][wall]
    return float(-(fx * n[0] + fy * n[1])) / (load["weight"] * math.tan(theta))


def pile_extent(run, floor: str = "floor", wall: str = "foot", snapshot: int | None = None) -> float:
    """How far up the slope the pile reaches at ``snapshot`` (default the last): the largest down-slope
    distance of a disc's upper edge from the retaining wall's foot point, along the floor (m)."""
    w = _walls(run)
    _, down = slope_axes(w[floor]["normal"])
    k = int(run.snapshots.snapshot.iloc[-1]) if snapshot is None else snapshot
    p = run.particles[run.particles.snapshot == k]
    foot = np.asarray(w[wall]["point"], dtype=float)
    s = -((p.x.to_numpy() - foot[0]) * down[0] + (p.y.to_numpy() - foot[1]) * down[1]) + p.r.to_numpy()
    return float(s.max())


# ---- hopper: discharge through an outlet ----------------------------------------------------------------

def outlet(run, left: str = "funnel_left", right: str = "funnel_right") -> tuple[float, float, float]:
    """(width D, outlet height y, centre x) from the funnel segments' lower end points."""
    w = _walls(run)
    ends = [min((tuple(map(float, e)) for e in w[n]["ends"]), key=lambda p: p[1]) for n in (left, right)]
    return (abs(ends[1][0] - ends[0][0]) if ends[1][1] == ends[0][1] else math.dist(ends[0], ends[1]),
            min(ends[0][1], ends[1][1]), 0.5 * (ends[0][0] + ends[1][0]))


def discharged(run, outlet_y: float | None = None):
    """(t, discs wholly below the outlet, their mass) per snapshot."""
    y0 = outlet(run)[1] if outlet_y is None else outlet_y
    p = run.particles
    below = (p.y + p.r < y0).to_numpy()
    m = masses(run, p)
    df = p.assign(below=below, mb=m * below).groupby("snapshot")[["below", "mb"]].sum()
    t = run.snapshots.set_index("snapshot").loc[df.index, "t"].to_numpy(dtype=float)
    return t, df.below.to_numpy(dtype=float), df.mb.to_numpy(dtype=float)


def discharge_rate(run, window=HOPPER_WINDOW, stage: str = "discharge") -> dict:
    """The discharge rate over the steady part: snapshots of ``stage`` between the fractions ``window`` of all
    discs discharged; rate = least-squares slope of the count (discs/s) and of the mass (kg/s, for the
    case's thickness), error = the spread of the ``BLOCKS`` blocks' own slopes / sqrt(BLOCKS). A hopper
    that never discharges the window's upper fraction jammed: rate NaN, ``jammed`` True.
    Keys: rate, rate_err, mass_rate, width, d_mean, jammed, discharged, n, t_start, t_end, snapshots."""
    width, y0, _ = outlet(run)
    t, n_below, m_below = discharged(run, y0)
    stages = run.snapshots.set_index("snapshot").stage
    in_stage = (stages.loc[sorted(run.particles.snapshot.unique())] == stage).to_numpy()
    n = int(run.particles[run.particles.snapshot == run.particles.snapshot.min()].shape[0])
    first = run.particles[run.particles.snapshot == run.particles.snapshot.min()]
    out = {"width": width, "d_mean": float(2 * first.r.mean()), "n": n, "discharged": int(n_below[-1]),
           "rate": float("nan"), "rate_err": float("nan"), "mass_rate": float("nan"), "jammed": False,
           "t_start": float("nan"), "t_end": float("nan"), "snapshots": 0}
    sel = in_stage & (n_below >= window[0] * n) & (n_below <= window[1] * n)
    if n_below[-1] < window[1] * n or sel.sum() < 3:
        out["jammed"] = bool(n_below[-1] < window[1] * n)
        return out
    ts, ns, ms = t[sel], n_below[sel], m_below[sel]
    out.update(rate=float(np.polyfit(ts, ns, 1)[0]), mass_rate=float(np.polyfit(ts, ms, 1)[0]),
               t_start=float(ts[0]), t_end=float(ts[-1]), snapshots=int(sel.sum()))
    if sel.sum() >= 2 * BLOCKS:
        slopes = [float(np.polyfit(tb, nb, 1)[0]) for tb, nb in zip(np.array_split(ts, BLOCKS),
                                                                      np.array_split(ns, BLOCKS))]
        out["rate_err"] = float(np.std(slopes, ddof=1) / math.sqrt(BLOCKS))
    return out


def beverloo_fit(widths, rates, d: float) -> dict:
    """Beverloo's 2D law W = C (D - k d)^(3/2) fitted to (outlet width, rate) pairs by its linear form
    W^(2/3) = C^(2/3) (D - k d): keys C, k, max_rel_residual (of W), monotonic (rate rising with D)."""
    D = np.asarray(widths, dtype=float)
    W = np.asarray(rates, dtype=float)
    if len(D) < 2 or not np.all(np.isfinite(W)) or np.any(W <= 0):
        return {"C": float("nan"), "k": float("nan"), "max_rel_residual": float("nan"), "monotonic": False}
    s, b = np.polyfit(D, W ** (2.0 / 3.0), 1)
    C, k = float(s ** 1.5) if s > 0 else float("nan"), float(-b / (s * d)) if s > 0 else float("nan")
    fit = C * np.clip(D - k * d, 0.0, None) ** 1.5
    order = np.argsort(D)
    return {"C": C, "k": k, "max_rel_residual": float(np.max(np.abs(fit - W) / W)),
            "monotonic": bool(np.all(np.diff(W[order]) > 0))}


# ---- drum: dynamic angle of repose ---------------------------------------------------------------------

def bed_angle(particles) -> float:
    """The angle (deg, in (-90, 90]) of the bed's principal axis: the eigenvector of the largest eigenvalue of
    the area-weighted second moment of the disc centres about their centroid. For a bed at most half the
    drum, the free surface is its longest chord, so this is the inclination of the free surface."""
    x, y, r = (particles[c].to_numpy(dtype=float) for c in ("x", "y", "r"))
    w = r ** 2 / np.sum(r ** 2)
    dx, dy = x - np.sum(w * x), y - np.sum(w * y)
    cov = np.array([[np.sum(w * dx * dx), np.sum(w * dx * dy)], [np.sum(w * dx * dy), np.sum(w * dy * dy)]])
    vals, vecs = np.linalg.eigh(cov)
    ex, ey = vecs[:, int(np.argmax(vals))]
    ang = math.degrees(math.atan2(ey, ex))
    return ang - 180.0 if ang > 90.0 else (ang + 180.0 if ang <= -90.0 else ang)


def drum_angle(run, stage: str = "rotate", drum_wall: str | None = None, spinup: float = DRUM_SPINUP) -> dict:
    """The dynamic angle of repose: ``bed_angle`` of every snapshot of ``stage`` from ``spinup`` s after its
    start, signed so that positive is the surface rising in the direction the drum's bottom moves (omega > 0,
    counter-clockwise: rising to +x). The angle swings with the avalanches (a few tenths of a second apart,
    longer than a block of the window), so its error is ``mean_error``'s, from the autocorrelation time.
    Keys: angle (mean, deg), angle_err (its standard error), angle_std (snapshot to snapshot), tau (the
    autocorrelation time, snapshots), snapshots, omega, t_start."""
    w = _walls(run)
    rot = [n for n, tab in w.items() if tab.get("motion") == "rotate"] if drum_wall is None else [drum_wall]
    omega = float("nan")
    for st in _tables(run).get("stages", []):
        if st.get("name") == stage:
            for name, mot in (st.get("walls") or {}).items():
                if mot.get("motion") == "rotate":
                    omega = float(mot.get("omega", 0.0))
    if not math.isfinite(omega) and rot:
        omega = float(w[rot[0]].get("omega", 0.0))
    sign = 1.0 if not math.isfinite(omega) or omega >= 0 else -1.0
    snaps = run.snapshots[run.snapshots.stage == stage]
    if snaps.empty:
        raise ValueError(f"drum: no snapshot in stage '{stage}'")
    t0 = float(snaps.t.min())
    ts, angles = [], []
    for k, t in zip(snaps.snapshot, snaps.t):
        if t >= t0 + spinup:
            ts.append(float(t))
            angles.append(sign * bed_angle(run.particles[run.particles.snapshot == k]))
    mean, err, tau = mean_error(angles)
    return {"angle": mean, "angle_err": err, "angle_std": float(np.std(angles)) if angles else float("nan"),
            "tau": tau, "snapshots": len(angles), "omega": omega, "t_start": t0 + spinup}


def measure_scene(run, scene: str | None = None) -> dict:
    """The scene's measurements of a run ({} for a run of no scene)."""
    scene = scene or scene_of(run.meta.get("case_name", ""))
    if scene == "incline":
        return incline_acceleration(run)
    if scene == "slope":
        load = wall_load(run)
        return {"load_rel_error": load["rel_error"], "weight": load["weight"],
                "retaining_ratio": retaining_ratio(run), "extent": pile_extent(run)}
    if scene == "hopper":
        return discharge_rate(run)
    if scene == "drum":
        return drum_angle(run)
    return {}
