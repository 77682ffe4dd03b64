"""Choose the default integrator by measurement (issue 8, item 3).

Runs, for each method: the six comparison runs (3 cases x AATC/CATC, tuned,
200 s), the paper preset (must be reported as diverged at t ~ 0.22 s),
tuned_floor (3 cases, AATC) and two 600 s runs (hysteresis AATC, tuned and
tuned_floor); each at rtol 1e-8, and the comparison runs again at rtol 1e-10
for the rtol invariance. Reports per run the SPEC 7 figures (e_V(T), e_h(T),
max |e_h| after 20 s), RHS evaluations and integration wall time, and the
relative differences to LSODA at the same rtol and to the same method at
1e-10. Serial, one process, fast backend.

    python analysis/solver_choice.py [--out analysis/results/solver_choice.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from hfvctl.sim.metrics import max_abs_after
from hfvctl.sim.scenarios import Scenario, SolverSettings, run

METHODS = ("LSODA", "CVODE-Adams", "CVODE-BDF")


def _scenarios():
    for case in ("ideal", "deadzone", "hysteresis"):
        for ctrl in ("aatc", "catc"):
            yield f"compare/{case}/{ctrl}", Scenario(case=case, controller=ctrl)
    yield "paper/ideal/aatc", Scenario(preset="paper", t_final=20.0)
    for case in ("ideal", "deadzone", "hysteresis"):
        yield f"tuned_floor/{case}/aatc", Scenario(case=case, preset="tuned_floor")
    for preset in ("tuned", "tuned_floor"):
        yield f"600s/{preset}/hysteresis/aatc", Scenario(case="hysteresis", preset=preset,
                                                         t_final=600.0)


def _figures(r) -> dict:
    d = {"status": r.status, "message": r.message,
         "rhs_evaluations": r.solver_stats["rhs_evaluations"],
         "integration_s": r.solver_stats["wall_time_s"]}
    if r.ok:
        d.update(e_V_final=float(r["e_V"][-1]), e_h_final=float(r["e_h"][-1]),
                 max_abs_e_h_after_20s=max_abs_after(r.t, r["e_h"], 20.0))
    else:
        d["diverged_at"] = r.diverged_at
    return d


def _rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "solver_choice.json"))
    args = ap.parse_args(argv)
    run(Scenario(t_final=1.0))  # numba warm-up outside the timings
    rows: dict[str, dict] = {}
    for name, sc in _scenarios():
        rows[name] = {}
        for method in METHODS:
            rows[name][method] = _figures(run(sc.replace(solver=SolverSettings(method))))
            if name.startswith("compare/"):
                rows[name][f"{method}@1e-10"] = _figures(
                    run(sc.replace(solver=SolverSettings(method, rtol=1e-10))))
            f = rows[name][method]
            print(f"{name:<34}{method:<13}{f['status']:<9}"
                  f"{f.get('e_V_final', f.get('diverged_at')):>12.4g}"
                  f"{f['rhs_evaluations']:>9}{f['integration_s']:>8.2f} s", flush=True)
    keys = ("e_V_final", "e_h_final", "max_abs_e_h_after_20s")
    summary = {}
    for method in METHODS:
        vs_lsoda, vs_tight, speed = [], [], []
        for by in rows.values():
            f, ref = by[method], by["LSODA"]
            speed.append(ref["integration_s"] / f["integration_s"])
            if f["status"] == ref["status"] == "ok":
                vs_lsoda.append(max(_rel(f[k], ref[k]) for k in keys))
            tight = by.get(f"{method}@1e-10")
            if tight and tight["status"] == f["status"] == "ok":
                vs_tight.append(max(_rel(f[k], tight[k]) for k in keys))
        summary[method] = {
            "max_rel_diff_vs_LSODA": max(vs_lsoda), "max_rel_diff_vs_own_rtol_1e-10":
            max(vs_tight) if vs_tight else None,
            "median_speedup_vs_LSODA": statistics.median(speed),
            "total_integration_s": sum(by[method]["integration_s"] for by in rows.values()),
            "paper_preset": rows["paper/ideal/aatc"][method].get("diverged_at")}
    out = {"rows": rows, "summary": summary,
           "note": "fast backend, numba engine, serial, one process; rtol 1e-8 unless marked"}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
