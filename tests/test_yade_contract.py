"""YADE and the completion contract (issues 19.1, 19.2, 20.4): the strict reader of the generated script's
native output, the script's energy account against the reference's, the blow-up of hard case 11 named
through it, and frictional walls (no longer refused).

Few, tiny YADE runs (module fixtures, a few seconds each); the reader tests corrupt copies of one run's
engine/ directory and call the adapter's read step on them."""
import json
import math
import random
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from adapters.yade import FULL_ENERGY_UP_TO, YadeAdapter, energy_mode, script
from adapters.yade_reader import DONE
from reference_dem.case import case_from_dict, load_case
from reference_dem.engine import run_case
from reference_dem.errors import CaseError, EngineFailedError, ResultError
from reference_dem.results import ENERGY_COLUMNS, load_run
from tests.helpers import require

ROOT = Path(__file__).parent.parent
IMPACT, FLOOR = ROOT / "cases" / "two_disc_impact.toml", ROOT / "cases" / "disc_on_floor.toml"
HARD11 = ROOT / "cases" / "hard" / "11_nan_detection.toml"
RAW = ("yade_series.csv", "yade_snapshots.csv", "yade_bodies.csv", "yade_contacts.csv", "yade_stages.csv", DONE)

# The script's energy terms against the reference's, row by row, relative to the largest term of the run.
# Measured: two_disc_impact 0 (bit for bit), disc_on_floor 1.5e-16 (d_dashpot, e_balance_error).
RTOL_ENERGY = 1e-12
# Oblique impact on a frictional wall with beta = 0: every contact step slides (tan(theta) = 5 > mu Kn/Kt),
# so the tangential impulse is mu times the normal one and v_t'/v_t = 1 - mu (1 + e) cot(theta) exactly
# up to round-off (measured 3.3e-16; the wall lever R - overlap only changes the spin).
RTOL_GROSS_SLIDING = 1e-9
# Its energy account closes to the second-order error of the undamped spring (measured -9.4e-8 J of
# 4.7e-3 J dissipated in slip, 2e-5).
RTOL_OBLIQUE_BALANCE = 1e-4


def _yade():
    require("yade")
    return YadeAdapter()


def _run(case, out, **opts):
    _yade().run(case, out, **opts)
    return load_run(out)


def _ref(case, out):
    run_case(case, out)
    return load_run(out)


@pytest.fixture(scope="module")
def impact(tmp_path_factory):
    d = tmp_path_factory.mktemp("impact")
    c = load_case(IMPACT)
    return c, _run(c, d / "yade"), _ref(c, d / "ref")


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    d = tmp_path_factory.mktemp("floor")
    c = load_case(FLOOR)
    return c, _run(c, d / "yade"), _ref(c, d / "ref")


# ----------------------------------------------------------------------------- 19.2 the energy account
@pytest.mark.parametrize("which", ["impact", "floor"])
def test_energy_terms_match_the_reference(request, which):
    c, y, r = request.getfixturevalue(which)
    assert len(y.series) == len(r.series) and (y.series.step == r.series.step).all()
    scale = max(float(np.abs(r.series[col]).max()) for col in ENERGY_COLUMNS)
    for col in ENERGY_COLUMNS:
        diff = float(np.abs(y.series[col] - r.series[col]).max())
        assert diff <= RTOL_ENERGY * scale, (which, col, diff, scale)
    e = y.meta["energy"]
    assert set(e["terms"]) == set(ENERGY_COLUMNS) and "YADE script" in e["source"]
    assert e["balance_error_J"] == pytest.approx(r.meta["energy"]["balance_error_J"], rel=1e-9, abs=1e-18)
    assert math.isfinite(e["balance_error_rel"])
    assert (y.series[["d_dashpot", "d_slip", "d_break"]] >= 0).all().all()


def test_light_account_gives_nan_dissipation_never_zero(tmp_path, impact):
    c, full, _ = impact
    y = _run(c, tmp_path / "light", energy="light")
    for col in ("d_dashpot", "d_slip", "d_break", "e_balance_error"):
        assert y.series[col].isna().all(), col
    for col in ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls"):
        assert (y.series[col] == full.series[col]).all(), col
    e = y.meta["energy"]
    assert "d_dashpot" not in e["terms"] and "e_balance_error" not in e["terms"] and "light" in e["source"]
    assert math.isnan(e["balance_error_J"])


