"""LIGGGHTS walls at any angle, segments (interior and end points), rotating segments and frictional walls against
the reference with the same case (``conventions=liggghts``, the reset start the engines make), and the refusals
that name every reason at once (adapters/liggghts/walls.py). Run time: 14 s with liggghts installed on a quiet
2-core machine, 35 s loaded (seven small LIGGGHTS runs of 1-3 s and their reference runs); without it 3 s. The
segment cases put the disc on a strip joint (segment_interior) and on a triangle diagonal (rotating_segment): one
contact each, as LIGGGHTS' coplanar-neighbour rule promises."""
import math
import shutil

import numpy as np
import pytest

from adapters import run_into
from adapters.liggghts import LiggghtsAdapter, deck, read_liggghts
from adapters.liggghts.deck import fixed_box
from adapters.liggghts.walls import STRIP_DIAMETERS, clip_plane, past_plane_ends, segment_contacts
from reference_dem.case import case_from_dict
from reference_dem.errors import ResultError, UnsupportedEffectError
from reference_dem.results import load_run
from tests.engine_cases import CONTACT, case_dict
from tests.helpers import require

# Measured agreement (max |x_liggghts - x_reference| / r_min over every snapshot, conventions=liggghts): the
# tolerance is rounding: 1e-12 r_min (measured 1e-14 .. 1e-13; LIGGGHTS turns a mesh by a quaternion increment
# and the reference by cos/sin: the rotating case differs at 1e-16 per step)
POSITION_RTOL = 1e-12
FORCE_ATOL = 1e-9                 # N, wall force series and contact forces (measured < 2e-13)

ROUGH = {**CONTACT, "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
         "coulomb": {"phi_deg": 30.0, "wall_phi_deg": 30.0}, "gravity": {"g": 9.81}}
SMOOTH = {**CONTACT, "gravity": {"g": 9.81}}
TILT = [-0.5, math.sqrt(3.0) / 2.0]                      # 30 deg: the floor rises to the right


def _case(name, particles, effects, walls, duration=0.06, stages=None):
    d = case_dict(name, particles, effects, walls=walls, duration=duration, dt=5e-5)
    d["output"] = {"series_every": 20, "snapshot_every": 100}
    if stages:
        d["stages"] = stages
    return case_from_dict(d)


def tilted_plane(effects=SMOOTH):
    """A disc dropped 1 mm onto a plane tilted at 30 deg through the origin."""
    h = 0.011
    return _case("tilted_plane", [{"x": h * TILT[0], "y": h * TILT[1], "r": 0.01}], effects,
                 [{"name": "slope", "point": [0.0, 0.0], "normal": TILT}])


def segment_interior():
    """A disc dropped onto the middle of a tilted frictional segment."""
    return _case("segment_interior", [{"x": 0.0, "y": 0.0115, "r": 0.01, "omega": 5.0}], ROUGH,
                 [{"name": "shelf", "shape": "segment", "ends": [[-0.05, 0.0025], [0.05, -0.0025]]}])


def segment_end():
    """A disc dropped just beyond a segment's end: it meets the end point (its normal is not the wall's)."""
    return _case("segment_end", [{"x": 0.054, "y": 0.0105, "r": 0.01}], ROUGH,
                 [{"name": "ledge", "shape": "segment", "ends": [[-0.05, 0.0], [0.05, 0.0]]}], duration=0.08)


def rotating_segment():
    """A disc dropped onto a segment that rests, then rotates about its middle at 2 rad/s, then rests again."""
    wall = {"name": "flap", "shape": "segment", "ends": [[-0.06, 0.0], [0.06, 0.0]]}
    stages = [{"name": "rest", "duration": 0.01},
              {"name": "turn", "duration": 0.05, "walls": {"flap": {"motion": "rotate", "centre": [0.0, 0.0],
                                                                    "omega": 2.0}}},
              {"name": "stop", "duration": 0.01, "walls": {"flap": {"motion": "fixed"}}}]
    return _case("rotating_segment", [{"x": 0.03, "y": 0.0108, "r": 0.01}], ROUGH, [wall], stages=stages)


