"""Adapter conformance: the same questions asked of every engine behind the adapter contract.

Parametrised over the external engines ("yade", "liggghts") and, where a question applies to them
too, "reference" (the embedded engine behind the same facade) and "pymunk" (the rigid limit, only
where no stiffness-specific output is asked for): registration, deterministic input, the table of
refusals (before anything is written), engine options, missing and failed engines, same-start
agreement with the reference on the shared small cases (tests/engine_cases.py), the run directory
and its meta, version recording, the readers (own output and the committed output in tests/data/),
stage ends, and the 46-disc compression from the shared state. Engine-specific tests (golden inputs,
template details, LIGGGHTS MPI and meshes, YADE precision executables) are in tests/test_yade.py and
tests/test_liggghts.py. A test that needs an engine skips when it is absent and fails under CI=true.
"""
import filecmp
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from adapters import ENGINES, get_adapter
from crossdem.cli import main
from reference_dem.case import case_from_dict, dump_toml, load_case
from reference_dem.engine import run_case
from reference_dem.errors import EngineFailedError, EngineMissingError, ResultError, UnsupportedEffectError
from reference_dem.results import RESULT_FILES, load_run
from tests.engine_cases import EXTERNAL, biaxial_branch, head_on, oblique, on_floor, stages_case, sticking
from tests.helpers import assert_close, assert_scaled, merged_contacts, require

HERE = Path(__file__).parent
CASES = HERE.parent / "cases"
BIAXIAL = CASES / "biaxial46.toml"
DATA_FILES = RESULT_FILES[2:]                     # series, snapshots, particles, contacts (csv)

# ----------------------------------------------------------------------------- tolerances (measured values in
# the comments: YADE 2023.02a and LIGGGHTS-PUBLIC 3.8.0, Debian packages)
# ATOL_ROUNDOFF (tests.helpers, 1e-15): the floor under every relative tolerance, for values near 0.
# Head-on collision and a disc dropped on a frictionless floor: no shear history, so only round-off
# separates two engines of one model. Measured 0 in x and v on both engines (on the floor 3e-18 m/s).
RTOL_HEAD_ON = 1e-12
# Oblique impact (phi 15, slides): YADE turns the shear history with a first-order rotation, the
# reference exactly (scalar along t): O(dtheta^2) per step, measured 1.3e-8 of the largest |value|
# (8e-8 element by element, in omega); held to 1e-5. LIGGGHTS: measured 6.5e-16; held to 1e-10.
RTOL_OBLIQUE = {"yade": 1e-5, "liggghts": 1e-10}
RTOL_SAME_START = {"head_on": {"yade": RTOL_HEAD_ON, "liggghts": RTOL_HEAD_ON},
                   "oblique": RTOL_OBLIQUE,
                   "on_floor": {"yade": RTOL_HEAD_ON, "liggghts": RTOL_HEAD_ON}}
# Oblique impact that sticks (phi 50), contact forces step by step: LIGGGHTS projects the shear
# displacement onto the new tangent plane, YADE rotates it to first order, the reference turns it
# exactly: measured 5.9e-6 of the largest |ft| and 2e-7 of the largest fn on both. Held to 5e-5.
RTOL_CONTACT_STICK = 5e-5
# The analytic resting overlap m g / Kn and floor force m g.
RTOL_STATIC = 1e-9
# 46 discs from the shared state, first 0.05 s. Positions: measured 5e-8 m (phi 30) and 3e-7 m
# (phi 15) on YADE, 5.6e-10 and 2.2e-9 m on LIGGGHTS; held to 2e-6 m (2e-4 of the smallest radius)
# and 2e-8 m. Contact forces (of about 11 N): LIGGGHTS measured 3e-6 N, held to 5e-5 N; YADE measured
# 4e-4 N after the first snapshot (with its viscous shear sign fixed), held to 2e-3 N. Wall forces
# (sums of up to ten contacts) are held to ten times the contact-force tolerance.
ATOL_BIAXIAL_EARLY = {"yade": 2e-6, "liggghts": 2e-8}
ATOL_BIAXIAL_EARLY_FORCE = {"yade": 2e-3, "liggghts": 5e-5}
# Full compressions: the runs separate chaotically after about 0.3 s; measured peak stress ratios
# 2.961 / 2.963 / 2.963 (YADE / LIGGGHTS / reference, phi 30), 1.948 for all (phi 15). Held to 5 %.
RTOL_BIAXIAL_PEAK = 0.05
# A stage that follows a change of a servo wall's motion may end this many checks late: LIGGGHTS'
# servo mesh computes its velocity at the end of a step, one step after the stage change.
STAGE_LAG_CHECKS = {"yade": 0, "liggghts": 1}
# The top wall's force at the last series row but one of that case, which such a lag may shift.
RTOL_STAGE_WALL_FORCE = 1e-3

