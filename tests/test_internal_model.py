"""The internal-model principle on the `robust` law and the observer-based law (issue 26,
item 3): a law rejects a
disturbance to zero only if it holds a model of it. `robust` holds integrators (k_i in
the V, h and γ stages) and adaptive estimates: constants and steps on every channel are
rejected to the accuracy targets; a sinusoid is not (no resonator), whatever channel. The
observer law (``--controller observer``) holds the same integrators plus an estimate of
each channel's lumped term (an integrator of the innovation): the same verdicts.

The magnitudes are SPEC 9's (d_V 0.5 ft/s², d_γ 1e-4 rad/s, d_Q 1e-3 rad/s²); the
thresholds the issue's (|e_V| ≤ 1e-4 ft/s, |e_h| ≤ 1e-3 ft at 200 s). The full table,
with the sweep over 0.01–1 Hz, is ``analysis/internal_model.py``'s.
"""

import numpy as np
import pytest

from hfvctl.sim.disturbances import Constant, Disturbances, Sinusoid, Step
from hfvctl.sim.scenarios import Scenario, run

MAGNITUDE = {"d_V": 0.5, "d_gamma": 1e-4, "d_Q": 1e-3}


def _run(profile_of, signal, controller="aatc"):
    return run(Scenario(case="hysteresis", controller=controller, preset="robust",
                        t_final=200.0,
                        disturbances=Disturbances(**{signal: profile_of(MAGNITUDE[signal])})))


@pytest.mark.parametrize("controller", ["aatc", "observer"])
@pytest.mark.parametrize("signal", list(MAGNITUDE))
@pytest.mark.parametrize("kind", ["constant", "step"])
def test_constants_and_steps_are_rejected_to_the_targets(signal, kind, controller):
    make = (lambda a: Constant(a)) if kind == "constant" else (lambda a: Step(t0=20.0, value=a))
    r = _run(make, signal, controller)
    assert r.ok
    assert abs(r["e_V"][-1]) <= 1e-4 and abs(r["e_h"][-1]) <= 1e-3


@pytest.mark.parametrize("controller", ["aatc", "observer"])
@pytest.mark.parametrize("signal", list(MAGNITUDE))
def test_a_sinusoid_is_not_rejected(signal, controller):
    r = _run(lambda a: Sinusoid(amplitude=a, frequency=0.1), signal, controller)
    assert r.ok
    last = r.t >= 150.0   # the last 5 periods
    # the steady error keeps the disturbance's period: well above the targets
    assert (np.max(np.abs(r["e_V"][last])) > 1e-4 or np.max(np.abs(r["e_h"][last])) > 1e-3)
