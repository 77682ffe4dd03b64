"""Tables the results pages show, built from ``analysis/results/*.json`` at build time
(MyST substitutions: a substitution alone on its line is parsed as Markdown)."""

from __future__ import annotations

CASES = ("ideal", "deadzone", "hysteresis")
LAW_NAMES = {"robust": "`robust` AATC", "tuned": "`tuned` AATC",
             "catc_robust": "CATC of `robust`", "lqr": "LQR", "observer": "observer AATC"}


def _cell(run: dict, key: str, fmt: str) -> str:
    if not run.get("finite", True):
        return "diverged"
    return fmt % run[key]  # noqa: UP031 - the format is data


def sil_rates(results: dict) -> dict[str, str]:
    """``{name: markdown table}`` of ``sil_rates.json``."""
    data = results.get("sil_rates")
    if not data:
        return {}
    rates = [f"{r:g}" for r in data["rates_hz"]]
    head = "| law | case | continuous | " + " | ".join(f"{r} Hz" for r in rates) + \
        " | 100 Hz, 1 sample late |"
    rule = "|---|---|---|" + "---|" * len(rates) + "---|"
    tables = {}
    for key, fmt in (("e_V_200", "%.2g"), ("max_e_h_after_20", "%.3g")):
        rows = [head, rule]
        for name, entry in data["laws"].items():
            for case in CASES:
                cont = entry["continuous"][case][key]
                cells = [_cell(entry["sil"][case][r], key, fmt) for r in rates]
                late = _cell(entry["delay_100hz"][case], key, fmt)
                rows.append(f"| {LAW_NAMES.get(name, name)} | {case} | {fmt % cont} | "  # noqa: UP031
                            + " | ".join(cells) + f" | {late} |")
        tables[key] = "\n".join(rows)
    rows = ["| law | case | " + " | ".join(f"{r} Hz" for r in rates) + " |",
            "|---|---|" + "---|" * len(rates)]
    for name, entry in data["laws"].items():
        for case in CASES:
            cells = []
            for r in rates:
                run = entry["sil"][case][r]
                cells.append("diverged" if not run["finite"] else
                             f"{run['Phi_cmd.jumps']} / {run['delta_e_cmd.jumps']}")
            rows.append(f"| {LAW_NAMES.get(name, name)} | {case} | " + " | ".join(cells) + " |")
    tables["jumps"] = "\n".join(rows)
    rows = ["| law | lowest grid rate kept | bisected below it | e_V(200) slope against the "
            "sample time (ideal, dead-zone, hysteresis) |", "|---|---|---|---|"]
    for name, entry in data["laws"].items():
        low = entry["lowest_rate_kept_hz"]
        slopes = ", ".join(f"{entry['e_V_slope_vs_sample_time'][c]:.2g}" for c in CASES)
        b = entry.get("bisection")
        bis = (f"kept at {b['lowest_rate_kept_hz']:.3g} Hz, "
               f"lost at {b['first_rate_lost_hz']:.3g} Hz" if b
               else "the grid's lowest rate: not bracketed" if low is not None else "")
        rows.append(f"| {LAW_NAMES.get(name, name)} | "
                    f"{'none of the rates' if low is None else f'{low:g} Hz'} | {bis} | "
                    f"{slopes} |")
    tables["verdict"] = "\n".join(rows)
    rows = ["| law | loop | continuous | " + " | ".join(f"{r} Hz" for r in rates) + " |",
            "|---|---|---|" + "---|" * len(rates)]
    for name, entry in data["laws"].items():
        margins = entry.get("disk_margins")
        if not margins:
            continue
        for loop in ("delta_e", "Phi"):
            cells = [f"{margins[r][loop]:.2f}" for r in rates]
            rows.append(f"| {LAW_NAMES.get(name, name)} | {loop} | "
                        f"{margins['continuous'][loop]:.2f} | " + " | ".join(cells) + " |")
    tables["disk_margins"] = "\n".join(rows)
    return tables


