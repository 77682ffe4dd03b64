"""Which disturbances a law rejects to zero (issue 26, item 3): the internal-model table.

By the internal-model principle a law drives the error to zero only for a disturbance
it holds a model of: a constant or a step (an integrator, an adaptive estimate), a
sinusoid only with a resonator at its frequency, band-limited noise never. Measured
here on the nominal vehicle, hysteresis actuators, the paper's climb (SPEC 9's
magnitudes, each disturbance alone):

- constant and step (t0 = 20 s) d_V = 0.5 ft/s², d_γ = 1e-4 rad/s, d_Q = 1e-3 rad/s²
  over 200 s: |e_V(200)|, |e_h(200)|, and whether they meet |e_V| ≤ 1e-4 ft/s and
  |e_h| ≤ 1e-3 ft (``converged``); the same run without any disturbance beside it;
- sinusoids of those amplitudes at 0.01 … 1 Hz over max(200 s, 10 periods): the
  steady-state error amplitudes, max |e_V| and max |e_h| over the last 5 periods, and
  the lowest frequency at which either exceeds its threshold.

    python analysis/internal_model.py                  # `robust` (≈ 5 min on 2 cores)
    python analysis/internal_model.py --law lqr        # the LQR beside it
    python analysis/internal_model.py --law observer   # the observer-based law

Writes ``analysis/results/internal_model.json`` (a key per law).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "internal_model.json"
LAWS = {"robust": dict(controller="aatc", preset="robust"),
        "lqr": dict(controller="lqr", preset="robust"),
        "observer": dict(controller="observer", preset="robust")}
#: SPEC 9's magnitudes: the sinusoid's amplitude for d_V, the noises' rms for d_γ, d_Q
MAGNITUDE = {"d_V": 0.5, "d_gamma": 1e-4, "d_Q": 1e-3}
UNITS = {"d_V": "ft/s^2", "d_gamma": "rad/s", "d_Q": "rad/s^2"}
FREQUENCIES = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
THRESHOLD = {"e_V": 1e-4, "e_h": 1e-3}
STEP_T0 = 20.0
CASE = "hysteresis"


def _profile(kind: str, signal: str, frequency: float | None):
    from hfvctl.sim.disturbances import Constant, Sinusoid, Step

    a = MAGNITUDE[signal]
    return {"constant": lambda: Constant(a), "step": lambda: Step(t0=STEP_T0, value=a),
            "sinusoid": lambda: Sinusoid(amplitude=a, frequency=frequency)}[kind]()


def one(task) -> dict:
    law, kind, signal, frequency = task
    from hfvctl.sim.disturbances import Disturbances
    from hfvctl.sim.scenarios import Scenario, run

    horizon = 200.0 if frequency is None else max(200.0, 10.0 / frequency)
    dist = None if kind == "none" else Disturbances(**{signal: _profile(kind, signal,
                                                                         frequency)})
    t0 = time.perf_counter()
    r = run(Scenario(case=CASE, t_final=horizon, disturbances=dist, **LAWS[law]))
    row = {"law": law, "kind": kind, "signal": signal, "frequency_hz": frequency,
           "horizon_s": horizon, "ok": bool(r.ok), "wall_s": time.perf_counter() - t0}
    if not r.ok:
        return row | {"status": str(r.status)}
    eV, eh, t = np.abs(r["e_V"]), np.abs(r["e_h"]), r.t
    if frequency is None:
        row |= {"e_V_end": float(eV[-1]), "e_h_end": float(eh[-1])}
        row["converged"] = bool(eV[-1] <= THRESHOLD["e_V"] and eh[-1] <= THRESHOLD["e_h"])
    else:
        last = t >= horizon - 5.0 / frequency
        row |= {"e_V_amplitude": float(eV[last].max()), "e_h_amplitude": float(eh[last].max())}
    return row


def _tasks(law: str) -> list:
    tasks = [(law, "none", None, None)]
    for signal in MAGNITUDE:
        tasks += [(law, "constant", signal, None), (law, "step", signal, None)]
        tasks += [(law, "sinusoid", signal, f) for f in FREQUENCIES]
    return tasks


def summarise(rows: list[dict]) -> dict:
    """Per disturbance signal: the constant and step verdicts, the sinusoid sweep and the
    lowest frequency whose steady-state error passes a threshold."""
    out = {"none": next(r for r in rows if r["kind"] == "none")}
    for signal in MAGNITUDE:
        mine = [r for r in rows if r["signal"] == signal]
        sweep = sorted((r for r in mine if r["kind"] == "sinusoid"),
                       key=lambda r: r["frequency_hz"])
        exceeds = [r["frequency_hz"] for r in sweep if not r["ok"]
                   or r["e_V_amplitude"] > THRESHOLD["e_V"]
                   or r["e_h_amplitude"] > THRESHOLD["e_h"]]
        out[signal] = {"magnitude": MAGNITUDE[signal], "unit": UNITS[signal],
                       "constant": next(r for r in mine if r["kind"] == "constant"),
                       "step": next(r for r in mine if r["kind"] == "step"),
                       "sinusoid": sweep,
                       "lowest_frequency_exceeding_hz": min(exceeds) if exceeds else None}
    return out


def main() -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.studies.executor import imap_unordered

    law = sys.argv[sys.argv.index("--law") + 1] if "--law" in sys.argv else "robust"
    if law not in LAWS:
        print(f"internal_model.py: unknown --law {law!r}; expected one of {sorted(LAWS)}",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    tasks = _tasks(law)
    # longest first, so that two workers finish together
    tasks.sort(key=lambda t: -(0 if t[3] is None else 1 / t[3]))
    rows = []
    for k, row in enumerate(imap_unordered(one, tasks, max(1, min(2, os.cpu_count() or 1)))):
        rows.append(row)
        print(f"[{time.perf_counter() - t0:6.0f} s] {k + 1}/{len(tasks)} {row['kind']} "
              f"{row['signal']} {row['frequency_hz']}", flush=True)
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    results[law] = {"command": "python analysis/internal_model.py"
                    + ("" if law == "robust" else f" --law {law}"),
                    "date": time.strftime("%Y-%m-%d"),
                    "machine": f"{platform.machine()} {os.cpu_count()} cores",
                    "case": CASE, "thresholds": THRESHOLD, "step_t0_s": STEP_T0,
                    "frequencies_hz": list(FREQUENCIES), "table": summarise(rows),
                    "wall_time_s": time.perf_counter() - t0}
    atomic_write_text(OUT, json.dumps(results, indent=1) + "\n")
    print(f"wrote {OUT}")
    table = results[law]["table"]
    for signal in MAGNITUDE:
        e = table[signal]
        print(signal, "constant", e["constant"].get("converged"), "step",
              e["step"].get("converged"), "exceeds from", e["lowest_frequency_exceeding_hz"],
              "Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
