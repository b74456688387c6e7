"""``crossdem verify``: the Chung & Ooi (2011) impact-level benchmarks posed in 2D for discs, on every engine.

Cases: ``cases/verify/*.toml`` (from the working directory, ``--cases``; their numbers are derived in
``crossdem.verify_cases``); published values: ``cases/verify/published/chung_ooi_2011_test4.csv`` (with its
source). Every run goes through compare's batch (``crossdem.compare.runs.Request``/``run_all``:
``adapters.run_into``, reused when finished). A run that is not complete yields no PASS.

Test 4 (oblique impact on a flat frictional wall, 17 incidences in one case: one disc per angle). Rigid-body
impulses of a disc (mass m, I = kappa m R^2, kappa = 1/2) hitting a wall at normal speed v_n and tangential
speed v_t > 0, no initial spin, normal restitution e, Coulomb mu, sliding throughout the contact:
  normal impulse        J_n = m (1 + e) v_n,           v_n' = e v_n
  tangential impulse    J_t = mu J_n (against v_t),    v_t' = v_t - mu (1 + e) v_n
  spin                  I omega' = -J_t R  =>  omega' R = -mu (1 + e) v_n / kappa = -2 mu (1 + e) v_n
  contact point         u' = v_t' + omega' R = v_t - (1 + 1/kappa) mu (1 + e) v_n = v_t - 3 mu (1 + e) v_n
  rebound angle         tan(phi) = u' / v_n' = (tan(theta) - 3 mu (1 + e)) / e,   tan(theta) = v_t / v_n
  e_t = v_t' / v_t      = 1 - mu (1 + e) cot(theta)
Sliding lasts the whole contact while u stays > 0, i.e. u' >= 0: tan(theta) >= 3 mu (1 + e) (disc; the sphere's
kappa = 2/5 gives 7/2 mu (1 + e)). Hence e_t in gross sliding has no inertia in it and holds for discs as for
spheres: the published e_t (40-80 deg) is compared directly. Spin and rebound angle depend on kappa: they are
disc-specific and judged against the disc formulas above (the published sphere values, -2.5 mu (1+e) v_n / R and
(tan(theta) - 3.5 mu (1+e)) / e, are not comparable and only plotted). Below the threshold (sticking / micro-slip)
the answer depends on Kt/Kn and the tangential law: reported, not judged. Check (docstring formulas against the
impulses): tests/test_verify.py.

Tests 1-3 (normal contact only): the published numbers are Hertz's; our law is linear, so the runs are judged
against the linear closed forms (reference_dem.analytic.normal_impact with the case's clip; contact duration
pi sqrt(m*/Kn), peak overlap v sqrt(m*/Kn), peak force v sqrt(Kn m*) when undamped), and the Hertz values are
printed beside them for orientation only. Test 3: the restitution of the clipped contact against the input e
(its beta solved for the clip); the note gives the e that the unclipped formula's beta would have given.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

TOL = {"e_t": 0.02, "spin": 0.02, "angle_deg": 1.0, "normal": 5e-3}
PUBLISHED = Path("published") / "chung_ooi_2011_test4.csv"
ENGINES = ("reference", "yade", "liggghts", "pymunk")
COLUMNS = ["test", "quantity", "engine", "incidence_deg", "value", "expected", "source", "error", "tolerance",
           "status", "note"]


def published(cases_dir) -> list[dict]:
    """The published Test 4 values: [{incidence_deg, e_t, rebound_spin_rad_s, rebound_angle_deg}]."""
    path = Path(cases_dir) / PUBLISHED
    from reference_dem.errors import CaseError
    if not path.is_file():
        raise CaseError("--cases", str(cases_dir), f"a directory holding {PUBLISHED} (run from the repository root)")
    with open(path, newline="") as f:
        rows = csv.DictReader(ln for ln in f if not ln.startswith("#"))
        return [{k: float(v) for k, v in row.items()} for row in rows]


def load_cases(cases_dir) -> dict:
    """{case name: Case} of every ``*.toml`` in ``cases_dir`` (CaseError when there is none)."""
    from reference_dem.case import load_case
    from reference_dem.errors import CaseError
    files = sorted(Path(cases_dir).glob("*.toml"))
    if not files:
        raise CaseError("--cases", str(cases_dir), "a directory of verification cases (cases/verify)")
    cases = {}
    for f in files:
        c = load_case(f)
        cases[c.name] = c
    return cases


def refusal(engine: str, case) -> str | None:
    """Why ``engine`` refuses ``case`` (every reason, one line), or None."""
    from adapters import get_adapter
    from reference_dem.errors import UnsupportedEffectError
    try:
        get_adapter(engine).check(case)
    except UnsupportedEffectError as e:
        return " ".join(str(e).split())[:400]
    return None


def requests(engines, out: Path, cases: dict, prefix: str = "verify") -> list:
    """One ``Request`` per case and engine that accepts it, into ``out/<engine>/<case name>``."""
    from .compare.runs import Request
    return [Request(f"{prefix}/{eng}/{name}", c, eng, Path(out) / eng / name, command=("crossdem", "verify"))
            for eng in engines for name, c in cases.items() if refusal(eng, c) is None]


def load_complete(run_dir: Path):
    """The run, or None when it is not complete."""
    from reference_dem.errors import ResultError
    from reference_dem.fileio import read_json
    from reference_dem.results import load_run
    meta = read_json(run_dir / "meta.json") if (run_dir / "meta.json").exists() else None
    if not isinstance(meta, dict) or meta.get("status") != "complete":
        return None
    try:
        return load_run(run_dir)
    except ResultError:
        return None


def _row(test, quantity, engine, value, expected, source, tol, kind="relative", incidence=float("nan"), note=""):
    if kind == "relative":
        err = (value - expected) / abs(expected) if expected else float("nan")
    else:
        err = value - expected
    ok = abs(err) <= tol if err == err else None
    return {"test": test, "quantity": quantity, "engine": engine, "incidence_deg": incidence, "value": value,
            "expected": expected, "source": source, "error": err, "tolerance": tol,
            "status": {True: "PASS", False: "FAIL", None: "NOT JUDGED"}[ok],
            "note": (f"{kind} error" + (f"; {note}" if note else ""))}


def _end_states(run):
    """(first snapshot's discs, last snapshot's discs), in disc order."""
    p = run.particles
    first = p[p.snapshot == p.snapshot.min()].sort_values("id" if "id" in p.columns else "i")
    last = p[p.snapshot == p.snapshot.max()].sort_values("id" if "id" in p.columns else "i")
    return first.reset_index(drop=True), last.reset_index(drop=True)


def test4_measure(run, case) -> list[dict]:
    """Per disc: incidence, e_t, e_n, spin, contact-point rebound angle, and the disc formulas."""
    mu = math.tan(math.radians(case.param("coulomb", "wall_phi_deg")))
    first, last = _end_states(run)
    out = []
    for k in range(len(first)):
        a, b = first.iloc[k], last.iloc[k]
        r = float(a.r)
        vn, vt = -float(a.vy), float(a.vx)
        theta = math.degrees(math.atan2(vt, vn))
        e_n = float(b.vy) / vn
        out.append({"incidence_deg": theta, "e_t": float(b.vx) / vt, "e_n": e_n, "spin": float(b.omega),
                    "rebound_angle_deg": math.degrees(math.atan2(float(b.vx) + float(b.omega) * r, float(b.vy))),
                    "vn": vn, "r": r, "mu": mu})
    return out


def disc_formulas(theta_deg: float, mu: float, e: float, vn: float, r: float) -> dict:
    """Rigid-body gross-sliding answers for a disc (module docstring), and whether theta is in gross sliding."""
    t = math.tan(math.radians(theta_deg))
    return {"e_t": 1.0 - mu * (1.0 + e) / t, "spin": -2.0 * mu * (1.0 + e) * vn / r,
            "rebound_angle_deg": math.degrees(math.atan((t - 3.0 * mu * (1.0 + e)) / e)),
            "sliding": t >= 3.0 * mu * (1.0 + e)}


def test4_rows(engine: str, run, case, pub: list[dict], e: float) -> tuple[list[dict], list[dict]]:
    """(table rows, per-disc measurements) of Test 4 on ``engine``."""
    meas = test4_measure(run, case)
    rows = []
    for m in meas:
        th = m["incidence_deg"]
        f = disc_formulas(th, m["mu"], e, m["vn"], m["r"])
        m["formula"] = f
        rows.append(_row("4", "e_n", engine, m["e_n"], e, "linear closed form (clipped)", TOL["normal"],
                         incidence=round(th, 6)))
        for p in pub:
            if abs(p["incidence_deg"] - th) < 1e-6:
                rows.append(_row("4", "e_t", engine, m["e_t"], p["e_t"], "published (Chung & Ooi 2011)", TOL["e_t"],
                                 incidence=round(th, 6)))
        if f["sliding"]:
            rows.append(_row("4", "spin omega' (rad/s)", engine, m["spin"], f["spin"], "disc formula", TOL["spin"],
                             incidence=round(th, 6)))
            rows.append(_row("4", "rebound angle (deg)", engine, m["rebound_angle_deg"], f["rebound_angle_deg"],
                             "disc formula", TOL["angle_deg"], kind="absolute", incidence=round(th, 6)))
    return rows, meas


def normal_expected(case) -> dict:
    """The linear closed forms of a normal-impact case: e, duration; undamped peak overlap and force."""
    from reference_dem.analytic import normal_impact
    m = case.mass()
    p = case.particles
    kn = case.param("normal_spring", "kn")
    cn = case.param("dashpots", "beta") * kn if case.has("dashpots") else 0.0
    if p.n == 2:
        m_star, v0 = float(m[0] * m[1] / (m[0] + m[1])), float(p.vx[0] - p.vx[1])
    else:
        m_star, v0 = float(m[0]), float(-p.vy[0])
    e, tc = normal_impact(m_star, kn, cn, v0, clip=case.param("normal_spring", "tension") == "clip")
    return {"e": e, "tc": tc, "dmax": v0 * math.sqrt(m_star / kn), "fmax": v0 * math.sqrt(kn * m_star),
            "m_star": m_star, "v0": v0, "kn": kn, "undamped": cn == 0.0}


def normal_rows(engine: str, run, case, test: str) -> tuple[list[dict], dict]:
    """Rows of a Test 1-3 case on ``engine`` and its measured force-time curve."""
    from reference_dem.analytic import normal_impact
    x = normal_expected(case)
    first, last = _end_states(run)
    s = run.series
    if len(first) == 2:
        e = float(last.vx[1] - last.vx[0]) / x["v0"]
    else:
        e = float(last.vy[0]) / x["v0"]
    dt = case.dt
    touching = s[s.n_contacts > 0]
    tc = len(touching) * dt * (int(s.step.iloc[1] - s.step.iloc[0]) if len(s) > 1 else 1)
    overlap = (2.0 * s.e_spring_n / x["kn"]) ** 0.5
    force = (s[[c for c in s.columns if c.endswith("_fy") and c.startswith("wall_")][0]].abs()
             if len(first) == 1 else x["kn"] * overlap)
    curve = {"t": s.t.to_numpy(), "overlap": overlap.to_numpy(), "force": force.to_numpy()}
    from .verify_cases import hertz_reference
    hz = hertz_reference(case.name) or {}
    rows = [_row(test, "restitution e", engine, e, x["e"], "linear closed form (clipped)", TOL["normal"])]
    rows.append(_row(test, "contact duration (s)", engine, tc, x["tc"], "linear closed form", TOL["normal"]
                     + 2 * dt / x["tc"], note=f"counted in steps of dt = {dt:.4g} s" + _hz(hz, "tc")))
    if x["undamped"]:
        rows.append(_row(test, "peak overlap (m)", engine, float(overlap.max()), x["dmax"], "linear closed form",
                         TOL["normal"], note="sqrt(2 e_spring_n / Kn)" + _hz(hz, "dmax")))
        rows.append(_row(test, "peak force (N)", engine, float(force.max()), x["fmax"], "linear closed form",
                         TOL["normal"], note=_hz(hz, "fmax")[2:]))
    else:
        z = -math.log(x["e"]) / math.sqrt(math.pi ** 2 + math.log(x["e"]) ** 2)
        trap = normal_impact(x["m_star"], x["kn"], 2 * z * math.sqrt(x["kn"] * x["m_star"]), 1.0, clip=True)[0]
        rows[0]["note"] += f"; the unclipped formula's beta would give e = {trap:.4f} (section 1.3's trap)"
    return rows, curve


def _hz(hz: dict, key: str) -> str:
    return f"; Hertz (published inputs, not compared): {hz[key]:.4g}" if key in hz else ""


def engine_times(out: Path, engines, cases) -> dict:
    """{engine: total wall time (s) of its runs, from their meta}."""
    from reference_dem.fileio import read_json
    times = {}
    for eng in engines:
        ts = [read_json(Path(out) / eng / n / "meta.json").get("wall_time_s") for n in cases
              if (Path(out) / eng / n / "meta.json").exists()]
        ts = [t for t in ts if isinstance(t, (int, float))]
        if ts:
            times[eng] = float(sum(ts))
    return times


def judge(engines, out: Path, cases: dict, status: dict, pub: list[dict], prefix: str = "verify") -> tuple:
    """(rows, curves) of every case on every engine: refusals and failed runs are rows that do not pass.
    ``status``: {request key: None or the failure} from ``runs.submit``/``run_all``."""
    rows, curves = [], {}
    for name, case in cases.items():
        test = name.split("_")[2][4:] if name.startswith("chung_ooi_test") else name
        for eng in engines:
            why = refusal(eng, case)
            if why is not None:
                rows.append(dict(_row(test, "refused", eng, float("nan"), float("nan"), "", float("nan")),
                                 status="REFUSED", note=why))
                continue
            err = status.get(f"{prefix}/{eng}/{name}")
            run = None if err else load_complete(Path(out) / eng / name)
            if run is None:
                rows.append(dict(_row(test, "run failed", eng, float("nan"), float("nan"), "", float("nan")),
                                 status="NOT RUN", note=(err or "the run is not complete")[:300]))
                continue
            if name == "chung_ooi_test4":
                r, meas = test4_rows(eng, run, case, pub, normal_expected(case)["e"])
                curves[(name, eng)] = meas
            else:
                r, curves[(name, eng)] = normal_rows(eng, run, case, test)
            for x in r:
                x["case"] = name
            rows += r
    for x in rows:
        x.setdefault("case", "")
    return rows, curves


def fmt(x) -> str:
    if isinstance(x, float):
        return "" if x != x else f"{x:.4g}"
    return str(x)


def test4_markdown(rows: list[dict], curves: dict) -> list[str]:
    """Test 4 per incidence: e_t (published, disc formula, each engine), e_n, spin and rebound angle (disc
    formula, each engine), and each engine's status over the angle's judged rows."""
    engines = [e for (n, e) in curves if n == "chung_ooi_test4"]
    if not engines:
        return []
    pub = {r["incidence_deg"]: r["expected"] for r in rows if r["test"] == "4" and r["quantity"] == "e_t"}
    head = (["theta (deg)", "e_t published", "e_t disc formula"] + [f"e_t {e}" for e in engines]
            + [f"e_n {e}" for e in engines]
            + ["spin formula (rad/s)"] + [f"spin {e}" for e in engines] + ["angle formula (deg)"]
            + [f"angle {e}" for e in engines] + [f"status {e}" for e in engines])
    out = ["## Test 4: oblique impact on a frictional floor (discs)", "",
           "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    meas = {e: curves[("chung_ooi_test4", e)] for e in engines}
    for k, m0 in enumerate(meas[engines[0]]):
        th, f = round(m0["incidence_deg"], 6), m0["formula"]
        st = []
        for e in engines:
            s = {r["status"] for r in rows if r["test"] == "4" and r["engine"] == e and r["incidence_deg"] == th}
            word = "FAIL" if "FAIL" in s else "PASS" if "PASS" in s else "NOT JUDGED"    # never PASS by default
            st.append(word + ("" if f["sliding"] else " (e_n only: sticking)"))
        cell = [fmt(th), fmt(pub.get(th, float("nan"))), fmt(f["e_t"]) if f["sliding"] else "(sticking)"]
        cell += [fmt(meas[e][k]["e_t"]) for e in engines] + [fmt(meas[e][k]["e_n"]) for e in engines]
        cell += [fmt(f["spin"]) if f["sliding"] else ""] + [fmt(meas[e][k]["spin"]) for e in engines]
        cell += [fmt(f["rebound_angle_deg"]) if f["sliding"] else ""]
        cell += [fmt(meas[e][k]["rebound_angle_deg"]) for e in engines] + st
        out.append("| " + " | ".join(cell) + " |")
    return out + [""]


def table_markdown(rows: list[dict], times: dict, curves: dict | None = None) -> str:
    cols = ["test", "quantity", "incidence_deg", "engine", "value", "expected", "source", "error", "tolerance",
            "status", "note"]
    lines = ["# crossdem verify: Chung & Ooi (2011) impact tests posed for discs", "",
             "Tolerances: e_t 2 % of the published value; spin 2 % and rebound angle 1 deg of the disc formulas "
             "(gross sliding only); e_n and Tests 1-3 0.5 % of the linear closed forms. Published spin and angle are a "
             "sphere's: not compared.", ""]
    lines += test4_markdown(rows, curves or {})
    lines += ["## Every judged value", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")).replace("|", "/") for c in cols) + " |" for r in rows]
    n = {s: sum(r["status"] == s for r in rows) for s in ("PASS", "FAIL", "NOT RUN", "REFUSED", "NOT JUDGED")}
    lines += ["", "summary: " + ", ".join(f"{v} {k}" for k, v in n.items() if v),
              "wall time per engine (s, all its runs): " + ", ".join(f"{e} {t:.3g}" for e, t in times.items())]
    return "\n".join(lines) + "\n"


def write_tables(rows, times, out: Path, curves: dict | None = None) -> None:
    import pandas as pd
    from reference_dem.fileio import atomic_text
    Path(out).mkdir(parents=True, exist_ok=True)
    atomic_text(Path(out) / "verify.csv", pd.DataFrame(rows, columns=["case"] + COLUMNS).to_csv(index=False))
    atomic_text(Path(out) / "verify.md", table_markdown(rows, times, curves))


def exit_code(rows) -> int:
    """0: every judged row passes; 1: a run failed; 3: a row fails; 4: nothing judged (every engine refused)."""
    if any(r["status"] == "NOT RUN" for r in rows):
        return 1
    if any(r["status"] == "FAIL" for r in rows):
        return 3
    return 0 if any(r["status"] == "PASS" for r in rows) else 4


def verify(engines, out, cases_dir="cases/verify", jobs: int | None = 1, log=print, quiet: bool = True,
           figures: bool = True) -> tuple[int, list[dict]]:
    """Run (or reuse) every case of ``cases_dir`` on ``engines`` into ``out/<engine>/<case>``, judge them, write
    ``verify.md``, ``verify.csv`` and one figure per test into ``out``. Returns (exit code, rows)."""
    from .compare.runs import run_all
    from .progress import Batch
    out = Path(out)
    pub = published(cases_dir)
    cases = load_cases(cases_dir)
    reqs = requests(engines, out, cases)
    status = run_all(reqs, log, Batch(len(reqs), quiet=quiet), jobs=jobs, options_file=True)
    rows, curves = judge(engines, out, cases, status, pub)
    times = engine_times(out, engines, cases)
    write_tables(rows, times, out, curves)
    if figures:
        from .verify_figures import write_figures
        write_figures(curves, cases, pub, out, rows)
    return exit_code(rows), rows
