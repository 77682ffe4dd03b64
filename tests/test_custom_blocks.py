"""Blocks of your own through the toolkit (issue 10): custom controllers and actuators in
Scenario/run/compare, the LQR baseline, scenario files, python-control interop, and the CLI's
one-line errors and Ctrl-C."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from clirun import CLI as _CLI
from clirun import run_cli
from userblocks import ENV

from hfvctl.loop.closedloop import ClosedLoopSpec
from hfvctl.sim.scenario_file import load_scenario, save_scenario, scenario_from_toml
from hfvctl.sim.scenarios import Scenario, run

_ENV = ENV  # the CLI subprocesses import userblocks


@pytest.mark.parametrize("backend", ["compiled", "interconnect"])
def test_a_rebuilt_aatc_passed_as_your_own_block_gives_the_same_histories(backend):
    sc = Scenario(case="hysteresis", t_final=30.0)
    builtin = run(sc, backend=backend)
    mine = run(sc.replace(controller="userblocks.blocks:aatc_again"), backend=backend)
    # a block of your own that follows the tracing contract is compiled like the built-ins
    assert mine.backend == builtin.backend == backend and mine.ok and builtin.ok
    for name in ("e_V", "e_h", "delta_e_cmd", "Phi_cmd"):
        span = np.ptp(builtin[name])
        assert span > 0
        # same equations; the loop computes e_V, e_h itself (tracking_errors block)
        assert np.max(np.abs(mine[name] - builtin[name])) <= 1e-9 * span, name
    # the block's own e_V is kept, renamed, and equals the loop's
    np.testing.assert_array_equal(mine["controller_e_V"], mine["e_V"])


@pytest.mark.parametrize("controller", ["userblocks.blocks:aatc_again", "lqr"])
def test_each_external_input_of_a_custom_loop_moves_the_output_it_should(controller):
    spec = ClosedLoopSpec(controller=controller, actuators="ideal")
    sys_ = spec.build()
    x0 = spec.initial_state(sys_, commands=(7700.0, 85000.0))
    out = list(sys_.output_labels)
    base = np.array([7700.0, 85000.0, 0.0, 0.0, 0.0])
    for k, (inp, target) in enumerate((("V_c", "V_ref_dot"), ("h_c", "h_ref_dot"),
                                      ("d_V", None), ("d_gamma", None), ("d_Q", None))):
        u = base.copy()
        u[k] += 1.0
        dx = sys_.dynamics(0.0, x0, u) - sys_.dynamics(0.0, x0, base)
        moved = {sys_.state_labels[i] for i in np.flatnonzero(np.abs(dx) > 0)}
        expect = {"V_c": "V_filter_V_ref_dot", "h_c": "h_filter_h_ref_dot", "d_V": "hfv_V",
                  "d_gamma": "hfv_gamma", "d_Q": "hfv_Q"}[inp]
        assert moved == {expect}, (inp, moved)
        if target:
            assert target in out


def _servo(tau: float):
    """A first-order servo whose rate is an array its function closes over."""
    import control as ct

    rate = np.array([1.0 / tau])
    block = ct.nlsys(lambda t, x, u, p: rate * (u - x), lambda t, x, u, p: x,
                     inputs=["delta_e_cmd"], outputs=["delta_e"], states=["x"], name="servo")
    return block, rate


def test_a_block_changed_in_place_after_a_run_never_stands_in_for_a_new_one():
    # run() reuses the interconnection of an earlier run with the same signal names: it must
    # hold this run's blocks, not the earlier run's (which the user may have changed since)
    first, rate = _servo(0.05)
    before = run(Scenario(t_final=10.0, actuator_blocks={"delta_e": first}))
    rate[0] = 1.0 / 0.5                  # the first block, now ten times slower
    slow = run(Scenario(t_final=10.0, actuator_blocks={"delta_e": first}))
    fresh, _ = _servo(0.05)              # a new block equal to the first as it was
    after = run(Scenario(t_final=10.0, actuator_blocks={"delta_e": fresh}))
    assert before.backend == slow.backend == after.backend == "compiled"
    assert before.ok and slow.ok and after.ok
    moved = np.max(np.abs(slow["delta_e"] - before["delta_e"]))
    assert moved > 1e-4                  # the change in place is seen...
    # ...and the new block runs as itself: the same loop, function and bits as the first run
    np.testing.assert_array_equal(after["delta_e"], before["delta_e"])
    np.testing.assert_array_equal(after["h"], before["h"])


def test_your_own_actuator_block_runs_and_is_used():
    sc = Scenario(t_final=5.0, actuator_blocks={"delta_e": "userblocks.blocks:lagged_actuator"})
    r = run(sc)
    assert r.ok and r.backend == "compiled"   # it follows the tracing contract
    assert "delta_e_actuator_x" in r.state_labels
    # it starts at the first command (trimmed), then lags it
    assert r["delta_e"][0] == r["delta_e_cmd"][0]
    assert np.max(np.abs(r["delta_e"] - r["delta_e_cmd"])) > 0
    # the loop integrates this block: x' = (cmd - x)/0.02 at every sample (by hand)
    spec = sc.closed_loop()
    sys_ = spec.build()
    k = list(sys_.state_labels).index("delta_e_actuator_x")
    u = np.array(sc.inputs)
    for j in (0, r.t.size // 2, r.t.size - 1):
        dx = sys_.dynamics(r.t[j], r.states[:, j], u)
        assert dx[k] == pytest.approx((r["delta_e_cmd"][j] - r["delta_e"][j]) / 0.02,
                                      rel=1e-12, abs=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["ideal", "deadzone", "hysteresis"])
def test_lqr_runs_the_three_cases_without_diverging(case):
    r = run(Scenario(case=case, controller="lqr"))
    assert r.ok, r.message
    # integral action on e_V and e_h: both errors end far below their transient peaks
    for name in ("e_V", "e_h"):
        peak = np.max(np.abs(r[name]))
        assert abs(r[name][-1]) < 0.1 * peak, (case, name)


@pytest.mark.parametrize("target, match", [
    ("nosuchmodule:f", "cannot import 'nosuchmodule'"),
    ("userblocks.blocks:missing", "has no 'missing'"),
    ("userblocks.blocks:raises", "raised RuntimeError: no design for you"),
    ("userblocks.blocks:no_commands", r"lacks output\(s\) \['delta_e_cmd'\]"),
    ("userblocks.blocks:reads_wind", r"unknown input\(s\) \['wind'\]"),
    ("userblocks.blocks:not_a_system", "returned int, not a python-control system"),
    ("userblocks.blocks:takes_no_arguments", "raised TypeError"),
    ("pid", "unknown controller 'pid'"),
])
def test_bad_controller_blocks_are_one_line_exit_2(target, match, tmp_path):
    import re

    proc = run_cli(["simulate", "--controller", target, "--t-final", "2",
                                  "--no-figures", "--out", str(tmp_path / "o")])
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hfvctl: error:"), proc.stderr
    assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / "o").exists()


def test_bad_actuator_block_is_one_line_exit_2(tmp_path):
    proc = run_cli(["simulate", "--actuator-de", "userblocks.blocks:no_commands",
                                  "--t-final", "2", "--no-figures", "--out", str(tmp_path)])
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "delta_e actuator" in lines[0], proc.stderr


def test_scenario_file_reproduces_a_run_bit_for_bit_and_flags_override_it(tmp_path):
    a, b, c = (tmp_path / n for n in "abc")
    first = run_cli(["simulate", "--case", "deadzone", "--t-final", "15",
                                   "--V-c", "7850", "--h0", "85100", "--no-figures",
                                   "--out", str(a)])
    assert first.returncode == 0, first.stderr
    sc = load_scenario(a / "scenario.toml")
    assert (sc.case, sc.V_c, sc.h0, sc.t_final) == ("deadzone", 7850.0, 85100.0, 15.0)
    again = run_cli(["simulate", "--scenario", str(a / "scenario.toml"),
                                   "--no-figures", "--out", str(b)])
    assert again.returncode == 0, again.stderr
    assert (a / "deadzone_aatc.csv").read_bytes() == (b / "deadzone_aatc.csv").read_bytes()
    assert (a / "metrics.json").exists()
    over = run_cli(["simulate", "--scenario", str(a / "scenario.toml"),
                                  "--t-final", "5", "--no-figures", "--out", str(c)])
    assert over.returncode == 0, over.stderr
    sc_c = load_scenario(c / "scenario.toml")
    assert sc_c.t_final == 5.0 and sc_c.V_c == 7850.0 and sc_c.case == "deadzone"


def test_scenario_round_trip_keeps_every_field(tmp_path):
    from hfvctl.blocks.controllers import PRESETS
    from hfvctl.model.envelope import Envelope
    from hfvctl.model.params import HFVParams
    from hfvctl.sim.disturbances import BandLimitedNoise, Disturbances, Step
    from hfvctl.sim.scenarios import SolverSettings

    sc = Scenario(case="hysteresis", controller="userblocks.blocks:aatc_again",
                  preset="tuned_floor", t_final=12.5, V_c=7999.9, h_c=85999.1, V0=7701.0,
                  h0=85001.0, d_V=0.01, solver=SolverSettings("LSODA", rtol=1e-9),
                  sample_rate=40.0, params=HFVParams(m=300.1 + 1e-13),
                  design=PRESETS["tuned"].replace(h__k=0.25), envelope=Envelope(V_min=2500.0),
                  servo_tau=0.05, design_params=HFVParams(),
                  actuator_overrides={"delta_e": {"a": 0.51}},
                  disturbances=Disturbances(d_V=Step(t0=3.0, value=0.2),
                                            d_Q=BandLimitedNoise(rms=1e-3, cutoff=0.5)),
                  seed=9, actuator_blocks={"Phi": "userblocks.blocks:lagged_actuator"})
    back = load_scenario(save_scenario(sc, tmp_path / "s.toml"))
    assert back == sc
    assert back.actuator_overrides == sc.actuator_overrides
    assert back.actuator_blocks == sc.actuator_blocks
    assert back.params.m == sc.params.m      # to the last bit


@pytest.mark.parametrize("text, match", [
    ('case = "ideal"\nwind = 3\n', "unknown scenario key"),
    ('case = "gusty"\n', "'gusty'"),
    ('t_final = -1.0\n', "t_final"),
    ('[solver]\nmethod = "Euler"\n', "'Euler'"),
    ('[solver]\nspeed = 3\n', r"\[solver\]"),
    ('case = \n', "not valid TOML"),
])
def test_bad_scenario_files_are_one_line_exit_2(text, match, tmp_path):
    import re

    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        scenario_from_toml(text, str(path))
    proc = run_cli(["simulate", "--scenario", str(path), "--out",
                                  str(tmp_path / "o")])
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and re.search(match, lines[0]), proc.stderr


def test_missing_scenario_file_is_one_line_exit_2(tmp_path):
    proc = run_cli(["simulate", "--scenario", str(tmp_path / "nope.toml"),
                                  "--out", str(tmp_path / "o")])
    assert proc.returncode == 2 and "nope.toml" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_time_response_data_has_the_named_signals():
    import control as ct

    r = run(Scenario(case="hysteresis", t_final=3.0))
    resp = r.to_timeresponse()
    assert isinstance(resp, ct.TimeResponseData)
    np.testing.assert_array_equal(resp.time, r.t)
    k = resp.output_labels.index("e_V")
    np.testing.assert_array_equal(resp.outputs[k], r["e_V"])
    np.testing.assert_array_equal(resp.states[resp.state_labels.index("hfv_Q")], r["hfv_Q"])
    np.testing.assert_array_equal(resp.inputs[0], np.full(r.t.size, 8000.0))
    df = r.to_pandas()
    assert list(df.columns[:6]) == ["time", "V_c", "h_c", "d_V", "d_gamma", "d_Q"]
    np.testing.assert_array_equal(df["e_h"].to_numpy(), r["e_h"])
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    with warnings.catch_warnings():  # 38 outputs on one page: tight_layout gives up, fine
        warnings.simplefilter("ignore", UserWarning)
        cplt = ct.time_response_plot(resp, plot_inputs=False)
    assert len(cplt.lines) == len(resp.output_labels)


def test_compare_with_lqr_and_your_own_block_writes_histories_and_scenarios(tmp_path):
    proc = run_cli(["compare", "--controllers",
                                  "aatc,lqr,userblocks.blocks:aatc_again", "--t-final", "10",
                                  "--no-figures", "--jobs", "2", "--out", str(tmp_path)])
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m["hysteresis"]) == {"aatc", "lqr", "userblocks.blocks:aatc_again"}
    for case in ("ideal", "deadzone", "hysteresis"):
        a = m[case]["aatc"]["e_V"]["final"]
        mine = m[case]["userblocks.blocks:aatc_again"]["e_V"]["final"]
        assert mine == pytest.approx(a, rel=1e-6), case   # fast vs interconnect backend
        for stem in ("aatc", "lqr", "userblocks.blocks.aatc_again"):
            assert (tmp_path / f"{case}_{stem}.csv").exists()
            assert (tmp_path / f"{case}_{stem}.scenario.toml").exists()


def _children(pid: int) -> set[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return {int(p) for p in path.read_text().split()} if path.exists() else set()


@pytest.mark.parametrize("flags", [["--backend", "interconnect"],
                                   ["--t-final", "4000"],      # compiled, CasADi CVODES
                                   ["--method", "LSODA", "--t-final", "3000"]])
def test_ctrl_c_during_simulate_keeps_the_history_and_exits_130(tmp_path, flags):
    proc = subprocess.Popen(_CLI + ["simulate", *flags, "--case",
                                    "hysteresis", "--no-figures", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # progress lines come about once a second: wait for two, then interrupt
    seen = 0
    deadline = time.monotonic() + 120
    while seen < 2 and time.monotonic() < deadline:
        if "t =" in proc.stdout.readline():
            seen += 1
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted at t = "), err
    t_stop = float(lines[0].split("=")[1].split()[0])
    t_final = float(flags[flags.index("--t-final") + 1]) if "--t-final" in flags else 200.0
    assert 0.0 < t_stop < t_final
    rows = (tmp_path / "hysteresis_aatc.csv").read_text().splitlines()
    assert len(rows) > 2 and math.isclose(float(rows[-1].split(",")[0]), t_stop, abs_tol=0.05)


def test_ctrl_c_during_compare_stops_the_workers(tmp_path):
    proc = subprocess.Popen(_CLI + ["compare", "--backend", "interconnect", "--jobs", "2",
                                    "--no-figures", "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers: set[int] = set()
    deadline = time.monotonic() + 60
    while len(workers) < 2 and time.monotonic() < deadline:
        workers |= {c for c in _children(proc.pid)
                    if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text(errors="ignore")}
        time.sleep(0.2)
    assert len(workers) >= 2, "compare did not start its worker processes"
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "hfvctl: interrupted", err
    time.sleep(0.5)
    alive = {w for w in workers if Path(f"/proc/{w}").exists()
             and "zombie" not in Path(f"/proc/{w}/status").read_text().lower()}
    assert not alive, f"worker processes left behind: {alive}"
