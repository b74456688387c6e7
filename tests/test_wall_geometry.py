"""Wall geometry (issue 15, item 1): finite segments at any angle, their end points, rotating walls.

Hand-made configurations with known answers: the contact of a disc with a segment's interior, its end
points and its back side (overlap, normal, contact point); the force, lever and torque of such contacts in
the reference's step, and on a rotating segment the wall's velocity at the contact point, the direction
of the friction it drags the disc with and the torque about the centre. Then physics: a disc settled in
a V of two tilted segments carries its weight (force balance), a disc rolls down a frictional incline
(segment and plane) at 2/3 g sin(theta), the energy balance of a disc bouncing on a rotating segment is
second order in dt (with rolling resistance too), a paddle's tip finds a disc whatever the skin, a
rotating drum restarts byte for byte (history = continue); plane-only cases keep
their step (the goldens of tests/test_assemble.py pin the rest); bad input is refused by name.
Run time: 8 s with the compiled steps cached; from a cold cache 30 s of CPU (four steps to compile, one of
them cases/disc_on_wall.toml's: the effects are the same in every run, see ``effects()``).
"""
import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from reference_dem import assemble as asm
from reference_dem.case import case_from_dict, dump_toml, read_state
from reference_dem.engine import Simulation, run_protocol
from reference_dem.errors import CaseError
from reference_dem.restart import apply_state_walls
from reference_dem.results import series_columns
from reference_dem.stages import rotating_walls
from reference_dem.walls import segment_contact, turn

CASES = Path(__file__).resolve().parent.parent / "cases"
RTOL = 1e-12                 # the same arithmetic written out by hand
R, RHO, T = 0.01, 2650.0, 0.01
MASS = RHO * math.pi * R ** 2 * T


def case(discs, walls, effects=None, dt=2e-5, duration=0.01, stages=None, tol=0.3, **extra) -> dict:
    eff = {"normal_spring": {"kn": 1e4}} if effects is None else effects
    return {"case": {"name": "geometry"}, "geometry": {"thickness": T}, "material": {"density": RHO},
            "particles": {"list": discs, "overlap_tolerance": tol}, "walls": walls, "effects": eff,
            "time": {"dt": dt}, "stages": stages or [{"name": "s", "duration": duration}], **extra}


def segment(a, b, name="seg", **kw) -> dict:
    return {"name": name, "shape": "segment", "ends": [list(a), list(b)], **kw}


def effects(beta=0.0, wall_phi=60.0) -> dict:
    """One set of effects for every run here (one compiled step per wall plan: the values are run-time
    parameters; on planes it is cases/disc_on_wall.toml's); beta = 0 keeps the dashpots in the step but adds
    nothing (fn = Kn delta + 0 vn)."""
    return {"gravity": {"g": 9.81}, "normal_spring": {"kn": 1e4}, "dashpots": {"beta": beta},
            "tangential_spring": {"kt": 5e3},
            "coulomb": {"phi_deg": 30.0, "wall_phi_deg": wall_phi}}


FRICTION = effects()


# ----------------------------------------------------------------------------- the contact, by hand
A, B = np.array([0.0, 0.0]), np.array([2.0, 1.0])
M = np.array([-1.0, 2.0]) / math.sqrt(5.0)           # the left of A->B
U = (B - A) / math.sqrt(5.0)


def test_a_disc_over_a_segments_interior_touches_it_at_the_foot_of_the_perpendicular():
    foot = A + 0.4 * (B - A)
    c = foot + 0.3 * M
    delta, nx, ny, qx, qy = segment_contact(*c, 0.5, *A, *B)
    assert delta == pytest.approx(0.2, rel=RTOL)
    assert (nx, ny) == pytest.approx(tuple(-M), rel=RTOL)
    assert (qx, qy) == pytest.approx(tuple(foot), rel=RTOL, abs=1e-15)


def test_a_segment_is_two_sided_a_disc_behind_it_is_pushed_back_behind_it():
    foot = A + 0.7 * (B - A)
    delta, nx, ny, qx, qy = segment_contact(*(foot - 0.45 * M), 0.5, *A, *B)
    assert delta == pytest.approx(0.05, rel=1e-10)
    assert (nx, ny) == pytest.approx(tuple(M), rel=RTOL)
    assert (qx, qy) == pytest.approx(tuple(foot), rel=RTOL)


