"""The paper's scenarios and running them, with divergence detection.

A :class:`Scenario` is a typed description of one run (actuator case,
controller, preset, horizon, commands, solver). :func:`run` integrates it on
one of two backends that share every equation:

``interconnect``
    the python-control model, :func:`control.input_output_response` on the
    system of :func:`hfvctl.closedloop.build_closed_loop`;
``fast``
    the same blocks fused into one right-hand side (:mod:`hfvctl.fast`).

Both return a :class:`SimulationResult`. A run that leaves the physical
envelope (:class:`Envelope`) or whose solver fails stops there and says when
and which signal; its time histories up to that point are kept.

Examples
--------
>>> from hfvctl.scenarios import Scenario, run
>>> res = run(Scenario(case="ideal", t_final=2.0))
>>> res.status, round(float(res.t[-1]), 1)
('ok', 2.0)
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.integrate import solve_ivp

from hfvctl.actuators import ACTUATOR_CASES
from hfvctl.closedloop import ClosedLoopSpec
from hfvctl.controllers import CONTROLLERS, PRESETS, ControllerParams
from hfvctl.params import HFVParams

__all__ = ["SolverSettings", "Envelope", "Scenario", "SimulationResult", "run", "BACKENDS",
           "METHODS", "SimulationDiverged"]

BACKENDS = ("interconnect", "fast")
METHODS = ("BDF", "LSODA", "Radau", "RK45", "DOP853", "RK23")
# states measured in ft or ft/s get the looser absolute tolerance (SPEC 5.3)
_LARGE_STATES = ("hfv_V", "hfv_h", "V_filter_V_ref", "V_filter_V_ref_dot", "h_filter_h_ref",
                 "h_filter_h_ref_dot")


def _positive(owner: str, name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{owner}.{name} must be positive and finite, got {value!r}")
    return value


@dataclass(frozen=True)
class SolverSettings:
    """Integrator settings (SPEC 5.3: the loop is stiff; use an implicit method)."""

    method: str = "LSODA"
    """A :func:`scipy.integrate.solve_ivp` method. LSODA is the default: it
    gives the same numbers as BDF (to < 0.1 % in e_V(200 s)) in about half
    the time, and BDF crawls on the hysteresis case, whose |u̇| terms are not
    differentiable where the servo reverses."""
    rtol: float = 1e-8
    """Relative tolerance."""
    atol: float = 1e-10
    """Absolute tolerance of angle, rate, flexible, actuator and controller states."""
    atol_large: float = 1e-7
    """Absolute tolerance of the ft and ft/s states (V, h and their references)."""
    max_step: float = math.inf
    """Largest step [s]."""

    def atol_for(self, state_labels) -> np.ndarray:
        """Absolute tolerance per state of a closed loop (labels as ``interconnect`` names them)."""
        return np.array([self.atol_large if lab in _LARGE_STATES else self.atol
                         for lab in state_labels])

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown solver method {self.method!r}; expected one of {METHODS}")
        for n in ("rtol", "atol", "atol_large", "max_step"):
            v = getattr(self, n)
            if n == "max_step" and v == math.inf:
                continue
            _positive("SolverSettings", n, v)


@dataclass(frozen=True)
class Envelope:
    """Physical envelope; leaving it ends a run as diverged."""

    alpha_max_deg: float = 20.0
    """Largest |α| [deg]."""
    V_min: float = 3000.0
    """Lowest airspeed [ft/s]."""
    V_max: float = 15000.0
    """Highest airspeed [ft/s]."""
    h_min: float = 0.0
    """Lowest altitude [ft]."""
    h_max: float = 200000.0
    """Highest altitude [ft]."""


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run.

    Attributes
    ----------
    case : str
        Actuators: ``ideal``, ``deadzone`` (Case 1) or ``hysteresis`` (Case 2).
    controller : str
        ``aatc`` or ``catc`` (SPEC 5.2: same law, constant ι = 0.1, c = 0).
    preset : str
        ``paper``, ``tuned`` or ``tuned_floor``.
    t_final : float
        Horizon [s].
    V_c, h_c : float
        Commands, stepped at t = 0 [ft/s, ft].
    V0, h0 : float
        Initial trim condition [ft/s, ft].
    d_V, d_gamma, d_Q : float
        Constant additive plant disturbances [ft/s², rad/s, rad/s²].
    solver : SolverSettings
    sample_rate : float
        Output samples per second [Hz].
    params : HFVParams
        Plant parameters.
    design : ControllerParams, optional
        Custom controller design (replaces the preset).
    envelope : Envelope
    servo_tau : float
        Servo time constant of the hysteresis actuators [s]; results change
        by < 0.5 % for τ from 0.02 to 0.1 s (SPEC 5.3, measured by
        ``analysis/solver_sensitivity.py``).
    """

    case: str = "ideal"
    controller: str = "aatc"
    preset: str = "tuned"
    t_final: float = 200.0
    V_c: float = 8000.0
    h_c: float = 86000.0
    V0: float = 7700.0
    h0: float = 85000.0
    d_V: float = 0.0
    d_gamma: float = 0.0
    d_Q: float = 0.0
    solver: SolverSettings = field(default_factory=SolverSettings)
    sample_rate: float = 20.0
    params: HFVParams = field(default_factory=HFVParams)
    design: ControllerParams | None = None
    envelope: Envelope = field(default_factory=Envelope)
    servo_tau: float = 0.03

    def __post_init__(self) -> None:
        if self.case not in ACTUATOR_CASES:
            raise ValueError(f"unknown case {self.case!r}; expected one of {ACTUATOR_CASES}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; expected one of "
                             f"{CONTROLLERS}")
        if self.design is None and self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; expected one of "
                             f"{tuple(PRESETS)}")
        _positive("Scenario", "t_final", self.t_final)
        _positive("Scenario", "sample_rate", self.sample_rate)
        _positive("Scenario", "V_c", self.V_c)
        _positive("Scenario", "V0", self.V0)
        _positive("Scenario", "servo_tau", self.servo_tau)
        for n in ("h_c", "h0", "d_V", "d_gamma", "d_Q"):
            v = getattr(self, n)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Scenario.{n} must be a finite number, got {v!r}")

    @property
    def inputs(self) -> tuple[float, float, float, float, float]:
        """Constant external inputs ``(V_c, h_c, d_V, d_gamma, d_Q)``."""
        return (self.V_c, self.h_c, self.d_V, self.d_gamma, self.d_Q)

    def closed_loop(self) -> ClosedLoopSpec:
        """The closed loop this scenario runs."""
        return ClosedLoopSpec(self.controller, self.case, self.preset, self.params, self.design,
                              self.V0, self.h0, servo_tau=self.servo_tau)

    def replace(self, **changes) -> Scenario:
        """Copy with fields changed."""
        return dataclasses.replace(self, **changes)

    def label(self) -> str:
        """Short label, e.g. ``hysteresis/aatc/tuned``."""
        return f"{self.case}/{self.controller}/{self.preset if self.design is None else 'custom'}"


