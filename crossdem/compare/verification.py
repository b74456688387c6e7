"""The verification suite: contact-level cases with analytic answers, on every engine with the case's contact
law. Its own section of the report (``verification.csv``); it does not count in the case's verdict.

The two-disc impact (restitution, contact duration; ``reference_dem.analytic.normal_impact``) and the disc
on a floor (overlap m g / Kn, floor force; ``resting_overlap``) from ``cases/`` of the working directory,
run with the case's own material parameters where they apply: Kn and its form and tension clip, the
dashpots' beta, density, thickness, gravity. The impact's dt is 2e-6 s or a thousandth of the contact
duration if shorter (the clipped impact's discretisation error in e is about 240 dt / t_c, first order,
tests/test_analytic.py), its duration long enough for the contact; the floor's dt at most a twentieth of
its critical step. Its runs (``verification_requests``) go into compare's batch with the others.

Chung & Ooi (2011) Test 4 (``cases/verify/chung_ooi_test4.toml`` under ``cases_dir``: 17 oblique impacts on a
frictional floor, one run per engine; ``crossdem.verify``) with its own published parameters, not the compared
case's: e_t at the published incidences against the published values (2 %), e_n there against the clipped
closed form (0.5 %), spin and contact-point rebound angle against the disc formulas (2 %, 1 deg).
"""
from __future__ import annotations

import math
from pathlib import Path

from .runs import Request, run_all

APPLIED = (("normal_spring", "kn"), ("normal_spring", "form"), ("normal_spring", "tension"), ("dashpots", "beta"))


def _material(case) -> list[str]:
    """The --set items that give a verification case the compared case's material parameters."""
    if case is None:
        return []
    out = [f"material.density={float(case.density)!r}", f"geometry.thickness={float(case.thickness)!r}"]
    for eff, key in APPLIED:
        if case.has(eff) and key in case.effects[eff].params:
            v = case.param(eff, key)
            out.append(f"effects.{eff}.{key}=" + (f'"{v}"' if isinstance(v, str) else repr(float(v))))
    return out


def verification_cases(cases_dir="cases", case=None) -> tuple:
    """(two-disc impact, disc on a floor) from ``cases_dir`` (default ``cases`` of the working directory: run
    from the repository root), with ``case``'s material parameters where they apply. Raises CaseError naming a
    missing file."""
    from reference_dem.case import load_case
    root = Path(cases_dir)
    mat = _material(case)
    base = load_case(root / "two_disc_impact.toml", mat)
    m = base.mass()
    m_star = m[0] * m[1] / (m[0] + m[1])
    tc = math.pi * math.sqrt(m_star / base.param("normal_spring", "kn"))
    dt = min(2e-6, tc / 1000)
    impact = load_case(root / "two_disc_impact.toml", mat + [
        f"time.dt={dt!r}", f"stages.impact.duration={max(0.005, 2 * tc + 2e-4)!r}", "output.series_every=1",
        f"output.snapshot_every={max(1, int(round(1e-3 / dt)))}"])
    test4_case(cases_dir)                          # refused here when missing, before anything runs
    floor = load_case(root / "disc_on_floor.toml", mat)
    if case is not None and case.has("gravity"):
        floor = load_case(root / "disc_on_floor.toml", mat + [f"effects.gravity.g={float(case.param('gravity', 'g'))!r}"])
    w = math.sqrt(floor.param("normal_spring", "kn") / float(floor.mass()[0]))
    if floor.dt > 0.1 / w:
        floor = load_case(root / "disc_on_floor.toml", [*mat, f"time.dt={0.1 / w!r}"]
                          + ([f"effects.gravity.g={float(case.param('gravity', 'g'))!r}"]
                             if case is not None and case.has("gravity") else []))
    return impact, floor


TEST4 = Path("verify") / "chung_ooi_test4.toml"


def test4_case(cases_dir="cases"):
    """Chung & Ooi Test 4 from ``cases_dir/verify`` (CaseError naming a missing file)."""
    from reference_dem.case import load_case
    return load_case(Path(cases_dir) / TEST4)


