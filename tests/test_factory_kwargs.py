"""Keyword arguments of a controller factory of your own (issue 17): ``f(design_params,
design_trim, **kwargs)`` in runs, scenario and campaign files, the CLI, and the tuner's
``kw.NAME`` tunables. The oracle is the built-in law: ``userblocks.blocks:aatc_gains`` sets
the tuned preset's ``h.k`` and ``V.k`` from its keyword arguments, so every run (and every
tune) over them must equal the built-in one with those preset fields."""

import json
import re
import subprocess

import numpy as np
import pytest
from clirun import CLI as _CLI
from clirun import run_cli
from userblocks import ENV

from hfvctl.blocks.controllers import PRESETS
from hfvctl.sim.scenario_file import scenario_from_toml, scenario_to_toml
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.studies.campaign import CampaignSpec
from hfvctl.studies.tune import (
    FactoryDesign,
    TuneSpec,
    nominal_scenario,
    parse_tunables,
    tunables_to_toml,
    tune,
)

FACTORY = "userblocks.blocks:aatc_gains"

_ENV = ENV  # the CLI subprocesses import userblocks


def _cli(args, **kw):
    return subprocess.run(_CLI + args, capture_output=True, text=True, env=_ENV,
                          timeout=600, **kw)


def _one_line(proc, words):
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and words in lines[0], proc.stderr


# ------------------------------------------------------------------ runs and files

def test_a_keyword_argument_reaches_the_factory_and_equals_the_field_it_sets():
    sc = Scenario(case="hysteresis", t_final=10.0)
    builtin = run(sc.replace(design=PRESETS["tuned"].replace(h__k=0.6)))
    mine = run(sc.replace(controller=FACTORY, controller_kwargs={"h_k": 0.6}))
    default = run(sc.replace(controller=FACTORY))
    assert mine.ok and builtin.ok and mine.backend == "compiled"
    for name in ("e_h", "delta_e_cmd", "Phi_cmd"):
        span = np.ptp(builtin[name])
        # same equations on the same compiled path: equal to rounding
        assert np.max(np.abs(mine[name] - builtin[name])) <= 1e-9 * span, name
    # and the argument moved the run: h.k 0.6 against the factory's default 0.2
    assert np.max(np.abs(default["e_h"] - mine["e_h"])) > 0.1 * np.ptp(mine["e_h"])


def test_keyword_arguments_travel_in_scenario_and_campaign_files():
    sc = Scenario(case="hysteresis", controller=FACTORY,
                  controller_kwargs={"h_k": 0.35, "label": "mine", "V_k": 2})
    back = scenario_from_toml(scenario_to_toml(sc))
    assert back == sc and back.controller_kwargs == {"h_k": 0.35, "label": "mine", "V_k": 2}
    assert back != sc.replace(controller_kwargs={"h_k": 0.36, "label": "mine", "V_k": 2})
    spec = CampaignSpec(n=2, controllers=("aatc", FACTORY),
                        controller_kwargs={FACTORY: {"h_k": 0.35}})
    again = CampaignSpec.from_toml(spec.to_toml())
    assert again == spec and '[controller_kwargs."userblocks.blocks:aatc_gains"]' in \
        spec.to_toml()
    # only the factory's runs get them
    assert spec.scenario(1, "hysteresis", FACTORY).controller_kwargs == {"h_k": 0.35}
    assert spec.scenario(1, "hysteresis", "aatc").controller_kwargs is None
    # a campaign without them writes no table: older campaign.toml files still match
    assert "controller_kwargs" not in CampaignSpec(n=2, controllers=("aatc",)).to_toml()


