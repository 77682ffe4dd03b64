"""One transactional store for every study over runs: campaigns today, the worst-case search
and the tuner next (DESIGN: "studies over a store").

A store is one SQLite file (standard library; the choice was measured, see
``analysis/store_choice.py`` and the README). It holds

``studies``
    one row per study: its name, kind (``campaign``, ...), its spec as text
    (TOML for a campaign) and the hfvctl version that created it;
``study_columns``
    the columns a study declares, in order, with their types: a campaign
    declares the row columns its spec implies; a search or a tuner adds its
    own (variates, candidate gains, robustness) beside them;
``evaluations``
    one row per (study, key), ``key`` an integer the study assigns to each
    evaluation (a campaign: the task's index in task order). ``INSERT OR
    IGNORE`` on that primary key makes a repeated execution (a Dask retry, a
    resumed client) a no-op: every evaluation is stored exactly once;
``histories``
    optional per-evaluation arrays (float64 bytes), for a bounded subset.

Writes go in transactions of many rows (:meth:`Store.write`); the database
runs in WAL mode with ``synchronous=NORMAL``: a committed transaction survives
the process being killed (SIGKILL); only a power loss can undo the last ones.
A transaction in flight is rolled back as a whole, never half a row.

NaN has no representation in SQLite (it is stored as NULL): a row's NaN
reads back as ``None``.

Examples
--------
>>> import tempfile, pathlib
>>> from hfvctl.studies.store import Store
>>> with tempfile.TemporaryDirectory() as d:
...     s = Store(pathlib.Path(d) / "store.sqlite")
...     s.open_study("demo", "search", "spec text", {"x": "REAL", "ok": "BOOLEAN"})
...     added = s.write("demo", [(0, {"x": 1.5, "ok": True}), (0, {"x": 9.0, "ok": False})])
...     rows = list(s.rows("demo"))
...     s.close()
>>> added, rows          # key 0 written twice: stored once, the first
(1, [{'key': 0, 'x': 1.5, 'ok': True}])
"""

from __future__ import annotations

import math
import os
import sqlite3
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

__all__ = ["Store", "COLUMN_TYPES"]

#: Declared column types: SQLite's, plus BOOLEAN (stored 0 / 1, read back as bool).
COLUMN_TYPES = ("TEXT", "INTEGER", "REAL", "BOOLEAN")
# rows per page of a keyset scan: bounds the client's memory (a page of 4096 rows of 65
# columns is ~10 MB of Python objects; keys alone are cheap, so their pages are larger)
_PAGE = 4096
_KEY_PAGE = 65536


def _q(name: str) -> str:
    """A quoted SQL identifier (column names such as ``param.m`` hold dots)."""
    return '"' + name.replace('"', '""') + '"'


def _encode(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float) and math.isnan(v):
        return None
    if hasattr(v, "item"):  # numpy scalars
        return _encode(v.item())
    return v


#: Stores this process writes: resolved path -> [lock file descriptor, open count].
_WRITERS: dict[str, list] = {}


