"""The rate a law needs (issue 27, item 4, nominal part): software-in-the-loop runs of the
exported C at 1000, 500, 200, 100, 50 and 25 Hz, against the continuous loop.

For `robust`, `tuned`, the CATC of `robust` and the LQR, in the three actuator cases:
the 200 s climb on the nominal model (``hfvctl.export.sil.sil_run``; the vehicle and
actuators continuous, RK4 in 1 ms substeps; zero-order hold, and at 100 Hz also with one
sample of computational delay). Per run, on the controller's sample instants: the final
|e_V|, |e_h|, max |e_h| after 20 s, and the commands' burst figures after 20 s (jumps
larger than SPEC 10's thresholds, 0.5° for δe_cmd and 0.01 for Φ_cmd; total variation
per second). A rate *keeps* a law when, in every case, the run stays finite, |e_V(200)|
≤ max(1e-3 ft/s, 2 × the continuous loop's) (1e-3 ft/s is hfvctl's accurate-tracking
threshold, ``ACCURATE_E_V``; a law that does not reach it continuously may double its
own error), max |e_h| after 20 s ≤ max(0.5 ft, 1.1 × the continuous loop's) (0.5 ft is
the `robust` preset's target), and the commands make no jump. The lowest rate of the
unbroken run of kept rates from 1 kHz down is reported per law; the error floor as the
slope of log |e_V(200)| against log(sample time).

The step's cost: the median and 99.9th percentile of 10⁶ calls of the compiled C step
(``robust`` at 100 Hz), timed by a C program with ``clock_gettime``, and the CasADi
graph's operation count.

    python analysis/sil_rates.py            # ≈ 10 min on one core
    python analysis/sil_rates.py --summary  # the verdicts and margins, the runs as stored
    python analysis/sil_rates.py --bisect   # and the bisection below the lowest grid rate
    python analysis/sil_rates.py --floor    # and `tuned`'s error floor (≈ 2 min)

`tuned`'s error floor: its ι(t) → 0 makes the robust term a relay whose slope
ς N̂²/ι(t) grows as t², so a sampled `tuned` law starts to chatter once that slope
times the sample time passes a stability limit, at an onset time that grows as the
rate does, and from then on tracks to a floor set by the sample time. Measured on the
nominal 200 s climb at 4000 … 125 Hz in each case: the onset (the first command jump
larger than the thresholds below) and the rms and max of e_V and e_h over [180, 200] s
(a window, not the last sample, which is one draw of a chattering signal); the floor's
slope is fitted over the rates whose runs start to chatter between 20 s and 180 s
(earlier, the sampled loop is unstable from the start, not a relay's floor).

The discrete-time disk margins at each rate (``hfvctl.export.sil.sampled_margins``: the
sampled loop with the servo as a 0.03 s lag, linearised at the trim) explain the rates.

Writes ``analysis/results/sil_rates.json``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "sil_rates.json"
RATES = (1000.0, 500.0, 200.0, 100.0, 50.0, 25.0)
CASES = ("ideal", "deadzone", "hysteresis")
LAWS = {"robust": dict(controller="aatc", preset="robust"),
        "tuned": dict(controller="aatc", preset="tuned"),
        "catc_robust": dict(controller="catc", preset="robust"),
        "lqr": dict(controller="lqr", preset="tuned")}
JUMP = {"Phi_cmd": 0.01, "delta_e_cmd": math.radians(0.5)}


def _figures(t, e_V, e_h, cmds: dict) -> dict:
    after = t >= 20.0
    span = float(t[-1] - 20.0)
    out = {"e_V_200": float(abs(e_V[-1])), "e_h_200": float(abs(e_h[-1])),
           "max_e_h_after_20": float(np.max(np.abs(e_h[after])))}
    for name, u in cmds.items():
        d = np.diff(u[after])
        out[f"{name}.jumps"] = int(np.sum(np.abs(d) > JUMP[name]))
        out[f"{name}.total_variation_per_s"] = float(np.sum(np.abs(d)) / span)
    return out


def _continuous(law: dict, case: str) -> dict:
    from hfvctl.sim.scenarios import Scenario, run

    r = run(Scenario(case=case, t_final=200.0, sample_rate=100.0, **law))
    return _figures(r.t, r["e_V"], r["e_h"], {k: r[k] for k in JUMP})


def _sil(law: dict, case: str, rate: float, delay: bool = False) -> dict:
    from hfvctl.export.sil import sil_run
    from hfvctl.loop.closedloop import ClosedLoopSpec

    t0 = time.perf_counter()
    r = sil_run(ClosedLoopSpec(actuators=case, **law), rate=rate, t_final=200.0, delay=delay)
    ok = bool(np.all(np.isfinite(r["V"])))
    fig = _figures(r["t"], r["e_V"], r["e_h"], {k: r[k] for k in JUMP}) if ok else {}
    return {"finite": ok, "wall_s": time.perf_counter() - t0, **fig}


CRITERIA = {"e_V_200": "<= max(1e-3 ft/s, 2 x continuous)",
            "max_e_h_after_20": "<= max(0.5 ft, 1.1 x continuous)",
            "jumps": "none after 20 s (0.5 deg delta_e_cmd, 0.01 Phi_cmd)"}


def _kept(run: dict, ref: dict) -> bool:
    return (run.get("finite", False)
            and run["e_V_200"] <= max(1e-3, 2 * ref["e_V_200"])
            and run["max_e_h_after_20"] <= max(0.5, 1.1 * ref["max_e_h_after_20"])
            and all(run[f"{k}.jumps"] == 0 for k in JUMP))


def summarise(results: dict) -> None:
    """The verdicts of each law from its runs: the lowest rate kept, the e_V slope."""
    results["criteria"] = CRITERIA
    for entry in results["laws"].values():
        kept = {r: all(_kept(entry["sil"][c][f"{r:g}"], entry["continuous"][c])
                       for c in CASES) for r in RATES}
        entry["kept"] = {f"{r:g}": k for r, k in kept.items()}
        lowest = None
        for r in RATES:
            if not kept[r]:
                break
            lowest = r
        entry["lowest_rate_kept_hz"] = lowest
        entry["e_V_slope_vs_sample_time"] = {c: _slope(entry["sil"][c]) for c in CASES}


def _step_timing() -> dict:
    from hfvctl.export.ccode import CFLAGS, c_compiler, write_c
    from hfvctl.export.discrete import discretise, flight_software, onboard_initial_state
    from hfvctl.loop.closedloop import ClosedLoopSpec

    spec = ClosedLoopSpec(controller="aatc", preset="robust", actuators="hysteresis")
    sw = flight_software(spec)
    law = discretise(sw, 100.0, None, onboard_initial_state(spec, sw))
    bench = r"""#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "hfv_law.h"
