"""An observer-based AATC: the back-stepping law with a disturbance observer per channel.

The plant's lumped disturbances (Assumption 3 of the paper: external disturbances and
model mismatch, the actuators' dead zone and hysteresis included) enter three channels,

    V̇ = f_V(x, Φ, δe) + d_V,   γ̇ = f_γ(x, Φ, δe) + d_γ,   Q̇ = f_Q(x, Φ, δe) + d_Q,

with f the design model's rigid-body equations (:func:`hfvctl.model.equations.
plant_derivatives`, bending at its trim value). Per channel a linear extended-state
observer (Han's, with both poles at −ω) estimates the channel's state and its lumped
disturbance from the measured state y:

    ŷ' = f(x, Φ_m, δe_m) + d̂ + 2ω (y − ŷ),    d̂' = ω² (y − ŷ),

so that d̂ follows d through ω²/(s + ω)². Φ_m and δe_m are the commands through a model
of the servos (first-order lags of ``servo_tau``), the observer's estimate of where the
actuators are; what the dead zone and the hysteresis do beyond that is lumped into d̂.
The law is :func:`hfvctl.blocks.controllers.controller_law` (any preset: ``robust`` by
default) with the estimates compensated where each channel's control enters:

    Φ_cmd += −d̂_V / g_V,   χ_θ += −d̂_γ / g_γ,   δe_cmd += −d̂_Q / g_Q,

g_V = ∂V̇/∂Φ, g_γ = ∂γ̇/∂α and g_Q = ∂Q̇/∂δe of the design model at its trim. The γ
channel's compensation reaches the flight path through the θ and Q stages, so it is
only as fast as they are; the altitude error, driven by γ, follows.

Measured signals: V, h, γ, θ, Q (those every built-in law reads); the gyro is taken not
to see the bending (ψ1 = ψ2 = 0 in the design model: the bending does not enter the
rigid channels). Bandwidths against the loop: ω_Q must stay below the servo (33 rad/s)
and the first bending mode (21.6 rad/s in this model), ω_γ below the θ stage's
closed-loop pole; the defaults are below each with a factor ≥ 2. Measured under SPEC 9's
disturbances this law does not beat `robust` at any bandwidth of
``analysis/observer_sweep.py``'s grid: the γ channel's compensation takes the same
lagged θ/Q path as the γ stage's own correction.

The observer's states are deviations from the design trim (Φ_m − Φ*, ŷ − y*), so the
block starts at zero like any controller of your own, with the estimates exact at the
trim.

Examples
--------
>>> from hfvctl.blocks.observer import observer_controller
>>> ctrl = observer_controller()
>>> ctrl.output_labels[:4]
['Phi_cmd', 'delta_e_cmd', 'e_V', 'e_h']
>>> ctrl.nstates
18
"""

from __future__ import annotations

import math
from typing import NamedTuple

import control as ct
import numpy as np

from hfvctl.blocks.controllers import (
    CONTROLLER_INPUTS,
    CONTROLLER_STATES,
    controller_initial_state,
    controller_law,
    get_preset,
    resolve_controller,
)
from hfvctl.model.equations import plant_constants, plant_derivatives
from hfvctl.model.params import HFVParams

__all__ = ["observer_controller", "OBSERVER_STATES", "OBSERVER_OUTPUTS", "ObserverConstants",
           "DEFAULT_BANDWIDTHS"]

#: The observer's states after the back-stepping law's: the servo models and, per
#: channel, the state estimate and the disturbance estimate (deviations from the trim).
OBSERVER_STATES = CONTROLLER_STATES + ("Phi_model", "delta_e_model", "V_hat", "d_hat_V",
                                       "gamma_hat", "d_hat_gamma", "Q_hat", "d_hat_Q")
#: Outputs: the commands, the tracking errors and the disturbance estimates.
OBSERVER_OUTPUTS = ("Phi_cmd", "delta_e_cmd", "e_V", "e_h", "d_hat_V", "d_hat_gamma",
                    "d_hat_Q")
#: Default observer bandwidths ω [rad/s] per channel: the grid point of
#: ``analysis/observer_sweep.py`` with the smallest max |e_h| under SPEC 9's disturbances
#: (none of them beats `robust` there: see the results page on the disturbance limit).
DEFAULT_BANDWIDTHS = {"V": 2.0, "gamma": 0.3, "Q": 8.0}


class ObserverConstants(NamedTuple):
    """The observer's numbers (floats: run-time parameters of the compiled loop)."""

    omega_V: float
    omega_gamma: float
    omega_Q: float
    servo_tau: float
    Phi_trim: float
    delta_e_trim: float
    V_trim: float
    gamma_trim: float
    Q_trim: float
    eta: tuple
    g_V: float
    g_gamma: float
    g_Q: float


