"""Do the comparison's numbers depend on the solver beyond its tolerance? (SPEC 7)

Runs the six comparison scenarios at rtol 1e-8 and 1e-10 (LSODA) and, for
the cases where it finishes in reasonable time, with BDF at rtol 1e-8; and
the hysteresis AATC run with servo time constants τ = 0.02 and 0.1 s.
Reports e_V(200 s) and e_h(200 s) of each and their relative changes.

    python analysis/solver_sensitivity.py [--bdf-cases ideal deadzone] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hfvctl._io import atomic_write_text
from hfvctl.sim.metrics import compute_metrics
from hfvctl.sim.scenarios import SolverSettings
from hfvctl.studies.comparison import comparison_scenarios, run_many


def _finals(results):
    out = {}
    for r in results:
        m = compute_metrics(r)
        out[r.scenario.label()] = {"status": r.status, "e_V_200": m.get("e_V", {}).get("final"),
                                   "e_h_200": m.get("e_h", {}).get("final"),
                                   "wall_s": r.wall_time}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bdf-cases", nargs="*", default=["ideal", "deadzone"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"
                                         / "solver_sensitivity.json"))
    args = ap.parse_args(argv)
    report = {}
    for name, solver in (("LSODA_rtol1e-8", SolverSettings("LSODA", rtol=1e-8)),
                         ("LSODA_rtol1e-10", SolverSettings("LSODA", rtol=1e-10))):
        print(name, flush=True)
        report[name] = _finals(run_many(comparison_scenarios(solver=solver), jobs=args.jobs))
    if args.bdf_cases:
        print("BDF_rtol1e-8", flush=True)
        report["BDF_rtol1e-8"] = _finals(run_many(
            comparison_scenarios(cases=args.bdf_cases, solver=SolverSettings("BDF")),
            jobs=args.jobs))
    changes = {}
    base, fine = report["LSODA_rtol1e-8"], report["LSODA_rtol1e-10"]
    for label in base:
        a, b = base[label]["e_V_200"], fine[label]["e_V_200"]
        changes[label] = {"e_V_200_rel_change_rtol": abs(a - b) / abs(b)}
        if "BDF_rtol1e-8" in report and label in report["BDF_rtol1e-8"]:
            c = report["BDF_rtol1e-8"][label]["e_V_200"]
            changes[label]["e_V_200_rel_change_BDF_vs_LSODA"] = abs(c - a) / abs(a)
    report["changes"] = changes

    # servo time constant of the hysteresis actuators (SPEC 5.3: < 0.5 % for 0.02-0.1 s)
    taus = {}
    for tau in (0.02, 0.03, 0.1):
        res = run_many(comparison_scenarios(cases=("hysteresis",), controllers=("aatc",),
                                            servo_tau=tau), jobs=1)
        taus[f"{tau:g}"] = _finals(res)["hysteresis/aatc/tuned"]
    ref = taus["0.03"]["e_V_200"]
    report["servo_tau"] = {"runs": taus, "e_V_200_rel_change": {
        k: abs(v["e_V_200"] - ref) / abs(ref) for k, v in taus.items()}}
    atomic_write_text(Path(args.out), json.dumps(report, indent=2) + "\n")
    print(json.dumps(report["changes"], indent=1))
    print(json.dumps(report["servo_tau"]["e_V_200_rel_change"], indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
