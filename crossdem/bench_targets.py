"""The targets of issue 18 in ``crossdem bench``: measured side by side in one run, each met or not.

Sections (each a list of rows in bench.json, and the table "Targets of issue 18" in bench.md, headed by the
machine: CPU model, cores, load average at the start and at the end of the bench):
- first run: every shipped case (``crossdem.warm.shipped_cases``) run once in a fresh process with empty
  caches (cold: every kernel compiled) and once after ``crossdem warm`` (what ``bash setup.sh`` leaves), with
  numba's compile events counted; the run's own stepping (its stages' wall time) is told apart from the rest
  (import, kernel loading, output);
- new combination: the generated step of an effect set no shipped case has (``PROBE``: every effect, servo
  walls) compiled in a fresh kernel directory, the fixed kernels already cached (seconds per kernel);
- threads: the 10^5-disc gas (``crossdem.bench.scaling_case``) and the dense packing, 1 and 2 threads
  (CROSSDEM_THREADS), each in a fresh process, side by side;
- scale: 10^6 discs, gas and dense: peak memory (bytes per disc) and time per particle-step against the
  10^3-disc figure.
A target whose measurement is not in this tree or was not asked for says "not measured" and why.
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from reference_dem.fileio import atomic_text

ISSUE9 = {"us_per_step": 1.43, "warm_s": 0.62}     # the 46-disc figures of the development machine, to keep
FIRST_RUN_S = 3.0
COMPILE_S = 3.0

# a fresh process: one `crossdem run`, numba's compilations timed (outermost only, seconds per kernel)
FIRST_RUN_SCRIPT = r"""
import contextlib, glob, io, json, sys, time
t0 = time.perf_counter()
from numba.core import event
stack, compiled = [], {}
class Timed(event.Listener):
    def on_start(self, ev):
        stack.append((ev.data["dispatcher"].py_func.__qualname__, time.perf_counter()))
    def on_end(self, ev):
        name, s = stack.pop()
        if not stack:
            compiled[name] = compiled.get(name, 0.0) + time.perf_counter() - s
event.register("numba:compile", Timed())
import crossdem.paraview, crossdem.report
post = {"vtk_s": 0.0, "report_s": 0.0}
def timed(fn, key):
    def wrapped(*a, **k):
        s = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            post[key] += time.perf_counter() - s
    return wrapped
crossdem.paraview.write_run = timed(crossdem.paraview.write_run, "vtk_s")      # cmd_run imports them when it runs
crossdem.report.biaxial_report = timed(crossdem.report.biaxial_report, "report_s")
from crossdem.cli import main
t1 = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    rc = main(["run", sys.argv[1], "--out", sys.argv[2], "--quiet"])
stepping = 0.0
for m in glob.glob(sys.argv[2] + "/**/meta.json", recursive=True):
    stepping += sum(s.get("wall_time_s", 0.0) for s in json.load(open(m)).get("stages", []))
print(json.dumps({"rc": rc, "import_s": t1 - t0, "compile_s": sum(compiled.values()), "compiled": compiled,
                  "stepping_s": stepping, **post}))
"""

# the probe of a new combination: every effect and servo walls (no shipped case has this set)
PROBE = {
    "case": {"name": "new_combination"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
    "particles": {"list": [{"x": 0.012 + 0.021 * (k % 3) + 0.001 * k, "y": 0.011 + 0.0205 * (k // 3), "r": 0.010,
                            "vx": 0.05 * (-1) ** k, "vy": -0.2, "omega": 3.0 * (k - 2)} for k in range(6)],
                  "overlap_tolerance": 0.2},
    "walls": [{"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
              {"name": "right", "point": [0.072, 0.0], "normal": [-1.0, 0.0]},
              {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
              {"name": "top", "point": [0.0, 0.05], "normal": [0.0, -1.0], "motion": "servo", "target_force": 0.05,
               "gain": 0.002, "v_max": 0.05}],
    "effects": {"gravity": {"g": 9.81}, "normal_spring": {"kn": 1e4},
                "tangential_spring": {"kt": 5e3, "lever": "contact_point"}, "dashpots": {"beta": 5e-4},
                "coulomb": {"phi_deg": 20.0, "cohesion": 0.002, "wall_phi_deg": 10.0, "wall_cohesion": 0.001},
                "rolling_resistance": {"mu_r": 0.05}},
    "time": {"dt": 5e-5}, "output": {"series_every": 100, "snapshot_every": 0},
    "stages": [{"name": "s", "duration": 0.005}]}


def machine() -> dict:
    """The machine the bench ran on: CPU model, cores, load average (1, 5, 15 min) now."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "load": [round(x, 2) for x in os.getloadavg()],
            "python": platform.python_version(), "numba": __import__("numba").__version__}


