"""The ``crossdem`` command line, in-process through ``crossdem.cli.main`` (and once as a process).

Exit status 2 on bad input with nothing written; a good run writes a complete run directory that
``reference_dem.results.load_run`` reads; an incomplete run directory is refused unless asked for.
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from crossdem.cli import main
from reference_dem.errors import ResultError
from reference_dem.results import (CONTACT_COLUMNS, PARTICLE_COLUMNS, RESULT_FILES, SNAPSHOT_COLUMNS, RunWriter,
                                   load_run, series_columns)

ROOT = Path(__file__).resolve().parents[1]
IMPACT = str(ROOT / "cases" / "two_disc_impact.toml")


def _dt_crit_impact() -> float:
    """Critical-step estimate of the impact case (timestep module docstring), by hand."""
    m = 2650.0 * math.pi * 0.010 ** 2 * 0.01
    w = math.sqrt(1.0e4 / (m / 2))
    z = 0.5 * 5.0e-4 * w
    return 2.0 / w * (math.sqrt(1.0 + z * z) - z)


def _tree(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


# ----------------------------------------------------------------------------- as a process
def test_console_script_help():
    # the console script is installed beside the interpreter (the venv's bin/), on PATH or not
    exe = shutil.which("crossdem", path=os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")]))
    assert exe, "the console script 'crossdem' is not installed beside the interpreter nor on PATH"
    done = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: crossdem")
    for word in ("run", "check", "bench"):
        assert word in done.stdout
    done = subprocess.run([exe, "run", "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "--set" in done.stdout and "--force" in done.stdout


def test_no_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main([])
    assert info.value.code == 2
    assert "usage: crossdem" in capsys.readouterr().err


# ----------------------------------------------------------------------------- bad input: 2, nothing written
def test_bad_case_value(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", IMPACT, "--out", str(out), "--quiet", "--set", "effects.normal_spring.kn=-1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("crossdem: error:")
    assert "'effects.normal_spring.kn'" in err and "-1.0" in err and "(0, inf)" in err
    assert not out.exists()
    assert _tree(tmp_path) == []


def test_bad_case_without_out_writes_nothing_in_the_working_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", IMPACT, "--quiet", "--set", "effects.dashpots.betta=1"]) == 2
    assert "'effects.dashpots.betta'" in capsys.readouterr().err
    assert _tree(tmp_path) == []            # in particular no runs/two_disc_impact


@pytest.mark.parametrize("args,key", [
    (["--set", "effects.friction.phi_deg=30"], "effects.friction"),
    (["--set", "time.dt"], "time.dt"),                                 # no '='
    (["--set", "stages.nosuch.duration=1"], "stages.nosuch"),
    (["--set", "effects.coulomb.phi_deg=30"], "effects.coulomb"),      # needs tangential_spring
    (["--engine", "nosuch"], "--engine"),
    (["--engine-opt", "threads=0"], "--engine-opt threads"),
    (["--engine-opt", "threads=two"], "--engine-opt threads"),
    (["--engine-opt", "threads=1.5"], "--engine-opt threads"),
])
def test_other_bad_input(tmp_path, capsys, args, key):
    out = tmp_path / "out"
    assert main(["run", IMPACT, "--out", str(out), "--quiet"] + args) == 2
    assert f"'{key}'" in capsys.readouterr().err
    assert _tree(tmp_path) == []


def test_missing_case_file(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert _tree(tmp_path) == []


def test_override_through_a_scalar(tmp_path, capsys):
    assert main(["run", IMPACT, "--out", str(tmp_path / "out"), "--quiet", "--set", "time.dt.x=1"]) == 2
    assert "time.dt" in capsys.readouterr().err


def test_time_step_too_large(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", IMPACT, "--out", str(out), "--quiet", "--set", "time.dt=2e-3"]) == 2
    err = capsys.readouterr().err
    assert "dt = 0.002 s" in err and f"{_dt_crit_impact():.6g}" in err and "--force" in err
    assert _tree(tmp_path) == []


@pytest.mark.parametrize("how", [["--force"], ["--set", "time.force=true"]])
def test_time_step_too_large_forced(tmp_path, how):
    """dt a little above the estimate, forced: the guard lets it run, and what it does is reported honestly.
    At 1.13 x the limit the contact lasts two steps and the energy account is near the runaway threshold:
    either the run completes, or the runaway check stops it and the run is marked failed (exit 1)."""
    out = tmp_path / "out"
    rc = main(["run", IMPACT, "--out", str(out), "--quiet", "--set", "time.dt=1e-3",
               "--set", "stages.impact.duration=0.01"] + how)
    meta = json.loads((out / "meta.json").read_text())
    assert (rc, meta["status"]) in ((0, "complete"), (1, "failed"))
    if rc == 1:
        assert "energy runaway" in meta["error"]
    else:
        assert meta["steps"] == 10
    assert meta["dt"] == 1e-3 and meta["dt_crit"] == pytest.approx(_dt_crit_impact(), rel=1e-12)


# ----------------------------------------------------------------------------- a good run
@pytest.fixture(scope="module")
def impact_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("impact") / "run"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = main(["run", IMPACT, "--out", str(out), "--quiet"])
    return rc, out, stdout.getvalue()


def test_good_run_exit_status_and_files(impact_run):
    rc, out, stdout = impact_run
    assert rc == 0
    assert "two_disc_impact: 500 steps" in stdout and str(out) in stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(RESULT_FILES + ("run.pvd", "vtk"))
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "complete" and meta["steps"] == 500
    assert meta["t_end"] == pytest.approx(0.05, rel=1e-12)
    assert meta["dt"] == 1e-4 and meta["n_particles"] == 2
    assert meta["effects"]["normal_spring"] == {"kn": 1.0e4, "form": "total", "tension": "clip"}
    assert "finished" in meta and "error" not in meta


def test_good_run_reads_back(impact_run):
    _, out, _ = impact_run
    run = load_run(out)
    assert run.meta["status"] == "complete"
    assert list(run.series.columns) == series_columns([])
    assert list(run.snapshots.columns) == SNAPSHOT_COLUMNS
    assert list(run.particles.columns) == PARTICLE_COLUMNS
    assert list(run.contacts.columns) == CONTACT_COLUMNS
    # series every 10 steps from step 0 to 500; snapshots: initial, every 100 steps, end of stage
    assert list(run.series.step) == list(range(0, 501, 10))
    assert list(run.snapshots.step) == [0, 100, 200, 300, 400, 500, 500]
    assert list(run.snapshots.label) == ["initial"] + ["periodic"] * 5 + ["end of impact"]
    assert len(run.particles) == 2 * 7
    # the discs met (a contact in the series) and came apart, symmetrically, slower than they came
    assert run.series.n_contacts.max() == 1 and run.series.n_contacts.iloc[-1] == 0
    p0, _ = run.snapshot(0)
    p_end, c_end = run.snapshot(6)
    assert list(p0.vx) == [0.5, -0.5]
    v = p_end.vx.to_numpy()
    assert v[0] < 0.0 < v[1] and v[0] == pytest.approx(-v[1], rel=1e-12)
    assert 0.0 < v[1] / 0.5 < 1.0                               # restitution of a damped contact
    assert len(c_end) == 0


def test_good_run_case_toml_is_the_case(impact_run):
    _, out, _ = impact_run
    meta = json.loads((out / "meta.json").read_text())
    assert tomllib.loads((out / "case.toml").read_text()) == meta["case"] == \
        tomllib.loads(Path(IMPACT).read_text())


# ----------------------------------------------------------------------------- incomplete runs
@pytest.mark.parametrize("status", ["running", "failed", "interrupted"])
def test_incomplete_status_is_refused(impact_run, tmp_path, status):
    _, out, _ = impact_run
    run_dir = tmp_path / "copy"
    shutil.copytree(out, run_dir)
    meta = json.loads((run_dir / "meta.json").read_text())
    meta["status"] = status
    (run_dir / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ResultError) as info:
        load_run(run_dir)
    assert f"'{status}'" in str(info.value) and "complete" in str(info.value)
    run = load_run(run_dir, allow_incomplete=True)
    assert run.meta["status"] == status and len(run.series) == 51


def _writer(run_dir: Path) -> RunWriter:
    w = RunWriter(run_dir, {"case_name": "x"}, "# case\n", ["top"])
    w.series([0, 0.0, "s", 0.0, 1.0, 0.0, 0.0, 0] + [0.0] * 10)
    parts = {"id": np.arange(2), "x": np.array([0.0, 1.0]), "y": np.zeros(2), "r": np.ones(2),
             "vx": np.zeros(2), "vy": np.zeros(2), "omega": np.zeros(2), "theta": np.zeros(2)}
    contacts = {c: np.zeros(0) for c in CONTACT_COLUMNS[1:]}
    w.snapshot(0, 0.0, "s", "initial", parts, contacts)        # flushes every file
    return w


def test_run_writer_without_finish_reads_as_running(tmp_path):
    run_dir = tmp_path / "run"
    w = _writer(run_dir)
    try:
        assert json.loads((run_dir / "meta.json").read_text())["status"] == "running"
        with pytest.raises(ResultError) as info:
            load_run(run_dir)
        assert "'running'" in str(info.value)
        run = load_run(run_dir, allow_incomplete=True)
        assert list(run.series.columns) == series_columns(["top"])
        assert len(run.series) == 1 and list(run.particles.x) == [0.0, 1.0] and len(run.contacts) == 0
    finally:
        w.finish("interrupted", error="interrupted by the user")
    with pytest.raises(ResultError) as info:
        load_run(run_dir)
    assert "'interrupted'" in str(info.value) and "interrupted by the user" in str(info.value)


def test_run_writer_finish_complete_reads(tmp_path):
    """finish('complete') verifies the run (reference_dem.completion): a meta without the case's stages, dt or
    n_particles cannot be complete; it is written 'failed', naming what is missing (tests/test_completion.py
    has the complete runs)."""
    run_dir = tmp_path / "run"
    with pytest.raises(ResultError, match="not complete: meta.json: no 'dt'"):
        _writer(run_dir).finish("complete", steps=0)
    run = load_run(run_dir, allow_incomplete=True)
    assert run.meta["status"] == "failed" and run.meta["steps"] == 0 and "no 'dt'" in run.meta["error"]


def test_run_writer_over_an_old_run_marks_it_gone_first(impact_run, tmp_path):
    _, out, _ = impact_run
    run_dir = tmp_path / "copy"
    shutil.copytree(out, run_dir)
    w = RunWriter(run_dir, {"case_name": "x"}, "# case\n", [])
    try:
        assert json.loads((run_dir / "meta.json").read_text())["status"] == "running"
        with pytest.raises(ResultError):
            load_run(run_dir)
        assert (run_dir / "case.toml").read_text() == "# case\n"
    finally:
        w.finish("failed", error="test")


def test_just_started_run_with_allow_incomplete(tmp_path):
    run_dir = tmp_path / "run"
    w = RunWriter(run_dir, {"case_name": "x"}, "# case\n", [])
    try:
        try:
            run = load_run(run_dir, allow_incomplete=True)
        except ResultError:
            pass                                    # acceptable: 'malformed'
        else:
            assert run.series.empty and list(run.series.columns) == series_columns([])
    finally:
        w.finish("failed", error="test")


def test_empty_result_file_is_a_result_error(impact_run, tmp_path):
    _, out, _ = impact_run
    run_dir = tmp_path / "copy"
    shutil.copytree(out, run_dir)
    (run_dir / "contacts.csv").write_text("")
    with pytest.raises(ResultError):
        load_run(run_dir)


def test_not_a_run_directory(tmp_path):
    with pytest.raises(ResultError) as info:
        load_run(tmp_path)
    assert "no meta.json" in str(info.value)


def test_a_branched_case_without_a_specimen_runs_without_the_biaxial_report(tmp_path, capsys):
    """Branches alone do not make a biaxial test: the run completes (exit 0) and writes no Figs. 3-5."""
    text = (Path("cases/two_disc_impact.toml").read_text()
            .replace('name = "impact"\n', 'name = "impact"\nsave_state = true\n', 1)
            + '\n[[branches]]\nname = "again"\nset = {"time.dt" = 1e-6}\n[[branches.stages]]\nname = "more"\n'
              'duration = 0.001\n')
    case = tmp_path / "branched.toml"
    case.write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(case), "--out", str(out), "--quiet"]) == 0
    assert load_run(out / "again").meta["status"] == "complete"
    assert not list(out.glob("fig3_*.png"))


def test_the_reference_threads_option_reaches_the_simulation(tmp_path, monkeypatch):
    """--engine-opt threads=N is the threaded kernel's thread count (run_protocol's ``threads``); a bad value is a
    CaseError also from the adapter itself (the API's path)."""
    import adapters.reference as ref
    from adapters import run_into
    from reference_dem.case import load_case
    from reference_dem.errors import CaseError
    seen = []

    def fake(case, out_dir, **kw):
        seen.append(kw.get("threads"))
        raise CaseError("stop", "here", "nothing run")
    monkeypatch.setattr(ref, "run_protocol", fake)
    case = load_case(IMPACT)
    for value in ("1", 1, None):
        with pytest.raises(CaseError, match="stop"):
            ref.ReferenceAdapter().run(case, tmp_path / "x", **({} if value is None else {"threads": value}))
    assert seen == [1, 1, None]
    with pytest.raises(CaseError, match="threads"):
        run_into("reference", case, tmp_path / "y", threads="-1")
    assert seen == [1, 1, None]
