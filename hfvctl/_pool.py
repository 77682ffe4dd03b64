"""Worker processes that stop at once on Ctrl-C: one pattern for comparisons and campaigns."""

from __future__ import annotations

import multiprocessing
import queue
from collections.abc import Callable, Iterable, Iterator

__all__ = ["imap_unordered"]


def imap_unordered(func: Callable, items: Iterable, workers: int,
                   in_flight: int | None = None) -> Iterator:
    """``func(item)`` for every item in ``workers`` spawned processes, results as they finish.

    ``items`` is consumed lazily: at most ``in_flight`` (default 4 per
    worker) are submitted and not yet returned, topped up as results arrive,
    so a generator of 10⁸ items costs no more memory than one of 10
    (``Pool.imap_unordered`` would drain the generator into its task queue).

    :class:`multiprocessing.Pool` rather than :mod:`concurrent.futures`: when
    the consumer stops (Ctrl-C, an exception) its public ``terminate()`` stops
    the workers at once instead of waiting for the tasks in flight, and no
    process is left behind.
    """
    limit = int(in_flight or 4 * int(workers))
    if limit < 1:
        raise ValueError(f"in_flight must be >= 1, got {in_flight!r}")
    it = iter(items)
    pool = multiprocessing.get_context("spawn").Pool(int(workers))
    done: queue.SimpleQueue = queue.SimpleQueue()
    pending = 0
    try:
        while True:
            while pending < limit:
                item = next(it, _END)
                if item is _END:
                    break
                pool.apply_async(func, (item,), callback=lambda r: done.put((True, r)),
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
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


_END = object()