# At t = 0 YADE's wall contacts carry the normal dashpot of the first stage's wall velocity (0.05 N of the
# platen at 0.01 m/s), the reference's not: YADE's start convention (reference_dem.conventions
# 'start_stage_walls'). Its early contact forces are held to the reference in that convention, rerun from
# the same initial_state.json (history reset, as an external engine starts; LIGGGHTS: no convention needed
# for the start). Measured on phi30 (0.02 s):
# 4.5e-4 N against the plain reference after step 0 (0.05 N at it), 7.4e-7 N in the convention.
EARLY_FORCE_CONVENTIONS = {"yade": ("start_stage_walls",), "liggghts": ()}


SMALL = {"head_on": head_on, "oblique": oblique, "on_floor": on_floor}


def case(d):
    return case_from_dict(d)


def run_engine(engine, c, out, **opts):
    """Run ``c`` on ``engine`` (pymunk in its Python-API scope 'any', past its specimen-only refusal)."""
    if engine in EXTERNAL:
        require(EXTERNAL[engine].executable)
    if engine == "pymunk":
        opts.setdefault("scope", "any")
    get_adapter(engine).run(c, out, **opts)
    return load_run(out)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Runs of the shared small cases, made once per module: runs(engine, name) -> run directory.
    ``engine = 'run_case'`` is the reference engine called directly, the one every engine is held to."""
    root = tmp_path_factory.mktemp("conformance")
    made = {}

    def get(engine, name):
        if (engine, name) not in made:
            out = root / f"{name}-{engine}"
            c = case(SMALL[name]())
            if engine == "run_case":
                run_case(c, out, case_text=dump_toml(c.raw))
            else:
                run_engine(engine, c, out, case_text=dump_toml(c.raw))
            made[engine, name] = out
        return made[engine, name]
    return get


# ----------------------------------------------------------------------------- registration and input
@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_get_adapter_returns_the_registered_engine(engine):
    ad = get_adapter(engine)
    assert type(ad) is ENGINES[engine] and ad.name == engine
    assert {"normal_spring", "gravity"} <= set(ad.supported_effects)


@pytest.mark.parametrize("make", [oblique, on_floor, biaxial_branch], ids=["oblique", "on_floor", "biaxial_branch"])
@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_generated_input_is_deterministic(tmp_path, engine, make):
    ad = get_adapter(engine)
    dirs = [tmp_path / "a", tmp_path / "b"]
    args = []
    for d in dirs:
        d.mkdir()
        args.append(ad.write_input(make() if make is biaxial_branch else case(make()), d))
    assert args[0] == args[1] and EXTERNAL[engine].input_file in args[0]
    names = sorted(p.name for p in dirs[0].iterdir())
    assert names == sorted(p.name for p in dirs[1].iterdir()) and EXTERNAL[engine].input_file in names
    match, mismatch, errors = filecmp.cmpfiles(dirs[0], dirs[1], names, shallow=False)
    assert mismatch == [] and errors == []


# ----------------------------------------------------------------------------- refusals
def _set(section, key, value):
    return lambda d: d["effects"][section].update({key: value})


def _tilt(d):
    d["walls"][0].update(normal=[0.6, 0.8], point=[-1.0, -1.0])


# (case edit, base case, {engine: a word the refusal names, or None: accepted}); every engine in every row
REFUSALS = {
    "cohesion": (_set("coulomb", "cohesion", 0.5), oblique,
                 {"reference": None, "yade": "cohesion", "liggghts": "cohesion", "pymunk": "cohesion"}),
    "lever_radius": (_set("tangential_spring", "lever", "radius"), oblique,
                     {"reference": None, "yade": "lever", "liggghts": "lever", "pymunk": None}),
    "incremental": (_set("normal_spring", "form", "incremental"), oblique,
                    {"reference": None, "yade": "incremental", "liggghts": "incremental", "pymunk": None}),
    "tension_allow": (_set("normal_spring", "tension", "allow"), oblique,
                      {"reference": None, "yade": "tension", "liggghts": "tension", "pymunk": "tension"}),
    "wall_phi": (_set("coulomb", "wall_phi_deg", 10.0), oblique,
                 {"reference": None, "yade": None, "liggghts": None, "pymunk": None}),   # YADE: conventions=yade
    "no_coulomb": (lambda d: d["effects"].pop("coulomb"), oblique,
                   {"reference": None, "yade": None, "liggghts": "tangential_spring without coulomb", "pymunk": None}),
    "no_coulomb_walls": (lambda d: d["effects"].pop("coulomb"), on_floor,
                         {"reference": None, "yade": "tangential_spring without coulomb, with walls",
                          "liggghts": "tangential_spring without coulomb", "pymunk": None}),
    "tilted_wall": (_tilt, on_floor,
                    {"reference": None, "yade": None, "liggghts": None, "pymunk": None}),
}


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("row", sorted(REFUSALS))
def test_refusal_table_and_nothing_written_when_refused(tmp_path, row, engine):
    edit, base, expected = REFUSALS[row]
    d = base()
    edit(d)
    c = case(d)
    ad = get_adapter(engine)
    scope = {"scope": "any"} if engine == "pymunk" else {}
    word = expected[engine]
    if word is None:
        ad.check(c, **scope)                             # accepted: no exception
        return
    out = tmp_path / "run"
    with pytest.raises(UnsupportedEffectError) as e:
        ad.run(c, out, **scope)
    assert engine in str(e.value) and word in str(e.value)
    assert not out.exists()


@pytest.mark.parametrize("engine", ["yade", "liggghts", "pymunk"])
def test_cli_refuses_cohesion_with_status_2_and_writes_nothing(tmp_path, capsys, engine):
    out = tmp_path / "out"
    rc = main(["run", str(BIAXIAL), "--engine", engine, "--out", str(out), "--set", "effects.coulomb.cohesion=1.0"])
    assert rc == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "cohesion" in err and engine in err


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_bad_engine_option_is_refused_before_writing(tmp_path, capsys, engine):
    option = EXTERNAL[engine].bad_option
    out = tmp_path / "out"
    rc = main(["run", str(CASES / "two_disc_impact.toml"), "--engine", engine, "--engine-opt", option,
               "--out", str(out), "--quiet"])
    assert rc == 2 and not out.exists()
    name, value = option.split("=")
    err = capsys.readouterr().err
    assert name in err and value in err


# ----------------------------------------------------------------------------- missing and failed engines
@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_missing_engine_says_how_to_install_and_writes_nothing(tmp_path, capsys, monkeypatch, engine):
    spec = EXTERNAL[engine]
    real = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None if name == spec.executable else real(name, *a, **k))
    out = tmp_path / "run"
    with pytest.raises(EngineMissingError, match=f"apt-get install {spec.package}") as e:
        get_adapter(engine).run(case(head_on()), out)
    assert spec.executable in str(e.value) and not out.exists()
    rc = main(["run", str(CASES / "two_disc_impact.toml"), "--engine", engine, "--out", str(out), "--quiet"])
    assert rc == 2 and not out.exists()
    assert f"apt-get install {spec.package}" in capsys.readouterr().err


def _input_writer(engine, text):
    spec = EXTERNAL[engine]

    def write_input(self, c, d, **o):
        (d / spec.input_file).write_text(text)
        return list(spec.args)
    return write_input


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_crashed_run_is_marked_failed_with_command_code_and_stderr(tmp_path, monkeypatch, engine):
    spec = EXTERNAL[engine]
    require(spec.executable)
    text, word = spec.crash
    monkeypatch.setattr(type(get_adapter(engine)), "write_input", _input_writer(engine, text))
    out = tmp_path / "run"
    with pytest.raises(EngineFailedError) as e:
        get_adapter(engine).run(case(head_on()), out)
    msg = str(e.value)
    assert "exit code" in msg and word in msg and str(out / "engine") in msg and spec.input_file in msg
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "failed" and word in meta["error"]
    assert (out / "engine" / "stdout.txt").exists() and (out / "engine" / "stderr.txt").exists()
    with pytest.raises(ResultError):
        load_run(out)


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_time_limit_is_a_failure(tmp_path, monkeypatch, engine):
    spec = EXTERNAL[engine]
    require(spec.executable)
    monkeypatch.setattr(type(get_adapter(engine)), "write_input", _input_writer(engine, spec.hang))
    out = tmp_path / "run"
    with pytest.raises(EngineFailedError, match="timed out"):
        get_adapter(engine).run(case(head_on()), out, timeout_s=3)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "failed" and "timed out" in meta["error"]
    with pytest.raises(ResultError):
        load_run(out)


# ----------------------------------------------------------------------------- same start, same answer
@pytest.mark.parametrize("name", sorted(SMALL))
def test_the_reference_adapter_is_run_case_bit_for_bit(runs, name):
    a, b = runs("run_case", name), runs("reference", name)
    match, mismatch, errors = filecmp.cmpfiles(a, b, DATA_FILES, shallow=False)
    assert sorted(match) == sorted(DATA_FILES)


@pytest.mark.parametrize("name", sorted(SMALL))
@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_same_start_agrees_with_the_reference(runs, engine, name):
    r, y = load_run(runs("run_case", name)), load_run(runs(engine, name))
    rtol = RTOL_SAME_START[name][engine]
    for table in ("series", "snapshots", "particles", "contacts"):
        assert len(getattr(r, table)) == len(getattr(y, table)), table
    assert list(r.snapshots.label) == list(y.snapshots.label)
    assert (r.series.n_contacts.to_numpy() == y.series.n_contacts.to_numpy()).all()
    assert_close(r.particles, y.particles, ("x", "y", "vx", "vy", "omega"), rtol, name)
    if len(r.contacts):
        m = merged_contacts(r.contacts, y.contacts)
        for col in ("nx", "ny", "fn", "ft", "overlap"):
            assert_scaled(m[col + "_r"], m[col + "_e"], rtol, (name, col))
    if name == "oblique":
        assert abs(r.particles.omega.iloc[-1]) > 1.0           # the impact really spun the discs
    if name == "on_floor":
        m = case(on_floor()).mass()[0]
        for run in (r, y):
            _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
            assert cons.overlap.iloc[0] == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
            assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_sticking_contact_forces_follow_the_reference_step_by_step(tmp_path, engine):
    d = sticking()
    run_case(case(d), tmp_path / "ref")
    r = load_run(tmp_path / "ref")
    y = run_engine(engine, case(d), tmp_path / engine)
    m = merged_contacts(r.contacts, y.contacts)
    assert len(m) >= 10
    stick = m[(m.fn_r > 0) & (np.abs(m.ft_r) < 0.99 * math.tan(math.radians(50.0)) * m.fn_r)]
    assert len(stick) >= 5
    for col in ("fn", "ft"):
        scale = float(np.abs(m[col + "_r"]).max())
        assert np.max(np.abs(m[col + "_r"] - m[col + "_e"])) <= RTOL_CONTACT_STICK * scale, col
    assert (r.series.n_contacts.to_numpy() == y.series.n_contacts.to_numpy()).all()


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_stages_end_where_the_reference_ends_them(tmp_path, engine):
    """Four stages, every stop criterion, every wall motion."""
    d = stages_case()
    run_case(case(d), tmp_path / "ref")
    r = load_run(tmp_path / "ref")
    y = run_engine(engine, case(d), tmp_path / engine)
    assert list(r.snapshots.label) == list(y.snapshots.label)
    rs, ys = r.meta["stages"], y.meta.get("stages")
    assert ys is not None, "the engine's meta records no stages"
    assert [s["name"] for s in rs] == [s["name"] for s in ys]
    assert [s["reason"] for s in rs] == [s["reason"] for s in ys]
    assert all(s["reason"].startswith("criteria met") for s in ys)
    lag = STAGE_LAG_CHECKS[engine] * d["stages"][3]["check_every"]
    assert [s["steps"] for s in rs[:3]] == [s["steps"] for s in ys[:3]]
    assert abs(rs[3]["steps"] - ys[3]["steps"]) <= lag
    assert r.series.wall_top_fy.iloc[-2] == pytest.approx(y.series.wall_top_fy.iloc[-2], rel=RTOL_STAGE_WALL_FORCE)


# ----------------------------------------------------------------------------- run directory, meta, version
COMMON_META = ("case_name", "case_file", "case", "engine", "command", "dt", "dt_crit", "n_particles", "thickness",
               "density", "walls", "effects", "velocity_convention", "specimen", "solid_area", "status",
               "format_version", "started", "finished", "steps", "t_end", "wall_time_s", "step_time_us", "energy")


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_run_directory_layout_and_meta(runs, engine):
    out = runs(engine, "head_on")
    assert {p.name for p in out.iterdir() if p.is_file()} == set(RESULT_FILES)
    meta = json.loads((out / "meta.json").read_text())
    ref = json.loads((runs("run_case", "head_on") / "meta.json").read_text())
    assert set(COMMON_META) <= set(meta) and set(COMMON_META) <= set(ref)
    assert meta["status"] == "complete" and meta["velocity_convention"] == "whole-step"
    assert meta["engine"]["name"] == engine and meta["engine"]["version"]
    for key in ("case_name", "case", "dt", "n_particles", "thickness", "density", "walls", "effects", "steps"):
        assert meta[key] == ref[key], key
    assert meta["t_end"] == pytest.approx(ref["t_end"], rel=1e-12)
    assert (out / "case.toml").read_text() == dump_toml(case(head_on()).raw)       # the case as run
    if engine in EXTERNAL:
        spec = EXTERNAL[engine]
        files = {p.name for p in (out / "engine").iterdir()}
        assert {spec.input_file, spec.done_marker, "stdout.txt", "stderr.txt"} <= files
        run = meta["engine_run"]
        assert run["exit_code"] == 0 and run["wall_time_s"] > 0 and run["cwd"] == str(out / "engine")
        n = len(spec.args)                               # [prefix (stdbuf, mpirun) ...] executable args
        assert Path(run["command"][-n - 1]).name == spec.executable and run["command"][-n:] == list(spec.args)
        assert meta["engine"]["executable"] == spec.executable


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_version_is_recorded_and_its_query_leaves_no_files(runs, tmp_path, monkeypatch, engine):
    spec = EXTERNAL[engine]
    meta = json.loads((runs(engine, "head_on") / "meta.json").read_text())
    assert meta["engine"]["version"].startswith(spec.version_prefix)
    monkeypatch.chdir(tmp_path)
    assert get_adapter(engine).profile().version().startswith(spec.version_prefix)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- readers
@pytest.mark.parametrize("name", sorted(SMALL))
@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_reader_reads_its_own_output_back_identically(runs, tmp_path, engine, name):
    """The engine's raw output of a finished run, read again, gives the same result files byte for byte."""
    out = runs(engine, name)
    again = tmp_path / "again"
    again.mkdir()
    shutil.copyfile(out / "case.toml", again / "case.toml")
    meta = json.loads((out / "meta.json").read_text())
    get_adapter(engine).read_output(case(SMALL[name]()), out / "engine", again, meta)
    match, mismatch, errors = filecmp.cmpfiles(out, again, DATA_FILES, shallow=False)
    assert sorted(match) == sorted(DATA_FILES)
    assert load_run(again).meta["status"] == "complete"


