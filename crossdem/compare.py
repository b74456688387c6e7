"""``crossdem compare``: run one case on several engines and judge whether they agree.

Two kinds of evidence, kept apart, because granular assemblies are chaotic:
- same-start divergence: from the identical saved state, the largest particle-position
  difference between two engines against time. A faithful pair starts near round-off (first
  snapshot below ``divergence_faithful_below`` x r_min) and grows smoothly; a model mismatch
  jumps at once. Before the divergence onset the single-run curves are compared directly.
- statistical agreement: an ensemble of initial packings ([compare] seeds); per quantity, the
  engines differ if |mean_A - mean_B| > k sqrt(s_A^2/n_A + s_B^2/n_B) (a two-sample z test at
  k = 2, i.e. about 95 %), with s the spread between packings of one engine.
Plus the contact-level verification: the two-disc impact and the disc on a floor for every
engine beside the analytic answers. Exit status: 0 agree, 3 disagree (1 run failed, 2 bad input).
The quantities compared, their tolerance kind ([compare] key, relative or absolute), which are decisive
on one packing and which a rigid-limit engine is compared on: ``reference_dem.quantities``.
"""
from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reference_dem import quantities
from reference_dem.fileio import atomic_text, jsonable, read_json

from .figures import COLORS, pyplot, save_figure
from .progress import Batch

EXIT_AGREE, EXIT_DISAGREE = 0, 3
QUANTITIES = quantities.COMPARED          # the registry's compared quantities (reference_dem.quantities)


def rigid_limit_quantities(engine: str):
    """None for an engine with the case's contact law; for a rigid-contact engine (pymunk: no Kn, Kt, dashpots)
    the quantities it is compared on, those that do not depend on the contact stiffness (the registry's
    ``rigid`` ones)."""
    from adapters import ENGINES
    cls = ENGINES.get(engine)
    return quantities.names("compare", rigid_limit=True) if getattr(cls, "rigid_limit", False) else None


def engine_label(engine: str) -> str:
    return f"{engine} (rigid limit)" if rigid_limit_quantities(engine) is not None else engine


@dataclass
class Verdict:
    kind: str              # 'same-start', 'ensemble', 'divergence', 'verification', 'energy'
    branch: str
    quantity: str
    engines: str
    values: str
    difference: float
    tolerance: float
    passed: bool | None    # None: informational (after the divergence onset)
    note: str = ""


# ----------------------------------------------------------------------------- running (or reusing)
def same_run(meta_path: Path, case, engine: str, version: str | None) -> bool:
    """Whether ``meta_path`` is the meta of a complete run of this case (as run) on this engine and version
    (None: any version)."""
    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        return False
    same_case = json.loads(json.dumps(dict(case.raw), default=jsonable)) == meta.get("case")
    return (meta.get("status") == "complete" and same_case and meta.get("engine", {}).get("name") == engine
            and (version is None or meta.get("engine", {}).get("version") == version))


def same_packing(a, b) -> bool:
    """Whether cases ``a`` and ``b`` are the same run: the same case text (so the same generated packing,
    seed included, and the same everything else) and, as a check of the generator, the same discs."""
    from reference_dem.case import dump_toml
    pa, pb = a.particles, b.particles
    return (dump_toml(a.raw) == dump_toml(b.raw) and pa.n == pb.n
            and all(np.array_equal(getattr(pa, c), getattr(pb, c)) for c in ("x", "y", "r", "vx", "vy", "omega")))


def finished_runs(case, engine: str, out: Path) -> bool:
    """Whether ``out`` holds finished runs of this case (as run: ``meta.case``) on this engine and version: with
    branches, the reference's preparation and every branch from its saved state."""
    from adapters import get_adapter
    from reference_dem.case import branch_case, read_state
    if engine != "reference":
        version = get_adapter(engine).profile().version()
    else:
        from reference_dem import __version__ as version
    if not case.branches:
        return same_run(out / "meta.json", case, engine, version)
    if not same_run(out / "prepare" / "meta.json", case, "reference", None):
        return False
    state = read_state(out / "initial_state.json")
    return all(same_run(out / b.name / "meta.json",
                        branch_case(case, b, state, state_path=(out / "initial_state.json").resolve()), engine, version)
               for b in case.branches)