def _gains(p, trim) -> tuple[float, float, float]:
    """g_V, g_γ, g_Q: central differences of the design model at its trim."""
    x = np.asarray(trim.states, float)
    u = np.asarray(trim.inputs[:2], float)

    def rates(x, u):
        d = plant_derivatives(*x, *u, 0.0, 0.0, 0.0, p)
        return np.array([d[0], d[2], d[4]])

    hP, ha, hd = 1e-6, 1e-7, 1e-7
    g_V = (rates(x, u + [hP, 0]) - rates(x, u - [hP, 0]))[0] / (2 * hP)
    xa, xb = x.copy(), x.copy()
    xa[3] += ha
    xb[3] -= ha   # θ up at fixed γ: α up
    g_gamma = (rates(xa, u) - rates(xb, u))[1] / (2 * ha)
    g_Q = (rates(x, u + [0, hd]) - rates(x, u - [0, hd]))[2] / (2 * hd)
    return float(g_V), float(g_gamma), float(g_Q)


def _check_positive(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"observer_controller: {name} must be positive and finite, got {v!r}")
    return float(v)


def observer_controller(design_params: HFVParams | None = None, design_trim=None,
                        preset: str = "robust", omega_V: float = DEFAULT_BANDWIDTHS["V"],
                        omega_gamma: float = DEFAULT_BANDWIDTHS["gamma"],
                        omega_Q: float = DEFAULT_BANDWIDTHS["Q"], servo_tau: float = 0.03,
                        name: str = "controller") -> ct.NonlinearIOSystem:
    """Create the observer-based AATC block (module docstring).

    Parameters
    ----------
    design_params : HFVParams, optional
        The design model (default: the nominal vehicle).
    design_trim : TrimResult, optional
        Its trim at the start (default: 7700 ft/s, 85000 ft).
    preset : str
        The back-stepping law's design, a name of :data:`hfvctl.blocks.controllers.PRESETS`.
    omega_V, omega_gamma, omega_Q : float
        Observer bandwidths [rad/s].
    servo_tau : float
        Time constant of the observer's servo model [s].

    Returns
    -------
    control.NonlinearIOSystem
        States :data:`OBSERVER_STATES`, inputs the back-stepping law's
        (:data:`hfvctl.blocks.controllers.CONTROLLER_INPUTS`), outputs
        :data:`OBSERVER_OUTPUTS`. Raises ``ValueError`` for a bandwidth or servo time that
        is not positive and finite, or a preset whose estimates do not start at zero.
    """
    from hfvctl.model.trim import trim_cruise

    omegas = [_check_positive(n, v) for n, v in (("omega_V", omega_V),
                                                 ("omega_gamma", omega_gamma),
                                                 ("omega_Q", omega_Q))]
    tau = _check_positive("servo_tau", servo_tau)
    params = design_params if design_params is not None else HFVParams()
    trim = design_trim if design_trim is not None else trim_cruise(7700.0, 85000.0, params)
    design = get_preset(preset)
    if np.any(controller_initial_state(design) != 0):
        raise ValueError(f"observer_controller: preset {preset!r} starts its estimates away "
                         "from zero; the block starts at zero")
    C = resolve_controller(design, params, trim)
    P = plant_constants(params)
    x_trim = np.asarray(trim.states, float)
    O = ObserverConstants(*omegas, tau, float(trim.inputs[0]), float(trim.inputs[1]),
                          float(x_trim[0]), float(x_trim[2]), float(x_trim[4]),
                          tuple(float(v) for v in x_trim[5:9]), *_gains(params, trim))
    n_law = len(CONTROLLER_STATES)

    def law(t, x, u, prm):
        C, O, P = prm["controller"], prm["observer"], prm["plant"]
        V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot = u[0], u[1], u[2], u[3], u[4], \
            u[5], u[6], u[7]
        xo = x[n_law:]
        offsets = (-xo[3] / O.g_V, -xo[5] / O.g_gamma, -xo[7] / O.g_Q)
        out, der = controller_law(t, V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot,
                                  x[:n_law], C, offsets)
        Phi_m, de_m = O.Phi_trim + xo[0], O.delta_e_trim + xo[1]
        rates = plant_derivatives(V, h, gamma, theta, Q, *O.eta, Phi_m, de_m, 0.0, 0.0, 0.0,
                                  P)
        obs = []
        for j, (meas, ref, f, w) in enumerate(((V, O.V_trim, rates[0], O.omega_V),
                                               (gamma, O.gamma_trim, rates[2], O.omega_gamma),
                                               (Q, O.Q_trim, rates[4], O.omega_Q))):
            innovation = meas - (ref + xo[2 + 2 * j])
            obs += [f + xo[3 + 2 * j] + 2.0 * w * innovation, w * w * innovation]
        derivs = (*der, (out[0] - Phi_m) / O.servo_tau, (out[1] - de_m) / O.servo_tau, *obs)
        outputs = (out[0], out[1], out[2], out[3], xo[3], xo[5], xo[7])
        return outputs, derivs

    def updfcn(t, x, u, params):
        return np.array(law(t, x, u, params)[1])

    def outfcn(t, x, u, params):
        return np.array(law(t, x, u, params)[0])

    return ct.nlsys(updfcn, outfcn, name=name, states=list(OBSERVER_STATES),
                    inputs=list(CONTROLLER_INPUTS), outputs=list(OBSERVER_OUTPUTS),
                    params={"controller": C, "observer": O, "plant": P})
