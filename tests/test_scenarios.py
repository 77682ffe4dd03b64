"""Scenarios and runs: backend agreement, physics of the climb, divergence reporting,
input validation, and (slow) the SPEC 7 acceptance of the six-run comparison."""

import math

import numpy as np
import pytest

from hfvctl.sim.metrics import compute_metrics, max_abs_after
from hfvctl.sim.scenarios import Scenario, SimulationDiverged, SolverSettings, run

V0, H0, VC, HC = 7700.0, 85000.0, 8000.0, 86000.0   # SPEC 4 / 6
WN, ZETA = 0.03, 0.95                              # SPEC 4


def _filter_step(t):
    """Unit step response of wn^2/(s^2 + 2 zeta wn s + wn^2) and its rate (by hand)."""
    wd = WN * math.sqrt(1 - ZETA**2)
    s = ZETA * WN
    y = 1 - math.exp(-s * t) * (math.cos(wd * t) + s / wd * math.sin(wd * t))
    ydot = math.exp(-s * t) * (WN**2 / wd) * math.sin(wd * t)
    return y, ydot


@pytest.fixture(scope="module")
def short_runs():
    sc = Scenario(case="ideal", controller="aatc", preset="tuned", t_final=20.0)
    return {b: run(sc, backend=b) for b in ("compiled", "interconnect")}


def test_short_run_backends_agree(short_runs):
    fast, ic = short_runs["compiled"], short_runs["interconnect"]
    assert fast.status == ic.status == "ok"
    np.testing.assert_array_equal(fast.t, ic.t)   # same sample grid (20 Hz)
    for name in ("e_V", "e_h", "delta_e"):
        a, b = fast[name], ic[name]
        span = float(np.ptp(a))
        assert span > 0
        # same equations, same solver at rtol 1e-8: the two integrations differ by
        # solver error only, far below 1e-6 of the signal's range
        assert np.max(np.abs(a - b)) <= 1e-6 * span, name


def test_short_run_climbs_toward_the_commands(short_runs):
    r = short_runs["compiled"]
    assert r.t[-1] == 20.0
    # the reference filters are linear: V_ref(t) = V0 + 300 s(t), s the step
    # response (hand formula). Solver rtol 1e-8 / atol 1e-7 on these states over
    # ~400 steps keeps the error of the ~37 ft/s (124 ft) change far below 1e-6
    # of it.
    s20, sdot20 = _filter_step(20.0)
    assert r["V_ref"][-1] - V0 == pytest.approx((VC - V0) * s20, rel=1e-6)
    assert r["h_ref"][-1] - H0 == pytest.approx((HC - H0) * s20, rel=1e-6)
    assert r["V_ref_dot"][-1] == pytest.approx((VC - V0) * sdot20, rel=1e-6)
    assert r["h_ref_dot"][-1] == pytest.approx((HC - H0) * sdot20, rel=1e-6)
    dV_ref = r["V_ref"][-1] - V0           # ~37 ft/s after 20 s
    dh_ref = r["h_ref"][-1] - H0           # ~124 ft
    # The vehicle follows: V and h rise toward the commands ...
    assert V0 < r["V"][-1] < VC and H0 < r["h"][-1] < HC
    assert np.all(np.diff(r["V_ref"]) >= 0)
    # ... and lags the references by little: the velocity loop is ~30 1/s fast
    # (SPEC 5.3 pole -30.9) against a reference rate ~3 ft/s^2, so it lags by
    # ~0.1 ft/s, i.e. <1 % of the 37 ft/s change; 5 % leaves room for coupling.
    assert abs(r["V"][-1] - r["V_ref"][-1]) < 0.05 * dV_ref
    # altitude: the rate form feeds h_ref_dot forward (SPEC 5.3 item 1), so the
    # h stage only corrects a residual: a small fraction of the 124 ft climb.
    assert abs(r["h"][-1] - r["h_ref"][-1]) < 0.1 * dh_ref
    # e_V and e_h are V - V_ref and h - h_ref (SPEC 5.1), to rounding of ~1e4 ft
    assert np.max(np.abs(r["e_V"] - (r["V"] - r["V_ref"]))) < 1e-9
    assert np.max(np.abs(r["e_h"] - (r["h"] - r["h_ref"]))) < 1e-8