class SimulationDiverged(RuntimeError):
    """Raised by :meth:`SimulationResult.raise_if_diverged`."""


@dataclass
class SimulationResult:
    """Time histories of a run and how it ended.

    ``status`` is ``ok``, ``diverged`` (left the envelope) or ``failed``
    (the solver gave up). For a run that did not finish, ``t`` and the
    signals stop at the last sample before the event, and ``diverged_at``
    and ``diverged_signal`` say when and what.
    """

    scenario: Scenario
    backend: str
    t: np.ndarray
    outputs: np.ndarray
    output_labels: tuple[str, ...]
    states: np.ndarray
    state_labels: tuple[str, ...]
    status: str
    message: str
    diverged_at: float | None
    diverged_signal: str | None
    solver_stats: dict[str, float]
    wall_time: float

    def __getitem__(self, name: str) -> np.ndarray:
        """A signal by name: an output (e.g. ``e_V``) or a state label."""
        if name in self.output_labels:
            return self.outputs[self.output_labels.index(name)]
        if name in self.state_labels:
            return self.states[self.state_labels.index(name)]
        raise KeyError(f"no signal {name!r} in this result")

    @property
    def ok(self) -> bool:
        """True if the run reached its horizon."""
        return self.status == "ok"

    def raise_if_diverged(self) -> SimulationResult:
        """Raise :class:`SimulationDiverged` unless the run finished."""
        if not self.ok:
            raise SimulationDiverged(self.message)
        return self


