"""The biaxial report: the paper's Figs. 3-5 and a text summary, from run directories (the ParaView
files of every run are ``crossdem.paraview``'s, written by ``crossdem run``).

Everything here reads the common result format (``reference_dem.results.load_run``) and measures
with ``reference_dem.specimen`` (the compression stage, its six points: the rule is in that module)
and the quantities of ``reference_dem.quantities`` (``names("report")``), so it treats every engine
alike.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from reference_dem import quantities
from reference_dem.fileio import atomic_json, atomic_text
from reference_dem.specimen import POINT_NAMES, specimen_of_run

from .figures import on_two_cores, pyplot, save_figure

DPI = 110


# ----------------------------------------------------------------------------- figures
def fig3(specs: dict, points: dict, path: Path):
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6.5, 7), sharex=True)
    for (name, spec), color in zip(specs.items(), ("tab:red", "tab:blue", "tab:green", "tab:purple")):
        e1 = 100 * spec.eps1
        ax1.plot(e1, spec.ratio, color=color, label=name)
        ax2.plot(e1, 100 * spec.eps_v, color=color, label=name)
        for num, row in points[name].items():
            ax1.plot(e1.iloc[row], spec.ratio.iloc[row], "o", color=color, ms=4)
            ax1.annotate(str(num), (e1.iloc[row], spec.ratio.iloc[row]), textcoords="offset points",
                         xytext=(3, 4), fontsize=8, color=color)
    ax1.set_ylabel(r"stress ratio $\sigma_1/\sigma_3$")
    ax2.set_ylabel(r"volumetric strain $\varepsilon_v$ (%)  (compression +)")
    ax2.set_xlabel(r"axial strain $\varepsilon_1$ (%)")
    ax2.axhline(0, color="0.7", lw=0.8)
    ax1.legend()
    ax1.set_title("Fig. 3: stress ratio and volumetric strain")
    fig.tight_layout()
    save_figure(fig, path, dpi=DPI)


def fig4(run, snaps: dict, path: Path, title: str):
    plt = pyplot()
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle
    from reference_dem.measure import tables_by_snapshot
    particles_of, contacts_of = tables_by_snapshot(run.particles), tables_by_snapshot(run.contacts)
    fig, axes = plt.subplots(2, 3, figsize=(11, 8))
    fmax = max(float(contacts_of(k)["fn"].max()) if len(contacts_of(k)["fn"]) else 1.0 for k in snaps.values())
    walls = run.meta["walls"]
    steps = run.series.step.to_numpy()
    for ax, (num, k) in zip(axes.flat, snaps.items()):
        parts, cons = particles_of(k), contacts_of(k)
        ax.add_collection(PatchCollection([Circle((x, y), r) for x, y, r in zip(parts["x"], parts["y"], parts["r"])],
                                          facecolor="0.92", edgecolor="0.6", lw=0.5))
        keep = (cons["j"] >= 0) & (cons["fn"] > 0)
        order = np.argsort(parts["id"], kind="stable")
        xy = np.column_stack([parts["x"], parts["y"]]).astype(float)[order]

        def at(ids):
            return xy[np.searchsorted(parts["id"], ids, sorter=order)]
        segs = np.stack([at(cons["i"][keep]), at(cons["j"][keep])], axis=1)        # (m, 2, 2)
        ax.add_collection(LineCollection(segs, linewidths=0.3 + 4.0 * cons["fn"][keep] / fmax, colors="k"))
        step = int(run.snapshots.step.iloc[k])
        row = run.series.iloc[int(np.argmin(np.abs(steps - step)))]
        xs = [row[f"wall_{w['name']}_x"] for w in walls if abs(w["normal"][0]) > 0.5]
        ys = [row[f"wall_{w['name']}_y"] for w in walls if abs(w["normal"][1]) > 0.5]
        if len(xs) == 2 and len(ys) == 2:
            ax.plot([xs[0], xs[1], xs[1], xs[0], xs[0]], [ys[0], ys[0], ys[1], ys[1], ys[0]], color="tab:blue", lw=1)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(f"point {num} ({POINT_NAMES[num]})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Fig. 4: particles and contact forces (line width ~ normal force), {title}")
    fig.tight_layout()
    save_figure(fig, path, dpi=DPI)


def polar_bars(ax, centres, heights, width: float, **style):
    """``ax.bar(centres, heights, width)`` on a polar axes as one PathCollection (one artist instead of one
    Rectangle per bar; the same arcs: paths interpolated as ``bar`` does, the same limits and sticky r = 0)."""
    from matplotlib.collections import PathCollection
    from matplotlib.path import Path as MPath
    codes = [MPath.MOVETO, MPath.LINETO, MPath.LINETO, MPath.LINETO, MPath.CLOSEPOLY]
    lo, hi = centres - width / 2, centres + width / 2
    paths = [MPath([(a, 0.0), (b, 0.0), (b, h), (a, h), (a, 0.0)], codes, _interpolation_steps=100)
             for a, b, h in zip(lo, hi, heights)]
    bars = PathCollection(paths, transform=ax.transData, **style)
    bars.sticky_edges.y.append(0.0)
    ax.add_collection(bars, autolim=False)
    ax.update_datalim(np.column_stack([np.concatenate([lo, hi]), np.concatenate([np.zeros(len(lo)), heights])]))
    ax.autoscale_view()
    return bars


def fig5(run, snaps: dict, path: Path, title: str, bins: int = 18):
    plt = pyplot()
    from reference_dem import measure
    contacts_of = measure.tables_by_snapshot(run.contacts)
    fig, axes = plt.subplots(2, 3, figsize=(11, 7.5), subplot_kw={"projection": "polar"})
    for ax, (num, k) in zip(axes.flat, snaps.items()):
        cons = contacts_of(k)
        edges, counts = measure.direction_histogram(cons, bins=bins)
        width = math.radians(180.0 / bins)
        centres = np.radians(edges[:-1]) + width / 2
        polar_bars(ax, np.concatenate([centres, centres + math.pi]), np.concatenate([counts, counts]), width,
                    facecolor="tab:orange", edgecolor="k", linewidths=0.4)
        fab = measure.fabric(cons)
        ax.set_title(f"point {num} ({POINT_NAMES[num]})\na = {fab['a']:.2f}, "
                     f"theta_a = {fab['theta_a']:.0f} deg", fontsize=9)
        ax.set_yticklabels([])
    fig.suptitle(f"Fig. 5: directions of force-carrying contacts, {title}")
    fig.tight_layout()
    save_figure(fig, path, dpi=DPI)


# ----------------------------------------------------------------------------- the report
def reports_biaxial(case) -> bool:
    """Whether ``crossdem run`` writes the biaxial report for a case: branches, a [specimen], and in every branch
    the stage the biaxial quantities are measured over (``reference_dem.specimen.MEASURED_STAGE``)."""
    from reference_dem.specimen import MEASURED_STAGE
    if not case.branches or case.specimen is None:
        return False
    return all(any(isinstance(st, dict) and st.get("name") == MEASURED_STAGE for st in b.stages)
               for b in case.branches)


def biaxial_report(case, out, metas: dict) -> dict:
    """Figures and summary for a case with branches (one per friction angle). Returns the summary."""
    from reference_dem.results import load_run
    out = Path(out)
    branches = [b.name for b in case.branches]
    runs = {b: load_run(out / b) for b in branches}
    measured = {b: quantities.measure(run) for b, run in runs.items()}
    specs, points, snaps = {}, {}, {}
    for b, m in measured.items():
        spec = m.spec
        snaps[b] = m.points
        steps = spec.step.to_numpy()
        points[b] = {num: int(np.argmin(np.abs(steps - m.run.snapshots.step.iloc[k]))) for num, k in snaps[b].items()}
        specs[b] = spec
        atomic_text(out / b / "measures.csv", m.measures.to_csv(index=False))
        atomic_text(out / b / "specimen.csv", spec.to_csv(index=False))
    jobs = [functools.partial(fig5, run, snaps[b], out / f"fig5_contact_directions_{b}.png", b)
            for b, run in runs.items()]                        # the slowest first: on_two_cores shares them out
    jobs += [functools.partial(fig4, run, snaps[b], out / f"fig4_force_chains_{b}.png", b) for b, run in runs.items()]
    jobs.append(functools.partial(fig3, specs, points, out / "fig3_stress_strain.png"))
    pyplot()                                                   # imported before on_two_cores forks
    on_two_cores(jobs)
    prep_spec = specimen_of_run(load_run(out / "prepare"))
    summary = {}
    for b, m in measured.items():
        meta = runs[b].meta
        summary[b] = {"phi_deg": meta["effects"]["coulomb"]["phi_deg"],
                      **quantities.values(m, quantities.names("report")),
                      "energy_balance_error_rel": meta["energy"]["balance_error_rel"],
                      "wall_time_s": meta["wall_time_s"], "step_time_us": meta["step_time_us"]}
    summary["initial_state"] = {"W": float(prep_spec.W.iloc[-1]), "H": float(prep_spec.H.iloc[-1]),
                                "sigma1_over_sigma3": float(prep_spec.ratio.iloc[-1]),
                                "void_ratio": float(prep_spec.void_ratio.iloc[-1]),
                                "wall_time_s": metas["prepare"]["wall_time_s"]}
    atomic_json(out / "summary.json", summary, indent=2)
    lines = [f"# {case.name}: summary", "", f"Initial state: W = {summary['initial_state']['W']:.4f} m, "
             f"H = {summary['initial_state']['H']:.4f} m, sigma1/sigma3 = "
             f"{summary['initial_state']['sigma1_over_sigma3']:.3f}, void ratio e = "
             f"{summary['initial_state']['void_ratio']:.3f} (2D area ratio, C7; the paper reports about 1.4)", "",
             "| quantity | " + " | ".join(branches) + " |", "|---|" + "---|" * len(branches)]
    for key in summary[branches[0]]:
        lines.append(f"| {key} | " + " | ".join(f"{summary[b][key]:.4g}" for b in branches) + " |")
    lines += ["", "Strains compression-positive (eps_v < 0: dilation). Points of Figs. 4, 5: "
              + ", ".join(f"{k} {v}" for k, v in POINT_NAMES.items()) + "."]
    atomic_text(out / "summary.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return summary
