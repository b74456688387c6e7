"""``crossdem bench``: what the reference engine costs, beside LIGGGHTS and YADE, on this machine.

Sections of the report (bench.md, bench.csv, bench_scaling.png):
1. the cost of each effect: 46 discs at rest (cases/deposit46.toml settled), timed in one
   compiled chunk, with all effects and with each one removed;
2. the 46-disc biaxial compression from the shared initial state (cases/biaxial46.toml, phi30):
   time per step of every engine (external engines: the difference of two run lengths, so that
   start-up cancels), and the whole process (start-up and compilation included) of the full
   compression, for the reference with a warm and with a cold kernel cache;
3. scaling: generated assemblies of N discs (area fraction 0.45, random velocities 0.05 m/s,
   four walls, all effects but gravity), time per particle-step and peak resident memory per
   disc, each N in a fresh process; LIGGGHTS serial and --np 2 beside where installed.
Wall-clock time, best of repeats, single thread for the reference. Targets are checked here,
not in timed tests.
"""
from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "deposit46.toml"
BIAXIAL = ROOT / "cases" / "biaxial46.toml"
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
    raw = dict(base.raw)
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


# ----------------------------------------------------------------------------- 2. the 46-disc compression
def _compression_case(work: Path, duration: float | None = None):
    """The phi30 compression from the reference's saved initial state, with output thinned."""
    from reference_dem.case import branch_case, load_case, read_state
    from reference_dem.engine import run_protocol
    state_path = work / "prep" / "initial_state.json"
    case = load_case(BIAXIAL)
    if not state_path.exists():
        run_protocol(case, work / "prep")
    b = case.branches[0]
    bc = branch_case(case, b, read_state(state_path), state_path=state_path.resolve())
    raw = json.loads(json.dumps(dict(bc.raw), default=list))
    raw["output"] = {"series_every": 1000, "snapshot_every": 0}
    if duration is not None:
        raw["stages"][0]["duration"] = duration
        raw["stages"][0].pop("until", None)
    from reference_dem.case import case_from_dict
    return case_from_dict(raw, source=str(BIAXIAL))


def compression_rows(work: Path, engines: list[str], log=print) -> list[dict]:
    from adapters import ENGINES, get_adapter
    from reference_dem.case import dump_toml
    from reference_dem.engine import Simulation
    rows = []
    case = _compression_case(work)
    sim = Simulation(case)
    sim.advance(100)
    best = float("inf")
    for _ in range(3):
        s2 = Simulation(case)
        t0 = time.perf_counter()
        s2.advance(5000)
        best = min(best, time.perf_counter() - t0)
    rows.append({"engine": "reference", "option": "", "us_per_step": 1e6 * best / 5000})
    log(f"  reference: {rows[-1]['us_per_step']:.3f} us/step")
    for eng in engines:
        if eng == "reference" or eng not in ENGINES:
            continue
        ad = get_adapter(eng)
        for opts in ([{}] if eng != "liggghts" else [{}, {"np": "2"}]):
            try:
                ad.profile(**opts).which()
            except Exception as e:               # noqa: BLE001  (an engine missing is a row, not a crash)
                rows.append({"engine": eng, "option": str(opts), "us_per_step": float("nan"), "note": str(e)})
                continue
            times = {}
            for dur in (0.1, 0.5):
                c = _compression_case(work, dur)
                meta = ad.run_one(c, work / f"{eng}{opts.get('np', '')}_{dur}", case_text=dump_toml(c.raw), **opts)
                times[dur] = (meta["engine_run"]["wall_time_s"], round(dur / c.dt))
            (t1, n1), (t2, n2) = times[0.1], times[0.5]
            rows.append({"engine": eng, "option": " ".join(f"{k}={v}" for k, v in opts.items()),
                         "us_per_step": 1e6 * (t2 - t1) / (n2 - n1), "startup_s": t1 - n1 * (t2 - t1) / (n2 - n1)})
            log(f"  {eng} {opts}: {rows[-1]['us_per_step']:.2f} us/step")
    return rows