class _Events:
    """Terminal envelope events on the state vector, recording which fired."""

    def __init__(self, labels, envelope: Envelope, progress=None, t_final=1.0):
        idx = {lab: k for k, lab in enumerate(labels)}
        iV, ih = idx["hfv_V"], idx["hfv_h"]
        ig, it = idx["hfv_gamma"], idx["hfv_theta"]
        amax = math.radians(envelope.alpha_max_deg)
        self.checks = [
            ("alpha", lambda x: amax - abs(x[it] - x[ig]),
             lambda x: f"|alpha| reached {abs(math.degrees(x[it] - x[ig])):.3g} deg, "
                       f"envelope ±{envelope.alpha_max_deg:g} deg"),
            ("V", lambda x: x[iV] - envelope.V_min,
             lambda x: f"V = {x[iV]:.6g} ft/s below {envelope.V_min:g} ft/s"),
            ("V", lambda x: envelope.V_max - x[iV],
             lambda x: f"V = {x[iV]:.6g} ft/s above {envelope.V_max:g} ft/s"),
            ("h", lambda x: x[ih] - envelope.h_min,
             lambda x: f"h = {x[ih]:.6g} ft below {envelope.h_min:g} ft"),
            ("h", lambda x: envelope.h_max - x[ih],
             lambda x: f"h = {x[ih]:.6g} ft above {envelope.h_max:g} ft"),
        ]
        self.labels = labels
        self.last = None  # (t, x) of the latest evaluation that was outside
        self.progress = progress
        self.t_final = t_final
        self._next_report = time.perf_counter() + 1.0

    def margins(self, x) -> list[float]:
        """Distance of ``x`` to each envelope bound (negative outside)."""
        return [float(g(x)) for _, g, _ in self.checks]

    def functions(self):
        # one event, the smallest margin: the solver evaluates events every
        # step, and describe() finds the bound that was crossed afterwards
        def envelope(t, x):
            value = min(self.margins(x)) if np.all(np.isfinite(x)) else -1.0
            if value <= 0.0:
                self.last = (t, np.array(x))
            return value
        envelope.terminal = True
        envelope.direction = -1
        funcs = [envelope]
        if self.progress is not None:
            def report(t, x):
                now = time.perf_counter()
                if now >= self._next_report:
                    self._next_report = now + 1.0
                    self.progress(t, self.t_final)
                return 1.0
            funcs.append(report)
        return funcs

    def describe(self) -> tuple[float, str, str]:
        t, x = self.last
        if not np.all(np.isfinite(x)):
            bad = [lab for lab, v in zip(self.labels, x) if not np.isfinite(v)]
            return t, bad[0], f"{bad[0]} not finite"
        name, _, text = self.checks[int(np.argmin(self.margins(x)))]
        return t, name, text(x)


def _fd_jacobian(fun: Callable, vectorized: bool) -> Callable:
    """Forward-difference Jacobian with steps √ε·max(|x|, 1).

    scipy's own estimate grows its step without bound for a state that
    influences nothing (CATC's integrals, c = 0) until it overflows; this
    one keeps a fixed relative step. Same cost: n + 1 evaluations (one
    call when ``fun`` is vectorised).
    """
    sqrt_eps = math.sqrt(np.finfo(float).eps)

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


def _counted(func: Callable, counter: list[int]) -> Callable:
    def wrapped(*args):
        counter[0] += 1
        return func(*args)
    return wrapped