def run_or_reuse(case, engine: str, out: Path, log=print, batch: Batch | None = None) -> dict:
    """Run a case (with branches) on an engine into ``out``, or reuse a finished run of the same case and
    engine version. Returns {run name: run directory}. ``batch`` counts it (crossdem.progress)."""
    from adapters import get_adapter
    from reference_dem.case import dump_toml
    adapter = get_adapter(engine)
    names = ["prepare"] + [b.name for b in case.branches] if case.branches else [case.name]
    dirs = {n: (out / n if case.branches else out) for n in names}
    reusable = finished_runs(case, engine, out)
    batch = batch if batch is not None else Batch(0, quiet=True)
    if reusable:
        log(f"  {engine}: reusing the finished runs in {out}")
        batch.skip()
        return dirs
    log(f"  {engine}: running {case.name} into {out}")
    with batch.start(f"{engine} {case.name} ({'/'.join(out.parts[-2:])})") as progress:
        adapter.run(case, out, command=["crossdem", "compare"], case_text=dump_toml(case.raw), progress=progress)
    return dirs


# ----------------------------------------------------------------------------- measuring
def branch_results(run_dir: Path) -> dict:
    """Specimen curves, the six points and the compared quantities of one branch run (its compression stage,
    measured in memory by ``reference_dem.quantities.measure``)."""
    from reference_dem.results import load_run
    m = quantities.measure(load_run(run_dir))
    return {"run": m.run, "spec": m.spec, "points": m.points, "measures": m.measures, "q": quantities.values(m)}


def keep_read_snapshots(run_dir: Path, r: dict) -> dict:
    """Cut an ensemble member's branch run down to the snapshots compare reads of it, once measured (``r``:
    its ``branch_results``): the six points of Figs. 4-5 (the quantities read the stage's first and the
    peak's) and those not labelled periodic (initial, stage ends). Which snapshot is nearest a point cannot be known
    before the run (the peak is the stage's largest stress ratio), so the run writes the case's snapshots
    and the rest are dropped here; every snapshot a point chose is kept, so it stays the nearest and the
    quantities measured again are the same. Rows are kept as written; ``meta.snapshots_kept`` records it,
    and large files (native engine output included) are stored compressed. Returns ``r`` measured again."""
    import gzip
    from reference_dem.fileio import atomic_json
    from reference_dem.results import COMPRESSED, compress_large, result_path
    meta = read_json(run_dir / "meta.json")
    if "snapshots_kept" in meta:           # a run kept so before: reused as it is
        compress_engine_output(run_dir)
        return r
    snaps = r["run"].snapshots
    keep = set(r["points"].values()) | set(snaps.snapshot[snaps.label != "periodic"])
    for name in ("snapshots.csv",) + COMPRESSED:
        path = result_path(run_dir, name)
        with (gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="")) as f:
            lines = f.readlines()
        kept = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) in keep]
        atomic_text(run_dir / name, "".join(kept))
        if path.name != name:
            path.unlink()
    meta["snapshots_kept"] = {"by": "crossdem compare (ensemble member)", "kept": len(keep), "of": len(snaps)}
    atomic_json(run_dir / "meta.json", meta)
    compress_large(run_dir, COMPRESSED)
    compress_engine_output(run_dir)
    return branch_results(run_dir)


ENGINE_OUTPUT_COMPRESS_ABOVE = 2 ** 18     # bytes: native engine files over this are stored as NAME.gz


