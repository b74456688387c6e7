"""The reports of record (``crossdem reports``, crossdem/records.py): the committed compare report
matches a fresh run of its command (verdicts and numbers, wall times and dates aside), the
comparison catches a single edited digit, and a regeneration keeps only small report files and
never leaves a half-written report (a failed or interrupted part keeps the previous one).

The fresh compare runs the paper case on the reference, YADE and LIGGGHTS (131 MB in a tmp
directory): 82-87 s on the development machine (2 cores) when quiet, up to 3.5 min when shared with
other jobs; every other test here takes about a second."""
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from crossdem import records
from crossdem.cli import main
from tests.helpers import require

ROOT = Path(__file__).resolve().parent.parent
COMPARE = records.part("compare")
COMMITTED = ROOT / "reports" / COMPARE.dest


# ----------------------------------------------------------------------------- the staleness check
def test_the_committed_compare_report_matches_a_fresh_run_of_its_command(tmp_path):
    require("yade")
    require("liggghts")
    assert (COMMITTED / "verdicts.csv").exists(), (
        f"no committed compare report in {COMMITTED}: run `crossdem reports --only compare` and commit reports/")
    fresh = tmp_path / "compare"
    p = subprocess.run([sys.executable, *COMPARE.program, *COMPARE.argv(fresh, quiet=True)], cwd=ROOT,
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode in COMPARE.ok_codes, p.stdout[-3000:] + p.stderr[-3000:]
    diffs = records.differences(COMMITTED, fresh)
    assert not diffs, ("the committed compare report is stale (regenerate with `crossdem reports --only "
                       "compare`):\n" + "\n".join(diffs[:30]))


def _report_copy(tmp_path: Path) -> Path:
    """The committed compare report, or (before it is committed) a small one of the same shape."""
    d = tmp_path / "a"
    if (COMMITTED / "verdicts.csv").exists():
        shutil.copytree(COMMITTED, d)
        return d
    d.mkdir()
    (d / "verdicts.csv").write_text(
        "kind,branch,quantity,engines,values,difference,tolerance,passed,note\n"
        "same-start,phi30,peak_stress_ratio,reference/yade,2.734 / 2.731,0.0011,0.02,,single packing\n"
        "energy,phi30,energy balance error,yade,3.10e-04,0.00031,0.01,True,\n")
    (d / "report.md").write_text("# biaxial46: engines agree\n\n| kind | values | wall time (s) |\n|---|---|---|\n"
                                 "| energy | 3.10e-04 | 1.25 |\n")
    return d


def _edit_a_number(path: Path, skip_lines: int) -> None:
    """Change the last digit of the first decimal number after the first ``skip_lines`` lines."""
    lines = path.read_text().splitlines(keepends=True)
    for k in range(skip_lines, len(lines)):
        m = re.search(r"\d\.\d+", lines[k])
        if m:
            i = m.end() - 1
            lines[k] = lines[k][:i] + str((int(lines[k][i]) + 1) % 10) + lines[k][i + 1:]
            path.write_text("".join(lines))
            return
    raise AssertionError(f"no number in {path}")


@pytest.mark.parametrize("name, skip", [("verdicts.csv", 1), ("report.md", 4)])
def test_one_edited_digit_in_a_copy_of_the_compare_report_is_caught(tmp_path, name, skip):
    a = _report_copy(tmp_path)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    assert records.differences(a, b) == []
    _edit_a_number(b / name, skip)
    diffs = records.differences(a, b)
    assert len(diffs) == 1 and diffs[0].startswith(f"{name} row"), diffs


def test_a_missing_figure_is_caught(tmp_path):
    a = _report_copy(tmp_path)
    (a / "divergence.png").write_bytes(b"png")
    b = tmp_path / "b"
    shutil.copytree(a, b)
    (b / "divergence.png").unlink()
    assert any("report files differ" in d for d in records.differences(a, b))


def test_wall_times_and_dates_are_masked_and_nothing_else():
    a = ("| engine | us/step | wall time (s) |\n|---|---|---|\n| yade | 197.9 | 3.81 |\n"
         "run at 2026-12-16 06:42:01 UTC, wall time 3.81 s, 19260 steps\n")
    b = ("| engine | us/step | wall time (s) |\n|---|---|---|\n| yade | 197.9 | 4.02 |\n"
         "run at 2026-12-17 10:00:00 UTC, wall time 4.02 s, 19260 steps\n")
    assert records.comparable_lines(a) == records.comparable_lines(b)
    c = b.replace("197.9", "197.8")
    assert records.comparable_lines(a) != records.comparable_lines(c)
    assert records.comparable_lines(a) != records.comparable_lines(b.replace("19260", "19261"))


# ----------------------------------------------------------------------------- the parts
def test_the_parts_run_in_the_order_of_record():
    assert [p.name for p in records.PARTS] == ["compare", "sweep", "stability", "verify", "bench"]


def test_the_verify_part_keeps_the_files_crossdem_verify_writes_and_its_exit_statuses(tmp_path):
    from crossdem import verify
    p = records.part("verify")
    assert p.argv(tmp_path, quiet=True) == ["verify", "--jobs", "1", "--out", str(tmp_path), "--quiet"]
    verify.write_tables([], {}, tmp_path)
    assert (tmp_path / p.main).exists()
    assert {f.suffix for f in tmp_path.iterdir()} <= set(records.KEEP_SUFFIXES)
    row = lambda status: {"status": status}  # noqa: E731
    for rows in ([row("PASS")], [row("PASS"), row("FAIL")], [row("REFUSED")]):      # a report is written
        assert verify.exit_code(rows) in p.ok_codes
    assert verify.exit_code([row("PASS"), row("NOT RUN")]) not in p.ok_codes           # a run failed


# ----------------------------------------------------------------------------- the regeneration
FAKE = """import os, pathlib, signal, sys, time
d, how = pathlib.Path(sys.argv[1]), sys.argv[2]
(d / "runs").mkdir(exist_ok=True)
(d / "runs" / "meta.json").write_text("{}")
(d / "table.csv").write_text("a,b\\n1,2\\n")
(d / "fig.png").write_bytes(b"\\x89PNG " + how.encode())
(d / "big.csv").write_text("x" * 1_000_001)
(d / "snap.vtk").write_text("vtk")
print("fake part running", flush=True)
if how == "interrupt":
    os.kill(os.getppid(), signal.SIGINT)
    time.sleep(60)
(d / "report.md").write_text("# report " + how + "\\n")
sys.exit(1 if how == "fail" else 0)
"""


def fake(how: str) -> records.Part:
    return records.Part("fake", "fake/one", "A fake report", "a test part", ("{work}", how), "report.md",
                        {0: "done"}, quiet_flag=None, program=("-c", FAKE))


def test_a_part_keeps_only_its_small_report_files_and_the_index_says_what_made_them(tmp_path):
    out, work = tmp_path / "reports", tmp_path / "work"
    code = records.regenerate(out, work, parts=(fake("v1"),), quiet=True)
    assert code == 0
    dest = out / "fake" / "one"
    assert sorted(f.name for f in dest.iterdir()) == ["fig.png", "report.md", "table.csv"]
    assert (work / "fake" / "big.csv").exists() and (work / "fake" / "runs" / "meta.json").exists()
    assert "fake part running" in (work / "fake.log").read_text()
    data = json.loads((out / "records.json").read_text())
    rec = data["parts"]["fake"]["record"]
    assert rec["status"] == "complete" and rec["exit"] == 0 and rec["files"]["report.md"] > 0
    assert any(x.startswith("big.csv") for x in rec["left_out"]) and any(x.startswith("snap.vtk")
                                                                         for x in rec["left_out"])
    assert rec["machine"]["cores"] >= 1 and rec["machine"]["cpu"] and rec["commit"]
    assert list(out.glob("**/*.tmp*")) == []


def test_a_failed_part_keeps_the_previous_report_and_the_index_says_so(tmp_path):
    out, work = tmp_path / "reports", tmp_path / "work"
    assert records.regenerate(out, work, parts=(fake("v1"),), quiet=True) == 0
    assert records.regenerate(out, work, parts=(fake("fail"),), quiet=True) == 1
    dest = out / "fake" / "one"
    assert (dest / "report.md").read_text() == "# report v1\n" and (dest / "fig.png").read_bytes().endswith(b"v1")
    data = json.loads((out / "records.json").read_text())["parts"]["fake"]
    assert data["record"]["status"] == "complete" and data["last_attempt"]["status"] == "failed"
    assert "exit status 1" in data["last_attempt"]["why"]
    assert list(out.glob("**/*.tmp*")) == []


def test_an_interrupted_part_stops_its_command_and_keeps_the_previous_report(tmp_path):
    out, work = tmp_path / "reports", tmp_path / "work"
    assert records.regenerate(out, work, parts=(fake("v1"),), quiet=True) == 0
    t0 = time.perf_counter()
    assert records.regenerate(out, work, parts=(fake("interrupt"),), quiet=True) == records.EXIT_INTERRUPTED
    assert time.perf_counter() - t0 < 30                     # the child (sleeping 60 s) was stopped
    assert (out / "fake" / "one" / "report.md").read_text() == "# report v1\n"
    assert json.loads((out / "records.json").read_text())["parts"]["fake"]["last_attempt"]["status"] == "interrupted"
    assert "last regeneration interrupted" in (out / "README.md").read_text()


def test_a_scratch_directory_that_is_not_ours_is_not_emptied(tmp_path):
    work = tmp_path / "work"
    (work / "fake").mkdir(parents=True)
    (work / "fake" / "precious.txt").write_text("keep")
    with pytest.raises(RuntimeError, match="not a scratch directory"):
        records.regenerate(tmp_path / "reports", work, parts=(fake("v1"),), quiet=True)
    assert (work / "fake" / "precious.txt").read_text() == "keep"


@pytest.mark.parametrize("args, msg", [(["--only", "compare,nope"], "--only"),
                                       (["--only", "verify,nope"], "stability, verify, bench"),
                                       (["--out", "runs/x", "--work", "runs/x/w"], "two separate directories")])
def test_bad_arguments_are_refused_before_anything_runs(capsys, monkeypatch, args, msg):
    monkeypatch.chdir(ROOT)
    assert main(["reports", *args]) == 2
    assert msg in capsys.readouterr().err
