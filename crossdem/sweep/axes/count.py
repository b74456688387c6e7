"""The count axis: the same protocol with more discs, an ensemble of seeds (packings) at each count."""
from __future__ import annotations

import copy
import math

import numpy as np

from crossdem.figures import COLORS, pyplot, save_figure
from reference_dem import quantities as Q
from reference_dem.errors import CaseError

from ..analysis import WITHIN, pareto
from ..figures import DPI, quiet_warnings
from ..markdown import fmt
from .base import Axis


def scale_raw(raw: dict, n: int) -> dict:
    """The case's tables for n discs, the same protocol on a box scaled by s = sqrt(n / n0).

    Kept: radii, materials, contact model, dt (so the critical step), stress levels, strain rate and
    so inertial number, relative stop criteria. Scaled: the generation region and the wall points by s;
    wall target forces and force thresholds by s (the same stresses on an s times longer wall); kinetic
    energy thresholds by s^3 (the packing's potential energy, n s); prescribed wall speeds by s (the
    same strain rate); the main stages' duration limits by s (a taller fall and platen travel).
    Servo gains: a servo wall's loop gain, G x the sum over its contacts of (Cn + Kn dt), grows with its
    number of contacts, so with s; at G = 0.01 m/(s N) and s = 8 (2944 discs) a wall locks into a
    period-2 oscillation at +-v_max and never reaches its target. The main stages (consolidation: only
    the target matters) take G / s, the 46-disc loop gain. The branch's lateral servos must also follow
    a wall speed s times larger at the same strain rate, and a proportional law lags by v / (G F): G / s
    lets the lateral force lag by about 20 % at 2944 discs, so the branch takes G / sqrt(s), stable in
    the runs measured here with a lag of about 7 % (``lateral_force_error`` of the point results).
    Counts are split in the case's proportions. s = 1 returns the tables unchanged.
    """
    raw = copy.deepcopy(raw)
    gen = raw.get("particles", {}).get("generate")
    if gen is None:
        raise CaseError("particles.generate", None, "generated particles, to vary the particle count")
    counts = list(gen["counts"])
    n0 = sum(counts)
    if n == n0:
        return raw
    s = math.sqrt(n / n0)
    new = [int(round(c * n / n0)) for c in counts]
    new[int(np.argmax(new))] += n - sum(new)
    gen["counts"] = new
    gen["region"] = [v * s for v in gen["region"]]
    for w in raw.get("walls", []):
        w["point"] = [v * s for v in w["point"]]

    def stage(st: dict, main: bool, gain_exp: float):
        until = st.get("until", {})
        if "kinetic_energy_below" in until:
            until["kinetic_energy_below"] *= s ** 3
        if "wall_force_above" in until:
            until["wall_force_above"] = {k: v * s for k, v in until["wall_force_above"].items()}
        for m in st.get("walls", {}).values():
            if "target_force" in m:
                m["target_force"] *= s
            if "gain" in m:
                m["gain"] /= s ** gain_exp
            if m.get("motion") == "velocity" and "velocity" in m:
                m["velocity"] = [v * s for v in m["velocity"]]
        if main and "duration" in st:
            st["duration"] *= s

    for w in raw.get("walls", []):               # the walls' own (case-level) motions
        stage({"walls": {w["name"]: w}}, False, 1.0)
    for st in raw.get("stages", []):
        stage(st, True, 1.0)
    for b in raw.get("branches", []):
        for st in b.get("stages", []):
            stage(st, False, 0.5)
    raw["case"] = dict(raw.get("case", {}), name=f"{raw.get('case', {}).get('name', 'case')}_n{n}")
    return raw


def parse_counts(text: str | None) -> dict[int, int]:
    """'46:8,368:6,2944:3' -> {count: seeds}; a count without ':k' gets 4 seeds."""
    if not text:
        return dict(Count.COUNTS)
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        n, _, k = item.partition(":")
        out[int(n)] = int(k) if k else 4
    return out