def _run_script(script: str, args, env_extra: dict, cwd: Path | None = None) -> tuple[dict, float]:
    """(the script's JSON line, with "cpu_s": the process's CPU time, user + system; the wall time)."""
    import resource
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", script, *map(str, args)], env={**env, **env_extra},
                       capture_output=True, text=True, cwd=cwd)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"bench script failed ({p.returncode}): {p.stderr.strip()[-600:]}")
    got = json.loads(p.stdout.strip().splitlines()[-1])
    got["cpu_s"] = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return got, wall


def _caches(root: Path) -> dict:
    return {"CROSSDEM_CACHE": str(root / "crossdem"), "NUMBA_CACHE_DIR": str(root / "numba")}


# ----------------------------------------------------------------------------- first run
def first_run_rows(work: Path, cases, cold: bool = True, log=print) -> tuple[list[dict], dict]:
    """Each case's first run: cold (empty caches) and after ``crossdem warm`` of all ``cases`` (one cache, as
    after set-up). Returns (rows, warm: {"wall_s": the warm command's wall time, "cases": n})."""
    work.mkdir(parents=True, exist_ok=True)
    warmed = Path(tempfile.mkdtemp(prefix="warm-", dir=work))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "crossdem.cli", "warm", *map(str, cases)],
                       env={**env, **_caches(warmed)}, capture_output=True, text=True, check=False)
    warm = {"wall_s": time.perf_counter() - t0, "cases": len(cases), "caches": str(warmed), "rc": p.returncode,
            "summary": (p.stdout.strip().splitlines() or [""])[-1]}
    log(f"  crossdem warm ({len(cases)} cases): {warm['wall_s']:.1f} s")
    rows = []
    for path in cases:
        row = {"case": str(path)}
        for kind in ("cold", "warm") if cold else ("warm",):
            caches = Path(tempfile.mkdtemp(prefix="cold-", dir=work)) if kind == "cold" else warmed
            out = Path(tempfile.mkdtemp(prefix=f"run-{kind}-", dir=work))
            got, wall = _run_script(FIRST_RUN_SCRIPT, [path, out / "run"], _caches(caches))
            row[kind] = {"wall_s": wall, "rc": got["rc"], "compile_s": got["compile_s"], "stepping_s":
                         got["stepping_s"], "compiled": {k: round(v, 3) for k, v in got["compiled"].items()},
                         "import_s": got["import_s"], "vtk_s": got["vtk_s"], "report_s": got["report_s"],
                         "cpu_s": got["cpu_s"]}
        rows.append(row)
        w = row["warm"]
        c = row.get("cold", {})
        log(f"  first run {path}: " + (f"cold {c['wall_s']:.2f} s (compiling {c['compile_s']:.2f}), " if c else "")
            + f"after warm {w['wall_s']:.2f} s, CPU {w['cpu_s']:.2f} s (compiling {w['compile_s']:.2f}, stepping "
              f"{w['stepping_s']:.2f}, "
              f"ParaView files {w['vtk_s']:.2f}, report {w['report_s']:.2f})")
    return rows, warm


NEW_COMBINATION_SCRIPT = r"""
import json, sys, time
t0 = time.perf_counter()
from numba.core import event
stack, compiled = [], {}
class Timed(event.Listener):
    def on_start(self, ev):
        stack.append((ev.data["dispatcher"].py_func.__qualname__, time.perf_counter()))
    def on_end(self, ev):
        name, s = stack.pop()
        compiled[name] = compiled.get(name, 0.0) + time.perf_counter() - s   # nested ones too
        if not stack:
            compiled["(outermost)"] = compiled.get("(outermost)", 0.0) + time.perf_counter() - s
event.register("numba:compile", Timed())
from reference_dem.case import case_from_dict
from reference_dem.engine import Simulation
case = case_from_dict(json.loads(sys.argv[1]))
t1 = time.perf_counter()
sim = Simulation(case)
t2 = time.perf_counter()
sim.advance(10)
print(json.dumps({"import_s": t1 - t0, "simulation_s": t2 - t1, "compiled": compiled,
                  "effects": sim.plan.effects(), "N": sim.n, "kernel": "threaded" if sim.threaded else "serial"}))
"""


