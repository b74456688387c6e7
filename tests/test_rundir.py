"""Run directories (``reference_dem.rundir``, ``adapters.run_into``): one writer at a time (a lock beside the
directory; a killed writer's lock is taken over), written beside and swapped in whole (a failed rerun leaves
nothing of the older run), a bad ``--out`` refused before anything runs, a full disk a one-line 'failed'."""
from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from adapters import run_into
from crossdem.cli import main
from reference_dem import rundir
from reference_dem.case import case_from_dict
from reference_dem.errors import CaseError, EngineFailedError
from reference_dem.results import load_run

ROOT = Path(__file__).resolve().parents[1]
IMPACT = str(ROOT / "cases" / "two_disc_impact.toml")
# a long impact run: many steps, almost no output (for a run that is still going when it is looked at)
LONG = ["--set", "stages.impact.duration=200000.0", "--set", "output.series_every=1000000",
        "--set", "output.snapshot_every=0", "--force", "--quiet"]


def _run(args):
    """crossdem.cli.main in-process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(args)
    return rc, out.getvalue(), err.getvalue()


def _meta(d: Path) -> dict:
    return json.loads((d / "meta.json").read_text())


def _leftovers(parent: Path) -> list[str]:
    """What a run must not leave beside or in its directory: staging dirs, locks, temporary files."""
    bad = [p.name for p in parent.iterdir() if ".tmp" in p.name or p.name.endswith(".lock")]
    return bad + [str(p) for p in parent.rglob("*") if ".tmp" in p.name]


def _crossdem(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "crossdem.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(cond, what: str, timeout: float = 120.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _lock_holder(out: Path) -> dict | None:
    try:
        return json.loads(rundir.lock_path(out).read_text()) or None
    except (OSError, ValueError):
        return None


def staging_meta(out: Path) -> Path | None:
    """The meta.json of the run being written into ``out`` (its staging directory), once it exists."""
    return next(iter(out.parent.glob(f".{out.name}.tmp*/meta.json")), None)


def tiny_branch_case(fail_b1: bool = False):
    """Two discs in a box: a main stage that saves its state, branches b1 and b2 (b1 fails on request: a
    criterion it cannot meet with on_timeout = fail)."""
    b1_stage = {"name": "go", "duration": 0.002}
    if fail_b1:
        b1_stage.update(until={"kinetic_energy_below": 1e-30}, check_every=5, on_timeout="fail")
    walls = [{"name": "bottom", "point": [0.0, 0.0], "normal": [0.0, 1.0]},
             {"name": "top", "point": [0.0, 0.1], "normal": [0.0, -1.0]},
             {"name": "left", "point": [0.0, 0.0], "normal": [1.0, 0.0]},
             {"name": "right", "point": [0.1, 0.0], "normal": [-1.0, 0.0]}]
    return case_from_dict({
        "case": {"name": "tiny"}, "geometry": {"thickness": 0.01}, "material": {"density": 1000.0},
        "walls": walls, "effects": {"normal_spring": {"kn": 1e3}, "dashpots": {"beta": 1e-3}},
        "time": {"dt": 1e-4}, "output": {"series_every": 5, "snapshot_every": 10},
        "particles": {"list": [{"x": 0.03, "y": 0.05, "r": 0.01, "vx": 0.1}, {"x": 0.07, "y": 0.05, "r": 0.01}]},
        "stages": [{"name": "prep", "duration": 0.002, "save_state": True}],
        "branches": [{"name": "b1", "stages": [b1_stage]},
                     {"name": "b2", "stages": [{"name": "go", "duration": 0.002}]}]})


# ----------------------------------------------------------------------------- staging and swap
def test_a_failed_rerun_replaces_the_old_directory_whole(tmp_path):
    out = tmp_path / "run"
    run_into("reference", tiny_branch_case(), out, command=["test", "first"])
    assert {_meta(out / n)["status"] for n in ("prepare", "b1", "b2")} == {"complete"}
    (out / "summary.md").write_text("a report of the first run\n")          # what a report would leave
    first_started = _meta(out / "prepare")["started"]
    with pytest.raises(EngineFailedError):
        run_into("reference", tiny_branch_case(fail_b1=True), out, command=["test", "second"])
    assert sorted(p.name for p in out.iterdir()) == ["b1", "initial_state.json", "prepare"]   # no b2, no summary
    assert _meta(out / "prepare")["status"] == "complete"
    assert _meta(out / "prepare")["command"] == ["test", "second"]
    assert _meta(out / "prepare")["started"] >= first_started
    assert _meta(out / "b1")["status"] == "failed" and _meta(out / "b1")["error"]
    assert _leftovers(tmp_path) == []


def test_branch_runs_record_the_final_paths_not_the_staging_ones(tmp_path):
    out = tmp_path / "run"
    run_into("reference", tiny_branch_case(), out)
    state = str((out / "initial_state.json").resolve())
    for b in ("b1", "b2"):
        assert _meta(out / b)["case"]["particles"]["packing"] == state
        assert f'"{state}"' in (out / b / "case.toml").read_text()
        assert ".tmp" not in (out / b / "meta.json").read_text() + (out / b / "case.toml").read_text()
        assert load_run(out / b).meta["status"] == "complete"        # its manifest matches the rewritten files
    assert Path(state).is_file()


def test_the_old_run_stays_whole_until_the_swap(tmp_path):
    out = tmp_path / "run"
    run_into("reference", tiny_branch_case(), out, command=["old"])
    seen = []

    class Look:                                   # a progress listener that looks at out while the rerun runs
        def step(self, sim, stage, done, total):
            seen.append((_meta(out / "b2")["status"], tuple(_meta(out / "prepare")["command"])))

        def warn(self, message):
            pass

        def stage_done(self, sim, stage, reason):
            pass
    run_into("reference", tiny_branch_case(), out, command=["new"], progress=Look())
    assert seen and set(seen) == {("complete", ("old",))}
    assert _meta(out / "prepare")["command"] == ["new"]


def test_leftovers_of_a_killed_run_are_removed(tmp_path):
    out = tmp_path / "run"
    (tmp_path / ".run.tmp999999").mkdir()                     # the staging directory of a SIGKILLed run
    (tmp_path / ".run.tmp999999" / "meta.json").write_text('{"status": "running"}')
    rc, _, err = _run(["run", IMPACT, "--out", str(out), "--quiet"])
    assert rc == 0, err
    assert _meta(out)["status"] == "complete" and _leftovers(tmp_path) == []


def test_a_previous_directory_left_aside_mid_swap_is_put_back(tmp_path):
    out = tmp_path / "run"
    aside = tmp_path / ".run.tmp999999.old"
    aside.mkdir()
    (aside / "meta.json").write_text('{"status": "complete"}')
    rundir.recover(out)
    assert _meta(out) == {"status": "complete"} and not aside.exists()


# ----------------------------------------------------------------------------- the lock
def test_a_second_writer_is_refused_naming_the_first(tmp_path):
    out = tmp_path / "run"
    first = _crossdem("run", IMPACT, "--out", str(out), *LONG)
    try:
        holder = _wait_for(lambda: (_lock_holder(out) or {}).get("pid") == first.pid and _lock_holder(out),
                           "the first run's lock")
        rc, _, err = _run(["run", IMPACT, "--out", str(out), "--quiet"])
        assert rc == 2
        assert f"pid {first.pid}" in err and "being written by another run" in err and "crossdem" in err, err
        assert holder["host"] in err and str(rundir.lock_path(out)) in err
        assert _lock_holder(out)["pid"] == first.pid                # the refused run took nothing
        _wait_for(lambda: staging_meta(out), "the first run's meta.json")
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=120)
    assert first.returncode == 130
    assert _meta(out)["status"] == "interrupted"


def test_the_lock_of_a_sigkilled_run_is_taken_over(tmp_path):
    out = tmp_path / "run"
    code = ("import os, sys; from reference_dem.rundir import RunLock; "
            "RunLock(__import__('pathlib').Path(sys.argv[1]), ['crossdem', 'run', 'killed']).acquire(); "
            "os.kill(os.getpid(), 9)")
    p = subprocess.run([sys.executable, "-c", code, str(out)], cwd=ROOT)
    assert p.returncode == -9
    stale = _lock_holder(out)
    assert stale and stale["command"] == ["crossdem", "run", "killed"]     # left behind, but no one holds it
    rc, _, err = _run(["run", IMPACT, "--out", str(out), "--quiet"])
    assert rc == 0, err
    assert "taking over the lock of a run that is gone" in err and f"pid {stale['pid']}" in err
    assert _meta(out)["status"] == "complete" and _leftovers(tmp_path) == []


def test_the_lock_is_exclusive_within_a_process_too(tmp_path):
    out = tmp_path / "run"
    a = rundir.RunLock(out, ["a"]).acquire()
    try:
        with pytest.raises(rundir.RunLockedError, match=f"pid {os.getpid()}"):
            rundir.RunLock(out, ["b"]).acquire()
    finally:
        a.release()
    b = rundir.RunLock(out, ["b"]).acquire()
    b.release()
    assert not rundir.lock_path(out).exists()


# ----------------------------------------------------------------------------- a bad --out
def test_out_that_is_a_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("not a directory\n")
    rc, _, err = _run(["run", IMPACT, "--out", str(f), "--quiet"])
    assert rc == 2 and "it is an existing file" in err and "Traceback" not in err
    assert f.read_text() == "not a directory\n" and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]
    rc, _, err = _run(["run", IMPACT, "--out", str(f / "sub"), "--quiet"])
    assert rc == 2 and f"{f} is an existing file" in err


def _read_only_mount() -> Path | None:
    for line in Path("/proc/mounts").read_text().splitlines():
        parts = line.split()
        if len(parts) > 3 and "ro" in parts[3].split(",") and Path(parts[1]).is_dir():
            return Path(parts[1])
    return None


def test_out_on_a_read_only_mount():
    mount = _read_only_mount()
    if mount is None:
        pytest.skip("no read-only mount on this machine")
    rc, _, err = _run(["run", IMPACT, "--out", str(mount / "crossdem-test-out"), "--quiet"])
    assert rc == 2 and "read-only" in err and "Traceback" not in err, err


def test_out_in_a_directory_that_cannot_be_written(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into any directory")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc, _, err = _run(["run", IMPACT, "--out", str(ro / "run"), "--quiet"])
    finally:
        ro.chmod(0o755)
    assert rc == 2 and "not writable" in err and list(ro.iterdir()) == []


def test_check_out_refuses_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "access", lambda *a, **k: False)
    with pytest.raises(CaseError, match="not writable"):
        rundir.check_out(tmp_path / "new" / "run")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- a full disk
def _full_disk_after(monkeypatch, calls: int):
    """RunWriter.series raises ENOSPC from its ``calls``-th call on (a disk that fills during the run)."""
    from reference_dem.results import RunWriter
    real, n = RunWriter.series, [0]

    def series(self, values):
        n[0] += 1
        if n[0] >= calls:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.dir / "series.csv"))
        return real(self, values)
    monkeypatch.setattr(RunWriter, "series", series)


def test_a_full_disk_fails_the_run_in_one_line(tmp_path, monkeypatch):
    out = tmp_path / "run"
    _full_disk_after(monkeypatch, 3)
    rc, _, err = _run(["run", IMPACT, "--out", str(out), "--quiet"])
    assert rc == 1 and "No space left on device" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    meta = _meta(out)
    assert meta["status"] == "failed" and "No space left on device" in meta["error"]
    assert _leftovers(tmp_path) == [] and str(tmp_path / ".run") not in err


def test_meta_that_cannot_be_written_swaps_nothing_in(tmp_path, monkeypatch):
    out = tmp_path / "run"
    rc, _, _ = _run(["run", IMPACT, "--out", str(out), "--quiet"])
    assert rc == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    _full_disk_after(monkeypatch, 3)
    real = Path.write_text

    def write_text(self, data, *a, **k):         # meta.json's temporary file: created, then the disk is full
        if self.name.startswith("meta.json.tmp") and '"running"' not in data:
            real(self, "")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return real(self, data, *a, **k)
    monkeypatch.setattr(Path, "write_text", write_text)
    rc, _, err = _run(["run", IMPACT, "--out", str(out), "--quiet"])
    assert rc == 1 and "could not be written" in err and "nothing was swapped in" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before        # out as it was
    assert _leftovers(tmp_path) == []


def test_atomic_writes_leave_no_temporary_file(tmp_path, monkeypatch):
    from reference_dem.fileio import atomic_json
    real = Path.write_text

    def write_text(self, data, *a, **k):
        real(self, "")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
    monkeypatch.setattr(Path, "write_text", write_text)
    with pytest.raises(OSError, match="No space left"):
        atomic_json(tmp_path / "meta.json", {"a": 1})
    assert list(tmp_path.iterdir()) == []


def test_a_file_size_limit_is_a_failed_run_not_a_traceback(tmp_path):
    """A real write error (EFBIG under RLIMIT_FSIZE, the closest to a full disk without root): one line."""
    import resource
    out = tmp_path / "run"
    warm = _run(["run", IMPACT, "--out", str(tmp_path / "warm"), "--quiet", "--set", "output.series_every=1"])
    assert warm[0] == 0                      # (the step kernel compiled and cached before the limit is set)

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000))
    p = subprocess.run([sys.executable, "-m", "crossdem.cli", "run", IMPACT, "--out", str(out), "--quiet",
                        "--set", "output.series_every=1"], cwd=ROOT, capture_output=True, text=True,
                       preexec_fn=limit, timeout=300)
    assert p.returncode == 1, p.stderr
    assert "File too large" in p.stderr and "Traceback" not in p.stderr, p.stderr
    meta = _meta(out)
    assert meta["status"] == "failed" and "File too large" in meta["error"]
    assert _leftovers(tmp_path) == []
