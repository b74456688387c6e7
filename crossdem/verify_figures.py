"""The figures of ``crossdem verify``, one per Chung & Ooi test as in the paper: Tests 1-2 force against time
and against overlap (with the linear closed form's peak), Test 3 the rebound restitution against the input
e, Test 4 e_t, rebound spin and contact-point rebound angle against the incidence (engines, published values,
disc formulas)."""
from __future__ import annotations

import math
from pathlib import Path

MARKERS = {"reference": "o", "yade": "s", "liggghts": "^", "pymunk": "x"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fig_test4(curves: dict, case, pub: list[dict], e: float, path: Path) -> None:
    from .verify import disc_formulas
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    mu = math.tan(math.radians(case.param("coulomb", "wall_phi_deg")))
    vn = -float(case.particles.vy[0])
    r = float(case.particles.r[0])
    v = math.hypot(float(case.particles.vx[0]), vn)
    th = [x / 2 for x in range(2, 180)]
    f = [disc_formulas(t, mu, e, v * math.cos(math.radians(t)), r) for t in th]
    lim = math.degrees(math.atan(3 * mu * (1 + e)))
    for k, (key, label) in enumerate((("e_t", "tangential restitution e_t = v_t'/v_t"),
                                      ("spin", "rebound spin omega' (rad/s)"),
                                      ("rebound_angle_deg", "contact-point rebound angle (deg)"))):
        a = ax[k]
        a.plot([t for t, x in zip(th, f) if x["sliding"] or key == "e_t"],
               [x[key] for t, x in zip(th, f) if x["sliding"] or key == "e_t"], "k-", lw=1,
               label="rigid-body gross sliding (disc)")
        for (name, eng), meas in curves.items():
            if name == case.name:
                a.plot([m["incidence_deg"] for m in meas], [m[key] for m in meas], MARKERS.get(eng, "+"),
                       mfc="none", label=eng)
        pk = {"e_t": "e_t", "spin": "rebound_spin_rad_s", "rebound_angle_deg": "rebound_angle_deg"}[key]
        a.plot([p["incidence_deg"] for p in pub], [p[pk] for p in pub], "r*", ms=9,
               label="Chung & Ooi 2011" + ("" if key == "e_t" else " (sphere: not comparable)"))
        a.axvline(lim, color="0.6", ls=":", lw=1)
        a.set_xlabel("incident angle theta (deg)")
        a.set_ylabel(label)
        a.grid(alpha=0.3)
        if key == "e_t":
            a.set_ylim(0, 1.05)
    for a in ax:
        a.legend(fontsize=7)
    fig.suptitle(f"Test 4 (discs): |v| = {v:g} m/s, mu = {mu:.3g}, e = {e:.3g}; dotted: tan theta = 3 mu (1 + e)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_normal(curves: dict, cases: dict, test: str, path: Path) -> None:
    from .verify import normal_expected
    plt = _plt()
    names = [n for n in cases if n.startswith(f"chung_ooi_test{test}")]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for n in names:
        x = normal_expected(cases[n])
        for (name, eng), c in curves.items():
            if name == n:
                ax[0].plot(c["t"] * 1e6, c["force"], label=f"{eng}", lw=1)
                ax[1].plot(c["overlap"] * 1e6, c["force"], label=f"{eng}", lw=1)
        ax[0].axhline(x["fmax"], color="k", ls=":", lw=1, label="linear closed form F_max")
        ax[1].plot([x["dmax"] * 1e6], [x["fmax"]], "k*", ms=9, label="linear closed form peak")
    ax[0].set_xlabel("t (us)")
    ax[1].set_xlabel("overlap (um)")
    for a in ax:
        a.set_ylabel("normal force (N)")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.suptitle(f"Test {test} (discs, linear spring): {', '.join(names)}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_test3(rows: list[dict], cases: dict, path: Path) -> None:
    import math
    from reference_dem.analytic import normal_impact
    from .verify import normal_expected
    plt = _plt()
    fig, a = plt.subplots(figsize=(5.5, 4.5))
    a.plot([0, 1], [0, 1], "k-", lw=1, label="v_out / v_in = e")
    trap = []
    for n, c in cases.items():
        x = normal_expected(c)
        if n.startswith("chung_ooi_test3") and 0 < x["e"] < 1:
            z = -math.log(x["e"]) / math.sqrt(math.pi ** 2 + math.log(x["e"]) ** 2)
            trap.append((x["e"], normal_impact(x["m_star"], x["kn"], 2 * z * math.sqrt(x["kn"] * x["m_star"]), 1.0)[0]))
    a.plot([t[0] for t in trap], [t[1] for t in trap], "r+", ms=9,
           label="beta of the unclipped formula, clipped (closed form)")
    for eng in sorted({r["engine"] for r in rows}):
        pts = [(r["expected"], r["value"]) for r in rows if r["engine"] == eng]
        a.plot([p[0] for p in pts], [p[1] for p in pts], MARKERS.get(eng, "+"), mfc="none", label=eng)
    a.set_xlabel("input e (clipped closed form)")
    a.set_ylabel("measured v_out / v_in")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("Test 3 (discs): restitution")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(curves: dict, cases: dict, pub: list[dict], out: Path, rows: list[dict] | None = None) -> list[str]:
    """test1.png .. test4.png in ``out`` for the tests among ``cases``; returns their names."""
    from .verify import normal_expected
    out = Path(out)
    made = []
    if "chung_ooi_test4" in cases:
        fig_test4(curves, cases["chung_ooi_test4"], pub, normal_expected(cases["chung_ooi_test4"])["e"],
                  out / "test4.png")
        made.append("test4.png")
    for test in ("1", "2"):
        if any(n.startswith(f"chung_ooi_test{test}") for n in cases):
            fig_normal(curves, cases, test, out / f"test{test}.png")
            made.append(f"test{test}.png")
    if rows is not None and any(r["test"] == "3" for r in rows):
        fig_test3([r for r in rows if r["test"] == "3" and r["quantity"] == "restitution e"
                   and r["status"] in ("PASS", "FAIL")], cases, out / "test3.png")
        made.append("test3.png")
    return made
