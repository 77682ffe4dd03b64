"""Tests of hfvctl.blocks.reference: the second-order reference filters of Eq. (59)-(60)."""

import math

import control as ct
import numpy as np
import oracle
import pytest
from scipy.integrate import solve_ivp

from hfvctl.blocks.reference import FilterParams, analyze_filter, filter_response, reference_filter

WN, ZETA = 0.03, 0.95  # SPEC 4


def _poly_roots(wn, zeta):
    return np.sort_complex(np.roots([1.0, 2.0 * zeta * wn, wn * wn]))


@pytest.mark.parametrize("signal", ["V", "h"])
def test_block_names(signal):
    f = reference_filter(signal)
    assert f.input_labels == [f"{signal}_c"]
    assert f.output_labels == [f"{signal}_ref", f"{signal}_ref_dot"]
    assert f.state_labels == [f"{signal}_ref", f"{signal}_ref_dot"]
    assert isinstance(f, ct.StateSpace)


def test_transfer_function_is_spec_second_order():
    f = reference_filter("h")
    # y_ref/y_c = wn^2 / (s^2 + 2 zeta wn s + wn^2), and y_ref_dot = s y_ref
    for s in (0.01j, 0.03j, 0.1 + 0.2j, 1.0j):
        ref = WN ** 2 / (s * s + 2 * ZETA * WN * s + WN ** 2)
        H = f(s)
        # evaluated through a 2x2 solve: 1e-12 relative
        assert H[0, 0] == pytest.approx(ref, rel=1e-12)
        assert H[1, 0] == pytest.approx(s * ref, rel=1e-12)


def test_analysis_against_analytic_formulas():
    a = analyze_filter()
    assert a.dc_gain == pytest.approx(1.0, rel=1e-12)
    # poles = roots of the characteristic polynomial (two independent
    # eigen-solvers of a 2x2 problem: 1e-12 relative)
    np.testing.assert_allclose(np.sort_complex(a.poles), _poly_roots(WN, ZETA), rtol=1e-12)
    assert a.damping == pytest.approx(ZETA, rel=1e-12)
    assert a.natural_frequency == pytest.approx(WN, rel=1e-12)


def test_overshoot_is_analytic():
    a = analyze_filter()
    analytic = 100.0 * math.exp(-math.pi * ZETA / math.sqrt(1.0 - ZETA ** 2))
    # 1e-3 relative: step_info samples the response (8001 points over 40/wn);
    # the peak is flat, so sampling errs by ~(dt wd)^2 ~ 1e-6 relative.
    assert a.step_info["Overshoot"] == pytest.approx(analytic, rel=1e-3)
    # peak time pi / wd
    wd = WN * math.sqrt(1.0 - ZETA ** 2)
    assert a.step_info["PeakTime"] == pytest.approx(math.pi / wd, abs=40.0 / WN / 8000)


def test_bandwidth_is_the_half_power_frequency():
    # -3 dB bandwidth of the 2nd-order low-pass: |H(j w)| = 1/sqrt(2), i.e.
    # w = wn sqrt(1 - 2 zeta^2 + sqrt(4 zeta^4 - 4 zeta^2 + 2)).
    a = analyze_filter()
    z2 = ZETA ** 2
    analytic = WN * math.sqrt(1.0 - 2.0 * z2 + math.sqrt(4.0 * z2 * z2 - 4.0 * z2 + 2.0))
    # 1e-3 relative: a root-found bandwidth is accurate to far better than that.
    # (control.bandwidth's default dbdrop=-3 finds |H| = 10^(-3/20) = 0.70795
    # instead of 1/sqrt(2) = 0.70711, which here is 0.19 % lower.)
    assert a.bandwidth == pytest.approx(analytic, rel=1e-3), (
        "bandwidth is not the half-power (-3.01 dB) frequency; "
        "analyze_filter uses control.bandwidth(sys) with dbdrop=-3")


