"""The completion contract (reference_dem/completion.py, results.seal / RunWriter.finish / load_run).

Every fault of issue 19 that concerns the common files is planted in a complete run and must end the run
'failed' with its reason (named file, step or snapshot, disc), never 'complete' and never a traceback:
a series that stops at half the stage duration, a row cut mid-line, a missing body row, a value that is
not a number, a file truncated after completion, the reference's blow-ups (a disc with vx = 1e307, the
two-disc impact forced at dt = 1e-3). Property: random truncations of every file of a complete run of
each engine (reference; yade and liggghts where installed) are never read back as complete.
"""
from __future__ import annotations

import contextlib
import io
import json
import random
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from crossdem.cli import main
from reference_dem import completion
from reference_dem.case import load_case
from reference_dem.engine import run_case
from reference_dem.errors import EngineFailedError, ResultError
from reference_dem.results import (CONTACT_COLUMNS, PARTICLE_COLUMNS, RunWriter, load_run, result_names, seal)
from tests.engine_cases import EXTERNAL
from tests.helpers import require

ROOT = Path(__file__).resolve().parents[1]
IMPACT = ROOT / "cases" / "two_disc_impact.toml"
FLOOR = ROOT / "cases" / "disc_on_floor.toml"
TRUNCATIONS = 12                 # random byte offsets per file and engine (seeded)


def _run(engine: str, case: Path, out: Path) -> Path:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["run", str(case), "--out", str(out), "--quiet"] + ([] if engine == "reference" else
                                                                      ["--engine", engine]))
    assert rc == 0, f"{engine} run of {case.name} failed"
    return out


@pytest.fixture(scope="module")
def impact(tmp_path_factory) -> Path:
    return _run("reference", IMPACT, tmp_path_factory.mktemp("impact") / "run")


@pytest.fixture(scope="module")
def floor(tmp_path_factory) -> Path:
    return _run("reference", FLOOR, tmp_path_factory.mktemp("floor") / "run")


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _meta(run_dir: Path) -> dict:
    return json.loads((run_dir / "meta.json").read_text())


def _reseal(run_dir: Path) -> tuple[list[str], dict]:
    """What RunWriter.finish('complete') does once its files are closed: verify, then write the status."""
    meta = _meta(run_dir)
    meta.update(status="running")
    problems = seal(run_dir, meta)
    return problems, _meta(run_dir)


def _edit_lines(path: Path, edit) -> None:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(edit(lines)))


def _failed_with(run_dir: Path, *words: str) -> str:
    """The run directory is 'failed' with one line naming ``words``, and load_run refuses it."""
    problems, meta = _reseal(run_dir)
    assert problems and meta["status"] == "failed", problems
    err = meta["error"]
    assert "\n" not in err and all(w in err for w in words), err
    with pytest.raises(ResultError, match="failed"):
        load_run(run_dir)
    return err


# ----------------------------------------------------------------------------- a complete run passes
def test_a_complete_run_has_a_manifest_and_says_what_was_checked(impact, floor):
    for d in (impact, floor):
        meta = _meta(d)
        assert meta["status"] == "complete" and meta["format_version"] == 2
        assert set(meta["files"]) == set(result_names(d)) >= {"series.csv", "particles.csv", "case.toml"}
        assert all(set(v) == {"bytes", "sha256"} for v in meta["files"].values())
        assert meta["energy"]["unknown_terms"] == []
        assert any(c.startswith("balance") for c in meta["energy"]["checked"])
        assert _reseal(d)[0] == []           # verify again: still complete
        assert load_run(d).meta["status"] == "complete"


# ----------------------------------------------------------------------------- the faults of the issue
def test_series_stopping_at_half_the_stage_duration(impact, tmp_path):
    d = _copy(impact, tmp_path / "run")
    _edit_lines(d / "series.csv", lambda ls: ls[:1 + 26])          # rows up to step 250 of 500
    err = _failed_with(d, "series.csv ends at step 250", "stage 'impact' ends at step 500")
    assert "t = 0.025 s" in err


def test_a_row_cut_mid_line(impact, tmp_path):
    d = _copy(impact, tmp_path / "end")
    raw = (d / "particles.csv").read_bytes()
    (d / "particles.csv").write_bytes(raw[:-7])                     # the last line loses its end
    _failed_with(d, "particles.csv", "is cut", "truncated")
    d = _copy(impact, tmp_path / "middle")                          # a line cut and the next one glued on
    _edit_lines(d / "particles.csv", lambda ls: ls[:3] + [ls[3][:9] + ls[4]] + ls[5:])
    _failed_with(d, "particles.csv: line 4 has", "fields, expected 9")


