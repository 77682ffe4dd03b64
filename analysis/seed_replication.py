"""Every headline fraction re-measured on held-out seeds 2 and 3 (issue 26, item 4).

A headline fraction (``robust`` meets all targets in 200 of 200 runs, a tuned
preset's held-out n_meeting / 200, a campaign's % accurate) was measured on one
seed: seed 1, the held-out seed of every tune (their training seed is 0) and
the seed of ``robust``'s campaigns. Here each is measured again, by the code
path that produced it, on seeds 2 and 3 (no tune trained or validated on
them, no preset was designed on them), and reported per seed and pooled with
the 95 % Wilson interval; the seeds are compared pairwise by Fisher's exact
test, Bonferroni-corrected over every test of every claim.

The claims and the code paths:

* campaigns (``analysis/robust_preset.py campaign`` / ``disturbed``):
  :func:`hfvctl.studies.campaign.run_campaign` of a
  :class:`~hfvctl.studies.campaign.CampaignSpec` (hysteresis, design model
  nominal, 200 s), rows read back from ``runs.csv``; "meets all" is
  ``robust_preset._campaign_stats``' criterion (ok, |e_V(200)| ≤ 1e-4 ft/s,
  |e_h(200)| ≤ 1e-3 ft, no chattering), "accurate velocity" and "chattering"
  are :func:`hfvctl.studies.campaign.summarize`'s (the robustness page's table);
* tuned presets (``analysis/tune_results.py``): the tune's spec rebuilt from
  ``tune_<part>.json`` (checked field by field against it) and
  :func:`hfvctl.studies.tune.validate` of the result, the base preset and
  ``robust`` on samples 0 … 199 of the seed, at the tune's level and the
  other levels it reports: exactly how the held-out set was scored.

Seed 1's counts are the ones of record (the JSON that the docs template,
or the docs' own number where no JSON holds it); ``--check-seeds 1`` measures
seed 1 again and records whether it reproduces them.

Usage::

    python analysis/seed_replication.py --seeds 2,3 --check-seeds 1 --workers 2 \
        [--store /tmp/hfvctl_seedrep] [--only GROUP,GROUP]

(``--only``: campaign or tune names of :data:`CAMPAIGNS` / :data:`TUNES`.)
Resumable: every run is committed to a store under ``--store``; a rerun runs only
what is missing and rewrites ``analysis/results/seed_replication.json`` (after
every group, so a killed run leaves the groups it finished). About 4900 200 s
runs per seed (2060 campaign runs, 2800 held-out runs of the tunes), 0.1-1.4 s
each on 2 workers with the compiled loops (the SPEC 9 noise is the slow part):
measured 42 min on 2 shared cores for seeds 2 and 3 and the seed-1 check
(``invocations`` in the JSON: 26 min, then 16 min for the robustness page's
``hfvctl campaign`` commands, added after); a rerun with every run stored takes
about a minute. Prints each group as it finishes.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import fisher_exact, kstest, mannwhitneyu

from hfvctl._io import atomic_write_text
from hfvctl.studies.campaign import ACCURATE_E_V, INTERVAL_METHOD, wilson_interval

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))

import robust_preset as rp  # noqa: E402  (the campaign claims' own code)
import tune_results as tr  # noqa: E402  (the tuned presets' parts)

ALPHA = 0.05
#: A passing run with 0 ≤ ρ < NEAR (or a failing one with −NEAR < ρ < 0) is "near the
#: threshold": within 10 % of a bound (ρ is relative: (bound − value) / bound).
NEAR = 0.1

# ------------------------------------------------------------------ the claims

#: Campaigns as ``robust_preset.py campaign`` / ``disturbed`` ran them (seed 1).
CAMPAIGNS = {
    "robust_L10": dict(preset="robust", level=0.1, n=200, controllers=("aatc", "catc")),
    "robust_L20": dict(preset="robust", level=0.2, n=200, controllers=("aatc", "catc")),
    "tuned_L10": dict(preset="tuned", level=0.1, n=100, controllers=("aatc", "catc")),
    "tuned_floor_L10": dict(preset="tuned_floor", level=0.1, n=100, controllers=("aatc",)),
    "robust_L10_dist": dict(preset="robust", level=0.1, n=50, controllers=("aatc", "catc"),
                            disturbances=True),
    # the robustness page's own commands (hfvctl campaign, run in-process; --seed, --out,
    # --workers, --no-figures added)
    "cli_sweep_floor": dict(preset="tuned_floor", level=None, n=50, controllers=("aatc", "catc"),
                            cli=["--n", "50", "--preset", "tuned_floor", "--sweep", "0,5,10,20"],
                            subdirs=("L0", "L5", "L10", "L20")),
    "cli_dist_tuned": dict(preset="tuned", level=0.1, n=100, controllers=("aatc", "catc"),
                           disturbances=True,
                           cli=["--n", "100", "--preset", "tuned", "--dispersion", "10%",
                                "--disturbance", str(HERE / "disturbances_spec9.toml")]),
    "cli_dist_floor": dict(preset="tuned_floor", level=0.1, n=100, controllers=("aatc", "catc"),
                           disturbances=True,
                           cli=["--n", "100", "--preset", "tuned_floor", "--dispersion", "10%",
                                "--disturbance", str(HERE / "disturbances_spec9.toml")]),
    "cli_lqr": dict(preset="tuned", level=0.1, n=20, controllers=("aatc", "catc", "lqr"),
                    cli=["--n", "20", "--controllers", "aatc,catc,lqr", "--dispersion", "10%"]),
}

_MEETS = "ok, |e_V(200)| ≤ 1e-4 ft/s, |e_h(200)| ≤ 1e-3 ft, no chattering"
_ACCURATE = f"ok, |e_V(200)| ≤ {ACCURATE_E_V:g} ft/s, no chattering"


def _rec(path: str, *keys) -> dict:
    return {"json": path, "keys": list(keys)}


#: Campaign claims: (id, campaign, controller, event, page, what, seed-1 record, target).
#: ``record`` is where seed 1's count is (a JSON file and key path, or the docs' number).
CAMPAIGN_CLAIMS = [
    ("robust_L10_aatc_meets_all", "robust_L10", "aatc", "meets_all", "robust-preset",
     "`robust` meets all targets at L = 10 %",
     _rec("robust_campaign_L10", "presets", "robust", "aatc", "all_n", "meets_all"), 0.95),
    ("robust_L10_catc_meets_all", "robust_L10", "catc", "meets_all", "robust-preset",
     "CATC of `robust` meets all targets at L = 10 %",
     _rec("robust_campaign_L10", "presets", "robust", "catc", "all_n", "meets_all"), 0.95),
    ("robust_L20_aatc_meets_all", "robust_L20", "aatc", "meets_all", "robust-preset",
     "`robust` meets all targets at L = 20 %",
     _rec("robust_campaign_L20", "presets", "robust", "aatc", "all_n", "meets_all"), 0.90),
    ("robust_L20_catc_meets_all", "robust_L20", "catc", "meets_all", "robust-preset",
     "CATC of `robust` meets all targets at L = 20 %",
     _rec("robust_campaign_L20", "presets", "robust", "catc", "all_n", "meets_all"), 0.90),
    ("tuned_L10_aatc_meets_all", "tuned_L10", "aatc", "meets_all", "robust-preset",
     "`tuned` meets all targets at L = 10 %",
     _rec("robust_campaign_L10", "presets", "tuned", "aatc", "all_n", "meets_all"), None),
    ("tuned_floor_L10_aatc_meets_all", "tuned_floor_L10", "aatc", "meets_all", "robust-preset",
     "`tuned_floor` meets all targets at L = 10 %",
     _rec("robust_campaign_L10", "presets", "tuned_floor", "aatc", "all_n", "meets_all"), None),
    ("tuned_L10_aatc_accurate", "tuned_L10", "aatc", "accurate_velocity", "robustness",
     "`tuned` AATC tracks velocity accurately at L = 10 %",
     {"docs": "docs/results/robustness.md (81 %)", "k": 81, "n": 100}, None),
    ("tuned_L10_aatc_chattering", "tuned_L10", "aatc", "chattering", "robustness",
     "`tuned` AATC chatters at L = 10 %",
     _rec("robust_campaign_L10", "presets", "tuned", "aatc", "all_n", "chattering"), None),
    ("tuned_L10_catc_accurate", "tuned_L10", "catc", "accurate_velocity", "robustness",
     "`tuned` CATC tracks velocity accurately at L = 10 %",
     {"docs": "docs/results/robustness.md (1 %)", "k": 1, "n": 100}, None),
    ("tuned_L10_catc_chattering", "tuned_L10", "catc", "chattering", "robustness",
     "`tuned` CATC chatters at L = 10 %",
     _rec("robust_campaign_L10", "presets", "tuned", "catc", "all_n", "chattering"), None),
    ("tuned_floor_L10_aatc_accurate", "tuned_floor_L10", "aatc", "accurate_velocity",
     "robustness", "`tuned_floor` AATC tracks velocity accurately at L = 10 %",
     {"docs": "docs/results/robustness.md (98 %)", "k": 98, "n": 100}, None),
    ("tuned_floor_L10_aatc_chattering", "tuned_floor_L10", "aatc", "chattering", "robustness",
     "`tuned_floor` AATC chatters at L = 10 %",
     _rec("robust_campaign_L10", "presets", "tuned_floor", "aatc", "all_n", "chattering"), None),
    ("robust_L10_dist_aatc_meets_all", "robust_L10_dist", "aatc", "meets_all", "robust-preset",
     "`robust` meets the accuracy targets at L = 10 % with the SPEC 9 disturbances",
     _rec("robust_disturbed", "campaign", "robust", "aatc", "meets_all"), None),
    ("robust_L10_dist_aatc_chattering", "robust_L10_dist", "aatc", "chattering",
     "robust-preset", "`robust` flagged chattering at L = 10 % with the SPEC 9 disturbances",
     _rec("robust_disturbed", "campaign", "robust", "aatc", "chattering"), None),
]
_DOCS = "docs/results/robustness.md"
# the robustness page's sweep (n = 50 a level; L = 0 is the nominal model on every seed,
# the same runs whatever the seed, so it is left out), disturbed and LQR campaigns
for _lv, _k in ((5, 50), (10, 49), (20, 43)):
    CAMPAIGN_CLAIMS += [
        (f"sweep_floor_L{_lv}_aatc_accurate", "cli_sweep_floor", f"L{_lv}/aatc",
         "accurate_velocity", "robustness",
         f"`tuned_floor` AATC tracks velocity accurately at L = {_lv} % (sweep)",
         {"docs": f"{_DOCS} ({100 * _k // 50} %)", "k": _k, "n": 50}, None),
        (f"sweep_floor_L{_lv}_catc_accurate", "cli_sweep_floor", f"L{_lv}/catc",
         "accurate_velocity", "robustness",
         f"`tuned_floor` CATC tracks velocity accurately at L = {_lv} % (sweep)",
         {"docs": f"{_DOCS} (0 %)", "k": 0, "n": 50}, None),
        (f"sweep_floor_L{_lv}_aatc_chattering", "cli_sweep_floor", f"L{_lv}/aatc", "chattering",
         "robustness", f"`tuned_floor` AATC chatters at L = {_lv} % (sweep)",
         {"docs": f"{_DOCS} (none)", "k": 0, "n": 50}, None)]
for _preset, _camp, _acc in (("tuned", "cli_dist_tuned", 38),
                             ("tuned_floor", "cli_dist_floor", 42)):
    CAMPAIGN_CLAIMS += [
        (f"dist_{_preset}_aatc_accurate", _camp, "aatc", "accurate_velocity", "robustness",
         f"`{_preset}` AATC tracks velocity accurately with the SPEC 9 disturbances",
         {"docs": f"{_DOCS} ({_acc} %)", "k": _acc, "n": 100}, None),
        (f"dist_{_preset}_catc_accurate", _camp, "catc", "accurate_velocity", "robustness",
         f"`{_preset}` CATC tracks velocity accurately with the SPEC 9 disturbances",
         {"docs": f"{_DOCS} (none)", "k": 0, "n": 100}, None),
        (f"dist_{_preset}_aatc_chattering", _camp, "aatc", "chattering", "robustness",
         f"`{_preset}` AATC flagged chattering with the SPEC 9 disturbances",
         {"docs": f"{_DOCS} (52-56 %, a range over presets and controllers)", "k": None,
          "n": 100}, None),
        (f"dist_{_preset}_catc_chattering", _camp, "catc", "chattering", "robustness",
         f"`{_preset}` CATC flagged chattering with the SPEC 9 disturbances",
         {"docs": f"{_DOCS} (52-56 %, a range over presets and controllers)", "k": None,
          "n": 100}, None)]
CAMPAIGN_CLAIMS += [
    ("lqr_aatc_accurate", "cli_lqr", "aatc", "accurate_velocity", "robustness",
     "`tuned` AATC tracks velocity accurately beside the LQR (n = 20)",
     {"docs": f"{_DOCS} (16 of 20)", "k": 16, "n": 20}, None),
    ("lqr_aatc_chattering", "cli_lqr", "aatc", "chattering", "robustness",
     "`tuned` AATC chatters beside the LQR (n = 20)",
     {"docs": f"{_DOCS} (4 of 20)", "k": 4, "n": 20}, None),
    ("lqr_lqr_accurate", "cli_lqr", "lqr", "accurate_velocity", "robustness",
     "LQR tracks velocity accurately (n = 20)", {"docs": f"{_DOCS} (never)", "k": 0, "n": 20},
     None),
    ("lqr_lqr_chattering", "cli_lqr", "lqr", "chattering", "robustness",
     "LQR chatters (n = 20)", {"docs": f"{_DOCS} (in no run)", "k": 0, "n": 20}, None)]

#: Tunes (``tune_results.py`` parts) and their spec overrides (from the JSON's command).
TUNES = {
    "a": dict(part="a", labels=("result", "before", "robust"), levels=(None, 0.3)),
    "a_margin": dict(part="a_margin", labels=("result",), levels=(None, 0.3)),
    "a_margin_stage2": dict(part="a_margin", labels=("result",), levels=(None, 0.3),
                            preset="analysis/results/tune_a_margin_stage1_base.toml",
                            objective="max(abs(e_h_final))"),
    "b": dict(part="b", labels=("result", "before"), levels=(None,)),
    "c": dict(part="c", labels=("result", "before"), levels=(None,)),
}
#: Held-out targets the docs state (tuning.md: stage 2's acceptance).
TUNE_TARGETS = {("a_margin_stage2", "result", "20%"): 0.995,
                ("a_margin_stage2", "result", "30%"): 0.95}
_LABEL_TEXT = {"result": "tuned result", "before": "`{base}` (before)", "robust": "`robust`"}
#: The tunes as tuning.md names them.
_TUNE_TEXT = {"a": "(a) first attempt", "a_margin": "(a) stage 1",
              "a_margin_stage2": "(a) stage 2", "b": "(b)", "c": "(c)"}

#: What was found where the seeds' counts differ by more than chance would make likely
#: (Fisher p < 0.05 before the correction), from the exceptions and margins this script
#: records (``measured``) and the stores they came from.
FINDINGS: dict[str, str] = {
    "robust_L10_dist_aatc_chattering": (
        "A verdict near its threshold. Every flagged run (46, 46, 36) is flagged by a total "
        "variation just above its threshold (Φ_cmd's 0.02 /s, in a few runs Φ's or "
        "δe_cmd's), none by a jump: the SPEC 9 noise through the throttle, not "
        "chattering. The continuous chattering margin has medians −0.24, −0.26, −0.18 on "
        "seeds 1, 2, 3 (Mann–Whitney p 0.03 for seeds 1–3 before any correction), and seed "
        "3's samples lie where it is smaller: a logistic model on the variates that separate "
        "flagged runs (c_e, Phi.b) expects 45, 43, 40 flagged runs of 50."),
    "tune_b_result_L10": (
        "A real tail, sampled unevenly. Every exception (11, 23, 16) diverges in the first "
        "0.85–4.6 s; they sit at low c_e (the elevator's pitch effectiveness), high CL_de "
        "and low m (Mann–Whitney, Bonferroni over the 37 fields: 7e-20, 1e-7, 2e-5). A "
        "logistic model on those three variates fitted to all 600 runs expects 14.3, 20.9 "
        "and 14.9 divergences on seeds 1, 2, 3: seed 2 drew more samples into that corner of "
        "the box. The rate is the pooled one, 50 of 600."),
    "tune_c_result_L10": (
        "Rare real bursts, scattered. Of the 14 exceptions (1, 5, 8), 10 are elevator bursts "
        "(5 to 46 δe_cmd jumps > 0.5°, margins −1.7 to −30), 4 one to four small "
        "jumps just over 0.5° or 0.01 (margins −0.01 to −1.03). No dispersed field "
        "separates them (smallest Bonferroni p 0.27): a 2.3 % event whose count per seed is "
        "binomial noise "
        "around 4.7 of 200. Seed 1's 199 / 200 was the lucky draw."),
    "tune_a_margin_stage2_result_L30": (
        "The seeds agree (Fisher p 0.12), but the 95 % target flips: met on seeds 1 and 3 "
        "(191, 193), missed on seed 2 (185); pooled 569 / 600 = 94.8 % (92.8–96.3 %), so the "
        "target lies inside the interval and is not shown. 27 of the 31 exceptions diverge "
        "in the first 0.7–4.1 s, at low c_e and high CM_0; a logistic model on those expects "
        "10.1, 11.6, 9.2 exceptions where 9, 15, 7 occurred."),
}


def _tune_claim_id(name: str, label: str, level: str) -> str:
    return f"tune_{name}_{label}_L{level.rstrip('%')}"


def claims() -> list[dict]:
    """Every claim: id, page, statement, requirement, level, case, n, seed-1 record."""
    out = []
    for cid, camp, ctrl, event, page, what, record, target in CAMPAIGN_CLAIMS:
        c = CAMPAIGNS[camp]
        req = {"meets_all": _MEETS, "accurate_velocity": _ACCURATE,
               "chattering": "SPEC 10 chattering verdict (the event counted)"}[event]
        level = c["level"] if c["level"] is not None else float(ctrl.split("/")[0][1:]) / 100
        out.append({"id": cid, "kind": "campaign", "page": page, "statement": what,
                    "campaign": camp, "controller": ctrl, "event": event, "requirement": req,
                    "level": level, "case": "hysteresis", "design_model": "nominal",
                    "preset": c["preset"], "disturbances": bool(c.get("disturbances")),
                    "n": c["n"], "seed_1_record": record, "target_fraction": target})
    for name, t in TUNES.items():
        data = json.loads((RESULTS / f"tune_{name}.json").read_text())
        base_level = tr.PARTS[t["part"]]["dispersion"]
        for label in t["labels"]:
            for lv in t["levels"]:
                level = base_level if lv is None else f"{100 * lv:g}%"
                keys = (["tables", "held_out", label] if lv is None else
                        ["held_out_other_levels", level, label])
                out.append({
                    "id": _tune_claim_id(name, label, level), "kind": "tune", "page": "tuning",
                    "statement": f"{_TUNE_TEXT[name]}: "
                                 f"{_LABEL_TEXT[label].format(base=data['tune']['preset']['name'])}"
                                 f" held out at L = {level.rstrip('%')} %",
                    "tune": name, "label": label, "requirement": " and ".join(
                        data["tune"]["requirements"]), "level": float(level.rstrip("%")) / 100,
                    "case": data["tune"]["case"], "design_model": data["tune"]["design_model"],
                    "disturbances": tr.PARTS[t["part"]].get("disturbances") is not None,
                    "n": 200, "seed_1_record": _rec(f"tune_{name}", *keys, "n_meeting"),
                    "target_fraction": TUNE_TARGETS.get((name, label, level))})
    return out


def _lookup(record: dict) -> tuple[int | None, int, str]:
    """Seed 1's (k, n, source) of a claim's record (k None: the docs give no count, only
    a range; seed 1's rerun stands for it)."""
    if "json" not in record:
        return record["k"], record["n"], record["docs"]
    data = json.loads((RESULTS / f"{record['json']}.json").read_text())
    v = data
    for key in record["keys"]:
        v = v[key]
    parent = data
    for key in record["keys"][:-1]:
        parent = parent[key]
    n = parent.get("n", 200)
    return int(v), int(n), f"analysis/results/{record['json']}.json: " + ".".join(
        record["keys"])


# ------------------------------------------------------------------ measuring

def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _accurate(r: dict) -> bool:
    # hfvctl.studies.campaign.summarize's accurate velocity
    return (r["status"] == "ok" and math.isfinite(_num(r["e_V_final"]))
            and abs(_num(r["e_V_final"])) <= ACCURATE_E_V and not r["chattering"])


_EVENTS = {"meets_all": rp.meets_campaign_targets, "accurate_velocity": _accurate,
           "chattering": lambda r: bool(r["chattering"])}


def _margin(event: str, r: dict) -> float:
    """A run's relative distance to the event's verdict, like a tune's ρ: the smallest of
    (bound − value) / bound over its figures (``chattering_margin`` for the SPEC 10
    verdict); ≥ 0 where the run meets the requirement (for "chattering": where it does
    not chatter), −1 for a run that did not finish."""
    chat = _num(r.get("chattering_margin"))
    if not math.isfinite(chat):
        chat = -1.0 if r["chattering"] else 1.0
    if event == "chattering":  # the verdict of any run, finished or not
        return chat
    if r["status"] != "ok":
        return -1.0
    bounds = ({"e_V_final": rp.CAMPAIGN_TARGETS["e_V_200"],
               "e_h_final": rp.CAMPAIGN_TARGETS["e_h_200"]} if event == "meets_all"
              else {"e_V_final": ACCURATE_E_V})
    return min([chat] + [(b - abs(_num(r[k]))) / b for k, b in bounds.items()])


def _g4(x: float) -> float | None:
    """4 significant digits (the JSON keeps every run's margin), None for NaN."""
    return float(f"{x:.4g}") if math.isfinite(x) else None


def _near(margins_pass: list[float], margins_fail: list[float]) -> dict:
    """How many verdicts lie within :data:`NEAR` of the threshold, on each side."""
    return {"passing": sum(0.0 <= m < NEAR for m in margins_pass),
            "failing": sum(-NEAR < m < 0.0 for m in margins_fail)}
_SHOW = ("status", "diverged_at", "e_V_final", "e_h_final", "max_abs_e_h_after_20s",
         "chattering", "chattering_reason", "chattering_margin", "delta_e_cmd.jumps",
         "delta_e_cmd.max_jump", "Phi.total_variation_per_s", "rho")


#: Exceptions recorded in full per claim and seed (the rest by run index only).
DETAIL = 10


def _brief(r: dict) -> dict:
    out = {"run": int(r["run"])}
    for k in _SHOW + tuple(k for k in r if k.startswith("rho_")):
        if k in r and r[k] is not None:
            v = r[k]
            out[k] = (None if isinstance(v, float) and not math.isfinite(v) else v)
    if isinstance(out.get("chattering_reason"), str) and len(out["chattering_reason"]) > 100:
        out["chattering_reason"] = out["chattering_reason"][:97] + "..."
    return out


def _exceptions(rows: list[dict], margins: dict[int, float] | None = None) -> dict:
    """The exceptions: each run's index, the first :data:`DETAIL` in full."""
    detail = [{**_brief(r), **({"margin": margins[int(r["run"])]} if margins else {})}
              for r in rows[:DETAIL]]
    return {"exception_runs": [int(r["run"]) for r in rows], "exceptions": detail}


def _stored(directory: Path, study: str) -> int:
    """Rows ``study`` holds in ``directory``'s store (0 before the first run)."""
    from hfvctl.studies.engine import STORE_FILE
    from hfvctl.studies.store import Store

    if not (directory / STORE_FILE).exists():
        return 0
    with Store(directory / STORE_FILE) as st:
        return st.count(study)


def run_campaign_group(name: str, seed: int, store: Path, workers: int) -> dict:
    """Run (or resume) campaign ``name`` at ``seed``; per controller (``SUB/controller`` for
    a sweep's level ``SUB``) its rows' figures."""
    from hfvctl.cli.main import main as cli_main
    from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign

    c = CAMPAIGNS[name]
    d = store / "campaigns" / f"{name}_seed{seed}"
    subdirs = c.get("subdirs", ("",))
    before = sum(_stored(d / sub, "campaign") for sub in subdirs)
    if "cli" in c:
        argv = ["campaign", *c["cli"], "--seed", str(seed), "--workers", str(workers),
                "--no-figures", "--out", str(d)]
        code = cli_main(argv)
        if code != 0:
            raise RuntimeError(f"hfvctl {' '.join(argv)} exited with {code}")
    else:
        spec = CampaignSpec(n=c["n"], seed=seed, cases=("hysteresis",),
                            controllers=c["controllers"], preset=c["preset"],
                            dispersion=f"{c['level']}", t_final=200.0,
                            disturbances=rp.spec9_disturbances() if c.get("disturbances")
                            else None)
        run_campaign(spec, d, workers=workers)
    out, ran = {}, -before
    for sub in subdirs:
        rows = read_rows(d / sub / "runs.csv")
        summary = json.loads((d / sub / "summary.json").read_text())
        ran += len(rows)
        level = c["level"] if c["level"] is not None else float(sub[1:]) / 100
        for ctrl in c["controllers"]:
            out[f"{sub}/{ctrl}" if sub else ctrl] = _events(
                f"{name} seed {seed} {sub}", sorted((r for r in rows if r["controller"] == ctrl),
                                                    key=lambda r: r["run"]),
                level, c["n"], summary[f"hysteresis/{ctrl}"])
    out["store"] = str(d)
    out["ran_now"] = ran
    return out


def _events(what: str, rs: list[dict], level: float, n: int, summary: dict) -> dict:
    """Each event's count, exceptions and margins over one controller's rows, checked
    against ``robust_preset._campaign_stats`` and the campaign's own ``summary.json``."""
    stats = rp._campaign_stats(rs, level, n)
    by = {}
    for event, pred in _EVENTS.items():
        hit = [r for r in rs if pred(r)]
        # the event's complement for "meets"/"accurate", the event for "chattering"
        odd = [r for r in rs if not pred(r)] if event != "chattering" else hit
        m = {int(r["run"]): _margin(event, r) for r in rs}
        if any((m[int(r["run"])] >= 0.0) != (not pred(r) if event == "chattering" else pred(r))
               for r in rs):
            raise RuntimeError(f"{what}: the {event} margin's sign disagrees with its verdict")
        good = [v for v in m.values() if v >= 0.0]
        bad = [v for v in m.values() if v < 0.0]
        by[event] = {"k": len(hit), "n": len(rs), **_exceptions(odd, m),
                     "near_threshold": _near(good, bad),
                     "margins": [_g4(m[int(r["run"])]) for r in rs]}
    checks = {"meets_all": stats["meets_all"], "chattering": stats["chattering"],
              "accurate_velocity": round(summary["pct_accurate_velocity"] * len(rs) / 100),
              "chattering (summary.json)": round(summary["pct_chattering"] * len(rs) / 100)}
    for key, want in checks.items():
        if by[key.split(" ")[0]]["k"] != want:
            raise RuntimeError(f"{what}: {key} {by[key.split(' ')[0]]['k']} != {want}")
    by["stats"] = {k: stats[k] for k in ("status_counts", "max_e_h_after_20_p50_p95",
                                         "e_V_200_p5_p50_p95", "e_h_200_p50_p95",
                                         "targets_met")}
    return by


def tune_spec(name: str):
    """The spec of tune ``name`` as ``tune_results.py`` built it, checked against the JSON."""
    from hfvctl.blocks.controllers import load_preset
    from hfvctl.sim.disturbances import load_disturbances
    from hfvctl.studies.tune import TuneSpec, parse_tunables

    t = TUNES[name]
    data = json.loads((RESULTS / f"tune_{name}.json").read_text())["tune"]
    part = dict(tr.PARTS[t["part"]])
    part.update({k: t[k] for k in ("preset", "objective") if k in t})
    preset = part["preset"]
    if str(preset).endswith(".toml"):
        preset = load_preset(HERE.parent / preset)
    dist = part.get("disturbances")
    spec = TuneSpec(tunables=parse_tunables(part["tunables"]), preset=preset,
                    requirements=part["requirements"], objective=part["objective"],
                    models=data["models"], dispersion=part["dispersion"], seed=data["seed"],
                    disturbances=load_disturbances(dist) if dist else None,
                    budget=data["budget"], min_disk_margin=part.get("min_disk_margin", 0.0),
                    sigma0=data["sigma0"])
    mine = json.loads(json.dumps(spec.to_dict()))
    diff = sorted(k for k in set(mine) | set(data) if mine.get(k) != data.get(k)
                  and not (k == "optimiser" and data.get(k) is None))  # older JSON: no key
    if diff:
        raise RuntimeError(f"tune {name}: the rebuilt spec differs from tune_{name}.json in "
                           f"{diff}")
    return spec


def run_tune_group(name: str, seed: int, store: Path, executor) -> dict:
    """:func:`hfvctl.studies.tune.validate` of each design of tune ``name`` at ``seed``."""
    from hfvctl.blocks.controllers import get_preset, load_preset
    from hfvctl.studies.dispersions import spec_at_level
    from hfvctl.studies.engine import Session
    from hfvctl.studies.tune import validate

    t = TUNES[name]
    spec = tune_spec(name)
    designs = {"result": load_preset(RESULTS / f"tune_{name}_preset.toml"),
               "before": spec.base, "robust": get_preset("robust")}
    out, ran = {}, 0
    with Session(store / "tunes" / name, executor=executor) as session:
        for lv in t["levels"]:
            s_L = spec if lv is None else dataclasses.replace(spec, dispersion=spec_at_level(lv))
            level = tr.PARTS[t["part"]]["dispersion"] if lv is None else f"{100 * lv:g}%"
            for label in t["labels"]:
                study = f"seedrep-L{level.rstrip('%')}-{label}-seed{seed}"
                before = session.store.count(study)
                s = validate(s_L, designs[label], 200, seed, session, study)
                ran += session.store.count(study) - before
                rows = sorted(session.store.rows(study), key=lambda r: r["run"])
                rho = [_num(r["rho"]) for r in rows]
                fails = [r for r, v in zip(rows, rho) if not v >= 0.0]
                out[_tune_claim_id(name, label, level)] = {
                    "k": s.n_meeting, "n": s.n, "objective": s.objective,
                    "worst_rho": s.worst_rho, **_exceptions(fails),
                    "near_threshold": _near([v for v in rho if v >= 0.0],
                                            [v for v in rho if v < 0.0]),
                    "margins": [_g4(v) for v in rho],
                    "status_counts": {st: sum(r["status"] == st for r in rows)
                                      for st in sorted({r["status"] for r in rows})}}
    out["ran_now"] = ran
    return out


# ------------------------------------------------------------------ the sampler

def sampler_check(seeds: list[int], n: int = 200) -> dict:
    """Are samples 0 … n − 1 of each seed what the sampler promises? Each dispersion's
    variates against its uniform law on [−1, 1] (Kolmogorov–Smirnov), each pair of seeds
    against each other (two-sample KS), and no sample repeated across seeds; Bonferroni
    over every test. A defect here would make the seeds differ whatever the law does."""
    from hfvctl.studies.dispersions import sample_generator, spec_at_level

    spec = spec_at_level(0.1)  # the variates do not depend on the level: it scales them
    fields = [d.field for d in spec.dispersions]
    z = {s: np.array([spec.draw(sample_generator(s, i)) for i in range(n)]) for s in seeds}
    one = {f"{s}/{f}": float(kstest(z[s][:, j], "uniform", args=(-1.0, 2.0)).pvalue)
           for s in seeds for j, f in enumerate(fields)}
    two = {f"{a}-{b}/{f}": float(kstest(z[a][:, j], z[b][:, j]).pvalue)
           for i, a in enumerate(seeds) for b in seeds[i + 1:] for j, f in enumerate(fields)}
    tests = len(one) + len(two)
    rows = {tuple(r) for s in seeds for r in z[s]}
    lo = min(float(z[s].min()) for s in seeds)
    hi = max(float(z[s].max()) for s in seeds)
    worst = min(list(one.values()) + list(two.values()))
    return {"seeds": seeds, "n": n, "fields": len(fields), "tests": tests,
            "range": [lo, hi], "distinct_samples": len(rows) == n * len(seeds),
            "min_p_uniform": min(one.values()), "min_p_between_seeds": min(two.values()),
            "min_p_bonferroni": min(1.0, worst * tests),
            "defect_found": min(1.0, worst * tests) < ALPHA or len(rows) != n * len(seeds)
            or lo < -1.0 or hi > 1.0}


def tail_analysis(measured: dict, claim_id: str) -> dict | None:
    """Where a claim's exceptions lie in the uncertainty box, pooled over the seeds
    measured run by run, and how many each seed should have had given where its samples
    fell.

    The dispersed fields whose variates separate exceptions from the other runs
    (Mann–Whitney, Bonferroni over the fields; at most 3 with p < 0.05), a logistic
    model of the exception on those variates fitted to every seed's runs, and per seed
    the exceptions it has against those the model expects of its samples. Observed close
    to expected: the seeds drew different numbers of samples into a real tail (sampling
    noise, not a change of the law or the sampler); no field: a rare event scattered
    over the box, whose per-seed count is binomial noise around the pooled rate."""
    from scipy.optimize import minimize

    from hfvctl.studies.dispersions import sample_generator, spec_at_level

    spec = spec_at_level(0.1)  # the variates do not depend on the level
    fields = [d.field for d in spec.dispersions]
    by = {s: m["margins"] for s, m in measured.get(claim_id, {}).items() if m.get("margins")}
    if len(by) < 2:
        return None
    seeds = sorted(by, key=int)
    z = {s: np.array([spec.draw(sample_generator(int(s), i)) for i in range(len(by[s]))])
         for s in seeds}
    # the exception: a negative margin (for "chattering", the event itself)
    bad = {s: np.array([v is None or v < 0.0 for v in by[s]]) for s in seeds}
    Z = np.vstack([z[s] for s in seeds])
    B = np.concatenate([bad[s] for s in seeds])
    if B.sum() < 3 or (~B).sum() < 3:
        return None
    ps = np.array([mannwhitneyu(Z[B, j], Z[~B, j]).pvalue for j in range(len(fields))])
    p_b = np.minimum(1.0, ps * len(fields))
    top = [int(j) for j in np.argsort(ps)[:3] if p_b[j] < ALPHA]

    def design(x):
        return np.column_stack([np.ones(len(x))] + [x[:, j] for j in top])

    X = design(Z)

    def nll(w):
        t = X @ w
        return float(np.sum(np.logaddexp(0.0, t)) - np.sum(B * t))

    w = minimize(nll, np.zeros(X.shape[1]), method="BFGS").x
    per = {s: {"exceptions": int(bad[s].sum()), "n": len(by[s]),
               "expected": float(np.sum(1.0 / (1.0 + np.exp(-design(z[s]) @ w))))}
           for s in seeds}
    return {"fields": [{"field": fields[j], "mann_whitney_p_bonferroni": float(p_b[j]),
                        "mean_variate_exceptions": float(Z[B, j].mean()),
                        "mean_variate_others": float(Z[~B, j].mean())} for j in top],
            "smallest_field_p_bonferroni": float(p_b.min()),
            "smallest_field": fields[int(np.argmin(ps))], "field_tests": len(fields),
            "model": ("logistic on " + ", ".join(fields[j] for j in top)) if top else
                     "the pooled rate (no field separates the exceptions)",
            "per_seed": per}


def paired(measured: dict, a: str, b: str) -> dict | None:
    """Two designs on the same samples: the runs where exactly one meets (McNemar's exact
    test, a binomial test on the discordant runs), per seed and pooled."""
    from scipy.stats import binomtest

    out, only_a, only_b = {}, 0, 0
    for s in sorted(set(measured.get(a, {})) & set(measured.get(b, {})), key=int):
        ma, mb = measured[a][s].get("margins"), measured[b][s].get("margins")
        if not ma or not mb or len(ma) != len(mb):
            continue
        oka = [v is not None and v >= 0.0 for v in ma]
        okb = [v is not None and v >= 0.0 for v in mb]
        na = sum(x and not y for x, y in zip(oka, okb))
        nb = sum(y and not x for x, y in zip(oka, okb))
        out[s] = {"only_" + a: na, "only_" + b: nb}
        only_a, only_b = only_a + na, only_b + nb
    if not out:
        return None
    d = only_a + only_b
    return {"per_seed": out, "pooled": {"only_" + a: only_a, "only_" + b: only_b},
            "mcnemar_exact_p": float(binomtest(only_a, d).pvalue) if d else 1.0}


#: Paired comparisons the docs state (tuning.md: stage 2 against `robust` on the same samples).
PAIRS = [("tune_a_margin_stage2_result_L30", "tune_a_robust_L30"),
         ("tune_a_margin_stage2_result_L20", "tune_a_robust_L20")]


# ------------------------------------------------------------------ statistics

def _interval(k: int, n: int) -> list[float]:
    return list(wilson_interval(k, n))


def _pct(x: float) -> str:
    return f"{100 * x:.0f}" if x in (0.0, 1.0) else f"{100 * x:.1f}"


def _kn(p: dict) -> str:
    """``k/n (low–high)``: a count and its 95 % interval in percent."""
    lo, hi = p["interval_95"]
    return f"{p['k']}/{p['n']} ({_pct(lo)}–{_pct(hi)})"


def _p(x: float) -> str:
    return "1" if x >= 0.9995 else f"{x:.2g}"


def statistics(claim_list: list[dict], measured: dict, seeds_new: list[int]) -> dict:
    """Per claim: k/n per seed and pooled, Wilson intervals, pairwise Fisher tests
    (Bonferroni over every test of every complete claim), the verdict, how many verdicts
    lie near their threshold; ``{id: entry}`` in the claims' order."""
    rows, tests = [], 0
    for c in claim_list:
        per = {}
        k1, n1, source = _lookup(c["seed_1_record"])
        check = measured.get(c["id"], {}).get("1")
        if k1 is None and check is None:
            continue  # no count of record and no rerun: nothing to compare
        if k1 is None:
            k1, source = check["k"], f"seed 1's rerun (the docs: {source})"
        per["1"] = {"k": k1, "n": n1, "source": source}
        if check is not None:
            per["1"]["rerun"] = {"k": check["k"], "n": check["n"],
                                 "reproduces": (check["k"], check["n"]) == (k1, n1)}
        for s in seeds_new:
            m = measured.get(c["id"], {}).get(str(s))
            if m is not None:
                per[str(s)] = {"k": m["k"], "n": m["n"]}
        for s, m in measured.get(c["id"], {}).items():
            if s in per and "near_threshold" in m:
                per[s]["near_threshold"] = m["near_threshold"]
        rows.append((c, per))
        if all(str(s) in per for s in seeds_new):
            tests += math.comb(len(per), 2)
    out = {}
    for c, per in rows:
        seeds = sorted(per, key=int)
        for s in seeds:
            p = per[s]
            p["fraction"] = p["k"] / p["n"]
            p["interval_95"] = _interval(p["k"], p["n"])
        complete = all(str(s) in per for s in seeds_new)
        entry = {k: c[k] for k in ("id", "kind", "page", "statement", "requirement", "level",
                                   "case", "design_model", "disturbances", "n")}
        entry.update(per_seed=per, complete=complete)
        if complete:
            k = sum(per[s]["k"] for s in seeds)
            n = sum(per[s]["n"] for s in seeds)
            entry["pooled"] = {"k": k, "n": n, "fraction": k / n, "interval_95": _interval(k, n),
                               "seeds": [int(s) for s in seeds]}
            pairs = {}
            for i, a in enumerate(seeds):
                for b in seeds[i + 1:]:
                    table = [[per[a]["k"], per[a]["n"] - per[a]["k"]],
                             [per[b]["k"], per[b]["n"] - per[b]["k"]]]
                    p = float(fisher_exact(table).pvalue)
                    pairs[f"{a}-{b}"] = {"p": p, "p_bonferroni": min(1.0, p * tests)}
            entry["fisher"] = pairs
            entry["min_p"] = min(v["p"] for v in pairs.values())
            entry["min_p_bonferroni"] = min(v["p_bonferroni"] for v in pairs.values())
            entry["seeds_agree"] = entry["min_p_bonferroni"] >= ALPHA
            entry["verdict"] = "seeds agree" if entry["seeds_agree"] else "seeds disagree"
            # below 0.05 before the correction: looked into (FINDINGS) even where it agrees
            entry["looked_into"] = entry["min_p"] < ALPHA
            margins = {s: measured.get(c["id"], {}).get(s, {}).get("margins") for s in seeds}
            if all(margins.values()):
                # the continuous figure behind the verdict: does its distribution differ
                # between seeds, or only the count on one side of the threshold?
                clean = {s: [v for v in m if v is not None] for s, m in margins.items()}
                entry["margin_median"] = {s: float(np.median(v)) for s, v in clean.items()}
                entry["margin_mann_whitney_p"] = {
                    f"{a}-{b}": float(mannwhitneyu(clean[a], clean[b]).pvalue)
                    for i, a in enumerate(seeds) for b in seeds[i + 1:]}
            entry["text"] = (", ".join(f"{per[s]['k']}/{per[s]['n']}" for s in seeds)
                             + f" (seeds {', '.join(seeds)}); pooled {k}/{n}, 95 % interval "
                             f"{_pct(entry['pooled']['interval_95'][0])}–"
                             f"{_pct(entry['pooled']['interval_95'][1])} %")
        t = c.get("target_fraction")
        if t is not None:
            entry["target_fraction"] = t
            entry["target_met"] = {s: per[s]["fraction"] >= t for s in seeds}
            if complete:
                entry["target_met"]["pooled"] = entry["pooled"]["fraction"] >= t
                entry["target_met"]["pooled_lower_95"] = entry["pooled"]["interval_95"][0] >= t
        t = c.get("target_fraction")
        flips = t is not None and len({per[s]["k"] / per[s]["n"] >= t for s in seeds}) > 1
        if complete and (entry["looked_into"] or flips):
            entry["tail"] = tail_analysis(measured, c["id"])
        if c["id"] in FINDINGS:
            entry["finding"] = FINDINGS[c["id"]]
        out[c["id"]] = entry
    return {"tests": tests, "alpha": ALPHA, "correction": "Bonferroni over every pairwise "
            "Fisher test (two-sided) of every complete claim", "claims": out,
            "paired": {f"{a} vs {b}": paired(measured, a, b) for a, b in PAIRS}}


def tables(stats: dict, seeds_new: list[int]) -> dict[str, str]:
    """One Markdown table per docs page: its claims per seed and pooled, with intervals."""
    seeds = ["1"] + [str(s) for s in seeds_new]
    head = ("| claim | " + " | ".join(f"seed {s}" for s in seeds)
            + " | pooled | Fisher p, smallest pair (Bonferroni) | verdict |\n"
            + "|---" * (len(seeds) + 4) + "|\n")
    out: dict[str, str] = {}
    for e in stats["claims"].values():
        if not e["complete"]:
            continue
        per = e["per_seed"]
        cells = [e["statement"].replace("|", "\\|")] + [_kn(per[s]) for s in seeds]
        cells += [_kn(e["pooled"]), f"{_p(e['min_p'])} ({_p(e['min_p_bonferroni'])})",
                  e["verdict"]]
        out.setdefault(e["page"], head)
        out[e["page"]] += "| " + " | ".join(cells) + " |\n"
    note = (f"\nk/n (95 % Wilson interval, %); seed 1 is the seed of record, seeds "
            f"{', '.join(map(str, seeds_new))} are new; Fisher's exact test between each "
            f"pair of seeds, Bonferroni over all {stats['tests']} tests.\n")
    return {page: text + note for page, text in out.items()}


# ------------------------------------------------------------------ main

def _machine() -> dict:
    return {"node": platform.node(), "machine": platform.machine(),
            "processor": platform.processor() or None, "cpus": os.cpu_count(),
            "python": platform.python_version(), "platform": platform.platform()}


def _write(state: dict, claim_list: list[dict], seeds_new: list[int]) -> Path:
    state["statistics"] = statistics(claim_list, state["measured"], seeds_new)
    state["tables"] = tables(state["statistics"], seeds_new)
    state["sampler_check"] = sampler_check([0, 1] + seeds_new)
    state["date"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    path = RESULTS / "seed_replication.json"
    text = json.dumps(rp._jsonable(state), indent=1, allow_nan=False)
    # a list of numbers on one line: every run's margin would otherwise be a line
    text = _NUMBERS.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text)
    atomic_write_text(path, text + "\n")
    return path


_NUMBERS = re.compile(r"\[\s+((?:-?[0-9.eE+-]+|null)(?:,\s+(?:-?[0-9.eE+-]+|null))*)\s+\]")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="2,3", help="new held-out seeds")
    ap.add_argument("--check-seeds", default="", help="seeds re-measured against the record "
                    "(1: seed 1's counts reproduced?)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--store", default="/tmp/hfvctl_seedrep")
    ap.add_argument("--only", default="", help="campaign or tune names, comma-separated")
    args = ap.parse_args(argv)
    seeds_new = [int(s) for s in args.seeds.split(",") if s.strip()]
    checks = [int(s) for s in args.check_seeds.split(",") if s.strip()]
    if {0, 1} & set(seeds_new):
        raise ValueError(f"--seeds {args.seeds}: seeds 0 and 1 are the tunes' training and "
                         "held-out seeds, not new ones")
    store = Path(args.store)
    claim_list = claims()
    path = RESULTS / "seed_replication.json"
    state = json.loads(path.read_text()) if path.exists() else {}
    state.update(command="python analysis/seed_replication.py " + " ".join(
        sys.argv[1:] if argv is None else argv), machine=_machine(),
        interval_method=INTERVAL_METHOD, seeds_new=seeds_new, seed_of_record=1,
        training_seed=0)
    state.setdefault("measured", {})
    state.setdefault("invocations", [])
    this = {"command": state["command"], "started": _dt.datetime.now(
        _dt.timezone.utc).isoformat(timespec="seconds"), "group_wall_time_s": {},
        "runs_run": {}}
    state["invocations"].append(this)
    only = {s for s in args.only.split(",") if s}
    t0 = time.perf_counter()
    by_campaign = {}
    for c in claim_list:
        by_campaign.setdefault(c.get("campaign") or c["tune"], []).append(c)

    def record(group: str, seed: int, result: dict) -> None:
        for c in by_campaign[group]:
            if c["kind"] == "campaign":
                m = result[c["controller"]][c["event"]]
                extra = {"stats": result[c["controller"]]["stats"], "store": result["store"]}
            else:
                m, extra = result[c["id"]], {}
            state["measured"].setdefault(c["id"], {})[str(seed)] = {**m, **extra}

    from hfvctl.studies.executor import Executor

    groups = [g for g in list(CAMPAIGNS) + list(TUNES) if not only or g in only]
    # each group on every new seed first (its claims complete early), the checks last
    order = [(g, s) for g in groups for s in seeds_new] + [(g, s) for s in checks
                                                          for g in groups]
    with Executor(args.workers) as ex:
        for group, seed in order:
            t1 = time.perf_counter()
            print(f"[{t1 - t0:7.0f} s] seed {seed}: {group} ...", flush=True)
            if group in CAMPAIGNS:
                result = run_campaign_group(group, seed, store, args.workers)
            else:
                result = run_tune_group(group, seed, store, ex)
            record(group, seed, result)
            this["group_wall_time_s"][f"{group}/seed{seed}"] = time.perf_counter() - t1
            this["runs_run"][f"{group}/seed{seed}"] = result["ran_now"]
            this["wall_time_s"] = time.perf_counter() - t0
            state["wall_time_s"] = sum(i.get("wall_time_s", 0.0) for i in state["invocations"])
            # what the runs cost: the invocations that ran some (a replay runs none)
            state["compute_wall_time_s"] = sum(
                i.get("wall_time_s", 0.0) for i in state["invocations"]
                if isinstance(i["runs_run"], str) or sum(i["runs_run"].values()))
            for c in by_campaign[group]:
                m = state["measured"][c["id"]][str(seed)]
                print(f"    {c['id']:40s} {m['k']:4d}/{m['n']}", flush=True)
            _write(state, claim_list, seeds_new)
    path = _write(state, claim_list, seeds_new)
    st = state["statistics"]
    print(f"{path}: {st['tests']} Fisher tests (Bonferroni)")
    for e in st["claims"].values():
        per = "  ".join(f"s{s} {v['k']}/{v['n']}" for s, v in e["per_seed"].items())
        pooled = e.get("pooled")
        tail = (f"pooled {pooled['k']}/{pooled['n']} [{100 * pooled['interval_95'][0]:.1f}, "
                f"{100 * pooled['interval_95'][1]:.1f}] %  min p_B {e['min_p_bonferroni']:.3g}"
                f"  {e['verdict']}") if pooled else "incomplete"
        print(f"{e['id']:40s} {per}  {tail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
