"""Engine conventions as switches in the reference (issue 20.2, ``reference_dem.conventions``).

For each convention a scene that isolates it: the reference with the switch matches the engine to
rounding (1e-9 of the largest value, or better), and without it the reference differs from the
engine by what the switch itself changes (the reference with and without it), which for the
conventions with a closed form is also checked against that form. Without conventions the step is
the model's (the goldens of tests/test_assemble.py); each engine's set of conventions is pinned by
its own goldens here: the step's text (tests/golden/step_conventions_<engine>.py) and a bit-for-bit
trajectory (tests/golden/trajectory_friction_<engine>.csv). The 46-disc biaxial branch from the
reference's prepared state, in an engine's conventions, matches that engine to 1e-12 r_min. Tests
that need YADE or LIGGGHTS skip when the engine is absent (and fail under CI=true).
"""
from pathlib import Path

import numpy as np
import pytest

from adapters import get_adapter
from reference_dem.assemble import plan, step_source
from reference_dem.case import case_from_dict, dump_toml, load_case
from reference_dem.conventions import CONVENTIONS, of_engine, resolve, yade_plane_walls
from reference_dem.engine import Simulation, run_protocol
from reference_dem.errors import CaseError
from reference_dem.results import load_run
from tests.engine_cases import case_dict, sticking
from tests.helpers import ATOL_ROUNDOFF, require

GOLDEN = Path(__file__).parent / "golden"
RTOL_MATCH = 1e-9                      # the reference in an engine's convention against the engine
PARTICLE_COLS = ("x", "y", "vx", "vy", "omega")
CONTACT = {"normal_spring": {"kn": 1e4}, "dashpots": {"beta": 5e-4}}      # Cn = 5 N s/m


# ----------------------------------------------------------------------------- helpers
def _run(engine, d, out, conventions=None):
    c = case_from_dict(d)
    if engine == "reference":
        run_protocol(c, out, case_text=dump_toml(c.raw), conventions=resolve(conventions))
    else:
        require(engine)
        get_adapter(engine).run(c, out, case_text=dump_toml(c.raw))
    return load_run(out)


def _runs(tmp_path, engine, d, conventions):
    """(engine's run, the reference's, the reference's in ``conventions``)."""
    return (_run(engine, d, tmp_path / engine), _run("reference", d, tmp_path / "ref"),
            _run("reference", d, tmp_path / "conv", conventions))


def _largest_diff(a, b, cols=PARTICLE_COLS):
    """Per column: (max |a - b| over every snapshot and disc, max |a|)."""
    assert list(a.particles.snapshot) == list(b.particles.snapshot)
    return {c: (float(np.max(np.abs(a.particles[c].to_numpy() - b.particles[c].to_numpy()))),
                float(np.max(np.abs(a.particles[c].to_numpy())))) for c in cols}


def _assert_match(a, b, rtol, what):
    for c, (diff, scale) in _largest_diff(a, b).items():
        assert diff <= rtol * scale + ATOL_ROUNDOFF, (what, c, diff, scale)


def _wall_series(run, wall, axis):
    return run.series[f"wall_{wall}_f{axis}"].to_numpy()


