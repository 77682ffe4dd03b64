"""The observer-based AATC (``--controller observer``, its default design) against `robust`
on dispersed vehicles (issue 26, item 1's acceptance): hysteresis actuators, design model
nominal, 200 s, on held-out seeds 6 and 7 (the design saw the nominal model and seed 0's
vehicles, its soft start seeds 4 and 5, `analysis/observer_soft_start.py`; seeds 0-3 were
used by the tunes and the seed replication; until 2026-12-25, without the soft start, this
ran on seeds 4 and 5):

* SPEC 9's disturbances at L = 10 %: finished runs, δe jumps (``delta_e_cmd.jumps`` and
  ``delta_e.jumps``), p95 of max |e_h| after 20 s, median |e_V(200)|, with `robust` on the
  same samples (same run index: same vehicle and same noise);
* no disturbance at L = 20 %: how many meet `robust`'s campaign targets (|e_V(200)| ≤ 1e-4
  ft/s, |e_h(200)| ≤ 1e-3 ft, no chattering), per seed, with the 95 % Wilson interval;
* item 3 on dispersed vehicles: a constant and a step (at 20 s) on each of d_V, d_γ, d_Q
  at SPEC 9's magnitudes, L = 10 %, seed 6: how many runs converge (|e_V(200)| ≤ 1e-4
  ft/s and |e_h(200)| ≤ 1e-3 ft).

    python analysis/observer_acceptance.py --workers 2     # ≈ 7 min on 2 cores

Writes ``analysis/results/observer_acceptance.json``; the campaign stores go to
``--store`` (default a temporary directory) and resume when rerun.
"""

from __future__ import annotations

import argparse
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
OUT = ROOT / "analysis" / "results" / "observer_acceptance.json"
SEEDS = (6, 7)
sys.path.insert(0, str(ROOT / "analysis"))
import robust_preset as rp  # noqa: E402  (`robust`'s campaign targets, one definition)

TARGETS = {k: rp.CAMPAIGN_TARGETS[k] for k in ("e_V_200", "e_h_200")}


def _f(r, key):
    v = r.get(key)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return math.nan
    return v


def _stats(rows: list[dict]) -> dict:
    from hfvctl.studies.campaign import wilson_interval

    ok = [r for r in rows if r["status"] == "ok"]
    meets = sum(rp.meets_campaign_targets(r) for r in rows)
    maxeh = [abs(_f(r, "max_abs_e_h_after_20s")) for r in ok]
    ev = [abs(_f(r, "e_V_final")) for r in ok]
    jumps = [r for r in ok if _f(r, "delta_e_cmd.jumps") > 0 or _f(r, "delta_e.jumps") > 0]
    return {"n": len(rows), "finished": len(ok),
            "with_delta_e_jumps": len(jumps),
            "p95_max_e_h_after_20": float(np.percentile(maxeh, 95)) if maxeh else None,
            "median_max_e_h_after_20": float(np.median(maxeh)) if maxeh else None,
            "median_abs_e_V_200": float(np.median(ev)) if ev else None,
            "meets_robust_targets": meets,
            "meets_interval_95": list(wilson_interval(meets, len(rows))) if rows else None,
            "chattering": sum(str(r["chattering"]).lower() in ("true", "1") for r in ok)}


#: The bending frequencies' dispersed extremes: ω1, ω2 ± L/2 (hfvctl.studies.dispersions),
#: at L = 20 %, the larger of the two levels here.
BENDING_SCALES = (0.9, 1.0, 1.1)


def margins(controller: str, t: float = 0.0) -> dict:
    """Disk margins of the loop linearised at time ``t`` (0.03 s servos) at δe and at Φ one at
    a time and at both at once (python-control's MIMO definition, 1/μ(S − I/2) with S = I +
    T, T the map from a perturbation of the commands to the commands), at each bending
    scale. The observer law's soft start makes its loop at t = 0 another one than after."""
    import dataclasses

    import control as ct

    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.loop.stability import _command_margins, closed_loop_linearisation
    from hfvctl.model.params import HFVParams
    from hfvctl.studies.limits import simultaneous_disk_margin

    omega = np.logspace(-4, 3, 1500)
    out = {}
    for scale in BENDING_SCALES:
        p0 = HFVParams()
        params = dataclasses.replace(p0, omega1=p0.omega1 * scale, omega2=p0.omega2 * scale)
        spec = ClosedLoopSpec(controller=controller, preset="robust", params=params)
        T = closed_loop_linearisation(spec, t=t)
        single = _command_margins(T)
        # the loop at the plant inputs from T (c = −L (c + w)): L = −T (I + T)⁻¹
        loop = ct.feedback(-T, np.eye(2), sign=1)
        out[f"bending x{scale:g}"] = {
            "max_real_pole": float(np.max(np.linalg.eigvals(T.A).real)),
            "delta_e": single["delta_e"].disk_margin, "Phi": single["Phi"].disk_margin,
            "simultaneous": simultaneous_disk_margin(loop, omega)}
    return out


