"""The observer law's soft start (issue 26, item 1): k_γ rising from a softer value to the
design's over the first seconds, chosen on the seeds that showed the start-up losses and
judged on seeds nothing here had seen.

`analysis/observer_l20_diagnosis.py --design default` found the design's L = 20 % losses
in the first 2.8 s, each flown through 30 s with `robust`'s k_γ (15 instead of 20.6).
A soft start gives the first seconds that k_γ and the rest of the run the design's:
``observer_controller(soft_start_s=T, k_gamma_start=k0)``, k_γ(t) = k0 + (k_γ − k0)·min(t/T, 1).

* Selection (seeds 4 and 5, which the diagnosis had seen): no disturbance, L = 20 %,
  hysteresis, design model nominal, 200 s, 200 vehicles a seed; each candidate's count
  of vehicles meeting `robust`'s campaign targets (`robust_preset.meets_campaign_targets`).
  The chosen one has the most over both seeds; a tie goes to the shorter soft start, then
  the k0 nearer the design's k_γ (the least change).
* On seeds 6 and 7 (held out): the design without the soft start (the default until
  2026-12-25) at L = 20 % and under SPEC 9's disturbances at L = 10 %, to set beside
  `analysis/observer_acceptance.py`'s run of the default with it on the same samples.

    python analysis/observer_soft_start.py --workers 2     # ≈ 6 min on 2 cores

Writes ``analysis/results/observer_soft_start.json``; the campaign stores go to ``--store``
(default a temporary directory) and resume when rerun.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "observer_soft_start.json"
SELECTION_SEEDS = (4, 5)
HELD_OUT_SEEDS = (6, 7)
#: (soft start [s], k_γ at t = 0 [rad per rad]) tried; (0, None) is no soft start.
CANDIDATES = ((0.0, None), (2.0, 15.0), (3.0, 15.0), (5.0, 15.0), (10.0, 15.0),
              (20.0, 15.0), (5.0, 18.0))
sys.path.insert(0, str(ROOT / "analysis"))
import robust_preset as rp  # noqa: E402  (`robust`'s campaign targets, one definition)


def _f(r, key) -> float:
    try:
        return float(r.get(key))
    except (TypeError, ValueError):
        return math.nan


def _kwargs(soft: float, k0: float | None, steady: dict) -> dict:
    return {**steady, "soft_start_s": soft, **({} if k0 is None else {"k_gamma_start": k0})}


def _count(rows: list[dict]) -> dict:
    from hfvctl.studies.campaign import wilson_interval

    misses = [r for r in rows if not rp.meets_campaign_targets(r)]
    lo, hi = wilson_interval(len(rows) - len(misses), len(rows))
    return {"n": len(rows), "meet": len(rows) - len(misses), "wilson95": [lo, hi],
            "diverged": sorted(int(r["run"]) for r in misses if r["status"] != "ok"),
            "missed_targets": sorted(int(r["run"]) for r in misses if r["status"] == "ok")}


def main(argv=None) -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.blocks.observer import DEFAULT_DESIGN, STEADY_DESIGN
    from hfvctl.sim.disturbances import load_disturbances
    from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--store", type=Path,
                    default=Path(tempfile.gettempdir()) / "hfvctl_observer_soft_start")
    a = ap.parse_args(argv)
    steady = dict(STEADY_DESIGN)
    t0 = time.perf_counter()
    out = {"command": "python analysis/observer_soft_start.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "selection_seeds": list(SELECTION_SEEDS), "held_out_seeds": list(HELD_OUT_SEEDS),
           "steady_design": steady, "candidates": []}

    def campaign(label, seed, level, kwargs, disturbances=None):
        spec = CampaignSpec(n=a.n, seed=seed, cases=("hysteresis",), controllers=("observer",),
                            preset="robust", dispersion=f"{level}", disturbances=disturbances,
                            t_final=200.0, controller_kwargs={"observer": kwargs})
        d = a.store / f"{label}_seed{seed}"
        run_campaign(spec, d, workers=a.workers)
        return read_rows(d / "runs.csv")

    for soft, k0 in CANDIDATES:
        kw = _kwargs(soft, k0, steady)
        entry = {"soft_start_s": soft, "k_gamma_start": k0, "by_seed": {}}
        for seed in SELECTION_SEEDS:
            entry["by_seed"][str(seed)] = _count(
                campaign(f"L20_soft{soft:g}_k{k0}", seed, 0.2, kw))
        entry["meet_pooled"] = sum(s["meet"] for s in entry["by_seed"].values())
        out["candidates"].append(entry)
        print(json.dumps(entry), flush=True)
        atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")  # partial results kept
    best = max(out["candidates"], key=lambda c: (
        c["meet_pooled"], -c["soft_start_s"],
        -abs((c["k_gamma_start"] or steady["k_gamma"]) - steady["k_gamma"])))
    out["chosen"] = {"soft_start_s": best["soft_start_s"], "k_gamma_start": best["k_gamma_start"]}
    out["chosen_is_the_default"] = all(DEFAULT_DESIGN.get(k) == v
                                       for k, v in out["chosen"].items())
    dist = load_disturbances(ROOT / "analysis" / "disturbances_spec9.toml")
    out["held_out_without_soft_start"] = {}
    for seed in HELD_OUT_SEEDS:
        clean = _count(campaign("L20_steady", seed, 0.2, steady))
        rows = campaign("spec9_L10_steady", seed, 0.1, steady, dist)
        ok = [r for r in rows if r["status"] == "ok"]
        maxeh = [abs(_f(r, "max_abs_e_h_after_20s")) for r in ok]
        out["held_out_without_soft_start"][str(seed)] = {
            "clean_L20": clean,
            "spec9_L10": {"n": len(rows), "finished": len(ok),
                          "p95_max_e_h_after_20s": float(np.percentile(maxeh, 95)),
                          "median_abs_e_V_200": statistics.median(
                              abs(_f(r, "e_V_final")) for r in ok)}}
        print(seed, json.dumps(out["held_out_without_soft_start"][str(seed)]), flush=True)
    out["wall_time_s"] = time.perf_counter() - t0
    atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    print(OUT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
