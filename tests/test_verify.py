"""crossdem verify: the Chung & Ooi (2011) benchmarks posed for discs (crossdem/verify.py, verify_cases.py).

The committed cases are the generated ones; the dashpot beta gives e = 0.98 for the clipped contact; the disc
formulas of the module docstring agree with an independent integration of a rigid disc sliding on a wall; on
every engine the Test 4 table agrees with the published e_t within 2 %, and Tests 1-3 with the linear closed
forms; a run that is not complete never passes; the compare report's verification section holds Test 4.
Run time: about 30-40 s on a quiet machine (YADE 5 runs ~15 s, LIGGGHTS ~4 s, reference 8 runs ~3 s).
"""
import json
import math
import shutil
from pathlib import Path

import pytest

from tests.helpers import require

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "cases" / "verify"


def test_committed_cases_are_the_generated_ones():
    from crossdem.verify_cases import case_texts
    texts = case_texts()
    assert sorted(texts) == sorted(p.name for p in CASES.glob("*.toml"))
    for name, text in texts.items():
        assert (CASES / name).read_text() == text, name


def test_test4_beta_gives_e_098_clipped_and_the_unclipped_formula_does_not():
    from reference_dem.analytic import normal_impact
    from reference_dem.case import load_case
    case = load_case(CASES / "chung_ooi_test4.toml")
    m, kn = float(case.mass()[0]), case.param("normal_spring", "kn")
    assert m == pytest.approx(4 / 3 * math.pi * 2.5e-3 ** 3 * 4000, rel=1e-12)      # the sphere's mass
    e, _ = normal_impact(m, kn, case.param("dashpots", "beta") * kn, 1.0, clip=True)
    assert e == pytest.approx(0.98, abs=1e-9)
    z = -math.log(0.98) / math.sqrt(math.pi ** 2 + math.log(0.98) ** 2)
    trap, _ = normal_impact(m, kn, 2 * z * math.sqrt(kn * m), 1.0, clip=True)
    assert trap > 0.98 + 5e-5                 # the unclipped beta, clipped: a larger e (section 1.3)
    assert math.tan(math.radians(case.param("coulomb", "wall_phi_deg"))) == pytest.approx(0.092, rel=1e-12)


def _rigid_disc(theta_deg, mu=0.092, e=0.98, r=2.5e-3, kappa=0.5, steps=20000):
    """An independent check of the disc formulas: a rigid disc (I = kappa m R^2, m = 1) pressed by a
    half-sine normal impulse of total (1 + e) v_n, Coulomb friction mu Fn against the contact-point slip
    (or the force that stops it, when smaller), integrated in small steps."""
    vn, vt, w = math.cos(math.radians(theta_deg)), math.sin(math.radians(theta_deg)), 0.0
    total = (1 + e) * vn
    for k in range(steps):
        jn = total * (math.cos(math.pi * k / steps) - math.cos(math.pi * (k + 1) / steps)) / 2
        u = vt + w * r                                   # contact point velocity (wall below, omega ccw)
        stop = u / (1 + 1 / kappa)                       # tangential impulse that stops the slip
        jt = math.copysign(min(mu * jn, abs(stop)), u)
        vt -= jt
        w -= jt * r / (kappa * r * r)
    return {"e_t": vt / math.sin(math.radians(theta_deg)), "spin": w,
            "angle": math.degrees(math.atan2(vt + w * r, e * vn)), "vn": vn}


def test_disc_formulas_agree_with_an_integrated_rigid_disc():
    from crossdem.verify import disc_formulas
    for theta in (30, 40, 60, 85):
        f = disc_formulas(theta, 0.092, 0.98, math.cos(math.radians(theta)), 2.5e-3)
        rd = _rigid_disc(theta)
        assert f["sliding"]
        assert rd["e_t"] == pytest.approx(f["e_t"], rel=1e-9)
        assert rd["spin"] == pytest.approx(f["spin"], rel=1e-9)
        assert rd["angle"] == pytest.approx(f["rebound_angle_deg"], abs=1e-7)
    # below tan(theta) = 3 mu (1 + e) the disc ends rolling: the sliding formulas do not hold there
    assert not disc_formulas(25, 0.092, 0.98, 1.0, 2.5e-3)["sliding"]
    assert _rigid_disc(20)["angle"] == pytest.approx(0.0, abs=1e-9)
    # the sphere's kappa = 2/5 gives the published sphere forms (-2.5 mu (1 + e) v_n / R)
    sphere = -2.5 * 0.092 * 1.98 * math.cos(math.radians(60)) / 2.5e-3
    assert _rigid_disc(60, kappa=0.4)["spin"] == pytest.approx(sphere, rel=1e-9)


