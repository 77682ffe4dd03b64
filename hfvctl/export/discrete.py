"""A controller as the flight computer runs it: one discrete step at a fixed rate.

The flight software of a closed loop is every block that is not the vehicle or
its actuators: the reference filters and the controller (and, for a block of
your own, the tracking errors it reads). :func:`flight_software` joins them by
name into one python-control system whose inputs are the commands and the
measured signals the blocks read, and whose outputs are ``Phi_cmd`` and
``delta_e_cmd``.

:func:`discretise` traces it (:mod:`hfvctl.sim.tracing`; only a trace that
equals the system's own dynamics and outputs, python-control's code, at the
initial state and nearby) and builds one CasADi function

``step(x[n + 1], u[m], p[q]) -> (x_next[n + 1], y[2])``

where ``x`` is the blocks' continuous state followed by the time ``t`` of the
sample (the adaptive law's ι(t) reads it), ``u`` the inputs held over the
sample (zero-order hold), and ``y`` the outputs computed at the sample from
``(t_k, x_k, u_k)``. The state is advanced over one period ``1/rate`` by
classical Runge–Kutta (RK4) in ``substeps`` equal substeps: fixed-step, so the
step has a fixed operation count (what a flight computer needs), and its
error against an accurate integration of the block's own dynamics is measured
(:func:`step_error`).

Examples
--------
>>> from hfvctl.export.discrete import discretise, flight_software
>>> from hfvctl.loop.closedloop import ClosedLoopSpec
>>> law = discretise(flight_software(ClosedLoopSpec(controller="aatc", preset="robust")),
...                  rate=100.0)
>>> law.input_labels, law.output_labels
(('V_c', 'h_c', 'V', 'h', 'gamma', 'theta', 'Q'), ('Phi_cmd', 'delta_e_cmd'))
>>> law.state_labels[-1], law.substeps
('t', 10)
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np

__all__ = ["DiscreteLaw", "flight_software", "onboard_initial_state", "discretise", "rk4",
           "checked_trace", "step_error", "VEHICLE_BLOCKS", "COMMAND_OUTPUTS", "MAX_SUBSTEP"]

#: The blocks of a closed loop that fly (everything else runs on the flight computer).
VEHICLE_BLOCKS = ("Phi_actuator", "delta_e_actuator", "hfv")
#: The signals the flight software writes (the actuators' commands).
COMMAND_OUTPUTS = ("Phi_cmd", "delta_e_cmd")
#: Longest RK4 substep by default [s]: 1 ms, a tenth of the 0.03 s servo's and well
#: below the controller's fastest closed-loop time constant (≈ 0.03 s, `hfvctl stability`).
MAX_SUBSTEP = 1e-3


def flight_software(spec, name: str = "flight_software") -> ct.InterconnectedSystem:
    """The blocks of ``spec`` (a :class:`hfvctl.loop.closedloop.ClosedLoopSpec`) that run on
    the flight computer, joined by name: inputs the commands and measured signals they
    read (in the order the blocks read them), outputs :data:`COMMAND_OUTPUTS`."""
    blocks, _ = spec.blocks()
    onboard = [b for b in blocks if b.name not in VEHICLE_BLOCKS]
    made = {o for b in onboard for o in b.output_labels}
    inputs: list[str] = []
    for b in onboard:
        inputs += [i for i in b.input_labels if i not in made and i not in inputs]
    missing = [o for o in COMMAND_OUTPUTS if o not in made]
    if missing:
        raise ValueError(f"the controller writes no {missing}: nothing to export")
    with warnings.catch_warnings():  # the errors and estimates it also outputs go unused
        warnings.filterwarnings("ignore", message="Unused output", category=UserWarning)
        return ct.interconnect(onboard, inplist=inputs, inputs=inputs,
                               outlist=list(COMMAND_OUTPUTS), outputs=list(COMMAND_OUTPUTS),
                               name=name)


def onboard_initial_state(spec, sys: ct.InterconnectedSystem) -> np.ndarray:
    """The initial state of :func:`flight_software` ``sys`` of ``spec``: each block's own
    (filters at the trim condition, the controller's integrators and estimates)."""
    own = spec.block_initial_states()
    return np.concatenate([np.asarray(own.get(b.name, np.zeros(b.nstates)), float)
                           for b in sys.syslist] or [np.zeros(0)])


@dataclass(frozen=True)
class DiscreteLaw:
    """A discretised flight software: its CasADi step and what the export needs to know."""

    step: object
    """``casadi.Function`` ``(x, u, p) -> (x_next, y)``."""
    rate: float
    """Samples per second [Hz]."""
    substeps: int
    """RK4 substeps per sample [-]."""
    state_labels: tuple[str, ...]
    """The continuous states, then ``t`` [s]."""
    input_labels: tuple[str, ...]
    output_labels: tuple[str, ...]
    parameter_names: tuple[str, ...]
    """One name per element of ``p`` (where it comes from: block, field, index)."""
    parameters: np.ndarray
    """The values of ``p`` (the design, its gains and its trim feed-forward)."""
    initial_state: np.ndarray
    """``x`` at t = 0 (the blocks' initial states, then t = 0)."""
    system: object
    """The python-control system that was traced (its own dynamics are the reference)."""

    @property
    def period(self) -> float:
        """Sample time [s]."""
        return 1.0 / self.rate

    def __call__(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """One step: ``(x_next, y)`` as float arrays, at this law's parameters."""
        xn, y = self.step(np.asarray(x, float), np.asarray(u, float), self.parameters)
        return xn.full().ravel(), y.full().ravel()


def _leaf_names(tree, prefix: str, out: list) -> list:
    """Names of the numeric elements of ``tree`` in the order tracing flattens them."""
    from hfvctl.sim.tracing import _numeric

    if _numeric(tree):
        out.append(prefix)
    elif isinstance(tree, np.ndarray) and tree.dtype.kind in "iuf":
        out.extend(f"{prefix}[{i}]" for i in range(tree.size))
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            _leaf_names(tree[k], f"{prefix}.{k}", out)
    elif isinstance(tree, tuple) and hasattr(tree, "_fields"):
        for f, v in zip(tree._fields, tree):
            _leaf_names(v, f"{prefix}.{f}", out)
    elif isinstance(tree, (tuple, list)):
        for i, v in enumerate(tree):
            _leaf_names(v, f"{prefix}[{i}]", out)
    return out


def _parameter_names(traced, sys) -> tuple[str, ...]:
    from hfvctl.sim.tracing import _leaf_params

    names: dict = {}
    for _, _, values, sources in _leaf_params(sys, None):
        for k, v in values.items():
            slot = (sources[k], k)
            if slot not in names:
                names[slot] = _leaf_names(v, str(k), [])
    return tuple(names[slot][j] for slot, j in traced.layout)


def _check_rate(rate: float, substeps: int | None) -> tuple[float, int]:
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) \
            or rate <= 0:
        raise ValueError(f"rate must be positive and finite [Hz], got {rate!r}")
    if substeps is None:
        substeps = max(1, math.ceil(1.0 / (rate * MAX_SUBSTEP) - 1e-9))
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) \
            or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    return float(rate), int(substeps)