def test_energy_option_is_checked_and_auto_goes_light_on_large_runs():
    c = load_case(IMPACT)
    assert energy_mode(c) == "full" and energy_mode(c, "light") == "light"
    with pytest.raises(CaseError, match="energy"):
        energy_mode(c, "ful")
    with pytest.raises(CaseError, match="did you mean 'full'"):       # asked before the run writes anything
        YadeAdapter().profile(energy="ful")
    assert "ENERGY = 'full'" in script(c) and "ENERGY = 'light'" in script(c, "light")
    big = load_case(ROOT / "cases" / "biaxial200.toml")
    assert energy_mode(big) == "light" and FULL_ENERGY_UP_TO > 500 * 2


def _hard11(duration):
    d = json.loads(json.dumps(dict(load_case(HARD11).raw), default=list))
    d["stages"][0]["duration"] = duration
    return case_from_dict(d)


def test_hard_case_11_lengthened_is_caught_by_the_energy_account(tmp_path):
    """The issue: YADE on hard case 11 with the stage lengthened to 1 s ended 'complete' with discs 50 m
    outside the box. The script's account shows the energy it creates; the completion contract fails it."""
    c = _hard11(1.0)
    out = tmp_path / "h11"
    with pytest.raises(EngineFailedError) as err:
        _yade().run(c, out)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "failed" and ("energy" in meta["error"] or "reach" in meta["error"]), meta["error"]
    assert "energy" in str(err.value) or "reach" in str(err.value)
    ser = pd.read_csv(out / "engine" / "yade_series.csv")
    total = ser.e_kin_trans + ser.e_kin_rot + ser.e_spring_n + ser.e_spring_t
    created = total - total.iloc[0] - ser.w_gravity - ser.w_walls
    assert created.max() > 1e4 * total.iloc[0]            # measured 37.4 J from E0 = 1.5e-3 J
    assert ser.d_dashpot.iloc[-1] < 0                        # the dashpots "dissipated" -8.2 J: unstable


# ----------------------------------------------------------------------------- 19.1 the strict reader
def _reread(run_dir: Path, tmp: Path, edit=None):
    """Copy a YADE run's engine/ directory, apply ``edit(engine_dir)``, read it again (the adapter's read
    step) into a fresh directory; returns the meta or raises."""
    out = tmp / "again"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    shutil.copytree(run_dir / "engine", out / "engine")
    shutil.copyfile(run_dir / "case.toml", out / "case.toml")
    meta = json.loads((run_dir / "meta.json").read_text())
    meta.pop("files", None)
    if edit is not None:
        edit(out / "engine")
    return YadeAdapter().read_output(load_case(IMPACT), out / "engine", out, meta)


def _lines(path):
    return path.read_text().splitlines(keepends=True)


def _drop_series_after(it, fix_marker):
    def edit(e):
        rows = _lines(e / "yade_series.csv")
        keep = [rows[0]] + [r for r in rows[1:] if int(r.split(",")[0]) <= it]
        (e / "yade_series.csv").write_text("".join(keep))
        if fix_marker:
            done = json.loads((e / DONE).read_text())
            done["series_rows"] = len(keep) - 1
            (e / DONE).write_text(json.dumps(done) + "\n")
    return edit


def _cut_last_row(name):
    def edit(e):
        raw = (e / name).read_bytes()
        (e / name).write_bytes(raw[:-9])
    return edit


def _marker(text):
    return lambda e: (e / DONE).write_text(text)


def _marker_key(key, value):
    def edit(e):
        done = json.loads((e / DONE).read_text())
        done[key] = value
        (e / DONE).write_text(json.dumps(done) + "\n")
    return edit


def _drop_body_row(e):
    rows = _lines(e / "yade_bodies.csv")
    victim = next(k for k, r in enumerate(rows) if r.startswith("3,"))        # the first body of snapshot 3
    (e / "yade_bodies.csv").write_text("".join(rows[:victim] + rows[victim + 1:]))


def _replace_field(name, row, col, value):
    def edit(e):
        rows = _lines(e / name)
        fields = rows[row].rstrip("\n").split(",")
        fields[col] = value
        rows[row] = ",".join(fields) + "\n"
        (e / name).write_text("".join(rows))
    return edit


def _unlink(name):
    return lambda e: (e / name).unlink()


