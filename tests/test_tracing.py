"""The traced loop (hfvctl.sim.tracing) against python-control's own evaluation of the same system.

python-control's ``dynamics`` / ``output`` (numeric fixed point over the blocks)
is the independent reference: the traced CasADi function must give the same
numbers at arbitrary states and inputs, for every built-in loop, with other
parameter values, nested interconnections, and refuse what it cannot trace.
"""

from __future__ import annotations

import dataclasses
import warnings
import zlib

import control as ct
import numpy as np
import pytest

from hfvctl.blocks.actuators import ActuatorLimits
from hfvctl.loop.closedloop import ClosedLoopSpec
from hfvctl.model.envelope import Envelope
from hfvctl.model.params import HFVParams
from hfvctl.sim.scenarios import Scenario, UntraceableWarning, run
from hfvctl.sim.tracing import (
    UntraceableBlock,
    check_traceable,
    parameter_values,
    structure_key,
    trace,
)

U = np.array([8000.0, 86000.0, 0.2, 1e-5, 1e-4])


def _assert_close_to_rounding(got, want):
    """Equal up to the order of floating-point operations.

    CasADi and numpy sum the same terms in another order, so an entry that is a
    near-cancellation of large terms can differ by a few ulp of those terms; the
    largest entry bounds them. 1e-14 of it is ~45 ulp, far below any wrong term.
    """
    got, want = np.asarray(got), np.asarray(want)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14 * np.max(np.abs(want)))


def _assert_same(sys, traced, rng, n=4, scale=0.02):
    """Traced ẋ, y equal sys.dynamics / sys.output at random points (1e-12 relative)."""
    x0 = np.array([v if v != 0 else 1e-3 for v in np.ones(sys.nstates)])
    p = parameter_values(sys)
    for _ in range(n):
        x = x0 * (1 + scale * rng.standard_normal(sys.nstates))
        u = U * (1 + scale * rng.standard_normal(U.size))
        t = float(rng.uniform(0, 50))
        for got, want in ((traced.dynamics(t, x, u, p), sys.dynamics(t, x, u)),
                          (traced.output(t, x, u, p), sys.output(t, x, u))):
            _assert_close_to_rounding(got, want)


@pytest.mark.parametrize("controller", ["aatc", "catc", "lqr"])
@pytest.mark.parametrize("case", ["ideal", "deadzone", "hysteresis"])
def test_every_builtin_loop_traces_to_its_own_dynamics(controller, case):
    spec = ClosedLoopSpec(controller=controller, actuators=case, preset="tuned")
    sys = spec.build()
    traced = trace(sys)
    assert traced.state_labels == tuple(sys.state_labels)
    # zlib, not hash(): str hashes change from process to process
    rng = np.random.default_rng(zlib.crc32(f"{controller}-{case}".encode()))
    x0 = spec.initial_state(sys)
    p = parameter_values(sys)
    for _ in range(3):
        x = x0 * (1 + 0.01 * rng.standard_normal(x0.size)) + 1e-4 * rng.standard_normal(x0.size)
        u = U * (1 + 0.01 * rng.standard_normal(U.size))
        _assert_close_to_rounding(traced.dynamics(1.7, x, u, p), sys.dynamics(1.7, x, u))
        _assert_close_to_rounding(traced.output(1.7, x, u, p), sys.output(1.7, x, u))


def test_limited_actuators_and_reference_schedule_trace():
    lim = {"Phi": ActuatorLimits(lower=0.05, upper=0.6, rate=2.0),
           "delta_e": ActuatorLimits(lower=-0.3, upper=0.3)}
    design = ClosedLoopSpec(preset="tuned").controller_params.replace(
        feedforward_schedule="reference")
    spec = ClosedLoopSpec(actuators="deadzone", limits=lim, design=design)
    sys = spec.build()
    x0 = spec.initial_state(sys)
    traced, p = trace(sys), parameter_values(sys)
    x = x0.copy()
    x[list(sys.state_labels).index("Phi_actuator_Phi_servo")] = 0.9  # beyond the limit
    _assert_close_to_rounding(traced.output(0.3, x, U, p), sys.output(0.3, x, U))
    _assert_close_to_rounding(traced.dynamics(0.3, x, U, p), sys.dynamics(0.3, x, U))


