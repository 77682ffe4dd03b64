"""Tests of hfvctl.blocks.lqr: the LQR + integral baseline.

References computed independently of the module: the Riccati solution by
scipy, the design model assembled by hand from the linearisation, loop
margins from closed-loop eigenvalues, the bending poles from their analytic
form, python-control's own state-feedback block, finite differences of the
block, and the linearised closed loop against the nonlinear one.
"""

import math

import control as ct
import numpy as np
import oracle
import pytest
import scipy.linalg

import hfvctl
from hfvctl.blocks.actuators import ideal_actuator
from hfvctl.blocks.lqr import (
    INTEGRAL_STATES,
    LQR_INPUTS,
    LQR_OUTPUTS,
    LQRParams,
    design_lqr,
    loop_transfer,
    lqr_controller,
)
from hfvctl.blocks.reference import reference_filter
from hfvctl.model.params import HFVParams
from hfvctl.model.plant import hfv_plant
from hfvctl.model.trim import linearize_cruise

ZETA1, ZETA2, OMEGA1, OMEGA2 = 0.02, 0.02, 21.6, 50.5  # SPEC 2 table
RIGID = ["V", "h", "gamma", "theta", "Q"]


@pytest.fixture(scope="module")
def design():
    return design_lqr()


def _augmented_by_hand(trim):
    """[[A_rr, 0], [C, 0]], [[B_r], [0]] with C picking V and h (psi = 0:
    the rigid rows do not see eta, so the rigid block is the design model)."""
    lin = linearize_cruise(trim=trim)
    A = np.zeros((7, 7))
    A[:5, :5] = lin.A[:5, :5]
    A[5, 0] = A[6, 1] = 1.0
    B = np.zeros((7, 2))
    B[:5] = lin.B[:5]
    return A, B


def _block_inputs(x, V_ref, h_ref, h_ref_dot):
    return np.array([x[0], x[1], x[2], x[3], x[4], V_ref, h_ref, h_ref_dot])


# ------------------------------------------------------------------ design
def test_gain_solves_the_riccati_equation(design):
    A, B = _augmented_by_hand(design.trim)
    np.testing.assert_array_equal(design.A, A)
    np.testing.assert_array_equal(design.B, B)
    w = design.weights
    Q = np.diag([w.V, w.h, w.gamma, w.theta, w.Q, w.I_V, w.I_h])
    R = np.diag([w.Phi, w.delta_e])
    S = scipy.linalg.solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ S)
    # 1e-8 relative: two ARE solvers (slycot-free python-control and scipy)
    # on a problem whose closed-loop poles are O(1); observed ~1e-11.
    np.testing.assert_allclose(design.K, K, rtol=1e-8, atol=1e-8 * np.max(np.abs(K)))
    np.testing.assert_allclose(design.S, S, rtol=1e-8, atol=1e-8 * np.max(np.abs(S)))
    assert design.K.shape == (2, 7)
    assert design.state_labels == ("V", "h", "gamma", "theta", "Q", "I_V", "I_h")


def test_closed_loop_poles_are_eigenvalues_of_A_minus_BK(design):
    eig = np.sort_complex(np.linalg.eigvals(design.A - design.B @ design.K))
    got = np.sort_complex(design.poles)
    assert got.size == 7
    # 1e-9 relative to the pole size: eigenvalues of a 7x7 matrix, O(1) poles.
    for lam in eig:
        assert np.min(np.abs(got - lam)) <= 1e-9 * max(1.0, abs(lam))
    assert np.all(design.poles.real < 0.0)


def test_residualisation_is_truncation_when_psi_is_zero(design):
    lin = linearize_cruise(trim=design.trim)
    # psi = 0: A_rf = 0 exactly, so A_rr - A_rf A_ff^-1 A_fr = A_rr.
    np.testing.assert_array_equal(lin.A[:5, 5:], 0.0)
    np.testing.assert_allclose(design.design_model.A, lin.A[:5, :5], rtol=1e-14, atol=0)
    np.testing.assert_allclose(design.design_model.B, lin.B[:5], rtol=1e-14, atol=0)
    assert design.design_model.state_labels == RIGID