@pytest.mark.parametrize("end, out", [(A, -U), (B, U)])
def test_a_disc_meeting_an_edge_touches_the_end_point_along_c_minus_e(end, out):
    d = 0.3 * out + 0.2 * M                  # beyond the end, off the line: the normal is not the wall's
    c = end + d
    delta, nx, ny, qx, qy = segment_contact(*c, 0.5, *A, *B)
    dist = math.hypot(*d)
    assert delta == pytest.approx(0.5 - dist, rel=RTOL)
    assert (nx, ny) == pytest.approx(tuple(-d / dist), rel=RTOL)
    assert (qx, qy) == (end[0], end[1])
    assert abs(nx * M[0] + ny * M[1]) < 0.99     # differs from the segment's normal


def test_contact_force_normal_and_lever_on_a_tilted_segment_in_the_step():
    """One disc spinning against a segment at 30 deg: F = -Kn delta n on the disc, +that on the wall; the
    tangential spring's first increment Kt vt dt with the lever R and torque -R ft."""
    th = math.radians(30.0)
    a, b = (-0.1 * math.cos(th), -0.1 * math.sin(th)), (0.1 * math.cos(th), 0.1 * math.sin(th))
    m = np.array([-math.sin(th), math.cos(th)])
    c = 0.02 * np.array([math.cos(th), math.sin(th)]) + 0.9 * R * m
    sim = Simulation(case_from_dict(case([{"x": c[0], "y": c[1], "r": R, "omega": 3.0}], [segment(a, b)], FRICTION)))
    ct = sim.contacts_table()
    n, delta, fn, ft = np.array([ct["nx"][0], ct["ny"][0]]), ct["overlap"][0], ct["fn"][0], ct["ft"][0]
    assert ct["j"].tolist() == [-1] and n == pytest.approx(-m, rel=RTOL)
    assert delta == pytest.approx(0.1 * R, rel=1e-9) and fn == pytest.approx(1e4 * delta, rel=RTOL)
    t = np.array([-n[1], n[0]])
    lever = R
    assert ft == pytest.approx(5e3 * 2e-5 * (sim.vel[0] @ t + sim.omega[0] * lever), rel=RTOL)
    f_wall = fn * n + ft * t
    assert sim.force[0] == pytest.approx(-f_wall, rel=RTOL) and sim.wforce[0] == pytest.approx(f_wall, rel=RTOL)
    assert sim.torque[0] == pytest.approx(-lever * ft, rel=RTOL)


def test_contacts_csv_gives_the_contacts_own_normal_at_an_end_point():
    c = (0.1 + 0.006, 0.007)                    # beyond B = (0.1, 0) and above the line
    sim = Simulation(case_from_dict(case([{"x": c[0], "y": c[1], "r": R}], [segment((-0.1, 0.0), (0.1, 0.0))],
                                         FRICTION)))
    ct = sim.contacts_table()
    d = np.array(c) - (0.1, 0.0)
    assert (ct["nx"][0], ct["ny"][0]) == pytest.approx(tuple(-d / np.hypot(*d)), rel=RTOL)
    assert ct["overlap"][0] == pytest.approx(R - np.hypot(*d), rel=RTOL)


def rotating(omega=4.0, centre=(0.0, -0.01), x=0.02, **kw):
    """A disc at rest pressed on a horizontal segment that rotates about a centre below its line; far off, a
    shelf moving at a prescribed velocity."""
    raw = case([{"x": x, "y": 0.9 * R, "r": R}],
               [segment((-0.05, 0.0), (0.05, 0.0), motion="rotate", centre=list(centre), omega=omega),
                segment((-0.05, 0.5), (0.05, 0.51), name="shelf", motion="velocity", velocity=[0.1, -0.2])],
               FRICTION, **kw)
    return Simulation(case_from_dict(raw))


