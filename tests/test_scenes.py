"""The example scenes of issue 15 (cases/incline_*, slope30_*, hopper, drum.toml): their measurements
(reference_dem.scenes), their checks in crossdem compare (crossdem.compare.scenes), and every scene on every
engine that accepts it. The incline is held to the analytic acceleration (rolling 2/3 g sin(theta), sliding
g (sin(theta) - mu cos(theta))); the slope to statics (the walls carry the weight; frictionless walls: the
retaining wall carries M g tan(theta)); the hopper's rate to Beverloo's shape across outlet widths and the
drum's angle of repose to its range, each engine's flow quantities to the reference's within the combined
standard errors (compare's rule). Run time on this machine: ~2 min in all (the reference ~15 s with its
numba kernels cached, YADE ~45 s, LIGGGHTS ~50 s, the drum on LIGGGHTS the longest at ~30 s).
"""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from adapters import run_into
from crossdem.compare import scenes as judge
from reference_dem import scenes as S
from reference_dem.case import load_case
from reference_dem.errors import UnsupportedEffectError
from reference_dem.results import load_run
from tests.helpers import require

CASES = Path(__file__).resolve().parent.parent / "cases"
SCENE_CASES = ("incline_roll", "incline_slide", "slope30_smooth", "slope30_rough", "hopper", "drum")
TOL = {"ensemble_k": 2.0}


def run_case(name, engine, tmp, overrides=()):
    case = load_case(CASES / f"{name}.toml", list(overrides))
    out = Path(tmp) / f"{engine}_{name}_{abs(hash(tuple(overrides))) % 10 ** 8}"
    run_into(engine, case, out, force_dt=False)
    return case, load_run(out)


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    """run_case with each (case, engine, overrides) run once per module."""
    tmp, done = tmp_path_factory.mktemp("scenes_engines"), {}

    def run(name, engine, overrides=()):
        key = (name, engine, tuple(overrides))
        if key not in done:
            done[key] = run_case(name, engine, tmp, overrides)
        return done[key]
    return run


@pytest.fixture(scope="module")
def ref_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scenes_ref")
    return {n: run_case(n, "reference", tmp) for n in SCENE_CASES}


# ---- pure functions ------------------------------------------------------------------------------------

def test_incline_analytic_regimes_and_the_sticking_limit():
    th = math.radians(30.0)
    a, regime = S.incline_analytic(th, math.tan(th), 9.81, 0.01, 0.01)
    assert regime == "rolling" and a == pytest.approx(2.0 / 3.0 * 9.81 * 0.5, rel=1e-15)
    a, regime = S.incline_analytic(th, 0.1, 9.81, 0.01, 0.01)
    assert regime == "sliding" and a == pytest.approx(9.81 * (0.5 - 0.1 * math.cos(th)), rel=1e-15)
    mu_limit = math.tan(th) / 3.0            # tan(theta) <= 3 mu for c = R
    assert S.incline_analytic(th, mu_limit * (1 + 1e-12), 9.81, 0.01, 0.01)[1] == "rolling"
    assert S.incline_analytic(th, mu_limit * (1 - 1e-12), 9.81, 0.01, 0.01)[1] == "sliding"


def test_every_scene_measurement_gives_its_declared_quantities(ref_runs):
    for name in SCENE_CASES:
        m = S.measure_scene(ref_runs[name][1])
        scene = S.scene_of(name)
        assert all(math.isfinite(m[key]) for key, _, _ in S.QUANTITIES[scene]), (name, m)


def test_scene_names_and_slope_axes():
    assert [S.scene_of(n) for n in SCENE_CASES] == ["incline", "incline", "slope", "slope", "hopper", "drum"]
    assert S.scene_of("biaxial46") is None and S.scene_of("") is None
    theta, down = S.slope_axes([-0.5, 0.8660254037844386])
    assert math.degrees(theta) == pytest.approx(30.0, abs=1e-12)
    assert down == pytest.approx([-0.8660254037844386, -0.5], abs=1e-15)


