"""The LIGGGHTS adapter's side of issue 19: a strict reader (truncated or garbled raw output is a ResultError
naming the file, never a complete run, never a traceback) and an energy account in every series row (the
reference's ENERGY_COLUMNS, matched against the reference; a blow-up creates energy that the columns show).

LIGGGHTS runs once per tiny case (module fixtures, about 1 s each); the corruptions act on copies of that
output, read back with the adapter's reader step (``read_liggghts``)."""
import importlib.util
import json
import math
import random
import shutil

import numpy as np
import pandas as pd
import pytest

from adapters import get_adapter
from adapters.liggghts import read_liggghts
from reference_dem.case import case_from_dict, dump_toml, load_case
from reference_dem.errors import EngineFailedError, ResultError
from reference_dem.results import ENERGY_COLUMNS, load_run
from tests.helpers import require

from pathlib import Path

CASES = Path(__file__).resolve().parents[1] / "cases"
RAW = ("lig_series.csv", "lig_stages.csv", "lig_snapshots.csv", "lig_done.txt", "lig_particles.dump",
       "lig_pairs.dump", "lig_epairs.dump")
RAW_WALLS = RAW + ("lig_wallc.dump", "lig_ewalls.dump")
# energy terms against the reference, relative to the largest term of the account (measured: e_kin, e_spring,
# w_gravity <= 3.5e-11; w_walls 3.5e-11 on the pressed pair (a platen that stops, a servo wall), 1e-15 on the
# elastic bounce off a floor moving at t = 0)
RTOL_ENERGY = 1e-9