# ----------------------------------------------------------------------------- the 46-disc compression
@pytest.fixture(scope="module")
def biaxial_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("biaxial_reference")
    # the external engines' branches start with the contact history reset: the reference's too (same start)
    assert main(["run", str(BIAXIAL), "--out", str(out), "--quiet", "--engine-opt", "history=reset"]) == 0
    return out


@pytest.fixture(scope="module")
def biaxial(request, tmp_path_factory, biaxial_reference):
    """(engine, its run of biaxial46 from the reference's prepared state, the reference's run); the engine
    comes from the test's indirect parametrisation, so each engine runs once for the module."""
    engine = request.param
    require(EXTERNAL[engine].executable)
    out = tmp_path_factory.mktemp(f"biaxial_{engine}")
    assert main(["run", str(BIAXIAL), "--engine", engine, "--out", str(out), "--quiet"]) == 0
    return engine, out, biaxial_reference


def _early(biaxial):
    engine, out, ref = biaxial
    for b in ("phi30", "phi15"):
        r, y = load_run(ref / b), load_run(out / b)
        early = r.snapshots[r.snapshots.t <= 0.05 + 1e-12].snapshot
        assert len(early) >= 3
        yield engine, b, r, y, [int(k) for k in early], (r.series.t <= 0.05 + 1e-12).to_numpy()


