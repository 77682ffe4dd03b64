"""The observer-based AATC's default design (``hfvctl.blocks.observer.DEFAULT_DESIGN``, issue
26, item 1): CMA-ES over the V, h, γ, θ, Q stage gains, the integral gains of the V, h and
γ stages and the γ observer's bandwidth, with the γ channel lumped (ω_V = 2, ω_Q = 8 rad/s).

Objective: the rms altitude error under SPEC 9's d_γ and d_Q on the linearised loop at the
cruise trim (0.03 s servos; their exact spectra, ``hfvctl.studies.limits.noise_shaping``;
d_V is a 0.05 Hz sinusoid the V stage rejects and adds 0.07 ft at most), from
|T(jω) G(jω)|² integrated over 1e-3..300 rad/s (the adaptive estimates leave neutral
modes at rest, so an H₂ norm of the state space is not defined; the frequency integral
is). It agrees with the nonlinear runs' rms after 20 s to a few per cent.

Constraints (penalties, in this order; a candidate failing one is not evaluated further):

* the nominal loop stable with disk margins ≥ 0.6 at δe and at Φ
  (:func:`hfvctl.loop.stability.closed_loop_margins`);
* its linear rms e_V under the same noise no larger than `robust`'s (the velocity pays for
  a faster altitude chain: the first search's design had twice `robust`'s);
* k_Q ≤ 30 rad per rad/s (a stiffer Q stage chatters: δe jumps in a quarter of the SPEC 9
  runs at k_Q = 55);
* `robust`'s campaign targets (|e_V(200)| ≤ 1e-4 ft/s, |e_h(200)| ≤ 1e-3 ft) on the
  ``--runs`` training vehicles (seed 0, L = 20 %, hysteresis, design model nominal, no
  disturbance, 200 s), except where `robust` misses them too: the 40 vehicles whose trim
  is furthest from the design model's first, the rest only if none of those is missed
  (0.1 ft of cost per vehicle missed, so that the search sees how far it is).

The first search (this script before, 2026-12-21) had 24 training flights as a penalty and
held k_i,h = 1: its least cost, never flown, lost 18 and 26 of 200 vehicles at L = 20 % on
the held-out seeds (``analysis/observer_l20_diagnosis.py``: the stage gains, not the
observers); 24 flights could not tell a design that loses 10 % from one that loses none.
Designs with small integral gains (k_i,h ≈ 0.3, k_i,γ ≈ 0.1, found by hand) fly every
training vehicle for 10 s with rms e_h ≈ 0.5 ft, but converge too slowly to meet the
targets at 200 s on most of them (40 of 200); a run of this search with 10 s flights and
the nominal climb's final error as constraints found only rms 0.93 ft: the flights must be
the targets' own. Where the later runs started and what they found: ``START``.

    python analysis/observer_design.py --budget 320 --workers 2   # ≈ 90 min
    python analysis/observer_design.py --post-check-only          # of a search stopped early

The chosen design is the least rms among the candidates meeting every constraint, rounded
to three significant digits and checked again rounded (``post_check``).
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
sys.path.insert(0, str(ROOT / "analysis"))
import robust_preset as rp  # noqa: E402  (`robust`'s campaign targets, one definition)

#: What is searched (log scale) and from where. A second run of this search, without k_V
#: and k_i,V (2026-12-22, stopped at 80 candidates), found every design below 0.77 ft
#: held back by the velocity constraint; a third, with them, from that run's least rms
#: with k_i,V raised from `robust`'s 15 to 20, spent half its 200 candidates above the k_Q
#: cap and found one feasible design (0.651 ft), the start here; its designs with
#: k_i,γ < 1.2 missed the targets on all 40 first vehicles (too slow a γ integral).
NAMES = ("k_V", "k_h", "k_gamma", "k_theta", "k_Q", "ki_V", "ki_h", "ki_gamma", "omega_gamma")
START = (1.73, 0.459, 19.3, 2.1, 28.9, 19.2, 0.19, 2.14, 0.291)
#: Hard bounds of the search where a constraint is a bound (the k_Q cap) or a run found
#: the targets missed (k_i,γ).
MAX_K_Q = 30.0
BOUNDS = {"k_Q": (None, MAX_K_Q), "ki_gamma": (1.2, None)}
#: Held: ω_V, ω_Q [rad/s], the γ channel lumped, no rate feed-forward.
FIXED = {"omega_V": 2.0, "omega_Q": 8.0, "lumped": "gamma", "rate_feedforward": 0.0}
NOMINAL_MARGIN = 0.6
#: `robust`'s campaign targets at 200 s (analysis/robust_preset.py): what each training
#: flight must meet, unless `robust` misses it on that vehicle too.
TARGETS = {"e_V": rp.CAMPAIGN_TARGETS["e_V_200"], "e_h": rp.CAMPAIGN_TARGETS["e_h_200"]}
RUN_HORIZON = 200.0
FIRST_FLIGHTS = 40
#: Penalty per training vehicle missed beyond `robust`'s misses [ft of rms e_h].
MISS_PENALTY = 0.1
OMEGA = np.logspace(-3, 2.5, 2000)


def noise_rms(spec) -> tuple[float, float, float]:
    """Linear rms e_h [ft] and e_V [ft/s] under SPEC 9's d_γ, d_Q, and the largest real part
    of the loop's poles, for a :class:`hfvctl.loop.closedloop.ClosedLoopSpec`."""
    import control as ct

    from hfvctl.loop.closedloop import _SIGNALS
    from hfvctl.loop.stability import servo_lag
    from hfvctl.studies.limits import noise_shaping

    lag = dataclasses.replace(spec, actuator_blocks={s: servo_lag(s, 0.03) for s in _SIGNALS})
    loop = lag.build("linearised")
    u0 = np.zeros(loop.ninputs)
    u0[:2] = lag.trim.V, lag.trim.h
    L = ct.linearize(loop, lag.initial_state(loop), u0)
    rms = []
    for out in ("e_h", "e_V"):
        o = loop.output_labels.index(out)
        total = 0.0
        for d, (level, cutoff) in (("d_gamma", (1e-4, 0.5)), ("d_Q", (1e-3, 0.5))):
            i = loop.input_labels.index(d)
            T = ct.ss(L.A, L.B[:, [i]], L.C[[o], :], L.D[[o]][:, [i]])
            TG = T * noise_shaping(level, cutoff)
            total += np.trapezoid(np.abs(TG(1j * OMEGA)).ravel() ** 2, OMEGA) / math.pi
        rms.append(math.sqrt(total))
    return rms[0], rms[1], float(np.max(np.linalg.eigvals(L.A).real))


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


