"""``Axis``: everything one sweep axis knows, in one class.

An axis declares its options (``make_plan`` keywords with their defaults) and the command-line arguments
that set them, makes its points from the case (``points``), says which point is converged and how the
others are ordered from it (``fineness``), how its points are analysed (``analyse``; by default: error of
each point against the converged one, Pareto front of error against wall time, the cheapest setting
within 1 %), how its setting reads in the report, and its figure and its section of ``sweep.md``.
The defaults here are those of an ordered axis (dt, rate, precision); an ensemble axis (count, form)
overrides ``analyse``, ``figure`` and ``describe``.
"""
from __future__ import annotations

import numpy as np

from reference_dem import quantities as Q

from ..analysis import WITHIN, pareto
from ..figures import fig_axis


def number_label(x: float) -> str:
    """A number as it appears in a point's label: 4 significant digits, no '+' (dt0.0001, v0.005)."""
    return f"{x:.4g}".replace("+", "")


class Axis:
    name: str = ""
    options: dict = {}              # make_plan keyword -> default
    xlabel: str = ""                # the figure's lower row: error against this quantity
    xquantity: str = ""             # ... this column of sweep.csv
    columns: tuple = ()             # the settings shown in the report's table of points
    no_points: str = "no point"     # the report's reason when the axis has no points
    ensemble = False                # an ensemble axis (count, form) is read by its statistics, not against a
    #                                 converged point; an ordered one runs the branch from the case's saved state
    recommendation_rank = 0         # where its rows come among the recommendations (0: in plan order)

    # ------------------------------------------------------------------ command line
    def add_arguments(self, parser) -> None:
        """The axis's own options of ``crossdem sweep``."""

    def plan_options(self, args) -> dict:
        """``make_plan`` keywords from the parsed command line."""
        return {}

    def profiles(self, engine: str, options: dict) -> list[dict]:
        """Engine options whose executables the axis needs (checked before anything runs); [] for the plain one."""
        return []

    # ------------------------------------------------------------------ plan
    def points(self, base, engines: list, **options) -> list:
        """The axis's points (``base.point(...)``) for these engines; records its settings in ``base.settings``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ analysis
    def fineness(self, g) -> list:
        """The index of the axis's rows ``g`` from the most converged (the reference) outwards."""
        raise NotImplementedError

    def converged_prefix(self, g, e) -> list:
        """The points within 1 % that have only points within 1 % between them and the converged run: a
        coarse setting that lands within 1 % by chance, beyond one that does not, is not recommended."""
        keep = []
        for i in self.fineness(g):
            if not (e[i] <= WITHIN):
                break
            keep.append(i)
        return keep

    def setting_text(self, row) -> str:
        """A point's setting in the recommendations."""
        return row.label

    def analyse(self, df, g, plan, an: dict) -> None:
        """Fill the errors, converged, Pareto flags of the rows ``g`` (one engine, completed) in ``df``, and
        add the recommendations (one per quantity) to ``an['recs']``."""
        ref = self.fineness(g)[0]
        df.loc[ref, "converged"] = True
        for q in Q.SWEPT:
            df.loc[g.index, f"err_{q}"] = [Q.rel_error(df[q][i], df[q][ref], q) for i in g.index]
        g = df.loc[g.index]
        eng = g.engine.iloc[0]
        for q in Q.SWEPT:
            e = df.loc[g.index, f"err_{q}"]
            df.loc[g.index, f"pareto_{q}"] = pareto(g.cost_s, e)
            within = g.loc[self.converged_prefix(g, e)]
            best = within.cost_s.idxmin() if len(within) else None
            an["recs"].append({
                "axis": self.name, "engine": eng, "quantity": q,
                "recommended": df.label[best] if best is not None else "none within 1 %",
                "setting": self.setting_text(df.loc[best]) if best is not None else "",
                "error": float(e[best]) if best is not None else float("nan"),
                "wall_time_s": float(df.cost_s[best]) if best is not None else float("nan"),
                "converged": df.label[g.index[g.converged.to_numpy()]].iloc[0] if g.converged.any() else "",
                "converged_wall_time_s": float(g.cost_s[g.converged].iloc[0]) if g.converged.any()
                else float("nan")})

    # ------------------------------------------------------------------ figure
    def short_label(self, label: str) -> str:
        """A point's label as annotated in the figure."""
        return label

    def plot_setting(self, a, h, shown, zero, color, engine: str) -> None:
        """The figure's lower row: error (``shown``) against the axis's quantity, one engine's points ``h``."""
        if self.xquantity in h:
            xs = h[self.xquantity].to_numpy(float)
            oo = np.argsort(xs)
            a.plot(xs[oo], shown[oo], "o-", color=color, label=engine)
            a.plot(xs[zero], shown[zero], "v", color=color, ms=7)
            a.set_xscale("log")

    def figure_title(self, q: str, an: dict) -> str:
        """A title over the lower panel of quantity q ('' for none)."""
        return ""

    def figure(self, df, an: dict, path) -> None:
        """The axis's figure (``sweep_<axis>.png``)."""
        fig_axis(df, self, path, an)

    # ------------------------------------------------------------------ report
    def describe(self, plan, an: dict) -> list[str]:
        """The lines of the axis's section of ``sweep.md`` before its table of points."""
        return []

    def recommendation_note(self, plan, an: dict) -> list[str]:
        """Lines after the recommendations table ([] for none)."""
        return []