BIAXIAL_ENGINES = pytest.mark.parametrize("biaxial", sorted(EXTERNAL), indirect=True)


@BIAXIAL_ENGINES
def test_biaxial_compression_follows_the_reference_step_for_step_early(biaxial):
    for engine, b, r, y, early, e in _early(biaxial):
        atol = ATOL_BIAXIAL_EARLY[engine]
        for k in early:
            pr, _ = r.snapshot(k)
            py, _ = y.snapshot(k)
            assert np.max(np.hypot(pr.x - py.x, pr.y - py.y)) <= atol, (b, k)
        for w in ("left", "right"):
            assert np.max(np.abs(r.series[f"wall_{w}_x"][e] - y.series[f"wall_{w}_x"][e])) <= atol, (b, w)


def _branches_in_conventions(ref, conventions, out):
    """The branches of the reference run ``ref`` rerun from its initial_state.json in ``conventions``."""
    from reference_dem.case import branch_case, read_state
    c = load_case(BIAXIAL)
    state_path = (ref / "initial_state.json").resolve()
    for b in c.branches:
        bc = branch_case(c, b, read_state(state_path), state_path=state_path)
        run_case(bc, out / b.name, case_text=dump_toml(bc.raw), history="reset", conventions=conventions)
    return out


@BIAXIAL_ENGINES
def test_biaxial_contact_forces_follow_the_reference_early(biaxial, tmp_path):
    conv = _branches_in_conventions(biaxial[2], EARLY_FORCE_CONVENTIONS[biaxial[0]], tmp_path)
    for engine, b, r, y, early, e in _early(biaxial):
        r = load_run(conv / b)            # the reference started as the engine starts (history reset)
        atol = ATOL_BIAXIAL_EARLY_FORCE[engine]
        for k in early:
            _, cr = r.snapshot(k)
            _, cy = y.snapshot(k)
            m = merged_contacts(cr, cy, on=("i", "j"))
            assert np.max(np.abs(m.fn_r - m.fn_e)) <= atol, (b, k)
            assert np.max(np.abs(m.ft_r - m.ft_e)) <= atol, (b, k)
        for w in ("left", "right"):
            assert np.max(np.abs(r.series[f"wall_{w}_fx"][e] - y.series[f"wall_{w}_fx"][e])) <= 10 * atol, (b, w)