@pytest.mark.parametrize("make, words", [
    (lambda: Scenario(controller=FACTORY, controller_kwargs={"h_k": float("nan")}),
     "h_k must be finite"),
    (lambda: Scenario(controller=FACTORY, controller_kwargs={"h-k": 0.3}),
     "'h-k' is not a keyword argument name"),
    (lambda: Scenario(controller=FACTORY, controller_kwargs={"h_k": [0.3]}),
     "h_k = [0.3]; a value is a number"),
    (lambda: Scenario(controller="aatc", controller_kwargs={"h_k": 0.3}), "'aatc' takes none"),
    (lambda: Scenario(controller="lqr", controller_kwargs={"h_k": 0.3}), "'lqr' takes none"),
    (lambda: CampaignSpec(n=1, controllers=("aatc",), controller_kwargs={FACTORY: {"h_k": 1}}),
     "which the campaign does not run"),
    (lambda: run(Scenario(controller=FACTORY, controller_kwargs={"hk": 0.3}, t_final=1.0)),
     "unexpected keyword argument 'hk'"),
    (lambda: run(Scenario(controller="userblocks.blocks:aatc_again",
                          controller_kwargs={"h_k": 0.3}, t_final=1.0)),
     "unexpected keyword argument 'h_k'"),
])
def test_bad_keyword_arguments_are_refused_naming_them(make, words):
    with pytest.raises(ValueError) as exc:
        make()
    assert words in str(exc.value)


def test_a_system_given_as_an_object_takes_no_keyword_arguments():
    from userblocks.blocks import aatc_again

    from hfvctl.loop.closedloop import ClosedLoopSpec

    system = ClosedLoopSpec(controller=FACTORY).controller_system
    assert ClosedLoopSpec(controller=aatc_again,
                          controller_kwargs={}).controller_system.nstates == system.nstates
    with pytest.raises(ValueError, match="is a system, not a factory"):
        _ = ClosedLoopSpec(controller=system, controller_kwargs={"h_k": 0.3}).controller_system


def test_simulate_flags_and_the_scenario_file_rerun_to_the_same_numbers(tmp_path):
    first = _cli(["simulate", "--case", "hysteresis", "--controller", FACTORY,
                  "--controller-kwarg", "h_k=0.6", "--controller-kwarg", "label=\"x\"",
                  "--t-final", "5", "--no-figures", "--out", str(tmp_path / "a")])
    assert first.returncode == 0, first.stderr
    text = (tmp_path / "a" / "scenario.toml").read_text()
    assert "[controller_kwargs]\nh_k = 0.6\nlabel = \"x\"" in text
    # the file names code: refused unless the user names it too
    refused = run_cli(["simulate", "--scenario", str(tmp_path / "a" / "scenario.toml"),
                       "--no-figures", "--out", str(tmp_path / "b")])
    _one_line(refused, "names code to import")
    # in this process: the file reruns to the numbers of another process
    again = run_cli(["simulate", "--scenario", str(tmp_path / "a" / "scenario.toml"),
                     "--controller", FACTORY, "--no-figures", "--out", str(tmp_path / "b")])
    assert again.returncode == 0, again.stderr
    m1, m2 = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in "ab")
    assert m1["e_h"] == m2["e_h"] and m1["e_V"] == m2["e_V"]
    builtin = run(Scenario(case="hysteresis", t_final=5.0,
                           design=PRESETS["tuned"].replace(h__k=0.6)))
    assert m1["e_h"]["final"] == pytest.approx(float(builtin["e_h"][-1]), rel=1e-9)


@pytest.mark.parametrize("args, words", [
    (["simulate", "--controller-kwarg", "h_k=0.3"], "'aatc' takes none"),
    (["simulate", "--controller-kwarg", "h_k"], "expected NAME=VALUE"),
    (["simulate", "--controller", FACTORY, "--controller-kwarg", "h_k=nan"], "h_k must be finite"),
    (["campaign", "--n", "1", "--controller-kwarg", "h_k=0.3"], "exactly one factory"),
    (["campaign", "--n", "1", "--controllers", f"{FACTORY},userblocks.blocks:aatc_again",
      "--controller-kwarg", "h_k=0.3"], "exactly one factory"),
])
def test_bad_keyword_argument_flags_are_one_line_exit_2(tmp_path, args, words):
    proc = run_cli(args + ["--t-final", "1", "--no-figures", "--out", str(tmp_path / "o")])
    _one_line(proc, words)


