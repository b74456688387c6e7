"""The stage protocol, once: what a stage is, when things happen in it, and the loop that runs it.

A case runs its stages in order. A stage (``Stage``) has a ``duration`` (its limit), optional
stop criteria ``until`` (all must hold; ``STAGE_CRITERIA``) checked every ``check_every`` steps
of the stage, ``on_timeout`` (criteria not met at the duration: ``warn``, recorded as
``criteria_met = false`` in ``meta.stages``, or ``fail`` the run naming the stage), ``save_state``
and the wall motions in force (``WallMotion``: fixed, velocity, servo, or rotate for a segment; persisting
into later stages; ``rotating_walls(case)`` names the walls that rotate in some stage). The case's
``[output]`` adds a series row every ``series_every`` steps and a snapshot every
``snapshot_every`` steps (both counted from step 0 of the run), or instead a snapshot at each of
``snapshot_times`` (s from the start of the run, each at its nearest step).

- ``StagePlan`` (``plan_stages(case)``) is the schedule of a stage in steps: its length, its check
  points, series rows and snapshots, the reasons it ends with. The reference and pymunk loops use it
  through ``run_stage``; the YADE script and the LIGGGHTS deck are generated from it.
- ``run_stage(engine, stage, writer, progress)`` is the one stage loop of the in-process engines.
  An engine (``StageEngine``) supplies only: ``begin_stage``, ``advance(n)``, ``criteria_met``,
  ``checks_to_skip``, ``record_series``, ``write_snapshot``, ``state`` and ``step`` / ``t``.
- ``STAGE_OPTIONS`` names every stage option; an adapter declares the ones it cannot honour
  (``unsupported_stage_options``) and ``check_stage_options`` refuses a case that uses any of them,
  naming every reason at once, before anything is written.
"""
from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping, Protocol

from .effects import WALL_MOTIONS
from .errors import CaseError, EngineFailedError, ResultError, UnsupportedEffectError
from .progress import SILENT
from .tables import Table, unknown


# ----------------------------------------------------------------------------- values
@dataclass(frozen=True)
class WallMotion:
    kind: str                                   # 'fixed' | 'velocity' | 'servo' | 'rotate'
    velocity: tuple[float, float] = (0.0, 0.0)  # m/s, for 'velocity'
    target_force: float = 0.0                   # N, for 'servo' (C11)
    gain: float = 0.0                           # m/(s N), for 'servo'
    v_max: float = 0.0                          # m/s, for 'servo'
    # servo only: target = target_force * span(a, b) / span(c, d), spans between named walls
    # (C5: the top platen holds F_top = F_side * W / H so that sigma1 = sigma3)
    target_scale: tuple[str, str, str, str] | None = None
    centre: tuple[float, float] = (0.0, 0.0)    # m, for 'rotate': the fixed centre of rotation
    omega: float = 0.0                          # rad/s, for 'rotate' (counter-clockwise positive)


@dataclass(frozen=True)
class Stage:
    name: str
    duration: float | None                 # s; the stage ends after this time if no criterion ends it first
    until: Mapping[str, Any]               # stop criteria (all must hold), checked every check_every steps
    check_every: int
    walls: Mapping[str, WallMotion]        # wall motions in force during this stage
    save_state: bool = False               # write the state at the stage's end as a packing file
    on_timeout: str = "warn"               # 'until' not met at the duration: 'warn' (recorded) or 'fail' the run


@dataclass(frozen=True)
class Branch:
    """A continuation from the state saved by the main stages, with overrides (e.g. another phi)."""
    name: str
    overrides: Mapping[str, Any]
    stages: tuple                  # raw stage tables, validated in the branch case


STAGE_CRITERIA = {
    "kinetic_energy_below": "J: total kinetic energy (translation + rotation) below this value",
    "servo_force_within": "relative error |(|F.n| - target)| / target of every servo wall below this value",
    "axial_strain_above": "axial strain (H0 - H)/H0 since the stage start above this value (needs [specimen])",
    "wall_force_above": "a table {wall name = N}: the normal force of the discs on each named wall above it",
}