class Count(Axis):
    """Number of discs (``scale_raw``), each member of the ensemble with its own packing (seed) and
    preparation. Read as an ensemble: the spread (s.d. between seeds) of one run, the ensemble's
    standard error, its power law in N, how many seeds an SE of 1 % takes."""
    name = "count"
    COUNTS = {46: 8, 368: 6, 2944: 3}                          # discs: seeds in the ensemble
    options = {"counts": None, "count_engines": ("reference",)}
    xlabel, xquantity = "discs", "count"
    columns = ("count", "seed")
    no_points = "no engine of --count-engines is in --engines"
    ensemble = True
    recommendation_rank = 2

    def add_arguments(self, parser) -> None:
        parser.add_argument("--values-count", default=None,
                            help="disc counts and their number of seeds, e.g. 46:8,368:6,2944:3 (the default)")
        parser.add_argument("--count-engines", default="reference",
                            help="engines of the count axis (default: reference)")

    def plan_options(self, args) -> dict:
        return {"counts": args.values_count, "count_engines": [e.strip() for e in args.count_engines.split(",")]}

    def points(self, base, engines, counts=None, count_engines=("reference",)) -> list:
        if base.generate is None:
            raise CaseError("--axes count", "count", "a case with generated particles (particles.generate)")
        cmap = parse_counts(counts)
        n0 = base.n0
        pts = [base.point(self.name, eng, f"n{n}_seed{seed}", base.prep(n, seed, scale=scale_raw), {},
                          {"count": n, "seed": seed, "scale": math.sqrt(n / n0)})
               for eng in engines if eng in count_engines for n, k in sorted(cmap.items())
               for seed in range(1, k + 1)]
        base.settings["counts"] = {str(n): k for n, k in sorted(cmap.items())}
        return pts

    def analyse(self, df, g, plan, an) -> None:
        """Per count: mean, spread (s.d. between seeds), standard error; the spread's power law in N; how many
        seeds (and how much wall time) an SE of 1 % takes. A member's cost: preparation + branch."""
        g = g.copy()
        eng = g.engine.iloc[0]
        df.loc[g.index, "cost_s"] = g.wall_time_s + g.prep_wall_time_s
        g["cost_s"] = g.wall_time_s + g.prep_wall_time_s
        for q in Q.SWEPT:
            stats = []
            for n_, h in g.groupby("count"):
                x = h[q].to_numpy(float)
                k = len(x)
                mean = float(np.mean(x))
                sd = float(np.std(x, ddof=1)) if k > 1 else float("nan")
                scale = max(abs(mean), Q.floor(q))
                stats.append({"count": int(n_), "k": k, "mean": mean, "sd": sd, "se": sd / math.sqrt(k),
                              "rel_sd": sd / scale, "rel_se": sd / math.sqrt(k) / scale,
                              "cost_s": float(h.cost_s.mean()),
                              "lateral_force_error": float(h.lateral_force_error.astype(float).median())})
                df.loc[h.index, f"err_{q}"] = sd / math.sqrt(k) / scale
            good = [s for s in stats if math.isfinite(s["rel_sd"]) and s["rel_sd"] > 0]
            slope = float("nan")
            if len(good) >= 2:
                slope = float(np.polyfit(np.log([s["count"] for s in good]), np.log([s["rel_sd"] for s in good]), 1)[0])
            for s in stats:
                s["seeds_for_1pct"] = math.ceil((s["rel_sd"] / WITHIN) ** 2) if math.isfinite(s["rel_sd"]) else None
                s["ensemble_cost_for_1pct_s"] = (s["seeds_for_1pct"] * s["cost_s"] if s["seeds_for_1pct"]
                                                 else float("nan"))
            nmax = max(stats, key=lambda s: s["count"]) if stats else None
            for s in stats:      # size effect: the mean's shift from the largest count, against the two SEs
                s["shift_from_largest"] = ((s["mean"] - nmax["mean"]) / max(abs(nmax["mean"]), Q.floor(q))
                                           if nmax else float("nan"))
            an["ensembles"].append({"axis": self.name, "engine": eng, "quantity": q, "stats": stats,
                                    "sd_slope": slope})
            an["recs"].append(self._recommend(eng, q, stats))

    def _recommend(self, eng: str, q: str, stats: list) -> dict:
        """One run of the cheapest count whose spread is within 1 %, else the cheapest ensemble with SE 1 %."""
        one = [s for s in stats if math.isfinite(s["rel_sd"]) and s["rel_sd"] <= WITHIN]
        cheapest = min(stats, key=lambda s: s["ensemble_cost_for_1pct_s"]
                       if math.isfinite(s["ensemble_cost_for_1pct_s"]) else float("inf")) if stats else None
        rec = {"axis": self.name, "engine": eng, "quantity": q,
               "recommended": (f"n{min(one, key=lambda s: s['cost_s'])['count']}" if one else "none within 1 %"),
               "setting": "", "error": float("nan"), "wall_time_s": float("nan"), "converged": "",
               "converged_wall_time_s": float("nan")}
        if one:
            best = min(one, key=lambda s: s["cost_s"])
            rec.update(setting=f"one run of {best['count']} discs: spread {100 * best['rel_sd']:.2g} %",
                       error=best["rel_sd"], wall_time_s=best["cost_s"])
        elif cheapest and cheapest["seeds_for_1pct"]:
            rec.update(setting=f"an ensemble: {cheapest['seeds_for_1pct']} seeds of {cheapest['count']} discs "
                               f"give SE 1 % (one run: spread {100 * cheapest['rel_sd']:.2g} %)",
                       error=WITHIN, wall_time_s=cheapest["ensemble_cost_for_1pct_s"])
        return rec

    @quiet_warnings
    def figure(self, df, an, path) -> None:
        """Top: spread of one run and the ensemble's SE against the wall time per member, Pareto front of one
        run; bottom: the mean +- 2 SE against the count."""
        plt = pyplot()
        ens = [e for e in an["ensembles"] if e["axis"] == self.name]
        fig, axs = plt.subplots(2, len(Q.SWEPT), figsize=(3.3 * len(Q.SWEPT), 6.4), squeeze=False)
        for k, q in enumerate(Q.SWEPT):
            for e in [x for x in ens if x["quantity"] == q]:
                c = COLORS.get(e["engine"])
                st = e["stats"]
                n = np.array([s["count"] for s in st], float)
                sd = np.array([s["rel_sd"] for s in st], float)
                se = np.array([s["rel_se"] for s in st], float)
                cost = np.array([s["cost_s"] for s in st], float)
                axs[0][k].plot(cost, sd, "o-", color=c, label=f"{e['engine']}: one run (s.d.)")
                axs[0][k].plot(cost, se, "s--", color=c, mfc="none", label=f"{e['engine']}: ensemble SE")
                front = pareto(cost, sd)
                axs[0][k].plot(cost[front], sd[front], "o", mfc="none", mec="tab:orange", ms=11)
                mean = np.array([s["mean"] for s in st], float)
                sea = np.array([s["se"] for s in st], float)
                axs[1][k].errorbar(n, mean, yerr=np.nan_to_num(2 * sea), fmt="o-", color=c, capsize=3,
                                   label=f"{e['engine']} (slope of s.d. {e['sd_slope']:.2f})")
            axs[0][k].axhline(WITHIN, color="0.5", ls="--", lw=0.8)
            axs[0][k].set_xscale("log")
            axs[0][k].set_yscale("log")
            axs[1][k].set_xscale("log")
            axs[0][k].set_title(q, fontsize=9)
            axs[0][k].set_xlabel("wall time per member (s)", fontsize=8)
            axs[1][k].set_xlabel(self.xlabel, fontsize=8)
            axs[1][k].set_ylabel("mean +- 2 SE", fontsize=8)
            axs[1][k].legend(fontsize=6)
            if k == 0:
                axs[0][k].set_ylabel("relative statistical error", fontsize=8)
                axs[0][k].legend(fontsize=6)
        fig.suptitle("particle count: the spread between packings (one run) and the ensemble's standard error; "
                     "orange circles: Pareto front of one run", fontsize=9)
        fig.tight_layout()
        save_figure(fig, path, dpi=DPI)

    def describe(self, plan, an) -> list[str]:
        L = ["The same protocol with more discs (`crossdem.sweep.scale_raw`: box x s = sqrt(n/46), forces x s, "
             "kinetic-energy thresholds x s^3, prescribed wall speeds x s, servo gains / s in the preparation and "
             "/ sqrt(s) in the branch: see its docstring), each member "
             "with its own packing (seed) and preparation. Error: the spread (s.d. between seeds) of one run and "
             "the ensemble's standard error SE = s.d./sqrt(k), relative to the mean. Wall time per member: "
             "preparation + branch. 'slope': d log(s.d.) / d log(n) (-0.5 if the spread falls as 1/sqrt(n)).",
             "", "| engine | quantity | discs | k | mean | s.d. | SE | rel. s.d. | rel. SE | shift of the mean "
             "from the largest | wall time per member (s) | seeds for SE 1 % | their wall time (s) | "
             "lateral force vs target (median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        ens = [x for x in an["ensembles"] if x["axis"] == self.name]
        for e in ens:
            for st in e["stats"]:
                L.append(f"| {e['engine']} | {e['quantity']} | {st['count']} | {st['k']} | "
                         f"{fmt(st['mean'], '.4g')} | "
                         f"{fmt(st['sd'])} | {fmt(st['se'])} | {fmt(st['rel_sd'])} | {fmt(st['rel_se'])} | "
                         f"{fmt(st['shift_from_largest'])} | {fmt(st['cost_s'])} | {fmt(st['seeds_for_1pct'])} | "
                         f"{fmt(st['ensemble_cost_for_1pct_s'])} | {fmt(st['lateral_force_error'], '+.2%')} |")
        return L + ["", "Slope of the spread against n: " + "; ".join(
            f"{e['engine']} {e['quantity']} {fmt(e['sd_slope'], '.2f')}" for e in ens), ""]

    def recommendation_note(self, plan, an) -> list[str]:
        """The spread between packings of the case's own count: the scale single-packing errors compare with."""
        n_case = plan.settings["n_case"]
        spread = {e["quantity"]: st for e in an["ensembles"] if e["axis"] == self.name and e["engine"] == "reference"
                  for st in e["stats"] if st["count"] == n_case}
        if not spread:
            return []
        return [f"For scale, the spread between packings of {n_case} discs (one run, relative s.d. over "
                f"{next(iter(spread.values()))['k']} seeds): " + ", ".join(
                    f"{q} {fmt(100 * st['rel_sd'], '.2g')} %" for q, st in spread.items()) + ". A single-packing "
                "error below this is below the statistical error of the result itself.", ""]
