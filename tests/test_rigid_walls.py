"""pymunk (adapters/rigid/) with the walls of issue 15: planes at any angle, finite segments, rotating walls.

Rigid-contact checks with known answers (scope 'any', the Python API's way past the specimen-only refusal):
a disc resting in a V of two segments (the wall forces balance m g), a disc meeting a segment's end point
(normal along E - c, its normal velocity stopped), a disc carried by a rotating frictional segment (no slip
at the contact against the surface velocity v_w(Q) = omega x (Q - centre); the torque and angle columns),
a disc on a frictional incline (rolling at 2/3 g sin(theta) where tan(theta) <= 3 mu, sliding at
g (sin(theta) - mu cos(theta)) above), a servo segment held on its line, and the refusals. About 10 s.
"""
import math

import numpy as np
import pytest

import pymunk  # noqa: F401  (a project dependency: never skipped)

from adapters.rigid import PymunkAdapter
from reference_dem.case import case_from_dict
from reference_dem.errors import UnsupportedEffectError
from reference_dem.results import load_run

RHO, T, R, G = 2650.0, 0.01, 0.01, 9.81
M = RHO * math.pi * R * R * T


def case(particles, walls, effects=None, dt=1e-5, duration=0.01, every=10, snap=10, stages=None, name="rw"):
    eff = {"normal_spring": {"kn": 1.0e5}}
    eff.update(effects or {})
    return case_from_dict({
        "case": {"name": name}, "geometry": {"thickness": T}, "material": {"density": RHO},
        "particles": {"list": list(particles)}, "walls": list(walls), "effects": eff, "time": {"dt": dt},
        "output": {"series_every": every, "snapshot_every": snap},
        "stages": stages or [{"name": "run", "duration": duration}]})


def run_any(c, out, **opts):
    PymunkAdapter().run(c, out, scope="any", **opts)
    return load_run(out)


def frictional(phi_wall, phi=0.0):
    return {"tangential_spring": {"kt": 1.0e5}, "coulomb": {"phi_deg": phi, "wall_phi_deg": phi_wall},
            "gravity": {"g": G}}


def last(run):
    return run.snapshot(int(run.snapshots.snapshot.iloc[-1]))


# ----------------------------------------------------------------------------- segments at any angle
def test_disc_resting_in_a_v_of_segments_balances_its_weight(tmp_path):
    """Two frictionless segments at +-30 deg meeting at the origin: the disc rests on both interiors, each wall
    takes m g / (2 cos 30) along its own normal, the two together m g downwards."""
    c30, s30, L = math.cos(math.radians(30)), math.sin(math.radians(30)), 0.1
    c = case([{"x": 0.0, "y": R / c30 + 1e-7, "r": R}],
             [{"name": "left", "shape": "segment", "ends": [[-L * c30, L * s30], [0.0, 0.0]]},
              {"name": "right", "shape": "segment", "ends": [[0.0, 0.0], [L * c30, L * s30]]}],
             effects={"gravity": {"g": G}}, duration=0.02, every=100, snap=500)
    run = run_any(c, tmp_path / "v")
    s = run.series.iloc[-1]
    f = M * G / (2 * c30)
    assert (s.wall_left_fx, s.wall_left_fy) == pytest.approx((-f * s30, -f * c30), rel=1e-9)
    assert (s.wall_right_fx, s.wall_right_fy) == pytest.approx((f * s30, -f * c30), rel=1e-9)
    assert s.wall_left_fy + s.wall_right_fy == pytest.approx(-M * G, rel=1e-12)
    p, k = last(run)
    assert p.x.iloc[0] == pytest.approx(0.0, abs=1e-15 * R)
    # contacts.csv: each contact's own normal, disc -> wall (-n of each segment), on its interior
    k = k.sort_values("j")
    assert k.nx.tolist() == pytest.approx([s30, -s30], abs=1e-12)
    assert k.ny.tolist() == pytest.approx([-c30, -c30], abs=1e-12)
    # the segments' ends A in series.csv and meta.json's walls (shape, end) as the reference writes them
    assert (s.wall_left_x, s.wall_left_y, s.wall_right_x, s.wall_right_y) == (-L * c30, L * s30, 0.0, 0.0)
    assert run.meta["walls"][0]["shape"] == "segment" and run.meta["walls"][0]["end"] == [0.0, 0.0]