# every stage option an engine must honour or refuse (the names used in refusals and in meta)
STAGE_OPTIONS = {
    "duration": "the stage's limit in s (ceil(duration / dt) steps)",
    **{f"until.{c}": v for c, v in STAGE_CRITERIA.items()},
    "check_every": "the criteria are evaluated every check_every steps of the stage",
    "on_timeout.warn": "criteria not met at the duration: recorded as criteria_met = false in meta.stages",
    "on_timeout.fail": "criteria not met at the duration: the run fails, naming the stage",
    "save_state": "state_<stage>.json at the stage's end (positions, whole-step velocities, wall points; "
                  "the reference adds its contact history and integrator state)",
    "series_every": "a series row every series_every steps of the run, and one at each stage's end",
    "snapshot_every": "a snapshot every snapshot_every steps of the run (0: stage ends only)",
    "snapshot_times": "a snapshot at each of the listed times (s from the run's start, nearest step)",
    "walls.fixed": "a wall at rest in the stage",
    "walls.velocity": "a wall moving at a prescribed velocity in the stage",
    "walls.servo": "a servo wall (C11) in the stage",
    "walls.servo.target_scale": "a servo target scaled by spans between walls (C5)",
    "walls.rotate": "a segment rotating about a fixed centre at a prescribed angular velocity in the stage",
}


# ----------------------------------------------------------------------------- parsing
# the keys of a [[stages]] table (every one is read when present)
STAGE_KEYS = ("name", "duration", "until", "check_every", "save_state", "on_timeout", "walls")


def parse_motion(t: Table, wall_names, shape: str | None = None) -> WallMotion:
    """A wall's motion table (``motion`` and its keys); ``shape``: the wall's (only a segment may rotate)."""
    kind = t.string("motion", "fixed", WALL_MOTIONS)
    if kind == "fixed":
        return WallMotion("fixed")
    if kind == "velocity":
        return WallMotion("velocity", velocity=t.vector("velocity"))
    if kind == "rotate":
        if shape is not None and shape != "segment":
            raise CaseError(t.key("motion"), kind, "fixed, velocity or servo for an infinite plane (only a segment, "
                            "shape = \"segment\", may rotate)")
        return WallMotion("rotate", centre=t.vector("centre", [0.0, 0.0]),
                          omega=t.number("omega", unit="rad/s (counter-clockwise positive)"))
    scale = t.raw("target_scale", None)
    bad = [x for x in scale if isinstance(x, str) and x not in wall_names] if isinstance(scale, list) else []
    if bad and len(scale) == 4:
        raise CaseError(t.key("target_scale"), scale, "four wall names [a, b, c, d] (target = target_force * "
                        "span(a, b) / span(c, d)): " + unknown("wall name", bad[0], sorted(wall_names)))
    if scale is not None and (not isinstance(scale, list) or len(scale) != 4
                              or not all(isinstance(x, str) and x in wall_names for x in scale)):
        raise CaseError(t.key("target_scale"), scale,
                        "four wall names [a, b, c, d]: target = target_force * span(a, b) / span(c, d); walls: "
                        + ", ".join(sorted(wall_names)))
    return WallMotion("servo",
                      target_force=t.number("target_force", lo=0.0, lo_open=True, unit="N"),
                      gain=t.number("gain", lo=0.0, lo_open=True, unit="m/(s N)"),
                      v_max=t.number("v_max", lo=0.0, lo_open=True, unit="m/s"),
                      target_scale=tuple(scale) if scale is not None else None)