def test_a_rotating_segment_moves_at_omega_cross_q_minus_centre_at_the_contact_and_drags_the_disc_along():
    sim = rotating()
    ct = sim.contacts_table()
    n = np.array([ct["nx"][0], ct["ny"][0]])
    t = np.array([-n[1], n[0]])
    q = np.array([0.02, 0.0])                               # the foot of the perpendicular
    vw = 4.0 * np.array([-(q[1] + 0.01), q[0]])             # omega x (Q - centre)
    lever = R
    assert n == pytest.approx([0.0, -1.0], abs=1e-15)
    assert ct["ft"][0] == pytest.approx(5e3 * 2e-5 * ((sim.vel[0] - vw) @ t + sim.omega[0] * lever), rel=RTOL)
    assert sim.force[0, 0] < 0.0 and vw[0] < 0.0           # friction drags the disc the way the wall moves
    f_wall = ct["fn"][0] * n + ct["ft"][0] * t
    torque = (q[0] - 0.0) * f_wall[1] - (q[1] + 0.01) * f_wall[0]
    assert sim.wtorque[0] == pytest.approx(torque, rel=RTOL)
    assert sim.wtorque[0] < 0.0              # the disc resists the counter-clockwise rotation


def test_a_rotating_segment_turns_its_ends_and_normal_about_the_centre_and_reports_angle_and_torque():
    sim = rotating(omega=2.0, centre=(0.01, 0.02))
    sim.begin_stage(sim.case.stages[0])
    sim.advance(500)
    angle = 2.0 * 500 * 2e-5
    for got, p0 in ((sim.wpoint[0], (-0.05, 0.0)), (sim.wend[0], (0.05, 0.0))):
        assert got == pytest.approx(turn(p0, (0.01, 0.02), angle), rel=1e-12)
    assert sim.wnormal[0] == pytest.approx([-math.sin(angle), math.cos(angle)], rel=1e-12, abs=1e-15)
    assert sim.wangle[0] == pytest.approx(angle, rel=1e-12)
    row = dict(zip(series_columns(["seg", "shelf"], rotating_walls(sim.case)), sim.series_row()))
    assert row["wall_seg_angle"] == sim.wangle[0] and row["wall_seg_torque"] == sim.wtorque[0]
    assert "wall_shelf_angle" not in row
    # the shelf (velocity motion) moves both ends
    assert sim.wpoint[1] == pytest.approx([-0.05 + 0.1 * 500 * 2e-5, 0.5 - 0.2 * 500 * 2e-5], rel=1e-12)
    assert sim.wend[1] == pytest.approx([0.05 + 0.1 * 500 * 2e-5, 0.51 - 0.2 * 500 * 2e-5], rel=1e-12)


# ----------------------------------------------------------------------------- physics
def test_a_disc_settled_in_a_v_of_two_tilted_segments_carries_its_weight_symmetrically():
    th = math.radians(30.0)
    arm = 0.1
    left = segment((-arm * math.cos(th), arm * math.sin(th)), (0.0, 0.0), name="left")
    right = segment((0.0, 0.0), (arm * math.cos(th), arm * math.sin(th)), name="right")
    sim = Simulation(case_from_dict(case([{"x": 0.0, "y": R / math.cos(th) + 1e-4, "r": R}], [left, right],
                                         effects(beta=5e-4, wall_phi=30.0))))
    sim.advance(15000)                                        # 0.3 s: the contact oscillation has died out
    w = MASS * 9.81
    assert sim.wforce.sum(axis=0) == pytest.approx([0.0, -w], rel=1e-9, abs=1e-12)
    assert sim.wforce[0] == pytest.approx(sim.wforce[1] * [-1.0, 1.0], rel=1e-9)     # mirror images
    for k in range(2):
        assert sim.wforce[k] @ sim.wnormal[k] < 0.0           # pushed from the inward side
    assert sim.pos[0, 0] == pytest.approx(0.0, abs=1e-15) and sim.kinetic_energy() < 1e-15


