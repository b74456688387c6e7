"""One stage protocol on every engine: each stage option (every criterion, check_every, duration
alone, on_timeout warn and fail, save_state, series_every, snapshot_every or snapshot_times, per-stage wall motions)
is either honoured, with the reference's stage ends, reasons and criteria_met, or refused before
any file is written with a message naming the option.

The scene: two discs meeting head-on in a box of four walls (a [specimen]); the top wall is moved
from stage to stage (at rest, prescribed velocity, servo). Stage ends are chosen so that they do
not depend on round-off: a criterion that is met at its first check point, one that can never be
met, an axial strain reached by a kinematic wall, and the kinetic energy of the collision (YADE
and LIGGGHTS land on the reference's steps there; the rigid pymunk does not, by design)."""
import json
import math

import numpy as np
import pytest

from adapters import ENGINES, get_adapter
from adapters.external import ExternalAdapter
from reference_dem.case import case_from_dict
from reference_dem.errors import EngineFailedError, UnsupportedEffectError
from reference_dem.results import load_run
from reference_dem.stages import STAGE_OPTIONS, check_stage_options, plan_stages, stage_options_used
from tests.engine_cases import CONTACT
from tests.helpers import require

ENGINE_NAMES = ("reference", "yade", "liggghts", "pymunk")
SERIES_EVERY, SNAPSHOT_EVERY = 7, 20
R, V0 = 0.01, 0.5
KE0 = 2 * 0.5 * (2650.0 * math.pi * R * R * 0.01) * V0 ** 2


