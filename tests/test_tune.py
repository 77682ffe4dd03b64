"""The tuner (issue 17): tunables files, the objective and the cost against hand computations,
the model set against the campaign's own runs, the tuned preset rerun through `simulate`,
reproducibility (serial = pool, rerun replays, resume after SIGKILL with no committed run
again) and bad input. Short horizons: the tuner's logic does not depend on the horizon."""

import json
import math
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from clirun import CLI as _CLI
from clirun import run_cli

from hfvctl.blocks.controllers import PRESETS, load_preset
from hfvctl.studies.tune import (
    INFEASIBLE,
    UNFINISHED,
    Tunable,
    TuneSpec,
    parse_objective,
    parse_tunables,
    score,
    tune,
)

_TUNABLES = {"h": {"k": [0.2, 1.0, "log"]}, "gamma": {"ki": [0.0, 20.0]}}
# 2 s runs of `robust` at L = 20 %; |e_h(2 s)| is 0.1-0.6 ft there, so the bound separates
_SMALL = dict(tunables=parse_tunables(_TUNABLES), preset="robust", models=2, dispersion="20%",
              seed=3, t_final=2.0, budget=6, popsize=3,
              requirements=("envelope", "abs(e_h_final) <= 0.5"),
              objective="max(abs(e_V_final))")


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def _rows(out, study="tune"):
    from hfvctl.studies.store import Store

    with Store(out / "store.sqlite") as st:
        return _strip(st.rows(study))


# ------------------------------------------------------------------ tunables

def test_log_and_linear_ranges_map_the_unit_box_by_hand():
    t = Tunable("h.k", 0.05, 2.0, "log")
    assert t.value(0.0) == pytest.approx(0.05, rel=1e-15)
    assert t.value(1.0) == pytest.approx(2.0, rel=1e-15)
    assert t.value(0.5) == pytest.approx(math.sqrt(0.05 * 2.0), rel=1e-14)  # geometric mean
    lin = Tunable("V.ki", 0.0, 40.0)
    assert lin.value(0.25) == 10.0
    for v in (0.05, 0.2, 1.3, 2.0):
        assert t.value(t.unit(v)) == pytest.approx(v, rel=1e-14)
    assert t.get(PRESETS["robust"]) == 0.5 and lin.get(PRESETS["robust"]) == 15.0


def test_a_tunables_file_reads_dotted_keys_and_writes_back(tmp_path):
    from hfvctl.studies.tune import load_tunables, tunables_to_toml

    path = tmp_path / "t.toml"
    path.write_text('h.k = [0.05, 2.0, "log"]\nV.ki = [0, 40]\niota0 = [0.01, 1.0, "log"]\n')
    tun = load_tunables(path)
    assert [(t.field, t.low, t.high, t.scale) for t in tun] == [
        ("h.k", 0.05, 2.0, "log"), ("V.ki", 0.0, 40.0, "lin"), ("iota0", 0.01, 1.0, "log")]
    path.write_text(tunables_to_toml(tun))
    assert load_tunables(path) == tun


@pytest.mark.parametrize("data, words", [
    ({"h": {"kk": [0.1, 1.0]}}, "unknown tunable field 'h.kk'"),
    ({"x": {"k": [0.1, 1.0]}}, "unknown stage [x]"),
    ({"h": {"k": [1.0, 1.0]}}, "low < high"),
    ({"h": {"k": [2.0, 1.0]}}, "low < high"),
    ({"V": {"ki": [0.0, 1.0, "log"]}}, "above 0"),
    ({"V": {"ki": [-1.0, 1.0, "log"]}}, "above 0"),
    ({"h": {"k": [0.1, "big"]}}, "finite number"),
    ({"h": {"k": 0.3}}, "a range is [low, high]"),
    ({"h": {"k": [0.1, 1.0, "exp"]}}, "unknown scale"),
    ({}, "no tunables"),
])
def test_bad_tunables_name_the_field(data, words):
    with pytest.raises(ValueError) as exc:
        parse_tunables(data, "t.toml")
    assert words in str(exc.value) and "t.toml" in str(exc.value)


