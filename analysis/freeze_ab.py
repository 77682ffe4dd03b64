"""Side by side in one process: the compiled engine as it is (the state frozen outside the
envelope inside CasADi's CVODES, at most 200 steps per output sample there) against neither
(the root path's 10 000 steps per sample), on the nominal `robust` run and on a diverging
L = 20 % sample (its variates in analysis/results/freeze_ab_sample.json: evaluation 10 of an
LHS-screened envelope search at seed 0). Whole evaluations (trim, build, run, metrics) timed.

    python analysis/freeze_ab.py
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import casadi

import hfvctl.sim.integrate as integ
from hfvctl.studies.dispersions import spec_at_level
from hfvctl.studies.worstcase import SearchSpec, evaluate

RESULTS = Path(__file__).parent / "results"


def _engine(new: bool, if_else=casadi.if_else, cap=integ._CASADI_MAX_STEPS_PER_SAMPLE) -> None:
    integ._INTEGRATORS.clear()  # built again in the chosen form
    casadi.if_else = if_else if new else (lambda cond, a, b, *rest: a)
    integ._CASADI_MAX_STEPS_PER_SAMPLE = cap if new else integ._CVODE_MAX_STEPS_PER_SAMPLE


def main() -> int:
    spec = SearchSpec(requirements=("envelope",), budget=30, seed=0, preset="robust",
                      dispersion="20%")
    fields = [d.field for d in spec_at_level(0.2).dispersions]
    z_div = json.loads((RESULTS / "freeze_ab_sample.json").read_text())
    cases = {"nominal": ((0.0,) * len(fields), 5),
             "diverging": (tuple(z_div[f] for f in fields), 1)}
    times: dict[str, list[float]] = {}
    for name, (z, reps) in cases.items():
        for new in (True, False) * (2 if reps > 1 else 1):
            _engine(new)
            if reps > 1:
                evaluate(spec, (0, z, "x"))  # the build is not what is compared
            for _ in range(reps):
                t = time.perf_counter()
                row = evaluate(spec, (0, z, "x"))["row"]
                times.setdefault(f"{name} {'new' if new else 'old'}", []).append(
                    time.perf_counter() - t)
            print(name, "new" if new else "old", row["status"], row["diverged_at"], row["rho"],
                  flush=True)
    _engine(True)
    report = {k: {"median_s": statistics.median(v), "n": len(v)} for k, v in times.items()}
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
