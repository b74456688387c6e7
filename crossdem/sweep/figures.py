"""The sweep's figure of an ordered axis: error against wall time and against the axis's quantity. An
ensemble axis draws its own (``Axis.figure``) with the same tools: ``crossdem.figures`` and ``quiet_warnings``."""
from __future__ import annotations

import functools
import math
import warnings

import numpy as np

from crossdem.figures import COLORS, pyplot, save_figure
from reference_dem import quantities as Q

from .analysis import WITHIN

DPI = 90                      # every sweep figure


def quiet_warnings(fn):
    """Figures: matplotlib's layout and log-axis warnings are not results."""
    @functools.wraps(fn)
    def wrapper(*a, **k):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn(*a, **k)
    return wrapper


@quiet_warnings
def fig_axis(df, axis, path, an: dict) -> None:
    """Top: error against wall time (log-log), Pareto front marked, 1 % line; bottom: error against the
    axis's quantity (``axis.plot_setting``). A zero error (the converged run) is drawn at the bottom edge
    as a triangle."""
    from matplotlib.ticker import LogFormatterSciNotation, NullFormatter
    plt = pyplot()
    g = df[(df.axis == axis.name) & (df.status == "complete")]
    fig, axs = plt.subplots(2, len(Q.SWEPT), figsize=(3.3 * len(Q.SWEPT), 6.4), squeeze=False)
    for k, q in enumerate(Q.SWEPT):
        a1, a2 = axs[0][k], axs[1][k]
        errs = g[f"err_{q}"].to_numpy(float)
        pos = errs[np.isfinite(errs) & (errs > 0)]
        floor = 10 ** math.floor(math.log10(pos.min())) / 10 if pos.size else 1e-6
        for eng, h in g.groupby("engine", sort=False):
            c = COLORS.get(eng, None)
            e = h[f"err_{q}"].to_numpy(float)
            shown = np.where(e > 0, e, floor)
            x = h.cost_s.to_numpy(float)
            o = np.argsort(x)
            a1.plot(x[o], shown[o], ".", color=c, alpha=0.5)
            for xi, yi, lab in zip(x, shown, h.label):
                a1.annotate(axis.short_label(lab), (xi, yi), fontsize=5, color="0.35", xytext=(2, 2),
                            textcoords="offset points")
            zero = e == 0
            a1.plot(x[zero], shown[zero], "v", color=c, ms=7, label=f"{eng} converged" if zero.any() else None)
            col = f"pareto_{q}"
            if col in h:
                fr = h[col].fillna(False).to_numpy(bool)
                fo = np.argsort(x[fr])
                a1.plot(x[fr][fo], shown[fr][fo], "-o", color=c, mfc="none", ms=8, lw=1, label=f"{eng} Pareto front")
            axis.plot_setting(a2, h, shown, zero, c, eng)
        a1.axhline(WITHIN, color="0.5", ls="--", lw=0.8)
        a2.axhline(WITHIN, color="0.5", ls="--", lw=0.8)
        for a in (a1, a2):
            a.set_yscale("log")
        a1.set_xscale("log")
        a1.xaxis.set_minor_formatter(NullFormatter())
        a1.xaxis.set_major_formatter(LogFormatterSciNotation())
        a1.set_title(q, fontsize=9)
        a1.set_xlabel("wall time (s)", fontsize=8)
        a2.set_xlabel(axis.xlabel, fontsize=8)
        if k == 0:
            a1.set_ylabel("relative error vs converged", fontsize=8)
            a2.set_ylabel("relative error", fontsize=8)
            a1.legend(fontsize=6)
        title = axis.figure_title(q, an)
        if title:
            a2.set_title(title, fontsize=7)
    fig.suptitle(f"sweep over {axis.name}: error against wall time (dashed: 1 %; triangles: the converged run, "
                 f"zero error, drawn at the bottom)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=DPI)
