"""Measure the ``robust`` preset against the targets of the robust-preset issue.

The issue ("a robust accurate-tracking preset: both channels to near zero,
small transients, burst-free under model uncertainty") sets these targets:

* nominal (design model = truth), each actuator case, 200 s climb:
  |e_V(200)| ≤ 1e-5 ft/s, |e_h(200)| ≤ 1e-4 ft, max |e_h| after 20 s ≤ 0.5 ft,
  max |e_V| after 20 s ≤ 0.02 ft/s, no chattering or bursts after 20 s
  (SPEC 10 verdict of :func:`hfvctl.sim.metrics.compute_metrics`);
* a 1000 s run (commands stepped at t = 0, i.e. climb then hold) stays
  burst-free, |e_V| and |e_h| do not grow over the last 400 s, and the
  solver does not crawl;
* model uncertainty (design model nominal, truth dispersed with the SPEC 9
  groups, hysteresis case): ≥ 95 % of runs at L = 10 % (≥ 90 % at L = 20 %)
  with |e_V(200)| ≤ 1e-4 ft/s, |e_h(200)| ≤ 1e-3 ft and no bursts, and the
  95th percentile of max |e_h| after 20 s ≤ 2 ft.

How "not growing" and "crawl" are measured (decided here, the issue does not
say): max |e| over [800, 1000] s at most twice max |e| over [600, 800] s,
measured at rtol 1e-10 (at the default rtol 1e-8 the hold-phase errors,
1e-8 ft/s and 1e-7 ft, are the integrator's noise: they shrink 10–50× at
1e-10), or both windows below 1e-7 ft/s / 1e-6 ft; the solver crawls if the
1000 s run needs more than twice the right-hand-side evaluations per
simulated second of the 200 s run of the same case (default solver).

Usage::

    python analysis/robust_preset.py nominal      # targets + 1000 s runs -> robust_nominal.json
    python analysis/robust_preset.py ablation     # each change removed   -> robust_ablation.json
    python analysis/robust_preset.py campaign --level 0.1 --n 200 [--workers 2]
                                                  # -> robust_campaign_L10.json
    python analysis/robust_preset.py disturbed [--n 50 --level 0.1]
                                                  # SPEC 9 disturbances -> robust_disturbed.json

JSON goes to ``analysis/results/``; campaign stores (one record per run,
resumable) to ``--store`` (default a directory under the system's temp dir).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from hfvctl.blocks.controllers import PRESETS, ControllerParams, catc
from hfvctl.sim.integrate import SolverSettings
from hfvctl.sim.metrics import compute_metrics
from hfvctl.sim.scenarios import Scenario, run

RESULTS = Path(__file__).resolve().parent / "results"
CASES = ("ideal", "deadzone", "hysteresis")

#: The issue's targets.
NOMINAL_TARGETS = {"e_V_200": 1e-5, "e_h_200": 1e-4, "max_e_h_after_20": 0.5,
                   "max_e_V_after_20": 0.02}
CAMPAIGN_TARGETS = {"e_V_200": 1e-4, "e_h_200": 1e-3, "p95_max_e_h_after_20": 2.0,
                    "fraction": {0.1: 0.95, 0.2: 0.90}}


def meets_campaign_targets(row: dict) -> bool:
    """A campaign row (a store's or ``runs.csv``'s) that finished, without chattering, within
    :data:`CAMPAIGN_TARGETS`' final errors; a missing value is a miss."""
    def value(key):
        try:
            return abs(float(row.get(key)))
        except (TypeError, ValueError):
            return math.nan

    return (row["status"] == "ok" and value("e_V_final") <= CAMPAIGN_TARGETS["e_V_200"]
            and value("e_h_final") <= CAMPAIGN_TARGETS["e_h_200"]
            and str(row["chattering"]).lower() not in ("true", "1"))


#: Hold-phase criteria (decided here, see the module docstring).
GROWTH_FACTOR = 2.0
NOISE_FLOOR = {"e_V": 1e-7, "e_h": 1e-6}
CRAWL_FACTOR = 2.0
FINE = SolverSettings(rtol=1e-10, atol=1e-12, atol_large=1e-9)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _write(name: str, data: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / name
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=1) + "\n")
    os.replace(tmp, path)
    return path


