"""``crossdem bench``: what the reference engine costs, beside LIGGGHTS and YADE, on this machine.

Sections of the report (bench.md, bench.json, bench_scaling.png):
1. the cost of each effect: the 46-disc biaxial compression (cases/biaxial46.toml, phi30, from the
   shared initial state, with the stage's servo sides and moving platen), timed with all effects
   and with each one removed, the servo walls and all wall motion included; the column "the step
   computes" is the generated step's own list, so a removed effect is seen to be absent;
2. the 46-disc compression: time per step of every engine (external engines: the difference of
   two run lengths, so that start-up cancels), and the whole process (start-up, kernel loading and
   output included) of the full compression to 15 % strain, for the reference with a warm and with
   a cold kernel cache;
3. scaling: generated assemblies of N discs (area fraction 0.45, random velocities 0.05 m/s, four
   walls, all effects but gravity), the same case file for every engine: time per particle-step
   and peak resident memory per disc (each N in a fresh process); LIGGGHTS serial and np = 2 beside;
4. the biaxial protocol at 10,000 discs (cases/biaxial10k.toml): the compression stage from the
   reference's prepared state, reference against LIGGGHTS serial and np = 2;
5.-8. issue 18's targets (``crossdem.bench_targets``): first runs after ``crossdem warm``, a new
   combination's compile, threads 1 and 2, 10^6 discs, the dense packing against LIGGGHTS np = 2.
Wall-clock time, best of repeats, one thread for the reference. Targets (issue 9) are checked in
the report, not in timed tests. The case files are arguments (the command's ``--case`` and
``--dense-case``, by default ``cases/biaxial46.toml`` and ``cases/biaxial10k.toml`` of the current
directory).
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

from reference_dem.fileio import atomic_json, atomic_text

from .figures import COLORS, pyplot, save_figure
from .progress import Batch


def _counted(batch: Batch | None) -> Batch:
    """The bench's counter of measurements ([k/N], elapsed, left; on a terminal only), or a silent one."""
    return batch if batch is not None else Batch(0, quiet=True)


def without_effects(raw: dict, drop: list[str]) -> dict:
    """The compression case with effects removed; 'servo' and 'motion' stand for the stage's wall motions."""
    raw = json.loads(json.dumps(raw))
    raw["effects"] = {k: v for k, v in raw["effects"].items() if k not in drop}
    for name, m in raw["stages"][0].get("walls", {}).items():
        if ("servo" in drop and m.get("motion") == "servo") or "motion" in drop:
            raw["stages"][0]["walls"][name] = {"motion": "fixed"}
    return raw


VARIANTS = [
    ("all effects of the case", []),
    ("without gravity", ["gravity"]),
    ("without dashpots", ["dashpots"]),
    ("without coulomb (tangential springs unlimited, at the walls too)", ["coulomb"]),
    ("without tangential spring, coulomb (no rotation)", ["coulomb", "tangential_spring"]),
    ("without servo walls (sides fixed, platen moving)", ["servo"]),
    ("without wall motion (every wall fixed)", ["motion"]),
]


def time_steps(case, steps: int):
    """Time per step (us) of one run of ``steps`` steps from the case's start with its first stage's walls."""
    from reference_dem.engine import Simulation
    sim = Simulation(case)
    sim.set_wall_motions(case.stages[0].walls)
    sim.advance(100)
    t0 = time.perf_counter()
    sim.advance(steps)
    return 1e6 * (time.perf_counter() - t0) / steps, sim


