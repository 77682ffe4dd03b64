"""Benchmark: campaigns at scale (issue 15). Three parts, each into analysis/results/.

``first-line``
    ``hfvctl campaign --n N`` for N = 10⁶ and 10⁸ (serial and on a Dask
    LocalCluster): seconds from the start of the process to its first progress
    line (``0/N runs``); then SIGINT.
``scale``
    ``hfvctl campaign --n N --controllers aatc --t-final T --scheduler local
    --workers 2 --no-figures``: the client process's RSS sampled every second
    (peak, and peak after the first minute), the time to the first progress
    line, the run rate, the sum of the per-run times against the wall time;
    then the store's write rate for records of the same shape, in the
    client's batches.
``store``
    a synthetic store of ``--rows`` rows (the columns of a real campaign,
    random values): the resume check (open, compare the spec, count, walk the
    pending tasks: none) and ``summary.json``, ``runs.csv``, ``runs.parquet``,
    each timed, in a fresh process whose peak RSS is reported; then the same
    ``hfvctl campaign`` command rerun on it end to end.

    nice -n 10 python analysis/bench_campaign_scale.py first-line
    nice -n 10 python analysis/bench_campaign_scale.py scale --n 50000 --t-final 0.5
    nice -n 10 python analysis/bench_campaign_scale.py store --rows 1000000
    nice -n 10 python analysis/bench_campaign_scale.py overhead --tasks 20000

``memory``
    the client's RSS through a campaign whose workers return a copy of one real
    record and do no work (``run_campaign`` on Dask, the store, the commits:
    everything but the runs), sampled every 5 s, in a fresh process per
    variant, alternating: ``before`` (the scheduler inside the client process,
    Dask's ``LocalCluster``, and an 8 MB SQLite page cache) and ``after`` (a
    ``SubprocessCluster`` and a 1 MB cache, what ``--scheduler local`` does
    now); then the store's rows/s with each cache size, alternating.

    nice -n 10 python analysis/bench_campaign_scale.py memory --tasks 20000 --repeats 2

``finish``
    what a campaign does after its last run (``runs.csv``, ``runs.parquet``,
    ``summary.json`` from the store: :func:`hfvctl.studies.campaign.finish`), on the
    store a ``scale`` run left and on a copy cut to a tenth of its rows, each
    in a fresh process: the RSS before and the peak after, so the rise at the
    end of a ``scale`` run can be told from growth with n.

    nice -n 10 python analysis/bench_campaign_scale.py finish --dir /tmp/scale50k --n 50000

``overhead``
    records per second through ``execute`` on a LocalCluster of 2 workers
    with tasks that return a record of a real one's size and do no work: the
    ceiling the client and scheduler put on the run rate (batch 1 and 10).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
CLI = [sys.executable, "-m", "hfvctl.cli"]


def _save(name: str, report: dict) -> None:
    RESULTS.mkdir(exist_ok=True)
    tmp = RESULTS / f"{name}.json.tmp"
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(tmp, RESULTS / f"{name}.json")
    print(json.dumps(report, indent=2))


def _rss_mb(pid: int, field: str = "VmRSS") -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def first_line(args) -> dict:
    report = {}
    for n in (10 ** 6, 10 ** 8):
        for how, extra in (("serial", ["--workers", "1"]),
                           ("dask_local", ["--scheduler", "local", "--workers", "2"])):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.monotonic()
                p = subprocess.Popen(CLI + ["campaign", "--n", str(n), "--t-final", "1",
                                            "--no-figures", "--out", tmp] + extra,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True)
                line = p.stdout.readline().strip()
                dt = time.monotonic() - t0
                second = p.stdout.readline().strip()  # the first rate line (5 s later)
                dt2 = time.monotonic() - t0
                p.send_signal(signal.SIGINT)
                p.communicate(timeout=120)
                report[f"n={n:.0e} {how}"] = {"first_line_s": dt, "first_line": line,
                                              "second_line_s": dt2, "second_line": second,
                                              "exit": p.returncode}
                print(report[f"n={n:.0e} {how}"], flush=True)
    return report


def scale(args) -> dict:
    from hfvctl.studies.campaign import CampaignSpec, CampaignStore
    from hfvctl.studies.executor import auto_batch

    out = Path(args.out or tempfile.mkdtemp(prefix="hfvctl-scale-"))
    argv = CLI + ["campaign", "--n", str(args.n), "--controllers", "aatc", "--t-final",
                  str(args.t_final), "--scheduler", "local", "--workers", "2", "--no-figures",
                  "--out", str(out)]
    t0 = time.monotonic()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[float, float]] = []
    lines: list[tuple[float, str]] = []

    def read():
        for line in p.stdout:
            lines.append((time.monotonic() - t0, line.rstrip()))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    while p.poll() is None:
        rss = _rss_mb(p.pid)
        if rss is not None:
            samples.append((time.monotonic() - t0, rss))
        time.sleep(1.0)
    reader.join(timeout=10)
    wall = time.monotonic() - t0
    err = p.stderr.read()
    spec = CampaignSpec(n=args.n, controllers=("aatc",), t_final=args.t_final)
    store = CampaignStore(out)
    store.open(spec)
    count = store.count()
    busy = store.store.query("SELECT sum(wall_time_s) FROM evaluations").fetchone()[0]
    statuses = dict(store.store.query("SELECT status, count(*) FROM evaluations GROUP BY 1"))
    # the store's write rate for records of this shape, in the client's batch size
    sample = [{"row": r, "history": {}} for r, _ in zip(store.rows(), range(256))]
    size_mb = (out / "store.sqlite").stat().st_size / 1e6
    store.close()
    wspec = CampaignSpec(n=200 * 256, controllers=("aatc",), t_final=args.t_final)
    with tempfile.TemporaryDirectory() as tmp:
        ws = CampaignStore(tmp)
        ws.open(wspec)
        tw = time.perf_counter()
        for b in range(200):
            ws.write_many([{"row": {**r["row"], "run": b * 256 + i}, "history": r["history"]}
                           for i, r in enumerate(sample)])
        write_rate = 200 * 256 / (time.perf_counter() - tw)
        ws.close()
    after = [r for t, r in samples if t >= 60.0]
    # the last run's progress line: what follows is finish() (runs.csv, parquet, summary)
    last_run = max((t for t, line in lines if f"{count}/{args.n} runs" in line), default=wall)
    during = [r for t, r in samples if 60.0 <= t <= last_run]
    first = next((t for t, line in lines if "runs (" in line and "/" in line), None)
    run_rate = count / wall
    report = {
        "command": " ".join(argv[2:]), "exit": p.returncode, "stderr": err[-2000:],
        "runs": count, "statuses": statuses, "wall_s": wall, "runs_per_s": run_rate,
        "sum_run_s": busy, "mean_run_s": busy / max(count, 1),
        "ideal_wall_s_on_2_workers": busy / 2, "wall_over_ideal": wall / (busy / 2),
        "first_progress_line_s": first, "first_progress_line": lines[0][1] if lines else None,
        "client_peak_rss_mb": max(r for _, r in samples),
        "client_peak_rss_after_60s_mb": max(after) if after else None,
        "client_rss_at_60s_mb": after[0] if after else None,
        "client_rss_last_mb": samples[-1][1],
        "last_run_s": last_run,
        "client_peak_rss_60s_to_last_run_mb": max(during) if during else None,
        "client_peak_rss_after_last_run_mb": max((r for t, r in samples if t > last_run),
                                                 default=None),
        "rss_samples_every_30s": [(round(t), round(r, 1)) for t, r in samples[::30]],
        "store_write_rows_per_s": write_rate, "store_write_over_run_rate": write_rate / run_rate,
        "store_mb": size_mb, "store_bytes_per_row": size_mb * 1e6 / max(count, 1),
        "progress_lines": [line for _, line in lines[:3]] + [line for _, line in lines[-2:]],
        "cpu_count": os.cpu_count(),
        "batch": auto_batch(args.n),
    }
    return report


_CHILD = r"""
import json, resource, sys, time
from hfvctl.studies.campaign import CampaignSpec, CampaignStore, finish, summarize_store, \
    _write_csv, _write_parquet, STUDY
