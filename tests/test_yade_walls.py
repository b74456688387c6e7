"""YADE's walls at any angle, segments, rotating walls (adapters/yade_walls.py): the script keeps utils.wall for
axis-aligned planes and makes every wall a box of zero thickness otherwise; each scene runs on YADE and on the
reference from the same case and agrees to rounding; refusals name every reason at once.

The reference runs in ``conventions=yade``, which keeps those that apply to the case
(``reference_dem.conventions.for_case``): for box walls not ``wall_lever_full_overlap`` (a box's contact point is
the middle of the overlap: lever R - overlap/2, the reference's own), and where a wall rotates
``wall_velocity_mid_overlap``; at motion switches ``wall_work_at_switch``. The isolating tests run the reference without a convention too and check that it then
differs from YADE by what the convention changes. Run time about 60 s (each YADE run 2-6 s)."""
import copy
import dataclasses
import math

import numpy as np
import pytest

from adapters import get_adapter, run_into
from adapters.yade import script
from adapters.yade_walls import frames, uses_boxes
from reference_dem.case import case_from_dict
from reference_dem.conventions import CONVENTIONS, of_engine
from reference_dem.errors import UnsupportedEffectError
from reference_dem.results import load_run
from tests.engine_cases import CONTACT, FRICTION, case_dict, on_floor
from tests.helpers import require

R_MIN = 0.01
EPS = float(np.finfo(float).eps)   # positions agree within the rounding budget eps X k (X the largest coordinate,
                                   # k the steps), as crossdem compare classes "rounding"; measured 0 to 2e-12 r_min
RTOL_SERIES = 1e-11           # wall forces, torques and energy terms, relative to the largest value
BOX_CONVENTIONS = "yade"          # the reference keeps those of YADE's conventions that apply to the case
# a rotating box wall's velocity and torque at the middle of the overlap (YADE's contact point), not at Q on the
# wall; only frictional walls see it
MID_OVERLAP = "wall_velocity_mid_overlap"
EXPLAINED = 1e-2                 # without a convention the reference differs from YADE by what it changes, to 1 %
ENERGY_TERMS = ("w_walls", "d_dashpot", "d_slip", "e_spring_n", "e_kin_rot")


def _effects(phi_w):
    e = copy.deepcopy({**CONTACT, **FRICTION, "gravity": {"g": 9.81}})
    e["coulomb"]["wall_phi_deg"] = phi_w
    return e


def tilted(phi_w):
    """A spinning disc thrown onto a floor tilted at 30 deg."""
    th = math.radians(30.0)
    n = [-math.sin(th), math.cos(th)]
    d = case_dict("tilted", [{"x": n[0] * 0.0102, "y": n[1] * 0.0102, "r": R_MIN, "vx": 0.1, "vy": -0.05,
                              "omega": 3.0}], _effects(phi_w),
                  walls=[{"name": "slope", "point": [0.0, 0.0], "normal": n}], duration=0.03, dt=2e-5)
    d["output"] = {"series_every": 50, "snapshot_every": 250}
    return d


def ledge():
    """A frictional segment: one disc falls past its end B and slides over the end point, one lands inside."""
    d = case_dict("ledge", [{"x": 0.0505, "y": 0.0115, "r": R_MIN, "vx": 0.05},
                            {"x": -0.02, "y": 0.0103, "r": R_MIN, "vx": -0.05, "omega": 2.0}], _effects(10.0),
                  walls=[{"name": "ledge", "shape": "segment", "ends": [[-0.05, 0.0], [0.05, 0.0]]}],
                  duration=0.06, dt=2e-5)
    d["output"] = {"series_every": 50, "snapshot_every": 250}
    return d


def paddle(phi_w):
    """Two discs dropped on a segment rotating at 2 rad/s about its middle."""
    d = case_dict("paddle", [{"x": 0.02, "y": 0.0105, "r": R_MIN}, {"x": -0.03, "y": 0.0104, "r": R_MIN}],
                  _effects(phi_w),
                  walls=[{"name": "paddle", "shape": "segment", "ends": [[-0.06, 0.0], [0.06, 0.0]],
                          "motion": "rotate", "centre": [0.0, 0.0], "omega": 2.0}], duration=0.04, dt=2e-5)
    d["output"] = {"series_every": 50, "snapshot_every": 250}
    return d


