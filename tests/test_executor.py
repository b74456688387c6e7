"""The executor (crossdem.executor): the same run directories, byte for byte, in this process, in a pool of
worker processes, on a dask LocalCluster and on separately started `dask scheduler` / `dask worker`
processes; a worker without the shared file system sends its run back as an archive; a killed worker's
task is rerun or reported and nothing incomplete looks complete; a task over the time limit is stopped;
a worker missing an engine refuses with the install hint; LIGGGHTS' hostfile reaches mpirun; several runs
at once run on one thread each unless CROSSDEM_THREADS is set."""
from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import tarfile
import threading
import time
from pathlib import Path

import pytest

from crossdem.executor import (NO_SHARED_ENV, SCRATCH_ENV, THREADS_ENV, Outcome, ProcessPool, Task, make_executor,
                               pack, remote_task, run_task, unpack)
from reference_dem.case import dump_toml, load_case, state_of_case
from reference_dem.errors import CaseError
from reference_dem.results import load_run
from tests.helpers import require

ROOT = Path(__file__).resolve().parent.parent
IMPACT = ROOT / "cases" / "two_disc_impact.toml"
DASK = str(Path(sys.executable).with_name("dask"))
# meta.json keys that differ between two runs of the same task: clock times and where the case text was read
VARYING = {"started", "finished", "wall_time_s", "wall_s", "elapsed_s", "step_time_us", "case_file", "engine_run"}
VARIANTS = {"dt1e-4": [], "dt5e-5": ["time.dt=5e-5"], "beta0": ["effects.dashpots.beta=0.0"]}
# two_disc_impact's discs drifting slowly apart (no contact, no neighbour rebuild): a reference run long enough
# to be caught running (a few seconds), and one far beyond a time limit
DRIFT = "particles.list=[{x=-0.010075, y=0.0, r=0.010, vx=-1e-6}, {x=0.010075, y=0.0, r=0.010, vx=1e-6}]"
LONG = [DRIFT, "stages.impact.duration=6000.0", "output.series_every=1000000", "output.snapshot_every=0"]
# (2e10 steps: minutes even on a fast machine, well within the estimate's 24 h at its 1.38 us per step bound)
VERY_LONG = [DRIFT, "stages.impact.duration=2000000.0", "output.series_every=1000000000",
             "output.snapshot_every=0"]

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::ResourceWarning",
                                        "ignore::pytest.PytestUnraisableExceptionWarning")


def impact_task(root: Path, name: str, overrides=(), **kw) -> Task:
    case = load_case(IMPACT, list(overrides))
    return Task(key=f"test/{name}", engine=kw.pop("engine", "reference"), case_text=dump_toml(case.raw),
                out=str(root / name), command=("crossdem", "test"), source=str(IMPACT), **kw)


def packing_task(root: Path) -> Task:
    """A case whose particles come from a state file beside it (``files``, named by its bare name)."""
    case = load_case(IMPACT)
    raw = dict(case.raw, particles={"packing": "state.json"})
    return Task(key="test/packing", engine="reference", case_text=dump_toml(raw), out=str(root / "packing"),
                files=(("state.json", json.dumps(state_of_case(case)).encode()),), command=("crossdem", "test"))


def batch(root: Path) -> list[Task]:
    return ([impact_task(root, n, ov) for n, ov in VARIANTS.items()] + [packing_task(root)]
            + [impact_task(root, "refused", engine="no_such_engine")])


def normal_meta(o):
    if isinstance(o, dict):
        return {k: normal_meta(v) for k, v in o.items() if k not in VARYING}
    if isinstance(o, list):
        return [normal_meta(v) for v in o]
    return o


def contents(d: Path) -> dict:
    """Every file of a run directory: bytes, meta.json without its clock times and case path."""
    out = {}
    for p in sorted(Path(d).rglob("*")):
        if p.is_file():
            rel = p.relative_to(d).as_posix()
            out[rel] = normal_meta(json.loads(p.read_text())) if p.name == "meta.json" else p.read_bytes()
    return out


def check_batch(outcomes: list[Outcome], tasks: list[Task]) -> None:
    assert [o.task.key for o in outcomes] == [t.key for t in tasks]          # in task order
    by = {o.task.key: o for o in outcomes}
    assert by["test/refused"].status == "refused" and "no_such_engine" in by["test/refused"].error
    for t in tasks:
        if t.key != "test/refused":
            assert by[t.key].status == "complete", by[t.key].error
            assert load_run(t.out).meta["status"] == "complete"       # strict: manifest, every table whole