def test_a_campaign_stores_the_keyword_arguments_and_refuses_other_ones_on_resume(tmp_path):
    base = ["campaign", "--n", "2", "--controllers", FACTORY, "--t-final", "1",
            "--workers", "1", "--no-figures", "--out", str(tmp_path / "c")]
    first = _cli(base + ["--controller-kwarg", "h_k=0.5"])
    assert first.returncode == 0, first.stderr
    stored = CampaignSpec.from_toml((tmp_path / "c" / "campaign.toml").read_text())
    assert stored.controller_kwargs == {FACTORY: {"h_k": 0.5}}
    rows = list(__import__("csv").DictReader(open(tmp_path / "c" / "runs.csv")))
    sc = stored.scenario(1, "hysteresis", FACTORY)
    assert float(rows[1]["e_h_final"]) == pytest.approx(float(run(sc)["e_h"][-1]), rel=1e-9)
    other = _cli(base + ["--controller-kwarg", "h_k=0.6"])
    assert other.returncode == 2 and "campaign" in other.stderr


# ------------------------------------------------------------------ the tuner

_KW = parse_tunables({"kw": {"h_k": [0.05, 2.0, "log"], "V_k": [0.2, 5.0, "log"]}})
_FIELDS = parse_tunables({"h": {"k": [0.05, 2.0, "log"]}, "V": {"k": [0.2, 5.0, "log"]}})
_COMMON = dict(models=2, dispersion="20%", seed=3, t_final=3.0, budget=5, popsize=4,
               requirements=("envelope", "abs(e_h_final) <= 30"),
               objective="max(abs(e_h_final))")


def _rows(out, study="tune"):
    from hfvctl.studies.store import Store

    with Store(out / "store.sqlite") as st:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in st.rows(study)]


def test_a_tune_of_keyword_arguments_is_the_tune_of_the_preset_fields_they_set(tmp_path):
    mine = TuneSpec(tunables=_KW, controller=FACTORY,
                    controller_kwargs={"h_k": 0.2, "V_k": 1.0, "label": "m"}, **_COMMON)
    ref = TuneSpec(tunables=_FIELDS, preset="tuned", **_COMMON)
    assert isinstance(mine.base, FactoryDesign)
    np.testing.assert_array_equal(mine.start(), ref.start())
    a = tune(mine, tmp_path / "kw", validation=2, compare=["robust"])
    b = tune(ref, tmp_path / "preset", validation=2, compare=["robust"])
    # the same costs, so CMA-ES proposes the same candidates throughout
    np.testing.assert_allclose(a.costs, b.costs, rtol=1e-9)
    names = {"h.k": "kw.h_k", "V.k": "kw.V_k"}
    for i in range(mine.budget):
        assert a.values(i) == {names[k]: v for k, v in b.values(i).items()}
    assert a.best.kwargs["label"] == "m"   # the fixed argument stays with every candidate
    for label in ("result", "before", "robust"):
        sa, sb = a.validation["held_out"][label], b.validation["held_out"][label]
        assert sa["objective"] == pytest.approx(sb["objective"], rel=1e-9), label
    # rows: the factory's name as controller; the preset compared beside it has no kw field
    rows = _rows(tmp_path / "kw")
    assert {r["controller"] for r in rows} == {FACTORY}
    robust = _rows(tmp_path / "kw", "train-robust")
    assert {r["controller"] for r in robust} == {"aatc"}
    assert all(r["x.kw.h_k"] is None for r in robust)   # NaN is stored as NULL
    # a rerun replays the store, including the preset rows without the field
    assert tune(mine, tmp_path / "kw", validation=2, compare=["robust"]).ran == 0


