"""Hard cases (``cases/hard/*.toml``): which engine stays numerically stable where.

``crossdem stability --out DIR [--engines reference,yade,liggghts]`` runs every hard case on every
engine and writes ``DIR/stability.csv``, ``DIR/stability.md``, ``DIR/stability.json`` and
``DIR/stability.png``: one cell per case and engine,

- ``stable``: it ran and the case's pass criterion holds;
- ``refused``: refused before anything ran, with the reason (the time-step guard, an effect the
  engine cannot represent, bad input);
- ``failed``: the engine stopped (blow-up detected, crash) or it finished but the criterion does
  not hold (then the cell says the run was written as 'complete' all the same), with the figures;
- ``missing``: the engine is not installed.

Each case file states its criterion in its description; each criterion is implemented here as a
named check, ``CHECKS[<case name>]``. A cell's ``passed`` says whether the engine met the criterion
(``None``: the engine did not run the case, e.g. an effect it cannot represent). The checks read
the common result format only (``reference_dem.results``), so every engine is judged alike; the
reference gets extra checks that need its state arrays (replay step by step, injected NaN).

The harness applies the time-step guard to every engine (it is the harness's guard, not the
engine's). An external engine's instability is a finding recorded in the table, not a failure
of the command: the exit status of ``crossdem stability`` is 1 only when the reference fails a
criterion. The engine columns come from ``adapters.ENGINES`` at run time.
"""
from __future__ import annotations

import contextlib
import json
import math
import re
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from reference_dem.errors import (CaseError, CrossdemError, EngineFailedError, EngineMissingError, ResultError,
                                  TimeStepError, UnsupportedEffectError)

SUITE_DIR = Path(__file__).resolve().parent.parent / "cases" / "hard"
# In-process reference runs get this much address space beyond what the process already uses, so
# that a runaway allocation (a blown-up packing's cell grid, case 11) fails fast instead of swapping.
MEMORY_CAP_BYTES = 4 << 30


# ----------------------------------------------------------------------------- verdicts
@dataclass
class Verdict:
    case: str
    engine: str
    outcome: str                     # stable | refused | failed | missing | error
    passed: bool | None              # criterion met; None: the engine did not run the case
    summary: str                     # one line: the reason, or what failed
    figures: dict = field(default_factory=dict)
    expected: str = "stable"
    wall_s: float = 0.0
    run_dir: str | None = None

    def mark(self) -> str:
        return {True: "pass", False: "FAIL", None: "n/a"}[self.passed]


@dataclass
class Attempt:
    """One run of one case on one engine."""
    status: str                      # refused | missing | failed | crashed | complete
    message: str = ""
    error: BaseException | None = None
    run_dir: Path | None = None
    meta: dict | None = None
    run: object = None               # reference_dem.results.RunResult when complete
    wall_s: float = 0.0
    written: bool = False            # a run directory was written

    @property
    def disk_status(self) -> str | None:
        return (self.meta or {}).get("status")


STEP_RE = re.compile(r"at step (\d+)")
DISC_RE = re.compile(r"disc (\d+)")


def parse_failure(msg: str) -> dict:
    """The step and disc an engine's failure message names (None when it names none)."""
    s, d = STEP_RE.search(msg or ""), DISC_RE.search(msg or "")
    return {"step": int(s.group(1)) if s else None, "disc": int(d.group(1)) if d else None}


# ----------------------------------------------------------------------------- running one case
@contextlib.contextmanager
def memory_cap(extra_bytes: int = MEMORY_CAP_BYTES):
    """Cap the address space at (current size + extra) while an engine runs in-process (Linux)."""
    try:
        import resource
        with open("/proc/self/statm") as f:
            vm = int(f.read().split()[0]) * resource.getpagesize()
        old = resource.getrlimit(resource.RLIMIT_AS)
        new = vm + extra_bytes
        if old[0] != resource.RLIM_INFINITY and old[0] < new:
            new = old[0]
        resource.setrlimit(resource.RLIMIT_AS, (new, old[1]))
    except (ImportError, OSError, ValueError):
        yield
        return
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, old)


class StepProgress:
    """Progress of an in-process run (the reference's progress protocol), at most once a second."""

    def __init__(self, label: str, stream, every: float = 1.0, quiet: bool = False):
        self.label, self.stream, self.every, self.quiet = label, stream, every, quiet
        self.last = time.perf_counter()
        self.hooks: list[Callable] = []        # called with the Simulation after each chunk (tests)

    def __call__(self, sim, stage, done, total):
        for h in self.hooks:
            h(sim)
        now = time.perf_counter()
        if self.quiet or now - self.last < self.every:
            return
        self.last = now
        pct = 100.0 * done / max(total, 1)
        self.stream.write(f"    {self.label} [{stage.name}] step {done}/{total} ({pct:.0f} %)\n")
        self.stream.flush()

    def stage_done(self, sim, stage, reason):
        pass


class Context:
    """What a check needs: the case file, the engine, a place for its runs."""

    def __init__(self, case_path: Path, engine: str, adapter, out_dir: Path, stream=None, quiet: bool = True,
                 max_stage_steps: int | None = None):
        self.case_path, self.engine, self.adapter = Path(case_path), engine, adapter
        self.out_dir = Path(out_dir)
        self.stream = stream or sys.stderr
        self.quiet = quiet
        # quick mode (external engines only): fixed-duration stages (no 'until') capped at this many steps
        self.max_stage_steps = None if engine == "reference" else max_stage_steps
        self.capped: dict[str, int] = {}

    @property
    def is_reference(self) -> bool:
        return self.engine == "reference"

    def load(self, overrides=()):
        from reference_dem.case import load_case
        case = load_case(self.case_path, list(overrides))
        if not self.max_stage_steps:
            return case
        extra = []
        for st in case.stages:
            n = int(math.ceil(st.duration / case.dt - 1e-9))
            if not st.until and n > self.max_stage_steps:
                extra.append(f"stages.{st.name}.duration={self.max_stage_steps * case.dt!r}")
                self.capped[st.name] = self.max_stage_steps
        return load_case(self.case_path, list(overrides) + extra) if extra else case

    def attempt(self, case, sub: str = "run", force: bool = False, hooks=()) -> Attempt:
        """Guard, adapter check, run; never raises for what an engine does."""
        from reference_dem.case import dump_toml
        from reference_dem.results import load_run
        from reference_dem.timestep import check_time_step
        run_dir = self.out_dir / sub
        t0 = time.perf_counter()
        try:
            self.adapter.check(case)
            check_time_step(case, force)
        except (UnsupportedEffectError, TimeStepError, CaseError) as e:
            return Attempt("refused", str(e), e, wall_s=time.perf_counter() - t0,
                           written=run_dir.exists())
        profile = getattr(self.adapter, "profile", None)
        if profile is not None:
            try:
                profile().which()
            except EngineMissingError as e:
                return Attempt("missing", str(e), e)
        progress = StepProgress(f"{case.name} on {self.engine}", self.stream, quiet=self.quiet)
        progress.hooks.extend(hooks)
        status, msg, err = "complete", "", None
        cap = memory_cap() if self.is_reference else contextlib.nullcontext()
        try:
            with cap:
                self.adapter.run(case, run_dir, force_dt=force, progress=progress,
                                 command=["crossdem", "stability", str(self.case_path)],
                                 case_text=dump_toml(case.raw))
        except (EngineFailedError, ResultError) as e:
            status, msg, err = "failed", str(e), e
        except CrossdemError as e:
            status, msg, err = "failed", str(e), e
        except (MemoryError, Exception) as e:       # an engine crash: recorded, never raised
            status, msg, err = "crashed", f"{type(e).__name__}: {e}", e
            msg += " | " + " / ".join(traceback.format_exception(e)[-3:-1]).replace("\n", " ")[:400]
            _release(e)
        att = Attempt(status, msg, err, run_dir, wall_s=time.perf_counter() - t0, written=run_dir.exists())
        meta_path = run_dir / "meta.json"
        if meta_path.exists():
            try:
                att.meta = json.loads(meta_path.read_text())
            except ValueError:
                att.meta = None
        if status == "complete":
            try:
                att.run = load_run(run_dir)
            except ResultError as e:
                att.status, att.message, att.error = "failed", f"result refused: {e}", e
        return att


