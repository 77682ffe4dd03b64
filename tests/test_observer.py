"""The observer-based AATC's extended-state observers (hfvctl.blocks.observer): each
estimates a constant disturbance on its own channel and nothing on the others (the
reference: the disturbance put in), with ideal actuators on the nominal model; without a
disturbance the law tracks the climb to `robust`'s campaign targets in every actuator
case; `observer` is the factory under a name, in blocks, campaigns, the tuner and the
CLI."""

import math

import numpy as np
import pytest

from hfvctl.blocks.observer import observer_controller
from hfvctl.sim.disturbances import Constant, Disturbances
from hfvctl.sim.scenarios import Scenario, run

FACTORY = "hfvctl.blocks.observer:observer_controller"
ESTIMATE = {"d_V": "d_hat_V", "d_gamma": "d_hat_gamma", "d_Q": "d_hat_Q"}
#: SPEC 9's magnitude of each channel: the scale of its estimate's error
MAGNITUDE = {"d_V": 0.5, "d_gamma": 1e-4, "d_Q": 1e-3}


@pytest.mark.parametrize("signal,value", [("d_V", 0.5), ("d_gamma", 1e-4), ("d_Q", 1e-3)])
def test_each_observer_estimates_a_constant_disturbance_on_its_channel(signal, value):
    # the model-based observer (no channel lumped): each estimate is its own channel's
    model_based = {"lumped": ""}
    r = run(Scenario(case="ideal", controller=FACTORY, preset="robust", t_final=60.0,
                     disturbances=Disturbances(**{signal: Constant(value)}),
                     controller_kwargs=model_based))
    assert r.ok
    clean = run(Scenario(case="ideal", controller=FACTORY, preset="robust", t_final=60.0,
                         controller_kwargs=model_based))
    for s, est in ESTIMATE.items():
        # what the design model misses without any disturbance (the servo model the
        # ideal actuators lack) is subtracted: the rest is the disturbance
        got = float(r[est][-1] - clean[est][-1])
        want = value if s == signal else 0.0
        # 0.1 % of the channel's magnitude: the observers converge (ω² / (s + ω)², 60 s
        # against time constants ≤ 1 s) and the channels couple only through the flight
        assert abs(got - want) <= 1e-3 * MAGNITUDE[s], (s, got)


@pytest.mark.parametrize("case", ["ideal", "deadzone", "hysteresis"])
def test_without_disturbance_it_tracks_the_climb_to_the_campaign_targets(case):
    # `robust`'s campaign targets (|e_V(200)| <= 1e-4 ft/s, |e_h(200)| <= 1e-3 ft: the
    # acceptance's at L = 20 %) and its nominal bounds after 20 s; its nominal final
    # altitude target, 1e-4 ft, the default design misses (8e-4 ft, still converging at
    # 200 s: its search asked for the campaign targets only; docs, disturbance-limit page)
    r = run(Scenario(case=case, controller=FACTORY, preset="robust", t_final=200.0))
    assert r.ok
    after = r.t >= 20.0
    assert abs(r["e_V"][-1]) <= 1e-5 and abs(r["e_h"][-1]) <= 1e-3
    assert np.max(np.abs(r["e_h"][after])) <= 0.5 and np.max(np.abs(r["e_V"][after])) <= 0.02


@pytest.mark.parametrize("bad", [dict(omega_V=0.0), dict(omega_gamma=math.nan),
                                 dict(omega_Q=-1.0), dict(servo_tau=math.inf)])
def test_bad_bandwidths_are_refused(bad):
    with pytest.raises(ValueError, match="observer_controller"):
        observer_controller(**bad)


def test_the_builtin_name_builds_the_factory_with_its_keyword_arguments():
    from hfvctl.loop.closedloop import ClosedLoopSpec

    kwargs = {"omega_V": 3.0, "lumped": "gamma,Q"}
    by_name = ClosedLoopSpec(controller="observer", controller_kwargs=kwargs).controller_system
    direct = observer_controller(**kwargs)
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 1e-3, direct.nstates)
    # V, h, γ, θ, Q, V_ref, h_ref, h_ref_dot near the trim
    u = np.array([7701.0, 85002.0, 1e-3, 0.03, 1e-3, 7700.0, 85000.0, 0.5])
    np.testing.assert_array_equal(by_name.dynamics(0.0, x, u), direct.dynamics(0.0, x, u))
    np.testing.assert_array_equal(by_name.output(0.0, x, u), direct.output(0.0, x, u))
    # another keyword argument gives another block: they are not ignored
    other = observer_controller(omega_V=2.0, lumped="gamma,Q")
    assert not np.array_equal(other.dynamics(0.0, x, u), direct.dynamics(0.0, x, u))


