"""Rolling resistance, constant-torque model (reference_dem/effects/rolling_resistance.py).

Analytic case (cases/rolling_disc.toml): a disc of radius R, mass m, I = m R^2 / 2 rolls without
slip on a flat frictional floor under gravity (normal force Fn = m g at rest). The rolling torque
M = mu_r R_eff Fn opposes the spin; the floor's friction f (along the motion, lever c: the
tangential spring's lever, R or R - overlap/2) keeps the contact point at rest:
    m a = f,    I dw/dt = c f + M (w < 0 for motion along +x),    a = -c dw/dt (no slip)
    =>  -a (I/c + m c) = M  =>  |a| = mu_r Fn R_eff c / (I + m c^2) = mu_r g R_eff c / (R^2/2 + c^2).
For c = R: |a| = (2/3) mu_r g (R_eff / R). The disc stops after t = v0 / |a|, at distance v0^2 / (2 |a|).

Tolerances, from dt: the leapfrog integrates a constant deceleration exactly, so the fitted
deceleration is held to 1e-9 relative (rounding; a wrong R_eff, e.g. R - overlap/2 instead of R,
is off by overlap/2R = 4e-4). The stop is seen at the first step with v <= 0: its time within
2 dt, its distance within v0 dt (the step at which the rolling sets in) plus twice the elastic
tangential deflection m |a| / Kt that the floor's friction holds (5.4e-7 m).
"""
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from reference_dem.case import case_from_dict, load_case
from reference_dem.engine import Simulation
from reference_dem.errors import UnsupportedEffectError
from reference_dem.timestep import critical_step

from tests.helpers import require

CASE = Path(__file__).parent.parent / "cases" / "rolling_disc.toml"
V0, R, G, MU_R, KT, KN = 0.1, 0.010, 9.81, 0.05, 5.0e3, 1.0e4


def rolling_case(lever="contact_point", wall_radius="radius", **edits):
    """cases/rolling_disc.toml with the given lever and wall R_eff, spun to roll without slip on that lever;
    ``edits``: {"effects.rolling_resistance.mu_r": 0.0, "particles.0.vx": 0.0, ...}."""
    data = tomllib.loads(CASE.read_text())
    m = 2650.0 * math.pi * R ** 2 * 0.01
    delta = m * G / KN
    c = R - 0.5 * delta if lever == "contact_point" else R
    data["effects"]["tangential_spring"]["lever"] = lever
    data["effects"]["rolling_resistance"]["wall_radius"] = wall_radius
    data["particles"]["list"][0]["omega"] = -V0 / c
    for key, value in edits.items():
        *path, last = key.split(".")
        t = data
        for k in path:
            t = t[int(k)] if isinstance(t, list) else t[k]
        t[int(last) if isinstance(t, list) else last] = value
    return case_from_dict(data, source=str(CASE)), m, delta, c


def run_until_stopped(sim, steps):
    t, v, stop = [], [], None
    x0 = sim.pos[0, 0]
    for _ in range(steps):
        sim.advance(1)
        vel, _ = sim.whole_step_velocity()
        t.append(sim.t)
        v.append(vel[0, 0])
        if stop is None and vel[0, 0] <= 0.0:
            stop = (sim.t, sim.pos[0, 0] - x0)
    return np.array(t), np.array(v), stop


@pytest.mark.parametrize("lever, wall_radius", [("radius", "radius"), ("contact_point", "radius"),
                                                ("contact_point", "contact_point")])
