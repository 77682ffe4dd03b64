"""Worker processes that stop at once on Ctrl-C: one pattern for comparisons and campaigns."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Iterator

__all__ = ["imap_unordered"]


def imap_unordered(func: Callable, items: Iterable, workers: int) -> Iterator:
    """``func(item)`` for every item in ``workers`` spawned processes, results as they finish.

    :class:`multiprocessing.Pool` rather than :mod:`concurrent.futures`: when
    the consumer stops (Ctrl-C, an exception) its public ``terminate()`` stops
    the workers at once instead of waiting for the tasks in flight, and no
    process is left behind.
    """
    pool = multiprocessing.get_context("spawn").Pool(int(workers))
    try:
        yield from pool.imap_unordered(func, list(items))
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()
