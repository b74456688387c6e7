"""The case loader: every bad input is a CaseError naming the key, the value and what was expected.

Also: ``--set`` overrides, seeded generation of an assembly, the time-step guard and the TOML
writer. No test here runs the engine (only ``plan``/``critical_step``), so nothing compiles.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from crossdem.cli import main
from reference_dem.case import (apply_override, case_from_dict, dump_toml, load_case, parse_override)
from reference_dem.effects import EFFECTS
from reference_dem.errors import CaseError, TimeStepError
from reference_dem.timestep import check_time_step, critical_step

ROOT = Path(__file__).resolve().parents[1]
IMPACT = ROOT / "cases" / "two_disc_impact.toml"


# ----------------------------------------------------------------------------- case builders
def impact() -> dict:
    """The raw two-disc impact case (fresh copy)."""
    return tomllib.loads(IMPACT.read_text())


def box() -> dict:
    """A 0.1 m x 0.1 m box with four named walls (one servo, one moving), friction and two stages."""
    return {
        "case": {"name": "box", "description": "discs in a box"},
        "geometry": {"thickness": 0.01},
        "material": {"density": 2650.0},
        "walls": [
            {"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
            {"name": "top", "point": [0.0, 0.1], "normal": [0.0, -1.0],
             "motion": "servo", "target_force": 10.0, "gain": 1e-3, "v_max": 0.1},
            {"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
            {"name": "right", "point": [0.1, 0.0], "normal": [-1.0, 0.0],
             "motion": "velocity", "velocity": [-0.01, 0.0]},
        ],
        "particles": {"list": [
            {"x": 0.02, "y": 0.02, "r": 0.01},
            {"x": 0.05, "y": 0.02, "r": 0.01, "vx": 0.1},
            {"x": 0.05, "y": 0.06, "r": 0.008, "omega": 2.0},
        ]},
        "effects": {"normal_spring": {"kn": 1e5}, "tangential_spring": {"kt": 5e4},
                    "dashpots": {"beta": 1e-4}, "coulomb": {"phi_deg": 30.0}, "gravity": {"g": 9.81}},
        "time": {"dt": 1e-5},
        "output": {"series_every": 10},
        "stages": [
            {"name": "settle", "duration": 0.01, "until": {"kinetic_energy_below": 1e-9},
             "walls": {"top": {"motion": "fixed"}}},
            {"name": "press", "duration": 0.02},
        ],
    }


def generated(seed=7, region=(0.0, 0.0, 0.1, 0.1), counts=(12, 6), gap=0.02) -> dict:
    d = impact()
    d["particles"] = {"generate": {"radii": [0.004, 0.006], "counts": list(counts), "seed": seed,
                                   "region": list(region), "gap": gap}}
    return d


def case_error(data: dict, key: str, value=..., expected_has: str | tuple = ()) -> CaseError:
    """Load data; require a CaseError naming `key` (and `value`), whose message says all three."""
    with pytest.raises(CaseError) as info:
        case_from_dict(data)
    e = info.value
    assert e.key == key, f"CaseError names {e.key!r}, expected {key!r}: {e}"
    msg = str(e)
    assert f"'{key}'" in msg
    assert e.expected and e.expected in msg
    if value is not ...:
        assert e.value == value, f"CaseError value {e.value!r}, expected {value!r}"
        assert repr(e.value) in msg
    for part in (expected_has,) if isinstance(expected_has, str) else expected_has:
        assert part in e.expected, f"{part!r} not in expectation {e.expected!r}"
    return e


def test_the_builders_are_valid_cases():
    """The fixtures the error tests perturb load cleanly, so each error below is the perturbation's."""
    assert case_from_dict(impact()).particles.n == 2
    c = case_from_dict(box())
    assert [w.name for w in c.walls] == ["bottom", "top", "left", "right"]
    assert c.walls[1].motion.kind == "servo" and c.walls[1].motion.target_force == 10.0
    assert c.stages[0].walls["top"].kind == "fixed" and c.stages[1].walls["top"].kind == "fixed"
    assert case_from_dict(generated()).particles.n == 18


# ----------------------------------------------------------------------------- unknown keys and names
def test_unknown_top_level_key():
    d = impact()
    d["colour"] = "red"
    case_error(d, "colour", "red", ("unknown key 'colour'", "effects", "particles", "time"))