# two discs pressed by a platen moving down onto the floor and a servo wall: work of moving walls, friction
PRESS = {
    "case": {"name": "press"}, "geometry": {"thickness": 0.01}, "material": {"density": 2650.0},
    "particles": {"list": [{"x": 0.0, "y": 0.0101, "r": 0.01, "vx": 0.01}, {"x": 0.0202, "y": 0.0101, "r": 0.01}]},
    "walls": [{"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
              {"name": "top", "point": [0.0, 0.0203], "normal": [0.0, -1.0], "motion": "velocity",
               "velocity": [0.0, -0.05]},
              {"name": "right", "point": [0.03025, 0.0], "normal": [-1.0, 0.0], "motion": "servo",
               "target_force": 0.3, "gain": 0.01, "v_max": 0.05}],
    "effects": {"gravity": {"g": 9.81}, "normal_spring": {"kn": 1e4},
                "tangential_spring": {"kt": 5e3, "lever": "contact_point"},
                "coulomb": {"phi_deg": 30.0, "wall_phi_deg": 20.0}},
    "time": {"dt": 2e-5}, "output": {"series_every": 50, "snapshot_every": 1000},
    "stages": [{"name": "press", "duration": 0.02}, {"name": "hold", "duration": 0.01,
                                                      "walls": {"top": {"motion": "fixed"}}}]}


def _run(case, out):
    require("liggghts")
    get_adapter("liggghts").run(case, out)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{name: (case, LIGGGHTS run dir)} of the two verification cases and the pressed pair."""
    base = tmp_path_factory.mktemp("lig")
    cases = {"impact": load_case(CASES / "two_disc_impact.toml"), "floor": load_case(CASES / "disc_on_floor.toml"),
             "press": case_from_dict(PRESS)}
    return {k: (c, _run(c, base / k)) for k, c in cases.items()}


def _reread(case, run_dir, tmp_path, corrupt=None):
    """Copy the run's engine/ output, corrupt it (``corrupt(engine_dir)``), read it back into a fresh run
    directory with the adapter's reader; returns the meta."""
    out = tmp_path / "reread"
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(run_dir / "engine", out / "engine")
    (out / "case.toml").write_text(dump_toml(case.raw))
    if corrupt is not None:
        corrupt(out / "engine")
    meta = load_run(run_dir).meta
    return read_liggghts(case, out / "engine", out, {k: v for k, v in meta.items()
                                                       if k not in ("status", "energy", "stages", "steps")})


def _lines(path):
    return path.read_text().splitlines(keepends=True)


# ----------------------------------------------------------------------------- strict reader
def test_untouched_output_reads_complete(runs, tmp_path):
    for case, d in runs.values():
        assert _reread(case, d, tmp_path)["status"] == "complete"


def _drop_last_rows(name, k):
    def f(d):
        (d / name).write_text("".join(_lines(d / name)[:-k]))
    return f


def _cut_mid_line(name):
    def f(d):
        text = (d / name).read_text()
        (d / name).write_text(text[:len(text) - 1 - len(text.splitlines()[-1]) // 2])
    return f


def _replace_field(name, line, field, value, sep=","):
    def f(d):
        lines = _lines(d / name)
        parts = lines[line].rstrip("\n").split(sep)
        parts[field] = value
        lines[line] = sep.join(parts) + "\n"
        (d / name).write_text("".join(lines))
    return f


def _write(name, text):
    def f(d):
        (d / name).write_text(text)
    return f


def _drop_atom_row(d):
    """Delete the second atom row of the second frame of the particle dump (its count still says 2)."""
    lines = _lines(d / "lig_particles.dump")
    heads = [i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS")]
    del lines[heads[1] + 2]
    (d / "lig_particles.dump").write_text("".join(lines))


CORRUPTIONS = {
    "series stops before the stage's end": ("impact", _drop_last_rows("lig_series.csv", 10), "lig_series.csv"),
    "series: last row cut mid-line": ("impact", _cut_mid_line("lig_series.csv"), "cut"),
    "series: one row short": ("floor", _drop_last_rows("lig_series.csv", 1), "lig_series.csv"),
    "series: non-numeric value": ("impact", _replace_field("lig_series.csv", 5, 2, "abc"), "not a number"),
    "series: NaN value": ("impact", _replace_field("lig_series.csv", 5, 2, "nan"), "non-finite"),
    "series: a field missing": ("floor", _replace_field("lig_series.csv", 3, 2, "1,2"), "fields"),
    "done marker empty (a full disk)": ("impact", _write("lig_done.txt", ""), "lig_done.txt: empty"),
    "done marker: bare step (an older deck)": ("impact", _write("lig_done.txt", "500\n"), "lig_done.txt"),
    "done marker: another step": ("impact", _write("lig_done.txt", "crossdem-done 400 0.04 2 0\n"), "step 400"),
    "done marker: atoms lost": ("impact", _write("lig_done.txt", "crossdem-done 500 0.05 1 0\n"), "1 atoms"),
    "done marker missing": ("floor", lambda d: (d / "lig_done.txt").unlink(), "lig_done.txt: missing"),
    "stage log: the stage end missing": ("impact", _drop_last_rows("lig_stages.csv", 1), "lig_stages.csv"),
    "stage log: ended early on the duration": ("impact", _replace_field("lig_stages.csv", 1, 1, "400"),
                                               "ended after 400 steps"),
    "particle dump: an atom row missing": ("impact", _drop_atom_row, "lig_particles.dump"),
    "particle dump: last frame cut": ("floor", _drop_last_rows("lig_particles.dump", 1), "lig_particles.dump"),
    "particle dump: non-numeric value": ("impact", _replace_field("lig_particles.dump", 9, 2, "1.0e-x", " "),
                                         "not a number"),
    "snapshot index: a row missing": ("floor", _drop_last_rows("lig_snapshots.csv", 1), "lig_snapshots.csv"),
    "wall contacts: last frame cut": ("floor", _drop_last_rows("lig_wallc.dump", 1), "lig_wallc.dump"),
    "energy dump: frames missing": ("impact", _drop_last_rows("lig_epairs.dump", 9), "lig_epairs.dump"),
    "series: a fractional step": ("impact", _replace_field("lig_series.csv", 3, 0, "20.5"), "not a whole number"),
    "snapshot index: a fractional code": ("floor", _replace_field("lig_snapshots.csv", 2, 2, "1.5"),
                                          "not a whole number"),
    "series: not text": ("floor", lambda d: (d / "lig_series.csv").write_bytes(b"step\n\xff\xfe\n"), "not text"),
}


@pytest.mark.parametrize("what", list(CORRUPTIONS))
def test_corrupted_output_is_a_result_error_naming_the_file(runs, tmp_path, what):
    name, corrupt, match = CORRUPTIONS[what]
    case, d = runs[name]
    with pytest.raises(ResultError, match=match) as e:
        _reread(case, d, tmp_path, corrupt)
    assert "engine/lig_" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "reread" / "meta.json").exists()       # nothing was written as a result


@pytest.mark.parametrize("name", ["impact", "floor"])
def test_random_truncations_never_read_complete(runs, tmp_path, name):
    """Property: any shorter copy of any raw output file the reader reads is a ResultError (seeded)."""
    case, d = runs[name]
    rng = random.Random(19)
    tried = 0
    for raw in (RAW_WALLS if case.walls else RAW):
        size = (d / "engine" / raw).stat().st_size
        for cut in sorted({rng.randrange(size) for _ in range(6)} | {0, size - 1}):
            def f(e, raw=raw, cut=cut):
                (e / raw).write_bytes((e / raw).read_bytes()[:cut])
            with pytest.raises(ResultError):
                _reread(case, d, tmp_path, f)
            tried += 1
    assert tried >= 7 * len(RAW)


@pytest.mark.parametrize("name", ["impact", "floor"])
def test_random_garbage_is_refused_or_changes_nothing(runs, tmp_path, name):
    """Property: a character inserted anywhere in a raw file (seeded) is a ResultError, or (in a name the
    reader does not read, e.g. a dump's column label) the run reads exactly as before; never a traceback."""
    case, d = runs[name]
    _reread(case, d, tmp_path)
    clean = {f: (tmp_path / "reread" / f).read_bytes() for f in ("series.csv", "particles.csv", "contacts.csv")}
    rng = random.Random(1919)
    refused = 0
    for raw in (RAW_WALLS if case.walls else RAW):
        data = (d / "engine" / raw).read_bytes()
        for _ in range(6):
            at, char = rng.randrange(len(data)), rng.choice([b"x", b",", b" ", b"\n"])
            def f(e, raw=raw, at=at, char=char):
                (e / raw).write_bytes(data[:at] + char + data[at:])
            try:
                meta = _reread(case, d, tmp_path, f)
            except ResultError:
                refused += 1
                continue
            assert meta["status"] == "complete"
            for fname, text in clean.items():
                assert (tmp_path / "reread" / fname).read_bytes() == text, (raw, at, char, fname)
    assert refused >= 4 * len(RAW)


# ----------------------------------------------------------------------------- energy account
def _reference(case, out):
    from reference_dem.engine import run_case
    run_case(case, out, None, False, None, dump_toml(case.raw))
    return load_run(out)


@pytest.mark.parametrize("name", ["impact", "floor", "press"])
def test_energy_terms_match_the_reference(runs, tmp_path, name):
    case, d = runs[name]
    lig, ref = load_run(d), _reference(case, tmp_path / "ref")
    assert list(lig.series.step) == list(ref.series.step)
    scale = lig.meta["energy"]["scale_J"]
    for col in ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls"):
        err = np.max(np.abs(lig.series[col] - ref.series[col]))
        assert err <= RTOL_ENERGY * scale, (col, err, scale)
    if name == "press":
        assert ref.series.w_walls.iloc[-1] > 0.5 * scale        # the walls did work, and it is matched
        assert ref.series.e_spring_t.max() > 0.0


def test_energy_columns_nan_only_where_liggghts_cannot_tell(runs):
    """Every ENERGY_COLUMN in every row; NaN exactly for the dissipation of effects in the case (and so the
    balance), 0 for those of effects not in it; meta['energy'] names the terms given and its source."""
    for name, (case, d) in runs.items():
        run = load_run(d)
        s, en = run.series, run.meta["energy"]
        assert set(ENERGY_COLUMNS) <= set(s.columns)
        for col in ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls"):
            assert np.isfinite(s[col]).all(), (name, col)
        nan_expected = {"d_dashpot": case.has("dashpots"), "d_slip": case.has("coulomb"),
                        "d_break": case.has("tangential_spring")}
        for col, expected in nan_expected.items():
            assert s[col].isna().all() if expected else (s[col] == 0.0).all(), (name, col)
        assert s.e_balance_error.isna().all() == any(nan_expected.values())
        assert set(en["terms"]) == {c for c in ENERGY_COLUMNS[:-1] if not s[c].isna().any()}
        assert "LIGGGHTS" in en["source"] and math.isnan(en["balance_error_J"]) == any(nan_expected.values())


def test_balance_closes_without_dissipation(tmp_path):
    """Frictionless, undamped discs on a floor that moves up from t = 0 (touching one disc then, so that the
    reference's start credit of the wall work counts): every term known, the balance error is given, small,
    and every term is the reference's."""
    raw = {**PRESS, "case": {"name": "elastic"},
           "effects": {"gravity": {"g": 9.81}, "normal_spring": {"kn": 1e4}},
           "particles": {"list": [{"x": 0.0, "y": 0.00999, "r": 0.01, "vx": 0.01}, {"x": 0.0202, "y": 0.0101, "r": 0.01}],
                         "overlap_tolerance": 0.01},
           "walls": [PRESS["walls"][0] | {"motion": "velocity", "velocity": [0.0, 0.02]}],
           "stages": [{"name": "bounce", "duration": 0.03}]}
    case = case_from_dict(raw)
    run = load_run(_run(case, tmp_path / "elastic"))
    ref = _reference(case, tmp_path / "ref")
    en = run.meta["energy"]
    assert abs(run.series.w_walls.iloc[-1]) > 1e-5 and np.isfinite(run.series.e_balance_error).all()
    # measured: 1.1674037456e-07 J, the reference's 1.1674037479e-07 J; 1.2e-3 of the scale (second order in dt)
    assert en["balance_error_J"] == pytest.approx(ref.meta["energy"]["balance_error_J"], rel=1e-6)
    assert en["balance_error_rel"] == pytest.approx(ref.meta["energy"]["balance_error_rel"], rel=1e-6)
    assert 0 < abs(en["balance_error_rel"]) < 0.01
    for col in ENERGY_COLUMNS:
        err = np.max(np.abs(run.series[col] - ref.series[col]))
        assert err <= RTOL_ENERGY * en["scale_J"], (col, err)


def test_a_blow_up_creates_energy_the_columns_show(tmp_path):
    """The damped two-disc impact at dt = 1e-3 s (above the critical 8.8e-4 s): LIGGGHTS ends with 5x the
    energy it started with. The columns show the creation (E - E0 - W >> 0), and the completion contract
    (reference_dem.completion, when present) refuses the run."""
    require("liggghts")
    case = load_case(CASES / "two_disc_impact.toml", ["time.dt=1e-3", "time.force=true"])
    out = tmp_path / "blow"
    try:
        get_adapter("liggghts").run(case, out)
        failed = None
    except EngineFailedError as e:               # the completion contract in RunWriter.finish caught it
        failed = str(e)
    s = pd.read_csv(out / "series.csv")          # written before the contract judged it
    e = s.e_kin_trans + s.e_kin_rot + s.e_spring_n + s.e_spring_t
    created = e - e.iloc[0] - s.w_gravity - s.w_walls
    assert created.max() > 2.0 * e.iloc[0]                     # measured: 8.4e-3 J created from 2.1e-3 J
    meta = json.loads((out / "meta.json").read_text())
    if failed is None:
        assert meta["energy"]["created_max_J"] == pytest.approx(created.max(), rel=1e-12)
    if importlib.util.find_spec("reference_dem.completion") is not None:     # H1's contract, once it is there
        from reference_dem.completion import verify
        assert failed is not None and "energy created" in failed and meta["status"] == "failed"
        assert verify(out, meta), "completion.verify accepts a run that created 4x its energy"