def test_a_missing_body_row(impact, tmp_path):
    d = _copy(impact, tmp_path / "run")
    _edit_lines(d / "particles.csv", lambda ls: [ln for ln in ls if not ln.startswith("3,1,")])
    _failed_with(d, "particles.csv snapshot 3", "disc 1 missing", "1 rows for 2 discs")


def test_a_body_listed_twice(impact, tmp_path):
    d = _copy(impact, tmp_path / "run")
    _edit_lines(d / "particles.csv", lambda ls: [ln.replace("2,1,", "2,0,", 1) if ln.startswith("2,1,") else ln
                                                 for ln in ls])
    _failed_with(d, "particles.csv snapshot 2", "disc 0 listed twice")


def _set_field(line: str, k: int, value: str) -> str:
    fields = line.rstrip("\r\n").split(",")
    fields[k] = value
    return ",".join(fields) + "\r\n"


def test_non_numeric_values_are_named_not_a_traceback(impact, floor, tmp_path):
    d = _copy(impact, tmp_path / "run")
    _edit_lines(d / "series.csv", lambda ls: ls[:5] + [_set_field(ls[5], 4, "abc")] + ls[6:])
    _failed_with(d, "series.csv: line 6, column 'e_kin_trans' = 'abc': not a number")
    d = _copy(floor, tmp_path / "contacts")                          # (the impact's snapshots hold no contact)
    _edit_lines(d / "contacts.csv", lambda ls: ls[:2] + [",".join(["x"] * len(CONTACT_COLUMNS)) + "\r\n"] + ls[3:])
    _failed_with(d, "contacts.csv: line 3", "'x': not a number")


def test_non_numeric_csv_through_load_run_is_a_result_error(impact, tmp_path):
    """allow_incomplete and allow_changed skip status and manifest; the strict reader still refuses."""
    d = _copy(impact, tmp_path / "run")
    _edit_lines(d / "particles.csv", lambda ls: ls[:2] + [ls[2].replace(",", ",zz", 1)] + ls[3:])
    with pytest.raises(ResultError, match=r"particles.csv: line 3, column 'id' = 'zz1': not a number"):
        load_run(d, allow_incomplete=True, allow_changed=True)
    (d / "meta.json").write_text((d / "meta.json").read_text()[:100])
    with pytest.raises(ResultError, match="meta.json is unreadable"):
        load_run(d)


def test_a_file_truncated_or_changed_after_completion(impact, tmp_path):
    d = _copy(impact, tmp_path / "cut")
    raw = (d / "series.csv").read_bytes()
    cut = raw[:raw.rindex(b"\n", 0, len(raw) - 1) + 1]                # whole lines: a valid-looking CSV
    (d / "series.csv").write_bytes(cut)
    with pytest.raises(ResultError, match=rf"series.csv has {len(cut)} bytes, the run wrote {len(raw)}"):
        load_run(d)
    d = _copy(impact, tmp_path / "changed")
    raw = (d / "particles.csv").read_bytes()
    (d / "particles.csv").write_bytes(raw.replace(b"0.5", b"0.6", 1))    # same size, other content
    with pytest.raises(ResultError, match="particles.csv differs from what the run wrote"):
        load_run(d)
    d = _copy(impact, tmp_path / "gone")
    (d / "contacts.csv").unlink()
    with pytest.raises(ResultError, match="contacts.csv is missing"):
        load_run(d)
    d = _copy(impact, tmp_path / "nomanifest")
    meta = _meta(d)
    del meta["files"]
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ResultError, match="without a manifest"):
        load_run(d)


def test_missing_stage_end_snapshot_and_stage_report(impact, tmp_path):
    d = _copy(impact, tmp_path / "snap")
    _edit_lines(d / "snapshots.csv", lambda ls: ls[:-1])
    _edit_lines(d / "particles.csv", lambda ls: [ln for ln in ls if not ln.startswith("6,")])
    _edit_lines(d / "contacts.csv", lambda ls: [ln for ln in ls if not ln.startswith("6,")])
    _failed_with(d, "no snapshot 'end of impact' at step 500")
    d = _copy(impact, tmp_path / "report")
    meta = _meta(d)
    meta["stages"][0]["steps"] = 250                                 # 'duration' after half its steps
    (d / "meta.json").write_text(json.dumps(meta))
    _failed_with(d, "stage 'impact' ended on its duration after 250 steps, not 500")


def test_non_finite_values_and_nan_after_finite_values(impact, tmp_path):
    d = _copy(impact, tmp_path / "x")
    p = pd.read_csv(d / "particles.csv")
    p.loc[(p.snapshot == 4) & (p.id == 1), "x"] = np.inf
    p.to_csv(d / "particles.csv", index=False)
    _failed_with(d, "particles.csv at snapshot 4, disc 1: x is inf: not finite")
    d = _copy(impact, tmp_path / "energy")
    s = pd.read_csv(d / "series.csv")
    s.loc[s.step >= 300, "e_kin_trans"] = np.nan
    s.to_csv(d / "series.csv", index=False)
    _failed_with(d, "series.csv at step 300: e_kin_trans is NaN after finite values", "disc")


