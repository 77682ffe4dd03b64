"""The one engine entry: a python-control system run compiled, and trusted only once checked.

:func:`compiled_run` traces a system (:mod:`hfvctl.sim.tracing`), compares the
trace with python-control's own ``dynamics`` / ``output`` at the initial
state and nearby (check *b*), integrates it with CasADi's CVODES
(:mod:`hfvctl.sim.integrate`), and compares again at :data:`POST_CHECK_SAMPLES`
samples of the trajectory it returns, at that run's parameter values and
inputs (check *c*: a term inactive near the initial state is active along
the run). If the system does not trace, or a check fails, it emits one
:class:`~hfvctl.sim.tracing.UntraceableWarning` naming the block, the construct
and the fix, and returns ``None``: the caller runs python-control's path
for the whole run. A trace defect is therefore never reported as a
divergence of the vehicle.

Its clients: :func:`hfvctl.sim.response.input_output_response` (the drop-in for
:func:`control.input_output_response`) and :func:`hfvctl.sim.scenarios.run`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import control as ct
import numpy as np

from hfvctl.sim.integrate import (
    CompiledProblem,
    Integration,
    SolverSettings,
    integrate,
    interpolate_inputs,
)
from hfvctl.sim.tracing import (
    COMPARE_TOL,
    TracedSystem,
    UntraceableBlock,
    UntraceableWarning,
    _call_mapped,
    compare,
    forget_trace,
    nearby_points,
    trace,
)

__all__ = ["EngineRun", "compiled_run", "POST_CHECK_SAMPLES", "traced_outputs"]

#: Samples of each returned trajectory at which the trace is compared with python-control.
POST_CHECK_SAMPLES = 10


@dataclass
class EngineRun:
    """A compiled run: the integration, the outputs on its samples, and the checks' figures."""

    integration: Integration
    outputs: np.ndarray
    """Shape ``(noutputs, len(integration.t))``."""
    traced: TracedSystem
    stats: dict = field(default_factory=dict)


def _fallback(sys, why: str, stacklevel: int) -> None:
    warnings.warn(f"{why}; this run used python-control's own evaluation of the system "
                  "instead (slower, same answer): see hfvctl.sim.tracing for what a block may "
                  "do", UntraceableWarning, stacklevel=stacklevel + 1)


def _blocks_that_differ(sys, params, point) -> list[str]:
    """Names of the leaf blocks whose own trace differs from their python-control functions
    at ``point`` (the signals each block sees from python-control's own evaluation)."""
    t, x, u = point
    names: list[str] = []

    def visit(s, x, u, merged, prefix):
        if isinstance(s, ct.InterconnectedSystem):
            s._update_params(merged)
            ulist, _ = s._compute_static_io(t, x, u)
            ix = iu = 0
            for sub in s.syslist:
                local = {**sub.params, **(s.params or {}), **(merged or {})}
                visit(sub, x[ix:ix + sub.nstates], ulist[iu:iu + sub.ninputs], local,
                      f"{prefix}{s.name}.")
                ix, iu = ix + sub.nstates, iu + sub.ninputs
            return
        try:
            leaf = trace(s, params=merged, cache=False)
            bad = compare(leaf, s, [(t, x, u)], merged) > COMPARE_TOL
        except UntraceableBlock:
            bad = True
        if bad:
            names.append(f"{prefix}{s.name}")

    try:
        visit(sys, np.asarray(x, float), np.asarray(u, float), params, "")
    except Exception:  # noqa: BLE001 - a diagnosis only
        return []
    return names


def _mismatch(sys, params, point, err: float, where: str) -> str:
    blocks = _blocks_that_differ(sys, params, point) or [sys.name]
    what = "not finite on one side" if not math.isfinite(err) else f"{err:.2g} (relative)"
    names = ", ".join(repr(b) for b in blocks)
    return (f"block {names} traced to another function than its own dynamics (they differ "
            f"by {what} {where}, t = {point[0]:.6g}): a branch on the type of a value "
            "(isinstance, try/except around float()), np.vectorize, a value kept between "
            "calls, or a term the trace cannot see; write branches with "
            "hfvctl.sim.tracing.select")


_OUTPUTS: dict = {}  # id(traced function) -> [function, virtual machine, native, tried]
_MAPPED: dict = {}


def _output_function(traced: TracedSystem, jit: bool):
    """The outputs as one CasADi function: machine code once this process runs the
    structure again (or ``jit``), else CasADi's virtual machine; both give the same bits
    (:mod:`hfvctl.sim.native`)."""
    from hfvctl.sim.native import native
    from hfvctl.sim.tracing import casadi_module

    F = traced.function
    entry = _OUTPUTS.get(id(F))
    # the entry holds the function itself, so its id cannot be reused while cached
    if entry is None or entry[0] is not F:
        ca = casadi_module()
        args = [ca.SX.sym(nm, F.size1_in(i)) for i, nm in enumerate(("t", "x", "u", "p"))]
        y = ca.Function("hfvctl_outputs", args, [F(*args)[1]])
        # a first run loads a library an earlier process built, and builds none itself:
        # gcc's 0.3-0.6 s pays back only over many runs
        entry = [F, y, native(y, build=jit) if traced.key is not None else None, jit]
        if len(_OUTPUTS) > 64:
            _OUTPUTS.clear()
        _OUTPUTS[id(F)] = entry
    elif entry[2] is None and not entry[3] and traced.key is not None:
        entry[2], entry[3] = native(entry[1], build=True), True
    return entry[2] if entry[2] is not None else entry[1]


