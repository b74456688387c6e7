"""The comparison's figures: the Fig. 3 and Fig. 5 overlays, force chains at the same strain, the same-start
divergence against its error budget, and the ensemble of packings."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..figures import COLORS, pyplot, save_figure
from .runs import engine_label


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


def fig_divergence(curves: dict, r_min: float, path: Path, budgets: dict | None = None):
    """``curves``: {label: (t, d)}; ``budgets``: {label: (t, R(k) + D)} drawn dashed in the same colour."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, (t, d) in curves.items():
        sel = t > 0
        line, = ax.semilogy(t[sel], np.maximum(d[sel], 1e-18) / r_min, marker=".", label=label)
        if budgets and label in budgets:
            tb, lim = budgets[label]
            ax.semilogy(tb[tb > 0], lim[tb > 0] / r_min, ls="--", lw=0.8, color=line.get_color())
    ax.set_xlabel("t since the shared initial state (s)")
    ax.set_ylabel("max position difference / r_min")
    ax.set_title("Same-start divergence (dashed: the error budget R(k) + D)")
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


