"""From the points' results to the sweep's files: the analysis (each axis reads its own points), then
``sweep.csv``, ``recommendations.csv``, one figure per axis and ``sweep.md``."""
from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

from reference_dem.fileio import atomic_text

from .analysis import point_frame
from . import axes as registry
from .markdown import render


def analyse(plan, results: list) -> dict:
    """Rows (one per point, with errors), recommendations, observed orders, ensemble statistics:
    {'df', 'recs', 'orders', 'ensembles'}. Each (axis, engine) group of completed points is analysed by
    its axis; the recommendations list the axes by ``recommendation_rank``, then in plan order."""
    df = point_frame(plan, results)
    an = {"df": df, "recs": [], "orders": [], "ensembles": []}
    ok = df.status == "complete"
    for (axis, _eng), g in df[ok].groupby(["axis", "engine"], sort=False):
        registry.get(axis).analyse(df, g, plan, an)
    an["recs"].sort(key=lambda r: registry.get(r["axis"]).recommendation_rank)        # stable: plan order within
    return an


def machine() -> dict:
    """Where the wall times were measured: host, CPU, cores, system, Python, numba, load average."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"host": platform.node(), "cpu": cpu, "cores": os.cpu_count(), "system": platform.platform(),
            "python": sys.version.split()[0]}
    try:
        import numba
        info["numba"] = numba.__version__
    except ImportError:                     # pragma: no cover
        pass
    try:
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:                         # pragma: no cover
        pass
    return info


def write_report(plan, results: list, out: Path, mach: dict | None = None) -> dict:
    """sweep.csv, recommendations.csv, sweep.md and one PNG per axis with completed points."""
    import pandas as pd
    out = Path(out)
    an = analyse(plan, results)
    df = an["df"]
    mach = dict(mach or machine())
    ran = [r for r in results if r and r.get("status") == "complete"]
    mach.setdefault("jobs", max([int(r.get("jobs") or 1) for r in ran], default=1))   # (point.json: how many at once)
    mach.setdefault("scheduler", next((r["scheduler"] for r in ran if r.get("scheduler")), None))
    atomic_text(out / "sweep.csv", df.to_csv(index=False))
    atomic_text(out / "recommendations.csv", pd.DataFrame(an["recs"]).to_csv(index=False))
    figs = []
    done = set(df[df.status == "complete"].axis) if len(df) else set()
    for ax in registry.ALL:
        if ax.name in done:
            name = f"sweep_{ax.name}.png"
            ax.figure(df, an, out / name)
            figs.append(name)
    atomic_text(out / "sweep.md", render(plan, df, an, mach, figs, registry.ALL))
    return {"df": df, "analysis": an, "figures": figs}
