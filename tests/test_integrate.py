"""The integration module on problems with known solutions: every method, the envelope
root, stats, tolerance ranges, interrupts and the fallback when CVODE is missing."""

import math
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from hfvctl.sim.integrate import (
    METHODS,
    RTOL_RANGE,
    OdeProblem,
    SolverSettings,
    cvode_available,
    integrate,
)

# x'' + 2 ζ ω x' + ω² x = 0, x(0) = 1, x'(0) = 0 (hand solution below)
OMEGA, ZETA = 3.0, 0.1


def _oscillator(t):
    wd = OMEGA * math.sqrt(1 - ZETA**2)
    s = ZETA * OMEGA
    return np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))


def _oscillator_problem(counter=None, margin=None):
    A = np.array([[0.0, 1.0], [-OMEGA**2, -2 * ZETA * OMEGA]])

    def rhs(t, x):
        if counter is not None:
            counter[0] += 1
        return A @ x

    return OdeProblem(rhs=rhs, margin=margin)


def test_cvode_is_installed():
    # the README's commands install scikit-sundae; the fallback is tested separately
    assert cvode_available()


@pytest.mark.parametrize("method", METHODS)
def test_every_method_matches_the_hand_solution(method):
    t = np.linspace(0.0, 5.0, 101)
    out = integrate(_oscillator_problem(), np.array([1.0, 0.0]), t,
                    SolverSettings(method, rtol=1e-10), atol=1e-12)
    assert out.status == "ok" and out.stats["method"] == method
    np.testing.assert_array_equal(out.t, t)
    # global error of a tolerance-controlled method over ~15 steps per period:
    # a few hundred times rtol is generous for every method here
    assert np.max(np.abs(out.x[0] - _oscillator(t))) < 1e-7


@pytest.mark.parametrize("method", ["CVODE-Adams", "CVODE-BDF", "LSODA", "RK45"])
def test_envelope_root_is_located_and_histories_stop_before_it(method):
    # x(t) first falls through -0.5 at the root of the hand solution (found by bisection)
    lo, hi = 0.0, 1.2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _oscillator(mid) > -0.5 else (lo, mid)
    t_cross = 0.5 * (lo + hi)
    t = np.linspace(0.0, 5.0, 501)
    out = integrate(_oscillator_problem(margin=lambda t, x: x[0] + 0.5), np.array([1.0, 0.0]),
                    t, SolverSettings(method, rtol=1e-10), atol=1e-12)
    assert out.status == "event"
    t_event, x_event = out.event
    assert t_event == pytest.approx(t_cross, abs=1e-6)
    assert x_event[0] == pytest.approx(-0.5, abs=1e-6)
    assert out.t[-1] < t_event and out.t.size == np.count_nonzero(t < t_event)
    assert out.stats["root_calls"] > 0


@pytest.mark.parametrize("method", ["CVODE-Adams", "CVODE-BDF", "LSODA", "BDF"])
def test_stats_count_every_right_hand_side_call(method):
    calls = [0]
    out = integrate(_oscillator_problem(calls), np.array([1.0, 0.0]), np.linspace(0, 5, 51),
                    SolverSettings(method, rtol=1e-8), atol=1e-10)
    s = out.stats
    # counted independently in the right-hand side itself: the solver's calls plus
    # the Jacobian's (CVODE: n difference quotients; hfvctl's: n + 1 evaluations)
    assert calls[0] == s["rhs_evaluations"]
    assert s["rhs_calls"] > 0 and s["wall_time_s"] > 0
    if method.startswith("CVODE"):
        assert s["rhs_evaluations"] == s["rhs_calls"] + 2 * s["jacobians"]
        assert s["steps"] is None      # scikit-sundae does not report CVodeGetNumSteps
    else:
        assert s["rhs_evaluations"] == s["rhs_calls"] + 3 * s["jacobians"]
        assert 0 < s["steps"] < s["rhs_calls"]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("rtol", [1.0, 1e-2, 1e-20])
def test_rtol_outside_the_honoured_range_is_refused(method, rtol):
    with pytest.raises(ValueError, match=f"rtol = {rtol:g} is outside .* {method}"):
        SolverSettings(method, rtol=rtol)


@pytest.mark.parametrize("method", METHODS)
def test_rtol_at_the_ends_of_the_range_is_accepted(method):
    lo, hi = RTOL_RANGE[method]
    assert SolverSettings(method, rtol=lo).rtol == lo
    assert SolverSettings(method, rtol=hi).rtol == hi


def test_ctrl_c_keeps_the_history_so_far():
    def rhs(t, x):
        if t > 2.0:
            raise KeyboardInterrupt
        return -x

    t = np.linspace(0.0, 5.0, 51)
    out = integrate(OdeProblem(rhs=rhs), np.array([1.0]), t, SolverSettings("CVODE-Adams"))
    assert out.status == "interrupted"
    assert 1.8 <= out.t[-1] <= 2.0
    np.testing.assert_allclose(out.x[0], np.exp(-out.t), rtol=1e-6)


def test_progress_is_reported_about_once_a_second():
    def slow(t, x):
        time.sleep(0.008)
        return -0.01 * x

    seen = []
    t = np.linspace(0.0, 3.0, 301)
    start = time.perf_counter()
    # max_step 0.01 s: ~300 steps of ~8 ms each, about 2.5 s of wall time
    out = integrate(OdeProblem(rhs=slow), np.array([1.0]), t,
                    SolverSettings("CVODE-Adams", rtol=1e-3, max_step=0.01),
                    progress=lambda t, T: seen.append((time.perf_counter() - start, t, T)))
    wall = time.perf_counter() - start
    assert out.status == "ok" and wall > 1.5
    # one report per elapsed second (not per step), each with the horizon
    assert 1 <= len(seen) <= wall + 1
    assert all(T == 3.0 for _, _, T in seen)
    assert all(b[0] - a[0] >= 0.99 for a, b in zip(seen, seen[1:]))


_NO_SUNDAE = textwrap.dedent("""
    import sys, warnings
    sys.modules["sksundae"] = None          # as if scikit-sundae were not installed
    sys.modules["sksundae.cvode"] = None
    import numpy as np
    from hfvctl.sim.integrate import OdeProblem, SolverSettings, integrate
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = integrate(OdeProblem(rhs=lambda t, x: -x), np.array([1.0]),
                        np.linspace(0, 1, 11), SolverSettings("CVODE-Adams"))
    print(out.stats["method"], out.status, len(w), w[0].category.__name__)
    print(w[0].message)
""")


def test_without_scikit_sundae_cvode_falls_back_to_lsoda_with_one_warning():
    proc = subprocess.run([sys.executable, "-c", _NO_SUNDAE], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONWARNINGS": ""})
    assert proc.returncode == 0, proc.stderr
    first, second = proc.stdout.splitlines()[:2]
    assert first == "LSODA ok 1 SolverFallbackWarning"
    assert "scikit-sundae" in second and "LSODA" in second


_CLI_NO_SUNDAE = textwrap.dedent("""
    import sys
    sys.modules["sksundae"] = None
    sys.modules["sksundae.cvode"] = None
    from hfvctl.cli.main import main
    sys.exit(main(sys.argv[1:]))
""")


def test_cli_fallback_warning_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-c", _CLI_NO_SUNDAE, "simulate", "--t-final", "2",
                           "--no-figures", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hfvctl: warning: scikit-sundae")
    import json

    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["solver"]["method"] == "LSODA"
