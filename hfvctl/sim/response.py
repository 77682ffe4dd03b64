"""``input_output_response``: python-control's function, compiled where the system traces.

:func:`input_output_response` takes python-control 0.10's arguments with their
meaning (its names and legacy aliases, broadcasting of inputs and of the
initial state, call-time ``params``) and returns a
:class:`control.TimeResponseData` with python-control's labels. The system
runs on the compiled engine (:func:`hfvctl.sim.engine.compiled_run`: traced,
checked before and after the run against the system's own functions). A
system that does not trace, a trace that disagrees, a discrete-time system,
or a request only python-control can honour (``evaluation_times=None``, a
``solve_ivp_kwargs`` entry such as ``events``) runs on
:func:`control.input_output_response` itself, with one warning, and its
result is returned unchanged.

Examples
--------
>>> import numpy as np, control as ct
>>> import hfvctl
>>> lag = ct.nlsys(lambda t, x, u, p: -p["a"] * x + u, None, states=1, inputs=1,
...                outputs=1, params={"a": 2.0})
>>> resp = hfvctl.input_output_response(lag, np.linspace(0, 1, 11), 1.0, params={"a": 1.0})
>>> bool(abs(resp.outputs[-1] - (1 - np.exp(-1.0))) < 1e-6)
True
"""

from __future__ import annotations

import math
import warnings

import control as ct
import numpy as np
from control.config import _process_kwargs, _process_param
from control.nlsys import _process_vector_argument
from control.timeresp import TimeResponseData, TimeResponseList, _check_convert_array

from hfvctl.sim.integrate import METHODS, SCIPY_METHODS, SolverSettings, interpolate_inputs
from hfvctl.sim.tracing import UntraceableWarning

__all__ = ["input_output_response", "DEFAULT_RTOL", "DEFAULT_ATOL", "DEFAULT_METHOD"]

try:
    from control.timeresp import _timeresp_aliases
except ImportError:  # pragma: no cover - the names python-control 0.10 accepts
    _timeresp_aliases = {"timepts": (["T"], []), "inputs": (["U"], ["u"]),
                         "initial_state": (["X0"], ["x0"]), "return_states": (["return_x"], []),
                         "evaluation_times": (["t_eval"], [])}

#: Solver defaults when neither ``rtol=`` nor ``solve_ivp_kwargs`` gives one. python-control's
#: (``solve_ivp``'s RK45 at rtol 1e-3, atol 1e-6) differ from a converged answer in the third
#: digit on its own examples; CVODES at these costs little more.
DEFAULT_METHOD = "CVODE-Adams"
#: Relative tolerance of the drop-in input_output_response by default.
DEFAULT_RTOL = 1e-6
#: Absolute tolerance of the drop-in input_output_response by default.
DEFAULT_ATOL = 1e-9

# solve_ivp keywords the compiled engine honours, and those it cannot (python-control runs)
_HONOURED = {"rtol", "atol", "max_step", "method"}
_ONLY_PYTHON_CONTROL = {"events", "dense_output", "args"}


def _warn(text: str, stacklevel: int) -> None:
    warnings.warn(text, UntraceableWarning, stacklevel=stacklevel + 1)


