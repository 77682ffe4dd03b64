"""The study engine: every study over runs is a proposer and a report around this loop.

A campaign, a worst-case search, a tune and a grid sweep have one shape:
something proposes keyed tasks, the executor runs them, the store keeps every
row, a report reads the store. What they share lives here, once:

open (:func:`open_study`)
    a study is a name in ``DIR/store.sqlite`` with its spec as TOML. A rerun
    with the same spec resumes it; any other spec is refused before anything
    runs, naming the first field that differs.
execute (:meth:`Session.execute`)
    tasks through the one :class:`hfvctl.studies.executor.Executor`; the
    records are committed by one policy (:data:`COMMIT_EVERY` records or
    seconds, and whatever has arrived when the loop ends, also on Ctrl-C): a
    killed study loses at most the last second, and the same command resumes
    it with the same rows.
evaluate (:meth:`Session.evaluate`)
    a batch a proposer waits for (an optimiser step): the rows of the tasks in
    order, read back from the store where it has them, the others run.

A :class:`Session` holds the store and the executor (its own, started on first
use, or one it borrows) for the studies of one directory.

Examples
--------
>>> import tempfile
>>> from hfvctl.studies.engine import Session
>>> class Squares:                       # a spec: its TOML and each task's key
...     def to_toml(self): return 'kind = "squares"\\n'
...     def task_index(self, task): return task
>>> def square(spec, task):
...     return {"index": task, "row": {"x": task, "y": task * task}}
>>> with tempfile.TemporaryDirectory() as d:
...     with Session(d) as s:
...         study = s.open("demo", "squares", Squares().to_toml(), {"x": "INTEGER", "y": "REAL"})
...         first = s.evaluate(study, square, Squares(), [1, 2, 3])
...         again = s.evaluate(study, square, Squares(), [3, 4])
>>> [r["y"] for r in first[0]], first[1], [r["y"] for r in again[0]], again[1]
([1.0, 4.0, 9.0], 3, [9.0, 16.0], 1)
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from hfvctl import __version__, _toml
from hfvctl.studies.executor import Executor, require_dask

__all__ = ["Session", "open_study", "refuse_different", "spec_difference", "commit", "COMMIT_EVERY",
           "STORE_FILE"]

#: The client commits the records it has received every this many records or seconds.
COMMIT_EVERY = (256, 1.0)
#: A study directory's store.
STORE_FILE = "store.sqlite"


def spec_difference(asked: Mapping, held: Mapping, ignore: Iterable[str] = ()) -> str | None:
    """The first field where two specs (plain data) differ, as ``field = A (not B)``, or
    None when they agree on every field outside ``ignore``."""
    ignore = set(ignore)
    for key in [k for k in asked if k not in ignore] + \
            [k for k in held if k not in asked and k not in ignore]:
        if asked.get(key) != held.get(key):
            return f"{key} = {asked.get(key)!r} (not {held.get(key)!r})"
    return None


def refuse_different(asked: Mapping, held: Mapping, kind: str, study: str, where: str,
                     ignore: Iterable[str] = ()) -> None:
    """Raise the one refusal of every study: ``where`` holds a different ``kind`` than the
    spec asked for (plain data, compared outside ``ignore`` and the hfvctl version)."""
    diff = spec_difference(asked, held, {"hfvctl_version", *ignore})
    if diff is not None:
        raise ValueError(f"{where} holds a different {kind} study {study!r}: {diff} asked for, "
                         "as against the one there; use another --out or remove it")


def open_study(store, study: str, kind: str, text: str, columns: Mapping[str, str],
               ignore: Iterable[str] = (), where: str = "") -> str:
    """Open ``study`` (of ``kind``, its spec ``text`` as TOML) in ``store`` for writing, or
    refuse a store whose study of that name is another: another kind, or a spec that
    differs (:func:`refuse_different`; a tune leaves out its budget: a larger budget
    continues the same sequence). Returns ``study``."""
    have = store.study_spec(study)
    if have is not None:
        where = where or str(store.path)
        if have[0] != kind:
            raise ValueError(f"{where} holds a {have[0]} study under {study!r}, not a {kind}; "
                             "use another --out or remove it")
        refuse_different(_toml.loads(text, "the spec asked for"),
                         _toml.loads(have[1], f"{where}: the study {study!r}"), kind, study,
                         where, ignore)
    store.open_study(study, kind, text, columns, __version__)
    return study


def commit(store, study: str, records: Sequence[dict]) -> int:
    """Write records ``{"index", "row", "history"?}`` in one transaction (a key already
    stored is kept as it was); returns the number of rows newly stored."""
    if not records:
        return 0
    rows = [(int(rec["index"]), rec["row"]) for rec in records]
    hist = [(int(rec["index"]), name, np.asarray(v, dtype=np.float64).tobytes())
            for rec in records for name, v in (rec.get("history") or {}).items()]
    return store.write(study, rows, hist)


class Session:
    """``DIR/store.sqlite`` opened for writing, and the executor its studies run on.

    Parameters
    ----------
    out : path
        The study directory (created).
    executor : Executor, optional
        Workers to borrow (several sessions or studies on them); not closed here.
    workers, scheduler, in_flight, batch
        The session's own :class:`~hfvctl.studies.executor.Executor`, started on
        first use (a refused study starts no worker).

    A context manager: on exit the store is closed and its own executor stopped (at
    once when the block raised, Ctrl-C included).
    """

    def __init__(self, out: str | os.PathLike[str], executor: Executor | None = None,
                 workers: int = 1, scheduler: str | None = None, in_flight: int | None = None,
                 batch: int = 1) -> None:
        from hfvctl.studies.store import Store

        if isinstance(workers, bool) or int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
        if scheduler is not None and executor is None:
            require_dask()
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.store = Store(self.out / STORE_FILE)
        self._executor, self._own = executor, executor is None
        self._options = (int(workers), scheduler, in_flight, int(batch))

    @property
    def executor(self) -> Executor:
        """The executor (the session's own is started here, on first use)."""
        if self._executor is None:
            self._executor = Executor(*self._options)
        return self._executor

    def open(self, study: str, kind: str, text: str, columns: Mapping[str, str],
             ignore: Iterable[str] = ()) -> str:
        """:func:`open_study` in this session's store."""
        return open_study(self.store, study, kind, text, columns, ignore, where=str(self.out))

    def execute(self, study: str, fn: Callable, spec, tasks: Iterable,
                on_record: Callable[[dict], None] | None = None) -> int:
        """Run ``fn(spec, task)`` for every task (consumed lazily), commit each record
        ``{"index", "row", "history"?}`` under ``study`` (:data:`COMMIT_EVERY`; what has
        arrived is kept when the loop ends, also on Ctrl-C), then call
        ``on_record(record)``. Returns the number of records received."""
        buffer: list[dict] = []
        received, last = 0, time.monotonic()

        def on_done(record: dict) -> None:
            nonlocal received, last
            buffer.append(record)
            received += 1
            if len(buffer) >= COMMIT_EVERY[0] or time.monotonic() - last >= COMMIT_EVERY[1]:
                commit(self.store, study, buffer)
                buffer.clear()
                last = time.monotonic()
            if on_record is not None:
                on_record(record)

        try:
            self.executor.run(fn, spec, tasks, on_done, tag=study)
        finally:
            commit(self.store, study, buffer)
        return received

    def evaluate(self, study: str, fn: Callable, spec, tasks: Sequence,
                 check: Callable[[dict, object], str | None] | None = None,
                 on_row: Callable[[dict], None] | None = None) -> tuple[list[dict], int]:
        """The rows of ``tasks`` in order, keyed by ``spec.task_index(task)``: those the
        store holds are read back, the others run (:meth:`execute`). What a proposer that
        waits for each batch (an optimiser) needs to resume without running a committed
        task again.

        ``check(stored_row, task)`` says why a stored row is not this task's (the store
        holds another study), or None. ``on_row(row)`` is called per row run. Returns
        ``(rows, number run now)``; every row as the store gives it back, so a rerun
        sees the same types.
        """
        keys = [int(spec.task_index(t)) for t in tasks]
        if not keys:
            return [], 0
        stored = self._rows(study, keys)
        for key, task in zip(keys, tasks):
            row = stored.get(key)
            why = None if row is None or check is None else check(row, task)
            if why is not None:
                raise ValueError(f"the store's row {key} of {study!r} {why}: it holds a "
                                 "different study (another hfvctl version?); use another --out")
        missing = [t for k, t in zip(keys, tasks) if k not in stored]
        ran = 0
        if missing:
            ran = self.execute(study, fn, spec, missing,
                               None if on_row is None else lambda rec: on_row(rec["row"]))
            stored = self._rows(study, keys)
        return [stored[k] for k in keys], ran

    def _rows(self, study: str, keys: Sequence[int]) -> dict[int, dict]:
        return {r["key"]: r for r in self.store.rows(study, where='"key" >= ? AND "key" <= ?',
                                                     params=(min(keys), max(keys)))}

    def close(self, terminate: bool = False) -> None:
        """Close the store and stop the session's own executor (at once if
        ``terminate``)."""
        try:
            if self._own and self._executor is not None:
                self._executor.close(terminate=terminate)
                self._executor = None
        finally:
            self.store.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(terminate=exc_type is not None)
