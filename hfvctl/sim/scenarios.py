"""The paper's scenarios and running them, with divergence detection.

A :class:`Scenario` is a typed description of one run (actuator case,
controller, preset, horizon, commands, solver). :func:`run` integrates the
system that :meth:`hfvctl.loop.closedloop.ClosedLoopSpec.build` returns, on one of
two backends:

``compiled`` (default)
    that system traced into one CasADi function (:mod:`hfvctl.sim.tracing`;
    built once per loop structure, run-to-run values are parameters) and
    integrated by CasADi's CVODES with its exact Jacobian; the scipy methods
    call the same compiled function. A loop with a block that does not trace
    runs on ``interconnect`` instead, with one :class:`UntraceableWarning`.
``interconnect``
    python-control's own ``dynamics`` of that system (scikit-sundae CVODE or
    :func:`scipy.integrate.solve_ivp`): the reference path, for any block.

``fast`` is accepted as the old name of ``compiled``. Both return a
:class:`SimulationResult`. A run that leaves the physical envelope
(:class:`Envelope`) or whose solver fails stops there and says when and
which signal; its time histories up to that point are kept.

Examples
--------
>>> from hfvctl.sim.scenarios import Scenario, run
>>> res = run(Scenario(case="ideal", t_final=2.0))
>>> res.status, round(float(res.t[-1]), 1)
('ok', 2.0)
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import control as ct
import numpy as np

from hfvctl.blocks.actuators import ACTUATOR_CASES
from hfvctl.blocks.controllers import CONTROLLERS as PRESET_CONTROLLERS
from hfvctl.blocks.controllers import PRESETS, ControllerParams
from hfvctl.loop.closedloop import BUILTIN_CONTROLLERS, ClosedLoopSpec, check_controller_kwargs
from hfvctl.model.envelope import Envelope
from hfvctl.model.params import HFVParams
from hfvctl.model.trim import NoTrimError
from hfvctl.sim.disturbances import Disturbances
from hfvctl.sim.integrate import (
    METHODS,
    Integration,
    OdeProblem,
    SolverSettings,
    _positive,
    fd_jacobian,
    integrate,
    interpolate_inputs,
)
from hfvctl.sim.tracing import UntraceableWarning

__all__ = ["SolverSettings", "Envelope", "Scenario", "SimulationResult", "run", "BACKENDS",
           "METHODS", "SimulationDiverged", "UntraceableWarning", "MAX_SAMPLES"]

#: ``compiled``: traced into CasADi, CVODES; ``interconnect``: python-control and scipy.
BACKENDS = ("compiled", "interconnect")
#: Old backend names still accepted, and what they mean now.
BACKEND_ALIASES = {"fast": "compiled"}




#: Most output samples (t_final × sample_rate) a run may hold: each costs 536 bytes (t, 27
#: states and 38 outputs as float64), so 2e6 samples are about 1 GB before any metric.
MAX_SAMPLES = 2_000_000


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run.

    Attributes
    ----------
    case : str
        Actuators: ``ideal``, ``deadzone`` (Case 1) or ``hysteresis`` (Case 2).
    controller : str or system or callable
        ``aatc``, ``catc`` (SPEC 5.2: same law, constant ι = 0.1, c = 0),
        ``lqr`` (:mod:`hfvctl.blocks.lqr`), or a block of your own
        (:class:`~hfvctl.loop.closedloop.ClosedLoopSpec`): a python-control system,
        a factory ``f(design_params, design_trim)``, or ``"MODULE:FUNCTION"``
        (the form that crosses process boundaries and scenario files). Runs
        with anything but AATC / CATC use the interconnect backend.
    preset : str or ControllerParams
        A name in :data:`~hfvctl.blocks.controllers.PRESETS` (``paper``, ``tuned``,
        ``tuned_floor``, ``robust``) or a design of your own used as a preset
        (e.g. :func:`~hfvctl.blocks.controllers.load_preset`): ``catc`` runs
        :func:`~hfvctl.blocks.controllers.catc` of it, as for the named ones.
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
        The vehicle (truth): the parameters the plant integrates; it starts
        trimmed under them at (V0, h0).
    design : ControllerParams, optional
        Custom controller design (replaces the preset).
    envelope : Envelope
    servo_tau : float
        Servo time constant of the hysteresis actuators [s]; results change
        by < 0.5 % for τ from 0.02 to 0.1 s (SPEC 5.3, measured by
        ``analysis/solver_sensitivity.py``).
    design_params : HFVParams, optional
        The controller's design model (gain signs, trim feed-forward; SPEC 9).
        ``None``: the vehicle's own parameters.
    actuator_overrides : dict, optional
        ``{signal: {field: value}}`` for the actuators' dead-zone / Bouc–Wen
        fields (a dispersed sample, :mod:`hfvctl.studies.dispersions`).
    disturbances : Disturbances, optional
        Time profiles of d_V, d_gamma, d_Q (:mod:`hfvctl.sim.disturbances`), added
        to the constants ``d_V``, ``d_gamma``, ``d_Q``.
    seed : int
        Seed of the noise profiles that carry no seed of their own.
    actuator_blocks : dict, optional
        ``{"Phi" | "delta_e": block}``: actuators of your own (system, factory
        ``f(signal)`` or ``"MODULE:FUNCTION"``) in place of the case's.
    controller_kwargs : dict, optional
        Keyword arguments of a controller factory of your own,
        ``f(design_params, design_trim, **controller_kwargs)``: numbers,
        booleans or strings, written to the scenario file so that the run
        reruns (:func:`~hfvctl.loop.closedloop.check_controller_kwargs`).
    """

    case: str = "ideal"
    controller: str = "aatc"
    preset: str | ControllerParams = "tuned"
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
    design_params: HFVParams | None = None
    actuator_overrides: dict[str, dict[str, float]] | None = field(default=None, compare=False)
    disturbances: Disturbances | None = None
    seed: int = 0
    actuator_blocks: dict[str, object] | None = field(default=None, compare=False)
    controller_kwargs: dict[str, float | int | bool | str] | None = None

    def __post_init__(self) -> None:
        if self.case not in ACTUATOR_CASES:
            raise ValueError(f"unknown case {self.case!r}; expected one of {ACTUATOR_CASES}")
        c = self.controller
        if isinstance(c, str) and c not in BUILTIN_CONTROLLERS and ":" not in c:
            raise ValueError(f"unknown controller {c!r}; expected one of {BUILTIN_CONTROLLERS} "
                             "or MODULE:FUNCTION")
        object.__setattr__(self, "controller_kwargs",
                           check_controller_kwargs(self.controller_kwargs, c))
        if not (isinstance(self.preset, ControllerParams) or self.design is not None
                or self.preset in PRESETS):
            raise ValueError(f"unknown preset {self.preset!r}; expected one of "
                             f"{tuple(PRESETS)} or a ControllerParams")
        _positive("Scenario", "t_final", self.t_final)
        _positive("Scenario", "sample_rate", self.sample_rate)
        _positive("Scenario", "V_c", self.V_c)
        _positive("Scenario", "V0", self.V0)
        _positive("Scenario", "servo_tau", self.servo_tau)
        samples = self.t_final * self.sample_rate
        if samples > MAX_SAMPLES:  # refused before anything is allocated
            raise ValueError(f"t_final × sample_rate = {self.t_final:g} s × {self.sample_rate:g}"
                             f" Hz = {samples:.3g} output samples; a run holds at most "
                             f"{MAX_SAMPLES:.0e} in memory (≈ {MAX_SAMPLES * 536 / 1e9:.1f} GB "
                             "of states and outputs): shorten t_final or lower sample_rate")
        for n in ("h_c", "h0", "d_V", "d_gamma", "d_Q"):
            v = getattr(self, n)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Scenario.{n} must be a finite number, got {v!r}")
        for n in ("params", "design_params"):
            v = getattr(self, n)
            if not (isinstance(v, HFVParams) or (n == "design_params" and v is None)):
                raise ValueError(f"Scenario.{n} must be an HFVParams, got {type(v).__name__}")
        if self.disturbances is not None and not isinstance(self.disturbances, Disturbances):
            raise ValueError(f"Scenario.disturbances must be a Disturbances, got "
                             f"{type(self.disturbances).__name__}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"Scenario.seed must be a non-negative integer, got {self.seed!r}")

    @property
    def inputs(self) -> tuple[float, float, float, float, float]:
        """Constant external inputs ``(V_c, h_c, d_V, d_gamma, d_Q)``."""
        return (self.V_c, self.h_c, self.d_V, self.d_gamma, self.d_Q)

    def input_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """External inputs on a time grid ``(T, U)``, ``U[:, k]`` in ``EXTERNAL_INPUTS`` order.

        Both backends interpolate it linearly, as
        :func:`control.input_output_response` does.
        """
        if self.disturbances is None:
            T = np.array([0.0, self.t_final])
            return T, np.tile(np.array(self.inputs, dtype=float)[:, None], (1, 2))
        T, U = self.disturbances.input_grid(self.t_final, self.V_c, self.h_c,
                                            rng=np.random.default_rng(self.seed))
        U = U.copy()
        U[2:] += np.array([self.d_V, self.d_gamma, self.d_Q])[:, None]
        return T, U

    def output_grid(self) -> np.ndarray:
        """Output sample times: ``sample_rate`` Hz from 0 to ``t_final`` (included)."""
        dt = 1.0 / self.sample_rate
        t = np.arange(0.0, self.t_final + 0.5 * dt, dt)
        t[-1] = min(t[-1], self.t_final)
        return t

    def closed_loop(self) -> ClosedLoopSpec:
        """The closed loop this scenario runs."""
        return ClosedLoopSpec(self.controller, self.case, self.preset, self.params, self.design,
                              self.V0, self.h0, servo_tau=self.servo_tau,
                              design_params=self.design_params,
                              actuator_overrides=self.actuator_overrides,
                              actuator_blocks=self.actuator_blocks,
                              controller_kwargs=self.controller_kwargs)

    def replace(self, **changes) -> Scenario:
        """Copy with fields changed."""
        return dataclasses.replace(self, **changes)

    @property
    def controller_name(self) -> str:
        """The controller as text: its name, ``MODULE:FUNCTION``, or ``custom`` for an object."""
        return self.controller if isinstance(self.controller, str) else "custom"

    def label(self) -> str:
        """Short label, e.g. ``hysteresis/aatc/tuned``."""
        c = self.controller_name
        if c not in PRESET_CONTROLLERS:  # presets are AATC / CATC designs
            return f"{self.case}/{c}"
        if self.design is not None:
            return f"{self.case}/{c}/custom"
        preset = self.preset.name if isinstance(self.preset, ControllerParams) else self.preset
        return f"{self.case}/{c}/{preset}"


class SimulationDiverged(RuntimeError):
    """Raised by :meth:`SimulationResult.raise_if_diverged`."""


@dataclass
class SimulationResult:
    """Time histories of a run and how it ended.

    ``status`` is ``ok``, ``diverged`` (left the envelope), ``failed``
    (the solver gave up), ``interrupted`` (Ctrl-C, CVODE methods) or
    ``no_trim`` (the vehicle has no trim at the initial condition: nothing
    ran, the histories are empty). For a
    run that did not finish, ``t`` and the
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

    def inputs(self) -> np.ndarray:
        """External inputs (``V_c, h_c, d_V, d_gamma, d_Q``) on the output grid ``t``."""
        T, U = self.scenario.input_grid()
        return np.array([np.interp(self.t, T, u) for u in U]).reshape(len(U), self.t.size)

    def to_timeresponse(self) -> ct.TimeResponseData:
        """The run as python-control's :class:`control.TimeResponseData`.

        Named outputs, states and inputs, so :func:`control.time_response_plot`
        and ``.to_pandas()`` work on it.

        Examples
        --------
        >>> from hfvctl.sim.scenarios import Scenario, run
        >>> resp = run(Scenario(t_final=1.0)).to_timeresponse()
        >>> resp.output_labels[:2], resp.input_labels[:2]
        (['V', 'h'], ['V_c', 'h_c'])
        """
        from hfvctl.loop.closedloop import EXTERNAL_INPUTS

        return ct.TimeResponseData(
            self.t, self.outputs, self.states, self.inputs(),
            output_labels=list(self.output_labels), state_labels=list(self.state_labels),
            input_labels=list(EXTERNAL_INPUTS), title=self.scenario.label(),
            sysname="closed_loop", success=self.ok, message=self.message)

    def to_pandas(self):
        """A :class:`pandas.DataFrame`: column ``time``, then inputs, outputs and states.

        Needs pandas (``pip install "hfvctl[pandas]"``).
        """
        try:
            import pandas  # noqa: F401
        except ImportError:
            raise ImportError("SimulationResult.to_pandas needs pandas: pip install "
                              '"hfvctl[pandas]"') from None
        return self.to_timeresponse().to_pandas()

    def raise_if_diverged(self) -> SimulationResult:
        """Raise :class:`SimulationDiverged` unless the run finished."""
        if not self.ok:
            raise SimulationDiverged(self.message)
        return self


def _interconnect_problem(spec: ClosedLoopSpec, T_in: np.ndarray, U: np.ndarray,
                          envelope: Envelope):
    """The python-control system's own ``dynamics`` and ``output`` on the input grid."""
    sys = spec.build()
    labels = tuple(sys.state_labels)

    def inputs_at(t):
        return interpolate_inputs(T_in, U, t)

    dynamics = sys.dynamics

    def rhs(t, x):
        return dynamics(t, x, inputs_at(t))

    def outputs(t, x):
        y = np.empty((sys.noutputs, t.size))
        for k in range(t.size):
            y[:, k] = sys.output(t[k], x[:, k], inputs_at(t[k]))
        return y

    problem = OdeProblem(rhs=rhs, jac=fd_jacobian(rhs), margin=envelope.margin_function(labels))
    return (problem, sys, labels, outputs, tuple(sys.output_labels),
            {"rhs": "python-control dynamics"})


def run(scenario: Scenario, backend: str = "compiled",
        progress: Callable[[float, float], None] | None = None,
        engine: str | None = None) -> SimulationResult:
    """Integrate ``scenario`` on ``backend`` (``compiled`` or ``interconnect``).

    Parameters
    ----------
    scenario : Scenario
    backend : str
        ``compiled`` (the loop traced into CasADi; ``fast`` is its old name)
        or ``interconnect`` (the python-control system's ``dynamics``).
    progress : callable, optional
        Called as ``progress(t, t_final)`` about once per wall-clock second.
    engine : None
        Gone (it chose numpy or numba for the old fused path); refused with a
        ``ValueError`` saying what replaced it.

    Returns
    -------
    SimulationResult
        ``status`` tells whether the run reached the horizon; a run that
        diverged keeps its history up to the event. ``solver_stats`` holds
        the integrator's figures (:func:`hfvctl.sim.integrate.integrate`).
    """
    if engine is not None:
        raise ValueError(f"run(engine={engine!r}) is gone: the numpy / numba fused path was "
                         "replaced by the compiled backend (the loop traced into CasADi), "
                         "which needs no engine choice")
    backend = BACKEND_ALIASES.get(backend, backend)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    start = time.perf_counter()
    spec = scenario.closed_loop()
    try:
        _ = spec.trim
    except NoTrimError as exc:  # a dispersed vehicle that cannot fly here: a result, not a crash
        return _no_trim(scenario, backend, str(exc), start)
    T_in, U = scenario.input_grid()
    commands = (scenario.V_c, scenario.h_c)
    s = scenario.solver
    if backend == "compiled":
        from hfvctl.sim.engine import compiled_run

        sys = _loop(spec)
        labels = tuple(sys.state_labels)
        x0 = spec.initial_state(sys, commands=commands)
        env = scenario.envelope
        done = compiled_run(sys, T_in, U, x0, scenario.output_grid(), s,
                            atol=s.atol_for(labels), envelope=(env.indices(labels), env.bounds()),
                            progress=progress, stacklevel=2)
        if done is not None:
            return _package(scenario, backend, done.integration, lambda t, x: done.outputs,
                            tuple(sys.output_labels), labels,
                            {**done.stats, "rhs": "compiled (CasADi)"}, start)
        backend = "interconnect"
    problem, sys, labels, outputs, out_labels, extra = _interconnect_problem(
        spec, T_in, U, scenario.envelope)
    x0 = spec.initial_state(sys, commands=commands)
    integ = integrate(problem, x0, scenario.output_grid(), s, atol=s.atol_for(labels),
                      progress=progress)
    return _package(scenario, backend, integ, outputs, out_labels, labels,
                    {**integ.stats, **extra}, start)


_LOOPS: dict = {}


def _wiring_key(blocks: list, wiring: dict) -> tuple | None:
    """What ``interconnect(blocks, **wiring)``'s maps are made of: each block's kind, name,
    signal names and time base, and the wiring; ``None`` if a block is not a system."""
    parts = []
    for b in blocks:
        if not isinstance(b, ct.InputOutputSystem):
            return None
        parts.append((type(b), b.name, tuple(b.input_labels), tuple(b.output_labels),
                      tuple(b.state_labels), b.dt))
    return tuple(parts), repr(sorted(wiring.items()))  # keyword names: always orderable


def _loop(spec: ClosedLoopSpec) -> ct.InterconnectedSystem:
    """The loop of ``spec``: ``interconnect(spec.blocks())`` as python-control builds it
    (its params the blocks' merged, as ``interconnect`` merges them).

    ``interconnect`` costs ≈ 10 ms a run. Its connection maps depend on the blocks' names
    and signals and the wiring only, so a loop built for the same names is copied with
    this run's blocks in its place and their merged params as its own (what
    ``interconnect`` gives). The blocks are always this run's: a block changed in place
    after an earlier run never stands in for a new one (the trace fingerprints them).
    """
    blocks, wiring = spec.blocks()
    key = _wiring_key(blocks, wiring)
    cached = _LOOPS.get(key) if key is not None else None
    if cached is None:
        loop = ct.interconnect(blocks, name="closed_loop", **wiring)  # what spec.build() does
        # python-control kept each block as given (no copy of a duplicate, no conversion)
        # and evaluates them one by one (not a linear system of the blocks' matrices)
        if (key is not None and type(loop) is ct.InterconnectedSystem
                and len(loop.syslist) == len(blocks)
                and all(a is b for a, b in zip(loop.syslist, blocks))):
            if len(_LOOPS) > 32:
                _LOOPS.pop(next(iter(_LOOPS)))
            _LOOPS[key] = loop
        return loop
    loop = copy.copy(cached)
    loop.syslist = list(blocks)
    params: dict = {}
    for b in blocks:  # interconnect's own merge
        params = params | b.params
    loop.params, loop._current_params = params, dict(params)
    return loop


def _no_trim(scenario: Scenario, backend: str, reason: str, start: float) -> SimulationResult:
    from hfvctl.loop.closedloop import CLOSED_LOOP_OUTPUTS

    return SimulationResult(scenario, backend, np.zeros(0), np.zeros((len(CLOSED_LOOP_OUTPUTS), 0)),
                            CLOSED_LOOP_OUTPUTS, np.zeros((0, 0)), (), "no_trim",
                            f"no trim for the vehicle: {reason}", None, None, {},
                            time.perf_counter() - start)


def _package(scenario: Scenario, backend: str, integ: Integration, outputs, out_labels,
             labels, stats, start: float) -> SimulationResult:
    t, x = integ.t, integ.x
    y = outputs(t, x)
    finite = np.all(np.isfinite(y), axis=0) & np.all(np.isfinite(x), axis=0)
    if not np.all(finite):  # never hand back non-finite samples as results
        keep = int(np.argmin(finite))
        t, y, x = t[:keep], y[:, :keep], x[:, :keep]
    status, diverged_at, diverged_signal = "ok", None, None
    message = "reached t_final"
    if integ.status == "event":
        diverged_at, x_event = integ.event
        diverged_signal, text = scenario.envelope.describe(labels, x_event)
        status = "diverged"
        message = f"diverged at t = {diverged_at:.3f} s ({text})"
    elif integ.status == "interrupted":
        status = "interrupted"
        diverged_at = float(t[-1]) if t.size else 0.0
        message = f"interrupted at t = {diverged_at:.3f} s"
    elif integ.status == "failed" or not t.size or t[-1] < scenario.t_final - 1e-9:
        status = "failed"
        diverged_at = float(t[-1]) if t.size else 0.0
        diverged_signal = "solver"
        message = f"diverged at t = {diverged_at:.3f} s (solver failed: {integ.message})"
    return SimulationResult(scenario, backend, t, y, out_labels, x, labels, status, message,
                            diverged_at, diverged_signal, stats, time.perf_counter() - start)