def linear_summary(design: ControllerParams) -> dict:
    """Poles of the linear part (servo 0.03 s) and disk margins at δe, Φ and ḣ_cmd."""
    from hfvctl.loop.stability import integral_stability, local_stability, loop_margins

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's badly-conditioned-coefficients notice
        ls = local_stability(design)
        out = {"proportional_poles": ls.as_rows(), "proportional_stable": ls.stable}
        for tau in (0.0, 0.03):
            st = integral_stability(design, servo_tau=tau)
            key = f"servo_tau_{tau:g}"
            out[key] = {"stable": st.stable, "poles": st.as_rows(), "margins": {}}
            if not st.stable:
                continue
            for loop in ("delta_e", "Phi", "h"):
                if loop == "h" and design.altitude_form != "rate":
                    continue
                out[key]["margins"][loop] = loop_margins(design, loop, servo_tau=tau).as_dict()
    return out


def measure_run(design: ControllerParams, case: str, t_final: float = 200.0,
                solver: SolverSettings | None = None) -> dict:
    """One nominal run's figures (AATC law of ``design``; CATC if passed ``catc(design)``)."""
    sc = Scenario(case=case, controller="aatc", design=design, t_final=t_final,
                  solver=solver or SolverSettings())
    r = run(sc)
    row = {"case": case, "t_final": t_final, "status": r.status, "message": r.message,
           "rhs_evaluations": r.solver_stats.get("rhs_evaluations"),
           "wall_time_s": r.wall_time, "rtol": sc.solver.rtol}
    if r.t.size < 2:
        return row
    m = compute_metrics(r)
    t, eV, eh = r.t, r["e_V"], r["e_h"]
    jumps = {s: m["bursts"]["signals"][s]["totals"]["jumps"] for s in m["bursts"]["signals"]}
    row.update(e_V_final=abs(float(eV[-1])), e_h_final=abs(float(eh[-1])),
               max_e_V_after_20=m["e_V"]["max_abs_after"],
               max_e_h_after_20=m["e_h"]["max_abs_after"],
               chattering=bool(m["chattering"]["detected"]),
               chattering_reason=m["chattering"]["reason"], jumps=jumps)
    if t_final >= 1000.0 and r.ok:
        win = {}
        for a, b in ((600, 800), (800, 1000)):
            sel = (t >= a) & (t <= b)
            win[f"{a}-{b}"] = {"max_e_V": float(np.max(np.abs(eV[sel]))),
                               "max_e_h": float(np.max(np.abs(eh[sel])))}
        row["windows"] = win
    return row


def _growth(windows: dict) -> dict:
    a, b = windows["600-800"], windows["800-1000"]
    out = {}
    for e in ("e_V", "e_h"):
        x, y = a[f"max_{e}"], b[f"max_{e}"]
        out[e] = {"ratio": y / x if x > 0 else math.inf,
                  "growing": not (y <= GROWTH_FACTOR * x or max(x, y) <= NOISE_FLOOR[e])}
    return out


def nominal_targets(design: ControllerParams, hold_cases=CASES) -> dict:
    """The nominal targets of the issue for ``design``: 3 × 200 s, 1000 s holds."""
    rows, verdict = {}, {}
    for case in CASES:
        r = measure_run(design, case)
        rows[case] = r
        ok = r["status"] == "ok"
        verdict[case] = {
            "e_V_200": ok and r["e_V_final"] <= NOMINAL_TARGETS["e_V_200"],
            "e_h_200": ok and r["e_h_final"] <= NOMINAL_TARGETS["e_h_200"],
            "max_e_h_after_20": ok and r["max_e_h_after_20"] <= NOMINAL_TARGETS["max_e_h_after_20"],
            "max_e_V_after_20": ok and r["max_e_V_after_20"] <= NOMINAL_TARGETS["max_e_V_after_20"],
            "no_chattering": ok and not r["chattering"]}
    holds = {}
    for case in hold_cases:
        coarse = measure_run(design, case, 1000.0)
        fine = measure_run(design, case, 1000.0, FINE)
        h = {"default_solver": coarse, "rtol_1e-10": fine}
        ok = coarse["status"] == "ok" and fine["status"] == "ok"
        if ok:
            rate_hold = coarse["rhs_evaluations"] / 1000.0
            rate_climb = rows[case]["rhs_evaluations"] / 200.0
            h["rhs_per_s_ratio"] = rate_hold / rate_climb
            h["growth"] = _growth(fine["windows"])
        verdict[f"hold_{case}"] = {
            "reached_1000": ok,
            "burst_free": ok and not coarse["chattering"] and not fine["chattering"],
            "not_growing": ok and not any(g["growing"] for g in h["growth"].values()),
            "no_crawl": ok and h["rhs_per_s_ratio"] <= CRAWL_FACTOR}
        holds[case] = h
    failed = sorted(f"{k}:{t}" for k, v in verdict.items() for t, good in v.items() if not good)
    return {"runs": rows, "holds": holds, "verdict": verdict, "failed": failed,
            "all_met": not failed}


