"""Tests of hfvctl.model.trim: trim values (SPEC 2), independent trim checks,
linearisation vs finite differences of the oracle, modes and zeros."""

import math
import re
import warnings

import numpy as np
import oracle
import pytest
import scipy.linalg
from conftest import SPEC_STATES

from hfvctl.model.params import HFVParams
from hfvctl.model.trim import (
    NoTrimError,
    calibrate_flexible_forcing,
    linearize_cruise,
    modal_summary,
    trim_cruise,
)

ZETA1, ZETA2, OMEGA1, OMEGA2 = 0.02, 0.02, 21.6, 50.5  # SPEC 2 table
HS = 21358.8  # SPEC 2 table, ft

COUPLED = oracle.COUPLED
_P = oracle.params


def _scaled_trim_residual(rates, P, V):
    """The five trim equations of SPEC 2, each divided by a natural scale."""
    return np.array([rates[0] / P["g"], rates[2] * V / P["g"], rates[4],
                     rates[6] / P["omega1"] ** 2, rates[8] / P["omega2"] ** 2])


@pytest.fixture(scope="module")
def cruise():
    return trim_cruise(7700.0, 85000.0)


@pytest.fixture(scope="module")
def lin(cruise):
    return linearize_cruise(trim=cruise)


# ------------------------------------------------------------------ trim values
def test_cruise_trim_reproduces_spec_values(cruise):
    tr = cruise
    # SPEC: alpha = theta ~ 1.6459 deg, Phi ~ 0.2681, delta_e ~ 12.543 deg;
    # tolerance = half a unit of the last digit SPEC prints.
    assert math.degrees(tr.alpha) == pytest.approx(1.6459, abs=5e-5)
    assert math.degrees(tr.states[3]) == pytest.approx(1.6459, abs=5e-5)
    assert tr.states[3] - tr.states[2] == tr.alpha
    assert tr.inputs[0] == pytest.approx(0.2681, abs=5e-5)
    assert math.degrees(tr.inputs[1]) == pytest.approx(12.543, abs=5e-4)
    # The calibration makes Table 1's eta exact (SPEC 2); 1e-9 = trim tolerance.
    assert tr.states[5] == pytest.approx(0.97, rel=1e-9)
    assert tr.states[7] == pytest.approx(0.7967, rel=1e-9)
    # Conditions and the zero rates that define a cruise trim.
    assert (tr.states[0], tr.states[1], tr.states[2]) == (7700.0, 85000.0, 0.0)
    assert tr.states[4] == tr.states[6] == tr.states[8] == 0.0
    assert 0.0 <= tr.residual < 1e-9


def test_second_trim_reproduces_spec_values():
    tr = trim_cruise(8000.0, 86000.0)
    # SPEC: alpha ~ 1.573 deg, Phi ~ 0.270, delta_e ~ 12.37 deg (half-unit tolerances).
    assert math.degrees(tr.alpha) == pytest.approx(1.573, abs=5e-4)
    assert tr.inputs[0] == pytest.approx(0.270, abs=5e-4)
    assert math.degrees(tr.inputs[1]) == pytest.approx(12.37, abs=5e-3)
    assert tr.residual < 1e-9


@pytest.mark.parametrize("V,h", [(7700.0, 85000.0), (8000.0, 86000.0)])
def test_trim_is_an_equilibrium_of_the_oracle(V, h, oracle_rhs):
    tr = trim_cruise(V, h)
    P = _P()
    rates = oracle_rhs(tr.states, tr.inputs, P)
    # 1e-9 in natural units (g, g/V, 1/s^2, omega^2): the trim tolerance.
    assert np.max(np.abs(_scaled_trim_residual(rates, P, V))) < 1e-9
    # Kinematic rates are zero exactly in level flight (sin 0 = 0, Q = eta_dot = 0).
    assert rates[1] == rates[3] == rates[5] == rates[7] == 0.0