def checked_trace(sys: ct.InputOutputSystem, x0, why: str):
    """:func:`hfvctl.sim.tracing.trace` of ``sys``, compared with its own dynamics and
    outputs (python-control's code) at ``x0`` and two points nearby, unit inputs; an
    :class:`~hfvctl.sim.tracing.UntraceableSystem` saying ``why`` it matters otherwise."""
    from hfvctl.sim.tracing import (
        COMPARE_TOL,
        UntraceableBlock,
        UntraceableSystem,
        compare,
        nearby_points,
        trace,
    )

    traced = trace(sys)
    err = compare(traced, sys, nearby_points(0.0, x0, np.ones(len(traced.input_labels)), n=3))
    if not err <= COMPARE_TOL:
        raise UntraceableSystem([UntraceableBlock(
            sys.name, f"its trace differs from its own dynamics by {err:.3g} (relative) at the "
            f"initial state: {why}")])
    return traced


def discretise(sys: ct.InputOutputSystem, rate: float, substeps: int | None = None,
               initial_state=None) -> DiscreteLaw:
    """The discrete step of ``sys`` at ``rate`` (RK4, ``substeps`` per sample; default:
    substeps of at most :data:`MAX_SUBSTEP`).

    ``initial_state``: the blocks' states at t = 0 (default: each block's own initial
    state when ``sys`` is :func:`flight_software` of the built-in loop, else zeros; pass
    it for a block of your own).

    Raises ``ValueError`` for a rate that is not positive and finite and
    :class:`hfvctl.sim.tracing.UntraceableSystem` for a system that does not trace, or
    whose trace differs from its own dynamics.
    """
    from hfvctl.sim.tracing import casadi_module

    rate, substeps = _check_rate(rate, substeps)
    ca = casadi_module()
    n = len(sys.state_labels)
    x0 = np.zeros(n) if initial_state is None else np.asarray(initial_state, float).ravel()
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"initial_state must be {n} finite numbers, got {initial_state!r}")
    traced = checked_trace(sys, x0, "the export would not be the same law")
    p = traced.parameter_values(sys)
    m = len(traced.input_labels)
    x = ca.SX.sym("x", n + 1)
    u = ca.SX.sym("u", m)
    pp = ca.SX.sym("p", traced.nparams)
    t, xs = x[n], x[:n]
    y = traced.function(t, xs, u, pp)[1]
    xs = rk4(traced.function, t, xs, u, pp, 1.0 / rate, substeps)
    step = ca.Function("step", [x, u, pp], [ca.vertcat(xs, t + 1.0 / rate), y],
                       ["x", "u", "p"], ["x_next", "y"])
    return DiscreteLaw(step=step, rate=rate, substeps=substeps,
                       state_labels=tuple(traced.state_labels) + ("t",),
                       input_labels=tuple(traced.input_labels),
                       output_labels=tuple(traced.output_labels),
                       parameter_names=_parameter_names(traced, sys), parameters=p,
                       initial_state=np.concatenate([x0, [0.0]]), system=sys)


