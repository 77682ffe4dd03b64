"""hfvctl.sim.metrics on synthetic signals whose answers are known in closed form.

Every expected value below is derived by hand (linear interpolation, the
RMS of a sine over whole periods, the Euler-Maclaurin error of the
trapezoidal rule, the zeros of a cosine), never taken from a run of hfvctl.
"""

import math

import numpy as np
import pytest

from hfvctl.sim.metrics import (
    SAMPLE_TIMES,
    chattering,
    compute_metrics,
    error_at,
    max_abs_after,
    window_rms,
)

# ------------------------------------------------------------------ error_at


def test_error_at_interpolates_linearly_between_samples():
    # e = t^2 on an integer grid: linear interpolation at 2.5 gives (4 + 9)/2 = 6.5,
    # not the true 6.25; at 7.25 it gives 49 + 0.25*(64 - 49) = 52.75.
    t = np.arange(0.0, 11.0)
    out = error_at(t, t**2, times=(2.5, 7.25, 3.0))
    # 1e-12: these are two-term sums of exactly representable numbers.
    assert out["2.5"] == pytest.approx(6.5, abs=1e-12)
    assert out["7.25"] == pytest.approx(52.75, abs=1e-12)
    assert out["3"] == pytest.approx(9.0, abs=1e-12)  # on a sample: the sample itself


def test_error_at_none_beyond_horizon_and_endpoint_kept():
    t = np.linspace(0.0, 120.0, 241)
    e = -2.0 * t + 5.0
    out = error_at(t, e)  # default SAMPLE_TIMES = 50, 100, 150, 200
    assert tuple(out) == tuple(f"{x:g}" for x in SAMPLE_TIMES)
    assert out["50"] == pytest.approx(-95.0, abs=1e-12)   # exact for a linear signal
    assert out["100"] == pytest.approx(-195.0, abs=1e-12)
    assert out["150"] is None and out["200"] is None       # past t[-1] = 120 s
    # the last sample itself is inside the horizon
    assert error_at(t, e, times=(120.0,))["120"] == pytest.approx(-235.0, abs=1e-12)


# -------------------------------------------------------------- max_abs_after


def test_max_abs_after_ignores_the_transient_and_takes_abs():
    t = np.linspace(0.0, 100.0, 1001)
    e = np.where(t < 20.0, 100.0, 0.1 * np.sin(t))   # big transient before 20 s
    e[t == 30.0] = -5.0                               # the largest |e| after 20 s, negative
    assert max_abs_after(t, e) == 5.0                 # default t_start = 20 s
    assert max_abs_after(t, e, t_start=0.0) == 100.0
    assert max_abs_after(t, e, t_start=31.0) == pytest.approx(0.1, rel=1e-3)  # |sin| peaks
    assert max_abs_after(t, e, t_start=150.0) is None  # nothing there


# ---------------------------------------------------------------- window_rms


@pytest.mark.parametrize("A, period", [(3.0, 10.0), (0.02, 2.5), (7.0, 50.0)])
def test_window_rms_of_sine_over_whole_periods(A, period):
    # Each 50 s window holds whole periods; the trapezoidal rule is exact (to
    # rounding) for a trigonometric polynomial over whole periods, so the
    # RMS is A/sqrt(2) to ~1e-12 even on a coarse grid.
    t = np.linspace(0.0, 200.0, 4001)
    out = window_rms(t, A * np.sin(2 * np.pi * t / period + 0.3))
    assert list(out) == ["0-50", "50-100", "100-150", "150-200"]
    for v in out.values():
        assert v == pytest.approx(A / math.sqrt(2.0), rel=1e-10)


def test_window_rms_of_constant_and_partial_windows_dropped():
    t = np.linspace(0.0, 120.0, 97)
    out = window_rms(t, np.full_like(t, -4.5))
    assert list(out) == ["0-50", "50-100"]  # the partial window 100-120 is not reported
    for v in out.values():
        assert v == pytest.approx(4.5, rel=1e-14)  # |c|, rounding only


