"""Bad input, as a user gives it (issue 19, item 5): every case below is written to a file, run through the
command line (``crossdem.cli.main``) and must exit 2 with a message naming the key, the value and what was
expected, with nothing written: no run directory, no file anywhere under the working directory.

``BAD`` holds the bad inputs (a case text and the command-line arguments); ``test_count`` states how many.
The second half pins what the checks rest on: the placement check on a cell grid finds exactly the
pairs a brute-force check finds, the generator's stream is unchanged by its compiled loop, every shipped
case still loads (or is refused as the hard case says it must be) and is within the estimate's limits.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from crossdem.cli import main
from reference_dem.case import case_from_dict, load_case
from reference_dem.errors import CaseError
from reference_dem.estimate import check_estimate, estimate
from reference_dem.packing import check_placement, generate_assembly

ROOT = Path(__file__).resolve().parents[1]
IMPACT = (ROOT / "cases" / "two_disc_impact.toml").read_text()
FLOOR = (ROOT / "cases" / "disc_on_floor.toml").read_text()
BIAXIAL = (ROOT / "cases" / "biaxial46.toml").read_text()


def _sub(text: str, old: str, new: str) -> str:
    assert text.count(old) >= 1, old
    return text.replace(old, new, 1)


def _name(name: str) -> str:
    return _sub(IMPACT, 'name = "two_disc_impact"', f"name = {name}")


# id -> (case text (str, or bytes as written), extra arguments of `crossdem run`, words the message must hold)
BAD = {
    # the file itself
    "not_utf8": (_sub(IMPACT, "Head-on", "Head\udcff-on"), [], ["case file", "UTF-8", "0xff", "line 7"]),
    # the disc list (read at once when every item is plain numbers; otherwise item by item, naming the item)
    "list_radius_text": (_sub(IMPACT, "{ x = 0.010075, y = 0.0, r = 0.010,", '{ x = 0.010075, y = 0.0, r = "big",'),
                         [], ["particles.list[1].r", "'big'"]),
    "list_x_inf": (_sub(IMPACT, "x = -0.010075", "x = inf"), [], ["particles.list[0].x", "inf"]),
    "list_radius_zero": (_sub(IMPACT, "r = 0.010,", "r = 0,"), [], ["particles.list[0].r", "0"]),
    "list_key_rr": (_sub(IMPACT, "r = 0.010,", "rr = 0.010,"), [], ["particles.list[0].rr", "did you mean 'r'"]),
    # derived scales: mass, inertia, kinetic energy, critical step
    "radius_1e-200": (_sub(IMPACT, "r = 0.010,", "r = 1e-200,"), [], ["particles.list[0].r", "1e-200", "mass"]),
    "radius_1e200": (_sub(_sub(_sub(IMPACT, "r = 0.010,", "r = 1e200,"), "x = -0.010075", "x = -3e200"),
                          "x = 0.010075", "x = 3e200"), [], ["particles.list[0].r", "1e+200", "inf"]),
    "density_1e-320": (_sub(IMPACT, "density = 2650.0", "density = 1e-320"), [], ["particles.list[0].r", "mass"]),
    "velocity_1e307": (_sub(IMPACT, "vx = 0.5", "vx = 1e307"), [], ["particles.list[0]", "1e+307", "kinetic"]),
    "kn_1e308": (_sub(IMPACT, "kn = 1.0e4", "kn = 1.0e308"), [], ["time.dt", "critical step"]),
    # case names: a directory name under runs/
    "name_escapes": (_name('"../../escaped"'), [], ["case.name", "../../escaped", "letters, digits"]),
    "name_absolute": (_name('"/tmp/crossdem_absolute"'), [], ["case.name", "/tmp/crossdem_absolute"]),
    "name_empty": (_name('""'), [], ["case.name", "''", "letters, digits"]),
    "name_dotdot": (_name('".."'), [], ["case.name", "'..'"]),
    "name_space": (_name('"my case"'), [], ["case.name", "'my case'"]),
    "name_slash": (_name('"a/b"'), [], ["case.name", "'a/b'"]),
    "name_backslash": (_name('"a\\\\b"'), [], ["case.name", "a\\\\b"]),
    "name_newline": (_name('"a\\nb"'), [], ["case.name", "a\\nb"]),
    "name_hidden": (_name('".hidden"'), [], ["case.name", "'.hidden'"]),
    "name_not_string": (_name("3"), [], ["case.name", "3", "a string"]),
    "name_too_long": (_name('"' + "x" * 201 + '"'), [], ["case.name", "at most 200"]),
    # wall, stage and branch names: engines' inputs, file names, --set keys
    "wall_space": (_sub(FLOOR, 'name = "bottom"', 'name = "the floor"'), [], ["walls[0].name", "'the floor'",
                                                                             "[A-Za-z_][A-Za-z0-9_]"]),
    "wall_slash": (_sub(FLOOR, 'name = "bottom"', 'name = "floor/1"'), [], ["walls[0].name", "'floor/1'"]),
    "wall_dot": (_sub(FLOOR, 'name = "bottom"', 'name = "floor.1"'), [], ["walls[0].name", "'floor.1'"]),
    "wall_quote": (_sub(FLOOR, 'name = "bottom"', "name = \"floor'\""), [], ["walls[0].name", "floor'"]),
    "wall_empty": (_sub(FLOOR, 'name = "bottom"', 'name = ""'), [], ["walls[0].name", "''"]),
    "wall_dollar": (_sub(BIAXIAL, 'name = "top"', 'name = "$top"'), [], ["walls[3].name", "'$top'"]),
    "stage_space": (_sub(FLOOR, 'name = "settle"', 'name = "settle down"'), [], ["stages[0].name", "settle down"]),
    "stage_slash": (_sub(FLOOR, 'name = "settle"', 'name = "../settle"'), [], ["stages[0].name", "../settle"]),
    "stage_twice": (_sub(BIAXIAL, 'name = "platen"', 'name = "deposition"'), [], ["stages[1].name",
                                                                                 "not used before"]),
    "branch_slash": (_sub(BIAXIAL, 'name = "phi30"', 'name = "phi/30"'), [], ["branches[0].name", "phi/30"]),
    "packing_too_dense": (_sub(BIAXIAL, "counts = [16, 15, 15]", "counts = [160, 150, 150]"), [],
                          ["particles.generate.region", "no free place"]),
    # unknown keys, reported by their own name with the closest valid one
    "key_sead": (_sub(BIAXIAL, "seed = 1 ", "sead = 1 "), [], ["particles.generate.sead", "did you mean 'seed'"]),
    "key_tickness": (_sub(IMPACT, "thickness = 0.01", "tickness = 0.01"), [], ["geometry.tickness",
                                                                             "did you mean 'thickness'"]),
    "key_k_n": (_sub(IMPACT, "kn = 1.0e4", "k_n = 1.0e4"), [], ["effects.normal_spring.k_n", "'kn'"]),
    "key_durration": (_sub(IMPACT, "duration = 0.05", "durration = 0.05"), [], ["stages[0].durration",
                                                                              "'duration'"]),
    "key_serie_every": (_sub(IMPACT, "series_every = 10", "serie_every = 10"), [], ["output.serie_every",
                                                                                  "'series_every'"]),
    "table_tiem": (_sub(IMPACT, "[time]", "[tiem]"), [], ["tiem", "did you mean 'time'"]),
    "effect_dashpot": (_sub(IMPACT, "[effects.dashpots]", "[effects.dashpot]"), [], ["effects.dashpot",
                                                                                   "'dashpots'"]),
    # engine options: unknown, misspelt, bad values, given twice
    "opt_unknown_reference": (IMPACT, ["--engine-opt", "histroy=reset"], ["--engine-opt histroy",
                                                                         "reference engine option"]),
    "opt_misspelt_yade": (IMPACT, ["--engine", "yade", "--engine-opt", "precison=float128"],
                          ["--engine-opt precison", "did you mean 'precision'", "timeout_s"]),
    "opt_misspelt_liggghts": (IMPACT, ["--engine", "liggghts", "--engine-opt", "nps=2"],
                              ["--engine-opt nps", "did you mean 'np'"]),
    "opt_protocol_value": (IMPACT, ["--engine", "yade", "--engine-opt", "protocol=engin"],
                           ["--engine-opt protocol", "'engin'", "did you mean 'engine'"]),
    "opt_timeout_negative": (IMPACT, ["--engine", "yade", "--engine-opt", "timeout_s=-5"],
                             ["--engine-opt timeout_s", "positive number of seconds"]),
    "opt_timeout_text": (IMPACT, ["--engine", "yade", "--engine-opt", "timeout_s=soon"],
                         ["--engine-opt timeout_s", "soon"]),
    "opt_twice": (IMPACT, ["--engine", "liggghts", "--engine-opt", "np=2", "--engine-opt", "np=3"],
                  ["--engine-opt np", "given twice"]),
    "opt_no_value": (IMPACT, ["--engine-opt", "np"], ["--engine-opt", "KEY=VALUE"]),
    "engine_misspelt": (IMPACT, ["--engine", "liggghst"], ["--engine", "did you mean 'liggghts'"]),
    # the up-front estimate: a run beyond its limits is refused, naming the estimate and --force
    "duration_1e12": (_sub(IMPACT, "duration = 0.05 ", "duration = 1e12 "), [], ["estimate", "1e+16 steps",
                                                                               "--force", "CROSSDEM_MAX_HOURS"]),
    "dt_5e-324": (_sub(_sub(IMPACT, "dt = 1.0e-4 ", "dt = 5e-324 "), "series_every = 10", "series_every = 1"), [],
                  ["estimate", "unbounded", "--force"]),
    "snapshots_every_step": (_sub(_sub(BIAXIAL, "series_every = 100 ", "series_every = 1 "), "dt = 1.0e-4 ",
                                  "dt = 1.0e-7 "), [], ["estimate", "output", "CROSSDEM_MAX_OUTPUT_GB", "--force"]),
}


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize("which", sorted(BAD))
def test_bad_input_exit_2_nothing_written(which, tmp_path, monkeypatch, capsys):
    text, args, words = BAD[which]
    work = tmp_path / "a" / "b"            # ../../escaped would land in tmp_path
    work.mkdir(parents=True)
    path = tmp_path / "case.toml"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    monkeypatch.chdir(work)
    before = _files(tmp_path)
    code = main(["run", str(path), *args, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("crossdem: error: ") and err.count("\n") == 1, err     # one line, no traceback
    for w in words:
        assert w in err, (w, err)
    assert _files(tmp_path) == before, "something was written"
    assert not Path("/tmp/crossdem_absolute").exists()


def test_count():
    """The number of bad inputs tried (the note of issue 19 gives it: bad inputs tried / clear errors)."""
    assert len(BAD) == 51


@pytest.mark.parametrize("which", [k for k in sorted(BAD) if not BAD[k][1]])
def test_check_refuses_it_too(which, tmp_path, capsys):
    """`crossdem check` refuses the same case files (exit 2, the same key)."""
    text, _, words = BAD[which]
    path = tmp_path / "case.toml"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert words[0] in err, err


# ----------------------------------------------------------------------------- the estimate
def test_check_prints_the_estimate(tmp_path, capsys):
    path = tmp_path / "impact.toml"
    path.write_text(IMPACT)
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "estimate (reference" in out and "2 discs x 500 steps" in out and "52 series rows" in out


def test_estimate_counts():
    case = load_case(ROOT / "cases" / "two_disc_impact.toml")
    est = estimate(case)
    # 0.05 s / 1e-4 s = 500 steps; series rows at step 0, every 10 steps and the stage's end; snapshots at step 0,
    # every 100 steps and the end
    assert (est.discs, est.steps, est.series_rows, est.snapshots, est.runs) == (2, 500, 52, 7, 1)
    assert est.seconds == pytest.approx(500 * 1.38e-6)
    big = load_case(ROOT / "cases" / "biaxial46.toml")
    e = estimate(big)
    assert e.runs == 3 and e.steps == 50000 + 50000 + 100000 + 2 * 50000


def test_force_and_the_environment_raise_the_limit(monkeypatch):
    from crossdem.api import engine_ready
    case = case_from_dict(tomllib.loads(_sub(IMPACT, "duration = 0.05 ", "duration = 1e6 ")))
    with pytest.raises(CaseError, match="--force"):
        engine_ready(case)
    assert engine_ready(case, force=True) is not None
    monkeypatch.setenv("CROSSDEM_MAX_HOURS", "1e9")
    monkeypatch.setenv("CROSSDEM_MAX_OUTPUT_GB", "1e9")
    assert check_estimate(case).steps == 1e10
    monkeypatch.setenv("CROSSDEM_MAX_HOURS", "lots")
    with pytest.raises(CaseError, match="CROSSDEM_MAX_HOURS"):
        check_estimate(case)


def _shipped():
    return sorted((ROOT / "cases").glob("*.toml")) + sorted((ROOT / "cases" / "hard").glob("*.toml"))


@pytest.mark.parametrize("path", _shipped(), ids=lambda p: p.name)
def test_every_shipped_case_loads_within_the_limits(path):
    if path.name.startswith(("08a", "08b")):        # refused by design: overlaps beyond the tolerance
        with pytest.raises(CaseError, match="overlap"):
            load_case(path)
        return
    case = load_case(path)
    for engine in ("reference", "yade", "liggghts"):
        check_estimate(case, engine)


# ----------------------------------------------------------------------------- placement
def _brute(x, y, r, tol):
    best = None
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            ov = r[i] + r[j] - math.hypot(x[j] - x[i], y[j] - y[i])
            if ov > tol * min(r[i], r[j]):
                return i, j
    return best


@pytest.mark.parametrize("seed", range(12))
def test_grid_check_finds_what_brute_force_finds(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 200))
    w, h = rng.uniform(0.05, 1.0), rng.uniform(0.05, 3.0)      # tall and wide regions
    x, y = rng.uniform(0, w, n), rng.uniform(0, h, n)
    r = rng.uniform(0.001, 0.01 + 0.03 * rng.random(), n)
    tol = float(rng.choice([0.0, 0.1, 0.49]))
    want = _brute(x, y, r, tol)
    if want is None:
        check_placement(x, y, r, [], tol)
    else:
        with pytest.raises(CaseError) as info:
            check_placement(x, y, r, [], tol)
        assert info.value.key == f"particles[{want[0]}]" and info.value.value["with"] == want[1]


def test_a_far_pair_is_found_and_a_huge_span_refused():
    x = np.array([0.0, 5.0, 10.0, 5.0 + 0.0015])
    y = np.array([0.0, 3.0, 0.0, 3.0])
    r = np.full(4, 0.001)
    with pytest.raises(CaseError) as info:
        check_placement(x, y, r, [], 0.0)
    assert info.value.key == "particles[1]" and info.value.value["with"] == 3
    with pytest.raises(CaseError, match="double precision"):
        check_placement(np.array([0.0, 1e10]), np.zeros(2), np.full(2, 0.001), [], 0.0)


def test_generator_stream_unchanged():
    """The compiled placement loop draws numpy's stream: biaxial46's packing is the one of the Python loop
    (sha256 of x, y, r before the change)."""
    g = load_case(ROOT / "cases" / "biaxial46.toml").particles.generator
    x, y, r = generate_assembly(list(g["radii"]), list(g["counts"]), g["seed"], g["region"], g["gap"])
    digest = hashlib.sha256(x.tobytes() + y.tobytes() + r.tobytes()).hexdigest()[:16]
    assert digest == "0e4729375217841e"


def test_check_force_and_run_help(tmp_path, capsys):
    """`crossdem check` says that run would refuse a case beyond the limits (exit 2), and exits 0 with --force;
    `crossdem run --help` documents both meanings of --force."""
    path = tmp_path / "long.toml"
    path.write_text(_sub(IMPACT, "duration = 0.05 ", "duration = 1e12 "))
    assert main(["check", str(path)]) == 2
    assert "crossdem run would refuse it" in capsys.readouterr().err
    assert main(["check", str(path), "--force"]) == 0
    assert "estimate (reference" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "critical step" in text and "estimate of output or time" in text and "CROSSDEM_MAX_HOURS" in text


def test_placement_shows_progress_on_a_terminal(monkeypatch):
    """Many discs: a progress line on stderr while they are placed (a terminal only), the packing unchanged."""
    import io
    from reference_dem import packing

    class Terminal(io.StringIO):
        def isatty(self):
            return True
    g = load_case(ROOT / "cases" / "biaxial46.toml").particles.generator
    args = (list(g["radii"]), list(g["counts"]), g["seed"], g["region"], g["gap"])
    quiet = generate_assembly(*args)
    term = Terminal()
    monkeypatch.setattr(packing.sys, "stderr", term)
    monkeypatch.setattr(packing, "PROGRESS_FROM", 10)
    monkeypatch.setattr(packing, "PROGRESS_CHUNK", 20)
    shown = generate_assembly(*args)
    assert "placing discs: 20 / 46" in term.getvalue() and "placing discs: 46 / 46" in term.getvalue()
    for a, b in zip(quiet, shown):
        assert np.array_equal(a, b)
