"""crossdem compare judges any case on its own content (issue 20.1, 20.3): collision events of an oblique
impact, DIFFER on the right quantities when one engine is given another friction, NOT JUDGED (exit 4) when
nothing can be judged, the verification suite apart from the verdict, the error budget of the divergence
classes, and the diagnosis in the other engine's conventions (with a stand-in rerun)."""
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from crossdem.cli import main
from crossdem.compare import (EXIT_AGREE, EXIT_DISAGREE, EXIT_NOT_JUDGED, Budget, Verdict, classify_divergence,
                              collision_events, compare, overall, verification_cases)
from crossdem.compare import diagnosis
from reference_dem.case import COMPARE_DEFAULTS, load_case
from reference_dem.results import load_run
from tests.engine_cases import OBLIQUE
from tests.helpers import require

ROOT = Path(__file__).resolve().parent.parent
RESTING = """
[case]
name = "resting"
description = "One disc at rest, nothing acts on it: nothing can differ"
[geometry]
thickness = 0.01
[material]
density = 2650.0
[particles]
list = [{ x = 0.0, y = 0.0, r = 0.010 }]
[effects.normal_spring]
kn = 1.0e4
[time]
dt = 1.0e-4
[output]
series_every = 10
snapshot_every = 50
[[stages]]
name = "rest"
duration = 0.02
"""


def _case(tmp_path, text, name="case.toml", overrides=()):
    path = tmp_path / name
    path.write_text(text)
    return load_case(path, list(overrides))


def V(kind, passed):
    return Verdict(kind, "b", "q", "reference/yade", "", 0.0, 1.0, passed)


# ----------------------------------------------------------------------------- the verdict
def test_the_verdict_is_not_judged_without_a_decisive_pair_check():
    assert overall([]) == ("NOT JUDGED", 0, 0)
    assert overall([V("divergence", None), V("energy", None)])[0] == "NOT JUDGED"
    assert overall([V("energy balance", True)])[0] == "NOT JUDGED"     # one engine's own account: not a pair
    assert overall([V("event", True), V("energy balance", True)]) == ("AGREE", 2, 2)
    assert overall([V("event", True), V("energy balance", False)])[0] == "DIFFER"
    assert (EXIT_AGREE, EXIT_DISAGREE, EXIT_NOT_JUDGED) == (0, 3, 4)


def test_the_divergence_classes_come_from_the_error_budget():
    b = Budget(2.2e-16, 0.3, 50.0, 1e-4, 0.005)       # R(k) = 6.6e-17 k m, D = 5e-7 m
    assert b.rounding(100) == pytest.approx(6.6e-15) and b.integrator == pytest.approx(5e-7)
    assert b.classify(0.0, 100) == "identical"
    assert b.classify(5e-15, 100) == "rounding" and b.classify(5e-15, 10) == "discretisation"
    assert b.classify(4e-7, 100) == "discretisation" and b.classify(6e-7, 100) == "mismatch"
    t = np.array([0.0, 0.01, 0.02])
    info = classify_divergence(t, np.array([0.0, 0.0, 1e-6]), 0.005, COMPARE_DEFAULTS, b)
    assert info["class"] == "mismatch" and info["k_first"] == 200 and info["t_first"] == 0.02


def test_the_diagnosis_names_only_the_conventions_that_apply_to_the_case():
    """A slope's floor is tilted (YADE runs it with boxes, not utils.wall): wall_lever_full_overlap is not about
    it, so the rerun and its label leave it out (reference_dem.conventions.of_engine(engine, case))."""
    from reference_dem.conventions import of_engine
    case = load_case(ROOT / "cases" / "slope30_smooth.toml")
    conv, why = diagnosis.conventions_of("yade", case)
    assert conv == of_engine("yade", case) and not why
    assert "wall_lever_full_overlap" in diagnosis.conventions_of("yade")[0] and "wall_lever_full_overlap" not in conv


