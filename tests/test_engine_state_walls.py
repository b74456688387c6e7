"""The state file written from an external engine's run (``adapters.external.state_from_run``, what a branch
of ``protocol = engine`` starts from) holds every wall as the reference's own state file does
(``reference_dem.walls.wall_table``: name, shape, point, normal, a segment's end, a rotating wall's angle),
with a segment where the run left it: its end and normal turned by the angle it turned
(``wall_<w>_angle``), its end carried by its point.

Runs (12 s in all on a loaded 2-core machine, 3 s of it without YADE and LIGGGHTS; the kernel cached): the
case below on the reference, and with YADE (``protocol = engine``: the preparation on YADE too, the branch
from the state YADE left); the same case with its translations fixed on the reference and on LIGGGHTS (which
refuses a mesh that turns and moves). A paddle (segment) turns about its middle, then translates; a slider
(segment) translates, then turns about a centre off the segment; a branch turns the slider on; two discs
touch the floor, the paddle and the slider.
"""
import json
import math
from pathlib import Path

import pandas as pd
import pytest

from adapters import run_into
from adapters.external import state_from_run, walls_at
from reference_dem.case import branch_case, load_case
from reference_dem.errors import ResultError
from reference_dem.restart import apply_state_walls
from tests.helpers import require

CASE = """
[case]
name = "state_walls"
[geometry]
thickness = 0.01
[material]
density = 2650.0
[particles]
overlap_tolerance = 2.0e-3
list = [
  { x = 0.02, y = 0.03, r = 0.01 },
  { x = 0.089, y = 0.01, r = 0.01 },
]
[[walls]]
name = "floor"
point = [0.0, 0.0]
normal = [0.0, 1.0]
[[walls]]
name = "paddle"
shape = "segment"
ends = [[-0.05, 0.02], [0.05, 0.02]]
[[walls]]
name = "slider"
shape = "segment"
ends = [[0.1, 0.0], [0.1, 0.05]]
[effects.gravity]
g = 9.81
[effects.normal_spring]
kn = 1.0e4
[effects.dashpots]
beta = 5.0e-4
[time]
dt = 1.0e-5
[output]
series_every = 100
snapshot_every = 500
[[stages]]
name = "turn"
duration = 0.02
save_state = true
walls.paddle = { motion = "rotate", centre = [0.0, 0.02], omega = 1.0 }
walls.slider = { motion = "velocity", velocity = [-0.1, 0.05] }
[[stages]]
name = "swap"
duration = 0.02
save_state = true
walls.paddle = { motion = "velocity", velocity = [0.0, 0.1] }
walls.slider = { motion = "rotate", centre = [0.2, 0.0], omega = -2.0 }
[[branches]]
name = "on"
[[branches.stages]]
name = "on"
duration = 0.002
save_state = true
walls.slider = { motion = "rotate", centre = [0.2, 0.0], omega = -2.0 }
"""
# The reference turns a segment's ends and normal step by step (2000 turns of omega dt), state_from_run once by
# the summed angle: measured 1.1e-15 m on the ends (0.1 m long) and 3.7e-14 on the normals (the reference's
# normal drifts from unit length by that much; YADE's and state_from_run's are the one turn). A state that
# carried the paddle's end by its point only would be 2e-3 m off.
ATOL_END = 1e-14            # m
ATOL_NORMAL = 1e-13
# LIGGGHTS's angle is omega t, the reference's the sum of omega dt: 1.3e-15 rad apart after 2000 steps (YADE sums)
ATOL_ANGLE = 1e-14          # rad
# LIGGGHTS turns a mesh or moves it, not both (its refusal): the same case with the translations fixed
ROTATE_ONLY = (CASE.replace('slider = { motion = "velocity", velocity = [-0.1, 0.05] }',
                            'slider = { motion = "fixed" }')
               .replace('paddle = { motion = "velocity", velocity = [0.0, 0.1] }', 'paddle = { motion = "fixed" }'))
assert ROTATE_ONLY.count('motion = "fixed"') == 2
CASES = {"translating": CASE, "rotate_only": ROTATE_ONLY}
LAYOUT = {"plane": ["name", "shape", "point", "normal"], "segment": ["name", "shape", "point", "normal", "end"]}


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """{variant: (case, its reference run directory)}, each loaded and run on first use."""
    got = {}

    def get(variant: str):
        if variant not in got:
            path = tmp_path_factory.mktemp("case") / "state_walls.toml"
            path.write_text(CASES[variant])
            case = load_case(path)
            out = tmp_path_factory.mktemp("ref") / "run"
            run_into("reference", case, out)
            got[variant] = (case, out)
        return got[variant]
    return get


@pytest.fixture(scope="module")
def case(cases):
    return cases("translating")[0]


@pytest.fixture(scope="module")
def reference(cases):
    return cases("translating")[1]


def _state(path: Path) -> dict:
    return json.loads(path.read_text())


def _gap(a, b) -> float:
    return max(abs(x - y) for x, y in zip(a, b))


def assert_same_walls(got: list, want: list, atol_angle: float = 0.0) -> None:
    """The reference's layout and values: names, shapes, angles (exactly or within ``atol_angle``), points and
    ends, normals to rounding."""
    assert [list(g) for g in got] == [list(w) for w in want]
    for g, w in zip(got, want):
        assert (g["name"], g["shape"], "angle" in g) == (w["name"], w["shape"], "angle" in w)
        assert abs(g.get("angle", 0.0) - w.get("angle", 0.0)) <= atol_angle, g["name"]
        assert _gap(g["point"], w["point"]) <= ATOL_END and _gap(g["normal"], w["normal"]) <= ATOL_NORMAL, g["name"]
        if "end" in w:
            assert _gap(g["end"], w["end"]) <= ATOL_END, g["name"]


