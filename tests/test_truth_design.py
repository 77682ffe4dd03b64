"""Truth vs design model, no-trim samples, disturbance profiles on both backends (SPEC 9)."""

from __future__ import annotations

import numpy as np
import pytest

from hfvctl.loop.closedloop import ClosedLoopSpec
from hfvctl.model.params import HFVParams
from hfvctl.model.trim import trim_cruise
from hfvctl.sim.disturbances import BandLimitedNoise, Disturbances, Sinusoid, Step
from hfvctl.sim.scenarios import Scenario, run

TRUTH = HFVParams(CL_a=4.6773 * 1.08, m=300.0 * 0.97, CM_0=0.18979 * 1.05)


def test_vehicle_starts_at_its_own_trim_and_controller_uses_the_design_model():
    spec = ClosedLoopSpec(params=TRUTH, design_params=HFVParams())
    sys_ = spec.build()
    x0 = spec.initial_state(sys_)
    truth_trim, design_trim = trim_cruise(7700.0, 85000.0, TRUTH), trim_cruise(7700.0, 85000.0)
    plant = [sys_.state_labels.index(f"hfv_{n}") for n in ("V", "h", "gamma", "theta", "Q")]
    np.testing.assert_array_equal(x0[plant], truth_trim.states[:5])
    assert truth_trim.alpha != pytest.approx(design_trim.alpha, rel=1e-3)   # they differ
    # the feed-forward is the design model's trim, not the vehicle's
    assert spec.constants.alpha_ff == design_trim.alpha
    assert spec.constants.Phi_ff == design_trim.inputs[0]
    assert spec.constants.delta_e_ff == design_trim.inputs[1]
    # and with perfect knowledge (no design model) it is the vehicle's own
    own = ClosedLoopSpec(params=TRUTH)
    assert own.constants.alpha_ff == truth_trim.alpha


def test_model_mismatch_shows_up_as_a_transient_that_perfect_knowledge_does_not_have():
    mismatch = run(Scenario(t_final=5.0, V_c=7700.0, h_c=85000.0, params=TRUTH,
                            design_params=HFVParams()))
    perfect = run(Scenario(t_final=5.0, V_c=7700.0, h_c=85000.0, params=TRUTH))
    assert mismatch.ok and perfect.ok
    # commands = trim: with perfect knowledge the vehicle stays at trim
    assert np.max(np.abs(perfect["e_h"])) < 1e-6
    assert np.max(np.abs(mismatch["e_h"])) > 1e-3


def test_a_vehicle_with_no_trim_is_a_result_not_a_crash():
    # thrust 20x too weak to hold 7700 ft/s: trim would need Phi > 1.5 (SPEC 2 bound)
    weak = HFVParams(beta=tuple(0.05 * b for b in HFVParams().beta))
    from hfvctl.model.trim import NoTrimError

    with pytest.raises(NoTrimError, match="Phi = 4.89 is above its upper bound 1.5"):
        trim_cruise(7700.0, 85000.0, weak)     # 0.2681 / 0.05 ≈ 5: Phi scales with 1/β
    r = run(Scenario(params=weak, design_params=HFVParams(), t_final=5.0))
    assert r.status == "no_trim" and not r.ok
    assert r.t.size == 0 and r.message.startswith("no trim for the vehicle")


DIST = Disturbances(d_V=Sinusoid(amplitude=0.5, frequency=0.05),
                    d_gamma=Step(t0=2.0, value=1e-4),
                    d_Q=BandLimitedNoise(rms=1e-3, cutoff=0.5))


def test_disturbance_profiles_drive_both_backends_alike():
    sc = Scenario(case="hysteresis", t_final=8.0, disturbances=DIST, seed=3)
    a, b = run(sc, backend="compiled"), run(sc, backend="interconnect")
    calm = run(sc.replace(disturbances=None))
    assert a.ok and b.ok and calm.ok
    # the backends integrate the same equations with different CVODEs (CasADi's with the
    # exact Jacobian, scikit-sundae's with difference quotients) at rtol 1e-8: they agree
    # to 1e-4 of each history's span, while the disturbances move every history by far more
    for name in ("e_V", "e_h", "gamma", "Q", "delta_e_cmd"):
        span = np.ptp(b[name])
        assert np.max(np.abs(a[name] - b[name])) <= 1e-4 * span, name
        assert np.max(np.abs(b[name] - calm[name])) >= 0.05 * span, name
    # the inputs the run saw are the profiles on the grid (plus the constants, zero here)
    T, U = sc.input_grid()
    np.testing.assert_array_equal(U[2], DIST.d_V.values(T))
    assert np.all(U[3][T <= 2.0] == 0.0) and np.all(U[3][T > 2.0] == 1e-4)
    assert np.sqrt(np.mean(U[4] ** 2)) == pytest.approx(1e-3, rel=1e-12)


def test_noise_without_its_own_seed_follows_the_scenario_seed():
    sc = Scenario(t_final=4.0, disturbances=Disturbances(d_Q=BandLimitedNoise(rms=1e-3,
                                                                              cutoff=0.5)))
    same, other = sc.replace(), sc.replace(seed=1)
    np.testing.assert_array_equal(sc.input_grid()[1], same.input_grid()[1])
    assert not np.array_equal(sc.input_grid()[1], other.input_grid()[1])


def test_a_disturbance_moves_the_vehicle_the_way_it_should():
    base = run(Scenario(t_final=10.0, V_c=7700.0, h_c=85000.0))
    pushed = run(Scenario(t_final=10.0, V_c=7700.0, h_c=85000.0,
                          disturbances=Disturbances(d_V=Step(t0=1.0, value=0.5))))
    # a forward push d on V̇ from t = 1 s: the velocity loop (proportional pole ≈ −30.9 1/s,
    # SPEC 5.3) settles within 0.2 s at a quasi-static offset ≈ d/30.9 ft/s, which the
    # adaptive and integral terms then wear down; half to twice that at t = 1.5 s
    k = np.searchsorted(base.t, 1.5)
    assert base["e_V"][k] == 0.0
    assert 0.5 * 0.5 / 30.9 < pushed["e_V"][k] < 2.0 * 0.5 / 30.9