def test_the_tuned_scenario_reruns_through_simulate_to_the_nominal_row(tmp_path):
    out = tmp_path / "t"
    (tmp_path / "tun.toml").write_text('[kw]\nh_k = [0.05, 2.0, "log"]\nV_k = [0.2, 5.0]\n')
    args = ["tune", "--tunables", str(tmp_path / "tun.toml"), "--controller", FACTORY,
            "--controller-kwarg", "V_k=1", "--models", "1", "--seed", "3", "--t-final", "2",
            "--budget", "4", "--popsize", "3", "--require", "envelope",
            "--objective", "max(abs(e_h_final))", "--validate", "0", "--workers", "2",
            "--no-figures", "--out", str(out)]
    proc = _cli(args)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "tune.json").read_text())
    # h_k had no start value: the centre of its log range
    assert summary["before"]["kw.h_k"] == pytest.approx((0.05 * 2.0) ** 0.5, rel=1e-12)
    assert summary["design"]["controller"] == FACTORY
    assert summary["design"]["controller_kwargs"]["h_k"] == summary["tuned"]["kw.h_k"]
    nominal = [r for r in _rows(out) if r["evaluation"] == summary["best_evaluation"]
               and r["model_kind"] == "nominal"][0]
    refused = run_cli(["simulate", "--scenario", str(out / "tuned_scenario.toml"),
                    "--no-figures", "--out", str(tmp_path / "s")])
    _one_line(refused, "names code to import")
    sim = run_cli(["simulate", "--scenario", str(out / "tuned_scenario.toml"), "--controller",
                FACTORY, "--no-figures", "--out", str(tmp_path / "s")])
    assert sim.returncode == 0, sim.stderr
    m = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert m["e_h"]["final"] == pytest.approx(nominal["e_h_final"], rel=1e-9)
    assert m["e_V"]["final"] == pytest.approx(nominal["e_V_final"], rel=1e-9)
    # the tuned factory's linear margins, and the command that prints them again
    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.loop.stability import closed_loop_margins

    want = closed_loop_margins(ClosedLoopSpec(controller=FACTORY,
                                              controller_kwargs=summary["design"]
                                              ["controller_kwargs"]))
    got = summary["stability"]["margins"]
    assert got["delta_e"]["disk_margin"] == pytest.approx(want["delta_e"].disk_margin,
                                                          rel=1e-12)
    import shlex

    again_margins = run_cli(shlex.split(summary["stability_command"])[1:] + ["--json"])
    assert again_margins.returncode == 0, again_margins.stderr
    printed = json.loads(again_margins.stdout)["margins"]
    for loop in ("delta_e", "Phi"):
        assert printed[loop]["disk_margin"] == pytest.approx(got[loop]["disk_margin"],
                                                             rel=1e-12)
    again = run_cli(args)
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "tune.json").read_text())["ran_now"] == 0
    # the CLI's 2 workers gave the rows of the same tune run serially
    from hfvctl.studies.tune import load_tunables

    serial = TuneSpec(tunables=load_tunables(tmp_path / "tun.toml"), controller=FACTORY,
                      controller_kwargs={"V_k": 1}, models=1, seed=3, t_final=2.0, budget=4,
                      popsize=3, requirements=("envelope",), objective="max(abs(e_h_final))")
    tune(serial, tmp_path / "serial", workers=1)
    assert _rows(tmp_path / "serial") == _rows(out)


def test_a_factory_tune_s_margin_requirement_reads_its_closed_loop_margins(tmp_path):
    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.loop.stability import closed_loop_margins

    common = {**_COMMON, "budget": 3, "popsize": 3, "models": 1}
    spec = TuneSpec(tunables=_KW, controller=FACTORY, min_disk_margin=0.9, **common)
    res = tune(spec, tmp_path / "t", validation=0)
    nominal = [r for r in _rows(tmp_path / "t") if r["model_kind"] == "nominal"]
    assert len(nominal) == spec.budget
    for r in nominal:
        kwargs = {"h_k": r["x.kw.h_k"], "V_k": r["x.kw.V_k"]}
        want = closed_loop_margins(ClosedLoopSpec(controller=FACTORY, controller_kwargs=kwargs))
        for loop in ("delta_e", "Phi"):
            assert r[f"disk_margin.{loop}"] == pytest.approx(want[loop].disk_margin,
                                                             rel=1e-12)
        smallest = min(want[loop].disk_margin for loop in ("delta_e", "Phi"))
        assert r["rho_margin"] == pytest.approx((smallest - 0.9) / 0.9, rel=1e-12)
        assert r["rho"] == min(r["rho_margin"], r["rho_1"], r["rho_2"])
        # a candidate whose margin misses the bound is not feasible, whatever its runs
        assert res.scores[r["evaluation"]].feasible <= (r["rho_margin"] >= 0)
    assert "disk_margin.h" not in nominal[0]  # a factory's loops are broken at the commands