def moving_segment():
    """A segment moving diagonally (along and across itself) carries a frictional disc resting on it."""
    wall = {"name": "tray", "shape": "segment", "ends": [[-0.04, 0.0], [0.04, 0.0]]}
    stages = [{"name": "settle", "duration": 0.01},
              {"name": "carry", "duration": 0.04, "walls": {"tray": {"motion": "velocity", "velocity": [0.05, 0.02]}}}]
    return _case("moving_segment", [{"x": 0.0, "y": 0.0105, "r": 0.01}], ROUGH, [wall], stages=stages)


def tilted_servo():
    """A disc between a 30 deg floor and a parallel lid servo-held at 0.5 N along its (tilted) normal."""
    n = np.asarray(TILT)
    lid = {"name": "lid", "point": list(0.0205 * n), "normal": list(-n)}
    stages = [{"name": "press", "duration": 0.05, "walls": {"lid": {"motion": "servo", "target_force": 0.5,
                                                                    "gain": 0.2, "v_max": 0.05}}}]
    return _case("tilted_servo", [{"x": 0.0101 * n[0], "y": 0.0101 * n[1], "r": 0.01}], ROUGH,
                 [{"name": "slope", "point": [0.0, 0.0], "normal": TILT}, lid], stages=stages)


# ----------------------------------------------------------------------------- meshes (no engine)
def test_tilted_plane_mesh_is_clipped_inside_the_box_in_short_strips():
    c = tilted_plane()
    files = deck(c)
    box = [float(v) for v in files["discs.data"].split("xlo xhi")[0].split("\n")[-1].split()]
    verts = np.array([[float(v) for v in line.split()[1:]] for line in files["wall_0_slope.stl"].splitlines()
                      if line.strip().startswith("vertex")])
    assert verts[:, 0].min() > box[0] and verts[:, 0].max() < box[1]
    n = np.asarray(TILT)
    assert np.max(np.abs(verts[:, :2] @ n)) < 1e-15          # on the line
    along = verts[:, :2] @ np.array([-n[1], n[0]])
    tri = along.reshape(-1, 3)
    assert np.max(tri.max(axis=1) - tri.min(axis=1)) <= STRIP_DIAMETERS * 0.02 * (1 + 1e-12)


def test_clip_plane_ends_on_the_shrunk_box():
    a, b = clip_plane((0.0, 0.0), (-0.6, 0.8), (-1.0, 1.0, -2.0, 2.0), 0.1)
    assert max(abs(a[0]), abs(b[0])) == pytest.approx(0.9 - 4e-6, rel=1e-12)     # eps: 1e-6 of the box size


def test_a_disc_at_the_end_of_a_clipped_plane_is_caught():
    c = tilted_plane()
    box = fixed_box(c)
    a, b = clip_plane((0.0, 0.0), TILT, box, 0.0)
    u = (b - a) / np.hypot(*(b - a))
    n = np.asarray(TILT)
    x = np.array([[0.0, 0.02], list(b + 0.004 * u + 0.005 * n)])
    row = {"w0_x": 0.0, "w0_y": 0.0}
    assert past_plane_ends(c, box, x[:1], np.full(1, 0.01), row) is None
    assert "disc 1" in past_plane_ends(c, box, x, np.full(2, 0.01), row)


def test_segment_contacts_interior_and_end_point():
    x = np.array([[0.0, 0.005], [0.056, 0.006], [0.0, -0.004]])
    delta, nx, ny, qx, qy = segment_contacts(x, np.full(3, 0.01), (-0.05, 0.0), (0.05, 0.0))
    assert delta[0] == pytest.approx(0.005) and (nx[0], ny[0]) == (0.0, -1.0)
    assert delta[1] == pytest.approx(0.01 - math.hypot(0.006, 0.006))
    assert (qx[1], qy[1]) == (0.05, 0.0) and nx[1] == pytest.approx(-math.sqrt(0.5))
    assert ny[2] == 1.0                                    # two-sided: from below, the normal points up


def test_rotating_segment_deck_turns_about_the_centre():
    text = deck(rotating_segment())["in.deck"]
    assert "rotate/variable origin 0.0 0.0 0.0 axis 0 0 1 omega v_w0om" in text
    assert "variable w0oml index 0.0 0.0 2.0 0.0 0.0" in text       # own, rest, turn, stop, (last again)
    assert "next w0oml" in text and "linear/variable" not in text


