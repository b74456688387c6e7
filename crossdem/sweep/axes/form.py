"""The form axis: normal force total (C8) vs incremental (eq. 1), the whole protocol per seed, reference only."""
from __future__ import annotations

import copy
import math

import numpy as np

from crossdem.figures import pyplot, save_figure
from reference_dem import quantities as Q
from reference_dem.case import apply_override

from ..analysis import WITHIN
from ..figures import DPI, quiet_warnings
from ..markdown import fmt
from .base import Axis

FORMS = ("total", "incremental")


def continuous_raw(raw: dict, branch: str, overrides) -> dict:
    """The main stages followed by the branch's stages in one run, the branch's ``set`` (``overrides``: its
    dotted keys, the case's ``Branch.overrides``) applied to the whole run: for the normal-force form, whose
    history a saved state cannot carry."""
    raw = copy.deepcopy(raw)
    b = next(x for x in raw.get("branches", []) if x.get("name") == branch)
    for st in raw["stages"]:
        st.pop("save_state", None)
    raw["stages"] = raw["stages"] + copy.deepcopy(b["stages"])
    for k, v in overrides.items():
        apply_override(raw, k, v)
    raw.pop("branches", None)
    raw.pop("compare", None)
    raw["case"] = dict(raw.get("case", {}), name=f"{raw['case']['name']}.{branch}.continuous")
    return raw