def test_beverloo_fit_recovers_its_own_law():
    d = 0.009
    D = np.array([0.036, 0.045, 0.054])
    W = 0.8 * (D - 1.5 * d) ** 1.5
    fit = S.beverloo_fit(D, W, d)
    assert fit["C"] == pytest.approx(0.8, rel=1e-9) and fit["k"] == pytest.approx(1.5, rel=1e-9)
    assert fit["monotonic"] and fit["max_rel_residual"] < 1e-9
    assert not S.beverloo_fit(D, W[::-1], d)["monotonic"]


def test_bed_angle_of_a_tilted_rectangle_of_discs():
    import pandas as pd
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 17), np.linspace(0.0, 0.03, 4))
    a = math.radians(25.0)
    x = xs.ravel() * math.cos(a) - ys.ravel() * math.sin(a)
    y = xs.ravel() * math.sin(a) + ys.ravel() * math.cos(a)
    p = pd.DataFrame({"x": x, "y": y, "r": np.full(x.size, 0.005)})
    assert S.bed_angle(p) == pytest.approx(25.0, abs=1e-9)
    assert S.bed_angle(p.assign(x=-p.x)) == pytest.approx(-25.0, abs=1e-9)


def test_flow_rows_judge_within_the_combined_errors_and_never_agree_without_one():
    ok = judge._flow_row("hopper", "rate", "reference/x", 100.0, 3.0, 107.0, 2.0, TOL, "")
    bad = judge._flow_row("hopper", "rate", "reference/x", 100.0, 1.0, 107.0, 1.0, TOL, "")
    none = judge._flow_row("hopper", "rate", "reference/x", 100.0, float("nan"), 100.0, 1.0, TOL, "")
    assert ok.passed is True and ok.tolerance == pytest.approx(2.0 * math.sqrt(13.0))
    assert bad.passed is False
    assert none.passed is None and "not judged" in none.note


# ---- the reference on every scene ----------------------------------------------------------------------

@pytest.mark.parametrize("name", ["incline_roll", "incline_slide"])
def test_incline_matches_the_analytic_acceleration(ref_runs, name):
    _, run = ref_runs[name]
    m = S.incline_acceleration(run)
    assert m["regime"] == ("rolling" if name == "incline_roll" else "sliding")
    assert m["analytic"] == pytest.approx(3.2692 if name == "incline_roll" else 4.1617, rel=1e-4)
    assert m["rel_error"] < judge.INCLINE_RTOL
    # the start transient: from t = 0 the fit is off (the tangential spring loads first); the check starts later
    assert S.incline_acceleration(run, t_from=0.0)["rel_error"] > m["rel_error"]


def test_slope_walls_carry_the_weight_and_friction_unloads_the_retaining_wall(ref_runs):
    smooth, rough = S.measure_scene(ref_runs["slope30_smooth"][1]), S.measure_scene(ref_runs["slope30_rough"][1])
    for m in (smooth, rough):
        assert m["load_rel_error"] < judge.SLOPE_LOAD_RTOL
    assert abs(smooth["retaining_ratio"] - 1.0) < judge.SLOPE_SMOOTH_RTOL
    assert rough["retaining_ratio"] < judge.SLOPE_ROUGH_MAX


def test_hopper_discharges_steadily(ref_runs):
    m = S.discharge_rate(ref_runs["hopper"][1])
    assert not m["jammed"] and m["snapshots"] >= 2 * S.BLOCKS
    assert m["width"] == pytest.approx(0.045) and m["d_mean"] == pytest.approx(0.009)
    assert 0.0 < m["rate_err"] < 0.1 * m["rate"]
    assert m["mass_rate"] == pytest.approx(m["rate"] * 2650.0 * math.pi * 20.5e-6 * 0.01, rel=0.1)


def test_drum_angle_of_repose(ref_runs):
    m = S.drum_angle(ref_runs["drum"][1])
    assert m["omega"] == 3.0 and m["snapshots"] >= 2 * S.BLOCKS
    assert 15.0 < m["angle"] < 40.0 and 0.0 < m["angle_err"] < 5.0