def test_an_unknown_energy_term_is_not_checked_and_said_so(impact, tmp_path):
    """A term that is NaN in every row is unknown: the checks that need it are skipped and named."""
    d = _copy(impact, tmp_path / "run")
    s = pd.read_csv(d / "series.csv")
    s["d_dashpot"] = np.nan
    s["e_balance_error"] = np.nan
    s.to_csv(d / "series.csv", index=False)
    problems, meta = _reseal(d)
    assert problems == [] and meta["status"] == "complete"
    assert meta["energy"]["unknown_terms"] == ["d_dashpot"]
    assert not any(c.startswith("balance") for c in meta["energy"]["checked"])
    assert any(c.startswith("creation") for c in meta["energy"]["checked"])
    s["e_kin_trans"] = np.nan                                        # no kinetic energy: no energy check at all
    s.to_csv(d / "series.csv", index=False)
    problems, meta = _reseal(d)
    assert meta["energy"]["checked"] == [] and "not checked" in meta["completion"]["energy"]["note"]


def test_energy_created_in_the_written_series(impact, tmp_path):
    """An engine whose series gains 20 x its kinetic energy after the impact (2.6 x the initial energy;
    dissipation unknown): 'energy created'."""
    d = _copy(impact, tmp_path / "run")
    s = pd.read_csv(d / "series.csv")
    for c in ("d_dashpot", "d_slip", "d_break", "e_balance_error"):
        s[c] = np.nan
    s.loc[s.step >= 200, "e_kin_trans"] *= 20.0
    s.to_csv(d / "series.csv", index=False)
    _failed_with(d, "series.csv: energy runaway at step 200", "energy created", "disc")


def test_a_body_outside_the_domain_s_reach(floor, impact, tmp_path):
    d = _copy(floor, tmp_path / "wall")                               # beneath the floor
    p = pd.read_csv(d / "particles.csv")
    p.loc[p.snapshot == 2, "y"] = -50.0
    p.to_csv(d / "particles.csv", index=False)
    _failed_with(d, "particles.csv snapshot 2", "disc 0", "outside the domain's reach", "beyond wall 'bottom'")
    d = _copy(impact, tmp_path / "free")                              # no walls: the box of what energy allows
    p = pd.read_csv(d / "particles.csv")
    p.loc[(p.snapshot == 3) & (p.id == 1), "x"] = 50.0
    p.to_csv(d / "particles.csv", index=False)
    _failed_with(d, "particles.csv snapshot 3", "disc 1 at (50, 0) m is outside the domain's reach")


def test_writer_finish_verifies_and_raises(impact, tmp_path):
    """RunWriter.finish('complete') itself: a snapshot without one body -> ResultError, meta 'failed'."""
    run = load_run(impact)
    meta = {k: v for k, v in run.meta.items() if k not in ("status", "files", "energy", "completion", "stages",
                                                          "steps", "t_end", "finished", "started")}
    out = tmp_path / "run"
    w = RunWriter(out, meta, (impact / "case.toml").read_text(), [wl["name"] for wl in meta["walls"]])
    for row in run.series.itertuples(index=False):
        w.series(list(row))
    for s in run.snapshots.itertuples(index=False):
        parts, cons = run.snapshot(s.snapshot)
        if s.snapshot == 2:
            parts = parts[parts.id != 0]
        w.snapshot(s.step, s.t, s.stage, s.label, {c: parts[c].to_numpy() for c in PARTICLE_COLUMNS[1:]},
                   {c: cons[c].to_numpy() for c in CONTACT_COLUMNS[1:]})
    with pytest.raises(ResultError, match="not complete: particles.csv snapshot 2 .*disc 0 missing"):
        w.finish("complete", steps=500, t_end=0.05, stages=run.meta["stages"])
    meta = _meta(out)
    assert meta["status"] == "failed" and "disc 0 missing" in meta["error"] and "files" not in meta


# ----------------------------------------------------------------------------- the reference's blow-ups
def _impact_case(*overrides):
    return load_case(IMPACT, list(overrides))