def ablation_variants() -> dict[str, ControllerParams]:
    """``robust`` and each of its changes removed in turn (plus two variants added)."""
    R, T = PRESETS["robust"], PRESETS["tuned"]
    return {
        "robust": R,
        "without k_i,V (V integral)": R.replace(V__ki=0.0),
        "without k_i,h (h integral)": R.replace(h__ki=0.0),
        "without k_i,gamma (gamma integral)": R.replace(gamma__ki=0.0),
        "without any k_i": R.replace(V__ki=0.0, h__ki=0.0, gamma__ki=0.0),
        "without the Q-stage iota floor": R.replace(Q__iota_floor=0.0),
        "without the h, gamma, theta iota floors": R.replace(
            h__iota_floor=0.0, gamma__iota_floor=0.0, theta__iota_floor=0.0),
        "tuned's proportional gains (k_i kept)": R.replace(
            V__k=T.V.k, h__k=T.h.k, gamma__k=T.gamma.k, theta__k=T.theta.k, Q__k=T.Q.k),
        "k_V = 1 (tuned's)": R.replace(V__k=1.0),
        "added: trim feed-forward scheduled on the reference": R.replace(
            feedforward_schedule="reference"),
        "added: iota floor 0.1 in the V stage": R.replace(V__iota_floor=0.1),
        "CATC of robust (constant iota = 0.1, c = 0)": catc(R),
        "tuned_floor": PRESETS["tuned_floor"],
    }


def cmd_nominal(args) -> int:
    design = PRESETS["robust"]
    t0 = time.perf_counter()
    res = nominal_targets(design)
    res.update(preset=design.to_dict(), targets=NOMINAL_TARGETS, linear=linear_summary(design),
               criteria={"growth_factor": GROWTH_FACTOR, "noise_floor": NOISE_FLOOR,
                         "crawl_factor": CRAWL_FACTOR},
               wall_time_s=time.perf_counter() - t0)
    # the CATC of robust, for the comparison table
    res["catc"] = {c: measure_run(catc(design), c) for c in CASES}
    res["tuned"] = {c: measure_run(PRESETS["tuned"], c) for c in CASES}
    path = _write("robust_nominal.json", res)
    print(f"{path}: all nominal targets met: {res['all_met']}; failed: {res['failed']}")
    for c, r in res["runs"].items():
        print(f"  {c:10s} |e_V(200)| {r['e_V_final']:.2e}  |e_h(200)| {r['e_h_final']:.2e}  "
              f"max|e_V|>20s {r['max_e_V_after_20']:.2e}  max|e_h|>20s {r['max_e_h_after_20']:.3g}"
              f"  chattering {r['chattering']}")
    for c, h in res["holds"].items():
        f = h["rtol_1e-10"].get("windows", {})
        print(f"  1000 s {c:10s} rhs/s ratio {h.get('rhs_per_s_ratio', math.nan):.2f}  windows "
              f"(rtol 1e-10) {f}")
    return 0


def cmd_ablation(args) -> int:
    out = {}
    t0 = time.perf_counter()
    for name, design in ablation_variants().items():
        res = nominal_targets(design, hold_cases=("hysteresis",))
        try:
            lin = linear_summary(design)
        except Exception as exc:  # noqa: BLE001 - reported, not fatal
            lin = {"error": str(exc)}
        out[name] = {"design": design.to_dict(), "failed": res["failed"],
                     "runs": res["runs"], "hold_hysteresis": res["holds"]["hysteresis"],
                     "linear": lin}
        print(f"{name}: breaks {res['failed'] or 'nothing'}", flush=True)
    path = _write("robust_ablation.json", {"variants": out, "targets": NOMINAL_TARGETS,
                                           "wall_time_s": time.perf_counter() - t0})
    print(path)
    return 0


