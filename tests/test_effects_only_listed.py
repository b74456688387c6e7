"""Principle 3: what a case does not list is not computed.

The step is generated from the listed effects; these tests poison the run-time parameter of an
effect that is not listed (a huge gravity, dashpot or friction value) and check the motion is
untouched, while the same poison in a scene that lists the effect changes it. So each test
fails if an unlisted effect is evaluated, and cannot pass by accident.
"""
import numpy as np
import pytest

from reference_dem import assemble as asm
from reference_dem.case import case_from_dict
from reference_dem.engine import Simulation


def scene(effects: dict, vy: float = 0.0) -> dict:
    return {
        "case": {"name": "one_disc"},
        "geometry": {"thickness": 0.01},
        "material": {"density": 2650.0},
        "particles": {"list": [{"x": 0.05, "y": 0.0101, "r": 0.01, "vx": 0.3, "vy": vy}]},
        "walls": [{"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}],
        "effects": {"normal_spring": {"kn": 1e4}, **effects},
        "time": {"dt": 1e-4},
        "stages": [{"name": "s", "duration": 0.01}],
    }


def run_poisoned(effects, index, poison, steps=200, vy=0.0):
    sim = Simulation(case_from_dict(scene(effects, vy)))
    sim.p[index] = poison
    sim.advance(steps)
    return sim.pos.copy(), sim.vel.copy()


def test_gravity_not_evaluated_without_gravity_effect():
    pos, vel = run_poisoned({}, asm.P_G, 1e6)
    assert vel[0, 1] == 0.0 and pos[0, 1] == 0.0101
    pos_g, vel_g = run_poisoned({"gravity": {"g": 9.81}}, asm.P_G, 1e6)
    assert vel_g[0, 1] < -1.0          # the same poison acts when gravity is listed


def test_dashpot_not_evaluated_without_dashpots_effect():
    # the disc hits the wall: an evaluated dashpot with Cn = 15 N s/m (damping ratio ~0.8) kills the bounce
    pos, vel = run_poisoned({}, asm.P_CN, 15.0, vy=-0.5)
    pos_d, vel_d = run_poisoned({"dashpots": {"beta": 5e-4}}, asm.P_CN, 15.0, vy=-0.5)
    assert vel[0, 1] > 0.49            # elastic bounce, untouched
    assert 0.0 <= vel_d[0, 1] < 0.25   # the poisoned dashpot acts when listed


def test_friction_not_evaluated_without_coulomb_or_wall_friction():
    base = {"gravity": {"g": 9.81}, "tangential_spring": {"kt": 5e3},
            "coulomb": {"phi_deg": 30.0, "wall_phi_deg": 0.0}}
    _, vel = run_poisoned(base, asm.P_TANPHI_W, 1e6)
    assert vel[0, 0] == pytest.approx(0.3, abs=0.0)   # frictionless walls: no tangential force at all
    base["coulomb"]["wall_phi_deg"] = 20.0
    _, vel_f = run_poisoned(base, asm.P_TANPHI_W, 1e6)
    assert vel_f[0, 0] < 0.29


def test_generated_step_lists_only_the_case_effects():
    sim = Simulation(case_from_dict(scene({})))
    src = sim.kernel.SOURCE
    assert sim.plan.effects() == ["normal_spring(total, tension=clip)"]
    for absent in ("- g", "cn * vn", "P_TANPHI]", "torque[j] -=", "servo.shape", "omega[i] +="):
        assert absent not in src, absent
    full = Simulation(case_from_dict(scene({"gravity": {"g": 9.81}, "dashpots": {"beta": 5e-4},
                                            "tangential_spring": {"kt": 5e3}, "coulomb": {"phi_deg": 30.0}})))
    for present in ("- g", "cn * vn", "P_TANPHI]", "torque[j] -=", "omega[i] +="):
        assert present in full.kernel.SOURCE, present


def test_unlisted_rotation_leaves_spin_untouched():
    sim = Simulation(case_from_dict(scene({})))
    sim.omega[:] = 3.0
    sim.advance(100)
    assert np.all(sim.omega == 3.0) and np.all(sim.theta == 0.0)


def test_rolling_resistance_not_evaluated_unless_listed_with_a_coefficient():
    # a disc sliding and spinning on a frictional floor: a poisoned rolling coefficient changes nothing
    # unless rolling_resistance is listed with wall_mu_r > 0 (mu_r = wall_mu_r = 0: not in the step at all)
    base = {"gravity": {"g": 9.81}, "tangential_spring": {"kt": 5e3},
            "coulomb": {"phi_deg": 30.0, "wall_phi_deg": 20.0}}
    _, vel = run_poisoned(base, asm.P_MUR_W, 1e6)
    _, vel0 = run_poisoned(base, asm.P_MUR_W, 0.0)
    assert np.array_equal(vel, vel0)
    zero = {**base, "rolling_resistance": {"mu_r": 0.0, "wall_mu_r": 0.0}}
    _, vel_z = run_poisoned(zero, asm.P_MUR_W, 1e6)
    assert np.array_equal(vel_z, vel0)
    listed = {**base, "rolling_resistance": {"mu_r": 0.0, "wall_mu_r": 1e-3}}
    _, vel_r = run_poisoned(listed, asm.P_MUR_W, 1e6)
    assert not np.allclose(vel_r, vel0)                 # the same poison acts when the effect is listed