def test_residualised_model_does_not_depend_on_psi(design):
    # eta_dot = eta_ddot = 0 removes psi from Qdot = (M + psi eta_ddot)/Iyy,
    # and M = 0 at trim for any psi, so the reduced model is the psi = 0 one.
    coupled = design_lqr(HFVParams(**oracle.params(**oracle.COUPLED)))
    np.testing.assert_allclose(coupled.trim.states[:5], design.trim.states[:5], rtol=1e-9,
                               atol=1e-12)
    # Each linearisation column carries ~1e-5 relative error (test_trim's LIN_RTOL).
    for j in range(5):
        ref = design.design_model.A[:, j]
        scale = max(np.max(np.abs(ref)), 1e-300)
        assert np.max(np.abs(coupled.design_model.A[:, j] - ref)) <= 2e-5 * scale, j
    # ... while the truncated rigid block of the coupled model is different
    lin = linearize_cruise(trim=coupled.trim)
    assert np.max(np.abs(lin.A[4, :5] - design.design_model.A[4, :5])) > 1e-3 * np.max(
        np.abs(design.design_model.A[4, :5]))


def test_full_flexible_closed_loop_is_stable_with_rigid_and_bending_poles(design):
    full = np.asarray(design.full_poles)
    assert full.size == 11
    assert np.max(full.real) < 0.0
    # psi = 0: the bending modes do not feed the rigid states and the gain
    # does not see eta, so the spectrum is the rigid closed loop plus the
    # open-loop bending poles -zeta w +- j w sqrt(1 - zeta^2).
    bending = []
    for z, w in ((ZETA1, OMEGA1), (ZETA2, OMEGA2)):
        wd = w * math.sqrt(1.0 - z * z)
        bending += [complex(-z * w, wd), complex(-z * w, -wd)]
    expected = list(design.poles) + bending
    for lam in expected:
        # 1e-6: the bending block of A carries FLEX_ATOL = 1e-6 (test_trim).
        assert np.min(np.abs(full - lam)) <= 1e-6 * max(1.0, abs(lam)), lam


def test_coupled_bending_is_destabilised_as_documented():
    # Module docstring: with the tests' coupled set (psi = 400, -300) the
    # rigid-body gain drives the first bending mode unstable.
    d = design_lqr(HFVParams(**oracle.params(**oracle.COUPLED)))
    worst = d.full_poles[np.argmax(d.full_poles.real)]
    assert worst.real > 0.0
    assert abs(abs(worst.imag) - 18.5) < 0.5  # near the coupled mode 1 (18.5 rad/s)
    assert np.all(d.poles.real < 0.0)  # the design model itself is fine
    assert math.isnan(d.margins["delta_e"].gain_margin_lower)


# ----------------------------------------------------------------- margins
def _loop_by_hand(A, B, K, i, s):
    """K_i (sI - A + B_j K_j)^-1 B_i, j the other input, by a linear solve."""
    j = 1 - i
    Acl = A - np.outer(B[:, j], K[j])
    return K[i] @ np.linalg.solve(s * np.eye(A.shape[0]) - Acl, B[:, i])


def _full_loop(design):
    """Full 9-state model + integrators and the padded gain (independent assembly)."""
    lin = linearize_cruise(trim=design.trim)
    A = np.zeros((11, 11))
    A[:9, :9] = lin.A
    A[9, 0] = A[10, 1] = 1.0
    B = np.zeros((11, 2))
    B[:9] = lin.B
    K = np.zeros((2, 11))
    K[:, :5] = design.K[:, :5]
    K[:, 9:] = design.K[:, 5:]
    return A, B, K


def _stable_with_gain(A, B, K, i, k):
    gains = np.ones(2)
    gains[i] = k
    return np.max(np.linalg.eigvals(A - B @ np.diag(gains) @ K).real) < 0.0


