"""The observer-based AATC's default design (``hfvctl.blocks.observer.DEFAULT_DESIGN``, issue
26, item 1): CMA-ES over the h, γ, θ, Q stage gains and the γ observer's bandwidth, on the
linearised loop at the cruise trim (0.03 s servos), with the γ channel lumped.

Objective: the rms altitude error under SPEC 9's d_γ and d_Q (their exact spectra,
``hfvctl.studies.limits.noise_shaping``; d_V is a 0.05 Hz sinusoid the V stage rejects and
adds 0.07 ft at most), from |T(jω) G(jω)|² integrated over 1e-3..300 rad/s (the
adaptive estimates leave neutral modes at rest, so an H₂ norm of the state space is not
defined; the frequency integral is).

Constraints (penalties, in this order; a candidate failing one is not evaluated further):
the nominal loop stable with disk margins ≥ 0.6 at δe and at Φ
(:func:`hfvctl.loop.stability.closed_loop_margins`); and stable with disk margins ≥ 0.5 on
``--models`` dispersed vehicles of the training seed 0 at L = 20 % (each linearised with
the controller designed on it, so that it is at rest at its trim: this is the stability
the dispersion costs); and finishing 20 s nonlinear runs on ``--runs`` vehicles of the
same seed with the hysteresis actuators and the design model nominal (the start on a
vehicle the design model misses, which the linearisations cannot see: gains that pass
both linear checks diverged there within 1 s).

    python analysis/observer_design.py --budget 400 --workers 2   # ≈ 22 min
    python analysis/observer_design.py --post-check-only          # ≈ 1 min

What it found (``observer_design.json``, 408 candidates): the least cost, 0.407 (linear
rms e_h 0.398 ft against `robust`'s 0.635), belongs to a candidate whose nominal δe margin
(0.5995) misses 0.6 by 5e-4, so that the search never flew it; the post-check does: all
24 at L = 10 %, 22 of 24 at L = 20 %. Rounded, it is the default design
(``DEFAULT_DESIGN``). Every candidate that flew all 24 at L = 20 % has rms e_h ≥ 0.75 ft,
worse than `robust`: with this law, rejecting the noise (a faster altitude chain) and
surviving the largest model errors (a gentle reaction to the start on a vehicle whose
trim is not the design model's: α* 0.1–0.9° and δe* 0.6–2.4° off on the two lost) pull
the gains apart (``analysis/observer_l20_diagnosis.py``: the stage gains, k_γ above all,
not the observers). The candidate with
the least rms among those that lose at most one flight (0.385 ft, disk margins 0.82 at
δe and 0.84 at Φ, k_Q = 54.6) was measured too (``analysis/observer_acceptance.py`` with
it as the default): δe jumps in 48 and 42 of the 200 SPEC 9 runs of seeds 4 and 5, and
about as many losses at L = 20 % (182 and 178 of 200 finished; the default 182 and
174); the default's k_Q = 22.2 has none. The
observer on `robust`'s own gains loses vehicle 16 too.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "results" / "observer_design.json"
#: What is searched, from `robust`'s gains (log scale) and ω_γ = 1.13 rad/s.
NAMES = ("k_h", "k_gamma", "k_theta", "k_Q", "ki_gamma", "omega_gamma")
START = (0.5, 15.0, 3.0, 25.0, 10.0, 1.13)
#: Held: ω_V, ω_Q [rad/s], k_i,h (1.0: `robust`'s final-error target at 200 s on the
#: nominal climb, which k_i,h = 0.2 misses with the faster h stage), no rate feed-forward.
FIXED = {"omega_V": 2.0, "omega_Q": 8.0, "ki_h": 1.0, "lumped": "gamma",
         "rate_feedforward": 0.0}
ROBUST_GAINS = {"k_h": 0.5, "k_gamma": 15.0, "k_theta": 3.0, "k_Q": 25.0, "ki_h": 0.2,
                "ki_gamma": 10.0}
NOMINAL_MARGIN, MODEL_MARGIN = 0.6, 0.5
#: Horizon of the nonlinear runs on the training vehicles [s]: the divergences of
#: mismatched starts come within the first 5 s.
RUN_HORIZON = 20.0
OMEGA = np.logspace(-3, 2.5, 2000)


def altitude_rms(spec) -> tuple[float, float]:
    """Linear rms e_h [ft] under SPEC 9's d_γ, d_Q, and the largest real part of the loop's
    poles, for a :class:`hfvctl.loop.closedloop.ClosedLoopSpec`."""
    import control as ct

    from hfvctl.loop.closedloop import _SIGNALS
    from hfvctl.loop.stability import servo_lag
    from hfvctl.studies.limits import noise_shaping

    lag = dataclasses.replace(spec, actuator_blocks={s: servo_lag(s, 0.03) for s in _SIGNALS})
    loop = lag.build("linearised")
    u0 = np.zeros(loop.ninputs)
    u0[:2] = lag.trim.V, lag.trim.h
    L = ct.linearize(loop, lag.initial_state(loop), u0)
    o = loop.output_labels.index("e_h")
    total = 0.0
    for d, (rms, cutoff) in (("d_gamma", (1e-4, 0.5)), ("d_Q", (1e-3, 0.5))):
        i = loop.input_labels.index(d)
        T = ct.ss(L.A, L.B[:, [i]], L.C[[o], :], L.D[[o]][:, [i]])
        TG = T * noise_shaping(rms, cutoff)
        total += np.trapezoid(np.abs(TG(1j * OMEGA)).ravel() ** 2, OMEGA) / math.pi
    return math.sqrt(total), float(np.max(np.linalg.eigvals(L.A).real))


def margins(spec) -> tuple[float, float, float]:
    """(largest real part of the poles, disk margin at δe, at Φ) of the linearised loop."""
    from hfvctl.loop.stability import _command_margins, closed_loop_linearisation

    T = closed_loop_linearisation(spec)
    mx = float(np.max(np.linalg.eigvals(T.A).real))
    if mx > 1e-9:
        return mx, 0.0, 0.0
    m = _command_margins(T)
    return mx, m["delta_e"].disk_margin, m["Phi"].disk_margin


def kwargs_of(z) -> dict:
    return {**FIXED, **{n: float(round(s * math.exp(v), 4)) for n, s, v in zip(NAMES, START, z)}}


def evaluate(task) -> dict:
    kw, n_models, n_runs = task
    warnings.simplefilter("ignore")
    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.studies.campaign import CampaignSpec

    row = {"kwargs": kw}
    try:
        nominal = ClosedLoopSpec(controller="observer", controller_kwargs=kw)
        row["rms_e_h"], row["max_re"] = altitude_rms(nominal)
        _, row["margin_delta_e"], row["margin_Phi"] = margins(nominal)
        penalty = (10.0 * max(0.0, row["max_re"] - 1e-9) * 100
                   + 20.0 * max(0.0, NOMINAL_MARGIN - row["margin_delta_e"])
                   + 20.0 * max(0.0, NOMINAL_MARGIN - row["margin_Phi"]))
        if penalty == 0.0 and n_models:
            camp = CampaignSpec(n=n_models, seed=0, cases=("ideal",), controllers=("observer",),
                                dispersion="0.2", t_final=200.0)
            worst = math.inf
            for i in range(n_models):
                sc = camp.scenario(i, "ideal", "observer").replace(controller_kwargs=kw)
                cl = dataclasses.replace(sc.closed_loop(), design_params=None,
                                         actuator_overrides=None)
                mx, de, ph = margins(cl)
                worst = min(worst, de, ph)
            row["worst_model_margin"] = worst
            penalty += 20.0 * max(0.0, MODEL_MARGIN - worst)
        if penalty == 0.0 and n_runs:
            # the start on a vehicle the design model misses (its trim δe up to 1 rad
            # away): the linearisations above, each at its own trim, cannot see it
            from hfvctl.sim.scenarios import run

            camp = CampaignSpec(n=n_runs, seed=0, cases=("hysteresis",),
                                controllers=("observer",), dispersion="0.2",
                                t_final=RUN_HORIZON)
            failed = [i for i in range(n_runs)
                      if not run(camp.scenario(i, "hysteresis", "observer").replace(
                          controller_kwargs=kw)).ok]
            row["runs_failed"] = failed
            penalty += 1.0 * len(failed)
        row["cost"] = row["rms_e_h"] + penalty
    except Exception as exc:  # a candidate the linearisation cannot take: the worst cost
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["cost"] = 1e3
    return row


def training_flights(kw: dict, level: float, n: int = 24) -> list[int]:
    """The training vehicles (seed 0) at ``level`` a design fails to fly for RUN_HORIZON s."""
    warnings.simplefilter("ignore")
    from hfvctl.sim.scenarios import run
    from hfvctl.studies.campaign import CampaignSpec

    camp = CampaignSpec(n=n, seed=0, cases=("hysteresis",), controllers=("observer",),
                        dispersion=f"{level}", t_final=RUN_HORIZON)
    return [i for i in range(n)
            if not run(camp.scenario(i, "hysteresis", "observer").replace(
                controller_kwargs=kw)).ok]


def post_check(out: dict) -> None:
    """The default design (DEFAULT_DESIGN) and the best fully feasible candidate: their
    flights on the training vehicles at L = 10 % and 20 %, their linear figures."""
    from hfvctl.blocks.observer import DEFAULT_DESIGN

    flown = [r for r in out["candidates"] if "runs_failed" in r]   # linear constraints met
    feasible = [r for r in flown if not r["runs_failed"]]
    losing_one = min((r for r in flown if len(r["runs_failed"]) <= 1),
                     key=lambda r: r["rms_e_h"], default=None)
    checks = {"default": dict(DEFAULT_DESIGN)}
    if feasible:
        checks["best_flying_all_at_L20"] = min(feasible, key=lambda r: r["cost"])["kwargs"]
    if losing_one:
        checks["least_rms_losing_at_most_one"] = losing_one["kwargs"]
    out["post_check"] = {}
    for name, kw in checks.items():
        row = evaluate((kw, 0, 0))
        row["training_failures"] = {f"L{round(100 * lv)}": training_flights(kw, lv)
                                    for lv in (0.1, 0.2)}
        out["post_check"][name] = row
        print(name, json.dumps(row), flush=True)


def main(argv=None) -> int:
    import cma

    from hfvctl._io import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=int, default=160)
    ap.add_argument("--models", type=int, default=12)
    ap.add_argument("--runs", type=int, default=24,
                    help="training vehicles (seed 0, L = 20 %%, hysteresis, design model "
                         "nominal) a candidate must fly for RUN_HORIZON s")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1, help="CMA-ES's seed")
    ap.add_argument("--post-check-only", action="store_true",
                    help="only the post-check of the default design, added to the JSON")
    a = ap.parse_args(argv)
    if a.post_check_only:
        out = json.loads(OUT.read_text())
        post_check(out)
        atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
        return 0
    t0 = time.perf_counter()
    rows = []
    es = cma.CMAEvolutionStrategy([0.0] * len(NAMES), 0.4,
                                  {"maxfevals": a.budget, "popsize": 8, "seed": a.seed,
                                   "verbose": -9})
    with ProcessPoolExecutor(a.workers) as pool:
        refs = list(pool.map(evaluate, [({**FIXED, **ROBUST_GAINS, "omega_gamma": 1.13},
                                         a.models, a.runs)]))
        while not es.stop():
            zs = es.ask()
            got = list(pool.map(evaluate, [(kwargs_of(z), a.models, a.runs) for z in zs]))
            es.tell(zs, [g["cost"] for g in got])
            rows += got
            best = min(rows, key=lambda r: r["cost"])
            print(f"{len(rows)}/{a.budget}: best cost {best['cost']:.4f}", flush=True)
    best = min(rows, key=lambda r: r["cost"])
    from hfvctl.loop.closedloop import ClosedLoopSpec

    robust = ClosedLoopSpec(controller="aatc", preset="robust")
    rms, mx = altitude_rms(robust)
    _, de, ph = margins(robust)
    out = {"command": "python analysis/observer_design.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "searched": NAMES, "start": START, "fixed": FIXED,
           "constraints": {"nominal_disk_margin": NOMINAL_MARGIN,
                           "model_disk_margin": MODEL_MARGIN, "models": a.models,
                           "model_seed": 0, "model_level": 0.2, "runs": a.runs,
                           "run_horizon_s": RUN_HORIZON},
           "robust": {"rms_e_h": rms, "max_re": mx, "margin_delta_e": de, "margin_Phi": ph},
           "observer_on_robust_gains": refs[0], "best": best, "candidates": rows,
           "wall_time_s": time.perf_counter() - t0}
    post_check(out)
    atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    print(json.dumps(best, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
