"""The closed loop as a python-control interconnection: signals, wiring, equilibrium.

References: SPEC 1 (signal names), SPEC 3 (actuator maps, via tests/oracle.py),
SPEC 4 (filter wn = 0.03 rad/s), SPEC 2 (plant, via tests/oracle.py).
"""

import math
import sys
import warnings
from pathlib import Path

import control as ct
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import oracle  # noqa: E402

from hfvctl.loop.closedloop import (  # noqa: E402
    CLOSED_LOOP_OUTPUTS,
    EXTERNAL_INPUTS,
    OUTPUT_UNITS,
    ClosedLoopSpec,
    build_closed_loop,
)

CASES = ("ideal", "deadzone", "hysteresis")
CONTROLLERS = ("aatc", "catc")
PLANT_STATES = ("V", "h", "gamma", "theta", "Q", "eta1", "eta1_dot", "eta2", "eta2_dot")
# SPEC 1 signal names, typed here (the public contract)
EXPECTED_OUTPUTS = set(PLANT_STATES) | {
    "alpha", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "e_V", "e_h",
    "Phi_cmd", "delta_e_cmd", "Phi", "delta_e",
    "Nhat_V", "Nhat_h", "Nhat_gamma", "Nhat_theta", "Nhat_Q"}
V0, H0 = 7700.0, 85000.0
WN = 0.03  # SPEC 4


def _loop(ctrl, case, preset="tuned"):
    spec = ClosedLoopSpec(ctrl, case, preset)
    sys_ = spec.build()
    return spec, sys_, spec.initial_state(sys_)


def _idx(sys_, label):
    return list(sys_.state_labels).index(label)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_signals_and_no_warnings(ctrl, case):
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # any python-control warning fails the build
        for preset in ("paper", "tuned", "tuned_floor"):
            sys_ = build_closed_loop(ctrl, case, preset)
            spec = ClosedLoopSpec(ctrl, case, preset)
            spec.initial_state(spec.build())
    assert list(sys_.input_labels) == ["V_c", "h_c", "d_V", "d_gamma", "d_Q"]
    assert tuple(sys_.input_labels) == EXTERNAL_INPUTS
    outs = list(sys_.output_labels)
    assert EXPECTED_OUTPUTS <= set(outs)
    assert len(outs) == len(set(outs))
    assert tuple(outs) == CLOSED_LOOP_OUTPUTS
    for name in outs:  # every output has a unit for the CSV header
        assert name in OUTPUT_UNITS
    assert OUTPUT_UNITS["V"] == "ft/s" and OUTPUT_UNITS["h"] == "ft"
    # hysteresis adds the servo and l states per actuator (SPEC 3), others none
    n_act = 4 if case == "hysteresis" else 0
    assert sys_.nstates == 2 + 2 + 10 + n_act + 9


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_external_inputs_enter_where_they_should(ctrl, case):
    _, sys_, x0 = _loop(ctrl, case)
    base_u = np.array([V0, H0, 0.0, 0.0, 0.0])
    f0 = sys_.dynamics(0.0, x0, base_u)
    ih, iV = _idx(sys_, "h_filter_h_ref_dot"), _idx(sys_, "V_filter_V_ref_dot")
    changes = {
        # commands: the filters' D = 0, so at the instant only d(y_ref_dot)/dt moves,
        # by wn^2 * (change in command) (SPEC 4)
        0: (iV, WN**2 * 300.0, 300.0),
        1: (ih, WN**2 * 1000.0, 1000.0),
        # disturbances add to the plant derivatives (SPEC: d_V ft/s^2, d_gamma rad/s,
        # d_Q rad/s^2)
        2: (_idx(sys_, "hfv_V"), 0.5, 0.5),
        3: (_idx(sys_, "hfv_gamma"), 1e-4, 1e-4),
        4: (_idx(sys_, "hfv_Q"), -2e-3, -2e-3),
    }
    for k, (row, expected, du) in changes.items():
        u = base_u.copy()
        u[k] += du
        diff = sys_.dynamics(0.0, x0, u) - f0
        # the target moves by exactly the input (rounding of one addition to the
        # base derivative: 1e-12 relative is generous)
        assert diff[row] == pytest.approx(expected, rel=1e-12)
        others = np.delete(diff, row)
        # nothing else moves at t = 0: a change of an input reaches other states
        # only through a state (no direct feed-through), so exactly zero.
        assert np.all(others == 0.0), [sys_.state_labels[i] for i in
                                       np.flatnonzero(diff) if i != row]