def _release(e: BaseException) -> None:
    """Drop the frames of a crashed engine run (they hold its open result files: run_case closes them only
    on EngineFailedError) and let them be finalised here, their ResourceWarnings silenced."""
    import gc
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResourceWarning)
        e.__traceback__ = None                 # the frames go here (reference counting) ...
        gc.collect()                           # ... or here (cycles)


# ----------------------------------------------------------------------------- measurements (common format)
def masses(case) -> tuple[np.ndarray, np.ndarray]:
    m = case.mass()
    return m, 0.5 * m * case.particles.r ** 2


def nonfinite_data(run) -> list[str]:
    """Columns of a run's data where a NaN or an infinity appeared: any inf, or NaN in a column that
    also holds numbers (a column that is NaN throughout is one the engine does not provide, e.g. the
    energy account of an external engine)."""
    bad = []
    frames = ((run.particles, ("x", "y", "vx", "vy", "omega")), (run.contacts, ("fn", "ft", "overlap")),
              (run.series, tuple(c for c in run.series.columns if c.startswith(("e_", "w_", "d_", "wall_")))))
    for frame, cols in frames:
        for c in cols:
            if c not in frame or not len(frame):
                continue
            a = frame[c].to_numpy(dtype=float)
            nan = np.isnan(a)
            if np.isinf(a).any() or (nan.any() and not nan.all()):
                bad.append(c)
    return bad


def kinetic(run) -> np.ndarray:
    s = run.series
    return (s.e_kin_trans.fillna(0.0) + s.e_kin_rot.fillna(0.0)).to_numpy()


def snapshot_energy(run, case) -> tuple[np.ndarray, np.ndarray]:
    """(steps, E) per snapshot: kinetic + 1/2 Kn delta^2 over contacts + m g y, from particles and contacts."""
    p, c = run.particles, run.contacts
    m, inertia = masses(case)
    ids = p.id.to_numpy(dtype=int)
    ke = 0.5 * m[ids] * (p.vx ** 2 + p.vy ** 2) + 0.5 * inertia[ids] * p.omega.fillna(0.0) ** 2
    g = case.param("gravity", "g") if case.has("gravity") else 0.0
    e = ke + m[ids] * g * p.y
    per = e.groupby(p.snapshot).sum()
    kn = case.param("normal_spring", "kn")
    if len(c):
        per = per.add((0.5 * kn * c.overlap ** 2).groupby(c.snapshot).sum(), fill_value=0.0)
    steps = run.snapshots.set_index("snapshot").loc[per.index, "step"].to_numpy()
    return steps, per.to_numpy()


