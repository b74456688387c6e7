"""Diagnosis of a pair that differs: the reference rerun in the other engine's conventions.

When a pair (reference and YADE or LIGGGHTS) differs by more than rounding or fails a decisive check, the
reference runs the same run (a branch: from the same saved state, as the other engine did) again with the
engine option ``conventions = reference_dem.conventions.of_engine(engine, case)`` (those that apply to the case;
``adapters/reference.py``), and
every failed check of the pair is taken again between that run and the engine's:

- the same-start divergence is explained if the residual (the largest disc distance at the snapshot that
  decided the pair's class, ``trajectory.classify``'s ``k_class``: the first of its worst class up to the
  onset) is within max(R(k), EXPLAINED_FRACTION x the original distance there): "explained by
  <conventions> (residual x r_min)";
- any other failed check is explained if it passes against the rerun;
- otherwise "unexplained: implementation difference" (also when no conventions are known or the reference
  cannot take them yet), and the check stays failed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

EXPLAINED_FRACTION = 0.01     # the conventions account for 99 % of the distance at least


def conventions_of(engine: str, case=None) -> tuple[tuple[str, ...] | None, str]:
    """(the conventions of ``engine`` the reference can reproduce, why none) from ``reference_dem.conventions``;
    with ``case``, only those that apply to it (``of_engine(engine, case)``: what the rerun reproduces)."""
    try:
        from reference_dem import conventions
    except ImportError:
        return None, "reference_dem.conventions is not available"
    from .runs import declared_options
    if not declared_options("reference", {"conventions": ""}):
        return None, "the reference engine has no 'conventions' option"
    names = tuple(conventions.of_engine(engine, case))
    return (names, "") if names else (None, f"no conventions of {engine} known" + (" for this case" if case else ""))


def rerun_cases(case, eng_out: Path, names) -> dict:
    """{run name: the case that run was made from}: a branch from the engine's own saved state."""
    from reference_dem.case import branch_case, read_state
    if not case.branches:
        return {case.name: case}
    state_path = (eng_out / "initial_state.json").resolve()
    state = read_state(state_path)
    return {b.name: branch_case(case, b, state, state_path=state_path) for b in case.branches if b.name in names}


def rerun_requests(case, eng: str, eng_out: Path, names, out: Path, conv: tuple, ref_options: dict) -> dict:
    """{run name: ``runs.Request``} of the reference rerun in ``conv`` of the runs ``names`` of ``eng`` (into
    ``out/diagnosis/<engine>/<name>``), to be run as a batch (``runs.submit``); each is one run directory."""
    from .runs import Request
    opts = {**ref_options, "conventions": ",".join(conv)}
    return {name: Request(f"compare/diagnosis/{eng}/{name}", c, "reference", out / "diagnosis" / eng / name, opts)
            for name, c in rerun_cases(case, eng_out, names).items()}


def explain(rows, again: dict, info: dict, info_again: dict, conv: tuple, r_min: float, budget) -> None:
    """Mark the failed ``rows`` of one run pair explained or unexplained (in place) from ``again``: {(kind,
    quantity): Verdict} of the same checks against the rerun; ``info``/``info_again``: the divergence classes
    (``trajectory.classify``) of the original pair and of the rerun's."""
    label = "+".join(conv)
    for v in rows:
        if v.kind == "divergence" and info.get("class") not in ("identical", "rounding", "undetermined"):
            res = info_again.get("residual", float("nan"))
            k = info.get("k_class", 0)
            lim = max(float(budget.rounding(k)), EXPLAINED_FRACTION * info["d_class"] * r_min) / r_min
            if res == res and res <= lim:
                v.passed = True if v.passed is False else v.passed
                v.note += f"; explained by {label} (residual {res:.2e} r_min)"
            else:
                v.note += f"; unexplained: implementation difference (residual {res:.2e} r_min with {label})"
            continue
        if v.passed is not False:
            continue
        w = again.get((v.kind, v.quantity))
        if w is not None and w.passed:
            v.passed = True
            v.note = (v.note + "; " if v.note else "") + f"explained by {label} (rerun: {w.values})"
        else:
            v.note = (v.note + "; " if v.note else "") + (
                f"unexplained: implementation difference (with {label}: {w.values if w else 'not measured'})")


def unexplained(rows, why: str) -> None:
    for v in rows:
        if v.passed is False:
            v.note = (v.note + "; " if v.note else "") + f"unexplained: implementation difference ({why})"


def residual(tr: dict, k: int) -> float:
    """The largest disc distance of a trajectory (``trajectory.trajectory``) at step ``k`` from its start."""
    at = np.nonzero(tr["k"] == k)[0]
    return float(tr["d"][at[0]]) if at.size else float("nan")
