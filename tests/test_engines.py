"""Capabilities are discoverable: ``crossdem engines`` lists every engine with what its declarations say,
``crossdem check CASE --engine E`` names every reason E refuses a case, and every unknown key or name is
reported as itself with the closest valid one (reference_dem.tables.unknown)."""
from __future__ import annotations

import copy
import json
import os
import stat
import time
import tomllib
from pathlib import Path

import pytest

import adapters
from adapters import ENGINES, capabilities, get_adapter
from crossdem.cli import main
from reference_dem.case import case_from_dict, load_case
from reference_dem.effects import MODULES
from reference_dem.errors import CaseError
from reference_dem.stages import STAGE_OPTIONS
from tests.engine_cases import EXTERNAL
from tests.helpers import require

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
BIAXIAL = CASES / "biaxial46.toml"
IMPACT = CASES / "two_disc_impact.toml"


def _engines_json(capsys) -> dict:
    assert main(["engines", "--json"]) == 0
    return {c["engine"]: c for c in json.loads(capsys.readouterr().out)}


# ----------------------------------------------------------------------------- crossdem engines
def test_the_engines_table_lists_every_engine_with_the_facts_its_declarations_give(capsys, monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")          # no executable: no version query, install hints instead
    caps = _engines_json(capsys)
    assert list(caps) == list(ENGINES)
    for name, c in caps.items():
        ad = get_adapter(name)
        assert list(c["effects"]) == list(MODULES)      # every effect, for every engine
        for effect, row in c["effects"].items():
            decl = MODULES[effect].SPEC.engines.get(name)
            assert row["status"] in ("mapped", "partly", "refused")
            assert row["how"] == ("" if decl is None else decl.how) or ad.model
            assert (row["status"] == "mapped") == (not row["refused"])
        assert set(c["stage_options"]) == set(STAGE_OPTIONS)
        for opt, why in getattr(ad, "unsupported_stage_options", {}).items():
            assert c["stage_options"][opt] == why
        assert c["walls"]["geometry"] == ad.wall_geometry
        assert set(c["precisions"]) == set(ad.precisions)
        assert c["engine_options"] == ad.engine_options
        assert (c["mpi"] is None) == (ad.mpi is None)
    assert all(row["status"] == "mapped" for row in caps["reference"]["effects"].values())
    assert caps["reference"]["installed"] and caps["pymunk"]["installed"]
    for name, spec in EXTERNAL.items():
        assert not caps[name]["installed"]
        assert caps[name]["version"].startswith("not installed") and f"apt-get install {spec.package}" in \
            caps[name]["version"]
    # what the declarations refuse, as the table shows it
    lig, yade, pm = caps["liggghts"], caps["yade"], caps["pymunk"]
    assert lig["effects"]["cohesion"]["status"] == yade["effects"]["cohesion"]["status"] == "refused"
    assert pm["effects"]["rolling_resistance"]["status"] == "refused"
    assert "rolling_resistance.model = constant" in [k for k, _ in yade["effects"]["rolling_resistance"]["refused"]]
    assert "rolling_resistance.model = viscous" in [k for k, _ in lig["effects"]["rolling_resistance"]["refused"]]
    assert "tangential_spring without coulomb" in [k for k, _ in lig["effects"]["tangential_spring"]["refused"]]
    assert lig["walls"]["motions"]["servo.target_scale"] != True                    # noqa: E712
    assert set(yade["precisions"]) == {"double", "longdouble", "float128", "mpfr150"}
    assert lig["mpi"]["option"] == "np" and lig["mpi"]["launcher"] == "mpirun"
    assert "precision" in yade["engine_options"] and "np" in lig["engine_options"]
    assert pm["rigid_limit"] == list(get_adapter("pymunk").rigid_independent) and lig["rigid_limit"] is None


def test_the_engines_text_table_has_one_row_per_engine_and_effect(capsys, monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    assert main(["engines"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.strip() and line[0] != " "}
    assert rows["engine"] == ["installed", "version"] and rows["effect"] == list(ENGINES)
    for name in ENGINES:
        assert rows[name][0] in ("yes", "no")          # its row of the first table
    for effect in MODULES:
        assert len(rows[effect]) == len(ENGINES)      # a cell for every engine
    assert rows["cohesion"] == ["yes", "no", "no", "no"]
    assert "not installed: executable 'yade' not found on PATH: install it with `apt-get install yade`" in out
    assert "walls.servo.target_scale (LIGGGHTS' servo gain" in out
    assert "MPI: --engine-opt np=N (mpirun" in out


def test_the_installed_engines_report_their_versions(capsys):
    for spec in EXTERNAL.values():
        require(spec.executable)
    caps = _engines_json(capsys)
    for name, spec in EXTERNAL.items():
        assert caps[name]["installed"] and caps[name]["version"].startswith(spec.version_prefix)
    assert caps["yade"]["precisions"]["double"]["installed"]


def test_a_hanging_version_query_is_cut_at_its_time_limit(tmp_path, monkeypatch):
    fake = tmp_path / "liggghts"
    fake.write_text("#!/bin/sh\nexec sleep 30\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}{os.environ.get('PATH', '')}")
    monkeypatch.setattr(adapters, "VERSION_TIMEOUT_S", 0.5)
    t0 = time.perf_counter()
    c = capabilities("liggghts")
    assert time.perf_counter() - t0 < 10.0
    assert c["installed"] and "timed out" in c["version"]


# ----------------------------------------------------------------------------- crossdem check --engine
def test_check_with_an_engine_that_accepts_the_case_exits_0(capsys):
    assert main(["check", str(IMPACT), "--engine", "yade"]) == 0
    assert "engine 'yade' accepts the case" in capsys.readouterr().out
    assert main(["check", str(BIAXIAL), "--engine", "liggghts"]) == 0


BAD_FOR_YADE = ["--set", "effects.coulomb.cohesion=1", "--set", 'effects.normal_spring.tension="allow"',
                "--set", 'effects.normal_spring.form="incremental"',
                "--set", 'effects.tangential_spring.lever="radius"']


def test_check_with_an_engine_that_refuses_prints_every_reason_and_exits_2(capsys):
    assert main(["check", str(BIAXIAL), "--engine", "yade", *BAD_FOR_YADE]) == 2
    out = capsys.readouterr().out
    reasons = get_adapter("yade").refusals(load_case(BIAXIAL, [v for v in BAD_FOR_YADE if v != "--set"]))
    assert len(reasons) == 4
    assert f"engine 'yade' refuses the case, {len(reasons)} reasons" in out
    for what, why in reasons:                      # one line each
        assert f"  {what}: {why}\n" in out
    for word in ("normal_spring.form = incremental", "lever = radius", "coulomb.cohesion", "tension = allow"):
        assert word in out


def test_check_names_the_branches_liggghts_refuses(capsys):
    assert main(["check", str(BIAXIAL), "--engine", "liggghts", "--set", "effects.coulomb.cohesion=1"]) == 2
    assert "coulomb.cohesion (branch phi30, phi15): " in capsys.readouterr().out


def test_check_with_an_unknown_engine_suggests_the_closest(capsys):
    assert main(["check", str(IMPACT), "--engine", "pymnuk"]) == 2
    err = capsys.readouterr().err
    assert "unknown engine 'pymnuk': did you mean 'pymunk'?" in err
    assert "valid: reference, yade, liggghts, pymunk" in err


def test_check_show_step_still_works_and_suggests_a_stage(capsys):
    assert main(["check", str(IMPACT), "--show-step"]) == 0
    assert "# step of stage 'impact'" in capsys.readouterr().out
    assert main(["check", str(IMPACT), "--show-step", "impakt"]) == 2
    assert "unknown stage 'impakt': did you mean 'impact'?" in capsys.readouterr().err


# ----------------------------------------------------------------------------- misspellings
def _biaxial() -> dict:
    return tomllib.loads(BIAXIAL.read_text())


def _error(data: dict) -> CaseError:
    with pytest.raises(CaseError) as e:
        case_from_dict(copy.deepcopy(data), validate_branches=False)
    return e.value


def _renamed(table: dict, old: str, new: str) -> None:
    table[new] = table.pop(old)


MISSPELT = {   # edit of the biaxial case -> (the key named, the words of the message)
    "k_t for kt": (lambda d: _renamed(d["effects"]["tangential_spring"], "kt", "k_t"),
                   "effects.tangential_spring.k_t", ("unknown key 'k_t'", "did you mean 'kt'?", "valid: kt, lever")),
    "sead for seed": (lambda d: _renamed(d["particles"]["generate"], "seed", "sead"),
                      "particles.generate.sead", ("unknown key 'sead'", "did you mean 'seed'?", "region")),
    "betta beside beta": (lambda d: d["effects"]["dashpots"].update(betta=1e-4),
                          "effects.dashpots.betta", ("unknown key 'betta'", "did you mean 'beta'?")),
    "duraton": (lambda d: _renamed(d["stages"][0], "duration", "duraton"),
                "stages[0].duraton", ("unknown key 'duraton'", "did you mean 'duration'?", "check_every")),
    "stage wall": (lambda d: _renamed(d["stages"][1]["walls"], "top", "tpo"),
                   "stages[1].walls.tpo", ("unknown wall name 'tpo'", "did you mean 'top'?",
                                           "valid: bottom, left, right, top")),
    "target_scale wall": (lambda d: d["stages"][2]["walls"]["top"].update(target_scale=["left", "rihgt", "bottom",
                                                                                           "top"]),
                          "stages[2].walls.top.target_scale", ("unknown wall name 'rihgt'", "did you mean 'right'?")),
    "specimen wall": (lambda d: d["specimen"].update(axial=["bottom", "tpo"]),
                      "specimen.axial", ("unknown wall name 'tpo'", "did you mean 'top'?")),
    "wall_force_above wall": (lambda d: d["stages"][1].update(until={"wall_force_above": {"tpo": 1.0}}),
                              "stages[1].until.wall_force_above.tpo", ("unknown wall name 'tpo'",)),
    "effect name": (lambda d: d["effects"].update(gravty={"g": 9.81}),
                    "effects.gravty", ("unknown effect name 'gravty'", "did you mean 'gravity'?",
                                       ", ".join(e for e in MODULES if e != "cohesion"))),
    "stop criterion": (lambda d: d["stages"][0].update(until={"kinetic_energy_bellow": 1e-6}),
                       "stages[0].until.kinetic_energy_bellow", ("did you mean 'kinetic_energy_below'?",)),
    "motion value": (lambda d: d["stages"][1]["walls"]["top"].update(motion="velocty"),
                     "stages[1].walls.top.motion", ("unknown value 'velocty'", "did you mean 'velocity'?")),
    "top-level table": (lambda d: _renamed(d, "particles", "partciles"),
                        "partciles", ("unknown key 'partciles'", "did you mean 'particles'?", "stages")),
}


@pytest.mark.parametrize("name", sorted(MISSPELT))
def test_a_misspelt_key_or_name_is_reported_as_itself_with_the_closest_valid_one(name):
    edit, key, words = MISSPELT[name]
    d = _biaxial()
    edit(d)
    e = _error(d)
    assert e.key == key, str(e)
    for w in words:
        assert w in str(e), (w, str(e))


def test_a_set_path_through_an_unknown_wall_lists_the_walls(capsys):
    assert main(["check", str(BIAXIAL), "--set", "walls.tpo.point=[0.0, 1.0]"]) == 2
    err = capsys.readouterr().err
    assert "unknown wall name 'tpo': did you mean 'top'? valid: left, right, bottom, top" in err


@pytest.mark.parametrize("engine, option, words", [
    ("liggghts", "nP=2", ("unknown liggghts engine option 'nP': did you mean 'np'?", "valid: protocol, timeout_s, np")),
    ("yade", "precission=float128", ("did you mean 'precision'?",)),
    ("yade", "precision=float182", ("unknown precision 'float182': did you mean 'float128'?",)),
    ("reference", "np=2", ("unknown reference engine option 'np'", "valid: conventions, history")),
    ("pymunk", "iteration=10", ("did you mean 'iterations'",)),
])
def test_an_unknown_engine_option_names_the_engines_options_and_writes_nothing(tmp_path, capsys, engine, option,
                                                                                words):
    out = tmp_path / "never"                          # refused before the executable is looked for
    assert main(["run", str(BIAXIAL), "--engine", engine, "--engine-opt", option, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()
