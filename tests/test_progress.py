"""Progress (crossdem/progress.py) from every engine: the reference's chunks, YADE's and LIGGGHTS' own
progress lines read while they run (adapters/external.py), the batch counter of the batch commands,
quiet off a terminal and with --quiet; and an engine's whole process group killed on time-out and
interrupt. Deterministic: the clock is injected, nothing sleeps to wait for a refresh."""
import io
import json
import os
import sys
from pathlib import Path

import pytest

from adapters import get_adapter
from adapters.external import PROGRESS_TAG, Profile, ProgressRelay, progress_fields
from crossdem.cli import main
from crossdem.progress import Batch, RunLine, duration
from reference_dem.case import case_from_dict
from reference_dem.errors import EngineFailedError
from reference_dem.progress import Progress
from reference_dem.stages import plan_stages
from tests.engine_cases import head_on, stages_case
from tests.helpers import require

CASES = Path(__file__).parent.parent / "cases"


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


class Clock:
    """A clock the test moves by hand."""

    def __init__(self, t=0.0):
        self.t = t

    def __call__(self):
        return self.t


class Sim:
    def __init__(self, t=0.0, ke=float("nan")):
        self.t, self.ke = t, ke

    def kinetic_energy(self):
        return self.ke


class Recorder(Progress):
    """Every call, in order."""

    def __init__(self):
        self.calls = []

    def step(self, sim, stage, done, total):
        self.calls.append(("step", stage.name, done, total, sim.t))

    def warn(self, message):
        self.calls.append(("warn", message))

    def stage_done(self, sim, stage, reason):
        self.calls.append(("stage_done", stage.name, reason, sim.t))


def stages_of(case_dict):
    return [p.stage for p in plan_stages(case_from_dict(case_dict))]


# ----------------------------------------------------------------------------- the line
def test_the_line_is_redrawn_at_most_once_a_second_of_its_clock():
    clock, term = Clock(), Terminal()
    line = RunLine(term, clock=clock)
    stage = stages_of(head_on())[0]
    drawn = []
    for t, done in ((0.0, 10), (0.5, 20), (0.99, 30), (1.0, 40), (1.5, 50), (1.99, 60), (2.1, 70), (2.2, 500)):
        clock.t = t
        before = term.getvalue()
        line.step(Sim(t * 1e-3), stage, done, 500)
        if term.getvalue() != before:
            drawn.append(done)
    assert drawn == [10, 40, 70]          # at 0, 1.0 and 2.1 s: never two draws less than a second apart
    assert "\n" not in term.getvalue()    # redrawn in place


def test_the_line_shows_stage_steps_simulated_time_elapsed_and_what_is_left():
    clock, term = Clock(), Terminal()
    line = RunLine(term, clock=clock)
    stage, = stages_of(head_on())
    clock.t = 2.0                                   # the first chunk (with its compilation): no estimate yet
    line.step(Sim(0.001), stage, 10, 500)
    assert "left" not in term.getvalue()
    clock.t = 10.0
    line.step(Sim(0.01, 2.5e-3), stage, 100, 500)
    text = term.getvalue()
    assert "[run] step 100/500 ( 20.0 %)" in text and "t = 0.01 s" in text and "KE = 2.500e-03 J" in text
    assert "10 s elapsed, ~36 s left in the stage" in text          # 8 s for 90 steps, 400 to go
    clock.t = 12.0
    line.stage_done(Sim(0.05), stage, "duration")
    last = term.getvalue().split("\r")[-1]              # drawn over the line, padded to erase it, then a newline
    assert last.rstrip() == "[run] ended at t = 0.05 s after duration (12 s)" and last.endswith(" \n")
    with_criteria = stages_of(stages_case())[0]
    clock.t = 20.0
    line.step(Sim(0.0), with_criteria, 0, 2000)
    clock.t = 21.0
    line.step(Sim(0.1), with_criteria, 100, 2000)
    assert "at most ~" in term.getvalue()                 # a stage with criteria may end sooner
    assert "KE" not in term.getvalue().splitlines()[-1]    # an engine that does not stream it: not shown


def test_durations_read_as_people_write_them():
    assert [duration(x) for x in (0.4, 41, 125, 3780, float("nan"))] == ["0 s", "41 s", "2 min 05 s", "1 h 03 min",
                                                                          "?"]


def test_nothing_is_written_off_a_terminal_or_when_quiet():
    stage, = stages_of(head_on())
    for stream, quiet in ((io.StringIO(), False), (Terminal(), True)):
        line = RunLine(stream, quiet=quiet, clock=Clock())
        line.step(Sim(), stage, 1, 2)
        line.warn("something")
        line.stage_done(Sim(), stage, "duration")
        batch = Batch(3, stream, quiet=quiet, clock=Clock())
        with batch.start("a") as item:
            item.step(Sim(), stage, 1, 2)
        assert stream.getvalue() == ""
    always = io.StringIO()
    RunLine(always, warn_always=True).warn("a stage ended on its duration")   # crossdem run's warnings
    assert "warning: a stage ended on its duration" in always.getvalue()