def _both(tmp_path, d, conventions=BOX_CONVENTIONS):
    require("yade")
    c = case_from_dict(d)
    run_into("yade", c, tmp_path / "yade")
    run_into("reference", c, tmp_path / "ref", conventions=conventions)
    return c, load_run(tmp_path / "yade"), load_run(tmp_path / "ref")


def _assert_same(y, r, what, energies=True):
    py, pr = y.particles, r.particles
    assert len(py) == len(pr) and np.array_equal(py.snapshot.to_numpy(), pr.snapshot.to_numpy()), what
    d = np.hypot(py.x.to_numpy() - pr.x.to_numpy(), py.y.to_numpy() - pr.y.to_numpy())
    budget = EPS * max(np.abs(pr.x.to_numpy()).max(), np.abs(pr.y.to_numpy()).max()) * r.series.step.iloc[-1]
    assert d.max() <= budget, (what, "position", d.max() / R_MIN, budget / R_MIN)
    w = np.abs(py.omega.to_numpy() - pr.omega.to_numpy())
    assert w.max() <= RTOL_SERIES * max(np.abs(pr.omega.to_numpy()).max(), 1.0), (what, "omega", w.max())
    assert list(y.series.columns) == list(r.series.columns), what
    for col in r.series.columns:
        if col.startswith("wall_") or (energies and col in ENERGY_TERMS):
            a, b = y.series[col].to_numpy(float), r.series[col].to_numpy(float)
            assert np.abs(a - b).max() <= RTOL_SERIES * np.abs(b).max() + 1e-15, (what, col, np.abs(a - b).max())


def staged():
    """A servo-held tilted segment lid on a disc, and a segment under another disc that moves, turns, then rests."""
    th = math.radians(20.0)
    cx, cy = 0.03 - math.sin(th) * 0.0101, 0.0104 + math.cos(th) * 0.0101          # the lid's middle
    lid = {"name": "lid", "shape": "segment", "normal": [math.sin(th), -math.cos(th)],
           "ends": [[cx - 0.015 * math.cos(th), cy - 0.015 * math.sin(th)],
                    [cx + 0.015 * math.cos(th), cy + 0.015 * math.sin(th)]]}
    d = case_dict("staged", [{"x": 0.0, "y": 0.0102, "r": R_MIN}, {"x": 0.03, "y": 0.0104, "r": R_MIN}], _effects(0.0),
                  walls=[{"name": "floor", "point": [0.0, 0.0], "normal": [0.0, 1.0]}, lid,
                         {"name": "arm", "shape": "segment", "ends": [[0.02, 0.0], [0.06, 0.0]]}], dt=2e-5)
    d["output"] = {"series_every": 25, "snapshot_every": 250}
    d["stages"] = [
        {"name": "a", "duration": 0.01, "walls": {
            "arm": {"motion": "velocity", "velocity": [0.0, 0.05]},
            "lid": {"motion": "servo", "target_force": 0.3, "gain": 0.05, "v_max": 0.1}}},
        {"name": "b", "duration": 0.015,
         "walls": {"arm": {"motion": "rotate", "centre": [0.02, 0.0005], "omega": 3.0}}},
        {"name": "c", "duration": 0.005, "walls": {"arm": {"motion": "fixed"}, "lid": {"motion": "fixed"}}}]
    return d