def test_another_vehicle_is_new_parameter_values_of_the_same_function():
    nominal = ClosedLoopSpec(actuators="hysteresis")
    truth = dataclasses.replace(HFVParams(), m=HFVParams().m * 1.1, c_e=HFVParams().c_e * 0.85)
    other = ClosedLoopSpec(actuators="hysteresis", params=truth,
                           actuator_overrides={"delta_e": {"c": 0.4, "omega": 0.07}})
    a, b = nominal.build(), other.build()
    assert structure_key(a) == structure_key(b) is not None
    assert trace(a) is trace(b)                          # built once per structure
    pa, pb = parameter_values(a), parameter_values(b)
    assert not np.array_equal(pa, pb)
    x = other.initial_state(b)
    # the shared function with b's values is b's dynamics, not a's
    _assert_close_to_rounding(trace(b).dynamics(0.5, x, U, pb), b.dynamics(0.5, x, U))
    assert np.max(np.abs(b.dynamics(0.5, x, U) - a.dynamics(0.5, x, U))) > 1e-6


def test_a_constant_a_block_closes_over_is_part_of_the_structure():
    def block(a):
        return ct.nlsys(lambda t, x, u, p: -a * x + u, None, states=1, inputs=1, outputs=1,
                        name="lag")

    one, two = block(1.0), block(2.0)
    assert structure_key(one) != structure_key(two)
    for sys, a in ((one, 1.0), (two, 2.0)):
        assert float(trace(sys).dynamics(0.0, [1.0], [0.0], [])[0]) == -a


def test_nested_interconnections_trace():
    inner = ClosedLoopSpec(actuators="deadzone")
    blocks = {s.name: s for s in inner.build().syslist}
    actuators = ct.interconnect([blocks["Phi_actuator"], blocks["delta_e_actuator"]],
                                inplist=["Phi_cmd", "delta_e_cmd"],
                                inputs=["Phi_cmd", "delta_e_cmd"],
                                outlist=["Phi", "delta_e"], outputs=["Phi", "delta_e"],
                                name="actuators")
    plant = blocks["hfv"]
    loop = ct.interconnect([blocks["V_filter"], blocks["h_filter"], blocks["controller"],
                            actuators, plant],
                           inplist=["V_c", "h_c", "d_V", "d_gamma", "d_Q"],
                           inputs=["V_c", "h_c", "d_V", "d_gamma", "d_Q"],
                           outlist=["V", "h", "Phi", "delta_e", "delta_e_cmd"],
                           outputs=["V", "h", "Phi", "delta_e", "delta_e_cmd"])
    _assert_same(loop, trace(loop), np.random.default_rng(3))
    _assert_close_to_rounding(
        trace(loop).dynamics(0.0, inner.initial_state(inner.build()), U,
                             parameter_values(loop)),
        inner.build().dynamics(0.0, inner.initial_state(inner.build()), U))


def _max_block(name="clipper"):
    return ct.nlsys(None, lambda t, x, u, p: np.array([max(u[0], 0.1), u[1]]),
                    inputs=["Phi_cmd_in", "de_in"], outputs=["a", "b"], name=name)


def test_a_block_that_branches_on_a_signal_is_named_with_the_reason():
    exc = check_traceable(_max_block())
    assert isinstance(exc, UntraceableBlock)
    assert exc.block == "clipper" and "Python `if`" in exc.reason and "`max`" in exc.reason
    assert "select" in str(exc) and "max(u[0], 0.1)" in str(exc)   # the fix and the line