def whole_process_rows(work: Path, engines, log=print) -> list[dict]:
    """The full compression (to 15 % strain) as a whole process: reference warm and cold, external engines."""
    from adapters import ENGINES, get_adapter
    from reference_dem.case import dump_toml
    case = _compression_case(work)
    path = work / "compression.toml"
    path.write_text(dump_toml(case.raw))
    rows = []
    cold = tempfile.mkdtemp(prefix="crossdem-cold-")
    for label, env in (("reference, cold cache", {"CROSSDEM_CACHE": cold, "NUMBA_CACHE_DIR": cold}),
                       ("reference, warm cache", {})):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "crossdem.cli", "run", str(path), "--out", str(work / "whole_ref"),
                        "--quiet"], check=True, env={**os.environ, **env}, capture_output=True)
        rows.append({"what": label, "wall_s": time.perf_counter() - t0})
        log(f"  whole process, {label}: {rows[-1]['wall_s']:.2f} s")
    for eng in engines:
        if eng == "reference" or eng not in ENGINES:
            continue
        ad = get_adapter(eng)
        try:
            ad.profile().which()
        except Exception:                          # noqa: BLE001
            continue
        meta = ad.run_one(case, work / f"whole_{eng}", case_text=dump_toml(case.raw))
        rows.append({"what": f"{eng} (engine process)", "wall_s": meta["engine_run"]["wall_time_s"]})
        log(f"  whole process, {eng}: {rows[-1]['wall_s']:.2f} s")
    return rows


