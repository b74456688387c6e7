"""``sweep.md``: the machine and the case, the points that did not complete or warned, the recommendations,
then one section per axis (its own text, ``Axis.describe``, and the table of its points) and the figures."""
from __future__ import annotations

import math

import numpy as np

from reference_dem import quantities as Q


def fmt(x, spec=".3g") -> str:
    """A table cell: '' for None and non-finite floats, ``spec`` for floats ('d': rounded to an integer)."""
    if x is None:
        return ""
    if isinstance(x, (float, np.floating)):
        if not math.isfinite(x):
            return ""
        return format(int(round(float(x))), spec) if spec == "d" else format(float(x), spec)
    return str(x)


def join_and(words: list[str]) -> str:
    """'a, b and c'."""
    return ", ".join(words[:-1]) + " and " + words[-1] if len(words) > 1 else "".join(words)


def how_measured(mach: dict) -> str:
    """How many runs shared the machine while the times were measured ('one run at a time', or with --jobs)."""
    jobs, sched = mach.get("jobs") or 1, mach.get("scheduler")
    if sched == "local":
        return (f"on the {jobs} workers of a dask LocalCluster on {mach.get('cores')} cores (each run's own time, "
                "not the batch's, slowed by the runs beside it as on any shared machine)")
    if sched:
        return (f"on the workers of the dask scheduler {sched} (each run's own time; the workers' machines and how "
                "many runs each ran at once are not recorded here)")
    if jobs <= 1:
        return "one run at a time"
    return (f"with up to {jobs} runs at once on {mach.get('cores')} cores (`--jobs {jobs}`: each run's own time, "
            "not the batch's, slowed by the runs beside it as on any shared machine)")


def render(plan, df, an: dict, mach: dict, figs: list, axes) -> str:
    """The report's text; ``axes``: the registry's axes, in the order of their sections."""
    s = plan.settings
    by_name = {a.name: a for a in axes}
    ordered = join_and([a.name for a in axes if not a.ensemble])
    L = [f"# What accuracy costs in time: {plan.case_name}, branch {plan.branch}", "",
         f"Machine: {mach.get('cpu')} ({mach.get('cores')} cores), {mach.get('system')}, host {mach.get('host')}, "
         f"Python {mach.get('python')}, numba {mach.get('numba', '?')}; load average at the report "
         f"{mach.get('load_average')}. Wall times are measured, {how_measured(mach)}, from each run's `meta.json`: "
         "for the reference the sum of its stages' wall times (stepping and output; `meta_wall_time_s` in "
         "sweep.csv adds the set-up and the one-off numba compilation of a kernel not met before), for YADE the "
         "whole process with its start-up (about half a second).", "",
         f"Case dt = {s['dt_case']:g} s, estimated critical step dt_crit = {s['dt_crit']:.4g} s "
         f"(`reference_dem.timestep.critical_step`), platen speed {s['platen_speed_case']:g} m/s, "
         f"{s['n_case']} discs. Error of q against the converged q*: |q - q*| / max(|q*|, floor) (floor 0.01 for "
         f"strains and fabric_a_peak); \"within 1 %\": error <= 0.01. The {ordered} axes run the "
         "branch from one saved initial state (prepared once by the reference at the case's dt), so their error "
         "is the branch's alone.", ""]
    present = set(df.axis) if len(df) else set()
    for a in s["axes"]:
        if a not in present:
            L += [f"Axis {a}: no points: {by_name[a].no_points}.", ""]
    warned = (df[df["warnings"].apply(lambda x: isinstance(x, str) and x != "")] if "warnings" in df
              else df.iloc[0:0])
    if len(warned):
        L += [f"**{len(warned)} point(s) completed with a warning** (their values are in the tables; judge them "
              "with it):", "", "| axis | engine | point | warning |", "|---|---|---|---|"]
        for _, r in warned.iterrows():
            L.append(f"| {r.axis} | {r.engine} | {r.label} | {r.warnings} |")
        L.append("")
    n_bad = int((df.status != "complete").sum()) if len(df) else 0
    if n_bad:
        L += [f"**{n_bad} point(s) did not complete** (refused above the critical step, failed, or not run):", "",
              "| axis | engine | point | status | why |", "|---|---|---|---|---|"]
        for _, r in df[df.status != "complete"].iterrows():
            L.append(f"| {r.axis} | {r.engine} | {r.label} | {r.status} | {str(r.get('error_message', ''))[:150]} |")
        L.append("")
    if an["recs"]:
        L += ["## Recommendation: the cheapest setting within 1 % of converged", "",
              f"(on the {ordered} axes, only among the settings that have every finer setting within "
              "1 % too, so that a coarse point landing near the converged value by chance is not recommended)", "",
              "| axis | engine | quantity | cheapest within 1 % | setting | its error | wall time (s) | "
              "converged run | its wall time (s) |", "|---|---|---|---|---|---|---|---|---|"]
        for r in an["recs"]:
            L.append(f"| {r['axis']} | {r['engine']} | {r['quantity']} | {r['recommended']} | {r['setting']} | "
                     f"{fmt(r['error'])} | {fmt(r['wall_time_s'])} | {r['converged']} | "
                     f"{fmt(r['converged_wall_time_s'])} |")
        L.append("")
        for ax in axes:
            L += ax.recommendation_note(plan, an)
    for ax in axes:
        g = df[df.axis == ax.name] if len(df) else df
        if not len(g):
            continue
        L += [f"## Axis: {ax.name}", ""] + ax.describe(plan, an)
        L += points_table(g, ax.columns)
    L += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    L += ["Files: `sweep.csv` (one row per point: settings, status, wall time, quantities, errors, Pareto flags), "
          "`recommendations.csv`, `points/<axis>/<engine>/<point>/` (each run in the common result format, with "
          "`point.json` once it completed), `prepare/<packing>/` (the shared preparations).", ""]
    return "\n".join(L)


def points_table(g, cols) -> list[str]:
    """The completed points of one axis: settings ``cols``, wall time, steps, quantities and errors."""
    L = ["| engine | point | " + " | ".join(cols) + " | wall time (s) | steps | " + " | ".join(Q.SWEPT)
         + " | " + " | ".join(f"err {q}" for q in Q.SWEPT) + " |",
         "|---|---|" + "---|" * (len(cols) + 2 + 2 * len(Q.SWEPT))]
    for _, r in g.iterrows():
        if r.status != "complete":
            continue
        L.append(f"| {r.engine} | {r.label}{' (converged)' if r.converged else ''} | "
                 + " | ".join(fmt(r.get(c), ".4g") for c in cols)
                 + f" | {fmt(r.wall_time_s)} | {fmt(r.get('steps'), 'd')} | "
                 + " | ".join(fmt(r[q], ".5g") for q in Q.SWEPT) + " | "
                 + " | ".join(fmt(r[f"err_{q}"], ".2g") for q in Q.SWEPT) + " |")
    return L + [""]