# ----------------------------------------------------------------------------- the batch
def test_the_batch_counts_runs_and_estimates_what_is_left_from_the_runs_that_ran():
    clock, term = Clock(), Terminal()
    batch = Batch(4, term, clock=clock)
    with batch.start("reference phi30"):
        clock.t = 10.0
    batch.skip()                                        # a reused run: counted, no time
    item = batch.start("yade phi30")
    assert term.getvalue().splitlines() == ["[1/4] reference phi30 ... 0 s elapsed",
                                            "[3/4] yade phi30 ... 10 s elapsed, ~20 s left"]
    stage, = stages_of(head_on())
    clock.t = 11.0
    item.step(Sim(), stage, 5, 10)
    assert term.getvalue().split("\n")[-1].startswith("\r    [run] step 5/10")     # the run's line, indented
    clock.t = 40.0
    item.finish()
    item.finish()                                       # once only
    assert (batch.started, batch.finished, batch.durations) == (3, 3, [10.0, 30.0])
    assert batch.timing() == "40 s elapsed, ~20 s left"   # mean 20 s x 1 run to go
    batch.start("one more than planned")
    batch.start("and another")
    assert batch.counter() == "[5/5]"                   # the total grows rather than overflowing


def test_compare_counts_a_reused_run_as_done(tmp_path):
    from crossdem.compare import run_or_reuse
    case = case_from_dict(head_on())
    clock, term = Clock(), Terminal()
    batch = Batch(2, term, clock=clock)
    run_or_reuse(case, "reference", tmp_path / "run", log=lambda *a: None, batch=batch)
    run_or_reuse(case, "reference", tmp_path / "run", log=lambda *a: None, batch=batch)
    assert (batch.started, batch.finished, len(batch.durations)) == (2, 2, 1)
    assert "[1/2] reference head_on" in term.getvalue() and "[run] ended at" in term.getvalue()