def compress_engine_output(run_dir: Path) -> None:
    """Store the files of an external engine's native output (``engine/``: dumps, logs, stdout; read only by
    the adapter's reader when the run ends) over ENGINE_OUTPUT_COMPRESS_ABOVE gzip-compressed."""
    from reference_dem.results import compress_large
    if (run_dir / "engine").is_dir():
        compress_large(run_dir / "engine", sorted(p.name for p in (run_dir / "engine").iterdir()),
                       ENGINE_OUTPUT_COMPRESS_ABOVE)


def divergence(run_a, run_b) -> tuple[np.ndarray, np.ndarray]:
    """(t, max particle-position distance) at the snapshots the two runs share (same step)."""
    sa = run_a.snapshots.set_index("step")
    sb = run_b.snapshots.set_index("step")
    steps = sorted(set(sa.index) & set(sb.index))
    t, d = [], []
    for st in steps:
        ka, kb = sa.loc[st, "snapshot"], sb.loc[st, "snapshot"]
        ka = int(ka.iloc[0]) if hasattr(ka, "iloc") else int(ka)
        kb = int(kb.iloc[0]) if hasattr(kb, "iloc") else int(kb)
        pa, _ = run_a.snapshot(ka)
        pb, _ = run_b.snapshot(kb)
        if len(pa) != len(pb):
            continue
        t.append(float(run_a.snapshots.t[run_a.snapshots.snapshot == ka].iloc[0]))
        d.append(float(np.max(np.hypot(pa.x.to_numpy() - pb.x.to_numpy(), pa.y.to_numpy() - pb.y.to_numpy()))))
    return np.array(t), np.array(d)


def classify_divergence(t, d, r_min, tol: dict) -> dict:
    """'faithful' if the first snapshot after the start is within divergence_faithful_below x r_min
    (round-off-level start), else 'mismatch'; and the onset time where d exceeds divergence_onset x r_min."""
    later = t > 0
    if not np.any(later):
        return {"class": "undetermined", "first": float("nan"), "onset_t": float("nan")}
    first = float(d[later][0]) / r_min
    over = np.nonzero(d > tol["divergence_onset"] * r_min)[0]
    onset = float(t[over[0]]) if over.size else float("inf")
    cls = "faithful" if first < tol["divergence_faithful_below"] else "mismatch"
    return {"class": cls, "first": first, "onset_t": onset}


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


# ----------------------------------------------------------------------------- contact-level verification
def verification_cases(cases_dir="cases") -> tuple:
    """(two-disc impact, disc on a floor) from ``cases_dir`` (default ``cases`` of the working directory: run
    from the repository root). Raises CaseError naming a missing file."""
    from reference_dem.case import load_case
    root = Path(cases_dir)
    # dt = 2e-6 s: the clipped impact's discretisation error in e is about 240 dt (first order, see
    # tests/test_analytic.py), 5e-4 here, within verification_rtol
    impact = load_case(root / "two_disc_impact.toml", ["time.dt=2e-6", "stages.impact.duration=0.005",
                                                       "output.series_every=1", "output.snapshot_every=500"])
    return impact, load_case(root / "disc_on_floor.toml")


