"""What a case implies before it runs: its derived scales, checked finite, and its cost, checked within limits.

``check_scales(case)`` (called by the loader): every disc's mass rho pi r^2 t and inertia m r^2 / 2 are
finite and positive, its kinetic energy is finite, and the estimated critical step is positive (not NaN):
a radius of 1e-200 m (its mass underflows to 0) or of 1e200 m, a velocity of 1e307 m/s are refused at
load, naming the disc and the value.

``estimate(case, engine)`` is the cost of a run, an upper bound from the stages' durations (a stage that
ends on its criteria ends earlier): discs x steps of the main stages and of every branch; output bytes
(series rows x bytes per row, snapshots x discs x bytes per disc, with two contacts per disc and the
ParaView files); wall time from a cost per disc-step and a floor per step measured by ``crossdem bench``
(``COST``). ``check_estimate(case, engine, force)`` refuses a run beyond ``limits()`` (20 GB of output,
24 h; raised with the environment variables CROSSDEM_MAX_OUTPUT_GB and CROSSDEM_MAX_HOURS) unless
``force`` (``crossdem run --force``, ``api.run(force=True)``): an ``EstimateError`` (a CaseError: exit 2,
nothing written).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from .errors import CaseError

# bytes per row of the result files, full-precision rows of the 46-disc biaxial run (reference, phi30 branch:
# series.csv 398 B for 30 columns, particles.csv 136 B, contacts.csv 98 B, ParaView .vtk 194 B per disc and
# snapshot), rounded up
SERIES_BYTES_PER_COLUMN = 16
SERIES_COLUMNS_FIXED = 14                 # step, t, stage, n_contacts and the energy columns
SERIES_COLUMNS_PER_WALL = 4               # wall_<name>_x, _y, _fx, _fy
PARTICLE_ROW_BYTES = 140
CONTACT_ROW_BYTES = 100
CONTACTS_PER_DISC = 2.0                   # coordination number 4 of a dense 2D packing (2.1 measured on biaxial46)
VTK_BYTES_PER_DISC = 200                  # discs, contacts and walls .vtu files of one snapshot, per disc

# engine -> (ns per disc-step, us per step at least): reports/bench/bench.md (crossdem bench, one core):
# reference 50.2 ns per particle-step in the dense 10,000-disc compression (section 4; 9.9 ns in the gas of
# section 3), 1.38 us per step for 46 discs (section 2); LIGGGHTS 176.1 ns (section 4), 25.2 us (section 2);
# YADE 47.0 us per step for 46 discs (section 2), ~1000 ns per disc-step from it (no larger figure measured);
# pymunk: no bench figure, taken as YADE's
COST = {"reference": (50.2, 1.38), "liggghts": (176.1, 25.2), "yade": (1000.0, 47.0), "pymunk": (1000.0, 47.0)}

DEFAULT_MAX_OUTPUT_GB = 20.0
DEFAULT_MAX_HOURS = 24.0
ENV_MAX_OUTPUT_GB = "CROSSDEM_MAX_OUTPUT_GB"
ENV_MAX_HOURS = "CROSSDEM_MAX_HOURS"


class EstimateError(CaseError):
    """A run refused up front: its estimated output or time is beyond the limits (``--force`` runs it)."""

    def __init__(self, key: str, value, expected: str, message: str):
        super().__init__(key, value, expected)
        self.args = (message,)


# ----------------------------------------------------------------------------- derived scales
def check_masses(r, density: float, thickness: float, key: str = "particles") -> None:
    """Refuse radii whose mass rho pi r^2 t or inertia m r^2 / 2 (C1) is zero, infinite or NaN (before the placement
    check, which would otherwise report the first symptom). ``key``: where the radii come from."""
    with np.errstate(all="ignore"):
        m = density * math.pi * r ** 2 * thickness
        inertia = 0.5 * m * r ** 2
    bad = np.nonzero(~(np.isfinite(m) & (m > 0) & np.isfinite(inertia) & (inertia > 0)))[0]
    if bad.size:
        i = int(bad[0])
        raise CaseError(f"{key}[{i}].r" if key.endswith("list") else f"{key} (disc {i})", float(r[i]),
                        f"a radius (with material.density {density:g} kg/m^3 and geometry.thickness {thickness:g} m) "
                        f"whose mass rho pi r^2 t ({float(m[i]):g} kg) and inertia m r^2 / 2 ({float(inertia[i]):g} "
                        f"kg m^2) are finite and positive (C1)")


def check_scales(case) -> None:
    """Refuse values whose derived mass, inertia, kinetic energy or critical step are zero, infinite or NaN."""
    p = case.particles
    check_masses(p.r, case.density, case.thickness, "particles.list")
    with np.errstate(all="ignore"):
        m = case.mass()
        inertia = case.inertia()
        ke = 0.5 * m * (p.vx ** 2 + p.vy ** 2) + 0.5 * inertia * p.omega ** 2
    bad = np.nonzero(~np.isfinite(ke))[0]
    if bad.size:
        i = int(bad[0])
        raise CaseError(f"particles.list[{i}]" if p.generator is None else f"particles.packing (disc {i})",
                        {c: float(getattr(p, c)[i]) for c in ("vx", "vy", "omega")},
                        "velocities whose kinetic energy 1/2 m v^2 + 1/2 I omega^2 is finite")
    from .timestep import critical_step
    with np.errstate(all="ignore"):
        dt_crit, detail = critical_step(case)
    if not dt_crit > 0:
        stiff = ", ".join(f"effects.{e}.{k} = {v:g}" for e, eff in case.effects.items() for k, v in eff.params.items()
                          if k in ("kn", "kt", "beta"))
        raise CaseError("time.dt", case.dt, f"a case whose estimated critical step is a positive number; it is "
                        f"{dt_crit:g} s ({detail}): a stiffness or damping out of range for the discs' masses "
                        f"(here {stiff}; lightest disc {float(np.min(case.mass())):g} kg)")


# ----------------------------------------------------------------------------- the cost of a run
@dataclass(frozen=True)
class Estimate:
    engine: str
    discs: int
    runs: int                    # the main stages, then one per branch
    steps: float                 # over all runs (the stages' durations: an upper bound)
    series_rows: float
    series_row_bytes: int
    snapshots: float
    snapshot_bytes: int          # per snapshot: particles, contacts and ParaView rows
    cost_ns: float               # per disc-step
    floor_us: float              # per step at least

    @property
    def disc_steps(self) -> float:
        return self.discs * self.steps

    @property
    def output_bytes(self) -> float:
        return float(self.series_rows) * self.series_row_bytes + float(self.snapshots) * self.snapshot_bytes

    @property
    def seconds(self) -> float:
        return float(self.steps) * max(self.discs * self.cost_ns * 1e-9, self.floor_us * 1e-6)

    def text(self) -> str:
        return (f"estimate ({self.engine}, an upper bound from the stages' durations): {self.discs:,} discs x "
                f"{_count(self.steps)} steps ({self.runs} run{'s' if self.runs > 1 else ''}) = {self.disc_steps:.3g} "
                f"disc-steps; output {_size(self.output_bytes)} ({_count(self.series_rows)} series rows x "
                f"{self.series_row_bytes} B, {_count(self.snapshots)} snapshots x {_size(self.snapshot_bytes)}); time "
                f"{_duration(self.seconds)} (at {self.cost_ns:g} ns per disc-step, at least {self.floor_us:g} us "
                f"per step: crossdem bench)")


def _size(b: float) -> str:
    if not math.isfinite(b):
        return "unbounded"
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b:.0f} B"


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "unbounded"
    if s >= 86400 * 365:
        return f"{s / (86400 * 365):.3g} years"
    for unit, f in (("h", 3600.0), ("min", 60.0)):
        if s >= f:
            return f"{s / f:.3g} {unit}"
    return f"{s:.3g} s"


def _count(v: float) -> str:
    return f"{v:,.0f}" if v < 1e12 else f"{v:.3g}"


def _run_rows(durations, dt: float, series_every: int, snapshot_every: int, snapshot_times) -> tuple[float, ...]:
    """(steps, series rows, snapshots) of one run of stages with these durations (floats: a step count may
    exceed any integer the engines count in, even be infinite)."""
    steps = [max(1.0, float(math.ceil(d / dt - 1e-9)) if math.isfinite(d / dt) else math.inf) for d in durations]
    total = sum(steps)
    rows = 1 + math.floor(total / series_every) + len(steps) if math.isfinite(total) else math.inf
    snaps = 1 + len(steps) + (math.floor(total / snapshot_every) if snapshot_every and math.isfinite(total)
                              else math.inf if snapshot_every else len(snapshot_times))
    return total, float(rows), float(snaps)


def estimate(case, engine: str = "reference") -> Estimate:
    """The cost of running ``case`` (its main stages and every branch) on ``engine``."""
    cost_ns, floor_us = COST.get(engine, COST["yade"])
    runs = [(tuple(st.duration for st in case.stages), case.dt, case.series_every, case.snapshot_every,
             case.snapshot_times)]
    for b in case.branches:                  # validated at load: every value here is a valid one
        ov = b.overrides
        stages = b.stages if isinstance(b.stages, tuple) else tuple(case.raw.get("stages", ()))
        runs.append((tuple(float(st["duration"]) for st in stages), float(ov.get("time.dt", case.dt)),
                     int(ov.get("output.series_every", case.series_every)),
                     int(ov.get("output.snapshot_every", case.snapshot_every)),
                     tuple(ov.get("output.snapshot_times", case.snapshot_times))))
    steps = rows = snaps = 0.0
    for run in runs:
        s, r, n = _run_rows(*run)
        steps, rows, snaps = steps + s, rows + r, snaps + n
    n = case.particles.n
    row_bytes = SERIES_BYTES_PER_COLUMN * (SERIES_COLUMNS_FIXED + SERIES_COLUMNS_PER_WALL * len(case.walls))
    snap_bytes = int(n * (PARTICLE_ROW_BYTES + CONTACTS_PER_DISC * CONTACT_ROW_BYTES + VTK_BYTES_PER_DISC))
    return Estimate(engine, n, len(runs), steps, rows, row_bytes, snaps, snap_bytes, cost_ns, floor_us)


def limits() -> tuple[float, float]:
    """(output bytes, seconds) beyond which a run is refused without --force: the defaults, or the environment's
    CROSSDEM_MAX_OUTPUT_GB / CROSSDEM_MAX_HOURS."""
    out = []
    for var, default in ((ENV_MAX_OUTPUT_GB, DEFAULT_MAX_OUTPUT_GB), (ENV_MAX_HOURS, DEFAULT_MAX_HOURS)):
        text = os.environ.get(var, "")
        try:
            v = float(text) if text.strip() else default
        except ValueError:
            v = math.nan
        if not v > 0:
            raise CaseError(var, text, "a positive number (environment variable)")
        out.append(v)
    return out[0] * 1e9, out[1] * 3600.0


def check_estimate(case, engine: str = "reference", force: bool = False) -> Estimate:
    """The estimate of ``case`` on ``engine``; an EstimateError if it is beyond ``limits()`` and not ``force``."""
    est = estimate(case, engine)
    max_bytes, max_s = limits()
    over = []
    if est.output_bytes > max_bytes:
        over.append(f"output {_size(est.output_bytes)} > {_size(max_bytes)} ({ENV_MAX_OUTPUT_GB})")
    if est.seconds > max_s:
        over.append(f"time {_duration(est.seconds)} > {_duration(max_s)} ({ENV_MAX_HOURS})")
    if over and not force:
        raise EstimateError("estimate", {"steps": est.steps, "output_bytes": est.output_bytes, "seconds": est.seconds},
                            "a run within the limits",
                            f"run refused before anything is written: {est.text()}; beyond the limit: "
                            f"{'; '.join(over)}. Shorten the stages (stages.<name>.duration), raise time.dt or "
                            f"output.series_every / snapshot_every, raise the limit (environment variable "
                            f"{ENV_MAX_OUTPUT_GB} / {ENV_MAX_HOURS}), or run anyway with --force "
                            f"(API: force=True)")
    return est
