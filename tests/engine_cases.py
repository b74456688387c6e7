"""Small cases shared by the engine tests (reference vs YADE vs LIGGGHTS), as case dicts."""
import copy

BASE = {
    "geometry": {"thickness": 0.01},
    "material": {"density": 2650.0},
    "time": {"dt": 1e-4},
    "output": {"series_every": 10, "snapshot_every": 100},
}


def _case(name, particles, effects, walls=(), duration=0.05, dt=1e-4):
    c = copy.deepcopy(BASE)
    c["case"] = {"name": name}
    c["particles"] = {"list": particles}
    c["effects"] = copy.deepcopy(effects)
    c["walls"] = copy.deepcopy(list(walls))
    c["time"]["dt"] = dt
    c["stages"] = [{"name": "run", "duration": duration}]
    return c


FLOOR = {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}
CONTACT = {"normal_spring": {"kn": 1e4}, "dashpots": {"beta": 5e-4}}
FRICTION = {"tangential_spring": {"kt": 5e3, "lever": "contact_point"}, "coulomb": {"phi_deg": 15.0}}


def head_on():
    """Two R = 10 mm discs at 0.5 m/s each; first overlap mid-step (C12)."""
    return _case("head_on", [{"x": -0.010075, "y": 0.0, "r": 0.01, "vx": 0.5},
                             {"x": 0.010075, "y": 0.0, "r": 0.01, "vx": -0.5}], dict(CONTACT))


def oblique():
    """Two discs (R 10 and 8 mm) meeting off-centre with spin: friction, sliding then sticking."""
    return _case("oblique", [{"x": -0.0101, "y": 0.003, "r": 0.01, "vx": 0.5, "vy": 0.3, "omega": 20.0},
                             {"x": 0.00815, "y": -0.003, "r": 0.008, "vx": -0.5, "vy": -0.3}],
                 {**CONTACT, **FRICTION})


def on_floor():
    """A disc dropped 0.55 mm onto a frictionless floor under gravity settles at overlap m g / Kn."""
    c = _case("on_floor", [{"x": 0.0, "y": 0.01055, "r": 0.01}],
              {**CONTACT, **FRICTION, "gravity": {"g": 9.81}}, walls=[FLOOR], duration=0.3, dt=2e-5)
    c["output"] = {"series_every": 500, "snapshot_every": 5000}
    return c
