"""Walls and energies of two runs from the same start, row by row of their series (same steps).

Only the rows before the onset of divergence are decisive (after it the two runs are different
realisations of a chaotic system). The wall checks, whose tolerance is the error budget, stop earlier:
at the last shared snapshot whose divergence is within R(k) + D (``wall_window``; a chaotic run amplifies
rounding past that linear budget before 0.01 r_min, and nothing is known of the rows after the last shared
snapshot: runs whose stages end on a criterion are at other stages there). A wall's position is judged only
where the wall moves in the reference run, its force only where some disc touches it in either run: a fixed,
untouched wall cannot differ.

- wall force: max |F_a - F_b| <= Kn (R(k) + D), the error budget (``trajectory.Budget``) turned into a force
  by the normal stiffness; wall position: max |p_a - p_b| <= R(k) + D.
- energy terms (``results.ENERGY_COLUMNS``; NaN: not reported by that engine, never judged as agreement): max
  |E_a - E_b| over the energy scale (the largest total of the reference's kinetic and stored energies and
  the magnitudes of its work terms) <= ``[compare] energy_balance_rel``; a term zero throughout in both is
  left out.
- the energy balance of each engine that reports it: |e_balance_error| relative <= ``energy_balance_rel``.
"""
from __future__ import annotations

import numpy as np

from .verdicts import Verdict

TERMS = ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls", "d_dashpot", "d_slip",
         "d_break")


def aligned(run_a, run_b, onset_t: float):
    """The two series merged on step (suffixes _a, _b), rows from the first shared one to the onset."""
    sa, sb = run_a.series.drop_duplicates("step"), run_b.series.drop_duplicates("step")
    m = sa.merge(sb, on="step", suffixes=("_a", "_b"))
    if not len(m):
        return m
    t = m.t_a - m.t_a.iloc[0]
    return m[t <= onset_t].reset_index(drop=True)


def wall_window(m, onset_t: float, info: dict | None):
    """The rows of ``aligned``'s ``m`` the wall checks judge, and the text that says which: those up to the last
    shared snapshot whose divergence is within R(k) + D (``trajectory.classify``'s ``budget_step`` / ``budget_t``:
    nothing is known of the rows after it) where that comes before the onset; else all rows up to the onset."""
    end = (info or {}).get("budget_t", float("inf"))
    if not len(m) or not end < onset_t:
        return m, ""
    step = info.get("budget_step")
    keep = (m.step <= step) if step is not None else (m.t_a - m.t_a.iloc[0] <= end)
    out_t = info.get("budget_out_t", float("inf"))
    onset = f"before the onset at {onset_t:.3g} s" if onset_t < float("inf") else "and never reaches the onset"
    return m[keep].reset_index(drop=True), (
        f", the last snapshot within the error budget R(k) + D: the divergence leaves it at t = {out_t:.3g} s, {onset}"
        if out_t < float("inf") else ", the last shared snapshot: the divergence stays within R(k) + D up to it")


