"""The pymunk adapter (adapters/rigid/): the rigid-contact limit as a third, independent engine.

Sanity of the engine on contact-level cases (run with scope='any', the Python API's way past the
refusal of cases without a specimen): leapfrog-exact free flight, momentum and restitution of a
two-disc impact, restitution against a floor, the sliding deceleration mu g and the roll-out at 2 u0/3
on a frictional floor; then the biaxial case end to end from the reference's state through the CLI;
then the refusals. About 25 s.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest

import pymunk  # noqa: E402  (a project dependency: never skipped)

from adapters import ENGINES, get_adapter                                      # noqa: E402
from adapters.rigid import RIGID_INDEPENDENT, PymunkAdapter, frictions        # noqa: E402
from crossdem.cli import main                                                  # noqa: E402
from reference_dem.case import case_from_dict, load_case                       # noqa: E402
from reference_dem.errors import UnsupportedEffectError                       # noqa: E402
from reference_dem.results import load_run                                     # noqa: E402

CASES = Path(__file__).resolve().parent.parent / "cases"
RHO, T = 2650.0, 0.01


def mass(r):
    return RHO * math.pi * r * r * T


def discs_case(particles, walls=(), effects=None, dt=1e-4, duration=0.02, every=1, name="sanity"):
    eff = {"normal_spring": {"kn": 1.0e4}}
    eff.update(effects or {})
    return case_from_dict({
        "case": {"name": name}, "geometry": {"thickness": T}, "material": {"density": RHO},
        "particles": {"list": list(particles)}, "walls": list(walls), "effects": eff, "time": {"dt": dt},
        "output": {"series_every": every, "snapshot_every": every},
        "stages": [{"name": "run", "duration": duration}]})


def run_any(case, out, **opts):
    PymunkAdapter().run(case, out, scope="any", **opts)
    return load_run(out)


def velocities(run, k):
    p, _ = run.snapshot(k)
    return p.vx.to_numpy(), p.vy.to_numpy(), p.omega.to_numpy()


# ----------------------------------------------------------------------------- contact-level sanity
def test_free_flight_is_leapfrog_exact_with_whole_step_velocities(tmp_path):
    c = discs_case([{"x": 0.0, "y": 0.0, "r": 0.01, "vx": 0.3, "vy": 1.0, "omega": 2.0}],
                   effects={"gravity": {"g": 9.81}}, duration=0.05, every=50)
    run = run_any(c, tmp_path / "fly")
    for k, t in zip(run.snapshots.snapshot, run.snapshots.t):
        p, _ = run.snapshot(int(k))
        assert p.vy.iloc[0] == pytest.approx(1.0 - 9.81 * t, abs=1e-12)
        assert p.y.iloc[0] == pytest.approx(1.0 * t - 0.5 * 9.81 * t * t, abs=1e-12)
        assert p.x.iloc[0] == pytest.approx(0.3 * t, abs=1e-12)
        assert p.omega.iloc[0] == pytest.approx(2.0, abs=1e-12)


@pytest.mark.parametrize("e", [0.0, 0.5, 1.0])
def test_two_disc_impact_conserves_momentum_and_restitution_comes_from_elasticity(tmp_path, e):
    r1, r2 = 0.010, 0.006
    c = discs_case([{"x": -0.010, "y": 0.0, "r": r1, "vx": 0.4},
                    {"x": 0.00615, "y": 0.0, "r": r2, "vx": -0.6}], duration=0.01, every=10)
    run = run_any(c, tmp_path / "impact", restitution=e)
    m = np.array([mass(r1), mass(r2)])
    vx0, vy0, _ = velocities(run, 0)
    vx1, vy1, w1 = velocities(run, int(run.snapshots.snapshot.iloc[-1]))
    assert m @ vx1 == pytest.approx(m @ vx0, abs=1e-15)                 # momentum
    assert np.allclose(vy1, 0.0) and np.allclose(w1, 0.0)               # head-on: no spin, no deflection
    assert (vx1[1] - vx1[0]) / (vx0[0] - vx0[1]) == pytest.approx(e, abs=1e-9)
    # contact force on j = 1 along n (from 0 to 1): positive while touching, impulse = m2 dv2
    cons = run.contacts
    assert (cons.fn >= 0).all() and (cons.i == 0).all() and (cons.j == 1).all()


def test_a_disc_dropped_on_a_floor_rebounds_with_the_set_restitution_and_then_rests(tmp_path):
    wall = {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}
    h = 5e-4
    c = discs_case([{"x": 0.0, "y": 0.01 + h, "r": 0.01}], [wall], {"gravity": {"g": 9.81}}, dt=1e-5,
                   duration=0.03, every=1)
    run = run_any(c, tmp_path / "drop", restitution=0.5)
    vy = run.particles.vy.to_numpy()
    v_in = -vy.min()
    assert v_in == pytest.approx(math.sqrt(2 * 9.81 * h), rel=2e-2)
    assert vy.max() == pytest.approx(0.5 * v_in, rel=2e-2)
    rest = run_any(c, tmp_path / "rest", restitution=0.0)
    last = rest.series.iloc[-1]
    assert last.wall_bottom_fy == pytest.approx(-mass(0.01) * 9.81, rel=1e-9)   # the disc pushes with its weight
    assert last.e_kin_trans < 1e-20
    assert np.isnan(last.e_spring_n)                                            # no springs in the rigid limit


@pytest.mark.parametrize("phi", [30.0, 0.0])
def test_sliding_on_a_frictional_floor_decelerates_at_mu_g_then_rolls_at_two_thirds(tmp_path, phi):
    # phi = 0 with wall_phi = 30: pymunk's product of shape frictions cannot give it; the pre-solve path must
    c = load_case(CASES / "slide_roll.toml", [f"effects.coulomb.phi_deg={phi}", "output.snapshot_every=100"])
    assert frictions(c)[3] == pytest.approx(math.tan(math.radians(30.0)), rel=1e-12)
    run = run_any(c, tmp_path / "slide")
    mu, g, u0, r = math.tan(math.radians(30.0)), 9.81, 0.5, 0.01
    t_slip = u0 / (3 * mu * g)
    t = run.snapshots.t.to_numpy()
    p = run.particles
    vx = p.vx.to_numpy()
    w = p.omega.to_numpy()
    sliding = (t > 0) & (t < 0.9 * t_slip)
    slope = np.polyfit(t[sliding], vx[sliding], 1)[0]
    assert slope == pytest.approx(-mu * g, rel=1e-3)
    rolling = t > 1.1 * t_slip
    assert np.allclose(vx[rolling], 2 * u0 / 3, rtol=1e-3)
    assert np.allclose(w[rolling], -vx[rolling] / r, rtol=1e-3)
    cons = run.contacts[run.contacts.snapshot.isin(np.nonzero(sliding)[0])]
    # the friction force on the floor, along t = n + 90 deg with n = (0, -1): t = (1, 0), the disc drags it +x
    assert np.allclose(cons.ft / cons.fn, mu, rtol=1e-6)


# ----------------------------------------------------------------------------- the biaxial case
@pytest.fixture(scope="module")
def biaxial(tmp_path_factory):
    out = tmp_path_factory.mktemp("biaxial46_pymunk")
    assert main(["run", str(CASES / "biaxial46.toml"), "--engine", "pymunk", "--out", str(out), "--quiet"]) == 0
    return out


def test_biaxial_branches_run_to_the_end_from_the_shared_state(biaxial):
    state = json.loads((biaxial / "initial_state.json").read_text())
    prep = json.loads((biaxial / "prepare" / "meta.json").read_text())
    assert prep["engine"]["name"] == "reference"                     # the preparation is the reference's
    for b, phi in (("phi30", 30.0), ("phi15", 15.0)):
        run = load_run(biaxial / b)
        assert run.meta["engine"]["name"] == "pymunk" and run.meta["status"] == "complete"
        assert run.meta["stages"][0]["reason"].startswith("criteria met: axial_strain_above")
        assert run.meta["engine"]["pair_friction"]["disc-disc"] == pytest.approx(math.tan(math.radians(phi)))
        assert run.meta["engine"]["pair_friction"]["disc-wall"] == 0.0
        assert run.meta["engine"]["rigid_limit"]["compare_only"] == list(RIGID_INDEPENDENT)
        p0, _ = run.snapshot(0)
        for col in ("x", "y", "r"):
            assert np.array_equal(p0[col].to_numpy(), np.asarray(state["particles"][col]))
        s = run.series[run.series.stage == "compression"]
        H = s.wall_top_y - s.wall_bottom_y
        assert (H.iloc[0] - H.iloc[-1]) / H.iloc[0] > 0.15
        # the side walls are servo-held at 20 N (C6); mean over the compression within 5 %
        assert abs(s.wall_left_fx.iloc[1:]).mean() == pytest.approx(20.0, rel=0.05)
        assert abs(s.wall_right_fx.iloc[1:]).mean() == pytest.approx(20.0, rel=0.05)
        # rigid contacts: no penetration grows beyond the overlaps frozen in from the state
        assert run.meta["final_overlap"]["max_over_r"] < 0.25


def test_biaxial_measurements_and_report(biaxial):
    from crossdem.compare import branch_results
    s = json.loads((biaxial / "summary.json").read_text())
    for b in ("phi30", "phi15"):
        q = branch_results(biaxial / b)["q"]
        for k in RIGID_INDEPENDENT:
            assert np.isfinite(q[k]), k
        assert q["peak_stress_ratio"] > 1.5
        assert q["dilatancy_rate"] > 0.0                                # rigid discs dilate when sheared
        assert abs(q["fabric_theta_peak_deg"] - 90.0) < 30.0            # aligned with sigma1
        assert s[b]["peak_stress_ratio"] == pytest.approx(q["peak_stress_ratio"])
    assert (biaxial / "fig3_stress_strain.png").stat().st_size > 10000


# ----------------------------------------------------------------------------- declaration and refusals
def test_registered_and_declares_what_it_drops():
    ad = get_adapter("pymunk")
    assert ENGINES["pymunk"] is PymunkAdapter
    assert ad.rigid_limit and set(ad.rigid_independent) == set(RIGID_INDEPENDENT)
    for key in ("normal_spring.kn", "tangential_spring.kt", "dashpots.beta", "normal_spring.form",
                "coulomb.cohesion", "normal_spring.tension = allow"):
        assert key in ad.not_represented
    from crossdem.compare import engine_label, rigid_limit_quantities
    assert rigid_limit_quantities("pymunk") == RIGID_INDEPENDENT and rigid_limit_quantities("reference") is None
    assert engine_label("pymunk") == "pymunk (rigid limit)"
    ad.check(load_case(CASES / "biaxial46.toml"))                       # accepted as the rigid limit


@pytest.mark.parametrize("name", ["two_disc_impact", "disc_on_floor", "disc_on_wall", "slide_roll"])
def test_cases_without_a_specimen_are_refused_before_anything_is_written(tmp_path, capsys, name):
    out = tmp_path / "never"
    assert main(["run", str(CASES / f"{name}.toml"), "--engine", "pymunk", "--out", str(out), "--quiet"]) == 2
    assert not out.exists()
    err = capsys.readouterr().err
    assert "pymunk" in err and "stiffness-specific" in err
    with pytest.raises(UnsupportedEffectError):
        PymunkAdapter().run(load_case(CASES / f"{name}.toml"), out)
    assert not out.exists()


@pytest.mark.parametrize("override, what", [("effects.coulomb.cohesion=0.5", "cohesion"),
                                            ("effects.coulomb.wall_cohesion=0.5", "wall_cohesion"),
                                            ('effects.normal_spring.tension="allow"', "tension")])
def test_cohesion_and_tension_are_refused_even_in_a_specimen_case(override, what):
    c = load_case(CASES / "biaxial46.toml", [override])
    with pytest.raises(UnsupportedEffectError, match=what):
        PymunkAdapter().check(c)


def test_stiffness_study_cases_scale_the_springs_hold_the_dashpots_and_follow_the_guard():
    from crossdem.stiffness import servo_gains, stiff_case
    from reference_dem.timestep import critical_step
    src = str(CASES / "biaxial46.toml")
    c1, c100 = stiff_case(src, [], 1.0), stiff_case(src, [], 100.0)
    assert c1.dt == load_case(src).dt                                   # x1 is the case itself
    assert c100.param("normal_spring", "kn") == pytest.approx(100 * c1.param("normal_spring", "kn"))
    assert c100.param("tangential_spring", "kt") == pytest.approx(100 * c1.param("tangential_spring", "kt"))
    cn = [c.param("dashpots", "beta") * c.param("normal_spring", "kn") for c in (c1, c100)]
    assert cn[1] == pytest.approx(cn[0])
    assert c100.dt / critical_step(c100)[0] == pytest.approx(c1.dt / critical_step(c1)[0])
    assert servo_gains(c100)["G_cn"] == pytest.approx(servo_gains(c1)["G_cn"])
