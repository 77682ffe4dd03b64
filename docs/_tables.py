"""Tables the results pages show, built from ``analysis/results/*.json`` at build time
(MyST substitutions: a substitution alone on its line is parsed as Markdown)."""

from __future__ import annotations

CASES = ("ideal", "deadzone", "hysteresis")
LAW_NAMES = {"robust": "`robust` AATC", "tuned": "`tuned` AATC",
             "catc_robust": "CATC of `robust`", "lqr": "LQR"}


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


def all_tables(results: dict) -> dict:
    return {"sil_rates": sil_rates(results), "sil_campaign": sil_campaign(results),
            "sil_campaign_lqr": sil_campaign(results, "sil_campaign_lqr"),
            "tuned_floor": tuned_floor(results)}