def test_disc_beyond_a_segment_end_touches_the_end_point(tmp_path):
    """A disc approaching the end B of a segment from beyond it, at 50 deg above the segment's line: the contact
    normal is along B - c (not the segment's normal), the impact (plastic) stops the velocity along it and
    leaves the tangential one."""
    a = math.radians(50.0)
    u = np.array([math.cos(a), math.sin(a)])
    t = np.array([-u[1], u[0]])
    c0, v0 = (R + 2e-6) * u, -0.1 * u + 0.03 * t                 # B = (0, 0)
    c = case([{"x": c0[0], "y": c0[1], "r": R, "vx": v0[0], "vy": v0[1]}],
             [{"name": "seg", "shape": "segment", "ends": [[-0.1, 0.0], [0.0, 0.0]]}], duration=0.0002, every=1, snap=1)
    run = run_any(c, tmp_path / "end")
    hit = None
    for snap in run.snapshots.snapshot:
        p, k = run.snapshot(int(snap))
        if len(k) and hit is None:
            hit = int(snap)
            d = np.array([p.x.iloc[0], p.y.iloc[0]])              # c - B
            d /= np.hypot(*d)
            assert (k.nx.iloc[0], k.ny.iloc[0]) == pytest.approx(tuple(-d), abs=1e-12)
            assert k.fn.iloc[0] > 0 and k.ft.iloc[0] == 0.0
            assert np.hypot(k.nx.iloc[0] + 0.0, k.ny.iloc[0] - (-1.0)) > 0.5     # not the segment's normal (0, 1)
    assert hit is not None
    p, _ = run.snapshot(hit + 1)                                   # after the impact (no force since)
    v = np.array([p.vx.iloc[0], p.vy.iloc[0]])
    assert v @ d == pytest.approx(0.0, abs=1e-9)
    assert v @ np.array([-d[1], d[0]]) == pytest.approx(v0 @ np.array([-d[1], d[0]]), rel=1e-3)