# ----------------------------------------------------------------------------- the registry and the option
def test_registry_names_sources_engines_and_effects():
    assert set(of_engine("yade")) == {"start_stage_walls", "wall_onset_at_zero", "wall_lever_full_overlap",
                                      "shear_rotation_first_order", "wall_velocity_mid_overlap",
                                      "wall_work_at_switch"}
    assert of_engine("liggghts") == ("wall_onset_at_zero", "shear_projection")
    assert of_engine("reference") == ()
    # each case gets those that are about it: utils.wall's lever only where every wall is an axis-aligned plane
    # (YADE makes every wall a box otherwise), the mid-overlap contact point only where a wall rotates
    assert of_engine("yade", case_from_dict(_oblique_wall())) == ("start_stage_walls", "wall_onset_at_zero",
                                                                   "wall_lever_full_overlap", "wall_work_at_switch",
                                                                   "shear_rotation_first_order")
    assert of_engine("yade", case_from_dict(_turning_paddle())) == ("start_stage_walls", "wall_onset_at_zero",
                                                                     "wall_velocity_mid_overlap",
                                                                     "wall_work_at_switch",
                                                                     "shear_rotation_first_order")
    tilted = _oblique_wall()
    tilted["walls"][0].update(normal=[-0.5, 0.75 ** 0.5], point=[0.0, -0.05])
    assert "wall_lever_full_overlap" not in of_engine("yade", case_from_dict(tilted))
    assert yade_plane_walls(case_from_dict(_oblique_wall())) and not yade_plane_walls(case_from_dict(tilted))
    assert Simulation(case_from_dict(tilted), conventions="yade").conventions == of_engine("yade",
                                                                                          case_from_dict(tilted))
    for name, c in CONVENTIONS.items():
        assert c.description and c.effect and c.engines, name
        assert any(ext in c.source for ext in (".cpp", ".h", ".py")), name     # the engine's file, by name


def test_option_resolves_engines_names_and_refuses_unknown_or_conflicting():
    assert resolve(None) == resolve("none") == resolve("") == ()
    assert resolve("yade") == of_engine("yade")
    assert resolve("shear_projection, wall_onset_at_zero") == ("wall_onset_at_zero", "shear_projection")
    with pytest.raises(CaseError, match="did you mean 'shear_projection'"):
        resolve("shear_projektion")
    with pytest.raises(CaseError, match="at most one"):
        resolve("yade,liggghts")
    assert "conventions" in get_adapter("reference").engine_options


@pytest.mark.parametrize("scene", ["oblique_wall", "turning_paddle"])
def test_default_step_is_the_model_and_each_convention_changes_only_its_lines(scene):
    c = case_from_dict(_oblique_wall() if scene == "oblique_wall" else _turning_paddle())
    base = step_source(plan(c))
    assert "convention" not in base and "H_NXO" not in base
    for name in CONVENTIONS:
        src = step_source(plan(c, conventions=(name,)))
        if CONVENTIONS[name].part != "step" or not CONVENTIONS[name].applies_to(c):
            assert src == base, name                # the start-up or the account only, or not about this case
        else:
            assert src != base and f"convention {name}" in src.splitlines()[1], name
            compile(src, name, "exec")


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_generated_step_in_an_engines_conventions_matches_its_golden(engine):
    """The step of the frictional-wall oblique impact in all of an engine's conventions (regenerate with
    step_source(plan(case, conventions=of_engine(engine))) when a change is intended)."""
    src = step_source(plan(case_from_dict(_oblique_wall()), conventions=of_engine(engine)))
    assert src == (GOLDEN / f"step_conventions_{engine}.py").read_text()


def test_reference_run_records_its_conventions_and_default_meta_has_none(tmp_path):
    d = _onset_scene()
    d["stages"][0]["duration"] = 0.002
    a = _run("reference", d, tmp_path / "a")
    b = _run("reference", d, tmp_path / "b", "liggghts")
    assert "conventions" not in a.meta and b.meta["conventions"] == list(of_engine("liggghts"))


# ----------------------------------------------------------------------------- 6. YADE's start (start_stage_walls)
def _platen_scene():
    """One disc (R 10 mm) pressed between a fixed floor and a top platen, 0.1 mm overlap each; the case's
    [[walls]] has the platen fixed and its only stage moves it down at 0.01 m/s (as a biaxial branch)."""
    top = {"name": "top", "point": [0.0, 0.0198], "normal": [0.0, -1.0]}
    floor = {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}
    d = case_dict("platen_start", [{"x": 0.0, "y": 0.0099, "r": 0.01}], CONTACT, walls=[floor, top],
                  duration=0.01)
    d["particles"]["overlap_tolerance"] = 0.05
    d["stages"][0]["walls"] = {"top": {"motion": "velocity", "velocity": [0.0, -0.01]}}
    d["output"] = {"series_every": 1, "snapshot_every": 1}
    return d


