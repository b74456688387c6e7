"""One executor for the batches of compare, sweep, stability and stiffness: tasks in, run directories out.

A ``Task`` is one self-contained run (case text, engine, options, the files beside the case, its run
directory); it runs through ``adapters.run_into`` (lock, staging, swap) and ends as an ``Outcome``
(status 'complete' / 'failed' / 'interrupted' / 'refused' / 'lost', a one-line error naming the task,
case and engine, the metas). ``make_executor(jobs, scheduler)`` picks where tasks run: this process in
order (``jobs`` 1), a pool of ``jobs`` worker processes on this machine, or a dask.distributed cluster
(``scheduler``: 'local' starts a LocalCluster, else a scheduler's address; ``crossdem.executor_dask``).
Where outputs go: a worker that reads the probe file written beside ``task.out`` shares the file system
and writes in place; one that cannot runs into its own scratch directory and sends the run back as a tar
archive, unpacked here through the same lock, staging and swap (``unpack``: the meta.json files last, so
a half-unpacked run never looks complete). ``Executor.run`` gives every task's outcome, in task order.
Several runs at once (a pool, a dask cluster of more than one worker): each run's threaded kernel uses one
thread (``THREADS_ENV`` = 1 in the worker while the task runs, unless the worker's environment sets it; the
kernel's results do not depend on the count, and spinning OpenMP threads are slow on shared cores).
"""
from __future__ import annotations

import collections
import contextlib
import io
import multiprocessing
import os
import secrets
import shutil
import signal
import socket
import tarfile
import tempfile
import time
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

__all__ = ["NO_SHARED_ENV", "SCRATCH_ENV", "THREADS_ENV", "Executor", "InProcess", "Outcome", "ProcessPool", "Task",
           "make_executor", "pack", "remote_task", "run_task", "unpack"]

STATUSES = ("complete", "failed", "interrupted", "refused", "lost")
# a worker with this variable set (to anything but '' or '0') acts as if it shared no file system with the
# submitting side: it never sees the probe, runs in its scratch directory and sends the run back as an archive
NO_SHARED_ENV = "CROSSDEM_NO_SHARED_FS"
SCRATCH_ENV = "CROSSDEM_SCRATCH"        # where such a worker runs (default: the system's temporary directory)
THREADS_ENV = "CROSSDEM_THREADS"        # the threaded kernel's thread count (reference_dem.threads.thread_count)
RETRIES = 1                             # a task whose worker process died is run once more, then 'lost'
POLL_S = 1.0                            # how often a parallel batch looks at its time limits and workers
INTERRUPT_GRACE_S = 2.0                 # an interrupted batch's running tasks settle on their own, or are told to
INTERRUPT_WAIT_S = 60.0                 # how long an interrupted batch waits for its running tasks to settle


@dataclass(frozen=True)
class Task:
    """One run: ``case_text`` (``reference_dem.case.dump_toml(case.raw)``) on ``engine`` into ``out`` (absolute,
    on the submitting machine). ``options``: sorted (name, value) pairs, the engine options and ``run_into``'s
    keywords (force_dt); ``files``: (bare name, bytes) files the case text names (a packing), written beside
    it in the task's own directory; ``command``: meta.command; ``then(staging, metas)``: a picklable callable
    run before the swap; ``source``: the case file's path recorded in meta.case_file (and read against for
    relative names) when the task has no ``files``."""
    key: str
    engine: str
    case_text: str
    out: str
    options: tuple = ()
    files: tuple = ()
    command: tuple = ()
    then: Callable | None = None
    source: str = ""

    def case_name(self) -> str:
        try:
            return str(tomllib.loads(self.case_text)["case"]["name"])
        except (tomllib.TOMLDecodeError, KeyError, TypeError):
            return "?"

    def describe(self) -> str:
        """'<key>: <engine> on case '<name>'' (the start of every error line)."""
        return f"{self.key}: {self.engine} on case '{self.case_name()}'"


@dataclass
class Outcome:
    task: Task
    status: str                  # 'complete' | 'failed' | 'interrupted' | 'refused' | 'lost'
    error: str | None            # one line: what went wrong, naming the case and engine
    metas: dict | None           # {run name: meta} as adapters.run_into returns it

    @property
    def ok(self) -> bool:
        return self.status == "complete"


def one_line(text: str, limit: int = 400) -> str:
    lines = str(text).strip().splitlines()
    return (lines[0] if lines else "")[:limit]


