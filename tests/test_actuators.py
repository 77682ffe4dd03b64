"""Tests of hfvctl.blocks.actuators: dead-zone (Eq. 3), Bouc-Wen hysteresis with
servo (Eq. 4, SPEC 3), case settings, limits and validation."""

import math
import re

import numpy as np
import oracle
import pytest
from scipy.integrate import solve_ivp

from hfvctl.blocks.actuators import (
    CASE1_DEADZONE,
    CASE2_HYSTERESIS,
    FIG1_BOUC_WEN,
    FIG1_DEADZONE,
    ActuatorLimits,
    ActuatorSpec,
    BoucWenParams,
    DeadZoneParams,
    bouc_wen_loading_curve,
    case_actuators,
    deadzone,
    deadzone_actuator,
    hysteresis_actuator,
    ideal_actuator,
)

SIGNALS = ("Phi", "delta_e")
KINDS = ("ideal", "deadzone", "hysteresis")

# SPEC 3 settings, typed from SPEC.
CASE2 = dict(ab=0.5, one_minus_a_b=0.5, c=0.3, omega=0.05, n=1.0)
K_CASE2 = 0.3 + 0.05  # c + omega
# Fig. 1-like Bouc-Wen with n = 2 (built here, not taken from the code).
FIG1_N2 = BoucWenParams(a=1 / 3, b=3.0, c=1.0, omega=0.5, n=2.0, tau=0.03)


def _v(blk, x, u):
    return float(np.asarray(blk.output(0.0, np.asarray(x, float), [u])).ravel()[0])


# ------------------------------------------------------------------- settings
def test_case_settings_follow_spec():
    phi, de = CASE1_DEADZONE["Phi"], CASE1_DEADZONE["delta_e"]
    assert (phi.u_a, phi.k_r) == (0.1, 1.0)
    assert (de.u_a, de.u_b, de.k_r, de.k_l) == (0.1, -0.1, 1.0, 1.0)
    for s in SIGNALS:
        bw = CASE2_HYSTERESIS[s]
        assert bw.a * bw.b == pytest.approx(CASE2["ab"], rel=1e-15)
        assert (1 - bw.a) * bw.b == pytest.approx(CASE2["one_minus_a_b"], rel=1e-15)
        assert (bw.c, bw.omega, bw.n) == (CASE2["c"], CASE2["omega"], CASE2["n"])
        assert bw.tau == 0.03  # SPEC 5.3 default servo time constant
    assert FIG1_DEADZONE.k_r == pytest.approx(10 / 9, rel=1e-15)
    assert FIG1_DEADZONE.k_l == pytest.approx(10 / 9, rel=1e-15)
    assert (FIG1_DEADZONE.u_a, FIG1_DEADZONE.u_b) == (0.1, -0.1)
    assert FIG1_BOUC_WEN.a == pytest.approx(1 / 3, rel=1e-15)
    assert (FIG1_BOUC_WEN.b, FIG1_BOUC_WEN.c, FIG1_BOUC_WEN.omega, FIG1_BOUC_WEN.n) == (
        3.0, 1.0, 0.5, 1.0)


@pytest.mark.parametrize("case", KINDS)
def test_case_actuators(case):
    specs = case_actuators(case)
    assert set(specs) == set(SIGNALS)
    for s, spec in specs.items():
        assert spec.kind == case
        if case == "deadzone":
            assert spec.deadzone == CASE1_DEADZONE[s]
        if case == "hysteresis":
            assert spec.bouc_wen == CASE2_HYSTERESIS[s]
        assert spec.limits == ActuatorLimits()  # off by default (SPEC 3)


# ------------------------------------------------------------------ dead-zone
DZ_SETS = [CASE1_DEADZONE["Phi"], CASE1_DEADZONE["delta_e"], FIG1_DEADZONE,
           DeadZoneParams(u_a=0.3, u_b=-0.05, k_r=2.5, k_l=0.4),
           DeadZoneParams(u_a=0.2, u_b=0.2, k_r=1.0, k_l=3.0)]


