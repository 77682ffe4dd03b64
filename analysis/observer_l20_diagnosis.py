"""Why the observer-based AATC loses vehicles at L = 20 % without disturbances (issue 26):
its first design (``--design first``, the default until 2026-12-22) or its default's
steady gains (``--design default``: the default without its soft start, which is what the
default was until 2026-12-25; `analysis/observer_soft_start.py` chose the soft start from
this diagnosis).

`analysis/observer_acceptance.py` found the first design finishing 182 and 174 of 200 on
seeds 4 and 5 (`robust`: 200 and 199), every loss a divergence within the first 7 s; the
default finishes 199 and 198 (its three losses within 2.8 s). This script
takes the same vehicles (hysteresis, design model nominal, no disturbance), finds the
ones that design loses within ``--t-final`` (30 s: all its losses are start-up
transients), and flies each again with one change at a time:

* the three observers switched off (ω_V = ω_γ = ω_Q = 0.01 rad/s), the design's stage
  gains kept;
* `robust`'s stage gains (k_h 0.5, k_γ 15, k_θ 3, k_Q 25, k_i,h 0.2, k_i,γ 10) with the
  default observers;
* one stage gain at a time back to `robust`'s value;
* (``--design default``) the linear rms e_h, e_V under SPEC 9's d_γ, d_Q and the disk
  margins with k_γ lowered towards `robust`'s (``analysis/observer_design.py``'s measures);
* a soft start: `robust`'s stage gains for the first ``--soft-start`` seconds (20 s), then
  the default design from that state on (``hfvctl.input_output_response`` on the same
  loop) to ``--soft-horizon`` (120 s): is the loss the start-up transient, or do the
  default gains not hold that vehicle at all?

It also records, for every vehicle, how far its trim is from the design model's (α*,
δe*, Φ*), for the lost vehicles and the others.

    python analysis/observer_l20_diagnosis.py        # ≈ 4 min on one core
    python analysis/observer_l20_diagnosis.py --design default   # the default design's

Writes ``analysis/results/observer_l20_diagnosis.json`` (``--design first``) or
``observer_l20_diagnosis_default.json``. A vehicle that finishes but misses `robust`'s
targets at 200 s is not a loss here (``analysis/observer_acceptance.py`` counts those).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "analysis" / "results"
SEEDS = (4, 5)
#: `robust`'s stage gains, in the observer factory's keyword names.
#: The first search's design (the default until 2026-12-22; ``analysis/observer_design.py``
#: says why it was replaced): the design this diagnosis is of.
FIRST_DESIGN = {"omega_V": 2.0, "omega_gamma": 0.334, "omega_Q": 8.0, "lumped": "gamma",
                "rate_feedforward": 0.0, "k_h": 1.55, "k_gamma": 20.2, "k_theta": 3.18,
                "k_Q": 22.2, "ki_h": 1.0, "ki_gamma": 1.28}
ROBUST_GAINS = {"k_h": 0.5, "k_gamma": 15.0, "k_theta": 3.0, "k_Q": 25.0, "ki_h": 0.2,
                "ki_gamma": 10.0}


def _trim_offsets(params) -> dict:
    from hfvctl.model.trim import NoTrimError, trim_cruise

    design = trim_cruise(7700.0, 85000.0)
    try:
        true = trim_cruise(7700.0, 85000.0, params)
    except NoTrimError:
        return {}
    return {"alpha_deg": math.degrees(true.alpha - design.alpha),
            "delta_e_deg": math.degrees(true.inputs[1] - design.inputs[1]),
            "Phi": float(true.inputs[0] - design.inputs[0])}


def _soft_start(sc, default: dict, robust: dict, switch: float, horizon: float) -> bool:
    """Whether the vehicle of ``sc`` flies to ``horizon`` with ``robust``'s stage gains up
    to ``switch`` and the default design after (|α| < 20°, finite, the solver through)."""
    import warnings

    import numpy as np

    import hfvctl
    from hfvctl.sim.scenarios import run

    first = run(sc.replace(controller_kwargs=robust, t_final=switch))
    if not first.ok:
        return False
    loop = sc.replace(controller_kwargs=default).closed_loop().build()
    if list(loop.state_labels) != list(first.state_labels):
        raise ValueError("the two designs' loops have different states")
    T, U = sc.input_grid()
    t = np.arange(switch, horizon + 1e-9, 0.05)
    inputs = np.vstack([np.interp(t, np.asarray(T, float), u) for u in np.atleast_2d(U)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            resp = hfvctl.input_output_response(loop, t, inputs, first.states[:, -1])
        except RuntimeError:  # the solver gave up: the vehicle diverged
            return False
    alpha = resp.outputs[list(resp.output_labels).index("alpha")]
    return bool(resp.time[-1] >= horizon - 1e-6 and np.all(np.isfinite(alpha))
                and np.max(np.abs(alpha)) < math.radians(20.0))


def main(argv=None) -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.sim.scenarios import run
    from hfvctl.studies.campaign import CampaignSpec

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--t-final", type=float, default=30.0)
    ap.add_argument("--soft-start", type=float, default=20.0)
    ap.add_argument("--soft-horizon", type=float, default=120.0)
    ap.add_argument("--design", choices=("first", "default"), default="first",
                    help="the first search's design, or the observer's default now")
    a = ap.parse_args(argv)
    from hfvctl.blocks.observer import STEADY_DESIGN

    # without a soft start (the factory's default has one): what this diagnosis is of
    design = {**FIRST_DESIGN, "soft_start_s": 0.0} if a.design == "first" else dict(STEADY_DESIGN)
    out_path = RESULTS / ("observer_l20_diagnosis.json" if a.design == "first"
                          else "observer_l20_diagnosis_default.json")
    variants = {"observers_off": {**design, "omega_V": 0.01, "omega_gamma": 0.01,
                                  "omega_Q": 0.01},
                "robust_stage_gains": {**design, **ROBUST_GAINS},
                **{f"robust_{g}": {**design, g: v} for g, v in ROBUST_GAINS.items()}}
    t0 = time.perf_counter()
    out = {"command": "python analysis/observer_l20_diagnosis.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores", "seeds": list(SEEDS),
           "n": a.n, "t_final": a.t_final, "soft_start_s": a.soft_start,
           "soft_horizon_s": a.soft_horizon, "default_design": design, "design": a.design,
           "robust_gains": ROBUST_GAINS, "by_seed": {}}
    for seed in SEEDS:
        spec = CampaignSpec(n=a.n, seed=seed, cases=("hysteresis",), controllers=("observer",),
                            preset="robust", dispersion="0.2", t_final=a.t_final)
        lost, flown = [], []
        for i in range(a.n):
            sc = spec.scenario(i, "hysteresis", "observer").replace(
                controller_kwargs=design)
            r = run(sc)
            if r.status == "no_trim":
                continue
            entry = {"run": i, "offsets": _trim_offsets(sc.params)}
            if r.ok:
                flown.append(entry)
                continue
            L = list(r.output_labels)
            entry.update(status=r.status, at=r.diverged_at,
                         max_abs_delta_e_deg=math.degrees(
                             float(max(abs(r.outputs[L.index("delta_e")])))))
            entry["rescued_by"] = [name for name, kw in variants.items()
                                   if run(sc.replace(controller_kwargs=kw)).ok]
            if _soft_start(sc, design, variants["robust_stage_gains"], a.soft_start,
                           a.soft_horizon):
                entry["rescued_by"].append("soft_start")
            lost.append(entry)
        rescued = {name: sum(name in e["rescued_by"] for e in lost)
                   for name in [*variants, "soft_start"]}

        def offsets(rows, key):
            vals = [abs(e["offsets"][key]) for e in rows if e["offsets"]]
            return {"median": statistics.median(vals), "max": max(vals)} if vals else None

        out["by_seed"][str(seed)] = {
            "lost": len(lost), "flown": len(flown), "rescued_by": rescued,
            "lost_at_s": [e["at"] for e in lost],
            "abs_trim_offsets": {k: {"lost": offsets(lost, k), "flown": offsets(flown, k)}
                                 for k in ("alpha_deg", "delta_e_deg", "Phi")},
            "lost_runs": lost}
        print(seed, json.dumps({k: v for k, v in out["by_seed"][str(seed)].items()
                                if k != "lost_runs"}), flush=True)
    if a.design == "default":  # what covering the tail with robust's k_γ costs (linear)
        sys.path.insert(0, str(ROOT / "analysis"))
        import observer_design as od

        from hfvctl.blocks.controllers import PRESETS
        from hfvctl.loop.closedloop import ClosedLoopSpec

        def linear(kw):
            spec = ClosedLoopSpec(controller="observer", controller_kwargs=kw)
            rms_h, rms_v, _ = od.noise_rms(spec)
            _, m_de, m_phi = od.margins(spec)
            return {"rms_e_h": rms_h, "rms_e_V": rms_v, "disk_margin_delta_e": m_de,
                    "disk_margin_Phi": m_phi}

        out["k_gamma_trade"] = {f"{k:g}": linear({**design, "k_gamma": k}) for k in
                                (design["k_gamma"], 18.0, 16.0, ROBUST_GAINS["k_gamma"])}
        out["robust_linear"] = dict(zip(("rms_e_h", "rms_e_V"), od.noise_rms(
            ClosedLoopSpec(controller="aatc", design=PRESETS["robust"]))[:2]))
    out["wall_time_s"] = time.perf_counter() - t0
    atomic_write_text(out_path, json.dumps(out, indent=1) + "\n")
    print(out_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