class Form(Axis):
    """Normal force total vs incremental, the reference engine's option: the whole protocol (deposition to
    the end of the branch) in one run per seed, since a saved state carries no normal-force history. Read
    as paired ensembles: per quantity the mean over the seeds, the paired difference and its SE."""
    name = "form"
    SEEDS = 8
    engines = ("reference",)
    options = {"form_seeds": SEEDS}
    columns = ("form", "seed")
    no_points = "the normal-force form is the reference engine's option only, and it is not in --engines"
    ensemble = True
    recommendation_rank = 1

    def add_arguments(self, parser) -> None:
        parser.add_argument("--form-seeds", type=int, default=self.SEEDS,
                            help=f"seeds of the normal-force-form ensemble (default {self.SEEDS})")

    def plan_options(self, args) -> dict:
        return {"form_seeds": args.form_seeds}

    def points(self, base, engines, form_seeds=SEEDS) -> list:
        if not set(self.engines) & set(engines):
            return []
        craw = continuous_raw(base.raw, base.branch.name, base.branch.overrides)
        seeds = list(range(1, form_seeds + 1)) if base.generate is not None else [None]
        pts = []
        for form in FORMS:
            for seed in seeds:
                ov = {"effects.normal_spring.form": form}
                if seed is not None:
                    ov["particles.generate.seed"] = seed
                pts.append(base.point(self.name, "reference", f"{form}_seed{seed}", None, ov,
                                      {"form": form, "seed": seed}, base=craw))
        base.settings["form_seeds"] = seeds
        return pts

    def analyse(self, df, g, plan, an) -> None:
        """Per quantity: the means of both forms over the seeds, the paired difference and its SE; each
        incremental run's error against the total run of its seed; a recommendation ('either' when the
        difference is within 1 % or not significant, else 'total')."""
        tot = g[g.form == "total"].set_index("seed")
        inc = g[g.form == "incremental"].set_index("seed")
        seeds = sorted(set(tot.index) & set(inc.index), key=lambda x: (x is None, x))
        for q in Q.SWEPT:
            a = tot.loc[seeds, q].to_numpy(float)
            b = inc.loc[seeds, q].to_numpy(float)
            d = b - a
            n = len(d)
            mt = float(np.mean(a)) if n else float("nan")
            scale = max(abs(mt), Q.floor(q))
            se_d = float(np.std(d, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
            se_t = float(np.std(a, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
            e = {"axis": self.name, "engine": "reference", "quantity": q, "n": n, "mean_total": mt,
                 "mean_incremental": float(np.mean(b)) if n else float("nan"),
                 "rel_difference": float(np.mean(d)) / scale if n else float("nan"),
                 "rel_se_difference": se_d / scale, "rel_se_total": se_t / scale,
                 "significant": bool(abs(np.mean(d)) > 2 * se_d) if n > 1 else None,
                 "us_per_step_total": float(tot.loc[seeds, "step_time_us"].mean()) if n else float("nan"),
                 "us_per_step_incremental": float(inc.loc[seeds, "step_time_us"].mean()) if n else float("nan"),
                 "wall_time_total_s": float(tot.loc[seeds, "wall_time_s"].mean()) if n else float("nan"),
                 "wall_time_incremental_s": float(inc.loc[seeds, "wall_time_s"].mean()) if n else float("nan")}
            an["ensembles"].append(e)
            for s in seeds:
                i = g.index[(g.form == "incremental") & (g.seed == s)][0]
                df.loc[i, f"err_{q}"] = Q.rel_error(inc[q][s], tot[q][s], q)
            df.loc[g.index[g.form == "total"], f"err_{q}"] = 0.0
            same = abs(e["rel_difference"]) <= WITHIN or not e["significant"]
            an["recs"].append({"axis": self.name, "engine": "reference", "quantity": q,
                               "recommended": "either" if same else "total",
                               "setting": (f"incremental - total = {100 * e['rel_difference']:+.2g} % +- "
                                           f"{100 * e['rel_se_difference']:.2g} % (SE, {n} seeds)"
                                           + ("" if same else "; the total form (C8) has no first-contact offset")),
                               "error": abs(e["rel_difference"]), "wall_time_s": e["wall_time_total_s"],
                               "converged": "total", "converged_wall_time_s": e["wall_time_total_s"]})

    @quiet_warnings
    def figure(self, df, an, path) -> None:
        """Every seed's value of both forms, and the mean +- 2 SE."""
        plt = pyplot()
        g = df[(df.axis == self.name) & (df.status == "complete")]
        fig, axs = plt.subplots(1, len(Q.SWEPT), figsize=(3.3 * len(Q.SWEPT), 3.4), squeeze=False)
        for k, q in enumerate(Q.SWEPT):
            for j, form in enumerate(FORMS):
                h = g[g.form == form]
                axs[0][k].plot(np.full(len(h), j) + np.linspace(-0.1, 0.1, len(h)), h[q], "o", alpha=0.7)
                if len(h):
                    axs[0][k].errorbar([j + 0.25], [h[q].mean()], yerr=[2 * h[q].std(ddof=1) / math.sqrt(len(h))
                                                                       if len(h) > 1 else 0], fmt="ks", capsize=3)
            axs[0][k].set_xticks([0, 1], list(FORMS))
            axs[0][k].set_title(q, fontsize=9)
        fig.suptitle("normal-force form: every seed, and the mean +- 2 SE", fontsize=9)
        fig.tight_layout()
        save_figure(fig, path, dpi=DPI)

    def describe(self, plan, an) -> list[str]:
        L = ["Whole protocol (deposition to the end of compression) in one run per seed, since a saved state "
             "carries no normal-force history: an incremental branch from a saved state would start with "
             "zero normal forces on the state's overlaps. Total (C8) vs incremental (eq. 1), paired by seed; "
             "a difference is significant if |mean| > 2 SE of the paired differences.", "",
             "| quantity | n | mean total | mean incremental | rel. difference | its SE | significant | "
             "wall time total / incremental (s) | us per step total / incremental |",
             "|---|---|---|---|---|---|---|---|---|"]
        for e in [x for x in an["ensembles"] if x["axis"] == self.name]:
            L.append(f"| {e['quantity']} | {e['n']} | {fmt(e['mean_total'], '.4g')} | "
                     f"{fmt(e['mean_incremental'], '.4g')} | {fmt(e['rel_difference'])} | "
                     f"{fmt(e['rel_se_difference'])} | {e['significant']} | {fmt(e['wall_time_total_s'])} / "
                     f"{fmt(e['wall_time_incremental_s'])} | {fmt(e['us_per_step_total'])} / "
                     f"{fmt(e['us_per_step_incremental'])} |")
        return L + [""]