def _probe_points(dz):
    pts = [dz.u_a, dz.u_b, 0.0, -1e6, -1e3, -7.0, 1e3, 1e6, 0.5 * (dz.u_a + dz.u_b)]
    for b in (dz.u_a, dz.u_b):
        pts += [b + 1e-9, b - 1e-9, b + 1e-3, b - 1e-3, b + 1e-15, b - 1e-15]
    return pts


@pytest.mark.parametrize("dz", DZ_SETS)
def test_deadzone_matches_oracle_around_breakpoints(dz):
    blk = deadzone_actuator("delta_e", dz)
    assert blk.nstates == 0
    for u in _probe_points(dz):
        ref = oracle.deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l)
        # Same arithmetic (one subtraction, one product, plus exact zeros):
        # equal to within one ulp of the result.
        tol = 2 * np.spacing(max(abs(ref), 1e-300))
        assert abs(float(deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l)) - ref) <= tol, u
        assert abs(_v(blk, [], u) - ref) <= tol, u


def test_deadzone_is_vectorised():
    dz = FIG1_DEADZONE
    u = np.array([-1.0, -0.1, 0.0, 0.1, 1.0])
    ref = [oracle.deadzone(x, dz.u_a, dz.u_b, dz.k_r, dz.k_l) for x in u]
    np.testing.assert_allclose(deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l), ref,
                               rtol=1e-15, atol=0.0)


def test_case1_throttle_is_zero_for_every_u_up_to_breakpoint():
    blk = deadzone_actuator("Phi")  # Case 1 by default
    for u in [0.1, 0.1 - 1e-12, 0.05, 0.0, -0.1, -0.1 - 1e-9, -0.5, -3.0, -1e3, -1e12]:
        assert _v(blk, [], u) == 0.0, u
    # and v = u - 0.1 above it (k_r = 1); 1 ulp.
    for u in [0.1 + 1e-9, 0.2680611455511322, 1.0]:
        assert _v(blk, [], u) == pytest.approx(u - 0.1, rel=1e-15, abs=1e-24)


@pytest.mark.parametrize("dz", DZ_SETS)
def test_deadzone_is_continuous(dz):
    # Lipschitz with constant max(k_r, k_l): no jump at the breakpoints.
    k = max(dz.k_r, dz.k_l)
    for b in (dz.u_a, dz.u_b):
        for d in (1e-3, 1e-6, 1e-9, 1e-12):
            jump = abs(float(deadzone(b + d, dz.u_a, dz.u_b, dz.k_r, dz.k_l))
                       - float(deadzone(b - d, dz.u_a, dz.u_b, dz.k_r, dz.k_l)))
            # 2 k d, plus rounding of b +- d (a few ulp of b, times k)
            assert jump <= 2 * k * d + 4 * k * np.spacing(abs(b) + 1.0), (b, d)


# ---------------------------------------------------- zero input, names, limits
LIMITS = [None, ActuatorLimits(lower=-0.5, upper=0.5),
          ActuatorLimits(lower=-0.5, upper=0.5, rate=1.0, tau=0.02)]


@pytest.mark.parametrize("limits", LIMITS)
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("signal", SIGNALS)
def test_every_block_is_finite_at_zero_and_named(signal, kind, limits):
    spec = ActuatorSpec(kind=kind, limits=limits or ActuatorLimits())
    blk = spec.block(signal)
    assert blk.input_labels == [f"{signal}_cmd"]
    assert blk.output_labels == [signal]
    x = np.zeros(blk.nstates)
    y = np.asarray(blk.output(0.0, x, [0.0]))
    assert y.size == 1 and np.all(np.isfinite(y))
    if blk.nstates:
        dx = np.asarray(blk.dynamics(0.0, x, [0.0]))
        assert dx.shape == (blk.nstates,) and np.all(np.isfinite(dx))
    # a servo state appears exactly when the block needs u_dot or a rate limit
    servo = kind == "hysteresis" or (limits is not None and math.isfinite(limits.rate))
    assert spec.has_servo == servo
    assert blk.nstates == (2 if kind == "hysteresis" else int(servo))
    assert spec.initial_state(0.0).shape == (blk.nstates,)