def test_start_stage_walls_changes_only_the_first_force_by_the_platen_dashpot():
    c = case_from_dict(_platen_scene())
    a, b = Simulation(c), Simulation(c, conventions=("start_stage_walls",))
    m, cn, v, dt = a.mass[0], 5.0, 0.01, c.dt
    assert b.wforce[1, 1] - a.wforce[1, 1] == pytest.approx(cn * v, rel=1e-12)          # 0.05 N on the platen
    va, vb = a.whole_step_velocity()[0], b.whole_step_velocity()[0]
    assert va[0, 1] == 0.0                                                             # the case's v(0)
    assert va[0, 1] - vb[0, 1] == pytest.approx(cn * v * dt / (2 * m), rel=1e-9)        # 3.0e-4 m/s
    assert np.array_equal(a.vel, b.vel) and np.array_equal(a.pos, b.pos)               # same v(-dt/2), x(0)


def test_start_stage_walls_reproduces_yade(tmp_path):
    y, r, rc = _runs(tmp_path, "yade", _platen_scene(), "start_stage_walls")
    m = case_from_dict(_platen_scene()).mass()[0]
    _assert_match(rc, y, RTOL_MATCH, "reference in start_stage_walls vs YADE")
    s_y, s_r, s_rc = (_wall_series(x, "top", "y") for x in (y, r, rc))
    assert np.max(np.abs(s_rc - s_y)) <= RTOL_MATCH * np.max(np.abs(s_y))
    assert s_y[0] - s_r[0] == pytest.approx(0.05, rel=1e-6)         # YADE's platen carries Cn v at step 0
    p_y, p_r = y.snapshot(0)[0], r.snapshot(0)[0]
    assert p_r.vy[0] - p_y.vy[0] == pytest.approx(5.0 * 0.01 * 1e-4 / (2 * m), rel=1e-6)


def test_wall_work_at_switch_books_the_old_motions_half_step():
    """The platen stops after 10 steps: with wall_work_at_switch the account books -dt/2 F(n).u of the velocity
    stage's last half step at the switch (YADE's book_step: the mean of the old and new half-step velocities), and
    clears the platen's v(n-1/2); without it nothing (the model books the new motion's walls only)."""
    from reference_dem.assemble import A_WALLWORK
    d = _platen_scene()
    d["stages"] = [{"name": "a", "duration": 0.001, "walls": {"top": {"motion": "velocity", "velocity": [0.0, -0.01]}}},
                   {"name": "b", "duration": 0.001, "walls": {"top": {"motion": "fixed"}}}]
    c = case_from_dict(d)
    booked = {}
    for conv in ((), ("wall_work_at_switch",)):
        sim = Simulation(c, conventions=conv)
        sim.begin_stage(c.stages[0])
        sim.advance(10)
        f, u, before = sim.wforce[1].copy(), sim.wvel_prev[1].copy(), sim.acc[A_WALLWORK]
        sim.begin_stage(c.stages[1])
        booked[conv] = (sim.acc[A_WALLWORK] - before, -0.5 * c.dt * float(f @ u), sim.wvel_prev[1].copy())
    assert booked[()][0] == 0.0 and list(booked[()][2]) == [0.0, -0.01]
    got, want, v = booked[("wall_work_at_switch",)]
    assert abs(want) > 1e-8 and got == pytest.approx(want, rel=1e-12) and list(v) == [0.0, 0.0]


# ----------------------------------------------------------------------------- 1. onset at zero overlap
DT_EXACT = 2.0 ** -13                  # dyadic: every position of the approach is exact


def _onset_scene():
    """A disc (R = 2^-7 m) moving down at 0.25 m/s with nothing else acting: it reaches the floor at exactly
    zero overlap at step 10 (every number dyadic, every position exact)."""
    r = 2.0 ** -7
    floor = {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}
    d = case_dict("onset", [{"x": 0.0, "y": r + 10 * DT_EXACT * 0.25, "r": r, "vy": -0.25}], CONTACT,
                  walls=[floor], duration=60 * DT_EXACT, dt=DT_EXACT)
    d["output"] = {"series_every": 1, "snapshot_every": 1}
    return d


