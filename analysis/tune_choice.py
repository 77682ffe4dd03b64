"""Which optimiser for `hfvctl tune`: CMA-ES against uniform random draws, same budget.

    python analysis/tune_choice.py --workers 2

A real but short tuning problem: `robust` on the nominal model + 8 samples at L = 20 %
(hysteresis, 40 s), hard: envelope and no chattering; objective: p95 of max |e_h| after
20 s; tunables: the five stage k's (log ranges) and k_i of h and gamma; 48 candidates,
seeds 0-2. Reports the best feasible objective after 16, 32 and 48 candidates and the
number of feasible candidates; writes analysis/results/tune_choice.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hfvctl._io import atomic_write_text
from hfvctl.studies.executor import Executor
from hfvctl.studies.tune import TuneSpec, parse_tunables, tune

HERE = Path(__file__).parent
TUNABLES = {"V": {"k": [0.3, 5.0, "log"]}, "h": {"k": [0.05, 2.0, "log"], "ki": [0.0, 1.0]},
            "gamma": {"k": [1.0, 50.0, "log"], "ki": [0.0, 30.0]},
            "theta": {"k": [0.5, 10.0, "log"]}, "Q": {"k": [5.0, 60.0, "log"]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=48)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="/tmp/hfvctl_tune_choice")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    marks = sorted({args.budget // 3, 2 * args.budget // 3, args.budget})
    results: dict = {"command": f"python analysis/tune_choice.py --budget {args.budget} "
                                f"--seeds {args.seeds}", "marks": marks, "runs": {}}
    with Executor(args.workers) as ex:
        for opt in ("cma", "random"):
            for seed in seeds:
                spec = TuneSpec(tunables=parse_tunables(TUNABLES), preset="robust", models=8,
                                dispersion="20%", seed=seed, t_final=40.0, budget=args.budget,
                                objective="p95(max_abs_e_h_after_20s)", optimiser=opt)
                t0 = time.perf_counter()
                res = tune(spec, Path(args.out) / f"{opt}-{seed}", executor=ex)
                obj = np.array([s.objective if s.feasible else np.inf for s in res.scores])
                best = {str(m): float(np.min(obj[:m])) for m in marks}
                results["runs"][f"{opt}/{seed}"] = {
                    "best_feasible_objective": best, "feasible": int(np.isfinite(obj).sum()),
                    "base_objective": float(res.scores[0].objective),
                    "wall_time_s": time.perf_counter() - t0}
                print(opt, seed, best, f"feasible {int(np.isfinite(obj).sum())}/{len(obj)}",
                      flush=True)
    for opt in ("cma", "random"):
        finals = [results["runs"][f"{opt}/{s}"]["best_feasible_objective"][str(marks[-1])]
                  for s in seeds]
        results[f"median_{opt}"] = float(np.median(finals))
    results["cma_better_seeds"] = sum(
        results["runs"][f"cma/{s}"]["best_feasible_objective"][str(marks[-1])] <
        results["runs"][f"random/{s}"]["best_feasible_objective"][str(marks[-1])]
        for s in seeds)
    print(json.dumps({k: v for k, v in results.items() if k != "runs"}, indent=1))
    atomic_write_text(HERE / "results" / "tune_choice.json", json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