def _test4_requests(engines, out: Path, cases_dir) -> list[Request]:
    from ..verify import refusal
    case = test4_case(cases_dir)
    return [Request(f"compare/verification/{eng}/chung_ooi_test4", case, eng,
                    out / "verification" / eng / "chung_ooi_test4") for eng in engines if refusal(eng, case) is None]


def _test4_rows(engines, out: Path, cases_dir, status: dict) -> list[dict]:
    """Test 4 rows in this section's form, at the published incidences: e_t against the published values, e_n,
    spin and rebound angle against the closed forms; a refused engine or a failed run is a row not judged."""
    from .. import verify as v
    case = test4_case(cases_dir)
    pub = v.published(Path(cases_dir) / "verify")
    angles = {p["incidence_deg"] for p in pub}
    rows = []
    for eng in engines:
        why = v.refusal(eng, case)
        err = status.get(f"compare/verification/{eng}/chung_ooi_test4")
        run = None if why or err else v.load_complete(out / "verification" / eng / "chung_ooi_test4")
        if run is None:
            rows.append({"case": "Chung & Ooi Test 4", "quantity": "refused" if why else "run failed", "engine": eng,
                         "value": float("nan"), "exact": float("nan"), "rel_error": float("nan"),
                         "tolerance": v.TOL["e_t"], "note": (why or err or "the run is not complete")[:200]})
            continue
        judged, _ = v.test4_rows(eng, run, case, pub, v.normal_expected(case)["e"])
        for r in judged:
            if round(r["incidence_deg"]) in angles:
                rows.append({"case": "Chung & Ooi Test 4", "quantity": f"{r['quantity']} at {r['incidence_deg']:g} deg",
                             "engine": eng, "value": r["value"], "exact": r["expected"], "rel_error": r["error"],
                             "tolerance": r["tolerance"], "note": f"{r['source']}; {r['note']}",
                             "parameters": "the case's own (published Test 4 inputs)"})
    return rows


def _refusal(eng: str, impact, floor) -> str | None:
    """Why ``eng`` refuses a verification case (its first line), or None."""
    from reference_dem.errors import UnsupportedEffectError
    from adapters import get_adapter
    try:
        get_adapter(eng).check(impact)
        get_adapter(eng).check(floor)
    except UnsupportedEffectError as e:
        return str(e).splitlines()[0][:200]
    return None


def verification_requests(engines: list[str], out: Path, cases_dir="cases", case=None) -> list[Request]:
    """The suite's runs (``runs.Request``, keys ``compare/verification/<engine>/impact`` and ``.../floor``) on
    the engines that accept both cases, into ``out/verification/<engine>/``."""
    impact, floor = verification_cases(cases_dir, case)
    return [Request(f"compare/verification/{eng}/{name}", c, eng, out / "verification" / eng / name)
            for eng in engines if _refusal(eng, impact, floor) is None
            for name, c in (("impact", impact), ("floor", floor))] + _test4_requests(engines, out, cases_dir)


