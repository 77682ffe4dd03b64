"""The controller as C (issue 27, items 1–3 (a), (b) and 6): hfvctl.export.

References, none of them the code generator's own:

* (a) the C step, compiled by the system compiler with warnings as errors, against the
  same discrete step evaluated by CasADi, on vectors recorded from closed-loop runs of
  every actuator case and on random vectors over the envelope:
  |c − p| ≤ 1e-12·max(|p|, that output's range over the vectors);
* (b) the C outputs against python-control's own evaluation of the blocks (their
  ``output`` functions, not the trace) to the same bound, and the C state update
  against an accurate integration (scipy DOP853, rtol 1e-12) of the blocks' own
  ``dynamics`` over one sample with the inputs held: RK4's error, of order h⁴ (a halved
  substep divides it by 16, within the test's ±50 %);
* ``nm`` on the object file: no writable data (``D``/``B``) and no heap allocation.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from clirun import run_cli

from hfvctl.export.ccode import CFLAGS, CLaw, compile_harness, compile_shared, write_c
from hfvctl.export.discrete import discretise, flight_software, onboard_initial_state, step_error
from hfvctl.loop.closedloop import ClosedLoopSpec
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.sim.tracing import _own_evaluation

RATE = 100.0
CASES = ("ideal", "deadzone", "hysteresis")


def _nb05_factory():
    """Notebook 05's controller block, defined by the notebook's own cell."""
    from pathlib import Path

    import nbformat

    nb = nbformat.read(Path(__file__).resolve().parents[1] / "notebooks" /
                       "05_your_own_controller.ipynb", as_version=4)
    source = next(c.source for c in nb.cells if c.cell_type == "code"
                  and "def pi_backstepping" in c.source)
    import control as ct

    from hfvctl.blocks.controllers import gain_signs

    ns = {"np": np, "ct": ct, "gain_signs": gain_signs}
    exec(compile(source, "notebook 05", "exec"), ns)
    return ns["pi_backstepping"]


LAWS = {"robust AATC": dict(controller="aatc", preset="robust"),
        "CATC of robust": dict(controller="catc", preset="robust"),
        "LQR": dict(controller="lqr"),
        "notebook 05": dict(controller=None)}


def _spec(which: str, case: str = "hysteresis") -> ClosedLoopSpec:
    kw = dict(LAWS[which])
    if kw["controller"] is None:
        kw["controller"] = _nb05_factory()
    return ClosedLoopSpec(actuators=case, **kw)


@pytest.fixture(scope="module", params=list(LAWS))
def exported(request, tmp_path_factory):
    spec = _spec(request.param)
    sw = flight_software(spec)
    law = discretise(sw, RATE, initial_state=onboard_initial_state(spec, sw))
    d = tmp_path_factory.mktemp("c")
    write_c(law, d)
    lib = compile_shared(d)        # raises on any warning (-Werror)
    return request.param, spec, law, d, CLaw(lib, law)


_RECORDED: dict = {}


def _recorded(which: str, law, every: int = 7):
    """(x, u) at samples of continuous closed-loop runs of every case: the flight
    software's states and inputs, by label, from the closed loop's own histories (the
    runs made once per law and module)."""
    key = (which, every)
    if key not in _RECORDED:
        _RECORDED[key] = _record(which, law, every)
    return _RECORDED[key]


def _record(which: str, law, every: int):
    out = []
    for case in CASES:
        spec = _spec(which, case)
        kw = dict(LAWS[which])
        res = run(Scenario(case=case, controller=spec.controller if kw["controller"] is None
                           else kw["controller"], preset=kw.get("preset", "tuned"),
                           t_final=30.0, sample_rate=20.0)) if kw["controller"] \
            else _run_own(spec)
        assert res.ok, res.message
        for k in range(0, res.t.size, every):
            x = [res[s][k] for s in law.state_labels[:-1]] + [res.t[k]]
            u = [res[s][k] if s not in ("V_c", "h_c") else (8000.0 if s == "V_c" else 86000.0)
                 for s in law.input_labels]
            out.append((np.array(x), np.array(u)))
    return out


def _run_own(spec):
    import hfvctl

    sys = spec.build()
    T = np.linspace(0.0, 30.0, 601)
    x0 = spec.initial_state(sys)
    resp = hfvctl.input_output_response(sys, T, [8000.0, 86000.0, 0.0, 0.0, 0.0], x0)

    class R:  # the closed-loop histories by label, as SimulationResult gives them
        ok, message, t = True, "", T

        def __getitem__(self, name):
            labels = list(sys.output_labels)
            if name in labels:
                return resp.outputs[labels.index(name)]
            return resp.states[list(sys.state_labels).index(name)]

    return R()


def _random(law, recorded, n=200, seed=1):
    rng = np.random.default_rng(seed)
    xs = np.array([x for x, _ in recorded])
    lo, hi = xs.min(axis=0), xs.max(axis=0)
    box = {"V_c": (7000, 8500), "h_c": (80000, 90000), "V": (7000, 8500), "h": (80000, 90000),
           "gamma": (-0.05, 0.05), "theta": (-0.05, 0.1), "Q": (-0.05, 0.05),
           "alpha": (-0.05, 0.1)}
    out = []
    for _ in range(n):
        x = lo + (hi - lo) * rng.random(lo.size)
        x = x + 0.1 * (hi - lo + 1e-3) * rng.standard_normal(lo.size)
        x[-1] = abs(x[-1])
        u = np.array([rng.uniform(*box.get(s, (-1, 1))) for s in law.input_labels])
        out.append((x, u))
    return out


def _within(got, ref, ranges):
    scale = np.maximum(np.abs(ref), ranges)
    return np.abs(got - ref) <= 1e-12 * np.maximum(scale, 1e-300)


def test_back_to_back_c_against_the_casadi_step(exported):
    which, _, law, _, c = exported
    recorded = _recorded(which, law)
    vectors = recorded + _random(law, recorded)
    P = [law(x, u) for x, u in vectors]
    C = [c.step_at(x, u) for x, u in vectors]
    for part in (0, 1):   # the state update, then the outputs
        p = np.array([v[part] for v in P])
        got = np.array([v[part] for v in C])
        ranges = np.ptp(p, axis=0)
        ok = _within(got, p, ranges)
        assert ok.all(), (which, part, np.argwhere(~ok)[:5])


def test_the_c_outputs_are_the_blocks_own_outputs(exported):
    which, _, law, _, c = exported
    recorded = _recorded(which, law)
    vectors = recorded + _random(law, recorded)
    ref = np.array([_own_evaluation(law.system, x[-1], x[:-1], u, None)[1]
                    for x, u in vectors])
    got = np.array([c.step_at(x, u)[1] for x, u in vectors])
    ok = _within(got, ref, np.ptp(ref, axis=0))
    assert ok.all(), (which, np.argwhere(~ok)[:5], got[~ok.all(axis=1)][:2],
                      ref[~ok.all(axis=1)][:2])


def test_the_state_update_is_rk4_of_the_blocks_own_dynamics():
    # the LQR's law is smooth: RK4's h⁴ shows cleanly (the adaptive laws' relays do not)
    spec = _spec("LQR")
    sw = flight_software(spec)
    x0 = onboard_initial_state(spec, sw)
    law = discretise(sw, RATE, initial_state=x0)
    x, u = _recorded("LQR", law)[3]      # t = 1.05 s, the climb's transient
    # a 1 s sample in 2, 4, 8 substeps: errors (1e-6 … 1e-9) far above DOP853's 1e-12, so
    # the ratios are RK4's own
    errs = [step_error(discretise(sw, 1.0, substeps=n, initial_state=x0), x, u)
            for n in (2, 4, 8)]
    assert errs[2] > 1e-10
    for coarse, fine in zip(errs, errs[1:]):
        assert 16 * 0.5 <= coarse / fine <= 16 * 1.5, errs
    assert step_error(law, x, u) < 1e-10   # the default (1 ms substeps) at 100 Hz


def test_no_heap_and_no_writable_global_state(exported, tmp_path):
    _, _, _, d, _ = exported
    obj = tmp_path / "law.o"
    subprocess.run(["gcc", *CFLAGS, "-c", str(d / "hfv_law.c"), "-o", str(obj)], check=True,
                   capture_output=True)
    symbols = subprocess.run(["nm", str(obj)], capture_output=True, text=True,
                             check=True).stdout.splitlines()
    kinds = {line.split()[-2] for line in symbols if len(line.split()) >= 2}
    assert not kinds & set("DdBbCG"), [s for s in symbols if s.split()[-2] in "DdBbCG"]
    undefined = {line.split()[-1] for line in symbols if line.split()[-2] == "U"}
    assert not undefined & {"malloc", "calloc", "realloc", "free"}, undefined


def test_two_states_are_independent_reentrant_instances(exported):
    _, spec, law, _, c = exported
    alone = CLaw(c._lib._name, law)
    ref = [alone.step([8000.0, 86000.0, *spec.trim.states[:5]]) for _ in range(5)]
    first, second = CLaw(c._lib._name, law), CLaw(c._lib._name, law)
    got = []
    for _ in range(5):   # interleaved, the second on other inputs
        got.append(first.step([8000.0, 86000.0, *spec.trim.states[:5]]))
        second.step([7600.0, 84000.0, *spec.trim.states[:5]])
    assert np.array_equal(np.array(got), np.array(ref))


def test_the_harness_round_trips_the_steps_of_the_library(exported):
    which, spec, law, d, c = exported
    exe = compile_harness(d)
    inputs = [u for _, u in _recorded(which, law)][::3][:40]
    text = "\n".join(",".join(f"{v:.17g}" for v in u) for u in inputs) + "\n"
    res = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    rows = [np.array([float(v) for v in line.split(",")]) for line in res.stdout.splitlines()]
    c.init()
    for u, row in zip(inputs, rows, strict=True):
        y = c.step(u)
        assert np.array_equal(row[:y.size], y) and np.array_equal(row[y.size:], c.x)


# ----------------------------------------------------------------- the command line

def test_export_writes_the_files_and_they_compile(tmp_path):
    out = tmp_path / "law"
    res = run_cli(["export", "--preset", "robust", "--rate", "50", "--out", out])
    assert res.returncode == 0, res.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["hfv_law.c", "hfv_law.h", "hfv_law_casadi.c", "hfv_law_casadi.h",
                     "hfv_law_harness.c"]
    header = (out / "hfv_law.h").read_text()
    assert "#define HFV_LAW_RATE_HZ 50.0" in header and "(RK4) in 20 substeps" in header
    assert "No heap allocation and no writable global state" in header
    compile_shared(out)


@pytest.mark.parametrize("rate", ["0", "-5", "nan", "inf"])
def test_a_rate_that_is_not_positive_and_finite_is_one_line(tmp_path, rate):
    res = run_cli(["export", "--rate", rate, "--out", tmp_path / "x"])
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "rate" in res.stderr and not (tmp_path / "x").exists()


def test_a_block_that_does_not_trace_is_refused_and_nothing_is_written(tmp_path, monkeypatch):
    mod = tmp_path / "mathlaw.py"
    mod.write_text(
        "import math\nimport control as ct\n\n"
        "def f(design_params, trim):\n"
        "    return ct.nlsys(None, lambda t, x, u, p: [math.tanh(u[0] - u[5]), 0.2],\n"
        "                    inputs=['V', 'h', 'gamma', 'theta', 'Q', 'V_ref', 'h_ref',\n"
        "                            'h_ref_dot'], outputs=['Phi_cmd', 'delta_e_cmd'],\n"
        "                    name='mathlaw')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "out"
    res = run_cli(["export", "--controller", "mathlaw:f", "--rate", "100", "--out", out])
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "math.tanh" in res.stderr and "np.tanh" in res.stderr
    assert not out.exists() or not any(out.iterdir())


def test_a_missing_c_compiler_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    res = run_cli(["export", "--rate", "100", "--out", tmp_path / "x"])
    assert res.returncode == 2 and "no C compiler" in res.stderr
    assert not (tmp_path / "x").exists()


def test_the_exported_parameters_are_the_designs(exported):
    import re

    which, _, law, d, c = exported
    header = (d / "hfv_law.h").read_text()
    body = header.split("typedef struct {", 1)[1].split("} hfv_law_params;", 1)[0]
    fields = re.findall(r"^    double (\w+); /\* (.*) \[(.*)\]: (\S+) \*/$", body, re.M)
    assert len(fields) == c.q == law.parameters.size + law.state_labels.__len__() - 1
    # the law's parameters, by the names tracing gives them, then the initial state
    assert [f[1] for f in fields[:law.parameters.size]] == list(law.parameter_names)
    assert [float(f[3]) for f in fields[:law.parameters.size]] == law.parameters.tolist()
    assert [float(f[3]) for f in fields[law.parameters.size:]] == law.initial_state[:-1].tolist()
    # and the library's defaults are those values, bit for bit
    assert np.ctypeslib.as_array(c.params).tolist() == [float(f[3]) for f in fields]


def test_export_with_fmu_writes_an_fmu_fmpy_accepts(tmp_path):
    from fmpy.validation import validate_fmu

    out = tmp_path / "law"
    res = run_cli(["export", "--controller", "lqr", "--rate", "100", "--fmu", "--out", out])
    assert res.returncode == 0, res.stderr
    assert validate_fmu(str(out / "hfv_law.fmu")) == []