def run(scenario: Scenario, backend: str = "fast",
        progress: Callable[[float, float], None] | None = None,
        engine: str = "auto") -> SimulationResult:
    """Integrate ``scenario`` on ``backend`` (``fast`` or ``interconnect``).

    Parameters
    ----------
    scenario : Scenario
    backend : str
        ``fast`` (fused right-hand side) or ``interconnect``
        (:func:`control.input_output_response`).
    progress : callable, optional
        Called as ``progress(t, t_final)`` about once per wall-clock second.
    engine : str
        Fast backend only: ``numpy``, ``numba`` or ``auto`` (:func:`hfvctl.fast.fuse`).

    Returns
    -------
    SimulationResult
        ``status`` tells whether the run reached the horizon; a run that
        diverged keeps its history up to the event.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    start = time.perf_counter()
    spec = scenario.closed_loop()
    sys = spec.build()
    labels = tuple(sys.state_labels)
    x0 = spec.initial_state(sys)
    dt = 1.0 / scenario.sample_rate
    t_eval = np.arange(0.0, scenario.t_final + 0.5 * dt, dt)
    t_eval[-1] = min(t_eval[-1], scenario.t_final)
    s = scenario.solver
    events = _Events(labels, scenario.envelope, progress, scenario.t_final)
    kwargs = dict(rtol=s.rtol, atol=s.atol_for(labels), max_step=s.max_step,
                  events=events.functions())
    # constant inputs on python-control's grid; both backends interpolate it alike
    T_in = np.array([0.0, scenario.t_final])
    U = np.tile(np.array(scenario.inputs, dtype=float)[:, None], (1, 2))
    jac_calls = [0]

    if backend == "interconnect":
        calls = [0]
        rhs = sys._rhs

        def counted_rhs(t, x, u):
            calls[0] += 1
            return rhs(t, x, u)

        sys._rhs = counted_rhs  # this instance only: counts the solver's calls

        def fun(t, x):  # the input as input_output_response interpolates it
            w = (t - T_in[0]) / (T_in[1] - T_in[0])
            return sys._rhs(t, x, U[:, 0] * (1.0 - w) + U[:, 1] * w)

        if s.method in ("BDF", "Radau", "LSODA"):
            kwargs["jac"] = _counted(_fd_jacobian(fun, vectorized=False), jac_calls)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            resp = ct.input_output_response(
                sys, T_in, U, x0, t_eval=t_eval, solve_ivp_method=s.method,
                solve_ivp_kwargs=kwargs, ignore_errors=True, return_x=True)
        t, y, x = np.asarray(resp.time), np.asarray(resp.outputs), np.asarray(resp.states)
        success, message = resp.success, resp.message
        # the FD Jacobian's n + 1 evaluations go through _rhs too
        stats = {"nfev": calls[0] - jac_calls[0] * (len(x0) + 1), "njev": jac_calls[0]}
        out_labels = tuple(sys.output_labels)
    else:
        from hfvctl.fast import fuse

        loop = fuse(spec, (T_in, U), engine)
        calls = [0]

        def fun(t, x):
            calls[0] += 1
            return loop.rhs(t, x)

        if s.method in ("BDF", "Radau", "LSODA"):
            kwargs["jac"] = _counted(loop.jac, jac_calls)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sol = solve_ivp(fun, (0.0, scenario.t_final), x0, method=s.method, t_eval=t_eval,
                            vectorized=loop.vectorized, **kwargs)
        t, x = sol.t, sol.y
        y = loop.outputs(t, x) if t.size else np.zeros((len(loop.output_labels), 0))
        success, message = sol.status >= 0, sol.message
        stats = {"nfev": calls[0], "njev": jac_calls[0], "nlu": int(sol.nlu),
                 "engine": loop.engine}
        out_labels = loop.output_labels

    stats["rhs_evaluations"] = stats["nfev"] + stats["njev"] * (len(x0) + 1)
    finite = np.all(np.isfinite(y), axis=0) & np.all(np.isfinite(x), axis=0)
    if not np.all(finite):  # never hand back non-finite samples as results
        keep = int(np.argmin(finite))
        t, y, x = t[:keep], y[:, :keep], x[:, :keep]
    status, diverged_at, diverged_signal = "ok", None, None
    if events.last is not None and (not t.size or t[-1] < scenario.t_final):
        diverged_at, diverged_signal, text = events.describe()
        status = "diverged"
        message = f"diverged at t = {diverged_at:.3f} s ({text})"
    elif not success or not t.size or t[-1] < scenario.t_final - 1e-9:
        status = "failed"
        t_end = float(t[-1]) if t.size else 0.0
        diverged_at = t_end
        diverged_signal = "solver"
        message = f"diverged at t = {t_end:.3f} s (solver failed: {message})"
    else:
        message = "reached t_final"
    wall = time.perf_counter() - start
    return SimulationResult(scenario, backend, t, y, out_labels, x, labels, status, message,
                            diverged_at, diverged_signal, stats, wall)