def new_combination_rows(work: Path, warmed: Path | None = None, repeats: int = 2, log=print,
                         probe: dict | None = None) -> list[dict]:
    """The step of ``PROBE`` compiled in an empty kernel directory, the fixed kernels from numba's cache
    (``warmed``: the cache root of a ``crossdem warm``, as after set-up; default one made here with the probe
    itself), best of ``repeats``."""
    work.mkdir(parents=True, exist_ok=True)
    text = json.dumps(probe if probe is not None else PROBE)
    if warmed is None:                     # the fixed kernels (neighbours, energies) compiled once, first
        warmed = Path(tempfile.mkdtemp(prefix="fixed-", dir=work))
        _run_script(NEW_COMBINATION_SCRIPT, [text], _caches(warmed))
    runs = []
    for _ in range(repeats):
        kernels = Path(tempfile.mkdtemp(prefix="kernels-", dir=work))
        got, wall = _run_script(NEW_COMBINATION_SCRIPT, [text], {**_caches(warmed), "CROSSDEM_CACHE": str(kernels)})
        runs.append({"wall_s": wall, "compile_s": got["compiled"].get("(outermost)", 0.0), "cpu_s": got["cpu_s"],
                     "simulation_s": got["simulation_s"], "import_s": got["import_s"],
                     "kernels": {k: round(v, 3) for k, v in got["compiled"].items() if k != "(outermost)"},
                     "effects": got["effects"], "kernel": got["kernel"], "N": got["N"]})
    best = min(runs, key=lambda r: r["compile_s"])
    log(f"  new combination, {best['kernel']} step, N = {best['N']} ({'; '.join(best['effects'])}): compiled in "
        f"{best['compile_s']:.2f} s "
        f"({', '.join(f'{k} {v:.2f}' for k, v in best['kernels'].items())}; nested ones inside their caller)")
    return [best]


# ----------------------------------------------------------------------------- threads and scale
def gas_case_file(n: int, work: Path) -> Path:
    """The scaling section's gas of ``n`` discs as a case file (``crossdem.bench.scaling_case``)."""
    from reference_dem.case import dump_toml

    from .bench import scaling_case
    path = work / f"scale{n}.toml"
    if not path.exists():
        atomic_text(path, dump_toml(scaling_case(n, work).raw))
    return path


def dense_case_file(n: int, work: Path, duration: float = 0.1) -> Path:
    """The dense packing of ``n`` discs (``reference_dem.packing.dense_packing``: a jittered triangular lattice)
    under the biaxial protocol's compression stage (``dense_compression``) as a case file, for the thread, dense
    and scale targets: the same file for every engine."""
    from reference_dem.case import dump_toml
    from reference_dem.packing import dense_compression, dense_packing
    state = work / f"dense{n}_state.json"
    if not state.exists():
        atomic_text(state, json.dumps(dense_packing(n, seed=1)))
    doc = json.loads(state.read_text())
    path = work / f"dense{n}_{duration:g}.toml"
    if not path.exists():
        raw = dense_compression(str(state.resolve()), n, doc["walls"][1]["point"][0], doc["walls"][3]["point"][1],
                                duration=duration)
        atomic_text(path, dump_toml(raw))
    return path


def timed_rows(label: str, path: Path, threads: tuple[int, ...], steps: int, log=print,
               repeats: int = 2) -> list[dict]:
    """Time per particle-step and peak memory of the case at ``path`` with each thread count, each in a
    fresh process (CROSSDEM_THREADS), round-robin, best of ``repeats``; the dense cases with their first
    stage's walls (servo sides, moving platen)."""
    from .bench import SCALING_SCRIPT
    best: dict[int, dict] = {}
    stage = ["stage"] if label == "dense" else []
    for _ in range(repeats):
        for k in threads:
            got, _ = _run_script(SCALING_SCRIPT, [path, steps, *stage], {"CROSSDEM_THREADS": str(k)})
            if k not in best or got["ns_per_particle_step"] < best[k]["ns_per_particle_step"]:
                best[k] = got
    rows = []
    for k in threads:
        r = dict(best[k], scene=label, threads=k, bytes_per_disc=best[k]["maxrss_MB"] * 2 ** 20 / best[k]["N"])
        rows.append(r)
        log(f"  {label}, N = {r['N']}, {k} thread(s): {r['ns_per_particle_step']:.1f} ns/particle-step, "
            f"peak RSS {r['maxrss_MB']:.0f} MB")
    return rows