@pytest.mark.parametrize("preset", ["tuned", "tuned_floor"])
@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_initial_state_is_an_equilibrium_with_ideal_actuators(ctrl, preset):
    """Trim + feed-forward (SPEC 5.3 item 2): nothing moves without a manoeuvre."""
    spec, sys_, x0 = _loop(ctrl, "ideal", preset)
    dx = sys_.dynamics(0.0, x0, [V0, H0, 0.0, 0.0, 0.0])
    p = spec.params
    # Tolerance: trim_cruise accepts a trim when each derivative is below 1e-9 of
    # its natural size (V: g, gamma: g/V, Q: 1 rad/s^2, eta_ddot: omega_i^2);
    # h, theta and eta rates are exactly V sin 0, Q = 0 and eta_dot = 0.
    tol = {"V": 1e-9 * p.g, "h": 0.0, "gamma": 1e-9 * p.g / V0, "theta": 0.0,
           "Q": 1e-9, "eta1": 0.0, "eta1_dot": 1e-9 * p.omega1**2, "eta2": 0.0,
           "eta2_dot": 1e-9 * p.omega2**2}
    for s in PLANT_STATES:
        assert abs(dx[_idx(sys_, f"hfv_{s}")]) <= tol[s], s
    # the controller sees zero errors at t = 0 (references start at the trim,
    # theta = alpha* + gamma with gamma = 0): integrals and estimates at rest,
    # to the rounding of one subtraction
    for s in ("V", "h", "gamma", "theta", "Q"):
        assert abs(dx[_idx(sys_, f"controller_I_{s}")]) <= 1e-15
        assert abs(dx[_idx(sys_, f"controller_Nhat_{s}")]) <= 1e-15
    # filters at rest too (command = initial reference)
    for lab in ("V_filter_V_ref", "V_filter_V_ref_dot", "h_filter_h_ref",
                "h_filter_h_ref_dot"):
        assert dx[_idx(sys_, lab)] == 0.0


def _oracle_plant_derivs(x0, sys_, Phi, delta_e):
    x = {s: x0[_idx(sys_, f"hfv_{s}")] for s in PLANT_STATES}
    d = oracle.plant_rhs(x, {"Phi": Phi, "delta_e": delta_e}, oracle.default_params())
    return np.array([d[s] for s in PLANT_STATES])


@pytest.mark.parametrize("case, preset", [("ideal", "paper"), ("deadzone", "tuned"),
                                          ("hysteresis", "tuned")])