def outcome_of(task: Task, status: str, why: str, metas=None) -> Outcome:
    return Outcome(task, status, f"{task.describe()}: {one_line(why)}", metas)


def status_of(e: BaseException) -> str:
    """'refused' for the errors raised before anything ran (bad case or options, an unsupported effect, a time
    step above the critical one, a missing engine, a locked directory); 'failed' for every other."""
    from reference_dem.errors import CaseError, EngineMissingError, TimeStepError, UnsupportedEffectError
    from reference_dem.rundir import RunLockedError
    refused = (CaseError, UnsupportedEffectError, TimeStepError, EngineMissingError, RunLockedError)
    return "refused" if isinstance(e, refused) else "failed"


# ----------------------------------------------------------------------------- one task, in this process
def _case(task: Task, home: Path | None):
    """The task's case: its text read with the source in ``home`` (where its files were written), or at
    ``task.source``."""
    from reference_dem.case import case_from_dict
    from reference_dem.errors import CaseError
    source = task.source
    if home is not None:
        for name, data in task.files:
            if Path(name).name != name or name in (".", "..", "case.toml"):
                raise CaseError("task file", name, "a bare file name other than case.toml")
            (home / name).write_bytes(data)
        source = str(home / "case.toml")
        (home / "case.toml").write_text(task.case_text)
    try:
        data = tomllib.loads(task.case_text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError("case text", task.case_text[:40], f"valid TOML ({e})") from None
    return case_from_dict(data, source=source)


def run_task(task: Task, out=None, progress=None) -> Outcome:
    """Run one task in this process into ``out`` (default ``task.out``): every failure becomes an Outcome
    (``status_of``); a KeyboardInterrupt (Ctrl-C, ``reference_dem.errors.Interrupted``) propagates, its run
    directory settled 'interrupted' by ``adapters.run_into``."""
    from adapters import run_into
    where = Path(out if out is not None else task.out)
    options = {k: v for k, v in task.options if k != "case_text"}
    home = Path(tempfile.mkdtemp(prefix="crossdem-case-")) if task.files else None
    try:
        case = _case(task, home)
        metas = run_into(task.engine, case, where, command=list(task.command) or None, then=task.then,
                         progress=progress, case_text=task.case_text, **options)
    except Exception as e:      # noqa: BLE001  (every failure of a task is its outcome; KeyboardInterrupt is not)
        return outcome_of(task, status_of(e), str(e))
    finally:
        if home is not None:
            shutil.rmtree(home, ignore_errors=True)
    bad = [(n, m) for n, m in metas.items() if not isinstance(m, dict) or m.get("status") != "complete"]
    if bad:
        name, meta = bad[0]
        st = meta.get("status") if isinstance(meta, dict) else None
        why = (meta.get("error") if isinstance(meta, dict) else None) or f"run '{name}' ended {st}"
        return outcome_of(task, st if st in STATUSES else "failed", f"run '{name}': {why}", metas)
    return Outcome(task, "complete", None, metas)


# ----------------------------------------------------------------------------- outputs: in place or archived
def write_probes(tasks) -> dict[str, tuple[str, str]]:
    """{directory: (probe path, token)}: one probe file with a random token beside the tasks' run directories
    (their parents), for workers to tell whether they share this file system (``shares``)."""
    probes = {}
    for t in tasks:
        parent = str(Path(t.out).parent)
        if parent in probes:
            continue
        token = secrets.token_hex(16)
        path = Path(parent) / f".crossdem-probe-{token}"
        try:
            Path(parent).mkdir(parents=True, exist_ok=True)
            path.write_text(token)
        except OSError:
            continue                    # (the task's own run refuses the place, naming it)
        probes[parent] = (str(path), token)
    return probes


def remove_probes(probes: dict) -> None:
    for path, _ in probes.values():
        with contextlib.suppress(OSError):
            os.unlink(path)


def shares(probe) -> bool:
    """Whether this process reads the probe the submitting side wrote (a shared file system)."""
    if probe is None or os.environ.get(NO_SHARED_ENV, "") not in ("", "0"):
        return False
    try:
        return Path(probe[0]).read_text() == probe[1]
    except OSError:
        return False


def pack(run: Path) -> bytes:
    """The run directory ``run`` as a gzip'd tar archive, its meta.json files last (the deepest first)."""
    paths = sorted(run.rglob("*"))
    metas = sorted((p for p in paths if p.name == "meta.json"), key=lambda p: (-len(p.parts), p))
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=1) as tar:
        for p in [p for p in paths if p.name != "meta.json"] + metas:
            tar.add(p, arcname=p.relative_to(run).as_posix(), recursive=False)
    return buf.getvalue()


