"""A lean compare: [output] snapshot_times (validated, naming the key), large particles / contacts files
stored gzip-compressed and read back by load_run, and the ensemble that uses the main runs for the packing
they already are instead of running it again. (Every engine honouring snapshot_times:
tests/test_stage_protocol.py.)"""
import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from crossdem.cli import main
from crossdem.compare import branch_results, keep_read_snapshots, same_packing
from reference_dem.case import load_case
from reference_dem.errors import CaseError
from reference_dem.results import COMPRESSED, compress_large, load_run
from reference_dem.stages import plan_stages

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "biaxial46.toml"
NO_PERIODIC = ["branches.phi30.set.output.snapshot_every=0", "branches.phi15.set.output.snapshot_every=0"]


# ----------------------------------------------------------------------------- snapshot_times
def test_snapshot_times_become_run_steps_of_the_stage_plan():
    c = load_case(CASE, NO_PERIODIC + ["output.snapshot_times=[0.5, 1.00004, 4.5]"])
    assert c.snapshot_times == (0.5, 1.00004, 4.5)
    plan = plan_stages(c)[0]
    assert plan.snapshot_steps == (5000, 10000, 45000)             # the nearest step
    assert plan.next_chunk(4990, 4990) == 10                      # a chunk ends at the snapshot
    assert plan.snapshot_due(5000) and plan.snapshot_due(10000) and not plan.snapshot_due(5100)
    assert plan.next_chunk(45000, 45000) == 100                   # after the last: series rows only


@pytest.mark.parametrize("times, words", [
    ("[1.0, 0.5]", "increasing order"),
    ("[0.5, 0.50002]", "at least one step"),
    ("[0.0, 0.5]", "after its start"),
    ("[-1.0]", "after its start"),
    ("[0.5, 21.0]", "at most the sum of its stages' durations (20 s)"),
    ("0.5", "a list of times"),
    ("['a']", "a list of times"),
])
def test_bad_snapshot_times_are_refused_naming_the_key(times, words):
    with pytest.raises(CaseError) as e:
        load_case(CASE, NO_PERIODIC + [f"output.snapshot_times={times}"])
    assert e.value.key == "output.snapshot_times" and words in str(e.value)


def test_snapshot_times_are_an_alternative_to_snapshot_every():
    with pytest.raises(CaseError) as e:              # the branches of biaxial46 set snapshot_every = 200
        load_case(CASE, ["output.snapshot_times=[0.5]"])
    assert e.value.key == "branches.phi30: output.snapshot_times" and "not both" in str(e.value)
    with pytest.raises(CaseError) as e:              # within the branch's own stages (5 s)
        load_case(CASE, NO_PERIODIC + ["branches.phi30.set.output.snapshot_times=[1.0, 6.0]"])
    assert e.value.key == "branches.phi30: output.snapshot_times" and "(5 s)" in str(e.value)


# ----------------------------------------------------------------------------- compressed output
def _write_run(out: Path, snapshot_every: int) -> None:
    """The two-disc impact (500 steps) on the reference into ``out``, a snapshot every ``snapshot_every`` steps."""
    from crossdem.api import run
    run(load_case(ROOT / "cases" / "two_disc_impact.toml", [f"output.snapshot_every={snapshot_every}"]), out=out)


def test_large_particle_and_contact_files_are_stored_compressed_and_read_back(tmp_path, monkeypatch):
    import reference_dem.results as results
    _write_run(tmp_path / "plain", 250)
    monkeypatch.setattr(results, "COMPRESS_ABOVE", 50_000)
    _write_run(tmp_path / "small", 250)                       # under the size: plain CSV, as before
    assert {p.name for p in (tmp_path / "small").iterdir()} == {p.name for p in (tmp_path / "plain").iterdir()}
    _write_run(tmp_path / "big", 1)
    names = {p.name for p in (tmp_path / "big").iterdir()}
    assert {"particles.csv.gz", "series.csv", "snapshots.csv"} <= names
    assert not names & set(COMPRESSED[:1])
    run = load_run(tmp_path / "big")
    assert len(run.particles) == 2 * len(run.snapshots) > 1000 and list(run.contacts.columns)[:3] == ["snapshot", "i", "j"]
    text = gzip.decompress((tmp_path / "big" / "particles.csv.gz").read_bytes()).decode()
    assert text.startswith("snapshot,id,x,y,r,vx,vy,omega,theta\r\n")   # the same CSV (csv module line ends)
    _write_run(tmp_path / "again", 1)                         # deterministic bytes (no time stamp in the header)
    assert (tmp_path / "again" / "particles.csv.gz").read_bytes() == (tmp_path / "big" / "particles.csv.gz").read_bytes()
    _write_run(tmp_path / "big", 250)                         # a new run in the same directory: no stale .gz left
    assert not (tmp_path / "big" / "particles.csv.gz").exists()