def test_rolling_disc_decelerates_and_stops_as_predicted(lever, wall_radius):
    case, m, delta, c = rolling_case(lever, wall_radius)
    r_eff = R if wall_radius == "radius" else R - 0.5 * delta
    a = MU_R * G * r_eff * c / (0.5 * R * R + c * c)
    if lever == "radius" and wall_radius == "radius":
        assert a == pytest.approx(2.0 / 3.0 * MU_R * G, rel=1e-15)
    sim = Simulation(case)
    dt = case.dt
    t, v, stop = run_until_stopped(sim, int(0.35 / dt))
    mid = (t > 0.05) & (t < 0.25)
    a_fit = -np.polyfit(t[mid], v[mid], 1)[0]
    assert a_fit == pytest.approx(a, rel=1e-9)
    assert stop is not None
    assert abs(stop[0] - V0 / a) <= 2 * dt
    assert abs(stop[1] - V0 ** 2 / (2 * a)) <= V0 * dt + 2 * m * a / KT
    e = sim.energies()
    assert e["d_rolling"] == pytest.approx(0.5 * m * V0 ** 2 + 0.5 * (0.5 * m * R * R) * (V0 / c) ** 2, rel=1e-3)
    assert e["d_slip"] == e["d_rolling"]                      # it rolled: no sliding dissipation
    assert abs(e["e_balance_error"]) < 1e-8 * e["d_rolling"]  # the rolling torque's work is in the account
    assert sim.pos[1, 0] == 0.1 and sim.omega[1] == 0.0        # the disc at rest stays there, unspun


def test_energy_balance_error_is_second_order_in_dt():
    errs = []
    for dt in (4e-5, 2e-5):
        case, *_ = rolling_case(**{"time.dt": dt})
        sim = Simulation(case)
        sim.advance(int(round(0.1 / dt)))                     # mid-roll: the torque acts throughout
        e = sim.energies()
        errs.append(abs(e["e_balance_error"]) / e["d_rolling"])
    # measured 1.6e-8 and 4.0e-9 of the rolling dissipation (ratio 4.07): second order; without the half step
    # since the last kick (rolling_resistance.energy) it was first order, 1.6e-4 and 8.0e-5
    assert errs[1] < 1e-7 and errs[0] / errs[1] > 3.0, errs