def test_unknown_key_inside_a_table():
    d = impact()
    d["effects"]["dashpots"]["betta"] = 5e-4
    case_error(d, "effects.dashpots.betta", 5e-4, ("unknown key 'betta'", "did you mean 'beta'?"))


@pytest.mark.parametrize("path", [("time", "dtt"), ("geometry", "thick"), ("output", "every"),
                                  ("case", "title")])
def test_unknown_key_in_other_tables(path):
    d = impact()
    d[path[0]][path[1]] = 1.0
    case_error(d, ".".join(path), 1.0, f"unknown key '{path[1]}'")


def test_unknown_key_in_a_particle_and_a_wall_and_a_stage():
    d = impact()
    d["particles"]["list"][1]["mass"] = 1.0
    case_error(d, "particles.list[1].mass", 1.0, "unknown key 'mass'")
    d = box()
    d["walls"][2]["colour"] = "red"
    case_error(d, "walls[2].colour", "red", "unknown key 'colour'")
    d = box()
    d["stages"][1]["steps"] = 10
    case_error(d, "stages[1].steps", 10, "unknown key 'steps'")


def test_unknown_effect_name_lists_the_valid_ones():
    d = impact()
    d["effects"]["friction"] = {"phi_deg": 30.0}
    e = case_error(d, "effects.friction", {"phi_deg": 30.0}, "effect name")
    for name in EFFECTS:
        assert name in e.expected


def test_missing_required_parameter():
    d = impact()
    del d["effects"]["normal_spring"]["kn"]
    case_error(d, "effects.normal_spring.kn", None, "missing")


def test_missing_contact_law():
    d = impact()
    del d["effects"]["normal_spring"]
    del d["effects"]["dashpots"]           # else dashpots' own requirement is named first
    case_error(d, "effects.normal_spring", None, "normal_spring")


def test_effect_requiring_another():
    d = impact()
    d["effects"]["coulomb"] = {"phi_deg": 30.0}
    case_error(d, "effects.coulomb", expected_has=("tangential_spring", "coulomb"))


# ----------------------------------------------------------------------------- unphysical values
@pytest.mark.parametrize("r", [-0.01, 0.0])
def test_non_positive_radius(r):
    d = impact()
    d["particles"]["list"][0]["r"] = r
    case_error(d, "particles.list[0].r", r, "(0, inf)")


@pytest.mark.parametrize("effect,param", [("normal_spring", "kn"), ("tangential_spring", "kt")])
@pytest.mark.parametrize("k", [-1.0, 0.0])
def test_non_positive_stiffness(effect, param, k):
    d = box()
    d["effects"][effect][param] = k
    case_error(d, f"effects.{effect}.{param}", k, "(0, inf)")


@pytest.mark.parametrize("key", ["phi_deg", "wall_phi_deg"])
@pytest.mark.parametrize("phi", [90.0, -1.0, 120.0])
def test_friction_angle_outside_0_90(key, phi):
    d = box()
    d["effects"]["coulomb"][key] = phi
    case_error(d, f"effects.coulomb.{key}", phi, "[0, 90)")


@pytest.mark.parametrize("phi", [0.0, 89.9])
def test_friction_angle_inside_0_90_is_accepted(phi):
    d = box()
    d["effects"]["coulomb"]["phi_deg"] = phi
    assert case_from_dict(d).param("coulomb", "phi_deg") == phi


@pytest.mark.parametrize("key,value", [(("geometry", "thickness"), 0.0), (("material", "density"), -1.0),
                                       (("time", "dt"), 0.0), (("effects", "dashpots", "beta"), -1e-4)])
def test_other_out_of_range_numbers(key, value):
    d = impact()
    node = d
    for k in key[:-1]:
        node = node[k]
    node[key[-1]] = value
    case_error(d, ".".join(key), value, "a number in")


# ----------------------------------------------------------------------------- placement
def _overlapping_pair(overlap_fraction: float, tol: float | None) -> dict:
    d = impact()
    r = 0.010
    d["particles"]["list"][0]["x"] = -(r - 0.5 * overlap_fraction * r)
    d["particles"]["list"][1]["x"] = +(r - 0.5 * overlap_fraction * r)
    if tol is not None:
        d["particles"]["overlap_tolerance"] = tol
    return d


