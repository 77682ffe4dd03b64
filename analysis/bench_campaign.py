"""Benchmark: a campaign on this machine, serial vs process pool vs Dask LocalCluster.

2 × n runs (AATC and CATC on the same n truth samples; hysteresis; 200 s;
L = 10 %; the default solver). Each executor runs the same campaign into its
own directory; the script checks that all give the same rows, and reports
wall time, runs per second, and each executor's overhead against the serial
run's summed per-run times. With ``--n 1000`` this is the issue's 2 × 1000-run
campaign; smaller ``--n`` extrapolates linearly (runs are independent).

    python analysis/bench_campaign.py --n 1000 --executors processes
    python analysis/bench_campaign.py --n 50            # all three executors
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from hfvctl._io import atomic_write_text
from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--executors", default="serial,processes,dask")
    ap.add_argument("--t-final", type=float, default=200.0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"
                                         / "bench_campaign.json"))
    args = ap.parse_args(argv)
    spec = CampaignSpec(n=args.n, seed=2026, cases=("hysteresis",),
                        controllers=("aatc", "catc"), dispersion="10%", t_final=args.t_final)
    report: dict = {"n_runs": 2 * args.n, "workers": args.workers, "cpu_count": os.cpu_count(),
                    "spec": spec.to_dict(), "executors": {}}
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.executors.split(","):
            workers = 1 if name == "serial" else args.workers
            scheduler = "local" if name == "dask" else None
            start = time.perf_counter()
            run_campaign(spec, Path(tmp) / name, workers=workers, scheduler=scheduler)
            wall = time.perf_counter() - start
            rows[name] = read_rows(Path(tmp) / name / "runs.csv")
            busy = sum(r["wall_time_s"] for r in rows[name])
            report["executors"][name] = {
                "wall_s": wall, "runs_per_s": 2 * args.n / wall, "sum_run_s": busy,
                "mean_run_s": busy / (2 * args.n),
                # > 1: time lost to process start-up, numba cache loads, scheduling, I/O
                "overhead_vs_ideal": wall / (busy / workers),
                "extrapolated_2x1000_s": wall * 1000 / args.n}
            print(f"{name:<10} {wall:8.1f} s  {2 * args.n / wall:6.2f} runs/s  "
                  f"mean run {busy / (2 * args.n):.3f} s", flush=True)
    names = list(rows)
    strip = [[{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows[n]]
             for n in names]
    report["identical_rows"] = all(json.dumps(s, default=str) == json.dumps(strip[0],
                                                                             default=str)
                                   for s in strip)
    report["status_counts"] = {s: sum(r["status"] == s for r in rows[names[0]])
                               for s in {r["status"] for r in rows[names[0]]}}
    atomic_write_text(Path(args.out), json.dumps(report, indent=2) + "\n")
    print(json.dumps({k: v for k, v in report.items() if k != "spec"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