def unpack(archive: bytes, out, command=None) -> None:
    """A worker's archived run into ``out``: under ``out``'s lock, into a staging directory that takes its place
    whole (``reference_dem.rundir.run_in``). Interrupted or failed half-way, the staging directory is emptied
    first, so ``out`` stays as it was."""
    from reference_dem.rundir import run_in

    def body(staging: Path):
        try:
            with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
                tar.extractall(staging, filter="data")
        except BaseException:          # noqa: BLE001  (nothing half-unpacked is swapped in)
            for p in staging.iterdir():
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink()
            raise
    run_in(out, body, command=command)


@contextlib.contextmanager
def one_thread(enabled: bool = True):
    """While it lasts, ``THREADS_ENV`` = 1 in this process unless it is set already (the user's choice stays)."""
    if not enabled or os.environ.get(THREADS_ENV):
        yield
        return
    os.environ[THREADS_ENV] = "1"
    try:
        yield
    finally:
        os.environ.pop(THREADS_ENV, None)


def remote_task(task: Task, probe=None, final: str | None = None, single_thread: bool = False
                ) -> tuple[Outcome, bytes | None]:
    """A task on a worker: (outcome, None) once written in place (the probe is readable), or (outcome, archive)
    of the run written into this worker's scratch directory (``SCRATCH_ENV``), its paths already those of
    ``final`` (``task.out`` as the submitting side resolves it). An interrupt (SIGINT/SIGTERM of a worker
    process) is the outcome 'interrupted'. ``single_thread``: one of several runs at once, run on one thread
    (``one_thread``)."""
    from reference_dem.rundir import fix_paths, interrupts_raised
    if _PIDS is not None:
        _PIDS.put((task.key, os.getpid()))
    host = socket.gethostname()
    try:
        with interrupts_raised(), one_thread(single_thread):
            if shares(probe):
                return _on_worker(run_task(task), host), None
            scratch = Path(tempfile.mkdtemp(prefix="crossdem-run-", dir=os.environ.get(SCRATCH_ENV) or None))
            try:
                run = scratch / Path(task.out).name
                outcome = _on_worker(run_task(task, out=run), host)
                archive = None
                if run.is_dir():
                    fix_paths(run, Path(final or task.out))
                    archive = pack(run)
                return outcome, archive
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
    except KeyboardInterrupt as e:
        return outcome_of(task, "interrupted", f"interrupted on {host} ({e or 'SIGINT'})"), None


def _on_worker(outcome: Outcome, host: str) -> Outcome:
    """The outcome as it travels back: its metas as their meta.json files hold them (plain, picklable), a
    missing engine's refusal naming the worker."""
    import json
    from reference_dem.fileio import jsonable
    if outcome.metas is not None:
        outcome = replace(outcome, metas=json.loads(json.dumps(outcome.metas, default=jsonable)))
    if outcome.status == "refused" and outcome.error and "not found on PATH" in outcome.error:
        return replace(outcome, error=f"{outcome.error} (on worker {host})")
    return outcome


def final_path(task: Task) -> str:
    """``task.out`` as ``reference_dem.rundir.check_out`` resolves it here (the paths a run records)."""
    try:
        return str(Path(task.out).expanduser().resolve())
    except (OSError, RuntimeError):
        return str(task.out)


def settle_remote(task: Task, result) -> Outcome:
    """The outcome of ``remote_task``'s (outcome, archive) here: an archive unpacked into ``task.out``."""
    outcome, archive = result
    if archive is not None:
        try:
            unpack(archive, task.out, list(task.command) or None)
        except Exception as e:      # noqa: BLE001
            return outcome_of(task, "failed", f"unpacking its run from the worker failed: {e}", outcome.metas)
    return outcome


# ----------------------------------------------------------------------------- executors
class Executor:
    """Runs tasks; a context manager (``close`` at the end). ``run(tasks, progress)``: every task's Outcome, in
    task order; ``progress``: a ``crossdem.progress.Batch`` (each task is started and finished on it; in this
    process with its live line, elsewhere counted)."""
    jobs = 1
    where = "in this process"

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def run(self, tasks, progress=None) -> list[Outcome]:
        raise NotImplementedError