def effect_rows(work: Path, case_path: Path, steps: int, repeats: int = 7, log=print, batch=None) -> list[dict]:
    """Every variant of the compression of ``case_path`` timed ``repeats`` times, round-robin (so that a
    busy moment of the machine does not fall on one variant only), best of the repeats."""
    from reference_dem.case import case_from_dict
    item = _counted(batch).start(f"1. cost of each effect: {len(VARIANTS)} variants x {repeats}", live=False)
    base = compression_case(work, case_path)
    names = {"gravity": ["gravity"], "dashpots": ["dashpots"], "coulomb": ["coulomb"],
             "tangential_spring": ["tangential_spring"], "servo": ["servo walls"],
             "motion": ["wall motion", "servo walls"]}
    cases = [case_from_dict(without_effects(dict(base.raw), drop), source=str(case_path)) for _, drop in VARIANTS]
    best = [float("inf")] * len(cases)
    sims = [None] * len(cases)
    for _ in range(repeats):
        for k, case in enumerate(cases):
            us, sims[k] = time_steps(case, steps)
            best[k] = min(best[k], us)
    item.finish()
    rows = []
    for (label, drop), us, sim in zip(VARIANTS, best, sims):
        computes = sim.plan.effects()
        absent = all(not any(c.startswith(x) for c in computes) for d in drop for x in names[d])
        rows.append({"variant": label, "us_per_step": us, "contacts": int(sim.energies()["n_contacts"]),
                     "step_computes": "; ".join(computes), "removed_absent": absent})
        log(f"  {label:50s} {us:7.3f} us/step  ({rows[-1]['contacts']} contacts at the end)")
    return rows


# ----------------------------------------------------------------------------- 2. the 46-disc compression
def compression_case(work: Path, case_path: Path, duration: float | None = None, tag: str = "prep"):
    """The first branch's compression (phi30) of ``case_path`` from the reference's prepared state, output
    thinned; the preparation (deposition, platen, consolidation) runs once per work directory and tag."""
    from reference_dem.case import branch_case, case_from_dict, load_case, read_state
    from reference_dem.engine import run_case
    case = load_case(case_path)
    saved = [st for st in case.stages if st.save_state][-1]
    state_path = work / tag / "prepare" / f"state_{saved.name}.json"
    if not state_path.exists():
        run_case(case, work / tag / "prepare")
    b = case.branches[0]
    bc = branch_case(case, b, read_state(state_path), state_path=state_path.resolve())
    raw = json.loads(json.dumps(dict(bc.raw), default=list))
    raw["output"] = {"series_every": 1000, "snapshot_every": 0}
    if duration is not None:
        raw["stages"][0]["duration"] = duration
        raw["stages"][0].pop("until", None)
    return case_from_dict(raw, source=str(case_path))


# the configurations of each external engine the bench times: LIGGGHTS serial and under MPI; YADE with the light
# energy account, so that the figure is the engine's cost and not that of the full account's per-contact Python
# loop in the generated script (adapters/yade_control.py: about 1.9 ms per step for 50 contacts)
CONFIGURATIONS = {"liggghts": [{}, {"np": "2"}], "yade": [{"energy": "light"}]}
BASE_OPTIONS = ("", "energy=light")     # the configuration each target is judged on


def external_engines(engines, only=None):
    """(name, adapter, options, error) for each configuration of each external engine asked for
    (``CONFIGURATIONS``, every other engine once); error is the reason it cannot run here, or None."""
    from adapters import ENGINES, get_adapter
    for eng in engines:
        if eng == "reference" or eng not in ENGINES or (only is not None and eng not in only):
            continue
        ad = get_adapter(eng)
        for opts in CONFIGURATIONS.get(eng, [{}]):
            try:
                ad.profile(**opts).which()
            except Exception as e:               # noqa: BLE001  (an engine missing is reported, not a crash)
                yield eng, ad, opts, e
                continue
            yield eng, ad, opts, None


def option_text(opts: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in opts.items())


def difference_timing(ad, opts: dict, case_for, lengths: tuple[int, int], prefix: Path, repeats: int):
    """Time per step (us) and start-up (s) of an external engine: two runs of ``lengths`` steps (each the best
    of ``repeats``; ``case_for(steps)`` gives the case), so that the start-up cancels in the difference."""
    from reference_dem.case import dump_toml
    walls = []
    for k in lengths:
        c = case_for(k)
        walls.append(min(ad.run_one(c, Path(f"{prefix}_{k}"), case_text=dump_toml(c.raw), **opts)
                         ["engine_run"]["wall_time_s"] for _ in range(repeats)))
    per_step = (walls[1] - walls[0]) / (lengths[1] - lengths[0])
    return 1e6 * per_step, walls[0] - lengths[0] * per_step


