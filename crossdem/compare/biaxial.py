"""The specimen quantities of a case with a ``[specimen]``: single-run curves and quantities from the shared
start, and the ensemble of packings.

- curves: RMS of sigma1/sigma3 and eps_v against eps1 (pre-peak / peak / post-peak), decisive only before
  the onset of divergence;
- quantities (``reference_dem.quantities``): on one packing decisive only where the registry says so
  (``single_decisive``); the others by the ensemble: |mean_A - mean_B| <= k sqrt(s_A^2/n_A + s_B^2/n_B);
- left out: the quantities of the shared start state (the registry's ``*_start``), identical by construction
  on every engine (both from one state, and the ensemble's packings are prepared by the reference).
"""
from __future__ import annotations

import math

import numpy as np

from reference_dem import quantities

from .verdicts import Verdict


def judged_quantities(rigid) -> tuple[str, ...]:
    """The compared quantities that can differ between engines (not measured on the shared start state)."""
    return tuple(q for q in (quantities.COMPARED if rigid is None else rigid) if not q.endswith("_start"))


def curve_rms(spec_a, spec_b, column: str, lo: float, hi: float) -> float:
    """RMS difference of column(eps1) between two runs over eps1 in [lo, hi] (on the first run's grid)."""
    ea, eb = spec_a.eps1.to_numpy(), spec_b.eps1.to_numpy()
    sel = (ea >= lo) & (ea <= hi)
    if sel.sum() < 2:
        return float("nan")
    order = np.argsort(eb)
    yb = np.interp(ea[sel], eb[order], spec_b[column].to_numpy()[order])
    return float(np.sqrt(np.mean((spec_a[column].to_numpy()[sel] - yb) ** 2)))


def ensemble_test(a: list[float], b: list[float], k: float) -> tuple[float, float, bool]:
    """(difference of means, k x standard error, agree?) of two samples."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    se = math.sqrt(np.var(a, ddof=1) / len(a) + np.var(b, ddof=1) / len(b)) if min(len(a), len(b)) > 1 else float("nan")
    diff = float(np.mean(a) - np.mean(b))
    return diff, k * se, bool(abs(diff) <= k * se) if se == se else False


def same_start_checks(a: dict, c: dict, onset_t: float, pair: str, branch: str, tol: dict, rigid) -> list[Verdict]:
    """Curves and quantities of two branch results (``runs.branch_results``) from the shared start."""
    out = []
    e_pk = a["q"]["eps1_at_peak"]
    onset_eps = float(np.interp(onset_t if math.isfinite(onset_t) else 1e9, a["spec"].t - a["spec"].t.iloc[0],
                                a["spec"].eps1))
    for col, key in (("ratio", "ratio_rms_atol"), ("eps_v", "eps_v_rms_atol")):
        for rng, lo, hi in (("pre-peak", 0.0, 0.9 * e_pk), ("peak", 0.9 * e_pk, min(1.1 * e_pk, 0.15)),
                            ("post-peak", min(1.1 * e_pk, 0.15), 0.15)):
            rms = curve_rms(a["spec"], c["spec"], col, lo, hi)
            if rms != rms or rigid is not None:     # an empty range; a rigid limit: curves differ
                continue
            decisive = hi <= onset_eps
            out.append(Verdict("same-start", branch, f"{col} RMS, {rng}", pair, f"eps1 in [{lo:.3f}, {hi:.3f}]", rms,
                               tol[key], (rms <= tol[key]) if decisive else None,
                               "" if decisive else "after the divergence onset: informational"))
    for qn in judged_quantities(rigid):
        qd = quantities.get(qn)
        va, vc = a["q"][qn], c["q"][qn]
        diff = qd.difference(va, vc)
        decisive = qd.single_decisive and rigid is None
        lim = qd.limit(tol)
        out.append(Verdict("same-start", branch, qn, pair, f"{va:.4g} / {vc:.4g}", diff, lim,
                           (diff <= lim) if decisive else None,
                           "" if decisive else "single packing: judged by the ensemble"
                           + ("; rigid limit" if rigid is not None else "")))
    return out


def ensemble_checks(ens_a: list[dict], ens_c: list[dict], pair: str, branch: str, tol: dict, rigid) -> list[Verdict]:
    out = []
    for qn in judged_quantities(rigid):
        xa = [r["q"][qn] for r in ens_a]
        xc = [r["q"][qn] for r in ens_c]
        diff, lim, ok = ensemble_test(xa, xc, tol["ensemble_k"])
        out.append(Verdict("ensemble", branch, qn, pair,
                           f"{np.mean(xa):.4g} +- {np.std(xa, ddof=1):.2g} / {np.mean(xc):.4g} +- {np.std(xc, ddof=1):.2g}",
                           abs(diff), lim, ok if rigid is None else None,
                           f"n = {len(xa)} packings" + ("" if rigid is None else
                           "; rigid limit: the reference at the case's Kn is not rigid, see crossdem stiffness")))
    return out