def test_hysteresis_state_names():
    blk = hysteresis_actuator("delta_e")
    assert blk.state_labels == ["delta_e_servo", "delta_e_ell"]


@pytest.mark.parametrize("kind", ["ideal", "deadzone"])
def test_saturation_clips_static_blocks(kind):
    lim = ActuatorLimits(lower=-0.2, upper=0.5)
    spec = ActuatorSpec(kind=kind, deadzone=FIG1_DEADZONE, limits=lim)
    blk = spec.block("Phi")
    dz = FIG1_DEADZONE
    for u in [-10.0, -0.4, -0.25, 0.0, 0.3, 0.55, 0.7, 10.0]:
        raw = u if kind == "ideal" else oracle.deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l)
        assert _v(blk, [], u) == pytest.approx(min(max(raw, -0.2), 0.5), rel=1e-15), u
        assert float(spec.output(u)) == pytest.approx(min(max(raw, -0.2), 0.5), rel=1e-15)


def test_rate_limit_clips_servo_rate_and_trajectory():
    lim = ActuatorLimits(rate=2.0, tau=0.03)
    blk = ideal_actuator("delta_e", lim)
    # far from the command: the servo rate (u - x)/tau is clipped at +-rate
    assert float(blk.dynamics(0.0, [0.0], [1.0])[0]) == 2.0
    assert float(blk.dynamics(0.0, [0.0], [-1.0])[0]) == -2.0
    # close to it: the linear servo (u - x)/tau, unclipped
    assert float(blk.dynamics(0.0, [0.0], [0.03])[0]) == pytest.approx(1.0, rel=1e-15)
    # a unit step is followed at slope 2 while |u - x| > rate tau = 0.06
    sol = solve_ivp(lambda t, x: blk.dynamics(t, x, [1.0]), (0.0, 0.4), [0.0],
                    t_eval=[0.1, 0.25, 0.4], method="LSODA", rtol=1e-10, atol=1e-12,
                    max_step=0.01)
    # exact ramp 2 t (solver error ~1e-9 at rtol 1e-10)
    np.testing.assert_allclose(sol.y[0], [0.2, 0.5, 0.8], rtol=1e-7)
    assert _v(blk, [0.5], 1.0) == 0.5  # output is the servo position


def test_rate_limit_and_saturation_in_hysteresis_block():
    bw = BoucWenParams(a=0.5, b=1.0, c=0.3, omega=0.05, n=1.0, tau=0.03)
    r = 0.5
    blk = hysteresis_actuator("Phi", bw, ActuatorLimits(lower=-0.4, upper=0.4, rate=r))
    for u_cmd, us, ell in [(1.0, 0.0, 0.5), (-1.0, 0.2, -0.7), (1.0, -0.1, -0.2)]:
        udot, elldot = blk.dynamics(0.0, [us, ell], [u_cmd])
        rate = math.copysign(r, u_cmd - us)
        assert udot == rate
        # ell_dot of SPEC 3 with the clipped udot (n = 1), by hand
        ref = rate - bw.c * abs(rate) * ell - bw.omega * rate * abs(ell)
        assert elldot == pytest.approx(ref, rel=1e-14)
    assert _v(blk, [2.0, 2.0], 0.0) == 0.4
    assert _v(blk, [-2.0, -2.0], 0.0) == -0.4


# ------------------------------------------------------------------ Bouc-Wen
BW_SETS = [CASE2_HYSTERESIS["Phi"], FIG1_BOUC_WEN, FIG1_N2,
           BoucWenParams(a=0.4, b=2.0, c=0.6, omega=-0.2, n=1.5, tau=1e-3)]


