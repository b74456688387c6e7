"""compare and stiffness through the one executor (crossdem.executor, issue 17): the same run directories and
the same report with --jobs 1, --jobs 2 and a dask LocalCluster (wall times aside), and a run that fails or
is lost is reported with its case and engine while the rest is judged, never AGREE, exit status 1."""
import json
from pathlib import Path

import pytest

from crossdem import records
from crossdem.cli import main
from crossdem.compare import EXIT_AGREE, compare
from reference_dem.case import load_case
from tests.engine_cases import OBLIQUE
from tests.helpers import require

ROOT = Path(__file__).resolve().parent.parent
BIAXIAL = ROOT / "cases" / "biaxial46.toml"
SHORT = ["branches.phi30.stages.compression.duration=0.05", "branches.phi15.stages.compression.duration=0.05"]
# meta.json: what must be the same (not wall times, dates, pids, paths, the engine's own log)
META_KEYS = ("status", "case", "command", "steps", "t_end", "files", "energy", "history", "conventions",
             "snapshots_kept", "start_step")


def masked(text: str, out: Path) -> str:
    return text.replace(str(out.resolve()), "<out>").replace(str(out), "<out>")


def run_files(out: Path) -> dict:
    """{relative path: bytes} of every result file of every run under ``out`` (the CSVs plain or gzipped, saved
    states, the options files beside the runs), the case files as run and the meta keys that must agree (paths
    under ``out`` masked)."""
    found = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        if not p.is_file() or rel.split("/")[0] not in ("runs", "ensemble", "diagnosis", "verification"):
            continue
        if "/engine/" in f"/{rel}" or p.name.startswith(".crossdem"):
            continue            # the engine's own output (logs with timings), probes
        if p.name == "meta.json":             # (a branch's saved state is named by its absolute path)
            meta = json.loads(masked(p.read_text(), out))
            meta.get("files", {}).pop("case.toml", None)           # (compared as text, paths masked)
            found[rel] = {k: meta.get(k) for k in META_KEYS}
        elif p.name == "case.toml":
            found[rel] = masked(p.read_text(), out)
        elif p.suffix in (".csv", ".gz", ".json"):
            found[rel] = p.read_bytes()
    return found


def assert_same(a: Path, b: Path) -> None:
    assert records.differences(a, b) == []                 # report.md, report.html, verdicts.csv, verification.csv
    fa, fb = run_files(a), run_files(b)
    assert sorted(fa) == sorted(fb)
    assert [k for k in fa if fa[k] != fb[k]] == []
    assert len([k for k in fa if k.endswith("meta.json")]) >= 4


@pytest.fixture
def oblique(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)                                  # the verification cases: cases/ of the repository
    path = tmp_path / "oblique.toml"
    path.write_text(OBLIQUE)
    return load_case(path)


@pytest.mark.filterwarnings("ignore:Port .* is already in use")     # another LocalCluster's dashboard
def test_an_impact_compare_is_the_same_with_one_job_two_jobs_and_a_local_cluster(tmp_path, oblique):
    require("liggghts")
    outs = {}
    for name, kw in (("j1", {"jobs": 1}), ("j2", {"jobs": 2}), ("local", {"jobs": 2, "scheduler": "local"})):
        outs[name] = tmp_path / name
        code, _ = compare(oblique, ["reference", "liggghts"], outs[name], quiet=True, log=lambda *_: None, **kw)
        assert code == EXIT_AGREE, name
    assert_same(outs["j1"], outs["j2"])
    assert_same(outs["j1"], outs["local"])
    # reuse stays: a second compare finds every run finished and submits nothing
    seen = []
    code, _ = compare(oblique, ["reference", "liggghts"], outs["j2"], quiet=True, log=seen.append, jobs=2)
    assert code == EXIT_AGREE and not [s for s in seen if "running" in s]
    assert_same(outs["j1"], outs["j2"])


def test_a_two_seed_biaxial_compare_is_the_same_with_one_job_and_two(tmp_path, monkeypatch):
    """biaxial46 with 0.05 s of each compression, seeds 1 and 2, on the reference and LIGGGHTS: the main runs, the
    ensemble member of seed 2 (cut to the snapshots compare reads), the verification suite, the diagnosis
    reruns in LIGGGHTS' conventions and the history note."""
    require("liggghts")
    monkeypatch.chdir(ROOT)
    ov = SHORT + ["compare.seeds=[1, 2]"]
    case = load_case(BIAXIAL, ov)
    for jobs in (1, 2):
        compare(case, ["reference", "liggghts"], tmp_path / f"j{jobs}", ov, quiet=True, log=lambda *_: None, jobs=jobs)
    assert (tmp_path / "j2" / "ensemble" / "seed2" / "liggghts" / "phi30" / "meta.json").exists()
    assert not (tmp_path / "j2" / "ensemble" / "seed1").exists()       # seed 1: the main runs' own packing
    assert_same(tmp_path / "j1", tmp_path / "j2")
    seen = []                           # reuse stays: everything finished, nothing is submitted again
    compare(case, ["reference", "liggghts"], tmp_path / "j2", ov, quiet=True, log=seen.append, jobs=2)
    # 12: the 10 runs of before and, since Chung & Ooi Test 4 joined the verification suite, one more per engine
    assert [s for s in seen if " running " in s] == [] and len([s for s in seen if "reusing" in s]) == 12