def test_initial_plant_derivative_through_actuators(case, preset):
    """Where the initial state is not an equilibrium, the plant derivative is the
    oracle plant driven by the oracle actuator map of the oracle law's initial
    commands: paper has no feed-forward (SPEC 5.1); dead-zone (61)-(62) and
    Bouc-Wen (63)-(64) distort the trim commands."""
    spec, sys_, x0 = _loop("aatc", case, preset)
    tr = spec.trim
    # initial commands from the oracle law (SPEC-typed gains of tests/oracle.py),
    # zero controller state, references at the trim
    G = oracle.paper_gains() if preset == "paper" else oracle.tuned_gains(
        float(tr.inputs[0]), float(tr.inputs[1]), float(tr.alpha))
    y = {s: x0[_idx(sys_, f"hfv_{s}")] for s in PLANT_STATES}
    xc = {f"{n}_{s}": 0.0 for s in oracle.STAGES for n in ("I", "Nhat")}
    out, _ = oracle.controller(0.0, y, {"V_ref": V0, "h_ref": H0, "h_ref_dot": 0.0}, xc, G)
    Phi_c, de_c = out["Phi_cmd"], out["delta_e_cmd"]
    if preset == "paper":
        # by hand: no feed-forward, so Phi_cmd = 0 and e_theta = alpha*, giving
        # chi_Q = -2 alpha*, e_Q = 2 alpha*, delta_e_cmd = -n_Q k_Q e_Q = 4 alpha*
        assert Phi_c == 0.0 and de_c == pytest.approx(4 * tr.alpha, rel=1e-12)
    if case == "deadzone":
        # Phi: v = 0 for u <= 0.1; delta_e: +-0.1 rad dead band, unit slopes
        Phi = oracle.deadzone(Phi_c, 0.1, -math.inf, 1.0, 1.0)
        de = oracle.deadzone(de_c, 0.1, -0.1, 1.0, 1.0)
    elif case == "hysteresis":
        def bw(u):  # servo at the command, l on the loading curve (SPEC 5.3)
            ell = math.copysign(1.0 - math.exp(-0.35 * abs(u)), u) / 0.35
            return oracle.bouc_wen_out(u, ell, 0.5, 1.0)  # a = 0.5, b = 1: a b = (1-a) b = 0.5
        Phi, de = bw(Phi_c), bw(de_c)
    else:
        Phi, de = Phi_c, de_c
    want = _oracle_plant_derivs(x0, sys_, Phi, de)
    dx = sys_.dynamics(0.0, x0, [V0, H0, 0.0, 0.0, 0.0])
    got = np.array([dx[_idx(sys_, f"hfv_{s}")] for s in PLANT_STATES])
    # same equations, different operation order: 1e-9 relative to the size of each
    # derivative's forces (V: g; gamma: g/V; Q: |M|/Iyy ~ 1; eta_ddot: omega^2)
    scale = np.array([32.174, 1.0, 32.174 / V0, 1.0, 1.0, 1.0, 21.6**2, 1.0, 50.5**2])
    assert np.all(np.abs(got - want) <= 1e-9 * scale), (got, want)
    assert abs(want[0]) > 1e-3   # really not an equilibrium (cf. 3e-8 at trim)


def test_disturbance_moves_pitch_rate_the_right_way():
    """2 s of control.input_output_response, no manoeuvre (V_c = V0, h_c = h0).
    d_Q = 0: Q stays at 0 (equilibrium). d_Q = 1e-3 rad/s^2: Q starts as d_Q t and
    the loop then opposes it. Early on the loop's fastest Q feedback is
    |g_Q| k_Q ~ 1.49 * 15 ~ 22 1/s (SPEC 2 numbers, SPEC 5.3 k_Q), so at t = 5 ms
    Q = d_Q t (1 - ~22 t/2) within ~6 %: 10 % tolerance."""
    spec, sys_, x0 = _loop("aatc", "ideal", "tuned")
    T = np.linspace(0.0, 2.0, 401)
    iQ = list(sys_.output_labels).index("Q")
    res = {}
    for dQ in (0.0, 1e-3):
        U = np.tile(np.array([V0, H0, 0.0, 0.0, dQ])[:, None], (1, T.size))
        r = ct.input_output_response(sys_, T, U, x0, solve_ivp_method="LSODA",
                                     solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
        res[dQ] = r.outputs[iQ]
    assert np.max(np.abs(res[0.0])) < 1e-12   # atol-level drift only
    dQ_resp = res[1e-3] - res[0.0]
    k = int(np.argmin(np.abs(T - 0.005)))
    assert dQ_resp[k] == pytest.approx(1e-3 * T[k], rel=0.1)
    early = (T > 0) & (T <= 0.25)
    assert np.all(dQ_resp[early] > 0)
    # and the loop opposes it: |Q| stays far below the open-loop d_Q t = 2e-3 rad/s
    assert np.max(np.abs(dQ_resp)) < 0.1 * 1e-3 * T[-1]
