"""Hard cases (cases/hard, crossdem/stability/): every case's criterion asserted for the reference;
the external engines run the cases they support and their verdicts are recorded (a missing engine
skips here and fails when CI=true; an external engine's instability is a finding, not a failure).

The reference's suite runs once per session (about 10 s); the external engines' once (in quick
mode, fixed-duration stages capped at 2e4 steps, the engines side by side on two threads).
"""
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.helpers import require

from adapters import ENGINES  # noqa: E402
from crossdem import stability as S  # noqa: E402
from crossdem.cli import main  # noqa: E402
from reference_dem.case import load_case  # noqa: E402
from reference_dem.errors import ResultError  # noqa: E402
from reference_dem.results import load_run  # noqa: E402

SUITE = Path(__file__).resolve().parent.parent / "cases" / "hard"
CASES = [p.stem for p in S.suite_cases(SUITE)]
EXTERNAL = [e for e in ENGINES if e != "reference"]
QUICK_STEPS = 20_000                 # external engines, tests only: fixed-duration stages capped
ISSUE_CASES = ("01a", "01b", "02", "03", "04", "05a", "06", "07a", "07b", "07c", "08a", "08c", "09", "10a", "11")


def _executable(engine: str) -> str | None:
    """The executable of an engine run as a subprocess (None: in-process, e.g. a Python package)."""
    from adapters.external import Profile
    profile = getattr(ENGINES[engine](), "profile", None)
    prof = profile() if profile is not None else None
    return prof.executable if isinstance(prof, Profile) else None


def _installed(engine: str) -> bool:
    from reference_dem.errors import EngineMissingError
    profile = getattr(ENGINES[engine](), "profile", None)
    try:
        profile is None or profile().which()
    except EngineMissingError:
        return False
    return True


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("stability_reference")
    verdicts = S.run_suite(out, S.suite_cases(SUITE), ["reference"], quiet=True)
    return out, {v.case: v for v in verdicts}


@pytest.fixture(scope="module")
def external(tmp_path_factory):
    """Every installed external engine on every case; the table is printed (run pytest -s to see it)."""
    out = tmp_path_factory.mktemp("stability_external")
    engines = [e for e in EXTERNAL if _installed(e)]
    if not engines:
        return out, {}
    verdicts = S.run_suite(out, S.suite_cases(SUITE), engines, quiet=True, jobs=2, max_stage_steps=QUICK_STEPS)
    print("\n" + (out / "stability.md").read_text())
    return out, {(v.case, v.engine): v for v in verdicts}


# ----------------------------------------------------------------------------- the suite itself
def test_every_case_file_has_a_named_check_and_states_its_criterion():
    names = [S.case_name(p) for p in S.suite_cases(SUITE)]
    assert sorted(names) == sorted(S.CHECKS), "a case file without a check, or a check without a case file"
    for p in S.suite_cases(SUITE):
        assert p.stem == S.case_name(p)
        text = p.read_text()
        assert "Pass:" in S.description(p), p.name
        assert f'check "{p.stem}"' in text, f"{p.name}: the comment names the check"


def test_the_issue_cases_are_all_there():
    for key in ISSUE_CASES:
        assert any(c.startswith(key) for c in CASES), key


def test_case_time_steps_come_from_the_guard():
    """Each file's dt is the multiple of the guard's estimate its comment states."""
    from reference_dem.timestep import critical_step
    ratios = {"01a_dt_0p9_crit": 0.9, "01b_dt_1p1_crit": 1.1, "01c_packing_dt_0p9": 0.9, "01d_bounce_dt_0p9": 0.9,
              "02_kn1e8_small_discs": 0.5, "04_polydisperse_1to10": 0.3, "11_nan_detection": 10.0}
    for name, ratio in ratios.items():
        case = load_case(SUITE / f"{name}.toml")
        assert case.dt / critical_step(case)[0] == pytest.approx(ratio, rel=3e-3), name


# ----------------------------------------------------------------------------- reference: every criterion
@pytest.mark.parametrize("case", CASES)
def test_reference_meets_the_case_criterion(reference, case):
    v = reference[1][case]
    assert v.outcome != "error", v.summary
    assert v.passed is True and v.outcome == v.expected, f"{v.outcome}: {v.summary} | figures {v.figures}"


def test_reference_suite_is_fast(reference):
    total = sum(v.wall_s for v in reference[1].values())
    assert total < 60.0, {k: round(v.wall_s, 2) for k, v in reference[1].items()}