@pytest.mark.parametrize("params", ["default", "coupled"])
def test_trim_matches_independent_fsolve_trim(params, oracle_trim):
    P = _P() if params == "default" else _P(**COUPLED)
    tr = trim_cruise(7700.0, 85000.0, HFVParams(**P))
    x, u = oracle_trim(7700.0, 85000.0, P)
    # 1e-9 relative: both solutions satisfy the same equations to ~1e-13 and
    # the trim Jacobian is well conditioned (errors below ~1e-12 observed).
    np.testing.assert_allclose(tr.states, x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(tr.inputs, u, rtol=1e-9)


def test_climb_trim(oracle_rhs):
    gamma = 0.01
    tr = trim_cruise(7700.0, 85000.0, gamma=gamma)
    assert tr.states[2] == gamma and tr.gamma == gamma
    assert tr.alpha == pytest.approx(tr.states[3] - gamma, abs=1e-15)
    rates = oracle_rhs(tr.states, tr.inputs, _P())
    # hdot = V sin gamma (one multiplication: 1e-14 relative covers it).
    assert rates[1] == pytest.approx(7700.0 * math.sin(gamma), rel=1e-14)
    assert np.max(np.abs(_scaled_trim_residual(rates, _P(), 7700.0))) < 1e-9
    assert rates[3] == rates[5] == rates[7] == 0.0  # Q = eta dots = 0
    # Climbing at the same speed needs more thrust than cruising (physics:
    # T ~ D + m g sin gamma).
    assert tr.inputs[0] > trim_cruise(7700.0, 85000.0).inputs[0]


@pytest.mark.parametrize("V,h", [(2000.0, 85000.0), (7700.0, 150000.0)])
def test_no_trim_raises_with_residual(V, h):
    # Too little dynamic pressure: lift = m g needs an unphysical alpha/delta_e.
    with pytest.raises(ValueError, match="residual"):
        trim_cruise(V, h)


@pytest.mark.parametrize("kwargs,pattern", [
    (dict(V=-5.0), r"\bV\b.*-5"),
    (dict(V=0.0), r"\bV\b.*0"),
    (dict(V=math.nan), r"\bV\b.*nan"),
    (dict(h=math.inf), r"\bh\b.*inf"),
    (dict(gamma=math.nan), r"\bgamma\b.*nan"),
])
def test_invalid_condition_raises_naming_the_value(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        trim_cruise(**kwargs)


def _quiet_failure(pattern, *args, **kwargs):
    """trim_cruise(*args, **kwargs) raises a NoTrimError matching ``pattern``
    and emits no warning at all (numpy overflow warnings included)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(NoTrimError, match=pattern) as exc:
            trim_cruise(*args, **kwargs)
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []
    assert isinstance(exc.value, ValueError)
    return str(exc.value)


@pytest.mark.parametrize("V,h", [(1e308, 85000.0), (7700.0, -3e7)])
def test_overflowing_condition_raises_clearly_without_warnings(V, h):
    # 1e308^2 overflows qbar; h = -3e7 ft overflows exp((h0 - h)/hs) (it used
    # to escape as an OverflowError from math.exp).
    _quiet_failure(r"dynamic pressure rho\(h\) V\^2 / 2 overflows", V, h)


@pytest.mark.parametrize("args,kwargs,bound,value", [
    # h = -100 ft: the exponential density is 53.7 rho0, the drag needs Phi = 8.4.
    ((7700.0, -100.0), {}, r"Phi = 8\.4 is above its upper bound 1\.5", ("Phi", 8.3972)),
    ((1e5, 85000.0), {}, r"Phi = 26\.4 is above its upper bound 1\.5", ("Phi", 26.367)),
    # a steep dive needs negative thrust
    ((7700.0, 85000.0), {"gamma": -0.2}, r"Phi = -0\.0166 is below its lower bound 0",
     ("Phi", -0.016582)),
    # too little dynamic pressure for the elevator to balance the moment
    ((3000.0, 85000.0), {}, r"\|delta_e\| = 60\.7 deg is not below its bound 45 deg",
     ("delta_e", math.radians(60.746))),
])
def test_unphysical_trim_names_the_bound(args, kwargs, bound, value, oracle_trim):
    msg = _quiet_failure(bound, *args, **kwargs)
    assert msg.startswith("no physical trim") and "the trim equations are solved" in msg
    assert "solver found no solution" not in msg
    # Independent: the oracle's fsolve trim is that same unphysical root.
    x, u = oracle_trim(args[0], args[1], _P(), kwargs.get("gamma", 0.0))
    got = u[0] if value[0] == "Phi" else u[1]
    # the values quoted to 5 significant digits
    assert got == pytest.approx(value[1], rel=5e-5)


@pytest.mark.parametrize("V,h,extra", [
    (2000.0, 85000.0, r"\|delta_e\| = 108 deg is not below its bound 45 deg"),
    (7700.0, 150000.0, r"\|alpha\| = 25\.2 deg is not below its bound 20 deg"),
    (7700.0, 1e9, r"qbar = 0 lbf/ft\^2"),  # the density underflows to 0
])
def test_unsolved_trim_says_so_without_warnings(V, h, extra):
    msg = _quiet_failure(r"the solver found no solution of the trim equations "
                         r"\(best scaled residual", V, h)
    assert re.search(extra, msg), msg
    assert "the trim equations are solved" not in msg


# ----------------------------------------------------------------- calibration
def test_calibration_gives_independent_values_and_target_eta(oracle_trim):
    P = _P(N1_a=0.0, N2_a=0.0)
    x, _ = oracle_trim(7700.0, 85000.0, P)
    alpha_star = x[3]
    p = calibrate_flexible_forcing(HFVParams())
    # 1e-9 relative: limited by the two trims' convergence (~1e-13).
    assert p.N1_a == pytest.approx(OMEGA1 ** 2 * 0.97 / alpha_star, rel=1e-9)
    assert p.N2_a == pytest.approx(OMEGA2 ** 2 * 0.7967 / alpha_star, rel=1e-9)
    # Other targets: the trim then has exactly those deflections.
    q = calibrate_flexible_forcing(HFVParams(N2_de=5.0), eta1=0.5, eta2=-0.25)
    assert q.N2_de == 0.0  # SPEC: all other N coefficients zero
    tr = trim_cruise(7700.0, 85000.0, q)
    assert tr.states[5] == pytest.approx(0.5, rel=1e-9)
    assert tr.states[7] == pytest.approx(-0.25, rel=1e-9)


def test_calibration_refuses_coupled_params():
    with pytest.raises(ValueError, match="psi"):
        calibrate_flexible_forcing(HFVParams(psi1=1.0))


# -------------------------------------------------------------- linearisation
def _central_jacobian(rhs, x0, u0, P):
    """Central differences with steps 1e-6 * max(1, |x|): truncation error
    ~ (step/scale)^2 and rounding ~ eps |f| / step, both < 1e-9 relative here."""
    x0, u0 = np.asarray(x0, float), np.asarray(u0, float)
    A, B = np.zeros((9, 9)), np.zeros((9, 2))
    for M, z0, which in ((A, x0, "x"), (B, u0, "u")):
        for j in range(z0.size):
            step = 1e-6 * max(1.0, abs(z0[j]))
            zp, zm = z0.copy(), z0.copy()
            zp[j] += step
            zm[j] -= step
            if which == "x":
                M[:, j] = (rhs(zp, u0, P) - rhs(zm, u0, P)) / (2 * step)
            else:
                M[:, j] = (rhs(x0, zp, P) - rhs(x0, zm, P)) / (2 * step)
    return A, B


def _assert_columns_close(got, ref, rtol):
    for j in range(ref.shape[1]):
        scale = np.max(np.abs(ref[:, j]))
        assert scale > 0.0, j
        err = np.max(np.abs(got[:, j] - ref[:, j])) / scale
        assert err <= rtol, (j, err)


# python-control's linearize uses forward differences with an absolute step
# 1e-6: truncation ~ 1e-6 |f''|/|f'| and rounding ~ eps |f| / 1e-6. The worst
# column is h (|f| ~ 2 ft/s^2 against df/dh ~ 3e-4 1/s^2: ~ 1e-5), so 1e-5
# relative per column (to the column's largest entry) is the accuracy to expect.
LIN_RTOL = 1e-5


@pytest.mark.parametrize("params", ["default", "coupled"])
def test_linearisation_matches_central_differences_of_oracle(params, oracle_rhs):
    P = _P() if params == "default" else _P(**COUPLED)
    tr = trim_cruise(7700.0, 85000.0, HFVParams(**P))
    sys = linearize_cruise(trim=tr)
    A, B = _central_jacobian(oracle_rhs, tr.states, tr.inputs, P)
    _assert_columns_close(sys.A, A, LIN_RTOL)
    _assert_columns_close(sys.B, B, LIN_RTOL)
    np.testing.assert_array_equal(sys.C, np.eye(9))
    np.testing.assert_array_equal(sys.D, np.zeros((9, 2)))


def test_linearisation_keeps_names(lin):
    assert lin.state_labels == list(SPEC_STATES)
    assert lin.input_labels == ["Phi", "delta_e"]
    assert lin.output_labels == list(SPEC_STATES)


def test_linearize_without_trim_argument_equals_with(cruise, lin):
    np.testing.assert_array_equal(linearize_cruise(7700.0, 85000.0).A, lin.A)


# The eta rows at trim are a cancellation, eta_ddot = -2 zeta w eta_dot - w^2 eta + N
# with w^2 eta ~ N ~ 450 (mode 1) and 2000 (mode 2); a forward difference
# with step 1e-6 then carries a rounding error of a few eps * 2000 / 1e-6 ~ 1e-6
# in those entries of A, which moves the flexible eigenvalues by about as much.
FLEX_ATOL = 1e-6


def test_flexible_block_is_exact_and_decoupled(lin):
    A = lin.A
    # psi = 0: rigid rows do not see eta (exactly zero), and the eta rows are
    # the linear oscillator [[0, 1], [-w^2, -2 zeta w]].
    np.testing.assert_array_equal(A[:5, 5:], 0.0)
    for i, (z, w) in enumerate(((ZETA1, OMEGA1), (ZETA2, OMEGA2))):
        k = 5 + 2 * i
        np.testing.assert_allclose(A[k:k + 2, k:k + 2], [[0.0, 1.0], [-w * w, -2 * z * w]],
                                   rtol=0.0, atol=FLEX_ATOL)
        # and the other flexible mode does not enter
        j = 5 + 2 * (1 - i)
        np.testing.assert_array_equal(A[k:k + 2, j:j + 2], 0.0)


def test_altitude_mode_is_at_zero(lin):
    # At a level trim every force depends on V and h only through
    # qbar = rho(h) V^2/2 (thrust depends on neither), and the explicit 1/V of
    # gammadot multiplies a zero bracket, so the V and h columns of A are
    # proportional: dA/dV = (dqbar/dV)/(dqbar/dh) dA/dh = -(2 hs / V) dA/dh.
    # A is therefore singular: the "altitude mode" is exactly 0.
    A = lin.A
    ratio = -2.0 * HS / 7700.0
    # each column carries <= 1e-5 relative error (LIN_RTOL), so the ratio 2e-5.
    np.testing.assert_allclose(A[:, 0], ratio * A[:, 1], rtol=2 * LIN_RTOL,
                               atol=2 * LIN_RTOL * np.max(np.abs(A[:, 0])))
    alt = modal_summary(lin).mode("altitude")
    assert len(alt) == 1
    # 1e-6 1/s: the zero eigenvalue moves by about ||dA|| ~ 1e-5 * 3e-4 (h column).
    assert abs(alt[0].eigenvalue) < 1e-6


def test_modes_match_spec(lin):
    ms = modal_summary(lin)
    sp = sorted((m.eigenvalue for m in ms.mode("short period")), key=lambda z: z.real)
    assert len(sp) == 2 and all(abs(lam.imag) == 0.0 for lam in sp)
    # SPEC/brief values to the 1e-3 given.
    assert sp[0].real == pytest.approx(-1.763, abs=1e-3)
    assert sp[1].real == pytest.approx(+1.694, abs=1e-3)
    ph = [m.eigenvalue for m in ms.mode("phugoid")]
    assert len(ph) == 2
    for lam in ph:
        # -0.0008 +- 0.0423j: half a unit of the last digit printed.
        assert lam.real == pytest.approx(-0.0008, abs=5e-5)
        assert abs(lam.imag) == pytest.approx(0.0423, abs=5e-5)
    assert ph[0] == pytest.approx(np.conj(ph[1]), abs=1e-15)


@pytest.mark.parametrize("label,zeta,omega", [("flexible 1", ZETA1, OMEGA1),
                                              ("flexible 2", ZETA2, OMEGA2)])
def test_flexible_poles_are_analytic(lin, label, zeta, omega):
    modes = modal_summary(lin).mode(label)
    lams = sorted((m.eigenvalue for m in modes), key=lambda z: z.imag)
    wd = omega * math.sqrt(1.0 - zeta ** 2)
    exact = [complex(-zeta * omega, -wd), complex(-zeta * omega, wd)]
    for lam, ref in zip(lams, exact):
        # psi = 0: A is block triangular, so the flexible eigenvalues are those
        # of the oscillator block, exact up to its FLEX_ATOL entry error.
        assert abs(lam - ref) <= FLEX_ATOL
    # brief's rounded values: -0.432 +- 21.60j, -1.01 +- 50.49j
    assert abs(lams[1] - {"flexible 1": -0.432 + 21.60j,
                          "flexible 2": -1.01 + 50.49j}[label]) < 5e-3
    for m in modes:
        # an eigenvalue error FLEX_ATOL changes zeta = -Re/|lambda| by FLEX_ATOL/omega
        assert m.damping == pytest.approx(zeta, abs=FLEX_ATOL / omega)
        assert m.frequency == pytest.approx(omega, abs=FLEX_ATOL)


def test_all_eigenvalues_match_independent_jacobian(cruise, lin, oracle_rhs):
    A, _ = _central_jacobian(oracle_rhs, cruise.states, cruise.inputs, _P())
    ref = np.linalg.eigvals(A)
    got = np.array([m.eigenvalue for m in modal_summary(lin).modes])
    assert got.size == 9
    for lam in ref:
        # 1e-4 * max(|lambda|, 0.01): A agrees to ~1e-5 per column; the slow
        # phugoid and the zero mode are the most sensitive (x10), floor 0.01 1/s.
        assert np.min(np.abs(got - lam)) <= 1e-4 * max(abs(lam), 0.01), lam


def _rosenbrock_zeros(A, B, C):
    """Invariant zeros: finite generalised eigenvalues of [[A, B], [C, 0]]."""
    n, m = B.shape
    p = C.shape[0]
    M = np.block([[A, B], [C, np.zeros((p, m))]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    z = scipy.linalg.eigvals(M, N)
    return np.sort_complex(z[np.isfinite(z)])


def test_elevator_to_altitude_zero_is_non_minimum_phase(cruise, lin, oracle_rhs):
    ms = modal_summary(lin)
    z = np.asarray(ms.zeros_de_h)
    rhp = z[z.real > 0]
    assert rhp.size == 1
    # SPEC "near +3.5"; brief "+3.50": half a unit of the last digit.
    assert rhp[0].real == pytest.approx(3.50, abs=5e-3)
    assert abs(rhp[0].imag) < 1e-9
    # Independent: zeros of the rigid subsystem (psi = 0, so eta does not feed
    # back and the flexible modes are unobservable from h) from the oracle's
    # central-difference Jacobian.
    A, B = _central_jacobian(oracle_rhs, cruise.states, cruise.inputs, _P())
    C = np.zeros((1, 5))
    C[0, 1] = 1.0
    ref = _rosenbrock_zeros(A[:5, :5], B[:5, [1]], C)
    assert z.size == ref.size
    # 1e-4 * max(|z|, 0.01): same sensitivity argument as for the eigenvalues.
    for zr in ref:
        assert np.min(np.abs(z - zr)) <= 1e-4 * max(abs(zr), 0.01), zr
    C2 = np.zeros((2, 5))
    C2[0, 0] = C2[1, 1] = 1.0
    ref2 = _rosenbrock_zeros(A[:5, :5], B[:5], C2)
    zm = np.asarray(ms.zeros_mimo)
    assert zm.size == ref2.size
    for zr in ref2:
        assert np.min(np.abs(zm - zr)) <= 1e-4 * max(abs(zr), 0.01), zr


def test_a_trim_is_computed_once_per_vehicle_and_cannot_be_changed_by_its_users():
    """trim_cruise is memoised on (V, h, γ, params): an equal parameter set gives the same
    result object, another vehicle another one, and the arrays every caller shares are
    read-only, so no caller can change what the next one gets."""
    a = trim_cruise(7700.0, 85000.0, HFVParams())
    b = trim_cruise(7700.0, 85000.0, HFVParams())      # equal, not the same object
    assert a is b
    other = trim_cruise(7700.0, 85000.0, HFVParams().replace(m=HFVParams().m * 1.05))
    assert other is not a and not np.array_equal(other.inputs, a.inputs)
    for arr in (a.states, a.inputs):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0.0
    np.testing.assert_allclose(a.states[0], 7700.0)