@pytest.mark.parametrize("shape", ["segment", "plane"])
def test_a_disc_rolls_down_a_frictional_incline_at_two_thirds_g_sin_theta(shape):
    """a = 2/3 g sin(theta) rolling without slip (lever R, I = m R^2 / 2), below the sticking limit
    tan(theta) <= 3 mu."""
    th, g = math.radians(30.0), 9.81
    m = (-math.sin(th), math.cos(th))
    u = (math.cos(th), math.sin(th))
    wall = (segment((-0.5 * u[0], -0.5 * u[1]), (0.5 * u[0], 0.5 * u[1]), name="slope") if shape == "segment"
            else {"name": "slope", "point": [0.0, 0.0], "normal": list(m)})
    d0 = MASS * g * math.cos(th) / 1e4                   # resting overlap
    eff = effects(beta=5e-4, wall_phi=30.0)          # the dashpots damp the contact's oscillations out
    sim = Simulation(case_from_dict(case([{"x": (R - d0) * m[0], "y": (R - d0) * m[1], "r": R}], [wall], eff)))
    sim.advance(5000)                                    # 0.1 s
    v, _ = sim.whole_step_velocity()
    along = v[0] @ u
    assert along == pytest.approx(-2.0 / 3.0 * g * math.sin(th) * 0.1, rel=1e-6)
    assert sim.energies()["d_slip"] == pytest.approx(0.0, abs=1e-12)


def test_a_paddle_rotating_about_its_end_finds_the_disc_whatever_the_skin():
    """The rebuild test counts a rotating wall's largest point displacement (its tip B; A, the centre, never
    moves): with a skin of r/20 the lists are rebuilt every few steps, with 1 m never, and the disc the paddle
    strikes moves the same, bit for bit (contacts out of reach add nothing)."""
    raw = case([{"x": 0.08, "y": 0.03, "r": R}],
               [segment((0.0, 0.0), (0.1, 0.0), name="paddle", motion="rotate", omega=20.0)], FRICTION)
    runs = []
    for skin in (0.05 * R, 1.0):
        sim = Simulation(case_from_dict(dict(raw, neighbours={"skin": skin})))
        sim.begin_stage(sim.case.stages[0])
        sim.advance(1500)
        runs.append((sim.pos.tolist(), sim.vel.tolist(), sim.omega.tolist(), sim.info[3]))
    assert runs[0][:3] == runs[1][:3]
    assert runs[0][0][0][1] > 0.04                      # struck: lifted off its place
    assert runs[0][3] > 100 and runs[1][3] == 1         # rebuilds: many, and only the first


def bounce(dt: float) -> dict:
    """A spinning disc dropped onto the end of a segment that rotates at 5 rad/s about its middle: elastic
    normal spring, frictional wall, no dashpot (so that nothing but the integration makes the error)."""
    eff = effects(beta=0.0, wall_phi=20.0)
    return case([{"x": 0.045, "y": 0.0102, "r": R, "vy": -0.3, "omega": 2.0}],
                [segment((-0.05, 0.0), (0.05, 0.0), motion="rotate", omega=5.0)], eff, dt=dt, duration=0.06)


def worst_balance_error(raw) -> float:
    sim = Simulation(case_from_dict(raw))
    sim.begin_stage(sim.case.stages[0])
    worst = 0.0
    for _ in range(60):
        sim.advance(round(0.001 / sim.case.dt))
        worst = max(worst, abs(sim.energies()["e_balance_error"]))
    assert sim.energies()["w_walls"] > 1e-4                # the wall did work on the disc
    return worst


def test_energy_balance_of_a_disc_bouncing_on_a_rotating_segment_is_second_order_in_dt():
    errors = [worst_balance_error(bounce(dt)) for dt in (2e-5, 1e-5, 5e-6)]
    assert errors[0] < 2e-7                                # measured 1.2e-7 of the 2.2e-3 J in the account
    # measured: 1.23e-7, 2.79e-8, 5.86e-9 J (ratios 4.4, 4.8)
    assert errors[0] / errors[1] > 3.0 and errors[1] / errors[2] > 3.0