@pytest.mark.parametrize("backend", ["compiled", "interconnect"])
def test_paper_preset_diverges_and_says_so(backend):
    r = run(Scenario(preset="paper", case="ideal", t_final=20.0), backend=backend)
    assert r.status == "diverged" and not r.ok
    assert r.diverged_at is not None and 0.0 < r.diverged_at < 10.0   # SPEC 5.1
    assert r.message.startswith("diverged at t = ")
    # the time printed in the message is diverged_at (3 decimals)
    assert f"{r.diverged_at:.3f}" in r.message
    assert r.diverged_signal in ("alpha", "V", "h") or r.diverged_signal in r.state_labels
    assert r.diverged_signal in r.message
    # histories up to the event, never NaNs
    assert r.t.size >= 1 and np.all(np.isfinite(r.t)) and np.all(np.isfinite(r.outputs))
    assert r.t[-1] < r.diverged_at
    assert r.outputs.shape == (len(r.output_labels), r.t.size)
    with pytest.raises(SimulationDiverged, match="^diverged at t = "):
        r.raise_if_diverged()


@pytest.mark.parametrize("field, value, match", [
    ("t_final", 0.0, "t_final"), ("t_final", -5.0, "t_final"),
    ("t_final", math.nan, "t_final"), ("V_c", math.nan, "V_c"),
    ("h_c", math.inf, "h_c"), ("case", "gusty", "'gusty'"),
    ("controller", "pid", "'pid'"), ("preset", "best", "'best'"),
    ("sample_rate", 0.0, "sample_rate"), ("d_Q", math.nan, "d_Q"),
])
def test_invalid_scenario_fields(field, value, match):
    with pytest.raises(ValueError, match=match):
        Scenario(**{field: value})


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "Euler"}, "'Euler'"), ({"rtol": -1e-8}, "rtol"), ({"rtol": 0.0}, "rtol"),
    ({"atol": math.nan}, "atol"), ({"max_step": -1.0}, "max_step"),
])
def test_invalid_solver_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SolverSettings(**kwargs)


def test_unknown_backend():
    with pytest.raises(ValueError, match="'warp'"):
        run(Scenario(t_final=1.0), backend="warp")


# ------------------------------------------------------------------- slow

@pytest.mark.slow
def test_six_run_comparison_meets_spec7():
    """SPEC 7 acceptance on the 200 s climb, 3 cases x AATC/CATC, tuned preset."""
    from hfvctl.studies.comparison import run_comparison

    res = run_comparison(jobs=2)
    assert set(res) == {"ideal", "deadzone", "hysteresis"}
    for case, by in res.items():
        a, c = by["aatc"], by["catc"]
        for r in (a, c):
            assert r.status == "ok" and r.t[-1] == 200.0, (case, r.message)
            # altitude: bounded, a few feet after the 20 s transient (SPEC 7)
            assert max_abs_after(r.t, r["e_h"], 20.0) <= 15.0, case
            assert np.all(np.isfinite(r.outputs))
        eVa, eVc = abs(a["e_V"][-1]), abs(c["e_V"][-1])
        assert eVa <= 1e-3, case                 # velocity channel: e_V -> 0
        assert eVc >= 20.0 * eVa, case           # at least 20x below CATC (SPEC 7)
        # envelope keeps shrinking: max |e_V| over [150, 200] far below [50, 100]
        t = a.t
        late = np.max(np.abs(a["e_V"][(t >= 150) & (t <= 200)]))
        mid = np.max(np.abs(a["e_V"][(t >= 50) & (t <= 100)]))
        assert late < 0.1 * mid, case
        # no chattering and no bursts in δe and Φ (SPEC 7, measured as SPEC 10): no jump
        # after 20 s, and the verdict clear. The bare count of rate sign changes over the
        # last 50 s is not a criterion: as ι(t) -> 0 the robust term is a relay and the
        # integrator decides its sliding motion (dead-zone AATC: 0 /s with LSODA, 4.5 /s
        # with CVODE-Adams, 9.8 /s with DOP853, at a total variation of ~3e-5 rad/s).
        m = compute_metrics(a)
        assert not m["chattering"]["detected"], (case, m["chattering"]["reason"])
        for name in ("delta_e_cmd", "Phi_cmd", "delta_e", "Phi"):
            assert m["bursts"]["signals"][name]["totals"]["jumps"] == 0, (case, name)