@pytest.mark.parametrize("bw", BW_SETS)
def test_bouc_wen_block_matches_oracle(bw):
    blk = hysteresis_actuator("delta_e", bw)
    rng = np.random.default_rng(3)
    bound = 1.0 / (bw.c + bw.omega)
    for _ in range(25):
        u_cmd, us = rng.uniform(-2.0, 2.0, 2)
        ell = rng.uniform(-bound, bound)
        got = blk.dynamics(0.0, [us, ell], [u_cmd])
        ref = oracle.bouc_wen_rhs(u_cmd, us, ell, bw.tau, bw.c, bw.omega, bw.n)
        # same formula, same operation order up to grouping: 1e-13 relative
        # to the size of the terms (|udot| (1 + (c + |omega|) |ell|^n)).
        scale = abs(ref[0]) * (1.0 + (abs(bw.c) + abs(bw.omega)) * abs(ell) ** bw.n)
        assert got[0] == pytest.approx(ref[0], rel=1e-13)
        assert abs(got[1] - ref[1]) <= 1e-13 * scale
        v = _v(blk, [us, ell], u_cmd)
        assert v == pytest.approx(oracle.bouc_wen_out(us, ell, bw.a, bw.b), rel=1e-13,
                                  abs=1e-15)


def test_bouc_wen_output_has_no_feedthrough():
    blk = hysteresis_actuator("Phi")
    assert _v(blk, [0.2, 0.1], -5.0) == _v(blk, [0.2, 0.1], 5.0)


def test_loading_curve_case2_closed_form():
    bw = CASE2_HYSTERESIS["Phi"]
    for u in [-10.0, -1.0, -0.1, -1e-8, 0.0, 1e-8, 0.1, 0.2680611455511322, 1.0, 10.0]:
        # SPEC 5.3: sign(u)(1 - exp(-0.35|u|))/0.35, evaluated with expm1 so
        # that the reference itself is accurate near u = 0.
        ref = math.copysign(1.0, u) * -math.expm1(-K_CASE2 * abs(u)) / K_CASE2 if u else 0.0
        assert bouc_wen_loading_curve(u, bw) == pytest.approx(ref, rel=1e-14, abs=1e-300)


def _oracle_loading(u, bw):
    """Integrate oracle.bouc_wen_rhs along a monotone path 0 -> u at |udot| = 1
    (udot = sign(u)), using the path length |u| as the time variable."""
    s = 1.0 if u >= 0 else -1.0

    def f(_, ell):
        us = 0.0
        _, ell_dot = oracle.bouc_wen_rhs(us + s * bw.tau, us, ell[0], bw.tau, bw.c,
                                         bw.omega, bw.n)
        return [ell_dot]  # d ell / d|u| = ell_dot since d|u|/dt = 1

    sol = solve_ivp(f, (0.0, abs(u)), [0.0], method="DOP853", rtol=1e-13, atol=1e-15)
    return sol.y[0, -1]


@pytest.mark.parametrize("u", [-3.0, -0.5, 0.05, 0.7, 2.0, 6.0])
def test_loading_curve_n2_numerical_and_analytic(u):
    got = bouc_wen_loading_curve(u, FIG1_N2)
    # Analytic for n = 2, u > 0: d ell/du = 1 - (c + omega) ell^2 gives
    # ell = tanh(sqrt(k) u)/sqrt(k); the curve is odd in u.
    k = FIG1_N2.c + FIG1_N2.omega
    analytic = math.tanh(math.sqrt(k) * u) / math.sqrt(k)
    # hfvctl integrates with rtol 1e-12: 1e-9 relative leaves ample margin.
    assert got == pytest.approx(analytic, rel=1e-9)
    assert got == pytest.approx(_oracle_loading(u, FIG1_N2), rel=1e-9)


@pytest.mark.parametrize("u", [-1.0, 0.3])
def test_loading_curve_n_1_5_numerical(u):
    bw = BW_SETS[3]
    assert bouc_wen_loading_curve(u, bw) == pytest.approx(_oracle_loading(u, bw), rel=1e-9)