def rounded(kw: dict) -> dict:
    return {k: float(f"{v:.3g}") if isinstance(v, float) else v for k, v in kw.items()}


def _campaign(controller: str, t_final: float, n: int):
    from hfvctl.studies.campaign import CampaignSpec

    return CampaignSpec(n=n, seed=0, cases=("hysteresis",), controllers=(controller,),
                        dispersion="0.2", t_final=t_final)


def flight_order(n: int) -> list[int]:
    """The training vehicles, the furthest trim from the design model's first (|Δα*|)."""
    from hfvctl.model.trim import NoTrimError, trim_cruise

    camp, design = _campaign("observer", RUN_HORIZON, n), trim_cruise(7700.0, 85000.0)

    def offset(i):
        try:
            true = trim_cruise(7700.0, 85000.0, camp.sample(i, "hysteresis").params)
            return abs(true.alpha - design.alpha)
        except NoTrimError:
            return math.inf
    return sorted(range(n), key=offset, reverse=True)


def meets_targets(r) -> bool:
    """A run finished with `robust`'s targets at its end."""
    return bool(r.ok and abs(r["e_V"][-1]) <= TARGETS["e_V"]
                and abs(r["e_h"][-1]) <= TARGETS["e_h"])


def missed(controller: str, kw: dict | None, order: list[int], stop_after: int | None = None,
           robust_missed=()) -> list[int]:
    """The training vehicles on which a design misses the targets, in ``order``; with
    ``stop_after``, only the first that many unless none of them is missed beyond
    ``robust_missed``."""
    from hfvctl.sim.scenarios import run

    camp = _campaign(controller, RUN_HORIZON, len(order))
    out = []
    for k, i in enumerate(order):
        if stop_after is not None and k == stop_after and set(out) - set(robust_missed):
            break
        sc = camp.scenario(i, "hysteresis", controller)
        sc = sc.replace(controller_kwargs=kw) if kw is not None else sc.replace(preset="robust")
        if not meets_targets(run(sc)):
            out.append(i)
    return out


def evaluate(task) -> dict:
    kw, ref, order = task
    warnings.simplefilter("ignore")
    from hfvctl.loop.closedloop import ClosedLoopSpec

    row = {"kwargs": kw}
    # the search is of steady gains: the soft start came after it (observer_soft_start.py)
    kw = {**kw, "soft_start_s": 0.0}
    try:
        nominal = ClosedLoopSpec(controller="observer", controller_kwargs=kw)
        row["rms_e_h"], row["rms_e_V"], row["max_re"] = noise_rms(nominal)
        _, row["margin_delta_e"], row["margin_Phi"] = margins(nominal)
        penalty = (1e3 * max(0.0, row["max_re"] - 1e-9)
                   + 20.0 * max(0.0, NOMINAL_MARGIN - row["margin_delta_e"])
                   + 20.0 * max(0.0, NOMINAL_MARGIN - row["margin_Phi"])
                   + 100.0 * max(0.0, row["rms_e_V"] / ref["rms_e_V"] - 1.0)
                   + 0.1 * max(0.0, kw["k_Q"] - MAX_K_Q))
        if penalty == 0.0 and order:
            row["missed"] = missed("observer", kw, order, stop_after=FIRST_FLIGHTS,
                                   robust_missed=ref["missed"])
            extra = set(row["missed"]) - set(ref["missed"])
            row["flown"] = FIRST_FLIGHTS if extra else len(order)
            penalty += MISS_PENALTY * len(extra)
        row["feasible"] = penalty == 0.0 and bool(order)
        row["cost"] = row["rms_e_h"] + penalty
    except Exception as exc:  # a candidate the linearisation cannot take: the worst cost
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["cost"] = 1e3
    return row