def test_keyword_arguments_are_for_factories_only():
    from hfvctl.loop.closedloop import check_controller_kwargs

    assert check_controller_kwargs({"omega_V": 3}, "observer") == {"omega_V": 3}
    with pytest.raises(ValueError, match="'lqr' takes none"):
        check_controller_kwargs({"omega_V": 3}, "lqr")


def test_the_rate_offset_moves_chi_Q_by_exactly_itself():
    from hfvctl.blocks.controllers import (
        CONTROLLER_OUTPUTS,
        controller_initial_state,
        controller_law,
        get_preset,
        resolve_controller,
    )

    design = get_preset("robust")
    C = resolve_controller(design)
    xc = controller_initial_state(design)
    args = (1.0, 7701.0, 85002.0, 1e-3, 0.03, 1e-3, 7700.0, 85000.0, 0.5, xc, C)
    base, _ = controller_law(*args)
    moved, _ = controller_law(*args, offsets=(0.0, 0.0, 0.25, 0.0))
    i = CONTROLLER_OUTPUTS.index("chi_Q")
    assert moved[i] - base[i] == pytest.approx(0.25, rel=1e-12)
    # δe_cmd answers to the moved χ_Q through the Q stage's (odd, increasing) law
    j = CONTROLLER_OUTPUTS.index("delta_e_cmd")
    assert moved[j] != base[j]


@pytest.mark.parametrize("t, k_gamma", [(0.0, 18.0), (2.5, 19.3), (5.0, 20.6), (50.0, 20.6)])
def test_the_soft_start_is_the_design_with_k_gamma_on_its_ramp(t, k_gamma):
    # k_γ(t) = 18 + (20.6 - 18) min(t / 5, 1) by hand: the soft-started block at t is the
    # block without a soft start whose k_γ is that number, outputs and derivatives
    soft = observer_controller(soft_start_s=5.0, k_gamma_start=18.0, k_gamma=20.6)
    fixed = observer_controller(soft_start_s=0.0, k_gamma=k_gamma)
    rng = np.random.default_rng(26)
    x = 1e-3 * rng.standard_normal(soft.nstates)
    u = np.array([7701.0, 85003.0, 2e-3, 0.03, 1e-3, 7700.0, 85000.0, 0.4])
    for f in ("output", "dynamics"):
        a, b = getattr(soft, f)(t, x, u), getattr(fixed, f)(t, x, u)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15, err_msg=f)
    # and the ramp matters: 18 against 20.6 moves δe_cmd
    if t == 0.0:
        other = observer_controller(soft_start_s=0.0, k_gamma=20.6)
        assert abs(other.output(t, x, u)[1] - soft.output(t, x, u)[1]) > 1e-6


def test_without_k_gamma_start_the_soft_start_begins_at_the_presets_k_gamma():
    from hfvctl.blocks.controllers import get_preset

    k0 = get_preset("robust").stage("gamma").k
    soft = observer_controller(soft_start_s=5.0, k_gamma_start=None, k_gamma=20.6)
    fixed = observer_controller(soft_start_s=0.0, k_gamma=k0)
    x, u = np.zeros(soft.nstates), np.array([7701.0, 85003.0, 2e-3, 0.03, 1e-3, 7700.0,
                                              85000.0, 0.4])
    np.testing.assert_allclose(soft.output(0.0, x, u), fixed.output(0.0, x, u), rtol=1e-12)


def test_stability_at_a_time_after_the_soft_start_is_the_steady_designs_loop():
    # after 5 s the soft-started law is the steady one: `hfvctl stability --time 10` gives
    # the margins of the steady design linearised at t = 0; at --time 0 those of k_γ = 18
    import json

    from clirun import run_cli

    from hfvctl.blocks.observer import STEADY_DESIGN
    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.loop.stability import SERVO_TAU, closed_loop_report

    def margins(report):
        return [report["margins"][k]["disk_margin"] for k in ("delta_e", "Phi")]

    late = run_cli(["stability", "--controller", "observer", "--time", "10", "--json"])
    start = run_cli(["stability", "--controller", "observer", "--json"])
    assert late.returncode == start.returncode == 0
    steady = closed_loop_report(ClosedLoopSpec(controller="observer",
                                               controller_kwargs=STEADY_DESIGN), SERVO_TAU)
    at_18 = closed_loop_report(ClosedLoopSpec(
        controller="observer", controller_kwargs={**STEADY_DESIGN, "k_gamma": 18.0}), SERVO_TAU)
    np.testing.assert_allclose(margins(json.loads(late.stdout)), margins(steady), rtol=1e-9)
    np.testing.assert_allclose(margins(json.loads(start.stdout)), margins(at_18), rtol=1e-9)
    assert abs(margins(steady)[0] - margins(at_18)[0]) > 1e-3  # the two loops differ
    for bad in ("-1", "nan"):
        r = run_cli(["stability", "--controller", "observer", "--time", bad])
        assert r.returncode == 2 and "--time" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("bad,word", [(dict(lumped="theta"), "unknown channel"),
                                      (dict(lumped=1), "lumped"),
                                      (dict(rate_feedforward=1.5), "rate_feedforward"),
                                      (dict(k_Q=-1.0), "k_Q"),
                                      (dict(soft_start_s=-1.0), "soft_start_s"),
                                      (dict(soft_start_s=math.nan), "soft_start_s"),
                                      (dict(k_gamma_start=0.0), "k_gamma_start"),
                                      (dict(preset="nope"), "nope")])
