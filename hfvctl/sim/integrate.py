"""Integrate a right-hand side on an output grid, with a terminal envelope root and progress.

One interface for every method, so the backends (:mod:`hfvctl.sim.scenarios`)
only build a problem and package the result. A problem is either a
:class:`CompiledProblem` (a loop traced into CasADi, :mod:`hfvctl.sim.tracing`)
or an :class:`OdeProblem` (Python callables: python-control's ``dynamics``).

``CVODE-Adams``, ``CVODE-BDF``
    On a :class:`CompiledProblem`: CasADi's CVODES with the graph's exact
    Jacobian, per-state absolute tolerances by scaling the state, one call
    per chunk of about 5 s of samples (Ctrl-C, progress and the envelope, on
    the output samples, are checked between chunks). A chunk that leaves the envelope or where
    CVODES fails is finished on the path below (scikit-sundae with a root
    function), so the crossing is located exactly and the history up to it
    is kept. On an :class:`OdeProblem`: SUNDIALS CVODE through scikit-sundae;
    the right-hand side writes into CVODE's array (``OdeProblem.rhs_into``),
    the Newton iteration uses CVODE's difference-quotient Jacobian, the
    envelope is a CVODE root function.
``LSODA``, ``BDF``, ``Radau``, ``RK45``, ``DOP853``, ``RK23``
    :func:`scipy.integrate.solve_ivp`, python-control's reference path; on a
    compiled problem the same CasADi function is called from Python (and
    gives the implicit ones its exact Jacobian), else the problem's
    finite-difference Jacobian (``OdeProblem.jac``); the envelope and Ctrl-C
    are terminal events, so an interrupted run keeps its samples.

If scikit-sundae cannot be imported, a CVODE method falls back to LSODA
with one :class:`SolverFallbackWarning`, and the stats say which method ran.

Examples
--------
>>> import numpy as np
>>> from hfvctl.sim.integrate import OdeProblem, SolverSettings, integrate
>>> decay = OdeProblem(rhs=lambda t, x: -x)
>>> out = integrate(decay, np.array([1.0]), np.linspace(0.0, 1.0, 11),
...                 SolverSettings("CVODE-Adams", rtol=1e-10))
>>> out.status, round(float(out.x[0, -1]), 8) == round(float(np.exp(-1.0)), 8)
('ok', True)
"""

from __future__ import annotations

import hashlib
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SolverSettings", "OdeProblem", "CompiledProblem", "Integration", "integrate",
           "prefer_jit", "METHODS",
           "CVODE_METHODS", "SCIPY_METHODS", "RTOL_RANGE", "LARGE_STATES", "cvode_available",
           "SolverFallbackWarning", "fd_jacobian"]

#: SUNDIALS CVODES methods (the compiled engine's integrators).
CVODE_METHODS = ("CVODE-Adams", "CVODE-BDF")
#: scipy.integrate.solve_ivp methods (the interconnect backend's).
SCIPY_METHODS = ("LSODA", "BDF", "Radau", "RK45", "DOP853", "RK23")
#: Every integration method a SolverSettings accepts.
METHODS = CVODE_METHODS + SCIPY_METHODS
_IMPLICIT = ("LSODA", "BDF", "Radau")
#: Closed-loop states measured in ft or ft/s: they get ``atol_large`` (SPEC 5.3).
LARGE_STATES = ("hfv_V", "hfv_h", "V_filter_V_ref", "V_filter_V_ref_dot", "h_filter_h_ref",
                "h_filter_h_ref_dot")
_EPS = float(np.finfo(float).eps)

#: rtol each method honours. solve_ivp raises anything below 100 ε to 100 ε
#: (with a UserWarning); SUNDIALS documents 1e-15 as its floor. Above 1e-3
#: no method resolves the loop (its flexible mode at 50 rad/s has ζ = 0.02):
#: e_V(200 s) is off by orders of magnitude, not by the tolerance.
RTOL_RANGE = {m: (100 * _EPS if m in SCIPY_METHODS else 1e-15, 1e-3) for m in METHODS}

# steps CVODE may take between two output samples before it gives up: the
# loop needs ~10 per 50 ms sample; a factor 1000 leaves room for bursts
_CVODE_MAX_STEPS_PER_SAMPLE = 10_000


class SolverFallbackWarning(UserWarning):
    """A requested solver is not installed; another one ran instead."""


def cvode_available() -> bool:
    """True if scikit-sundae (SUNDIALS CVODE) can be imported."""
    try:
        import sksundae.cvode  # noqa: F401
    except ImportError:
        return False
    return True