HOPPER_WIDTHS = (0.045, 0.054, 0.063)        # 5, 6, 7 mean diameters (4 d arches at once with mu = 0.36)


@pytest.fixture(scope="module")
def ref_widths(ref_runs, tmp_path_factory):
    """{outlet width: the reference's hopper run}."""
    tmp = tmp_path_factory.mktemp("hopper_widths")
    return {D: (ref_runs["hopper"][1] if D == 0.045 else run_case("hopper", "reference", tmp, hopper_width(D))[1])
            for D in HOPPER_WIDTHS}


def test_hopper_rate_grows_with_the_outlet_as_beverloo(ref_widths):
    rates = []
    for D in HOPPER_WIDTHS:
        m = S.discharge_rate(ref_widths[D])
        assert not m["jammed"], D
        rates.append(m["rate"])
    fit = S.beverloo_fit(HOPPER_WIDTHS, rates, 0.009)
    assert fit["monotonic"], rates
    assert 0.0 < fit["k"] < 3.0, fit                # 2D: k ~ 1 - 3 disc diameters (the empty annulus)
    assert fit["max_rel_residual"] < 0.1, fit       # the 3/2 power fits the three rates (measured: 2.4 %)


def hopper_width(D: float) -> list[str]:
    """--set overrides that move the funnel's lower ends to an outlet of width D (the tops stay)."""
    h = D / 2
    return [f"walls.funnel_left.ends=[[-0.08, 0.1], [{-h!r}, 0.0]]",
            f"walls.funnel_right.ends=[[{h!r}, 0.0], [0.08, 0.1]]"]


def test_scene_checks_pass_on_a_run_against_itself_and_fail_on_a_planted_fault(ref_runs):
    for name in SCENE_CASES:
        case, run = ref_runs[name]
        rows = judge.scene_checks(case, name, run, run, "reference/reference", TOL)
        decisive = [v for v in rows if v.passed is not None]
        assert decisive and all(v.passed for v in decisive), (name, rows)
    case, run = ref_runs["incline_roll"]
    p = run.particles.copy()
    p["vx"] *= 1.01                                    # 1 % too fast: an engine with the wrong friction mapping
    p["vy"] *= 1.01
    bad = dataclasses.replace(run, particles=p)
    rows = judge.scene_checks(case, "incline_roll", run, bad, "reference/x", TOL)
    assert [v.passed for v in rows] == [False]


def test_compare_pair_checks_carry_the_scene_rows(ref_runs):
    from crossdem.compare.judge import pair_checks
    case, run = ref_runs["incline_slide"]
    rows, _, _ = pair_checks(case, case.name, run, run, "reference", dict(case.compare))
    scene = [v for v in rows if v.kind == "scene"]
    assert [v.quantity for v in scene] == ["acceleration (sliding) vs analytic"] and scene[0].passed is True
    biaxial_like = dataclasses.replace(case, name="deposit46")      # a case of no scene: no scene rows
    assert judge.scene_checks(biaxial_like, "deposit46", run, run, "reference/reference", TOL) == []


# ---- every scene on every external engine that accepts it ----------------------------------------------

SPECIMEN_REFUSAL = (
    "pymunk is the rigid-contact limit (no Kn, Kt, dashpots); the outputs of a case "
    "without a specimen (overlaps, contact durations, the restitution of the spring-dashpot, a resting overlap "
    "m g / Kn) are stiffness-specific. Specimen cases run as the rigid limit; compare them on ")


def test_pymunk_accepts_the_scenes_and_still_refuses_other_cases_without_a_specimen():
    """The scenes run on pymunk's default scope (compare judges them on their stiffness-independent rows); a case
    of no scene and no [specimen] is refused with the same words as before."""
    from adapters import get_adapter
    pm = get_adapter("pymunk")
    for name in SCENE_CASES:
        pm.check(load_case(CASES / f"{name}.toml"))                  # accepted: no exception
    other = dataclasses.replace(load_case(CASES / "incline_slide.toml"), name="tilted_disc")
    with pytest.raises(UnsupportedEffectError) as e:
        pm.check(other)
    assert "'a case without [specimen]'" in str(e.value) and SPECIMEN_REFUSAL in str(e.value)
    assert pm.refusals(other) == [("a case without [specimen]",
                                   SPECIMEN_REFUSAL + ", ".join(get_adapter("pymunk").rigid_independent))]


