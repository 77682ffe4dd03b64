"""The grid sweep (hfvctl.studies.grid): a new study kind in one module, on the study engine.

References: the grid points by hand (SPEC 9's mass group, nominal·(1 + L/2·z) at
z ∈ {−1, 0, 1}); the centre point against a direct ``hfvctl.sim.scenarios.run`` of the
nominal model; resume, parallel and refusal against the serial sweep itself.
"""

import sqlite3

import pytest

from hfvctl.model.params import HFVParams
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.studies.grid import GridSpec, sweep

SPEC = dict(levels={"m": 3, "Iyy": 3}, dispersion="10%", t_final=3.0, case="ideal",
            controller="aatc", requirements=("envelope",))


def _comparable(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid") / "a"
    rows, ran = sweep(GridSpec(**SPEC), out)
    return out, rows, ran


def test_the_grid_is_the_full_factorial_of_the_levels_by_hand(serial):
    _, rows, ran = serial
    nominal = HFVParams()
    assert ran == 9 and len(rows) == 9
    # m varies slowest, Iyy fastest; SPEC 9 at L = 10 %: mass group ±L/2 relative,
    # nominal·(1 + 0.05·z)
    want = [(nominal.m * (1 + 0.05 * a), nominal.Iyy * (1 + 0.05 * b))
            for a in (-1, 0, 1) for b in (-1, 0, 1)]
    got = [(r["param.m"], r["param.Iyy"]) for r in rows]
    assert got == [pytest.approx(w, rel=1e-12) for w in want]
    for r in rows:  # the fields not swept stay nominal
        assert r["param.CL_a"] == pytest.approx(nominal.CL_a, rel=1e-12)
        assert r["rho_1"] is not None and r["status"] == "ok"


def test_the_centre_point_is_the_nominal_run(serial):
    _, rows, _ = serial
    centre = rows[4]
    assert centre["z.m"] == 0.0 and centre["z.Iyy"] == 0.0
    direct = run(Scenario(case="ideal", controller="aatc", preset="tuned", t_final=3.0,
                          sample_rate=20.0, params=HFVParams(), design_params=HFVParams()))
    # the same compiled loop and inputs: equal to the integrator's own tolerance
    assert centre["e_V_final"] == pytest.approx(float(direct["e_V"][-1]), rel=1e-6, abs=1e-9)
    assert centre["e_h_final"] == pytest.approx(float(direct["e_h"][-1]), rel=1e-6, abs=1e-9)


def test_a_rerun_runs_nothing_and_a_cut_store_resumes_to_the_same_rows(serial, tmp_path):
    out, rows, _ = serial
    again, ran = sweep(GridSpec(**SPEC), out)
    assert ran == 0 and again == rows
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(out, cut)
    with sqlite3.connect(cut / "store.sqlite") as con:  # as if killed after 5 points
        con.execute("DELETE FROM evaluations WHERE study = 'grid' AND key >= 5")
    resumed, ran = sweep(GridSpec(**SPEC), cut)
    assert ran == 4 and _comparable(resumed) == _comparable(rows)


def test_two_workers_give_the_serial_rows(serial, tmp_path):
    _, rows, _ = serial
    parallel, ran = sweep(GridSpec(**SPEC), tmp_path / "b", workers=2)
    assert ran == 9 and _comparable(parallel) == _comparable(rows)


def test_another_grid_in_the_same_directory_is_refused_naming_the_field(serial):
    out, _, _ = serial
    with pytest.raises(ValueError, match=r"different grid study 'grid': levels = "):
        sweep(GridSpec(**{**SPEC, "levels": {"m": 2}}), out)


@pytest.mark.parametrize("levels, match", [({"S": 2}, "is not dispersed"),
                                           ({"m": 0}, "must be an integer >= 1"),
                                           ({}, "at least one")])
def test_bad_levels_are_refused(levels, match):
    with pytest.raises(ValueError, match=match):
        GridSpec(levels=levels)