def same_dirs(a: Path, b: Path, names) -> None:
    for n in names:
        ca, cb = contents(a / n), contents(b / n)
        assert ca.keys() == cb.keys(), n
        for rel in ca:
            assert ca[rel] == cb[rel], (n, rel)


NAMES = list(VARIANTS) + ["packing"]


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    root = tmp_path_factory.mktemp("jobs1")
    tasks = batch(root)
    with make_executor(1) as ex:
        check_batch(ex.run(tasks), tasks)
    return root


# ----------------------------------------------------------------------------- one task, the pieces
def test_a_task_names_its_case_and_engine_in_every_error(tmp_path):
    t = impact_task(tmp_path, "x", engine="no_such_engine")
    o = run_task(t)
    assert o.status == "refused" and o.error.startswith("test/x: no_such_engine on case 'two_disc_impact': ")
    assert not (tmp_path / "x").exists()
    bad = Task("test/bad", "reference", "[case\n", str(tmp_path / "bad"))
    assert run_task(bad).status == "refused"
    with pytest.raises(CaseError, match="jobs"):
        make_executor(0)


def test_an_archive_is_unpacked_whole_or_not_at_all(tmp_path, sequential):
    archive = pack(sequential / "dt1e-4")
    names = tarfile.open(fileobj=io.BytesIO(archive)).getnames()
    assert names[-1] == "meta.json"                           # the meta last: what makes the run complete
    unpack(archive, tmp_path / "copy")
    assert contents(tmp_path / "copy") == contents(sequential / "dt1e-4")
    with pytest.raises(Exception):
        unpack(archive[: len(archive) // 2], tmp_path / "copy")     # a cut archive: out stays as it was
    assert contents(tmp_path / "copy") == contents(sequential / "dt1e-4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy"]  # no staging directory, no lock left


def threads_seen(staging, metas):
    """A ``then``: the worker's CROSSDEM_THREADS while the run ran ('-': not set)."""
    (Path(staging) / "threads.txt").write_text(os.environ.get(THREADS_ENV) or "-")


def test_jobs_2_and_a_local_cluster_write_the_same_run_directories_as_jobs_1(tmp_path, sequential, monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    for name, (jobs, scheduler) in {"jobs2": (2, None), "local": (2, "local")}.items():
        root = tmp_path / name
        tasks = batch(root) + [impact_task(root, "threads", then=threads_seen)]
        with make_executor(jobs, scheduler) as ex:
            check_batch(ex.run(tasks), tasks)
        same_dirs(sequential, root, NAMES)
        assert not list(root.glob(".crossdem-probe-*"))
        assert (root / "threads" / "threads.txt").read_text() == "1", name     # several at once: one thread each


def test_a_worker_keeps_the_users_thread_count_and_one_run_at_a_time_keeps_every_core(tmp_path, monkeypatch):
    def remote(name, **kw):         # (no probe: run in a scratch directory, sent back as an archive)
        outcome, archive = remote_task(impact_task(tmp_path, name, then=threads_seen), **kw)
        assert outcome.ok, outcome.error
        unpack(archive, tmp_path / name)
    monkeypatch.delenv(THREADS_ENV, raising=False)
    remote("alone")                                                                 # (a LocalCluster of one)
    remote("several", single_thread=True)
    assert THREADS_ENV not in os.environ                                            # set for the task only
    monkeypatch.setenv(THREADS_ENV, "2")
    remote("user", single_thread=True)
    assert [(tmp_path / n / "threads.txt").read_text() for n in ("alone", "several", "user")] == ["-", "1", "2"]
    with make_executor(1) as ex:                                                    # --jobs 1: as before
        monkeypatch.delenv(THREADS_ENV)
        assert ex.run([impact_task(tmp_path, "jobs1", then=threads_seen)])[0].ok
    assert (tmp_path / "jobs1" / "threads.txt").read_text() == "-"


def where_it_ran(staging, metas):
    """A ``then``: the staging directory a run was written in, kept in the run (fix_paths leaves it alone)."""
    (Path(staging) / "where.txt").write_text(str(staging))


def test_a_worker_without_the_shared_file_system_sends_its_run_back_as_an_archive(tmp_path, monkeypatch,
                                                                                    sequential):
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv(NO_SHARED_ENV, "1")              # the workers (spawned now) do not see the probe
    monkeypatch.setenv(SCRATCH_ENV, str(scratch))
    root = tmp_path / "out"
    tasks = [impact_task(root, n, ov, then=where_it_ran) for n, ov in VARIANTS.items()] + [packing_task(root)]
    with ProcessPool(2) as ex:
        outcomes = ex.run(tasks)
    assert [o.status for o in outcomes] == ["complete"] * len(tasks)
    for n in VARIANTS:
        assert Path((root / n / "where.txt").read_text()).is_relative_to(scratch)    # written there, not here
        (root / n / "where.txt").unlink()
        text = (root / n / "meta.json").read_text()
        assert str(scratch) not in text and str(scratch) not in (root / n / "case.toml").read_text()
    same_dirs(sequential, root, NAMES)
    assert list(scratch.iterdir()) == []                 # the worker's scratch directories are gone


def test_a_worker_missing_an_engine_refuses_the_task_with_the_install_hint(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # the workers find no yade
    tasks = [impact_task(tmp_path, "yade", engine="yade"), impact_task(tmp_path, "ref")]
    with ProcessPool(2) as ex:
        yade, ref = ex.run(tasks)
    assert yade.status == "refused" and "install it with" in yade.error and "on worker" in yade.error
    assert "test/yade: yade on case 'two_disc_impact'" in yade.error
    assert ref.status == "complete"
    assert not (tmp_path / "yade").exists()


def test_a_task_over_the_time_limit_is_stopped_and_reported_the_rest_goes_on(tmp_path):
    tasks = [impact_task(tmp_path, "long", VERY_LONG), impact_task(tmp_path, "short")]
    with ProcessPool(2, timeout_s=10.0) as ex:
        long, short = ex.run(tasks)
    assert long.status == "failed" and "timed out after 10 s" in long.error and "test/long" in long.error
    assert short.status == "complete"
    deadline = time.monotonic() + 30
    while (tmp_path / "long.lock").exists() and time.monotonic() < deadline:   # (settling after the SIGTERM)
        time.sleep(0.2)
    meta = json.loads((tmp_path / "long" / "meta.json").read_text()) if (tmp_path / "long").exists() else {}
    assert meta.get("status") != "complete"


def test_an_interrupted_pool_batch_stops_its_runs_and_leaves_nothing_that_looks_complete(tmp_path):
    from reference_dem.rundir import interrupts_raised
    tasks = [impact_task(tmp_path, "a", VERY_LONG), impact_task(tmp_path, "b", VERY_LONG),
             impact_task(tmp_path, "c")]

    def ctrl_c():                       # once both runs are being written: SIGINT to this process only
        deadline = time.monotonic() + 120
        while len([p for p in tmp_path.glob(".[ab].tmp*") if p.is_dir()]) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        os.kill(os.getpid(), signal.SIGINT)
    threading.Thread(target=ctrl_c, daemon=True).start()
    with pytest.raises(KeyboardInterrupt), interrupts_raised(), ProcessPool(2) as ex:
        ex.run(tasks)
    for n in ("a", "b"):                # interrupted and settled by the workers, not complete
        assert json.loads((tmp_path / n / "meta.json").read_text())["status"] == "interrupted"
    assert not (tmp_path / "c").exists()                                # never started
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name or p.name.endswith(".lock")]


# ----------------------------------------------------------------------------- separate dask processes
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dask_processes(tmp_path: Path, n: int, env: dict | None = None):
    """`dask scheduler` and ``n`` `dask worker` processes on 127.0.0.1, each in its own working directory and
    session; all their process groups killed at the end. Yields (address, {worker pid: directory})."""
    from distributed import Client
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []

    def start(args, cwd: Path, extra=None):
        cwd.mkdir(parents=True, exist_ok=True)
        log = open(cwd / "log.txt", "wb")
        procs.append(subprocess.Popen([DASK, *args], cwd=cwd, stdout=log, stderr=subprocess.STDOUT,
                                      env={**os.environ, **(extra or {})}, start_new_session=True))
        log.close()
    try:
        start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], tmp_path / "scheduler")
        dirs = {}
        for k in range(n):
            cwd = tmp_path / f"worker{k}"
            start(["worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                   "--local-directory", str(cwd)], cwd, {**(env or {}), SCRATCH_ENV: str(cwd)})
            dirs[procs[-1].pid] = cwd
        with Client(address, timeout=60) as c:
            c.wait_for_workers(n, timeout=120)
        yield address, dirs
    finally:
        for p in procs:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=15)


def test_separate_dask_scheduler_and_workers_without_a_shared_file_system(tmp_path, sequential):
    with dask_processes(tmp_path / "cluster", 2, {NO_SHARED_ENV: "1"}) as (address, dirs):
        root = tmp_path / "out"
        tasks = batch(root)
        with make_executor(scheduler=address) as ex:
            check_batch(ex.run(tasks), tasks)
    same_dirs(sequential, root, NAMES)
    for cwd in dirs.values():                     # the workers kept nothing of the runs
        assert not list(cwd.glob("crossdem-*"))


def test_killing_a_worker_during_a_batch_reruns_its_task_and_nothing_incomplete_looks_complete(tmp_path):
    with dask_processes(tmp_path / "cluster", 2) as (address, dirs):
        root = tmp_path / "out"
        tasks = [impact_task(root, "long_a", LONG), impact_task(root, "long_b", LONG)]
        outcomes: list = []
        with make_executor(scheduler=address) as ex:
            th = threading.Thread(target=lambda: outcomes.extend(ex.run(tasks)))
            th.start()
            pid, deadline = None, time.monotonic() + 120
            while pid is None and time.monotonic() < deadline:        # a run being written in place
                staging = [p for p in root.glob(".long_*.tmp*") if p.is_dir()] if root.is_dir() else []
                pid = int(staging[0].name.rsplit(".tmp", 1)[1]) if staging else None
                time.sleep(0.1)
            assert pid is not None, "no run started"
            os.killpg(os.getpgid(pid), signal.SIGKILL)            # the worker (and its nanny) die mid-run
            th.join(600)
        assert not th.is_alive()
    assert [o.task.key for o in outcomes] == ["test/long_a", "test/long_b"]
    for o in outcomes:
        assert o.status in ("complete", "lost"), o.error
        d = Path(o.task.out)
        meta = json.loads((d / "meta.json").read_text()) if (d / "meta.json").exists() else {}
        assert (meta.get("status") == "complete") == (o.status == "complete")
        if o.status == "complete":
            load_run(d)
    assert not [p for p in root.iterdir() if ".tmp" in p.name]          # the rerun cleared the dead run's staging


# ----------------------------------------------------------------------------- LIGGGHTS across machines
def test_the_hostfile_option_reaches_mpirun_and_a_missing_one_is_named(tmp_path):
    from adapters import check_engine_options
    from adapters.liggghts import LiggghtsAdapter
    hosts = tmp_path / "hosts"
    hosts.write_text("localhost slots=2\n")
    prof = LiggghtsAdapter().profile(np=2, hostfile=str(hosts))
    assert prof.prefix[0] == "mpirun" and prof.prefix[prof.prefix.index("--hostfile") + 1] == str(hosts.resolve())
    assert check_engine_options("liggghts", {"hostfile": str(hosts)})
    with pytest.raises(CaseError, match="hostfile"):
        LiggghtsAdapter().profile(np=2, hostfile=str(tmp_path / "missing"))


def test_a_hostfile_naming_this_machine_runs_a_two_rank_liggghts_case(tmp_path):
    require("liggghts")
    require("mpirun", "openmpi-bin")
    hosts = tmp_path / "hosts"
    hosts.write_text("localhost slots=2\n")
    task = impact_task(tmp_path, "mpi", engine="liggghts", options=(("hostfile", str(hosts)), ("np", 2)))
    serial = impact_task(tmp_path, "serial", engine="liggghts")
    with make_executor(1) as ex:
        mpi, ser = ex.run([task, serial])
    assert mpi.status == "complete", mpi.error
    assert ser.status == "complete", ser.error
    run = load_run(tmp_path / "mpi")
    assert "--hostfile" in run.meta["engine_run"]["command"]
    assert "on 2 procs" in (tmp_path / "mpi" / "engine" / "stdout.txt").read_text()     # two MPI ranks ran it
    a, b = run.particles, load_run(tmp_path / "serial").particles
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    assert (abs(a[["x", "y"]].to_numpy() - b[["x", "y"]].to_numpy()) <= 1e-12).all()
