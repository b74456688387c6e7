"""Same-start trajectory divergence, per disc, judged against a stated error budget.

Two engines that start from the same state and implement the same model differ only by rounding. The
budget of a pair after k steps from the shared start (``Budget``):

- rounding: R(k) = eps * X * k, eps = 2.2e-16 (double), X the largest coordinate magnitude of the scene
  (m): every step rounds each coordinate once (x += v dt), at worst in the same direction;
- the integrator's error at the case's dt: D = a_max * dt^2, a_max the largest acceleration of a disc in
  the reference run (its net contact force over its mass, with gravity, at any snapshot): the
  position change of one step's acceleration, the size of difference that another ordering or time level
  of the same leapfrog step (a start-up, a wall's velocity read half a step earlier) makes.

Classes of a pair, the worst over the shared snapshots at which the two runs differ (distance d, the largest
over the discs, at k steps), from the first such snapshot up to the onset's snapshot included (or the end), so that a pair
within rounding at first and beyond it later is not called 'rounding' (``k_class``, ``t_class``, ``d_class``:
the first snapshot of that class; ``k_first``, ``t_first``, ``first``: the first difference):
``identical`` (d = 0 throughout), ``rounding`` (d <= R(k)),
``discretisation`` (R(k) < d <= R(k) + D: the same model, a step taken in another order or at another time
level), all three faithful; ``mismatch`` (d > R(k) + D: another model), which is diagnosed (``diagnosis``:
the reference rerun in the other engine's conventions) and fails unless explained. The onset of chaotic
divergence (the single-run curves are decisive only before it) is where d first exceeds
``[compare] divergence_onset`` x r_min; the first disc to leave the rounding budget is named with its time.
``classify`` also gives the last shared snapshot still within the whole budget R(k) + D (``budget_step``,
``budget_t``: the last shared one when none leaves it; ``budget_out_t`` the first one beyond it, inf when
none): the window of the wall checks (``series.wall_checks``), whose tolerance is that budget.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EPS = float(np.finfo(float).eps)
FAITHFUL = ("identical", "rounding", "discretisation")
RANK = {c: i for i, c in enumerate(FAITHFUL + ("mismatch",))}      # the order of the classes, best first
FORMULA = ("R(k) = eps X k (eps = 2.2e-16, X the largest coordinate, k steps from the shared start); "
           "D = a_max dt^2 (a_max the largest disc acceleration of the reference run: net contact force over "
           "mass, with gravity, at its snapshots). Classes: identical (d = 0), rounding (d <= R), "
           "discretisation (R < d <= R + D: faithful, within the integrator's error), mismatch (d > R + D); a "
           "pair's class is the worst of its snapshots up to the onset")


@dataclass(frozen=True)
class Budget:
    eps: float
    X: float           # m
    a_max: float       # m/s^2
    dt: float          # s
    r_min: float       # m

    def rounding(self, k) -> np.ndarray | float:
        return self.eps * self.X * np.asarray(k, dtype=float)

    @property
    def integrator(self) -> float:
        return self.a_max * self.dt ** 2

    def classify(self, d: float, k: float) -> str:
        if d == 0.0:
            return "identical"
        r = float(self.rounding(k))
        return "rounding" if d <= r else "discretisation" if d <= r + self.integrator else "mismatch"

    def text(self, k: float) -> str:
        return (f"R({int(k)}) = {float(self.rounding(k)) / self.r_min:.2e} r_min, D = {self.integrator / self.r_min:.2e}"
                f" r_min (X = {self.X:.3g} m, a_max = {self.a_max:.3g} m/s^2, dt = {self.dt:g} s)")


def max_acceleration(run, g: float = 0.0) -> float:
    """The largest acceleration of a disc at any snapshot of ``run``: the vector sum of its contact forces over
    its mass, with gravity (0, -g)."""
    import pandas as pd
    c, p = run.contacts, run.particles
    if not len(c):
        return abs(g)
    fx = (c.fn * c.nx - c.ft * c.ny).to_numpy()
    fy = (c.fn * c.ny + c.ft * c.nx).to_numpy()
    disc_j = c.j.to_numpy() >= 0                   # the force fn n + ft t acts on j, -it on i (and on a wall's disc)
    on = pd.concat([pd.DataFrame({"snapshot": c.snapshot, "id": c.i, "fx": -fx, "fy": -fy}),
                    pd.DataFrame({"snapshot": c.snapshot[disc_j], "id": c.j[disc_j], "fx": fx[disc_j],
                                  "fy": fy[disc_j]})]).groupby(["snapshot", "id"])[["fx", "fy"]].sum()
    radius = p.groupby("id").r.first()
    mass = (run.meta["density"] * math.pi * radius ** 2 * run.meta["thickness"]).reindex(
        on.index.get_level_values("id")).to_numpy()
    a = np.hypot(on.fx.to_numpy() / mass, on.fy.to_numpy() / mass - abs(g))
    return float(max(np.nanmax(a), abs(g))) if a.size else abs(g)


def budget_of(run, r_min: float, g: float = 0.0) -> Budget:
    p = run.particles
    X = float(max(np.max(np.abs(p.x.to_numpy())), np.max(np.abs(p.y.to_numpy())))) if len(p) else 0.0
    return Budget(EPS, X, max_acceleration(run, g), float(run.meta["dt"]), r_min)


def _by_step(run) -> dict:
    """{step: particles of that snapshot sorted by id} (the first snapshot of a step)."""
    snaps = run.snapshots.drop_duplicates("step")
    groups = dict(tuple(run.particles.groupby("snapshot")))
    return {int(s.step): groups[s.snapshot].sort_values("id") for s in snaps.itertuples() if s.snapshot in groups}


def trajectory(run_a, run_b) -> dict:
    """Per shared snapshot step (same step in both runs, same discs): t, steps from the first shared step, the
    per-disc distance matrix, the largest distance and its disc."""
    a, b = _by_step(run_a), _by_step(run_b)
    t_of = dict(zip(run_a.snapshots.step.astype(int), run_a.snapshots.t.astype(float)))
    steps = [s for s in sorted(set(a) & set(b)) if len(a[s]) == len(b[s])
             and np.array_equal(a[s].id.to_numpy(), b[s].id.to_numpy())]
    if not steps:
        return {"step": np.array([], int), "k": np.array([], int), "t": np.array([]), "d": np.array([]),
                "per_disc": np.zeros((0, 0)), "ids": np.array([], int), "moves": False}
    per = np.array([np.hypot(a[s].x.to_numpy() - b[s].x.to_numpy(), a[s].y.to_numpy() - b[s].y.to_numpy())
                    for s in steps])
    x0 = a[steps[0]]
    moves = any(np.any(a[s].x.to_numpy() != x0.x.to_numpy()) or np.any(a[s].y.to_numpy() != x0.y.to_numpy())
                for s in steps[1:])
    st = np.array(steps)
    return {"step": st, "k": st - st[0], "t": np.array([t_of[s] for s in steps]) - t_of[steps[0]],
            "d": per.max(axis=1), "per_disc": per, "ids": a[steps[0]].id.to_numpy(), "moves": bool(moves)}


def divergence(run_a, run_b) -> tuple[np.ndarray, np.ndarray]:
    """(t since the first shared snapshot, largest disc distance) at the snapshots the two runs share."""
    tr = trajectory(run_a, run_b)
    return tr["t"], tr["d"]


def classify(tr: dict, budget: Budget, onset_rmin: float) -> dict:
    """The pair's class (module docstring): the worst over its differing snapshots up to the onset of divergence
    (d > onset_rmin x r_min, its snapshot included; the first difference counts even after it), where it is
    decided, the first
    difference, the first disc to leave the rounding budget and the onset."""
    t, k, d = tr["t"], tr["k"], tr["d"]
    later = k > 0
    r_min = budget.r_min
    out = {"class": "undetermined", "first": float("nan"), "t_first": float("nan"), "k_first": 0,
           "d_class": float("nan"), "t_class": float("nan"), "k_class": 0, "onset_t": float("nan"), "disc": None,
           "departure": None, "moves": tr.get("moves", False),
           "budget_step": None, "budget_t": float("inf"), "budget_out_t": float("inf")}
    if not np.any(later):
        return out
    over = np.nonzero(d > onset_rmin * r_min)[0]
    out["onset_t"] = float(t[over[0]]) if over.size else float("inf")
    out_of = np.nonzero(later & (d > budget.rounding(k) + budget.integrator))[0]
    j = int(out_of[0]) if out_of.size else len(t)   # the last snapshot still within R(k) + D: j - 1 (0: the start)
    out.update({"budget_step": int(tr["step"][j - 1]) if "step" in tr else None, "budget_t": float(t[j - 1]),
                "budget_out_t": float(t[j]) if out_of.size else float("inf")})
    diff = np.nonzero(later & (d > 0))[0]
    if not diff.size:
        first = {"first": 0.0, "t_first": float(t[later][0]), "k_first": int(k[later][0])}
        out.update(first, **{"class": "identical", "d_class": 0.0, "t_class": first["t_first"],
                             "k_class": first["k_first"]})
        return out
    i = int(diff[0])
    # up to and including the onset's snapshot: a divergence that leaves R(k) + D and passes the onset between
    # two snapshots is judged at the onset (d > R + D there: mismatch, diagnosed), never left faithful
    seen = [int(n) for n in diff if n == i or not (over.size and n > over[0])]
    classes = [budget.classify(float(d[n]), float(k[n])) for n in seen]
    worst = max(range(len(seen)), key=lambda m: (RANK[classes[m]], -m))           # the first of the worst class
    w = seen[worst]
    out.update({"class": classes[worst], "first": float(d[i]) / r_min, "t_first": float(t[i]), "k_first": int(k[i]),
                "disc": int(tr["ids"][int(np.argmax(tr["per_disc"][i]))]), "d_class": float(d[w]) / r_min,
                "t_class": float(t[w]), "k_class": int(k[w])})
    leave = tr["per_disc"] > budget.rounding(k)[:, None]
    leave[~later] = False
    rows = np.nonzero(leave.any(axis=1))[0]
    if rows.size:
        j = int(rows[0])
        disc = int(tr["ids"][int(np.argmax(np.where(leave[j], tr["per_disc"][j], -1.0)))])
        out["departure"] = {"disc": disc, "t": float(t[j]), "d": float(tr["per_disc"][j].max()) / r_min}
    return out


def classify_divergence(t, d, r_min, tol: dict, budget: Budget | None = None, k=None) -> dict:
    """``classify`` on bare arrays (t, largest distance; ``k`` steps, default t / budget.dt): for tests and
    callers without runs. Without a budget, an exactly-zero scale: every nonzero d is a mismatch."""
    t, d = np.asarray(t, float), np.asarray(d, float)
    budget = budget or Budget(EPS, 0.0, 0.0, 1.0, r_min)
    k = np.rint(t / budget.dt).astype(int) if k is None else np.asarray(k)
    tr = {"t": t, "k": k, "d": d, "per_disc": d[:, None], "ids": np.array([0]), "moves": True}
    return classify(tr, budget, tol["divergence_onset"])