def verification(engines: list[str], out: Path, log=print, cases_dir="cases", batch=None) -> list[dict]:
    """The two-disc impact and the disc on a floor on every engine, against the analytic answers."""
    from reference_dem.analytic import normal_impact, resting_overlap
    from reference_dem.results import load_run
    rows = []
    impact, floor = verification_cases(cases_dir)
    m = impact.mass()
    m_star = m[0] * m[1] / (m[0] + m[1])
    kn = impact.param("normal_spring", "kn")
    cn = impact.param("dashpots", "beta") * kn
    v0 = float(impact.particles.vx[0] - impact.particles.vx[1])
    e_exact, tc_exact = normal_impact(m_star, kn, cn, v0, clip=True)
    mf = float(floor.mass()[0])
    g = floor.param("gravity", "g")
    ov_exact = resting_overlap(mf, g, floor.param("normal_spring", "kn"))
    for eng in engines:
        dirs = run_or_reuse(impact, eng, out / "verification" / eng / "impact", log, batch)
        run = load_run(dirs[impact.name])
        p = run.particles
        last = p[p.snapshot == p.snapshot.max()]
        e = float(last.vx.iloc[1] - last.vx.iloc[0]) / v0
        touching = run.series[run.series.n_contacts > 0].t.to_numpy()
        dt = impact.dt
        tc = float(len(touching) * dt) if len(touching) else float("nan")
        rows.append({"case": "two-disc impact", "quantity": "restitution e", "engine": eng, "value": e,
                     "exact": e_exact, "rel_error": (e - e_exact) / e_exact})
        rows.append({"case": "two-disc impact", "quantity": "contact duration (s)", "engine": eng, "value": tc,
                     "exact": tc_exact, "rel_error": (tc - tc_exact) / tc_exact,
                     "tolerance": max(2 * dt / tc_exact, 0.0), "note": f"counted in steps of dt = {dt:g} s"})
        dirs = run_or_reuse(floor, eng, out / "verification" / eng / "floor", log, batch)
        run = load_run(dirs[floor.name])
        _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
        ov = float(cons.overlap.iloc[0]) if len(cons) else float("nan")
        fw = float(run.series.wall_bottom_fy.iloc[-1])
        rows.append({"case": "disc on a floor", "quantity": "overlap m g / Kn (m)", "engine": eng, "value": ov,
                     "exact": ov_exact, "rel_error": (ov - ov_exact) / ov_exact})
        rows.append({"case": "disc on a floor", "quantity": "floor force -m g (N)", "engine": eng, "value": fw,
                     "exact": -mf * g, "rel_error": (fw + mf * g) / (mf * g)})
    return rows


# ----------------------------------------------------------------------------- figures
def fig_overlay(results: dict, branch: str, path: Path):
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 7), sharex=True)
    for eng, r in results.items():
        s = r["spec"]
        a1.plot(100 * s.eps1, s.ratio, color=COLORS.get(eng, None), label=engine_label(eng), lw=1.2)
        a2.plot(100 * s.eps1, 100 * s.eps_v, color=COLORS.get(eng, None), label=engine_label(eng), lw=1.2)
    a1.set_ylabel(r"$\sigma_1/\sigma_3$")
    a2.set_ylabel(r"$\varepsilon_v$ (%)")
    a2.set_xlabel(r"$\varepsilon_1$ (%)")
    a1.legend()
    a1.set_title(f"Fig. 3, all engines, {branch}")
    fig.tight_layout()
    save_figure(fig, path)


def fig_fabric(results: dict, branch: str, path: Path, bins: int = 18):
    from reference_dem import measure
    plt = pyplot()
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.8), subplot_kw={"projection": "polar"}, squeeze=False)
    for ax, (eng, r) in zip(axes[0], results.items()):
        _, cons = r["run"].snapshot(r["points"][5])
        edges, counts = measure.direction_histogram(cons, bins=bins)
        w = math.radians(180.0 / bins)
        c = np.radians(edges[:-1]) + w / 2
        ax.bar(np.concatenate([c, c + math.pi]), np.concatenate([counts, counts]), width=w,
               color=COLORS.get(eng, "0.5"), alpha=0.7, edgecolor="k", lw=0.3)
        ax.set_title(f"{engine_label(eng)}: a = {r['q']['fabric_a_peak']:.2f}", fontsize=9)
        ax.set_yticklabels([])
    fig.suptitle(f"Fig. 5 at peak, all engines, {branch}")
    fig.tight_layout()
    save_figure(fig, path)


