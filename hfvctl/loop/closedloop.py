"""The closed loop: reference filters, controller, actuators and plant, joined by name.

Examples
--------
>>> from hfvctl.loop.closedloop import build_closed_loop
>>> sys = build_closed_loop("aatc", "ideal", "tuned")
>>> sys.input_labels
['V_c', 'h_c', 'd_V', 'd_gamma', 'd_Q']
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import control as ct
import numpy as np

from hfvctl.blocks.actuators import ACTUATOR_CASES, ActuatorLimits, ActuatorSpec, case_actuators
from hfvctl.blocks.controllers import (
    CONTROLLER_OUTPUTS,
    CONTROLLERS,
    ControllerConstants,
    ControllerParams,
    controller_block,
    controller_initial_state,
    controller_law,
    get_preset,
    resolve_controller,
)
from hfvctl.blocks.reference import FilterParams, reference_filter
from hfvctl.model.equations import STATE_NAMES
from hfvctl.model.params import HFVParams
from hfvctl.model.plant import DISTURBANCE_NAMES, PLANT_OUTPUTS, hfv_plant

__all__ = ["ClosedLoopSpec", "build_closed_loop", "EXTERNAL_INPUTS", "CLOSED_LOOP_OUTPUTS",
           "OUTPUT_UNITS", "BUILTIN_CONTROLLERS", "CONTROLLER_SIGNALS", "tracking_errors",
           "resolve_block", "is_custom_controller", "check_controller_kwargs",
           "FACTORY_CONTROLLERS", "takes_kwargs"]

#: External inputs of the closed loop: commands and plant disturbances.
EXTERNAL_INPUTS = ("V_c", "h_c") + DISTURBANCE_NAMES
_REFERENCE_OUTPUTS = ("V_ref", "V_ref_dot", "h_ref", "h_ref_dot")
#: Closed-loop outputs: plant outputs, references, controller outputs, actuator outputs.
CLOSED_LOOP_OUTPUTS = (PLANT_OUTPUTS + _REFERENCE_OUTPUTS + CONTROLLER_OUTPUTS
                       + ("Phi", "delta_e"))

_SIGNALS = ("Phi", "delta_e")

#: Built-in controllers that are factories taking keyword arguments (their design), by the
#: factory they name: they run, tune and record as a factory of your own does.
FACTORY_CONTROLLERS = {"observer": "hfvctl.blocks.observer:observer_controller"}
#: Built-in factories whose back-stepping part takes a preset (keyword ``preset``): a
#: loop's ``preset`` other than :data:`DEFAULT_PRESET` reaches them, unless their keyword
#: arguments give one.
OWN_PRESET_CONTROLLERS = ("observer",)
#: The preset of a loop that names none.
DEFAULT_PRESET = "tuned"
#: Controllers hfvctl provides: the paper's law, its comparator, an LQR baseline and the
#: observer-based AATC.
BUILTIN_CONTROLLERS = CONTROLLERS + ("lqr",) + tuple(FACTORY_CONTROLLERS)
#: Signals a controller block of your own may read (by input name).
CONTROLLER_SIGNALS = PLANT_OUTPUTS[:9] + ("alpha",) + _REFERENCE_OUTPUTS + ("V_c", "h_c")
#: Outputs every controller block must have.
REQUIRED_CONTROLLER_OUTPUTS = ("Phi_cmd", "delta_e_cmd")
#: Outputs of a custom-controller closed loop besides the plant's, references and actuators'.
_CUSTOM_OUTPUTS = ("Phi_cmd", "delta_e_cmd", "e_V", "e_h")


def is_custom_controller(controller) -> bool:
    """True unless ``controller`` is ``aatc`` or ``catc`` (the law the fused path compiles)."""
    return not (isinstance(controller, str) and controller in CONTROLLERS)


def takes_kwargs(controller) -> bool:
    """True for a controller made by a factory with keyword arguments: ``MODULE:FUNCTION``
    or a name in :data:`FACTORY_CONTROLLERS`."""
    return isinstance(controller, str) and (":" in controller
                                            or controller in FACTORY_CONTROLLERS)


def tracking_errors(name: str = "tracking_errors") -> ct.NonlinearIOSystem:
    """Static block: ``e_V = V − V_ref``, ``e_h = h − h_ref`` (SPEC 5.1), for any controller.

    Examples
    --------
    >>> from hfvctl.loop.closedloop import tracking_errors
    >>> [float(v) for v in tracking_errors().output(0.0, [], [7701.0, 7700.0, 85000.0, 85002.0])]
    [1.0, -2.0]
    """
    def outfcn(t, x, u, _p):
        return np.array([u[0] - u[1], u[2] - u[3]])

    return ct.nlsys(None, outfcn, name=name, inputs=["V", "V_ref", "h", "h_ref"],
                    outputs=["e_V", "e_h"])


def _import(target: str):
    import importlib

    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"a block of your own is named MODULE:FUNCTION, got {target!r}")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # ImportError, or the module raising on import
        raise ValueError(f"cannot import {module!r} for {target!r}: {exc}") from None
    try:
        return getattr(mod, attr)
    except AttributeError:
        raise ValueError(f"module {module!r} has no {attr!r} (from {target!r})") from None


def check_controller_kwargs(kwargs, controller) -> dict | None:
    """``kwargs`` as a plain dict of a factory's keyword arguments, or ``None`` if empty.

    Names are Python identifiers; values are finite numbers, booleans or
    strings (what a TOML file and a campaign row hold, so that a run with
    them reruns). Only a factory of your own takes them: ``aatc``, ``catc``
    and ``lqr`` have presets or their own design instead. Raises ``ValueError`` naming the bad
    name or value.
    """
    if not kwargs:
        return None
    if not isinstance(kwargs, Mapping):
        raise ValueError(f"controller_kwargs must be a table of NAME = value, got "
                         f"{type(kwargs).__name__}")
    if (isinstance(controller, str) and controller in BUILTIN_CONTROLLERS
            and not takes_kwargs(controller)):
        raise ValueError(f"controller_kwargs {sorted(kwargs)} are keyword arguments of a "
                         f"factory ({', '.join(FACTORY_CONTROLLERS)} or MODULE:FUNCTION); "
                         f"{controller!r} takes none")
    out = {}
    for name, v in kwargs.items():
        if not (isinstance(name, str) and name.isidentifier()):
            raise ValueError(f"controller_kwargs: {name!r} is not a keyword argument name")
        if isinstance(v, (np.bool_, np.integer, np.floating)):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"controller_kwargs: {name} must be finite, got {v!r}")
        if not isinstance(v, (bool, int, float, str)):
            raise ValueError(f"controller_kwargs: {name} = {v!r}; a value is a number, a "
                             "boolean or a string")
        out[name] = v
    return out


def resolve_block(block, args: tuple, what: str, inputs: tuple[str, ...],
                  outputs: tuple[str, ...], kwargs: Mapping | None = None
                  ) -> ct.InputOutputSystem:
    """A python-control system from a system, a factory ``f(*args, **kwargs)`` or
    ``"MODULE:FUNCTION"``.

    Checks that the system's inputs are among ``inputs`` and that its outputs
    include ``outputs``; raises ``ValueError`` naming what is wrong.
    """
    label = block if isinstance(block, str) else getattr(block, "__name__", type(block).__name__)
    obj = _import(block) if isinstance(block, str) else block
    if kwargs and isinstance(obj, ct.InputOutputSystem):
        raise ValueError(f"{what} {label!r} is a system, not a factory: it takes no keyword "
                         f"arguments (got {sorted(kwargs)})")
    if not isinstance(obj, ct.InputOutputSystem):
        if not callable(obj):
            raise ValueError(f"{what} {label!r} is neither a python-control system nor a "
                             "factory that returns one")
        try:
            obj = obj(*args, **(kwargs or {}))
        except Exception as exc:
            raise ValueError(f"{what} factory {label!r} raised {type(exc).__name__}: "
                             f"{exc}") from None
        if not isinstance(obj, ct.InputOutputSystem):
            raise ValueError(f"{what} factory {label!r} returned {type(obj).__name__}, not a "
                             "python-control system")
    unknown = [n for n in obj.input_labels if n not in inputs]
    if unknown:
        raise ValueError(f"{what} {label!r} has unknown input(s) {unknown}; it may read "
                         f"{list(inputs)}")
    missing = [n for n in outputs if n not in obj.output_labels]
    if missing:
        raise ValueError(f"{what} {label!r} lacks output(s) {missing} (it has "
                         f"{list(obj.output_labels)})")
    return obj


@dataclass(frozen=True)
class ClosedLoopSpec:
    """What defines a closed loop; builds the python-control system and its initial state.

    Attributes
    ----------
    controller : str or system or callable
        ``aatc``, ``catc`` (the paper's law, :mod:`hfvctl.blocks.controllers`),
        ``lqr`` (:mod:`hfvctl.blocks.lqr`), ``observer`` (:mod:`hfvctl.blocks.observer`,
        its design in ``controller_kwargs``), or a block of your own: a python-control
        system, a factory ``f(design_params, design_trim) -> system``, or
        ``"MODULE:FUNCTION"`` naming either (a factory may take keyword
        arguments: ``controller_kwargs``). Its inputs may be any of
        :data:`CONTROLLER_SIGNALS`, its outputs must include ``Phi_cmd`` and
        ``delta_e_cmd``; its states start at zero. The loop computes
        ``e_V``, ``e_h`` itself (:func:`tracking_errors`).
    actuators : str
        ``ideal``, ``deadzone`` (Case 1) or ``hysteresis`` (Case 2).
    preset : str or ControllerParams
        A name in :data:`~hfvctl.blocks.controllers.PRESETS` or a design used as a
        preset (CATC: :func:`~hfvctl.blocks.controllers.catc` of it); ignored if
        ``design`` is given. For ``observer``, the base of its back-stepping part
        unless ``controller_kwargs`` names one; the default ``tuned`` leaves it on its
        own default (``robust``): ``controller_kwargs={"preset": "tuned"}`` for tuned.
        ``lqr`` and blocks of your own do not read it.
    params : HFVParams
        The vehicle (truth): the parameters the plant integrates and trims at.
    design : ControllerParams, optional
        A custom design, used as is (``controller`` is then only a label).
    V0, h0 : float
        Initial trim condition [ft/s, ft]; also where the feed-forward comes from.
    filters : FilterParams
        Reference filter settings.
    limits : dict, optional
        Actuator saturation / rate limits per signal.
    servo_tau : float
        Time constant of the hysteresis actuators' servo [s] (SPEC 5.3).
    design_params : HFVParams, optional
        The controller's design model (SPEC 9): gain signs and the trim
        feed-forward come from its trim at (V0, h0). ``None``: the vehicle's
        own parameters (perfect model knowledge).
    actuator_overrides : dict, optional
        ``{signal: {field: value}}`` replacing dead-zone / Bouc–Wen fields of
        the case's actuators (a dispersed sample, SPEC 9); unknown to the
        controller by design.
    actuator_blocks : dict, optional
        ``{signal: block}`` replacing the case's actuator for ``Phi`` or
        ``delta_e``: a system, a factory ``f(signal) -> system`` or
        ``"MODULE:FUNCTION"``, with input ``<signal>_cmd`` and output
        ``<signal>``; its states start at the first command.
    controller_kwargs : dict, optional
        Keyword arguments of a controller factory of your own:
        ``f(design_params, design_trim, **controller_kwargs)`` (numbers,
        booleans, strings: :func:`check_controller_kwargs`).
    """

    controller: str = "aatc"
    actuators: str = "ideal"
    preset: str | ControllerParams = DEFAULT_PRESET
    params: HFVParams = field(default_factory=HFVParams)
    design: ControllerParams | None = None
    V0: float = 7700.0
    h0: float = 85000.0
    filters: FilterParams = field(default_factory=FilterParams)
    limits: dict[str, ActuatorLimits] | None = field(default=None, compare=False)
    servo_tau: float = 0.03
    design_params: HFVParams | None = None
    actuator_overrides: dict[str, dict[str, float]] | None = field(default=None, compare=False)
    actuator_blocks: dict[str, object] | None = field(default=None, compare=False)
    controller_kwargs: dict[str, float | int | bool | str] | None = None

    def __post_init__(self) -> None:
        c = self.controller
        if isinstance(c, str) and c not in BUILTIN_CONTROLLERS and ":" not in c:
            raise ValueError(f"unknown controller {c!r}; expected one of {BUILTIN_CONTROLLERS} "
                             "or MODULE:FUNCTION")
        if not (isinstance(c, (str, ct.InputOutputSystem)) or callable(c)):
            raise ValueError(f"controller must be a name, a python-control system or a "
                             f"factory, got {type(c).__name__}")
        object.__setattr__(self, "controller_kwargs",
                           check_controller_kwargs(self.controller_kwargs, c))
        unknown = set(self.actuator_blocks or {}) - set(_SIGNALS)
        if unknown:
            raise ValueError(f"actuator_blocks for unknown signal(s) {sorted(unknown)}; "
                             f"expected {_SIGNALS}")
        if self.actuators not in ACTUATOR_CASES:
            raise ValueError(f"unknown actuator case {self.actuators!r}; expected one of "
                             f"{ACTUATOR_CASES}")
        if self.design is None:
            get_preset(self.preset)  # validates the preset name
        for name in ("V0", "h0"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if self.V0 <= 0:
            raise ValueError(f"V0 must be positive, got {self.V0!r} ft/s")

    @functools.cached_property
    def trim(self):
        """The vehicle's initial trim (:class:`hfvctl.model.trim.TrimResult`) under ``params``."""
        from hfvctl.model.trim import trim_cruise

        return trim_cruise(self.V0, self.h0, self.params)

    @property
    def controller_model(self) -> HFVParams:
        """The parameters the controller is designed on (``design_params`` or the vehicle's)."""
        return self.params if self.design_params is None else self.design_params

    @functools.cached_property
    def design_trim(self):
        """Trim of the design model at (V0, h0): the controller's feed-forward and gain signs."""
        from hfvctl.model.trim import trim_cruise

        if self.design_params is None or self.design_params == self.params:
            return self.trim
        return trim_cruise(self.V0, self.h0, self.design_params)

    @property
    def custom(self) -> bool:
        """True if the loop has a controller or actuator block that the fused path cannot compile
        (anything but AATC / CATC with the case's actuators): it runs on the interconnect
        backend."""
        return is_custom_controller(self.controller) or bool(self.actuator_blocks)

    @property
    def controller_params(self) -> ControllerParams:
        """The AATC / CATC design in use."""
        if is_custom_controller(self.controller):
            raise ValueError(f"controller {self.controller!r} is not an AATC / CATC design")
        return self.design if self.design is not None else get_preset(self.preset,
                                                                      self.controller)

    @functools.cached_property
    def controller_system(self) -> ct.InputOutputSystem:
        """The controller block, named ``controller``."""
        c = self.controller
        if not is_custom_controller(c):
            return controller_block(self.controller_params, self.controller_model,
                                    self.design_trim)
        if c == "lqr":
            from hfvctl.blocks.lqr import lqr_controller

            sys = lqr_controller(_lqr_design(self.controller_model, self.V0, self.h0,
                                             self.design_trim))
        else:
            kwargs = self.controller_kwargs
            if (c in OWN_PRESET_CONTROLLERS and not (kwargs and "preset" in kwargs)
                    and not (isinstance(self.preset, str) and self.preset == DEFAULT_PRESET)):
                # the observer's back-stepping part: a preset given is its base (its own
                # default, robust, stays under the default 'tuned' every law starts from)
                kwargs = {**(kwargs or {}), "preset": self.preset}
            sys = resolve_block(FACTORY_CONTROLLERS.get(c, c),
                                (self.controller_model, self.design_trim), "controller",
                                CONTROLLER_SIGNALS, REQUIRED_CONTROLLER_OUTPUTS, kwargs)
        # the loop computes e_V, e_h itself; a block's own ones are kept as controller_e_*
        renamed = [f"controller_{n}" if n in ("e_V", "e_h") else n for n in sys.output_labels]
        sys = sys.copy("controller")
        sys.update_names(outputs=renamed)
        return sys

    @functools.cached_property
    def actuator_systems(self) -> dict[str, ct.InputOutputSystem]:
        """The actuator block per signal (the case's, or ``actuator_blocks``)."""
        out = {}
        for s_ in _SIGNALS:
            block = (self.actuator_blocks or {}).get(s_)
            if block is None:
                out[s_] = self.actuator_specs[s_].block(s_)
            else:
                sys = resolve_block(block, (s_,), f"{s_} actuator", (f"{s_}_cmd",), (s_,))
                out[s_] = sys.copy(f"{s_}_actuator")
        return out

    @property
    def output_labels(self) -> tuple[str, ...]:
        """Closed-loop outputs of :meth:`build`."""
        if not self.custom:
            return CLOSED_LOOP_OUTPUTS
        if is_custom_controller(self.controller):
            extra = tuple(n for n in self.controller_system.output_labels
                          if n not in _CUSTOM_OUTPUTS)
            return PLANT_OUTPUTS + _REFERENCE_OUTPUTS + _CUSTOM_OUTPUTS + ("Phi", "delta_e") + extra
        return CLOSED_LOOP_OUTPUTS

    @functools.cached_property
    def constants(self) -> ControllerConstants:
        """Controller constants (gain signs and feed-forward from the trim)."""
        return resolve_controller(self.controller_params, self.controller_model,
                                  self.design_trim)

    @functools.cached_property
    def actuator_specs(self) -> dict[str, ActuatorSpec]:
        """Actuator description per signal (with ``actuator_overrides`` applied)."""
        specs = case_actuators(self.actuators, self.limits, self.servo_tau)
        if self.actuator_overrides:
            from hfvctl.blocks.actuators import apply_actuator_overrides

            specs = apply_actuator_overrides(specs, self.actuator_overrides)
        return specs

    def build(self, name: str = "closed_loop", perturb_commands: bool = False
              ) -> ct.InterconnectedSystem:
        """Join the blocks with :func:`control.interconnect` by signal name.

        ``perturb_commands``: two more inputs first, ``w_Phi`` and ``w_delta_e``, added to
        the commands before the actuators (where a loop is broken for its margins)."""
        blocks, wiring = self.blocks(perturb_commands)
        return ct.interconnect(blocks, name=name, **wiring)

    def blocks(self, perturb_commands: bool = False) -> tuple[list, dict]:
        """The blocks :meth:`build` joins, and its keyword arguments to ``interconnect``."""
        actuators = [self.actuator_systems[s] for s in _SIGNALS]
        inputs = list(EXTERNAL_INPUTS)
        if perturb_commands:
            actuators = [a.copy(a.name) for a in actuators]
            for a, s in zip(actuators, _SIGNALS):
                a.update_names(inputs=[f"{s}_cmd_perturbed"])
            actuators += [ct.summing_junction([f"{s}_cmd", f"w_{s}"], f"{s}_cmd_perturbed",
                                              name=f"{s}_perturbation") for s in _SIGNALS]
            inputs = [f"w_{s}" for s in _SIGNALS] + inputs
        blocks = [
            reference_filter("V", self.filters),
            reference_filter("h", self.filters),
            self.controller_system,
            *actuators,
            hfv_plant(self.params, disturbance_inputs=True),
        ]
        if is_custom_controller(self.controller):
            blocks.insert(3, tracking_errors())
        outputs = list(self.output_labels)
        # a block of your own need not read every signal the loop offers
        return blocks, dict(inplist=inputs, inputs=inputs, outlist=outputs, outputs=outputs,
                            check_unused=not is_custom_controller(self.controller))

    def initial_commands(self, commands: tuple[float, float] | None = None
                         ) -> tuple[float, float]:
        """(Φ_cmd, δe_cmd) at t = 0 from the initial state (references at trim).

        ``commands`` are (V_c, h_c) for a block of your own that reads them
        (default: the trim condition).
        """
        tr = self.trim
        x = tr.states
        if is_custom_controller(self.controller):
            sys = self.controller_system
            V_c, h_c = commands if commands is not None else (tr.V, tr.h)
            signals = dict(zip(STATE_NAMES, x), alpha=tr.alpha, V_ref=x[0], V_ref_dot=0.0,
                           h_ref=x[1], h_ref_dot=0.0, V_c=V_c, h_c=h_c)
            y = sys.output(0.0, np.zeros(sys.nstates), [signals[n] for n in sys.input_labels])
            labels = list(sys.output_labels)
            return (float(y[labels.index("Phi_cmd")]), float(y[labels.index("delta_e_cmd")]))
        xc = controller_initial_state(self.controller_params)
        out, _ = controller_law(0.0, x[0], x[1], x[2], x[3], x[4], x[0], x[1], 0.0, xc,
                                self.constants)
        return float(out[0]), float(out[1])

    def block_initial_states(self, commands: tuple[float, float] | None = None
                             ) -> dict[str, np.ndarray]:
        """Initial state of each block, keyed by block name.

        A controller of your own starts at zero; an actuator of your own with
        every state at the first command.
        """
        tr = self.trim
        u0 = self.initial_commands(commands)
        custom_act = self.actuator_blocks or {}
        return {
            "V_filter": np.array([tr.states[0], 0.0]),
            "h_filter": np.array([tr.states[1], 0.0]),
            "controller": (np.zeros(self.controller_system.nstates)
                           if is_custom_controller(self.controller)
                           else controller_initial_state(self.controller_params)),
            # an actuator of your own starts with every state at the first command (a servo
            # at rest there), so the vehicle starts trimmed as with the built-in ones
            **{f"{s}_actuator": (np.full(self.actuator_systems[s].nstates, u) if s in custom_act
                                 else self.actuator_specs[s].initial_state(u))
               for s, u in zip(_SIGNALS, u0)},
            "hfv": np.array(tr.states, dtype=float),
        }

    def initial_state(self, sys: ct.InterconnectedSystem, skip_unknown: bool = False,
                      commands: tuple[float, float] | None = None) -> np.ndarray:
        """Initial state vector of ``sys``, filled block by block and state by name.

        ``sys`` is the system of :meth:`build` or one joined by hand from
        blocks with the standard names (``V_filter``, ``h_filter``,
        ``controller``, ``Phi_actuator``, ``delta_e_actuator``, ``hfv``). A
        block that is missing or whose states differ from this spec's (a
        block of your own) raises ``ValueError``, unless ``skip_unknown``:
        then its states stay zero for you to set by name.
        """
        x0 = np.zeros(sys.nstates)
        index = {lab: k for k, lab in enumerate(sys.state_labels)}
        blocks = {s.name: s for s in sys.syslist}
        specs = {"V_filter": reference_filter("V", self.filters),
                 "h_filter": reference_filter("h", self.filters),
                 **{f"{s}_actuator": self.actuator_systems[s] for s in _SIGNALS}}
        for block, values in self.block_initial_states(commands).items():
            sub = blocks.get(block)
            expected = (list(specs[block].state_labels) if block in specs
                        else list(sub.state_labels) if sub is not None else None)
            if sub is None or list(sub.state_labels) != expected:
                if skip_unknown:
                    continue
                found = "missing" if sub is None else f"has states {sub.state_labels}"
                raise ValueError(f"block {block!r} is {found}; this spec expects states "
                                 f"{expected} (pass skip_unknown=True to set them yourself)")
            for lab, v in zip(sub.state_labels, values):
                x0[index[f"{block}_{lab}"]] = v
        return x0


_LQR_DESIGNS: dict = {}


def _lqr_design(model: HFVParams, V0: float, h0: float, trim):
    """The LQR design of a design model at (V0, h0), once per process (≈ 1 s each: its
    margins are computed by bisection): a campaign's design model is the same every run."""
    from hfvctl.blocks.lqr import design_lqr

    key = (model, V0, h0)
    if key not in _LQR_DESIGNS:
        if len(_LQR_DESIGNS) > 32:
            _LQR_DESIGNS.clear()
        _LQR_DESIGNS[key] = design_lqr(model, trim)
    return _LQR_DESIGNS[key]


def build_closed_loop(controller: str = "aatc", actuators: str = "ideal",
                      preset: str | ControllerParams = "tuned",
                      params: HFVParams | None = None,
                      design: ControllerParams | None = None, **kwargs
                      ) -> ct.InterconnectedSystem:
    """Build the closed loop as a :func:`control.interconnect` system.

    Parameters
    ----------
    controller : str or system or callable
        ``aatc``, ``catc``, ``lqr`` or a block of your own (see
        :class:`ClosedLoopSpec`).
    actuators : str
        ``ideal``, ``deadzone`` or ``hysteresis``.
    preset : str or ControllerParams
        A preset name (``paper``, ``tuned``, ``tuned_floor``, ``robust``) or a
        design used as a preset.
    params : HFVParams, optional
        Plant parameters.
    design : ControllerParams, optional
        Custom design (overrides ``preset``).
    **kwargs
        Other :class:`ClosedLoopSpec` fields (``V0``, ``h0``, ``filters``,
        ``limits``).

    Returns
    -------
    control.InterconnectedSystem
        Inputs :data:`EXTERNAL_INPUTS` (``V_c`` ft/s, ``h_c`` ft, ``d_V``
        ft/s², ``d_gamma`` rad/s, ``d_Q`` rad/s²), outputs
        :data:`CLOSED_LOOP_OUTPUTS`. Its initial state comes from
        :meth:`ClosedLoopSpec.initial_state`.
    """
    spec = ClosedLoopSpec(controller, actuators, preset,
                          HFVParams() if params is None else params, design, **kwargs)
    return spec.build()

#: Unit of every closed-loop output (for CSV headers and plots).
OUTPUT_UNITS = {
    "V": "ft/s", "h": "ft", "gamma": "rad", "theta": "rad", "Q": "rad/s",
    "eta1": "ft*slug^0.5/ft", "eta1_dot": "ft*slug^0.5/(ft*s)",
    "eta2": "ft*slug^0.5/ft", "eta2_dot": "ft*slug^0.5/(ft*s)",
    "alpha": "rad", "qbar": "lbf/ft^2", "T": "lbf/ft", "D": "lbf/ft", "L": "lbf/ft",
    "M": "lbf*ft/ft", "N1": "lbf/ft", "N2": "lbf/ft",
    "V_ref": "ft/s", "V_ref_dot": "ft/s^2", "h_ref": "ft", "h_ref_dot": "ft/s",
    "Phi_cmd": "-", "delta_e_cmd": "rad", "e_V": "ft/s", "e_h": "ft", "e_gamma": "rad",
    "e_theta": "rad", "e_Q": "rad/s", "chi_gamma": "rad", "chi_theta": "rad",
    "chi_Q": "rad/s", "Nhat_V": "-", "Nhat_h": "-", "Nhat_gamma": "-", "Nhat_theta": "-",
    "Nhat_Q": "-", "Phi": "-", "delta_e": "rad",
}