# ----------------------------------------------------------------------------- the script (no YADE needed)
def test_axis_aligned_planes_keep_utils_wall_and_anything_else_makes_boxes():
    s = script(case_from_dict(on_floor()))
    assert "utils.wall(" in s and "utils.box" not in s and "Ig2_Wall_Sphere_ScGeom" in s
    for d in (tilted(0.0), ledge(), paddle(0.0)):
        c = case_from_dict(d)
        s = script(c)
        assert uses_boxes(c) and "utils.box(" in s and "utils.wall(" not in s, c.name
        assert "Ig2_Box_Sphere_ScGeom()" in s and "Bo1_Box_Aabb()" in s, c.name
    assert "('rotate', 0.0, 0.0, 2.0)" in script(case_from_dict(paddle(0.0)))


def test_box_frames_put_each_wall_on_its_line_with_its_normal():
    th = math.radians(30.0)
    seg = {"name": "s", "shape": "segment",
           "ends": [[0.1, 0.2], [0.1 + 0.04 * math.cos(th), 0.2 + 0.04 * math.sin(th)]],
           "normal": [math.sin(th), -math.cos(th)]}                 # the right of A->B: nsign -1
    d = tilted(0.0)
    d["walls"].append(seg)
    c = case_from_dict(d)
    for w, (cx, cy, hl, ang, sign, off) in zip(c.walls, frames(c)):
        ex, ey = math.cos(ang), math.sin(ang)
        n = (-sign * ey, sign * ex)                                 # nsign x local y
        assert n == pytest.approx(w.normal, abs=1e-15), w.name
        assert (cx - off * ex, cy - off * ey) == pytest.approx(w.point, abs=1e-15), w.name
        if w.shape == "segment":
            assert (cx + hl * ex, cy + hl * ey) == pytest.approx(w.end, abs=1e-15) and sign == -1
        else:
            assert hl >= 1e4 and off == 0.0


def test_series_of_a_rotating_wall_has_its_angle_and_torque_after_its_four_columns():
    from adapters.yade_reader import rotating_indices, series_columns
    c = case_from_dict(staged())
    assert rotating_indices(c) == (2,)
    cols = series_columns(3, rotating_indices(c))
    assert cols[3:11] == [f"w{k}_{q}" for k in range(2) for q in ("x", "y", "fx", "fy")]
    assert cols[11:17] == ["w2_x", "w2_y", "w2_fx", "w2_fy", "w2_angle", "w2_torque"] and cols[17] == "n_contacts"
    assert "ROT_CENTRE = [None, None, (0.02, 0.0005)]" in script(c)


# ----------------------------------------------------------------------------- YADE against the reference
def _distance(a, b) -> float:
    """The largest disc distance between two runs over every snapshot, in r_min."""
    pa, pb = a.particles, b.particles
    return float(np.hypot(pa.x.to_numpy() - pb.x.to_numpy(), pa.y.to_numpy() - pb.y.to_numpy()).max()) / R_MIN


def _without(tmp_path, c, name, *drop):
    """The reference in YADE's conventions for the case, less ``drop``."""
    run_into("reference", c, tmp_path / name,
             conventions=",".join(n for n in of_engine("yade", c) if n not in drop) or "none")
    return load_run(tmp_path / name)


def _assert_explained(y, r, r_without, what, floor):
    """Without the convention the reference differs from YADE (by more than ``floor`` r_min) by what the convention
    changes in the reference itself, within EXPLAINED."""
    d, own = _distance(y, r_without), _distance(r, r_without)
    assert d > floor and d == pytest.approx(own, rel=EXPLAINED), (what, d, own)


@pytest.mark.parametrize("phi_w", [0.0, 20.0], ids=["frictionless", "frictional"])
def test_disc_on_a_tilted_plane_matches_the_reference(tmp_path, monkeypatch, phi_w):
    c, y, r = _both(tmp_path, tilted(phi_w))
    assert "wall_lever_full_overlap" not in r.meta["conventions"]          # boxes: not utils.wall's lever
    _assert_same(y, r, f"tilted plane, wall_phi {phi_w}")
    assert (np.abs(r.series.wall_slope_fx.to_numpy()) > 0.1).any()       # the plane pushed along x: tilted
    if phi_w > 0:
        assert abs(r.particles.omega.iloc[-1] - 3.0) > 1.0                 # the wall's friction changed the spin
        # utils.wall's lever R - overlap applied to the box would be off by what it changes (measured 2.0e-4 r_min)
        lever = CONVENTIONS["wall_lever_full_overlap"]
        monkeypatch.setitem(CONVENTIONS, "wall_lever_full_overlap", dataclasses.replace(lever, applies=None))
        run_into("reference", c, tmp_path / "unscoped", conventions="yade")
        u = load_run(tmp_path / "unscoped")
        assert "wall_lever_full_overlap" in u.meta["conventions"]
        _assert_explained(y, r, u, "utils.wall's lever on a box", 1e-5)