def test_reference_detected_blow_up_is_not_data(reference):
    """The mechanism on its own (case 11's forced run, which the reference stops): marked failed, not read."""
    out, vs = reference
    run = out / "runs" / "11_nan_detection" / "reference" / "run"
    meta = json.loads((run / "meta.json").read_text())
    assert meta["status"] == "failed" and "blew up" in meta["error"]
    with pytest.raises(ResultError, match="failed"):
        load_run(run)
    assert not (out / "runs" / "01b_dt_1p1_crit" / "reference" / "run").exists()     # the guard wrote nothing


def test_table_files(reference):
    out, vs = reference
    for name in ("stability.csv", "stability.md", "stability.json", "stability.png"):
        assert (out / name).stat().st_size > 100, name
    table = pd.read_csv(out / "stability.csv")
    assert list(table.case) == CASES and set(table.engine) == {"reference"}
    md = (out / "stability.md").read_text()
    assert "| case | expected | reference |" in md and "### 11_nan_detection" in md


# ----------------------------------------------------------------------------- the checks see what they look for
def test_checks_catch_planted_faults(reference, tmp_path):
    """A complete run edited to hold a NaN, a disc outside the box and a centre inside another disc."""
    src = reference[0] / "runs" / "05b_disc_impact_4x" / "reference" / "run"
    run_dir = tmp_path / "run"
    shutil.copytree(src, run_dir)
    run = load_run(run_dir)
    assert S.nonfinite_data(run) == []
    assert S.centre_inside(run)["min_centre_dist_over_Rmax"] > 1.0
    p = pd.read_csv(run_dir / "particles.csv")
    p.loc[(p.snapshot == 5) & (p.id == 1), "x"] = p.loc[(p.snapshot == 5) & (p.id == 0), "x"].to_numpy() + 1e-4
    p.loc[(p.snapshot == 7) & (p.id == 0), "omega"] = np.nan
    p.to_csv(run_dir / "particles.csv", index=False)
    run = load_run(run_dir, allow_changed=True)         # (the manifest would refuse the edited file)
    assert S.nonfinite_data(run) == ["omega"]
    assert S.centre_inside(run)["min_centre_dist_over_Rmax"] < 0.1
    case = load_case(SUITE / "05a_wall_impact_4x.toml")
    src = reference[0] / "runs" / "05a_wall_impact_4x" / "reference" / "run"
    shutil.copytree(src, tmp_path / "wall")
    p = pd.read_csv(tmp_path / "wall" / "particles.csv")
    p.loc[p.snapshot == 3, "x"] = 0.2                   # past the right wall at x = 0.1
    p.to_csv(tmp_path / "wall" / "particles.csv", index=False)
    bc = S.box_clearance(load_run(tmp_path / "wall", allow_changed=True), case)
    assert bc["min_wall_clearance_R"] < 0 and bc["at_wall"] == "right"
    geo = S.wall_geometry(load_run(tmp_path / "wall", allow_changed=True), case)
    assert geo["overlap_mismatch_R"] > 1.0             # the file's contacts say nothing about that penetration


def test_exit_status_counts_the_reference_only():
    ok = S.Verdict("x", "reference", "stable", True, "")
    assert S.exit_status([ok, S.Verdict("x", "yade", "failed", False, "tunnelled")]) == 0
    assert S.exit_status([ok, S.Verdict("y", "reference", "failed", False, "blew up")]) == 1
    assert S.exit_status([ok, S.Verdict("x", "yade", "error", False, "the check broke")]) == 1
    assert S.exit_status([ok, S.Verdict("x", "liggghts", "refused", None, "unsupported")]) == 0


def test_a_new_check_is_one_class(tmp_path):
    """A Check subclass with a name registers itself; the suite runs it on a case file of that name through
    the shared prologue (load, guard, run, non-finite scan); its judge's failures decide the cell."""
    text = (SUITE / "05b_disc_impact_4x.toml").read_text().replace('name = "05b_disc_impact_4x"',
                                                                    'name = "zz_new_check"')
    assert 'name = "zz_new_check"' in text
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "zz_new_check.toml").write_text(text)
    seen = []

    class NewCheck(S.Check):
        name = "zz_new_check"
        criterion = "the small disc ends slower than it came"

        def judge(self, j, case, att):
            seen.append(att.run.particles.id.nunique())
            j.figures["v_end"] = float(att.run.particles.vx.iloc[-1])
            j.need(j.figures["v_end"] > 1e3, "planted: the disc did not reach 1 km/s")
    try:
        assert S.CHECKS["zz_new_check"] is NewCheck
        with pytest.raises(TypeError, match="two checks"):
            type("Again", (S.Check,), {"name": "zz_new_check", "criterion": "x"})
        with pytest.raises(TypeError, match="no criterion"):
            type("Mute", (S.Check,), {"name": "zz_mute"})
        (v,) = S.run_suite(tmp_path / "out", S.suite_cases(suite), ["reference"], quiet=True)
        assert seen == [2] and "v_end" in v.figures
        assert (v.outcome, v.passed) == ("failed", False) and "planted" in v.summary, v.summary
        md = (tmp_path / "out" / "stability.md").read_text()
        assert "Criterion: the small disc ends slower than it came" in md
    finally:
        S.CHECKS.pop("zz_new_check", None)
        S.CHECKS.pop("zz_mute", None)


