"""The comparison module: its functions on synthetic data with known answers, the divergence
classifier on a deliberate model change, and the compare report end to end in a real browser."""
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.helpers import require

from crossdem.cli import main  # noqa: E402
from crossdem.compare import Budget, classify_divergence, curve_rms, divergence, ensemble_test  # noqa: E402
from crossdem.compare.trajectory import budget_of, classify, trajectory  # noqa: E402
from reference_dem.case import COMPARE_DEFAULTS, load_case  # noqa: E402
from reference_dem.results import load_run  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "biaxial46.toml"
TOL = dict(COMPARE_DEFAULTS)


def spec(eps1, ratio, eps_v=None):
    return pd.DataFrame({"eps1": eps1, "ratio": ratio, "eps_v": eps_v if eps_v is not None else 0 * eps1})


def test_identical_curves_have_zero_rms():
    e = np.linspace(0, 0.15, 300)
    s = spec(e, 1 + 10 * e)
    assert curve_rms(s, s, "ratio", 0.0, 0.15) == 0.0


def test_a_shifted_curve_is_caught():
    e = np.linspace(0, 0.15, 300)
    a, b = spec(e, 1 + 10 * e), spec(e, 1.2 + 10 * e)
    rms = curve_rms(a, b, "ratio", 0.0, 0.15)
    assert rms == pytest.approx(0.2) and rms > TOL["ratio_rms_atol"]


def test_a_noisy_copy_within_the_ensemble_spread_passes_and_a_shift_does_not():
    rng = np.random.default_rng(7)
    a = rng.normal(2.0, 0.3, 8)
    noisy = a + rng.normal(0.0, 0.05, 8)
    assert ensemble_test(list(a), list(noisy), TOL["ensemble_k"])[2]
    shifted = a + 1.0
    assert not ensemble_test(list(a), list(shifted), TOL["ensemble_k"])[2]


def test_classifier_on_constructed_distances():
    t = np.array([0.0, 0.02, 0.04, 0.06])
    r = 0.006
    b = Budget(2.2e-16, 0.34, 10.0, 1e-4, r)           # R(200) = 1.5e-14 m, D = 1e-7 m
    faithful = classify_divergence(t, np.array([0.0, 1e-15, 2e-14, 3e-14]), r, TOL, b)
    step = classify_divergence(t, np.array([0.0, 5e-8, 8e-8, 9e-8]), r, TOL, b)
    jump = classify_divergence(t, np.array([0.0, 1e-5, 2e-5, 7e-5]), r, TOL, b)
    assert (faithful["class"], step["class"], jump["class"]) == ("rounding", "discretisation", "mismatch")
    assert jump["onset_t"] == 0.06 and faithful["onset_t"] == float("inf")      # 0.01 r_min = 6e-5 m
    # the class is the worst before the onset, not the first difference's: rounding first, beyond it later
    later = classify_divergence(t, np.array([0.0, 1e-15, 1e-10, 1e-8]), r, TOL, b)
    assert later["class"] == "discretisation"
    # from rounding straight past the onset between two snapshots: judged at the onset, not left "rounding"
    leap = classify_divergence(t, np.array([0.0, 1e-15, 2e-14, 7e-5]), r, TOL, b)
    assert leap["class"] == "mismatch" and leap["t_class"] == 0.06 == leap["onset_t"]


@pytest.fixture(scope="module")
def state_runs(tmp_path_factory):
    """The biaxial initial state, then 0.06 s of the phi30 compression: twice with the case's model, once
    with Kt 10 % larger (a deliberate model change)."""
    out = tmp_path_factory.mktemp("div")
    short = ["branches.phi30.stages.compression.duration=0.06"]
    assert main(["run", str(CASE), "--out", str(out / "a"), "--quiet"] + sum((["--set", s] for s in short), [])) == 0
    assert main(["run", str(CASE), "--out", str(out / "b"), "--quiet"] + sum((["--set", s] for s in short), [])) == 0
    assert main(["run", str(CASE), "--out", str(out / "kt"), "--quiet", "--set", short[0],
                 "--set", "branches.phi30.set.effects.tangential_spring.kt=5500.0"]) == 0
    return out


def test_a_deliberate_model_change_is_classified_as_mismatch(state_runs):
    a, b, kt = (load_run(state_runs / x / "phi30") for x in ("a", "b", "kt"))
    r_min = 0.006
    t, d = divergence(a, b)
    assert d.max() == 0.0                                                             # deterministic
    assert classify(trajectory(a, b), budget_of(a, r_min, 9.81), TOL["divergence_onset"])["class"] == "identical"
    info = classify(trajectory(a, kt), budget_of(a, r_min, 9.81), TOL["divergence_onset"])
    assert info["class"] == "mismatch", info


def _chromium() -> str:
    for exe in ("chromium", "chromium-browser"):
        if shutil.which(exe):
            return exe
    return require("chromium")


def test_compare_writes_a_report_that_renders_in_a_browser(tmp_path):
    require("yade")
    engines = "reference,yade" + (",liggghts" if shutil.which("liggghts") and _has_liggghts_adapter() else "")
    out = tmp_path / "cmp"
    code = main(["compare", str(CASE), "--engines", engines, "--out", str(out), "--seeds", "1,2"])
    assert code in (0, 3)
    v = pd.read_csv(out / "verdicts.csv")
    assert {"divergence", "same-start", "ensemble", "wall", "energy balance"} <= set(v.kind)
    assert "verification" not in set(v.kind) and "coordination_start" not in set(v.quantity)   # cannot fail
    d = v[v.kind == "divergence"]
    assert d.passed.all()                          # faithful, or a mismatch the engine's conventions explain
    assert d[d.note.str.startswith("mismatch")].note.str.contains("explained by").all()
    ver = pd.read_csv(out / "verification.csv")
    assert set(ver.engine) == set(engines.split(",")) and ver.passed.all()
    for f in ("report.html", "report.md", "verification.csv", "divergence.png", "overlay_fig3_phi30.png"):
        assert (out / f).stat().st_size > 500, f
    exe = _chromium()
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([exe, *flags, "--virtual-time-budget=5000", "--dump-dom", (out / "report.html").as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    n_img = (out / "report.html").read_text().count("<img ")
    assert f'data-images-ok="{n_img}"' in dom and 'data-images-broken="0"' in dom
    shot = tmp_path / "shot.png"
    subprocess.run([exe, *flags, f"--screenshot={shot}", "--window-size=1200,1600", (out / "report.html").as_uri()],
                   capture_output=True, timeout=120)
    import matplotlib.image as mpimg
    px = mpimg.imread(shot)
    assert px.std() > 0.05                                  # not a blank page


def _has_liggghts_adapter():
    from adapters import ENGINES
    return "liggghts" in ENGINES


def test_compare_names_a_missing_engine_with_the_install_hint(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    code = main(["compare", str(CASE), "--engines", "reference,yade", "--out", str(tmp_path / "x")])
    assert code == 2 and "apt-get install yade" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_case_carries_the_comparison_settings():
    c = load_case(CASE)
    assert c.compare["seeds"] == (1, 2, 3, 4) and c.compare["ensemble_k"] == 2.0
    assert c.compare["dilatancy_rate_atol"] == 0.1                       # a [compare] key like the others
    assert load_case(CASE, ["compare.dilatancy_rate_atol=0.25"]).compare["dilatancy_rate_atol"] == 0.25


def test_compare_refuses_missing_verification_cases_before_writing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)                                          # no cases/ here
    code = main(["compare", str(CASE), "--engines", "reference", "--out", str(tmp_path / "x")])
    assert code == 2 and "two_disc_impact.toml" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