def parse_stages(items, walls, dt) -> tuple[Stage, ...]:
    if not isinstance(items, list) or not items:
        raise CaseError("stages", items, "a non-empty array of tables [[stages]]")
    names = {w.name for w in walls}
    shapes = {w.name: w.shape for w in walls}
    out = []
    current = {w.name: w.motion for w in walls}
    for k, item in enumerate(items):
        t = Table(item, f"stages[{k}]", STAGE_KEYS)
        name = t.string("name")
        duration = t.number("duration", None, lo=0.0, lo_open=True, unit="s") if t.has("duration") else None
        t.taken.add("duration")
        until = {}
        if t.has("until"):
            ut = t.table("until")
            for c in list(ut.data):
                if c not in STAGE_CRITERIA:
                    ut.taken.add(c)
                    raise CaseError(ut.key(c), ut.data[c], unknown("stop criterion", c, STAGE_CRITERIA))
                if c == "wall_force_above":
                    ft = ut.table(c)
                    for wname in list(ft.data):
                        if wname not in names:
                            ft.taken.add(wname)
                            raise CaseError(ft.key(wname), ft.data[wname], unknown("wall name", wname, sorted(names)))
                        ft.number(wname, lo=0.0, lo_open=True, unit="N")
                    ft.done()
                    until[c] = MappingProxyType({k: float(v) for k, v in ft.data.items()})
                else:
                    until[c] = ut.number(c, lo=0.0, lo_open=True)
            ut.done()
        if duration is None:
            t.missing("duration", "a positive duration in s (the stage's limit even when 'until' criteria are given)")
        check_every = t.integer("check_every", 100, lo=1)
        save_state = t.boolean("save_state", False)
        on_timeout = t.string("on_timeout", "warn", ("warn", "fail"))
        if t.has("walls"):
            wt = t.table("walls")
            for wname in list(wt.data):
                if wname not in names:
                    wt.taken.add(wname)
                    raise CaseError(wt.key(wname), wt.data[wname], unknown("wall name", wname, sorted(names)))
                mt = wt.table(wname)
                current[wname] = parse_motion(mt, names, shapes[wname])
                mt.done()
            wt.done()
        t.done()
        out.append(Stage(name, duration, MappingProxyType(until), check_every, MappingProxyType(dict(current)),
                         save_state, on_timeout))
    return tuple(out)


def rotating_walls(case) -> tuple[str, ...]:
    """The walls that rotate (motion 'rotate') in any of the case's stages, in the case's wall order (a branch
    case is a case: its own stages)."""
    rot = {name for st in case.stages for name, m in st.walls.items() if m.kind == "rotate"}
    return tuple(w.name for w in case.walls if w.name in rot)


# ----------------------------------------------------------------------------- options: honoured or refused
def stage_options_used(case) -> dict[str, list[str]]:
    """Every stage option the case uses -> the stages (or '[output]') that use it, in STAGE_OPTIONS order."""
    used: dict[str, list[str]] = {}

    def add(option, where):
        used.setdefault(option, [])
        if where not in used[option]:
            used[option].append(where)
    for st in case.stages:
        add("duration", st.name)
        for c in st.until:
            add(f"until.{c}", st.name)
        if st.until:
            add("check_every", st.name)
            add(f"on_timeout.{st.on_timeout}", st.name)
        if st.save_state:
            add("save_state", st.name)
        for m in st.walls.values():
            add(f"walls.{m.kind}", st.name)
            if m.kind == "servo" and m.target_scale:
                add("walls.servo.target_scale", st.name)
    add("series_every", "[output]")
    if case.snapshot_every:
        add("snapshot_every", "[output]")
    if case.snapshot_times:
        add("snapshot_times", "[output]")
    return {k: used[k] for k in STAGE_OPTIONS if k in used}


def stage_option_refusals(engine: str, case, unsupported: Mapping[str, str], more=()) -> list[tuple[str, str]]:
    """Every (what, why) for which the engine cannot run the case's stages: the options it declares it cannot
    honour (``unsupported``: option -> why), then its own checks of stage values (``more``: (what, why) pairs)."""
    undeclared = sorted(set(unsupported) - set(STAGE_OPTIONS))
    if undeclared:
        raise ValueError(f"engine '{engine}' declares unknown stage options {undeclared}")
    used = stage_options_used(case)
    return [(f"stage option {opt} (in {', '.join(used[opt])})", why)
            for opt, why in unsupported.items() if opt in used] + list(more)