def test_rolling_resistance_on_a_rotating_wall_opposes_the_relative_spin_and_keeps_the_balance_second_order():
    """M = -mu_r R |Fn| sign(w_i - omega_w): a disc at rest on a wall turning at +4 rad/s is spun up, the
    couple's reaction brakes the wall; dissipation mu_r R |Fn| |w_i - omega_w| >= 0, second order in dt."""
    rolling = {"rolling_resistance": {"mu_r": 0.0, "wall_mu_r": 0.05}}
    raw = case([{"x": 0.02, "y": 0.9 * R, "r": R}], [segment((-0.05, 0.0), (0.05, 0.0), motion="rotate",
                                                            centre=[0.0, -0.01], omega=4.0)], dict(FRICTION, **rolling))
    sim = Simulation(case_from_dict(raw))
    couple = 0.05 * R * 1e4 * sim.contacts_table()["overlap"][0]
    assert sim.troll[0] == pytest.approx(couple, rel=RTOL) and sim.wroll[0] == -sim.troll[0]
    errors = []
    for dt in (2e-5, 1e-5, 5e-6):
        raw = bounce(dt)
        raw["effects"].update(rolling)
        errors.append(worst_balance_error(raw))
    assert errors[0] < 2e-7 and errors[0] / errors[1] > 3.0 and errors[1] / errors[2] > 3.0
    # measured: 1.24e-7, 3.02e-8, 8.50e-9 J (ratios 4.1, 3.6)


