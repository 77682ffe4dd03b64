"""Worker processes that stop at once on Ctrl-C: one pattern for comparisons, campaigns and
searches."""

from __future__ import annotations

import multiprocessing
import queue
from collections.abc import Callable, Iterable, Iterator

__all__ = ["imap_unordered", "Workers"]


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
