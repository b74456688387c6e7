"""Per-collision events of an impact scene, from a run's series and snapshots.

A contact episode is a maximal run of series rows with ``n_contacts > 0`` that ends before the run does. It is
an event when a contact-free snapshot precedes it and another follows it (no other episode between) and one
disc (against the wall that carries force during the episode) or two discs changed their motion between
the two snapshots beyond free flight under gravity. The motion is carried ballistically from each snapshot
to the moment the gap closes (before) and opens (after), so the values do not depend on where the snapshots
fall. For the relative velocity of the contact points (body j minus body i, n from i to j, t = n turned +90
deg; for a wall, j is the wall and i the disc):

- restitution e_n = -v_n(after) / v_n(before);
- tangential restitution e_t = -v_t(after) / v_t(before) (none for a head-on impact: v_t(before) = 0);
- rebound angle atan2(v_t, v_n) after, in degrees;
- the spin of each disc after.

Two runs are judged on the same events (the same bodies in the same order): |difference| of e_n and e_t,
of the angle over 90 deg and of the spin times r over |v(before)|, each against ``[compare] event_atol``
(default ``verification_rtol``, 1e-3).
"""
from __future__ import annotations

import math

import numpy as np

from .verdicts import Verdict

QUANTITIES = ("restitution e_n", "tangential restitution e_t", "rebound angle (deg)")


def _episodes(series) -> list[tuple[int, int]]:
    """(first step, last step) of each contact episode that ends before the run's last row."""
    s = series.drop_duplicates("step")
    on = s.n_contacts.to_numpy() > 0
    steps = s.step.to_numpy()
    out, start = [], None
    for k, flag in enumerate(on):
        if flag and start is None:
            start = k
        if not flag and start is not None:
            out.append((int(steps[start]), int(steps[k - 1])))
            start = None
    return out


def _root(a: float, b: float, c: float, forward: bool) -> float | None:
    """The root of a s^2 + b s + c = 0 nearest 0 on the side ``forward`` (s >= 0) or backward (s <= 0)."""
    if abs(a) < 1e-300:
        roots = [-c / b] if b != 0 else []
    else:
        disc = b * b - 4 * a * c
        if disc < 0:
            return None
        q = math.sqrt(disc)
        roots = [(-b - q) / (2 * a), (-b + q) / (2 * a)]
    roots = [r for r in roots if (r >= 0 if forward else r <= 0)]
    return min(roots, key=abs) if roots else None


def _g_vec(meta) -> np.ndarray:
    eff = meta.get("case", {}).get("effects", {})
    return np.array([0.0, -float(eff.get("gravity", {}).get("g", 0.0))])


def _contact_velocity(pi, pj, n, wall_v=None):
    """(v_n, v_t) of the contact points (j minus i), ``pj`` None for a wall moving at ``wall_v``."""
    t = np.array([-n[1], n[0]])
    vi = np.array([pi["vx"], pi["vy"]]) + pi["omega"] * pi["r"] * t
    vj = wall_v if pj is None else np.array([pj["vx"], pj["vy"]]) - pj["omega"] * pj["r"] * t
    rel = vj - vi
    return float(rel @ n), float(rel @ t)


def _carry(p: dict, s: float, g: np.ndarray) -> dict:
    q = dict(p)
    q["x"], q["y"] = p["x"] + p["vx"] * s + 0.5 * g[0] * s * s, p["y"] + p["vy"] * s + 0.5 * g[1] * s * s
    q["vx"], q["vy"] = p["vx"] + g[0] * s, p["vy"] + g[1] * s
    return q


def _meet(pi, pj, g, forward: bool, wall=None):
    """(time from the snapshot to where the gap is zero, normal i -> j there) for a pair or a disc and a wall
    ``wall`` = (point, normal into the domain, velocity)."""
    if wall is None:
        dx = np.array([pj["x"] - pi["x"], pj["y"] - pi["y"]])
        dv = np.array([pj["vx"] - pi["vx"], pj["vy"] - pi["vy"]])
        rr = pi["r"] + pj["r"]
        s = _root(dv @ dv, 2 * dx @ dv, dx @ dx - rr * rr, forward)
        if s is None:
            return None
        d = dx + dv * s
        return s, d / np.linalg.norm(d)
    point, nw, vw = wall
    h0 = (np.array([pi["x"], pi["y"]]) - point) @ nw - pi["r"]
    s = _root(0.5 * (g @ nw), (np.array([pi["vx"], pi["vy"]]) - vw) @ nw, h0, forward)
    return None if s is None else (s, -nw)