static int cmp(const void *a, const void *b) {
    double x = *(const double *) a, y = *(const double *) b; return (x > y) - (x < y); }
int main(void) {
    enum { N = 1000000 };
    static double ns[N];
    hfv_law_state s; hfv_law_params p; double y[2];
    double u[7] = {8000.0, 86000.0, 7700.0, 85000.0, 0.0, 0.0287, 0.0};
    int i; struct timespec a, b;
    hfv_law_default_params(&p); hfv_law_init(&s, &p);
    for (i = 0; i < N; i++) {
        clock_gettime(CLOCK_MONOTONIC, &a);
        hfv_law_step(&s, u, y);
        clock_gettime(CLOCK_MONOTONIC, &b);
        ns[i] = (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
        if (i % 1000 == 999) hfv_law_init(&s, &p);
    }
    qsort(ns, N, sizeof ns[0], cmp);
    printf("%.1f %.1f\n", ns[N / 2], ns[(int) (0.999 * N)]);
    return y[0] != y[0];
}
"""
    with tempfile.TemporaryDirectory() as d:
        write_c(law, d)
        (Path(d) / "bench.c").write_text(bench)
        exe = Path(d) / "bench"
        subprocess.run([c_compiler(), *CFLAGS, str(Path(d) / "bench.c"),
                        str(Path(d) / "hfv_law.c"), "-o", str(exe), "-lm"], check=True)
        med, p999 = map(float, subprocess.run([str(exe)], capture_output=True, text=True,
                                              check=True).stdout.split())
    return {"law": "robust AATC at 100 Hz (10 RK4 substeps)", "calls": 10**6,
            "median_ns": med, "p99_9_ns": p999,
            "operations": int(law.step.n_instructions()), "flags": list(CFLAGS)}


def _margins(results: dict) -> None:
    """Disk margins of the sampled loop at each rate (servo as a 0.03 s lag, the trim),
    and of the continuous loop: ``hfvctl.export.sil.sampled_margins``."""
    from hfvctl.export.sil import sampled_margins
    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.loop.stability import closed_loop_margins

    for name, law in LAWS.items():
        spec = ClosedLoopSpec(actuators="hysteresis", **law)
        entry = results["laws"][name]
        entry["disk_margins"] = {"continuous": {k: m.disk_margin for k, m in
                                                closed_loop_margins(spec).items()}}
        for r in RATES:
            entry["disk_margins"][f"{r:g}"] = {k: m.disk_margin for k, m in
                                               sampled_margins(spec, r).items()}


def _bisect(results: dict, steps: int = 4) -> None:
    """The lowest rate kept, refined between the grid's last kept rate and the next one
    down by ``steps`` bisections (geometric means), every case run at each probe."""
    for name, law in LAWS.items():
        entry = results["laws"][name]
        low = entry["lowest_rate_kept_hz"]
        if low is None or low == RATES[-1]:
            entry["bisection"] = None
            continue
        hi, lo = low, RATES[RATES.index(low) + 1]
        probes = {}
        for _ in range(steps):
            mid = math.sqrt(hi * lo)
            runs = {c: _sil(law, c, mid) for c in CASES}
            kept = all(_kept(runs[c], entry["continuous"][c]) for c in CASES)
            probes[f"{mid:.4g}"] = {"kept": kept, "runs": runs}
            hi, lo = (mid, lo) if kept else (hi, mid)
        entry["bisection"] = {"lowest_rate_kept_hz": hi, "first_rate_lost_hz": lo,
                              "probes": probes}


FLOOR_RATES = (4000.0, 2000.0, 1000.0, 500.0, 250.0, 125.0)
FLOOR_WINDOW = (180.0, 200.0)


def _floor_run(case: str, rate: float) -> dict:
    from hfvctl.export.sil import sil_run
    from hfvctl.loop.closedloop import ClosedLoopSpec

    r = sil_run(ClosedLoopSpec(actuators=case, **LAWS["tuned"]), rate=rate, t_final=200.0)
    if not np.all(np.isfinite(r["V"])):
        return {"finite": False}
    t = r["t"]
    jumps = np.zeros(t.size - 1, bool)
    for name, limit in JUMP.items():
        jumps |= np.abs(np.diff(r[name])) > limit
    w = (t >= FLOOR_WINDOW[0]) & (t <= FLOOR_WINDOW[1])
    out = {"finite": True,
           "onset_s": float(t[1:][jumps][0]) if jumps.any() else None}
    for e in ("e_V", "e_h"):
        out[f"rms_{e}"] = float(np.sqrt(np.mean(r[e][w] ** 2)))
        out[f"max_{e}"] = float(np.max(np.abs(r[e][w])))
    return out


def _floor(results: dict, rerun: bool = True) -> None:
    """`tuned`'s error floor against the sample time (see the module's docstring);
    ``rerun=False`` refits the runs stored."""
    entry = results["laws"]["tuned"]
    runs = ({c: {f"{r:g}": _floor_run(c, r) for r in FLOOR_RATES} for c in CASES} if rerun
            else entry["error_floor"]["runs"])
    slopes = {}
    for c, rows in runs.items():
        # the relay's chatter, not a loop the sample time destabilises from the start
        chat = [float(r) for r, x in rows.items() if x.get("finite")
                and x["onset_s"] is not None and 20.0 < x["onset_s"] < FLOOR_WINDOW[0]]
        if len(chat) >= 2:
            ts = np.log([1.0 / r for r in chat])
            slopes[c] = {e: float(np.polyfit(ts, np.log([rows[f"{r:g}"][f"rms_{e}"]
                                                         for r in chat]), 1)[0])
                         for e in ("e_V", "e_h")} | {"rates_hz": chat}
        else:
            slopes[c] = None
        print(f"floor {c}:", {r: (x.get("onset_s"), x.get("rms_e_V")) for r, x in rows.items()},
              flush=True)
    entry["error_floor"] = {"window_s": list(FLOOR_WINDOW), "rates_hz": list(FLOOR_RATES),
                            "runs": runs, "slope_vs_sample_time": slopes}


def _slope(rows: dict) -> float:
    rates = sorted(float(r) for r in rows if rows[r].get("finite"))
    ts = np.log([1.0 / r for r in rates])
    ev = np.log([max(rows[f"{r:g}"]["e_V_200"], 1e-300) for r in rates])
    return float(np.polyfit(ts, ev, 1)[0])


def _write(results: dict) -> None:
    from hfvctl._io import atomic_write_text

    atomic_write_text(OUT, json.dumps(results, indent=1) + "\n")
    print(f"wrote {OUT}")
    for name, e in results["laws"].items():
        print(name, "lowest rate kept:", e["lowest_rate_kept_hz"], "Hz; bisected:",
              (e.get("bisection") or {}).get("lowest_rate_kept_hz"), "Hz; slope",
              {c: round(v, 2) for c, v in e["e_V_slope_vs_sample_time"].items()})


def main() -> int:
    if {"--summary", "--bisect", "--floor"} & set(sys.argv[1:]):
        results = json.loads(OUT.read_text())
        summarise(results)
        _margins(results)
        if "--bisect" in sys.argv[1:]:
            _bisect(results)
        _floor(results, rerun="--floor" in sys.argv[1:])
        _write(results)
        return 0
    t0 = time.perf_counter()
    results: dict = {"command": "python analysis/sil_rates.py", "date": time.strftime("%Y-%m-%d"),
                     "machine": f"{platform.machine()} {os.cpu_count()} cores",
                     "rates_hz": list(RATES), "laws": {}}
    for name, law in LAWS.items():
        entry = {"continuous": {}, "sil": {}, "delay_100hz": {}}
        for case in CASES:
            entry["continuous"][case] = _continuous(law, case)
            entry["sil"][case] = {f"{r:g}": _sil(law, case, r) for r in RATES}
            entry["delay_100hz"][case] = _sil(law, case, 100.0, delay=True)
            print(f"[{time.perf_counter() - t0:6.0f} s] {name} {case}", flush=True)
        results["laws"][name] = entry
    summarise(results)
    _margins(results)
    _bisect(results)
    _floor(results)
    results["step_timing"] = _step_timing()
    results["wall_time_s"] = time.perf_counter() - t0
    _write(results)
    print("step:", results["step_timing"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