def main(argv=None) -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.sim.disturbances import load_disturbances
    from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--store", type=Path,
                    default=Path(tempfile.gettempdir()) / "hfvctl_observer_acceptance")
    a = ap.parse_args(argv)
    dist = load_disturbances(ROOT / "analysis" / "disturbances_spec9.toml")
    t0 = time.perf_counter()
    out = {"command": "python analysis/observer_acceptance.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores", "seeds": list(SEEDS),
           "case": "hysteresis", "design_model": "nominal", "t_final": 200.0,
           "targets": TARGETS, "runs": {}}
    from hfvctl.blocks.observer import SOFT_START

    # the observer law after its soft start (its design's k_γ) and at t = 0 (k_γ's start)
    out["margins"] = {"aatc": margins("aatc"),
                      "observer": margins("observer", SOFT_START["soft_start_s"]),
                      "observer_start": margins("observer", 0.0)}
    print("margins", json.dumps(out["margins"]), flush=True)
    for label, level, disturbances in (("spec9_L10", 0.1, dist), ("clean_L20", 0.2, None)):
        for seed in SEEDS:
            spec = CampaignSpec(n=a.n, seed=seed, cases=("hysteresis",),
                                controllers=("aatc", "observer"), preset="robust",
                                dispersion=f"{level}", disturbances=disturbances,
                                t_final=200.0)
            d = a.store / f"{label}_seed{seed}"
            run_campaign(spec, d, workers=a.workers)
            rows = read_rows(d / "runs.csv")
            entry = {c: _stats([r for r in rows if r["controller"] == c])
                     for c in ("aatc", "observer")}
            # paired: the same run index is the same vehicle and the same noise
            by = {(r["controller"], int(r["run"])): r for r in rows}
            pairs = [(by[("aatc", i)], by[("observer", i)]) for i in range(a.n)
                     if ("aatc", i) in by and ("observer", i) in by
                     and by[("aatc", i)]["status"] == by[("observer", i)]["status"] == "ok"]
            entry["paired_observer_smaller_max_e_h"] = sum(
                abs(_f(o, "max_abs_e_h_after_20s")) < abs(_f(r, "max_abs_e_h_after_20s"))
                for r, o in pairs)
            entry["pairs"] = len(pairs)
            entry["store"] = str(d)
            out["runs"][f"{label}/seed{seed}"] = entry
            print(label, seed, json.dumps(entry), flush=True)
            out["wall_time_s"] = time.perf_counter() - t0
            atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")  # partial results kept
    # item 3 on dispersed vehicles: constants and steps at SPEC 9's magnitudes converge
    from hfvctl.sim.disturbances import Constant, Disturbances, Step

    out["internal_model_L10"] = {}
    for signal, value in (("d_V", 0.5), ("d_gamma", 1e-4), ("d_Q", 1e-3)):
        for kind, profile in (("constant", Constant(value)),
                              ("step", Step(t0=20.0, value=value))):
            spec = CampaignSpec(n=a.n, seed=SEEDS[0], cases=("hysteresis",),
                                controllers=("observer",), dispersion="0.1",
                                disturbances=Disturbances(**{signal: profile}),
                                t_final=200.0)
            d = a.store / f"internal_{signal}_{kind}"
            run_campaign(spec, d, workers=a.workers)
            rows = read_rows(d / "runs.csv")
            ok = [r for r in rows if r["status"] == "ok"]
            converged = sum(abs(_f(r, "e_V_final")) <= TARGETS["e_V_200"]
                            and abs(_f(r, "e_h_final")) <= TARGETS["e_h_200"] for r in ok)
            entry = {"n": len(rows), "finished": len(ok), "converged": converged,
                     "worst_abs_e_V_200": max(abs(_f(r, "e_V_final")) for r in ok),
                     "worst_abs_e_h_200": max(abs(_f(r, "e_h_final")) for r in ok)}
            out["internal_model_L10"][f"{signal}/{kind}"] = entry
            print("internal", signal, kind, json.dumps(entry), flush=True)
            out["wall_time_s"] = time.perf_counter() - t0
            atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    print(OUT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
