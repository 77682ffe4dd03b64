"""An exported law on 200 dispersed vehicles (issue 27, items 3 (c) and 4): software in
the loop at 1 kHz, at the lowest rate that keeps it on the nominal model
(``analysis/results/sil_rates.json``) and at twice that, against the continuous loop on
the same samples. The law is the `robust` AATC (default) or the LQR (``--law lqr``).

The samples are runs 0 … 199 of ``hfvctl campaign --n 200 --seed 0 --cases hysteresis
--controllers aatc --preset robust --dispersion 10%`` (``--controllers lqr`` for the
LQR; the truth dispersed, the design nominal, so the exported C is the same for every
sample and is compiled once per rate).
Per sample and loop: |e_V(200)|, |e_h(200)|, max |e_h| after 20 s, and SPEC 10's
chattering verdict on the commands Φ_cmd, δe_cmd at the same 20 Hz instants for every
loop (the continuous loop's output grid; a SIL run is read every 1/20 s of its
samples), with its margin (``hfvctl.sim.metrics.chattering_margin``). The verdicts are
compared sample by sample; a disagreement where either margin is within 10 % of its
threshold (|margin| ≤ 0.1) is listed as marginal.

    python analysis/sil_campaign.py            # ≈ 11 min on 2 cores
    python analysis/sil_campaign.py --law lqr  # ≈ 5 min
    python analysis/sil_campaign.py --n 4      # a quick check (not written to results)

Writes ``analysis/results/sil_campaign.json`` (``sil_campaign_lqr.json``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "analysis" / "results"
N = 200
#: law name: (controller, preset, results file); the LQR ignores the preset
LAWS = {"robust": ("aatc", "robust", "sil_campaign.json"),
        "lqr": ("lqr", "robust", "sil_campaign_lqr.json")}
_LAWS: dict = {}


def _campaign(name: str):
    from hfvctl.studies.campaign import CampaignSpec

    controller, preset, _ = LAWS[name]
    # the draws of sample i do not depend on n (SeedSequence(seed).spawn per index)
    return CampaignSpec(n=N, seed=0, cases=("hysteresis",), controllers=(controller,),
                        preset=preset, dispersion="10%", t_final=200.0)


def _law(spec, rate: float):
    """The exported law at ``rate`` and its library, once per process."""
    if rate not in _LAWS:
        from hfvctl.export.ccode import compile_shared, write_c
        from hfvctl.export.discrete import discretise, flight_software, onboard_initial_state

        sw = flight_software(spec)
        law = discretise(sw, rate, None, onboard_initial_state(spec, sw))
        d = tempfile.mkdtemp(prefix="hfvctl-sil-")
        write_c(law, d)
        _LAWS[rate] = (law, compile_shared(d))
    return _LAWS[rate]


def _figures(t, e_V, e_h, phi, de) -> dict:
    from hfvctl.sim.metrics import chattering_margin, chattering_verdict

    if not (np.all(np.isfinite(e_V)) and np.all(np.isfinite(phi))):
        return {"finite": False}
    verdict = chattering_verdict(t, {"Phi_cmd": phi, "delta_e_cmd": de})
    after = t >= 20.0
    return {"finite": True, "e_V_200": float(abs(e_V[-1])), "e_h_200": float(abs(e_h[-1])),
            "max_e_h_after_20": float(np.max(np.abs(e_h[after]))),
            "chattering": bool(verdict["detected"]),
            "margin": float(chattering_margin(verdict))}


def one(task) -> dict:
    name, index, rates = task
    from hfvctl.export.sil import sil_run
    from hfvctl.sim.scenarios import run

    campaign = _campaign(name)
    scenario = campaign.scenario(index, "hysteresis", LAWS[name][0])
    spec = scenario.closed_loop()
    r = run(scenario)
    row = {"run": index, "continuous": _figures(r.t, r["e_V"], r["e_h"], r["Phi_cmd"],
                                                r["delta_e_cmd"]) if r.ok
           else {"finite": False, "status": r.status}}
    for rate in rates:
        law, lib = _law(spec, rate)
        s = sil_run(spec, rate=rate, t_final=200.0, law=law, library=lib)
        every = int(round(rate / 20.0))
        row[f"{rate:g}"] = _figures(s["t"][::every], s["e_V"][::every], s["e_h"][::every],
                                    s["Phi_cmd"][::every], s["delta_e_cmd"][::every])
    return row


def _summary(rows: list[dict], key: str) -> dict:
    def q(vals, p):
        return float(np.percentile(vals, p)) if vals else None

    ok = [r for r in rows if r[key].get("finite") and r["continuous"].get("finite")]
    eV = [r[key]["e_V_200"] for r in ok]
    eh = [r[key]["max_e_h_after_20"] for r in ok]
    agree = [r for r in ok if r[key]["chattering"] == r["continuous"]["chattering"]]
    differ = [r for r in ok if r[key]["chattering"] != r["continuous"]["chattering"]]
    marginal = [r["run"] for r in differ
                if min(abs(r[key]["margin"]), abs(r["continuous"]["margin"])) <= 0.1]
    return {"n": len(rows), "finite": len(ok),
            "e_V_200_p50_p95": [q(eV, 50), q(eV, 95)],
            "max_e_h_after_20_p50_p95": [q(eh, 50), q(eh, 95)],
            "chattering": sum(r[key]["chattering"] for r in ok),
            "verdicts_agree": len(agree), "verdicts_differ": [r["run"] for r in differ],
            "differ_marginal": marginal,
            "differ_not_marginal": [r["run"] for r in differ if r["run"] not in marginal]}


def main() -> int:
    from hfvctl.studies.executor import imap_unordered

    name = sys.argv[sys.argv.index("--law") + 1] if "--law" in sys.argv else "robust"
    if name not in LAWS:
        print(f"sil_campaign.py: unknown --law {name!r}; expected one of {sorted(LAWS)}",
              file=sys.stderr)
        return 2
    controller, preset, out_name = LAWS[name]
    nominal = json.loads((RESULTS / "sil_rates.json").read_text())
    lowest = nominal["laws"][name]["lowest_rate_kept_hz"]
    rates = sorted({1000.0, float(lowest), 2.0 * float(lowest)}, reverse=True)
    n = int(sys.argv[sys.argv.index("--n") + 1]) if "--n" in sys.argv else N
    t0 = time.perf_counter()
    rows = []
    workers = max(1, min(2, os.cpu_count() or 1))
    for k, row in enumerate(imap_unordered(one, [(name, i, rates) for i in range(n)],
                                                  workers)):
        rows.append(row)
        if (k + 1) % 20 == 0:
            print(f"[{time.perf_counter() - t0:6.0f} s] {k + 1}/{n}", flush=True)
    rows.sort(key=lambda r: r["run"])
    cont = [r["continuous"] for r in rows if r["continuous"].get("finite")]
    out = {"command": "python analysis/sil_campaign.py"
                      + ("" if name == "robust" else f" --law {name}"),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores", "law": name,
           "samples": (f"hfvctl campaign --n 200 --seed 0 --cases hysteresis --controllers "
                       f"{controller} --preset {preset} --dispersion 10%"),
           "rates_hz": rates, "lowest_nominal_rate_hz": lowest,
           "continuous": {"n": n, "finite": len(cont),
                          "chattering": sum(c["chattering"] for c in cont),
                          "e_V_200_p50_p95": [float(np.percentile([c["e_V_200"] for c in cont], p))
                                              for p in (50, 95)],
                          "max_e_h_after_20_p50_p95": [
                              float(np.percentile([c["max_e_h_after_20"] for c in cont], p))
                              for p in (50, 95)]},
           "sil": {f"{r:g}": _summary(rows, f"{r:g}") for r in rates},
           "wall_time_s": time.perf_counter() - t0, "rows": rows}
    if n != N:
        print(json.dumps(out["sil"], indent=1))
        return 0
    from hfvctl._io import atomic_write_text

    out_path = RESULTS / out_name
    atomic_write_text(out_path, json.dumps(
        out, indent=1, default=lambda v: None if isinstance(v, float) and not math.isfinite(v)
        else v) + "\n")
    print(f"wrote {out_path}")
    print(json.dumps({k: v for k, v in out.items() if k in ("continuous", "sil")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