class InProcess(Executor):
    """Today's behaviour: one task after the other in this process, each with its live progress line."""

    def run(self, tasks, progress=None) -> list[Outcome]:
        out = []
        for t in tasks:
            item = progress.start(t.key) if progress is not None else None
            try:
                out.append(run_task(t, progress=item))
            finally:
                if item is not None:
                    item.finish()
        return out


class Windowed(Executor):
    """The loop of the parallel executors: at most ``capacity()`` tasks in flight, each started on the progress
    batch when submitted; a worker that died reruns its tasks once (``RETRIES``), then they are 'lost'; a task
    over ``timeout_s`` (from its submission) is stopped and 'failed'; an interrupt stops what runs and
    re-raises. Subclasses: ``submit``, ``wait``, ``collect`` (the result, or a LostWorker), ``capacity``,
    ``stop`` (tasks over their time), ``interrupt``."""

    def __init__(self, timeout_s: float | None = None):
        self.timeout_s = timeout_s

    def run(self, tasks, progress=None) -> list[Outcome]:
        tasks = list(tasks)
        results: list[Outcome | None] = [None] * len(tasks)
        probes = write_probes(tasks)
        pending = collections.deque(range(len(tasks)))
        attempts: collections.Counter = collections.Counter()
        running: dict = {}          # future -> [index, progress item, submitted at]
        try:
            while pending or running:
                while pending and len(running) < self.capacity():
                    i = pending.popleft()
                    t = tasks[i]
                    item = progress.start(t.key, live=False) if progress is not None else None
                    try:
                        fut = self.submit(t, probes.get(str(Path(t.out).parent)), final_path(t))
                    except Exception as e:      # noqa: BLE001  (e.g. a task that cannot be pickled)
                        results[i] = outcome_of(t, "failed", f"could not be sent to a worker: {type(e).__name__}: {e}")
                        if item is not None:
                            item.finish()
                        continue
                    running[fut] = [i, item, time.monotonic()]
                for fut in self.wait(list(running), POLL_S):
                    i, item, _ = running.pop(fut)
                    try:
                        results[i] = settle_remote(tasks[i], self.collect(fut))
                    except LostWorker as e:
                        attempts[i] += 1
                        if attempts[i] <= e.retries:
                            pending.appendleft(i)
                            if item is not None:
                                item.finish()
                            continue
                        results[i] = outcome_of(tasks[i], "lost", f"its worker died and it did not come back ({e})")
                    except Exception as e:      # noqa: BLE001  (an executor's own failure is the task's outcome)
                        results[i] = outcome_of(tasks[i], "failed", f"{type(e).__name__}: {e}")
                    if item is not None:
                        item.finish()
                self._time_limits(tasks, running, results)
        except KeyboardInterrupt:
            self.interrupt(running)
            raise
        finally:
            remove_probes(probes)
        return results

    def _time_limits(self, tasks, running, results) -> None:
        if self.timeout_s is None:
            return
        now = time.monotonic()
        over = [f for f, (i, _, t0) in running.items() if now - t0 > self.timeout_s]
        if not over:
            return
        self.stop(over)
        for fut in over:
            i, item, _ = running.pop(fut)
            results[i] = outcome_of(tasks[i], "failed", f"timed out after {self.timeout_s:g} s (the executor's "
                                    "time limit): stopped; its run directory is not complete")
            if item is not None:
                item.finish()

    # the parts a subclass provides
    def capacity(self) -> int:
        return self.jobs

    def submit(self, task: Task, probe, final: str):
        raise NotImplementedError

    def wait(self, futures, timeout: float) -> list:
        raise NotImplementedError

    def collect(self, fut):
        raise NotImplementedError

    def stop(self, futures) -> None:
        raise NotImplementedError

    def interrupt(self, running: dict) -> None:
        raise NotImplementedError


class LostWorker(Exception):
    """A task's worker died before it returned; ``retries``: how often the executor reruns such a task."""

    def __init__(self, why: str, retries: int = RETRIES):
        super().__init__(why)
        self.retries = retries


_PIDS = None        # in a pool's worker process: the queue it tells (task key, pid) on