FAULTS = {
    # (edit, the file the message names, words it contains)
    "series stops at half the stage": (_drop_series_after(250, False), "yade_series.csv", "rows, the done marker"),
    "series stops at half the stage, marker agrees": (_drop_series_after(250, True), "yade_series.csv",
                                                       "stops at iter 250 of 500"),
    "series row cut mid-line": (_cut_last_row("yade_series.csv"), "yade_series.csv", "cut mid-line"),
    "bodies row cut mid-line": (_cut_last_row("yade_bodies.csv"), "yade_bodies.csv", "cut mid-line"),
    "empty done marker": (_marker(""), DONE, "empty done marker"),
    "old done marker": (_marker("501\n"), DONE, "not the script's JSON"),
    "done marker cut": (lambda e: (e / DONE).write_bytes((e / DONE).read_bytes()[:-1]), DONE, "cut"),
    "done marker: wrong iteration": (_marker_key("iter", 400), "yade_stages.csv", "done marker says 400"),
    "done marker: wrong body count": (_marker_key("bodies", 3), DONE, "the case has 2"),
    "done marker: unfinished": (_marker_key("finished", False), DONE, "without finishing"),
    "no done marker": (_unlink(DONE), DONE, "without finishing"),
    "missing body row": (_drop_body_row, "yade_bodies.csv", "snapshot 3 holds 1 body rows"),
    "non-numeric value": (_replace_field("yade_series.csv", 5, 6, "0.1x3"), "yade_series.csv", "not a number"),
    "non-numeric body value": (_replace_field("yade_bodies.csv", 4, 2, "abc"), "yade_bodies.csv", "not a number"),
    "NaN position": (_replace_field("yade_bodies.csv", 4, 2, "nan"), "yade_bodies.csv", "body 1"),
    "inf energy": (_replace_field("yade_series.csv", 9, 4, "inf"), "yade_series.csv", "e_kin_trans"),
    "stage log empty": (lambda e: (e / "yade_stages.csv").write_text("stage,iter,met\n"), "yade_stages.csv",
                        "0 stage ends"),
    "stage ended early": (_replace_field("yade_stages.csv", 1, 1, "250"), "yade_stages.csv", "250 of its 500"),
    "missing contacts file": (_unlink("yade_contacts.csv"), "yade_contacts.csv", "missing"),
    "wrong header": (_replace_field("yade_snapshots.csv", 0, 1, "step"), "yade_snapshots.csv", "header"),
    "extra field": (_replace_field("yade_snapshots.csv", 2, 0, "1,7"), "yade_snapshots.csv", "fields"),
    "row missing its last fields": (lambda e: (e / "yade_series.csv").write_text(
        "".join(r if k != 7 else r.rsplit(",", 3)[0] + "\n" for k, r in enumerate(_lines(e / "yade_series.csv")))),
        "yade_series.csv", "row 8 has"),
}


def test_the_uncorrupted_copy_reads_as_complete(impact, tmp_path):
    meta = _reread(impact[1].dir, tmp_path)
    assert meta["status"] == "complete" and load_run(tmp_path / "again").meta["status"] == "complete"


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_corrupt_output_fails_naming_the_file(impact, tmp_path, fault):
    edit, name, words = FAULTS[fault]
    with pytest.raises(ResultError) as err:
        _reread(impact[1].dir, tmp_path, edit)
    msg = str(err.value)
    assert name in msg and words in msg, msg
    assert "\n" not in msg
    meta = tmp_path / "again" / "meta.json"
    assert not meta.exists() or json.loads(meta.read_text())["status"] != "complete"


TRUNCATIONS_PER_FILE = 25


@pytest.mark.parametrize("name", RAW)
def test_no_random_truncation_reads_as_complete(impact, tmp_path, name):
    """Property: a raw file cut anywhere (seeded random positions, both ends included) never reads back
    as a complete run; the reader raises ResultError (no other exception) every time."""
    src = impact[1].dir / "engine" / name
    size = src.stat().st_size
    rng = random.Random(f"yade-{name}")
    cuts = sorted({0, size - 1, *(rng.randrange(size) for _ in range(TRUNCATIONS_PER_FILE))})
    for cut in cuts:
        def edit(e, cut=cut):
            (e / name).write_bytes((e / name).read_bytes()[:cut])
        with pytest.raises(ResultError):
            _reread(impact[1].dir, tmp_path, edit)
        meta = tmp_path / "again" / "meta.json"
        assert not meta.exists() or json.loads(meta.read_text())["status"] != "complete", (name, cut)