def _positive(owner: str, name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{owner}.{name} must be positive and finite, got {value!r}")
    return value


@dataclass(frozen=True)
class SolverSettings:
    """Integrator settings (SPEC 5.3: tens of thousands of steps per 200 s run)."""

    method: str = "CVODE-Adams"
    """One of :data:`METHODS`. CVODE-Adams is the default: on the six
    comparison runs it gives LSODA's numbers within 1e-3 relative (and its own
    at rtol 1e-10), with 4-33x fewer right-hand-side evaluations and in a
    fraction of the time (README, Performance; the 600 s limit-cycle runs are
    sensitive at the percent level for every method). LSODA stays one flag
    away; scipy's BDF crawls on the hysteresis case, whose |u̇| terms are not
    differentiable where the servo reverses; CVODE-BDF costs 2-4x Adams."""
    rtol: float = 1e-8
    """Relative tolerance, within :data:`RTOL_RANGE` of the method."""
    atol: float = 1e-10
    """Absolute tolerance of angle, rate, flexible, actuator and controller states."""
    atol_large: float = 1e-7
    """Absolute tolerance of the ft and ft/s states (V, h and their references)."""
    max_step: float = math.inf
    """Largest step [s]."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown solver method {self.method!r}; expected one of {METHODS}")
        for n in ("rtol", "atol", "atol_large"):
            _positive("SolverSettings", n, getattr(self, n))
        if self.max_step != math.inf:
            _positive("SolverSettings", "max_step", self.max_step)
        lo, hi = RTOL_RANGE[self.method]
        if not lo <= self.rtol <= hi:
            raise ValueError(f"rtol = {self.rtol:g} is outside [{lo:.3g}, {hi:g}], the range "
                             f"that {self.method} honours")

    def atol_for(self, state_labels: Sequence[str],
                 large: Sequence[str] = LARGE_STATES) -> np.ndarray:
        """Absolute tolerance per state: ``atol_large`` for the labels in ``large``."""
        return np.array([self.atol_large if lab in large else self.atol
                         for lab in state_labels])


def fd_jacobian(fun: Callable, vectorized: bool = False) -> Callable:
    """Forward-difference Jacobian of ``fun(t, x)`` with steps √ε·max(|x|, 1).

    scipy's own estimate grows its step without bound for a state that
    influences nothing (CATC's integrals, c = 0) until it overflows; this
    one keeps a fixed relative step. n + 1 evaluations (one call when
    ``fun`` is vectorised).
    """
    sqrt_eps = math.sqrt(_EPS)

    def jac(t, x):
        h = sqrt_eps * np.maximum(np.abs(x), 1.0)
        f0 = fun(t, x)
        if vectorized:
            return (fun(t, x[:, None] + np.diag(h)) - f0[:, None]) / h
        J = np.empty((x.size, x.size))
        for j in range(x.size):
            xp = x.copy()
            xp[j] += h[j]
            J[:, j] = (fun(t, xp) - f0) / h[j]
        return J

    return jac


@dataclass(frozen=True)
class OdeProblem:
    """x' = f(t, x), as the integrators need it."""

    rhs: Callable[[float, np.ndarray], np.ndarray]
    """``rhs(t, x)`` returns the derivative (``x`` of shape ``(n,)``, or
    ``(n, k)`` when ``vectorized``)."""
    rhs_into: Callable[[float, np.ndarray, np.ndarray], None] | None = None
    """``rhs_into(t, x, out)`` writes the derivative into ``out`` (CVODE's
    array: no allocation per call); built from ``rhs`` if not given."""
    jac: Callable[[float, np.ndarray], np.ndarray] | None = None
    """Jacobian for scipy's implicit methods (:func:`fd_jacobian` of ``rhs``
    if not given); evaluates ``rhs`` n + 1 times per call."""
    margin: Callable[[float, np.ndarray], float] | None = None
    """Envelope: the run stops where ``margin(t, x)`` falls through zero."""
    vectorized: bool = False
    """``rhs`` accepts ``(n, k)`` states."""


@dataclass
class Integration:
    """What an integration returns.

    ``t`` and ``x`` (shape ``(n, len(t))``) hold the output samples reached;
    a run stopped by the envelope, the solver or an interrupt ends at the
    last sample before it. ``status`` is ``ok``, ``event`` (the margin
    crossed zero at ``event = (t, x)``), ``failed`` or ``interrupted``.
    """

    t: np.ndarray
    x: np.ndarray
    status: str
    message: str
    event: tuple[float, np.ndarray] | None
    stats: dict = field(default_factory=dict)


def integrate(problem: OdeProblem | CompiledProblem, x0: np.ndarray, t_eval: np.ndarray,
              settings: SolverSettings, atol: np.ndarray | float | None = None,
              progress: Callable[[float, float], None] | None = None) -> Integration:
    """Integrate ``problem`` from ``x0`` at ``t_eval[0]`` and sample it at ``t_eval``.

    Parameters
    ----------
    problem : OdeProblem
    x0 : ndarray
        Initial state.
    t_eval : ndarray
        Output times, increasing; the horizon is ``t_eval[-1]``.
    settings : SolverSettings
    atol : ndarray or float, optional
        Absolute tolerance per state (``settings.atol`` if omitted).
    progress : callable, optional
        ``progress(t, t_final)``, called about once per wall-clock second.

    Returns
    -------
    Integration
        Histories and ``stats``: ``method`` (the one that ran), ``rhs_calls``
        (the solver's, without Jacobian evaluations), ``jacobians``,
        ``rhs_evaluations`` (all, Jacobians included), ``root_calls``,
        ``steps`` (``None`` where the library does not report it) and
        ``wall_time_s`` of the integration alone.
    """
    x0 = np.array(x0, dtype=float)
    t_eval = np.asarray(t_eval, dtype=float)
    if t_eval.ndim != 1 or t_eval.size < 2 or np.any(np.diff(t_eval) <= 0):
        raise ValueError("t_eval must be increasing with at least two samples")
    atol = settings.atol if atol is None else atol
    method = settings.method
    if method in CVODE_METHODS and not cvode_available():
        warnings.warn(f"scikit-sundae (SUNDIALS CVODE) is not installed: {method} falls back "
                      "to LSODA (pip install scikit-sundae)", SolverFallbackWarning,
                      stacklevel=2)
        method = "LSODA"
    start = time.perf_counter()
    with warnings.catch_warnings():
        # overflow while a diverging run leaves the envelope is reported as the event
        warnings.simplefilter("ignore", RuntimeWarning)
        if isinstance(problem, CompiledProblem) and method in CVODE_METHODS:
            out = _integrate_cvodes(problem, x0, t_eval, settings, method, atol, progress)
        else:
            if isinstance(problem, CompiledProblem):
                problem = problem.ode_problem()
            if method in CVODE_METHODS:
                out = _integrate_cvode(problem, x0, t_eval, settings, method, atol, progress)
            else:
                out = _integrate_scipy(problem, x0, t_eval, settings, method, atol, progress)
    out.stats["method"] = method
    out.stats["wall_time_s"] = time.perf_counter() - start
    return out


class _Progress:
    """Calls ``progress(t, t_final)`` at most once per wall-clock second."""

    def __init__(self, progress, t_final):
        self.progress, self.t_final = progress, t_final
        self.next = time.perf_counter() + 1.0

    def __call__(self, t):
        if self.progress is not None and time.perf_counter() >= self.next:
            self.next = time.perf_counter() + 1.0
            self.progress(float(t), self.t_final)


class _CtrlC:
    """While CVODE runs, Ctrl-C sets a flag instead of raising inside its C callbacks.

    A KeyboardInterrupt raised in a callback has to cross SUNDIALS' C stack;
    older scikit-sundae builds (1.1 on Python 3.10) crash on it. The flag is
    read after every output sample. Only the main thread can own SIGINT, and a
    handler someone else installed is left alone.
    """

    def __enter__(self):
        import signal
        import threading

        self.pressed, self.previous = False, None
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self.previous = signal.signal(signal.SIGINT, self._press)
        return self

    def _press(self, signum, frame):
        self.pressed = True

    def __exit__(self, *exc):
        import signal

        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False


def _integrate_cvode(problem, x0, t_eval, settings, method, atol, progress) -> Integration:
    from sksundae.cvode import CVODE

    rhsfn = problem.rhs_into
    if rhsfn is None:
        rhs = problem.rhs

        def rhsfn(t, x, out):
            out[:] = rhs(t, x)

    root_calls = [0]
    options = dict(method=method.split("-", 1)[1], rtol=settings.rtol,
                   atol=np.asarray(atol, dtype=float) if np.ndim(atol) else float(atol),
                   max_step=0.0 if settings.max_step == math.inf else settings.max_step,
                   max_num_steps=_CVODE_MAX_STEPS_PER_SAMPLE)
    if problem.margin is not None:
        margin = problem.margin

        def envelope(t, x, g):
            root_calls[0] += 1
            g[0] = margin(t, x)

        envelope.terminal = [True]
        envelope.direction = [-1]
        options.update(eventsfn=envelope, num_events=1)
    solver = CVODE(rhsfn, **options)
    t_final = float(t_eval[-1])
    xs = np.empty((t_eval.size, x0.size))
    xs[0] = x0
    report = _Progress(progress, t_final)
    status, message, event, k = "ok", "reached t_final", None, 1
    res = solver.init_step(float(t_eval[0]), x0)
    with _CtrlC() as ctrl_c:
        try:
            for k in range(1, t_eval.size):
                res = solver.step(float(t_eval[k]), "normal", t_final)
                if res.status == 2:  # the envelope root
                    status, message = "event", "envelope crossed"
                    event = (float(res.t), np.array(res.y))
                    break
                if res.status < 0:
                    status, message = "failed", res.message
                    break
                xs[k] = res.y
                report(t_eval[k])
                if ctrl_c.pressed:
                    k += 1
                    status, message = "interrupted", "interrupted"
                    break
            else:
                k = t_eval.size
        except KeyboardInterrupt:  # raised inside a callback (another SIGINT handler ran)
            status, message = "interrupted", "interrupted"
    n = x0.size
    stats = {"rhs_calls": int(res.nfev), "jacobians": int(res.njev),
             "rhs_evaluations": int(res.nfev) + int(res.njev) * n,
             "root_calls": root_calls[0], "steps": None, "engine": "scikit-sundae"}
    return Integration(t_eval[:k].copy(), xs[:k].T.copy(), status, message, event, stats)


def _integrate_scipy(problem, x0, t_eval, settings, method, atol, progress) -> Integration:
    from scipy.integrate import solve_ivp

    calls, jac_calls, root_calls, step_calls = [0], [0], [0], [0]
    rhs = problem.rhs

    def fun(t, x):
        calls[0] += 1
        return rhs(t, x)

    events = []
    if problem.margin is not None:
        margin = problem.margin

        def envelope(t, x):
            root_calls[0] += 1
            return margin(t, x)

        envelope.terminal = True
        envelope.direction = -1
        events.append(envelope)
    report = _Progress(progress, float(t_eval[-1]))

    def every_step(t, x):  # solve_ivp evaluates events once per step (and never roots this one)
        step_calls[0] += 1
        report(t)
        return 1.0

    events.append(every_step)
    kwargs = dict(rtol=max(settings.rtol, RTOL_RANGE[method][0]), atol=atol,
                  max_step=settings.max_step, events=events, t_eval=t_eval,
                  vectorized=problem.vectorized)
    if method in _IMPLICIT:
        jac = problem.jac if problem.jac is not None else fd_jacobian(rhs, problem.vectorized)

        def counted_jac(t, x):
            jac_calls[0] += 1
            return jac(t, x)

        kwargs["jac"] = counted_jac
    with _CtrlC() as ctrl_c:
        # Ctrl-C ends the run as a terminal event at the step it came in: the samples
        # reached so far are kept (raising through solve_ivp would lose them)
        seen_at = [math.inf]

        def interrupt(t, x):  # a step function of t, so that solve_ivp can root it
            if ctrl_c.pressed and seen_at[0] == math.inf:
                seen_at[0] = t
            return -1.0 if t >= seen_at[0] else 1.0

        interrupt.terminal = True
        events.append(interrupt)
        sol = solve_ivp(fun, (float(t_eval[0]), float(t_eval[-1])), x0, method=method,
                        **kwargs)
    status, message, event = "ok", "reached t_final", None
    if problem.margin is not None and sol.status == 1 and len(sol.t_events[0]):
        status, message = "event", "envelope crossed"
        event = (float(sol.t_events[0][0]), np.array(sol.y_events[0][0]))
    elif sol.status == 1 and len(sol.t_events[-1]):
        status, message = "interrupted", "interrupted"
    elif sol.status < 0:
        status, message = "failed", sol.message
    n = x0.size
    stats = {"rhs_calls": calls[0], "jacobians": jac_calls[0],
             "rhs_evaluations": calls[0] + jac_calls[0] * (n + 1),
             "root_calls": root_calls[0], "steps": max(step_calls[0] - 1, 0),
             "lu_decompositions": int(sol.nlu), "engine": "scipy"}
    return Integration(sol.t, sol.y, status, message, event, stats)


# --------------------------------------------------------------------------- compiled loops


def interpolate_inputs(T: np.ndarray, U: np.ndarray, t) -> np.ndarray:
    """Inputs ``U`` (columns on the grid ``T``) at the time ``t`` (or, as columns, at an array
    of times), linear exactly as :func:`control.input_output_response` interpolates and
    extrapolates."""
    if T.size == 1:
        return U[:, 0] if np.ndim(t) == 0 else np.repeat(U[:, :1], np.size(t), axis=1)
    if np.ndim(t) == 0:  # a right-hand side's call: the scalar path stays cheap
        k = min(max(int(np.searchsorted(T, t)), 1), T.size - 1)
    else:
        k = np.clip(np.searchsorted(T, t), 1, T.size - 1)
    w = (t - T[k - 1]) / (T[k] - T[k - 1])
    return U[:, k - 1] * (1.0 - w) + U[:, k] * w


@dataclass(frozen=True)
class CompiledProblem:
    """A traced system (:func:`hfvctl.sim.tracing.trace`) with this run's values.

    CVODE methods integrate it with CasADi's CVODES (exact Jacobian, the graph
    compiled once per structure); the scipy methods call the same compiled
    function from Python (:meth:`ode_problem`).
    """

    traced: object
    """:class:`hfvctl.sim.tracing.TracedSystem`."""
    params: np.ndarray
    """Its parameter vector (:func:`hfvctl.sim.tracing.parameter_values`)."""
    T: np.ndarray
    """Input grid times; inputs interpolate linearly on it (as python-control does)."""
    U: np.ndarray
    """Input values, shape ``(ninputs, T.size)``."""
    envelope_indices: tuple[int, int, int, int] | None = None
    """Positions of V, h, γ, θ in the state (:meth:`hfvctl.model.envelope.Envelope.indices`)."""
    envelope_bounds: tuple[float, ...] | None = None
    """:meth:`hfvctl.model.envelope.Envelope.bounds`."""
    jit: bool | None = None
    """Compile the graph to machine code (CasADi's JIT with gcc, ≈ 3 s per loop structure
    and process, then ≈ 1.8× faster per run): ``None`` = if the process asked for it
    (:func:`prefer_jit`: campaign workers and benchmarks do)."""

    @property
    def constant_inputs(self) -> bool:
        """The same inputs at every grid point (on any grid)."""
        return bool(np.all(self.U == self.U[:, :1]))

    def inputs_on(self, t: np.ndarray) -> np.ndarray:
        """Inputs at the times ``t`` (shape ``(ninputs, t.size)``), linear on the grid."""
        return np.array([np.interp(t, self.T, row) for row in self.U]).reshape(
            self.U.shape[0], np.size(t))

    def use_jit(self) -> bool:
        """Whether this run compiles its graph to machine code (see :attr:`jit`)."""
        if not self.constant_inputs:  # the inputs are in the graph: gcc for every input set
            return False
        return _JIT_PREFERRED[0] if self.jit is None else bool(self.jit)

    def inputs_at(self, t: float) -> np.ndarray:
        return interpolate_inputs(self.T, self.U, t)

    def ode_problem(self) -> OdeProblem:
        """The same function called from Python (scipy methods, scikit-sundae root location)."""
        from hfvctl.model.envelope import smallest_margin

        fns = _python_functions(self.traced)
        f, jac_fn = fns
        p = self.params

        def rhs(t, x):
            return np.asarray(f(t, x, self.inputs_at(t), p)).ravel()

        def rhs_into(t, x, out):
            out[:] = np.asarray(f(t, x, self.inputs_at(t), p)).ravel()

        def jac(t, x):
            return np.asarray(jac_fn(t, x, self.inputs_at(t), p))

        margin = None
        if self.envelope_indices is not None:
            idx, bounds = self.envelope_indices, self.envelope_bounds

            def margin(t, x):
                return smallest_margin(x, *idx, bounds)

        return OdeProblem(rhs=rhs, rhs_into=rhs_into, jac=jac, margin=margin)


_PYFUNCS: dict = {}


def _python_functions(traced):
    """ẋ and its exact Jacobian as CasADi functions with numpy in and out."""
    key = id(traced.function)
    # the value holds the function itself, so its id cannot be reused while cached
    if key not in _PYFUNCS or _PYFUNCS[key][0] is not traced.function:
        from hfvctl.sim.tracing import casadi_module

        ca = casadi_module()
        F = traced.function
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", traced.nstates)
        u = ca.SX.sym("u", F.size1_in(2))
        p = ca.SX.sym("p", F.size1_in(3))
        dx = F(t, x, u, p)[0]
        f = ca.Function("f", [t, x, u, p], [dx])
        J = ca.Function("J", [t, x, u, p], [ca.densify(ca.jacobian(dx, x))])
        if len(_PYFUNCS) > 64:  # systems traced for themselves (no structure key) pile up
            _PYFUNCS.clear()
        _PYFUNCS[key] = (F, _numpy_call(f), _numpy_call(J))
    return _PYFUNCS[key][1:]


def _numpy_call(fn):
    def call(*args):
        return fn(*args).full()

    return call


_JIT_PREFERRED = [False]


def prefer_jit(value: bool = True) -> None:
    """Let this process compile loops to machine code when it will run many of them.

    Campaign workers call it: gcc's few seconds per loop structure pay back after
    tens of runs; a single ``hfvctl simulate`` does not (README, Performance).
    """
    _JIT_PREFERRED[0] = bool(value)


# output samples per CasADi call: between calls hfvctl checks the envelope, Ctrl-C and
# progress; the restarts cost < 2 % of the steps (README, Performance)
_CHUNK_SECONDS = 5.0
#: Steps per output sample CasADi's CVODES may take inside a chunk before it gives up and
#: the chunk is finished on scikit-sundae's root path (which has the full
#: _CVODE_MAX_STEPS_PER_SAMPLE): a run that blows up between two samples otherwise spends
#: up to 10⁶ steps there (measured: 105 s for one diverging robust L = 20 % sample, against
#: ≈ 3 steps per sample on a nominal run and a few hundred on a chattering one).
_CASADI_MAX_STEPS_PER_SAMPLE = 200
_INTEGRATORS: dict = {}


def _grid_key(tau: np.ndarray) -> bytes:
    return np.round(tau, 12).tobytes()


def _build_integrator(problem: CompiledProblem, tau: np.ndarray, settings: SolverSettings,
                      method: str, scale: np.ndarray, abstol: float, constant: bool,
                      jit: bool = False):
    """CVODES over the relative grid ``tau`` (first point 0): ``F(x0=z0, p=[params, u, t0])``
    for constant inputs, else ``F(x0=z0, p=[params, t0])``.

    Time-varying inputs are a linear interpolant over the whole grid with its values in the
    graph (extrapolating as python-control does), in absolute time: every chunk of a run
    shares the integrator, and so does every run with the same inputs. (Grid and values as
    parameters of the interpolant would need no build per input set, but each right-hand
    side then copies them: 32 µs against 1.3 µs per evaluation on the 1000-point
    model-reference example, 3.5x slower runs; a build costs ≈ 5 ms.)
    """
    from hfvctl.sim.tracing import casadi_module

    ca = casadi_module()
    tr = problem.traced
    n, nu, npar = tr.nstates, problem.U.shape[0], tr.nparams
    tau_s = ca.SX.sym("tau")
    z = ca.SX.sym("z", n)
    P = ca.SX.sym("P", npar + (nu if constant else 0) + 1)
    t = P[-1] + tau_s
    S = ca.DM(scale)
    x = S * z
    if constant:
        u = P[npar:npar + nu]
    else:
        T = problem.T
        step = np.diff(T)
        # a uniform grid finds its interval by division, any other by binary search
        mode = "exact" if np.allclose(step, step[0], rtol=1e-12, atol=0) else "binary"
        interp = ca.interpolant("inputs", "linear", [T], problem.U.T.ravel(),
                                {"lookup_mode": [mode]})
        u = interp(t)
    dx, _ = tr.function(t, x, u, P[:npar])
    ode = dx / S
    if problem.envelope_indices is not None:
        from hfvctl.model.envelope import margins

        # outside the envelope the state is frozen: what follows a crossing is thrown away
        # (the samples after it are integrated again on the root path), and a vehicle that
        # has left it must not cost CVODES thousands of steps through its blow-up
        inside = ca.mmin(ca.vertcat(*margins(x, *problem.envelope_indices,
                                             problem.envelope_bounds))) >= 0
        ode = ca.if_else(inside, ode, ca.DM.zeros(n))
    dae = {"t": tau_s, "x": z, "p": P, "ode": ode}
    opts = {"reltol": settings.rtol, "abstol": abstol,
            "max_num_steps": _CASADI_MAX_STEPS_PER_SAMPLE * (tau.size - 1),
            "linear_multistep_method": method.split("-", 1)[1].lower(),
            # dense LAPACK LU: 35 % fewer steps than CasADi's default sparse LU here
            # (8 796 against 13 419 on the hysteresis AATC run, same results to 1e-9)
            "linear_solver": "lapacklu", "print_stats": False,
            "disable_internal_warnings": True}
    if settings.max_step != math.inf:
        opts["max_step_size"] = settings.max_step
    if jit:
        return _jit_build(lambda o: ca.integrator("cvodes_loop", "cvodes", dae, 0.0,
                                                  list(tau[1:]), o), opts)
    return ca.integrator("cvodes_loop", "cvodes", dae, 0.0, list(tau[1:]), opts)


_JIT_FOLDER: list = []


def _jit_build(make, opts: dict):
    """``make(opts)`` with CasADi's JIT, its files in this process's own temporary folder."""
    import atexit
    import os
    import shutil
    import tempfile

    if not _JIT_FOLDER:
        _JIT_FOLDER.append(tempfile.mkdtemp(prefix="hfvctl_jit_"))
        atexit.register(shutil.rmtree, _JIT_FOLDER[0], True)
    folder = _JIT_FOLDER[0]
    cwd = os.getcwd()
    try:
        os.chdir(folder)  # casadi writes the generated source into the working directory
        return make({**opts, "jit": True, "compiler": "shell", "jit_cleanup": False,
                     "jit_options": {"flags": ["-O2", "-ffp-contract=off"],
                                     "directory": folder + os.sep, "cleanup": False}})
    finally:
        os.chdir(cwd)


_BAKED: dict = {}  # integrators holding one run's inputs: a few, most recent kept


def _integrator(problem, tau, settings, method, scale, abstol, jit, constant):
    inputs = problem.U.shape[0] if constant else hashlib.sha256(
        problem.T.tobytes() + problem.U.tobytes()).hexdigest()
    key = (problem.traced.key, _grid_key(tau), settings, method, scale.tobytes(), abstol,
           problem.envelope_indices, problem.envelope_bounds, inputs, jit)
    cache = _INTEGRATORS if constant else _BAKED
    function = problem.traced.function
    # the key names a structure; the function it was built from must be this run's too (a
    # system traced again under its key, hfvctl.sim.tracing.forget_trace, is another one)
    if problem.traced.key is not None and key in cache and cache[key][0] is function:
        return cache[key][1]
    F = _build_integrator(problem, tau, settings, method, scale, abstol, constant, jit)
    if problem.traced.key is not None:
        if len(cache) > (256 if constant else 8):
            cache.pop(next(iter(cache)))
        cache[key] = (function, F)
    return F


def _chunks(t_eval: np.ndarray) -> list[tuple[int, int]]:
    """Sample index ranges [i0, i1] per CasADi call, about _CHUNK_SECONDS each.

    Chunks of equal length share one integrator (and one JIT build): the length
    divides the number of intervals where a divisor near the target exists.
    """
    dt = float(np.median(np.diff(t_eval))) if t_eval.size > 1 else 1.0
    intervals = t_eval.size - 1
    target = max(1, int(round(_CHUNK_SECONDS / dt)))
    k = next((d for d in range(target, max(1, target // 2) - 1, -1) if intervals % d == 0),
             target)
    bounds = list(range(0, intervals, k)) + [intervals]
    return list(zip(bounds[:-1], bounds[1:]))


def _integrate_cvodes(problem: CompiledProblem, x0, t_eval, settings, method, atol,
                      progress) -> Integration:
    """CasADi CVODES per chunk of samples; the envelope and failures finish on scikit-sundae.

    The envelope is checked on the output samples (a root function inside CasADi's
    CVODES is experimental, and a quadrature of the negative margin cost 40 % of the
    integration): the interval after the last sample inside is integrated again on
    scikit-sundae's root path, which locates the crossing exactly. An excursion that
    begins and ends between two output samples is therefore not seen.
    """
    n = x0.size
    atol = np.broadcast_to(np.asarray(atol, dtype=float), (n,)).copy()
    abstol = float(np.min(atol))
    # CasADi's CVODES takes one abstol: integrate z = x / S, S_i = atol_i / abstol (the same
    # weighted error norm as per-state tolerances)
    scale = atol / abstol
    constant = problem.constant_inputs
    zs = np.empty((t_eval.size, n))  # the scaled states CVODES integrates, one row a sample
    zs[0] = x0 / scale
    report = _Progress(progress, float(t_eval[-1]))
    stats = {"rhs_calls": 0, "jacobians": 0, "steps": 0, "root_calls": 0, "chunks": 0,
             "fallback_samples": 0, "engine": "casadi-cvodes", "cvodes_s": 0.0}
    status, message, event, k_done = "ok", "reached t_final", None, 0
    P = np.concatenate([problem.params, problem.U[:, 0] if constant else [], [0.0]])
    chunks = _chunks(t_eval)
    full = chunks[0][1] - chunks[0][0]
    jit = problem.use_jit()
    stats["jit"] = jit
    dt = float(t_eval[1] - t_eval[0])
    # one test of the whole grid: on a uniform one every full chunk is the same integrator
    uniform = bool(np.allclose(np.diff(t_eval), dt, rtol=0,
                               atol=1e-9 * max(1.0, full * dt) / max(full, 1)))
    canonical = np.arange(full + 1) * dt
    F_full = F_last = trigger = None
    z0 = np.empty(n)
    env = problem.envelope_indices
    with _CtrlC() as ctrl_c, np.errstate(invalid="ignore", over="ignore"):
        for i0, i1 in chunks:
            t0 = float(t_eval[i0])
            if uniform and i1 - i0 == full:
                if F_full is None:
                    F_full = _integrator(problem, canonical, settings, method, scale, abstol,
                                         jit, constant)
                F = F_full
            else:
                F = _integrator(problem, t_eval[i0:i1 + 1] - t0, settings, method, scale,
                                abstol, jit and uniform, constant)
            P[-1] = t0
            crossed_at = None
            if F is not F_last:  # CasADi reads and writes numpy memory: no copy per element
                F_last = F
                buffer, trigger = F.buffer()
                buffer.set_arg(0, memoryview(z0))  # (x0, z0, p, ...): updated in place
                buffer.set_arg(2, memoryview(P))
            z0[:] = zs[i0]
            # CasADi's column-major (n, samples) result is zs's row-major block: in place
            Z = zs[i0 + 1:i1 + 1]
            buffer.set_res(0, memoryview(Z))
            try:
                t_call = time.perf_counter()
                trigger()
                stats["cvodes_s"] += time.perf_counter() - t_call
                st = buffer.stats()
                stats["chunks"] += 1
                stats["rhs_calls"] += int(st.get("nfevals", 0))
                stats["jacobians"] += int(st.get("nlinsetups", 0))
                stats["steps"] += int(st.get("nsteps", 0))
                # outside the envelope (or on NaN) the state is frozen, so a chunk that
                # left it ends outside: only then are its samples scanned for the first one
                # outside; without an envelope every sample is tested for finiteness
                if not (_last_inside(Z[-1], scale, env, problem.envelope_bounds)
                        if env is not None else np.isfinite(Z).all()):
                    X = Z * scale
                    bad = ~np.isfinite(X).all(axis=1)
                    if env is not None:
                        bad |= ~_inside(X.T, env, problem.envelope_bounds)
                    crossed_at = int(np.argmax(bad))  # first sample after the excursion
            except RuntimeError:  # CVODES gave up inside this chunk: locate it on the root path
                crossed_at = 0
            if crossed_at is not None:
                j0 = i0 + crossed_at
                sub = _integrate_cvode(problem.ode_problem(), zs[j0] * scale,
                                       t_eval[j0:i1 + 1], settings, method, atol, None)
                stats["fallback_samples"] += int(sub.t.size)
                stats["root_calls"] += sub.stats.get("root_calls", 0)
                stats["rhs_calls"] += sub.stats.get("rhs_calls", 0)
                zs[j0:j0 + sub.t.size] = sub.x.T / scale
                if sub.status != "ok":
                    status, message, event = sub.status, sub.message, sub.event
                    k_done = j0 + sub.t.size
                    break
            k_done = i1 + 1
            report(t_eval[i1])
            if ctrl_c.pressed:
                status, message = "interrupted", "interrupted"
                break
    stats["rhs_evaluations"] = stats["rhs_calls"] + stats["jacobians"] * n
    xs = zs[:k_done].T * scale[:, None]
    if k_done:
        xs[:, 0] = x0  # exactly the initial state, not its scaled round trip
    return Integration(t_eval[:k_done].copy(), xs, status, message, event, stats)


def _last_inside(z, scale, env, bounds) -> bool:
    """The scaled state ``z`` finite and inside the envelope (a chunk's last sample).

    Python floats: once per chunk, numpy's per-call overhead is the cost.
    """
    if not math.isfinite(float(np.dot(z, z))):  # any NaN or inf (or |z| near overflow)
        return False
    iV, ih, ig, it = env
    alpha_max, V_min, V_max, h_min, h_max = bounds
    V, h = float(z[iV]) * scale[iV], float(z[ih]) * scale[ih]
    alpha = float(z[it]) * scale[it] - float(z[ig]) * scale[ig]
    return abs(alpha) <= alpha_max and V_min <= V <= V_max and h_min <= h <= h_max


def _inside(x, env, bounds) -> bool | np.ndarray:
    """Inside the envelope (every margin ≥ 0, False on NaN), per column of ``x``."""
    from hfvctl.model.envelope import margins

    low = margins(x, *env, bounds)
    inside = low[0] >= 0.0
    for m in low[1:]:
        inside = inside & (m >= 0.0)
    return inside
