"""95 % intervals of the headline fractions (issue 26, item 4): the Wilson score interval
against hand-derived values and a second implementation, the campaign summary's intervals
(in memory = from the store, in ``summary.txt``), the tune's tables. No simulation: the
rows are synthetic, so every test runs in well under a second."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from hfvctl.studies.campaign import (
    INTERVAL_METHOD,
    PCT_FIELDS,
    CampaignSpec,
    CampaignStore,
    summarize,
    summarize_store,
    summary_table,
    wilson_interval,
)
from hfvctl.studies.tune import (
    Scores,
    TuneResult,
    TuneSpec,
    before_after_table,
    parse_tunables,
    summary,
)

Z = 1.959963984540054  # the standard normal's 97.5 % quantile


def _wilson_by_hand(k: int, n: int) -> tuple[float, float]:
    """The Wilson score interval from its formula (a second implementation)."""
    p = k / n
    centre = (p + Z ** 2 / (2 * n)) / (1 + Z ** 2 / n)
    half = Z / (1 + Z ** 2 / n) * math.sqrt(p * (1 - p) / n + Z ** 2 / (4 * n ** 2))
    return centre - half, centre + half


# ------------------------------------------------------------------ the interval

def test_wilson_interval_at_the_ends_is_z2_over_n_plus_z2():
    low, high = wilson_interval(0, 200)
    assert low == 0.0
    assert high == pytest.approx(Z ** 2 / (200 + Z ** 2), rel=1e-9)
    assert 100 * high == pytest.approx(1.8845, abs=1e-4)   # not empty at k = 0: 1.88453 %
    low, high = wilson_interval(200, 200)
    assert high == 1.0
    assert low == pytest.approx(200 / (200 + Z ** 2), rel=1e-9)
    assert 100 * low == pytest.approx(98.115, abs=5e-4)


@pytest.mark.parametrize("k, n", [(193, 200), (1, 50), (46, 50), (17, 100), (581, 600)])
def test_wilson_interval_inside_matches_the_formula(k, n):
    low, high = wilson_interval(k, n)
    want = _wilson_by_hand(k, n)
    assert low == pytest.approx(want[0], rel=1e-12)
    assert high == pytest.approx(want[1], rel=1e-12)
    assert low < k / n < high          # it brackets the estimate, asymmetrically near 0 / 1


def test_wilson_interval_193_of_200_by_hand():
    # p = 0.965: centre (0.965 + 0.0096040) / 1.0192079 = 0.956244, half-width 0.026 ...
    low, high = wilson_interval(193, 200)
    assert (round(100 * low, 2), round(100 * high, 2)) == (92.95, 98.29)


def test_a_larger_confidence_widens_the_interval():
    a, b = wilson_interval(90, 100, 0.95), wilson_interval(90, 100, 0.99)
    assert b[0] < a[0] and b[1] > a[1]


@pytest.mark.parametrize("k, n, match", [
    (3, 2, "k = 3"), (-1, 10, "k = -1"), (0, 0, "n = 0"), (1.5, 10, "1.5"),
    (True, 10, "True"), (1, "10", "'10'")])
def test_wilson_interval_refuses_what_is_not_a_proportion(k, n, match):
    with pytest.raises(ValueError, match=match):
        wilson_interval(k, n)


@pytest.mark.parametrize("confidence", [0.0, 1.0, 95, "0.95"])
def test_wilson_interval_refuses_a_confidence_outside_0_1(confidence):
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(5, 10, confidence)


# ------------------------------------------------------------------ the campaign summary

def _rows(n: int = 60, seed: int = 5) -> tuple[CampaignSpec, list[dict]]:
    """Synthetic rows of every status, ties, NaN and inf, two controllers."""
    rng = np.random.default_rng(seed)
    spec = CampaignSpec(n=n, seed=1, t_final=2.0, dispersion="5%")
    rows = []
    for i, c, k in spec.tasks():
        status = ("ok", "ok", "ok", "ok", "diverged", "no_trim", "failed")[int(rng.integers(7))]
        e_v = float(rng.choice([rng.standard_normal() * 1e-3, 0.5, math.nan, math.inf]))
        rows.append({"run": i, "case": c, "controller": k, "status": status, "e_V_final": e_v,
                     "e_h_final": float(rng.standard_normal()),
                     "max_abs_e_h_after_20s": float(rng.uniform(0, 50)),
                     "chattering": bool(rng.integers(3) == 0)})
    return spec, rows


def _in_memory(rows: list[dict]) -> list[dict]:
    return [{**r, "e_V_final": None if math.isnan(r["e_V_final"]) else r["e_V_final"]}
            for r in rows]


def test_every_percentage_has_its_wilson_interval_from_its_count():
    _, rows = _rows()
    s = summarize(_in_memory(rows))
    for key, g in s.items():
        case, ctrl = key.split("/")
        rs = [r for r in rows if r["case"] == case and r["controller"] == ctrl]
        n = len(rs)
        counts = {"pct_ok": sum(r["status"] == "ok" for r in rs),
                  "pct_diverged": sum(r["status"] in ("diverged", "failed") for r in rs),
                  "pct_no_trim": sum(r["status"] == "no_trim" for r in rs),
                  "pct_accurate_velocity": sum(
                      r["status"] == "ok" and abs(r["e_V_final"]) <= 1e-3
                      and not r["chattering"] for r in rs),
                  "pct_chattering": sum(r["chattering"] for r in rs)}
        assert g["interval_method"] == INTERVAL_METHOD == "Wilson score, 95 %"
        assert set(g["interval_95"]) == set(PCT_FIELDS) == set(counts)
        for name, k in counts.items():
            assert g[name] == pytest.approx(100 * k / n, rel=1e-15)
            want = [100 * x for x in _wilson_by_hand(k, n)]
            assert g["interval_95"][name] == pytest.approx(want, rel=1e-12, abs=1e-12)
            low, high = g["interval_95"][name]
            assert low <= g[name] <= high
        assert 0 < counts["pct_chattering"] < n   # the rows exercise an interior case


def test_summarize_and_summarize_store_agree_intervals_included(tmp_path):
    spec, rows = _rows()
    store = CampaignStore(tmp_path / "syn")
    store.open(spec)
    store.write_many([{"row": r, "history": {}} for r in rows])
    try:
        got, want = summarize_store(store), summarize(_in_memory(rows))
    finally:
        store.close()
    assert got.keys() == want.keys() == {"hysteresis/aatc", "hysteresis/catc"}
    for key in got:
        assert got[key]["interval_95"] == want[key]["interval_95"]   # one code path: bitwise
        assert got[key]["interval_method"] == want[key]["interval_method"]
        for name in PCT_FIELDS:
            assert got[key][name] == want[key][name]
    json.dumps(got, allow_nan=False)   # summary.json stays plain JSON: no NaN in an interval


def test_summary_table_shows_each_groups_interval():
    _, rows = _rows()
    s = summarize(_in_memory(rows))
    table = summary_table(s)
    lines = table.splitlines()
    for key, g in s.items():
        i = next(j for j, line in enumerate(lines) if line.startswith(key))
        ci_line = lines[i + 1]   # the group's interval line follows its row
        assert f"95 % Wilson interval, % (n = {g['runs']})" in ci_line
        low, high = g["interval_95"]["pct_chattering"]
        assert f"chat {low:.1f}–{high:.1f}" in ci_line
        low, high = g["interval_95"]["pct_ok"]
        assert f"ok {low:.1f}–{high:.1f}" in ci_line


def test_summary_table_writes_an_empty_count_s_bounds_exactly():
    rows = [{"run": i, "case": "ideal", "controller": "lqr", "status": "ok", "e_V_final": 1e-4,
             "e_h_final": 1e-4, "max_abs_e_h_after_20s": 0.1, "chattering": False}
            for i in range(200)]
    table = summary_table(summarize(rows))
    assert "ok 98.1–100," in table and "div 0–1.9," in table and "chat 0–1.9" in table


def test_summary_table_of_a_summary_without_intervals_still_prints():
    _, rows = _rows()
    s = summarize(_in_memory(rows))
    old = {k: {f: v for f, v in g.items() if f not in ("interval_95", "interval_method")}
           for k, g in s.items()}
    table = summary_table(old)
    assert "Wilson" not in table and len(table.splitlines()) == 1 + len(s)


def test_the_campaign_command_writes_the_intervals_to_summary_txt(tmp_path, monkeypatch):
    import hfvctl.studies.campaign as campaign
    from hfvctl.cli.main import main

    _, rows = _rows(10)
    fake = summarize(_in_memory(rows))
    monkeypatch.setattr(campaign, "run_campaign", lambda *a, **k: fake)
    out = tmp_path / "o"
    assert main(["campaign", "--n", "10", "--no-figures", "--out", str(out)]) == 0
    text = (out / "summary.txt").read_text()
    assert text == summary_table(fake) + "\n"
    assert "95 % Wilson interval, % (n = 10)" in text


# ------------------------------------------------------------------ the tune's tables

def test_scores_carry_the_interval_of_n_meeting():
    s = Scores(True, 193, 200, 0.0, 1.0, 1.0, 0.1)
    assert s.interval_95 == pytest.approx([100 * x for x in _wilson_by_hand(193, 200)],
                                          rel=1e-12)
    assert dataclasses.asdict(s)["interval_95"] == s.interval_95
    none = Scores(False, 0, 200, 1.0, math.nan, 1e9, -1.0)
    assert none.interval_95[0] == 0.0
    assert none.interval_95[1] == pytest.approx(100 * Z ** 2 / (200 + Z ** 2), rel=1e-9)


def _result() -> TuneResult:
    spec = TuneSpec(tunables=parse_tunables({"h": {"k": [0.2, 1.0, "log"]}}), preset="robust",
                    models=2, dispersion="20%", seed=0, t_final=2.0, budget=2,
                    requirements=("envelope",), objective="max(abs(e_V_final))")
    train = [Scores(True, 3, 3, 0.0, 1e-4, 1e-4, 0.2), Scores(False, 2, 3, 0.1, 2e-4, 1e9, -0.1)]
    res = TuneResult(spec, [spec.base, spec.base], train, 0)
    held = {"result": Scores(False, 193, 200, 0.01, 3e-4, 1e9, -0.5),
            "before": Scores(False, 0, 200, 1.0, math.nan, 1e9, -1.0)}
    res.validation = {"training": {"result": dataclasses.asdict(train[0]),
                                   "before": dataclasses.asdict(train[1])},
                      "held_out": {k: dataclasses.asdict(v) for k, v in held.items()},
                      "held_out_seed": 1, "held_out_n": 200}
    return res


def test_before_after_table_shows_the_held_out_interval():
    table = before_after_table(_result())
    lines = table.splitlines()
    assert "95 % interval" in lines[1]
    result = next(line for line in lines if line.startswith("result"))
    before = next(line for line in lines if line.startswith("before"))
    assert "193/200" in result and "93.0–98.3 %" in result
    assert "0/200" in before and "0.0–1.9 %" in before
    assert "3/3" in result and "100.0" not in result   # the training fraction: no interval
    assert "Wilson score" in lines[-2] and "(seed 1)" in lines[-2]


def test_before_after_table_of_a_tune_json_without_intervals_shows_none():
    res = _result()
    held = res.validation["held_out"]
    held["result"] = {k: v for k, v in held["result"].items() if k != "interval_95"}
    held["before"]["interval_95"] = [None, None]      # NaN, as tune.json writes it
    rows = {line.split()[0]: line for line in before_after_table(res).splitlines()[3:5]}
    assert "—" in rows["result"] and "—" in rows["before"] and "193/200" in rows["result"]


def test_before_after_table_without_a_validation_has_no_interval():
    res = _result()
    res.validation = {"training": res.validation["training"]}
    table = before_after_table(res)
    assert "Wilson" not in table
    assert "—" in table.splitlines()[3]   # held-out cells empty


def test_tune_json_holds_the_intervals_as_plain_json():
    s = summary(_result())
    text = json.dumps(s, allow_nan=False)
    held = json.loads(text)["tables"]["held_out"]
    assert held["result"]["interval_95"] == pytest.approx(
        [100 * x for x in _wilson_by_hand(193, 200)], rel=1e-12)
    assert held["before"]["interval_95"][0] == 0.0


# ------------------------------------------------------------------ the seed replication

def _replication() -> dict:
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    return json.loads((root / "analysis" / "results" / "seed_replication.json").read_text())


def test_the_seed_replication_s_statistics_recompute_from_its_counts():
    from scipy.stats import fisher_exact

    st = _replication()["statistics"]
    claims = [c for c in st["claims"].values() if c["complete"]]
    assert len(claims) >= 28 and st["tests"] == 3 * len(claims)   # three seeds, three pairs
    for c in claims:
        per = c["per_seed"]
        assert set(per) == {"1", "2", "3"}
        assert per["1"]["rerun"]["reproduces"], c["id"]           # seed 1 reruns exactly
        k, n = sum(p["k"] for p in per.values()), sum(p["n"] for p in per.values())
        assert (c["pooled"]["k"], c["pooled"]["n"]) == (k, n)
        assert c["pooled"]["interval_95"] == pytest.approx(
            list(_wilson_by_hand(k, n)), rel=1e-9, abs=1e-12)
        for pair, f in c["fisher"].items():
            a, b = pair.split("-")
            want = fisher_exact([[per[a]["k"], per[a]["n"] - per[a]["k"]],
                                 [per[b]["k"], per[b]["n"] - per[b]["k"]]]).pvalue
            assert f["p"] == pytest.approx(want, rel=1e-9)
            assert f["p_bonferroni"] == pytest.approx(min(1.0, want * st["tests"]), rel=1e-9)
        assert c["seeds_agree"] == (c["min_p_bonferroni"] >= 0.05)


def test_the_readme_states_the_robust_claims_per_seed_and_pooled_as_measured():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    text = " ".join(text.split())
    st = _replication()["statistics"]

    def fmt(x):
        return f"{x:.0f}" if x in (0.0, 100.0) else f"{x:.1f}"

    def says(cid):
        c = st["claims"][cid]
        ks = ", ".join(str(c["per_seed"][s]["k"]) for s in ("1", "2", "3"))
        lo, hi = (100 * x for x in c["pooled"]["interval_95"])
        return ks, f"{c['pooled']['k']}/{c['pooled']['n']}, {fmt(lo)}–{fmt(hi)} %"

    for cid in ("robust_L10_aatc_meets_all", "robust_L20_aatc_meets_all",
                "tune_a_margin_stage2_result_L20", "tune_a_margin_stage2_result_L30"):
        per_seed, pooled = says(cid)
        assert per_seed in text and pooled in text, cid
    assert f"Bonferroni over all {st['tests']} tests" in text
    disagree = [c["id"] for c in st["claims"].values() if c["complete"] and not c["seeds_agree"]]
    assert not disagree and "no claim's seeds disagree" in text