@BIAXIAL_ENGINES
def test_biaxial_run_yields_figures_summary_and_the_reference_peak(biaxial):
    engine, out, ref = biaxial
    s = json.loads((out / "summary.json").read_text())
    sr = json.loads((ref / "summary.json").read_text())
    for b in ("phi30", "phi15"):
        assert s[b]["peak_stress_ratio"] > 1.0
        assert s[b]["peak_stress_ratio"] == pytest.approx(sr[b]["peak_stress_ratio"], rel=RTOL_BIAXIAL_PEAK)
        run = load_run(out / b)
        assert run.meta["engine"]["name"] == engine and run.meta["status"] == "complete"
    assert s["phi30"]["peak_stress_ratio"] > s["phi15"]["peak_stress_ratio"]
    assert json.loads((out / "prepare" / "meta.json").read_text())["engine"]["name"] == "reference"
    for name in ("fig3_stress_strain.png", "fig4_force_chains_phi30.png", "fig5_contact_directions_phi15.png"):
        assert (out / name).stat().st_size > 10000


@BIAXIAL_ENGINES
def test_biaxial_branches_end_on_their_strain_criterion(biaxial):
    engine, out, ref = biaxial
    for b in ("phi30", "phi15"):
        rs, ys = load_run(ref / b).meta["stages"], load_run(out / b).meta.get("stages")
        assert ys is not None, "the engine's meta records no stages"
        assert [s["name"] for s in ys] == [s["name"] for s in rs] == ["compression"]
        assert ys[0]["reason"].startswith("criteria met: axial_strain_above") and ys[0]["reason"] == rs[0]["reason"]


