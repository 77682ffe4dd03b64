"""The ``robust`` preset (robust-preset issue) and the presets it must leave alone.

The nominal figures asserted here are the issue's target bounds, not
recorded results: ``analysis/robust_preset.py`` measures and records the
numbers (``analysis/results/robust_*.json``).
"""

import dataclasses
import math
import warnings

import numpy as np
import pytest

from hfvctl.blocks.controllers import (
    PRESETS,
    STAGES,
    ControllerParams,
    StageGains,
    catc,
    get_preset,
    resolve_controller,
)
from hfvctl.loop.stability import integral_stability, local_stability, loop_margins
from hfvctl.sim.integrate import SolverSettings
from hfvctl.sim.metrics import compute_metrics
from hfvctl.sim.scenarios import Scenario, run

CASES = ("ideal", "deadzone", "hysteresis")
FINE = SolverSettings(rtol=1e-10, atol=1e-12, atol_large=1e-9)


# ------------------------------------------------- the other presets stay put

def _stage_fields(g: StageGains) -> tuple:
    return (g.k, g.varsigma, g.r, g.c, g.error_scale, g.iota_floor, g.Nhat0, g.ki)


#: (k, ς, r, c, E, ι floor, N̂(0), k_i) per stage, typed from SPEC 5.1 and 5.3.
_PAPER = {"V": (1.0, 1.0, 0.01, 1e-4, 1.0, 0.0, 0.0, 0.0),
          **{s: (2.0, 2.0, 0.01, 1e-4, 1.0, 0.0, 0.0, 0.0) for s in STAGES[1:]}}
_TUNED = {"V": (1.0, 1.0, 0.01, 1e-4, 1.0, 0.0, 0.0, 0.0),
          "h": (0.2, 2.0, 1e-3, 1e-4, 1.0, 0.0, 0.0, 0.0),
          "gamma": (5.0, 2.0, 0.01, 1e-4, 1.0, 0.0, 0.0, 0.0),
          "theta": (2.0, 2.0, 0.01, 1e-4, 1.0, 0.0, 0.0, 0.0),
          "Q": (15.0, 2.0, 0.01, 1e-4, 0.01, 0.0, 0.0, 0.0)}
_FLOOR = {s: (v[:5] + (0.1,) + v[6:] if s in ("h", "gamma", "theta") else v)
          for s, v in _TUNED.items()}


@pytest.mark.parametrize("name, stages, form, ff", [
    ("paper", _PAPER, "paper", False), ("tuned", _TUNED, "rate", True),
    ("tuned_floor", _FLOOR, "rate", True)])
def test_published_presets_unchanged(name, stages, form, ff):
    d = PRESETS[name]
    for s in STAGES:
        assert _stage_fields(d.stage(s)) == stages[s], (name, s)
    assert (d.altitude_form, d.feedforward, d.iota_law, d.iota_num, d.iota_offset,
            d.feedforward_schedule) == (form, ff, "decaying", 1.0, 0.1, "initial")
    for design in (d, catc(d)):   # no new term is active in them or their CATC
        C = resolve_controller(design)
        assert C.ki == (0.0,) * 5 and C.ff_scheduled == 0.0
        assert C.Phi_coef == C.delta_e_coef == C.alpha_coef == (0.0,) * 5


def test_new_options_default_to_the_published_law():
    g = StageGains(k=1.0)
    assert g.ki == 0.0
    d = ControllerParams(V=g, h=g, gamma=g, theta=g, Q=g)
    assert d.feedforward_schedule == "initial"


@pytest.mark.parametrize("field, value", [("ki", -1.0), ("ki", math.nan), ("ki", "1")])
def test_invalid_ki(field, value):
    with pytest.raises(ValueError, match=field):
        StageGains(k=1.0, **{field: value})


@pytest.mark.parametrize("changes, match", [
    ({"feedforward_schedule": "bogus"}, "feedforward_schedule"),
    ({"schedule_span": (500.0,)}, "schedule_span"),
    ({"schedule_span": (500.0, -1.0)}, "schedule_span")])
def test_invalid_schedule_options(changes, match):
    with pytest.raises(ValueError, match=match):
        PRESETS["tuned"].replace(**changes)


# ----------------------------------------------------------- the preset itself

def test_robust_is_tuned_floor_plus_documented_changes():
    R, F = PRESETS["robust"], PRESETS["tuned_floor"]
    changed = {"V": dict(k=1.5, ki=15.0), "h": dict(k=0.5, ki=0.2),
               "gamma": dict(k=15.0, ki=10.0), "theta": dict(k=3.0),
               "Q": dict(k=25.0, iota_floor=0.1)}
    for s in STAGES:
        assert R.stage(s) == dataclasses.replace(F.stage(s), **changed[s]), s
    assert dataclasses.replace(R, **{s: F.stage(s) for s in STAGES}, name="tuned_floor") == F
    assert get_preset("robust", "catc") == catc(R)


def test_robust_linear_part_stable_with_margins():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert local_stability("robust").stable
        for tau in (0.0, 0.03):
            st = integral_stability("robust", servo_tau=tau)
            assert st.stable
            # the integral states are part of this linearisation
            assert {"I_V", "I_h", "I_gamma"} <= set(st.system.state_labels)
            slow = st.eigenvalues[np.argmax(st.eigenvalues.real)]
            assert -0.5 < slow.real < -0.2   # the h/I_h pair, ≈ −0.31 ± 0.34j
            for loop, least in (("delta_e", 0.9), ("Phi", 0.6), ("h", 0.6)):
                assert loop_margins("robust", loop, servo_tau=tau).disk_margin > least


