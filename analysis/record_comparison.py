"""The paper's comparison as the documentation reports it: ``hfvctl compare --controllers
aatc,catc,lqr`` (its defaults: 200 s climb, tuned preset, CVODE-Adams) run through the
command line, its ``metrics.json`` kept whole, plus the table the results page shows
(``docs/results/reproduction.md`` reads ``analysis/results/comparison.json``).

    python analysis/record_comparison.py

Writes ``analysis/results/comparison.json`` (temporary file, then rename).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "comparison.json"
ARGV = ["compare", "--controllers", "aatc,catc,lqr", "--no-figures"]


def _row(m: dict) -> dict:
    jumps = sum(s["totals"]["jumps"] for s in m["bursts"]["signals"].values())
    return {"status": m["status"], "e_V_100": abs(m["e_V"]["at"]["100"]),
            "e_V_200": abs(m["e_V"]["at"]["200"]), "e_h_200": abs(m["e_h"]["at"]["200"]),
            "max_e_h_after_20": m["e_h"]["max_abs_after"],
            "chattering": "yes" if m["chattering"]["detected"] else "no", "jumps": jumps}


def main() -> int:
    from hfvctl import __version__
    from hfvctl.cli.main import main as cli

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        code = cli([*ARGV, "--out", d])
        wall = time.perf_counter() - t0
        if code:
            return code
        metrics = json.loads((Path(d) / "metrics.json").read_text())
    table = {case: {k: _row(m) for k, m in by.items()} for case, by in metrics.items()}
    for by in table.values():
        by["catc"]["ratio_to_aatc"] = by["catc"]["e_V_200"] / by["aatc"]["e_V_200"]
    ratios = [by["catc"]["ratio_to_aatc"] for by in table.values()]
    out = {"command": "hfvctl " + " ".join(ARGV) + " --out DIR",
           "recorded_by": "python analysis/record_comparison.py",
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "hfvctl": __version__, "wall_time_s": wall, "table": table,
           "catc_over_aatc_e_V_200": {"min": min(ratios), "max": max(ratios)},
           "metrics": metrics}
    from hfvctl._io import atomic_write_text

    atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    print(f"wrote {OUT} ({wall:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
