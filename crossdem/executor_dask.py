"""The dask.distributed executor (``crossdem.executor.make_executor(scheduler=...)``): the tasks of a batch sent
to a dask scheduler, at most as many in flight as the cluster has worker threads.

``scheduler='local'``: a LocalCluster of ``jobs`` worker processes (one thread each: the numba kernels
hold the GIL), started and closed with the executor; otherwise the address of a running scheduler
(``tcp://host:port``; ``dask scheduler`` / ``dask worker``, or dask-jobqueue's SLURMCluster). Each task
runs ``crossdem.executor.remote_task`` on a worker: in place where the worker shares this file system,
else into its scratch directory and back as an archive. A worker that dies has its task rerun by the
scheduler (``distributed.scheduler.allowed-failures``; the LocalCluster's: ``ALLOWED_FAILURES``) and
then reported 'lost'; a task over the executor's time limit is cancelled, its worker restarted (where
it has a nanny) and reported 'failed'. Each run uses one thread of the threaded kernel (``CROSSDEM_THREADS``
= 1 while it runs, unless the worker's environment sets it), except on a LocalCluster of one worker.
"""
from __future__ import annotations

import contextlib
import os
import re
import secrets

from .executor import LostWorker, Windowed, remote_task

__all__ = ["ALLOWED_FAILURES", "CONNECT_TIMEOUT_S", "DaskExecutor"]

ALLOWED_FAILURES = 1        # a LocalCluster task is rerun once after its worker died, then 'lost'
CONNECT_TIMEOUT_S = 30.0    # how long the client tries to reach a scheduler


def task_key(token: str, n: int, key: str) -> str:
    """A unique dask key that still reads as the task's: 'crossdem-<token>-<n>-<key>'."""
    return f"crossdem-{token}-{n}-" + re.sub(r"[^A-Za-z0-9_.-]", "_", key)[:120]


class DaskExecutor(Windowed):
    def __init__(self, scheduler: str, jobs: int | None = None, timeout_s: float | None = None):
        super().__init__(timeout_s)
        import dask
        from distributed import Client, LocalCluster
        from reference_dem.errors import CaseError
        self.cluster = None
        if scheduler == "local":
            n = jobs or os.cpu_count() or 1
            with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=":0")      # (any free port: 8787 may be taken)
            self.client = Client(self.cluster)
            self.where = f"a dask LocalCluster of {n} worker processes"
            self.single_thread = n > 1
        else:
            try:
                self.client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as e:
                raise CaseError("--scheduler", scheduler, f"'local' or the address of a running dask scheduler "
                                f"(tcp://HOST:PORT): {e}") from None
            self.where = f"the dask scheduler at {scheduler}"
            self.single_thread = True           # (its workers' own CROSSDEM_THREADS, where set, decides)
        self.jobs = jobs or 1
        self.token = secrets.token_hex(4)
        self.n = 0

    def capacity(self) -> int:
        """The cluster's worker threads now (workers may join and leave: an adaptive cluster), at least 1."""
        try:
            return max(1, sum(self.client.nthreads().values()))
        except Exception:       # noqa: BLE001  (a scheduler that does not answer: one at a time)
            return 1

    def submit(self, task, probe, final):
        self.n += 1
        return self.client.submit(remote_task, task, probe, final, self.single_thread,
                                  key=task_key(self.token, self.n, task.key), pure=False)

    def wait(self, futures, timeout: float) -> list:
        from distributed import wait
        with contextlib.suppress(Exception):        # (a time-out; a lost scheduler shows in the futures)
            wait(futures, timeout=timeout, return_when="FIRST_COMPLETED")
        return [f for f in futures if f.done()]

    def collect(self, fut):
        from distributed import KilledWorker
        try:
            return fut.result()
        except KilledWorker as e:
            raise LostWorker(f"{e}", retries=0) from None

    def stop(self, futures) -> None:
        """Cancel ``futures``; restart the workers that were running them (their runs end not complete)."""
        keys = {f.key for f in futures}
        try:
            workers = [w for w, ks in self.client.processing().items() if keys & set(ks)]
        except Exception:       # noqa: BLE001
            workers = []
        self.client.cancel(list(futures), force=True)
        if workers:
            with contextlib.suppress(Exception):
                self.client.restart_workers(workers, raise_for_error=False)

    def interrupt(self, running: dict) -> None:
        """The pending and running tasks cancelled (a LocalCluster's workers go when it closes; remote workers
        finish the run they are in, whose directory is complete only if it is)."""
        with contextlib.suppress(Exception):
            self.client.cancel(list(running), force=True)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()