@pytest.mark.parametrize("i,signal", [(0, "Phi"), (1, "delta_e")])
def test_loop_transfer_matches_hand_computation(design, i, signal):
    L = loop_transfer(design.A, design.B, design.K, i)
    for w in (0.01, 0.3, 2.0, OMEGA1):
        ref = _loop_by_hand(design.A, design.B, design.K, i, 1j * w)
        # 1e-9 relative: two exact evaluations of the same rational function.
        assert abs(complex(L(1j * w)) - ref) <= 1e-9 * abs(ref)


@pytest.mark.parametrize("signal", ["Phi", "delta_e"])
def test_lqr_guarantees_hold_on_the_design_model(design, signal):
    m = design.design_margins[signal]
    # Diagonal R: the LQR return difference gives |1 + L_i| >= 1 for each loop
    # (hence PM >= 60 deg and gain reduction to 1/2 tolerated, any increase).
    # 1e-6 for the frequency grid and rounding.
    assert m.stability_margin >= 1.0 - 1e-6
    assert m.phase_margin >= 60.0 - 1e-6
    assert m.gain_margin_lower <= 0.5
    assert m.gain_margin_upper == math.inf
    i = ("Phi", "delta_e").index(signal)
    w = np.logspace(-3, 3, 600)
    ret = [abs(1.0 + _loop_by_hand(design.A, design.B, design.K, i, 1j * x)) for x in w]
    assert min(ret) >= 1.0 - 1e-9


@pytest.mark.parametrize("i,signal", [(0, "Phi"), (1, "delta_e")])
def test_gain_margins_are_where_the_eigenvalues_cross(design, i, signal):
    A, B, K = _full_loop(design)
    m = design.margins[signal]
    assert _stable_with_gain(A, B, K, i, 1.0)
    lo, hi = m.gain_margin_lower, m.gain_margin_upper
    if lo > 0.0:
        # 1e-4 relative either side of the reported boundary.
        assert _stable_with_gain(A, B, K, i, lo * (1 + 1e-4))
        assert not _stable_with_gain(A, B, K, i, lo * (1 - 1e-4))
    else:
        assert _stable_with_gain(A, B, K, i, 1e-3)
    assert hi == math.inf
    for k in (2.0, 10.0, 1e3):
        assert _stable_with_gain(A, B, K, i, k)
    for k in np.geomspace(max(lo, 1e-3) * 1.01, 1.0, 25):
        assert _stable_with_gain(A, B, K, i, k)
    # the phase margin: |L(j wc)| = 1 and 180 + angle = PM
    Lc = _loop_by_hand(A, B, K, i, 1j * m.gain_crossover)
    assert abs(abs(Lc) - 1.0) < 1e-6
    assert (180.0 + math.degrees(np.angle(Lc))) % 360.0 == pytest.approx(m.phase_margin,
                                                                        abs=1e-4)


@pytest.mark.parametrize("signal", ["Phi", "delta_e"])
def test_full_model_margins_equal_design_margins_when_psi_is_zero(design, signal):
    # psi = 0: the eta modes are unobservable through K, so L_i is the same.
    a, b = design.margins[signal], design.design_margins[signal]
    assert a.phase_margin == pytest.approx(b.phase_margin, rel=1e-6)
    assert a.gain_crossover == pytest.approx(b.gain_crossover, rel=1e-6)
    assert a.stability_margin == pytest.approx(b.stability_margin, rel=1e-6)
    assert a.gain_margin_upper == b.gain_margin_upper


def test_loop_bandwidth_is_well_below_the_first_bending_mode(design):
    A, B, K = _full_loop(design)
    for i, signal in enumerate(("Phi", "delta_e")):
        m = design.margins[signal]
        assert m.gain_crossover < OMEGA1 / 3.0
        # loop gain at the first bending frequency below -6 dB
        assert abs(_loop_by_hand(A, B, K, i, 1j * OMEGA1)) < 0.5
    # closed-loop rigid poles at least 5x slower than the bending
    assert np.max(np.abs(design.poles)) < OMEGA1 / 5.0


# ----------------------------------------------------------------- block
@pytest.fixture(scope="module")
def block(design):
    return lqr_controller(design)