def test_window_rms_is_a_trapezoid_in_time_on_nonuniform_grid():
    # e = sqrt(t): e^2 = t is linear, so the trapezoid is exact: RMS over
    # [0, 50] = sqrt(25) = 5 whatever the grid. A plain mean of the samples
    # on this grid (dense early, sparse late) would give about 1.5.
    t = np.concatenate([np.linspace(0.0, 10.0, 2001), np.linspace(10.0, 50.0, 9)[1:]])
    out = window_rms(t, np.sqrt(t))
    assert out["0-50"] == pytest.approx(5.0, rel=1e-12)


def test_window_rms_trapezoid_error_matches_euler_maclaurin():
    # e = t on a uniform grid, h = 0.5: trapezoid of t^2 over [0, 50] overestimates
    # the integral by (h^2/12)(f'(50) - f'(0)) = (0.25/12)*100 exactly (f = t^2 is
    # quadratic). Mean square = 50^2/3 + h^2/6.
    t = np.arange(0.0, 50.0 + 0.25, 0.5)
    out = window_rms(t, t, width=50.0)
    expected = math.sqrt(50.0**2 / 3.0 + 0.5**2 / 6.0)
    assert out["0-50"] == pytest.approx(expected, rel=1e-13)
    # and the exact RMS is off by that known amount, so this is not "exact integration"
    assert abs(out["0-50"] - 50.0 / math.sqrt(3.0)) > 1e-4


# ---------------------------------------------------------------- chattering


@pytest.mark.parametrize("f, A", [(0.5, 2.0), (1.0, 1.0), (2.5, 0.01)])
def test_chattering_of_a_sine(f, A):
    # u = A sin(2 pi f t): u' = 2 pi f A cos(2 pi f t) changes sign 2f times per
    # second; over [1, 11] s (whole periods) there are exactly 20 f zeros.
    # Rate RMS: 2 pi f A / sqrt(2). Tolerance: the centred difference shrinks the
    # rate by sin(w dt)/(w dt) ~ 1 - (w dt)^2/6 < 1e-4 here, and the window's two
    # end samples are one sample too many over whole periods (< 1/N = 1e-4).
    dt = 1e-3
    t = np.arange(0.0, 12.0 + dt / 2, dt)
    changes, rms = chattering(t, A * np.sin(2 * np.pi * f * t), (1.0, 11.0))
    assert changes == pytest.approx(2.0 * f, abs=1.0 / 10.0)  # at most one edge change
    assert rms == pytest.approx(2 * np.pi * f * A / math.sqrt(2.0), rel=3e-4)


def test_chattering_of_monotone_signals_is_zero():
    t = np.linspace(0.0, 10.0, 1001)
    changes, rms = chattering(t, 3.0 * t + 2.0, (0.0, 10.0))
    assert changes == 0.0
    assert rms == pytest.approx(3.0, rel=1e-12)  # finite differences are exact on a line
    changes, _ = chattering(t, np.exp(0.3 * t), (2.0, 8.0))  # nonlinear but monotone
    assert changes == 0.0


def test_chattering_counts_a_relay_like_signal():
    # a triangle wave of period 0.5 s: the rate flips sign 4 times a second
    t = np.linspace(0.0, 10.0, 10001)
    tri = np.abs(((t + 0.1) % 0.5) - 0.25)
    changes, rms = chattering(t, tri, (1.0, 9.0))
    assert changes == pytest.approx(4.0, abs=1.0 / 8.0)
    assert rms == pytest.approx(1.0, rel=1e-2)  # |slope| = 1 except at the corners


# ---------------------------------------------------------------- bad inputs


@pytest.mark.parametrize("t", [np.array([0.0, 1.0, 1.0, 2.0]), np.array([0.0, 2.0, 1.0, 3.0])])
def test_non_increasing_time_rejected(t):
    e = np.zeros(4)
    for call in (lambda: error_at(t, e), lambda: max_abs_after(t, e),
                 lambda: window_rms(t, e, 1.0), lambda: chattering(t, e, (0.0, 1.0))):
        with pytest.raises(ValueError, match="increasing"):
            call()