def _mapped_outputs(traced: TracedSystem, n: int, jit: bool):
    """The outputs over ``n`` samples at once."""
    y = _output_function(traced, jit)
    key = (id(y), n)
    if key not in _MAPPED or _MAPPED[key][0] is not y:
        if len(_MAPPED) > 64:
            _MAPPED.clear()
        _MAPPED[key] = (y, y.map(n))
    return _MAPPED[key][1]


def traced_outputs(problem: CompiledProblem, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The outputs at the samples ``t`` (states ``x``, shape ``(n, t.size)``), in one call."""
    traced = problem.traced
    n = t.size
    if not n:
        return np.zeros((len(traced.output_labels), 0))
    p = problem.params.reshape(-1, 1)
    return _call_mapped(_mapped_outputs(traced, n, problem.use_jit()), t.reshape(1, n), x,
                        problem.inputs_on(t), np.broadcast_to(p, (p.size, n)))[0]


def _check_samples(n: int, k: int = POST_CHECK_SAMPLES) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k + 1)).round().astype(int))


def compiled_run(sys: ct.InputOutputSystem, T: np.ndarray, U: np.ndarray, x0: np.ndarray,
                 t_eval: np.ndarray, settings: SolverSettings, *, params: dict | None = None,
                 atol: np.ndarray | float | None = None,
                 envelope: tuple | None = None,
                 progress: Callable[[float, float], None] | None = None,
                 jit: bool | None = None, stacklevel: int = 2) -> EngineRun | None:
    """Run ``sys`` compiled from ``x0`` on the samples ``t_eval``, inputs ``U`` linear on ``T``.

    Parameters
    ----------
    sys : control.InputOutputSystem
        Continuous time.
    T, U : ndarray
        Input grid and values (``(ninputs, T.size)``), interpolated linearly as
        python-control interpolates them.
    x0 : ndarray
    t_eval : ndarray
        Output samples; the run starts at ``t_eval[0]``.
    settings : SolverSettings
    params : dict, optional
        The call's parameters, as ``control.input_output_response(params=)`` takes them.
    atol : ndarray or float, optional
        Absolute tolerance per state.
    envelope : (indices, bounds), optional
        hfvctl's flight envelope (:class:`hfvctl.model.envelope.Envelope`): the run stops at its
        boundary.
    progress : callable, optional
    jit : bool, optional
        See :attr:`hfvctl.sim.integrate.CompiledProblem.jit`.
    stacklevel : int
        Of the warning, counted from the caller of this function.

    Returns
    -------
    EngineRun or None
        ``None`` (after one :class:`UntraceableWarning`) when the system does not trace or
        its trace disagrees with python-control: the caller then runs python-control's path.
    """
    T, U = np.asarray(T, dtype=float), np.asarray(U, dtype=float)
    # a kept trace may be of the system as it was (what its structure key cannot see changed
    # since): a disagreement traces it once more before falling back
    for retraced in (False, True):
        try:
            traced = trace(sys, params=params)
            p = traced.parameter_values(sys, params)
        except UntraceableBlock as exc:
            _fallback(sys, str(exc), stacklevel + 1)
            return None
        started = time.perf_counter()
        first = nearby_points(float(t_eval[0]), x0,
                              interpolate_inputs(T, U, float(t_eval[0])))
        err = compare(traced, sys, first, params, p)
        check_s = time.perf_counter() - started
        if not err <= COMPARE_TOL:
            if not retraced and forget_trace(sys, params):
                continue
            _fallback(sys, _mismatch(sys, params, first[0], err, "at the initial state"),
                      stacklevel + 1)
            return None
        indices, bounds = envelope if envelope is not None else (None, None)
        problem = CompiledProblem(traced, p, T, U, indices, bounds, jit)
        integ = integrate(problem, x0, t_eval, settings, atol=atol, progress=progress)
        started = time.perf_counter()
        y = traced_outputs(problem, integ.t, integ.x)
        outputs_s = time.perf_counter() - started
        started = time.perf_counter()
        samples = _check_samples(integ.t.size) if integ.t.size else np.zeros(0, int)
        # sample 0 is the initial state, compared before the run at these parameter values
        points = [(float(integ.t[k]), integ.x[:, k],
                   interpolate_inputs(T, U, float(integ.t[k])))
                  for k in samples if k > 0 and np.all(np.isfinite(integ.x[:, k]))]
        err_run = compare(traced, sys, points, params, p)
        if err_run <= COMPARE_TOL:
            break
        if not retraced and forget_trace(sys, params):
            continue
        worst = max(points, key=lambda pt: compare(traced, sys, [pt], params, p))
        _fallback(sys, _mismatch(sys, params, worst, err_run, "along the run"),
                  stacklevel + 1)
        return None
    check_s += time.perf_counter() - started
    entry = _OUTPUTS.get(id(traced.function))
    stats = {**integ.stats, "trace_check": max(err, err_run), "checked_samples": len(points) + 1,
             "check_s": check_s, "outputs_s": outputs_s,
             "outputs_native": entry is not None and entry[2] is not None}
    return EngineRun(integ, y, traced, stats)
