"""Agreement of the compiled engine (issue 14, item 6), measured.

1. The six comparison runs and the ``robust`` preset's six nominal runs: the default
   engine (CVODE-Adams on the compiled loop) and CVODE-BDF against LSODA at rtol 1e-10
   on e_V(200), e_h(200) and max |e_h| after 20 s.
2. A 200-sample L = 20 % campaign (``robust``, hysteresis, AATC + CATC, design model
   nominal) run by this checkout and by the previous engine's checkout (``--baseline``,
   the commit before the change): the status of every row, and the chattering verdict.
3. The 2 × 1000-run campaign (``tuned``, L = 10 %, hysteresis, AATC + CATC, 2 workers)
   by both engines: wall time, statuses and verdicts.

    python analysis/engine_agreement.py --baseline /path/to/checkout-of-fbc0391

Writes ``analysis/results/engine_agreement.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _six_figures(solver, preset):
    from hfvctl.sim.metrics import max_abs_after
    from hfvctl.studies.comparison import comparison_scenarios, run_many

    out = {}
    for s, r in zip(comparison_scenarios(solver=solver, preset=preset),
                    run_many(comparison_scenarios(solver=solver, preset=preset), jobs=2)):
        out[s.label()] = {"status": r.status, "e_V_200": float(r["e_V"][-1]),
                          "e_h_200": float(r["e_h"][-1]),
                          "max_abs_e_h_after_20s": max_abs_after(r.t, r["e_h"], 20.0)}
    return out


def six_runs() -> dict:
    from hfvctl.sim.scenarios import SolverSettings

    report = {}
    for preset in ("tuned", "robust"):
        ref = _six_figures(SolverSettings("LSODA", rtol=1e-10), preset)
        rows = {}
        for method in ("CVODE-Adams", "CVODE-BDF"):
            got = _six_figures(SolverSettings(method), preset)
            rows[method] = {
                label: {k: {"value": got[label][k], "reference": ref[label][k],
                            "abs_diff": abs(got[label][k] - ref[label][k]),
                            "rel_diff": abs(got[label][k] - ref[label][k]) / abs(ref[label][k])}
                        for k in ("e_V_200", "e_h_200", "max_abs_e_h_after_20s")}
                for label in ref}
        report[preset] = rows
    return report


def _campaign(pythonpath: str, out: Path, n: int = 200, level: str = "20%",
              preset: str = "robust") -> list[dict]:
    env = {**os.environ, "PYTHONPATH": pythonpath}
    # -P and a neutral working directory: the checkout on PYTHONPATH is the one imported
    cmd = [sys.executable, "-P", "-m", "hfvctl.cli", "campaign", "--n", str(n), "--dispersion",
           level, "--preset", preset, "--cases", "hysteresis", "--controllers", "aatc,catc",
           "--design-model", "nominal", "--workers", "2", "--no-figures", "--out", str(out)]
    start = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, cwd=str(out.parent))
    wall = time.perf_counter() - start
    with open(out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        r["_wall"] = wall
    return rows


def campaign(baseline: str, n: int = 200, level: str = "20%", preset: str = "robust") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        new = _campaign(str(ROOT), Path(tmp) / "new", n, level, preset)
        old = _campaign(baseline, Path(tmp) / "old", n, level, preset)
    key = lambda r: (r["run"], r["case"], r["controller"])  # noqa: E731
    old_by = {key(r): r for r in old}
    status_diff, verdict_diff, near = [], [], []
    for r in new:
        o = old_by[key(r)]
        if r["status"] != o["status"]:
            status_diff.append({"task": key(r), "new": r["status"], "old": o["status"]})
        if r.get("chattering") != o.get("chattering"):
            verdict_diff.append({"task": key(r), "new": r.get("chattering"),
                                 "old": o.get("chattering"),
                                 "new_reason": r.get("chattering_reason"),
                                 "old_reason": o.get("chattering_reason")})
    return {"rows": len(new), "status_differences": status_diff,
            "chattering_differences": verdict_diff,
            "same_verdict_fraction": 1 - len(verdict_diff) / len(new),
            "statuses_new": sorted({r["status"] for r in new}),
            "wall_s_new": new[0]["_wall"], "wall_s_old": old[0]["_wall"], "near": near}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="checkout of the previous engine")
    ap.add_argument("--skip", nargs="*", default=[], choices=["six", "campaign", "bench"])
    ap.add_argument("--out", default=str(HERE / "results" / "engine_agreement.json"))
    args = ap.parse_args(argv)
    report = {}
    if "six" not in args.skip:
        report["six_runs_vs_lsoda_1e-10"] = six_runs()
    if "campaign" not in args.skip:
        report["campaign_L20_vs_previous_engine"] = campaign(args.baseline)
    if "bench" not in args.skip:  # the 2 x 1000 campaign, both engines, 2 workers
        report["campaign_2x1000_L10_tuned"] = campaign(args.baseline, 1000, "10%", "tuned")
    from hfvctl._io import atomic_write_text

    atomic_write_text(Path(args.out), json.dumps(report, indent=2, default=str) + "\n")
    print(json.dumps(report, indent=1, default=str)[:4000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