def _steps_for(n: int) -> int:
    return max(20, min(20000, int(2e7 / n)))


def thread_and_scale_rows(work: Path, thread_n: int = 100000, scale_n: int = 1000000, log=print) -> dict:
    """Threads 1 and 2 on the gas and the dense packing of ``thread_n`` discs; the 10^3 and ``scale_n``
    gas and dense (the thread count of the machine); ``scale_n`` 0: no scale rows."""
    out = {"threads": [], "scale": [], "notes": {}}
    cores = os.cpu_count() or 1
    for label, maker in (("gas", gas_case_file), ("dense", dense_case_file)):
        out["threads"] += timed_rows(label, maker(thread_n, work), (1, 2), _steps_for(thread_n), log)
        if scale_n:
            out["scale"] += timed_rows(label, maker(1000, work), (cores,), _steps_for(1000), log)
            try:
                out["scale"] += timed_rows(label, maker(scale_n, work), (cores,), _steps_for(scale_n), log,
                                           repeats=1)
            except (RuntimeError, MemoryError) as e:          # reported, not a crash of the whole bench
                out["notes"][f"{label} scale"] = f"the {scale_n}-disc run failed: {e}"
    return out


def dense_lattice_rows(work: Path, sizes, engines, log=print, extra_steps: int = 400) -> list[dict]:
    """The dense packing's compression (``dense_case_file``) at each N of ``sizes``: the reference (every
    core, a fresh process) against LIGGGHTS serial and np = 2 (the difference of two run lengths), side by side."""
    from reference_dem.case import load_case

    from .bench import difference_timing, external_engines, option_text
    rows = []
    for n in sizes:
        (ref,) = timed_rows("dense", dense_case_file(n, work), (os.cpu_count() or 1,), _steps_for(n), log)
        rows.append({"engine": "reference", "option": "", "N": n, "scene": "dense lattice",
                     "ns_per_particle_step": ref["ns_per_particle_step"], "threads": ref["threads"]})
        dt = load_case(dense_case_file(n, work)).dt
        for eng, ad, opts, missing in external_engines(engines, only=("liggghts",)):
            if missing is not None:
                continue
            us, _ = difference_timing(ad, opts, lambda k: load_case(dense_case_file(n, work, k * dt)),
                                       (100, 100 + extra_steps), work / f"lattice{n}_{eng}{opts.get('np', '')}", 2)
            rows.append({"engine": eng, "option": option_text(opts), "N": n, "scene": "dense lattice",
                         "ns_per_particle_step": 1e3 * us / n})
            log(f"  {eng} {option_text(opts)}, dense lattice N = {n}: "
                f"{rows[-1]['ns_per_particle_step']:.1f} ns/particle-step")
    return rows


# ----------------------------------------------------------------------------- all of it
LONG_CASES = {"biaxial10k.toml": "its run is minutes of stepping (the 10,000-disc protocol); its step kernels are "
                                 "biaxial46's effect sets, and section 4 times its compression"}


def measure(work: Path, case_path: Path, mode: str = "full", sizes=(), log=print, engines=("liggghts",)) -> dict:
    """The measurements of issue 18 that sections 1-4 do not make. ``mode``: 'full' (every shipped case but
    ``LONG_CASES``, cold and warm; threads at 10^5; 10^6 discs), 'quick' (one small case after warm, the new
    combination once, threads on the gas of the largest of ``sizes``; no scale: for the tests), 'none'."""
    m: dict = {"mode": mode, "notes": {}}
    if mode == "none":
        return m
    root = case_path.resolve().parent.parent          # the repository: cases/<case_path>
    from reference_dem.case import load_case

    from .warm import shipped_cases
    if mode == "quick":
        cases = [case_path.resolve().parent / "two_disc_impact.toml"]
    else:
        cases = [p for p in shipped_cases(root) if p.name not in LONG_CASES]
        m["notes"]["first run"] = "; ".join(f"{k}: not timed, {v}" for k, v in LONG_CASES.items())
    log("5. first run: crossdem warm, then each case in a fresh process")
    m["first_run"], m["warm"] = first_run_rows(work / "first_run", cases, cold=mode == "full", log=log)
    log("6. a new combination of effects")
    m["new_combination"] = new_combination_rows(work / "new_combination", Path(m["warm"]["caches"]),
                                                repeats=1 if mode == "quick" else 3, log=log)
    if mode == "full":                     # the threaded step (N >= THREADS_FROM) of the gas, for comparison
        from reference_dem.threads import THREADS_FROM
        gas = json.loads(json.dumps(dict(load_case(gas_case_file(THREADS_FROM, work)).raw), default=list))
        m["new_combination"] += new_combination_rows(work / "new_combination", Path(m["warm"]["caches"]),
                                                     repeats=1, log=log, probe=gas)
    log("7. threads" + (" and 10^6 discs" if mode == "full" else ""))
    if mode == "quick":
        n = max(sizes) if sizes else 1000
        m["threads"] = timed_rows("gas", gas_case_file(n, work), (1, 2), _steps_for(n), log, repeats=1)
        m["scale"] = []
        m["notes"].update({k: "quick mode" for k in ("dense threads", "gas scale", "dense scale", "dense 10000",
                                                     "dense 100000")})
    else:
        ts = thread_and_scale_rows(work, log=log)
        m["notes"].update(ts.pop("notes"))
        m.update(ts)
        log("8. the dense packing's compression at 10^4 and 10^5 discs, reference and LIGGGHTS")
        m["lattice"] = dense_lattice_rows(work, (10000, 100000), list(engines), log)
    return m