def test_refusals_name_every_reason_in_one_error(tmp_path):
    d = case_dict("bad", [{"x": 0.0, "y": 0.02, "r": 0.01}], {**CONTACT, "tangential_spring": {"kt": 5e3,
                  "lever": "contact_point"}, "coulomb": {"phi_deg": 30.0, "cohesion": 1.0}},
                  walls=[{"name": "floor", "point": [0.0, 0.0], "normal": TILT},
                         {"name": "flap", "shape": "segment", "ends": [[-0.05, 0.05], [0.05, 0.05]]}], dt=5e-5)
    d["stages"] = [{"name": "a", "duration": 0.01, "walls": {"floor": {"motion": "velocity", "velocity": [0.1, 0.0]},
                                                             "flap": {"motion": "rotate", "omega": 1e4}}},
                   {"name": "b", "duration": 0.01, "walls": {"flap": {"motion": "velocity", "velocity": [0.0, 0.1]}}}]
    c = case_from_dict(d)
    out = tmp_path / "run"
    with pytest.raises(UnsupportedEffectError) as e:
        LiggghtsAdapter().run(c, out)
    msg = str(e.value)
    for word in ("cohesion", "'floor' velocity [0.1, 0.0]", "'flap' rotates and translates", "'flap' speed"):
        assert word in msg, word
    assert not out.exists()


# ----------------------------------------------------------------------------- LIGGGHTS against the reference
CASES = {"tilted_plane": tilted_plane, "tilted_plane_rough": lambda: tilted_plane(ROUGH),
         "segment_interior": segment_interior, "segment_end": segment_end, "rotating_segment": rotating_segment,
         "moving_segment": moving_segment, "tilted_servo": tilted_servo}


@pytest.mark.parametrize("name", sorted(CASES))
def test_liggghts_follows_the_reference(tmp_path, name):
    require("liggghts")
    c = CASES[name]()
    run_into("liggghts", c, tmp_path / "lig")
    run_into("reference", c, tmp_path / "ref", conventions="liggghts", history="reset")
    a, b = load_run(tmp_path / "lig"), load_run(tmp_path / "ref")
    m = a.particles.merge(b.particles, on=["snapshot", "id"], suffixes=("_l", "_r"))
    assert len(m) == len(b.particles) > 10
    d = np.hypot(m.x_l - m.x_r, m.y_l - m.y_r) / float(c.particles.r.min())
    assert d.max() <= POSITION_RTOL, d.max()
    assert list(a.series.columns) == list(b.series.columns)
    for col in [k for k in b.series.columns if k.startswith("wall_")]:
        assert np.max(np.abs(a.series[col].values - b.series[col].values)) <= FORCE_ATOL, col
    assert (a.series.n_contacts.values == b.series.n_contacts.values).all()
    assert b.series.n_contacts.max() >= (2 if name == "tilted_servo" else 1)     # the disc met the wall(s)
    ca, cb = a.contacts[a.contacts.j < 0], b.contacts[b.contacts.j < 0]
    mm = ca.merge(cb, on=["snapshot", "i", "j"], suffixes=("_l", "_r"))
    assert len(mm) == len(ca) == len(cb) > 0
    for col, tol in (("nx", 1e-9), ("ny", 1e-9), ("fn", FORCE_ATOL), ("ft", FORCE_ATOL)):
        assert np.max(np.abs(mm[col + "_l"] - mm[col + "_r"])) <= tol, col
    w = b.series.w_walls.values
    assert np.max(np.abs(a.series.w_walls.values - w)) <= 1e-9 * max(1.0, np.max(np.abs(w))) + 1e-12
    if name == "rotating_segment":          # the strict reader: a rotating wall's torque column is required
        assert a.meta["walls"][0]["rotates"] is True and a.meta["walls"][0]["shape"] == "segment"
        eng = tmp_path / "bad" / "engine"
        shutil.copytree(tmp_path / "lig" / "engine", eng)
        lines = (eng / "lig_series.csv").read_text().splitlines()
        col = lines[0].split(",").index("w0_tq")
        (eng / "lig_series.csv").write_text("\n".join(",".join(f for i, f in enumerate(line.split(",")) if i != col)
                                                     for line in lines) + "\n")
        (tmp_path / "bad" / "case.toml").write_text((tmp_path / "lig" / "case.toml").read_text())
        with pytest.raises(ResultError, match="no column w0_tq"):
            read_liggghts(c, eng, tmp_path / "bad", {})