def test_an_int_tunable_gives_each_integer_an_equal_share_and_starts_on_its_value():
    (t,) = parse_tunables({"kw": {"n": [1, 4, "int"]}})
    u = (np.arange(40_000) + 0.5) / 40_000
    values = [t.value(x) for x in u]
    assert all(type(v) is int for v in values)
    assert np.bincount(values).tolist() == [0, 10_000, 10_000, 10_000, 10_000]
    assert t.value(0.0) == 1 and t.value(1.0) == 4
    assert [t.value(t.unit(n)) for n in (1, 2, 3, 4)] == [1, 2, 3, 4]
    (back,) = parse_tunables(_toml_table(tunables_to_toml([t])))
    assert back == t


def test_a_tune_of_an_int_keyword_argument_hands_the_factory_ints(tmp_path):
    """userblocks.blocks:aatc_tenths raises on anything but an int, so every candidate run
    finishing proves the factory got ints; the nominal row equals the built-in law with
    h.k = n/10."""
    spec = TuneSpec(tunables=parse_tunables({"kw": {"h_k_tenths": [1, 6, "int"]}}),
                    controller="userblocks.blocks:aatc_tenths",
                    controller_kwargs={"h_k_tenths": 2.0, "V_k": 1.0}, **_COMMON)
    assert spec.base.kwargs["h_k_tenths"] == 2 and type(spec.base.kwargs["h_k_tenths"]) is int
    res = tune(spec, tmp_path / "t", validation=0)
    rows = _rows(tmp_path / "t")
    assert len(rows) == spec.budget * spec.n_models
    assert {r["status"] for r in rows} == {"ok"}, [r for r in rows if r["status"] != "ok"]
    seen = {r["x.kw.h_k_tenths"] for r in rows}
    assert seen <= {1.0, 2.0, 3.0, 4.0, 5.0, 6.0} and len(seen) > 1
    n = res.best.kwargs["h_k_tenths"]
    assert type(n) is int
    best_nominal = [r for r in rows if r["evaluation"] == res.best_index
                    and r["model_kind"] == "nominal"][0]
    scenario = nominal_scenario(spec, res.best)
    assert scenario.controller_kwargs["h_k_tenths"] == n
    builtin = run(scenario.replace(controller="aatc", controller_kwargs=None,
                                   design=PRESETS["tuned"].replace(h__k=n / 10)))
    assert builtin.ok
    assert float(builtin["e_h"][-1]) == pytest.approx(best_nominal["e_h_final"], rel=1e-9)


def test_a_one_field_int_tune_tries_each_integer_once_nearest_the_start_first(tmp_path):
    spec = TuneSpec(tunables=parse_tunables({"kw": {"h_k_tenths": [1, 6, "int"]}}),
                    controller="userblocks.blocks:aatc_tenths",
                    controller_kwargs={"h_k_tenths": 2}, **{**_COMMON, "budget": 10,
                                                            "models": 1})
    res = tune(spec, tmp_path / "t", validation=0)
    # six integers, six candidates (not the ten of the budget: a seventh would repeat one)
    assert [d.kwargs["h_k_tenths"] for d in res.designs] == [2, 1, 3, 4, 5, 6]
    assert tune(spec, tmp_path / "t", validation=0).ran == 0


def test_an_int_coordinate_keeps_comparing_neighbours_under_cma():
    """A staircase in x1 (4 integers, the best the second, away from the bounds) and a bowl
    in x0: without a floor on its step size CMA-ES shrinks x1's spread to nothing once it
    sits on one step (seeds 1-11: 0.0005-0.007); with the floor (0.2 of an integer step,
    0.05) x1's samples keep that spread (0.050-0.065), so neighbours are still tried."""
    from hfvctl.studies.optimiser import ask_tell

    def spread(minstd):
        pops = []

        def evaluate(pop):
            pops.append(np.array(pop))
            return [(p[0] - 0.3) ** 2 + 0.01 * abs(min(3, int(p[1] * 4)) - 1) for p in pop]

        ask_tell(np.array([0.5, 0.6]), 0.2, (0.0, 1.0), 7, evaluate,
                 lambda: 400 - sum(len(p) for p in pops), 8, minstd)
        return float(np.mean([np.std(p[:, 1]) for p in pops[-10:]]))

    floor = 0.2 / 4
    assert spread([0.0, floor]) >= 0.7 * floor
    assert spread(None) < 0.2 * floor


