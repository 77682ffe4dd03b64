"""Which optimiser for the worst-case search (issue 16), measured on its acceptance cases.

``envelope``
    ``robust``, AATC, hysteresis, design model nominal, L = 20 %, requirement
    ``envelope``, budget 75: evaluations to the first violation over 5 seeds, for
    CMA-ES and differential evolution (both after the same screening) and for the
    Monte Carlo of the same seeds (the campaign's own draws).
``continuous``
    three settings with a continuous requirement, budget B = 100, 5 seeds: the worst
    robustness the search finds against the worst of a Monte Carlo of the same B.

Every evaluation is stored (one store per setting and seed under ``--out``), so a rerun
of this script reuses what it has. Results: analysis/results/worstcase_choice.json.

    nice -n 5 python analysis/worstcase_choice.py --workers 2 --out /tmp/wc_choice
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"

ENVELOPE = dict(requirements=("envelope",), preset="robust", controller="aatc",
                case="hysteresis", dispersion="20%", budget=75, stop_on_violation=True)
#: screening designs and CMA-ES steps compared on the envelope case (the search's default
#: is the best of them)
SCREENS = {"corners, sigma0 0.5": dict(screen="corners", sigma0=0.5),
           "mixed, sigma0 0.5": dict(screen="mixed", sigma0=0.5),
           "lhs, sigma0 0.3": dict(screen="lhs", sigma0=0.3)}
CONTINUOUS = {
    "robust/aatc/hysteresis/L10 max|e_h|>20s<=0.5": dict(
        requirements=("max_abs_e_h_after_20s <= 0.5",), preset="robust", controller="aatc",
        case="hysteresis", dispersion="10%", budget=100),
    "tuned/aatc/hysteresis/L10 |e_V(200)|<=1e-3": dict(
        requirements=("abs(e_V_final) <= 1e-3",), preset="tuned", controller="aatc",
        case="hysteresis", dispersion="10%", budget=100),
    "robust/catc/deadzone/L10 max|e_h|>20s<=0.5": dict(
        requirements=("max_abs_e_h_after_20s <= 0.5",), preset="robust", controller="catc",
        case="deadzone", dispersion="10%", budget=100),
    "lqr/hysteresis/L10 |e_h(200)|<=1e-3": dict(
        requirements=("abs(e_h_final) <= 1e-3",), preset="robust", controller="lqr",
        case="hysteresis", dispersion="10%", budget=100),
}
SEEDS = (0, 1, 2, 3, 4)


def main(argv=None) -> int:
    from hfvctl.studies.executor import Executor
    from hfvctl.studies.worstcase import SearchSpec, search

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="/tmp/hfvctl_worstcase_choice")
    ap.add_argument("--parts", default="envelope,continuous")
    args = ap.parse_args(argv)
    out = Path(args.out)
    path = RESULTS / "worstcase_choice.json"
    report = json.loads(path.read_text()) if path.exists() else {}
    report["meta"] = {"date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                      "cpus": os.cpu_count(), "workers": args.workers,
                      "command": f"python analysis/worstcase_choice.py --workers {args.workers}"}
    t0 = time.perf_counter()
    with Executor(args.workers) as ex:
        def run(name, spec, seed):
            return search(spec, out / f"{name}-s{seed}", study=spec.optimiser, executor=ex)

        if "envelope" in args.parts:
            env = {}
            variants = {f"cma, {k}": dict(optimiser="cma", **v) for k, v in SCREENS.items()}
            variants["de, corners"] = dict(optimiser="de", screen="corners")
            variants["monte carlo"] = dict(optimiser="random")
            for opt, kw in variants.items():
                hits, worst = [], []
                for seed in SEEDS:
                    spec = SearchSpec(seed=seed, **kw, **ENVELOPE)
                    tag = opt.replace(", ", "_").replace(" ", "")
                    res = search(spec, out / f"envelope-{tag}-s{seed}", executor=ex)
                    hits.append(res.first_violation())
                    worst.append(float(res.objective.min()))
                    print(f"envelope {opt} seed {seed}: first violation after "
                          f"{hits[-1]}, worst {worst[-1]:.4g}", flush=True)
                found = [h for h in hits if h is not None]
                env[opt] = {"first_violation_after": hits, "worst": worst,
                            "found_in": f"{len(found)}/{len(SEEDS)}",
                            "median_first_violation": statistics.median(
                                [h if h is not None else ENVELOPE["budget"] + 1 for h in hits])}
            report["envelope"] = {"setting": {k: v for k, v in ENVELOPE.items()}, **env}
        if "continuous" in args.parts:
            cont = {}
            for name, kw in CONTINUOUS.items():
                entry = {"setting": kw, "seeds": {}}
                wins = 0
                for seed in SEEDS:
                    base = SearchSpec(seed=seed, optimiser="cma", **kw)
                    tag = name.split()[0].replace("/", "_")
                    s = run(tag, base, seed)
                    mc = run(tag, dataclasses.replace(base, optimiser="random"), seed)
                    ws, wm = float(s.objective.min()), float(mc.objective.min())
                    wins += ws < wm
                    entry["seeds"][str(seed)] = {"search_worst": ws, "monte_carlo_worst": wm,
                                                 "search_worst_value": s.summary()[
                                                     "requirements"][0]["value"],
                                                 "at_bound": s.summary()["at_bound"]}
                    print(f"{name} seed {seed}: search {ws:.4g}, Monte Carlo {wm:.4g}",
                          flush=True)
                entry["search_worse_than_monte_carlo"] = f"{wins}/{len(SEEDS)}"
                cont[name] = entry
            report["continuous"] = cont
    report["meta"]["wall_s"] = time.perf_counter() - t0
    RESULTS.mkdir(exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