def wall_points(run, case, step: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point, normal) of every wall at a step (from the series; the case's for a run without rows)."""
    s = run.series
    k = int(np.searchsorted(s.step.to_numpy(), step, side="right")) - 1
    out = []
    for w in case.walls:
        if k >= 0 and f"wall_{w.name}_x" in s:
            pt = np.array([s[f"wall_{w.name}_x"].iloc[k], s[f"wall_{w.name}_y"].iloc[k]], dtype=float)
        else:
            pt = np.array(w.point, dtype=float)
        out.append((pt, np.array(w.normal, dtype=float)))
    return out


def box_clearance(run, case) -> dict:
    """Smallest signed distance of a disc centre from a wall, in radii (< 0: the centre is outside), and
    where it happened; with the snapshot step of the last snapshot."""
    worst = (math.inf, None, None, None)
    if not case.walls:
        return {"min_wall_clearance_R": math.inf}
    for snap, grp in run.particles.groupby("snapshot"):
        step = int(run.snapshots.step[run.snapshots.snapshot == snap].iloc[0])
        xy = grp[["x", "y"]].to_numpy(dtype=float)
        r = grp.r.to_numpy(dtype=float)
        for (pt, n), w in zip(wall_points(run, case, step), case.walls):
            d = ((xy - pt) @ n) / r
            d = np.where(np.isfinite(d), d, -np.inf)
            k = int(np.argmin(d))
            if d[k] < worst[0]:
                worst = (float(d[k]), int(grp.id.iloc[k]), w.name, step)
    return {"min_wall_clearance_R": worst[0], "at_disc": worst[1], "at_wall": worst[2], "at_step": worst[3]}


def centre_inside(run) -> dict:
    """Smallest centre distance over the larger radius of each pair (< 1: a centre inside the other disc)."""
    worst = math.inf
    for _, grp in run.particles.groupby("snapshot"):
        if len(grp) < 2:
            continue
        xy = grp[["x", "y"]].to_numpy(dtype=float)
        r = grp.r.to_numpy(dtype=float)
        d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        rm = np.maximum(r[:, None], r[None, :])
        ratio = d / rm
        np.fill_diagonal(ratio, np.inf)
        ratio[np.isnan(ratio)] = -np.inf          # a non-finite position counts as the worst case
        worst = min(worst, float(ratio.min()))
    return {"min_centre_dist_over_Rmax": worst}


def overlaps(run, case) -> dict:
    """Largest and mean contact overlap over the smaller radius of the pair (walls: the disc's radius)."""
    c = run.contacts
    if not len(c):
        return {"max_overlap_R": 0.0}
    r = np.asarray(case.particles.r)
    i, j = c.i.to_numpy(dtype=int), c.j.to_numpy(dtype=int)
    rr = np.where(j >= 0, np.minimum(r[i], r[np.maximum(j, 0)]), r[i])
    rel = c.overlap.to_numpy(dtype=float) / rr
    k = int(np.nanargmax(np.where(np.isfinite(rel), rel, np.inf)))
    return {"max_overlap_R": float(rel[k]), "max_overlap_m": float(c.overlap.iloc[k]),
            "max_overlap_step": int(run.snapshots.step[run.snapshots.snapshot == c.snapshot.iloc[k]].iloc[0])}


def wall_geometry(run, case) -> dict:
    """The overlap an engine reports for each wall contact against the geometric one, R - (x - p).n
    (signed: it keeps growing when the centre is past the wall line); and the deepest geometric
    penetration of any disc into any wall, contact or not."""
    p = run.particles.merge(run.snapshots[["snapshot", "step"]], on="snapshot")
    worst_geo, worst_mis, at = 0.0, 0.0, None
    reported = {(int(s_), int(i), int(j)): ov for s_, i, j, ov in
                zip(run.contacts.snapshot, run.contacts.i, run.contacts.j, run.contacts.overlap) if j < 0}
    for snap, grp in p.groupby("snapshot"):
        step = int(grp.step.iloc[0])
        xy = grp[["x", "y"]].to_numpy(dtype=float)
        r = grp.r.to_numpy(dtype=float)
        ids = grp.id.to_numpy(dtype=int)
        for k, (pt, n) in enumerate(wall_points(run, case, step)):
            geo = r - (xy - pt) @ n
            worst_geo = max(worst_geo, float(np.max(geo / r)))
            for d, g, rr in zip(ids, geo, r):
                if g > 0:
                    rep_ov = reported.get((int(snap), int(d), -k - 1), 0.0)
                    mis = abs(rep_ov - g) / rr
                    if mis > worst_mis:
                        worst_mis, at = mis, {"step": step, "disc": int(d), "wall": case.walls[k].name,
                                              "reported_R": rep_ov / rr, "geometric_R": g / rr}
    return {"max_geometric_overlap_R": worst_geo, "overlap_mismatch_R": worst_mis, "mismatch_at": at}


def stage_steps(run) -> dict:
    """Steps run in each stage, from the series (the last row of a stage is written at its end)."""
    s = run.series
    out, prev = {}, 0
    for name in dict.fromkeys(s.stage.dropna()):
        last = int(s.step[s.stage == name].max())
        out[name] = last - prev
        prev = last
    return out


def ended_by_criteria(run, case) -> tuple[bool, dict]:
    steps = stage_steps(run)
    figs, ok = {}, True
    for st in case.stages:
        limit = int(math.ceil(st.duration / case.dt - 1e-9))
        n = steps.get(st.name)
        figs[f"steps_{st.name}"] = n
        if not st.until:
            continue
        if n is None or n >= limit:
            ok = False
            figs[f"{st.name}_ended_by"] = "duration"
        else:
            figs[f"{st.name}_ended_by"] = "criteria"
    return ok, figs


def balance(run) -> float | None:
    """Largest |energy balance error| over the energy scale, where the engine keeps an account."""
    e = run.series.e_balance_error.to_numpy(dtype=float)
    if not len(e) or not np.isfinite(e).all():
        return None
    rel = (run.meta.get("energy") or {}).get("balance_error_rel")
    scale = abs(run.meta["energy"]["balance_error_J"] / rel) if rel else None
    if not scale or not math.isfinite(scale):
        return None
    return float(np.max(np.abs(e)) / scale)


# ----------------------------------------------------------------------------- verdict helpers
class Judge:
    """Collects criteria for one cell."""

    def __init__(self, ctx: Context, expected: str = "stable"):
        self.ctx, self.expected = ctx, expected
        self.figures: dict = {}
        self.failures: list[str] = []
        self.notes: list[str] = []

    def need(self, ok: bool, what: str):
        if not ok:
            self.failures.append(what)
        return ok

    def verdict(self, outcome: str, passed, summary: str, att: Attempt | None = None) -> Verdict:
        return Verdict(self.ctx.case_path.stem, self.ctx.engine, outcome, passed, summary, self.figures,
                       self.expected, att.wall_s if att else 0.0, str(att.run_dir) if att and att.run_dir else None)

    def not_run(self, att: Attempt) -> Verdict | None:
        """The cell for an attempt that did not produce a complete run (None when it did)."""
        if att.status == "complete":
            return None
        if att.status == "missing":
            return self.verdict("missing", None, att.message, att)
        if att.status == "refused":
            return self.verdict("refused", None, _short(att.message), att)
        self.figures.update({k: v for k, v in parse_failure(att.message).items() if v is not None})
        self.figures["run_dir_status"] = att.disk_status
        what = "crashed" if att.status == "crashed" else "engine stopped"
        return self.verdict("failed", False, f"{what}: {_short(att.message)}", att)

    def finish(self, att: Attempt) -> Verdict:
        """The cell for a complete run: stable if every criterion held."""
        bad = nonfinite_data(att.run)
        if bad:
            self.failures.append("non-finite values in " + ", ".join(bad))
        if self.failures:
            return self.verdict("failed", False, "; ".join(self.failures)
                                + " (written as a 'complete' run: the engine did not detect it)", att)
        return self.verdict("stable", True, "; ".join(self.notes) or "criteria hold", att)


def _short(msg: str, n: int = 300) -> str:
    text = str(msg)
    errors = [ln.strip() for ln in text.splitlines() if "ERROR" in ln]
    if errors:                                     # an engine's own error line first (LIGGGHTS: 'ERROR: ...')
        text = errors[0] + " | " + text
    msg = " ".join(text.split())
    return msg if len(msg) <= n else msg[:n - 3] + "..."


def _g(x) -> str:
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        return f"{x:.3g}"
    return str(x)


# ----------------------------------------------------------------------------- the checks
CHECKS: dict[str, Callable[[Context], Verdict]] = {}
CRITERIA: dict[str, str] = {}


def check(name: str, criterion: str):
    def deco(fn):
        CHECKS[name] = fn
        CRITERIA[name] = criterion
        fn.case_name = name
        return fn
    return deco


def _energy_bounded(j: Judge, e, e0, scale, bound_scale: float, name: str):
    dev = np.abs(e - e0)
    q = max(len(e) // 4, 1)
    first, last = float(dev[:q].max()), float(dev[-q:].max())
    j.figures.update({f"{name}_max_dev_over_scale": float(dev.max() / scale),
                      f"{name}_last_over_first_quarter": last / max(first, 1e-300)})
    j.need(dev.max() <= bound_scale * scale, f"|E - E0| reached {dev.max() / scale:.3g} x the oscillation energy "
           f"(bound {bound_scale:g})")
    j.need(last <= 1.1 * first + 1e-12 * scale, f"energy deviation grows (last quarter {last / max(first, 1e-300):.3g} "
           "x first quarter)")


@check("01a_dt_0p9_crit", "completes; |E - E0| <= 10 x oscillation energy and not growing (last quarter <= 1.1 x "
       "first); the floor contact never opens")
def check_01a(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    _, e = snapshot_energy(run, case)
    m = case.mass()[0]
    e_osc = 0.5 * m * case.particles.vy[0] ** 2
    _energy_bounded(j, e, e[0], e_osc, 10.0, "E")
    floor = run.contacts[run.contacts.j == -1].groupby("snapshot").size()
    open_snaps = int(run.snapshots.snapshot.nunique() - floor.size)
    j.figures["snapshots_without_floor_contact"] = open_snaps
    j.need(open_snaps == 0, f"the floor contact opened at {open_snaps} snapshots")
    j.figures["dt_over_dt_crit"] = case.dt / att.meta["dt_crit"] if att.meta and att.meta.get("dt_crit") else None
    j.notes.append(f"|E-E0| <= {j.figures['E_max_dev_over_scale']:.2f} E_osc, not growing "
                   f"({j.figures['E_last_over_first_quarter']:.2f})")
    return j.finish(att)


def _replay_first_nonfinite(case, max_steps: int) -> dict:
    """Reference only: run the case one step at a time. ``stop_step``: the step during which the engine
    stopped; ``engine_step``: the step its message names; ``first_nonfinite_step``: a step whose state
    (positions, velocities, spins, forces, torques) was non-finite and yet accepted (None: never)."""
    from reference_dem.engine import Simulation
    out = {"first_nonfinite_step": None, "stop_step": None, "engine_step": None, "engine_disc": None,
           "engine_error": None}
    with memory_cap():
        sim = Simulation(case, force_dt=True)
        for _ in range(max_steps):
            before = sim.step
            try:
                sim.advance(1)
            except EngineFailedError as e:
                f = parse_failure(str(e))
                out.update(stop_step=before + 1, engine_step=f["step"], engine_disc=f["disc"], engine_error=str(e))
                break
            except MemoryError as e:
                out.update(stop_step=before + 1, engine_error=f"MemoryError during step {before + 1}: {e}")
                break
            arrays = (sim.pos, sim.vel, sim.omega, sim.force, sim.torque)
            if out["first_nonfinite_step"] is None and not all(np.isfinite(a).all() for a in arrays):
                out["first_nonfinite_step"] = sim.step
    return out


def _replay_verdict(j: Judge, rep: dict) -> None:
    j.figures.update({"replay_stop_step": rep["stop_step"], "replay_engine_step": rep["engine_step"],
                      "replay_nonfinite_accepted_at": rep["first_nonfinite_step"]})
    j.need(rep["first_nonfinite_step"] is None, f"replay: a non-finite state was accepted at step "
           f"{rep['first_nonfinite_step']} (the engine stopped only during step {rep['stop_step']})")
    j.need(rep["stop_step"] is not None and rep["engine_step"] == rep["stop_step"],
           f"replay: the engine stopped during step {rep['stop_step']} but its message names step "
           f"{rep['engine_step']} ({_short(rep['engine_error'] or '', 140)})")


def _forced_blow_up(ctx: Context, case, j: Judge, sub: str = "forced") -> Attempt:
    """Run forced; the blow-up must be detected: engine stops naming step and disc, run dir 'failed',
    load_run refuses it."""
    from reference_dem.results import load_run
    att = ctx.attempt(case, sub=sub, force=True)
    j.figures["forced_wall_s"] = round(att.wall_s, 3)
    if att.status in ("missing", "refused"):
        j.failures.append(f"forced run not run: {att.status}: {_short(att.message)}")
        return att
    if att.status == "complete":
        run = att.run
        bad = nonfinite_data(run)
        _, e = snapshot_energy(run, case)
        figs = {"forced_status": "complete",
                "forced_E_max_over_E0": float(np.nanmax(np.abs(e)) / abs(e[0])) if len(e) and e[0] else None}
        figs.update({f"forced_{k}": v for k, v in box_clearance(run, case).items()})
        j.figures.update(figs)
        what = []
        if bad:
            what.append("non-finite " + ", ".join(bad))
        if figs["forced_min_wall_clearance_R"] < 0:
            what.append(f"disc {figs['forced_at_disc']} outside wall '{figs['forced_at_wall']}' "
                        f"({figs['forced_min_wall_clearance_R']:.3g} R) at step {figs['forced_at_step']}")
        if figs["forced_E_max_over_E0"] and figs["forced_E_max_over_E0"] > 10:
            what.append(f"energy x{figs['forced_E_max_over_E0']:.3g}")
        j.failures.append("forced: the blow-up was not detected: the run finished and was written as 'complete'"
                          + (f" ({'; '.join(what)})" if what else " (and it did not blow up)"))
        return att
    f = parse_failure(att.message)
    j.figures.update({"forced_status": att.disk_status, "forced_step": f["step"], "forced_disc": f["disc"],
                      "forced_error": _short(att.message, 160)})
    j.need(att.status == "failed", f"forced: the engine crashed instead of stopping: {_short(att.message, 200)}")
    j.need(f["step"] is not None, "forced: the failure does not name the step")
    j.need(f["disc"] is not None, "forced: the failure does not name the disc")
    j.need(att.disk_status == "failed", f"forced: run directory status is '{att.disk_status}', not 'failed'")
    try:
        load_run(att.run_dir)
        j.failures.append("forced: load_run read the failed run as data")
        j.figures["load_run_refuses"] = False
    except ResultError:
        j.figures["load_run_refuses"] = True
    except Exception as e:                         # noqa: BLE001  (a broken run dir: still not data)
        j.figures["load_run_refuses"] = f"{type(e).__name__}"
    return att


@check("01b_dt_1p1_crit", "refused by the guard with both numbers; forced: blow-up detected (step and disc), run "
       "dir 'failed', load_run refuses it")
def check_01b(ctx: Context) -> Verdict:
    from reference_dem.timestep import critical_step
    case = ctx.load()
    j = Judge(ctx, expected="refused")
    att = ctx.attempt(case)
    dt_crit = critical_step(case)[0]
    if att.status == "missing" or isinstance(att.error, UnsupportedEffectError):
        return j.not_run(att)
    if att.status != "refused" or not isinstance(att.error, TimeStepError):
        j.failures.append(f"not refused by the guard ({att.status}: {_short(att.message, 120)})")
        refused = False
    else:
        refused = True
        e = att.error
        both = f"{case.dt:.6g}" in att.message and f"{dt_crit:.6g}" in att.message
        j.figures.update({"guard_dt": e.dt, "guard_dt_crit": e.dt_crit, "ratio": e.dt / e.dt_crit})
        j.need(both, "the guard's message lacks one of the two numbers")
        j.need(not att.written, "the guard let something be written")
    fatt = _forced_blow_up(ctx, case, j)
    if ctx.is_reference and fatt.status == "failed" and "non-finite" in (fatt.message or ""):
        _replay_verdict(j, _replay_first_nonfinite(case, int(math.ceil(case.stages[0].duration / case.dt))))
    if j.failures:
        return j.verdict("refused" if refused else "failed", False, "; ".join(j.failures), fatt)
    return j.verdict("refused", True, f"guard: dt {case.dt:.4g} > dt_crit {dt_crit:.4g} s; forced: blow-up "
                     f"detected at step {j.figures.get('forced_step')} (disc {j.figures.get('forced_disc')}), run "
                     "marked failed, load_run refuses it", fatt)


def _eigen_dt(run, case) -> float | None:
    """True critical step 2 / w_max of the contact network at snapshot 0 (normal springs, fixed walls)."""
    c = run.contacts[run.contacts.snapshot == run.snapshots.snapshot.iloc[0]]
    n = case.particles.n
    kn = case.param("normal_spring", "kn")
    K = np.zeros((2 * n, 2 * n))
    for i, jj, nx, ny in zip(c.i.to_numpy(int), c.j.to_numpy(int), c.nx.to_numpy(float), c.ny.to_numpy(float)):
        nn = kn * np.outer([nx, ny], [nx, ny])
        K[2 * i:2 * i + 2, 2 * i:2 * i + 2] += nn
        if jj >= 0:
            K[2 * jj:2 * jj + 2, 2 * jj:2 * jj + 2] += nn
            K[2 * i:2 * i + 2, 2 * jj:2 * jj + 2] -= nn
            K[2 * jj:2 * jj + 2, 2 * i:2 * i + 2] -= nn
    s = 1.0 / np.sqrt(np.repeat(case.mass(), 2))
    w2 = float(np.linalg.eigvalsh(K * s[:, None] * s[None, :]).max())
    return 2.0 / math.sqrt(w2) if w2 > 0 else None


@check("01c_packing_dt_0p9", "completes with E = KE + spring energy (snapshots) <= 1.1 x E0 throughout")
def check_01c(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    _, e = snapshot_energy(att.run, case)
    ratio = float(np.max(e) / e[0])
    j.figures["E_max_over_E0"] = ratio
    dt_true = _eigen_dt(att.run, case)
    if dt_true:
        from reference_dem.timestep import critical_step
        j.figures["dt_true_eigen_s"] = dt_true
        j.figures["dt_over_dt_true"] = case.dt / dt_true
        j.figures["dt_true_over_guard"] = dt_true / critical_step(case)[0]
    j.need(ratio <= 1.1, f"energy grew to {ratio:.3g} x E0 at a dt the guard accepted (the packing's true "
           f"critical step is {j.figures.get('dt_true_over_guard', float('nan')):.2f} x the guard's estimate)")
    j.notes.append(f"true critical step {j.figures.get('dt_true_over_guard', float('nan')):.2f} x the guard's")
    j.notes.append(f"E_max/E0 = {ratio:.3g}")
    return j.finish(att)


@check("01d_bounce_dt_0p9", "either completes with E = KE + spring + m g y never above 1.1 x E0, or the energy "
       "runaway is detected (step and disc named, run marked failed): the guard's stability limit does not bound "
       "the energy of undamped repeated impacts (measured: 0.3 x the limit already doubles it)")
def check_01d(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    if att.status == "failed" and "energy runaway" in (att.message or ""):
        j = Judge(ctx, expected="failed")      # detected and reported: the expected outcome for this finding
        f = parse_failure(att.message)
        j.figures.update({"runaway_step": f["step"], "runaway_disc": f["disc"], "run_status": att.disk_status})
        j.need(f["step"] is not None and f["disc"] is not None, "the runaway message names no step or disc")
        j.need(att.disk_status == "failed", f"run directory status is '{att.disk_status}', not 'failed'")
        if j.failures:
            return j.verdict("failed", False, "; ".join(j.failures), att)
        return j.verdict("failed", True, f"energy runaway detected at step {f['step']} (disc {f['disc']}), run "
                         "marked failed: the guard bounds the step, not the energy of undamped impacts", att)
    v = j.not_run(att)
    if v:
        return v
    _, e = snapshot_energy(att.run, case)
    ratio = float(np.max(e) / e[0])
    j.figures.update({"E_max_over_E0": ratio, "E_end_over_E0": float(e[-1] / e[0])})
    j.figures.update(box_clearance(att.run, case))
    j.need(ratio <= 1.1, f"the bouncing disc gained energy: E_max = {ratio:.3g} x E0 at a dt the guard accepted")
    j.notes.append(f"E_max/E0 = {ratio:.3g}")
    return j.finish(att)


def _common_packing(j: Judge, att: Attempt, case, max_overlap: float | None = None, ke_end: float | None = None,
                    balance_bound: float | None = None, stages: bool = False, inside: bool = True,
                    centres: bool = True):
    run = att.run
    if stages:
        ok, figs = ended_by_criteria(run, case)
        j.figures.update(figs)
        j.need(ok, "a stage ended by its duration, not by its criteria")
    if inside:
        bc = box_clearance(run, case)
        j.figures["min_wall_clearance_R"] = bc["min_wall_clearance_R"]
        j.need(bc["min_wall_clearance_R"] > 0, f"disc {bc.get('at_disc')} outside wall '{bc.get('at_wall')}' at step "
               f"{bc.get('at_step')}")
    if centres:
        ci = centre_inside(run)
        j.figures.update(ci)
        j.need(ci["min_centre_dist_over_Rmax"] > 1.0, "a disc centre inside another disc "
               f"(distance {ci['min_centre_dist_over_Rmax']:.3g} x R_max)")
    ov = overlaps(run, case)
    j.figures["max_overlap_R"] = ov["max_overlap_R"]
    if max_overlap is not None:
        j.need(ov["max_overlap_R"] < max_overlap, f"overlap {ov['max_overlap_R']:.3g} R >= {max_overlap:g} R")
    if ke_end is not None:
        ke = float(kinetic(run)[-1])
        j.figures["KE_end_J"] = ke
        j.need(ke < ke_end, f"kinetic energy at the end {ke:.3g} J >= {ke_end:g} J")
    b = balance(run)
    j.figures["energy_balance_error_rel"] = b
    if balance_bound is not None and b is not None:
        j.need(b < balance_bound, f"energy balance error {b:.3g} >= {balance_bound:g}")


@check("02_kn1e8_small_discs", "completes; discs in the box; no centre inside another disc; max overlap < 1 % R; "
       "KE at the end < 1e-6 J")
def check_02(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    _common_packing(j, att, case, max_overlap=0.01, ke_end=1e-6)
    j.notes.append(f"max overlap {j.figures['max_overlap_R']:.2g} R, KE end {j.figures['KE_end_J']:.2g} J")
    return j.finish(att)


@check("03_beta0_friction_1e6", "completes 1e6 steps; at every contact-free series row (E = KE) E <= E0 (1 + 1e-3) "
       "and never more than 1 % above its running minimum")
def check_03(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    free = (run.series.n_contacts == 0).to_numpy()         # no contact: the energy is all kinetic
    e = kinetic(run)[free]
    e0 = float(kinetic(run)[0])
    planned = sum(int(math.ceil(st.duration / case.dt - 1e-9)) for st in case.stages)
    low = np.minimum.accumulate(e)
    rise = float(np.max((e - low) / low))
    j.figures.update({"steps": int(run.series.step.iloc[-1]), "contact_free_rows": int(free.sum()),
                      "E_max_over_E0": float(e.max() / e0), "E_end_over_E0": float(e[-1] / e0),
                      "max_relative_rise": rise, "energy_balance_error_rel": balance(run)})
    j.need(free[0] and free.sum() >= 10, "too few contact-free series rows to judge")
    j.need(int(run.series.step.iloc[-1]) >= planned, f"fewer than {planned} steps")
    j.need(e.max() <= e0 * (1 + 1e-3), f"energy above E0: {e.max() / e0:.6g} x E0")
    j.need(rise <= 1e-2, f"energy rose {rise:.3g} x above its running minimum")
    j.notes.append(f"E_max/E0 = {e.max() / e0:.6f}, largest rise {rise:.2g} x the running minimum, E_end/E0 = "
                   f"{e[-1] / e0:.3g}")
    return j.finish(att)


@check("04_polydisperse_1to10", "settles: translational KE at the end < 1e-7 J; discs in the box; no centre inside "
       "another disc; max overlap < 50 % of the smaller radius")
def check_04(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    _common_packing(j, att, case, max_overlap=0.5)
    s = att.run.series
    j.figures.update(stage_steps(att.run))
    j.figures["KE_trans_end_J"] = float(s.e_kin_trans.iloc[-1])
    j.figures["KE_rot_end_J"] = float(s.e_kin_rot.iloc[-1])
    j.need(j.figures["KE_trans_end_J"] < 1e-7, f"not settled: translational KE {j.figures['KE_trans_end_J']:.3g} J "
           "at the end")
    j.notes.append(f"max overlap {j.figures['max_overlap_R']:.2g} R_small, settled after "
                   f"{j.figures.get('deposition')} steps (KE rot left {j.figures['KE_rot_end_J']:.2g} J)")
    return j.finish(att)


@check("05a_wall_impact_4x", "turns back (vx < 0) and ends inside the box; contact overlap = geometric; max overlap "
       "<= v sqrt(m/Kn) (x 1.02); rebound speed < impact speed")
def check_05a(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    m = case.mass()[0]
    kn = case.param("normal_spring", "kn")
    v0 = float(case.particles.vx[0])
    r = float(case.particles.r[0])
    bound = v0 * math.sqrt(m / kn)
    beta = case.param("dashpots", "beta") if case.has("dashpots") else 0.0
    w = math.sqrt(kn / m)
    z = 0.5 * beta * w
    damped = bound * math.exp(-z / math.sqrt(1 - z * z) * math.atan(math.sqrt(1 - z * z) / z)) if z > 0 else bound
    ov = overlaps(run, case)
    p = run.particles[run.particles.id == 0].sort_values("snapshot")
    last = p.iloc[-1]
    right = case.walls[[w_.name for w_ in case.walls].index("right")]
    clearance = (right.point[0] - float(last.x)) / r
    geo = wall_geometry(run, case)
    j.figures.update({"v_impact": v0, "v_rebound": float(-last.vx), "max_overlap_R": ov["max_overlap_R"],
                      "max_overlap_m": ov.get("max_overlap_m"), "bound_undamped_m": bound,
                      "linear_damped_max_m": damped, "end_clearance_from_right_wall_R": clearance,
                      "max_geometric_overlap_R": geo["max_geometric_overlap_R"],
                      "overlap_mismatch_R": geo["overlap_mismatch_R"]})
    if geo["mismatch_at"]:
        a = geo["mismatch_at"]
        j.figures["mismatch_at"] = (f"step {a['step']}: reported {a['reported_R']:.3f} R, geometric "
                                    f"{a['geometric_R']:.3f} R")
    j.need(geo["overlap_mismatch_R"] <= 1e-6, "the wall contact's overlap is not the geometric one (" +
           str(j.figures.get("mismatch_at")) + "): the repulsion weakens once the centre is past the wall line")
    j.need(float(last.vx) < 0, f"the disc did not turn back (vx at the end {float(last.vx):.3g} m/s): tunnelling")
    j.need(clearance > 1.0, f"the disc does not end inside the box (centre {clearance:.3g} R from the right wall)")
    j.need(ov.get("max_overlap_m", 0.0) <= 1.02 * bound, f"overlap {ov.get('max_overlap_m', 0):.4g} m above the "
           f"bound {bound:.4g} m")
    j.need(abs(float(last.vx)) < abs(v0), "rebound faster than the impact")
    j.notes.append(f"max overlap {ov['max_overlap_R']:.3f} R (linear damped {damped / r:.3f} R, bound "
                   f"{bound / r:.2f} R), rebound {-float(last.vx):.3g} m/s")
    return j.finish(att)


@check("05c_wall_impact_6x", "as 05a at 6 x v_half: turns back and ends inside the box; contact overlap = geometric; "
       "max overlap <= v sqrt(m/Kn) (x 1.02); rebound speed < impact speed")
def check_05c(ctx: Context) -> Verdict:
    return check_05a(ctx)


@check("05b_disc_impact_4x", "no pass-through (sides kept, apart at the end); max overlap <= v sqrt(m_e/Kn) "
       "(x 1.02); momentum conserved to 1e-9; discs separate")
def check_05b(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    m = case.mass()
    kn = case.param("normal_spring", "kn")
    me = m[0] * m[1] / (m[0] + m[1])
    v0 = float(case.particles.vx[0])
    bound = v0 * math.sqrt(me / kn)
    p = run.particles
    a = p[p.id == 0].sort_values("snapshot")
    b = p[p.id == 1].sort_values("snapshot")
    sep = b.x.to_numpy() - a.x.to_numpy()
    mom = m[0] * a.vx.to_numpy() + m[1] * b.vx.to_numpy()
    ov = overlaps(run, case)
    gap_end = float(sep[-1] - case.particles.r[0] - case.particles.r[1])
    drift = float(np.max(np.abs(mom - mom[0])) / abs(mom[0]))
    j.figures.update({"max_overlap_m": ov.get("max_overlap_m", 0.0), "max_overlap_R_small": ov["max_overlap_R"],
                      "bound_m": bound, "min_centre_separation_m": float(sep.min()), "end_gap_m": gap_end,
                      "momentum_drift_rel": drift})
    j.need(bool(np.all(sep > 0)), "the small disc passed through the large one (centres crossed)")
    j.need(gap_end > 0 and float(b.vx.iloc[-1] - a.vx.iloc[-1]) > 0,
           "the discs are not apart and separating at the end")
    j.need(ov.get("max_overlap_m", 0.0) <= 1.02 * bound, f"overlap {ov.get('max_overlap_m', 0):.4g} m above "
           f"{bound:.4g} m")
    j.need(drift <= 1e-9, f"momentum drifted by {drift:.3g} (relative)")
    j.notes.append(f"max overlap {ov['max_overlap_R']:.3f} R_small (bound 2.00), momentum drift {drift:.1e}")
    return j.finish(att)


@check("06_dense_high_pressure", "servo within 1 % and at rest by criteria; mean disc-disc overlap 3-20 % of the "
       "smaller radius, max < 30 %; discs in the box; no centre inside another disc; balance error < 1e-2")
def check_06(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    _common_packing(j, att, case, max_overlap=0.3, stages=True, balance_bound=1e-2)
    c = run.contacts[(run.contacts.snapshot == run.snapshots.snapshot.iloc[-1]) & (run.contacts.j >= 0)]
    r = np.asarray(case.particles.r)
    rel = c.overlap.to_numpy(float) / np.minimum(r[c.i.to_numpy(int)], r[c.j.to_numpy(int)])
    mean = float(rel.mean()) if len(rel) else 0.0
    j.figures.update({"mean_overlap_R_end": mean, "n_contacts_end": int(len(rel))})
    s = run.series.iloc[-1]
    for w in case.walls:
        f = s[f"wall_{w.name}_fx"] * w.normal[0] + s[f"wall_{w.name}_fy"] * w.normal[1]
        j.figures[f"F_{w.name}_N"] = float(abs(f))
    j.need(0.03 <= mean <= 0.20, f"mean overlap {mean:.3g} R outside 3-20 %")
    j.notes.append(f"mean overlap {100 * mean:.1f} % R, max {100 * j.figures['max_overlap_R']:.1f} %, "
                   f"{len(rel)} contacts")
    return j.finish(att)


def _check_07(ctx: Context, exact_zero_ft: bool) -> Verdict:
    case = ctx.load()
    coh = case.param("coulomb", "cohesion") > 0
    j = Judge(ctx, expected="stable" if ctx.is_reference or not coh else "refused")
    att = ctx.attempt(case)
    if att.status == "refused" and coh and not ctx.is_reference:
        ok = isinstance(att.error, UnsupportedEffectError) and "cohesion" in att.message and not att.written
        return j.verdict("refused", ok, _short(att.message), att)
    v = j.not_run(att)
    if v:
        return v
    if coh and not ctx.is_reference:
        j.failures.append("an engine without cohesion ran a case with C > 0")
    run = att.run
    _common_packing(j, att, case, stages=True, balance_bound=1e-2)
    c = run.contacts
    tanphi = math.tan(math.radians(case.param("coulomb", "phi_deg")))
    cap = tanphi * c.fn.clip(lower=0.0) + case.param("coulomb", "cohesion")
    j.figures["max_abs_ft_N"] = float(c.ft.abs().max()) if len(c) else 0.0
    if len(c) and (cap > 0).any():
        j.figures["max_ft_over_cap"] = float((c.ft.abs()[cap > 0] / cap[cap > 0]).max())
    if exact_zero_ft:
        j.need(j.figures["max_abs_ft_N"] <= 1e-12, f"tangential force {j.figures['max_abs_ft_N']:.3g} N at phi = 0")
    ds = run.series.d_slip.to_numpy(float)
    if np.isfinite(ds).all() and len(ds):
        j.figures["d_slip_min_J"] = float(ds.min())
        j.need(ds.min() >= -1e-12, f"negative slip dissipation {ds.min():.3g} J")
    j.notes.append(f"at rest after {j.figures.get('steps_deposition')} steps, max |ft| "
                   f"{j.figures['max_abs_ft_N']:.2g} N")
    return j.finish(att)


@check("07a_phi0", "comes to rest by its criterion; discs in the box; |ft| <= 1e-12 N; balance error < 1e-2; "
       "slip dissipation >= 0")
def check_07a(ctx):
    return _check_07(ctx, exact_zero_ft=True)


@check("07b_phi89", "comes to rest by its criterion; discs in the box; balance error < 1e-2; slip dissipation >= 0")
def check_07b(ctx):
    return _check_07(ctx, exact_zero_ft=False)


@check("07c_cohesion", "engines without cohesion refuse it; the reference comes to rest by its criterion, discs in "
       "the box, balance error < 1e-2, slip dissipation >= 0")
def check_07c(ctx):
    return _check_07(ctx, exact_zero_ft=False)


def _check_bad_input(ctx: Context, words: tuple[str, ...]) -> Verdict:
    j = Judge(ctx, expected="refused")
    try:
        ctx.load()
    except CaseError as e:
        msg = str(e)
        ok = all(w in msg for w in words) and not ctx.out_dir.exists()
        j.figures.update({"key": e.key, "value": _short(str(e.value), 80)})
        return j.verdict("refused", ok, _short(msg))
    return j.verdict("failed", False, "the case loaded: an overlap beyond the tolerance was accepted")


@check("08a_overlap_beyond_tolerance", "refused as bad input (CaseError naming the discs and the overlap), "
       "nothing written")
def check_08a(ctx):
    return _check_bad_input(ctx, ("particles[0]", "overlap", "overlap_tolerance", "'with': 1"))


@check("08b_wall_overlap_beyond_tolerance", "refused as bad input (CaseError naming the disc, the wall and the "
       "overlap), nothing written")
def check_08b(ctx):
    return _check_bad_input(ctx, ("particles[0]", "overlap", "'bottom'", "overlap_tolerance"))


@check("08c_overlap_within_tolerance", "loads and completes; max KE <= 1.01 x the initial spring energy; discs in "
       "the box")
def check_08c(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    c0 = run.contacts[run.contacts.snapshot == run.snapshots.snapshot.iloc[0]]
    es0 = float(0.5 * case.param("normal_spring", "kn") * (c0.overlap ** 2).sum())
    ke = kinetic(run)
    j.figures.update({"E_spring0_J": es0, "KE_max_J": float(ke.max()), "KE_max_over_E_spring0": float(ke.max() / es0)})
    bc = box_clearance(run, case)
    j.figures["min_wall_clearance_R"] = bc["min_wall_clearance_R"]
    j.need(ke.max() <= 1.01 * es0, f"explosive release: KE reached {ke.max() / es0:.4g} x the stored spring energy")
    j.need(bc["min_wall_clearance_R"] > 0, f"disc {bc['at_disc']} left the box")
    j.notes.append(f"KE_max = {ke.max() / es0:.4f} x E_spring0 = {es0:.4g} J")
    return j.finish(att)


@check("09_rest_under_gravity", "after the deposition KE < 1e-9 J and decays; no disc moves more than 1e-4 R_min "
       "during the 2e5 rest steps; balance error < 1e-2")
def check_09(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    ok, figs = ended_by_criteria(run, case)
    j.figures.update(figs)
    j.need(figs.get("deposition_ended_by") == "criteria", "the deposition did not reach its kinetic-energy criterion")
    s = run.series
    after = (s.stage != "deposition").to_numpy() & s.stage.notna().to_numpy()
    ke = kinetic(run)
    start_k = int(np.nonzero(after)[0][0]) - 1      # the last row of the deposition
    ke_rest = ke[start_k:]
    j.figures.update({"KE_deposition_end_J": float(ke_rest[0]), "KE_after_max_J": float(ke_rest.max()),
                      "KE_end_J": float(ke_rest[-1])})
    j.need(ke_rest.max() < 1e-9, f"kinetic energy rose to {ke_rest.max():.3g} J at rest")
    j.need(ke_rest[-1] <= ke_rest[0], "kinetic energy did not decay after the deposition")
    snaps = run.snapshots
    a = snaps[snaps.label == "end of settle"].snapshot
    b = snaps[snaps.label == "end of rest"].snapshot
    if len(a) and len(b):
        pa = run.particles[run.particles.snapshot == a.iloc[0]].set_index("id")
        pb = run.particles[run.particles.snapshot == b.iloc[0]].set_index("id")
        disp = np.hypot(pb.x - pa.x, pb.y - pa.y)
        rmin = float(np.min(case.particles.r))
        j.figures["max_drift_over_Rmin"] = float(disp.max() / rmin)
        j.need(disp.max() <= 1e-4 * rmin, f"drift: disc {int(disp.idxmax())} moved {disp.max():.3g} m "
               f"({disp.max() / rmin:.3g} R_min) at rest")
    else:
        j.failures.append("no snapshots at the ends of the stages")
    b_ = balance(run)
    j.figures["energy_balance_error_rel"] = b_
    if b_ is not None:
        j.need(b_ < 1e-2, f"energy balance error {b_:.3g}")
    j.notes.append(f"KE at rest <= {j.figures['KE_after_max_J']:.2g} J, drift "
                   f"{j.figures.get('max_drift_over_Rmin', 0):.2g} R_min")
    return j.finish(att)


def _check_servo(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx)
    att = ctx.attempt(case)
    v = j.not_run(att)
    if v:
        return v
    run = att.run
    _common_packing(j, att, case, stages=True, balance_bound=1e-2)
    s = run.series
    t = s.t.to_numpy(float)
    worst = 0.0
    for w in case.walls:
        vmax = max(st.walls[w.name].v_max for st in case.stages)
        x, y = s[f"wall_{w.name}_x"].to_numpy(float), s[f"wall_{w.name}_y"].to_numpy(float)
        dt = np.diff(t)
        sp = np.hypot(np.diff(x), np.diff(y))[dt > 0] / dt[dt > 0]
        worst = max(worst, float(sp.max() / vmax) if len(sp) else 0.0)
    j.figures["max_wall_speed_over_vmax"] = worst
    j.need(worst <= 1 + 1e-9, f"a wall moved at {worst:.6g} x v_max")
    last = s.iloc[-1]
    st = case.stages[-1]
    errs = []
    for w in case.walls:
        m = st.walls[w.name]
        if m.kind == "servo":
            f = abs(last[f"wall_{w.name}_fx"] * w.normal[0] + last[f"wall_{w.name}_fy"] * w.normal[1])
            errs.append(abs(f - m.target_force) / m.target_force)
    j.figures["final_servo_error"] = max(errs) if errs else None
    j.notes.append(", ".join(f"{k[6:]} {v} steps" for k, v in j.figures.items() if k.startswith("steps_"))
                   + f"; wall speed <= {worst:.3f} v_max")
    return j.finish(att)


@check("10a_servo_large_error", "converges within 1 % and at rest by criteria; wall speed <= v_max; discs in the "
       "box; no centre inside another disc")
def check_10a(ctx):
    return _check_servo(ctx)


@check("10b_servo_target_drop", "both stages converge by criteria; wall speed <= v_max; discs in the box; no centre "
       "inside another disc")
def check_10b(ctx):
    return _check_servo(ctx)


POISONS = (
    ("pos", 1, np.nan), ("vel", 2, np.inf), ("force", 0, np.nan), ("omega", 1, np.nan),
)


def _poison_run(case, what: str, disc: int, value: float, at: int = 50, then: int = 200) -> dict:
    """Reference only: run `at` steps, put `value` into sim.<what>[disc], run on; what the engine says."""
    from reference_dem.engine import Simulation
    sim = Simulation(case)
    sim.advance(at)
    arr = getattr(sim, what)
    if arr.ndim == 2:
        arr[disc, 0] = value
    else:
        arr[disc] = value
    try:
        sim.advance(then)
    except EngineFailedError as e:
        f = parse_failure(str(e))
        return {"caught": True, "step": f["step"], "disc": f["disc"], "ok": f["step"] == at + 1 and f["disc"] == disc}
    return {"caught": False, "step": None, "disc": None, "ok": False,
            "state_finite": bool(all(np.isfinite(a).all() for a in (sim.pos, sim.vel, sim.omega, sim.theta)))}


def _poison_through_run_case(ctx: Context, case) -> dict:
    """Reference only: a NaN spin put into the state through the progress hook of a normal run_case; does
    the run end 'failed', or is the NaN written as a complete result?"""
    def hook(sim, done=[False]):           # noqa: B006  (once, when the discs have drifted apart)
        if not done[0] and sim.step >= 50:
            sim.omega[1] = np.nan
            done[0] = True
    att = ctx.attempt(case, sub="poisoned_omega", hooks=[hook])
    out = {"status": att.disk_status or att.status}
    if att.status == "complete":
        out["nonfinite_written"] = nonfinite_data(att.run)
    return out


@check("11_nan_detection", "stopped no later than the first non-finite step, that step and a disc named; run marked "
       "failed; load_run refuses it; (reference) no non-finite state accepted in a step-by-step replay; injected "
       "NaN/inf caught at the next step naming the disc; a NaN spin injected into run_case ends it 'failed'")
def check_11(ctx: Context) -> Verdict:
    case = ctx.load()
    j = Judge(ctx, expected="failed")
    att = _forced_blow_up(ctx, case, j, sub="run")
    if att.status == "missing" or isinstance(att.error, UnsupportedEffectError):
        j.failures.clear()
        return j.not_run(att)
    if ctx.is_reference and j.figures.get("forced_step") is not None:
        _replay_verdict(j, _replay_first_nonfinite(case, int(math.ceil(case.stages[0].duration / case.dt))))
    if ctx.is_reference:
        calm = ctx.load(["time.dt=1e-4", "time.force=false", "stages.blow_up.duration=0.05"])
        for what, disc, value in POISONS:
            r = _poison_run(calm, what, disc, value)
            j.figures[f"poison_{what}[{disc}]={value}"] = ("caught at step %s, disc %s" % (r["step"], r["disc"])
                                                          if r["caught"] else "NOT caught")
            j.need(r["ok"], f"{value} put into sim.{what}[{disc}] after step 50: "
                   + (f"caught at step {r['step']} naming disc {r['disc']}" if r["caught"] else
                      "never caught (" + ("state finite again" if r.get("state_finite") else
                                          "the non-finite value stays in the state") + ")"))
        pr = _poison_through_run_case(ctx, calm)
        j.figures["poisoned_omega_run_status"] = pr["status"]
        if pr.get("nonfinite_written"):
            j.failures.append("a NaN spin put into a run through its progress hook was written as a 'complete' run "
                              f"(non-finite: {', '.join(pr['nonfinite_written'])})")
    if j.failures:
        return j.verdict("failed", False, "; ".join(j.failures), att)
    return j.verdict("failed", True, f"blow-up detected at step {j.figures.get('forced_step')} (disc "
                     f"{j.figures.get('forced_disc')}), run marked failed, load_run refuses it", att)


# ----------------------------------------------------------------------------- the suite
def suite_cases(pattern: str | None = None) -> list[Path]:
    files = sorted(SUITE_DIR.glob("*.toml"))
    if pattern:
        keys = [p.strip() for p in pattern.split(",") if p.strip()]
        files = [f for f in files if any(k in f.stem for k in keys)]
    return files


def run_suite(out: Path, engines: list[str] | None = None, cases: list[Path] | None = None, stream=None,
              quiet: bool = False, jobs: int = 1, max_stage_steps: int | None = None) -> list[Verdict]:
    """Every case on every engine; writes the table; returns the verdicts (case-major order).

    The reference's cells run first, one after the other, in this process (under a memory cap);
    the external engines' cells then run on ``jobs`` threads (each waits on its engine's process).
    ``max_stage_steps`` (quick mode) caps the fixed-duration stages of the external engines' runs."""
    import threading
    from concurrent.futures import ThreadPoolExecutor
    from adapters import ENGINES
    stream = stream or sys.stderr
    engines = list(engines or ENGINES)
    cases = cases if cases is not None else suite_cases()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cells = [(path, eng) for path in cases for eng in engines]
    total = len(cells)
    t_all = time.perf_counter()
    lock = threading.Lock()
    done: dict[tuple[str, str], Verdict] = {}

    def one(path, eng):
        if not quiet:
            with lock:
                stream.write(f"[{len(done)}/{total} done] {path.stem} on {eng} ...\n")
                stream.flush()
        t0 = time.perf_counter()
        v = run_one(path, eng, out / "runs" / path.stem / eng, stream=stream, quiet=quiet,
                    max_stage_steps=max_stage_steps)
        v.wall_s = time.perf_counter() - t0
        with lock:
            done[(path.stem, eng)] = v
            if not quiet:
                stream.write(f"[{len(done)}/{total}] {path.stem} on {eng}: {v.outcome} ({v.mark()}) in "
                             f"{v.wall_s:.1f} s (total {time.perf_counter() - t_all:.0f} s): "
                             f"{_short(v.summary, 160)}\n")
                stream.flush()

    for path, eng in cells:
        if eng == "reference":
            one(path, eng)
    rest = [(p_, e_) for p_, e_ in cells if e_ != "reference"]
    if jobs > 1 and len(rest) > 1:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            for f in [pool.submit(one, p_, e_) for p_, e_ in rest]:
                f.result()
    else:
        for p_, e_ in rest:
            one(p_, e_)
    verdicts = [done[(p_.stem, e_)] for p_, e_ in cells]
    write_table(out, verdicts, engines)
    return verdicts


def run_one(path: Path, engine: str, out_dir: Path, stream=None, quiet: bool = True,
            max_stage_steps: int | None = None) -> Verdict:
    """One case on one engine; a check that breaks is an 'error' cell, never an exception."""
    from adapters import ENGINES
    path = Path(path)
    name = _case_name(path)
    fn = CHECKS.get(name)
    if fn is None:
        return Verdict(path.stem, engine, "error", False, f"no check named '{name}' in crossdem/stability.py")
    ctx = Context(path, engine, ENGINES[engine](), out_dir, stream=stream, quiet=quiet,
                  max_stage_steps=max_stage_steps)
    try:
        v = fn(ctx)
    except Exception as e:                                   # noqa: BLE001  (a broken check is a finding)
        tb = traceback.format_exception(e)
        return Verdict(path.stem, engine, "error", False, f"the check broke: {type(e).__name__}: {e} | "
                       + _short(" ".join(tb[-3:]), 300))
    if ctx.capped:
        v.figures["quick_capped_steps"] = dict(ctx.capped)
        v.summary += " [quick: " + ", ".join(f"{k} capped at {n} steps" for k, n in ctx.capped.items()) + "]"
    return v


def _case_name(path: Path) -> str:
    import tomllib
    try:
        return tomllib.loads(Path(path).read_text())["case"]["name"]
    except (OSError, KeyError, ValueError):
        return Path(path).stem


def description(path: Path) -> str:
    import tomllib
    try:
        return tomllib.loads(Path(path).read_text())["case"].get("description", "")
    except (OSError, KeyError, ValueError):
        return ""


# ----------------------------------------------------------------------------- the table
FIGURE_ORDER = ("forced_step", "forced_disc", "step", "disc", "E_max_over_E0", "dt_true_over_guard",
                "max_overlap_R", "KE_max_over_E_spring0", "mean_overlap_R_end", "max_wall_speed_over_vmax",
                "max_drift_over_Rmin", "energy_balance_error_rel")


def _cell_text(v: Verdict) -> str:
    return f"{v.outcome} ({v.mark()})"


def write_table(out: Path, verdicts: list[Verdict], engines: list[str]) -> None:
    import csv
    out = Path(out)
    with open(out / "stability.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["case", "engine", "outcome", "passed", "expected", "summary", "figures", "wall_s", "run_dir"])
        for v in verdicts:
            w.writerow([v.case, v.engine, v.outcome, "" if v.passed is None else v.passed, v.expected, v.summary,
                        json.dumps(v.figures, default=_jsonable), f"{v.wall_s:.3f}", v.run_dir or ""])
    (out / "stability.json").write_text(json.dumps([asdict(v) for v in verdicts], indent=1, default=_jsonable))
    cases = list(dict.fromkeys(v.case for v in verdicts))
    by = {(v.case, v.engine): v for v in verdicts}
    L = ["# Hard cases: numerical stability", "",
         "Cell: outcome (criterion). stable: ran and the criterion holds; refused: refused before running (reason "
         "below); failed: stopped, crashed, or finished without meeting the criterion; missing: engine not "
         "installed. (n/a): the engine did not run the case. Expected outcome per case in the second column.", "",
         "| case | expected | " + " | ".join(engines) + " |", "|---|---|" + "---|" * len(engines)]
    for c in cases:
        exp = " / ".join(dict.fromkeys(by[(c, e)].expected + (" (reference)" if e == "reference" and len(
            {by[(c, x)].expected for x in engines if (c, x) in by}) > 1 else "") for e in engines if (c, e) in by))
        L.append(f"| {c} | {exp} | " + " | ".join(_cell_text(by[(c, e)]) if (c, e) in by else "" for e in engines)
                 + " |")
    L += ["", "## Details", ""]
    for c in cases:
        path = SUITE_DIR / f"{c}.toml"
        L += [f"### {c}", "", f"Criterion: {CRITERIA.get(_case_name(path), '?')}", "",
              f"Case: {description(path)}", "", "| engine | outcome | summary | figures | time (s) |",
              "|---|---|---|---|---|"]
        for e in engines:
            v = by.get((c, e))
            if v is None:
                continue
            figs = "; ".join(f"{k} = {_g(x)}" for k, x in _ordered(v.figures))
            L.append(f"| {e} | {_cell_text(v)} | {_md(v.summary)} | {_md(figs)} | {v.wall_s:.2f} |")
        L.append("")
    (out / "stability.md").write_text("\n".join(L) + "\n")
    try:
        _figure(out / "stability.png", cases, engines, by)
    except Exception as e:                                   # noqa: BLE001  (the figure is optional)
        (out / "stability_png_error.txt").write_text(f"{type(e).__name__}: {e}\n")


def _ordered(figs: dict):
    keys = [k for k in FIGURE_ORDER if k in figs] + [k for k in figs if k not in FIGURE_ORDER]
    return [(k, figs[k]) for k in keys]


def _md(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


COLOURS = {("stable", True): "#7fc97f", ("refused", True): "#beaed4", ("failed", True): "#beaed4",
           ("refused", None): "#dddddd", ("missing", None): "#ffffff", ("failed", False): "#f0027f",
           ("refused", False): "#fdc086", ("stable", False): "#fdc086", ("error", False): "#000000"}


def _figure(path: Path, cases, engines, by) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(2.2 + 2.0 * len(engines), 0.9 + 0.38 * len(cases)))
    for r, c in enumerate(cases):
        for k, e in enumerate(engines):
            v = by.get((c, e))
            if v is None:
                continue
            col = COLOURS.get((v.outcome, v.passed), "#ffff99")
            ax.add_patch(plt.Rectangle((k, len(cases) - 1 - r), 1, 1, color=col, ec="white"))
            ax.text(k + 0.5, len(cases) - 0.5 - r, _cell_text(v), ha="center", va="center", fontsize=7,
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
    fig.savefig(path, dpi=130)
    plt.close(fig)


def exit_status(verdicts: list[Verdict]) -> int:
    """1 if the reference failed any criterion (or a check broke), else 0; external findings do not count."""
    for v in verdicts:
        if v.engine == "reference" and v.passed is False:
            return 1
        if v.outcome == "error":
            return 1
    return 0
