"""The compiled engine against python-control itself, on systems nobody here wrote.

The reference is ``control.input_output_response`` (LSODA at rtol 1e-10 /
atol 1e-12) on python-control's own nonlinear examples (``pyctl_corpus``,
written after them) and on small systems built for one construct each. A
system either runs compiled and agrees within 1e-6·max(peak, 1) per output
(both solvers at 1e-10 reach ~1e-8 of each other; 1e-6 leaves room for the
stiff cruise anti-windup, never for a wrong term, which is O(1)), or runs
on python-control with one ``UntraceableWarning`` and returns python-control's
own result exactly.
"""

from __future__ import annotations

import math
import warnings

import control as ct
import numpy as np
import pyctl_corpus as corpus
import pytest

import hfvctl
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.sim.tracing import (
    UntraceableBlock,
    UntraceableWarning,
    _difference,
    check_traceable,
    compare,
    lookup_table,
    nearby_points,
    select,
    structure_key,
    trace,
)

TIGHT = dict(rtol=1e-10, atol=1e-12)


def _reference(sys, T, U=0.0, X0=0.0, params=None, **kw):
    return ct.input_output_response(sys, T, U, X0, params=params, solve_ivp_method="LSODA",
                                    solve_ivp_kwargs=dict(TIGHT), **kw)