# ----------------------------------------------------------------------------- 20.4 frictional walls
V_N, TAN_THETA, WALL_PHI, BETA = 0.5, 5.0, 15.0, 5e-4


def oblique_wall(beta=0.0):
    """A disc hits a frictional floor at v_t / v_n = 5; the disc friction (10 deg) is below the wall's (15 deg),
    so YADE's default min(phi1, phi2) would give the wrong wall friction."""
    return {"case": {"name": "oblique_wall"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
            "particles": {"list": [{"x": 0.0, "y": 0.01005, "r": 0.01, "vx": V_N * TAN_THETA, "vy": -V_N}]},
            "walls": [{"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]}],
            "effects": {"normal_spring": {"kn": 1e4}, "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
                        "dashpots": {"beta": beta}, "coulomb": {"phi_deg": 10.0, "wall_phi_deg": WALL_PHI}},
            "time": {"dt": 1e-5}, "output": {"series_every": 10, "snapshot_every": 0},
            "stages": [{"name": "impact", "duration": 0.005}]}


def test_frictional_walls_are_no_longer_refused():
    c = case_from_dict(oblique_wall())
    assert YadeAdapter().refusals(c) == []
    YadeAdapter().check(c)
    s = script(c)
    assert "PHI_W = math.radians(15.0)" in s and "(dmat, wmat, PHI_W)" in s and "frictAngle=MatchMaker" in s
    d = oblique_wall()
    d["effects"]["coulomb"]["wall_cohesion"] = 0.1           # what ViscElPhys cannot do stays refused
    assert [k for k, _ in YadeAdapter().refusals(case_from_dict(d))] == ["coulomb.wall_cohesion"]


@pytest.fixture(scope="module")
def oblique_runs(tmp_path_factory):
    """beta -> YADE's run of the oblique wall impact."""
    d = tmp_path_factory.mktemp("oblique")
    return {beta: _run(case_from_dict(oblique_wall(beta)), d / f"yade_{beta:g}") for beta in (0.0, BETA)}


def test_oblique_impact_on_a_frictional_wall_rebounds_sanely(oblique_runs):
    y = oblique_runs[0.0]
    first, last = y.particles.iloc[0], y.particles.iloc[-1]
    e = -last.vy / first.vy
    mu = math.tan(math.radians(WALL_PHI))
    e_t = last.vx / first.vx                                  # tangential restitution of the centre
    assert 0.0 < e <= 1.0 + 1e-4                             # beta = 0: e = 1 up to the spring's O((w dt)^2)
    assert e_t == pytest.approx(1.0 - mu * (1.0 + e) / TAN_THETA, rel=RTOL_GROSS_SLIDING)
    u0, u1 = first.vx + first.omega * first.r, last.vx + last.omega * last.r
    assert -1.0 <= u1 / u0 <= 1.0                            # the contact point's tangential restitution
    assert last.omega < 0                                    # friction spins it backwards (clockwise)
    s = y.series
    ke0 = s.e_kin_trans.iloc[0] + s.e_kin_rot.iloc[0]
    ke1 = s.e_kin_trans.iloc[-1] + s.e_kin_rot.iloc[-1]
    assert ke1 < ke0 and s.d_slip.iloc[-1] > 0
    assert abs(s.e_balance_error.iloc[-1]) <= RTOL_OBLIQUE_BALANCE * s.d_slip.iloc[-1]


def test_frictional_wall_energy_terms_match_the_reference_in_yade_conventions(oblique_runs, tmp_path):
    """With the paper's dashpots the wall contact sticks at its onset and slides after: every energy term
    (dashpot, slip, spin) of the script's account equals the reference's run in YADE's conventions (wall
    lever R - overlap, ...; reference_dem.conventions). Measured: 1.3e-15 of the largest term."""
    c = case_from_dict(oblique_wall(BETA))
    run_case(c, tmp_path / "ref", conventions="yade")
    r, y = load_run(tmp_path / "ref"), oblique_runs[BETA]
    scale = max(float(np.abs(r.series[col]).max()) for col in ENERGY_COLUMNS)
    for col in ENERGY_COLUMNS:
        assert float(np.abs(y.series[col] - r.series[col]).max()) <= RTOL_ENERGY * scale, col
    assert y.series.d_slip.iloc[-1] > 0 and y.series.d_dashpot.iloc[-1] > 0