class Store:
    """A store file (created if missing). Not shared between processes that write at once:
    the client writes, workers return records (SPEC 9)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.is_file() and self.path.stat().st_size > 0
        try:
            self._open(existed)
        except sqlite3.DatabaseError as exc:  # before any work: the file is left as it is
            self.con.close()
            raise ValueError(f"{self.path}: not a readable hfvctl store ({exc}); it is left "
                             "as it is: move it away, or give another --out") from None

    def _open(self, existed: bool) -> None:
        # autocommit mode: every transaction is an explicit BEGIN ... COMMIT below
        self.con = sqlite3.connect(self.path, isolation_level=None)
        if existed:  # a damaged page would otherwise surface mid-study, after runs were made
            verdict = self.con.execute("PRAGMA quick_check").fetchone()[0]
            if verdict != "ok":
                raise sqlite3.DatabaseError(verdict)
        self.con.execute("PRAGMA journal_mode=WAL")
        self.con.execute("PRAGMA synchronous=NORMAL")
        # 1 MB of page cache while a campaign writes: the cache fills as the file grows
        # (≈ 0.5 KB per row), so it is memory that grows with n up to its cap (8 MB took
        # ≈ 16 000 rows to fill, the client's RSS rising all that time); appends in key
        # order need few pages. Reports ask for more (:meth:`large_cache`)
        self.con.execute("PRAGMA cache_size=-1024")
        with self._transaction():
            self.con.execute("CREATE TABLE IF NOT EXISTS studies (study TEXT PRIMARY KEY, "
                             "kind TEXT NOT NULL, spec TEXT NOT NULL, hfvctl_version TEXT)")
            self.con.execute("CREATE TABLE IF NOT EXISTS study_columns (study TEXT NOT NULL, "
                             "name TEXT NOT NULL, type TEXT NOT NULL, position INTEGER NOT NULL,"
                             " PRIMARY KEY (study, name))")
            self.con.execute("CREATE TABLE IF NOT EXISTS evaluations (study TEXT NOT NULL, "
                             "key INTEGER NOT NULL, PRIMARY KEY (study, key))")
            self.con.execute("CREATE TABLE IF NOT EXISTS histories (study TEXT NOT NULL, "
                             "key INTEGER NOT NULL, name TEXT NOT NULL, data BLOB NOT NULL, "
                             "PRIMARY KEY (study, key, name))")
        self._types: dict[str, dict[str, str]] = {}

    # -------------------------------------------------------------- plumbing

    def _transaction(self):
        con = self.con

        class _Tx:
            def __enter__(self):
                con.execute("BEGIN IMMEDIATE")

            def __exit__(self, exc_type, exc, tb):
                con.execute("ROLLBACK" if exc_type else "COMMIT")
                return False
        return _Tx()

    def close(self) -> None:
        """Close the connection (the WAL is checkpointed into the file) and release the
        writer's lock."""
        self.con.close()
        self._unlock()

    def _lock_for_writing(self) -> None:
        """Hold ``STORE.lock`` (an OS lock, ``flock``) while this process writes a study.

        The OS drops it when the process ends, however it ends (a SIGKILLed campaign is
        resumed as before); a second writer is refused, naming the first. Opened again in
        the same process, the lock is shared.
        """
        if getattr(self, "_locked", None) is not None:
            return
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return
        key = str(self.path.resolve())
        if key in _WRITERS:
            _WRITERS[key][1] += 1
            self._locked = key
            return
        lock = self.path.with_name(self.path.name + ".lock")
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 512, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise ValueError(f"{self.path} is being written by {holder}; wait for it to "
                             "finish (or stop it), or use another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()} ({' '.join(sys.argv)[:300]})".encode(), 0)
        _WRITERS[key] = [fd, 1]
        self._locked = key

    def _unlock(self) -> None:
        key = getattr(self, "_locked", None)
        if key is None:
            return
        self._locked = None
        held = _WRITERS[key]
        held[1] -= 1
        if held[1] == 0:
            del _WRITERS[key]
            os.close(held[0])  # the file stays: unlinking it would race the next writer

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _table_columns(self) -> set[str]:
        return {r[1] for r in self.con.execute("PRAGMA table_info(evaluations)")}

    def large_cache(self) -> None:
        """64 MB of page cache, for the sorted scans of a summary (beyond it they spill to
        disk)."""
        self.con.execute("PRAGMA cache_size=-65536")

    # -------------------------------------------------------------- studies

    def study_spec(self, study: str) -> tuple[str, str] | None:
        """``(kind, spec)`` of ``study``, or ``None`` if the store has no such study."""
        r = self.con.execute("SELECT kind, spec FROM studies WHERE study = ?", (study,)).fetchone()
        return None if r is None else (r[0], r[1])

    def open_study(self, study: str, kind: str, spec: str, columns: Mapping[str, str],
                   version: str = "") -> None:
        """Create ``study`` with its columns, or add the columns it lacks.

        The caller compares :meth:`study_spec` with its own spec before (a
        different study under the same name is its decision to refuse).
        """
        bad = {c: t for c, t in columns.items() if t not in COLUMN_TYPES}
        if bad:
            raise ValueError(f"column types must be among {COLUMN_TYPES}, got {bad}")
        self._lock_for_writing()
        with self._transaction():
            self.con.execute("INSERT OR IGNORE INTO studies VALUES (?, ?, ?, ?)",
                             (study, kind, spec, version))
            self._declare(study, columns)

    def declare_columns(self, study: str, columns: Mapping[str, str]) -> None:
        """Add columns of a study's own (a search's variates, a tuner's gains, ...)."""
        with self._transaction():
            self._declare(study, columns)

    def _declare(self, study: str, columns: Mapping[str, str]) -> None:
        have = self._table_columns()
        known = dict(self.con.execute("SELECT name, type FROM study_columns WHERE study = ?",
                                      (study,)).fetchall())
        pos = len(known)
        for name, typ in columns.items():
            if name in ("study", "key"):
                raise ValueError(f"column name {name!r} is reserved")
            if name not in have:  # the union over studies: SQLite adds a column in O(1)
                affinity = "INTEGER" if typ == "BOOLEAN" else typ
                self.con.execute(f"ALTER TABLE evaluations ADD COLUMN {_q(name)} {affinity}")
                have.add(name)
            if name not in known:
                self.con.execute("INSERT INTO study_columns VALUES (?, ?, ?, ?)",
                                 (study, name, typ, pos))
                known[name] = typ
                pos += 1
        self._types.pop(study, None)

    def columns(self, study: str) -> dict[str, str]:
        """The columns of ``study`` in declaration order, name → type."""
        if study not in self._types:
            self._types[study] = dict(self.con.execute(
                "SELECT name, type FROM study_columns WHERE study = ? ORDER BY position",
                (study,)).fetchall())
        return self._types[study]

    # -------------------------------------------------------------- rows

    def write(self, study: str, rows: Iterable[tuple[int, Mapping]],
              histories: Iterable[tuple[int, str, bytes]] = ()) -> int:
        """Write ``(key, row)`` pairs (and ``(key, name, bytes)`` histories) in one transaction.

        A key already stored is left as it is (exactly once, whoever repeats
        it). Row fields not among the study's columns are added as columns
        (typed from the value). Returns the number of rows newly stored.
        """
        rows = list(rows)
        cols = self.columns(study)
        extra = {}
        for _, row in rows:
            for k, v in row.items():
                if k not in cols and k not in extra:
                    extra[k] = ("BOOLEAN" if isinstance(v, bool) else "TEXT"
                                if isinstance(v, str) else "INTEGER" if isinstance(v, int)
                                else "REAL")
        if extra:
            self.declare_columns(study, extra)
            cols = self.columns(study)
        names = list(cols)
        sql = (f"INSERT OR IGNORE INTO evaluations (study, key, {', '.join(map(_q, names))}) "
               f"VALUES (?, ?, {', '.join('?' * len(names))})")
        with self._transaction():
            before = self.con.total_changes
            self.con.executemany(sql, ((study, int(key), *(_encode(row.get(c)) for c in names))
                                       for key, row in rows))
            added = self.con.total_changes - before
            self.con.executemany("INSERT OR IGNORE INTO histories VALUES (?, ?, ?, ?)",
                                 ((study, int(k), n, b) for k, n, b in histories))
        return added

    def count(self, study: str) -> int:
        """Number of rows stored for ``study``."""
        return self.con.execute("SELECT count(*) FROM evaluations WHERE study = ?",
                                (study,)).fetchone()[0]

    def keys(self, study: str) -> Iterator[int]:
        """Every stored key of ``study`` in increasing order, read in pages (memory bounded
        by a page; no read transaction is held between pages, so writes go on)."""
        last = -(2 ** 63)
        while True:
            page = self.con.execute("SELECT key FROM evaluations WHERE study = ? AND key > ? "
                                    "ORDER BY key LIMIT ?", (study, last, _KEY_PAGE)).fetchall()
            if not page:
                return
            yield from (k for (k,) in page)
            last = page[-1][0]

    def rows(self, study: str, columns: Sequence[str] | None = None, where: str = "",
             params: Sequence = ()) -> Iterator[dict]:
        """Rows of ``study`` in key order as dicts (``key`` first), streamed in pages.

        ``where`` is an SQL condition on the columns (e.g. ``'"run" < ?'``).
        """
        types = self.columns(study)
        names = list(types) if columns is None else list(columns)
        conv = [types.get(c) == "BOOLEAN" for c in names]
        cond = f" AND ({where})" if where else ""
        last = -(2 ** 63)
        sel = ", ".join(["key"] + [_q(c) for c in names])
        while True:
            page = self.con.execute(f"SELECT {sel} FROM evaluations WHERE study = ? AND key > ?"
                                    f"{cond} ORDER BY key LIMIT ?",
                                    (study, last, *params, _PAGE)).fetchall()
            if not page:
                return
            for r in page:
                d = {"key": r[0]}
                for c, b, v in zip(names, conv, r[1:]):
                    d[c] = bool(v) if b and v is not None else v
                yield d
            last = page[-1][0]

    def histories(self, study: str, keys_below: int | None = None
                  ) -> Iterator[tuple[int, dict[str, bytes]]]:
        """``(key, {name: bytes})`` of the stored histories, in key order."""
        sql = "SELECT key, name, data FROM histories WHERE study = ?"
        args: tuple = (study,)
        if keys_below is not None:
            sql += " AND key < ?"
            args += (keys_below,)
        current, out = None, {}
        for key, name, data in self.con.execute(sql + " ORDER BY key, name", args):
            if key != current and current is not None:
                yield current, out
                out = {}
            current = key
            out[name] = data
        if current is not None:
            yield current, out

    def query(self, sql: str, params: Sequence = ()) -> sqlite3.Cursor:
        """A read-only SQL query over the tables (for reports)."""
        return self.con.execute(sql, params)