def post_check(out: dict, order: list[int], pool) -> None:
    """The least-rms feasible candidates, rounded, checked again (two at a time): the least
    rms that passes every constraint rounded is the chosen design."""
    feasible = sorted((r for r in out["candidates"] if r.get("feasible")),
                      key=lambda r: r["rms_e_h"])
    out["post_check"] = []
    for k in range(0, min(len(feasible), 6), 2):
        tasks = [(rounded(r["kwargs"]), out["robust"], order) for r in feasible[k:k + 2]]
        rows = list(pool.map(evaluate, tasks))
        out["post_check"] += rows
        for row in rows:
            print("post-check", json.dumps(row), flush=True)
        passed = [row for row in rows if row.get("feasible")]
        if passed:
            out["chosen"] = min(passed, key=lambda row: row["rms_e_h"])
            return


def main(argv=None) -> int:
    import cma

    from hfvctl._io import atomic_write_text
    from hfvctl.loop.closedloop import ClosedLoopSpec

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=int, default=320)
    ap.add_argument("--runs", type=int, default=200,
                    help="training vehicles (seed 0, L = 20 %%, hysteresis, design model "
                         "nominal) a candidate must fly for RUN_HORIZON s")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2, help="CMA-ES's seed")
    ap.add_argument("--sigma", type=float, default=0.15,
                    help="CMA-ES's initial step (log of the gains)")
    ap.add_argument("--post-check-only", action="store_true",
                    help="only the post-check, of the candidates the JSON holds (a search "
                         "stopped early writes them after every generation)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    warnings.simplefilter("ignore")
    if a.post_check_only:
        out = json.loads(OUT.read_text())
        order = flight_order(out["constraints"]["runs"])
        with ProcessPoolExecutor(a.workers) as pool:
            post_check(out, order, pool)
        out["post_check_wall_time_s"] = time.perf_counter() - t0
        out["post_check_of"] = f"the {len(out['candidates'])} candidates the search wrote"
        atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
        print(json.dumps(out.get("chosen"), indent=1))
        return 0
    order = flight_order(a.runs)
    rms_h, rms_V, mx = noise_rms(ClosedLoopSpec(controller="aatc", preset="robust"))
    _, de, ph = margins(ClosedLoopSpec(controller="aatc", preset="robust"))
    ref = {"rms_e_h": rms_h, "rms_e_V": rms_V, "max_re": mx, "margin_delta_e": de,
           "margin_Phi": ph, "missed": missed("aatc", None, order)}
    print("robust", json.dumps(ref), flush=True)
    rows = []
    # the bounds in the search's coordinates, log(gain / START)
    lower, upper = ([None if b is None else math.log(b / s)
                     for b, s in zip((BOUNDS.get(n, (None, None))[side] for n in NAMES), START)]
                    for side in (0, 1))
    es = cma.CMAEvolutionStrategy([0.0] * len(NAMES), a.sigma,
                                  {"maxfevals": a.budget, "popsize": 8, "seed": a.seed,
                                   "bounds": [lower, upper], "verbose": -9})
    out = {"command": "python analysis/observer_design.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "searched": NAMES, "start": START, "bounds": BOUNDS, "fixed": FIXED,
           "constraints": {"nominal_disk_margin": NOMINAL_MARGIN, "max_k_Q": MAX_K_Q,
                           "rms_e_V": "robust's", "targets": TARGETS, "runs": a.runs,
                           "run_seed": 0, "run_level": 0.2, "run_horizon_s": RUN_HORIZON,
                           "first_flights": FIRST_FLIGHTS, "miss_penalty": MISS_PENALTY},
           "robust": ref}
    with ProcessPoolExecutor(a.workers) as pool:
        while not es.stop():
            zs = es.ask()
            got = list(pool.map(evaluate, [(kwargs_of(z), ref, order) for z in zs]))
            es.tell(zs, [g["cost"] for g in got])
            rows += got
            feasible = [r for r in rows if r.get("feasible")]
            best = min(feasible, key=lambda r: r["rms_e_h"]) if feasible else None
            print(f"{len(rows)}/{a.budget}: least feasible rms e_h "
                  f"{best['rms_e_h'] if best else math.nan:.4f}", flush=True)
            out["candidates"] = rows
            out["wall_time_s"] = time.perf_counter() - t0
            atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
        post_check(out, order, pool)
    out["wall_time_s"] = time.perf_counter() - t0
    atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    print(json.dumps(out.get("chosen"), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
