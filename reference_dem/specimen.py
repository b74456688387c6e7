"""A biaxial specimen run measured: one stage of it, its six points and its per-snapshot measures.

Built on :mod:`reference_dem.measure` (which works on DataFrames) for a whole
:class:`reference_dem.results.RunResult`, in memory. ``measure_stage(run, stage)`` is what every tool
measures (``crossdem compare``, ``stiffness``, ``sweep``, the biaxial report); the quantities taken
from it are declared in :mod:`reference_dem.quantities`.

Cutting a run to one stage (``cut_to_stage``): the series from the row that ends the previous stage
(the stage's start, so the strains' reference) to the stage's last row; the snapshots from the one
that ends the previous stage, relabelled as the stage's initial one, to the stage's last. A branch
run (which starts at its stage) is unchanged by the cut.

The six points of Figs. 4 and 5 (numbered 2-7 as in the paper) follow one stated rule on the stress
ratio R(eps1) of the stage: 2 start; 3 half of the rise R - R0 to the peak; 4 nine tenths of it
(pre-peak); 5 the peak; 6 halfway in eps1 from the peak to the end (softening); 7 the end. Each point
is the snapshot nearest in step.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import measure
from .errors import ResultError
from .results import RunResult

POINT_NAMES = {2: "start", 3: "half-peak", 4: "pre-peak", 5: "peak", 6: "softening", 7: "end"}
PEAK = 5                      # the point number of the peak
DEFAULT_SPECIMEN = {"axial": ["bottom", "top"], "lateral": ["left", "right"]}
MEASURED_STAGE = "compression"    # the stage the biaxial quantities are measured over


def specimen_of_run(run: RunResult):
    """``measure.specimen_series`` of a whole run, with the walls, thickness, solid area and density of its meta
    (the walls of ``meta.specimen``, or bottom/top and left/right) and the mean diameter of snapshot 0."""
    meta = run.meta
    normals = {w["name"]: tuple(w["normal"]) for w in meta["walls"]}
    sp = meta.get("specimen") or DEFAULT_SPECIMEN
    d_mean = float(2 * run.particles[run.particles.snapshot == 0].r.mean())
    return measure.specimen_series(run.series, meta["thickness"], axial=tuple(sp["axial"]),
                                   lateral=tuple(sp["lateral"]), normals=normals, solid_area=meta["solid_area"],
                                   density=meta["density"], mean_diameter=d_mean)


def six_points(spec, snapshots) -> dict[int, int]:
    """{point number: snapshot index} by the rule of the module docstring."""
    r = spec.ratio.to_numpy()
    e1 = spec.eps1.to_numpy()
    ipk = int(np.nanargmax(r))
    r0, rpk = r[0], r[ipk]
    rows = {2: 0, 5: ipk, 7: len(r) - 1}
    for num, frac in ((3, 0.5), (4, 0.9)):
        above = np.nonzero(r[:ipk + 1] >= r0 + frac * (rpk - r0))[0]
        rows[num] = int(above[0]) if above.size else ipk
    target = 0.5 * (e1[ipk] + e1[-1])
    rows[6] = ipk + int(np.argmin(np.abs(e1[ipk:] - target)))
    steps = snapshots.step.to_numpy()
    return {k: int(snapshots.snapshot.iloc[int(np.argmin(np.abs(steps - spec.step.iloc[row])))])
            for k, row in sorted(rows.items())}


def snapshot_measures(run: RunResult, spec) -> "object":
    """Per snapshot of ``run.snapshots``: coordination, fabric and force anisotropies, Love stress q/p and the
    SFF estimate, with eps1 and the stress ratio of the nearest row of ``spec``."""
    import pandas as pd
    t = run.meta["thickness"]
    particles_of = measure.tables_by_snapshot(run.particles)     # numpy tables: a DataFrame per snapshot is slow
    contacts_of = measure.tables_by_snapshot(run.contacts)
    steps, W, H = spec.step.to_numpy(), spec.W.to_numpy(), spec.H.to_numpy()
    eps1, ratio = spec.eps1.to_numpy(), spec.ratio.to_numpy()
    rows = []
    for snap, step in zip(run.snapshots.snapshot.tolist(), run.snapshots.step.tolist()):
        parts, cons = particles_of(int(snap)), contacts_of(int(snap))
        k = int(np.argmin(np.abs(steps - step)))
        area = float(W[k] * H[k])
        fab = measure.fabric(cons)
        love = measure.love_stress(cons, parts, area, t)
        s1, s2, th = measure.principal(love)
        rows.append({"snapshot": int(snap), "step": int(step), "eps1": float(eps1[k]),
                     "ratio": float(ratio[k]),
                     "coordination": measure.coordination_number(cons, len(parts["id"])),
                     "a": fab["a"], "theta_a": fab["theta_a"], "a_n": fab["a_n"], "a_t": fab["a_t"],
                     "q_over_p_sff": fab["q_over_p_sff"], "q_over_p_love": measure.q_over_p(love),
                     "love_theta": th})
    return pd.DataFrame(rows)


def _stage_rows(labels, stage: str, what: str, run: RunResult) -> tuple[int, int]:
    rows = np.nonzero((labels == stage).to_numpy())[0]
    if not rows.size:
        raise ResultError(f"{run.dir}: no {what} of stage '{stage}' (stages present: "
                          f"{sorted(set(labels.dropna().astype(str)))})")
    return max(int(rows[0]) - 1, 0), int(rows[-1]) + 1


def cut_to_stage(run: RunResult, stage: str | None = None) -> RunResult:
    """The run cut to one stage (default its last), in memory: see the module docstring. Particles and contacts
    are shared with ``run`` (they are read per snapshot)."""
    ser, snaps = run.series, run.snapshots
    stage = stage or ser.stage.iloc[-1]
    i0, i1 = _stage_rows(ser.stage, stage, "series rows", run)
    k0, k1 = _stage_rows(snaps.stage, stage, "snapshots", run)
    ser = ser.iloc[i0:i1].reset_index(drop=True).copy()
    ser["stage"] = ser["stage"].astype(object)
    snaps = snaps.iloc[k0:k1].reset_index(drop=True).copy()
    snaps["stage"] = snaps["stage"].astype(object)
    snaps.loc[0, "stage"] = stage
    return RunResult(run.dir, run.meta, ser, snaps, run.particles, run.contacts)


@dataclass
class Measured:
    """One stage of a specimen run, measured. ``run``: the run as given; ``stage_run``: cut to the stage;
    ``spec``: the specimen series of the stage's rows (strains from the stage's start); ``points``: the six
    points {2..7: snapshot}; ``measures``: ``snapshot_measures`` of the stage's snapshots."""
    run: RunResult
    stage: str
    stage_run: RunResult
    spec: "object"
    points: dict
    measures: "object"
    _peak: "object" = field(default=None, repr=False)

    @property
    def peak_row(self) -> int:
        """Row of ``spec`` with the largest stress ratio."""
        return int(np.nanargmax(self.spec.ratio))

    @property
    def at_peak(self):
        """The row of ``measures`` at the peak's snapshot (point 5)."""
        if self._peak is None:
            m = self.measures
            self._peak = m[m.snapshot == self.points[PEAK]].iloc[0]
        return self._peak


def measure_stage(run: RunResult, stage: str | None = MEASURED_STAGE) -> Measured:
    """Cut ``run`` to ``stage`` (None: its last stage) and measure it."""
    cut = cut_to_stage(run, stage)
    stage = str(cut.snapshots.stage.iloc[0])
    spec = specimen_of_run(cut)
    spec = spec[spec.stage == stage].reset_index(drop=True)
    snaps = cut.snapshots[cut.snapshots.stage == stage]
    return Measured(run, stage, cut, spec, six_points(spec, snaps), snapshot_measures(cut, spec))
