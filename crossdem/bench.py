"""``crossdem bench``: time per step of the reference engine, and what each effect costs.

The scene is the 46-disc deposition (cases/deposit46.toml), run until the packing is at rest,
then timed for ``steps`` further steps in one compiled chunk (no output inside), once with all
its effects and once with each effect removed. Writes bench.csv and bench.md; prints the table.
Timing is wall-clock on this machine (reported), single thread.
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

CASE = Path(__file__).resolve().parent.parent / "cases" / "deposit46.toml"
VARIANTS = [
    ("all effects of the case", []),
    ("without gravity", ["gravity"]),
    ("without dashpots", ["dashpots"]),
    ("without coulomb (tangential spring unlimited)", ["coulomb"]),
    ("without tangential spring, coulomb (no rotation)", ["coulomb", "tangential_spring"]),
]


def _time_variant(drop: list[str], steps: int, repeats: int = 3):
    from reference_dem.case import case_from_dict, load_case
    from reference_dem.engine import Simulation
    base = load_case(CASE)
    sim0 = Simulation(base)
    sim0.run_stage(base.stages[0])                     # a packing at rest: realistic contact count
    raw = {k: v for k, v in dict(base.raw).items()}
    raw["effects"] = {k: v for k, v in raw["effects"].items() if k not in drop}
    raw["particles"] = {"list": [{"x": float(x), "y": float(y), "r": float(r)}
                                 for x, y, r in zip(sim0.pos[:, 0], sim0.pos[:, 1], sim0.rad)],
                        "overlap_tolerance": 0.4}
    sim = Simulation(case_from_dict(raw))
    sim.advance(1000)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.advance(steps)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / steps, sim.energies()["n_contacts"], sim.plan.effects()


def run_bench(out: Path, steps: int = 20000) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, drop in VARIANTS:
        us, nc, eff = _time_variant(drop, steps)
        rows.append({"variant": label, "us_per_step": us, "contacts": nc, "step_computes": "; ".join(eff)})
        print(f"{label:50s} {us:7.3f} us/step  ({nc} contacts)")
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}"
    tmp = out / "bench.csv.tmp"
    with open(tmp, "w") as f:
        f.write("variant,us_per_step,contacts,step_computes\n")
        for r in rows:
            f.write(f"\"{r['variant']}\",{r['us_per_step']:.4f},{r['contacts']},\"{r['step_computes']}\"\n")
    os.replace(tmp, out / "bench.csv")
    md = [f"# Reference engine: time per step, 46 discs at rest ({steps} steps, best of 3)", "",
          f"Machine: {machine}", "", "| variant | us/step | contacts | the step computes |", "|---|---|---|---|"]
    md += [f"| {r['variant']} | {r['us_per_step']:.3f} | {r['contacts']} | {r['step_computes']} |" for r in rows]
    (out / "bench.md").write_text("\n".join(md) + "\n")
    print(f"report: {out / 'bench.md'}")
    return rows