def test_a_true_algebraic_loop_is_refused():
    a = ct.nlsys(None, lambda t, x, u, p: np.array([0.5 * u[0] + 1.0]), inputs=["y2"],
                 outputs=["y1"], name="a")
    b = ct.nlsys(None, lambda t, x, u, p: np.array([0.5 * u[0]]), inputs=["y1"],
                 outputs=["y2"], name="b")
    sys = ct.interconnect([a, b], inplist=[], outlist=["y1"], outputs=["y1"])
    with pytest.raises(UntraceableBlock, match="algebraic loop"):
        trace(sys)


def _untraceable_controller(design_params, trim):
    """AATC's inputs and outputs with a Python ``max`` on a signal: does not trace."""
    u0 = np.array(trim.inputs, dtype=float)

    def out(t, x, u, p):
        return np.array([u0[0] - 1e-3 * (u[0] - u[5]), u0[1] + 0.0 * max(u[4], -1.0)])

    return ct.nlsys(None, out, inputs=["V", "h", "gamma", "theta", "Q", "V_ref"],
                    outputs=["Phi_cmd", "delta_e_cmd"], name="branchy")


def _lying_controller(design_params, trim):
    """Traces, but computes something else on symbols than on floats."""
    u0 = np.array(trim.inputs, dtype=float)

    def out(t, x, u, p):
        gain = 1e-3 if isinstance(u[0], float) else 5e-3
        return np.array([u0[0] - gain * (u[0] - u[1]), u0[1]])

    return ct.nlsys(None, out, inputs=["V", "V_ref"], outputs=["Phi_cmd", "delta_e_cmd"],
                    name="liar")


@pytest.mark.parametrize("factory, block", [(_untraceable_controller, "branchy"),
                                            (_lying_controller, "liar")])
def test_a_loop_that_does_not_trace_runs_on_the_interconnect_with_one_warning(factory, block):
    sc = Scenario(case="ideal", controller=factory, t_final=1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = run(sc)
    msgs = [str(w.message) for w in caught if issubclass(w.category, UntraceableWarning)]
    assert len(msgs) == 1 and (block in msgs[0] or "closed_loop" in msgs[0])
    assert r.backend == "interconnect" and r.ok
    ref = run(sc, backend="interconnect")
    np.testing.assert_array_equal(r.states, ref.states)   # exactly today's path


def test_the_paper_preset_diverges_as_on_the_interconnect():
    sc = Scenario(case="ideal", preset="paper", t_final=2.0)
    a, b = run(sc), run(sc, backend="interconnect")
    assert a.backend == "compiled"
    assert a.status == b.status == "diverged" and a.diverged_signal == b.diverged_signal
    assert a.message == b.message == "diverged at t = 0.223 s (|alpha| reached 20 deg, " \
                                     "envelope ±20 deg)"
    assert abs(a.diverged_at - b.diverged_at) < 1e-6
    np.testing.assert_array_equal(a.t, b.t)          # the partial history up to the event


def test_an_envelope_crossing_inside_a_chunk_is_located_exactly():
    # h climbs through 85 500 ft at ≈ 53.8 s: between two samples, mid-chunk
    sc = Scenario(case="hysteresis", t_final=80.0, envelope=Envelope(h_max=85500.0))
    a, b = run(sc), run(sc, backend="interconnect")
    assert a.status == b.status == "diverged" and a.diverged_signal == b.diverged_signal == "h"
    assert a.diverged_at == pytest.approx(b.diverged_at, abs=1e-5)
    assert a.t[-1] < a.diverged_at and a.solver_stats["fallback_samples"] >= 1
    assert 53.0 < a.diverged_at < 55.0


def test_names_that_no_longer_mean_anything():
    sc = Scenario(t_final=0.5)
    assert run(sc, backend="fast").backend == "compiled"      # the old name, an alias
    with pytest.raises(ValueError, match="engine='numba'.* compiled backend"):
        run(sc, engine="numba")