def _scene(stages, snapshot_every=SNAPSHOT_EVERY):
    walls = [{"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
             {"name": "top", "point": [0.0, 0.05], "normal": [0.0, -1.0]},
             {"name": "left", "point": [-0.05, 0.0], "normal": [1.0, 0.0]},
             {"name": "right", "point": [0.05, 0.0], "normal": [-1.0, 0.0]}]
    return {"case": {"name": "stage_protocol"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
            "time": {"dt": 1e-4}, "output": {"series_every": SERIES_EVERY, "snapshot_every": snapshot_every},
            "particles": {"list": [{"x": -0.010075, "y": 0.025, "r": R, "vx": V0},
                                   {"x": 0.010075, "y": 0.025, "r": R, "vx": -V0}]},
            "effects": dict(CONTACT), "walls": walls,
            "specimen": {"axial": ["bottom", "top"], "lateral": ["left", "right"]}, "stages": stages}


SERVO = {"motion": "servo", "target_force": 1.0, "gain": 0.01, "v_max": 0.5}
# every option in one run; the comment is the stage's end
ALL_OPTIONS = [
    # criterion on the collision's kinetic energy, checked every step
    {"name": "collide", "duration": 0.01, "until": {"kinetic_energy_below": 0.5 * KE0}, "check_every": 1},
    # prescribed velocity: the strain 0.01 is passed after 10 steps, the first check point after it is 12
    {"name": "press", "duration": 0.01, "until": {"axial_strain_above": 0.01}, "check_every": 3,
     "walls": {"top": {"motion": "velocity", "velocity": [0.0, -0.5]}}},
    # duration alone, wall at rest: 20 steps
    {"name": "hold", "duration": 0.002, "walls": {"top": {"motion": "fixed"}}},
    # servo wall away from the discs: error 1 < 1.5 at the first check point, 4
    {"name": "servo", "duration": 0.01, "until": {"servo_force_within": 1.5}, "check_every": 4, "walls": {"top": SERVO}},
    # a force the wall never carries: on_timeout warn, 10 steps, criteria_met false
    {"name": "warn", "duration": 0.001, "until": {"wall_force_above": {"top": 100.0}}, "check_every": 5,
     "on_timeout": "warn", "walls": {"top": {"motion": "fixed"}}},
    # save_state, 10 steps
    {"name": "last", "duration": 0.001, "save_state": True},
]
FAILING = [
    {"name": "never", "duration": 0.001, "until": {"wall_force_above": {"top": 100.0}}, "check_every": 2,
     "on_timeout": "fail"},
    {"name": "after", "duration": 0.001},
]
EXPECTED_STEPS = {"press": 12, "hold": 20, "servo": 4, "warn": 10, "last": 10}


def _case(stages, **kw):
    return case_from_dict(_scene(stages, **kw))


def _adapter(engine):
    if engine in ("yade", "liggghts"):
        require(engine)
    return get_adapter(engine)           # pymunk is a project dependency: never skipped


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    get_adapter("reference").run(_case(ALL_OPTIONS), out)
    return load_run(out)


def test_the_scene_uses_every_stage_option():
    used = stage_options_used(_case(ALL_OPTIONS))
    # walls.rotate needs a segment: its stage switches (rest -> rotate -> rest) run on every engine in
    # tests/test_wall_geometry.py, test_yade_walls.py, test_liggghts_walls.py and test_rigid_walls.py
    missing = set(STAGE_OPTIONS) - set(used) - {"on_timeout.fail", "walls.servo.target_scale", "snapshot_times",
                                                "walls.rotate"}
    assert not missing
    assert "on_timeout.fail" in stage_options_used(_case(FAILING))
    assert "snapshot_times" in stage_options_used(_times_case())     # the alternative to snapshot_every


def _expected_schedule(case, meta_stages):
    """Series steps and snapshots (step, label) that the StagePlan prescribes for these stage ends."""
    series, snaps, start = [0], [(0, "initial")], 0
    for plan, rep in zip(plan_stages(case), meta_stages):
        end = start + rep["steps"]
        series += [s for s in range(start + 1, end + 1) if s % plan.series_every == 0]
        if end % plan.series_every:
            series.append(end)
        snaps += [(s, "periodic") for s in range(start + 1, end + 1) if s % plan.snapshot_every == 0]
        snaps.append((end, f"end of {plan.name}"))
        start = end
    return series, snaps


@pytest.mark.parametrize("engine", ENGINE_NAMES)
def test_every_stage_option_is_honoured_as_on_the_reference(engine, reference_run, tmp_path):
    adapter = _adapter(engine)
    case = _case(ALL_OPTIONS)
    out = tmp_path / "run"
    adapter.run(case, out)
    run = load_run(out)
    ref = reference_run.meta["stages"]
    got = run.meta["stages"]
    assert [s["name"] for s in got] == [s["name"] for s in ref]
    for r, g in zip(ref, got):
        assert (g["reason"], g["criteria_met"]) == (r["reason"], r["criteria_met"]), (engine, g["name"])
        if g["name"] in EXPECTED_STEPS:
            assert g["steps"] == r["steps"] == EXPECTED_STEPS[g["name"]], (engine, g["name"])
        elif engine != "pymunk":          # the collision: the spring-dashpot engines agree to round-off
            assert g["steps"] == r["steps"], (engine, g["name"])
    assert ref[0]["reason"].startswith("criteria met") and 1 < ref[0]["steps"] < 30
    assert ref[4]["reason"] == "duration, criteria NOT met: wall_force_above" and ref[4]["criteria_met"] is False
    assert all(s["criteria_met"] for k, s in enumerate(ref) if k != 4)
    # series rows and snapshots fall where the schedule puts them
    series, snaps = _expected_schedule(case, got)
    assert run.series.step.tolist() == series
    assert list(zip(run.snapshots.step, run.snapshots.label)) == snaps
    # per-stage wall motions: the top wall's height at each stage end
    ends = np.cumsum([s["steps"] for s in got])
    ref_ends = np.cumsum([s["steps"] for s in ref])
    top = run.series.set_index("step")["wall_top_y"]
    ref_top = reference_run.series.set_index("step")["wall_top_y"]
    press_end = float(ref_top[ref_ends[1]])
    assert press_end == pytest.approx(0.05 - 12 * 1e-4 * 0.5, abs=1e-12)
    # LIGGGHTS' servo mesh follows a new motion one step late (a documented difference): one step of 0.5 m/s
    tol = 0.5 * 1e-4 * 1.01 if engine == "liggghts" else 1e-12
    assert abs(float(top[ends[1]]) - press_end) <= tol
    assert abs(float(top[ends[2]]) - float(top[ends[1]])) <= tol              # 'hold': at rest
    # save_state: the state at the end of 'last' is the stage-end snapshot, and matches the reference's
    state = json.loads((out / "state_last.json").read_text())
    ref_state = json.loads((reference_run.dir / "state_last.json").read_text())
    parts, _ = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
    assert state["stage"] == "last" and state["step"] == int(ends[-1])
    assert np.array_equal(np.asarray(state["particles"]["x"]), parts.x.to_numpy())
    if engine in ("yade", "liggghts"):
        assert np.allclose(state["particles"]["x"], ref_state["particles"]["x"], rtol=0, atol=1e-9)


# [output] snapshot_times instead of snapshot_every: s from the run's start, each at its nearest step; steps
# 3 and 11 fall in 'collide' or 'press', 40 and 47 in 'hold' or later, 200 past the run's end (never reached)
SNAPSHOT_TIMES = [0.0003, 0.0011, 0.004, 0.00471, 0.02]


def _times_case():
    d = _scene(ALL_OPTIONS, snapshot_every=0)
    d["output"]["snapshot_times"] = SNAPSHOT_TIMES
    return case_from_dict(d)


@pytest.mark.parametrize("engine", ENGINE_NAMES)
def test_snapshot_times_are_honoured_as_on_the_reference(engine, reference_run, tmp_path):
    out = tmp_path / "run"
    _adapter(engine).run(_times_case(), out)
    run = load_run(out)
    got = run.meta["stages"]
    assert [(s["name"], s["steps"]) for s in got if s["name"] in EXPECTED_STEPS] == \
        [(s["name"], s["steps"]) for s in reference_run.meta["stages"] if s["name"] in EXPECTED_STEPS]
    snaps, start = [(0, "initial")], 0
    for rep in got:
        end = start + rep["steps"]
        snaps += [(s, "periodic") for s in (3, 11, 40, 47, 200) if start < s <= end]
        snaps.append((end, f"end of {rep['name']}"))
        start = end
    assert list(zip(run.snapshots.step, run.snapshots.label)) == snaps
    assert sum(label == "periodic" for _, label in snaps) == 4
    # the schedule changes nothing in the motion: the series and the shared snapshots are the snapshot_every
    # run's (bit for bit on the reference, whose chunks end at other steps)
    if engine == "reference":
        assert run.series.equals(reference_run.series)
        ref_snaps = reference_run.snapshots.set_index("step")
        for k, st in zip(run.snapshots.snapshot, run.snapshots.step):
            if st in ref_snaps.index:
                kr = ref_snaps.loc[[st], "snapshot"].iloc[0]
                a, b = run.snapshot(int(k))[0], reference_run.snapshot(int(kr))[0]
                assert a.drop(columns="snapshot").equals(b.drop(columns="snapshot"))


@pytest.mark.parametrize("engine", ENGINE_NAMES)
def test_on_timeout_fail_fails_the_run_naming_the_stage(engine, tmp_path):
    adapter = _adapter(engine)
    out = tmp_path / "run"
    with pytest.raises(EngineFailedError, match="stage 'never'"):
        adapter.run(_case(FAILING), out)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "failed" and "stage 'never'" in meta["error"]
    assert "wall_force_above" in meta["error"]
    if engine in ("yade", "liggghts"):      # the engine stopped at the failing stage: 'after' never ran
        native = "".join(p.read_text() for p in (out / "engine").glob("*stages.csv"))
        assert native.count("\n") == 2      # the header and the end of 'never'


def test_liggghts_refuses_every_stage_option_it_cannot_honour_before_writing(tmp_path):
    stages = [{"name": "a", "duration": 0.001, "walls": {"top": {**SERVO, "target_scale": ["left", "right",
                                                                                             "bottom", "top"]}}},
              {"name": "b", "duration": 0.001, "walls": {"top": {"motion": "velocity", "velocity": [0.0, -300.0]}}}]
    out = tmp_path / "run"
    with pytest.raises(UnsupportedEffectError) as e:
        get_adapter("liggghts").run(_case(stages), out)
    msg = str(e.value)
    assert "walls.servo.target_scale (in a)" in msg          # the declared option
    assert "speed 300 m/s in stage 'b'" in msg               # and the engine's own value check, in one message
    assert "v_max" in msg                                    # and the velocity stage faster than the servo's v_max
    assert not out.exists()


def test_a_refusal_names_every_option_used():
    case = _case(ALL_OPTIONS)
    with pytest.raises(UnsupportedEffectError) as e:
        check_stage_options("toy", case, {k: "not in the toy" for k in STAGE_OPTIONS})
    used = stage_options_used(case)
    for opt in used:
        assert f"stage option {opt} (" in str(e.value)
    with pytest.raises(ValueError, match="unknown stage options"):
        check_stage_options("toy", case, {"until.wishful": "?"})


@pytest.mark.parametrize("engine", [n for n in ENGINE_NAMES if n != "reference"])
def test_every_external_adapter_declares_its_stage_options(engine):
    cls = ENGINES[engine]
    assert issubclass(cls, ExternalAdapter)
    assert set(cls.unsupported_stage_options) <= set(STAGE_OPTIONS)
    for why in cls.unsupported_stage_options.values():
        assert why
