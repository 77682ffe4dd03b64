"""Worst-case search (issue 16): variates → samples, reproducibility (serial = pool, resume
after SIGKILL with no committed evaluation run again), the worst sample rerun alone, bad
input. Short horizons: the search's logic does not depend on the horizon."""

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from clirun import CLI as _CLI
from clirun import run_cli

from hfvctl.studies.dispersions import sample_generator, spec_at_level
from hfvctl.studies.worstcase import SearchSpec, search

# 2 s runs; the nominal model ends at e_h = -0.44 ft, so this bound fails there already
_SMALL = dict(requirements=("abs(e_h_final) <= 0.05",), budget=10, screening=4, t_final=2.0,
              preset="robust", dispersion="20%", seed=3)


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def test_sample_at_the_drawn_variates_is_the_drawn_sample():
    spec = spec_at_level(0.2)
    for i in range(5):
        rng = sample_generator(11, i)
        z = [d.draw(rng) for d in spec.dispersions]   # the draws, by hand
        for case in ("ideal", "deadzone", "hysteresis"):
            assert spec.sample_at(z, actuator_case=case) == \
                spec.sample(sample_generator(11, i), actuator_case=case)


def test_sample_at_maps_the_box_ends_to_the_field_bounds():
    spec = spec_at_level(0.2)
    for k, d in enumerate(spec.dispersions):
        if d.field == "beta" or "." in d.field:
            continue
        for zk in d.support():
            z = np.zeros(len(spec.dispersions))
            z[k] = zk
            nominal = getattr(spec.sample_at(np.zeros_like(z)).params, d.field)
            value = getattr(spec.sample_at(z).params, d.field)
            assert value == pytest.approx(d.apply(nominal, zk), rel=1e-15)
            assert min(d.bounds(nominal)) - 1e-12 <= value <= max(d.bounds(nominal)) + 1e-12
    with pytest.raises(ValueError, match="outside their support"):
        spec.sample_at(np.full(len(spec.dispersions), 1.5))
    with pytest.raises(ValueError, match="variates"):
        spec.sample_at([0.0, 0.0])


def test_the_search_space_leaves_out_fields_that_do_not_act():
    hyst = SearchSpec(requirements=("envelope",), dispersion="20%", case="hysteresis")
    dz = SearchSpec(requirements=("envelope",), dispersion="20%", case="deadzone")
    assert not any(f.endswith((".u_a", ".u_b", ".k_r", ".k_l")) for f in hyst.active_fields())
    assert not any(f.endswith((".a", ".b", ".c", ".omega")) for f in dz.active_fields())
    assert "Phi.k_l" not in dz.active_fields()   # nominal 0, relative spread: stays 0
    assert "c_e" in hyst.active_fields() and "c_e" in dz.active_fields()


def test_serial_and_two_workers_give_the_same_evaluations(tmp_path):
    spec = SearchSpec(**_SMALL)
    a = search(spec, tmp_path / "a", workers=1)
    b = search(spec, tmp_path / "b", workers=2)
    assert _strip(a.rows) == _strip(b.rows)
    assert len(a.rows) == spec.budget and a.ran == spec.budget
    assert [r["phase"] for r in a.rows][:4] == ["nominal", "screening", "screening",
                                                 "screening"]
    assert {r["phase"] for r in a.rows[4:]} == {"cma"}
    # the objective is the smallest robustness, recomputed from the stored metric
    for r in a.rows:
        expected = (0.05 - abs(r["e_h_final"])) / 0.05 if r["status"] == "ok" else \
            r["envelope_margin"]
        assert r["rho"] == pytest.approx(expected, rel=1e-12)


def test_a_rerun_replays_the_store_and_leaves_numpy_alone(tmp_path):
    spec = SearchSpec(**_SMALL)
    first = search(spec, tmp_path / "s")
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    again = search(spec, tmp_path / "s")
    assert again.ran == 0 and _strip(again.rows) == _strip(first.rows)
    assert np.array_equal(np.random.get_state()[1], before)  # pycma's draws are its own
    other = SearchSpec(**{**_SMALL, "seed": 4})
    with pytest.raises(ValueError, match="different worstcase study"):
        search(other, tmp_path / "s")


def test_seeds_differ_and_a_larger_budget_extends_the_same_sequence(tmp_path):
    a = search(SearchSpec(**_SMALL), tmp_path / "a")
    b = search(SearchSpec(**{**_SMALL, "seed": 4}), tmp_path / "b")
    assert a.rows[0]["rho"] == b.rows[0]["rho"]        # both start at the nominal model
    assert [r["z.c_e"] for r in a.rows[1:]] != [r["z.c_e"] for r in b.rows[1:]]
    # budget 14: the same screening and the same first CMA-ES generation, continued
    longer = search(SearchSpec(**{**_SMALL, "budget": 14}), tmp_path / "c")
    assert _strip(longer.rows[:10]) == _strip(a.rows)


def test_stop_on_violation_ends_after_the_batch_that_found_one(tmp_path):
    spec = SearchSpec(**{**_SMALL, "budget": 30, "requirements": ("abs(e_h_final) <= 1e-6",),
                         "stop_on_violation": True})
    res = search(spec, tmp_path / "v")
    assert res.violated and res.first_violation() == 1   # the nominal run already fails
    assert len(res.rows) == spec.screening               # the screening batch, no more