def _campaign_stats(rows: list[dict], level: float, n: int) -> dict:
    rows = [r for r in rows if int(r["run"]) < n]
    ok = [r for r in rows if r["status"] == "ok"]

    def q(key, p, src=ok):
        v = [abs(float(r[key])) for r in src if r.get(key) not in (None, "")]
        v = [x for x in v if math.isfinite(x)]
        return float(np.percentile(v, p)) if v else None

    n_good = sum(meets_campaign_targets(r) for r in rows)
    chat = sum(str(r["chattering"]).lower() in ("true", "1") for r in ok)
    p95 = q("max_abs_e_h_after_20s", 95)
    need = CAMPAIGN_TARGETS["fraction"].get(round(level, 3))
    statuses = sorted({r["status"] for r in rows})
    return {"n": len(rows), "ok": len(ok),
            "status_counts": {s: sum(r["status"] == s for r in rows) for s in statuses},
            "meets_all": n_good, "fraction_meets_all": n_good / len(rows) if rows else None,
            "accurate_V": sum(r["status"] == "ok" and abs(float(r["e_V_final"])) <= 1e-4
                              for r in rows),
            "accurate_h": sum(r["status"] == "ok" and abs(float(r["e_h_final"])) <= 1e-3
                              for r in rows),
            "chattering": chat,
            "e_V_200_p5_p50_p95": [q("e_V_final", p) for p in (5, 50, 95)],
            "e_h_200_p50_p95": [q("e_h_final", p) for p in (50, 95)],
            "max_e_h_after_20_p50_p95": [q("max_abs_e_h_after_20s", 50), p95],
            "rhs_evaluations_p50_max": [q("rhs_evaluations", 50, rows),
                                        q("rhs_evaluations", 100, rows)],
            "targets_met": (None if need is None or not rows else
                            bool(n_good / len(rows) >= need and p95 is not None and p95 <= 2.0))}


def cmd_campaign(args) -> int:
    from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign

    store_root = Path(args.store or Path(tempfile.gettempdir()) / "hfvctl_robust_campaigns")
    tag = f"L{round(args.level * 100):d}"
    out = {"level": args.level, "seed": args.seed, "case": "hysteresis",
           "design_model": "nominal", "t_final": 200.0, "targets": CAMPAIGN_TARGETS,
           "presets": {}}
    for preset in args.presets.split(","):
        n = args.n if preset == "robust" else min(args.n, args.n_others)
        controllers = ("aatc",) if preset == "tuned_floor" else ("aatc", "catc")
        spec = CampaignSpec(n=n, seed=args.seed, cases=("hysteresis",), controllers=controllers,
                            preset=preset, dispersion=f"{args.level}", t_final=200.0)
        d = store_root / f"{preset}_{tag}_seed{args.seed}"
        t0 = time.perf_counter()
        run_campaign(spec, d, workers=args.workers)
        rows = read_rows(d / "runs.csv")
        out["presets"][preset] = {
            ctrl: {"all_n": _campaign_stats([r for r in rows if r["controller"] == ctrl],
                                            args.level, n),
                   **({"first_100": _campaign_stats([r for r in rows
                                                     if r["controller"] == ctrl], args.level,
                                                    100)} if n > 100 else {})}
            for ctrl in controllers}
        out["presets"][preset]["store"] = str(d)
        out["presets"][preset]["wall_time_s"] = time.perf_counter() - t0
        for ctrl in controllers:
            s = out["presets"][preset][ctrl]["all_n"]
            print(f"{preset:12s} {ctrl}: n={s['n']} meets all {s['meets_all']} "
                  f"({s['fraction_meets_all']:.1%}), chattering {s['chattering']}, "
                  f"p95 max|e_h|>20s {s['max_e_h_after_20_p50_p95'][1]}, "
                  f"status {s['status_counts']}", flush=True)
    path = _write(f"robust_campaign_{tag}.json", out)
    print(path)
    return 0


def spec9_disturbances():
    """SPEC 9's representative bounded disturbances: a 0.5 ft/s² sinusoid on d_V
    (0.05 Hz), band-limited noise of RMS 1e-4 rad/s on d_γ and 1e-3 rad/s² on d_Q
    (0.5 Hz cut-off; seeded per run)."""
    from hfvctl.sim.disturbances import BandLimitedNoise, Disturbances, Sinusoid

    return Disturbances(d_V=Sinusoid(0.5, 0.05), d_gamma=BandLimitedNoise(1e-4, 0.5),
                        d_Q=BandLimitedNoise(1e-3, 0.5))


