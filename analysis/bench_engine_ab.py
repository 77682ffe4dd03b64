"""The HFV loop on two checkouts of hfvctl, side by side: does a change keep the engine's speed?

Each measurement is a child process with ``PYTHONPATH`` set to one checkout
(``python -P`` in a temporary working directory, so nothing else shadows it;
the child prints ``hfvctl.__file__``). A child warms each scenario up once,
then times ``--runs`` calls of :func:`hfvctl.sim.scenarios.run`. Children
alternate A B A B for ``--rounds`` rounds (the machine is shared); the
table gives medians over all timed runs, and the ratio B / A.

Scenarios (200 s): hysteresis AATC ``tuned``; hysteresis CATC ``tuned``;
hysteresis LQR; hysteresis AATC ``robust`` under the SPEC 9 disturbances
(``analysis/disturbances_spec9.toml``: time-varying inputs).

    rm -rf /tmp/ab_a /tmp/ab_b && mkdir /tmp/ab_a /tmp/ab_b \\
      && git archive 0332c2f hfvctl | tar -x -C /tmp/ab_a \\
      && git archive HEAD hfvctl | tar -x -C /tmp/ab_b \\
      && python analysis/bench_engine_ab.py --a /tmp/ab_a --b /tmp/ab_b

Writes ``analysis/results/bench_engine_ab.json`` (atomically).
"""

from __future__ import annotations

import argparse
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
MARK = "@@AB_JSON@@"

CHILD = r"""
import json, sys, time
import hfvctl
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.sim.disturbances import load_disturbances
d9 = load_disturbances(sys.argv[1])
cases = {"hysteresis AATC tuned": Scenario(case="hysteresis", t_final=200.0),
         "hysteresis CATC tuned": Scenario(case="hysteresis", controller="catc",
                                           t_final=200.0),
         "hysteresis LQR": Scenario(case="hysteresis", controller="lqr", t_final=200.0),
         "SPEC 9 disturbances, robust": Scenario(case="hysteresis", preset="robust",
                                                 t_final=200.0, disturbances=d9)}
runs = int(sys.argv[2])
out = {"file": hfvctl.__file__, "times": {}, "status": {}}
for name, sc in cases.items():
    r = run(sc)
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        r = run(sc)
        ts.append(time.perf_counter() - t)
    out["times"][name] = ts
    out["status"][name] = [r.status, r.backend, float(r["e_V"][-1]), float(r["e_h"][-1])]
print("@@AB_JSON@@" + json.dumps(out))
"""


def _child(root: str, runs: int) -> dict:
    env = {**os.environ, "PYTHONPATH": root}
    with tempfile.TemporaryDirectory() as cwd:
        proc = subprocess.run([sys.executable, "-P", "-c", CHILD,
                               str(ROOT / "analysis" / "disturbances_spec9.toml"), str(runs)],
                              cwd=cwd, env=env, capture_output=True, text=True, timeout=1800)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith(MARK)), None)
    if line is None:
        raise SystemExit(f"child on {root} failed:\n{proc.stderr[-2000:]}")
    data = json.loads(line[len(MARK):])
    if not data["file"].startswith(root):
        raise SystemExit(f"child imported {data['file']}, not {root}")
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="checkout A (the reference)")
    ap.add_argument("--b", required=True, help="checkout B (the change)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "analysis" / "results" / "bench_engine_ab.json"))
    a = ap.parse_args()
    times: dict = {"A": {}, "B": {}}
    status: dict = {}
    for _ in range(a.rounds):
        for label, root in (("A", a.a), ("B", a.b)):
            data = _child(str(Path(root).resolve()), a.runs)
            for name, ts in data["times"].items():
                times[label].setdefault(name, []).extend(ts)
            status[label] = data["status"]
    rows = []
    for name in times["A"]:
        ma, mb = statistics.median(times["A"][name]), statistics.median(times["B"][name])
        rows.append({"scenario": name, "A_s": ma, "B_s": mb, "B_over_A": mb / ma,
                     "A_status": status["A"][name], "B_status": status["B"][name]})
        print(f"{name:32s} A {ma:7.3f} s   B {mb:7.3f} s   B/A {mb / ma:5.2f}")
    out = {"command": " ".join(["python", "analysis/bench_engine_ab.py", *sys.argv[1:]]),
           "A": a.a, "B": a.b, "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "date": time.strftime("%Y-%m-%d"), "rounds": a.rounds, "runs": a.runs,
           "rows": rows}
    path = Path(a.out)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as f:
        json.dump(out, f, indent=1)
    os.replace(f.name, path)


if __name__ == "__main__":
    main()
