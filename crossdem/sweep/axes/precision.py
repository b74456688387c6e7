"""The precision axis: YADE's builds on a short branch run; error against the highest precision."""
from __future__ import annotations

from .base import Axis


class Precision(Axis):
    """YADE double / longdouble / float128 / mpfr150 on the branch run to ``precision_strain``. The reference
    engine has float64 only, so the axis runs on the engines with precision builds (``engines``).
    Converged: the highest precision of ``PRECISIONS``."""
    name = "precision"
    PRECISIONS = ["double", "longdouble", "float128", "mpfr150"]      # lowest to highest
    STRAIN = 0.02
    engines = ("yade",)
    options = {"precisions": None, "precision_strain": STRAIN}
    xlabel = xquantity = "precision"
    columns = ("precision",)
    no_points = ("the reference engine computes in float64 only (no float32 path) and no engine with precision "
                 "builds (yade) is in --engines")

    def add_arguments(self, parser) -> None:
        parser.add_argument("--precisions", default=",".join(self.PRECISIONS),
                            help=f"YADE builds, lowest to highest (default: {','.join(self.PRECISIONS)})")
        parser.add_argument("--precision-strain", type=float, default=self.STRAIN,
                            help=f"axial strain the short precision runs stop at (default {self.STRAIN})")

    def plan_options(self, args) -> dict:
        return {"precisions": [p.strip() for p in args.precisions.split(",") if p.strip()],
                "precision_strain": args.precision_strain}

    def profiles(self, engine, options) -> list[dict]:
        if engine not in self.engines:
            return []
        return [{"precision": p} for p in options.get("precisions") or self.PRECISIONS]

    def points(self, base, engines, precisions=None, precision_strain=STRAIN) -> list:
        last = base.branch_raw["stages"][-1]["name"]
        ov = {f"stages.{last}.until.axial_strain_above": precision_strain}
        pts = [base.point(self.name, eng, p, base.prep(), dict(ov), {"precision": p, "strain": precision_strain},
                          options={"precision": p})
               for eng in engines if eng in self.engines for p in precisions or self.PRECISIONS]
        base.settings["precision_strain"] = precision_strain
        return pts

    def fineness(self, g) -> list:
        rank = {p: k for k, p in enumerate(self.PRECISIONS)}
        return sorted(g.index, key=lambda i: -rank.get(g.precision[i], -1))

    def setting_text(self, row) -> str:
        return f"{row.precision}"

    def plot_setting(self, a, h, shown, zero, color, engine) -> None:
        a.bar([f"{p}\n{engine}" for p in h.precision], shown, color=color, alpha=0.6)
        a.tick_params(axis="x", labelsize=6)

    def describe(self, plan, an) -> list[str]:
        return [f"YADE builds on a short branch run (to {100 * plan.settings.get('precision_strain', 0):g} % axial "
                "strain). Error against mpfr150. An error of 0 means identical in the common result format, which "
                "stores float64 values: a difference below about 1e-16 relative cannot show. The reference "
                "engine computes in float64 only (no float32 path; adding one means compiling its kernels for "
                "float32 arrays inside reference_dem).", ""]