def cmd_disturbed(args) -> int:
    """Nominal model, SPEC 9 disturbances: the same figures for each preset and its CATC;
    optionally a dispersed campaign with the disturbances too."""
    dist = spec9_disturbances()
    out = {"disturbances": dist.to_dict() if hasattr(dist, "to_dict") else repr(dist),
           "nominal": {}, "campaign": {}}
    for preset in ("robust", "tuned_floor", "tuned"):
        for ctrl in ("aatc", "catc"):
            design = PRESETS[preset] if ctrl == "aatc" else catc(PRESETS[preset])
            rows = {}
            for case in CASES:
                sc = Scenario(case=case, design=design, disturbances=dist, seed=args.seed)
                r = run(sc)
                row = {"status": r.status, "message": r.message}
                if r.t.size >= 2:
                    m = compute_metrics(r)
                    row.update(e_V_final=abs(float(r["e_V"][-1])),
                               e_h_final=abs(float(r["e_h"][-1])),
                               max_e_V_after_20=m["e_V"]["max_abs_after"],
                               max_e_h_after_20=m["e_h"]["max_abs_after"],
                               rms_e_h_150_200=m["e_h"]["rms"].get("150-200"),
                               rms_e_V_150_200=m["e_V"]["rms"].get("150-200"),
                               chattering=bool(m["chattering"]["detected"]),
                               chattering_reason=m["chattering"]["reason"])
                rows[case] = row
                print(f"{preset:12s} {ctrl} {case:10s} " + " ".join(
                    f"{k}={v:.3g}" for k, v in row.items() if isinstance(v, float)),
                      row.get("chattering"), flush=True)
            out["nominal"][f"{preset}/{ctrl}"] = rows
    if args.n > 0:
        from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign

        store_root = Path(args.store or Path(tempfile.gettempdir()) / "hfvctl_robust_campaigns")
        for preset in ("robust", "tuned_floor"):
            spec = CampaignSpec(n=args.n, seed=args.seed, cases=("hysteresis",),
                                controllers=("aatc", "catc") if preset == "robust" else
                                ("aatc",), preset=preset, dispersion=f"{args.level}",
                                disturbances=dist)
            d = store_root / f"{preset}_L{round(args.level * 100)}_dist_seed{args.seed}"
            run_campaign(spec, d, workers=args.workers)
            rows = read_rows(d / "runs.csv")
            out["campaign"][preset] = {c: _campaign_stats([r for r in rows
                                                           if r["controller"] == c],
                                                          args.level, args.n)
                                       for c in spec.controllers}
            out["campaign"][preset]["store"] = str(d)
            for c in spec.controllers:
                st = out["campaign"][preset][c]
                print(f"campaign {preset} {c}: {st['meets_all']}/{st['n']} meet all, "
                      f"chattering {st['chattering']}, e_V p50/p95 "
                      f"{st['e_V_200_p5_p50_p95'][1:]}, e_h p50/p95 {st['e_h_200_p50_p95']}, "
                      f"max|e_h| p95 {st['max_e_h_after_20_p50_p95'][1]}", flush=True)
        out["campaign"]["level"] = args.level
    path = _write("robust_disturbed.json", out)
    print(path)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("nominal").set_defaults(func=cmd_nominal)
    sub.add_parser("ablation").set_defaults(func=cmd_ablation)
    sp = sub.add_parser("campaign")
    sp.add_argument("--level", type=float, default=0.1)
    sp.add_argument("--n", type=int, default=200, help="samples for robust")
    sp.add_argument("--n-others", type=int, default=100,
                    help="samples for the other presets (the first ones: same samples)")
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument("--workers", type=int, default=2)
    sp.add_argument("--presets", default="robust,tuned,tuned_floor")
    sp.add_argument("--store", default=None)
    sp.set_defaults(func=cmd_campaign)
    sp = sub.add_parser("disturbed")
    sp.add_argument("--n", type=int, default=0, help="dispersed + disturbed campaign size")
    sp.add_argument("--level", type=float, default=0.1)
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument("--workers", type=int, default=2)
    sp.add_argument("--store", default=None)
    sp.set_defaults(func=cmd_disturbed)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