def test_block_signals(block):
    assert block.state_labels == list(INTEGRAL_STATES)
    assert block.input_labels == list(LQR_INPUTS)
    assert block.output_labels == list(LQR_OUTPUTS)
    assert set(LQR_INPUTS) <= {"V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot",
                               "h_ref", "h_ref_dot"}


def test_block_at_trim_outputs_the_trim_inputs_exactly(design, block):
    x = design.trim.states
    u = _block_inputs(x, x[0], x[1], 0.0)
    out = block.output(0.0, np.zeros(2), u)
    assert out[0] == design.trim.inputs[0]
    assert out[1] == design.trim.inputs[1]
    assert out[2] == 0.0 and out[3] == 0.0
    np.testing.assert_array_equal(block.dynamics(0.0, np.zeros(2), u), [0.0, 0.0])


def test_block_is_finite_for_zero_inputs(block):
    out = block.output(0.0, np.zeros(2), np.zeros(len(LQR_INPUTS)))
    assert np.all(np.isfinite(out))
    assert np.all(np.isfinite(block.dynamics(0.0, np.zeros(2), np.zeros(len(LQR_INPUTS)))))


def _central(f, z, j, step):
    zp, zm = z.copy(), z.copy()
    zp[j] += step
    zm[j] -= step
    return (f(zp) - f(zm)) / (2.0 * step)


def test_block_derivatives_are_minus_the_gains(design, block):
    x = design.trim.states
    u0 = _block_inputs(x, x[0] - 3.0, x[1] + 20.0, 5.0)
    xc = np.array([0.4, -1.5])
    K = design.K
    col = {n: k for k, n in enumerate(design.state_labels)}
    out = lambda u: block.output(0.0, xc, u)[:2]  # noqa: E731
    # The law is affine in the plant states, so a central difference is exact
    # up to rounding: eps |u| / step ~ 1e-16 / 1, far below 1e-8 of K.
    for name, step in (("V", 1.0), ("h", 1.0), ("gamma", 1e-4), ("theta", 1e-4),
                       ("Q", 1e-4)):
        j = LQR_INPUTS.index(name)
        d = _central(out, u0, j, step)
        np.testing.assert_allclose(d, -K[:, col[name]], rtol=1e-7,
                                   atol=1e-9 * np.max(np.abs(K[:, col[name]])))
    # integral states
    for name in ("I_V", "I_h"):
        k = INTEGRAL_STATES.index(name)
        d = _central(lambda z: block.output(0.0, z, u0)[:2], xc, k, 1.0)
        np.testing.assert_allclose(d, -K[:, col[name]], rtol=1e-7)
    # the climb reference: gamma_ref = asin(h_ref_dot / V_ref), theta_ref =
    # alpha* + gamma_ref, so d(cmd)/d(h_ref_dot) = (K_gamma + K_theta) / sqrt(V^2 - hd^2)
    j = LQR_INPUTS.index("h_ref_dot")
    d = _central(out, u0, j, 1e-3)
    V_ref, hd = u0[5], u0[7]
    ref = (K[:, col["gamma"]] + K[:, col["theta"]]) / math.sqrt(V_ref ** 2 - hd ** 2)
    # curvature of asin over +-1e-3 ft/s: relative ~ (1e-3 * hd / V^2)^2, negligible;
    # rounding eps |u| / 1e-3 ~ 1e-13.
    np.testing.assert_allclose(d, ref, rtol=1e-6)


def test_block_state_derivatives_are_the_errors(block, design):
    x = design.trim.states
    u = _block_inputs(x, x[0] - 3.0, x[1] + 20.0, 5.0)
    dx = block.dynamics(0.0, np.array([1.0, 2.0]), u)
    np.testing.assert_array_equal(dx, [3.0, -20.0])
    out = block.output(0.0, np.array([1.0, 2.0]), u)
    np.testing.assert_array_equal(out[2:], [3.0, -20.0])