def test_onset_scene_touches_at_exactly_zero_overlap():
    sim = Simulation(case_from_dict(_onset_scene()))
    sim.advance(10)
    assert sim.pos[0, 1] == sim.rad[0] and sim.wforce[0, 1] == 0.0       # touching, and no force in the model
    sim = Simulation(case_from_dict(_onset_scene()), conventions=("wall_onset_at_zero",))
    sim.advance(10)
    assert sim.wforce[0, 1] == -5.0 * 0.25                               # the dashpot alone: Cn v = 1.25 N


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_wall_onset_at_zero_reproduces_the_engine(tmp_path, engine):
    e, r, rc = _runs(tmp_path, engine, _onset_scene(), "wall_onset_at_zero")
    _assert_match(rc, e, RTOL_MATCH, f"reference in wall_onset_at_zero vs {engine}")
    f_e, f_r, f_rc = (_wall_series(x, "bottom", "y") for x in (e, r, rc))
    assert np.max(np.abs(f_rc - f_e)) <= RTOL_MATCH * np.max(np.abs(f_e))
    k = int(np.argmax(e.series.step.to_numpy() == 10))
    assert f_e[k] == pytest.approx(-1.25, rel=1e-9) and f_r[k] == 0.0      # 1.25 N at the touch, 0 without
    # the rebound speed differs by what the switch changes, and by that only
    dv = abs(r.particles.vy.iloc[-1] - e.particles.vy.iloc[-1])
    assert dv == pytest.approx(abs(r.particles.vy.iloc[-1] - rc.particles.vy.iloc[-1]), rel=1e-6) and dv > 1e-3


# ----------------------------------------------------------------------------- 2. YADE's wall lever arm
def _oblique_wall():
    """A spinning disc hitting a frictional floor obliquely (wall_phi 20 deg): it slides, then rolls."""
    floor = {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}
    eff = {**CONTACT, "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
           "coulomb": {"phi_deg": 20.0, "wall_phi_deg": 20.0}}
    d = case_dict("oblique_wall", [{"x": 0.0, "y": 0.010073, "r": 0.01, "vx": 0.3, "vy": -0.5, "omega": 10.0}],
                  eff, walls=[floor], duration=0.006)
    d["output"] = {"series_every": 1, "snapshot_every": 5}
    return d


def test_wall_lever_full_overlap_reproduces_yade(tmp_path):
    y, r, rc = _runs(tmp_path, "yade", _oblique_wall(), "wall_lever_full_overlap")
    _assert_match(rc, y, RTOL_MATCH, "reference in wall_lever_full_overlap vs YADE")
    w_y, w_r, w_rc = (x.particles.omega.iloc[-1] for x in (y, r, rc))
    assert abs(w_r - w_y) > 1e-4 * abs(w_y)                             # the lever changes the spin visibly
    assert abs(w_r - w_y) == pytest.approx(abs(w_r - w_rc), rel=1e-5)


# ----------------------------------------------------------------------------- 5. a rotating wall's contact point
OMEGA_PADDLE = 2.0


def _turning_paddle(stage_only=False):
    """A disc (R 10 mm) resting 0.1 mm deep on a frictional segment (wall_phi 20 deg) that rotates at 2 rad/s
    about its middle; ``stage_only``: the case's [[walls]] has it fixed and its only stage turns it."""
    paddle = {"name": "paddle", "shape": "segment", "ends": [[-0.06, 0.0], [0.06, 0.0]]}
    turn = {"motion": "rotate", "centre": [0.0, 0.0], "omega": OMEGA_PADDLE}
    eff = {**CONTACT, "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
           "coulomb": {"phi_deg": 20.0, "wall_phi_deg": 20.0}}
    d = case_dict("turning_paddle", [{"x": 0.02, "y": 0.0099, "r": 0.01}], eff,
                  walls=[paddle if stage_only else {**paddle, **turn}], duration=0.004, dt=2e-5)
    d["particles"]["overlap_tolerance"] = 0.05
    if stage_only:
        d["stages"][0]["walls"] = {"paddle": turn}
    d["output"] = {"series_every": 1, "snapshot_every": 10}
    return d