def test_a_base_value_outside_its_range_is_refused():
    with pytest.raises(ValueError, match="base preset's value 0.5 lies outside"):
        TuneSpec(**{**_SMALL, "tunables": parse_tunables({"h": {"k": [1.0, 2.0]}})})


# ------------------------------------------------------------------ objective and cost

def test_the_objective_aggregates_like_numpy():
    rng = np.random.default_rng(0)
    rows = [{"max_abs_e_h_after_20s": float(v), "e_V_final": float(-v)}
            for v in rng.random(17)]
    vals = np.array([r["max_abs_e_h_after_20s"] for r in rows])
    rhos = list(rng.normal(size=17))
    assert parse_objective("p95(max_abs_e_h_after_20s)").value(rows, rhos) == \
        pytest.approx(np.percentile(vals, 95), rel=1e-15)
    assert parse_objective("median(abs(e_V_final))").value(rows, rhos) == \
        pytest.approx(np.median(vals), rel=1e-15)
    assert parse_objective("mean(e_V_final)").value(rows, rhos) == \
        pytest.approx(-vals.mean(), rel=1e-14)
    o = parse_objective("maximize min(rho)")
    assert o.maximize and o.value(rows, rhos) == min(rhos)
    rows[3]["max_abs_e_h_after_20s"] = math.nan
    assert math.isnan(parse_objective("mean(max_abs_e_h_after_20s)").value(rows, rhos))


@pytest.mark.parametrize("text, words", [
    ("p95(max_abs_e_q_after_20s)", "unknown metric"),
    ("p195(e_V_final)", "percentile"),
    ("average(e_V_final)", "expected"),
    ("p95 e_V_final", "expected"),
])
def test_bad_objectives_are_refused(text, words):
    spec = TuneSpec(**_SMALL)
    with pytest.raises(ValueError, match=words):
        parse_objective(text, spec.campaign(0).columns())


def test_the_cost_puts_every_feasible_candidate_first():
    spec = TuneSpec(**_SMALL)   # objective: max |e_V_final|

    def rows(rhos, ev):
        return [{"rho": r, "e_V_final": e} for r, e in zip(rhos, ev)]

    feasible = score(spec, rows([0.2, 0.5, 0.1], [1e-3, -4e-3, 2e-3]))
    assert feasible.feasible and feasible.cost == pytest.approx(4e-3, rel=1e-15)
    assert feasible.violation == 0.0 and feasible.n_meeting == 3
    worse = score(spec, rows([0.2, -0.5, -3.0], [1e-9, 1e-9, 1e-9]))
    # by hand: mean of log(1 + max(0, -rho)) over the three models
    assert worse.violation == pytest.approx((math.log(1.5) + math.log(4.0)) / 3, rel=1e-14)
    assert worse.cost == pytest.approx(INFEASIBLE + worse.violation, rel=1e-15)
    assert not worse.feasible and worse.n_meeting == 1 and worse.worst_rho == -3.0
    less = score(spec, rows([0.2, -0.5, 0.1], [1.0, 1.0, 1.0]))
    assert feasible.cost < less.cost < worse.cost
    nan = score(spec, rows([0.2, 0.1, float("nan")], [0.0, 0.0, 0.0]))
    assert not nan.feasible and nan.violation == pytest.approx(math.log(2.0) / 3)
    # a run that diverged (its robustness its envelope value, -0.9) ranks behind one that
    # finished and missed a bound a thousandfold
    diverged = rows([0.2, -0.9, 0.1], [0.0, 0.0, 0.0])
    diverged[1]["status"] = "diverged"
    far = score(spec, rows([0.2, -1000.0, 0.1], [0.0, 0.0, 0.0]))
    d = score(spec, diverged)
    assert d.violation == pytest.approx((UNFINISHED + 0.9) / 3, rel=1e-14)
    assert far.violation == pytest.approx(math.log(1001.0) / 3, rel=1e-14)
    assert far.cost < d.cost


# ------------------------------------------------------------------ runs

