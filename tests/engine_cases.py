"""Shared by the engine tests (reference vs YADE vs LIGGGHTS): small cases as case dicts (each call
returns a fresh dict, to edit freely before case_from_dict), the biaxial46 branch without a run, the
committed raw output in tests/data/ and its reader, and what the conformance suite knows of each
external engine (EXTERNAL)."""
import copy
import shutil
from dataclasses import dataclass
from pathlib import Path

from adapters import get_adapter
from reference_dem.case import branch_case, load_case, state_of_case
from reference_dem.results import load_run

DATA = Path(__file__).parent / "data"          # committed raw output of the engines, one case each
BIAXIAL = Path(__file__).parent.parent / "cases" / "biaxial46.toml"

BASE = {
    "geometry": {"thickness": 0.01},
    "material": {"density": 2650.0},
    "time": {"dt": 1e-4},
    "output": {"series_every": 10, "snapshot_every": 100},
}


def case_dict(name, particles, effects, walls=(), duration=0.05, dt=1e-4):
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
    return case_dict("head_on", [{"x": -0.010075, "y": 0.0, "r": 0.01, "vx": 0.5},
                             {"x": 0.010075, "y": 0.0, "r": 0.01, "vx": -0.5}], dict(CONTACT))


def oblique():
    """Two discs (R 10 and 8 mm) meeting off-centre with spin: friction, sliding then sticking."""
    return case_dict("oblique", [{"x": -0.0101, "y": 0.003, "r": 0.01, "vx": 0.5, "vy": 0.3, "omega": 20.0},
                             {"x": 0.00815, "y": -0.003, "r": 0.008, "vx": -0.5, "vy": -0.3}],
                 {**CONTACT, **FRICTION})


def on_floor():
    """A disc dropped 0.55 mm onto a frictionless floor under gravity settles at overlap m g / Kn."""
    c = case_dict("on_floor", [{"x": 0.0, "y": 0.01055, "r": 0.01}],
              {**CONTACT, **FRICTION, "gravity": {"g": 9.81}}, walls=[FLOOR], duration=0.3, dt=2e-5)
    c["output"] = {"series_every": 500, "snapshot_every": 5000}
    return c


def sticking():
    """The oblique impact with phi 50: the contact sticks for most of its life; every step recorded."""
    c = oblique()
    c["case"]["name"] = "sticking"
    c["effects"]["coulomb"]["phi_deg"] = 50.0
    c["stages"][0]["duration"] = 0.004
    c["output"] = {"series_every": 1, "snapshot_every": 1}
    return c


def stages_case():
    """A disc under a moving top wall through four stages: every stop criterion, every wall motion."""
    top = {"name": "top", "point": [0.0, 0.03], "normal": [0.0, -1.0]}
    c = case_dict("stages", [{"x": 0.0, "y": 0.0105, "r": 0.01}], {**CONTACT, **FRICTION, "gravity": {"g": 9.81}},
                  walls=[FLOOR, top])
    c["output"] = {"series_every": 50, "snapshot_every": 0}
    c["specimen"] = {"axial": ["bottom", "top"], "lateral": ["bottom", "top"]}
    c["stages"] = [
        {"name": "settle", "duration": 0.2, "check_every": 100, "until": {"kinetic_energy_below": 1e-10}},
        {"name": "press", "duration": 0.5, "check_every": 10, "until": {"wall_force_above": {"top": 0.2}},
         "walls": {"top": {"motion": "velocity", "velocity": [0.0, -0.05]}}},
        {"name": "hold", "duration": 0.3, "check_every": 50, "until": {"servo_force_within": 0.01},
         "walls": {"top": {"motion": "servo", "target_force": 0.5, "gain": 0.01, "v_max": 0.05}}},
        {"name": "squeeze", "duration": 0.05, "check_every": 10, "until": {"axial_strain_above": 0.0002},
         "walls": {"top": {"motion": "velocity", "velocity": [0.0, -0.002]}}}]
    return c


def read_committed(engine, name, out):
    """Read DATA/<name> (``engine``'s raw output of its case.toml) with the engine's reader into ``out``:
    (the case, the run)."""
    src = DATA / name
    c = load_case(src / "case.toml")
    shutil.copytree(src, out / "engine")
    (out / "case.toml").write_text((src / "case.toml").read_text())
    meta = {"case_name": c.name, "thickness": c.thickness, "density": c.density, "dt": c.dt,
            "n_particles": c.particles.n, "case": c.raw, "effects": {k: dict(v.params) for k, v in c.effects.items()},
            "walls": [{"name": w.name, "point": w.point, "normal": w.normal} for w in c.walls],
            "engine": {"name": engine}, "engine_run": {"wall_time_s": 1.0}}
    get_adapter(engine).read_output(c, out / "engine", out, meta)
    return c, load_run(out)


def biaxial_branch():
    """The phi30 branch of biaxial46 from the case's own initial particles (no run needed)."""
    c = load_case(BIAXIAL)
    return branch_case(c, c.branches[0], state_of_case(c))


@dataclass(frozen=True)
class Engine:
    """What the suite needs to know of an external engine to ask it the common questions."""
    executable: str               # what require() looks for; the profile's default executable
    package: str                  # the Debian package the install hint names
    input_file: str               # the generated input, in engine/
    args: tuple                   # the engine's arguments for that input
    done_marker: str              # written by the generated input once every stage finished
    version_prefix: str           # the start of the version line recorded in meta.json
    crash: tuple                  # (input that makes the engine exit != 0, a word its output then names)
    hang: str                     # input that runs until the time limit
    bad_option: str               # an --engine-opt value the profile refuses, and the option's name
    data: tuple                   # committed raw output in tests/data/


EXTERNAL = {
    "yade": Engine("yade", "yade", "script.py", ("-n", "-x", "script.py"), "yade_done.txt", "Yade version: ",
                   ("raise RuntimeError('boom')\n", "boom"), "import time\ntime.sleep(30)\n", "precision=quad",
                   ("yade_head_on", "yade_on_floor")),
    "liggghts": Engine("liggghts", "liggghts", "in.deck", ("-echo", "screen", "-in", "in.deck", "-log", "log.liggghts"),
                       "lig_done.txt", "LIGGGHTS (Version LIGGGHTS-PUBLIC",
                       ("units si\nboom_command 1\n", "boom_command"), "label a\nshell sleep 1\njump SELF a\n",
                       "np=two", ("liggghts_oblique", "liggghts_on_floor")),
}


# two discs meeting obliquely with friction: the collision-event case of the compare tests, as a case file
OBLIQUE = """
[case]
name = "oblique_impact"
description = "Two R = 10 mm discs meet at 23.6 deg from head-on, with friction"
[geometry]
thickness = 0.01
[material]
density = 2650.0
[particles]
list = [
  { x = -0.010075, y = -0.004, r = 0.010, vx = 0.5 },
  { x = 0.010075, y = 0.004, r = 0.010, vx = -0.5 },
]
[effects.normal_spring]
kn = 1.0e4
[effects.tangential_spring]
kt = 5.0e3
lever = "contact_point"
[effects.dashpots]
beta = 5.0e-4
[effects.coulomb]
phi_deg = 20.0
[time]
dt = 2.0e-5
[output]
series_every = 1
snapshot_every = 50
[[stages]]
name = "impact"
duration = 0.01
"""