def compression_rows(work: Path, case_path: Path, engines: list[str], steps: int = 5000, log=print,
                     best_so_far=float("inf"), batch=None) -> list[dict]:
    """Time per step of each engine on the compression. The reference is timed again between the external
    engines' runs, and its row is the best of all its timings (``best_so_far``: those of section 1)."""
    batch = _counted(batch)
    case = compression_case(work, case_path)
    ref = [best_so_far]

    def time_ref():
        ref.append(min(time_steps(case, steps)[0] for _ in range(3)))

    with batch.start("2. the 46-disc compression: reference", live=False):
        time_ref()
    rows = [{"engine": "reference", "option": "", "us_per_step": min(ref)}]
    for eng, ad, opts, missing in external_engines(engines):
        if missing is not None:
            rows.append({"engine": eng, "option": option_text(opts), "us_per_step": float("nan"), "note": str(missing)})
            continue
        # 16000 steps between the two runs, best of three each
        with batch.start(f"2. the 46-disc compression: {eng} {option_text(opts)}".rstrip(), live=False):
            us, startup = difference_timing(ad, opts, lambda k: compression_case(work, case_path, k * case.dt),
                                             (2000, 18000), work / f"{eng}{opts.get('np', '')}", 3)
            rows.append({"engine": eng, "option": option_text(opts), "us_per_step": us, "startup_s": startup})
            log(f"  {eng} {opts}: {us:.2f} us/step")
            time_ref()
    rows[0]["us_per_step"] = min(ref)
    log(f"  reference: {min(ref):.3f} us/step (best of {3 * (len(ref) - 1)} runs here and section 1's best)")
    return rows


def whole_process_rows(work: Path, case_path: Path, engines, log=print, batch=None) -> list[dict]:
    """The full compression (to 15 % strain) as a whole process: reference warm and cold, external engines.

    Warm: the kernel cache and Python's bytecode cache filled by a first run, best of three. Cold: an
    empty kernel cache (every kernel compiled), once."""
    from reference_dem.case import dump_toml
    case = compression_case(work, case_path)
    path = work / "compression.toml"
    atomic_text(path, dump_toml(case.raw))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    cmd = [sys.executable, "-m", "crossdem.cli", "run", str(path), "--out", str(work / "whole_ref"), "--quiet"]

    def once(extra):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env={**env, **extra}, capture_output=True)
        return time.perf_counter() - t0

    batch = _counted(batch)
    rows = []
    cold = tempfile.mkdtemp(prefix="crossdem-cold-")
    with batch.start("2. whole process: reference, cold kernel cache", live=False):
        rows.append({"what": "reference, cold kernel cache", "wall_s": once({"CROSSDEM_CACHE": cold,
                                                                              "NUMBA_CACHE_DIR": cold})})
    log(f"  whole process, {rows[-1]['what']}: {rows[-1]['wall_s']:.2f} s")
    with batch.start("2. whole process: reference, warm cache", live=False):
        once({})
        rows.append({"what": "reference, warm cache", "wall_s": min(once({}) for _ in range(3))})
    log(f"  whole process, {rows[-1]['what']}: {rows[-1]['wall_s']:.2f} s")
    for eng, ad, opts, missing in external_engines(engines):
        if missing is not None or option_text(opts) not in BASE_OPTIONS:      # serial, the base configuration only
            continue
        with batch.start(f"2. whole process: {eng}", live=False):
            best = min(ad.run_one(case, work / f"whole_{eng}", case_text=dump_toml(case.raw), **opts)["engine_run"]
                       ["wall_time_s"] for _ in range(2))
        rows.append({"what": f"{eng} (engine process)", "wall_s": best})
        log(f"  whole process, {eng}: {rows[-1]['wall_s']:.2f} s")
    return rows