def wall_checks(run_a, run_b, pair: str, branch: str, budget, kn: float, onset_t: float, decisive: bool,
                info: dict | None = None):
    """Wall position and force rows; ``info``: the pair's ``trajectory.classify`` (the window, ``wall_window``)."""
    m, why = wall_window(aligned(run_a, run_b, onset_t), onset_t, info)
    out = []
    if not len(m):
        return out
    k = float(m.step.iloc[-1] - m.step.iloc[0])
    lim_len = float(budget.rounding(k)) + budget.integrator
    note = "" if decisive else "rigid limit: another contact law, not judged"
    span = f"rows up to t = {float(m.t_a.iloc[-1] - m.t_a.iloc[0]):.3g} s{why}"
    for w in run_a.meta["walls"]:
        n = w["name"]
        cols = [f"wall_{n}_{c}_{s}" for c in ("x", "y", "fx", "fy") for s in "ab"]
        if not all(c in m for c in cols):
            continue
        xa, ya, xb, yb = (m[f"wall_{n}_{c}_{s}"].to_numpy(float) for c, s in (("x", "a"), ("y", "a"), ("x", "b"),
                                                                             ("y", "b")))
        fa = np.hypot(m[f"wall_{n}_fx_a"], m[f"wall_{n}_fy_a"]).to_numpy()
        fb = np.hypot(m[f"wall_{n}_fx_b"], m[f"wall_{n}_fy_b"]).to_numpy()
        if np.any(xa != xa[0]) or np.any(ya != ya[0]):
            dp = float(np.max(np.hypot(xa - xb, ya - yb)))
            out.append(Verdict("wall", branch, f"wall {n} position", pair, f"max |dp| {dp:.3g} m ({span})", dp,
                               lim_len, (dp <= lim_len) if decisive else None, note or "R(k) + D"))
        if np.any(fa != 0) or np.any(fb != 0):
            dfx = m[f"wall_{n}_fx_a"].to_numpy() - m[f"wall_{n}_fx_b"].to_numpy()
            dfy = m[f"wall_{n}_fy_a"].to_numpy() - m[f"wall_{n}_fy_b"].to_numpy()
            df = float(np.max(np.hypot(dfx, dfy)))
            lim = kn * lim_len
            out.append(Verdict("wall", branch, f"wall {n} force", pair,
                               f"max |dF| {df:.3g} N of max |F| {float(fa.max()):.3g} N ({span})", df, lim,
                               (df <= lim) if decisive else None, note or "Kn (R(k) + D)"))
    return out


def energy_scale(series) -> float:
    s = series
    stored = sum(np.abs(s[c].to_numpy(float)) for c in ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t")
                 if c in s)
    work = sum(np.abs(s[c].to_numpy(float)) for c in ("w_gravity", "w_walls") if c in s)
    tot = np.nan_to_num(np.asarray(stored + work, dtype=float))
    return float(np.max(tot)) if np.size(tot) else 0.0


def energy_checks(run_a, run_b, pair: str, branch: str, tol: dict, onset_t: float, decisive: bool, eng_b: str):
    m = aligned(run_a, run_b, onset_t)
    out = []
    if not len(m):
        return out
    scale = energy_scale(run_a.series)
    lim = tol["energy_balance_rel"]
    for term in TERMS:
        ca, cb = f"{term}_a", f"{term}_b"
        if ca not in m or cb not in m:
            continue
        a, b = m[ca].to_numpy(float), m[cb].to_numpy(float)
        if np.all(np.isnan(b)) or np.all(np.isnan(a)):
            out.append(Verdict("energy", branch, term, pair, "not reported", float("nan"), lim, None,
                               f"{eng_b if np.all(np.isnan(b)) else 'the reference'} does not report it (NaN): "
                               "not judged"))
            continue
        ok = np.isfinite(a) & np.isfinite(b)
        if not np.any(a[ok] != 0) and not np.any(b[ok] != 0):
            continue
        diff = float(np.max(np.abs(a[ok] - b[ok]))) / scale if scale > 0 else float("inf")
        part = "" if ok.all() else f"; {int((~ok).sum())} rows NaN in one run, left out"
        out.append(Verdict("energy", branch, term, pair, f"max |dE| {diff * scale:.3g} J of scale {scale:.3g} J",
                           diff, lim, (diff <= lim) if decisive else None,
                           ("" if decisive else "rigid limit: not judged") + part))
    return out


def balance_check(run, eng: str, branch: str, tol: dict) -> Verdict:
    en = run.meta.get("energy", {}).get("balance_error_rel", float("nan"))
    en = float("nan") if en is None else float(en)
    lim = tol["energy_balance_rel"]
    if en != en:
        return Verdict("energy balance", branch, "energy balance error", eng, "not reported", float("nan"), lim,
                       None, "the engine's series has no complete energy account (NaN): not judged")
    return Verdict("energy balance", branch, "energy balance error", eng, f"{en:.2e}", abs(en), lim,
                   abs(en) <= lim)