def test_the_model_set_is_the_campaigns_runs_and_validation_equals_a_campaign(tmp_path):
    from hfvctl.studies.campaign import CampaignSpec, CampaignStore, run_campaign

    spec = TuneSpec(**_SMALL)
    res = tune(spec, tmp_path / "t", validation=3, validation_seed=7)
    assert len(res.designs) == spec.budget and res.designs[0] == spec.base
    rows = _rows(tmp_path / "t")
    assert len(rows) == spec.budget * spec.n_models
    # dispersed model i is sample i of a campaign with the tune's seed; the nominal is nominal
    camp = CampaignSpec(n=2, seed=3, controllers=("aatc",), dispersion="20%")
    for r in rows[:spec.n_models]:
        if r["model_kind"] == "sample":
            want = camp.sample(r["run"], "hysteresis").columns()
        else:
            want = camp.dispersion.sample_at(np.zeros(len(camp.dispersion.dispersions)),
                                             actuator_case="hysteresis").columns()
        for k, v in want.items():
            assert r[k] == pytest.approx(v, rel=1e-15), k
    # the held-out rows are `hfvctl campaign --seed 7` with the tuned preset, run by run
    ref = CampaignSpec(n=3, seed=7, controllers=("aatc",), preset=res.best, dispersion="20%",
                       t_final=2.0)
    run_campaign(ref, tmp_path / "c")
    camp_rows = [r["row"] for r in CampaignStore(tmp_path / "c").load()]
    held = _rows(tmp_path / "t", "validate-result")
    assert len(held) == 3
    for h, c in zip(held, sorted(camp_rows, key=lambda r: r["run"])):
        for k in ("e_V_final", "e_h_final", "envelope_margin", "rhs_evaluations",
                  "param.c_e", "delta_e.jumps"):
            assert h[k] == pytest.approx(c[k], rel=1e-9, abs=1e-300), k
    s = res.validation["held_out"]["result"]
    # the score recomputed by hand from the stored rows
    rho = [min((0.5 - abs(r["e_h_final"])) / 0.5, r["envelope_margin"]) for r in held]
    assert s["n_meeting"] == sum(v >= 0 for v in rho)
    assert s["objective"] == pytest.approx(max(abs(r["e_V_final"]) for r in held), rel=1e-12)


def test_each_candidates_cost_recomputes_from_its_rows(tmp_path):
    spec = TuneSpec(**_SMALL)
    res = tune(spec, tmp_path / "t")
    rows = _rows(tmp_path / "t")
    m = spec.n_models
    for e in range(spec.budget):
        mine = rows[e * m:(e + 1) * m]
        assert all(r["evaluation"] == e for r in mine)
        assert all(r["status"] == "ok" for r in mine)   # 2 s of `robust`: none diverges
        rho = [min((0.5 - abs(r["e_h_final"])) / 0.5, r["envelope_margin"]) for r in mine]
        assert [r["rho"] for r in mine] == pytest.approx(rho, rel=1e-12)
        if min(rho) >= 0:
            want = max(abs(r["e_V_final"]) for r in mine)
        else:
            want = INFEASIBLE + np.mean([math.log1p(max(0.0, -v)) for v in rho])
        assert res.scores[e].cost == pytest.approx(want, rel=1e-12)
        # the candidate's gains inside their ranges, as stored
        for t in spec.tunables:
            assert t.low <= mine[0][f"x.{t.field}"] <= t.high
    assert res.best_index == int(np.argmin([s.cost for s in res.scores]))


def test_serial_and_two_workers_give_the_same_tune_and_a_rerun_runs_nothing(tmp_path):
    spec = TuneSpec(**_SMALL)
    a = tune(spec, tmp_path / "a")
    b = tune(spec, tmp_path / "b", workers=2)
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    np.random.seed(5)
    before = np.random.get_state()[1].copy()
    again = tune(spec, tmp_path / "a")
    assert again.ran == 0 and [s.cost for s in again.scores] == [s.cost for s in a.scores]
    assert np.array_equal(np.random.get_state()[1], before)   # pycma's draws are its own
    assert b.best == a.best
    # a larger budget continues the same sequence in the same store
    more = tune(TuneSpec(**{**_SMALL, "budget": 9}), tmp_path / "a")
    assert more.ran == 3 * spec.n_models and more.designs[:6] == a.designs
    with pytest.raises(ValueError, match="holds a different tune"):
        tune(TuneSpec(**{**_SMALL, "seed": 4}), tmp_path / "a")