def drum(duration=0.05) -> dict:
    """Eight discs in an octagonal drum (R = 5 cm) rotating at 2 rad/s in stage A and at -1 rad/s in stage B."""
    pts = [(0.05 * math.cos(math.pi * k / 4 + 0.1), 0.05 * math.sin(math.pi * k / 4 + 0.1)) for k in range(8)]
    walls = [segment(pts[k], pts[(k + 1) % 8], name=f"side{k}") for k in range(8)]
    discs = [{"x": -0.02 + 0.0105 * (k % 4), "y": -0.03 + 0.0105 * (k // 4), "r": 0.005, "vx": 0.1, "vy": -0.5}
             for k in range(8)]
    rot = {f"side{k}": {"motion": "rotate", "centre": [0.0, 0.0], "omega": 2.0} for k in range(8)}
    back = {f"side{k}": {"motion": "rotate", "centre": [0.0, 0.0], "omega": -1.0} for k in range(8)}
    eff = effects(beta=2e-4, wall_phi=25.0)
    return case(discs, walls, eff, tol=0.0, output={"series_every": 50, "snapshot_every": 250},
                stages=[{"name": "A", "duration": duration, "save_state": True, "walls": rot},
                        {"name": "B", "duration": duration, "walls": back}])


def lines(path, stage=None, col=2):
    rows = path.read_text().splitlines()[1:]
    return [r for r in rows if stage is None or r.split(",")[col] == stage]


def snapshot_lines(run, name: str) -> dict:
    """step -> the lines of particles.csv or contacts.csv of each stage-B snapshot, without the snapshot counter."""
    steps = {r.split(",")[0]: r.split(",")[1] for r in lines(run / "snapshots.csv", "B", col=3)
             if not r.endswith(",initial")}
    out = {}
    for r in lines(run / name):
        k, rest = r.split(",", 1)
        if k in steps:
            out.setdefault(steps[k], []).append(rest)
    return out


def test_a_rotating_drum_restarts_byte_for_byte_with_history_continue(tmp_path):
    raw = drum()
    meta = run_protocol(case_from_dict(copy.deepcopy(raw)), tmp_path / "whole", command=["test"])
    assert meta["geometry"]["status"] == "complete"       # the completion contract, domain reach included
    state = read_state(tmp_path / "whole" / "state_A.json")
    assert state["walls"][0]["shape"] == "segment" and "end" in state["walls"][0]
    again = copy.deepcopy(raw)
    again["particles"] = {"packing": str(tmp_path / "whole" / "state_A.json")}
    apply_state_walls(again["walls"], state)
    again["stages"] = [raw["stages"][1]]
    run_protocol(case_from_dict(again), tmp_path / "again", command=["test"], history="continue")
    whole, cont = lines(tmp_path / "whole" / "series.csv", "B"), lines(tmp_path / "again" / "series.csv", "B")
    assert len(whole) > 10 and whole == cont
    for name in ("particles.csv", "contacts.csv"):
        a, b = snapshot_lines(tmp_path / "whole", name), snapshot_lines(tmp_path / "again", name)
        assert len(a) >= 5 and a == b
    head = (tmp_path / "whole" / "series.csv").read_text().splitlines()[0].split(",")
    torques = [k for k, c in enumerate(head) if c.endswith("_torque")]
    assert sum(float(row.split(",")[k]) != 0.0 for row in whole for k in torques) > 10     # the discs touch it


# ----------------------------------------------------------------------------- cases: planes unchanged, bad input
def test_a_plane_only_case_has_the_step_of_before():
    raw = tomllib.loads((CASES / "disc_on_wall.toml").read_text())
    explicit = copy.deepcopy(raw)
    explicit["walls"][0]["shape"] = "plane"
    a, b = (asm.plan(case_from_dict(r)) for r in (raw, explicit))
    assert a == b and not a.segments and not a.rotating
    src = asm.step_source(a)
    assert "segment" not in src and "wend" not in src and "womega" not in src


def test_segments_and_rotation_read_back_from_dump_toml():
    c = case_from_dict(drum())
    again = case_from_dict(tomllib.loads(dump_toml(c.raw)))
    assert again.walls == c.walls and again.stages == c.stages
    assert rotating_walls(c) == tuple(f"side{k}" for k in range(8))
    assert c.walls[0].shape == "segment" and c.walls[0].end is not None
    assert series_columns(["a", "b"], rotating=("b",))[3:13] == [
        "wall_a_x", "wall_a_y", "wall_a_fx", "wall_a_fy", "wall_b_x", "wall_b_y", "wall_b_fx", "wall_b_fy",
        "wall_b_angle", "wall_b_torque"]


BAD = [
    ({"ends": [[0.0, 0.0], [0.0, 0.0]]}, "walls[0].ends", "zero length"),
    ({"ends": [[0.0, 0.0]]}, "walls[0].ends", "two end points"),
    ({"ends": [[0.0, 0.0], [1.0, "x"]]}, "walls[0].ends", "two end points"),
    ({"ends": [[0.0, 0.0], [1.0, math.inf]]}, "walls[0].ends", "finite"),
    ({"normal": [1.0, 0.0]}, "walls[0].normal", "perpendicular"),
    ({"normal": [0.0, 2.0]}, "walls[0].normal", "unit"),
    ({"point": [0.0, 0.0]}, "walls[0].point", "no 'point' for a segment"),
    ({"shape": "circle"}, "walls[0].shape", "plane"),
    ({"motion": "rotate"}, "walls[0].omega", "missing"),
    ({"motion": "rotate", "omega": 1.0, "centre": [0.0]}, "walls[0].centre", "2 finite numbers"),
]


@pytest.mark.parametrize("change, key, words", BAD)
def test_bad_segments_are_refused_naming_key_value_and_expectation(change, key, words):
    raw = case([{"x": 0.0, "y": 0.05, "r": R}], [dict(segment((-0.1, 0.0), (0.1, 0.0)), **change)])
    with pytest.raises(CaseError) as e:
        case_from_dict(raw)
    assert e.value.key == key and words in e.value.expected


def test_a_rotating_plane_is_refused_at_load_in_walls_and_in_stages():
    plane = {"name": "floor", "point": [0.0, 0.0], "normal": [0.0, 1.0]}
    with pytest.raises(CaseError, match="only a segment"):
        case_from_dict(case([{"x": 0.0, "y": 0.05, "r": R}], [dict(plane, motion="rotate", omega=1.0)]))
    with pytest.raises(CaseError, match="only a segment") as e:
        case_from_dict(case([{"x": 0.0, "y": 0.05, "r": R}], [plane], stages=[
            {"name": "s", "duration": 0.01, "walls": {"floor": {"motion": "rotate", "omega": 1.0}}}]))
    assert e.value.key == "stages[0].walls.floor.motion"
    with pytest.raises(CaseError, match="no 'ends' for a plane"):
        case_from_dict(case([{"x": 0.0, "y": 0.05, "r": R}], [dict(plane, ends=[[0, 0], [1, 0]])]))


def test_placement_against_a_segment_names_disc_and_wall_and_allows_either_side():
    wall = [segment((-0.1, 0.0), (0.1, 0.0), name="ledge")]
    with pytest.raises(CaseError, match="ledge") as e:
        case_from_dict(case([{"x": 0.0, "y": 0.05, "r": R}, {"x": 0.05, "y": -0.005, "r": R}], wall, tol=0.1))
    assert e.value.key == "particles[1]"
    case_from_dict(case([{"x": 0.0, "y": -0.05, "r": R}], wall, tol=0.0))        # behind it: fine
