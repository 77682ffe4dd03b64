"""The observer-based AATC (``hfvctl.blocks.observer``) on `robust`'s own gains against
`robust` under SPEC 9's disturbances (issue 26, item 1, first measurement): the observer
bandwidths ω_γ and ω_Q over a grid (ω_V = 2 rad/s), the paper's climb, hysteresis
actuators, nominal model, the noise seeds 1, 2, 3; rms e_h, max |e_h| and rms e_V after 20 s.

    python analysis/observer_sweep.py      # ≈ 1 min on 2 cores

Writes ``analysis/results/observer_sweep.json``.
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "observer_sweep.json"
SEEDS = (1, 2, 3)
#: The observer on `robust`'s own gains, model-based in every channel, no rate feed-forward
#: (the first design; the default design since is ``analysis/observer_design.py``'s).
ON_ROBUST = dict(lumped="", rate_feedforward=0.0, k_h=0.5, k_gamma=15.0, k_theta=3.0,
                 k_Q=25.0, ki_h=0.2, ki_gamma=10.0)
GRID = [dict(omega_V=2.0, omega_gamma=g, omega_Q=q)
        for g, q in itertools.product((0.3, 1.0, 3.0, 6.0), (3.0, 8.0, 15.0))]


def one(task) -> dict:
    kwargs, seed = task
    from hfvctl.sim.disturbances import load_disturbances
    from hfvctl.sim.scenarios import Scenario, run

    dist = load_disturbances(ROOT / "analysis" / "disturbances_spec9.toml")
    ctrl = "observer" if kwargs else "aatc"
    r = run(Scenario(case="hysteresis", controller=ctrl,
                     controller_kwargs={**ON_ROBUST, **kwargs} if kwargs else None,
                     preset="robust", t_final=200.0, disturbances=dist, seed=seed))
    row = {"design": kwargs, "seed": seed, "ok": bool(r.ok)}
    if r.ok:
        w = r.t >= 20.0
        row |= {"rms_e_h": float(np.sqrt(np.mean(r["e_h"][w] ** 2))),
                "max_e_h": float(np.max(np.abs(r["e_h"][w]))),
                "rms_e_V": float(np.sqrt(np.mean(r["e_V"][w] ** 2)))}
    return row


def main() -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.studies.executor import imap_unordered

    t0 = time.perf_counter()
    tasks = [(kw, s) for kw in [None, *GRID] for s in SEEDS]
    rows = list(imap_unordered(one, tasks, max(1, min(2, os.cpu_count() or 1))))
    designs = []
    for kw in [None, *GRID]:
        mine = [r for r in rows if r["design"] == kw and r["ok"]]
        designs.append({"design": kw or "robust", "finished": len(mine),
                        "rms_e_h_mean": float(np.mean([r["rms_e_h"] for r in mine])),
                        "max_e_h_mean": float(np.mean([r["max_e_h"] for r in mine])),
                        "rms_e_V_mean": float(np.mean([r["rms_e_V"] for r in mine]))})
    designs.sort(key=lambda d: d["rms_e_h_mean"])
    out = {"command": "python analysis/observer_sweep.py", "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores", "seeds": list(SEEDS),
           "designs": designs, "rows": rows, "wall_time_s": time.perf_counter() - t0}
    atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    for d in designs:
        print(d)
    return 0


if __name__ == "__main__":
    sys.exit(main())