def tuned_floor(results: dict) -> str:
    """`tuned`'s error floor (``sil_rates.json``: laws.tuned.error_floor)."""
    floor = (results.get("sil_rates") or {}).get("laws", {}).get("tuned", {}).get("error_floor")
    if not floor:
        return ""
    rates = [f"{r:g}" for r in floor["rates_hz"]]
    rows = ["| case | | " + " | ".join(f"{r} Hz" for r in rates) + " | slope |",
            "|---|---|" + "---|" * len(rates) + "---|"]
    for case in CASES:
        runs, fit = floor["runs"][case], floor["slope_vs_sample_time"][case]
        onset = ["diverged" if not runs[r]["finite"] else
                 "none" if runs[r]["onset_s"] is None else f"{runs[r]['onset_s']:.3g} s"
                 for r in rates]
        rms = ["" if not runs[r]["finite"] else f"{runs[r]['rms_e_V']:.2g}" for r in rates]
        rows.append(f"| {case} | chatter from | " + " | ".join(onset) + " | |")
        slope = (f"{fit['e_V']:.2f} ({', '.join(f'{r:g}' for r in fit['rates_hz'])} Hz)"
                 if fit else "too few rates chatter")
        rows.append("| | rms e_V [ft/s] | " + " | ".join(rms) + f" | {slope} |")
    return "\n".join(rows)


def sil_campaign(results: dict, key: str = "sil_campaign") -> str:
    """The table of ``sil_campaign.json`` (or ``key``.json): each loop over the 200
    samples."""
    data = results.get(key)
    if not data:
        return ""
    rows = ["| loop | finite runs | chattering | \\|e_V(200)\\| p50 / p95 [ft/s] | "
            "max \\|e_h\\| after 20 s p50 / p95 [ft] | verdict as continuous | "
            "differs (marginal / not) |", "|---|---|---|---|---|---|---|"]
    c = data["continuous"]
    rows.append(f"| continuous | {c['finite']} / {c['n']} | {c['chattering']} | "
                f"{c['e_V_200_p50_p95'][0]:.2g} / {c['e_V_200_p50_p95'][1]:.2g} | "
                f"{c['max_e_h_after_20_p50_p95'][0]:.3g} / "
                f"{c['max_e_h_after_20_p50_p95'][1]:.3g} | | |")
    for rate, s in data["sil"].items():
        ev, eh = s["e_V_200_p50_p95"], s["max_e_h_after_20_p50_p95"]
        rows.append(f"| SIL {rate} Hz | {s['finite']} / {s['n']} | {s['chattering']} | "
                    f"{ev[0]:.2g} / {ev[1]:.2g} | {eh[0]:.3g} / {eh[1]:.3g} | "
                    f"{s['verdicts_agree']} | {len(s['differ_marginal'])} / "
                    f"{len(s['differ_not_marginal'])} |")
    return "\n".join(rows)