def verification(engines: list[str], out: Path, log=print, cases_dir="cases", batch=None, case=None,
                 status: dict | None = None) -> list[dict]:
    """The two-disc impact and the disc on a floor on every engine, against the analytic answers; each row
    has ``passed`` (|rel_error| within ``verification_rtol`` of ``case``'s [compare] plus a duration's counting
    resolution). ``status``: {key: None or the failure} of :func:`verification_requests` already run as part of
    a batch (``runs.submit``); without it they run here, one after the other. A failed run is a row
    'run failed' (not judged) naming the failure."""
    if status is None:
        status = run_all(verification_requests(engines, out, cases_dir, case), log, batch)
    from reference_dem.analytic import normal_impact, resting_overlap
    from reference_dem.case import COMPARE_DEFAULTS
    from reference_dem.results import load_run
    rtol = (case.compare if case is not None else COMPARE_DEFAULTS)["verification_rtol"]
    rows = []
    impact, floor = verification_cases(cases_dir, case)
    params = ", ".join(s.split("=")[0] for s in _material(case)) or "the verification cases' own"
    m = impact.mass()
    m_star = m[0] * m[1] / (m[0] + m[1])
    kn = impact.param("normal_spring", "kn")
    cn = impact.param("dashpots", "beta") * kn if impact.has("dashpots") else 0.0
    clip = impact.param("normal_spring", "tension") == "clip"
    v0 = float(impact.particles.vx[0] - impact.particles.vx[1])
    e_exact, tc_exact = normal_impact(m_star, kn, cn, v0, clip=clip)
    mf = float(floor.mass()[0])
    g = floor.param("gravity", "g")
    ov_exact = resting_overlap(mf, g, floor.param("normal_spring", "kn"))
    for eng in engines:
        why = _refusal(eng, impact, floor)
        if why is not None:
            rows.append({"case": "both", "quantity": "refused", "engine": eng, "value": float("nan"),
                         "exact": float("nan"), "rel_error": float("nan"), "tolerance": rtol, "note": why})
            continue
        for name, label in (("impact", "two-disc impact"), ("floor", "disc on a floor")):
            lost = status.get(f"compare/verification/{eng}/{name}")
            if lost:
                rows.append({"case": label, "quantity": "run failed", "engine": eng, "value": float("nan"),
                             "exact": float("nan"), "rel_error": float("nan"), "tolerance": rtol, "note": lost[:200]})
            elif name == "impact":
                rows += _impact_rows(load_run(out / "verification" / eng / name), impact.dt, eng, v0, e_exact,
                                     tc_exact, rtol)
            else:
                rows += _floor_rows(load_run(out / "verification" / eng / name), eng, mf, g, ov_exact, rtol)
    rows += _test4_rows(engines, out, cases_dir, status)
    for r in rows:
        r["passed"] = bool(abs(r["rel_error"]) <= r["tolerance"]) if r["rel_error"] == r["rel_error"] else None
        r.setdefault("parameters", params)
        r.setdefault("note", "")
    return rows


def _impact_rows(run, dt: float, eng: str, v0: float, e_exact: float, tc_exact: float, rtol: float) -> list[dict]:
    """The impact's restitution and contact duration on ``eng`` (its run, ``load_run``)."""
    p = run.particles
    last = p[p.snapshot == p.snapshot.max()]
    e = float(last.vx.iloc[1] - last.vx.iloc[0]) / v0
    touching = run.series[run.series.n_contacts > 0].t.to_numpy()
    tc = float(len(touching) * dt) if len(touching) else float("nan")
    return [{"case": "two-disc impact", "quantity": "restitution e", "engine": eng, "value": e,
             "exact": e_exact, "rel_error": (e - e_exact) / e_exact, "tolerance": rtol},
            {"case": "two-disc impact", "quantity": "contact duration (s)", "engine": eng, "value": tc,
             "exact": tc_exact, "rel_error": (tc - tc_exact) / tc_exact,
             "tolerance": rtol + 2 * dt / tc_exact, "note": f"counted in steps of dt = {dt:g} s"}]


def _floor_rows(run, eng: str, mf: float, g: float, ov_exact: float, rtol: float) -> list[dict]:
    """The resting disc's overlap and floor force on ``eng`` (its run, ``load_run``)."""
    _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
    ov = float(cons.overlap.iloc[0]) if len(cons) else float("nan")
    fw = float(run.series.wall_bottom_fy.iloc[-1])
    return [{"case": "disc on a floor", "quantity": "overlap m g / Kn (m)", "engine": eng, "value": ov,
             "exact": ov_exact, "rel_error": (ov - ov_exact) / ov_exact, "tolerance": rtol},
            {"case": "disc on a floor", "quantity": "floor force -m g (N)", "engine": eng, "value": fw,
             "exact": -mf * g, "rel_error": (fw + mf * g) / (mf * g), "tolerance": rtol}]