def test_segment_interior_and_end_point_match_the_reference(tmp_path):
    c, y, r = _both(tmp_path, ledge())
    _assert_same(y, r, "segment interior and end point")
    last = r.particles[r.particles.snapshot == r.particles.snapshot.max()]
    assert last.x.iloc[0] > 0.053 and last.y.iloc[0] < R_MIN - 1e-3    # slid over the end point B, below the line
    cons = r.contacts[r.contacts.j < 0]
    assert (np.abs(cons.nx.to_numpy()) > 0.05).any()                   # an end-point contact: its own normal


def test_rotating_segment_matches_the_reference(tmp_path):
    c, y, r = _both(tmp_path, paddle(0.0))
    _assert_same(y, r, "rotating segment, frictionless")
    ser = r.series
    assert ser.wall_paddle_angle.iloc[-1] == pytest.approx(2.0 * 0.04, rel=1e-12)
    assert np.abs(ser.wall_paddle_torque.to_numpy()).max() > 1e-3


def test_rotating_segment_sweeps_into_a_disc_at_rest(tmp_path):
    """A disc outside the segment's first bound: YADE's collider must see the box turn (it runs every step when a
    wall rotates; with its stride the turned box kept its old bound and passed through the disc)."""
    a = math.radians(45.0)
    d = case_dict("sweep", [{"x": 0.045 * math.cos(a), "y": 0.045 * math.sin(a), "r": R_MIN}],
                  copy.deepcopy({**CONTACT, **FRICTION}),
                  walls=[{"name": "paddle", "shape": "segment", "ends": [[-0.06, 0.0], [0.06, 0.0]],
                          "motion": "rotate", "centre": [0.0, 0.0], "omega": 2.0}], duration=0.35, dt=2e-5)
    d["output"] = {"series_every": 100, "snapshot_every": 1000}
    c, y, r = _both(tmp_path, d)
    _assert_same(y, r, "a rotating segment sweeps into a disc")
    assert np.abs(r.series.wall_paddle_fy.to_numpy()).max() > 0.1           # it hit the disc


def test_frictional_rotating_segment_matches_in_the_mid_overlap_convention(tmp_path):
    """Measured: 1.6e-15 r_min in the convention, 3.5e-5 r_min (spin 4.8e-3 rad/s, wall fx 2.1e-4 N) without."""
    c, y, r = _both(tmp_path, paddle(20.0))
    assert MID_OVERLAP in r.meta["conventions"]
    _assert_same(y, r, "rotating segment, frictional")
    _assert_explained(y, r, _without(tmp_path, c, "without", MID_OVERLAP), "mid-overlap contact point", 1e-6)


