"""The fused fast backend against the python-control interconnect it replaces.

Reference: ``control.interconnect``'s own right-hand side (``sys._rhs``) of
the system built from the blocks. The fused path evaluates the same pure
functions in the same order, so agreement is expected to rounding; 1e-12
relative to each component's scale leaves room for a one-ulp difference in
``exp``/``cos`` between numpy and numba's libm and nothing else.
"""

from __future__ import annotations

import numpy as np
import pytest

from hfvctl.actuators import ACTUATOR_CASES
from hfvctl.closedloop import ClosedLoopSpec
from hfvctl.controllers import CONTROLLERS
from hfvctl.fast import fuse, numba_available
from hfvctl.scenarios import Scenario, SolverSettings, run

ENGINES = ["numpy"] + (["numba"] if numba_available() else [])
N_POINTS = 1000


def _random_states(sys, x0, rng, n):
    """Closed-loop states spread over (and beyond) what a run visits."""
    X = np.repeat(x0[:, None], n, axis=1)
    for k, lab in enumerate(sys.state_labels):
        if lab in ("hfv_V", "V_filter_V_ref"):
            X[k] = rng.uniform(7000.0, 8500.0, n)
        elif lab in ("hfv_h", "h_filter_h_ref"):
            X[k] = rng.uniform(84000.0, 87000.0, n)
        elif lab.endswith("_dot") and "filter" in lab:
            X[k] = rng.uniform(-20.0, 20.0, n)
        elif lab.startswith("controller_I_"):
            X[k] = rng.uniform(-10.0, 10.0, n)
        elif lab.startswith("controller_Nhat_"):
            X[k] = rng.uniform(0.0, 2.0, n)
        elif lab.endswith("_servo"):
            X[k] = rng.uniform(-0.2, 0.5, n)
        elif lab.endswith("_ell"):
            X[k] = rng.uniform(-1.0, 1.0, n)
        elif lab in ("hfv_gamma",):
            X[k] = rng.uniform(-0.05, 0.05, n)
        elif lab in ("hfv_theta",):
            X[k] = rng.uniform(-0.05, 0.12, n)
        elif lab in ("hfv_Q",):
            X[k] = rng.uniform(-0.1, 0.1, n)
        elif lab.startswith("hfv_eta"):
            X[k] = x0[k] + rng.uniform(-0.5, 0.5, n)
    return X


@pytest.mark.parametrize("case", ACTUATOR_CASES)
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("engine", ENGINES)
def test_fused_rhs_equals_interconnect(case, controller, engine):
    rng = np.random.default_rng(abs(hash((case, controller))) % 2**32)
    spec = ClosedLoopSpec(controller, case, "tuned")
    sys = spec.build()
    x0 = spec.initial_state(sys)
    # non-zero disturbances so their paths are exercised too
    u = np.array([8000.0, 86000.0, 1e-2, -1e-4, 3e-3])
    loop = fuse(spec, tuple(u), engine, t_final=300.0)
    assert loop.nstates == sys.nstates
    X = _random_states(sys, x0, rng, N_POINTS)
    T = rng.uniform(0.0, 300.0, N_POINTS)
    ref = np.stack([sys._rhs(T[i], X[:, i], u) for i in range(N_POINTS)], axis=1)
    got = np.stack([loop.rhs(T[i], X[:, i]) for i in range(N_POINTS)], axis=1)
    # relative to each component's scale over the points: the filter rows
    # cancel ωn²·V_c against ωn²·V_ref (both ≈ 7), so a pointwise relative
    # test would measure that cancellation, not the fusion
    scale = np.max(np.abs(ref), axis=1, keepdims=True)
    assert np.all(np.abs(got - ref) <= 1e-12 * scale)