@pytest.mark.parametrize("u0", [-0.4, 0.0, 0.2680611455511322])
def test_hysteresis_initial_state_is_on_loading_curve_and_at_rest(u0):
    spec = case_actuators("hysteresis")["Phi"]
    x0 = spec.initial_state(u0)
    ref_ell = math.copysign(1.0, u0) * -math.expm1(-K_CASE2 * abs(u0)) / K_CASE2 if u0 else 0.0
    assert x0[0] == u0
    assert x0[1] == pytest.approx(ref_ell, rel=1e-14, abs=1e-300)
    blk = spec.block("Phi")
    # constant command at the servo position: nothing moves
    np.testing.assert_array_equal(blk.dynamics(0.0, x0, [u0]), [0.0, 0.0])
    assert float(spec.output(u0)) == pytest.approx(0.5 * u0 + 0.5 * ref_ell, rel=1e-14,
                                                   abs=1e-300)
    assert _v(blk, x0, u0) == pytest.approx(float(spec.output(u0)), rel=1e-15, abs=1e-300)


def _simulate(blk, ucmd, t_end, x0, t_eval, **kw):
    sol = solve_ivp(lambda t, x: blk.dynamics(t, x, [ucmd(t)]), (0.0, t_end), x0,
                    t_eval=t_eval, method="LSODA", rtol=1e-10, atol=1e-12, **kw)
    assert sol.success
    v = np.array([_v(blk, x, 0.0) for x in sol.y.T])
    return sol, v


def test_block_follows_loading_curve_whatever_the_servo_lag():
    # n = 1 Bouc-Wen is rate independent: ell depends on the path of the servo
    # position u_s, not on time; while u_s increases monotonically from 0 it
    # stays on the loading curve exactly, however much the servo lags.
    bw = BoucWenParams(a=0.5, b=1.0, c=0.3, omega=0.05, n=1.0, tau=0.5)
    blk = hysteresis_actuator("Phi", bw)
    sol, _ = _simulate(blk, lambda t: 0.8 * t, 5.0, [0.0, 0.0], np.linspace(0.5, 5.0, 10))
    ref = [bouc_wen_loading_curve(u, bw) for u in sol.y[0]]
    # solver tolerance rtol 1e-10: 1e-8 relative
    np.testing.assert_allclose(sol.y[1], ref, rtol=1e-8)


@pytest.mark.parametrize("bw", [CASE2_HYSTERESIS["Phi"], FIG1_BOUC_WEN])
def test_ell_fixed_points_at_plus_minus_one_over_c_plus_omega(bw):
    # n = 1: for udot > 0 and ell > 0, ell_dot = udot (1 - (c + omega) ell),
    # zero at ell = 1/(c + omega); symmetric for udot < 0.
    blk = hysteresis_actuator("Phi", bw)
    lmax = 1.0 / (bw.c + bw.omega)
    for us, u_cmd, ell in [(0.0, 1.0, lmax), (0.0, -1.0, -lmax)]:
        elldot = blk.dynamics(0.0, [us, ell], [u_cmd])[1]
        udot = (u_cmd - us) / bw.tau
        # rounding of 1 - k (1/k): a few ulp of the terms (|udot|)
        assert abs(elldot) <= 8 * np.finfo(float).eps * abs(udot)
    # just beyond the bound ell is pushed back
    assert blk.dynamics(0.0, [0.0, 1.01 * lmax], [1.0])[1] < 0.0
    assert blk.dynamics(0.0, [0.0, -1.01 * lmax], [-1.0])[1] > 0.0


def test_ell_stays_bounded_under_large_oscillation():
    bw = CASE2_HYSTERESIS["Phi"]
    blk = hysteresis_actuator("Phi", bw)
    lmax = 1.0 / (bw.c + bw.omega)
    w = 0.5
    sol, _ = _simulate(blk, lambda t: 20.0 * math.sin(w * t), 4 * math.pi / w, [0.0, 0.0],
                       np.linspace(0.0, 4 * math.pi / w, 2001))
    ell = sol.y[1]
    # bounded by 1/(c + omega) (up to the solver's atol/rtol) ...
    assert np.max(np.abs(ell)) <= lmax * (1.0 + 1e-8)
    # ... and reaching it: at |u| = 20 the loading curve is 1 - e^-7 of the bound
    assert np.max(ell) >= 0.999 * lmax
    assert np.min(ell) <= -0.999 * lmax