def _init_worker(pids) -> None:
    """A pool's worker process: it tells its pid at each task; idle, it ignores SIGINT (a terminal's Ctrl-C
    reaches the whole process group: a task's run is interrupted, an idle worker stays)."""
    global _PIDS
    _PIDS = pids
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class ProcessPool(Windowed):
    """``jobs`` worker processes on this machine (spawned: numba kernels hold the GIL), one task per call; with
    more than one, each run on one thread (``one_thread``)."""

    def __init__(self, jobs: int, timeout_s: float | None = None):
        super().__init__(timeout_s)
        self.jobs = int(jobs)
        self.where = f"{self.jobs} worker processes on this machine"
        self.ctx = multiprocessing.get_context("spawn")
        self.pids = self.ctx.SimpleQueue()
        self.pid_of: dict[str, int] = {}
        self.key_of: dict = {}          # future -> (task key, the pool it went to)
        self.pool, self.generation = None, 0

    def _pool(self):
        from concurrent.futures import ProcessPoolExecutor
        if self.pool is None:
            self.generation += 1
            self.pool = ProcessPoolExecutor(self.jobs, mp_context=self.ctx, initializer=_init_worker,
                                            initargs=(self.pids,))
        return self.pool

    def _drain(self) -> None:
        while not self.pids.empty():
            key, pid = self.pids.get()
            self.pid_of[key] = pid

    def submit(self, task, probe, final):
        fut = self._pool().submit(remote_task, task, probe, final, self.jobs > 1)
        self.key_of[fut] = (task.key, self.generation)
        return fut

    def wait(self, futures, timeout):
        from concurrent.futures import FIRST_COMPLETED, wait
        done, _ = wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
        self._drain()
        return [f for f in futures if f in done]

    def collect(self, fut):
        from concurrent.futures.process import BrokenProcessPool
        key, generation = self.key_of.pop(fut, (None, None))
        try:
            return fut.result()
        except BrokenProcessPool as e:
            if generation == self.generation:       # (a pool broken before is gone already)
                self._restart()
            pid = self.pid_of.get(key)
            raise LostWorker(f"worker process {pid} ended abruptly: {e}" if pid else f"a worker process ended "
                             f"abruptly: {e}") from None

    def _restart(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None

    def _signal(self, futures, sig) -> None:
        self._drain()
        for fut in futures:
            pid = self.pid_of.get(self.key_of.get(fut, (None,))[0])
            if pid is not None:
                with contextlib.suppress(OSError):
                    os.kill(pid, sig)

    def stop(self, futures) -> None:
        """SIGTERM to the workers running ``futures``: their runs settle 'interrupted'; the results are dropped."""
        for fut in futures:
            fut.cancel()                # (one not started yet never starts)
        self._signal(futures, signal.SIGTERM)
        for fut in futures:
            self.key_of.pop(fut, None)

    def interrupt(self, running: dict) -> None:
        """Pending tasks cancelled; the running ones interrupted (SIGINT, as a terminal's Ctrl-C) and waited for,
        so that their run directories are settled before the pool goes."""
        from concurrent.futures import wait
        for fut in running:
            fut.cancel()
        with contextlib.suppress(BaseException):        # a terminal's Ctrl-C reached them too: give them time
            _, left = wait(list(running), timeout=INTERRUPT_GRACE_S)
            self._signal(list(left), signal.SIGINT)
            wait(list(left), timeout=INTERRUPT_WAIT_S)
        self._restart()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


def make_executor(jobs: int | None = 1, scheduler: str | None = None, timeout_s: float | None = None) -> Executor:
    """Where a batch runs: ``scheduler`` 'local' (a dask LocalCluster of ``jobs`` workers, default one per core)
    or an address ('tcp://host:port': an existing dask.distributed scheduler); else ``jobs`` 1: this process,
    in order (today's behaviour); ``jobs`` > 1 (None: the number of cores): a pool of worker processes here.
    ``timeout_s``: a task still running that long after its submission is stopped and 'failed'."""
    from reference_dem.errors import CaseError
    if jobs is not None and (not isinstance(jobs, int) or jobs < 1):
        raise CaseError("--jobs", jobs, "a whole number of runs at once >= 1")
    if timeout_s is not None and not timeout_s > 0:
        raise CaseError("timeout_s", timeout_s, "a positive number of seconds")
    if scheduler:
        from .executor_dask import DaskExecutor
        return DaskExecutor(scheduler, jobs, timeout_s)
    n = (os.cpu_count() or 1) if jobs is None else jobs
    return InProcess() if n == 1 else ProcessPool(n, timeout_s)