def test_the_tuned_preset_file_reruns_through_simulate_to_the_stored_numbers(tmp_path):
    out = tmp_path / "t"
    (tmp_path / "tun.toml").write_text('h.k = [0.2, 1.0, "log"]\ngamma.ki = [0, 20]\n')
    args = ["tune", "--tunables", str(tmp_path / "tun.toml"), "--preset", "robust",
            "--models", "1", "--dispersion", "20%", "--seed", "3", "--t-final", "2",
            "--budget", "4", "--popsize", "3", "--require", "envelope",
            "--objective", "max(abs(e_h_final))", "--validate", "0", "--workers", "1",
            "--out", str(out)]
    proc = run_cli(args)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "tune.json").read_text())
    best = summary["best_evaluation"]
    design = load_preset(out / "tuned_preset.toml")
    assert design.h.k == pytest.approx(summary["tuned"]["h.k"], rel=1e-15)
    nominal = [r for r in _rows(out) if r["evaluation"] == best and r["model_kind"] ==
               "nominal"][0]
    from hfvctl.studies.campaign import CampaignSpec

    seed = CampaignSpec(n=1, seed=3).scenario(nominal["run"], "hysteresis", "aatc").seed
    sim = run_cli(["simulate", "--case", "hysteresis", "--preset",
                                 str(out / "tuned_preset.toml"), "--t-final", "2",
                                 "--seed", str(seed), "--no-figures", "--out",
                                 str(tmp_path / "sim")])
    assert sim.returncode == 0, sim.stderr
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert m["e_h"]["final"] == pytest.approx(nominal["e_h_final"], rel=1e-9)
    assert m["e_V"]["final"] == pytest.approx(nominal["e_V_final"], rel=1e-9)
    # the scenario file simulate wrote holds the preset's contents: it reruns alone
    (out / "tuned_preset.toml").unlink()
    again = run_cli(["simulate", "--scenario", str(tmp_path / "sim" /
                                                                 "scenario.toml"),
                                   "--no-figures", "--out", str(tmp_path / "sim2")])
    assert again.returncode == 0, again.stderr
    m2 = json.loads((tmp_path / "sim2" / "metrics.json").read_text())
    assert m2["e_h"]["final"] == m["e_h"]["final"] and m2["e_V"]["final"] == m["e_V"]["final"]
    for p in ("convergence.png", "evaluations.csv", "table.txt"):
        assert (out / p).exists(), p
    assert summary["stability"]["with_integrals_and_servo"]["stable"] in (True, False)
    assert "linear part at trim" in proc.stdout


@pytest.mark.slow
def test_sigkill_then_rerun_runs_no_committed_model_run_again(tmp_path):
    (tmp_path / "tun.toml").write_text('h.k = [0.2, 1.0, "log"]\ngamma.ki = [0, 20]\n')
    args = ["tune", "--tunables", str(tmp_path / "tun.toml"), "--preset", "robust",
            "--models", "3", "--dispersion", "20%", "--seed", "3", "--t-final", "3",
            "--budget", "12", "--popsize", "4", "--require", "envelope",
            "--objective", "max(abs(e_h_final))", "--validate", "0", "--workers", "1",
            "--no-figures"]
    ref = run_cli(args + ["--out", str(tmp_path / "ref")])
    assert ref.returncode == 0, ref.stderr
    from hfvctl.studies.store import Store

    total = 12 * 4
    out = tmp_path / "k"
    proc = subprocess.Popen(_CLI + args + ["--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline, committed = time.monotonic() + 600, 0
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "store.sqlite").exists():
            with Store(out / "store.sqlite") as st:
                if st.study_spec("tune") is not None:
                    committed = st.count("tune")
            if committed >= 18:   # inside the second generation
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the tune finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with Store(out / "store.sqlite") as st:
        committed = st.count("tune")
    assert 18 <= committed < total
    again = run_cli(args + ["--out", str(out)])
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "tune.json").read_text())["ran_now"] == total - committed
    assert _rows(out) == _rows(tmp_path / "ref")