def collision_events(run) -> tuple[list[dict], int]:
    """(the run's events, the number of ended contact episodes), events as dicts of bodies and quantities."""
    ser, snaps, parts, cons = run.series, run.snapshots.drop_duplicates("step"), run.particles, run.contacts
    g = _g_vec(run.meta)
    eps = _episodes(ser)
    busy = set(cons.snapshot[cons.fn != 0]) if len(cons) else set()
    groups = dict(tuple(parts.groupby("snapshot")))
    walls = {w["name"]: w for w in run.meta["walls"]}
    out = []
    for e, (s0, s1) in enumerate(eps):
        lo = eps[e - 1][1] if e else -1
        hi = eps[e + 1][0] if e + 1 < len(eps) else 10 ** 18
        pre = snaps[(snaps.step > lo) & (snaps.step < s0) & ~snaps.snapshot.isin(busy)]
        post = snaps[(snaps.step > s1) & (snaps.step < hi) & ~snaps.snapshot.isin(busy)]
        if not len(pre) or not len(post):
            continue
        a, b = pre.iloc[-1], post.iloc[0]
        pa = groups[a.snapshot].set_index("id")
        pb = groups[b.snapshot].set_index("id")
        dt = float(b.t - a.t)
        dv = np.hypot(pb.vx - pa.vx - g[0] * dt, pb.vy - pa.vy - g[1] * dt) + np.abs(pb.omega - pa.omega) * pa.r
        scale = np.hypot(pa.vx, pa.vy) + np.abs(pa.omega) * pa.r + abs(g[1]) * dt + 1e-300
        movers = list(pa.index[(dv / scale > 1e-9).to_numpy()])
        rows = ser[(ser.step >= s0) & (ser.step <= s1)]
        wall = None
        if len(movers) == 1:
            force = {n: float(np.max(np.hypot(rows[f"wall_{n}_fx"], rows[f"wall_{n}_fy"]))) for n in walls
                     if f"wall_{n}_fx" in rows}
            if not force or max(force.values()) == 0.0:
                continue
            name = max(force, key=force.get)
            at = ser.drop_duplicates("step").set_index("step")
            p0, p1 = (np.array([np.interp(st, at.index, at[f"wall_{name}_{c}"]) for c in "xy"]) for st in (a.step, b.step))
            vw = (p1 - p0) / dt if dt > 0 else np.zeros(2)
            nw = np.asarray(walls[name]["normal"], float)
            wall = name
            bodies = (int(movers[0]), f"wall {name}")
            i_a, i_b = pa.loc[movers[0]].to_dict(), pb.loc[movers[0]].to_dict()
            for d in (i_a, i_b):
                d["id"] = movers[0]
            m0 = _meet(i_a, None, g, True, (p0, nw, vw))
            m1 = _meet(i_b, None, g, False, (p1, nw, vw))
            if m0 is None or m1 is None:
                continue
            c0, c1 = _carry(i_a, m0[0], g), _carry(i_b, m1[0], g)
            before, after = _contact_velocity(c0, None, m0[1], vw), _contact_velocity(c1, None, m1[1], vw)
            spins = {movers[0]: (c1["omega"], c1["r"])}
        elif len(movers) == 2:
            i, j = sorted(int(x) for x in movers)
            bodies = (i, j)
            di, dj = pa.loc[i].to_dict(), pa.loc[j].to_dict()
            ei, ej = pb.loc[i].to_dict(), pb.loc[j].to_dict()
            m0, m1 = _meet(di, dj, g, True), _meet(ei, ej, g, False)
            if m0 is None or m1 is None:
                continue
            c0i, c0j, c1i, c1j = (_carry(p, s, g) for p, s in ((di, m0[0]), (dj, m0[0]), (ei, m1[0]), (ej, m1[0])))
            before, after = _contact_velocity(c0i, c0j, m0[1]), _contact_velocity(c1i, c1j, m1[1])
            spins = {i: (c1i["omega"], c1i["r"]), j: (c1j["omega"], c1j["r"])}
        else:
            continue
        vn0, vt0 = before
        vn1, vt1 = after
        if vn0 >= 0:
            continue
        speed = math.hypot(vn0, vt0)
        out.append({"bodies": bodies, "wall": wall, "t": float(a.t) + (m0[0] if m0 else 0.0), "speed": speed,
                    "restitution e_n": -vn1 / vn0,
                    "tangential restitution e_t": (-vt1 / vt0) if abs(vt0) > 1e-9 * abs(vn0) else float("nan"),
                    "rebound angle (deg)": math.degrees(math.atan2(vt1, vn1)),
                    "incidence angle (deg)": math.degrees(math.atan2(vt0, -vn0)),
                    "spin": spins})
    return out, len(eps)


