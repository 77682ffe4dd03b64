"""Measurement behind the campaign store's engine: SQLite (standard library) vs DuckDB.

A synthetic campaign of ``--rows`` rows shaped like hfvctl's (65 columns: the
run, case, controller, status and chattering reason, ~60 floats), written in
transactions of ``--batch`` rows as the campaign client writes them; then the
resume check (every key of the study, in order), a summary (per
case/controller: counts, and the 5/50/95 % quantiles of three metrics over the
ok rows) and the file size. Both engines on the same rows, one after the other.

    python analysis/store_choice.py --rows 1000000       # writes analysis/results/store_choice.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FLOATS = [f"f{i:02d}" for i in range(57)] + ["e_V_final", "e_h_final", "max_abs_e_h_after_20s"]


def _batches(rows: int, batch: int):
    rng = np.random.default_rng(0)
    for start in range(0, rows, batch):
        n = min(batch, rows - start)
        vals = rng.standard_normal((n, len(FLOATS)))
        out = []
        for j in range(n):
            k = start + j
            out.append((k, k // 2, "hysteresis", ("aatc", "catc")[k % 2],
                        "ok" if k % 50 else "diverged", "none", *map(float, vals[j])))
        yield out


def _sqlite(path: Path, rows: int, batch: int) -> dict:
    import sqlite3

    con = sqlite3.connect(path, isolation_level=None)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=NORMAL")
    cols = ", ".join(f'"{c}" REAL' for c in FLOATS)
    con.execute("CREATE TABLE rows (study TEXT, key INTEGER, run INTEGER, cs TEXT, ctrl TEXT, "
                f"status TEXT, reason TEXT, {cols}, PRIMARY KEY (study, key))")
    sql = f"INSERT OR IGNORE INTO rows VALUES ('c', {', '.join('?' * (6 + len(FLOATS)))})"
    t0 = time.perf_counter()
    for b in _batches(rows, batch):
        con.execute("BEGIN")
        con.executemany(sql, b)
        con.execute("COMMIT")
    write = time.perf_counter() - t0
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    t0 = time.perf_counter()
    last, count = -1, 0
    while True:  # keyset pages, as the store's resume check reads them
        page = con.execute("SELECT key FROM rows WHERE study='c' AND key > ? ORDER BY key "
                           "LIMIT 65536", (last,)).fetchall()
        if not page:
            break
        count += len(page)
        last = page[-1][0]
    resume = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary = {}
    for cs, ctrl, n in con.execute("SELECT cs, ctrl, count(*) FROM rows GROUP BY cs, ctrl"):
        s = {"runs": n}
        for m in ("e_V_final", "e_h_final", "max_abs_e_h_after_20s"):
            vals = con.execute(f'SELECT abs("{m}") FROM rows WHERE cs=? AND ctrl=? AND '
                               f"status='ok' ORDER BY 1", (cs, ctrl))
            k = con.execute("SELECT count(*) FROM rows WHERE cs=? AND ctrl=? AND status='ok'",
                            (cs, ctrl)).fetchone()[0]
            want = {int(np.floor(q * (k - 1))) for q in (0.05, 0.5, 0.95)}
            want |= {int(np.ceil(q * (k - 1))) for q in (0.05, 0.5, 0.95)}
            s[m] = [v for i, (v,) in enumerate(vals) if i in want]
        summary[f"{cs}/{ctrl}"] = s
    summ = time.perf_counter() - t0
    con.close()
    return {"write_s": write, "rows_per_s": rows / write, "resume_check_s": resume,
            "keys": count, "summary_s": summ, "file_mb": path.stat().st_size / 1e6}


def _duckdb(path: Path, rows: int, batch: int) -> dict:
    import duckdb
    import pyarrow as pa

    con = duckdb.connect(str(path))
    cols = ", ".join(f'"{c}" DOUBLE' for c in FLOATS)
    con.execute("CREATE TABLE rows (study TEXT, key BIGINT, run BIGINT, cs TEXT, ctrl TEXT, "
                f"status TEXT, reason TEXT, {cols}, PRIMARY KEY (study, key))")
    names = ["key", "run", "cs", "ctrl", "status", "reason"] + FLOATS
    t0 = time.perf_counter()
    for b in _batches(rows, batch):
        # DuckDB's fast path is a columnar batch (executemany of tuples is ~100x slower)
        tbl = pa.Table.from_arrays([pa.array(c) for c in zip(*b)], names=names)  # noqa: F841
        con.execute("BEGIN")
        con.execute("INSERT OR IGNORE INTO rows SELECT 'c', * FROM tbl")
        con.execute("COMMIT")
    write = time.perf_counter() - t0
    con.execute("CHECKPOINT")
    t0 = time.perf_counter()
    last, count = -1, 0
    while True:
        page = con.execute("SELECT key FROM rows WHERE study='c' AND key > ? ORDER BY key "
                           "LIMIT 65536", [last]).fetchall()
        if not page:
            break
        count += len(page)
        last = page[-1][0]
    resume = time.perf_counter() - t0
    t0 = time.perf_counter()
    q = ", ".join(f'quantile_cont(abs("{m}"), [0.05, 0.5, 0.95])' for m in
                  ("e_V_final", "e_h_final", "max_abs_e_h_after_20s"))
    con.execute(f"SELECT cs, ctrl, count(*), {q} FROM rows WHERE status='ok' "
                "GROUP BY cs, ctrl").fetchall()
    summ = time.perf_counter() - t0
    con.close()
    return {"write_s": write, "rows_per_s": rows / write, "resume_check_s": resume,
            "keys": count, "summary_s": summ, "file_mb": path.stat().st_size / 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--engines", default="sqlite,duckdb")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "store_choice.json"))
    args = ap.parse_args(argv)
    report = {"rows": args.rows, "batch": args.batch, "columns": 7 + len(FLOATS),
              "cpu_count": os.cpu_count(), "engines": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.engines.split(","):
            fn = {"sqlite": _sqlite, "duckdb": _duckdb}[name]
            res = fn(Path(tmp) / f"store.{name}", args.rows, args.batch)
            res["peak_rss_mb_so_far"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
            report["engines"][name] = res
            print(name, json.dumps(res), flush=True)
    if name == "duckdb":
        import duckdb

        report["duckdb_version"] = duckdb.__version__
    import sqlite3

    report["sqlite_version"] = sqlite3.sqlite_version
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    tmp_out = Path(args.out).with_suffix(".tmp")
    tmp_out.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(tmp_out, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