# ----------------------------------------------------------------------------- rotating walls
def test_rotating_frictional_segment_carries_a_disc(tmp_path):
    """A horizontal segment tangent to a circle of radius 1 m about its rotation centre (0, -1), omega = 0.1 rad/s:
    under the disc its surface moves at U = -omega (Qy - cy) ~ -0.1 m/s. Friction carries the disc: once it rolls,
    its contact point moves with v_w(Q) = omega x (Q - centre) (no slip: 1e-6 U), v = U/3 and omega r = 2U/3 (a
    disc dropped on a belt); series.csv has the wall's angle omega t and the torque (Q - c) x F_w of the step."""
    Rd, w = 1.0, 0.1
    c = case([{"x": 0.0, "y": R + 1e-7, "r": R}],
             [{"name": "belt", "shape": "segment", "ends": [[-0.2, 0.0], [0.2, 0.0]], "motion": "rotate",
               "centre": [0.0, -Rd], "omega": w}],
             effects=frictional(30.0), duration=0.02, every=100, snap=100)
    run = run_any(c, tmp_path / "belt", series_force="step")
    U = -w * Rd
    centre = np.array([0.0, -Rd])
    for snap in run.snapshots.snapshot[8:]:                       # rolling from t ~ U/(3 mu g) = 5.9 ms on
        p, k = run.snapshot(int(snap))
        assert len(k) == 1
        cc = np.array([p.x.iloc[0], p.y.iloc[0]])
        n = np.array([k.nx.iloc[0], k.ny.iloc[0]])
        tt = np.array([-n[1], n[0]])
        q = cc + (R - k.overlap.iloc[0]) * n                       # the contact point on the wall
        v_wall = w * np.array([-(q[1] - centre[1]), q[0] - centre[0]])
        v_disc = np.array([p.vx.iloc[0], p.vy.iloc[0]]) + p.omega.iloc[0] * np.array([-(q - cc)[1], (q - cc)[0]])
        assert abs((v_disc - v_wall) @ tt) < 1e-6 * abs(U)
        assert p.vx.iloc[0] / U == pytest.approx(1 / 3, rel=0.01)
        assert p.omega.iloc[0] * R / U == pytest.approx(2 / 3, rel=0.01)
        row = run.series[run.series.step == int(run.snapshots.step[run.snapshots.snapshot == snap].iloc[0])].iloc[0]
        f = k.fn.iloc[0] * n + k.ft.iloc[0] * tt                   # force of the disc on the wall
        assert (row.wall_belt_fx, row.wall_belt_fy) == pytest.approx(tuple(f), rel=1e-9)
        torque = (q - centre)[0] * f[1] - (q - centre)[1] * f[0]
        assert row.wall_belt_torque == pytest.approx(torque, rel=1e-6)
        assert row.wall_belt_angle == pytest.approx(w * row.t, rel=1e-12)
        # the end A turned about the centre by omega t
        ca, sa = math.cos(w * row.t), math.sin(w * row.t)
        assert (row.wall_belt_x, row.wall_belt_y) == pytest.approx((-0.2 * ca - Rd * sa, -0.2 * sa + Rd * ca - Rd),
                                                                    abs=1e-12)
    assert run.meta["walls"][0]["rotates"] is True


def test_rotated_segment_state_then_servo_along_its_turned_normal(tmp_path):
    """Stage 1 turns a segment by 30 deg about its middle (save_state: shape, end, angle, the turned normal);
    stage 2 servo-drives it, with no disc in reach, along the turned normal: the end A moves along it."""
    w, dur = math.radians(30.0) / 0.01, 0.01
    c = case([{"x": 0.0, "y": 0.5, "r": R}],
             [{"name": "arm", "shape": "segment", "ends": [[-0.1, 0.0], [0.1, 0.0]]}],
             stages=[{"name": "turn", "duration": dur, "save_state": True,
                      "walls": {"arm": {"motion": "rotate", "centre": [0.0, 0.0], "omega": w}}},
                     {"name": "push", "duration": 0.005,
                      "walls": {"arm": {"motion": "servo", "target_force": 10.0, "gain": 1e-3, "v_max": 0.01}}}],
             every=100, snap=0)
    run = run_any(c, tmp_path / "arm")
    import json
    st = json.loads((tmp_path / "arm" / "state_turn.json").read_text())
    wall = st["walls"][0]
    c30, s30 = math.cos(math.radians(30)), math.sin(math.radians(30))
    assert wall["shape"] == "segment" and wall["angle"] == pytest.approx(math.radians(30.0), rel=1e-12)
    assert wall["point"] == pytest.approx([-0.1 * c30, -0.1 * s30], abs=1e-12)
    assert wall["end"] == pytest.approx([0.1 * c30, 0.1 * s30], abs=1e-12)
    assert wall["normal"] == pytest.approx([-s30, c30], abs=1e-12)
    s = run.series
    a0 = s[s.stage == "push"].iloc[0]
    a1 = s.iloc[-1]
    moved = np.array([a1.wall_arm_x - a0.wall_arm_x, a1.wall_arm_y - a0.wall_arm_y])
    assert np.hypot(*moved) > 0.8 * 0.01 * 0.004          # v_max for most of the stage
    assert abs(moved @ np.array([c30, s30])) < 1e-12 * np.hypot(*moved) + 1e-15
    assert moved @ np.array([-s30, c30]) > 0
    assert a1.wall_arm_angle == pytest.approx(math.radians(30.0), rel=1e-12)