def fig_chains(results: dict, branch: str, path: Path):
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle
    plt = pyplot()
    ref = next(iter(results.values()))
    target = ref["q"]["eps1_at_peak"]
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(3.8 * n, 4.6), squeeze=False)
    for ax, (eng, r) in zip(axes[0], results.items()):
        snaps = r["run"].snapshots[r["run"].snapshots.stage == "compression"]
        e1 = np.interp(snaps.step, r["spec"].step, r["spec"].eps1)
        k = int(snaps.snapshot.iloc[int(np.argmin(np.abs(e1 - target)))])
        parts, cons = r["run"].snapshot(k)
        ax.add_collection(PatchCollection([Circle((x, y), rr) for x, y, rr in zip(parts.x, parts.y, parts.r)],
                                          facecolor="0.92", edgecolor="0.6", lw=0.4))
        pc = cons[(cons.j >= 0) & (cons.fn > 0)]
        xy = parts.set_index("id")[["x", "y"]]
        fmax = max(float(pc.fn.max()) if len(pc) else 1.0, 1e-12)
        ax.add_collection(LineCollection([[xy.loc[i].to_numpy(), xy.loc[j].to_numpy()] for i, j in zip(pc.i, pc.j)],
                                         linewidths=0.3 + 4 * pc.fn.to_numpy() / fmax, colors="k"))
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{eng}, eps1 = {100 * target:.1f} %", fontsize=9)
    fig.suptitle(f"Force chains at the same strain, {branch}")
    fig.tight_layout()
    save_figure(fig, path)


def fig_divergence(curves: dict, r_min: float, path: Path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, (t, d) in curves.items():
        sel = t > 0
        ax.semilogy(t[sel], np.maximum(d[sel], 1e-18) / r_min, marker=".", label=label)
    ax.set_xlabel("t since the shared initial state (s)")
    ax.set_ylabel("max position difference / r_min")
    ax.set_title("Same-start divergence")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def fig_ensemble(ens: dict, branch: str, path: Path):
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 7), sharex=True)
    grid = np.linspace(0.0, 0.15, 151)
    for eng, members in ens.items():
        curves_r, curves_v = [], []
        for r in members:
            s = r["spec"]
            o = np.argsort(s.eps1.to_numpy())
            curves_r.append(np.interp(grid, s.eps1.to_numpy()[o], s.ratio.to_numpy()[o]))
            curves_v.append(np.interp(grid, s.eps1.to_numpy()[o], s.eps_v.to_numpy()[o]))
        for ax, cs, scale in ((a1, np.array(curves_r), 1), (a2, np.array(curves_v), 100)):
            mu, sd = cs.mean(axis=0) * scale, cs.std(axis=0, ddof=1) * scale if len(cs) > 1 else 0 * grid
            ax.plot(100 * grid, mu, color=COLORS.get(eng), label=f"{eng} (n = {len(cs)})")
            ax.fill_between(100 * grid, mu - sd, mu + sd, color=COLORS.get(eng), alpha=0.2)
    a1.set_ylabel(r"$\sigma_1/\sigma_3$ (mean $\pm$ s.d.)")
    a2.set_ylabel(r"$\varepsilon_v$ (%)")
    a2.set_xlabel(r"$\varepsilon_1$ (%)")
    a1.legend()
    a1.set_title(f"Ensemble of packings, {branch}")
    fig.tight_layout()
    save_figure(fig, path)


