"""The closed loop: reference filters, controller, actuators and plant, joined by name.

Examples
--------
>>> from hfvctl.closedloop import build_closed_loop
>>> sys = build_closed_loop("aatc", "ideal", "tuned")
>>> sys.input_labels
['V_c', 'h_c', 'd_V', 'd_gamma', 'd_Q']
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import control as ct
import numpy as np

from hfvctl.actuators import ACTUATOR_CASES, ActuatorLimits, ActuatorSpec, case_actuators
from hfvctl.controllers import (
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
from hfvctl.params import HFVParams
from hfvctl.plant import DISTURBANCE_NAMES, PLANT_OUTPUTS, hfv_plant
from hfvctl.reference import FilterParams, reference_filter

__all__ = ["ClosedLoopSpec", "build_closed_loop", "EXTERNAL_INPUTS", "CLOSED_LOOP_OUTPUTS",
           "OUTPUT_UNITS"]

#: External inputs of the closed loop: commands and plant disturbances.
EXTERNAL_INPUTS = ("V_c", "h_c") + DISTURBANCE_NAMES
_REFERENCE_OUTPUTS = ("V_ref", "V_ref_dot", "h_ref", "h_ref_dot")
#: Closed-loop outputs: plant outputs, references, controller outputs, actuator outputs.
CLOSED_LOOP_OUTPUTS = (PLANT_OUTPUTS + _REFERENCE_OUTPUTS + CONTROLLER_OUTPUTS
                       + ("Phi", "delta_e"))

_SIGNALS = ("Phi", "delta_e")


@dataclass(frozen=True)
class ClosedLoopSpec:
    """What defines a closed loop; builds the python-control system and its initial state.

    Attributes
    ----------
    controller : str
        ``aatc`` or ``catc``.
    actuators : str
        ``ideal``, ``deadzone`` (Case 1) or ``hysteresis`` (Case 2).
    preset : str
        ``paper``, ``tuned`` or ``tuned_floor`` (ignored if ``design`` is given).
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
    """

    controller: str = "aatc"
    actuators: str = "ideal"
    preset: str = "tuned"
    params: HFVParams = field(default_factory=HFVParams)
    design: ControllerParams | None = None
    V0: float = 7700.0
    h0: float = 85000.0
    filters: FilterParams = field(default_factory=FilterParams)
    limits: dict[str, ActuatorLimits] | None = field(default=None, compare=False)
    servo_tau: float = 0.03
    design_params: HFVParams | None = None
    actuator_overrides: dict[str, dict[str, float]] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; expected one of "
                             f"{CONTROLLERS}")
        if self.actuators not in ACTUATOR_CASES:
            raise ValueError(f"unknown actuator case {self.actuators!r}; expected one of "
                             f"{ACTUATOR_CASES}")
        if self.design is None:
            get_preset(self.preset, self.controller)  # validates the preset name
        for name in ("V0", "h0"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if self.V0 <= 0:
            raise ValueError(f"V0 must be positive, got {self.V0!r} ft/s")

    @functools.cached_property
    def trim(self):
        """The vehicle's initial trim (:class:`hfvctl.trim.TrimResult`) under ``params``."""
        from hfvctl.trim import trim_cruise

        return trim_cruise(self.V0, self.h0, self.params)

    @property
    def controller_model(self) -> HFVParams:
        """The parameters the controller is designed on (``design_params`` or the vehicle's)."""
        return self.params if self.design_params is None else self.design_params

    @functools.cached_property
    def design_trim(self):
        """Trim of the design model at (V0, h0): the controller's feed-forward and gain signs."""
        from hfvctl.trim import trim_cruise

        if self.design_params is None or self.design_params == self.params:
            return self.trim
        return trim_cruise(self.V0, self.h0, self.design_params)

    @property
    def controller_params(self) -> ControllerParams:
        """The controller design in use."""
        return self.design if self.design is not None else get_preset(self.preset,
                                                                      self.controller)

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
            from hfvctl.uncertainty import apply_actuator_overrides

            specs = apply_actuator_overrides(specs, self.actuator_overrides)
        return specs

    def build(self, name: str = "closed_loop") -> ct.InterconnectedSystem:
        """Join the blocks with :func:`control.interconnect` by signal name."""
        blocks = [
            reference_filter("V", self.filters),
            reference_filter("h", self.filters),
            controller_block(self.controller_params, self.controller_model, self.design_trim),
            *(self.actuator_specs[s].block(s) for s in _SIGNALS),
            hfv_plant(self.params, disturbance_inputs=True),
        ]
        return ct.interconnect(blocks, inplist=list(EXTERNAL_INPUTS),
                               inputs=list(EXTERNAL_INPUTS),
                               outlist=list(CLOSED_LOOP_OUTPUTS),
                               outputs=list(CLOSED_LOOP_OUTPUTS),
                               check_unused=True, name=name)

    def initial_commands(self) -> tuple[float, float]:
        """(Φ_cmd, δe_cmd) at t = 0 from the initial state (references at trim)."""
        tr = self.trim
        x = tr.states
        xc = controller_initial_state(self.controller_params)
        out, _ = controller_law(0.0, x[0], x[1], x[2], x[3], x[4], x[0], x[1], 0.0, xc,
                                self.constants)
        return float(out[0]), float(out[1])

    def block_initial_states(self) -> dict[str, np.ndarray]:
        """Initial state of each block, keyed by block name."""
        tr = self.trim
        u0 = self.initial_commands()
        return {
            "V_filter": np.array([tr.states[0], 0.0]),
            "h_filter": np.array([tr.states[1], 0.0]),
            "controller": controller_initial_state(self.controller_params),
            **{f"{s}_actuator": self.actuator_specs[s].initial_state(u)
               for s, u in zip(_SIGNALS, u0)},
            "hfv": np.array(tr.states, dtype=float),
        }

    def initial_state(self, sys: ct.InterconnectedSystem, skip_unknown: bool = False
                      ) -> np.ndarray:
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
                 **{f"{s}_actuator": self.actuator_specs[s].block(s) for s in _SIGNALS}}
        for block, values in self.block_initial_states().items():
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


def build_closed_loop(controller: str = "aatc", actuators: str = "ideal",
                      preset: str = "tuned", params: HFVParams | None = None,
                      design: ControllerParams | None = None, **kwargs
                      ) -> ct.InterconnectedSystem:
    """Build the closed loop as a :func:`control.interconnect` system.

    Parameters
    ----------
    controller : str
        ``aatc`` or ``catc``.
    actuators : str
        ``ideal``, ``deadzone`` or ``hysteresis``.
    preset : str
        ``paper``, ``tuned`` or ``tuned_floor``.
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