# protocol=engine: the preparation stages run on the engine too. None: it runs them; otherwise the word
# of its refusal (LIGGGHTS cannot hold the consolidation servo's target_scale).
PROTOCOL_ENGINE = {"yade": None, "liggghts": "target_scale"}
WHOLE_PROTOCOL = [str(BIAXIAL), "--engine-opt", "protocol=engine", "--quiet",
                  "--set", "branches.phi30.stages.compression.duration=0.05",
                  "--set", "branches.phi15.stages.compression.duration=0.05"]


@pytest.mark.parametrize("engine", [e for e, word in PROTOCOL_ENGINE.items() if word is None])
def test_whole_protocol_inside_the_engine(tmp_path, engine):
    """--engine-opt protocol=engine: deposition, platen and consolidation run in the engine too, and the
    branches start from the engine's own saved state."""
    require(EXTERNAL[engine].executable)
    out = tmp_path / "full"
    assert main(["run", *WHOLE_PROTOCOL, "--engine", engine, "--out", str(out)]) == 0
    prep = load_run(out / "prepare")
    assert prep.meta["engine"]["name"] == engine
    assert list(prep.snapshots.label[-3:]) == ["end of deposition", "end of platen", "end of consolidation"]
    state = json.loads((out / "initial_state.json").read_text())
    assert state["engine"] == engine and len(state["particles"]["x"]) == 46
    last = prep.series.iloc[-1]
    assert abs(abs(last.wall_left_fx) - 20.0) < 0.2            # consolidated to 20 N within 1 % (C5)
    for b in ("phi30", "phi15"):
        p0, _ = load_run(out / b).snapshot(0)
        assert np.array_equal(p0.x.to_numpy(), np.asarray(state["particles"]["x"]))