@pytest.mark.parametrize("engine", ENGINES)
def test_fused_outputs_equal_interconnect(engine):
    """Vectorised outputs over a grid equal python-control's output map."""
    rng = np.random.default_rng(7)
    spec = ClosedLoopSpec("aatc", "hysteresis", "tuned")
    sys = spec.build()
    x0 = spec.initial_state(sys)
    u = np.array([8000.0, 86000.0, 0.0, 0.0, 0.0])
    loop = fuse(spec, tuple(u), engine)
    X = _random_states(sys, x0, rng, 200)
    T = rng.uniform(0.0, 200.0, 200)
    ref = np.stack([sys._out(T[i], X[:, i], u) for i in range(200)], axis=1)
    got = loop.outputs(T, X)
    assert list(loop.output_labels) == list(sys.output_labels)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-300)


def test_fused_jacobian_matches_central_differences():
    """Forward-difference Jacobian against independent central differences.

    Central differences with step 1e-6·max(|x|, 1) have error O(h²·f''') while
    the forward ones have O(h·f''); 1e-4 relative to the largest entry of
    each row bounds both for this smooth region (ideal actuators, t = 1 s).
    """
    spec = ClosedLoopSpec("aatc", "ideal", "tuned")
    sys = spec.build()
    x = spec.initial_state(sys)
    # move off e = 0, where |e| in the adaptive laws has a kink
    for lab, dv in (("hfv_V", 0.3), ("hfv_h", -2.0), ("hfv_gamma", 1e-3), ("hfv_theta", 2e-3),
                    ("hfv_Q", 1e-3)):
        x[sys.state_labels.index(lab)] += dv
    loop = fuse(spec, (8000.0, 86000.0, 0.0, 0.0, 0.0), "numpy")
    J = loop.jac(1.0, x)
    Jc = np.empty_like(J)
    for j in range(x.size):
        h = 1e-6 * max(abs(x[j]), 1.0)
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        Jc[:, j] = (loop.rhs(1.0, xp) - loop.rhs(1.0, xm)) / (2 * h)
    row = np.max(np.abs(Jc), axis=1, keepdims=True)
    assert np.all(np.abs(J - Jc) <= 1e-4 * row + 1e-12)


@pytest.mark.parametrize("method", ["CVODE-Adams", "CVODE-BDF", "LSODA"])
def test_backends_agree_on_a_short_run(method):
    """Same solver, same equations: the two backends' histories coincide.

    The right-hand sides are equal bit for bit, so every method takes the same
    steps on both backends (CVODE's difference-quotient Jacobian included) and
    the states are identical; the outputs differ by the rounding of
    vectorised vs per-sample evaluation. 1e-6 of each signal's range is the
    issue's acceptance for the 200 s runs.
    """
    sc = Scenario(case="hysteresis", controller="aatc", t_final=10.0,
                  solver=SolverSettings(method))
    a, b = run(sc, backend="fast"), run(sc, backend="interconnect")
    assert a.ok and b.ok
    assert a.solver_stats["rhs_calls"] == b.solver_stats["rhs_calls"]
    np.testing.assert_array_equal(a.states, b.states)
    assert a.output_labels == tuple(b.output_labels)
    np.testing.assert_array_equal(a.t, b.t)
    span = np.ptp(b.outputs, axis=1, keepdims=True)
    assert np.all(np.abs(a.outputs - b.outputs) <= 1e-6 * np.maximum(span, 1e-12))


def test_unknown_engine_is_rejected():
    spec = ClosedLoopSpec("aatc", "ideal", "tuned")
    with pytest.raises(ValueError, match="engine"):
        fuse(spec, (8000.0, 86000.0, 0.0, 0.0, 0.0), "cuda")


@pytest.mark.slow
def test_six_comparison_runs_agree_between_backends():
    """Issue 5 acceptance: each signal within 1e-6 of its range, all six runs."""
    from hfvctl.study import comparison_scenarios, run_many

    scenarios = comparison_scenarios()
    fast = run_many(scenarios, backend="fast", jobs=2)
    slow = run_many(scenarios, backend="interconnect", jobs=2)
    for a, b in zip(fast, slow):
        assert a.ok and b.ok, (a.message, b.message)
        span = np.ptp(b.outputs, axis=1, keepdims=True)
        worst = np.max(np.abs(a.outputs - b.outputs) / np.maximum(span, 1e-12))
        assert worst <= 1e-6, (a.scenario.label(), worst)
