"""The one executor of every study: serial, a local process pool, or Dask distributed.

:class:`Executor` runs ``fn(spec, task)`` for a lazy stream of tasks and hands each
record to a callback as it completes; a bounded number of submissions is in flight,
so memory and scheduler load do not grow with the number of tasks. What is done
with a record (committing it to a store, scoring it) is the study engine's
(:mod:`hfvctl.studies.engine`), not the executor's.

:class:`Workers` are processes that stop at once on Ctrl-C.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
from collections.abc import Callable, Iterable, Iterator
from itertools import islice

import numpy as np

__all__ = ["imap_unordered", "Workers", "Executor", "execute", "auto_batch",
           "EXECUTORS", "IN_FLIGHT_PER_WORKER", "MAX_SUBMISSIONS", "CONNECT_TIMEOUT"]

#: Names of the executors (``--executor``).
EXECUTORS = ("serial", "processes", "dask")


class Workers:
    """``workers`` spawned processes kept for several :meth:`imap_unordered` calls (a search
    submits one batch per optimiser step: the workers' start-up and compiled loops are paid
    once).

    :class:`multiprocessing.Pool` rather than :mod:`concurrent.futures`: when
    the consumer stops (Ctrl-C, an exception) its public ``terminate()`` stops
    the workers at once instead of waiting for the tasks in flight, and no
    process is left behind.
    """

    def __init__(self, workers: int) -> None:
        self.workers = int(workers)
        self._pool = multiprocessing.get_context("spawn").Pool(self.workers)

    def imap_unordered(self, func: Callable, items: Iterable,
                       in_flight: int | None = None) -> Iterator:
        """``func(item)`` for every item, results as they finish.

        ``items`` is consumed lazily: at most ``in_flight`` (default 4 per
        worker) are submitted and not yet returned, topped up as results
        arrive, so a generator of 10⁸ items costs no more memory than one of
        10 (``Pool.imap_unordered`` would drain the generator into its task
        queue). A consumer that stops early (Ctrl-C, an exception) terminates
        the workers.
        """
        limit = int(in_flight or 4 * self.workers)
        if limit < 1:
            raise ValueError(f"in_flight must be >= 1, got {in_flight!r}")
        it = iter(items)
        done: queue.SimpleQueue = queue.SimpleQueue()
        pending = 0
        finished = False
        try:
            while True:
                while pending < limit:
                    item = next(it, _END)
                    if item is _END:
                        break
                    self._pool.apply_async(func, (item,), callback=lambda r: done.put((True, r)),
                                           error_callback=lambda e: done.put((False, e)))
                    pending += 1
                if not pending:
                    break
                while True:
                    try:  # a timeout keeps the wait interruptible by Ctrl-C
                        ok, value = done.get(timeout=0.5)
                        break
                    except queue.Empty:
                        continue
                pending -= 1
                if not ok:
                    raise value
                yield value
            finished = True
        finally:
            if not finished:  # work still in flight that nobody will collect
                self.terminate()

    def terminate(self) -> None:
        """Stop the workers now (again: a no-op)."""
        self._pool.terminate()
        self._pool.join()

    def close(self) -> None:
        """Let the workers finish and exit."""
        self._pool.close()
        self._pool.join()


def imap_unordered(func: Callable, items: Iterable, workers: int,
                   in_flight: int | None = None) -> Iterator:
    """``func(item)`` for every item in ``workers`` processes started for this call
    (:meth:`Workers.imap_unordered`)."""
    pool = Workers(workers)
    finished = False
    try:
        yield from pool.imap_unordered(func, items, in_flight)
        finished = True
    finally:
        pool.close() if finished else pool.terminate()


_END = object()


def require_dask() -> None:
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError('running on Dask needs the dask extra: pip install "hfvctl[dask]"'
                         ) from None


def _local_cluster(workers: int):
    """A scheduler and ``workers`` single-threaded workers on 127.0.0.1, each in its own
    process. Not ``LocalCluster``: its scheduler runs inside the client process, and a
    scheduler keeps a little per submitted task (Dask's span metadata, one entry per
    ``submit``; measured 0.3 KB per task), so the client would grow with n."""
    from distributed.deploy.subprocess import SubprocessCluster

    # what matters of a worker reaches the client: a task's exception, a worker lost for
    # good (KilledWorker). What the workers would log on the user's terminal besides is
    # their own shutdown: tracebacks of connections closed under them on Ctrl-C
    return SubprocessCluster(host="127.0.0.1", dashboard_address=None, n_workers=workers,
                             threads_per_worker=1, silence_logs=logging.CRITICAL)


#: Seconds the Dask client waits for the scheduler's handshake.
CONNECT_TIMEOUT = 5


def _dask_client(scheduler: str, workers: int):
    from distributed import Client

    if scheduler == "local":
        import signal

        # a terminal's Ctrl-C goes to the whole process group: a scheduler that dies under
        # the client makes it wait 30 s and print tracebacks. Started with SIGINT blocked
        # (the mask of Dask's event-loop thread, started here, passes to what it spawns),
        # the scheduler lives until the client closes it. A worker's nanny unblocks it
        # again (multiprocessing's resource tracker does), so workers stop their tasks at
        # once: the client closes them anyway.
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            cluster = _local_cluster(workers)
            return Client(cluster), cluster
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)
    # a scheduler that accepts but never answers is given up after CONNECT_TIMEOUT
    if os.path.isfile(scheduler):  # a scheduler file (dask scheduler --scheduler-file)
        return Client(scheduler_file=scheduler, timeout=CONNECT_TIMEOUT), None
    # TLS and other security settings come from Dask's own configuration
    return Client(scheduler, timeout=CONNECT_TIMEOUT), None


def _chunks(tasks: Iterable, size: int) -> Iterator[list]:
    it = iter(tasks)
    while True:
        chunk = list(islice(it, size))
        if not chunk:
            return
        yield chunk


def _ramped_chunks(tasks: Iterable, size: int) -> Iterator[list]:
    """Chunks of 1, 2, 4, … tasks up to ``size``, then ``size``: the first result (and the
    progress rate) arrives after one task whatever the batch, and the number of chunks
    grows by at most log2(size)."""
    it = iter(tasks)
    k = 1
    while True:
        chunk = list(islice(it, k))
        if not chunk:
            return
        yield chunk
        k = min(2 * k, size)


def _run_batch(fn: Callable, spec, tasks: list) -> list:
    return [fn(spec, task) for task in tasks]


#: Tasks in flight per worker: enough to hide a round trip, few enough that nothing grows.
IN_FLIGHT_PER_WORKER = 4
#: The automatic batch keeps a campaign at or below this many submissions (plus the
#: log2(batch) small ones :func:`_ramped_chunks` starts with): a Dask scheduler keeps a
#: little per submission for the whole session (span metadata, ≈ 1 KB measured by
#: analysis/bench_campaign_scale.py), so its memory stays bounded whatever n.
MAX_SUBMISSIONS = 10_000


def auto_batch(n_tasks: int) -> int:
    """Tasks per submission for a campaign of ``n_tasks``: 1 up to
    :data:`MAX_SUBMISSIONS` tasks, then enough that there are at most that many
    submissions.

    Examples
    --------
    >>> from hfvctl.studies.campaign import auto_batch
    >>> auto_batch(400), auto_batch(50_000), auto_batch(10**6)
    (1, 5, 100)
    """
    return max(1, -(-int(n_tasks) // MAX_SUBMISSIONS))


def execute(fn: Callable, spec, tasks: Iterable, on_done: Callable[[dict], None],
            workers: int = 1, scheduler: str | None = None, in_flight: int | None = None,
            batch: int = 1) -> None:
    """Run ``fn(spec, task)`` for every task and call ``on_done(record)`` as each completes.

    Serial for ``workers == 1`` and no scheduler; a process pool for
    ``workers > 1``; Dask distributed when ``scheduler`` is ``"local"`` (a
    local Dask cluster of ``workers`` processes on 127.0.0.1) or the address or
    scheduler file of a running scheduler.

    ``tasks`` is consumed lazily: at most ``in_flight`` submissions (default
    :data:`IN_FLIGHT_PER_WORKER` per worker; on Dask re-read from the
    scheduler as workers join or leave) are pending at any time, each of
    ``batch`` tasks, topped up as results arrive. Dask retries the tasks of a
    lost worker (twice); the store keeps each task once whoever repeats it.
    Ctrl-C cancels what has not finished and re-raises. :class:`Executor`
    keeps the workers for several calls.
    """
    with Executor(workers, scheduler, in_flight, batch) as ex:
        ex.run(fn, spec, tasks, on_done)


class Executor:
    """Serial, process-pool or Dask execution (:func:`execute`) whose workers, pool or
    client are kept across :meth:`run` calls: a search submits one batch per optimiser
    step and pays the start-up (and each worker's compiled loops) once.

    A context manager; the pool, the client and a local cluster it started are
    closed on exit.
    """

    def __init__(self, workers: int = 1, scheduler: str | None = None,
                 in_flight: int | None = None, batch: int = 1) -> None:
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch!r}")
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self.workers, self.scheduler = int(workers), scheduler
        self.in_flight, self.batch = in_flight, int(batch)
        self._pool = self._client = self._cluster = None
        if scheduler is not None:
            require_dask()
            self._client, self._cluster = _dask_client(scheduler, self.workers)
        elif self.workers > 1:
            from hfvctl.studies.executor import Workers

            self._pool = Workers(self.workers)

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(terminate=exc_type is not None)

    def close(self, terminate: bool = False) -> None:
        """Stop the pool (at once if ``terminate``), close the client and its cluster."""
        if self._pool is not None:
            self._pool.terminate() if terminate else self._pool.close()
            self._pool = None
        if self._client is not None:
            # futures cut off on purpose: Dask (and tornado, which runs its callbacks) would
            # log each lost gather with a traceback
            logs = [logging.getLogger(n) for n in ("distributed", "tornado")]
            levels = [log.level for log in logs]
            if terminate:
                for log in logs:
                    log.setLevel(logging.CRITICAL)
            try:
                self._client.close()
                if self._cluster is not None:
                    self._cluster.close()
            finally:
                for log, level in zip(logs, levels):
                    log.setLevel(level)
            self._client = self._cluster = None

    def run(self, fn: Callable, spec, tasks: Iterable, on_done: Callable[[dict], None],
            tag: str = "") -> None:
        """``fn(spec, task)`` for every task, ``on_done(record)`` as each completes.

        ``tag`` tells apart tasks of one spec with equal indices (a study's name): it is
        part of their Dask keys."""
        if self._client is not None:
            _execute_dask(self._client, fn, spec, tasks, on_done, self.workers, self.in_flight,
                          self.batch, tag)
        elif self._pool is None:
            for task in tasks:
                on_done(fn(spec, task))
        else:
            limit = self.in_flight or IN_FLIGHT_PER_WORKER * self.workers
            results = self._pool.imap_unordered(
                _call, ((fn, spec, chunk) for chunk in _ramped_chunks(tasks, self.batch)),
                limit)
            try:
                for records in results:
                    for record in records:
                        on_done(record)
            finally:
                results.close()  # stops the workers if on_done or Ctrl-C ended the loop early


def _execute_dask(client, fn, spec, tasks, on_done, workers, in_flight, batch,
                  tag: str = "") -> None:
    import time

    from dask.base import tokenize
    from distributed import as_completed

    # deterministic keys: a restarted client asking for a task still on the scheduler
    # attaches to it instead of running it twice
    token = tokenize(spec.to_toml() if hasattr(spec, "to_toml") else repr(spec),
                     fn.__module__, fn.__qualname__, *([tag] if tag else []))
    index = spec.task_index if hasattr(spec, "task_index") else repr
    chunks = _ramped_chunks(tasks, batch)
    # with_results: the results are gathered in the background as tasks finish, not by
    # one blocking round trip per future in this loop
    ac = as_completed(with_results=True)
    state = {"limit": in_flight or IN_FLIGHT_PER_WORKER * max(1, workers), "checked": 0.0}

    def limit() -> int:
        if in_flight is None and time.monotonic() - state["checked"] > 2.0:
            state["checked"] = time.monotonic()
            state["limit"] = IN_FLIGHT_PER_WORKER * max(1, sum(client.nthreads().values()))
        return state["limit"]

    def top_up() -> None:
        while ac.count() < limit():
            chunk = next(chunks, None)
            if chunk is None:
                return
            # the key names the chunk's tasks, not only its first: after a restart the
            # pending tasks chunk differently, and a stale chunk must not be attached to
            ids = [index(t) for t in chunk]
            ac.add(client.submit(_run_batch, fn, spec, chunk, retries=2,
                                 key=f"hfvctl-task-{token}-{ids[0]}-{tokenize(ids)[:12]}"))

    try:
        top_up()
        for fut, records in ac:
            fut.release()
            for record in records:
                on_done(record)
            top_up()
    except BaseException:
        for fut in list(ac.futures):
            fut.cancel()
        raise


def _call(args):
    fn, spec, tasks = args
    return _run_batch(fn, spec, tasks)
