"""How long ``hfvctl --help`` and an argument error take: a whole process each, warm.

Issue 25's target is 1 s (median of 5, warm). Each call is a new process
(``python -m hfvctl.cli``), timed around ``subprocess.run``; one warm-up call
first fills the OS file cache.

    python analysis/bench_cli_startup.py

Writes ``analysis/results/bench_cli_startup.json`` (atomically).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CALLS = {"hfvctl --help": ["--help"],
         "hfvctl simulate --t-final abc (an argument error)": ["simulate", "--t-final", "abc",
                                                                "--out", "x"],
         "hfvctl nonsense (an unknown command)": ["nonsense"]}


def main() -> None:
    rows = {}
    for label, args in CALLS.items():
        cmd = [sys.executable, "-m", "hfvctl.cli", *args]
        subprocess.run(cmd, capture_output=True)  # warm-up
        times = []
        for _ in range(5):
            t = time.perf_counter()
            subprocess.run(cmd, capture_output=True)
            times.append(time.perf_counter() - t)
        rows[label] = {"median_s": statistics.median(times), "all_s": times}
        print(f"{label:52s} median {statistics.median(times):.3f} s")
    out = {"command": "python analysis/bench_cli_startup.py", "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "python": platform.python_version(), "rows": rows}
    path = ROOT / "analysis" / "results" / "bench_cli_startup.json"
    with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as f:
        json.dump(out, f, indent=1)
    os.chmod(f.name, 0o644)
    os.replace(f.name, path)


if __name__ == "__main__":
    main()