# ----------------------------------------------------------------------------- the engines
def test_crossdem_run_draws_the_reference_progress_on_a_terminal_only(tmp_path, monkeypatch, capsys):
    case = str(CASES / "two_disc_impact.toml")
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert main(["run", case, "--out", str(tmp_path / "a")]) == 0
    text = term.getvalue()
    assert "] step " in text and " elapsed" in text and "] ended at t = " in text
    quiet = Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    assert main(["run", case, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert quiet.getvalue() == ""
    monkeypatch.undo()
    assert main(["run", case, "--out", str(tmp_path / "c")]) == 0
    assert "step" not in capsys.readouterr().err          # pytest's stderr is not a terminal


def test_progress_lines_are_parsed_and_their_echo_is_not():
    assert progress_fields(f"{PROGRESS_TAG} 1 50 200 1050") == (1, 50, 200, 1050, None)
    assert progress_fields(f"{PROGRESS_TAG} 1 200 200 1200 1") == (1, 200, 200, 1200, True)
    assert progress_fields(f'print "{PROGRESS_TAG} 1 ${{dn}} 200 ${{stepnow}}"') is None   # LIGGGHTS' echo
    assert progress_fields(f"{PROGRESS_TAG} 1 x 200 5") is None
    assert progress_fields("Step Atoms c_red[1]") is None


def test_the_relay_gives_the_reference_reasons_and_warning():
    d = stages_case()
    d["stages"][0]["on_timeout"] = "warn"
    case = case_from_dict(d)
    rec = Recorder()
    relay = ProgressRelay(case, rec)
    plans = plan_stages(case)
    for line in (f"{PROGRESS_TAG} 0 0 {plans[0].steps} 0", f"{PROGRESS_TAG} 0 100 {plans[0].steps} 100",
                 "some engine chatter", f"{PROGRESS_TAG} 0 {plans[0].steps} {plans[0].steps} {plans[0].steps} 0",
                 f"{PROGRESS_TAG} 1 30 {plans[1].steps} {plans[0].steps + 30} 1", f"{PROGRESS_TAG} 9 1 2 3"):
        relay(line)
    kinds = [c[0] for c in rec.calls]
    assert kinds == ["step", "step", "step", "warn", "stage_done", "step", "stage_done"]
    assert rec.calls[1] == ("step", "settle", 100, plans[0].steps, pytest.approx(100 * case.dt))
    assert rec.calls[4][2] == plans[0].timeout_reason() and rec.calls[6][2] == plans[1].met_reason()
    assert "without meeting" in rec.calls[3][1]


def _engine_progress(engine, tmp_path):
    rec = Recorder()
    out = tmp_path / engine
    get_adapter(engine).run(case_from_dict(stages_case()), out, progress=rec)
    meta = json.loads((out / "meta.json").read_text())
    return rec.calls, meta


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_an_external_engine_feeds_the_progress_as_it_runs(tmp_path, engine):
    """The stage names, steps and reasons of the engine's own lines, read while it runs, are the run's."""
    require(engine)
    calls, meta = _engine_progress(engine, tmp_path)
    steps = [c for c in calls if c[0] == "step"]
    ends = [c for c in calls if c[0] == "stage_done"]
    assert [(c[1], c[2]) for c in ends] == [(st["name"], st["reason"]) for st in meta["stages"]]
    plans = plan_stages(case_from_dict(stages_case()))
    for st, plan in zip(meta["stages"], plans):
        mine = [c for c in steps if c[1] == st["name"]]
        assert mine[0][2] == 0 and mine[-1][2] == st["steps"]       # from the stage's start to its end
        assert all(c[3] == plan.steps for c in mine)
    assert ends[-1][3] == pytest.approx(meta["t_end"])
    stdout = (tmp_path / engine / "engine" / "stdout.txt").read_text()
    assert stdout.count(f"\n{PROGRESS_TAG} ") >= len(steps) - 1     # still written to stdout.txt as it came


@pytest.mark.parametrize("engine", ["yade", "liggghts"])
def test_an_external_engine_draws_the_line_on_a_terminal(tmp_path, engine):
    require(engine)
    term = Terminal()
    get_adapter(engine).run(case_from_dict(head_on()), tmp_path / engine, progress=RunLine(term))
    text = term.getvalue()
    assert "[run] step 0/500" in text and "[run] ended at t = 0.05 s after duration" in text


# ----------------------------------------------------------------------------- no engine outlives the harness
ENGINE_SCRIPT = """#!/bin/sh
# an 'engine' that starts a grandchild and runs on: both must die with the harness's time-out
echo $$ > group.txt
sleep 300 &
echo $! > grandchild.txt
echo "crossdem-progress 0 0 10 0"
echo "started"
{tail}
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"       # a zombie is dead
    except (FileNotFoundError, ProcessLookupError):
        return False


def _group_alive(pgid: int) -> bool:
    pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    members = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(pid)
    return bool(members)


def _all_dead(group: int, grandchild: int) -> bool:
    """Whether the grandchild and every process of the group are gone (SIGKILL is delivered asynchronously:
    waited for, up to 10 s; a survivor of sleep 300 would still be there)."""
    import time
    for _ in range(200):
        if not _alive(grandchild) and not _group_alive(group):
            return True
        time.sleep(0.05)
    return False


def _engine(tmp_path, tail):
    exe = tmp_path / "fake_engine.sh"
    exe.write_text(ENGINE_SCRIPT.format(tail=tail))
    exe.chmod(0o755)
    work = tmp_path / "work"
    work.mkdir()
    return Profile(str(exe), "(a test script)", timeout_s=2.0), work


def _pids(work):
    return int((work / "group.txt").read_text()), int((work / "grandchild.txt").read_text())


def test_a_time_out_kills_the_engine_and_its_grandchild(tmp_path):
    prof, work = _engine(tmp_path, "sleep 300")
    lines = []
    with pytest.raises(EngineFailedError) as e:
        prof.run([], work, on_line=lines.append)
    assert "timed out after 2 s" in str(e.value)            # EngineFailedError's message as before
    assert "stdout tail:\ncrossdem-progress 0 0 10 0\nstarted" in str(e.value)
    group, grandchild = _pids(work)
    assert group != os.getpgid(0)                          # its own process group
    assert _all_dead(group, grandchild)
    assert lines == ["crossdem-progress 0 0 10 0", "started"]
    assert (work / "stdout.txt").read_text() == "crossdem-progress 0 0 10 0\nstarted\n"


def test_an_interrupt_kills_the_engine_and_its_grandchild(tmp_path):
    prof, work = _engine(tmp_path, "sleep 300")

    def interrupt(line):
        if line == "started":
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        prof.run([], work, on_line=interrupt)
    group, grandchild = _pids(work)
    assert _all_dead(group, grandchild)


def test_an_engine_that_exits_leaves_nothing_behind(tmp_path):
    prof, work = _engine(tmp_path, "exit 0")
    info = prof.run([], work)
    assert info["exit_code"] == 0
    group, grandchild = _pids(work)
    assert _all_dead(group, grandchild)


def test_the_bench_counts_its_measurements():
    from crossdem.bench import measurements
    # effects; compression (reference); whole process (cold, warm); scaling per N (reference)
    assert measurements(["reference"], [1000, 10000], dense=False) == 1 + 1 + 2 + 2
    assert measurements(["reference"], [1000], dense=True) == 1 + 1 + 2 + 1 + 1


def test_the_stability_suite_counts_its_cells_on_a_terminal(tmp_path):
    from crossdem import stability as S
    suite = CASES / "hard"
    term = Terminal()
    S.run_suite(tmp_path / "st", S.suite_cases(suite, "08b"), ["reference"], stream=term)
    assert "[1/1] 08b_wall_overlap_beyond_tolerance on reference ... 0 s elapsed" in term.getvalue()