@pytest.mark.parametrize("bw", [CASE2_HYSTERESIS["Phi"], FIG1_BOUC_WEN])
def test_loop_direction(bw):
    # Which branch is higher, from the equations: at a point (u, ell) with
    # ell > 0 the slope d ell/du is 1 - (c + omega) ell^n on the increasing
    # branch (udot > 0) and 1 + (c - omega) ell^n on the decreasing one; with
    # c > |omega| (both sets) the decreasing branch is the steeper. Leaving the
    # upper tip (u = A, where the branches meet) towards smaller u, the steeper
    # decreasing branch therefore drops BELOW the increasing one, and it can
    # never cross it while ell > 0 (at a crossing it would again be the steeper,
    # i.e. above it to the right); the odd symmetry (u, ell) -> (-u, -ell)
    # swaps the branches and gives the same for ell < 0. So the output on the
    # INCREASING branch is the larger one at the same u: the loop is clockwise
    # in the (u, v) plane and the cycle integral of v du is positive, as a
    # dissipative hysteresis requires ((1 - a) b > 0 keeps the order of ell).
    blk = hysteresis_actuator("Phi", BoucWenParams(a=bw.a, b=bw.b, c=bw.c, omega=bw.omega,
                                                   n=bw.n, tau=1e-3))
    A, w = 2.0, 0.5
    T = 2 * math.pi / w
    ph = np.linspace(0.0, 2 * math.pi, 1001)
    t_eval = 1.25 * T + ph / w  # from the upper tip: decreasing, then increasing
    sol, v = _simulate(blk, lambda t: A * math.sin(w * t), t_eval[-1], [0.0, 0.0], t_eval)
    u = sol.y[0]
    half = len(ph) // 2
    dec_u, dec_v = u[:half + 1][::-1], v[:half + 1][::-1]  # sorted by increasing u
    inc_u, inc_v = u[half:], v[half:]
    uq = np.linspace(-0.9 * A, 0.9 * A, 37)
    gap = np.interp(uq, inc_u, inc_v) - np.interp(uq, dec_u, dec_v)
    assert np.all(gap > 0.0), gap
    # cycle integral of v du (trapezoid over the closed path) is positive
    assert np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(u)) > 0.0


def test_rate_independence_of_the_servo_bouc_wen_loop():
    # u_cmd = 0.3 sin(w t) at w = 0.05 and 0.5 with tau = 1e-3: the servo lags
    # by tau w (phase), i.e. at most 0.3 * 0.5 * 1e-3 = 1.5e-4 in u, and
    # |dv/du| <= ab + (1 - a) b (1 + (c - omega)/(c + omega)) < 1.1, so the
    # two v-histories at equal phase differ by < 2e-4 (tolerance 3e-4); the
    # loop itself (branch gap at u = 0) is ~ 1e-2, 50x larger.
    bw = BoucWenParams(a=0.5, b=1.0, c=0.3, omega=0.05, n=1.0, tau=1e-3)
    blk = hysteresis_actuator("Phi", bw)
    ph = np.linspace(0.0, 2.5 * math.pi, 1251)
    loops = []
    for w in (0.05, 0.5):
        sol, v = _simulate(blk, lambda t, w=w: 0.3 * math.sin(w * t), ph[-1] / w, [0.0, 0.0],
                           ph / w)
        loops.append((sol.y[0], v))
    (u1, v1), (u2, v2) = loops
    assert np.max(np.abs(v1 - v2)) < 3e-4
    assert np.max(np.abs(u1 - u2)) < 2e-4
    i_dec, i_inc = np.argmin(np.abs(ph - math.pi)), np.argmin(np.abs(ph - 2 * math.pi))
    assert v1[i_inc] - v1[i_dec] > 1e-2