def test_overlapping_discs_beyond_tolerance():
    e = case_error(_overlapping_pair(0.1, None), "particles[0]", expected_has="overlap_tolerance")
    assert e.value["with"] == 1 and e.value["overlap"] == pytest.approx(0.1 * 0.010, rel=1e-9)
    e = case_error(_overlapping_pair(0.1, 0.05), "particles[0]", expected_has="overlap_tolerance")


def test_overlapping_discs_within_tolerance_are_accepted():
    c = case_from_dict(_overlapping_pair(0.1, 0.11))
    assert c.particles.overlap_tolerance == 0.11
    assert c.particles.x[1] - c.particles.x[0] == pytest.approx(0.019, rel=1e-12)


def test_overlap_check_does_not_depend_on_the_order_of_the_list():
    """The pair check sorts by x: an overlapping pair listed far apart is still found."""
    d = box()
    d["particles"]["list"].append({"x": 0.0205, "y": 0.0385, "r": 0.01})   # overlaps disc 0 (and not 2)
    e = case_error(d, "particles[0]", expected_has="overlap_tolerance")
    assert e.value["with"] == 3


@pytest.mark.parametrize("y,wall", [(-0.01, "bottom"), (0.0, "bottom"), (0.15, "top")])
def test_disc_centre_outside_a_wall(y, wall):
    d = box()
    d["particles"]["list"][2]["y"] = y
    e = case_error(d, "particles[2]", expected_has=f"'{wall}'")
    assert e.value == {"x": 0.05, "y": y}


def test_disc_overlapping_a_wall_beyond_tolerance():
    d = box()
    d["particles"]["list"][2]["y"] = 0.1 - 0.8 * 0.008          # 0.2 r into the top wall
    e = case_error(d, "particles[2]", expected_has=("'top'", "overlap_tolerance"))
    assert e.value["overlap"] == pytest.approx(0.2 * 0.008, rel=1e-9)
    d["particles"]["overlap_tolerance"] = 0.1
    case_error(d, "particles[2]", expected_has="'top'")
    d["particles"]["overlap_tolerance"] = 0.25
    assert case_from_dict(d).particles.y[2] == pytest.approx(0.0936)


def test_non_unit_wall_normal():
    d = box()
    d["walls"][0]["normal"] = [0.0, 2.0]
    case_error(d, "walls[0].normal", [0.0, 2.0], "unit vector")
    d["walls"][0]["normal"] = [0.0, 1.0 + 1e-6]
    case_error(d, "walls[0].normal", expected_has="unit vector")


@pytest.mark.parametrize("missing", ["target_force", "gain", "v_max"])
def test_servo_wall_missing_parameter(missing):
    d = box()
    del d["walls"][1][missing]
    case_error(d, f"walls[1].{missing}", None, "missing")


def test_servo_wall_in_a_stage_missing_target_force():
    d = box()
    d["stages"][1]["walls"] = {"top": {"motion": "servo", "gain": 1e-3, "v_max": 0.1}}
    case_error(d, "stages[1].walls.top.target_force", None, "missing")


def test_unknown_wall_motion_and_unknown_wall_in_a_stage():
    d = box()
    d["walls"][0]["motion"] = "shake"
    case_error(d, "walls[0].motion", "shake", ("unknown value 'shake'", "valid: fixed, velocity, servo"))
    d = box()
    d["stages"][0]["walls"] = {"roof": {"motion": "fixed"}}
    case_error(d, "stages[0].walls.roof", {"motion": "fixed"}, ("bottom", "top", "left", "right"))


def test_duplicate_wall_name():
    d = box()
    d["walls"][2]["name"] = "bottom"
    case_error(d, "walls[2].name", "bottom", "not used before")


# ----------------------------------------------------------------------------- stages
def test_stage_without_duration():
    d = box()
    del d["stages"][0]["duration"]       # it has 'until' criteria: still needs a duration
    case_error(d, "stages[0].duration", None, "duration")
    d = impact()
    del d["stages"][0]["duration"]
    case_error(d, "stages[0].duration", None, "duration")


def test_unknown_stage_criterion():
    d = box()
    d["stages"][0]["until"] = {"energy_below": 1e-9}
    case_error(d, "stages[0].until.energy_below", 1e-9, ("stop criterion", "kinetic_energy_below"))