# ----------------------------------------------------------------------------- by hand
def test_walls_at_turns_a_segment_by_its_angle_and_carries_it_by_its_point():
    meta = [{"name": "floor", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
            {"name": "arm", "shape": "segment", "point": [1.0, 0.0], "normal": [0.0, 1.0], "end": [3.0, 0.0],
             "rotates": True},
            {"name": "rail", "shape": "segment", "point": [0.0, 0.0], "normal": [-1.0, 0.0], "end": [0.0, 1.0]}]
    cols = ["wall_floor_x", "wall_floor_y", "wall_arm_x", "wall_arm_y", "wall_arm_angle", "wall_rail_x", "wall_rail_y"]
    start = pd.Series([0.0, 0.0, 1.0, 0.0, 0.25, 0.0, 0.0], index=cols)
    # the arm turned by a quarter turn about the origin since the start (its angle column counts from 0.25),
    # then moved by (0.5, 0); the rail and the floor moved along
    row = pd.Series([0.0, -0.125, 0.5, 1.0, 0.25 + math.pi / 2, 0.5, 0.25], index=cols)
    floor, arm, rail = walls_at(meta, row, start)
    assert floor == {"name": "floor", "shape": "plane", "point": [0.0, -0.125], "normal": [0.0, 1.0]}
    assert list(arm) == LAYOUT["segment"] + ["angle"] and arm["angle"] == 0.25 + math.pi / 2
    assert arm["point"] == [0.5, 1.0]
    assert _gap(arm["end"], [0.5, 3.0]) <= 1e-15 and _gap(arm["normal"], [-1.0, 0.0]) <= 1e-15
    assert rail == {"name": "rail", "shape": "segment", "point": [0.5, 0.25], "normal": [-1.0, 0.0], "end": [0.5, 1.25]}
    with pytest.raises(ResultError, match="'arm' has no 'end'"):
        walls_at([{k: v for k, v in meta[1].items() if k != "end"}], row, start)


# ----------------------------------------------------------------------------- the reference's own run
def test_the_state_from_a_run_is_the_references_own_state_file(reference):
    prep = reference / "prepare"
    for stage in ("turn", "swap"):
        want, got = _state(prep / f"state_{stage}.json"), state_from_run(prep, stage)
        assert got["particles"] == want["particles"] and (got["step"], got["t"]) == (want["step"], want["t"])
        assert_same_walls(got["walls"], want["walls"])
        assert [list(w) for w in got["walls"]] == [LAYOUT["plane"]] + [LAYOUT["segment"] + ["angle"]] * 2
    # the test can fail: the paddle (turned in 'turn', then moved) carried by its point alone is far off
    paddle = _state(prep / "state_swap.json")["walls"][1]
    raw = [{"name": "paddle", "shape": "segment", "ends": [[-0.05, 0.02], [0.05, 0.02]]}]
    apply_state_walls(raw, {"walls": [{"name": "paddle", "point": paddle["point"]}]})
    assert _gap(raw[0]["ends"][1], paddle["end"]) > 1e-3
    branch = state_from_run(reference / "on", "on")
    assert_same_walls(branch["walls"], _state(reference / "on" / "state_on.json")["walls"])


def test_a_branch_from_the_state_starts_with_the_walls_where_the_run_left_them(case, reference):
    prep = reference / "prepare"
    from_run = branch_case(case, case.branches[0], state_from_run(prep, "swap"))
    own = branch_case(case, case.branches[0], _state(prep / "state_swap.json"))
    for g, w in zip(from_run.walls, own.walls):
        assert (g.name, g.shape) == (w.name, w.shape)
        assert _gap(g.point, w.point) <= ATOL_END and _gap(g.normal, w.normal) <= ATOL_NORMAL
        if w.shape == "segment":
            assert _gap(g.end, w.end) <= ATOL_END


# ----------------------------------------------------------------------------- an engine's run
@pytest.mark.parametrize("engine, variant", [("yade", "translating"), ("liggghts", "rotate_only")])
def test_an_engine_prepared_branch_starts_where_the_engine_left_the_walls(engine, variant, cases, tmp_path):
    """protocol = engine: the engine prepares, state_from_run writes the shared state, the engine runs the branch
    from it. The walls' motion is prescribed, so the engine leaves them where the reference does (to rounding)."""
    require(engine)
    case, reference = cases(variant)
    out = tmp_path / engine
    run_into(engine, case, out, protocol="engine")
    initial = _state(out / "initial_state.json")
    assert initial["engine"] == engine
    assert_same_walls(initial["walls"], _state(reference / "prepare" / "state_swap.json")["walls"], ATOL_ANGLE)
    meta = _state(out / "on" / "meta.json")           # the branch's walls at its start: the state's, exactly
    for m, s in zip(meta["walls"], initial["walls"]):
        assert (m["name"], m["point"], m["normal"], m.get("end")) == (s["name"], s["point"], s["normal"], s.get("end"))
    assert_same_walls(_state(out / "on" / "state_on.json")["walls"],
                      _state(reference / "on" / "state_on.json")["walls"], ATOL_ANGLE)