def test_bandwidth_is_a_3db_point():
    # Weaker, definition-agnostic check: the gain at the reported bandwidth is
    # within 0.02 dB of -3 dB (covers both -3.000 and -3.0103 dB conventions).
    a = analyze_filter()
    f = reference_filter("V")[0, 0]
    gain_db = 20.0 * math.log10(abs(f(1j * a.bandwidth)))
    assert gain_db == pytest.approx(-3.0, abs=0.02)


@pytest.mark.parametrize("wn,zeta", [(0.1, 0.5), (0.03, 1.3)])
def test_analysis_for_other_settings(wn, zeta):
    a = analyze_filter(FilterParams(omega_n=wn, zeta=zeta))
    np.testing.assert_allclose(np.sort_complex(a.poles), _poly_roots(wn, zeta), rtol=1e-12)
    assert a.dc_gain == pytest.approx(1.0, rel=1e-12)


def test_block_response_matches_oracle_integration():
    # initialised at the trim (SPEC 4), V_c stepped 7700 -> 8000 at t = 0,
    # then a slow sinusoidal command on top to exercise the dynamics.
    def v_c(t):
        return 8000.0 + 50.0 * math.sin(0.02 * t)

    t = np.linspace(0.0, 300.0, 3001)
    f = reference_filter("V")
    resp = ct.input_output_response(f, t, [v_c(x) for x in t], X0=[7700.0, 0.0],
                                    solve_ivp_kwargs=dict(rtol=1e-11, atol=1e-9))
    sol = solve_ivp(lambda tt, x: oracle.ref_filter_rhs(x[0], x[1], v_c(tt)), (0.0, 300.0),
                    [7700.0, 0.0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-10)
    # python-control interpolates the input linearly between samples (dt = 0.1
    # s): error <= dt^2/8 |u''| = 1.25e-3 * 50 * 4e-4 = 2.5e-5 ft/s in V_c,
    # low-passed; 1e-4 ft/s on V_ref (of a 300 ft/s manoeuvre) and 1e-5 on
    # V_ref_dot bound it.
    np.testing.assert_allclose(resp.outputs[0], sol.y[0], rtol=0.0, atol=1e-4)
    np.testing.assert_allclose(resp.outputs[1], sol.y[1], rtol=0.0, atol=1e-5)
    # starts where the vehicle is
    assert resp.outputs[0, 0] == 7700.0 and resp.outputs[1, 0] == 0.0


def test_step_response_analytic():
    # unit step from rest, underdamped: y = 1 - e^{-zeta wn t} (cos wd t +
    # zeta/sqrt(1-zeta^2) sin wd t), ydot = wn/sqrt(1-zeta^2) e^{-zeta wn t} sin wd t
    t, y, yd = filter_response(t_final=300.0, n=301)
    wd = WN * math.sqrt(1 - ZETA ** 2)
    e = np.exp(-ZETA * WN * t)
    y_ref = 1 - e * (np.cos(wd * t) + ZETA / math.sqrt(1 - ZETA ** 2) * np.sin(wd * t))
    yd_ref = WN / math.sqrt(1 - ZETA ** 2) * e * np.sin(wd * t)
    # exact discretisation (matrix exponential): 1e-10 absolute on a unit step
    np.testing.assert_allclose(y, y_ref, atol=1e-10)
    np.testing.assert_allclose(yd, yd_ref, atol=1e-12)


@pytest.mark.parametrize("kwargs,name", [
    (dict(omega_n=0.0), "omega_n"), (dict(omega_n=-0.03), "omega_n"),
    (dict(omega_n=math.nan), "omega_n"), (dict(omega_n=math.inf), "omega_n"),
    (dict(zeta=0.0), "zeta"), (dict(zeta=-0.95), "zeta"), (dict(zeta=math.nan), "zeta"),
    (dict(zeta=math.inf), "zeta"),
])
def test_bad_filter_params(kwargs, name):
    with pytest.raises(ValueError, match=rf"FilterParams\.{name}\b"):
        FilterParams(**kwargs)


def test_unknown_reference_signal():
    with pytest.raises(ValueError, match="'gamma'"):
        reference_filter("gamma")