def _ours(sys, T, U=0.0, X0=0.0, params=None, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resp = hfvctl.input_output_response(sys, T, U, X0, params=params, **TIGHT, **kw)
    msgs = [str(w.message) for w in caught if issubclass(w.category, UntraceableWarning)]
    return resp, msgs


def _assert_agrees(resp, ref, bound=1e-6):
    y, yr = np.atleast_2d(resp.outputs), np.atleast_2d(ref.outputs)
    assert y.shape == yr.shape
    for a, b in zip(y, yr):
        assert np.max(np.abs(a - b)) <= bound * max(float(np.max(np.abs(b))), 1.0)


@pytest.mark.parametrize("make", corpus.CASES, ids=lambda f: f.__name__)
def test_python_controls_own_examples(make):
    case = make()
    resp, msgs = _ours(case.sys, case.timepts, case.inputs, case.initial_state, case.params)
    if case.expected == "compiled":
        assert msgs == [] and resp.solver_stats["engine"] == "casadi-cvodes"
        _assert_agrees(resp, _reference(case.sys, case.timepts, case.inputs,
                                        case.initial_state, case.params))
        assert resp.output_labels == list(case.sys.output_labels)
    else:  # one warning naming the construct, and python-control's own answer, exactly
        assert len(msgs) == 1 and case.construct in msgs[0], msgs
        ref = ct.input_output_response(case.sys, case.timepts, case.inputs,
                                       case.initial_state, params=case.params,
                                       solve_ivp_kwargs=dict(TIGHT))
        np.testing.assert_array_equal(resp.outputs, ref.outputs)
        np.testing.assert_array_equal(resp.states, ref.states)
        assert resp.solver_stats["engine"] == "python-control"


def test_every_untraceable_block_is_named_in_one_message():
    # cruise control: the vehicle's gear lookup and a controller with math.copysign
    exc = check_traceable(corpus.cruise_case().sys)
    assert exc is not None and "vehicle" in str(exc) and "alpha[int(gear) - 1]" in str(exc)
    bad_ctrl = ct.nlsys(None, lambda t, x, u, p: [math.copysign(1.0, u[0])], inputs=["v"],
                        outputs=["u"], name="sign")
    worse = ct.nlsys(None, lambda t, x, u, p: [u[0] if u[0] > 0 else 0.0], inputs=["u"],
                     outputs=["y"], name="clip")
    both = ct.interconnect([bad_ctrl, worse], inplist=["sign.v"], outlist=["clip.y"],
                           connections=[["clip.u", "sign.u"]], inputs=["v"], outputs=["y"])
    exc = check_traceable(both)
    assert [p.block.rsplit(".", 1)[-1] for p in exc.problems] == ["sign", "clip"]
    assert "math.copysign" in str(exc) and "np.copysign" in str(exc)
    assert "select" in str(exc)


# --------------------------------------------------------------------------- parameters


def _gain_block(name="lag", **params):
    return ct.nlsys(lambda t, x, u, p: -p["gam"] * x + u, None, states=1, inputs="u",
                    outputs="y", name=name, params=params)


def test_an_outer_interconnections_params_override_the_inner_ones():
    """python-control: call over outer over inner over the block (_update_params)."""
    inner = ct.interconnect([_gain_block(gam=1.0)], inplist="lag.u", outlist="lag.y",
                            inputs="u", outputs="y", name="inner", params={"gam": 2.0})
    outer = ct.interconnect([inner], inplist="inner.u", outlist="inner.y", inputs="u",
                            outputs="y", name="outer", params={"gam": 0.2})
    T = np.linspace(0, 5, 51)
    for params in (None, {"gam": 7.0}, {"gam": 0.5}):   # changed between calls too
        resp, msgs = _ours(outer, T, 1.0, 0.0, params)
        assert msgs == []
        _assert_agrees(resp, _reference(outer, T, 1.0, 0.0, params))
    # the answer python-control gives is the outer value's: 1 - exp(-0.2 t) at t = 5
    resp, _ = _ours(outer, T, 1.0, 0.0)
    assert float(resp.outputs[-1]) == pytest.approx((1 - math.exp(-1.0)) / 0.2, rel=1e-8)


def test_sibling_params_merge_as_interconnect_merges_them():
    # two blocks declare 'gam': interconnect's own params hold the second; both see it
    a, b = _gain_block("a", gam=1.0), _gain_block("b", gam=3.0)
    sys = ct.interconnect([a, b], inplist=["a.u", "b.u"], outlist=["a.y", "b.y"])
    T = np.linspace(0, 2, 21)
    resp, msgs = _ours(sys, T, [1.0, 1.0])
    assert msgs == []
    _assert_agrees(resp, _reference(sys, T, [1.0, 1.0]))
    assert resp.outputs[0, -1] == pytest.approx(resp.outputs[1, -1], rel=1e-12)


def test_undeclared_params_reach_the_block():
    blk = ct.nlsys(lambda t, x, u, p: -p.get("kaw", 1.0) * x + u, None, states=1, inputs=1,
                   outputs=1, name="aw")
    T = np.linspace(0, 3, 31)
    for params in (None, {"kaw": 13.0}, {"kaw": 0}):
        resp, msgs = _ours(blk, T, 1.0, 0.0, params)
        assert msgs == []
        _assert_agrees(resp, _reference(blk, T, 1.0, 0.0, params))


def test_arithmetic_parameters_never_retrace_a_condition_makes_its_parameter_structure():
    sys = corpus.cruise_contract_case().sys
    # kp only multiplies: another value is the same compiled function
    assert trace(sys, {"kp": 0.7}) is trace(sys, {"kp": 0.9})
    # ki is read by `if ki != 0`: it alone is structure, its value part of the key
    a, b = trace(sys, {"ki": 0.1}), trace(sys, {"ki": 0.2})
    assert a is not b and structure_key(sys, {"ki": 0.1}) != structure_key(sys, {"ki": 0.2})
    assert {k for (_, k), _ in a.structural} == {"ki"}
    assert "kp" in {k for (_, k), _ in a.layout}
    # and each is right: the anti-windup branch off (ki = 0) and on
    case = corpus.cruise_antiwindup_contract_case()
    for params in ({"kaw": 2.0, "ki": 0.0}, {"kaw": 2.0, "ki": 0.2}, {"kaw": 2.0, "kp": 0.8}):
        resp, msgs = _ours(case.sys, case.timepts, case.inputs, case.initial_state, params)
        assert msgs == []
        _assert_agrees(resp, _reference(case.sys, case.timepts, case.inputs,
                                        case.initial_state, params))


def test_an_integer_used_as_a_size_is_structure_an_integer_in_arithmetic_is_a_parameter():
    def upd(t, x, u, p):
        return np.array([-p["k"] * sum(x[i] for i in range(p["n"])) + u[0], -x[1]])

    sys = ct.nlsys(upd, None, states=2, inputs=1, outputs=2, name="n", params={"n": 2, "k": 1})
    traced = trace(sys)
    assert {k for (_, k), _ in traced.structural} == {"n"}
    assert trace(sys, {"k": 3}) is trace(sys, {"k": 5})
    T = np.linspace(0, 1, 11)
    resp, msgs = _ours(sys, T, 1.0, [1.0, 1.0], {"k": 3})
    assert msgs == []
    _assert_agrees(resp, _reference(sys, T, 1.0, [1.0, 1.0], {"k": 3}))


def test_a_complex_parameter_is_hashed_not_a_reason_to_trace_every_time():
    poles = {"p": complex(-1.0, 2.0)}

    def upd(t, x, u, p):
        return np.array([-2 * p["p"].real * x[0] - abs(p["p"]) ** 2 * x[1] + u[0], x[0]])

    a = ct.nlsys(upd, None, states=2, inputs=1, outputs=2, name="pair", params=poles)
    b = ct.nlsys(upd, None, states=2, inputs=1, outputs=2, name="pair",
                 params={"p": complex(-1.0, 3.0)})
    assert structure_key(a) is not None and structure_key(a) != structure_key(b)
    assert trace(a) is trace(ct.nlsys(upd, None, states=2, inputs=1, outputs=2, name="pair",
                                      params=dict(poles)))


# --------------------------------------------------------------------------- changed between calls
# a first-order lag ẏ = -k y + u stepped from 0: y(5) = (1 - exp(-5 k)) / k by hand, and each
# test changes k in a way the structure key sees or does not see


def _lag(rhs) -> ct.NonlinearIOSystem:
    return ct.nlsys(rhs, lambda t, x, u, p: x, states=1, inputs=1, outputs=1, name="lag")


def _compiled_step(lag):
    """The lag's unit-step response on [0, 5] s, which must run compiled, without a warning."""
    resp, msgs = _ours(lag, np.linspace(0.0, 5.0, 101), 1.0)
    assert not msgs and resp.solver_stats["engine"] == "casadi-cvodes"
    return resp


def _assert_the_lag(resp, k: float) -> None:
    # rtol 1e-10: 1e-8 is far below the 0.3 between k = 2 and k = 5
    assert abs(resp.outputs[-1] - (1.0 - math.exp(-5.0 * k)) / k) < 1e-8


class _Gain:
    """An object of the user's own: the structure key cannot see into it."""

    def __init__(self, k: float):
        self.k = k


def test_an_object_changed_in_place_between_calls_is_traced_again_not_run_as_it_was():
    gain = _Gain(2.0)
    # x0 = 0: the changed term is inactive at the initial state itself
    lag = _lag(lambda t, x, u, p: -gain.k * x + u)
    assert structure_key(lag) is None
    first = _compiled_step(lag)
    gain.k = 5.0
    again = _compiled_step(lag)  # traced anew, not python-control with a warning
    _assert_agrees(again, _reference(lag, np.linspace(0.0, 5.0, 101), 1.0))
    _assert_the_lag(first, 2.0)
    _assert_the_lag(again, 5.0)


def test_a_helper_function_redefined_under_its_name_is_a_new_structure():
    # a notebook's globals: the block calls a module-level helper by name, and the cell that
    # defines the helper is run again with another gain
    cell = "def helper(x):\n    return {k} * x\n"
    ns: dict = {}
    exec(cell.format(k=2.0), ns)
    exec("def rhs(t, x, u, p):\n    return -helper(x) + u\n", ns)
    lag = _lag(ns["rhs"])
    key = structure_key(lag)
    first = _compiled_step(lag)
    exec(cell.format(k=5.0), ns)
    assert structure_key(lag) not in (None, key)
    _assert_the_lag(first, 2.0)
    _assert_the_lag(_compiled_step(lag), 5.0)


def test_a_class_redefined_under_its_name_is_a_new_structure_even_where_the_checks_are_blind():
    # a notebook cell defining a class, run again: the new method adds a term that is zero at
    # every sample the engine checks (t = 0, 0.5, ..., 5), so only the key can tell
    ns: dict = {"np": np, "__name__": "__main__"}  # what a notebook's globals hold
    exec("class Model:\n    def rate(self, t):\n        return 2.0 + 0.0 * t\n", ns)
    exec("def rhs(t, x, u, p):\n    return -Model().rate(t) * x + u\n", ns)
    lag = _lag(ns["rhs"])
    key = structure_key(lag)
    first = _compiled_step(lag)
    exec("class Model:\n    def rate(self, t):\n        return 2.0 + 100.0 * np.maximum("
         "0.0, t - 4.05) * np.maximum(0.0, 4.45 - t)\n", ns)
    assert structure_key(lag) not in (None, key)
    again = _compiled_step(lag)
    ref = _reference(lag, np.linspace(0.0, 5.0, 101), 1.0)
    _assert_agrees(again, ref)
    assert np.max(np.abs(ref.outputs - first.outputs)) > 0.05  # the bump is seen by far


@pytest.mark.parametrize("read", ["attribute", "getattr"])
def test_a_module_reloaded_with_another_function_is_traced_again(read, tmp_path, monkeypatch):
    # mod.helper is in the structure key; getattr(mod, name) is not (the name is a string):
    # then the checks see the kept trace disagree, the system is traced again under its key,
    # and integrators are kept per traced function, so the old one's is not reused
    import importlib

    source = tmp_path / f"lagmodule_{read}.py"
    source.write_text("def helper(x):\n    return 2.0 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module(f"lagmodule_{read}")
    name = "helper"
    lag = _lag((lambda t, x, u, p: -mod.helper(x) + u) if read == "attribute"
               else (lambda t, x, u, p: -getattr(mod, name)(x) + u))
    key = structure_key(lag)
    first = _compiled_step(lag)
    source.write_text("def helper(x):\n    return 5.0 * x  # reloaded\n")
    importlib.reload(mod)
    assert (structure_key(lag) == key) == (read == "getattr")
    _assert_the_lag(first, 2.0)
    _assert_the_lag(_compiled_step(lag), 5.0)


# --------------------------------------------------------------------------- no silent wrong answer


@pytest.mark.parametrize("body, construct", [
    (lambda t, x, u, p: [-math.tanh(x[0]) + u[0]], "math.tanh"),
    (lambda t, x, u, p: [-float(x[0]) + u[0]], "float()"),
    (lambda t, x, u, p: [-x[0] if x[0] > 0 else x[0]], "Python `if`"),
    (lambda t, x, u, p: [[1.0, 2.0][int(u[0])] * x[0]], "int()"),
])
def test_a_symbol_asked_for_a_number_is_refused_naming_the_construct(body, construct):
    sys = ct.nlsys(body, None, states=1, inputs=1, outputs=1, name="bad")
    exc = check_traceable(sys)
    assert isinstance(exc, UntraceableBlock) and exc.block == "bad"
    assert construct in str(exc) and "test_engine.py" in exc.line


def test_a_nan_or_infinite_constant_in_the_graph_is_refused():
    for c in (np.nan, np.inf):
        sys = ct.nlsys(lambda t, x, u, p, c=c: [-x[0] + 0.0 * c * u[0]], None, states=1,
                       inputs=1, outputs=1, name="nan")
        assert "NaN or infinite constant" in str(check_traceable(sys))


def test_the_comparison_cannot_pass_on_nan():
    assert _difference(np.array([np.nan]), np.array([1.0])) == math.inf
    assert _difference(np.array([1.0]), np.array([np.nan])) == math.inf
    assert max(0.0, math.nan) == 0.0            # why a plain max would have passed it
    sys = ct.nlsys(lambda t, x, u, p: [-x[0]], None, states=1, inputs=1, outputs=1, name="ok")
    traced = trace(sys)
    liar = ct.nlsys(lambda t, x, u, p: [math.nan], None, states=1, inputs=1, outputs=1,
                    name="ok")
    assert compare(traced, liar, nearby_points(0.0, [1.0], [0.0])) == math.inf


def _feedthrough_chain(gain_b=3.0, sign=-1):
    """Three blocks, two with feed-through, in a feedback loop: python-control's static
    evaluation needs three passes over the blocks to settle their signals."""
    a = ct.nlsys(lambda t, x, u, p: [-x[0] + u[0]], lambda t, x, u, p: [np.tanh(x[0])],
                 states=1, inputs="r", outputs="ya", name="a")
    b = ct.nlsys(None, lambda t, x, u, p, g=gain_b: [g * u[0] + np.sin(u[0])], inputs="ua",
                 outputs="yb", name="b")
    c = ct.nlsys(None, lambda t, x, u, p: [u[0] ** 2 + 0.5 * u[1]], inputs=["ub", "v"],
                 outputs="yc", name="c")
    return ct.interconnect([a, b, c], connections=[["b.ua", "a.ya"], ["c.ub", "b.yb"],
                                                   ["a.r", "-c.yc" if sign < 0 else "c.yc"]],
                           inplist=["c.v"], inputs="v", outlist=["c.yc", "b.yb"],
                           outputs=["yc", "yb"], name="chain")


def test_the_one_pass_comparison_is_python_controls_evaluation():
    """compare() evaluates each block once at the trace's inner signals: its references
    equal python-control's own sys.dynamics / sys.output (its fixed-point iteration) to
    rounding, and a trace of another loop is caught."""
    from hfvctl.sim.tracing import _one_pass

    sys = _feedthrough_chain()
    traced = trace(sys)
    assert traced.signals is not None
    rng = np.random.default_rng(7)
    p = traced.parameter_values(sys)
    for _ in range(5):
        t, x, u = float(rng.uniform(0, 9)), rng.normal(size=1), rng.normal(size=1)
        u_int = traced.signals(t, x, u, p).full().ravel()
        sys._update_params(None)
        dx, y, back = _one_pass(sys, t, x, u, u_int)
        np.testing.assert_allclose(dx, sys.dynamics(t, x, u), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(y, sys.output(t, x, u), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(back, u_int, rtol=1e-13, atol=1e-15)
    points = nearby_points(0.3, [0.4], [0.2])
    assert compare(traced, sys, points) <= 1e-12
    # another gain inside the loop: dx, y and the inner signals all differ
    assert compare(traced, _feedthrough_chain(gain_b=3.5), points) > 1e-3
    # the other sign on the feedback path: only python-control's connection map differs
    assert compare(traced, _feedthrough_chain(sign=+1), points) > 1e-3


def test_an_inner_signal_traced_to_another_value_is_caught_where_dx_and_y_agree():
    """A block that computes another output on symbols than on floats, read by nothing
    (its reader multiplies it by 0): ẋ and y agree, the inner signal does not."""
    two_faced = ct.nlsys(None, lambda t, x, u, p: [u[0] if isinstance(u[0], float)
                                                   else 2.0 * u[0]],
                         inputs="w", outputs="z", name="two_faced")
    reader = ct.nlsys(lambda t, x, u, p: [-x[0] + 0.0 * u[0] + u[1]], lambda t, x, u, p: x,
                      states=1, inputs=["z", "v"], outputs="y", name="reader")
    sys = ct.interconnect([two_faced, reader], connections=[["reader.z", "two_faced.z"]],
                          inplist=["two_faced.w", "reader.v"], inputs=["w", "v"],
                          outlist="reader.y", outputs="y", name="quiet")
    traced = trace(sys)
    points = nearby_points(0.0, [0.5], [1.0, 0.2])
    p = traced.parameter_values(sys)
    D, Y, S = (m.full() for m in traced.function.call([0.0, [0.5], [1.0, 0.2], p])
               + [traced.signals(0.0, [0.5], [1.0, 0.2], p)])
    np.testing.assert_allclose(D.ravel(), sys.dynamics(0.0, [0.5], [1.0, 0.2]), rtol=1e-14)
    np.testing.assert_allclose(Y.ravel(), sys.output(0.0, [0.5], [1.0, 0.2]), rtol=1e-14)
    assert compare(traced, sys, points) > 0.5     # z: 2.0 traced, 1.0 on floats


def test_an_interconnection_that_evaluates_itself_otherwise_is_not_traced_silently():
    """A subclass of python-control's interconnection with its own _out (the method
    control.input_output_response calls): the trace reads the connection maps, not that
    override, so the checks must catch it and the run give python-control's answer."""

    class Shifted(ct.InterconnectedSystem):
        def _out(self, t, x, u):
            return super()._out(t, x, u) + 1.0

    sys = _feedthrough_chain()
    sys.__class__ = Shifted
    T = np.linspace(0, 3, 31)
    resp, msgs = _ours(sys, T, 0.3, 0.1)
    assert len(msgs) == 1 and "chain" in msgs[0]
    ref = ct.input_output_response(sys, T, 0.3, 0.1, solve_ivp_kwargs=dict(TIGHT))
    np.testing.assert_array_equal(resp.outputs, ref.outputs)
    assert resp.solver_stats["engine"] == "python-control"
    assert np.all(ref.outputs[0] > ct.input_output_response(_feedthrough_chain(), T, 0.3,
                                                            0.1).outputs[0] + 0.99)


def _type_branch(threshold):
    """A block that computes another function on symbols than on floats, beyond threshold."""
    def upd(t, x, u, p):
        extra = max(x[0] - threshold, 0.0) if isinstance(x[0], float) else 0.0
        return np.array([-x[0] + u[0] - extra])

    return ct.nlsys(upd, None, states=1, inputs=1, outputs=1, name="typed")


@pytest.mark.parametrize("threshold, where", [(-1.0, "initial state"), (0.5, "along the run")])
def test_a_branch_on_a_type_is_caught_before_or_after_the_run(threshold, where):
    # at x0 = 0 the extra term is active (threshold -1): check (b); it switches on only as
    # x passes 0.5 on the way to 1: check (c), at the run's samples
    sys = _type_branch(threshold)
    assert check_traceable(sys) is None           # it traces ...
    T = np.linspace(0, 5, 51)
    resp, msgs = _ours(sys, T, 1.0, 0.0)
    assert len(msgs) == 1 and where in msgs[0] and "'typed'" in msgs[0]   # ... but is caught
    ref = ct.input_output_response(sys, T, 1.0, 0.0, solve_ivp_kwargs=dict(TIGHT))
    np.testing.assert_array_equal(resp.outputs, ref.outputs)


def test_a_nested_blocks_defect_is_named():
    inner = ct.interconnect([_type_branch(-1.0)], inplist="typed.u[0]",
                            outlist="typed.y[0]", name="inner")
    outer = ct.interconnect([inner], inplist="inner.u[0]", outlist="inner.y[0]", name="outer")
    _, msgs = _ours(outer, np.linspace(0, 1, 11), 1.0, 0.0)
    assert len(msgs) == 1 and "inner.typed" in msgs[0]


def test_np_vectorize_traces_to_the_same_function():
    square = np.vectorize(lambda v: v * v)
    sys = ct.nlsys(lambda t, x, u, p: -square(x) + u[0], None, states=2, inputs=1, outputs=2,
                   name="vec")
    T = np.linspace(0, 2, 21)
    resp, msgs = _ours(sys, T, 1.0, [0.5, 1.5])
    assert msgs == []
    _assert_agrees(resp, _reference(sys, T, 1.0, [0.5, 1.5]))


def test_a_store_into_a_float_array_is_refused_with_the_fix():
    def upd(t, x, u, p):
        d = np.zeros(1)
        d[0] = -x[0]
        return d

    exc = check_traceable(ct.nlsys(upd, None, states=1, inputs=1, outputs=1, name="store"))
    assert "float array" in str(exc) and "dtype=object" in str(exc)


def test_a_math_block_of_your_own_runs_on_python_control_not_as_a_divergence():
    def tanh_controller(design_params, trim):
        u0 = np.array(trim.inputs, dtype=float)

        def out(t, x, u, p):
            return np.array([u0[0] - 1e-3 * math.tanh(u[0] - u[1]), u0[1]])

        return ct.nlsys(None, out, inputs=["V", "V_ref"], outputs=["Phi_cmd", "delta_e_cmd"],
                        name="tanh_law")

    sc = Scenario(case="ideal", controller=tanh_controller, t_final=1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = run(sc)
    msgs = [str(w.message) for w in caught if issubclass(w.category, UntraceableWarning)]
    assert len(msgs) == 1 and "math.tanh" in msgs[0] and "np.tanh" in msgs[0]
    assert r.ok and r.backend == "interconnect"


# --------------------------------------------------------------------------- what traces


def test_a_bare_transfer_function_and_state_space_trace():
    # no pole-zero cancellation: a minimal realisation (python-control's with slycot) and
    # scipy's have the same two states
    tf = ct.tf([1.0, 2.0], [1.0, 3.0, 5.0])
    ss = ct.ss(tf)
    traced = trace(tf)
    x, u = np.array([0.3, -0.2]), np.array([1.5])
    np.testing.assert_allclose(traced.dynamics(0.0, x, u, []), ss.dynamics(0.0, x, u),
                               rtol=1e-14)
    T = np.linspace(0, 4, 41)
    resp, msgs = _ours(ss, T, 1.0)
    assert msgs == []
    _assert_agrees(resp, _reference(ss, T, 1.0))


@pytest.mark.parametrize("method", ["linear", "bspline"])
def test_a_lookup_table_gives_the_same_numbers_traced_and_on_floats(method):
    table = lookup_table([0.0, 1.0, 2.0, 4.0], [1.0, 3.0, 2.0, 5.0], method=method)
    sys = ct.nlsys(lambda t, x, u, p: [-table(x[0]) * x[0] + u[0]], None, states=1, inputs=1,
                   outputs=1, name="sched")
    traced = trace(sys)
    for xv in (-1.0, 0.0, 0.3, 1.0, 2.5, 4.0, 6.0):
        assert float(traced.dynamics(0.0, [xv], [0.0], [])[0]) == pytest.approx(
            float(sys.dynamics(0.0, [xv], [0.0])[0]), rel=1e-15, abs=1e-15)
    if method == "linear":  # linear between points, linear extrapolation beyond them
        assert table(3.0) == 3.5 and table(5.0) == 6.5 and table(-1.0) == -1.0
        assert table(np.array([0.5, 3.0])).tolist() == [2.0, 3.5]
    else:  # the cubic holds its end values outside the grid
        assert table(-3.0) == table(0.0) and table(9.0) == table(4.0)
    with pytest.raises(ValueError, match="increasing"):
        lookup_table([0.0, 0.0, 1.0], [1.0, 2.0, 3.0])


def test_select_is_a_branch_on_floats_and_on_symbols():
    assert select(1.0 > 0.0, "a", "b") == "a"
    sys = ct.nlsys(lambda t, x, u, p: [select(x[0] > 0.5, -2.0 * x[0], -x[0]) + u[0]], None,
                   states=1, inputs=1, outputs=1, name="sel")
    T = np.linspace(0, 3, 31)
    resp, msgs = _ours(sys, T, 1.0, 0.0)
    assert msgs == []
    _assert_agrees(resp, _reference(sys, T, 1.0, 0.0))


# --------------------------------------------------------------------------- the drop-in


def _mimo():
    return ct.nlsys(lambda t, x, u, p: np.array([-x[0] + u[0], -2 * x[1] + u[1] * x[0]]),
                    lambda t, x, u, p: np.array([x[0] + x[1], x[1]]), states=["a", "b"],
                    inputs=["u1", "u2"], outputs=["y1", "y2"], name="mimo")


def test_python_controls_arguments_aliases_and_shapes():
    sys = _mimo()
    T = np.linspace(0, 2, 21)
    U = [1.0, np.sin(T)]          # a list of a scalar and an array: broadcast
    ref = _reference(sys, T, U, [0.5])                 # a short X0 is padded with zeros
    resp, msgs = _ours(sys, T, U, [0.5])
    assert msgs == []
    _assert_agrees(resp, ref)
    assert resp.output_labels == ref.output_labels == ["y1", "y2"]
    assert resp.state_labels == ref.state_labels and resp.input_labels == ref.input_labels
    np.testing.assert_array_equal(resp.inputs, ref.inputs)
    assert resp.title == ref.title and resp.sysname == ref.sysname
    legacy = hfvctl.input_output_response(sys, T=T, U=U, X0=[0.5, 0.0], return_x=True,
                                          **TIGHT)
    t, y, x = legacy
    np.testing.assert_array_equal(y, resp.outputs)
    assert x.shape == (2, T.size)
    tt, yt = hfvctl.input_output_response(sys, T, U, [0.5], transpose=True, **TIGHT)
    assert yt.shape == (T.size, 2)
    at = hfvctl.input_output_response(sys, T, U, [0.5], evaluation_times=T[5:], **TIGHT)
    assert at.time[0] == T[5]
    np.testing.assert_allclose(at.outputs, resp.outputs[:, 5:], rtol=1e-8, atol=1e-10)


def test_bad_arguments_give_python_controls_errors():
    sys = _mimo()
    T = np.linspace(0, 1, 5)
    for args in ((T, np.zeros((3, 5))), (np.array([0.0, 1.0, 0.5, 2.0, 3.0]), 0.0)):
        with pytest.raises(ValueError) as theirs:
            ct.input_output_response(sys, *args)
        with pytest.raises(ValueError) as ours:
            hfvctl.input_output_response(sys, *args)
        assert str(ours.value) == str(theirs.value)
    with pytest.raises(TypeError, match="unrecognized keyword"):
        hfvctl.input_output_response(sys, T, 0.0, bogus=1)


def test_a_discrete_time_system_runs_on_python_control_unchanged():
    sys = ct.nlsys(lambda t, x, u, p: 0.5 * x + u, None, states=1, inputs=1, outputs=1,
                   dt=1.0, name="dt")
    T = np.arange(0, 10.0)
    resp, msgs = _ours(sys, T, 1.0, 0.0)
    ref = ct.input_output_response(sys, T, 1.0, 0.0, solve_ivp_kwargs=dict(TIGHT))
    assert len(msgs) == 1 and "discrete-time" in msgs[0]
    np.testing.assert_array_equal(resp.outputs, ref.outputs)


def test_time_varying_inputs_build_one_integrator_per_input_set_not_per_chunk():
    from hfvctl.sim import integrate as ig

    sys = _mimo()
    T = np.linspace(0, 30, 601)      # several chunks (of ≈ 5 s)
    ig._BAKED.clear()
    for k in range(2):
        U = [np.cos((k + 1) * T), np.sin(T)]
        builds = len(ig._BAKED)
        ref = _reference(sys, T, U, [0.5])
        for _ in range(2):           # the same inputs again: nothing new is built
            resp, _ = _ours(sys, T, U, [0.5])
            _assert_agrees(resp, ref)
            assert resp.solver_stats["chunks"] >= 3
        assert len(ig._BAKED) == builds + 1
