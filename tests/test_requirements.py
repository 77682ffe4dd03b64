"""Requirements and their robustness (SPEC 11): parsing, the formula on hand-made rows, and
the two named robustness figures against a second computation from the run's own data."""

import math

import numpy as np
import pytest

from hfvctl.sim.metrics import CHATTER_THRESHOLDS, chattering_margin, chattering_verdict
from hfvctl.studies.requirements import parse_requirement, parse_requirements, robustness


@pytest.mark.parametrize("text, row, expected", [
    # (b - v) / b for an upper bound, v = |metric| with abs
    ("abs(e_V_final) <= 1e-3", {"e_V_final": -2.5e-4}, 0.75),
    ("abs(e_V_final) <= 1e-3", {"e_V_final": 3e-3}, -2.0),
    ("max_abs_e_h_after_20s <= 0.5", {"max_abs_e_h_after_20s": 0.5}, 0.0),
    ("max_abs_e_h_after_20s < 0.5", {"max_abs_e_h_after_20s": 0.1}, 0.8),
    # (v - b) / b for a lower bound
    ("rms_e_h_0-50 >= 0.2", {"rms_e_h_0-50": 0.3}, 0.5),
    ("envelope", {"envelope_margin": 0.37}, 0.37),
    ("no chattering", {"chattering_margin": -0.2}, -0.2),
])
def test_robustness_of_a_finished_run_by_hand(text, row, expected):
    r = parse_requirement(text)
    assert r.robustness({"status": "ok", **row}) == pytest.approx(expected, rel=1e-12)


def test_a_run_that_did_not_finish_is_negative_for_every_requirement():
    reqs = parse_requirements(["abs(e_V_final) <= 1e-3", "no chattering", "envelope"])
    diverged = {"status": "diverged", "envelope_margin": -0.9, "e_V_final": 0.0,
                "chattering_margin": 0.9}
    assert [r.robustness(diverged) for r in reqs] == [-0.9, -0.9, -0.9]
    assert robustness(reqs, {"status": "no_trim", "envelope_margin": None}) == -1.0
    # a finished run whose metric is undefined (NaN / NULL) is not silently satisfied
    assert reqs[0].robustness({"status": "ok", "e_V_final": None}) == -1.0


def test_several_requirements_take_the_smallest():
    reqs = parse_requirements(["abs(e_h_final) <= 1e-3", "envelope"])
    row = {"status": "ok", "e_h_final": 9e-4, "envelope_margin": 0.5}
    assert robustness(reqs, row) == pytest.approx(0.1)


@pytest.mark.parametrize("text, words", [
    ("max_abs_e_z_after_20s <= 0.5", "unknown metric 'max_abs_e_z_after_20s'"),
    ("e_V_final <= 1e-3", "signed"),
    ("abs(e_V_final) <= nan", "positive finite"),
    ("abs(e_V_final) <= 0", "positive finite"),
    ("abs(e_V_final) <= -1", "positive finite"),
    ("abs(e_V_final) <= x", "not a number"),
    ("abs(e_V_final) == 1", "expected"),
    ("no chatter", "expected"),
    ("param.m <= 300", "unknown metric"),
    ("status <= 1", "unknown metric"),
])
def test_bad_requirements_are_refused_with_their_text(text, words):
    with pytest.raises(ValueError) as exc:
        parse_requirement(text)
    assert words in str(exc.value) and repr(text) in str(exc.value)


def test_the_same_requirement_twice_is_refused():
    with pytest.raises(ValueError, match="twice"):
        parse_requirements(["envelope", "stays in the envelope"])


# ---------------------------------------------------------------- chattering margin

def _signals(rng, kind):
    t = np.arange(0.0, 120.0 + 0.025, 0.05)
    de = 0.05 + 1e-3 * np.sin(0.05 * t)
    phi = 0.2 + 1e-3 * np.cos(0.03 * t)
    if kind == "step":       # one elevator step of a random height around J = 0.5 deg
        de[rng.integers(500, 2300)] += np.radians(rng.uniform(0.2, 0.8))
    elif kind == "dither":   # a fast oscillation of random amplitude (sign-change figure)
        de += np.radians(rng.uniform(0.0, 0.05)) * np.sign(np.sin(2 * np.pi * 3.0 * t))
    elif kind == "ramp":     # total variation around its 2 J per second threshold
        phi += rng.uniform(0.0, 0.04) * np.sin(2 * np.pi * 0.5 * t)
    return t, {"delta_e": de, "Phi": phi, "delta_e_cmd": de, "Phi_cmd": phi}


@pytest.mark.parametrize("kind", ["step", "dither", "ramp"])
def test_chattering_margin_is_negative_exactly_when_the_verdict_flags(kind):
    rng = np.random.default_rng(5)
    signs = []
    for _ in range(40):
        t, sig = _signals(rng, kind)
        v = chattering_verdict(t, sig)
        m = chattering_margin(v)
        assert (m < 0) == v["detected"], (m, v["reason"])
        signs.append(m < 0)
    assert any(signs) and not all(signs)  # the draws straddle the thresholds


def test_chattering_margin_of_one_step_by_hand():
    t = np.arange(0.0, 100.0 + 0.025, 0.05)
    de = np.full_like(t, 0.1)
    J = CHATTER_THRESHOLDS["delta_e"]["jump"]
    de[1000:] += 0.75 * J     # one step of 3/4 J at t = 50 s: margin (J - 0.75 J) / J
    v = chattering_verdict(t, {"delta_e": de})
    assert chattering_margin(v) == pytest.approx(0.25, rel=1e-9)


# ---------------------------------------------------------------- envelope margin

def test_envelope_margin_against_a_second_computation():
    from hfvctl.sim.metrics import envelope_margin
    from hfvctl.sim.scenarios import Scenario, run

    res = run(Scenario(case="hysteresis", t_final=30.0, preset="robust"))
    env = res.scenario.envelope
    alpha = res["hfv_theta"] - res["hfv_gamma"]
    a_max = math.radians(env.alpha_max_deg)
    V, h, V_ref, h_ref = res["hfv_V"], res["hfv_h"], res["V_ref"], res["h_ref"]
    fractions = [(a_max - np.abs(alpha)) / (a_max - abs(alpha[0])),
                 (V - env.V_min) / (V_ref - env.V_min), (env.V_max - V) / (env.V_max - V_ref),
                 (h - env.h_min) / (h_ref - env.h_min), (env.h_max - h) / (env.h_max - h_ref)]
    expected = min(float(np.min(f)) for f in fractions)
    assert envelope_margin(res) == pytest.approx(expected, rel=1e-12)
    assert 0.5 < expected < 1.0


def test_envelope_margin_of_a_diverged_run_counts_the_time_left():
    from hfvctl.sim.metrics import envelope_margin
    from hfvctl.sim.scenarios import Scenario, run

    res = run(Scenario(case="ideal", preset="paper", t_final=2.0))
    assert res.status == "diverged"
    assert envelope_margin(res) == pytest.approx(-(2.0 - res.diverged_at) / 2.0, rel=1e-12)
