"""Signals and children: SIGINT and SIGTERM mark a run 'interrupted' on every engine (the command line turns
SIGTERM into ``reference_dem.errors.Interrupted``), no engine process outlives the harness (the guard of
``adapters.external``: a parent-death signal, then its whole group killed), not even a SIGKILLed one; the
time limit kills the engine's whole group; a hung version query is cut short and asked once."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from adapters.external import Profile
from reference_dem import rundir
from reference_dem.errors import Interrupted
from tests.helpers import require
from tests.test_rundir import IMPACT, LONG, ROOT, _leftovers, _meta, _run, _wait_for, staging_meta

ENGINES = ("reference", "yade", "liggghts")


def live_processes_in(root: Path) -> list[str]:
    """Processes (not zombies) whose working directory is under ``root``: an engine run there, its guard, its
    children. From /proc (psutil is not a dependency)."""
    found = []
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            cwd = os.readlink(f"/proc/{pid}/cwd")
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if cwd.startswith(str(root)) and state != "Z":
            found.append(f"{pid} {state} {cmd[:120]}")
    return found


def engine_processes_in(root: Path) -> list[str]:
    """Those of ``live_processes_in`` that are the engine itself (not its guard)."""
    return [p for p in live_processes_in(root) if "crossdem guard" not in p]


def _start(engine: str, out: Path) -> subprocess.Popen:
    if engine != "reference":
        require(engine)
    return subprocess.Popen([sys.executable, "-m", "crossdem.cli", "run", IMPACT, "--engine", engine, "--out",
                             str(out), *LONG], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _started(engine: str, out: Path, p: subprocess.Popen):
    """Wait until the run writes (its meta.json in the staging directory) and, for an external engine, until
    the engine process runs."""
    _wait_for(lambda: staging_meta(out) or p.poll() is not None, "the run's meta.json")
    if engine != "reference":
        _wait_for(lambda: engine_processes_in(out.parent) or p.poll() is not None, f"the {engine} process")
    assert p.poll() is None, p.communicate()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.parametrize("engine", ENGINES)
def test_a_signal_marks_the_run_interrupted_and_leaves_no_engine(tmp_path, engine, sig):
    out = tmp_path / "run"
    p = _start(engine, out)
    try:
        _started(engine, out, p)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    meta = _meta(out)
    assert meta["status"] == "interrupted", meta.get("error")
    assert _leftovers(tmp_path) == []
    assert live_processes_in(tmp_path) == []          # the engine was killed before the command returned


@pytest.mark.parametrize("engine", ("yade", "liggghts"))
def test_sigkill_of_the_harness_kills_the_engine(tmp_path, engine):
    out = tmp_path / "run"
    p = _start(engine, out)
    try:
        _started(engine, out, p)
        assert engine_processes_in(tmp_path)
        p.kill()
        p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    _wait_for(lambda: not live_processes_in(tmp_path), "the engine to die with its harness", timeout=30)
    # the next run into the same directory takes the killed run's lock over and replaces its leftovers
    rc, _, err = _run(["run", IMPACT, "--out", str(out), "--quiet"])
    assert rc == 0 and "taking over the lock" in err, err
    assert _meta(out)["status"] == "complete" and _leftovers(tmp_path) == []


def _fake(bin_dir: Path, name: str, body: str) -> Path:
    bin_dir.mkdir(exist_ok=True)
    path = bin_dir / name
    path.write_text("#!/bin/sh\ncd \"$(dirname \"$0\")\"\n" + body)
    path.chmod(0o755)
    return path


def test_sigkill_of_the_harness_kills_a_silent_engine_and_its_children(tmp_path):
    """An engine that prints nothing (no SIGPIPE to end it when its reader is gone) and has a child of its
    own: both die with a SIGKILLed harness."""
    fake = _fake(tmp_path / "bin", "yade", 'case "$1" in --version) echo "Yade version: fake"; exit 0;; esac\n'
                 "sleep 1000 &\nsleep 1000\n")
    env = {**os.environ, "PATH": f"{fake.parent}{os.pathsep}{os.environ['PATH']}"}
    p = subprocess.Popen([sys.executable, "-m", "crossdem.cli", "run", IMPACT, "--engine", "yade", "--out",
                          str(tmp_path / "run"), "--quiet"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len([x for x in engine_processes_in(tmp_path / "bin") if "sleep" in x]) == 2
                  or p.poll() is not None, "the fake engine and its child")
        assert p.poll() is None
        p.kill()
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    _wait_for(lambda: not live_processes_in(tmp_path), "the engine to die with its harness", timeout=30)


def test_the_time_limit_kills_the_whole_group(tmp_path, monkeypatch):
    fake = _fake(tmp_path / "bin", "yade", 'case "$1" in --version) echo "Yade version: fake"; exit 0;; esac\n'
                 "sleep 1000 &\nsleep 1000\n")
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    out = tmp_path / "run"
    rc, _, err = _run(["run", IMPACT, "--engine", "yade", "--engine-opt", "timeout_s=1", "--out", str(out),
                       "--quiet"])
    assert rc == 1 and "timed out after 1 s" in err, err
    assert _meta(out)["status"] == "failed"
    assert live_processes_in(tmp_path) == []          # the engine and the child it started in the background


def test_a_hung_version_query_is_cut_and_asked_once(tmp_path):
    log = tmp_path / "bin" / "asked"
    fake = _fake(tmp_path / "bin", "hungengine", f'echo asked >> "{log}"\nsleep 1000 &\nsleep 1000\n')
    prof = Profile(str(fake), "a test engine", version_timeout_s=1.0)
    first = prof.version()
    assert first.startswith("unknown (version query timed out after 1 s)")
    assert live_processes_in(tmp_path / "bin") == []
    assert Profile(str(fake), "a test engine", version_timeout_s=1.0).version() == first
    assert log.read_text().splitlines() == ["asked"]          # asked once per executable, not once per run
    fake.write_text(fake.read_text().replace("sleep 1000 &\nsleep 1000\n", "echo v2\n"))   # a new executable
    assert Profile(str(fake), "a test engine").version() == "v2"


# ----------------------------------------------------------------------------- in-process
def test_an_interrupt_settles_every_run_still_running(tmp_path):
    """Whatever the engine, a run directory still 'running' when the run stops is marked (here: a body that
    leaves two runs 'running' and is interrupted)."""
    out = tmp_path / "run"

    def body(staging):
        for name in ("prepare", "b1"):
            (staging / name).mkdir()
            (staging / name / "meta.json").write_text(json.dumps({"status": "running"}))
        raise Interrupted("SIGTERM")
    with pytest.raises(Interrupted):
        rundir.run_in(out, body)
    assert {_meta(out / n)["status"] for n in ("prepare", "b1")} == {"interrupted"}
    assert _meta(out / "b1")["error"] == "interrupted (SIGTERM)" and _leftovers(tmp_path) == []


def test_sigterm_is_raised_as_interrupted_and_the_handlers_come_back():
    before = signal.getsignal(signal.SIGTERM)
    with rundir.interrupts_raised():
        with pytest.raises(Interrupted, match="SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        assert rundir.interrupt_requested()
    assert signal.getsignal(signal.SIGTERM) is before and not rundir.interrupt_requested()


def test_signals_are_held_off_during_the_swap():
    got = []
    with rundir.interrupts_raised():
        with pytest.raises(Interrupted):
            with rundir.deferred_signals():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)
                got.append("finished the critical part")
    assert got == ["finished the critical part"]