@pytest.mark.slow
def test_sigkill_then_rerun_runs_no_committed_evaluation_again(tmp_path):
    args = ["worstcase", "--require", "abs(e_h_final) <= 0.05", "--budget", "40",
            "--screening", "8", "--t-final", "4", "--preset", "robust", "--dispersion", "20%",
            "--seed", "3", "--workers", "1", "--no-monte-carlo", "--no-figures"]
    ref = run_cli(args + ["--out", str(tmp_path / "ref")])
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "k"
    proc = subprocess.Popen(_CLI + args + ["--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    from hfvctl.studies.store import Store

    deadline = time.monotonic() + 600
    committed = 0
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "store.sqlite").exists():
            with Store(out / "store.sqlite") as st:
                if st.study_spec("worstcase") is not None:
                    committed = st.count("worstcase")
            if committed >= 15:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the search finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with Store(out / "store.sqlite") as st:
        committed = st.count("worstcase")
    assert 15 <= committed < 40
    again = run_cli(args + ["--out", str(out)])
    assert again.returncode == 0, again.stderr
    summary = json.loads((out / "worstcase.json").read_text())
    assert summary["ran_now"] == 40 - committed        # nothing committed ran again
    with Store(out / "store.sqlite") as st, Store(tmp_path / "ref" / "store.sqlite") as sr:
        assert _strip(st.rows("worstcase")) == _strip(sr.rows("worstcase"))


def test_the_worst_sample_reruns_alone_to_the_same_objective(tmp_path):
    out = tmp_path / "w"
    reqs = ["--require", "abs(e_h_final) <= 0.05", "--require", "envelope"]
    wc = run_cli(["worstcase", *reqs, "--budget", "8", "--screening", "4",
                                "--t-final", "2", "--preset", "robust", "--dispersion", "20%",
                                "--seed", "3", "--workers", "1", "--out", str(out)])
    assert wc.returncode == 0, wc.stderr
    summary = json.loads((out / "worstcase.json").read_text())
    for p in ("worst_param.toml", "worst_act.toml", "convergence.png", "evaluations.csv"):
        assert (out / p).exists(), p
    # the parameter and actuator files with the flags the issue names
    sim = run_cli(["simulate", "--case", "hysteresis", "--preset", "robust",
                                 "--t-final", "2", "--params", str(out / "worst_param.toml"),
                                 "--design-params", "nominal", "--actuator-params",
                                 str(out / "worst_act.toml"), "--seed",
                                 str(summary["noise_seed"]), *reqs, "--no-figures",
                                 "--out", str(tmp_path / "sim")])
    assert sim.returncode in (0, 3), sim.stderr
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert m["robustness"] == pytest.approx(summary["robustness"], rel=1e-9)
    for got, want in zip(m["requirements"], summary["requirements"]):
        assert got["requirement"] == want["requirement"]
        assert got["robustness"] == pytest.approx(want["robustness"], rel=1e-9)
    assert "envelope_margin" in m


@pytest.mark.parametrize("flags, words", [
    (["--require", "max_abs_e_q_after_20s <= 1"], "unknown metric"),
    (["--require", "abs(e_V_final) =< 1"], "expected"),
    (["--require", "abs(e_V_final) <= nan"], "positive finite"),
    (["--require", "envelope", "--budget", "0"], "--budget"),
    (["--require", "envelope", "--margin", "5,x"], "--margin"),
    (["--require", "envelope", "--screening", "500"], "screening"),
])
def test_bad_search_input_exits_2_with_one_line_and_writes_nothing(tmp_path, flags, words):
    out = tmp_path / "o"
    proc = run_cli(["worstcase", *flags, "--t-final", "2", "--out", str(out)])
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not out.exists()


def test_margin_stops_at_the_first_level_with_a_violation(tmp_path):
    from hfvctl.studies.worstcase import margin

    # |e_h(2 s)| <= 1 ft: the nominal model meets it (0.44 ft), a 20 % box has samples that do not
    spec = SearchSpec(**{**_SMALL, "requirements": ("abs(e_h_final) <= 1",)})
    res = margin(spec, [0.0, 0.2, 0.3], tmp_path / "m")
    assert res["first_violated_level"] == 0.2 and res["margin"] == 0.0
    assert list(res["levels"]) == ["0%", "20%"]                 # 30 % is not searched
    assert res["levels"]["0%"]["evaluations"] == 1             # a zero-width box: one run
    assert res["levels"]["0%"]["robustness"] > 0
    l20 = res["levels"]["20%"]
    assert l20["violated"] and l20["violated_requirements"] == ["abs(e_h_final) <= 1"]
    assert l20["evaluations"] < spec.budget or l20["first_violation_after"] == spec.budget


@pytest.mark.slow
def test_a_search_on_a_dask_local_cluster_gives_the_serial_rows(tmp_path):
    spec = SearchSpec(**{**_SMALL, "budget": 8})
    serial = search(spec, tmp_path / "s", workers=1)
    dask = search(spec, tmp_path / "d", workers=2, scheduler="local")
    assert _strip(dask.rows) == _strip(serial.rows) and dask.ran == spec.budget