def test_first_stage_rotation_starts_as_yades(tmp_path):
    """A paddle the [[walls]] hold fixed and the only stage turns, a disc resting on it: YADE's script sets the
    wall's angVel and vel before the first step, so F(0) sees the wall move (start_stage_walls). Measured: 6.9e-16
    r_min; without the convention 1.5e-4 r_min and 0.2 N (Cn omega x) on the wall at step 0."""
    d = paddle(20.0)
    d["walls"][0] = {"name": "paddle", "shape": "segment", "ends": [[-0.06, 0.0], [0.06, 0.0]]}
    d["particles"]["list"] = [{"x": 0.02, "y": 0.0099, "r": R_MIN}, {"x": -0.03, "y": 0.0104, "r": R_MIN}]
    d["particles"]["overlap_tolerance"] = 0.05
    d["stages"][0].update(duration=0.02, walls={"paddle": {"motion": "rotate", "centre": [0.0, 0.0], "omega": 2.0}})
    c, y, r = _both(tmp_path, d)
    # energies from the second row: at t = 0 the reference's d_dashpot is its start credit of the discs' dashpot
    # power (0.5 dt F_d(0).v(0), 5e-10 J here), YADE's 0
    _assert_same(y, r, "first-stage rotation", energies=False)
    for col in ENERGY_TERMS:
        a, b = y.series[col].to_numpy(float)[1:], r.series[col].to_numpy(float)[1:]
        assert np.abs(a - b).max() <= RTOL_SERIES * np.abs(b).max() + 1e-15, col
    w = _without(tmp_path, c, "without", "start_stage_walls")
    _assert_explained(y, r, w, "first-stage rotation at F(0)", 1e-5)
    assert w.series.wall_paddle_fy.iloc[0] - y.series.wall_paddle_fy.iloc[0] == pytest.approx(5.0 * 2.0 * 0.02,
                                                                                             rel=1e-9)


def test_rolling_resistance_against_a_rotating_segment_matches_the_reference(tmp_path):
    """YADE's mRtype 1 moment uses angVel1 - angVel2, the wall body's spin included, and puts the couple on the wall
    (ViscoelasticPM.cpp computeForceTorqueViscEl), as the reference (w_i - omega_w). Measured 4.2e-15 r_min."""
    d = paddle(20.0)
    d["effects"]["rolling_resistance"] = {"mu_r": 1e-4, "wall_mu_r": 1e-4, "model": "viscous",
                                          "normal_force": "total"}
    c, y, r = _both(tmp_path, d)
    _assert_same(y, r, "rolling resistance on a rotating segment")          # d_slip with the rolling half step
    assert np.abs(r.series.d_slip.to_numpy(float)).max() > 1e-7 and np.abs(r.series.wall_paddle_torque).max() > 1e-3


def test_servo_segment_and_motion_switches_match_the_reference(tmp_path):
    """Positions, wall forces, angle, torque and the energy account: at a motion switch YADE books half of the old
    motion's last step (convention wall_work_at_switch); without it the reference's w_walls is 2.8e-7 J below."""
    c, y, r = _both(tmp_path, staged())
    assert "wall_work_at_switch" in r.meta["conventions"]
    _assert_same(y, r, "servo segment, velocity -> rotate -> fixed")
    w = _without(tmp_path, c, "without", "wall_work_at_switch")
    assert _distance(w, r) == 0.0                                              # the account only
    gap = np.abs(y.series.w_walls.to_numpy(float) - w.series.w_walls.to_numpy(float)).max()
    assert gap > 1e-7 and gap > 1e3 * np.abs(y.series.w_walls.to_numpy(float) - r.series.w_walls.to_numpy(float)).max()
    ser = r.series
    assert np.abs(ser.wall_lid_fy.to_numpy()).max() > 0.2 and np.abs(ser.wall_arm_fy.to_numpy()).max() > 0.2
    assert ser.wall_arm_angle.iloc[-1] == pytest.approx(3.0 * 0.015, rel=1e-9)


# ----------------------------------------------------------------------------- refusals
def test_refusal_names_every_reason_at_once(tmp_path):
    d = paddle(20.0)
    d["effects"]["coulomb"]["cohesion"] = 0.5                                  # 1: no cohesion in ViscElPhys
    d["effects"]["normal_spring"]["form"] = "incremental"                      # 2: total overlap only
    d["effects"]["tangential_spring"]["lever"] = "radius"                       # 3: YADE's lever is R - overlap/2
    c = case_from_dict(d)
    out = tmp_path / "run"
    with pytest.raises(UnsupportedEffectError) as e:
        get_adapter("yade").run(c, out)
    msg = str(e.value)
    for word in ("cohesion", "incremental", "tangential_spring.lever = radius"):
        assert word in msg, (word, msg)
    assert not out.exists()