def _nominal(case, design=None, **kw):
    r = run(Scenario(case=case, controller="aatc", design=design or PRESETS["robust"], **kw))
    assert r.ok, r.message
    return r, compute_metrics(r)


@pytest.mark.parametrize("case", CASES)
def test_nominal_targets(case):
    r, m = _nominal(case)
    assert abs(r["e_V"][-1]) <= 1e-5           # ft/s
    assert abs(r["e_h"][-1]) <= 1e-4           # ft
    assert m["e_h"]["max_abs_after"] <= 0.5    # ft, after 20 s
    assert m["e_V"]["max_abs_after"] <= 0.02   # ft/s, after 20 s
    assert not m["chattering"]["detected"], m["chattering"]["reason"]
    for sig in m["bursts"]["signals"].values():
        assert sig["totals"]["jumps"] == 0


def test_nominal_targets_do_not_depend_on_the_solver_tolerance():
    a, _ = _nominal("hysteresis")
    b, _ = _nominal("hysteresis", solver=FINE)
    for name in ("e_V", "e_h"):
        assert b[name][-1] == pytest.approx(a[name][-1], rel=1e-3)


@pytest.mark.parametrize("case", CASES)
def test_climb_then_hold_1000s(case):
    """Burst-free to 1000 s, |e_V|, |e_h| not growing over the last 400 s (measured at
    rtol 1e-10: at 1e-8 the hold-phase errors are the integrator's noise), and the
    solver does not crawl: right-hand-side calls per simulated second at most twice
    the 200 s climb's."""
    r200, _ = _nominal(case)
    r, m = _nominal(case, t_final=1000.0)
    assert not m["chattering"]["detected"], m["chattering"]["reason"]
    rate = r.solver_stats["rhs_evaluations"] / 1000.0
    assert rate <= 2.0 * r200.solver_stats["rhs_evaluations"] / 200.0
    f, mf = _nominal(case, t_final=1000.0, solver=FINE)
    assert not mf["chattering"]["detected"]
    t = f.t
    early, late = (t >= 600) & (t <= 800), (t >= 800) & (t <= 1000)
    for name, floor in (("e_V", 1e-7), ("e_h", 1e-6)):
        a, b = np.max(np.abs(f[name][early])), np.max(np.abs(f[name][late]))
        assert b <= 2.0 * a or max(a, b) <= floor, (name, a, b)


def test_catc_of_robust_runs():
    r, m = _nominal("hysteresis", design=catc(PRESETS["robust"]))
    assert np.all(np.isfinite(r["e_V"])) and not m["chattering"]["detected"]


@pytest.mark.slow
def test_small_dispersed_campaign_meets_the_campaign_targets(tmp_path):
    """L = 10 %, design model nominal, hysteresis, 20 samples: at least 19 with
    |e_V(200)| ≤ 1e-4 ft/s, |e_h(200)| ≤ 1e-3 ft and no bursts; p95 of max |e_h|
    after 20 s ≤ 2 ft (the issue's ≥ 95 % on n ≥ 200 is measured by
    analysis/robust_preset.py)."""
    from hfvctl.studies.campaign import CampaignSpec, read_rows, run_campaign

    spec = CampaignSpec(n=20, seed=1, controllers=("aatc",), preset="robust",
                        dispersion="10%")
    run_campaign(spec, tmp_path / "c", workers=1)
    rows = read_rows(tmp_path / "c" / "runs.csv")
    good = [r for r in rows if r["status"] == "ok" and abs(r["e_V_final"]) <= 1e-4
            and abs(r["e_h_final"]) <= 1e-3 and not r["chattering"]]
    assert len(good) >= 19
    mh = [r["max_abs_e_h_after_20s"] for r in rows if r["status"] == "ok"]
    assert np.percentile(mh, 95) <= 2.0


@pytest.mark.parametrize("row, meets", [
    # runs.csv rows are strings, store rows numbers and bools: the same verdicts
    ({"status": "ok", "e_V_final": "-9.9e-5", "e_h_final": "1e-3", "chattering": "False"}, True),
    ({"status": "ok", "e_V_final": -9.9e-5, "e_h_final": 1e-3, "chattering": False}, True),
    ({"status": "ok", "e_V_final": 1.01e-4, "e_h_final": 0.0, "chattering": False}, False),
    ({"status": "ok", "e_V_final": 0.0, "e_h_final": "-1.0143e-3", "chattering": 0}, False),
    ({"status": "ok", "e_V_final": 0.0, "e_h_final": 0.0, "chattering": "True"}, False),
    ({"status": "ok", "e_V_final": 0.0, "e_h_final": 0.0, "chattering": 1}, False),
    ({"status": "ok", "e_V_final": None, "e_h_final": 0.0, "chattering": False}, False),
    ({"status": "ok", "e_V_final": "", "e_h_final": "nan", "chattering": False}, False),
    ({"status": "diverged", "e_V_final": 0.0, "e_h_final": 0.0, "chattering": False}, False),
])
def test_the_campaign_targets_are_one_verdict_on_csv_and_store_rows(row, meets):
    """``robust``'s campaign targets (SPEC: |e_V(200)| ≤ 1e-4 ft/s, |e_h(200)| ≤ 1e-3 ft,
    finished, no chattering), the one function the acceptance, the design search and the
    seed replication count with; a missing value is a miss, the bounds are inclusive."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
    try:
        import robust_preset as rp
    finally:
        sys.path.pop(0)
    assert rp.meets_campaign_targets(row) is meets