def test_pair_torques_are_equal_and_opposite_with_r_eff_and_elastic_force():
    d = {"case": {"name": "pair"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
         "particles": {"list": [{"x": 0.0, "y": 0.0, "r": 0.010, "omega": 4.0},
                                {"x": 0.0179, "y": 0.0, "r": 0.008, "omega": -1.0}], "overlap_tolerance": 0.2},
         "effects": {"normal_spring": {"kn": KN}, "tangential_spring": {"kt": KT, "lever": "contact_point"},
                     "coulomb": {"phi_deg": 30.0}, "rolling_resistance": {"mu_r": 0.2}},
         "time": {"dt": 1e-6}, "stages": [{"name": "s", "duration": 1e-5}]}
    with_r = Simulation(case_from_dict(d))
    d["effects"].pop("rolling_resistance")
    without = Simulation(case_from_dict(d))
    delta = 0.018 - 0.0179
    m_r = 0.2 * (0.010 * 0.008 / 0.018) * KN * delta           # mu_r R_eff Kn delta, w_1 - w_2 > 0
    assert with_r.troll[0] == pytest.approx(-m_r, rel=1e-9) and with_r.troll[1] == -with_r.troll[0]
    # the torques differ by the rolling torque (and by the tangential force of a start spin changed by it)
    extra = with_r.torque - without.torque
    assert np.allclose(extra, with_r.troll, rtol=1e-5, atol=0.0)


def test_no_torque_at_zero_relative_spin_and_no_stiffness():
    case, *_ = rolling_case(**{"particles.list.0.vx": 0.0, "particles.list.0.omega": 0.0})
    sim = Simulation(case)
    sim.advance(2000)
    assert np.all(sim.omega == 0.0) and sim.energies()["d_rolling"] == 0.0
    bare, *_ = rolling_case(**{"effects.rolling_resistance.mu_r": 0.0, "effects.rolling_resistance.wall_mu_r": 0.0})
    assert critical_step(case) == critical_step(bare)           # a constant torque adds no stiffness
    assert "rolling_resistance" not in " ".join(Simulation(bare).plan.effects())
    assert "troll[" not in Simulation(bare).kernel.SOURCE    # absent from the step when mu_r = wall_mu_r = 0


def test_the_total_normal_force_option_follows_the_dashpot():
    case, *_ = rolling_case(**{"effects.rolling_resistance.normal_force": "total"})
    src = Simulation(case).kernel.SOURCE
    assert "abs(fn)" in src and "abs(fe)" not in src


def test_pymunk_and_yade_refuse_it_with_every_reason():
    from adapters.rigid import PymunkAdapter
    from adapters.yade import YadeAdapter
    case, *_ = rolling_case()
    with pytest.raises(UnsupportedEffectError) as e:
        PymunkAdapter().check(case)
    msg = str(e.value)
    assert "rolling_resistance" in msg and "no rolling-resistance torque" in msg and "[specimen]" in msg
    with pytest.raises(UnsupportedEffectError) as e:
        YadeAdapter().check(case)
    msg = str(e.value)       # the constant torque and the elastic |Fn|: both named (frictional walls run on YADE)
    assert "model = constant" in msg and "normalized" in msg and "normal_force" in msg
    assert "wall_phi_deg" not in msg


def squeezed_spin() -> dict:
    """Two discs squeezed in a frictionless box (overlap 1e-5 m everywhere), the first spinning at 20 rad/s:
    the pair's friction and the viscous rolling resistance of YADE's convention (model = viscous,
    M = -mu_r |Fn| w_rel, mu_r in m s; |Fn| after dashpot and clip) bring the spins to rest."""
    r, ov = 0.010, 1e-5
    x1 = r - ov
    x2 = x1 + 2 * r - ov
    return {"case": {"name": "squeezed_spin"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
            "particles": {"list": [{"x": x1, "y": 0.02, "r": r, "omega": 20.0}, {"x": x2, "y": 0.02, "r": r}],
                          "overlap_tolerance": 0.01},
            "walls": [{"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
                      {"name": "right", "point": [x2 + r - ov, 0.0], "normal": [-1.0, 0.0]},
                      {"name": "bottom", "point": [0.0, 0.02 - r + ov], "normal": [0.0, 1.0]},
                      {"name": "top", "point": [0.0, 0.02 + r - ov], "normal": [0.0, -1.0]}],
            "effects": {"normal_spring": {"kn": KN}, "tangential_spring": {"kt": KT, "lever": "contact_point"},
                        "dashpots": {"beta": 5e-4}, "coulomb": {"phi_deg": 30.0},
                        "rolling_resistance": {"mu_r": 2e-4, "wall_mu_r": 2e-4, "model": "viscous",
                                               "normal_force": "total"}},
            "time": {"dt": 1e-5}, "output": {"series_every": 100, "snapshot_every": 500},
            "stages": [{"name": "spin", "duration": 0.05}]}


def test_viscous_model_is_yades_torque_and_maps_to_its_materials():
    from adapters.yade import YadeAdapter, script
    case = case_from_dict(squeezed_spin())
    YadeAdapter().check(case)
    text = script(case)
    assert "MR = 0.0002" in text and "MR_W = 0.0002" in text and text.count("mRtype=1") == 2
    sim = Simulation(case)
    fn = KN * 1e-5                       # at rest: |Fn| = Kn overlap (the dashpot's share is 1e-7 of it)
    wrel = sim.omega[0] - sim.omega[1]   # disc 0 touches disc 1 and three walls (left, bottom, top)
    assert sim.troll[0] == pytest.approx(-2e-4 * fn * (wrel + 3 * sim.omega[0]), rel=1e-5)


# YADE 2023.02a against the reference on squeezed_spin (measured 3.6e-13 of the largest spin, 1.4e-14 in x, 8e-13
# of the normal force): held to 1e-5, the tolerance of the oblique impact for YADE in
# tests/test_adapter_conformance.py (YADE turns the shear force to first order). The contacts' ft is not
# compared: YADE's reader rebuilds the viscous shear of sticking contacts differently from the reference at
# the first snapshots with or without rolling resistance (a reader matter, reported separately).
RTOL_ROLLING_YADE = 1e-5


def test_live_squeezed_spin_agrees_with_yade(tmp_path):
    require("yade")
    from adapters.yade import YadeAdapter
    from reference_dem.engine import run_case
    from reference_dem.results import load_run
    case = case_from_dict(squeezed_spin())
    run_case(case, tmp_path / "ref")
    YadeAdapter().run(case, tmp_path / "yade")
    r, y = load_run(tmp_path / "ref"), load_run(tmp_path / "yade")
    assert len(r.particles) == len(y.particles)
    for col in ("x", "y", "vx", "vy", "omega"):
        scale = float(np.abs(r.particles[col]).max())
        assert np.max(np.abs(r.particles[col] - y.particles[col])) <= RTOL_ROLLING_YADE * scale, col
    m = r.contacts.merge(y.contacts, on=["snapshot", "i", "j"], suffixes=("_r", "_l"))
    assert len(m) == len(r.contacts) == len(y.contacts)
    assert np.max(np.abs(m.fn_r - m.fn_l)) <= RTOL_ROLLING_YADE * float(m.fn_r.max())
    spin = r.particles[r.particles.id == 0].omega
    assert spin.iloc[0] == pytest.approx(20.0, rel=1e-3) and abs(spin.iloc[-1]) < 1e-3     # brought to rest


def test_liggghts_deck_maps_it_and_refuses_what_cdt_cannot_do():
    from adapters.liggghts import LiggghtsAdapter, deck
    case, *_ = rolling_case()
    text = deck(case)["in.deck"]
    assert "rolling_friction cdt" in text and "coefficientRollingFriction peratomtypepair 2 0.05 0.05" in text
    bad, *_ = rolling_case("contact_point", "contact_point", **{"effects.rolling_resistance.normal_force": "total"})
    with pytest.raises(UnsupportedEffectError) as e:
        LiggghtsAdapter().check(bad)
    assert "normal_force" in str(e.value) and "wall_radius" in str(e.value)


# LIGGGHTS 3.8.0 against the reference on cases/rolling_disc.toml (measured 1.5e-13 of the largest value in
# x, vx, omega and 4e-13 of the normal force, through the stop and the torque's sign chatter after it): held
# to 1e-10, RTOL_OBLIQUE of tests/test_liggghts.py (the contact-level tolerance of a frictional floor).
RTOL_ROLLING_LIGGGHTS = 1e-10


def test_live_rolling_disc_agrees_with_liggghts(tmp_path):
    require("liggghts")
    from adapters.liggghts import LiggghtsAdapter
    from reference_dem.engine import run_case
    from reference_dem.results import load_run
    case = load_case(CASE)
    run_case(case, tmp_path / "ref")
    LiggghtsAdapter().run(case, tmp_path / "lig")
    r, y = load_run(tmp_path / "ref"), load_run(tmp_path / "lig")
    assert len(r.particles) == len(y.particles)
    for col in ("x", "y", "vx", "omega"):
        scale = float(np.abs(r.particles[col]).max())
        assert np.max(np.abs(r.particles[col] - y.particles[col])) <= RTOL_ROLLING_LIGGGHTS * scale, col
    m = r.contacts.merge(y.contacts, on=["snapshot", "i", "j"], suffixes=("_r", "_l"))
    assert len(m) == len(r.contacts) == len(y.contacts)
    for col in ("fn", "ft"):
        assert np.max(np.abs(m[col + "_r"] - m[col + "_l"])) <= RTOL_ROLLING_LIGGGHTS * float(m.fn_r.max()), col
    moving = r.particles[r.particles.id == 0]
    assert moving.vx.iloc[0] == pytest.approx(V0) and abs(moving.vx.iloc[-1]) < 1e-4    # it rolled and stopped
