"""Benchmark: interconnect vs fast backend on the same runs and solver settings.

Measures, for the 200 s hysteresis AATC run and for the six-run comparison,
wall time and right-hand-side calls of both backends (same solver method and
tolerances), the cost of one right-hand-side call in µs, and the ratios.
Each number is the median of ``--repeats`` runs after a warm-up (numba
compilation or cache load, imports). Results go to a JSON file and a table.

    python analysis/bench_simulation.py                 # full (≈ 45 min)
    python analysis/bench_simulation.py --quick         # smoke test (≈ 1 min)
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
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
    funcs = {"interconnect": lambda: sys_._rhs(1.0, x0, u)}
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
        print(f"  {backend:<12} {walls[-1]:8.2f} s  {calls[-1]:>9d} RHS calls", flush=True)
    return {"wall_s": statistics.median(walls), "wall_all_s": walls,
            "rhs_calls": int(statistics.median(calls)), "status": statuses}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--t-final", type=float, default=200.0)
    ap.add_argument("--method", default="LSODA")
    ap.add_argument("--quick", action="store_true", help="1 repeat, 20 s horizon")
    ap.add_argument("--skip-comparison", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"
                                         / "bench_simulation.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats, args.t_final = 1, 20.0
    solver = SolverSettings(method=args.method)

    print("warm-up ...", flush=True)
    warm = Scenario(case="hysteresis", t_final=1.0, solver=solver)
    run(warm, backend="fast")
    run(warm, backend="interconnect")

    report = {"machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                          "numba": numba_available()},
              "settings": {"method": args.method, "rtol": solver.rtol, "atol": solver.atol,
                           "atol_large": solver.atol_large, "t_final": args.t_final,
                           "repeats": args.repeats}}
    print("cost of one RHS call ...", flush=True)
    report["rhs_call_us"] = rhs_call_cost(repeats=max(args.repeats, 3))

    benches = {"hysteresis_aatc": [Scenario(case="hysteresis", controller="aatc",
                                            t_final=args.t_final, solver=solver)]}
    if not args.skip_comparison:
        benches["six_run_comparison"] = comparison_scenarios(t_final=args.t_final,
                                                             solver=solver)
    for name, scenarios in benches.items():
        print(f"{name}:", flush=True)
        entry = {b: time_runs(scenarios, b, args.repeats) for b in ("interconnect", "fast")}
        entry["speedup"] = entry["interconnect"]["wall_s"] / entry["fast"]["wall_s"]
        report[name] = entry

    cost = report["rhs_call_us"]
    fast_key = "fast[numba]" if "fast[numba]" in cost else "fast[numpy]"
    report["rhs_call_ratio"] = cost["interconnect"] / cost[fast_key]
    lines = [f"{'benchmark':<22}{'backend':<14}{'wall s (median)':>16}{'RHS evals':>11}"]
    for name in benches:
        for b in ("interconnect", "fast"):
            e = report[name][b]
            lines.append(f"{name:<22}{b:<14}{e['wall_s']:>16.2f}{e['rhs_calls']:>11d}")
        lines.append(f"{'':<22}{'speedup':<14}{report[name]['speedup']:>15.1f}×")
    lines.append("")
    for k, v in cost.items():
        lines.append(f"one RHS call, {k:<16}{v:>8.2f} µs")
    lines.append(f"RHS call ratio (interconnect / {fast_key}): {report['rhs_call_ratio']:.1f}×")
    table = "\n".join(lines)
    report["table"] = table
    out = Path(args.out)
    atomic_write_text(out, json.dumps(report, indent=2) + "\n")
    print(table)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