def test_the_class_is_the_worst_up_to_the_onset_and_the_diagnosis_is_judged_where_it_is_decided():
    """Within rounding at the first difference (5e-15 m <= R(100) = 6.6e-15 m), beyond it later (1e-7 m, within
    R + D): 'discretisation', decided at t = 0.02 s, so the pair is diagnosed; the onset's own snapshot
    (0.01 r_min = 5e-5 m) counts (a leap from rounding past the onset between two snapshots is a mismatch there),
    the first difference counts wherever it is."""
    b = Budget(2.2e-16, 0.3, 50.0, 1e-4, 0.005)       # R(k) = 6.6e-17 k m, D = 5e-7 m
    t = np.array([0.0, 0.01, 0.02, 0.03, 0.04])
    info = classify_divergence(t, np.array([0.0, 5e-15, 1e-7, 2e-7, 3e-7]), 0.005, COMPARE_DEFAULTS, b)
    assert (info["class"], info["k_first"], info["k_class"], info["t_class"]) == ("discretisation", 100, 200, 0.02)
    assert info["first"] == pytest.approx(1e-12) and info["d_class"] == pytest.approx(2e-5)
    assert classify_divergence(t, np.array([0.0, 5e-15, 1e-7, 1e-6, 1e-3]), 0.005, COMPARE_DEFAULTS,
                               b)["class"] == "mismatch"                   # 1e-6 m > R + D, before the onset
    leap = classify_divergence(t, np.array([0.0, 5e-15, 6e-15, 1e-3, 1e-3]), 0.005, COMPARE_DEFAULTS, b)
    assert (leap["class"], leap["t_class"]) == ("mismatch", 0.03)         # the leap is judged at the onset
    assert classify_divergence(t, np.array([0.0, 1e-3, 1e-3, 1e-3, 1e-3]), 0.005, COMPARE_DEFAULTS,
                               b)["class"] == "mismatch"                   # a first difference at the onset
    # the rerun's residual is judged at the deciding snapshot: within 1 % of 1e-7 m there, explained
    for res, explained in ((1e-9 / 0.005, True), (5e-9 / 0.005, False)):
        row = Verdict("divergence", "b", "same-start divergence", "reference/yade", "", 0.0, 1.0, True)
        diagnosis.explain([row], {}, info, {"residual": res}, ("yade_like",), 0.005, b)
        assert ("explained by yade_like" in row.note) is explained and row.passed, row.note


def test_quantities_of_the_shared_start_are_not_judged():
    from crossdem.compare import judged_quantities
    from reference_dem.quantities import COMPARED
    assert "coordination_start" in COMPARED and "coordination_start" not in judged_quantities(None)
    assert set(judged_quantities(None)) == {q for q in COMPARED if not q.endswith("_start")}