def test_pymunk_is_judged_on_the_stiffness_independent_scene_rows_only(ref_runs):
    """Rigid limit: the rough retaining ratio (statically indeterminate for rigid frictional contacts) is
    reported, not judged; a jammed hopper is NOT JUDGED whichever engine jams."""
    case, run = ref_runs["slope30_rough"]
    rows = {v.quantity: v for v in judge.scene_checks(case, "slope30_rough", run, run, "reference/pymunk", TOL,
                                                      rigid_limit=True)}
    assert [q for q, v in rows.items() if v.passed is not None] == ["wall load = weight at rest"]
    assert "statically indeterminate" in rows["retaining force / (M g tan theta) < 1"].note
    plain = judge.scene_checks(case, "slope30_rough", run, run, "reference/yade", TOL)
    assert [v.passed for v in plain if v.quantity == "retaining force / (M g tan theta) < 1"] == [True]
    case, run = ref_runs["hopper"]
    jammed = dataclasses.replace(run, particles=run.particles.assign(y=run.particles.y + 1.0))  # nothing leaves
    for rigid in (True, False):
        (row,) = judge.scene_checks(case, "hopper", run, jammed, "reference/pymunk", TOL, rigid_limit=rigid)
        assert row.passed is None and "jammed" in row.note and "not judged" in row.note


@pytest.mark.parametrize("name, decisive", [
    ("incline_slide", {"acceleration (sliding) vs analytic": True}),
    ("slope30_smooth", {"wall load = weight at rest": True, "retaining force / (M g tan theta) = 1": True})])
def test_pymunk_through_compare_on_a_scene(tmp_path, monkeypatch, name, decisive):
    """compare reference,pymunk: AGREE on the scene's stiffness-independent rows; the same-start, wall and energy
    rows of the rigid limit are reported, not judged (another contact law)."""
    from crossdem.compare import compare
    monkeypatch.chdir(CASES.parent)
    code, v = compare(load_case(CASES / f"{name}.toml"), ["reference", "pymunk"], tmp_path / "cmp", quiet=True,
                      log=lambda *_: None)
    pair = [x for x in v if x.engines == "reference/pymunk"]
    assert {x.quantity: x.passed for x in pair if x.passed is not None} == decisive, pair
    assert all(x.passed is None for x in pair if x.kind != "scene")
    assert code == 0


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
@pytest.mark.parametrize("name", SCENE_CASES)
def test_every_scene_on_every_engine(ref_runs, runner, engine, name):
    require(engine)
    case, ref = ref_runs[name]
    _, run = runner(name, engine)
    rows = judge.scene_checks(case, name, ref, run, f"reference/{engine}", TOL)
    decisive = [v for v in rows if v.passed is not None]
    assert decisive, rows
    assert all(v.passed for v in decisive), [(v.quantity, v.values, v.difference, v.tolerance) for v in rows]


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_hopper_width_dependence_on_every_engine(ref_runs, ref_widths, runner, engine):
    """The widest outlet (7 d) on the engine: faster than its own 5 d discharge, and the reference's rate at 7 d
    within the combined errors (the 5 d pair is test_every_scene_on_every_engine's)."""
    require(engine)
    case, _ = ref_runs["hopper"]
    _, wide = runner("hopper", engine, hopper_width(0.063))
    _, narrow = runner("hopper", engine)
    assert S.discharge_rate(wide)["rate"] > S.discharge_rate(narrow)["rate"]
    rows = judge.scene_checks(case, "hopper", ref_widths[0.063], wide, f"reference/{engine}", TOL)
    assert [v.passed for v in rows] == [True], rows
