"""The dt axis: the branch's time step, snapped to the time grid; error against the smallest dt."""
from __future__ import annotations

import math

import numpy as np

from reference_dem import quantities as Q

from ..analysis import observed_order
from ..markdown import fmt
from ..timegrid import snap_dt, timing_overrides
from .base import Axis, number_label


def parse_dt_values(text: str | None, dt_case: float, dt_crit: float, factors=None) -> list[float]:
    """'1e-4,5e-5' (s) or fractions of the critical step '1crit,0.5crit'; default: dt_crit, dt_crit / 2 and the
    case's dt x each factor (default ``Dt.FACTORS``: 2, 1, 1/2, ..., 1/16), those not above dt_crit."""
    if not text:
        vals = [dt_crit, dt_crit / 2] + [dt_case * f for f in (factors or Dt.FACTORS)]
        return [v for v in vals if v <= dt_crit * (1 + 1e-12)]
    out = []
    for item in text.split(","):
        item = item.strip()
        if item.endswith("crit"):
            out.append(float(item[:-4] or 1.0) * dt_crit)
        elif item:
            out.append(float(item))
    return out


class Dt(Axis):
    """Time step of the branch: fractions of the guard's critical step up to it, and the case's dt x 2^-k,
    snapped to T/M (``timegrid``), with the output and check intervals scaled so that every dt samples the
    same times. Converged: the smallest dt. Also reports the observed order of convergence."""
    name = "dt"
    FACTORS = [2.0, 1.0, 0.5, 0.25, 0.125, 0.0625]          # x the case's dt (those <= dt_crit)
    options = {"dt_values": None}
    xlabel, xquantity = "dt (s)", "dt"
    columns = ("dt", "dt_over_crit")

    def add_arguments(self, parser) -> None:
        parser.add_argument(
            "--values-dt", default=None,
            help="time steps in s or as fractions of the critical step, e.g. 1crit,0.5crit,1e-4 (default: "
                 "dt_crit, dt_crit/2 and the case's dt x 2, 1, 1/2, ..., 1/16 up to dt_crit); snapped to T/M")

    def plan_options(self, args) -> dict:
        return {"dt_values": args.values_dt}

    def points(self, base, engines, dt_values=None) -> list:
        braw = base.branch_raw
        dts = sorted({snap_dt(braw, v) for v in parse_dt_values(dt_values, base.dt_case, base.dt_crit)},
                     reverse=True)
        pts = [base.point(self.name, eng, f"dt{number_label(dt)}", base.prep(), timing_overrides(braw, M, 1.0),
                          {"dt": dt, "dt_over_crit": dt / base.dt_crit, "steps_per_unit": M})
               for eng in engines for dt, M in dts]
        base.settings["dt_values"] = [d for d, _ in dts]
        return pts

    def fineness(self, g) -> list:
        return list(g["dt"].sort_values(kind="stable").index)

    def setting_text(self, row) -> str:
        return f"dt = {row['dt']:.4g} s ({row['dt_over_crit']:.3f} dt_crit)"

    def analyse(self, df, g, plan, an) -> None:
        """As an ordered axis, and the observed order p of each quantity, fitted over dt <= the case's dt."""
        super().analyse(df, g, plan, an)
        dt_case = plan.settings["dt_case"]
        for q in Q.SWEPT:
            e = df.loc[g.index, f"err_{q}"]
            h0 = float(g["dt"].min())
            sel = g["dt"] <= dt_case * (1 + 1e-9)
            p_, c_ = observed_order(g["dt"][sel], e[sel], h0)
            if not (np.nanmax(e[sel].to_numpy(float), initial=0.0) > 1e-9):
                p_ = c_ = float("nan")          # identical to round-off (e.g. a peak on the same sample)
            an["orders"].append({"engine": g.engine.iloc[0], "quantity": q, "order": p_, "C": c_, "dt_min": h0,
                                 "fit_range": f"dt <= {dt_case:g} s"})

    def short_label(self, label: str) -> str:
        return label.removeprefix("dt")

    def figure_title(self, q, an) -> str:
        return ", ".join(f"{o['engine']}: p = {o['order']:.2f}" for o in an["orders"] if o["quantity"] == q
                         and math.isfinite(o["order"]))

    def describe(self, plan, an) -> list[str]:
        L = ["Time step of the branch, snapped to T/M so that all runs sample the same times "
             f"(T = {plan.settings['time_unit_s']:g} s). Error against the smallest dt of the same engine.", ""]
        if an["orders"]:
            L += ["Observed order p, fit of |q(dt) - q(dt_min)| = C (dt^p - dt_min^p) over dt <= the case's dt:",
                  "", "| engine | " + " | ".join(Q.SWEPT) + " |", "|---|" + "---|" * len(Q.SWEPT)]
            for eng in dict.fromkeys(o["engine"] for o in an["orders"]):
                L.append(f"| {eng} | " + " | ".join(fmt(o["order"], ".2f") for o in an["orders"]
                                                  if o["engine"] == eng) + " |")
            L.append("")
        return L