def check_stage_options(engine: str, case, unsupported: Mapping[str, str], more=()) -> None:
    """Refuse a case that uses stage options the engine declares it cannot honour (``unsupported``:
    option -> why) or that fails the engine's own stage checks (``more``: (what, why) pairs), naming
    every reason in one UnsupportedEffectError, before anything is written."""
    reasons = stage_option_refusals(engine, case, unsupported, more)
    if reasons:
        what = "; ".join(w for w, _ in reasons)
        raise UnsupportedEffectError(engine, what, "; ".join(f"{w}: {why}" for w, why in reasons))


# ----------------------------------------------------------------------------- the schedule
def stage_steps(stage, dt: float) -> int:
    """A stage's duration in steps (the limit at which it ends if its criteria have not)."""
    return int(math.ceil(stage.duration / dt - 1e-9))


def criteria_text(until) -> str:
    return ", ".join(f"{k} {v}" for k, v in until.items())


@dataclass(frozen=True)
class StagePlan:
    """The schedule of one stage in steps. Series rows and snapshots fall on run steps that are
    multiples of series_every / snapshot_every, snapshots also on ``snapshot_steps`` (the run steps of
    [output] snapshot_times); check points on stage steps that are multiples of check_every (only with
    criteria); the stage ends at a check point where all criteria hold or after ``steps`` steps; then a
    series row (if that step has none) and the stage-end snapshot, then the state if ``save_state``."""
    index: int
    stage: Stage
    steps: int
    series_every: int
    snapshot_every: int
    snapshot_steps: tuple[int, ...] = ()

    @property
    def name(self) -> str:
        return self.stage.name

    @property
    def checks(self) -> bool:
        return bool(self.stage.until)

    @property
    def check_every(self) -> int:
        return self.stage.check_every

    @property
    def fails_on_timeout(self) -> bool:
        return self.checks and self.stage.on_timeout == "fail"

    def next_chunk(self, step: int, done: int, skip: int = 0) -> int:
        """Steps from run step ``step`` (``done`` steps into the stage) to the next series row, snapshot,
        check point or the stage's end; ``skip``: steps of check points known not to stop the stage."""
        k = min(self.steps - done, self.series_every - step % self.series_every)
        if self.checks:
            k = min(k, max(self.check_every - done % self.check_every, skip))
        if self.snapshot_every:
            k = min(k, self.snapshot_every - step % self.snapshot_every)
        i = bisect.bisect_right(self.snapshot_steps, step)
        if i < len(self.snapshot_steps):
            k = min(k, self.snapshot_steps[i] - step)
        return k

    def series_due(self, step: int) -> bool:
        return step % self.series_every == 0

    def snapshot_due(self, step: int) -> bool:
        if self.snapshot_every and step % self.snapshot_every == 0:
            return True
        i = bisect.bisect_left(self.snapshot_steps, step)
        return i < len(self.snapshot_steps) and self.snapshot_steps[i] == step

    def check_due(self, done: int) -> bool:
        return self.checks and done % self.check_every == 0

    def met_reason(self) -> str:
        return "criteria met: " + criteria_text(self.stage.until)

    def timeout_reason(self) -> str:
        """The reason of a stage that ended on its duration."""
        return "duration, criteria NOT met: " + ", ".join(self.stage.until) if self.checks else "duration"

    def timeout_message(self) -> str:
        st = self.stage
        return f"stage '{st.name}' reached its duration {st.duration:g} s without meeting " + criteria_text(st.until)


def snapshot_steps(case) -> tuple[int, ...]:
    """The run steps of [output] snapshot_times (each time at its nearest step)."""
    return tuple(round(t / case.dt) for t in case.snapshot_times)


def stage_plan(case, stage, index: int = -1) -> StagePlan:
    return StagePlan(index, stage, stage_steps(stage, case.dt), case.series_every, case.snapshot_every,
                     snapshot_steps(case))