# ----------------------------------------------------------------------------- 3. scaling
RADII = (0.006, 0.008, 0.010)


def scaling_case(n: int, work: Path, duration: float = 1.0):
    """The scaling scene for N discs as a case (and its packing file): the same file for every engine."""
    import numpy as np

    from reference_dem.case import STATE_FORMAT, case_from_dict
    counts = [n // 3, n // 3, n - 2 * (n // 3)]
    side = math.sqrt(sum(c * math.pi * r * r for c, r in zip(counts, RADII)) / 0.45)
    walls = [{"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
             {"name": "right", "point": [side, 0.0], "normal": [-1.0, 0.0]},
             {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
             {"name": "top", "point": [0.0, side], "normal": [0.0, -1.0]}]
    state = work / f"scale{n}_state.json"
    if not state.exists():
        gen = case_from_dict({"case": {"name": f"scale{n}"}, "geometry": {"thickness": 0.01},
                              "material": {"density": 2650.0}, "walls": walls,
                              "particles": {"generate": {"radii": list(RADII), "counts": counts, "seed": 1,
                                                         "region": [0.0, 0.0, side, side], "gap": 0.05}},
                              "effects": {"normal_spring": {"kn": 1e4}}, "time": {"dt": 1e-4},
                              "stages": [{"name": "s", "duration": 1e-4}]})
        v = np.random.default_rng(0).normal(0.0, 0.05, (n, 2))
        p = gen.particles
        doc = {"format": STATE_FORMAT, "case": f"scale{n}", "stage": "generated", "step": 0, "t": 0.0,
               "particles": {"x": list(map(float, p.x)), "y": list(map(float, p.y)), "r": list(map(float, p.r)),
                             "vx": v[:, 0].tolist(), "vy": v[:, 1].tolist(), "omega": [0.0] * n},
               "walls": walls, "note": "crossdem bench scaling scene: RSA packing, Gaussian velocities 0.05 m/s"}
        atomic_text(state, json.dumps(doc))
    raw = {"case": {"name": f"scale{n}"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
           "particles": {"packing": str(state.resolve())}, "walls": walls,
           "effects": {"normal_spring": {"kn": 1e4}, "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
                       "dashpots": {"beta": 5e-4}, "coulomb": {"phi_deg": 30.0}},
           "time": {"dt": 1e-4}, "output": {"series_every": 1000000, "snapshot_every": 0},
           "stages": [{"name": "gas", "duration": duration}]}
    return case_from_dict(raw)


SCALING_SCRIPT = r"""
import json, sys, time
from reference_dem.case import load_case
from reference_dem.engine import Simulation


def status_mb(key):
    # VmHWM: peak resident memory of this process image (ru_maxrss would carry the parent's over fork/exec)
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0


path, steps = sys.argv[1], int(sys.argv[2])
rss0 = status_mb("VmRSS")                          # the interpreter, numpy, numba, before the case
case = load_case(path)
sim = Simulation(case)
if sys.argv[3:] == ["stage"]:                      # the first stage's walls (servo sides, moving platen)
    sim.set_wall_motions(case.stages[0].walls)
sim.advance(200)
t0 = time.perf_counter()
sim.advance(steps)
dt = time.perf_counter() - t0
n = sim.n
print(json.dumps({"N": n, "us_per_step": 1e6 * dt / steps, "ns_per_particle_step": 1e9 * dt / steps / n,
                  "threads": sim.threads, "kernel": "threaded" if sim.threaded else "serial",
                  "contacts": int(sim.energies()["n_contacts"]),
                  "maxrss_MB": status_mb("VmHWM"), "base_MB": rss0}))
"""


def scaling_rows(sizes, work: Path, engines=("liggghts",), log=print, extra_steps=None, batch=None) -> list[dict]:
    """Reference (in a fresh process per N) and LIGGGHTS serial and np = 2 on the scaling case of each N;
    LIGGGHTS by the difference of two run lengths (``extra_steps`` apart, default a few seconds' worth)."""
    from reference_dem.case import dump_toml
    batch = _counted(batch)
    rows = []
    for n in sizes:
        item = batch.start(f"3. scaling: reference N = {n}", live=False)
        case = scaling_case(n, work)
        path = work / f"scale{n}.toml"
        atomic_text(path, dump_toml(case.raw))
        steps = max(200, min(20000, int(2e7 / n)))
        runs = []
        for _ in range(3):                         # best of three fresh processes
            p = subprocess.run([sys.executable, "-c", SCALING_SCRIPT, str(path), str(steps)], capture_output=True,
                               text=True, check=True)
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
        r = min(runs, key=lambda x: x["ns_per_particle_step"])
        r.update(engine="reference", option="", bytes_per_disc=(r["maxrss_MB"] - r["base_MB"]) * 2 ** 20 / n)
        rows.append(r)
        item.finish()
        log(f"  reference N = {n}: {r['ns_per_particle_step']:.1f} ns/particle-step, peak RSS {r['maxrss_MB']:.0f} MB")
        for eng, ad, opts, missing in external_engines(engines, only=("liggghts",)):
            if missing is not None:
                continue
            # steps between the two run lengths: a few seconds of LIGGGHTS (~50 ns per particle-step), so
            # that the start-up's scatter (0.1 s) does not show in the difference
            extra = extra_steps or max(200, int(5e7 / n))
            with batch.start(f"3. scaling: {eng} {option_text(opts)} N = {n}".replace("  ", " "), live=False):
                us, _ = difference_timing(ad, opts, lambda k: scaling_case(n, work, duration=k * 1e-4),
                                           (100, 100 + extra), work / f"scale{n}_{eng}{opts.get('np', '')}", 2)
            rows.append({"engine": eng, "option": option_text(opts), "N": n, "us_per_step": us,
                         "ns_per_particle_step": 1e3 * us / n})
            log(f"  {eng} {opts} N = {n}: {rows[-1]['ns_per_particle_step']:.1f} ns/particle-step")
    # memory per disc, marginal: what the larger assembly's process holds more, per extra disc (the
    # interpreter, numba and the compiled kernels, ~150 MB, cancel)
    refs = sorted((r for r in rows if r["engine"] == "reference"), key=lambda r: r["N"])
    for a, b in zip(refs, refs[1:]):
        b["marginal_bytes_per_disc"] = (b["maxrss_MB"] - a["maxrss_MB"]) * 2 ** 20 / (b["N"] - a["N"])
    return rows


def dense_rows(work: Path, case_path: Path, engines, log=print, steps: int = 1000,
               extra_steps: int = 2000, batch=None) -> list[dict]:
    """The biaxial protocol at scale: the compression stage of ``case_path`` (biaxial10k: 10,000 discs) from
    the reference's prepared state (prepared once per work directory, about 100 s at 10,000 discs).
    Reference: best of three fresh runs of ``steps`` steps; LIGGGHTS serial and np = 2: the difference
    of two run lengths ``extra_steps`` apart, best of two."""
    batch = _counted(batch)
    tag = f"prep_{case_path.stem}"
    with batch.start(f"4. {case_path.name}: reference (with its preparation)", live=False):
        case = compression_case(work, case_path, tag=tag)
        n = case.particles.n
        us = min(time_steps(case, steps)[0] for _ in range(3))
    rows = [{"engine": "reference", "option": "", "N": n, "us_per_step": us, "ns_per_particle_step": 1e3 * us / n}]
    log(f"  reference, {case_path.name}: {rows[-1]['ns_per_particle_step']:.1f} ns/particle-step")
    for eng, ad, opts, missing in external_engines(engines, only=("liggghts",)):
        if missing is not None:
            continue
        with batch.start(f"4. {case_path.name}: {eng} {option_text(opts)}".rstrip(), live=False):
            us, _ = difference_timing(ad, opts, lambda k: compression_case(work, case_path, k * case.dt, tag),
                                       (200, 200 + extra_steps),
                                       work / f"dense_{case_path.stem}_{eng}{opts.get('np', '')}", 2)
        rows.append({"engine": eng, "option": option_text(opts), "N": n, "us_per_step": us,
                     "ns_per_particle_step": 1e3 * us / n})
        log(f"  {eng} {opts}, {case_path.name}: {rows[-1]['ns_per_particle_step']:.1f} ns/particle-step")
    return rows


def targets(comp, whole, scale, effects, dense=None) -> list[tuple[str, str, str]]:
    """(target, measured, met) rows of issue 9's targets."""
    ref = next(r["us_per_step"] for r in comp if r["engine"] == "reference")
    out = []
    for eng, need in (("liggghts", 20.0), ("yade", 35.0)):
        r = next((r for r in comp
                  if r["engine"] == eng and r.get("option", "") in BASE_OPTIONS
                  and r["us_per_step"] == r["us_per_step"]),
                 None)
        if r is not None:
            ratio = r["us_per_step"] / ref
            out.append((f"46-disc compression: reference at most 1/{need:.0f} of {eng}",
                        f"{ref:.2f} us/step; {eng} {r['us_per_step']:.1f} us/step = {ratio:.1f}x", _yes(ratio >= need)))
    w = {r["what"]: r["wall_s"] for r in whole}
    lig = w.get("liggghts (engine process)")
    if lig is not None:
        warm = w["reference, warm cache"]
        out.append(("whole process (warm cache) below LIGGGHTS'",
                    f"{warm:.2f} s against {lig:.2f} s (cold cache {w['reference, cold kernel cache']:.2f} s)",
                    _yes(warm < lig)))
    refs = {r["N"]: r for r in scale if r["engine"] == "reference"}
    for n, r in sorted(refs.items()):
        lg = next((x for x in scale if x["engine"] == "liggghts" and not x["option"] and x["N"] == n), None)
        if lg is not None and n >= 10000:
            out.append((f"{n} discs: time per particle-step no worse than LIGGGHTS serial",
                        f"{r['ns_per_particle_step']:.1f} against {lg['ns_per_particle_step']:.1f} ns",
                        _yes(r["ns_per_particle_step"] <= lg["ns_per_particle_step"])))
    for r in dense or []:
        if r["engine"] == "liggghts" and not r["option"]:
            ref_d = next(x for x in dense if x["engine"] == "reference")
            out.append((f"{r['N']} discs, the biaxial protocol's compression: no worse than LIGGGHTS serial",
                        f"{ref_d['ns_per_particle_step']:.1f} against {r['ns_per_particle_step']:.1f} ns",
                        _yes(ref_d["ns_per_particle_step"] <= r["ns_per_particle_step"])))
    if len(refs) >= 2:
        ns = [r["ns_per_particle_step"] for r in refs.values()]
        out.append((f"scaling within 1.5x from {min(refs)} to {max(refs)} discs",
                    f"{max(ns) / min(ns):.2f}x ({' / '.join(f'{x:.1f}' for x in ns)} ns)",
                    _yes(max(ns) / min(ns) <= 1.5)))
    if 100000 in refs:
        mb = refs[100000]["maxrss_MB"]
        marg = refs[100000].get("marginal_bytes_per_disc")
        out.append(("100,000 discs within 1 GB", f"{mb:.0f} MB peak RSS of the whole process"
                    + (f", {marg:.0f} bytes per extra disc" if marg is not None else ""), _yes(mb <= 1024)))
    full = effects[0]
    gone = all(r.get("removed_absent", True) for r in effects)
    out.append(("an effect left out costs nothing: its code is absent from the generated step, and the step "
                "is not slower by more than its contact count explains",
                "; ".join(f"{r['variant'].split(' (')[0]}: {r['us_per_step']:.2f} us, "
                          f"{r['us_per_step'] / max(r['contacts'], 1) * 1e3:.1f} ns per contact" for r in effects),
                _yes(gone and all(r["us_per_step"] / max(r["contacts"], 1) <= 1.05 * full["us_per_step"]
                                  / max(full["contacts"], 1) for r in effects[1:]))))
    return out


def _yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def measurements(engines, sizes, dense: bool) -> int:
    """How many measurements ``run_bench`` makes (the count of its progress lines)."""
    ext = [(e, o) for e, _, o, missing in external_engines(list(engines)) if missing is None]
    lig = sum(e == "liggghts" for e, _ in ext)
    return 1 + (1 + len(ext)) + (2 + sum(not o for _, o in ext)) + len(sizes) * (1 + lig) + (1 + lig) * dense


def run_bench(out: Path, case_path: Path, steps: int = 20000, engines=("reference", "yade", "liggghts"),
              sizes=(1000, 10000, 100000), log=print, dense_case: Path | None = None, quiet: bool = False,
              issue18: str = "full") -> dict:
    """Every section into ``out`` (bench.md, bench.json, bench_scaling.png; runs under ``out/work``):
    sections 1-2 on the compression of ``case_path`` (biaxial46), section 4 on ``dense_case``
    (biaxial10k; None: no section 4), then issue 18's (``crossdem.bench_targets``: ``issue18`` 'full',
    'quick' or 'none'). ``quiet``: no progress lines (none either when stderr is not a terminal); the
    timed runs themselves draw none."""
    from . import bench_targets
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    work.mkdir(exist_ok=True)
    machine_start = bench_targets.machine()
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
               f"Python {platform.python_version()}, numba {__import__('numba').__version__}")
    batch = Batch(measurements(engines, sizes, dense_case is not None), quiet=quiet)
    log("1. cost of each effect (46-disc compression)")
    effects = effect_rows(work, case_path, min(steps, 5000), repeats=15, log=log, batch=batch)
    log("2. the 46-disc compression")
    comp = compression_rows(work, case_path, list(engines), log=log, best_so_far=effects[0]["us_per_step"],
                            batch=batch)
    whole = whole_process_rows(work, case_path, list(engines), log, batch=batch)
    log("3. scaling with N")
    scale = scaling_rows(sizes, work, [e for e in engines if e != "reference"], log, batch=batch)
    dense_r = []
    if dense_case is not None:
        log(f"4. the biaxial protocol at 10,000 discs ({dense_case}; the preparation runs once, ~100 s)")
        dense_r = dense_rows(work, dense_case, [e for e in engines if e != "reference"], log, batch=batch)
    rows = targets(comp, whole, scale, effects, dense_r)
    m18 = bench_targets.measure(work, case_path, issue18, sizes, log, [e for e in engines if e != "reference"])
    rows18 = bench_targets.issue18_targets({**m18, "dense": dense_r, "compression": comp, "whole_process": whole})
    machine_end = bench_targets.machine()
    report = {"machine": machine, "effects": effects, "compression": comp, "whole_process": whole,
              "scaling": scale, "dense": dense_r,
              "targets": [{"target": a, "measured": b, "met": c} for a, b, c in rows],
              "issue18": {"machine_start": machine_start, "machine_end": machine_end, "measurements": m18,
                          "targets": [{"target": a, "measured": b, "met": c} for a, b, c in rows18]}}
    ref = next(r["us_per_step"] for r in comp if r["engine"] == "reference")
    report["ratios"] = {f"{r['engine']} {r.get('option', '')}".strip(): r["us_per_step"] / ref for r in comp
                        if r["engine"] != "reference" and r["us_per_step"] == r["us_per_step"]}
    md = ["# crossdem bench", "", f"Machine: {machine}", "", "## Targets", "", "| target | measured | met |",
          "|---|---|---|"]
    md += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    md += ["", *bench_targets.markdown(machine_start, machine_end, rows18)]
    md += ["", "## 1. Cost of each effect (46-disc compression, phi = 30 deg, from the shared initial state)", "",
           "| variant | us/step | contacts at the end | the step computes |", "|---|---|---|---|"]
    md += [f"| {r['variant']} | {r['us_per_step']:.3f} | {r['contacts']} | {r['step_computes']} |" for r in effects]
    md += ["", "## 2. 46-disc compression (phi = 30 deg, from the shared initial state)", "",
           "| engine | option | us/step | slower than the reference by |", "|---|---|---|---|"]
    md += [f"| {r['engine']} | {r.get('option', '')} | {r['us_per_step']:.3f} | "
           f"{r['us_per_step'] / ref:.1f}x |" for r in comp]
    md += ["", "| whole process, full compression | wall time (s) |", "|---|---|"]
    md += [f"| {r['what']} | {r['wall_s']:.2f} |" for r in whole]
    md += ["", "## 3. Scaling (generated gas of N discs, area fraction 0.45, every engine on the same case file)", "",
           "| engine | option | N | us/step | ns/particle-step | contacts | peak RSS (MB) | bytes/disc above the "
           "process start | bytes per extra disc |",
           "|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['engine']} | {r['option']} | {r['N']} | {r['us_per_step']:.1f} | {r['ns_per_particle_step']:.1f} | "
           f"{r.get('contacts', '')} | {r['maxrss_MB']:.0f} | {r['bytes_per_disc']:.0f} | "
           + (f"{r['marginal_bytes_per_disc']:.0f} |" if "marginal_bytes_per_disc" in r else " |")
           if "maxrss_MB" in r else
           f"| {r['engine']} | {r['option']} | {r['N']} | {r['us_per_step']:.1f} | {r['ns_per_particle_step']:.1f} "
           f"| | | | |" for r in scale]
    md += ["", "Memory: the process starts at ~100 MB (interpreter, numpy, numba); loading the compiled kernels adds "
           "~45 MB, which is why the bytes per disc above the start are large for small N. The bytes per extra "
           "disc are the difference between two sizes."]
    if dense_r:
        md += ["", f"## 4. The biaxial protocol at {dense_r[0]['N']} discs (compression stage, phi = 30 deg, from the "
               "reference's prepared state)", "", "| engine | option | us/step | ns/particle-step |",
               "|---|---|---|---|"]
        md += [f"| {r['engine']} | {r['option']} | {r['us_per_step']:.1f} | {r['ns_per_particle_step']:.1f} |"
               for r in dense_r]
    _plot(scale, comp, out / "bench_scaling.png", dense_r)
    atomic_text(out / "bench.md", "\n".join(md) + "\n")
    atomic_json(out / "bench.json", report, indent=2)          # last: its presence means the report is whole
    log(f"report: {out / 'bench.md'}")
    return report


def _plot(scale, comp, path: Path, dense=()):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    series = {}
    for r in scale:
        series.setdefault(f"{r['engine']} {r['option']}".strip(), []).append((r["N"], r["us_per_step"]))
    styles = {"reference": ("o-", COLORS["reference"]), "liggghts": ("s-", COLORS["liggghts"]),
              "liggghts np=2": ("s--", "tab:cyan")}
    for name, pts in series.items():
        pts.sort()
        st, col = styles.get(name, ("^-", None))
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], st, color=col, label=f"{name} (gas scene)")
    for r in comp:
        if r["us_per_step"] == r["us_per_step"]:
            ax.loglog([46], [r["us_per_step"]], "D", label=f"{r['engine']} {r.get('option', '')} (46-disc compression)")
    for r in dense:
        ax.loglog([r["N"]], [r["us_per_step"]], "*", markersize=9,
                  label=f"{r['engine']} {r['option']} (biaxial compression)".replace("  ", " "))
    if series.get("reference"):
        n0, t0 = sorted(series["reference"])[0]
        ns = [n0, max(p[0] for p in series["reference"])]
        ax.loglog(ns, [t0 * x / n0 for x in ns], ":", color="grey", label="linear in N")
    ax.set_xlabel("number of discs N")
    ax.set_ylabel("time per step (us)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