@pytest.mark.parametrize("tunables, flags, words", [
    ('h.kk = [0.1, 1.0]', [], "unknown tunable field 'h.kk'"),
    ('h.k = [1.0, 0.5]', [], "low < high"),
    ('V.ki = [0, 10, "log"]', [], "above 0"),
    ('h.k = [0.1, 1.0]\nh.k = [0.2, 2.0]', [], "t.toml"),
    ('h.k = [0.1, 1.0]', ["--objective", "p95(nothing)"], "unknown metric"),
    ('h.k = [0.1, 1.0]', ["--require", "abs(e_V_final) <= nan"], "positive finite"),
    ('h.k = [0.1, 1.0]', ["--budget", "0"], "--budget"),
    ('h.k = [0.1, 1.0]', ["--validation-seed", "0"], "--validation-seed"),
    ('h.k = [0.1, 1.0]', ["--objective", "p95(max_abs_e_h_after_20s)", "--t-final", "5"],
     "beyond 20 s"),
    ('h.k = [0.1, 1.0]', ["--preset", "nosuch"], "nosuch"),
    ('h.k = [0.1, 1.0]', ["--min-disk-margin", "nan"], "min_disk_margin"),
    ('h.k = [0.1, 1.0]', ["--min-disk-margin", "0.5", "--controller", "catc"], "'aatc'"),
])
def test_bad_tune_input_exits_2_with_one_line_and_writes_nothing(tmp_path, tunables, flags,
                                                                 words):
    (tmp_path / "t.toml").write_text(tunables + "\n")
    out = tmp_path / "o"
    base = ["tune", "--tunables", str(tmp_path / "t.toml"), "--preset", "robust",
            "--t-final", "30", "--out", str(out)]
    proc = run_cli(base + flags)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[-1], proc.stderr
    assert not out.exists()


def test_worst_samples_join_the_model_set_in_dispersion_order(tmp_path):
    from hfvctl.studies.dispersions import spec_at_level
    from hfvctl.studies.tune import worst_variates

    disp = spec_at_level(0.2)
    fields = [d.field for d in disp.dispersions]
    path = tmp_path / "worstcase.json"
    path.write_text(json.dumps({"variates": {fields[2]: 0.7, fields[0]: -1.0}}))
    z = worst_variates(path, disp)
    assert z[0] == -1.0 and z[2] == 0.7 and sum(v != 0 for v in z) == 2
    spec = TuneSpec(**{**_SMALL, "worst": (z,)})
    kinds = [(run, kind) for run, kind, _ in spec.model_set()]
    assert kinds == [(2, "nominal"), (0, "sample"), (1, "sample"), (3, "worst")]
    assert spec.model_set()[-1][2] == z and spec.n_models == 4
    path.write_text(json.dumps({"variates": {"nosuch": 1.0}}))
    with pytest.raises(ValueError, match="nosuch"):
        worst_variates(path, disp)
    with pytest.raises(ValueError, match="finite variates"):
        TuneSpec(**{**_SMALL, "worst": ((0.0, 1.0),)})


@pytest.mark.slow
def test_a_tune_on_a_dask_local_cluster_gives_the_serial_rows(tmp_path):
    spec = TuneSpec(**{**_SMALL, "budget": 4})
    serial = tune(spec, tmp_path / "s", workers=1)
    dask = tune(spec, tmp_path / "d", workers=2, scheduler="local")
    assert _rows(tmp_path / "d") == _rows(tmp_path / "s")
    assert dask.ran == spec.budget * spec.n_models and dask.best == serial.best