def test_bad_design_is_refused(bad, word):
    with pytest.raises(ValueError, match=word):
        observer_controller(**bad)


def test_a_campaign_takes_the_observer_and_its_keyword_arguments():
    from hfvctl.studies.campaign import CampaignSpec

    spec = CampaignSpec(n=2, controllers=("aatc", "observer"),
                        controller_kwargs={"observer": {"omega_V": 3.0}})
    sc = spec.scenario(0, "ideal", "observer")
    assert sc.controller == "observer" and sc.controller_kwargs == {"omega_V": 3.0}
    assert spec.scenario(0, "ideal", "aatc").controller_kwargs is None
    # campaign.toml carries them: a resumed campaign is the same campaign
    assert CampaignSpec.from_toml(spec.to_toml()) == spec


def test_a_tune_of_the_observer_is_the_tune_of_its_factory(tmp_path):
    # `observer` is the factory under a name: the same candidates, the same costs
    from hfvctl.studies.tune import FactoryDesign, TuneSpec, parse_tunables, tune

    common = dict(tunables=parse_tunables({"kw": {"omega_gamma": [0.5, 2.0, "log"],
                                                  "k_h": [0.5, 2.0, "log"]}}),
                  models=1, dispersion="10%", seed=3, t_final=3.0, budget=4, popsize=4,
                  requirements=("envelope",), objective="max(abs(e_h_final))")
    by_name = TuneSpec(controller="observer", **common)
    by_target = TuneSpec(controller=FACTORY, **common)
    assert isinstance(by_name.base, FactoryDesign)
    a = tune(by_name, tmp_path / "name", validation=0)
    b = tune(by_target, tmp_path / "target", validation=0)
    np.testing.assert_allclose(a.costs, b.costs, rtol=1e-12)
    # and the candidates differ from one another: the tuned arguments reach the block
    assert len(set(np.round(a.costs, 12))) > 1


def test_simulate_takes_the_observer_by_name(tmp_path, capsys):
    from hfvctl.cli.main import main

    out = tmp_path / "run"
    assert main(["simulate", "--controller", "observer", "--case", "hysteresis",
                 "--t-final", "5", "--out", str(out), "--controller-kwarg",
                 "omega_V=3.0"]) == 0
    direct = run(Scenario(case="hysteresis", controller="observer", t_final=5.0,
                          controller_kwargs={"omega_V": 3.0}))
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "observer"
    assert metrics["e_h"]["final"] == pytest.approx(float(direct["e_h"][-1]), rel=1e-9)
    assert (out / "hysteresis_observer_states_controls.png").stat().st_size > 0


def test_the_lumped_channels_are_structure_and_each_choice_runs_python_controls_answer():
    # `lumped` is closed over (not a parameter): two choices are two graphs, and the
    # compiled run of each, one after the other, is python-control's own run
    from hfvctl.sim.tracing import structure_key

    keys = {structure_key(observer_controller(lumped=lump)) for lump in ("gamma", "")}
    assert None not in keys and len(keys) == 2
    for lump in ("gamma", "", "gamma"):
        sc = Scenario(case="hysteresis", controller="observer", t_final=10.0,
                      controller_kwargs={"lumped": lump})
        fast, ref = run(sc), run(sc, backend="interconnect")
        assert fast.backend == "compiled" and ref.backend == "interconnect"
        # two integrators at the default rtol 1e-8 on kinked (hysteresis) right-hand
        # sides: measured 1.2e-6 of the error's peak; the other choice's trace would be
        # off by the whole error (e_h(30) is +0.0076 ft with γ lumped, −0.0048 without)
        peak = float(np.max(np.abs(ref["e_h"])))
        np.testing.assert_allclose(fast["e_h"], ref["e_h"], rtol=0, atol=1e-5 * peak)