# ----------------------------------------------------------------------------- collision events
def test_an_oblique_impact_gives_one_collision_event_with_its_restitution_and_rebound(tmp_path):
    case = _case(tmp_path, OBLIQUE)
    assert main(["run", str(tmp_path / "case.toml"), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    events, episodes = collision_events(load_run(tmp_path / "run"))
    assert episodes == 1 and len(events) == 1
    e = events[0]
    assert e["bodies"] == (0, 1) and e["speed"] == pytest.approx(1.0)
    assert e["incidence angle (deg)"] == pytest.approx(math.degrees(math.asin(0.008 / 0.02)), abs=1e-9)
    assert 0.2 < e["restitution e_n"] < 0.6 and 0.0 < e["tangential restitution e_t"] < 1.0
    assert e["rebound angle (deg)"] < 0                   # friction turned the tangential velocity round
    assert e["spin"][0][0] == pytest.approx(e["spin"][1][0])   # equal discs spin alike
    assert case.has("coulomb")


def test_a_head_on_impact_has_no_tangential_restitution(tmp_path):
    src = (ROOT / "cases" / "two_disc_impact.toml").read_text()
    _case(tmp_path, src, "impact.toml")
    assert main(["run", str(tmp_path / "impact.toml"), "--out", str(tmp_path / "run"), "--quiet",
                 "--set", "output.snapshot_every=10"]) == 0
    run = load_run(tmp_path / "run")
    (e,), _ = collision_events(run)
    last = run.particles[run.particles.snapshot == run.particles.snapshot.max()]
    e_last = float(last.vx.iloc[1] - last.vx.iloc[0]) / 1.0       # free flight after the contact: exact
    assert e["restitution e_n"] == pytest.approx(e_last, rel=1e-12)
    assert math.isnan(e["tangential restitution e_t"]) and e["rebound angle (deg)"] == 0.0


FLOOR = """
[case]
name = "floor_bounce"
description = "A spinning disc hits a frictionless floor obliquely under gravity"
[geometry]
thickness = 0.01
[material]
density = 2650.0
[particles]
list = [{ x = 0.0, y = 0.0102, r = 0.010, vx = 0.2, vy = -0.5, omega = 5.0 }]
[[walls]]
name = "bottom"
point = [0.0, 0.0]
normal = [0.0, 1.0]
[effects.gravity]
g = 9.81
[effects.normal_spring]
kn = 1.0e4
[effects.tangential_spring]
kt = 5.0e3
lever = "contact_point"
[effects.dashpots]
beta = 5.0e-4
[effects.coulomb]
phi_deg = 30.0
wall_phi_deg = 0.0
[time]
dt = 2.0e-5
[output]
series_every = 1
snapshot_every = 20
[[stages]]
name = "bounce"
duration = 0.01
"""


def test_a_disc_on_a_frictionless_floor_keeps_its_tangential_velocity_and_spin(tmp_path):
    _case(tmp_path, FLOOR)
    assert main(["run", str(tmp_path / "case.toml"), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    (e,), episodes = collision_events(load_run(tmp_path / "run"))
    assert episodes == 1 and e["bodies"] == (0, "wall bottom")
    vy = math.sqrt(0.5 ** 2 + 2 * 9.81 * 0.0002)                  # at touch-down, after 0.2 mm of fall
    assert e["speed"] == pytest.approx(math.hypot(vy, 0.2 + 5.0 * 0.01), rel=1e-9)
    assert e["t"] == pytest.approx((vy - 0.5) / 9.81, rel=1e-9)
    assert e["tangential restitution e_t"] == pytest.approx(-1.0, abs=1e-12)   # no friction: v_t unchanged
    assert e["spin"][0][0] == 5.0 and 0.2 < e["restitution e_n"] < 0.8


# ----------------------------------------------------------------------------- NOT JUDGED
def test_a_single_engine_is_not_judged_and_exits_4(tmp_path, capsys, monkeypatch):
    from crossdem.compare import judge
    batches = []

    class Counted(judge.Batch):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            batches.append(self)
    monkeypatch.setattr(judge, "Batch", Counted)
    monkeypatch.chdir(ROOT)
    _case(tmp_path, OBLIQUE)
    out = tmp_path / "cmp"
    assert main(["compare", str(tmp_path / "case.toml"), "--engines", "reference", "--out", str(out),
                 "--quiet"]) == EXIT_NOT_JUDGED
    assert "NOT JUDGED" in capsys.readouterr().out
    assert (out / "report.md").read_text().startswith("# oblique_impact: NOT JUDGED")
    # the progress total: the main run and the three verification runs (impact, floor, Chung & Ooi Test 4)
    assert [(b.total, b.started) for b in batches] == [(4, 4)]


def test_a_scene_where_nothing_happens_is_not_judged(tmp_path, monkeypatch):
    require("liggghts")
    monkeypatch.chdir(ROOT)
    case = _case(tmp_path, RESTING)
    code, v = compare(case, ["reference", "liggghts"], tmp_path / "cmp", quiet=True, log=lambda *_: None)
    assert code == EXIT_NOT_JUDGED, [x for x in v if x.passed is not None]
    assert all(x.passed is None for x in v if x.kind != "energy balance")


# ----------------------------------------------------------------------------- a deliberate difference
def test_another_friction_on_one_engine_differs_on_the_collision_and_the_same_case_agrees(tmp_path, monkeypatch):
    require("yade")
    monkeypatch.chdir(ROOT)
    case = _case(tmp_path, OBLIQUE)
    out = tmp_path / "cmp"
    code, same = compare(case, ["reference", "yade"], out, quiet=True, log=lambda *_: None)
    assert code == EXIT_AGREE, [x for x in same if x.passed is False]
    kinds = {x.kind for x in same if x.passed is not None}
    assert {"divergence", "event"} <= kinds and "verification" not in {x.kind for x in same}
    ver = pd.read_csv(out / "verification.csv")
    assert set(ver.engine) == {"reference", "yade"} and ver.passed.all()
    monkeypatch.setattr(diagnosis, "conventions_of", lambda eng, case=None: (None, "stand-in: none"))
    code, other = compare(case, ["reference", "yade"], out, quiet=True, log=lambda *_: None,
                          engine_overrides={"yade": ["effects.coulomb.phi_deg=10.0"]})
    assert code == EXIT_DISAGREE
    failed = {x.quantity.split(": ")[-1] for x in other if x.passed is False}
    assert {"tangential restitution e_t", "rebound angle (deg)"} <= failed
    assert "restitution e_n" not in failed                        # the normal law is the same
    assert all("unexplained: implementation difference" in x.note for x in other if x.passed is False)
    table = pd.read_csv(out / "verdicts.csv")
    assert len(table) == len(other) and "verification" not in set(table.kind)
    # the same difference, "explained" by a stand-in convention whose rerun is the engine's own model
    monkeypatch.setattr(diagnosis, "conventions_of", lambda eng, case=None: (("stand_in_friction",), ""))

    def rerun_requests(case, eng, eng_out, names, out_, conv, ref_options):
        from crossdem.api import with_overrides
        from crossdem.compare import Request
        c = with_overrides(case, ["effects.coulomb.phi_deg=10.0"])
        return {c.name: Request(f"stand-in/{eng}", c, "reference", out_ / "diagnosis" / eng / c.name)}
    monkeypatch.setattr(diagnosis, "rerun_requests", rerun_requests)
    code, explained = compare(case, ["reference", "yade"], out, quiet=True, log=lambda *_: None,
                              engine_overrides={"yade": ["effects.coulomb.phi_deg=10.0"]})
    assert code == EXIT_AGREE
    notes = [x.note for x in explained if x.kind == "event" and "rebound" in x.quantity]
    assert notes and all("explained by stand_in_friction" in n for n in notes)


# ----------------------------------------------------------------------------- the verification suite
def test_the_verification_cases_take_the_case_material(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    case = _case(tmp_path, OBLIQUE, overrides=["effects.normal_spring.kn=4.0e4", "material.density=1000.0",
                                               "effects.dashpots.beta=1.0e-4"])
    impact, floor = verification_cases(case=case)
    for c in (impact, floor):
        assert c.param("normal_spring", "kn") == 4.0e4 and c.density == 1000.0
        assert c.param("dashpots", "beta") == 1.0e-4
    assert floor.param("gravity", "g") == 9.81                  # the oblique case has no gravity: the floor's own
    assert impact.dt <= 2e-6


def test_the_200_disc_biaxial_agrees_or_every_difference_is_explained(tmp_path, monkeypatch):
    """The 200-disc biaxial (radii 5/7/9 mm, generated from cases/biaxial200.toml; sides at 36 N, branches at 30
    and 15 deg) on the reference, YADE and LIGGGHTS, 0.2 s of each compression: about 100 s. YADE's first
    difference, rerun in YADE's conventions, is at most 1e-6 r_min."""
    require("yade")
    require("liggghts")
    monkeypatch.chdir(ROOT)
    ov = ["compare.seeds=[]", "branches.phi30.stages.compression.duration=0.2",
          "branches.phi15.stages.compression.duration=0.2"]
    case = load_case(ROOT / "cases" / "biaxial200.toml", ov)
    code, v = compare(case, ["reference", "yade", "liggghts"], tmp_path / "cmp", ov, quiet=True, log=lambda *_: None)
    bad = [x for x in v if x.passed is False]
    assert code == EXIT_AGREE, bad
    div = [x for x in v if x.kind == "divergence"]
    assert len(div) == 4 and all(x.passed for x in div)
    assert all("explained by" in x.note or x.note.split(";")[0] in ("identical", "rounding", "discretisation")
               for x in div)
    for x in div:
        if "yade" in x.engines and "explained by" in x.note:
            residual = float(re.search(r"explained by .*\(residual ([-+0-9.e]+) r_min\)", x.note).group(1))
            assert residual <= 1e-6, x.note


# ----------------------------------------------------------------------------- an exact touch
def test_a_wall_reaching_a_disc_at_exactly_zero_overlap_is_explained_as_the_onset_convention(tmp_path, monkeypatch):
    """A disc (R = 2^-7 m, dt = 2^-13 s, every number dyadic) meets the floor at exactly zero overlap on a step:
    LIGGGHTS counts that contact (1.25 N of dashpot force), the model does not, so the runs differ from the
    touch on; compare names the cause: LIGGGHTS' convention wall_onset_at_zero (reference_dem.conventions)."""
    from tests.engine_cases import CONTACT, FLOOR, case_dict
    from reference_dem.case import case_from_dict
    require("liggghts")
    monkeypatch.chdir(ROOT)
    r, dt = 2.0 ** -7, 2.0 ** -13
    d = case_dict("exact_touch", [{"x": 0.0, "y": r + 10 * dt * 0.25, "r": r, "vy": -0.25}], CONTACT,
                  walls=[FLOOR], duration=60 * dt, dt=dt)
    d["output"] = {"series_every": 1, "snapshot_every": 1}
    case = case_from_dict(d)
    code, v = compare(case, ["reference", "liggghts"], tmp_path / "cmp", quiet=True, log=lambda *_: None)
    div = [x for x in v if x.kind == "divergence"]
    assert div and all("wall_onset_at_zero" in x.note and "explained by" in x.note for x in div), div
    assert code == EXIT_AGREE, [x for x in v if x.passed is False]


# ----------------------------------------------------------------------------- the wall checks' window
SHELF = RESTING.replace('name = "resting"', 'name = "shelf"').replace(
    "[time]", '[effects.gravity]\ng = 9.81\n[[walls]]\nname = "floor"\npoint = [0.0, -0.02]\nnormal = [0.0, 1.0]\n[time]')


def _wall_pair(b_offset, b_force):
    """Two synthetic runs of one disc (r = 10 mm) moving over a fixed floor: snapshots every 10 steps, series rows
    every 5 (dt = 1e-4 s). Run b's disc is ``b_offset(step)`` m to the right of a's, its floor force
    ``b_force(step)`` N above a's. The budget: D = g dt^2 = 9.8e-8 m (no contacts: a_max = g), R negligible;
    Kn (R + D) = 9.8e-4 N."""
    from reference_dem.results import RunResult
    dt, r = 1e-4, 0.01
    snaps = np.arange(0, 101, 10)
    rows = np.arange(0, 101, 5)
    meta = {"dt": dt, "density": 2650.0, "thickness": 0.01, "walls": [{"name": "floor", "point": [0.0, 0.0],
                                                                       "normal": [0.0, 1.0]}],
            "effects": {"gravity": {"g": 9.81}}}

    def run(offset, force):
        series = pd.DataFrame({"step": rows, "t": rows * dt, "stage": "rest", "n_contacts": 1,
                               "wall_floor_x": 0.0, "wall_floor_y": 0.0, "wall_floor_fx": 0.0,
                               "wall_floor_fy": [-0.0081 - force(s) for s in rows]})
        snapshots = pd.DataFrame({"snapshot": np.arange(len(snaps)), "step": snaps, "t": snaps * dt, "stage": "rest",
                                  "label": ""})
        particles = pd.DataFrame({"snapshot": np.arange(len(snaps)), "id": 0, "x": [1e-3 * s * dt + offset(s)
                                                                                    for s in snaps],
                                  "y": r, "r": r, "vx": 1e-3, "vy": 0.0, "omega": 0.0})
        contacts = pd.DataFrame({c: [] for c in ("snapshot", "i", "j", "nx", "ny", "fn", "ft", "overlap")})
        return RunResult(Path("."), meta, series, snapshots, particles, contacts)
    return run(lambda s: 0.0, lambda s: 0.0), run(b_offset, b_force)


def _diverging(step):
    """Within the budget to step 60 (5e-8 m), beyond it from step 70 (1e-6 m), the onset (0.01 r_min = 1e-4 m)
    at step 90: a chaotic pair that leaves the linear budget before the onset."""
    return {0: 0.0, 10: 0.0, 20: 1e-12, 30: 1e-11, 40: 1e-10, 50: 1e-9, 60: 5e-8, 70: 1e-6, 80: 5e-5}.get(step, 2e-4)


def test_wall_rows_are_judged_only_while_the_divergence_is_within_the_budget(tmp_path):
    """A wall-force difference (0.5 N, 500 x Kn (R + D)) on the rows after the divergence has left R(k) + D but
    before the onset: judged up to the onset (the old window) it fails although the trajectories are
    legitimately past the budget there; the wall rows stop at the last snapshot within it (step 60)."""
    from crossdem.compare import series
    from crossdem.compare.judge import pair_checks
    case = _case(tmp_path, SHELF)
    a, b = _wall_pair(_diverging, lambda s: 0.5 if s in (70, 75) else 0.0)
    rows, info, _ = pair_checks(case, case.name, a, b, "yade", dict(case.compare))
    assert (info["budget_t"], info["budget_out_t"], info["onset_t"]) == pytest.approx((0.006, 0.007, 0.009))
    wall = [v for v in rows if v.kind == "wall"]
    assert [(v.quantity, v.passed) for v in wall] == [("wall floor force", True)], wall
    assert "rows up to t = 0.006 s, the last snapshot within the error budget R(k) + D: the divergence leaves " \
           "it at t = 0.007 s, before the onset at 0.009 s" in wall[0].values
    assert wall[0].tolerance == pytest.approx(1e4 * (9.81 * 1e-8 + 2.2e-16 * 0.01 * 60), rel=1e-3)  # not widened
    old = series.wall_checks(a, b, "reference/yade", case.name, info["budget_obj"], 1e4, info["onset_t"], True)
    assert [v.passed for v in old] == [False] and "rows up to t = 0.009 s" in old[0].values


def test_a_wall_force_difference_inside_the_window_still_differs(tmp_path):
    """The same pair with the 0.5 N difference at step 35, inside the budget: DIFFER on the wall force, as
    before; and a pair that never leaves the budget is judged up to its last shared snapshot."""
    from crossdem.compare.judge import pair_checks
    case = _case(tmp_path, SHELF)
    a, b = _wall_pair(_diverging, lambda s: 0.5 if s == 35 else 0.0)
    rows, _, _ = pair_checks(case, case.name, a, b, "yade", dict(case.compare))
    wall = [v for v in rows if v.kind == "wall"]
    assert [v.passed for v in wall] == [False] and wall[0].difference == pytest.approx(0.5)
    assert overall(rows)[0] == "DIFFER"
    a, b = _wall_pair(lambda s: 1e-12 * s / 10, lambda s: 0.5 if s == 95 else 0.0)
    rows, info, _ = pair_checks(case, case.name, a, b, "yade", dict(case.compare))
    wall = [v for v in rows if v.kind == "wall"]
    assert info["budget_out_t"] == float("inf") and [v.passed for v in wall] == [False]
    assert "rows up to t = 0.01 s, the last shared snapshot" in wall[0].values
