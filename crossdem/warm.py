"""``crossdem warm``: compile, once per machine, every kernel the shipped cases' first runs need.

A first ``crossdem run`` spends seconds compiling numba kernels: the generated step of each stage plan
(one module per set of effects and wall motions, ``reference_dem.assemble``: keyed by a hash of its text
and of the sources it imports) and the fixed kernels (neighbour lists, packing, energies). ``warm(paths)``
builds each case's simulation (``reference_dem.engine.Simulation``) and assembles every stage plan of
the case and of its branches, so that every kernel lands in the caches (the kernel directory,
``reference_dem.assemble.kernel_cache_dir()``, and numba's on-disk cache: ``NUMBA_CACHE_DIR`` or next to
the kernel files) and the first run of each case loads them instead; matplotlib's font cache is built too
(the report of a case with branches draws figures). Nothing is run beyond the start-up (F(0)); no file is
written outside the caches. ``bash setup.sh`` runs it after the install.

A case the loader refuses (the hard cases that test a refusal, cases/hard/08a and 08b) is reported as
refused, not as an error; the time-step guard is not applied (cases/hard/01b runs only with --force).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from reference_dem.errors import CaseError, CrossdemError

SHIPPED = ("cases/*.toml", "cases/hard/*.toml", "cases/verify/*.toml")


@dataclass
class Warmed:
    """What warming one case file did."""
    path: str
    status: str                         # 'warmed' | 'refused' (the loader refuses the case) | 'failed'
    plans: int = 0                      # stage plans (main stages, branches' stages, the cases' own walls)
    seconds: float = 0.0
    note: str = ""
    kernels: list[str] = field(default_factory=list)     # the generated step modules it uses (file names)


def shipped_cases(root: Path = Path(".")) -> list[Path]:
    """The case files shipped with crossdem (``SHIPPED``, relative to ``root``), sorted."""
    return sorted(p for pattern in SHIPPED for p in root.glob(pattern))


def warm_case(path: Path, conventions=()) -> Warmed:
    """Compile (or load) every kernel a run of the case file needs: each stage's step, the start-up's."""
    from reference_dem.case import branch_case, load_case, state_of_case
    from reference_dem.engine import Simulation
    t0 = time.perf_counter()
    try:
        case = load_case(path)
    except CaseError as e:
        return Warmed(str(path), "refused", seconds=time.perf_counter() - t0, note=str(e).splitlines()[0])
    kernels, plans = [], 0
    try:
        state = state_of_case(case) if case.branches else None
        for c in [case] + [branch_case(case, b, state) for b in case.branches]:
            sim = Simulation(c, force_dt=True, conventions=conventions)   # the case's own walls: F(0)
            plans += 1
            kernels.append(Path(sim.kernel.__file__).name)
            for st in c.stages:
                sim.set_wall_motions(st.walls)                  # assembles and compiles the stage's step
                plans += 1
                kernels.append(Path(sim.kernel.__file__).name)
            sim.energies()
    except CrossdemError as e:
        return Warmed(str(path), "failed", plans, time.perf_counter() - t0, str(e).splitlines()[0],
                      sorted(set(kernels)))
    return Warmed(str(path), "warmed", plans, time.perf_counter() - t0, kernels=sorted(set(kernels)))


def warm_figures() -> float:
    """Seconds to build matplotlib's font cache (on a fresh install its first figure builds it: the report
    of a case with branches draws figures); about nothing once it exists."""
    t0 = time.perf_counter()
    from .figures import pyplot
    plt = pyplot()
    fig, ax = plt.subplots()
    ax.set_title("warm")
    fig.canvas.draw()
    plt.close(fig)
    return time.perf_counter() - t0


def warm(paths, conventions=(), log=print) -> list[Warmed]:
    """Warm every case file of ``paths`` (default use: ``shipped_cases()``); one line per case to ``log``."""
    log(f"  matplotlib's font cache: {warm_figures():.1f} s")
    out = []
    for path in paths:
        w = warm_case(Path(path), conventions)
        out.append(w)
        what = {"warmed": f"{w.plans} stage plans, {len(w.kernels)} step kernels",
                "refused": f"refused by the loader, nothing to compile ({w.note})",
                "failed": f"FAILED: {w.note}"}[w.status]
        log(f"  {w.path}: {what} ({w.seconds:.1f} s)")
    kernels = {k for w in out for k in w.kernels}
    log(f"warm: {sum(w.status == 'warmed' for w in out)} cases, {len(kernels)} distinct step kernels, "
        f"{sum(w.seconds for w in out):.1f} s")
    return out