# ----------------------------------------------------------------- validation
def _names(owner, field, value=None):
    pat = rf"{owner}\.{field}\b"
    if value is not None:
        pat += rf".*{re.escape(str(value))}"
    return pat


@pytest.mark.parametrize("kwargs,pattern", [
    (dict(u_a=math.nan), _names("DeadZoneParams", "u_a", "nan")),
    (dict(u_b=-math.inf), _names("DeadZoneParams", "u_b", "inf")),
    (dict(k_r=math.nan), _names("DeadZoneParams", "k_r", "nan")),
    (dict(k_l=math.inf), _names("DeadZoneParams", "k_l", "inf")),
    (dict(k_r=-0.5), _names("DeadZoneParams", "k_r", -0.5)),
    (dict(k_l=-2.0), _names("DeadZoneParams", "k_l", -2.0)),
    (dict(u_a=0.1, u_b=0.25), _names("DeadZoneParams", "u_b", 0.25)),
])
def test_invalid_deadzone_params(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        DeadZoneParams(**kwargs)


@pytest.mark.parametrize("kwargs,pattern", [
    (dict(a=math.nan), _names("BoucWenParams", "a", "nan")),
    (dict(b=math.inf), _names("BoucWenParams", "b", "inf")),
    (dict(c=math.nan), _names("BoucWenParams", "c", "nan")),
    (dict(omega=math.nan), _names("BoucWenParams", "omega", "nan")),
    (dict(n=math.inf), _names("BoucWenParams", "n", "inf")),
    (dict(tau=math.nan), _names("BoucWenParams", "tau", "nan")),
    (dict(n=0.5), _names("BoucWenParams", "n", 0.5)),
    (dict(tau=0.0), _names("BoucWenParams", "tau", 0.0)),
    (dict(tau=-0.01), _names("BoucWenParams", "tau", -0.01)),
    (dict(c=-0.5, omega=0.2), r"c \+ omega.*-0\.3"),
])
def test_invalid_bouc_wen_params(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        BoucWenParams(**kwargs)


@pytest.mark.parametrize("kwargs,pattern", [
    (dict(lower=math.nan), _names("ActuatorLimits", "lower", "NaN")),
    (dict(upper=math.nan), _names("ActuatorLimits", "upper", "NaN")),
    (dict(rate=math.nan), _names("ActuatorLimits", "rate", "NaN")),
    (dict(tau=math.nan), _names("ActuatorLimits", "tau", "NaN")),
    (dict(lower=1.0, upper=0.5), _names("ActuatorLimits", "lower", 1.0)),
    (dict(lower=0.5, upper=0.5), _names("ActuatorLimits", "lower", 0.5)),
    (dict(rate=0.0), _names("ActuatorLimits", "rate", 0.0)),
    (dict(rate=-1.0), _names("ActuatorLimits", "rate", -1.0)),
    (dict(tau=0.0), _names("ActuatorLimits", "tau", 0.0)),
    (dict(tau=math.inf), _names("ActuatorLimits", "tau", "inf")),
])
def test_invalid_limits(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        ActuatorLimits(**kwargs)


@pytest.mark.parametrize("make", [
    lambda s: ideal_actuator(s),
    lambda s: deadzone_actuator(s),
    lambda s: hysteresis_actuator(s),
    lambda s: ActuatorSpec(kind="deadzone").block(s),
])
@pytest.mark.parametrize("signal", ["alpha", "Phi_cmd", "throttle"])
def test_unknown_signal(make, signal):
    with pytest.raises(ValueError, match=re.escape(repr(signal))):
        make(signal)


def test_unknown_case_and_kind():
    with pytest.raises(ValueError, match="'backlash'"):
        case_actuators("backlash")
    with pytest.raises(ValueError, match="'backlash'"):
        ActuatorSpec(kind="backlash")
    with pytest.raises(ValueError, match="thrust"):
        case_actuators("ideal", limits={"thrust": ActuatorLimits()})