def input_output_response(sys, timepts=None, inputs=0., initial_state=0., params=None,
                          ignore_errors=False, transpose=False, return_states=False,
                          squeeze=None, solve_ivp_kwargs=None, evaluation_times="T",
                          *, rtol: float | None = None, atol=None, jit: bool | None = None,
                          **kwargs):
    """Simulate ``sys`` as :func:`control.input_output_response` does, compiled.

    Parameters
    ----------
    sys : NonlinearIOSystem or list of them
    timepts (or T), inputs (or U), initial_state (or X0), params, evaluation_times (or t_eval)
        As in python-control: inputs are interpolated linearly on ``timepts`` (a list
        of mixed scalars and arrays is broadcast), a short initial state is padded with
        zeros, ``params`` override every block's parameters.
    return_states (or return_x), squeeze, transpose, ignore_errors
        As in python-control.
    solve_ivp_method (or method) : str, optional
        One of :data:`hfvctl.sim.integrate.METHODS` (default :data:`DEFAULT_METHOD`):
        ``CVODE-Adams`` / ``CVODE-BDF`` run CasADi's CVODES, the scipy names call
        :func:`scipy.integrate.solve_ivp` on the compiled function.
    solve_ivp_kwargs : dict, optional
        ``rtol``, ``atol``, ``max_step`` and ``method`` are honoured; ``events``,
        ``dense_output`` and ``args`` run on python-control (one warning); others are
        ignored with one warning.
    rtol, atol : float, optional
        Tolerances (default :data:`DEFAULT_RTOL`, :data:`DEFAULT_ATOL`); ``atol`` may be
        one per state. They take precedence over ``solve_ivp_kwargs``.
    jit : bool, optional
        Compile the graph to machine code with gcc, once per structure and process
        (≈ 0.5-3 s, then faster per call), for constant inputs only: time-varying
        inputs are values in the graph, and gcc for every input set does not pay.
        Default: if the process asked for it (:func:`hfvctl.sim.integrate.prefer_jit`).

    Returns
    -------
    control.TimeResponseData
        As python-control's, plus ``solver_stats`` (the engine's figures; ``engine``
        says which ran: ``casadi-cvodes``, ``scipy`` or ``python-control``).
    """
    _process_kwargs(kwargs, _timeresp_aliases)
    T = _process_param("timepts", timepts, kwargs, _timeresp_aliases)
    U = _process_param("inputs", inputs, kwargs, _timeresp_aliases, sigval=0.)
    X0 = _process_param("initial_state", initial_state, kwargs, _timeresp_aliases, sigval=0.)
    return_x = _process_param("return_states", return_states, kwargs, _timeresp_aliases,
                              sigval=False)
    t_eval = _process_param("evaluation_times", evaluation_times, kwargs, _timeresp_aliases,
                            sigval="T")
    method = kwargs.pop("solve_ivp_method", None)
    if method is not None and kwargs.get("method") is not None:
        raise ValueError("ivp_method specified more than once")
    method = method if method is not None else kwargs.pop("method", None)
    if kwargs:
        raise TypeError("unrecognized keyword(s): ", str(kwargs))
    ivp = dict(solve_ivp_kwargs or {})
    reference = dict(timepts=T, inputs=U, initial_state=X0, params=params,
                     ignore_errors=ignore_errors, transpose=transpose, return_states=return_x,
                     squeeze=squeeze, solve_ivp_kwargs=solve_ivp_kwargs,
                     evaluation_times=t_eval)
    if method is not None:
        reference["solve_ivp_method"] = method

    if isinstance(sys, (list, tuple)):
        return TimeResponseList([
            input_output_response(s, T, U, X0, params, ignore_errors, transpose, return_x,
                                  squeeze, solve_ivp_kwargs, t_eval, rtol=rtol, atol=atol,
                                  jit=jit,
                                  **({"solve_ivp_method": method} if method else {}))
            for s in sys])
    if not isinstance(sys, ct.NonlinearIOSystem):
        raise TypeError("System of type ", type(sys), " not valid")

    def python_control(why: str):
        _warn(f"{why}: python-control's input_output_response ran it", 3)
        return _python_controls(sys, reference, rtol, atol)

    if sys.isdtime(strict=True):
        return python_control(f"{sys.name!r} is a discrete-time system")
    if t_eval is None:
        return python_control("evaluation_times=None asks for the solver's own steps")
    only = _ONLY_PYTHON_CONTROL & set(ivp)
    if only:
        return python_control(f"solve_ivp_kwargs {sorted(only)} need solve_ivp")
    ignored = set(ivp) - _HONOURED - _ONLY_PYTHON_CONTROL - {"t_eval"}
    if ignored:
        _warn(f"solve_ivp_kwargs {sorted(ignored)} are ignored by the compiled engine", 2)

    T = np.asarray(T, dtype=float) if T is not None else T
    T, U, X0, t_eval = _arguments(sys, T, U, X0, t_eval, ivp)
    settings = _settings(method if method is not None else ivp.get("method"), rtol, atol, ivp)
    a_tol = atol if atol is not None else ivp.get("atol", DEFAULT_ATOL)
    a_tol = np.broadcast_to(np.asarray(a_tol, dtype=float), (sys.nstates,)).copy() \
        if sys.nstates else None

    if sys.nstates == 0:
        return _static(sys, T, U, t_eval, params, transpose, return_x, squeeze, python_control)
    from hfvctl.sim.engine import compiled_run

    # python-control integrates from T[0]: samples before it are not reachable either way
    start = float(T[0])
    grid = t_eval if math.isclose(float(t_eval[0]), start, rel_tol=0, abs_tol=0) \
        else np.concatenate([[start], t_eval])
    if grid.size < 2:
        grid = np.array([start, start + max(float(T[-1]) - start, 1e-12)])
    run = compiled_run(sys, T, U, X0, grid, settings, params=params, atol=a_tol, jit=jit,
                       stacklevel=2)
    if run is None:  # the engine has said why, in one warning
        return _python_controls(sys, reference, rtol, atol)
    integ = run.integration
    keep = slice(grid.size - t_eval.size, None)
    t, x, y = integ.t[keep], integ.x[:, keep], run.outputs[:, keep]
    success = integ.status == "ok"
    message = None if success else f"integration failed: {integ.message}"
    if not success and not ignore_errors:
        raise RuntimeError(message)
    u = interpolate_inputs(T, U, t)
    resp = TimeResponseData(
        t, y, x, u, params=params, issiso=sys.issiso(),
        output_labels=sys.output_labels, input_labels=sys.input_labels,
        state_labels=sys.state_labels, sysname=sys.name,
        title="Input/output response for " + sys.name,
        transpose=transpose, return_x=return_x, squeeze=squeeze,
        success=success, message=message)
    resp.solver_stats = run.stats
    return resp