def test_the_random_baseline_draws_the_unit_box_from_its_own_seeded_generator(tmp_path):
    spec = TuneSpec(**{**_SMALL, "budget": 5, "optimiser": "random"})
    res = tune(spec, tmp_path / "r")
    u = np.random.default_rng([spec.seed, 2]).random((3, 2))   # popsize 3, 2 tunables
    for design, ui in zip(res.designs[1:], u):
        assert design.h.k == pytest.approx(0.2 * 5.0 ** ui[0], rel=1e-13)   # log [0.2, 1]
        assert design.gamma.ki == pytest.approx(20.0 * ui[1], rel=1e-13)
    assert len(res.designs) == 5 and res.designs[0] == spec.base


# ------------------------------------------------------------------ margin requirement

def _disk_margin_by_hand(L) -> float:
    """Symmetric disk margin from the definition: α = 1 / max_ω |S − 1/2| = 2 / max |S − T|
    (S = 1/(1 + L), T = L/(1 + L)), on a dense log grid (python-control not involved)."""
    w = np.logspace(-4, 3, 20000)
    A, B, C, D = (np.asarray(m) for m in (L.A, L.B, L.C, L.D))
    eye = np.eye(A.shape[0])
    lw = np.array([(C @ np.linalg.solve(1j * x * eye - A, B) + D)[0, 0] for x in w])
    s = 1.0 / (1.0 + lw)
    return float(1.0 / np.max(np.abs(s - 0.5)))


def test_the_disk_margin_requirement_is_robust_s_margins_counted_on_the_nominal(tmp_path):
    from hfvctl.loop.stability import design_margins

    loops = design_margins("robust")
    # the margins the requirement reads, against the definition (grid: 0.5 % agreement)
    alpha = {k: _disk_margin_by_hand(m.loop_transfer) for k, m in loops.items()}
    for k, m in loops.items():
        assert m.disk_margin == pytest.approx(alpha[k], rel=5e-3), k
    smallest = min(alpha.values())   # robust: 0.66, the Φ loop
    assert 0.5 < smallest < 1.0
    for bound, out in ((0.5, tmp_path / "met"), (1.0, tmp_path / "missed")):
        spec = TuneSpec(**{**_SMALL, "budget": 1, "min_disk_margin": bound})
        res = tune(spec, out)
        rows = _rows(out)
        nominal = [r for r in rows if r["model_kind"] == "nominal"]
        assert len(nominal) == 1 and len(rows) == spec.n_models
        (nom,) = nominal
        assert nom["rho_margin"] == pytest.approx((smallest - bound) / bound, rel=5e-3)
        for k in alpha:
            assert nom[f"disk_margin.{k}"] == pytest.approx(alpha[k], rel=5e-3)
        # the margin joins the nominal's ρ; the samples carry none
        assert nom["rho"] == min(nom["rho_margin"], nom["rho_1"], nom["rho_2"])
        for r in rows:
            if r is not nom:
                assert r["rho_margin"] is None and r["rho"] == min(r["rho_1"], r["rho_2"])
        # the nominal meets the simulated bounds, so the margin alone decides its pass
        assert min(nom["rho_1"], nom["rho_2"]) >= 0 and (nom["rho"] >= 0) == (bound == 0.5)
        assert res.scores[0].n_meeting == sum(r["rho"] >= 0 for r in rows)
    # another bound is another tune
    with pytest.raises(ValueError, match="holds a different tune"):
        tune(TuneSpec(**{**_SMALL, "budget": 1, "min_disk_margin": 0.6}), tmp_path / "met")


@pytest.mark.parametrize("value, words", [
    (float("nan"), "min_disk_margin"), (-0.1, "[0, 2)"), (2.0, "[0, 2)"), (True, "number")])
def test_bad_disk_margin_bounds_are_refused(value, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        TuneSpec(**{**_SMALL, "min_disk_margin": value})
    with pytest.raises(ValueError, match="controller 'aatc'"):
        TuneSpec(**{**_SMALL, "min_disk_margin": 0.6, "controller": "catc"})