def test_block_agrees_with_python_control_state_feedback(design, block):
    # python-control's u = u_d - K_p (x - x_d) - K_i z, z' = C (x - x_d), given
    # the reference state this block computes internally.
    sys = design.design_model
    C = np.zeros((2, 5))
    C[0, 0] = C[1, 1] = 1.0
    ref_ctrl, _ = ct.create_statefbk_iosystem(
        sys, design.K, integral_action=C, xd_labels=[f"{n}_d" for n in RIGID],
        ud_labels=["Phi_d", "delta_e_d"])
    rng = np.random.default_rng(3)
    x_star, alpha = design.trim.states, design.trim.alpha
    for _ in range(5):
        x = x_star[:5] + rng.normal(0, [5.0, 50.0, 1e-3, 1e-3, 1e-3])
        V_ref, h_ref, hd = 7700.0 + rng.normal(0, 20), 85000.0 + rng.normal(0, 100), \
            rng.normal(0, 10)
        z = rng.normal(0, 3.0, 2)
        g = math.asin(hd / V_ref)
        xd = np.array([V_ref, h_ref, g, alpha + g, 0.0])
        u_ref = np.concatenate([xd, design.trim.inputs, x])
        want = ref_ctrl.output(0.0, z, u_ref)
        got = block.output(0.0, z, _block_inputs(x, V_ref, h_ref, hd))[:2]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(block.dynamics(0.0, z, _block_inputs(x, V_ref, h_ref, hd)),
                                   ref_ctrl.dynamics(0.0, z, u_ref), rtol=1e-12, atol=1e-9)


def test_trim_reference_option_uses_the_trim_flight_path(design):
    blk = lqr_controller(design, flight_path_reference="trim")
    x = design.trim.states
    u_climb = _block_inputs(x, x[0], x[1], 50.0)
    # with the trim reference the climb rate reference does not enter
    np.testing.assert_array_equal(blk.output(0.0, np.zeros(2), u_climb)[:2],
                                  design.trim.inputs)