def test_reference_disc_at_1e307_fails_naming_step_and_disc(tmp_path):
    """The loader refuses it (an infinite kinetic energy); a case that gets there anyway (its arrays set after
    loading) is stopped by the engine at step 0, naming the disc."""
    from reference_dem.errors import CaseError
    with pytest.raises(CaseError, match="finite"):
        _impact_case("particles.list=[{x = -0.010075, y = 0.0, r = 0.010, vx = 1e307}, "
                     "{x = 0.010075, y = 0.0, r = 0.010, vx = -0.5}]")
    import dataclasses
    case = _impact_case()
    vx = np.array(case.particles.vx, dtype=float)
    vx[0] = 1e307
    case = dataclasses.replace(case, particles=dataclasses.replace(case.particles, vx=vx))
    with pytest.raises(EngineFailedError) as info:
        run_case(case, tmp_path / "run", command=["test"])
    msg = str(info.value)
    assert "non-finite energy at step 0" in msg and "disc 0" in msg and "blew up" in msg and "\n" not in msg
    meta = _meta(tmp_path / "run")
    assert meta["status"] == "failed" and meta["error"] == msg
    with pytest.raises(ResultError, match="failed"):
        load_run(tmp_path / "run")


def test_reference_forced_impact_at_dt_1e3_fails_naming_step_and_disc(tmp_path):
    case = _impact_case("time.dt=1e-3", "time.force=true")
    with pytest.raises(EngineFailedError) as info:
        run_case(case, tmp_path / "run", command=["test"])
    msg = str(info.value)
    assert msg.startswith("energy runaway at step 10 ") and "energy created" in msg and "disc " in msg, msg
    assert _meta(tmp_path / "run")["status"] == "failed"
    with pytest.raises(ResultError):
        load_run(tmp_path / "run")


def test_the_bound_keeps_the_shipped_impact_complete_at_its_own_dt(impact):
    e = _meta(impact)["completion"]["energy"]
    assert e["bound_rel"] == completion.BOUND_REL and e["max_balance_over_tol"] < 0.1


# ----------------------------------------------------------------------------- property: truncations
def _truncations(run_dir: Path, seed: int):
    """(file name, offset) for TRUNCATIONS seeded random offsets of every file of the manifest and meta.json."""
    rng = random.Random(seed)
    for name in sorted(_meta(run_dir)["files"]) + ["meta.json"]:
        size = (run_dir / name).stat().st_size
        for _ in range(TRUNCATIONS):
            yield name, rng.randrange(0, size)


def _never_complete(run_dir: Path, tmp_path: Path, seed: int) -> int:
    done = 0
    for k, (name, off) in enumerate(_truncations(run_dir, seed)):
        d = _copy(run_dir, tmp_path / f"t{k}")
        raw = (d / name).read_bytes()
        (d / name).write_bytes(raw[:off])
        with pytest.raises(ResultError):
            load_run(d)
        shutil.rmtree(d)
        done += 1
    return done


def test_truncated_reference_run_is_never_complete(impact, tmp_path):
    assert _never_complete(impact, tmp_path, seed=19) == TRUNCATIONS * (len(_meta(impact)["files"]) + 1)


def test_truncations_are_found_by_the_contract_itself(impact, tmp_path):
    """Without the manifest: a cut series, snapshot or particle file is a problem of verify; a cut contacts
    file too, unless it is cut at the end of a line (then only the manifest sees it)."""
    rng = random.Random(20)
    for name in ("series.csv", "snapshots.csv", "particles.csv", "contacts.csv"):
        raw = (impact / name).read_bytes()
        for k in range(TRUNCATIONS):
            off = rng.randrange(0, len(raw))
            if name == "contacts.csv" and (off == 0 or raw[off - 1:off] == b"\n"):
                continue
            d = _copy(impact, tmp_path / f"{name}{k}")
            (d / name).write_bytes(raw[:off])
            problems, meta = _reseal(d)
            assert problems and meta["status"] == "failed", (name, off)
            shutil.rmtree(d)


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_truncated_external_run_is_never_complete(engine, tmp_path):
    require(EXTERNAL[engine].executable)
    run_dir = _run(engine, IMPACT, tmp_path / "run")
    assert _meta(run_dir)["status"] == "complete" and _meta(run_dir)["engine"]["name"] == engine
    assert _never_complete(run_dir, tmp_path, seed=19) >= TRUNCATIONS * 5


@pytest.mark.parametrize("engine", sorted(EXTERNAL))
def test_forced_impact_at_dt_1e3_fails_on_the_external_engines_too(engine, tmp_path):
    """The same contract on the written files of YADE and LIGGGHTS: the energy created is named (step, disc)."""
    require(EXTERNAL[engine].executable)
    out = tmp_path / "run"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["run", str(IMPACT), "--out", str(out), "--quiet", "--engine", engine, "--force",
                   "--set", "time.dt=1e-3"])
    meta = _meta(out)
    assert rc == 1 and meta["status"] == "failed"
    assert "energy runaway at step 10 " in meta["error"] and "energy created" in meta["error"], meta["error"]
    assert "disc " in meta["error"]
    with pytest.raises(ResultError, match="failed"):
        load_run(out)