def limit_sensitivity(results: dict) -> str:
    """The bounds against the sensors (``disturbance_limit.json``)."""
    data = (results.get("disturbance_limit") or {}).get("sensitivity")
    if not data:
        return ""
    rows = ["| sensors | σ_V [ft/s] | σ_h [ft] | σ_γ [rad] | σ_θ [rad] | σ_Q [rad/s] | "
            "information bound, rms e_h [ft] | LQG optimum, rms e_h [ft] | rms e_V [ft/s] | "
            "p95 max \\|e_h\\| [ft] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in data["sensors"].items():
        s = r["sensors"]
        rows.append(f"| {name} | {s['V']:.3g} | {s['h']:.3g} | {s['gamma']:.1e} | "
                    f"{s['theta']:.1e} | {s['Q']:.1e} | {r['estimation_e_h_rms']:.3f} | "
                    f"{r['lqg_optimum_e_h_rms']:.3f} | {r['lqg_optimum_e_V_rms']:.1e} | "
                    + (f"{r['lqg_optimum_p95_max_e_h_seed_0']:.2f} |"
                       if "lqg_optimum_p95_max_e_h_seed_0" in r else " |"))
    return "\n".join(rows)


def limit_pareto(results: dict) -> str:
    """e_h against e_V as the velocity weight changes (``disturbance_limit.json``)."""
    data = (results.get("disturbance_limit") or {}).get("sensitivity")
    if not data:
        return ""
    rows = ["| velocity weight [ft²/(ft/s)²] | rms e_h [ft] | rms e_V [ft/s] |",
            "|---|---|---|"]
    for w, r in data["velocity_weight"].items():
        rows.append(f"| {w} | {r['e_h_rms']:.3f} | {r['e_V_rms']:.2g} |")
    return "\n".join(rows)


def limit_grid(results: dict) -> str:
    """The LQG/LTR designs of the grid with their margins and activity."""
    data = (results.get("disturbance_limit") or {}).get("achievable")
    if not data:
        return ""
    rows = ["| ρ | recovery | rms e_h [ft] | rms e_V [ft/s] | rms δe_cmd [deg] | rms Φ_cmd | "
            "disk margin δe / Φ / both | admissible |", "|---|---|---|---|---|---|---|---|"]
    import math

    for g in data["grid"]:
        r, m = g["rms"], g["margins"]
        rows.append(f"| {g['rho']:g} | {g['ltr']:g} | {r['e_h']:.3f} | {r['e_V']:.2g} | "
                    f"{math.degrees(r['delta_e_cmd']):.2f} | {r['Phi_cmd']:.3f} | "
                    f"{m['delta_e']:.2f} / {m['Phi']:.2f} / {m['simultaneous']:.2f} | "
                    f"{'yes' if g['admissible'] else ''} |")
    return "\n".join(rows)


def internal_model(results: dict) -> str:
    """The internal-model table of ``internal_model.json``: each law, each disturbance."""
    data = results.get("internal_model")
    if not data:
        return ""
    laws = list(data)
    freqs = data[laws[0]]["frequencies_hz"]
    rows = ["| law | disturbance | constant | step at 20 s | "
            + " | ".join(f"{f:g} Hz" for f in freqs) + " | exceeds from |",
            "|---|---|---|---|" + "---|" * len(freqs) + "---|"]

    def verdict(r):
        if not r.get("ok"):
            return "diverged"
        return (f"{'yes' if r['converged'] else 'no'} ({r['e_V_end']:.0e}, "
                f"{r['e_h_end']:.0e})").replace("e-0", "e-")

    for law in laws:
        table = data[law]["table"]
        for signal in ("d_V", "d_gamma", "d_Q"):
            t = table[signal]
            cells = [("diverged" if not r.get("ok") else
                      f"{r['e_V_amplitude']:.0e} / {r['e_h_amplitude']:.2g}".replace("e-0", "e-"))
                     for r in t["sinusoid"]]
            low = t["lowest_frequency_exceeding_hz"]
            rows.append(f"| {LAW_NAMES.get(law, law)} | {signal} ({t['magnitude']:g} "
                        f"{t['unit']}) | {verdict(t['constant'])} | {verdict(t['step'])} | "
                        + " | ".join(cells) + f" | {'none' if low is None else f'{low:g} Hz'} |")
    return "\n".join(rows)


def observer_sweep(results: dict) -> str:
    """The observer-based AATC's bandwidth grid beside `robust` (``observer_sweep.json``)."""
    data = results.get("observer_sweep")
    if not data:
        return ""
    rows = ["| design | ω_V | ω_γ | ω_Q | rms e_h [ft] | max \\|e_h\\| [ft] | rms e_V [ft/s] |",
            "|---|---|---|---|---|---|---|"]
    for d in data["designs"]:
        w = d["design"]
        name, bw = (("`robust`", ("", "", "")) if w == "robust" else
                    ("observer", (f"{w['omega_V']:g}", f"{w['omega_gamma']:g}",
                                  f"{w['omega_Q']:g}")))
        rows.append(f"| {name} | {' | '.join(bw)} | {d['rms_e_h_mean']:.3f} | "
                    f"{d['max_e_h_mean']:.2f} | {d['rms_e_V_mean']:.4f} |")
    return "\n".join(rows)


#: The controllers of ``observer_acceptance.json`` by their labels (`aatc` ran `robust`).
_ACCEPTANCE_LAWS = {"aatc": LAW_NAMES["robust"], "observer": LAW_NAMES["observer"]}
#: Margin rows beyond the laws: the observer law at t = 0, k_γ at its soft start's start.
_MARGIN_LABELS = {**_ACCEPTANCE_LAWS,
                  "observer_start": LAW_NAMES["observer"] + " at t = 0 (soft start)"}


def observer_acceptance(results: dict) -> str:
    """`robust` and the observer law on the same held-out samples, per seed
    (``observer_acceptance.json``)."""
    data = results.get("observer_acceptance")
    if not data:
        return ""
    rows = ["| runs | seed | law | finished | runs with δe jumps | p95 max \\|e_h\\| after 20 s "
            "[ft] | median \\|e_V(200)\\| [ft/s] | meet `robust`'s targets (95 % interval) |",
            "|---|---|---|---|---|---|---|---|"]
    for key, entry in data["runs"].items():
        label, seed = key.split("/")
        what = ("SPEC 9 disturbances, L = 10 %" if label.startswith("spec9")
                else "no disturbance, L = 20 %")
        for law, name in _ACCEPTANCE_LAWS.items():
            e = entry[law]
            lo, hi = e["meets_interval_95"]
            rows.append(f"| {what} | {seed.removeprefix('seed')} | {name} | "
                        f"{e['finished']} / {e['n']} | {e['with_delta_e_jumps']} | "
                        f"{e['p95_max_e_h_after_20']:.2f} | {e['median_abs_e_V_200']:.1e} | "
                        f"{e['meets_robust_targets']} / {e['n']} ({100 * lo:.1f}–"
                        f"{100 * hi:.1f} %) |")
    return "\n".join(rows)


def observer_margins(results: dict) -> str:
    """Disk margins of both laws' linearised loops at the bending extremes."""
    data = (results.get("observer_acceptance") or {}).get("margins")
    if not data:
        return ""
    rows = ["| law | bending frequencies | δe | Φ | both at once |", "|---|---|---|---|---|"]
    for law, by in data.items():
        for scale, m in by.items():
            rows.append(f"| {_MARGIN_LABELS[law]} | "
                        f"{scale.replace('bending ', '')} | {m['delta_e']:.2f} | "
                        f"{m['Phi']:.2f} | {m['simultaneous']:.2f} |")
    return "\n".join(rows)


def observer_internal_L10(results: dict) -> str:
    """Converged runs of the observer law per constant / step disturbance, as a sentence."""
    data = (results.get("observer_acceptance") or {}).get("internal_model_L10")
    if not data:
        return "(not measured)"
    return "; ".join(f"{e['converged']} / {e['n']} ({key.replace('/', ', ')})"
                     for key, e in data.items())


def l20_diagnosis(results: dict, name: str = "observer_l20_diagnosis",
                  prefix: str = "l20") -> dict:
    """The L = 20 % losses of the observer law and what flies them, over both seeds
    (``observer_l20_diagnosis.json``: the first design; ``…_default.json``: the default)."""
    data = results.get(name)
    if not data:
        return {f"{prefix}_lost": None, f"{prefix}_rescued": {},
                f"{prefix}_last_loss": float("nan"), f"{prefix}_past_30deg": None}
    seeds = list(data["by_seed"].values())
    lost = [e for s in seeds for e in s["lost_runs"]]
    names = seeds[0]["rescued_by"].keys()
    return {f"{prefix}_lost": len(lost),
            f"{prefix}_rescued": {n: sum(s["rescued_by"][n] for s in seeds) for n in names},
            f"{prefix}_last_loss": max((e["at"] for e in lost), default=float("nan")),
            f"{prefix}_past_30deg": sum(e["max_abs_delta_e_deg"] > 30.0 for e in lost)}


def observer_design_front(results: dict) -> str:
    """The observer design search's trade: the least linear rms e_h among the candidates
    that met the linear constraints, by how many of the first training vehicles they miss
    the targets on beyond `robust`'s misses (``observer_design.json``)."""
    data = results.get("observer_design")
    if not data:
        return ""
    robust_missed = set(data["robust"]["missed"])
    first = data["constraints"]["first_flights"]  # a candidate missing none of them flies all
    flown = [r for r in data["candidates"] if r.get("missed") is not None]
    rows = ["| vehicles missed beyond `robust`'s | candidates | "
            "least rms e_h [ft] | its rms e_V / `robust`'s | its k_γ | its k_i,γ |",
            "|---|---|---|---|---|---|"]
    for lo, hi in ((0, 0), (1, 2), (3, 5), (6, 10), (11, first)):
        group = [r for r in flown if lo <= len(set(r["missed"]) - robust_missed) <= hi]
        if not group:
            continue
        best = min(group, key=lambda r: r["rms_e_h"])
        label = f"{lo}" if lo == hi else f"{lo}–{hi}"
        rows.append(f"| {label} | {len(group)} | {best['rms_e_h']:.3f} | "
                    f"{best['rms_e_V'] / data['robust']['rms_e_V']:.2f} | "
                    f"{best['kwargs']['k_gamma']:.3g} | {best['kwargs']['ki_gamma']:.3g} |")
    return "\n".join(rows)


def observer_soft_start(results: dict) -> str:
    """The soft starts tried on the selection seeds (``observer_soft_start.json``)."""
    data = results.get("observer_soft_start")
    if not data:
        return ""
    seeds = [str(s) for s in data["selection_seeds"]]
    rows = ["| soft start [s] | k_γ at t = 0 | "
            + " | ".join(f"meet `robust`'s targets, seed {s} (diverged)" for s in seeds)
            + " | both seeds |", "|---|---|" + "---|" * len(seeds) + "---|"]
    for c in data["candidates"]:
        soft = c["soft_start_s"]
        k0 = "—" if not soft else f"{c['k_gamma_start']:g}"
        chosen = (soft, c["k_gamma_start"]) == (data["chosen"]["soft_start_s"],
                                                data["chosen"]["k_gamma_start"])
        cells = [f"{c['by_seed'][s]['meet']} ({len(c['by_seed'][s]['diverged'])})"
                 for s in seeds]
        pooled = f"**{c['meet_pooled']}**" if chosen else f"{c['meet_pooled']}"
        rows.append(f"| {'none' if not soft else f'{soft:g}'} | {k0} | "
                    + " | ".join(cells) + f" | {pooled} |")
    return "\n".join(rows)


def all_tables(results: dict) -> dict:
    return {**l20_diagnosis(results),
            **l20_diagnosis(results, "observer_l20_diagnosis_default", "l20_default"),
            "sil_rates": sil_rates(results), "sil_campaign": sil_campaign(results),
            "sil_campaign_lqr": sil_campaign(results, "sil_campaign_lqr"),
            "tuned_floor": tuned_floor(results), "limit_sensitivity": limit_sensitivity(results),
            "limit_pareto": limit_pareto(results), "limit_grid": limit_grid(results),
            "internal_model": internal_model(results),
            "observer_sweep": observer_sweep(results),
            "observer_design_front": observer_design_front(results),
            "observer_acceptance": observer_acceptance(results),
            "observer_margins": observer_margins(results),
            "observer_internal_L10": observer_internal_L10(results),
            "observer_soft_start": observer_soft_start(results)}