import hfvctl.studies.campaign as c
spec = CampaignSpec(n=int(sys.argv[2]), controllers=("aatc", "catc"), t_final=0.5)
out = {}
t = time.perf_counter()
store = CampaignStore(sys.argv[1]); store.open(spec)
done = store.count(); pending = sum(1 for _ in store.pending(spec))
out["resume_check_s"] = time.perf_counter() - t
out["done"], out["pending"] = done, pending
t = time.perf_counter(); summary = summarize_store(store)
c.atomic_write_text(store.dir / "summary.json", json.dumps(summary, indent=2) + "\n")
out["summary_json_s"] = time.perf_counter() - t
cols = store.store.columns(STUDY)
t = time.perf_counter(); _write_csv(store, cols, store.dir / "runs.csv")
out["runs_csv_s"] = time.perf_counter() - t
t = time.perf_counter(); _write_parquet(store, cols, store.dir / "runs.parquet")
out["runs_parquet_s"] = time.perf_counter() - t
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(out))
"""


_FINISH_CHILD = r"""
import json, resource, sys, time
from hfvctl.studies.campaign import CampaignSpec, CampaignStore, finish
store = CampaignStore(sys.argv[1])
store.open(CampaignSpec(n=int(sys.argv[2]), controllers=("aatc",), t_final=float(sys.argv[3])))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t = time.perf_counter()
finish(store)
print(json.dumps({"rows": store.count(), "rss_before_finish_mb": before,
                  "peak_rss_after_finish_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                  / 1024, "finish_s": time.perf_counter() - t}))
"""


def finish_bench(args) -> dict:
    import shutil
    import sqlite3

    report = {"command": f"finish --dir {args.dir} --n {args.n} --t-final {args.t_final}"}
    with tempfile.TemporaryDirectory() as tmp:
        for label, keep in (("tenth", args.n // 10), ("all", args.n)):
            d = Path(tmp) / label
            shutil.copytree(args.dir, d, ignore=shutil.ignore_patterns("runs.*", "summary.json"))
            with sqlite3.connect(d / "store.sqlite") as db:
                db.execute("DELETE FROM evaluations WHERE run >= ?", (keep,))
                db.execute("DELETE FROM histories WHERE key NOT IN (SELECT key FROM evaluations)")
            r = subprocess.run([sys.executable, "-c", _FINISH_CHILD, str(d), str(args.n),
                                str(args.t_final)], capture_output=True, text=True, check=True)
            report[label] = json.loads(r.stdout.splitlines()[-1])
            report[label]["finish_rss_rise_mb"] = (report[label]["peak_rss_after_finish_mb"]
                                                   - report[label]["rss_before_finish_mb"])
            print(label, report[label], flush=True)
    return report


def store_bench(args) -> dict:
    import numpy as np

    from hfvctl.studies.campaign import CampaignSpec, CampaignStore

    n = args.rows // 2
    spec = CampaignSpec(n=n, controllers=("aatc", "catc"), t_final=0.5)
    cols = spec.columns()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.dir or scratch
        store = CampaignStore(tmp)
        store.open(spec)
        t0 = time.perf_counter()
        if store.count() == spec.n_tasks:  # --dir of an earlier fill: reuse it
            store.close()
            return _store_steps(tmp, n, len(cols), None)
        batch = []
        statuses = ("ok",) * 8 + ("diverged", "no_trim")
        for i, case, k in spec.tasks():
            row = {c: float(v) for c, v in zip(cols, rng.standard_normal(len(cols)))}
            row.update(run=i, case=case, controller=k, status=statuses[i % 10],
                       chattering=bool(i % 7 == 0), chattering_reason="none", diverged_at=None,
                       rhs_evaluations=1000)
            batch.append({"row": row, "history": {}})
            if len(batch) == 10000:
                store.write_many(batch)
                batch = []
        store.write_many(batch)
        store.close()
        return _store_steps(tmp, n, len(cols), time.perf_counter() - t0)


def _store_steps(tmp: str, n: int, ncols: int, fill: float | None) -> dict:
    size = (Path(tmp) / "store.sqlite").stat().st_size / 1e6
    wrap = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)")
    r = subprocess.run([sys.executable, "-c", wrap, sys.executable, "-c", _CHILD, tmp,
                        str(n)], capture_output=True, text=True, check=True)
    child = json.loads(r.stdout.splitlines()[0])
    t0 = time.perf_counter()
    r2 = subprocess.run([sys.executable, "-c", wrap] + CLI + [
        "campaign", "--n", str(n), "--controllers", "aatc,catc", "--t-final", "0.5",
        "--out", tmp], capture_output=True, text=True)
    rerun = time.perf_counter() - t0
    return {"rows": 2 * n, "columns": ncols, "fill_s": fill, "store_mb": size,
            "steps": child, "cli_rerun": {"wall_s": rerun, "exit": r2.returncode,
                                          "peak_rss_mb": float(r2.stdout.splitlines()[-1])
                                          if r2.returncode == 0 else None,
                                          "stderr": r2.stderr[-500:],
                                          "note": "same command again: spec check, count, "
                                                  "runs.csv, runs.parquet, summary.json, "
                                                  "figure of the first 1000 runs"}}


def _fake_record(spec, task):
    # a record of a real one's size (65 columns, 1 Hz histories of a 200 s run), no run
    row = {f"c{i}": float(i) for i in range(60)}
    row.update(run=task, case="hysteresis", controller="aatc", status="ok", chattering=False)
    return {"key": str(task), "row": row, "history": {k: [0.0] * 201 for k in
                                                      ("t", "abs_e_V", "abs_e_h")}}


def overhead(args) -> dict:
    """Tasks per second the client + scheduler sustain with tasks that do no work (a
    LocalCluster of 2 workers on this machine): the ceiling of a campaign's run rate."""
    from hfvctl.studies.executor import execute

    report = {}
    for batch in (1, 10):
        got: list = []
        rss: list[tuple[int, float]] = []  # (records so far, this process's RSS)

        def on_done(rec, got=got, rss=rss):
            got.append(None)  # keep nothing: what grows is Dask's and the client's own
            if len(got) % 1000 == 0:
                rss.append((len(got), _rss_mb(os.getpid())))
        t0 = time.perf_counter()
        execute(_fake_record, 0, range(args.tasks), on_done, workers=2, scheduler="local",
                batch=batch)
        wall = time.perf_counter() - t0
        report[f"batch={batch}"] = {"records": len(got), "wall_s": wall,
                                    "records_per_s": len(got) / wall,
                                    "dask_tasks_per_s": len(got) / batch / wall,
                                    "rss_mb_by_records": rss[::max(1, len(rss) // 10)] + rss[-1:],
                                    "note": "wall includes the LocalCluster start (~3-5 s)"}
        print(report[f"batch={batch}"], flush=True)
    return report


_MEMORY_CHILD = r"""
import json, sys, threading, time
import hfvctl.studies.campaign as C
import hfvctl.studies.store as S

variant, n, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
spec = C.CampaignSpec(n=n, seed=0, controllers=("aatc",), t_final=0.5)
template = C.run_record(spec, (0, "hysteresis", "aatc"))
if variant == "before":
    from distributed import LocalCluster

    C._local_cluster = lambda w: LocalCluster(n_workers=w, threads_per_worker=1,
                                              processes=True, host="127.0.0.1",
                                              dashboard_address=None)
    init = S.Store.__init__

    def eight_mb(self, *a, **k):
        init(self, *a, **k)
        self.con.execute("PRAGMA cache_size=-8192")
    S.Store.__init__ = eight_mb


def fake(spec, task, template=template):
    row = dict(template["row"], run=task[0])
    return {"key": C._task_key(task), "row": row, "history": template["history"],
            "message": ""}


C.run_record = fake
samples, t0, done = [], time.monotonic(), [0]


def rss():
    with open("/proc/self/status") as f:
        return next(int(x.split()[1]) / 1024 for x in f if x.startswith("VmRSS"))


def progress(count, total, record):
    done[0] = count


stop = threading.Event()


def watch():
    while not stop.wait(5.0):
        samples.append((round(time.monotonic() - t0, 1), done[0], round(rss(), 1)))


threading.Thread(target=watch, daemon=True).start()
C.run_campaign(spec, out, workers=2, scheduler="local", progress=progress)
stop.set()
print(json.dumps({"samples": samples, "wall_s": time.monotonic() - t0}))
"""


def memory(args) -> dict:
    import statistics

    report: dict = {"tasks": args.tasks, "runs": []}
    for variant in ("before", "after") * args.repeats:
        with tempfile.TemporaryDirectory() as tmp:
            r = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, variant, str(args.tasks),
                                tmp], capture_output=True, text=True, check=True)
        got = json.loads(r.stdout.splitlines()[-1])
        # the run phase: from the first minute to the last sample before the final pass
        # (csv, parquet, summary), found as the last sample with fewer than n records
        run = [s for s in got["samples"] if s[1] < args.tasks]
        after = [s for s in run if s[0] >= 60.0] or run[-1:]
        first, last = after[0], run[-1]
        growth = (last[2] - first[2]) * 1024 / max(1, last[1] - first[1])
        entry = {"variant": variant, "rss_mb_at_60s": first[2], "rss_mb_end_of_runs": last[2],
                 "records_between": last[1] - first[1], "kb_per_record_after_60s": growth,
                 "peak_rss_mb": max(s[2] for s in got["samples"]), "wall_s": got["wall_s"],
                 "samples": got["samples"][::max(1, len(got["samples"]) // 20)]}
        report["runs"].append(entry)
        print({k: v for k, v in entry.items() if k != "samples"}, flush=True)
    for v in ("before", "after"):
        report[f"median_kb_per_record_{v}"] = statistics.median(
            e["kb_per_record_after_60s"] for e in report["runs"] if e["variant"] == v)
    report["store_rows_per_s"] = _cache_rates()
    return report


def _cache_rates(rows: int = 40000, repeats: int = 3) -> dict:
    """Rows per second into a fresh store in batches of COMMIT_EVERY[0], the page cache
    1 MB or 8 MB, alternating (medians)."""
    import statistics

    from hfvctl.studies.campaign import CampaignSpec
    from hfvctl.studies.engine import COMMIT_EVERY
    from hfvctl.studies.store import Store

    spec = CampaignSpec(n=rows, controllers=("aatc",), t_final=0.5)
    cols = spec.columns()
    row = {c: 0.5 for c in cols}
    row.update(case="hysteresis", controller="aatc", status="ok", chattering=False,
               chattering_reason="none", diverged_at=None)
    rates: dict[str, list[float]] = {"1MB": [], "8MB": []}
    for _ in range(repeats):
        for label, kib in (("1MB", 1024), ("8MB", 8192)):
            with tempfile.TemporaryDirectory() as tmp:
                st = Store(Path(tmp) / "s.sqlite")
                st.con.execute(f"PRAGMA cache_size=-{kib}")
                st.open_study("c", "campaign", "x", cols)
                t0 = time.perf_counter()
                for k in range(0, rows, COMMIT_EVERY[0]):
                    st.write("c", [(i, dict(row, run=i)) for i in
                                   range(k, min(rows, k + COMMIT_EVERY[0]))])
                rates[label].append(rows / (time.perf_counter() - t0))
                st.close()
    return {k: {"median": statistics.median(v), "all": v} for k, v in rates.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("first-line")
    sp = sub.add_parser("scale")
    sp.add_argument("--n", type=int, default=50000)
    sp.add_argument("--t-final", type=float, default=0.5)
    sp.add_argument("--out", default=None)
    sp = sub.add_parser("store")
    sp.add_argument("--rows", type=int, default=1_000_000)
    sp.add_argument("--dir", default=None, help="keep (or reuse) the synthetic store here")
    sp = sub.add_parser("finish")
    sp.add_argument("--dir", required=True, help="a store a `scale` run left")
    sp.add_argument("--n", type=int, default=50000)
    sp.add_argument("--t-final", type=float, default=0.5)
    sp = sub.add_parser("overhead")
    sp.add_argument("--tasks", type=int, default=20000)
    sp = sub.add_parser("memory")
    sp.add_argument("--tasks", type=int, default=20000)
    sp.add_argument("--repeats", type=int, default=2, help="before/after pairs")
    args = ap.parse_args(argv)
    if args.what == "first-line":
        _save("bench_campaign_first_line", first_line(args))
    elif args.what == "scale":
        _save(f"bench_campaign_scale_n{args.n}", scale(args))
    elif args.what == "memory":
        _save("bench_campaign_memory", memory(args))
    elif args.what == "finish":
        _save(f"bench_campaign_finish_n{args.n}", finish_bench(args))
    elif args.what == "overhead":
        _save("bench_campaign_overhead", overhead(args))
    else:
        _save("bench_campaign_store", store_bench(args))
    print("bench peak rss (this process) MB",
          resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return 0


if __name__ == "__main__":
    sys.exit(main())