# ----------------------------------------------------------------------------- the table
def _met(ok: bool) -> str:
    return "yes" if ok else "**no**"


def _not(why: str) -> str:
    return f"not measured: {why}"


def issue18_targets(m: dict) -> list[tuple[str, str, str]]:
    """(target, measured, met) of each target of issue 18 from the bench's measurements ``m``: keys
    'first_run' (rows), 'warm', 'new_combination', 'threads', 'scale', 'notes', 'dense' (section 4 rows,
    one per N), 'compression' and 'whole_process' (sections 2)."""
    out = []
    notes = m.get("notes", {})
    th = m.get("threads", [])
    for scene in ("gas", "dense"):
        rows = {r["threads"]: r for r in th if r["scene"] == scene}
        target = f"threads: 2 threads at least 1.8x faster than 1 at 10^5 discs ({scene})"
        if 1 in rows and 2 in rows:
            s = rows[1]["ns_per_particle_step"] / rows[2]["ns_per_particle_step"]
            out.append((target, f"N = {rows[1]['N']} ({rows[1].get('kernel', '?')} kernel): "
                                f"{rows[1]['ns_per_particle_step']:.1f} ns (1 thread) / "
                                f"{rows[2]['ns_per_particle_step']:.1f} ns (2) = {s:.2f}x", _met(s >= 1.8)))
        else:
            out.append((target, "", _not(notes.get(f"{scene} threads", "not asked for (quick mode)"))))
    for n in (10000, 100000):
        target = f"dense biaxial protocol at {n} discs: at most 1/3 of LIGGGHTS np=2 per particle-step"
        for scene, dense in (("the protocol's compression, section 4", m.get("dense", [])),
                             ("the dense lattice's compression", m.get("lattice", []))):
            ref = next((r for r in dense if r["engine"] == "reference" and r["N"] == n), None)
            lig = next((r for r in dense if r["engine"] == "liggghts" and r.get("option") == "np=2" and r["N"] == n),
                       None)
            if ref is not None and lig is not None:
                q = ref["ns_per_particle_step"] / lig["ns_per_particle_step"]
                out.append((target, f"{scene}: {ref['ns_per_particle_step']:.1f} against "
                                    f"{lig['ns_per_particle_step']:.1f} ns = 1/{1 / q:.2f}", _met(q <= 1 / 3)))
                break
        else:
            out.append((target, "", _not(notes.get(f"dense {n}", "no dense case of this size with LIGGGHTS np=2 "
                                                                  "(quick mode, or LIGGGHTS not installed)"))))
    sc = m.get("scale", [])
    for scene in ("gas", "dense"):
        rows = sorted((r for r in sc if r["scene"] == scene), key=lambda r: r["N"])
        big = rows[-1] if rows and rows[-1]["N"] >= 1000000 else None
        small = rows[0] if rows and rows[0]["N"] <= 1000 else None
        target = f"10^6 discs ({scene}): memory under 2 GB, per particle-step within 1.5x of 10^3 discs"
        if big is not None and small is not None:
            q = big["ns_per_particle_step"] / small["ns_per_particle_step"]
            marginal = (big["maxrss_MB"] - small["maxrss_MB"]) * 2 ** 20 / (big["N"] - small["N"])
            out.append((target, f"peak RSS {big['maxrss_MB']:.0f} MB ({big['bytes_per_disc']:.0f} bytes per disc, "
                                f"{marginal:.0f} per disc above the 10^3 run); "
                                f"{big['ns_per_particle_step']:.1f} against {small['ns_per_particle_step']:.1f} ns "
                                f"= {q:.2f}x", _met(big["maxrss_MB"] < 2048 and q <= 1.5)))
        else:
            out.append((target, "", _not(notes.get(f"{scene} scale", "not asked for (quick mode)"))))
    fr = m.get("first_run", [])
    if fr:
        # a case's run cannot take less than its own stepping: the target is what comes on top of it
        over = [(r["warm"]["wall_s"] - r["warm"]["stepping_s"], r) for r in fr]     # refusals and failures too
        worst = max(over, key=lambda x: x[0]) if over else (float("nan"), None)
        longest = max(fr, key=lambda r: r["warm"]["wall_s"])
        cold = [r["cold"]["wall_s"] for r in fr if "cold" in r]
        compiled = sum(r["warm"]["compile_s"] for r in fr)
        w = worst[1]["warm"] if worst[1] else {}
        out.append((f"first run of any shipped case after set-up (crossdem warm) under {FIRST_RUN_S:.0f} s, beyond "
                    "the case's own stepping",
                    f"{len(fr)} cases; worst {worst[0]:.2f} s beyond stepping ({worst[1]['case'] if worst[1] else ''}"
                    + (f": ParaView files {w['vtk_s']:.2f} s, report {w['report_s']:.2f} s" if "vtk_s" in w else "")
                    + "); "
                    f"longest run {longest['warm']['wall_s']:.2f} s ({longest['case']}, "
                    f"{longest['warm']['stepping_s']:.2f} s of it stepping); compiled after warm: {compiled:.2f} s"
                    + (f"; cold caches: {min(cold):.1f}-{max(cold):.1f} s" if cold else "")
                    + (f"; crossdem warm took {m['warm']['wall_s']:.0f} s" if m.get("warm") else "")
                    + (f"; {notes['first run']}" if notes.get("first run") else ""),
                    _met(bool(over) and worst[0] < FIRST_RUN_S and compiled == 0.0)))
    else:
        out.append((f"first run of any shipped case under {FIRST_RUN_S:.0f} s", "", _not("not asked for")))
    nc = m.get("new_combination", [])
    if nc:
        r = nc[0]
        more = "".join(f"; the {x['kernel']} step (N = {x['N']}): {x['compile_s']:.1f} s" for x in nc[1:])
        out.append((f"a new combination of effects compiles in under {COMPILE_S:.0f} s",
                    f"the {r.get('kernel', 'serial')} step: {r['compile_s']:.2f} s ("
                    f"{', '.join(f'{k} {v:.2f} s' for k, v in r['kernels'].items())}; nested in their caller){more}",
                    _met(all(x["compile_s"] < COMPILE_S for x in nc))))
    else:
        out.append((f"a new combination of effects compiles in under {COMPILE_S:.0f} s", "", _not("not asked for")))
    ref = next((r["us_per_step"] for r in m.get("compression", []) if r["engine"] == "reference"), None)
    whole = {r["what"]: r["wall_s"] for r in m.get("whole_process", [])}
    if ref is not None:
        out.append((f"46-disc compression kept at {ISSUE9['us_per_step']} us/step or better",
                    f"{ref:.2f} us/step", _met(ref <= ISSUE9["us_per_step"])))
    if "reference, warm cache" in whole:
        w = whole["reference, warm cache"]
        out.append((f"46-disc whole process (warm cache) kept at {ISSUE9['warm_s']} s or better", f"{w:.2f} s",
                    _met(w <= ISSUE9["warm_s"])))
    return out


def markdown(machine_start: dict, machine_end: dict, rows) -> list[str]:
    """The table of issue 18's targets, headed by the machine."""
    head = (f"Machine: {machine_start['cpu']}, {machine_start['cores']} cores; load average (1/5/15 min) "
            f"{'/'.join(map(str, machine_start['load']))} at the start, {'/'.join(map(str, machine_end['load']))} "
            f"at the end; Python {machine_start['python']}, numba {machine_start['numba']}. Ratios are measured "
            "side by side in this run.")
    return ["## Targets of issue 18", "", head, "", "| target | measured | met |", "|---|---|---|",
            *[f"| {a} | {b} | {c} |" for a, b, c in rows]]
