"""The verdict table: ``stability.csv``, ``stability.json``, ``stability.md`` (the table, then each
case's criterion, description and every engine's summary and figures) and ``stability.png`` (the
table as coloured cells). Every file is written beside and renamed (``reference_dem.fileio``)."""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from reference_dem.fileio import atomic_text, jsonable

from ..figures import pyplot, save_figure
from .verdict import Verdict

FIGURE_ORDER = ("forced_step", "forced_disc", "step", "disc", "E_max_over_E0", "dt_true_over_guard",
                "max_overlap_R", "KE_max_over_E_spring0", "mean_overlap_R_end", "max_wall_speed_over_vmax",
                "max_drift_over_Rmin", "energy_balance_error_rel")

COLOURS = {("stable", True): "#7fc97f", ("refused", True): "#beaed4", ("failed", True): "#beaed4",
           ("refused", None): "#dddddd", ("missing", None): "#ffffff", ("failed", False): "#f0027f",
           ("refused", False): "#fdc086", ("stable", False): "#fdc086", ("error", False): "#000000"}


def figure_json(o):
    """``json`` default for a verdict's figures: what ``jsonable`` knows, numpy booleans, else the text."""
    if isinstance(o, np.bool_):
        return bool(o)
    try:
        return jsonable(o)
    except TypeError:
        return str(o)


def cell_text(v: Verdict) -> str:
    return f"{v.outcome} ({v.mark()})"


def write_table(out: Path, verdicts: list[Verdict], engines: list[str], criteria: dict[str, str],
                descriptions: dict[str, str], measured: str | None = None) -> None:
    """The table's files in ``out``; ``criteria`` and ``descriptions`` by case (file stem); ``measured``: how the
    times were measured when not one run at a time (a sentence of stability.md)."""
    out = Path(out)
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(["case", "engine", "outcome", "passed", "expected", "summary", "figures", "wall_s", "run_dir"])
    for v in verdicts:
        w.writerow([v.case, v.engine, v.outcome, "" if v.passed is None else v.passed, v.expected, v.summary,
                    json.dumps(v.figures, default=figure_json), f"{v.wall_s:.3f}", v.run_dir or ""])
    atomic_text(out / "stability.csv", buf.getvalue())
    atomic_text(out / "stability.json", json.dumps([asdict(v) for v in verdicts], indent=1, default=figure_json))
    cases = list(dict.fromkeys(v.case for v in verdicts))
    by = {(v.case, v.engine): v for v in verdicts}
    atomic_text(out / "stability.md", markdown(cases, engines, by, criteria, descriptions, measured))
    try:
        _figure(out / "stability.png", cases, engines, by)
    except Exception as e:                                   # noqa: BLE001  (the figure is optional)
        atomic_text(out / "stability_png_error.txt", f"{type(e).__name__}: {e}\n")


def markdown(cases: list[str], engines: list[str], by: dict, criteria: dict[str, str],
             descriptions: dict[str, str], measured: str | None = None) -> str:
    L = ["# Hard cases: numerical stability", "",
         "Cell: outcome (criterion). stable: ran and the criterion holds; refused: refused before running (reason "
         "below); failed: stopped, crashed, or finished without meeting the criterion; missing: engine not "
         "installed. (n/a): the engine did not run the case. Expected outcome per case in the second column."
         + (f" Times (s): measured {measured}." if measured else ""), "",
         "| case | expected | " + " | ".join(engines) + " |", "|---|---|" + "---|" * len(engines)]
    for c in cases:
        exp = " / ".join(dict.fromkeys(by[(c, e)].expected + (" (reference)" if e == "reference" and len(
            {by[(c, x)].expected for x in engines if (c, x) in by}) > 1 else "") for e in engines if (c, e) in by))
        L.append(f"| {c} | {exp} | " + " | ".join(cell_text(by[(c, e)]) if (c, e) in by else "" for e in engines)
                 + " |")
    L += ["", "## Details", ""]
    for c in cases:
        L += [f"### {c}", "", f"Criterion: {criteria.get(c, '?')}", "",
              f"Case: {descriptions.get(c, '')}", "", "| engine | outcome | summary | figures | time (s) |",
              "|---|---|---|---|---|"]
        for e in engines:
            v = by.get((c, e))
            if v is None:
                continue
            figs = "; ".join(f"{k} = {_g(x)}" for k, x in _ordered(v.figures))
            L.append(f"| {e} | {cell_text(v)} | {_md(v.summary)} | {_md(figs)} | {v.wall_s:.2f} |")
        L.append("")
    return "\n".join(L) + "\n"


def _g(x) -> str:
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        return f"{x:.3g}"
    return str(x)


def _ordered(figs: dict):
    keys = [k for k in FIGURE_ORDER if k in figs] + [k for k in figs if k not in FIGURE_ORDER]
    return [(k, figs[k]) for k in keys]


def _md(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def _figure(path: Path, cases, engines, by) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(2.2 + 2.0 * len(engines), 0.9 + 0.38 * len(cases)))
    for r, c in enumerate(cases):
        for k, e in enumerate(engines):
            v = by.get((c, e))
            if v is None:
                continue
            col = COLOURS.get((v.outcome, v.passed), "#ffff99")
            ax.add_patch(plt.Rectangle((k, len(cases) - 1 - r), 1, 1, color=col, ec="white"))
            ax.text(k + 0.5, len(cases) - 0.5 - r, cell_text(v), ha="center", va="center", fontsize=7,
                    color="white" if v.outcome == "error" else "black")
    ax.set_xlim(0, len(engines))
    ax.set_ylim(0, len(cases))
    ax.set_xticks([k + 0.5 for k in range(len(engines))], engines)
    ax.xaxis.tick_top()
    ax.set_yticks([len(cases) - 0.5 - r for r in range(len(cases))], cases, fontsize=7)
    ax.set_title("hard cases: outcome (criterion)", fontsize=9, pad=18)
    for s in ax.spines.values():
        s.set_visible(False)
    ax.tick_params(length=0)
    fig.tight_layout()
    save_figure(fig, path, dpi=130)
