"""The limit of accurate tracking under SPEC 9's disturbances, as a bracket (issue 26,
item 2): what no law beats, and what a law with margin to spare reaches.

On the vehicle linearised at cruise with 0.03 s servos and the exact spectra of the
disturbance generator's band-limited noise (``hfvctl.studies.limits``), with the measurement
model ``hfvctl.studies.limits.Sensors`` (V, h, γ, θ, Q with representative noise; the gyro
sees no bending by default):

1. lower bounds: the information bound (the Kalman filter's error: no law, linear or
   not, beats its rms at small signal), the full-information H₂ optimum with cheap
   control (every state and the disturbance filters measured: the plant's own limit,
   the δe → h zero at +3.5 rad/s included), and the LQG optimum with cheap control
   (the best any law does on the cost e_h² + 100·e_V²: velocity held);
2. their dependence on the sensors (all noise ×0.1 … ×10, one sensor at a time, a gyro
   that sees the bending), and the trade between e_h and e_V (the velocity weight);
3. an achievable linear law: LQG/LTR with internal models of the d_V sinusoid (a
   resonator at 0.05 Hz) and of constants on every channel, chosen over a grid of the
   control weight ρ and the recovery noise as the best cost among the designs with disk
   margins ≥ 0.5 at δe, at Φ and at both at once and with command activity no larger
   than δe_cmd 1° rms, Φ_cmd 0.02 rms (sensor noise included);
   and, beside it, the best design with the margins alone (no activity bound);
4. those laws and `robust` on the nonlinear vehicle (hysteresis actuators, nominal model,
   commands held at the trim: the disturbance alone) under the SPEC 9 disturbances, on
   the noise seeds 0 … 49: rms e_h after 20 s and max |e_h| after 20 s (p50, p95);
   the simulations have no sensor noise.

Every p95 of max |e_h| of a linear loop is over [20, 200] s of 200 stationary sample
paths (``stationary_max_quantile``, seeds 0 and 1).

    python analysis/disturbance_limit.py    # ≈ 6 min on 2 cores

Writes ``analysis/results/disturbance_limit.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "disturbance_limit.json"
CHEAP = 1e-8
RHO_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
LTR_GRID = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
INTERNAL = dict(sinusoid_V=0.05, bias_V=1e-3, bias_gamma=1e-5, bias_Q=1e-4)
MIN_MARGIN = 0.5
ACTIVITY = {"delta_e_cmd": np.radians(1.0), "Phi_cmd": 0.02}
SEEDS = range(50)


def _p95(closed) -> list[float]:
    from hfvctl.studies.limits import stationary_max_quantile

    return [stationary_max_quantile(closed, seed=s) for s in (0, 1)]


def _bounds() -> dict:
    from hfvctl.studies import limits as L

    est = L.estimation_limit()
    fi = L.full_information_limit(rhos=(1.0, 1e-2, 1e-4, 1e-6, CHEAP))
    of = L.output_feedback_limit(rhos=(1.0, 1e-2, 1e-4, 1e-6, CHEAP))
    return {
        "estimation": {"e_h_rms": est.e_h, "e_V_rms": est.e_V,
                       "p95_max_e_h_seeds_0_1": _p95(est.closed_loop)},
        "full_information": {"by_rho": {f"{r:g}": v for r, v in fi.by_rho.items()},
                             "e_h_rms": fi.e_h, "e_V_rms": fi.e_V},
        "lqg_optimum": {"by_rho": {f"{r:g}": v for r, v in of.by_rho.items()},
                        "e_h_rms": of.e_h, "e_V_rms": of.e_V,
                        "p95_max_e_h_seeds_0_1": _p95(of.closed_loop)},
    }


def _sensitivity() -> dict:
    from hfvctl.studies import limits as L

    base = L.Sensors()
    fields = ("V", "h", "gamma", "theta", "Q")
    variants = {f"all x{f:g}": dataclasses.replace(
        base, **{k: getattr(base, k) * f for k in fields}) for f in (0.1, 0.3, 1.0, 3.0, 10.0)}
    for k in fields:
        for f in (0.1, 10.0):
            variants[f"{k} x{f:g}"] = dataclasses.replace(base, **{k: getattr(base, k) * f})
    variants["gyro sees bending (0.01, 0.01)"] = dataclasses.replace(base,
                                                                     gyro_bending=(0.01, 0.01))
    out = {}
    for name, s in variants.items():
        est = L.estimation_limit(s)
        of = L.output_feedback_limit(sensors=s, rhos=(CHEAP,))
        out[name] = {"sensors": {k: getattr(s, k) for k in fields},
                     "estimation_e_h_rms": est.e_h, "lqg_optimum_e_h_rms": of.e_h,
                     "lqg_optimum_e_V_rms": of.e_V}
        if name.startswith("all"):
            out[name]["lqg_optimum_p95_max_e_h_seed_0"] = _p95(of.closed_loop)[0]
    pareto = {}
    for w in (1e-4, 1e-2, 1.0, 1e2, 1e4):
        of = L.output_feedback_limit(velocity_weight=w, rhos=(CHEAP,))
        pareto[f"{w:g}"] = {"e_h_rms": of.e_h, "e_V_rms": of.e_V}
    return {"sensors": out, "velocity_weight": pareto}


def _achievable() -> dict:
    import control as ct

    from hfvctl.studies import limits as L

    grid, best, margins_only = [], None, None
    for rho in RHO_GRID:
        for ltr in LTR_GRID:
            d = L.lqg_design(rho, ltr, **L.internal_models(**INTERNAL))
            rms, margins = d.rms(), L.input_margins(d)
            robust = min(margins.values()) >= MIN_MARGIN
            ok = robust and all(rms[k] <= v for k, v in ACTIVITY.items())
            cost = rms["e_h"] ** 2 + L.VELOCITY_WEIGHT * rms["e_V"] ** 2
            row = {"rho": rho, "ltr": ltr, "rms": rms, "margins": margins, "cost": cost,
                   "admissible": ok}
            grid.append(row)
            if ok and (best is None or cost < best[0]["cost"]):
                best = (row, d)
            if robust and (margins_only is None or cost < margins_only[0]["cost"]):
                margins_only = (row, d)
    out = {"grid": grid, "chosen": None, "margins_only": None}
    for key, found in (("chosen", best), ("margins_only", margins_only)):
        if found is not None:
            row, d = found
            cl = d.closed_loop
            errors = ct.ss(cl.A, cl.B, cl.C[:2], cl.D[:2], outputs=["e_V", "e_h"])
            out[key] = row | {"p95_max_e_h_seeds_0_1": _p95(errors)}
    return out


def one(task) -> dict:
    law, seed, kwargs = task
    from hfvctl.sim.disturbances import load_disturbances
    from hfvctl.sim.scenarios import Scenario, run

    dist = load_disturbances(ROOT / "analysis" / "disturbances_spec9.toml")
    ctrl = dict(controller="aatc", preset="robust") if law == "robust" else dict(
        controller="hfvctl.studies.limits:lqg_controller", controller_kwargs=kwargs)
    r = run(Scenario(case="hysteresis", V_c=7700.0, h_c=85000.0, t_final=200.0,
                     disturbances=dist, seed=seed, **ctrl))
    if not r.ok:
        return {"law": law, "seed": seed, "ok": False, "status": str(r.status)}
    w = r.t >= 20.0
    eh = r["e_h"][w]
    de = np.diff(r["delta_e_cmd"][w])
    return {"law": law, "seed": seed, "ok": True, "rms_e_h": float(np.sqrt(np.mean(eh**2))),
            "max_e_h": float(np.max(np.abs(eh))),
            "rms_e_V": float(np.sqrt(np.mean(r["e_V"][w] ** 2))),
            "delta_e_cmd.jumps": int(np.sum(np.abs(de) > np.radians(0.5)))}


def _nonlinear(achievable: dict) -> dict:
    from hfvctl.studies.executor import imap_unordered

    laws = {"robust": None}
    for key, name in (("chosen", "lqg_ltr"), ("margins_only", "lqg_ltr_margins_only")):
        if achievable.get(key) is not None:
            laws[name] = {"rho": achievable[key]["rho"], "ltr": achievable[key]["ltr"],
                          **INTERNAL}
    tasks = [(law, s, kw) for law, kw in laws.items() for s in SEEDS]
    rows = sorted(imap_unordered(one, tasks, max(1, min(2, os.cpu_count() or 1))),
                  key=lambda r: (r["law"], r["seed"]))
    out = {}
    for law in laws:
        rs = [r for r in rows if r["law"] == law and r["ok"]]
        out[law] = {"n": len(SEEDS), "finished": len(rs),
                    "rms_e_h_median": float(np.median([r["rms_e_h"] for r in rs])),
                    "max_e_h_p50_p95": [float(np.percentile([r["max_e_h"] for r in rs], q))
                                        for q in (50, 95)],
                    "rms_e_V_median": float(np.median([r["rms_e_V"] for r in rs])),
                    "runs_with_delta_e_jumps": sum(r["delta_e_cmd.jumps"] > 0 for r in rs),
                    "controller_kwargs": laws[law]}
    return {"seeds": f"{SEEDS.start}..{SEEDS.stop - 1}", "rows": rows, "laws": out}


def main() -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.studies.limits import Sensors

    t0 = time.perf_counter()
    results = {"command": "python analysis/disturbance_limit.py",
               "date": time.strftime("%Y-%m-%d"),
               "machine": f"{platform.machine()} {os.cpu_count()} cores",
               "sensors": dataclasses.asdict(Sensors()),
               "velocity_weight": 100.0, "cheap_rho": CHEAP,
               "admissible": {"min_disk_margin": MIN_MARGIN,
                              "max_rms": {k: float(v) for k, v in ACTIVITY.items()}},
               "internal_models": INTERNAL}
    results["bounds"] = _bounds()
    print(f"[{time.perf_counter() - t0:5.0f} s] bounds", flush=True)
    results["sensitivity"] = _sensitivity()
    print(f"[{time.perf_counter() - t0:5.0f} s] sensitivity", flush=True)
    results["achievable"] = _achievable()
    print(f"[{time.perf_counter() - t0:5.0f} s] achievable:", results["achievable"]["chosen"],
          flush=True)
    results["nonlinear"] = _nonlinear(results["achievable"])
    results["wall_time_s"] = time.perf_counter() - t0
    atomic_write_text(OUT, json.dumps(results, indent=1) + "\n")
    print(f"wrote {OUT}")
    print(json.dumps({k: results[k] for k in ("bounds",)}, indent=1))
    print(json.dumps(results["nonlinear"]["laws"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