def test_wall_velocity_mid_overlap_moves_the_wall_velocity_by_omega_half_overlap():
    """At F(0) the wall's velocity at the middle of the overlap differs from that at Q by omega delta/2 along the
    segment (the midpoint lies delta/2 beyond the wall's line), so the first tangential force differs by (Kt dt +
    Ct) omega delta / 2, and the wall's torque about the centre also by delta/2 times its force along x."""
    c = case_from_dict(_turning_paddle())
    a, b = Simulation(c), Simulation(c, conventions=("wall_velocity_mid_overlap",))
    assert a.conventions == () and b.conventions == ("wall_velocity_mid_overlap",)
    for s in (a, b):                                   # the same disc state, a fresh contact: one evaluation
        s.vel[:], s.omega[:], s.whist[:] = b.vel, b.omega, 0.0
        s._forces()
    delta, kt, ct, dt = 1e-4, 5e3, 5e-4 * 5e3, c.dt
    assert abs(b.wforce[0, 0] - a.wforce[0, 0]) == pytest.approx((kt * dt + ct) * OMEGA_PADDLE * delta / 2,
                                                                 rel=1e-9)          # 2.6e-4 N
    assert b.wforce[0, 1] == a.wforce[0, 1]                          # the normal force: the same
    assert b.wtorque[0] - a.wtorque[0] == pytest.approx(0.02 * (b.wforce[0, 1] - a.wforce[0, 1])
                                                        + 0.5 * delta * b.wforce[0, 0], rel=1e-9)


def test_start_stage_walls_pre_sets_a_first_stage_rotation():
    """A paddle the [[walls]] hold fixed and the first stage turns: in start_stage_walls F(0) sees the wall's
    velocity omega x (Q - C) at the disc (YADE's script sets angVel and vel before the first step), so the normal
    dashpot adds Cn omega x_Q at step 0; the run's account starts with half of step 0, as YADE's."""
    c = case_from_dict(_turning_paddle(stage_only=True))
    a, b = Simulation(c), Simulation(c, conventions=("start_stage_walls",))
    cn = 5e-4 * 1e4
    assert a.womega[0, 0] == 0.0 and b.womega[0, 0] == b.womega[0, 1] == OMEGA_PADDLE
    assert b.wforce[0, 1] - a.wforce[0, 1] == pytest.approx(-cn * OMEGA_PADDLE * 0.02, rel=1e-9)     # 0.2 N more
    assert list(b.rotors) == [0] and np.array_equal(a.vel, b.vel) and np.array_equal(a.pos, b.pos)
    # the account credits back half of step 0's wall work (YADE books half of its first step)
    from reference_dem.assemble import A_WALLWORK
    assert b.acc[A_WALLWORK] == pytest.approx(0.5 * c.dt * b.wtorque[0] * OMEGA_PADDLE, rel=1e-12)
    assert a.acc[A_WALLWORK] == 0.0


# ----------------------------------------------------------------------------- 3./4. turning the shear history
@pytest.mark.parametrize("engine, name", [("yade", "shear_rotation_first_order"), ("liggghts", "shear_projection")])
def test_shear_history_turn_reproduces_the_engine(tmp_path, engine, name):
    """The oblique two-disc impact that sticks (phi 50 deg): the contact normal turns while the shear
    history is loaded, so the way it is turned shows (5.9e-6 of the largest |ft| between the model and
    either engine)."""
    e, r, rc = _runs(tmp_path, engine, sticking(), name)
    _assert_match(rc, e, RTOL_MATCH, f"reference in {name} vs {engine}")
    # without the switch: the difference the switch makes, within 1 % of it
    for c, (diff, scale) in _largest_diff(r, e).items():
        own, _ = _largest_diff(r, rc)[c]
        assert diff == pytest.approx(own, rel=1e-2, abs=RTOL_MATCH * scale), (c, diff, own)
    assert _largest_diff(r, e)["omega"][0] > 1e-7 * _largest_diff(r, e)["omega"][1]