def test_compress_large_leaves_small_files_alone(tmp_path):
    (tmp_path / "a.csv").write_text("x\n" * 10)
    (tmp_path / "b.csv").write_text("x\n" * 1000)
    assert compress_large(tmp_path, ["a.csv", "b.csv", "missing.csv"], above=100) == ["b.csv"]
    assert (tmp_path / "a.csv").exists() and not (tmp_path / "b.csv").exists()
    assert pd.read_csv(tmp_path / "b.csv.gz").shape == (999, 1)


# ----------------------------------------------------------------------------- the ensemble's own packing
def test_same_packing_is_the_same_case_text():
    c1 = load_case(CASE)
    assert same_packing(load_case(CASE, ["particles.generate.seed=1"]), c1)
    assert not same_packing(load_case(CASE, ["particles.generate.seed=2"]), c1)
    assert not same_packing(load_case(CASE, ["particles.generate.seed=1", "compare.ensemble_k=3.0"]), c1)


def test_an_ensemble_member_keeps_only_the_snapshots_compare_reads_and_measures_the_same(tmp_path):
    assert main(["run", str(CASE), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    shutil.copytree(tmp_path / "run" / "phi30", tmp_path / "kept")
    full = branch_results(tmp_path / "run" / "phi30")
    kept = keep_read_snapshots(tmp_path / "kept", branch_results(tmp_path / "kept"))
    assert kept["points"] == full["points"]                      # the same snapshots are the six points
    assert all(kept["q"][k] == full["q"][k] or (np.isnan(kept["q"][k]) and np.isnan(full["q"][k]))
               for k in full["q"])                               # every compared quantity, bit for bit
    assert kept["spec"].equals(full["spec"])
    n_full, n_kept = len(full["run"].snapshots), len(kept["run"].snapshots)
    assert n_kept <= 8 < 90 < n_full                             # initial, six points, the stage's end
    meta = json.loads((tmp_path / "kept" / "meta.json").read_text())
    assert meta["snapshots_kept"]["of"] == n_full and meta["status"] == "complete"
    size = lambda d: sum(p.stat().st_size for p in d.iterdir() if p.is_file())  # noqa: E731
    assert size(tmp_path / "kept") < size(tmp_path / "run" / "phi30") / 5
    again = keep_read_snapshots(tmp_path / "kept", kept)         # once only
    assert len(again["run"].snapshots) == n_kept and again["points"] == kept["points"]


def test_the_ensemble_uses_the_main_runs_for_their_own_seed(tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["compare", str(CASE), "--engines", "reference", "--out", str(out), "--seeds", "1,2", "--quiet"]
    assert main(args) == 4                          # one engine: nothing compares two engines, NOT JUDGED
    assert (out / "ensemble" / "seed2" / "reference" / "phi30" / "meta.json").exists()
    assert not (out / "ensemble" / "seed1").exists()                    # seed 1 is the main runs' packing
    assert "seed 1: the main runs" in capsys.readouterr().out
    assert (out / "ensemble_phi30.png").exists()                         # the ensemble of the two packings
    member = json.loads((out / "ensemble" / "seed2" / "reference" / "phi30" / "meta.json").read_text())
    main_run = json.loads((out / "runs" / "reference" / "phi30" / "meta.json").read_text())
    assert "snapshots_kept" in member and "snapshots_kept" not in main_run   # the main runs keep all (divergence)
