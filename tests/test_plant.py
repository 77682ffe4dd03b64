"""Tests of the plant block hfvctl.model.plant.hfv_plant against the independent oracle."""

import math

import numpy as np
import oracle
import pytest
from conftest import SPEC_STATES

from hfvctl.model.params import HFVParams
from hfvctl.model.plant import PLANT_OUTPUTS, hfv_plant

COUPLED = oracle.COUPLED
_oracle_params = oracle.params


def _random_points(rng, n=20):
    """States and inputs spread over (and beyond) the flight envelope."""
    lo = np.array([5000.0, 60000.0, -0.1, -0.15, -0.3, -2.0, -5.0, -2.0, -5.0])
    hi = np.array([10000.0, 110000.0, 0.1, 0.2, 0.3, 2.0, 5.0, 2.0, 5.0])
    X = rng.uniform(lo, hi, size=(n, 9))
    U = rng.uniform([0.0, -0.4], [1.2, 0.4], size=(n, 2))
    return X, U


def _close(actual, ref, floor, rtol):
    """Per component |a - r| <= rtol * max(|r|, floor)."""
    err = np.abs(np.asarray(actual) - ref)
    return np.all(err <= rtol * np.maximum(np.abs(ref), floor)), err / np.maximum(
        np.abs(ref), floor)


def test_labels_follow_spec():
    plant = hfv_plant()
    assert plant.state_labels == list(SPEC_STATES)
    assert plant.input_labels == ["Phi", "delta_e"]
    assert plant.output_labels[:9] == list(SPEC_STATES)
    assert {"alpha", "qbar", "T", "D", "L", "M", "N1", "N2"} <= set(plant.output_labels)
    dist = hfv_plant(disturbance_inputs=True)
    assert dist.input_labels == ["Phi", "delta_e", "d_V", "d_gamma", "d_Q"]


def test_dynamics_match_oracle_with_coupling_and_all_forcing(oracle_rhs):
    P = _oracle_params(**COUPLED)
    plant = hfv_plant(HFVParams(**P))
    X, U = _random_points(np.random.default_rng(20240501))
    for x, u in zip(X, U):
        ref = oracle_rhs(x, u, P)
        got = plant.dynamics(0.0, x, u)
        # 1e-12 relative: the two codes differ only in the order of floating
        # point operations (Cramer's rule vs LU for the 2x2 solve, expression
        # grouping), a few ulp amplified by cancellation in the force sums.
        # The floor 1e-9 (in each state's rate unit) covers rates that are
        # exactly zero in one code and a rounding residue in the other.
        ok, rel = _close(got, ref, 1e-9, 1e-12)
        assert ok, dict(zip(SPEC_STATES, rel))


def test_coupling_actually_changes_the_flexible_and_pitch_rates(oracle_rhs):
    # Guard for the test above: psi != 0 must matter at these points,
    # otherwise agreement would not exercise the coupled solve.
    P0 = _oracle_params(**{**COUPLED, "psi1": 0.0, "psi2": 0.0})
    P1 = _oracle_params(**COUPLED)
    X, U = _random_points(np.random.default_rng(20240501), 3)
    for x, u in zip(X, U):
        r0, r1 = oracle_rhs(x, u, P0), oracle_rhs(x, u, P1)
        for k in (4, 6, 8):  # Qdot, eta1_ddot, eta2_ddot
            assert abs(r1[k] - r0[k]) > 1e-3 * abs(r0[k])


def test_default_block_matches_oracle_defaults(oracle_rhs):
    P = oracle.default_params()
    plant = hfv_plant()
    x = np.array([7700.0, 85000.0, 0.01, 0.04, 0.02, 0.9, 0.1, 0.8, -0.2])
    u = np.array([0.3, 0.2])
    ok, rel = _close(plant.dynamics(0.0, x, u), oracle_rhs(x, u, P), 1e-9, 1e-12)
    assert ok, rel


def test_disturbances_add_to_Vdot_gammadot_Qdot(oracle_rhs):
    P = _oracle_params(**COUPLED)
    plant = hfv_plant(HFVParams(**P), disturbance_inputs=True)
    rng = np.random.default_rng(7)
    X, U = _random_points(rng, 5)
    for x, u in zip(X, U):
        d = rng.uniform(-1.0, 1.0, 3) * np.array([5.0, 0.01, 0.1])
        base = plant.dynamics(0.0, x, np.r_[u, 0.0, 0.0, 0.0])
        pert = plant.dynamics(0.0, x, np.r_[u, d])
        # Unaffected components are bit-for-bit unchanged.
        for k in (1, 3, 5, 6, 7, 8):
            assert pert[k] == base[k], SPEC_STATES[k]
        # Affected ones shift by d, up to one rounding of the sum (4 ulp of
        # the larger operand).
        for k, dk in zip((0, 2, 4), d):
            assert abs((pert[k] - base[k]) - dk) <= 4 * np.spacing(max(abs(pert[k]),
                                                                         abs(base[k])))
        ok, rel = _close(pert, oracle_rhs(x, u, P, tuple(d)), 1e-9, 1e-12)
        assert ok, rel


def test_outputs_are_states_then_derived_signals():
    P = _oracle_params(**COUPLED)
    plant = hfv_plant(HFVParams(**P))
    X, U = _random_points(np.random.default_rng(11), 5)
    names = plant.output_labels
    for x, u in zip(X, U):
        y = dict(zip(names, plant.output(0.0, x, u)))
        for k, n in enumerate(SPEC_STATES):
            assert y[n] == x[k]
        alpha = x[3] - x[2]
        assert y["alpha"] == alpha  # one subtraction: exact
        F = oracle.forces(x[0], x[1], alpha, u[0], u[1], P)
        rho = P["rho0"] * math.exp(-(x[1] - P["h0"]) / P["hs"])
        # 1e-12 relative: same formulas, different grouping of products.
        assert y["qbar"] == pytest.approx(rho * x[0] ** 2 / 2, rel=1e-12)
        for n in ("qbar", "T", "D", "L", "M", "N1", "N2"):
            assert y[n] == pytest.approx(F[n], rel=1e-12), n


@pytest.mark.parametrize("disturbance_inputs", [False, True])
def test_all_zero_state_and_input_give_finite_values(disturbance_inputs):
    # python-control evaluates blocks at zero signals (V = 0 there).
    plant = hfv_plant(HFVParams(**_oracle_params(**COUPLED)),
                      disturbance_inputs=disturbance_inputs)
    x, u = np.zeros(plant.nstates), np.zeros(plant.ninputs)
    dx = plant.dynamics(0.0, x, u)
    y = plant.output(0.0, x, u)
    assert dx.shape == (9,) and np.all(np.isfinite(dx))
    assert y.shape == (len(PLANT_OUTPUTS),) and np.all(np.isfinite(y))


def test_rejects_non_params():
    with pytest.raises(ValueError, match="HFVParams"):
        hfv_plant(params={"m": 300.0})