def _python_controls(sys, reference: dict, rtol, atol):
    """``control.input_output_response`` itself, on the call's own arguments."""
    resp = ct.input_output_response(sys, **_reference_args(reference, rtol, atol))
    resp.solver_stats = {"engine": "python-control"}
    return resp


def _reference_args(reference: dict, rtol, atol) -> dict:
    """python-control's own arguments, with the tolerances asked of us."""
    args = dict(reference)
    ivp = dict(args.get("solve_ivp_kwargs") or {})
    if rtol is not None:
        ivp["rtol"] = rtol
    if atol is not None:
        ivp["atol"] = atol
    args["solve_ivp_kwargs"] = ivp or None
    method = args.get("solve_ivp_method")
    if method is not None and method not in SCIPY_METHODS:
        args.pop("solve_ivp_method")  # a CVODE name: python-control's default solver
    if ivp.get("method") is not None and ivp["method"] not in SCIPY_METHODS:
        ivp.pop("method")
    return args


def _settings(method, rtol, atol, ivp) -> SolverSettings:
    method = DEFAULT_METHOD if method is None else method
    if method not in METHODS:
        raise ValueError(f"unknown solver method {method!r}; expected one of {METHODS}")
    rtol = rtol if rtol is not None else ivp.get("rtol", DEFAULT_RTOL)
    a = atol if atol is not None else ivp.get("atol", DEFAULT_ATOL)
    a_min = float(np.min(a)) if np.size(a) else DEFAULT_ATOL
    return SolverSettings(method, rtol=float(rtol), atol=a_min, atol_large=a_min,
                          max_step=float(ivp.get("max_step", math.inf)))


def _arguments(sys, T, U, X0, t_eval, ivp):
    """python-control's processing of the time points, inputs and initial state."""
    if T is None:
        raise ValueError("timepts must be given")
    T = np.atleast_1d(T)
    if T.ndim != 1 or T.size < 1:
        raise ValueError("Parameter `timepts`: must be a 1D array")
    if not np.all(np.isfinite(T)):
        raise ValueError("Parameter `timepts`: values must be finite")
    if T.size > 1 and np.any(np.diff(T) <= 0):  # solve_ivp's words, as python-control gives
        raise ValueError("Values in `t_eval` are not properly sorted.")
    if ivp.get("t_eval") is not None:
        if isinstance(t_eval, str) and t_eval == "T":
            t_eval = ivp.pop("t_eval")
        else:
            raise ValueError("t_eval specified more than once")
    if isinstance(t_eval, str) and t_eval == "T":
        t_eval = T
    t_eval = np.atleast_1d(np.asarray(t_eval, dtype=float))
    if np.any(np.diff(t_eval) <= 0):
        raise ValueError("Values in `t_eval` are not properly sorted.")
    if t_eval[0] < T[0] or t_eval[-1] > T[-1]:
        raise ValueError("Values in `t_eval` are not within `t_span`.")
    ntimepts = T.size
    if isinstance(U, (tuple, list)) and len(U) != ntimepts:
        elements = []
        for i, u in enumerate(U):
            u = np.array(u)
            if u.ndim == 0 or (u.ndim == 1 and u.shape[0] != T.shape[0]):
                u = np.outer(u, np.ones_like(T))
            elif (u.ndim == 1 and u.shape[0] == T.shape[0]) or \
                    (u.ndim == 2 and u.shape[1] == T.shape[0]):
                pass
            else:
                raise ValueError(f"Input element {i} has inconsistent shape")
            elements.append(u)
        U = np.vstack(elements)
    ninputs = sys.ninputs
    legal_shapes = [(ntimepts,), (1, ntimepts)] if ninputs is None or ninputs == 1 \
        else [(ninputs, ntimepts)]
    U = _check_convert_array(U, legal_shapes, "Parameter `U`: ", squeeze=False)
    U = np.asarray(U, dtype=float).reshape(-1, ntimepts)
    X0, _ = _process_vector_argument(X0, "X0", sys.nstates)
    X0 = np.asarray(X0, dtype=float)
    if not (np.all(np.isfinite(U)) and np.all(np.isfinite(X0))):
        raise ValueError("inputs and initial_state must be finite")
    return T, U, X0, t_eval


def _static(sys, T, U, t_eval, params, transpose, return_x, squeeze, python_control):
    """A system without states: its outputs at the samples, as python-control computes them."""
    from hfvctl.sim.tracing import UntraceableBlock, trace

    try:
        traced = trace(sys, params=params)
        p = traced.parameter_values(sys, params)
    except UntraceableBlock as exc:
        return python_control(str(exc))
    u = interpolate_inputs(T, U, t_eval)
    y = np.column_stack([traced.output(float(tk), np.zeros(0), u[:, k], p)
                         for k, tk in enumerate(t_eval)])
    return TimeResponseData(
        t_eval, y, None, u, issiso=sys.issiso(), output_labels=sys.output_labels,
        input_labels=sys.input_labels, title="Input/output response for " + sys.name,
        sysname=sys.name, transpose=transpose, return_x=return_x, squeeze=squeeze)