# ----------------------------------------------------------------------------- the whole comparison
def compare(case, engines: list[str], out: Path, overrides=(), log=print,
            cases_dir="cases", quiet: bool = False) -> tuple[int, list[Verdict]]:
    """Run (or reuse) and judge; ``cases_dir`` holds the contact-level verification cases; ``quiet``: no
    progress lines (none either when stderr is not a terminal)."""
    from reference_dem.case import load_case
    verification_cases(cases_dir)              # a missing verification case: refused before anything is written
    tol = dict(case.compare)
    out.mkdir(parents=True, exist_ok=True)
    branches = [b.name for b in case.branches]
    r_min = float(case.particles.r.min())
    verdicts: list[Verdict] = []
    log(f"compare {case.name}: engines {', '.join(engines)}")
    # the ensemble's packings; one that is the main runs' packing (the same case text) is not run again
    seeds = list(case.compare["seeds"])
    seed_cases = {seed: load_case(case.source, list(overrides) + [f"particles.generate.seed={seed}"]) for seed in seeds}
    own = {seed for seed, cs in seed_cases.items() if same_packing(cs, case)}
    # every run_or_reuse below, counted: main runs, ensemble, verification (two cases per engine)
    batch = Batch(len(engines) * (1 + len(seeds) - len(own))
                  + 2 * sum(rigid_limit_quantities(e) is None for e in engines), quiet=quiet)
    dirs = {eng: run_or_reuse(case, eng, out / "runs" / eng, log, batch) for eng in engines}
    results = {b: {eng: branch_results(dirs[eng][b]) for eng in engines} for b in branches}
    for b in branches:
        for eng in engines:
            compress_engine_output(dirs[eng][b])
    ref = engines[0]
    div_curves, div_info = {}, {}
    for b in branches:
        for eng in engines[1:]:
            a, c = results[b][ref], results[b][eng]
            rigid = rigid_limit_quantities(eng)     # a rigid-contact engine: another contact law by design
            t, d = divergence(a["run"], c["run"])
            info = classify_divergence(t, d, r_min, tol)
            div_curves[f"{ref}-{eng} {b}"] = (t, d)
            div_info[(b, eng)] = info
            verdicts.append(Verdict("divergence", b, "same-start divergence", f"{ref}/{eng}",
                                    f"first {info['first']:.2e} r_min, onset t = {info['onset_t']:.3g} s",
                                    info["first"], tol["divergence_faithful_below"],
                                    (info["class"] == "faithful") if rigid is None else None,
                                    info["class"] if rigid is None else f"{info['class']}; rigid limit: "
                                    "another contact law, so not judged"))
            # single-run comparison: pre-peak (before chaos) decides, the rest is informational
            e_pk = a["q"]["eps1_at_peak"]
            onset_eps = float(np.interp(info["onset_t"] if math.isfinite(info["onset_t"]) else 1e9,
                                        a["spec"].t - a["spec"].t.iloc[0], a["spec"].eps1))
            for col, key in (("ratio", "ratio_rms_atol"), ("eps_v", "eps_v_rms_atol")):
                for rng, lo, hi in (("pre-peak", 0.0, 0.9 * e_pk), ("peak", 0.9 * e_pk, min(1.1 * e_pk, 0.15)),
                                    ("post-peak", min(1.1 * e_pk, 0.15), 0.15)):
                    rms = curve_rms(a["spec"], c["spec"], col, lo, hi)
                    if rms != rms or rigid is not None:     # an empty range; a rigid limit: curves differ
                        continue
                    decisive = hi <= onset_eps
                    verdicts.append(Verdict("same-start", b, f"{col} RMS, {rng}", f"{ref}/{eng}",
                                            f"eps1 in [{lo:.3f}, {hi:.3f}]", rms, tol[key],
                                            (rms <= tol[key]) if decisive else None,
                                            "" if decisive else "after the divergence onset: informational"))
            for qn in (QUANTITIES if rigid is None else rigid):
                qd = quantities.get(qn)
                va, vc = a["q"][qn], c["q"][qn]
                diff = qd.difference(va, vc)
                decisive = qd.single_decisive
                lim = qd.limit(tol)
                verdicts.append(Verdict("same-start", b, qn, f"{ref}/{eng}", f"{va:.4g} / {vc:.4g}", diff,
                                        lim, (diff <= lim) if decisive else None,
                                        "" if decisive else "single packing: judged by the ensemble"
                                        + ("; rigid limit" if rigid is not None else "")))
        for eng in engines:
            en = results[b][eng]["run"].meta.get("energy", {}).get("balance_error_rel", float("nan"))
            if en == en:
                verdicts.append(Verdict("energy", b, "energy balance error", eng, f"{en:.2e}", abs(en),
                                        tol["energy_balance_rel"], abs(en) <= tol["energy_balance_rel"]))
    # ensemble
    ens = {b: {eng: [] for eng in engines} for b in branches}
    for seed in seeds:
        cs = seed_cases[seed]
        if seed in own and all(finished_runs(cs, eng, out / "runs" / eng) for eng in engines):
            # the main runs are this packing (the same case text, which their meta.case holds): used, not rerun
            log(f"  seed {seed}: the main runs in {out / 'runs'} (the same case text)")
            for b in branches:
                for eng in engines:
                    ens[b][eng].append(results[b][eng])
            continue
        for eng in engines:
            d = run_or_reuse(cs, eng, out / "ensemble" / f"seed{seed}" / eng, log, batch)
            for b in branches:
                ens[b][eng].append(keep_read_snapshots(d[b], branch_results(d[b])))
    if len(seeds) >= 2:
        for b in branches:
            for eng in engines[1:]:
                rigid = rigid_limit_quantities(eng)
                for qn in (QUANTITIES if rigid is None else rigid):
                    xa = [r["q"][qn] for r in ens[b][ref]]
                    xc = [r["q"][qn] for r in ens[b][eng]]
                    diff, lim, ok = ensemble_test(xa, xc, tol["ensemble_k"])
                    verdicts.append(Verdict("ensemble", b, qn, f"{ref}/{eng}",
                                            f"{np.mean(xa):.4g} +- {np.std(xa, ddof=1):.2g} / "
                                            f"{np.mean(xc):.4g} +- {np.std(xc, ddof=1):.2g}", abs(diff), lim,
                                            ok if rigid is None else None,
                                            f"n = {len(xa)} packings" + ("" if rigid is None else
                                            "; rigid limit: the reference at the case's Kn is not rigid, see "
                                            "crossdem stiffness")))
    # contact-level verification
    ver = verification([e for e in engines if rigid_limit_quantities(e) is None], out, log, cases_dir, batch)
    for row in ver:
        lim = tol["verification_rtol"] + row.get("tolerance", 0.0)     # + the counting resolution of a duration
        verdicts.append(Verdict("verification", row["case"], row["quantity"], row["engine"],
                                f"{row['value']:.6g} (exact {row['exact']:.6g})", abs(row["rel_error"]), lim,
                                abs(row["rel_error"]) <= lim, row.get("note", "")))
    # figures and page
    figs = []
    for b in branches:
        for name, fn in ((f"overlay_fig3_{b}.png", fig_overlay), (f"overlay_fig5_{b}.png", fig_fabric),
                         (f"force_chains_{b}.png", fig_chains)):
            fn(results[b], b, out / name)
            figs.append(name)
        if len(seeds) >= 2:
            fig_ensemble(ens[b], b, out / f"ensemble_{b}.png")
            figs.append(f"ensemble_{b}.png")
    if div_curves:
        fig_divergence(div_curves, r_min, out / "divergence.png")
        figs.insert(0, "divergence.png")
    decisive = [v for v in verdicts if v.passed is not None]
    agree = all(v.passed for v in decisive)
    write_tables(verdicts, ver, out)
    write_page(case, engines, verdicts, figs, tol, agree, out, div_info, results)
    log(f"verdict: {'AGREE' if agree else 'DISAGREE'} ({sum(v.passed for v in decisive)}/{len(decisive)} "
        f"decisive checks pass); report {out / 'report.html'}")
    return (EXIT_AGREE if agree else EXIT_DISAGREE), verdicts