def test_progress_listener_is_a_progress_with_hooks():
    """The suite's listener follows reference_dem.progress (step / stage_done) and calls its hooks each chunk."""
    import io

    from reference_dem.progress import Progress
    p = S.StepProgress("x", io.StringIO(), quiet=True)
    assert isinstance(p, Progress)
    calls = []
    p.hooks.append(calls.append)
    p.step("sim", None, 1, 2)
    assert calls == ["sim"]


# ----------------------------------------------------------------------------- command line
def test_cli_stability_writes_the_table_and_exits_0(tmp_path, capsys):
    out = tmp_path / "st"
    assert main(["stability", "--out", str(out), "--suite", str(SUITE), "--engines", "reference", "--cases", "05b,08a",
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "| 05b_disc_impact_4x | stable | stable (pass) |" in text
    assert "| 08a_overlap_beyond_tolerance | refused | refused (pass) |" in text
    assert len(pd.read_csv(out / "stability.csv")) == 2


def test_cli_stability_shows_progress(tmp_path, capsys):
    assert main(["stability", "--out", str(tmp_path / "st"), "--suite", str(SUITE), "--engines", "reference",
                 "--cases", "08b"]) == 0
    err = capsys.readouterr().err
    # the result line of each cell; the counter's start line is a terminal's only (tests/test_progress.py)
    assert "[1/1] 08b_wall_overlap_beyond_tolerance on reference: refused" in err and " ... " not in err
    assert "refused (pass)" in err


def test_cli_stability_bad_input(tmp_path, capsys, monkeypatch):
    assert main(["stability", "--out", str(tmp_path / "a"), "--suite", str(SUITE),
                 "--engines", "reference,nosuch"]) == 2
    assert "nosuch" in capsys.readouterr().err
    assert main(["stability", "--out", str(tmp_path / "b"), "--suite", str(SUITE), "--cases", "no-such-case"]) == 2
    assert "no-such-case" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path)                     # the default suite is cases/hard of the current directory
    assert main(["stability", "--out", str(tmp_path / "c"), "--engines", "reference"]) == 2
    err = capsys.readouterr().err
    assert "'cases/hard' not found" in err and "--suite DIR" in err
    assert not any((tmp_path / d).exists() for d in "abc")


# ----------------------------------------------------------------------------- external engines: verdicts recorded
@pytest.mark.parametrize("engine", EXTERNAL)
def test_external_engine_verdicts_are_recorded(external, engine):
    exe = _executable(engine)
    if exe is not None:
        require(exe)                      # skips here, fails when CI=true
    elif not _installed(engine):
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true: engine '{engine}' is not installed; the CI set-up must install it")
        pytest.skip(f"engine '{engine}' is not installed")
    out, vs = external
    cells = {c: vs[(c, engine)] for c in CASES}
    for c, v in cells.items():
        assert v.outcome in ("stable", "refused", "failed"), f"{c}: {v.outcome}: {v.summary}"   # no broken check
        assert v.summary, c
    # bad input is refused for every engine, before any engine sees it
    for c in ("08a_overlap_beyond_tolerance", "08b_wall_overlap_beyond_tolerance"):
        assert cells[c].outcome == "refused" and cells[c].passed is True, cells[c].summary
    # the guard is the harness's: it refuses 1.1 x for every engine that can represent the case
    v = cells["01b_dt_1p1_crit"]
    assert v.outcome == "refused" and (v.passed is None or "guard_dt_crit" in v.figures), v.summary
    # no cohesion in YADE's and LIGGGHTS' contact laws: refused before anything is written
    if engine in ("yade", "liggghts"):
        v = cells["07c_cohesion"]
        assert v.outcome == "refused" and v.passed is True and "cohesion" in v.summary, v.summary
        assert not (out / "runs" / "07c_cohesion" / engine / "run").exists()
    table = pd.read_csv(out / "stability.csv")
    assert set(table[table.engine == engine].case) == set(CASES)
