"""Robustness margins (issue 16, README verdict): for each controller, the largest SPEC 9
level at which a worst-case search of a fixed budget per level finds no violation of

(a) staying in the envelope, (b) no chattering, (c) |e_V(200)| <= 1e-3 ft/s,
(d) max |e_h| after 20 s <= 0.5 ft

(one search on the smallest of the four robustness figures; each level's entry says which
requirements its evaluations violated). Hysteresis actuators, design model nominal, 200 s.
Results: analysis/results/worstcase_margins.json.

    nice -n 5 python analysis/worstcase_margins.py --budget 40 --levels 5,10,20,30
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
REQUIREMENTS = ("envelope", "no chattering", "abs(e_V_final) <= 1e-3",
                "max_abs_e_h_after_20s <= 0.5")
CONTROLLERS = (("tuned", "aatc"), ("tuned", "catc"), ("tuned_floor", "aatc"),
               ("tuned_floor", "catc"), ("robust", "aatc"), ("robust", "catc"),
               ("robust", "lqr"))


def main(argv=None) -> int:
    from hfvctl.studies.worstcase import SearchSpec, margin

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=40)
    ap.add_argument("--levels", default="5,10,20,30")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="/tmp/hfvctl_worstcase_margins")
    args = ap.parse_args(argv)
    levels = [float(v) / 100 for v in args.levels.split(",")]
    report = {"meta": {"date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                       "cpus": os.cpu_count(), "requirements": list(REQUIREMENTS),
                       "budget_per_level": args.budget, "levels": args.levels,
                       "seed": args.seed, "command": "python analysis/worstcase_margins.py "
                       f"--budget {args.budget} --levels {args.levels} --seed {args.seed}"},
              "controllers": {}}
    t0 = time.perf_counter()
    for preset, controller in CONTROLLERS:
        name = "lqr" if controller == "lqr" else f"{preset}/{controller}"
        spec = SearchSpec(requirements=REQUIREMENTS, budget=args.budget, seed=args.seed,
                          preset=preset, controller=controller, case="hysteresis")
        res = margin(spec, levels, Path(args.out) / name.replace("/", "_"), args.workers)
        report["controllers"][name] = res
        lv = res["levels"]
        last = lv[list(lv)[-1]]
        print(f"{name}: margin {100 * res['margin']:g} %, first violated level "
              f"{res['first_violated_level']}, worst there {last['robustness']:.3g} "
              f"({last['status']}; violates {last['violated_requirements']})", flush=True)
    report["meta"]["wall_s"] = time.perf_counter() - t0
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "worstcase_margins.json").write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