# ------------------------------------------------------------- validation
@pytest.mark.parametrize("kwargs,pattern", [
    (dict(V=-1.0), r"LQRParams\.V .*-1"),
    (dict(I_h=math.nan), r"LQRParams\.I_h .*nan"),
    (dict(Q=math.inf), r"LQRParams\.Q .*inf"),
    (dict(Phi=0.0), r"LQRParams\.Phi .*positive.*0"),
    (dict(delta_e=-2.0), r"LQRParams\.delta_e .*-2"),
    (dict(h="1"), r"LQRParams\.h .*'1'"),
])
def test_bad_weights_raise_naming_the_value(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        LQRParams(**kwargs)


def test_bad_arguments_raise(design):
    with pytest.raises(ValueError, match="trim must be a TrimResult"):
        design_lqr(trim="cruise")
    with pytest.raises(ValueError, match="weights must be an LQRParams"):
        design_lqr(trim=design.trim, weights={"V": 1.0})
    with pytest.raises(ValueError, match="differ from trim.params"):
        design_lqr(HFVParams(m=310.0), trim=design.trim)
    with pytest.raises(ValueError, match="design must be an LQRDesign"):
        lqr_controller("design")
    with pytest.raises(ValueError, match="'level'"):
        lqr_controller(design, flight_path_reference="level")


# ------------------------------------------------------------- simulation
_OUTS = ["V", "h", "gamma", "Phi_cmd", "delta_e_cmd", "e_V", "e_h"]


def _closed_loop(design):
    blocks = [reference_filter("V"), reference_filter("h"), lqr_controller(design),
              ideal_actuator("Phi"), ideal_actuator("delta_e"), hfv_plant()]
    sys = ct.interconnect(blocks, inplist=["V_c", "h_c"], inputs=["V_c", "h_c"],
                          outlist=_OUTS, outputs=_OUTS, check_unused=False)
    x0 = np.zeros(sys.nstates)
    index = {lab: k for k, lab in enumerate(sys.state_labels)}
    tr = design.trim
    x0[index["V_filter_V_ref"]] = tr.states[0]
    x0[index["h_filter_h_ref"]] = tr.states[1]
    for name, v in zip(hfv_plant().state_labels, tr.states):
        x0[index[f"hfv_{name}"]] = v
    return sys, x0


@pytest.fixture(scope="module")
def climb(design):
    sys, x0 = _closed_loop(design)
    t = np.linspace(0.0, 200.0, 2001)  # 10 Hz
    U = np.vstack([np.full_like(t, 8000.0), np.full_like(t, 86000.0)])
    # the drop-in: python-control's answer (its trace is checked against the blocks'
    # own functions along the run), compiled; LSODA here took 35 s of the fast suite
    resp = hfvctl.input_output_response(sys, t, U, x0, rtol=1e-8, atol=1e-10)
    assert resp.solver_stats["engine"] == "casadi-cvodes"
    lin = ct.linearize(sys, x0, [design.trim.states[0], design.trim.states[1]])
    lin_resp = ct.forced_response(lin, t, U - np.array([[7700.0], [85000.0]]))
    return t, dict(zip(_OUTS, resp.outputs)), dict(zip(_OUTS, lin_resp.outputs))


def test_nonlinear_climb_tracks(climb):
    t, y, _ = climb
    assert all(np.all(np.isfinite(v)) for v in y.values())
    e_V, e_h = y["e_V"], y["e_h"]
    late = t >= 20.0
    print(f"\n|e_V(200)| = {abs(e_V[-1]):.3g} ft/s, |e_h(200)| = {abs(e_h[-1]):.3g} ft, "
          f"max |e_h| after 20 s = {np.max(np.abs(e_h[late])):.3g} ft, "
          f"max |e_V| = {np.max(np.abs(e_V)):.3g} ft/s, max |e_h| = {np.max(np.abs(e_h)):.3g} ft")
    # No divergence: the errors stay small against the 300 ft/s, 1000 ft manoeuvre.
    assert np.max(np.abs(e_V)) < 1.0 and np.max(np.abs(e_h)) < 1.0
    # Integral action drives the errors towards zero as the filter settles:
    # the envelope over [150, 200] s is well below that over [50, 100] s.
    mid, end = (t >= 50) & (t <= 100), t >= 150
    for e in (e_V, e_h):
        assert np.max(np.abs(e[end])) < 0.5 * np.max(np.abs(e[mid]))
    # Final errors: far below the AATC's (SPEC 5.3: 1.9 ft, 6 ft after 20 s).
    assert abs(e_V[-1]) < 0.02
    assert abs(e_h[-1]) < 0.01
    assert np.max(np.abs(e_h[late])) < 0.1
    # Physical commands.
    assert 0.0 <= np.min(y["Phi_cmd"]) and np.max(y["Phi_cmd"]) <= 1.5
    assert np.max(np.abs(y["delta_e_cmd"])) < math.radians(30.0)
    # The vehicle follows the filter (SPEC 4: wn = 0.03, zeta = 0.95), whose
    # unit step response 1 - exp(-z w t) (cos wd t + z/sqrt(1-z^2) sin wd t)
    # is still 0.9 % short of the command at 200 s.
    z, w, T = 0.95, 0.03, 200.0
    wd = w * math.sqrt(1 - z * z)
    step = 1 - math.exp(-z * w * T) * (math.cos(wd * T) + z / math.sqrt(1 - z * z)
                                       * math.sin(wd * T))
    assert y["V"][-1] == pytest.approx(7700.0 + 300.0 * step, abs=0.02)
    assert y["h"][-1] == pytest.approx(85000.0 + 1000.0 * step, abs=0.01)


def test_nonlinear_climb_matches_the_linearised_loop(climb):
    _, y, lin = climb
    # The manoeuvre changes V by 4 % and qbar by ~3 %: the nonlinear errors
    # must follow the linear closed loop's to within 10 % of its peak error.
    for name in ("e_V", "e_h"):
        peak = np.max(np.abs(lin[name]))
        assert np.max(np.abs(y[name] - lin[name])) <= 0.1 * peak, name