def write_tables(verdicts, ver, out: Path):
    import pandas as pd
    atomic_text(out / "verdicts.csv", pd.DataFrame([v.__dict__ for v in verdicts]).to_csv(index=False))
    atomic_text(out / "verification.csv", pd.DataFrame(ver).to_csv(index=False))


def _fmt(x):
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def write_page(case, engines, verdicts, figs, tol, agree, out: Path, div_info, results):
    status = {True: "agree", False: "DIFFER", None: "info"}
    rows = "\n".join(
        f"<tr class='{status[v.passed]}'><td>{html.escape(v.kind)}</td><td>{html.escape(v.branch)}</td>"
        f"<td>{html.escape(v.quantity)}</td><td>{html.escape(v.engines)}</td><td>{html.escape(v.values)}</td>"
        f"<td>{_fmt(v.difference)}</td><td>{_fmt(v.tolerance)}</td><td>{status[v.passed]}</td>"
        f"<td>{html.escape(v.note)}</td></tr>" for v in verdicts)
    tol_rows = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in tol.items())
    summary_rows = []
    for b, res in results.items():
        for eng, r in res.items():
            rigid = rigid_limit_quantities(eng)
            summary_rows.append(f"<tr><td>{b}</td><td>{html.escape(engine_label(eng))}</td>" + "".join(
                f"<td>{r['q'][q]:.4g}</td>" if rigid is None or q in rigid else "<td>n/a (stiffness)</td>"
                for q in QUANTITIES) + "</tr>")
    imgs = "\n".join(f"<figure><img src='{f}' alt='{f}'><figcaption>{f}</figcaption></figure>" for f in figs)
    div = "".join(f"<li>{b}, reference vs {e}: <b>{i['class']}</b> (first snapshot {i['first']:.2e} r_min, "
                  f"onset of divergence at t = {i['onset_t']:.3g} s)</li>" for (b, e), i in div_info.items())
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>crossdem compare: {html.escape(case.name)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1200px}} table{{border-collapse:collapse;font-size:12px}}
td,th{{border:1px solid #ccc;padding:2px 6px}} tr.DIFFER td{{background:#fdd}} tr.agree td{{background:#efe}}
tr.info td{{color:#666}} figure{{display:inline-block;margin:8px}} img{{max-width:560px}}</style></head>
<body>
<h1>{html.escape(case.name)}: {'engines agree' if agree else 'engines DIFFER'}</h1>
<p>Engines: {', '.join(engines)}. Reference engine of the pairs: {engines[0]}. Decisive checks: same-start
divergence class, curves before the divergence onset, the ensemble test (|mean difference| &le; k x standard
error, k = {tol['ensemble_k']}), energy balance, contact-level verification. Single-packing values after the
onset are shown for information: granular assemblies are chaotic.</p>
<h2>Same-start divergence</h2><ul>{div}</ul>
<h2>Peak and fabric, one packing</h2>
<table><tr><th>branch</th><th>engine</th>{''.join(f'<th>{q}</th>' for q in QUANTITIES)}</tr>{''.join(summary_rows)}</table>
<h2>Figures</h2>{imgs}
<h2>Verdicts</h2>
<table><tr><th>kind</th><th>branch / case</th><th>quantity</th><th>engines</th><th>values</th><th>difference</th>
<th>tolerance</th><th>verdict</th><th>note</th></tr>{rows}</table>
<h2>Tolerances (case file [compare])</h2><table>{tol_rows}</table>
<script>
window.addEventListener('load', function () {{
  var imgs = document.images, ok = 0, bad = 0;
  for (var i = 0; i < imgs.length; i++) {{ if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; else bad++; }}
  document.body.setAttribute('data-images-ok', ok); document.body.setAttribute('data-images-broken', bad);
}});
</script>
</body></html>
"""
    atomic_text(out / "report.html", page)
    md = [f"# {case.name}: {'engines agree' if agree else 'engines DIFFER'}", "",
          "| kind | branch | quantity | engines | values | difference | tolerance | verdict |", "|---|---|---|---|---|---|---|---|"]
    md += [f"| {v.kind} | {v.branch} | {v.quantity} | {v.engines} | {v.values} | {_fmt(v.difference)} | "
           f"{_fmt(v.tolerance)} | {status[v.passed]} |" for v in verdicts]
    atomic_text(out / "report.md", "\n".join(md) + "\n")
