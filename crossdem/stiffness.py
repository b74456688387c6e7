"""``crossdem stiffness CASE --out DIR``: the reference engine with stiffer contacts against pymunk's rigid limit.

For every packing seed and every factor f (default 1, 10, 100) the whole case runs on the reference
(preparation and branches) with

- ``Kn x f`` and ``Kt x f`` (the ratio Kt/Kn of the case kept);
- the dashpot coefficients held: ``beta / f`` so that ``Cn = beta Kn`` and ``Ct = beta Kt`` stay the case's
  values. Holding the damping ratio instead (``beta / sqrt(f)``) makes the dashpot part of a wall's force,
  ``G sum(Cn)``, the loop gain of the explicit servo (C11), exceed 1 at f = 10: consolidation then never
  converges (the servo walls oscillate with period two steps), so the damping ratio falls as 1/sqrt(f)
  (restitution rises) instead;
- ``dt`` scaled by the guard: ``dt(f) = dt x dt_crit(f) / dt_crit(1)`` (``reference_dem.timestep``), the
  same fraction of the critical step as the case's own dt.

The other limit of the explicit servo, ``G K dt`` (K the stiffness the wall sees), grows as sqrt(f): at
f = 1000 consolidation no longer converges with the case's servo gain, so factors above 100 are
refused unless ``--force`` (the table records both loop gains).

pymunk (``adapters.rigid``) runs the branches from the state prepared at the largest factor (its
overlaps are 1/f of the case's: the closest to rigid) and, as ``crossdem run --engine pymunk`` does,
from the state prepared at f = 1; with the case's dt and the paper's friction angles. Every reference
run differs from the others in its preparation too (a granular packing is chaotic), so the
quantities are compared as means over the seeds (``--seeds``, default the case's [compare] seeds).

Writes ``stiffness.csv`` (one row per run: engine, factor, seed, branch, quantities),
``stiffness.md`` (mean +- s.d. over the seeds), ``stiffness.png`` (quantities against Kn, pymunk as
the asymptote) and ``runs/`` (every run in the common result format; finished runs are reused).
The runs go through ``crossdem.executor`` (``--jobs N``, ``--scheduler``) in two batches: the reference's
at every factor and seed, then pymunk's branches from the states they prepared. A run that fails is named
in stiffness.md and the study goes on without its rows (exit status 1).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from reference_dem import quantities
from reference_dem.fileio import atomic_text

from .figures import pyplot, save_figure

QUANTITIES = list(quantities.names("stiffness"))  # the table's columns (reference_dem.quantities)
PANELS = ("peak_stress_ratio", "dilatancy_rate", "fabric_a_peak", "eps1_at_peak", "eps_v_end",
          "coordination_start")                   # the figure's 2 x 3 panels
MAX_FACTOR = 100.0
STEP_COST_US = 6.0        # reference, 46 discs, a step of the compression (for the cost estimate)


def stiff_overrides(case, f: float) -> list[str]:
    """The overrides of the case at stiffness factor f (without dt)."""
    kn = case.param("normal_spring", "kn")
    ov = [f"effects.normal_spring.kn={kn * f!r}"]
    if case.has("tangential_spring"):
        ov.append(f"effects.tangential_spring.kt={case.param('tangential_spring', 'kt') * f!r}")
    if case.has("dashpots"):
        ov.append(f"effects.dashpots.beta={case.param('dashpots', 'beta') / f!r}")
    return ov


def stiff_case(source: str, overrides: list[str], f: float):
    """The case at factor f: stiffer springs, the same dashpot coefficients, dt scaled by the guard."""
    from reference_dem.case import load_case
    from reference_dem.timestep import critical_step
    base = load_case(source, overrides)
    ov = list(overrides) + stiff_overrides(base, f)
    c = load_case(source, ov)
    dt = base.dt * critical_step(c)[0] / critical_step(base)[0]
    return load_case(source, ov + [f"time.dt={dt!r}"])


def servo_gains(case) -> dict:
    """The two loop gains of the explicit servo for a case: G * Cn and G * Kn * dt (per wall contact)."""
    gains = [m.gain for st in list(case.stages) for m in st.walls.values() if m.kind == "servo"]
    g = max(gains) if gains else 0.0
    kn = case.param("normal_spring", "kn")
    cn = case.param("dashpots", "beta") * kn if case.has("dashpots") else 0.0
    return {"G_cn": g * cn, "G_kn_dt": g * kn * case.dt}


def pymunk_requests(base_case, state_dir: Path, out: Path, key: str) -> list:
    """pymunk's branches (``compare.Request``) from the state a reference run prepared (with the base case's
    parameters and dt), one run directory ``out/<branch>`` each."""
    from reference_dem.case import branch_case, read_state
    from .compare import Request
    state_path = (state_dir / "initial_state.json").resolve()
    state = read_state(state_path)
    return [Request(f"{key}/{b.name}", branch_case(base_case, b, state, state_path=state_path), "pymunk",
                    out / b.name, command=("crossdem", "stiffness")) for b in base_case.branches]


def stiffness_study(case_path, out: Path, factors=(1.0, 10.0, 100.0), seeds=None, overrides=(), force=False,
                    log=print, jobs: int | None = 1, scheduler: str | None = None) -> "object":
    """Run the study; returns the DataFrame of stiffness.csv. The runs go through ``crossdem.executor`` as two
    batches: the reference's (every factor and seed), then pymunk's branches from their states; ``jobs``: runs
    at once here (1: one after the other, in this process), ``scheduler``: a dask.distributed scheduler's
    address or 'local'. A run that failed is named in stiffness.md and in ``df.attrs['failed']`` ({task key:
    what went wrong, one line that starts with the key}); the rows of the others are written."""
    import pandas as pd
    from reference_dem.case import load_case
    from reference_dem.errors import CaseError
    from .compare import Request, branch_results, submit
    from .executor import make_executor
    case = load_case(case_path, list(overrides))
    if not case.branches or case.specimen is None:
        raise CaseError("case", case.name, "a specimen case with branches (e.g. cases/biaxial46.toml)")
    factors = sorted({float(f) for f in factors})
    if factors[0] != 1.0:
        factors = [1.0] + factors
    if max(factors) > MAX_FACTOR and not force:
        raise CaseError("--factors", factors, f"factors up to {MAX_FACTOR:g}: above it the reference's explicit "
                        "servo (G Kn dt) no longer converges with the case's gain; --force to run anyway")
    if seeds is None:
        seeds = list(case.compare["seeds"]) or [None]
    gen = isinstance(case.raw.get("particles"), dict) and "generate" in case.raw["particles"]
    if not gen:
        seeds = [None]
    out.mkdir(parents=True, exist_ok=True)
    # cost estimate: the case's simulated time (preparation as at f = 1, about 3 s; branches: their duration
    # limits) over dt(f)
    sim_t = 3.0 + sum(min(float(st.get("duration", 0.0)), 2.0) for b in case.branches for st in b.stages)
    est = sum(sim_t / stiff_case(case_path, list(overrides), f).dt for f in factors) * len(seeds)
    log(f"stiffness study of {case.name}: factors {', '.join(f'{f:g}' for f in factors)}, seeds "
        f"{', '.join(str(s) for s in seeds)}; about {est:.3g} reference steps (~{est * STEP_COST_US * 1e-6:.0f} s)")
    fmax = max(factors)
    tags = {seed: f"seed{seed}" if seed is not None else "case" for seed in seeds}
    bases, refs = {}, {}
    for seed in seeds:
        ov = list(overrides) + ([f"particles.generate.seed={seed}"] if seed is not None else [])
        bases[seed] = load_case(case_path, ov)
        for f in factors:
            # pymunk's branches start without contact history: the reference's start the same way
            refs[(seed, f)] = Request(f"stiffness/{tags[seed]}/kn_x{f:g}", stiff_case(case_path, ov, f), "reference",
                                      out / "runs" / tags[seed] / f"kn_x{f:g}", {"history": "reset"})
    with make_executor(jobs, scheduler) as executor:
        status = submit(list(refs.values()), executor, log)
        rigid = {}
        for seed in seeds:
            for f_state in sorted({fmax, 1.0}):
                if not status[refs[(seed, f_state)].key]:    # pymunk from a state that was prepared
                    where = out / "runs" / tags[seed]
                    rigid[(seed, f_state)] = pymunk_requests(bases[seed], where / f"kn_x{f_state:g}",
                                                             where / f"pymunk_from_x{f_state:g}",
                                                             f"stiffness/{tags[seed]}/pymunk_from_x{f_state:g}")
        status.update(submit([r for rq in rigid.values() for r in rq], executor, log, options_file=False))
    failed = {k: err for k, err in status.items() if err}
    for seed in seeds:
        for f_state in sorted({fmax, 1.0}):
            if (seed, f_state) not in rigid:
                key = f"stiffness/{tags[seed]}/pymunk_from_x{f_state:g}"
                failed[key] = (f"{key}: pymunk: not run, the reference run it starts from failed "
                               f"({refs[(seed, f_state)].key})")
    rows = []
    for seed in seeds:
        for f in factors:
            r = refs[(seed, f)]
            if status[r.key]:
                continue
            cf, d = r.case, Path(r.out)
            gains = servo_gains(cf)
            prep = json.loads((d / "prepare" / "meta.json").read_text())
            converged = all(s["reason"] != "duration" for s in prep["stages"])
            for b in case.branches:
                q = branch_results(d / b.name)["q"]
                rows.append({"engine": "reference", "start": f"x{f:g}", "factor": f, "kn": cf.param("normal_spring", "kn"),
                             "dt": cf.dt, "seed": seed, "branch": b.name, "prepared": converged, **gains, **q})
        for f_state in sorted({fmax, 1.0}):
            for r in rigid.get((seed, f_state), []):
                if status[r.key]:
                    continue
                q = branch_results(Path(r.out))["q"]
                rows.append({"engine": "pymunk", "start": f"x{f_state:g}", "factor": math.inf, "kn": math.inf,
                             "dt": bases[seed].dt, "seed": seed, "branch": r.out.name, "prepared": True, **q})
    df = pd.DataFrame(rows)
    df.attrs["failed"] = failed
    atomic_text(out / "stiffness.csv", df.to_csv(index=False))
    write_table(df, case, out, failed)
    if len(df):
        plot(df, case, out / "stiffness.png")
    log(f"stiffness study written to {out}")
    for err in failed.values():
        log(f"  run failed: {err}")
    return df


def summary(df):
    """Mean, s.d. and count over the seeds per (engine, start, branch)."""
    g = df.groupby(["engine", "start", "factor", "branch"], sort=False)
    return g[QUANTITIES].mean(), g[QUANTITIES].std(ddof=1), g[QUANTITIES].count()


def write_table(df, case, out: Path, failed: dict | None = None):
    """stiffness.md: the means and s.d. over the seeds; ``failed``: {task key: what went wrong}, named at its end."""
    if failed:
        tail = ["", "Runs that failed (their rows are missing): " + "; ".join(failed.values())]
    else:
        tail = []
    if not len(df):
        atomic_text(out / "stiffness.md", "\n".join([f"# {case.name}: stiffness study", "", "No run completed."]
                                                     + tail) + "\n")
        return
    mean, sd, cnt = summary(df)
    lines = [f"# {case.name}: stiffness study (reference at Kn x f, pymunk = the rigid limit)", "",
             "Means +- standard deviation over the packing seeds (n per row). Reference: Kn, Kt x f, Cn, Ct held, "
             "dt scaled by the critical-step guard. pymunk: rigid contacts, from the state prepared at x"
             f"{df[df.engine == 'reference'].factor.max():g} and at x1.", "",
             "| engine | start | branch | n | " + " | ".join(QUANTITIES) + " |",
             "|---|---|---|---|" + "---|" * len(QUANTITIES)]
    for key in mean.index:
        eng, start, f, b = key
        n = int(cnt.loc[key].iloc[0])
        cells = []
        for q in QUANTITIES:
            m, s = mean.loc[key, q], sd.loc[key, q]
            cells.append(f"{m:.4g}" + (f" +- {s:.2g}" if n > 1 and s == s else ""))
        label = f"Kn x{f:g}" if eng == "reference" else "rigid"
        lines.append(f"| {eng} | {label if eng == 'reference' else 'from x' + start[1:]} | {b} | {n} | "
                     + " | ".join(cells) + " |")
    ref = df[df.engine == "reference"]
    bad = ref[~ref.prepared.astype(bool)]
    if len(bad):
        lines += ["", "Preparation ended by its duration limit, not its criteria (servo not converged): "
                  + ", ".join(sorted({f"x{f:g} seed {s}" for f, s in zip(bad.factor, bad.seed)}))]
    gains = ref.groupby("factor")[["G_cn", "G_kn_dt", "dt"]].first()
    lines += ["", "Explicit-servo loop gains per wall contact (reference): "
              + "; ".join(f"x{f:g}: G Cn = {r.G_cn:.2g}, G Kn dt = {r.G_kn_dt:.2g}, dt = {r['dt']:.3g} s"
                          for f, r in gains.iterrows())]
    atomic_text(out / "stiffness.md", "\n".join(lines + tail) + "\n")


def plot(df, case, path: Path):
    plt = pyplot()
    mean, sd, _ = summary(df)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    colors = {"phi30": "tab:red", "phi15": "tab:blue"}
    ref = df[df.engine == "reference"]
    kns = sorted(ref.kn.unique())
    x_rigid = 10.0 * max(kns)            # where pymunk (Kn = infinity) is drawn
    branches = [br.name for br in case.branches]
    for ax, q in zip(axes.flat, PANELS):
        for nb, b in enumerate(branches):
            col = colors.get(b)
            shift = 1.0 + 0.08 * (nb - (len(branches) - 1) / 2)
            keys = [k for k in mean.index if k[0] == "reference" and k[3] == b]
            x = np.array([ref[(ref.factor == k[2])].kn.iloc[0] for k in keys]) * shift
            y = np.array([mean.loc[k, q] for k in keys])
            e = np.array([sd.loc[k, q] for k in keys])
            ax.errorbar(x, y, yerr=np.nan_to_num(e), color=col, marker="o", capsize=3, label=f"reference {b}")
            for k in mean.index:
                if k[0] == "pymunk" and k[3] == b:
                    m, s = mean.loc[k, q], sd.loc[k, q]
                    if k[1] == "x1":
                        ax.axhline(m, color=col, ls=":", lw=1.0, label=f"pymunk {b}, from the x1 state")
                    else:
                        ax.axhline(m, color=col, ls="--", lw=1.2, label=f"pymunk {b}, from the {k[1]} state")
                        ax.errorbar([x_rigid * shift], [m], yerr=[0.0 if s != s else s], color=col, marker="s",
                                    capsize=3, mfc="white")
        ax.set_xscale("log")
        ax.set_xticks(list(kns) + [x_rigid])
        ax.set_xticklabels([f"{k:.0e}" for k in kns] + ["rigid\n(pymunk)"], fontsize=8)
        ax.minorticks_off()
        ax.set_xlabel("Kn (N/m)")
        ax.set_title(quantities.label(q), fontsize=10)
        ax.set_xlim(min(kns) / 2, x_rigid * 3)
    axes.flat[0].legend(fontsize=7)
    n = len(df.seed.unique())
    fig.suptitle(f"{case.name}: reference with stiffer contacts against pymunk's rigid limit (mean +- s.d. of "
                 f"{n} packing{'s' if n > 1 else ''})")
    fig.tight_layout()
    save_figure(fig, path)