def rk4(f, t, x, u, p, period: float, substeps: int):
    """``x`` advanced over ``period`` by classical Runge–Kutta in ``substeps`` equal
    substeps, ``u`` held: symbolic when the arguments are (``f`` is a traced
    ``(t, x, u, p) -> (dx, y)``)."""
    h = period / substeps
    for k in range(substeps):
        tk = t + k * h
        k1 = f(tk, x, u, p)[0]
        k2 = f(tk + h / 2, x + h / 2 * k1, u, p)[0]
        k3 = f(tk + h / 2, x + h / 2 * k2, u, p)[0]
        k4 = f(tk + h, x + h * k3, u, p)[0]
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def step_error(law: DiscreteLaw, x, u, rtol: float = 1e-12, atol: float = 1e-14) -> float:
    """Largest difference of ``law``'s state update from an accurate integration of the
    system's own dynamics (python-control's code, scipy's DOP853) over one sample with
    ``u`` held, relative per state to max(|x|, 1): the discretisation error."""
    from scipy.integrate import solve_ivp

    from hfvctl.sim.tracing import _own_evaluation

    x = np.asarray(x, float)
    t0, xc = float(x[-1]), x[:-1]
    sol = solve_ivp(lambda t, s: _own_evaluation(law.system, t, s, np.asarray(u, float),
                                                 None)[0],
                    (t0, t0 + law.period), xc, method="DOP853", rtol=rtol, atol=atol)
    exact = sol.y[:, -1]
    got = law(x, u)[0][:-1]
    return float(np.max(np.abs(got - exact) / np.maximum(np.abs(exact), 1.0)))