@pytest.mark.parametrize("tunables, words", [
    ('kw.n = [1.5, 4, "int"]', "integer bounds"),
    ('h.k = [1, 4, "int"]', "keyword arguments (kw.NAME)"),
])
def test_bad_int_tunables_are_refused(tunables, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        parse_tunables(_toml_table(tunables))
    with pytest.raises(ValueError, match="is not an integer"):
        TuneSpec(tunables=parse_tunables({"kw": {"h_k_tenths": [1, 6, "int"]}}),
                 controller="userblocks.blocks:aatc_tenths",
                 controller_kwargs={"h_k_tenths": 2.5}, **_COMMON)


def _toml_table(text):
    from hfvctl import _toml

    return _toml.loads(text, "test")


@pytest.mark.parametrize("tunables, flags, words", [
    ('kw.h_k = [0.1, 1.0]', [], "has a preset"),
    ('h.k = [0.1, 1.0]', ["--controller", FACTORY], "its tunables are its keyword arguments"),
    ('kw.h_k = [0.1, 1.0]', ["--controller", FACTORY, "--controller-kwarg", "h_k=3"],
     "lies outside [0.1, 1]"),
    ('kw.h_k = [0.1, 1.0]', ["--controller", FACTORY, "--controller-kwarg", "h_k=\"a\""],
     "is not a number"),
    ('kw.h_k = [0.1, 1.0]', ["--controller", "catc", "--min-disk-margin", "0.5"],
     "has a preset"),
    ('kw.h-k = [0.1, 1.0]', ["--controller", FACTORY], "unknown tunable field 'kw.h-k'"),
    ('kw.h_k = [0.0, 1.0, "log"]', ["--controller", FACTORY], "above 0"),
    ('kw.h_k = [1.5, 4, "int"]', ["--controller", FACTORY], "integer bounds"),
    ('kw.h_k = [0.1, 1.0]', ["--controller", "nosuch"], "unknown controller 'nosuch'"),
])
def test_bad_keyword_argument_tunes_exit_2_with_one_line(tmp_path, tunables, flags, words):
    (tmp_path / "t.toml").write_text(tunables + "\n")
    out = tmp_path / "o"
    proc = run_cli(["tune", "--tunables", str(tmp_path / "t.toml"), "--t-final", "30",
                    "--out", str(out)] + flags)
    _one_line(proc, words)
    assert not out.exists()


def test_a_factory_that_closes_over_its_arguments_compiles_per_candidate_only_if_it_pays():
    import hfvctl.sim.integrate as integrate
    from hfvctl.studies.tune import _model_tasks, evaluate_model

    kwargs = dict(tunables=_KW, controller_kwargs={"h_k": 0.2, "V_k": 1.0},
                  **{**_COMMON, "t_final": 1.0, "budget": 40})       # 40 × 3 runs ≥ 64
    params = TuneSpec(controller=FACTORY, **kwargs)
    closed = TuneSpec(controller=FACTORY + "_closed", **kwargs)
    # the same law; aatc_gains keeps its values in the block's params, the other closes
    # over them, so only its graph changes from candidate to candidate
    assert not params.graph_per_candidate and closed.graph_per_candidate
    for spec, jit in ((params, True), (closed, False)):
        task = _model_tasks(spec, 1, spec.design([0.3, 0.6]))[0]
        row = evaluate_model(spec, task)["row"]
        # 3 runs of one graph do not pay for gcc; 120 runs of one graph do
        assert integrate._JIT_PREFERRED[0] is jit, spec.controller
        assert row["status"] == "ok"
    integrate.prefer_jit(False)
    # a validation runs one design on every held-out sample: compiled either way
    held = (0, -1, closed.base, 7, 0, 0, "held-out", (0.0,) * len(closed.dispersion.dispersions))
    evaluate_model(closed, held)
    assert integrate._JIT_PREFERRED[0] is True
    integrate.prefer_jit(False)
