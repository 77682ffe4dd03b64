"""The default engine against LSODA at a 100x tighter tolerance (issues 8 and 14, agreement).

The reference is a different integrator (LSODA, scipy's ODEPACK, on the same traced
right-hand side called from Python) at rtol 1e-10. 1e-3 relative on the SPEC 7
figures is the acceptance: far above what rtol 1e-8 leaves on e_V(200 s) (SPEC 5.3
measured 1.6e-4 between integrators at the smallest figure), far below any
difference between controllers or cases (factors of 20-300). The ``robust``
preset's errors (e_V(200) ≈ 9e-6 ft/s) sit near the solver's noise, so they get
absolute bounds: 1e-6 ft/s and 1e-5 ft, a tenth of the preset's own targets.
"""

import pytest

from hfvctl.sim.metrics import max_abs_after
from hfvctl.sim.scenarios import SolverSettings
from hfvctl.studies.comparison import comparison_scenarios, run_many

REFERENCE = SolverSettings("LSODA", rtol=1e-10)


def _figures(r):
    assert r.ok, r.message
    return {"e_V(200)": r["e_V"][-1], "e_h(200)": r["e_h"][-1],
            "max|e_h| after 20 s": max_abs_after(r.t, r["e_h"], 20.0)}


def _worst(a, b):
    return max(abs(a[k] - b[k]) / abs(b[k]) for k in a)


def _six(solver, preset="tuned"):
    return [_figures(r) for r in run_many(comparison_scenarios(solver=solver, preset=preset),
                                          jobs=2)]


@pytest.mark.slow
def test_the_default_engine_agrees_with_lsoda_at_a_tighter_tolerance():
    labels = [s.label() for s in comparison_scenarios()]
    reference = _six(REFERENCE)
    default = _six(SolverSettings())                    # CVODE-Adams on the compiled loop
    bdf = _six(SolverSettings("CVODE-BDF"))
    for k, label in enumerate(labels):
        assert _worst(default[k], reference[k]) <= 1e-3, (label, default[k], reference[k])
        assert _worst(bdf[k], reference[k]) <= 1e-3, (label, bdf[k], reference[k])


@pytest.mark.slow
def test_the_robust_preset_s_small_errors_agree_in_absolute_terms():
    reference = _six(REFERENCE, "robust")
    default = _six(SolverSettings(), "robust")
    for ref, got in zip(reference, default):
        assert abs(got["e_V(200)"]) < 2e-5                # the preset's regime (README)
        assert abs(got["e_V(200)"] - ref["e_V(200)"]) <= 1e-6
        assert abs(got["e_h(200)"] - ref["e_h(200)"]) <= 1e-5