def test_no_stages():
    d = impact()
    d["stages"] = []
    case_error(d, "stages", [], "non-empty")


# ----------------------------------------------------------------------------- wrong types
@pytest.mark.parametrize("path,value,expected", [
    (("time", "dt"), "1e-4", "a number in"),                       # a string for a number
    (("time", "dt"), True, "a number in"),                         # a bool for a number
    (("geometry", "thickness"), False, "a number in"),
    (("effects", "normal_spring", "kn"), "1e4", "a number in"),
    (("effects", "normal_spring", "kn"), True, "a number in"),
    (("effects", "normal_spring", "kn"), [1e4], "a number in"),
    (("effects", "normal_spring", "form"), 1, "'total'"),
    (("time", "force"), 1, "true or false"),                       # a number for a bool
    (("output", "series_every"), True, "an integer"),              # a bool for an integer
    (("output", "series_every"), 10.0, "an integer"),
    (("case", "name"), 5, "a string"),
    (("effects", "dashpots"), 5e-4, "a table"),
])
def test_wrong_types(path, value, expected):
    d = impact()
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    case_error(d, ".".join(path), value, expected)


@pytest.mark.parametrize("value", ["0.0", True, None, float("nan"), float("inf")])
def test_wrong_types_in_a_particle(value):
    d = impact()
    d["particles"]["list"][0]["x"] = value
    case_error(d, "particles.list[0].x", expected_has="a number")


def test_wrong_types_in_a_wall_vector():
    d = box()
    d["walls"][3]["velocity"] = [True, 0.0]
    case_error(d, "walls[3].velocity", [True, 0.0], "2 finite numbers")
    d["walls"][3]["velocity"] = [0.1]
    case_error(d, "walls[3].velocity", [0.1], "2 finite numbers")


def test_load_case_file_errors(tmp_path):
    with pytest.raises(CaseError) as info:
        load_case(tmp_path / "nope.toml")
    assert info.value.key == "case file" and "nope.toml" in str(info.value)
    bad = tmp_path / "bad.toml"
    bad.write_text("[case\nname = 1\n")
    with pytest.raises(CaseError) as info:
        load_case(bad)
    assert info.value.key == "case file" and "valid TOML" in info.value.expected


# ----------------------------------------------------------------------------- overrides
@pytest.mark.parametrize("text,key,value", [
    ("time.dt=5e-5", "time.dt", 5e-5),
    (" time.dt = 5e-5 ", "time.dt", 5e-5),
    ("walls.top.motion=fixed", "walls.top.motion", "fixed"),         # bare word: a string
    ('walls.top.motion="fixed"', "walls.top.motion", "fixed"),
    ("walls.right.velocity=[0.0, -0.02]", "walls.right.velocity", [0.0, -0.02]),
    ("time.force=true", "time.force", True),
    ("output.series_every=5", "output.series_every", 5),
    ("case.description=a=b", "case.description", "a=b"),            # split at the first '='
])
def test_parse_override(text, key, value):
    k, v = parse_override(text)
    assert (k, v) == (key, value)
    assert type(v) is type(value)


def test_parse_override_without_equals():
    with pytest.raises(CaseError) as info:
        parse_override("time.dt")
    assert "key.path=value" in info.value.expected


def test_override_time_step(tmp_path):
    c = load_case(IMPACT, ["time.dt=5e-5"])
    assert c.dt == 5e-5 and c.raw["time"]["dt"] == 5e-5
    assert load_case(IMPACT).dt == 1e-4                     # the file is not touched


def test_override_wall_motion_by_name(tmp_path):
    path = tmp_path / "box.toml"
    path.write_text(dump_toml(box()))
    c = load_case(path, ["walls.bottom.motion=velocity", "walls.bottom.velocity=[0.0, 0.01]",
                         "walls.right.velocity=[-0.02, 0.0]"])
    bottom, right = c.walls[0].motion, c.walls[3].motion
    assert (bottom.kind, bottom.velocity) == ("velocity", (0.0, 0.01))
    assert (right.kind, right.velocity) == ("velocity", (-0.02, 0.0))
    assert c.walls[1].motion.kind == "servo" and c.walls[2].motion.kind == "fixed"


def test_override_stage_by_name_and_new_table():
    c = load_case(IMPACT, ["stages.impact.duration=0.01", "neighbours.skin=0.001"])
    assert c.stages[0].duration == 0.01 and c.skin == 0.001