def plan_stages(case) -> list[StagePlan]:
    """The schedule of every stage of a case, in order (what the generated YADE and LIGGGHTS inputs follow)."""
    return [stage_plan(case, st, k) for k, st in enumerate(case.stages)]


@dataclass
class StageReport:
    name: str
    steps: int
    t_end: float
    reason: str              # 'duration' or the criteria that ended it
    wall_time_s: float
    criteria_met: bool = True  # False: the stage had 'until' criteria and ended on its duration instead


def end_of_stage(plan: StagePlan, met: bool, progress=SILENT) -> tuple[str, bool]:
    """The reason and criteria_met of a stage that ended (met: at a check point with all criteria);
    on_timeout = 'fail' raises EngineFailedError naming the stage, 'warn' tells ``progress``."""
    if met:
        return plan.met_reason(), True
    if plan.checks:
        if plan.fails_on_timeout:
            raise EngineFailedError(plan.timeout_message())
        progress.warn(plan.timeout_message())
        return plan.timeout_reason(), False
    return plan.timeout_reason(), True


def stage_reports(case, ends) -> list[dict]:
    """``meta.stages`` of an engine that logged, per stage run, (run step at its end, criteria met there).
    A stage that ended on its duration with on_timeout = 'fail' raises EngineFailedError naming it (the
    engine stopped there, as the reference does); fewer ends than stages otherwise is a ResultError."""
    out, start = [], 0
    plans = plan_stages(case)
    for plan, (end, met) in zip(plans, ends):
        reason, ok = end_of_stage(plan, met)
        out.append(StageReport(plan.name, end - start, end * case.dt, reason, float("nan"), ok).__dict__)
        start = end
    if len(out) != len(plans):
        raise ResultError(f"the engine logged the ends of {len(out)} of {len(plans)} stages")
    return out


# ----------------------------------------------------------------------------- the loop
class StageEngine(Protocol):
    """What an in-process engine supplies to ``run_stage``."""
    step: int
    t: float

    def begin_stage(self, stage) -> None: ...               # wall motions in force, stage start values
    def advance(self, nsteps: int) -> None: ...             # nsteps steps
    def criteria_met(self, until) -> bool: ...              # all criteria hold at this step
    def checks_to_skip(self, stage, done: int) -> int: ...  # steps of check points that cannot stop it (or 0)
    def record_series(self, writer) -> None: ...            # a due series row (writer None: its checks only)
    def series_row(self) -> list: ...                       # the row at the stage's end
    def write_snapshot(self, writer, label: str) -> int: ...
    def state(self) -> dict: ...


def run_stage(engine: StageEngine, stage, case, writer=None, progress=SILENT) -> StageReport:
    """Run one stage on an in-process engine along its StagePlan; returns its report."""
    progress = SILENT if progress is None else progress
    plan = stage_plan(case, stage)
    engine.begin_stage(stage)
    t0 = time.perf_counter()
    first = engine.step
    done = 0
    met = False
    while done < plan.steps:
        skip = engine.checks_to_skip(stage, done) if plan.checks else 0
        k = plan.next_chunk(engine.step, done, skip)
        engine.advance(k)
        done += k
        if plan.series_due(engine.step):
            engine.record_series(writer)
        if writer is not None and plan.snapshot_due(engine.step):
            engine.write_snapshot(writer, "periodic")
        progress.step(engine, stage, done, plan.steps)
        if plan.check_due(done) and engine.criteria_met(stage.until):
            met = True
            break
    reason, criteria_met = end_of_stage(plan, met, progress)
    if writer is not None:
        if not plan.series_due(engine.step):
            writer.series(engine.series_row())
        engine.write_snapshot(writer, f"end of {stage.name}")
        if stage.save_state:
            writer.state(f"state_{stage.name}.json", engine.state())
    progress.stage_done(engine, stage, reason)
    return StageReport(stage.name, engine.step - first, engine.t, reason, time.perf_counter() - t0, criteria_met)