REFUSED_PROTOCOL = [e for e, word in PROTOCOL_ENGINE.items() if word is not None]


@pytest.mark.parametrize("engine", REFUSED_PROTOCOL)
def test_whole_protocol_the_engine_cannot_hold_is_refused_before_writing(tmp_path, engine):
    c = load_case(BIAXIAL)
    out = tmp_path / "full"
    with pytest.raises(UnsupportedEffectError, match=PROTOCOL_ENGINE[engine]):
        get_adapter(engine).run(c, out, protocol="engine")
    assert not out.exists()


@pytest.mark.parametrize("engine", REFUSED_PROTOCOL)
def test_cli_refuses_a_whole_protocol_the_engine_cannot_hold_with_status_2(tmp_path, capsys, engine):
    out = tmp_path / "full"
    assert main(["run", *WHOLE_PROTOCOL, "--engine", engine, "--out", str(out)]) == 2
    assert not out.exists() and PROTOCOL_ENGINE[engine] in capsys.readouterr().err


# ----------------------------------------------------------------------------- engine variants
# Precision executables and MPI: head-on collision at the round-off tolerance (measured 1.1e-14 relative
# for the three YADE precisions, 0 for LIGGGHTS under mpirun -np 2).
VARIANTS = [("yade", "precision", "longdouble", "yade-longdouble"), ("yade", "precision", "float128", "yade-float128"),
            ("yade", "precision", "mpfr150", "yade-mpfr150"), ("liggghts", "np", "2", "mpirun")]


@pytest.mark.parametrize("engine, option, value, executable", VARIANTS, ids=[f"{e}-{o}={v}" for e, o, v, _ in VARIANTS])
def test_engine_variants_agree_with_the_reference(runs, tmp_path, engine, option, value, executable):
    require(EXTERNAL[engine].executable)
    require(executable)
    r = load_run(runs("run_case", "head_on"))
    y = run_engine(engine, case(head_on()), tmp_path / "variant", **{option: value})
    assert len(r.particles) == len(y.particles) and len(r.series) == len(y.series)
    assert_close(r.particles, y.particles, ("x", "y", "vx", "vy", "omega"), RTOL_HEAD_ON, f"{option}={value}")
    command = y.meta["engine_run"]["command"]
    assert Path(command[0]).name == executable
