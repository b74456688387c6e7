"""The assembled step: its generated text is pinned by goldens, and its arithmetic by a golden trajectory.

``tests/golden/step_*.py`` are the generated modules of two plans (the biaxial compression, and a
disc rolling with rolling resistance): any change of the generated text fails here; if the change
is intended, regenerate them with ``crossdem check CASE --show-step STAGE`` (see GOLDEN_STEPS) and
say why in the commit. ``tests/golden/trajectory_*.csv`` are a few hundred steps of two small
scenes with friction, written by the code before the effects became modules (issue 14): every
position, velocity, spin and energy must match bit for bit (repr of the float64). The order of the
floating-point operations of the step is part of the reference's physics.
"""
import csv
import io
from pathlib import Path

import pytest

from reference_dem.case import case_from_dict, load_case
from reference_dem.engine import Simulation

HERE = Path(__file__).parent
GOLDEN = HERE / "golden"
CASES = HERE.parent / "cases"

# golden file -> (case file, stage whose plan it shows)
GOLDEN_STEPS = {"step_biaxial46.py": ("biaxial46.toml", "phi30/compression"),
                "step_rolling_disc.py": ("rolling_disc.toml", "roll")}


def _walls_box(width, height, top_servo=False):
    walls = [{"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
             {"name": "right", "point": [width, 0.0], "normal": [-1.0, 0.0]},
             {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}]
    top = {"name": "top", "point": [0.0, height], "normal": [0.0, -1.0]}
    if top_servo:
        top.update(motion="servo", target_force=0.05, gain=0.002, v_max=0.05)
    return walls + [top]


def scene_friction() -> dict:
    """Six discs falling in a box onto each other: gravity, total spring with the clip, tangential springs
    (lever R - overlap/2), dashpots, Coulomb with cohesion, frictional cohesive walls, a servo top wall."""
    discs = [{"x": 0.012 + 0.021 * (k % 3) + 0.001 * k, "y": 0.011 + 0.0205 * (k // 3), "r": 0.010,
              "vx": 0.05 * (-1) ** k, "vy": -0.2, "omega": 3.0 * (k - 2)} for k in range(6)]
    return {"case": {"name": "golden_friction"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
            "particles": {"list": discs, "overlap_tolerance": 0.2}, "walls": _walls_box(0.072, 0.05, top_servo=True),
            "effects": {"gravity": {"g": 9.81}, "normal_spring": {"kn": 1e4},
                        "tangential_spring": {"kt": 5e3, "lever": "contact_point"}, "dashpots": {"beta": 5e-4},
                        "coulomb": {"phi_deg": 20.0, "cohesion": 0.002, "wall_phi_deg": 10.0,
                                    "wall_cohesion": 0.001}},
            "time": {"dt": 5e-5}, "stages": [{"name": "s", "duration": 0.02}]}


def scene_incremental() -> dict:
    """Four discs: incremental normal spring, tension allowed, tangential springs with lever R, no slip law
    (walls stick), dashpots, no gravity, a wall moving in."""
    discs = [{"x": 0.011, "y": 0.0105, "r": 0.010, "vx": 0.3, "vy": 0.1, "omega": 5.0},
             {"x": 0.0325, "y": 0.0112, "r": 0.011, "vx": -0.2, "vy": 0.0, "omega": -2.0},
             {"x": 0.021, "y": 0.030, "r": 0.008, "vx": 0.0, "vy": -0.4, "omega": 0.0},
             {"x": 0.045, "y": 0.028, "r": 0.009, "vx": -0.1, "vy": -0.1, "omega": 1.0}]
    walls = _walls_box(0.06, 0.045)
    walls[1].update(motion="velocity", velocity=[-0.05, 0.0])
    return {"case": {"name": "golden_incremental"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
            "particles": {"list": discs}, "walls": walls,
            "effects": {"normal_spring": {"kn": 1e4, "form": "incremental", "tension": "allow"},
                        "tangential_spring": {"kt": 5e3, "lever": "radius"}, "dashpots": {"beta": 5e-4}},
            "time": {"dt": 5e-5}, "stages": [{"name": "s", "duration": 0.02}]}


SCENES = {"friction": scene_friction, "incremental": scene_incremental}
ENERGIES = ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls", "d_dashpot", "d_slip",
            "d_break", "e_balance_error")


def trajectory(scene: dict, steps: int = 400, every: int = 20) -> str:
    """CSV text: step, then per disc x, y, vx, vy, omega (whole-step), then the energy account, every ``every``."""
    sim = Simulation(case_from_dict(scene))
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    n = sim.n
    w.writerow(["step"] + [f"{q}{k}" for k in range(n) for q in ("x", "y", "vx", "vy", "omega")] + list(ENERGIES))
    for _ in range(steps // every + 1):
        v, om = sim.whole_step_velocity()
        e = sim.energies()
        row = [sim.step]
        for k in range(n):
            row += [repr(float(x)) for x in (sim.pos[k, 0], sim.pos[k, 1], v[k, 0], v[k, 1], om[k])]
        w.writerow(row + [repr(float(e[c])) for c in ENERGIES])
        sim.advance(every)
    return out.getvalue()


@pytest.mark.parametrize("name", sorted(SCENES))
def test_golden_trajectory_is_reproduced_bit_for_bit(name):
    expected = (GOLDEN / f"trajectory_{name}.csv").read_text()
    got = trajectory(SCENES[name]())
    if got != expected:
        for k, (a, b) in enumerate(zip(got.splitlines(), expected.splitlines())):
            if a != b:
                diff = [(h, x, y) for h, x, y in zip(a.split(","), b.split(","), a.split(",")) if x != y]
                pytest.fail(f"trajectory_{name}.csv row {k} differs (first: {diff[:1]}); the step's arithmetic "
                            "changed")
        pytest.fail(f"trajectory_{name}.csv: a different number of rows")


@pytest.mark.parametrize("golden", sorted(GOLDEN_STEPS))
def test_generated_step_matches_its_golden(golden):
    from reference_dem.assemble import stage_plans, step_source
    case_file, stage = GOLDEN_STEPS[golden]
    src = step_source(stage_plans(load_case(CASES / case_file))[stage])
    assert src == (GOLDEN / golden).read_text(), (
        f"the generated step of {case_file} stage {stage} changed; if intended, regenerate tests/golden/{golden} "
        f"with `crossdem check cases/{case_file} --show-step {stage}` (without its first four lines)")


def test_generated_step_has_no_placeholders_and_compiles():
    from reference_dem.assemble import stage_plans, step_source
    for case_file, _ in GOLDEN_STEPS.values():
        for pl in stage_plans(load_case(CASES / case_file)).values():
            src = step_source(pl)
            compile(src, "step", "exec")
            for word in ("DAMP", "{", "}"):
                assert word not in src.replace('fastmath={"contract"}', ""), word


def test_effects_declare_disjoint_indices_and_every_slot_function_is_a_slot():
    from reference_dem import assemble
    from reference_dem.effects import INDEX, MODULES, N_ACC, N_HIST, N_PARAMS
    for prefix, n in (("P_", N_PARAMS), ("A_", N_ACC), ("H_", N_HIST)):
        assert sorted(v for k, v in INDEX.items() if k.startswith(prefix)) == list(range(n))
    slots = set(assemble.SLOTS)
    hooks = {"configure", "describe", "values", "stiffness_modes", "start_credit", "energy", "on_site", "lever"}
    for name, m in MODULES.items():
        public = {k for k, v in vars(m).items() if callable(v) and not k.startswith("_") and v.__module__ == m.__name__}
        helpers = {k for k in public if k.split("_")[0] in m.SPEC.engines}     # e.g. yade_wall_mr, for an adapter
        assert public <= slots | hooks | helpers, (name, public - slots - hooks - helpers)


def test_cli_check_show_step_prints_the_golden(capsys):
    from crossdem.cli import main
    assert main(["check", str(CASES / "biaxial46.toml"), "--show-step", "phi30/compression"]) == 0
    out = capsys.readouterr().out
    assert out.split("# step of stage 'phi30/compression':\n", 1)[1] == (GOLDEN / "step_biaxial46.py").read_text()
    assert main(["check", str(CASES / "biaxial46.toml"), "--show-step", "nope"]) == 2
    assert "phi15/compression" in capsys.readouterr().err