def test_implicit_servo_segment_holds_its_line_against_friction(tmp_path):
    """An implicit servo wall is a body of mass dt/G: a frictional contact would push it sideways within the solve
    (a tangential velocity mu N dt / (dt/G) = 5.8e-4 m/s here) unless the GrooveJoint holds it on its line."""
    from adapters.rigid import RigidSim
    servo = {"motion": "servo", "target_force": 1.0, "gain": 1e-3, "v_max": 0.1}
    c = case([{"x": 0.0, "y": R, "r": R, "vx": 0.05}],
             [{"name": "floor", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
              dict({"name": "top", "shape": "segment", "ends": [[0.05, 2 * R + 1e-7], [-0.05, 2 * R + 1e-7]]},
                   **servo)],
             effects=frictional(30.0))
    sim = RigidSim(c)
    sim.advance(20)                                   # the top touches at step 11; the disc slides under it
    assert abs(sim.wforce[1, 0]) == pytest.approx(math.tan(math.radians(30.0)) * abs(sim.wforce[1, 1]), rel=1e-9)
    vx, vy = sim.walls[1].velocity
    assert abs(vx) < 1e-15                            # (without the joint: 5.8e-4 m/s)


# ----------------------------------------------------------------------------- a disc on a frictional incline
@pytest.mark.parametrize("theta_deg,shape", [(20.0, "segment"), (40.0, "plane")])
def test_disc_on_a_frictional_incline_rolls_or_slides(tmp_path, theta_deg, shape):
    """mu = tan(10 deg): tan(20 deg) <= 3 mu rolls without slip at a = 2/3 g sin(theta) (friction m g sin/3);
    tan(40 deg) > 3 mu slides at g (sin - mu cos), spinning up at alpha R = 2 mu g cos(theta)."""
    th, mu = math.radians(theta_deg), math.tan(math.radians(10.0))
    n, d = (-math.sin(th), math.cos(th)), (math.cos(th), math.sin(th))
    wall = ({"name": "slope", "point": [0.0, 0.0], "normal": list(n)} if shape == "plane" else
            {"name": "slope", "shape": "segment", "ends": [[-0.5 * d[0], -0.5 * d[1]], [0.2 * d[0], 0.2 * d[1]]]})
    c = case([{"x": n[0] * (R + 1e-9), "y": n[1] * (R + 1e-9), "r": R}], [wall], effects=frictional(10.0),
             duration=0.05, every=100, snap=1000)
    run = run_any(c, tmp_path / "incline", series_force="step")
    t, v, om = [], [], []
    for snap in run.snapshots.snapshot[1:]:
        p, _ = run.snapshot(int(snap))
        t.append(float(run.snapshots.t[run.snapshots.snapshot == snap].iloc[0]))
        v.append(p.vx.iloc[0] * d[0] + p.vy.iloc[0] * d[1])
        om.append(p.omega.iloc[0])
    a, alpha = np.polyfit(t, v, 1)[0], np.polyfit(t, om, 1)[0]
    rolls = math.tan(th) <= 3 * mu
    assert rolls == (theta_deg == 20.0)
    expect = 2 / 3 * G * math.sin(th) if rolls else G * (math.sin(th) - mu * math.cos(th))
    assert -a == pytest.approx(expect, rel=1e-9)
    assert alpha * R == pytest.approx(-a if rolls else 2 * mu * G * math.cos(th), rel=1e-9)
    s = run.series.iloc[-1]
    f = np.array([s.wall_slope_fx, s.wall_slope_fy])
    friction = M * G * math.sin(th) / 3 if rolls else mu * M * G * math.cos(th)
    assert f @ np.array(n) == pytest.approx(-M * G * math.cos(th), rel=1e-9)
    assert f @ np.array(d) == pytest.approx(-friction, rel=1e-9)


def test_lever_is_the_radius_at_an_overlap(tmp_path):
    """Chipmunk puts the contact point on the disc at c + R n: a disc rolling at a frozen 2 % overlap still rolls
    at 2/3 g sin(theta) (a lever R - overlap/2 would give 0.6622, R - overlap 0.6576)."""
    th = math.radians(20.0)
    n, d = (-math.sin(th), math.cos(th)), (math.cos(th), math.sin(th))
    dist = 0.98 * R
    c = case_from_dict({
        "case": {"name": "lever"}, "geometry": {"thickness": T}, "material": {"density": RHO},
        "particles": {"list": [{"x": n[0] * dist, "y": n[1] * dist, "r": R}], "overlap_tolerance": 0.05},
        "walls": [{"name": "slope", "point": [0.0, 0.0], "normal": list(n)}],
        "effects": {"normal_spring": {"kn": 1.0e5}, **frictional(30.0)}, "time": {"dt": 1e-5},
        "output": {"series_every": 100, "snapshot_every": 500}, "stages": [{"name": "roll", "duration": 0.01}]})
    run = run_any(c, tmp_path / "lever")
    p0, _ = run.snapshot(1)
    p1, k = last(run)
    t0, t1 = run.snapshots.t.iloc[1], run.snapshots.t.iloc[-1]
    a = ((p1.vx.iloc[0] - p0.vx.iloc[0]) * d[0] + (p1.vy.iloc[0] - p0.vy.iloc[0]) * d[1]) / (t1 - t0)
    assert k.overlap.iloc[0] == pytest.approx(0.02 * R, rel=1e-6)
    assert -a == pytest.approx(2 / 3 * G * math.sin(th), rel=1e-9)


def test_disc_past_the_reach_of_a_plane_fails_the_run(tmp_path):
    """An infinite plane is a pymunk Segment 20 domain sizes long (here 0.5 m either side of its point): a disc
    that slides beyond it, still on the plane's line, fails the run (the reference would still hold it)."""
    from reference_dem.errors import EngineFailedError
    c = case([{"x": 0.0, "y": R, "r": R, "vx": 10.0}], [{"name": "floor", "point": [0.0, 0.0], "normal": [0.0, 1.0]}],
             effects={"gravity": {"g": G}}, dt=1e-4, duration=0.06, every=10, snap=0)
    with pytest.raises(EngineFailedError, match="along wall 'floor'"):
        run_any(c, tmp_path / "far")


# ----------------------------------------------------------------------------- refusals
def test_walls_of_issue_15_are_accepted_and_other_reasons_all_named():
    """Segments, rotation, frictional and servo walls are represented: no refusal; a case adding cohesion and
    tension names both (and, in the default scope, the missing [specimen]) in one error, before writing."""
    walls = [{"name": "floor", "point": [0.0, 0.0], "normal": [-0.5, math.sqrt(3) / 2]},
             {"name": "drum", "shape": "segment", "ends": [[-0.1, 0.1], [0.1, 0.1]], "normal": [0.0, -1.0],
              "motion": "rotate", "centre": [0.0, 0.0], "omega": 1.0}]
    ok = case([{"x": 0.0, "y": 0.05, "r": R}], walls, effects=frictional(20.0, 25.0),
              stages=[{"name": "a", "duration": 0.001},
                      {"name": "b", "duration": 0.001, "walls": {"drum": {"motion": "servo", "target_force": 1.0,
                                                                        "gain": 1e-3, "v_max": 0.01}}}])
    assert PymunkAdapter().refusals(ok, scope="any") == []
    bad = case([{"x": 0.0, "y": 0.05, "r": R}], walls,
               effects={"normal_spring": {"kn": 1.0e5, "tension": "allow"}, "tangential_spring": {"kt": 1.0e5},
                        "coulomb": {"phi_deg": 25.0, "wall_phi_deg": 20.0, "cohesion": 0.01}})
    with pytest.raises(UnsupportedEffectError) as err:
        PymunkAdapter().check(bad)
    msg = str(err.value)
    assert "cohesion" in msg and "tension" in msg and "[specimen]" in msg
    assert "drum" not in msg and "segment" not in msg
