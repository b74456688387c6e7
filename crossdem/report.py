"""The biaxial report: the paper's Figs. 3-5, VTK files and a text summary, from run directories.

Everything here reads the common result format (``reference_dem.results.load_run``) and
measures with ``reference_dem.measure``, so it treats every engine alike. The six points of
Figs. 4 and 5 (numbered 2-7 as in the paper) follow one stated rule on the stress ratio R(eps1)
of each run: 2 start; 3 half of the rise R - R0 to the peak; 4 nine tenths of it (pre-peak);
5 the peak; 6 halfway in eps1 from the peak to the end (softening); 7 the end. Each point is
the snapshot nearest in step.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

POINT_NAMES = {2: "start", 3: "half-peak", 4: "pre-peak", 5: "peak", 6: "softening", 7: "end"}


def _specimen(run):
    from reference_dem import measure
    meta = run.meta
    normals = {w["name"]: tuple(w["normal"]) for w in meta["walls"]}
    sp = meta.get("specimen") or {"axial": ["bottom", "top"], "lateral": ["left", "right"]}
    d_mean = float(2 * run.particles[run.particles.snapshot == 0].r.mean())
    return measure.specimen_series(run.series, meta["thickness"], axial=tuple(sp["axial"]),
                                   lateral=tuple(sp["lateral"]), normals=normals, solid_area=meta["solid_area"],
                                   density=meta["density"], mean_diameter=d_mean)


def six_points(spec, snapshots) -> dict[int, int]:
    """{point number: snapshot index} by the rule of the module docstring."""
    r = spec.ratio.to_numpy()
    e1 = spec.eps1.to_numpy()
    ipk = int(np.nanargmax(r))
    r0, rpk = r[0], r[ipk]
    rows = {2: 0, 5: ipk, 7: len(r) - 1}
    for num, frac in ((3, 0.5), (4, 0.9)):
        above = np.nonzero(r[:ipk + 1] >= r0 + frac * (rpk - r0))[0]
        rows[num] = int(above[0]) if above.size else ipk
    target = 0.5 * (e1[ipk] + e1[-1])
    rows[6] = ipk + int(np.argmin(np.abs(e1[ipk:] - target)))
    steps = snapshots.step.to_numpy()
    return {k: int(snapshots.snapshot.iloc[int(np.argmin(np.abs(steps - spec.step.iloc[row])))])
            for k, row in sorted(rows.items())}


def snapshot_measures(run, spec) -> "object":
    """Per snapshot: coordination, fabric and force anisotropies, Love stress q/p and the SFF estimate."""
    import pandas as pd
    from reference_dem import measure
    t = run.meta["thickness"]
    rows = []
    for _, s in run.snapshots.iterrows():
        parts, cons = run.snapshot(int(s.snapshot))
        k = int(np.argmin(np.abs(spec.step.to_numpy() - s.step)))
        area = float(spec.W.iloc[k] * spec.H.iloc[k])
        fab = measure.fabric(cons)
        love = measure.love_stress(cons, parts, area, t)
        s1, s2, th = measure.principal(love)
        rows.append({"snapshot": int(s.snapshot), "step": int(s.step), "eps1": float(spec.eps1.iloc[k]),
                     "ratio": float(spec.ratio.iloc[k]),
                     "coordination": measure.coordination_number(cons, len(parts)),
                     "a": fab["a"], "theta_a": fab["theta_a"], "a_n": fab["a_n"], "a_t": fab["a_t"],
                     "q_over_p_sff": fab["q_over_p_sff"], "q_over_p_love": measure.q_over_p(love),
                     "love_theta": th})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- figures
def fig3(specs: dict, points: dict, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
    _save(fig, path)


def fig4(run, snaps: dict, path: Path, title: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle
    fig, axes = plt.subplots(2, 3, figsize=(11, 8))
    fmax = max(float(run.snapshot(k)[1].fn.max()) if len(run.snapshot(k)[1]) else 1.0 for k in snaps.values())
    walls = run.meta["walls"]
    for ax, (num, k) in zip(axes.flat, snaps.items()):
        parts, cons = run.snapshot(k)
        ax.add_collection(PatchCollection([Circle((x, y), r) for x, y, r in zip(parts.x, parts.y, parts.r)],
                                          facecolor="0.92", edgecolor="0.6", lw=0.5))
        pc = cons[(cons.j >= 0) & (cons.fn > 0)]
        xy = parts.set_index("id")[["x", "y"]]
        segs = [[xy.loc[i].to_numpy(), xy.loc[j].to_numpy()] for i, j in zip(pc.i, pc.j)]
        ax.add_collection(LineCollection(segs, linewidths=0.3 + 4.0 * pc.fn.to_numpy() / fmax, colors="k"))
        step = int(run.snapshots.step.iloc[k])
        row = run.series.iloc[int(np.argmin(np.abs(run.series.step.to_numpy() - step)))]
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
    _save(fig, path)


def fig5(run, snaps: dict, path: Path, title: str, bins: int = 18):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from reference_dem import measure
    fig, axes = plt.subplots(2, 3, figsize=(11, 7.5), subplot_kw={"projection": "polar"})
    for ax, (num, k) in zip(axes.flat, snaps.items()):
        _, cons = run.snapshot(k)
        edges, counts = measure.direction_histogram(cons, bins=bins)
        width = math.radians(180.0 / bins)
        centres = np.radians(edges[:-1]) + width / 2
        ax.bar(np.concatenate([centres, centres + math.pi]), np.concatenate([counts, counts]), width=width,
               color="tab:orange", edgecolor="k", lw=0.4)
        fab = measure.fabric(cons)
        ax.set_title(f"point {num} ({POINT_NAMES[num]})\na = {fab['a']:.2f}, "
                     f"theta_a = {fab['theta_a']:.0f} deg", fontsize=9)
        ax.set_yticklabels([])
    fig.suptitle(f"Fig. 5: directions of force-carrying contacts, {title}")
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path):
    import matplotlib.pyplot as plt
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- VTK
def write_vtk(run, out: Path) -> int:
    """Legacy-VTK polydata per snapshot: particles (points, radius, velocity) and contacts (lines, fn)."""
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for k in run.snapshots.snapshot:
        parts, cons = run.snapshot(int(k))
        lines = ["# vtk DataFile Version 3.0", f"crossdem particles snapshot {k}", "ASCII", "DATASET POLYDATA",
                 f"POINTS {len(parts)} double"]
        lines += [f"{x!r} {y!r} 0.0" for x, y in zip(parts.x, parts.y)]
        lines += [f"POINT_DATA {len(parts)}", "SCALARS radius double 1", "LOOKUP_TABLE default"]
        lines += [repr(r) for r in parts.r]
        lines += ["VECTORS velocity double"] + [f"{vx!r} {vy!r} 0.0" for vx, vy in zip(parts.vx, parts.vy)]
        (out / f"particles_{int(k):04d}.vtk").write_text("\n".join(lines) + "\n")
        pc = cons[cons.j >= 0]
        idx = {int(i): m for m, i in enumerate(parts.id)}
        lines = ["# vtk DataFile Version 3.0", f"crossdem contacts snapshot {k}", "ASCII", "DATASET POLYDATA",
                 f"POINTS {len(parts)} double"]
        lines += [f"{x!r} {y!r} 0.0" for x, y in zip(parts.x, parts.y)]
        lines += [f"LINES {len(pc)} {3 * len(pc)}"] + [f"2 {idx[int(i)]} {idx[int(j)]}" for i, j in zip(pc.i, pc.j)]
        lines += [f"CELL_DATA {len(pc)}", "SCALARS fn double 1", "LOOKUP_TABLE default"] + [repr(f) for f in pc.fn]
        (out / f"contacts_{int(k):04d}.vtk").write_text("\n".join(lines) + "\n")
        n += 1
    return n


# ----------------------------------------------------------------------------- the report
def biaxial_report(case, out, metas: dict) -> dict:
    """Figures, VTK and summary for a case with branches (one per friction angle). Returns the summary."""
    from reference_dem.results import load_run
    out = Path(out)
    branches = [b.name for b in case.branches]
    runs = {b: load_run(out / b) for b in branches}
    specs, points, snaps, measures = {}, {}, {}, {}
    for b, run in runs.items():
        spec = _specimen(run)
        spec = spec[spec.stage == "compression"].reset_index(drop=True) if "stage" in spec else spec
        snaps[b] = six_points(spec, run.snapshots[run.snapshots.stage == "compression"])
        steps = spec.step.to_numpy()
        points[b] = {num: int(np.argmin(np.abs(steps - run.snapshots.step.iloc[k]))) for num, k in snaps[b].items()}
        specs[b] = spec
        measures[b] = snapshot_measures(run, spec)
        measures[b].to_csv(out / b / "measures.csv", index=False)
        spec.to_csv(out / b / "specimen.csv", index=False)
    fig3(specs, points, out / "fig3_stress_strain.png")
    for b, run in runs.items():
        fig4(run, snaps[b], out / f"fig4_force_chains_{b}.png", b)
        fig5(run, snaps[b], out / f"fig5_contact_directions_{b}.png", b)
        write_vtk(run, out / b / "vtk")
    prep = load_run(out / "prepare")
    prep_spec = _specimen(prep)
    summary = {}
    for b, spec in specs.items():
        m = measures[b]
        ipk = int(np.nanargmax(spec.ratio))
        kpk = snaps[b][5]
        mpk = m[m.snapshot == kpk].iloc[0]
        comp = spec.inertial_number.to_numpy()
        meta = runs[b].meta
        summary[b] = {
            "phi_deg": meta["effects"]["coulomb"]["phi_deg"],
            "peak_stress_ratio": float(spec.ratio.iloc[ipk]), "eps1_at_peak": float(spec.eps1.iloc[ipk]),
            "eps_v_at_peak": float(spec.eps_v.iloc[ipk]), "eps_v_end": float(spec.eps_v.iloc[-1]),
            "void_ratio_start": float(spec.void_ratio.iloc[0]),
            "coordination_start": float(m.coordination.iloc[0]),
            "fabric_a_start": float(m.a.iloc[0]), "fabric_a_peak": float(mpk.a),
            "fabric_theta_peak_deg": float(mpk.theta_a), "a_n_peak": float(mpk.a_n), "a_t_peak": float(mpk.a_t),
            "sff_max_abs_diff": float(np.nanmax(np.abs(m.q_over_p_sff - m.q_over_p_love))),
            "inertial_number_median": float(np.nanmedian(comp)),
            "energy_balance_error_rel": meta["energy"]["balance_error_rel"],
            "wall_time_s": meta["wall_time_s"], "step_time_us": meta["step_time_us"],
        }
    summary["initial_state"] = {"W": float(prep_spec.W.iloc[-1]), "H": float(prep_spec.H.iloc[-1]),
                                "sigma1_over_sigma3": float(prep_spec.ratio.iloc[-1]),
                                "void_ratio": float(prep_spec.void_ratio.iloc[-1]),
                                "wall_time_s": metas["prepare"]["wall_time_s"]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    lines = [f"# {case.name}: summary", "", f"Initial state: W = {summary['initial_state']['W']:.4f} m, "
             f"H = {summary['initial_state']['H']:.4f} m, sigma1/sigma3 = "
             f"{summary['initial_state']['sigma1_over_sigma3']:.3f}, void ratio e = "
             f"{summary['initial_state']['void_ratio']:.3f} (2D area ratio, C7; the paper reports about 1.4)", "",
             "| quantity | " + " | ".join(branches) + " |", "|---|" + "---|" * len(branches)]
    for key in summary[branches[0]]:
        lines.append(f"| {key} | " + " | ".join(f"{summary[b][key]:.4g}" for b in branches) + " |")
    lines += ["", "Strains compression-positive (eps_v < 0: dilation). Points of Figs. 4, 5: "
              + ", ".join(f"{k} {v}" for k, v in POINT_NAMES.items()) + "."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return summary