# ----------------------------------------------------------------------------- all of an engine's conventions
BIAXIAL = Path(__file__).parent.parent / "cases" / "biaxial46.toml"


@pytest.fixture(scope="module")
def biaxial_state(tmp_path_factory):
    """The reference's prepared biaxial46 state (its branches cut to one step: only the state is used)."""
    out = tmp_path_factory.mktemp("biaxial_prepare")
    c = load_case(BIAXIAL, ["branches.phi30.stages.compression.duration=0.0001",
                            "branches.phi15.stages.compression.duration=0.0001"])
    run_protocol(c, out, case_text=dump_toml(c.raw))
    return out / "initial_state.json"


# measured over 0.01 s of phi30 (first snapshot at step 50): the plain reference (history reset) 2.0e-5 r_min
# from YADE and 8.6e-8 from LIGGGHTS; in the engine's conventions 3.3e-15 and 0 (5.2e-15 by 0.02 s)
BIAXIAL_IN_CONVENTIONS = 1e-12         # r_min, position, at every snapshot
BIAXIAL_PLAIN = {"yade": 1e-5, "liggghts": 1e-8}       # r_min: what the conventions explain, at the first snapshot


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_biaxial_branch_in_an_engines_conventions_matches_it_to_rounding(tmp_path, biaxial_state, engine):
    from reference_dem.case import branch_case, read_state
    from reference_dem.engine import run_case
    require(engine)
    c = load_case(BIAXIAL)
    bc = branch_case(c, c.branches[0], read_state(biaxial_state), state_path=biaxial_state.resolve())
    raw = dict(bc.raw)
    raw["stages"][0]["duration"] = 0.01
    raw["output"] = {"series_every": 10, "snapshot_every": 50}
    bc = case_from_dict(raw, source=c.source)
    text = dump_toml(bc.raw)
    get_adapter(engine).run(bc, tmp_path / engine, case_text=text)
    run_case(bc, tmp_path / "plain", case_text=text, history="reset")
    run_case(bc, tmp_path / "conv", case_text=text, history="reset", conventions=of_engine(engine))
    e, plain, conv = (load_run(tmp_path / k) for k in (engine, "plain", "conv"))
    r_min = 0.006
    for k in sorted(set(e.particles.snapshot)):
        pe, pc, pp = e.snapshot(k)[0], conv.snapshot(k)[0], plain.snapshot(k)[0]
        assert np.max(np.hypot(pe.x - pc.x, pe.y - pc.y)) <= BIAXIAL_IN_CONVENTIONS * r_min, k
        if k == 1:
            assert np.max(np.hypot(pe.x - pp.x, pe.y - pp.y)) > BIAXIAL_PLAIN[engine] * r_min


# ----------------------------------------------------------------------------- pinned arithmetic of the variants
def _trajectory(conventions, steps=400, every=20) -> str:
    """The golden friction scene of tests/test_assemble.py in ``conventions``: per disc x, y, vx, vy, omega
    (repr of the float64) every ``every`` steps."""
    from tests.test_assemble import scene_friction
    sim = Simulation(case_from_dict(scene_friction()), conventions=conventions)
    rows = []
    for _ in range(steps // every + 1):
        v, om = sim.whole_step_velocity()
        rows.append(",".join([str(sim.step)] + [repr(float(q)) for k in range(sim.n) for q in
                                                 (sim.pos[k, 0], sim.pos[k, 1], v[k, 0], v[k, 1], om[k])]))
        sim.advance(every)
    return "\n".join(rows) + "\n"


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_convention_trajectory_is_reproduced_bit_for_bit(engine):
    """Regenerate with _trajectory(of_engine(engine)) when a change of a convention's arithmetic is intended."""
    assert _trajectory(of_engine(engine)) == (GOLDEN / f"trajectory_friction_{engine}.csv").read_text()


def test_conventions_change_the_golden_trajectory_and_none_leaves_it():
    plain = _trajectory(())
    assert plain == _trajectory(resolve("none"))
    assert all(_trajectory(of_engine(e)) != plain for e in ("yade", "liggghts"))
