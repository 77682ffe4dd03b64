"""The observer-based AATC's extended-state observers (hfvctl.blocks.observer): each
estimates a constant disturbance on its own channel and nothing on the others (the
reference: the disturbance put in), with ideal actuators on the nominal model; without a
disturbance the law meets the `robust` preset's nominal targets in every actuator case."""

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
    r = run(Scenario(case="ideal", controller=FACTORY, preset="robust", t_final=60.0,
                     disturbances=Disturbances(**{signal: Constant(value)})))
    assert r.ok
    clean = run(Scenario(case="ideal", controller=FACTORY, preset="robust", t_final=60.0))
    for s, est in ESTIMATE.items():
        # what the design model misses without any disturbance (the servo model the
        # ideal actuators lack) is subtracted: the rest is the disturbance
        got = float(r[est][-1] - clean[est][-1])
        want = value if s == signal else 0.0
        # 0.1 % of the channel's magnitude: the observers converge (ω² / (s + ω)², 60 s
        # against time constants ≤ 1 s) and the channels couple only through the flight
        assert abs(got - want) <= 1e-3 * MAGNITUDE[s], (s, got)


@pytest.mark.parametrize("case", ["ideal", "deadzone", "hysteresis"])
def test_without_disturbance_it_meets_the_robust_presets_nominal_targets(case):
    # the targets of analysis/robust_preset.py (the robust-preset issue's), which
    # `robust` itself meets in every case
    r = run(Scenario(case=case, controller=FACTORY, preset="robust", t_final=200.0))
    assert r.ok
    after = r.t >= 20.0
    assert abs(r["e_V"][-1]) <= 1e-5 and abs(r["e_h"][-1]) <= 1e-4
    assert np.max(np.abs(r["e_h"][after])) <= 0.5 and np.max(np.abs(r["e_V"][after])) <= 0.02


@pytest.mark.parametrize("bad", [dict(omega_V=0.0), dict(omega_gamma=math.nan),
                                 dict(omega_Q=-1.0), dict(servo_tau=math.inf)])
def test_bad_bandwidths_are_refused(bad):
    with pytest.raises(ValueError, match="observer_controller"):
        observer_controller(**bad)