# ----------------------------------------------------------------------------- 3. scaling
SCALING_SCRIPT = r"""
import json, math, resource, sys, time
import numpy as np
from reference_dem.case import case_from_dict
from reference_dem.engine import Simulation
N, steps = int(sys.argv[1]), int(sys.argv[2])
radii = [0.006, 0.008, 0.010]
counts = [N // 3, N // 3, N - 2 * (N // 3)]
L = math.sqrt(sum(c * math.pi * r * r for c, r in zip(counts, radii)) / 0.45)
walls = [{"name": "left", "point": [0, 0], "normal": [1, 0]}, {"name": "right", "point": [L, 0], "normal": [-1, 0]},
         {"name": "bottom", "point": [0, 0], "normal": [0, 1]}, {"name": "top", "point": [0, L], "normal": [0, -1]}]
case = {"case": {"name": f"scale{N}"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
        "particles": {"generate": {"radii": radii, "counts": counts, "seed": 1, "region": [0, 0, L, L], "gap": 0.05}},
        "walls": walls,
        "effects": {"normal_spring": {"kn": 1e4}, "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
                    "dashpots": {"beta": 5e-4}, "coulomb": {"phi_deg": 30.0}},
        "time": {"dt": 1e-4}, "stages": [{"name": "s", "duration": 1.0}]}
sim = Simulation(case_from_dict(case))
sim.vel[:] = np.random.default_rng(0).normal(0.0, 0.05, sim.vel.shape)
sim.advance(1000)
t0 = time.perf_counter()
sim.advance(steps)
dt = time.perf_counter() - t0
print(json.dumps({"N": N, "us_per_step": 1e6 * dt / steps, "ns_per_particle_step": 1e9 * dt / steps / N,
                  "contacts": int(sim.energies()["n_contacts"]), "L": L,
                  "maxrss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""


def scaling_rows(sizes, log=print) -> list[dict]:
    rows = []
    for n in sizes:
        steps = max(200, min(20000, int(2e7 / n)))
        p = subprocess.run([sys.executable, "-c", SCALING_SCRIPT, str(n), str(steps)], capture_output=True,
                           text=True, check=True)
        r = json.loads(p.stdout.strip().splitlines()[-1])
        r["engine"] = "reference"
        r["bytes_per_disc"] = r["maxrss_MB"] * 2 ** 20 / n
        rows.append(r)
        log(f"  reference N = {n}: {r['ns_per_particle_step']:.1f} ns/particle-step, peak RSS {r['maxrss_MB']:.0f} MB")
    return rows


def run_bench(out: Path, steps: int = 20000, engines=("reference", "yade", "liggghts"),
              sizes=(1000, 10000, 100000), log=print) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    work.mkdir(exist_ok=True)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    log("1. cost of each effect (46 discs at rest)")
    effects = []
    for label, drop in VARIANTS:
        us, nc, eff = _time_variant(drop, steps)
        effects.append({"variant": label, "us_per_step": us, "contacts": nc, "step_computes": "; ".join(eff)})
        log(f"  {label:50s} {us:7.3f} us/step  ({nc} contacts)")
    log("2. the 46-disc compression")
    comp = compression_rows(work, list(engines), log)
    whole = whole_process_rows(work, list(engines), log)
    log("3. scaling with N")
    scale = scaling_rows(sizes, log)
    report = {"machine": machine, "effects": effects, "compression": comp, "whole_process": whole, "scaling": scale}
    ref = next(r["us_per_step"] for r in comp if r["engine"] == "reference")
    ratios = {f"{r['engine']} {r.get('option', '')}".strip(): r["us_per_step"] / ref for r in comp
              if r["engine"] != "reference" and r["us_per_step"] == r["us_per_step"]}
    report["ratios"] = ratios
    if len(scale) >= 2:
        ns = [r["ns_per_particle_step"] for r in scale]
        report["scaling_spread"] = max(ns) / min(ns)
    tmp = out / "bench.json.tmp"
    tmp.write_text(json.dumps(report, indent=2))
    os.replace(tmp, out / "bench.json")
    md = [f"# crossdem bench", "", f"Machine: {machine}", "", "## 1. Cost of each effect (46 discs at rest)", "",
          "| variant | us/step | contacts | the step computes |", "|---|---|---|---|"]
    md += [f"| {r['variant']} | {r['us_per_step']:.3f} | {r['contacts']} | {r['step_computes']} |" for r in effects]
    md += ["", "## 2. 46-disc compression (phi = 30 deg, from the shared initial state)", "",
           "| engine | option | us/step | slower than the reference by |", "|---|---|---|---|"]
    md += [f"| {r['engine']} | {r.get('option', '')} | {r['us_per_step']:.3f} | "
           f"{r['us_per_step'] / ref:.1f}x |" for r in comp]
    md += ["", "| whole process, full compression | wall time (s) |", "|---|---|"]
    md += [f"| {r['what']} | {r['wall_s']:.2f} |" for r in whole]
    md += ["", "## 3. Scaling (reference)", "", "| N | us/step | ns/particle-step | contacts | peak RSS (MB) | bytes/disc |",
           "|---|---|---|---|---|---|"]
    md += [f"| {r['N']} | {r['us_per_step']:.1f} | {r['ns_per_particle_step']:.1f} | {r['contacts']} | "
           f"{r['maxrss_MB']:.0f} | {r['bytes_per_disc']:.0f} |" for r in scale]
    if "scaling_spread" in report:
        md += ["", f"Spread of the time per particle-step over N: {report['scaling_spread']:.2f}x (target 1.5x)."]
    (out / "bench.md").write_text("\n".join(md) + "\n")
    _plot(scale, comp, out / "bench_scaling.png")
    log(f"report: {out / 'bench.md'}")
    return report


def _plot(scale, comp, path: Path):
    if not scale:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog([r["N"] for r in scale], [r["us_per_step"] for r in scale], "o-", color="k", label="reference")
    for r in comp:
        if r["engine"] != "reference" and r["us_per_step"] == r["us_per_step"]:
            ax.loglog([46], [r["us_per_step"]], "s", label=f"{r['engine']} {r.get('option', '')} (46 discs)")
    ax.loglog([46], [next(r["us_per_step"] for r in comp if r["engine"] == "reference")], "o", color="k")
    ax.set_xlabel("number of discs N")
    ax.set_ylabel("time per step (us)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