class Losing:
    """A stand-in executor: the tasks of ``keys`` are lost (as if their worker died), the others run in this
    process."""

    def __init__(self, keys):
        from crossdem.executor import InProcess
        self.keys, self.inner = set(keys), InProcess()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def run(self, tasks, progress=None):
        from crossdem.executor import Outcome
        done = iter(self.inner.run([t for t in tasks if t.key not in self.keys], progress))
        return [Outcome(t, "lost", f"{t.describe()}: its worker died", None) if t.key in self.keys else next(done)
                for t in tasks]


def test_a_lost_run_is_named_the_rest_is_judged_never_agree_and_the_exit_is_1(tmp_path, oblique, monkeypatch):
    require("liggghts")
    import crossdem.executor
    # the pair's own runs complete, a verification run lost: the pair is judged, the verdict is not AGREE
    monkeypatch.setattr(crossdem.executor, "make_executor",
                        lambda jobs=1, scheduler=None: Losing({"compare/verification/liggghts/floor"}))
    code, v = compare(oblique, ["reference", "liggghts"], tmp_path / "a", quiet=True, log=lambda *_: None)
    assert code == 1 and [x for x in v if x.passed is False] == [] and any(x.passed for x in v if x.kind == "event")
    md = (tmp_path / "a" / "report.md").read_text()
    assert md.startswith("# oblique_impact: NOT JUDGED")
    assert "compare/verification/liggghts/floor: liggghts on case 'disc_on_floor'" in md
    ver = (tmp_path / "a" / "verification.csv").read_text()
    assert "run failed" in ver and ver.count("liggghts") >= 3               # the impact's rows are there
    # the engine's main run lost: its pair is not judged, the reference's own checks are there, nothing AGREEs
    monkeypatch.setattr(crossdem.executor, "make_executor",
                        lambda jobs=1, scheduler=None: Losing({"compare/runs/liggghts"}))
    code, v = compare(oblique, ["reference", "liggghts"], tmp_path / "b", quiet=True, log=lambda *_: None)
    assert code == 1
    lost = [x for x in v if x.kind == "run"]
    assert len(lost) == 1 and lost[0].engines == "reference/liggghts" and lost[0].passed is None
    assert "compare/runs/liggghts: liggghts on case 'oblique_impact'" in lost[0].note
    assert {x.kind for x in v} == {"run", "energy balance"}
    assert (tmp_path / "b" / "report.md").read_text().startswith("# oblique_impact: NOT JUDGED")
    meta = json.loads((tmp_path / "b" / "runs" / "reference" / "meta.json").read_text())
    assert meta["status"] == "complete" and not (tmp_path / "b" / "runs" / "liggghts" / "meta.json").exists()
    # run again with a working executor: the finished runs are reused, the lost one runs, the pair is judged
    monkeypatch.undo()
    monkeypatch.chdir(ROOT)
    seen = []
    code, _ = compare(oblique, ["reference", "liggghts"], tmp_path / "b", quiet=True, log=seen.append)
    assert code == EXIT_AGREE
    ran = [s.split(" into ")[1].split(",")[0] for s in seen if " running " in s]
    assert str(tmp_path / "b" / "runs" / "liggghts") in ran and str(tmp_path / "b" / "runs" / "reference") not in ran
    assert not [d for d in ran if "/verification/" in d]                 # finished in the first try


def test_jobs_below_one_and_a_bad_scheduler_are_refused_before_anything_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "x"
    assert main(["compare", str(BIAXIAL), "--engines", "reference", "--out", str(out), "--jobs", "0"]) == 2
    assert "--jobs 0" in capsys.readouterr().err and not out.exists()
    assert main(["stiffness", str(BIAXIAL), "--out", str(out), "--jobs", "0"]) == 2
    assert not out.exists()


def test_the_stiffness_study_is_the_same_with_one_job_and_two(tmp_path, monkeypatch):
    """One seed, factors 1 and 10, 0.05 s of each compression: the reference runs as one batch, then pymunk's
    branches from the states they prepared. The reference's runs and rows are the same bytes; pymunk's are the
    same to rounding (pymunk is not bit-reproducible from one process to another: two `crossdem run --engine
    pymunk` of one case differ by about 1e-14 N in the wall forces)."""
    import numpy as np
    import pandas as pd
    monkeypatch.chdir(ROOT)
    for jobs in (1, 2):
        args = ["stiffness", str(BIAXIAL), "--out", str(tmp_path / f"j{jobs}"), "--factors", "1,10", "--seeds", "1",
                "--jobs", str(jobs)] + sum((["--set", s] for s in SHORT), [])
        assert main(args) == 0
    a, b = (pd.read_csv(tmp_path / f"j{jobs}" / "stiffness.csv") for jobs in (1, 2))
    ref = a.engine == "reference"
    assert list(a.engine) == list(b.engine) and ref.sum() == 4 and (~ref).sum() == 4
    assert a[ref].to_csv() == b[ref].to_csv()
    num = a.select_dtypes("number").columns
    assert np.allclose(a[~ref][num], b[~ref][num], rtol=1e-9, atol=1e-12, equal_nan=True)
    assert a.drop(columns=num).equals(b.drop(columns=num))
    fa, fb = run_files(tmp_path / "j1"), run_files(tmp_path / "j2")
    assert sorted(fa) == sorted(fb) and [k for k in fa if fa[k] != fb[k] and "/pymunk_from_" not in k] == []
    assert "runs/seed1/pymunk_from_x10/phi30/meta.json" in fa and "runs/seed1/kn_x10.options.json" in fa
    assert "runs/seed1/pymunk_from_x1/phi30.options.json" not in fa           # pymunk's runs: as before, none