def test_override_validated_like_the_file():
    with pytest.raises(CaseError) as info:
        load_case(IMPACT, ["effects.normal_spring.kn=-1"])
    assert (info.value.key, info.value.value) == ("effects.normal_spring.kn", -1.0)
    with pytest.raises(CaseError) as info:
        load_case(IMPACT, ["time.dtt=1e-5"])
    assert info.value.key == "time.dtt"


def test_override_of_a_missing_named_item():
    d = box()
    with pytest.raises(CaseError) as info:
        apply_override(d, "walls.roof.motion", "fixed")
    assert (info.value.key, info.value.value) == ("walls.roof", "roof")
    with pytest.raises(CaseError) as info:
        apply_override(d, "stages.name", "x")            # a key of the array itself, not of an item
    assert info.value.key == "stages.name"


@pytest.mark.parametrize("key", ["time.dt.x", "case.name.x", "time.dt.x.y"])
def test_override_through_a_scalar_is_a_case_error(key):
    d = impact()
    with pytest.raises(CaseError):
        apply_override(d, key, 1)


# ----------------------------------------------------------------------------- generated assemblies
def _pair_clearance(x, y, r):
    """min over pairs of (centre distance - r_i - r_j)."""
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    gap = np.hypot(dx, dy) - (r[:, None] + r[None, :])
    gap[np.diag_indices(len(r))] = np.inf
    return gap.min()


def test_generated_assembly_is_deterministic_for_a_seed():
    a = case_from_dict(generated(seed=7)).particles
    b = case_from_dict(generated(seed=7)).particles
    c = case_from_dict(generated(seed=8)).particles
    for col in ("x", "y", "r"):
        assert np.array_equal(getattr(a, col), getattr(b, col))
    assert not np.array_equal(a.x, c.x) and not np.array_equal(a.y, c.y)
    assert sorted(a.r) == sorted(c.r)                       # same discs, other places
    assert a.generator["seed"] == 7


@pytest.mark.parametrize("seed", [0, 1, 2, 12345])
def test_generated_assembly_is_clear_and_inside_the_region(seed):
    region = (-0.02, 0.01, 0.06, 0.07)
    gap = 0.05
    p = case_from_dict(generated(seed=seed, region=region, counts=(20, 10), gap=gap)).particles
    assert p.n == 30
    assert np.count_nonzero(p.r == 0.004) == 20 and np.count_nonzero(p.r == 0.006) == 10
    assert _pair_clearance(p.x, p.y, p.r) >= gap * 0.004 - 1e-15
    xmin, ymin, xmax, ymax = region
    assert np.all(p.x - p.r >= xmin) and np.all(p.x + p.r <= xmax)
    assert np.all(p.y - p.r >= ymin) and np.all(p.y + p.r <= ymax)
    assert np.all(p.vx == 0) and np.all(p.vy == 0) and np.all(p.omega == 0)


def test_generated_assembly_inside_walls_loads():
    d = box()
    d["particles"] = generated(region=(0.0, 0.0, 0.1, 0.1))["particles"]
    assert case_from_dict(d).particles.n == 18


@pytest.mark.parametrize("region", [(0.0, 0.0, 0.03, 0.03),      # far too many discs for it
                                    (0.0, 0.0, 0.011, 0.1)])     # narrower than a diameter
def test_too_small_region(region):
    d = generated(region=region, counts=(40, 20))
    case_error(d, "particles.generate.region", list(region), "region")


def test_generate_bad_parameters():
    d = generated()
    d["particles"]["generate"]["counts"] = [1]
    case_error(d, "particles.generate.counts", [1], "2 non-negative integers")
    d = generated()
    d["particles"]["generate"]["radii"][1] = -0.006
    case_error(d, "particles.generate.radii[1]", -0.006, "(0, inf)")
    d = generated(region=(0.1, 0.0, 0.0, 0.1))
    case_error(d, "particles.generate.region", [0.1, 0.0, 0.0, 0.1], "xmax > xmin")
    d = impact()
    d["particles"]["generate"] = generated()["particles"]["generate"]   # both list and generate
    case_error(d, "particles.list", None, "exactly one")