def test_a_preset_given_is_the_base_of_its_back_stepping_part():
    """A loop's preset reaches the observer (it was ignored): the same numbers as the
    keyword argument, which wins over it; the default 'tuned' every law starts from leaves
    the observer on its own default, robust, and 'tuned' is asked for by keyword."""
    def outputs(**kw):
        return run(Scenario(case="hysteresis", controller="observer", t_final=10.0,
                            **kw)).outputs

    default = outputs()
    np.testing.assert_array_equal(outputs(preset="robust"), default)
    np.testing.assert_array_equal(outputs(preset="tuned"), default)
    paper = outputs(preset="paper")
    np.testing.assert_array_equal(paper, outputs(controller_kwargs={"preset": "paper"}))
    assert not np.allclose(paper[:, -1], default[:, -1])
    np.testing.assert_array_equal(
        outputs(preset="paper", controller_kwargs={"preset": "robust"}), default)
    assert not np.allclose(outputs(controller_kwargs={"preset": "tuned"})[:, -1],
                           default[:, -1])


def test_simulate_with_preset_tuned_means_tuned_and_its_scenario_file_reruns(tmp_path):
    """On the command line '--preset tuned' is asked for, not the default: the run is the
    observer on tuned, and the scenario file it writes says so and reruns it."""
    import json

    from hfvctl.cli.main import main
    from hfvctl.sim.scenario_file import load_scenario

    out = tmp_path / "run"
    assert main(["simulate", "--controller", "observer", "--preset", "tuned", "--t-final",
                 "5", "--out", str(out), "--no-figures"]) == 0
    direct = run(Scenario(controller="observer", t_final=5.0,
                          controller_kwargs={"preset": "tuned"}))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["e_h"]["final"] == pytest.approx(float(direct["e_h"][-1]), rel=1e-12)
    again = load_scenario(out / "scenario.toml")
    assert again.controller_kwargs == {"preset": "tuned"}
    np.testing.assert_array_equal(run(again).outputs, direct.outputs)


@pytest.mark.parametrize("controller", ["lqr", "userblocks.blocks:aatc_gains"])
def test_simulate_refuses_a_preset_its_law_does_not_read(controller, tmp_path):
    """lqr designs itself, a block of your own takes keyword arguments: '--preset' given
    with them is one line and exit status 2, not a preset silently ignored."""
    from clirun import run_cli

    res = run_cli(["simulate", "--controller", controller, "--preset", "paper",
                   "--t-final", "1", "--no-figures", "--out", tmp_path / "x"])
    assert res.returncode == 2 and res.stdout == ""
    line, = res.stderr.strip().splitlines()
    assert "--preset is not read by --controller" in line and controller in line
    assert not (tmp_path / "x").exists()


def test_the_default_design_is_the_one_its_search_chose_and_checked():
    # analysis/observer_design.py records the chosen design with the constraints it met
    # rounded; the block's defaults must be that design, not a number typed elsewhere
    import json
    from pathlib import Path

    from hfvctl.blocks.observer import DEFAULT_DESIGN, SOFT_START

    results = Path(__file__).resolve().parents[1] / "analysis" / "results"
    record = json.loads((results / "observer_design.json").read_text())
    chosen = record["chosen"]
    assert chosen["feasible"] and chosen["flown"] == record["constraints"]["runs"]
    assert {**chosen["kwargs"], **SOFT_START} == DEFAULT_DESIGN
    # the soft start is the one analysis/observer_soft_start.py chose by its own rule: the
    # most vehicles meeting the targets over its two seeds, then the shorter, then the softer
    soft = json.loads((results / "observer_soft_start.json").read_text())
    assert soft["chosen"] == SOFT_START and soft["chosen_is_the_default"]
    best = max(c["meet_pooled"] for c in soft["candidates"])
    for c in soft["candidates"]:
        assert c["meet_pooled"] == sum(s["meet"] for s in c["by_seed"].values())
        if (c["soft_start_s"], c["k_gamma_start"]) == (SOFT_START["soft_start_s"],
                                                      SOFT_START["k_gamma_start"]):
            assert c["meet_pooled"] == best
    assert set(chosen["missed"]) <= set(record["robust"]["missed"])
    assert min(chosen["margin_delta_e"], chosen["margin_Phi"]) >= 0.6
    assert chosen["rms_e_V"] <= record["robust"]["rms_e_V"]