def event_checks(run_a, run_b, pair: str, branch: str, tol: dict, decisive: bool, eng_b: str,
                 onset_t: float = float("inf"), torque: bool = True) -> list[Verdict]:
    """The events of two runs judged (module docstring); an event that begins after the onset of divergence
    (``onset_t`` from the runs' start) is informational. Without a torque in the case (``torque``: no tangential
    spring nor rolling resistance) no disc can spin and a head-on impact cannot turn: those rows cannot fail and
    are left out."""
    t0 = float(run_a.snapshots.t.iloc[0]) if len(run_a.snapshots) else 0.0
    ea, _ = collision_events(run_a)
    eb, _ = collision_events(run_b)
    lim = tol["event_atol"]
    out = []
    if not ea:
        return out
    same = 0
    while same < min(len(ea), len(eb)) and ea[same]["bodies"] == eb[same]["bodies"]:
        same += 1
    if same < max(len(ea), len(eb)):
        first = min(e["t"] for e in (ea[same:same + 1] + eb[same:same + 1]))
        live = decisive and first - t0 <= onset_t
        out.append(Verdict("event", branch, "collision events", pair,
                           f"{len(ea)} / {len(eb)}: {[e['bodies'] for e in ea]} / {[e['bodies'] for e in eb]}",
                           float(abs(len(ea) - len(eb)) or 1), 0.0, False if live else None,
                           f"{eng_b} has other collisions from t = {first:.4g} s"
                           + ("" if live else ": after the divergence onset, informational")))
    for k, (a, b) in enumerate(zip(ea[:same], eb[:same])):
        who = " & ".join(str(x) for x in a["bodies"])
        label = f"event {k + 1} ({who}, t = {a['t']:.4g} s, incidence {a['incidence angle (deg)']:.1f} deg)"
        live = decisive and a["t"] - t0 <= onset_t
        late = "" if live or not decisive else "after the divergence onset: informational; "
        for q in QUANTITIES:
            va, vb = a[q], b[q]
            if va != va:
                continue                               # undefined in the reference: nothing to judge
            if "angle" in q and not torque and a["incidence angle (deg)"] == 0.0:
                continue
            diff = abs(va - vb) / (90.0 if "angle" in q else 1.0) if vb == vb else float("inf")
            out.append(Verdict("event", branch, f"{label}: {q}", pair, f"{va:.6g} / {vb:.6g}", diff, lim,
                               (diff <= lim) if live else None, late + ("difference / 90 deg" if "angle" in q else "")))
        for disc, (wa, r) in (a["spin"].items() if torque else ()):
            wb = b["spin"][disc][0]
            diff = abs(wa - wb) * r / a["speed"] if a["speed"] > 0 else float("inf")
            out.append(Verdict("event", branch, f"{label}: spin of disc {disc} after (rad/s)", pair,
                               f"{wa:.6g} / {wb:.6g}", diff, lim, (diff <= lim) if live else None,
                               late + "difference x r / |v before|"))
    return out
