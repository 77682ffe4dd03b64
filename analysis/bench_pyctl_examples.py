"""hfvctl.input_output_response against control.input_output_response on python-control's examples.

Side by side in one process, on each corpus system that runs compiled
(``tests/pyctl_corpus.py``, written after python-control's ``examples/``),
on the example's own grid:

* warm: ``hfvctl.input_output_response`` (CVODES, rtol 1e-10 / atol 1e-12)
  against ``control.input_output_response`` at the same tolerances (LSODA),
  median of ``--repeats`` alternating calls;
* first call: a system built anew (not traced in this process: its trace,
  checks and integrator build included), against python-control at its
  default tolerance (RK45, rtol 1e-3) on the same system;
* the HFV loop: the profile of a warm 200 s hysteresis run, the share of
  its wall time outside CVODES' own calls.

Writes ``analysis/results/bench_pyctl_examples.json``; prints a table.

    python analysis/bench_pyctl_examples.py --repeats 5
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import control as ct
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import pyctl_corpus as corpus  # noqa: E402

import hfvctl  # noqa: E402

TIGHT = dict(rtol=1e-10, atol=1e-12)


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _case_row(make, repeats: int) -> dict | None:
    case = make()
    if case.expected != "compiled":
        return None
    args = (case.timepts, case.inputs, case.initial_state)

    def ours(sys=None, jit=False):
        return hfvctl.input_output_response(sys or case.sys, *args, params=case.params,
                                            jit=jit, **TIGHT)

    def theirs(**kw):
        return ct.input_output_response(case.sys, *args, params=case.params, **kw)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = _timed(lambda: ours(make().sys))      # a new system object: traced anew?
        default = statistics.median(_timed(theirs) for _ in range(3))
        warm, ref = [], []
        for _ in range(repeats):                       # alternate: the machine is shared
            warm.append(_timed(ours))
            ref.append(_timed(lambda: theirs(solve_ivp_method="LSODA",
                                             solve_ivp_kwargs=dict(TIGHT))))
        resp = ours()
        jit_first = _timed(lambda: ours(jit=True))
        jit_warm = statistics.median(_timed(lambda: ours(jit=True)) for _ in range(repeats))
    return {"case": case.name, "source": case.source, "samples": int(np.size(case.timepts)),
            "ours_warm_s": statistics.median(warm), "pyctl_tight_s": statistics.median(ref),
            "speedup": statistics.median(ref) / statistics.median(warm),
            "ours_first_s": first, "pyctl_default_s": default,
            "first_within_default_plus_0.3s": first <= default + 0.3,
            "ours_jit_first_s": jit_first, "ours_jit_warm_s": jit_warm,
            "speedup_jit": statistics.median(ref) / jit_warm,
            "engine": resp.solver_stats["engine"]}


def _hfv_profile(repeats: int) -> dict:
    """A warm 200 s hysteresis run: its wall time, CVODES' share (timed around each CasADi
    call, ``solver_stats['cvodes_s']``), whether its outputs ran as machine code
    (:mod:`hfvctl.sim.native`) and the profile's largest entries outside it."""
    from hfvctl.sim.scenarios import Scenario, run

    sc = Scenario(case="hysteresis", t_final=200.0)
    run(sc)
    totals, shares, checks, outputs, rest = [], [], [], [], []
    for _ in range(repeats):
        t = time.perf_counter()
        r = run(sc)
        total = time.perf_counter() - t
        st = r.solver_stats
        totals.append(total)
        shares.append(1.0 - st["cvodes_s"] / total)
        checks.append(st["check_s"] / total)
        outputs.append(st["outputs_s"] / total)
        rest.append(1.0 - (st["cvodes_s"] + st["check_s"] + st["outputs_s"]) / total)
    prof = cProfile.Profile()
    prof.enable()
    run(sc)
    prof.disable()
    top = sorted(pstats.Stats(prof).stats.items(), key=lambda kv: -kv[1][3])[:25]
    return {"warm_run_s": statistics.median(totals),
            "outputs_native": bool(r.solver_stats.get("outputs_native")),
            "steps": r.solver_stats.get("steps"),
            "outside_cvodes_share": statistics.median(shares),
            "trace_check_share": statistics.median(checks),
            "outputs_share": statistics.median(outputs),
            "python_rest_share": statistics.median(rest),
            "profile_cumulative_s": [(f"{k[0].rsplit('/', 1)[-1]}:{k[1]}({k[2]})", v[3])
                                     for k, v in top]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "analysis" / "results" /
                                         "bench_pyctl_examples.json"))
    a = ap.parse_args()
    rows = [r for r in (_case_row(m, a.repeats) for m in corpus.CASES) if r is not None]
    slow = [r["speedup"] for r in rows if r["pyctl_tight_s"] >= 0.2]
    summary = {
        "median_speedup_where_pyctl_takes_0.2s": statistics.median(slow) if slow else None,
        "systems_counted": len(slow),
        "min_speedup": min(r["speedup"] for r in rows),
        "median_speedup_jit_where_pyctl_takes_0.2s": statistics.median(
            [r["speedup_jit"] for r in rows if r["pyctl_tight_s"] >= 0.2]) if slow else None,
        "min_speedup_jit": min(r["speedup_jit"] for r in rows),
        "all_first_calls_within_default_plus_0.3s": all(
            r["first_within_default_plus_0.3s"] for r in rows),
    }
    out = {"command": f"python analysis/bench_pyctl_examples.py --repeats {a.repeats}",
           "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores",
           "date": time.strftime("%Y-%m-%d"), "python": platform.python_version(),
           "control": ct.__version__, "rows": rows, "summary": summary,
           "hfv_loop": _hfv_profile(a.repeats)}
    for r in rows:
        print(f"{r['case']:28s} ours {r['ours_warm_s']*1e3:8.1f} ms  python-control "
              f"{r['pyctl_tight_s']*1e3:8.1f} ms  x{r['speedup']:6.1f}   first "
              f"{r['ours_first_s']*1e3:7.1f} ms vs default {r['pyctl_default_s']*1e3:7.1f} ms"
              f"   jit {r['ours_jit_warm_s']*1e3:7.1f} ms x{r['speedup_jit']:6.1f}")
    print(json.dumps(summary, indent=1))
    print(json.dumps(out["hfv_loop"], indent=1))
    path = Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as f:
        json.dump(out, f, indent=1)
    os.replace(f.name, path)


if __name__ == "__main__":
    main()
