"""Software in the loop (issue 27, item 3 (c)): the exported C step at 1 kHz, as a CasADi
``external`` inside the run, flying the continuous vehicle and actuators.

Reference: the continuous-time loop (``hfvctl.sim.scenarios.run``: CVODES, rtol 1e-8) on
the same nominal 200 s climb. Issue 27's acceptance: the final errors agree within
1e-4 ft/s and 1e-3 ft for ``robust`` and the LQR in every actuator case. (A zero-order
hold at 1 kHz delays the commands by half a sample on average: the e_V difference it
leaves is ≈ 5e-5 ft/s, which the bound has room for.)
"""

import numpy as np
import pytest

from hfvctl.export.sil import sil_run
from hfvctl.loop.closedloop import ClosedLoopSpec
from hfvctl.sim.scenarios import Scenario, run


@pytest.mark.parametrize("case", ["ideal", "deadzone", "hysteresis"])
@pytest.mark.parametrize("controller, preset", [("aatc", "robust"), ("lqr", "tuned")])
def test_sil_at_1_khz_flies_as_the_continuous_loop(controller, preset, case):
    sil = sil_run(ClosedLoopSpec(controller=controller, preset=preset, actuators=case),
                  rate=1000.0, t_final=200.0)
    ref = run(Scenario(case=case, controller=controller, preset=preset, t_final=200.0))
    assert ref.ok and sil["t"][-1] == pytest.approx(200.0, abs=1e-9)
    assert np.all(np.isfinite(sil["V"]))
    assert abs(sil["e_V"][-1] - ref["e_V"][-1]) <= 1e-4
    assert abs(sil["e_h"][-1] - ref["e_h"][-1]) <= 1e-3


def test_a_sample_of_delay_holds_the_previous_commands():
    spec = ClosedLoopSpec(controller="lqr", actuators="ideal")
    r = sil_run(spec, rate=100.0, t_final=5.0, delay=True)
    # what reaches the actuators at sample k is what the law wrote at sample k - 1
    assert np.array_equal(r["Phi_applied"][1:], r["Phi_cmd"][:-1])
    assert r["Phi_applied"][0] == spec.initial_commands()[0]   # trimmed before the start


@pytest.mark.parametrize("controller, preset", [("aatc", "robust"), ("lqr", "tuned")])
def test_the_sampled_loop_margins_tend_to_the_continuous_ones_and_fall_with_the_rate(
        controller, preset):
    """Reference: the continuous loop's disk margins (``closed_loop_margins``: central
    differences of the python-control system, another linearisation). At 1 kHz the
    zero-order hold costs a phase of ω·Ts/2 ≈ 0.3° at the 6 rad/s crossover: the margins
    within 3 %; below, the hold's delay eats them, monotonically."""
    from hfvctl.export.sil import sampled_margins
    from hfvctl.loop.stability import closed_loop_margins

    spec = ClosedLoopSpec(controller=controller, preset=preset, actuators="hysteresis")
    cont = closed_loop_margins(spec)
    at = {r: sampled_margins(spec, r) for r in (1000.0, 100.0, 25.0)}
    for loop in ("delta_e", "Phi"):
        assert at[1000.0][loop].disk_margin == pytest.approx(cont[loop].disk_margin, rel=0.03)
        assert cont[loop].disk_margin > at[1000.0][loop].disk_margin \
            > at[100.0][loop].disk_margin > at[25.0][loop].disk_margin
