"""The sweep's chunks on a Dask cluster (``--dask local[:N]`` or ``--dask tcp://HOST:PORT``).

The unit of work is one chunk (:class:`bench.study.sweep.ChunkTask`: one vectorised batch). At most a
window of chunks (twice the cluster's threads) is in flight; each result is handed to the reducer as it
completes (``distributed.as_completed``) and released, so neither the client nor the cluster holds
more than a window of results, whatever the number of samples. A chunk is a pure function of its task,
so a chunk whose worker died is simply run again by the scheduler (Dask reschedules the tasks of a lost
worker; ``distributed.scheduler.allowed-failures`` bounds how often) and the result is the same.

Every chunk announces its start on the scheduler's event log (topic :data:`START_TOPIC`, with the
chunk's key and the worker's pid): a client may subscribe to it (the tests use it to kill a worker
while it is inside a chunk).
"""

from __future__ import annotations

import logging
import os
import re
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from bench.study.errors import ClusterError, StudyConfigError
from bench.study.sweep import CHUNK_RUNS, ChunkResult, ChunkTask, dask_chunk_runs

__all__ = ["START_TOPIC", "DaskExecutor", "DaskTarget", "chunk_runs_for", "dask_client", "open_executor",
           "parse_dask"]

START_TOPIC = "bench-sweep-chunk-start"
_LOCAL_RE = re.compile(r"^local(?::(\d+))?$")
_TCP_RE = re.compile(r"^tcp://([^\s/:]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})$")
MAX_LOCAL_WORKERS = 64


@dataclass(frozen=True)
class DaskTarget:
    """Where to run: a LocalCluster of ``n_workers`` processes, or the scheduler at ``address``."""

    n_workers: int | None = None
    address: str | None = None

    def describe(self) -> str:
        return f"LocalCluster, {self.n_workers} worker processes" if self.address is None else self.address


def parse_dask(text: str) -> DaskTarget:
    """``local``, ``local:N`` or ``tcp://HOST:PORT`` -> :class:`DaskTarget` (StudyConfigError: ``--dask``)."""
    s = text.strip()
    m = _LOCAL_RE.match(s)
    if m:
        n = int(m.group(1)) if m.group(1) else (os.cpu_count() or 1)
        if not 1 <= n <= MAX_LOCAL_WORKERS:
            raise StudyConfigError(f"{text!r}: local:N needs 1 <= N <= {MAX_LOCAL_WORKERS}", field="--dask")
        return DaskTarget(n_workers=n)
    m = _TCP_RE.match(s)
    if m:
        if not 1 <= int(m.group(2)) <= 65535:
            raise StudyConfigError(f"{text!r}: port out of range", field="--dask")
        return DaskTarget(address=s)
    raise StudyConfigError(f"{text!r}: expected local, local:N or tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786)",
                           field="--dask")


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise StudyConfigError("needs dask and distributed: pip install 'sea-bench[dask]'", field="--dask") from None
    return distributed


@contextmanager
def dask_client(target: DaskTarget) -> Iterator[Any]:
    """A ``distributed.Client``: on a new loopback LocalCluster (no dashboard), or on ``target.address``.

    Raises:
        ClusterError: the cluster cannot be started or reached.
    """
    distributed = _import_distributed()
    cluster = None
    try:
        if target.address is None:
            cluster = distributed.LocalCluster(n_workers=target.n_workers, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address=None,
                                               # no dashboard; its health routes on a free loopback port
                                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                               silence_logs=logging.ERROR)
            client = distributed.Client(cluster)
        else:
            client = distributed.Client(target.address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise ClusterError(f"--dask {target.describe()}: cannot start or reach the cluster: {exc}") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _on_worker(fn: Callable[[ChunkTask], ChunkResult], task: ChunkTask) -> ChunkResult:
    """Run one chunk on a worker, announcing its start on the scheduler's event log first."""
    from distributed import get_worker

    get_worker().log_event(START_TOPIC, {"chunk": task.key, "pid": os.getpid()})
    return fn(task)


class DaskExecutor:
    """Runs the chunks on ``client``'s cluster and streams each result back as it completes."""

    def __init__(self, client: Any, window: int | None = None) -> None:
        self.client = client
        self.window = window

    def n_threads(self) -> int:
        """Worker threads of the cluster now (at least 1)."""
        return max(1, sum(self.client.nthreads().values()))

    def __call__(self, fn: Callable[[ChunkTask], ChunkResult], tasks: Sequence[ChunkTask],
                 on_result: Callable[[ChunkResult], None]) -> None:
        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        window = self.window or 2 * self.n_threads()
        pending = list(reversed(tasks))
        ac = as_completed()
        live: set[Any] = set()

        def submit() -> None:
            t = pending.pop()
            fut = self.client.submit(_on_worker, fn, t, key=f"{t.key}-{tag}", pure=False)
            live.add(fut)
            ac.add(fut)

        try:
            while pending and len(live) < window:
                submit()
            for fut in ac:
                try:
                    res = fut.result()
                except Exception as exc:
                    if type(exc).__name__ == "KilledWorker":
                        raise ClusterError(f"chunk {fut.key}: its workers died too often ({exc})") from None
                    raise
                live.discard(fut)
                fut.release()
                on_result(res)
                if pending:
                    submit()
        finally:
            if live:
                self.client.cancel(list(live))


@contextmanager
def open_executor(spec: str | None) -> Iterator[DaskExecutor | None]:
    """``--dask SPEC``: a :class:`DaskExecutor` on that cluster (closed afterwards), or None (in process)."""
    if spec is None:
        yield None
        return
    with dask_client(parse_dask(spec)) as client:
        yield DaskExecutor(client)


def chunk_runs_for(executor: DaskExecutor | None, n_runs: int) -> int:
    """The default chunk: :data:`CHUNK_RUNS` in process, about two per worker thread on a cluster."""
    return CHUNK_RUNS if executor is None else dask_chunk_runs(n_runs, executor.n_threads())