def test_mismatched_lengths_rejected():
    t, e = np.linspace(0.0, 1.0, 5), np.zeros(4)
    for call in (lambda: error_at(t, e), lambda: max_abs_after(t, e),
                 lambda: window_rms(t, e, 0.5), lambda: chattering(t, e, (0.0, 1.0))):
        with pytest.raises(ValueError, match="equal length"):
            call()


@pytest.mark.parametrize("window", [(5.0, 5.0), (6.0, 2.0)])
def test_chattering_window_must_have_end_after_start(window):
    t = np.linspace(0.0, 10.0, 101)
    with pytest.raises(ValueError, match="window"):
        chattering(t, np.sin(t), window)


# ----------------------------------------------------------- compute_metrics


class _FakeSolver:
    method, rtol = "LSODA", 1e-8


class _FakeScenario:
    solver = _FakeSolver()


class _FakeResult:
    """The attributes of SimulationResult that compute_metrics reads, synthetic signals."""

    def __init__(self):
        self.t = np.linspace(0.0, 200.0, 4001)
        t = self.t
        self.signals = {
            "e_V": 10.0 * np.exp(-t / 20.0),
            "e_h": 2.0 * np.sin(2 * np.pi * t / 10.0),
            "Phi": 0.27 + 0.01 * t / 200.0, "delta_e": 0.2 - 0.05 * t / 200.0,
            "Phi_cmd": 0.27 + 0.01 * t / 200.0,
            "delta_e_cmd": 0.2 + 1e-3 * np.sin(2 * np.pi * 2.0 * t),
            "alpha": np.full_like(t, 0.03),
            **{f"Nhat_{s}": 0.001 * k * t for k, s in
               enumerate(("V", "h", "gamma", "theta", "Q"), start=1)},
        }
        self.status, self.message = "ok", "reached t_final"
        self.diverged_at = self.diverged_signal = None
        self.backend, self.wall_time = "fast", 1.0
        self.scenario = _FakeScenario()
        self.solver_stats = {}

    def __getitem__(self, name):
        return self.signals[name]


def test_compute_metrics_applies_the_array_functions():
    m = compute_metrics(_FakeResult())
    # e_V = 10 exp(-t/20): at 50 s 10 e^-2.5; grid 0.05 s, linear interpolation
    # on a grid point is exact.
    assert m["e_V"]["at"]["50"] == pytest.approx(10 * math.exp(-2.5), rel=1e-12)
    assert m["e_V"]["max_abs_after"] == pytest.approx(10 * math.exp(-1.0), rel=1e-12)
    assert m["e_V"]["final"] == pytest.approx(10 * math.exp(-10.0), rel=1e-12)
    # e_h: a sine of amplitude 2 over whole periods in every 50 s window
    for v in m["e_h"]["rms"].values():
        assert v == pytest.approx(2 / math.sqrt(2), rel=1e-9)
    assert m["Nhat_final"] == pytest.approx(
        {"V": 0.2, "h": 0.4, "gamma": 0.6, "theta": 0.8, "Q": 1.0}, rel=1e-12)
    assert m["chattering"]["window"] == [150.0, 200.0]
    # 2 Hz sine in delta_e_cmd -> 4 rate sign changes per second (one edge count)
    assert m["chattering"]["delta_e_cmd"]["sign_changes_per_s"] == pytest.approx(4.0, abs=0.03)
    assert m["chattering"]["Phi_cmd"]["sign_changes_per_s"] == 0.0  # a ramp
    assert m["ranges"]["delta_e"]["min"] == pytest.approx(0.15, rel=1e-12)
    assert m["ranges"]["delta_e"]["max"] == pytest.approx(0.2, rel=1e-12)
