"""Benchmark: {interconnect, fast} backend × {LSODA, CVODE-Adams, CVODE-BDF}.

Measures, side by side in one process, for the 200 s hysteresis AATC run and
for the six-run comparison, wall time and right-hand-side evaluations of
both backends with each method (same tolerances), the cost of one
right-hand-side call in µs, and the ratios. Each number is the median of
``--repeats`` runs after a warm-up (numba compilation or cache load,
imports); the interconnect backend's six-run comparison with scipy methods
takes ~8 min a repeat, so it has its own ``--ic-comparison-repeats``.
Also the cold start: whole ``hfvctl simulate`` processes, the first with an
empty numba cache (as after a fresh install), then warm ones.
Results go to a JSON file and a table.

    python analysis/bench_simulation.py                 # full (≈ 30 min)
    python analysis/bench_simulation.py --quick         # smoke test (≈ 1 min)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from hfvctl._io import atomic_write_text
from hfvctl.closedloop import ClosedLoopSpec
from hfvctl.fast import fuse, numba_available
from hfvctl.scenarios import Scenario, SolverSettings, run
from hfvctl.study import comparison_scenarios


def rhs_call_cost(case: str = "hysteresis", repeats: int = 5, number: int = 2000) -> dict:
    """Median µs per right-hand-side call of each backend at the initial state."""
    spec = ClosedLoopSpec("aatc", case, "tuned")
    sys_ = spec.build()
    x0 = spec.initial_state(sys_)
    u = np.array([8000.0, 86000.0, 0.0, 0.0, 0.0])
    out = {}
    engines = ["numpy"] + (["numba"] if numba_available() else [])
    funcs = {"interconnect": lambda: sys_.dynamics(1.0, x0, u)}
    for engine in engines:
        loop = fuse(spec, tuple(u), engine)
        loop.rhs(1.0, x0)  # warm-up (compile or load)
        funcs[f"fast[{engine}]"] = (lambda f: (lambda: f(1.0, x0)))(loop.rhs)
    for name, f in funcs.items():
        times = timeit.repeat(f, number=number, repeat=repeats)
        out[name] = statistics.median(times) / number * 1e6
    return out


def time_runs(scenarios, backend: str, repeats: int) -> dict:
    """Median wall time and RHS calls of running ``scenarios`` one after another."""
    walls, calls, statuses = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        results = [run(s, backend=backend) for s in scenarios]
        walls.append(time.perf_counter() - start)
        calls.append(sum(r.solver_stats["rhs_evaluations"] for r in results))
        statuses = [r.status for r in results]
        print(f"  {backend:<12} {scenarios[0].solver.method:<12} {walls[-1]:8.2f} s  "
              f"{calls[-1]:>9d} RHS evaluations", flush=True)
    return {"wall_s": statistics.median(walls), "wall_all_s": walls,
            "rhs_calls": int(statistics.median(calls)), "status": statuses}


def cold_start(repeats: int) -> dict:
    """Whole-process wall time of ``hfvctl simulate`` (200 s hysteresis AATC, no figures).

    The first process gets an empty numba cache (what a fresh install or a new
    Dask worker pays: compilation); the others reuse that cache.
    """
    out: dict = {}
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as res:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cmd = [sys.executable, "-m", "hfvctl.cli", "simulate", "--case", "hysteresis",
               "--no-figures", "--out", res]
        walls = []
        for k in range(repeats + 1):
            start = time.perf_counter()
            subprocess.run(cmd, env=env, check=True, capture_output=True)
            walls.append(time.perf_counter() - start)
            print(f"  {'cold' if k == 0 else 'warm'} process {walls[-1]:6.2f} s", flush=True)
    out["first_process_empty_numba_cache_s"] = walls[0]
    out["warm_process_s"] = statistics.median(walls[1:])
    return out


METHODS = ("LSODA", "CVODE-Adams", "CVODE-BDF")
BACKENDS = ("interconnect", "fast")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ic-lsoda-repeats", type=int, default=5,
                    help="repeats of the interconnect LSODA / BDF runs (≈ 1-3 min each)")
    ap.add_argument("--ic-comparison-repeats", type=int, default=1,
                    help="repeats of the interconnect six-run comparison (≈ 8 min each "
                         "with LSODA)")
    ap.add_argument("--t-final", type=float, default=200.0)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--backends", default=",".join(BACKENDS))
    ap.add_argument("--quick", action="store_true", help="1 repeat, 20 s horizon")
    ap.add_argument("--skip-comparison", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"
                                         / "bench_simulation.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats, args.ic_comparison_repeats, args.t_final = 1, 1, 20.0
        args.ic_lsoda_repeats = 1
    methods = args.methods.split(",")
    backends = args.backends.split(",")
    solvers = {m: SolverSettings(method=m) for m in methods}

    print("warm-up ...", flush=True)
    for solver in solvers.values():
        warm = Scenario(case="hysteresis", t_final=1.0, solver=solver)
        for b in backends:
            run(warm, backend=b)

    ref = next(iter(solvers.values()))
    report = {"machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                          "numba": numba_available()},
              "settings": {"methods": methods, "rtol": ref.rtol, "atol": ref.atol,
                           "atol_large": ref.atol_large, "t_final": args.t_final,
                           "repeats": args.repeats, "ic_lsoda_repeats": args.ic_lsoda_repeats,
                           "ic_comparison_repeats": args.ic_comparison_repeats}}
    print("cost of one RHS call ...", flush=True)
    report["rhs_call_us"] = rhs_call_cost(repeats=max(args.repeats, 3))

    benches = {"hysteresis_aatc": lambda solver: [Scenario(
        case="hysteresis", controller="aatc", t_final=args.t_final, solver=solver)]}
    if not args.skip_comparison:
        benches["six_run_comparison"] = lambda solver: comparison_scenarios(
            t_final=args.t_final, solver=solver)
    lines = [f"{'benchmark':<22}{'backend':<14}{'method':<13}{'wall s (median)':>16}"
             f"{'RHS evals':>11}{'vs LSODA':>10}"]
    for name, make in benches.items():
        print(f"{name}:", flush=True)
        entry: dict = {}
        for b in backends:
            entry[b] = {}
            for m, solver in solvers.items():
                reps = args.repeats
                if b == "interconnect":
                    reps = (args.ic_comparison_repeats if name == "six_run_comparison"
                            else args.repeats if m == "CVODE-Adams" else args.ic_lsoda_repeats)
                entry[b][m] = time_runs(make(solver), b, reps)
            for m in methods:
                e = entry[b][m]
                ratio = entry[b]["LSODA"]["wall_s"] / e["wall_s"] if "LSODA" in methods else 0
                lines.append(f"{name:<22}{b:<14}{m:<13}{e['wall_s']:>16.3f}"
                             f"{e['rhs_calls']:>11d}{ratio:>9.1f}×")
        report[name] = entry
    print("cold start ...", flush=True)
    report["cold_start"] = cold_start(max(args.repeats, 3) if not args.quick else 1)
    cost = report["rhs_call_us"]
    fast_key = "fast[numba]" if "fast[numba]" in cost else "fast[numpy]"
    report["rhs_call_ratio"] = cost["interconnect"] / cost[fast_key]
    lines.append("")
    for k, v in cost.items():
        lines.append(f"one RHS call, {k:<16}{v:>8.2f} µs")
    lines.append(f"RHS call ratio (interconnect / {fast_key}): {report['rhs_call_ratio']:.1f}×")
    cs = report["cold_start"]
    lines.append(f"hfvctl simulate (200 s hysteresis AATC), whole process: first with an empty "
                 f"numba cache {cs['first_process_empty_numba_cache_s']:.1f} s, warm "
                 f"{cs['warm_process_s']:.1f} s")
    table = "\n".join(lines)
    report["table"] = table
    out = Path(args.out)
    atomic_write_text(out, json.dumps(report, indent=2) + "\n")
    print(table)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