EXTERNAL = ("chung_ooi_test1_glass", "chung_ooi_test2_al_alloy", "chung_ooi_test3_e020", "chung_ooi_test3_e100",
            "chung_ooi_test4")      # the external engines run these (the time of a YADE start each); the reference all


def _verify(engine, out, names=None):
    from crossdem.verify import verify
    cases = CASES
    if names is not None:               # a cases directory holding only ``names`` and the published values
        cases = Path(out) / "cases"
        shutil.copytree(CASES / "published", cases / "published")
        for n in names:
            shutil.copy(CASES / f"{n}.toml", cases / f"{n}.toml")
    return verify([engine], Path(out) / "out", cases, jobs=1, log=lambda *a: None)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify_ref")
    return out / "out", _verify("reference", out)


@pytest.mark.parametrize("engine", ["reference", "yade", "liggghts"])
def test_every_engine_agrees_with_the_published_e_t_and_the_closed_forms(engine, tmp_path, reference_run):
    if engine == "yade":
        require("yade")
    if engine == "liggghts":
        require("liggghts")
    out, (code, rows) = reference_run if engine == "reference" else (tmp_path / "out",
                                                                     _verify(engine, tmp_path, EXTERNAL))
    e_t = [r for r in rows if r["test"] == "4" and r["quantity"] == "e_t"]
    assert sorted(r["incidence_deg"] for r in e_t) == [40, 50, 60, 70, 80]
    for r in e_t:
        assert r["status"] == "PASS" and abs(r["value"] - r["expected"]) <= 0.02 * r["expected"], r
    spin = [r for r in rows if r["test"] == "4" and r["quantity"].startswith("spin")]
    assert len(spin) == 12 and all(r["status"] == "PASS" for r in spin)      # 30..85 deg: gross sliding
    e_n = [r for r in rows if r["test"] == "4" and r["quantity"] == "e_n"]
    assert len(e_n) == 17 and all(r["status"] == "PASS" for r in e_n)
    normal = [r for r in rows if r["test"] in ("1", "2", "3")]
    assert len(normal) == (2 * 4 + 4 * 2 + 4 if engine == "reference" else 2 * 4 + 2 + 4)
    assert all(r["status"] == "PASS" for r in normal), [r for r in normal if r["status"] != "PASS"]
    assert code == 0
    md = (Path(out) / "verify.md").read_text()
    assert "## Test 4" in md and "| FAIL" not in md
    assert {p.name for p in Path(out).glob("test*.png")} == {"test1.png", "test2.png", "test3.png", "test4.png"}


def test_pymunk_refuses_naming_why(tmp_path):
    from crossdem.verify import verify
    code, rows = verify(["pymunk"], tmp_path, CASES, jobs=1, log=lambda *a: None, figures=False)
    assert rows and all(r["status"] == "REFUSED" and "specimen" in r["note"] for r in rows)
    assert code == 4                                                  # nothing judged


def test_a_run_that_is_not_complete_never_passes(tmp_path, reference_run):
    from crossdem.verify import exit_code, judge, load_cases, published
    out, _ = reference_run
    cases = {"chung_ooi_test4": load_cases(CASES)["chung_ooi_test4"]}
    shutil.copytree(out / "reference" / "chung_ooi_test4", tmp_path / "reference" / "chung_ooi_test4")
    rows, _ = judge(["reference"], tmp_path, cases, {}, published(CASES))
    assert rows and all(r["status"] == "PASS" for r in rows)
    meta = tmp_path / "reference" / "chung_ooi_test4" / "meta.json"
    m = json.loads(meta.read_text())
    meta.write_text(json.dumps(dict(m, status="interrupted")))
    rows, _ = judge(["reference"], tmp_path, cases, {}, published(CASES))
    assert [r["status"] for r in rows] == ["NOT RUN"] and exit_code(rows) == 1
    rows, _ = judge(["reference"], out, cases, {"verify/reference/chung_ooi_test4": "boom"}, published(CASES))
    assert [r["status"] for r in rows] == ["NOT RUN"] and "boom" in rows[0]["note"]


def test_compare_verification_section_holds_test4(tmp_path):
    from crossdem.compare.verification import verification
    rows = verification(["reference"], tmp_path, log=lambda *a: None, cases_dir=ROOT / "cases")
    t4 = [r for r in rows if r["case"] == "Chung & Ooi Test 4"]
    assert len(t4) == 20 and all(r["passed"] is True for r in t4)
    assert ({r["quantity"] for r in t4 if r["quantity"].startswith("e_t")}
            == {f"e_t at {a} deg" for a in (40, 50, 60, 70, 80)})


def test_cli_refuses_a_missing_cases_directory(tmp_path, capsys):
    from crossdem.cli import main
    assert main(["verify", "--cases", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "published" in capsys.readouterr().err