# ----------------------------------------------------------------------------- time-step guard
def _impact_dt_crit() -> float:
    """The docstring's estimate for the impact case, by hand: disc-disc normal mode with dashpots."""
    m = 2650.0 * math.pi * 0.010 ** 2 * 0.01
    w = math.sqrt(1.0e4 / (m / 2))
    z = 0.5 * 5.0e-4 * w
    return 2.0 / w * (math.sqrt(1.0 + z * z) - z)


def test_critical_step_estimate():
    dt_crit, detail = critical_step(case_from_dict(impact()))
    assert dt_crit == pytest.approx(_impact_dt_crit(), rel=1e-12)
    assert "disc-disc normal" in detail


def test_time_step_above_the_estimate_raises_with_both_numbers():
    d = impact()
    d["time"]["dt"] = 2e-3
    case = case_from_dict(d)
    dt_crit = _impact_dt_crit()
    with pytest.raises(TimeStepError) as info:
        check_time_step(case)
    e = info.value
    assert e.dt == 2e-3 and e.dt_crit == pytest.approx(dt_crit, rel=1e-12)
    assert f"{2e-3:.6g}" in str(e) and f"{e.dt_crit:.6g}" in str(e)
    assert "time.force" in str(e)


def test_time_step_below_the_estimate_passes():
    d = impact()
    d["time"]["dt"] = 0.99 * _impact_dt_crit()
    assert check_time_step(case_from_dict(d)) == pytest.approx(_impact_dt_crit(), rel=1e-12)


def test_time_step_force():
    d = impact()
    d["time"]["dt"] = 2e-3
    case = case_from_dict(d)
    assert check_time_step(case, force=True) == pytest.approx(_impact_dt_crit(), rel=1e-12)
    d["time"]["force"] = True
    assert case_from_dict(d).force_dt is True
    check_time_step(case_from_dict(d))                        # no raise


def test_crossdem_check_prints_both_numbers(capsys):
    assert main(["check", str(IMPACT), "--set", "time.dt=5e-4"]) == 0
    out = capsys.readouterr().out
    dt_crit = _impact_dt_crit()
    assert "dt = 0.0005 s" in out and f"{dt_crit:.4g}" in out
    assert f"ratio {5e-4 / dt_crit:.3f}" in out
    assert "normal_spring(total, tension=clip)" in out and "dashpots" in out


def test_crossdem_check_bad_case(capsys):
    assert main(["check", str(IMPACT), "--set", "effects.dashpots.betta=1"]) == 2
    assert "effects.dashpots.betta" in capsys.readouterr().err


def test_crossdem_check_refuses_a_time_step_above_the_estimate(capsys):
    dt_crit = _impact_dt_crit()
    assert main(["check", str(IMPACT), "--set", "time.dt=2e-3"]) == 2
    err = capsys.readouterr().err
    assert "0.002" in err and f"{dt_crit:.6g}" in err
    assert main(["check", str(IMPACT), "--set", "time.dt=2e-3", "--set", "time.force=true"]) == 0


# ----------------------------------------------------------------------------- writing TOML
@pytest.mark.parametrize("build", [impact, box, generated])
def test_dump_toml_reads_back_equal(build):
    case = case_from_dict(build())
    text = dump_toml(case.raw)
    back = tomllib.loads(text)
    assert back == dict(case.raw) == build()
    again = case_from_dict(back)
    assert again.dt == case.dt and np.array_equal(again.particles.x, case.particles.x)
    assert again.stages == case.stages and again.walls == case.walls


def test_dump_toml_after_overrides_reads_back_equal(tmp_path):
    path = tmp_path / "box.toml"
    path.write_text(dump_toml(box()))
    case = load_case(path, ["walls.right.velocity=[-0.02, 0.0]", "time.dt=5e-6", "stages.press.duration=0.5"])
    assert tomllib.loads(dump_toml(case.raw)) == dict(case.raw)
    assert case.raw["stages"][1]["duration"] == 0.5


def test_dump_toml_quotes_and_backslashes():
    d = impact()
    d["case"]["description"] = 'a "quoted" C:\\path, a tab\t and unicode \u00b5m'
    assert tomllib.loads(dump_toml(case_from_dict(d).raw)) == d


def test_dump_toml_multiline_description():
    d = impact()
    d["case"]["description"] = "line one\nline two"
    assert tomllib.loads(dump_toml(case_from_dict(d).raw)) == d
