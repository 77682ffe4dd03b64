"""Does tuning a factory's keyword arguments cost more than tuning the preset fields?

    PYTHONPATH=tests python analysis/bench_tune_factory.py --workers 2

The same problem tuned four ways, alternated in one process (the machine is shared): the
built-in ``tuned`` preset with ``h.k``, ``V.k``; ``tests/userblocks/blocks.py:aatc_gains``
with ``kw.h_k``, ``kw.V_k`` (it sets exactly those fields and keeps them in its block's
``params``: one compiled graph for every candidate); ``aatc_gains_closed``, the same law
with its constants closed over (each candidate traces a graph of its own, the tracing
contract's warning, so ``TuneSpec.graph_per_candidate`` lets a candidate's runs alone decide
whether to compile it to machine code); and that closure factory under the old rule
(compile when the whole tune runs 64 times or more). Fresh workers per tune. Reports each
tune's wall time (median over the repeats) and checks that they gave the same costs;
writes analysis/results/bench_tune_factory.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

import numpy as np

from hfvctl._io import atomic_write_text
from hfvctl.studies.executor import Executor
from hfvctl.studies.tune import TuneSpec, parse_tunables, tune

HERE = Path(__file__).parent
FACTORY = "userblocks.blocks:aatc_gains"


def specs(args) -> dict[str, TuneSpec]:
    common = dict(models=args.models, dispersion="20%", seed=3, t_final=args.t_final,
                  budget=args.budget, requirements=("envelope", "no chattering"),
                  objective="max(abs(e_h_final))")
    ranges = {"h_k": [0.05, 2.0, "log"], "V_k": [0.2, 5.0, "log"]}
    out = {
        "preset": TuneSpec(tunables=parse_tunables({"h": {"k": ranges["h_k"]},
                                                    "V": {"k": ranges["V_k"]}}), **common),
        "factory": TuneSpec(tunables=parse_tunables({"kw": ranges}), controller=FACTORY,
                            controller_kwargs={"h_k": 0.2, "V_k": 1.0}, **common),
        "factory_closure": TuneSpec(tunables=parse_tunables({"kw": ranges}),
                                    controller=FACTORY + "_closed",
                                    controller_kwargs={"h_k": 0.2, "V_k": 1.0}, **common),
    }
    old = TuneSpec(tunables=parse_tunables({"kw": ranges}), controller=FACTORY + "_closed",
                   controller_kwargs={"h_k": 0.2, "V_k": 1.0}, **common)
    old.__dict__["graph_per_candidate"] = False  # the old rule (pickled to the workers)
    out["factory_closure_old_rule"] = old
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=int, default=4)
    ap.add_argument("--budget", type=int, default=16)
    ap.add_argument("--t-final", type=float, default=200.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="/tmp/hfvctl_bench_tune_factory")
    args = ap.parse_args()
    runs = specs(args)
    n_runs = args.budget * (1 + args.models)
    walls: dict[str, list[float]] = {k: [] for k in runs}
    costs: dict[str, list[float]] = {}
    for rep in range(args.repeats):
        for name, spec in runs.items():
            out = Path(args.out) / f"{name}{rep}"
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            # fresh workers per tune, as from the command line: every compiled graph (and
            # pool start-up) is counted, none is reused from an earlier repeat
            with Executor(args.workers) as executor:
                res = tune(spec, out, executor=executor)
            walls[name].append(time.perf_counter() - t0)
            costs[name] = [float(c) for c in res.costs]
            print(f"{name} #{rep}: {walls[name][-1]:.1f} s for {n_runs} runs", flush=True)
    # closed-over constants fold into the graph: other rounding, so a looser tolerance
    same = {k: bool(np.allclose(costs[k], costs["preset"], rtol=rtol, atol=0.0))
            for k, rtol in (("factory", 1e-9), ("factory_closure", 1e-5),
                            ("factory_closure_old_rule", 1e-5))}
    med = {k: statistics.median(v) for k, v in walls.items()}
    result = {
        "command": f"PYTHONPATH=tests python analysis/bench_tune_factory.py --models "
                   f"{args.models} --budget {args.budget} --t-final {args.t_final:g} "
                   f"--repeats {args.repeats} --workers {args.workers}",
        "runs_per_tune": n_runs, "wall_s": walls, "median_wall_s": med,
        "median_runs_per_s": {k: n_runs / v for k, v in med.items()},
        "over_preset": {k: med[k] / med["preset"] for k in med},
        "same_costs_as_preset": same, "costs": costs,
    }
    atomic_write_text(HERE / "results" / "bench_tune_factory.json",
                      json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("median_wall_s", "over_preset",
                                               "same_costs_as_preset")}, indent=2))


if __name__ == "__main__":
    main()
