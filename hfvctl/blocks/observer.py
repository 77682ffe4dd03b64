"""An observer-based AATC: the back-stepping law with a disturbance observer per channel.

The plant's lumped disturbances (Assumption 3 of the paper: external disturbances and
model mismatch, the actuators' dead zone and hysteresis included) enter three channels,

    V̇ = f_V + d_V,   γ̇ = f_γ + d_γ,   Q̇ = f_Q + d_Q.

Per channel a linear extended-state observer (Han's, both poles at −ω) estimates the
channel's state and what its known part f misses, from the measured state y:

    ŷ' = f + d̂ + 2ω (y − ŷ),    d̂' = ω² (y − ŷ),

so that d̂ follows the lumped term through ω²/(s + ω)². The known part f is either the
design model's rigid-body equation (:func:`hfvctl.model.equations.plant_derivatives`,
bending at its trim value, the actuators through a model of the servos: first-order
lags of ``servo_tau`` from the commands) or, for the channels named in ``lumped``, only
the linear effect of the channel's control, f_V = g_V (Φ_m − Φ*), f_γ = g_γ (α − α*),
f_Q = g_Q (δe_m − δe*): everything else is lumped into d̂ (active disturbance rejection).
The law is :func:`hfvctl.blocks.controllers.controller_law` with the estimates
compensated where each channel's control enters:

    Φ_cmd += −d̂_V / g_V,   χ_θ += −d̂_γ / g_γ,   χ_Q += −κ ḋ̂_γ / g_γ,   δe_cmd += −d̂_Q / g_Q,

g_V = ∂V̇/∂Φ, g_γ = ∂γ̇/∂α and g_Q = ∂Q̇/∂δe of the design model at its trim, κ
``rate_feedforward`` (the rate of the γ compensation, which the θ stage, tracking χ_θ
without its derivative, would otherwise lag).

The default design (:data:`DEFAULT_DESIGN`, ``analysis/observer_design.py``): the γ
channel lumped, ω = 2, 0.26, 8 rad/s and the V, h, γ, θ, Q stage gains and the V, h, γ
integral gains re-tuned with it on the linearised loop (cruise trim, 0.03 s servos) to
the least rms altitude error under SPEC 9's d_γ and d_Q spectra (0.53 ft against
`robust`'s 0.63), with disk margins ≥ 0.6 at δe and at Φ, rms e_V no larger than
`robust`'s, k_Q ≤ 30 and `robust`'s 200 s targets met on 200 dispersed training vehicles
(L = 20 %) wherever `robust` meets them; the other settings `robust`'s.
Why the gains move with the observer: the γ compensation reaches the flight path only
through the θ and Q stages, and `robust`'s altitude chain peaks at 1–3 rad/s (|e_h/d_γ|
above the open loop's V/ω² there), exactly where the noise is; an observer on `robust`'s
gains alone gains nothing (0.644 ft linear against 0.635; on the nonlinear vehicle no
bandwidth beats `robust`). The price of more: a stiffer γ stage rejects more (0.40 ft
at k_γ = 20.2 with k_i,h = 1, the first design) but loses the vehicles with the largest
model errors at L = 20 % (the results page on the disturbance limit).
Its soft start (:data:`SOFT_START`, ``analysis/observer_soft_start.py``): k_γ rises from
18 at t = 0 to the design's 20.6 at 5 s, k_γ(t) = k₀ + (k_γ − k₀)·min(t/T, 1). The
steady gains lost vehicles only in their first 2.8 s, each flown with a softer k_γ; with
the soft start the law loses no more vehicles than `robust` on four seeds at L = 20 %,
and the disturbance rejection after 20 s is the steady gains' (p95 of max |e_h| the same
to 1e-2 ft). Its loop is linearised at t = 0 with k₀ and after 5 s with the design's.

Measured signals: V, h, γ, θ, Q (those every built-in law reads); the gyro is taken not
to see the bending (ψ1 = ψ2 = 0 in the design model: the bending does not enter the
rigid channels). Bandwidths against the loop: ω_Q stays below the servo (33 rad/s) and
the first bending mode (21.6 rad/s in this model), ω_γ below the θ stage.

The observer's states are deviations from the design trim (Φ_m − Φ*, ŷ − y*), so the
block starts at zero like any controller of your own, with the estimates exact at the
trim. The channels in ``lumped`` are structure (closed over); every number is a
python-control parameter.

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
    ControllerParams,
    controller_initial_state,
    controller_law,
    get_preset,
    parse_preset,
    resolve_controller,
)
from hfvctl.model.equations import plant_constants, plant_derivatives
from hfvctl.model.params import HFVParams

__all__ = ["observer_controller", "OBSERVER_STATES", "OBSERVER_OUTPUTS", "ObserverConstants",
           "DEFAULT_DESIGN", "SOFT_START", "STEADY_DESIGN", "CHANNELS"]

#: The observer's states after the back-stepping law's: the servo models and, per
#: channel, the state estimate and the disturbance estimate (deviations from the trim).
OBSERVER_STATES = CONTROLLER_STATES + ("Phi_model", "delta_e_model", "V_hat", "d_hat_V",
                                       "gamma_hat", "d_hat_gamma", "Q_hat", "d_hat_Q")
#: Outputs: the commands, the tracking errors and the disturbance estimates.
OBSERVER_OUTPUTS = ("Phi_cmd", "delta_e_cmd", "e_V", "e_h", "d_hat_V", "d_hat_gamma",
                    "d_hat_Q")
#: The soft start (``analysis/observer_soft_start.py``): k_γ from 18 at t = 0 to the design's
#: at 5 s [s, rad per rad].
SOFT_START = {"soft_start_s": 5.0, "k_gamma_start": 18.0}
#: The default design (module docstring; ``analysis/observer_design.py``): observer
#: bandwidths ω [rad/s], the channels lumped, κ [-], and the stage gains replacing the
#: preset's (k_V [Φ per ft/s], k_h [ft/s per ft], k_γ [rad per rad], k_θ [rad/s per rad],
#: k_Q [rad per rad/s], k_i,V [Φ per ft/s·s], k_i,h [ft/s per ft·s], k_i,γ [rad per
#: rad·s]; None: the preset's own), and its :data:`SOFT_START`.
DEFAULT_DESIGN = {"omega_V": 2.0, "omega_gamma": 0.26, "omega_Q": 8.0, "lumped": "gamma",
                  "rate_feedforward": 0.0, "k_V": 2.09, "k_h": 0.543, "k_gamma": 20.6,
                  "k_theta": 2.34, "k_Q": 30.0, "ki_V": 15.6, "ki_h": 0.191, "ki_gamma": 1.82,
                  **SOFT_START}
#: The default's steady gains: :data:`DEFAULT_DESIGN` without its soft start (the default
#: until 2026-12-25; what ``analysis/observer_design.py`` searched).
STEADY_DESIGN = {**{k: v for k, v in DEFAULT_DESIGN.items() if k not in SOFT_START},
                 "soft_start_s": 0.0}
#: Channels whose known part may be reduced to their control's linear effect.
CHANNELS = ("V", "gamma", "Q")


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
    rate_feedforward: float
    alpha_trim: float
    soft_start_s: float = 0.0
    k_gamma_start: float = 0.0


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
                        preset: str | ControllerParams = "robust",
                        omega_V: float = DEFAULT_DESIGN["omega_V"],
                        omega_gamma: float = DEFAULT_DESIGN["omega_gamma"],
                        omega_Q: float = DEFAULT_DESIGN["omega_Q"], servo_tau: float = 0.03,
                        lumped: str = DEFAULT_DESIGN["lumped"],
                        rate_feedforward: float = DEFAULT_DESIGN["rate_feedforward"],
                        k_V: float | None = DEFAULT_DESIGN["k_V"],
                        k_h: float | None = DEFAULT_DESIGN["k_h"],
                        k_gamma: float | None = DEFAULT_DESIGN["k_gamma"],
                        k_theta: float | None = DEFAULT_DESIGN["k_theta"],
                        k_Q: float | None = DEFAULT_DESIGN["k_Q"],
                        ki_V: float | None = DEFAULT_DESIGN["ki_V"],
                        ki_h: float | None = DEFAULT_DESIGN["ki_h"],
                        ki_gamma: float | None = DEFAULT_DESIGN["ki_gamma"],
                        soft_start_s: float = DEFAULT_DESIGN["soft_start_s"],
                        k_gamma_start: float | None = DEFAULT_DESIGN["k_gamma_start"],
                        name: str = "controller") -> ct.NonlinearIOSystem:
    """Create the observer-based AATC block (module docstring).

    Parameters
    ----------
    design_params : HFVParams, optional
        The design model (default: the nominal vehicle).
    design_trim : TrimResult, optional
        Its trim at the start (default: 7700 ft/s, 85000 ft).
    preset : str or ControllerParams
        The back-stepping law's design: a name of :data:`hfvctl.blocks.controllers.PRESETS`,
        a preset file (FILE.toml, data: ``hfvctl preset NAME > FILE.toml``) or a design;
        the stage gains below replace its own.
    omega_V, omega_gamma, omega_Q : float
        Observer bandwidths [rad/s].
    servo_tau : float
        Time constant of the observer's servo model [s].
    lumped : str
        Channels (of :data:`CHANNELS`, comma-separated) whose known part is only their
        control's linear effect.
    rate_feedforward : float
        κ in [0, 1]: the share of the γ compensation's rate fed to χ_Q.
    k_V, k_h, k_gamma, k_theta, k_Q, ki_V, ki_h, ki_gamma : float or None
        Stage gains replacing the preset's (units in :data:`DEFAULT_DESIGN`); None keeps
        the preset's.
    soft_start_s : float
        A soft start [s]: k_γ rises linearly from ``k_gamma_start`` at t = 0 to
        ``k_gamma`` at ``soft_start_s`` (0: none, k_γ constant).
    k_gamma_start : float or None
        k_γ at t = 0 of a soft start [rad per rad], at most ``k_gamma`` (a larger value is
        ``k_gamma``: no soft start); None: the preset's own k_γ.

    Returns
    -------
    control.NonlinearIOSystem
        States :data:`OBSERVER_STATES`, inputs the back-stepping law's
        (:data:`hfvctl.blocks.controllers.CONTROLLER_INPUTS`), outputs
        :data:`OBSERVER_OUTPUTS`. Raises ``ValueError`` for a bandwidth, gain or servo time
        that is not positive and finite, an unknown channel, κ outside [0, 1], or a preset
        whose estimates do not start at zero.
    """
    from hfvctl.model.trim import trim_cruise

    omegas = [_check_positive(n, v) for n, v in (("omega_V", omega_V),
                                                 ("omega_gamma", omega_gamma),
                                                 ("omega_Q", omega_Q))]
    tau = _check_positive("servo_tau", servo_tau)
    if not isinstance(lumped, str):
        raise ValueError(f"observer_controller: lumped names channels ({', '.join(CHANNELS)}),"
                         f" comma-separated, got {lumped!r}")
    lumped_set = {c.strip() for c in lumped.split(",") if c.strip()}
    if lumped_set - set(CHANNELS):
        raise ValueError(f"observer_controller: unknown channel(s) "
                         f"{sorted(lumped_set - set(CHANNELS))} in lumped = {lumped!r}; "
                         f"expected some of {CHANNELS}")
    if isinstance(rate_feedforward, bool) or not isinstance(rate_feedforward, (int, float)) \
            or not 0.0 <= rate_feedforward <= 1.0:
        raise ValueError(f"observer_controller: rate_feedforward must be in [0, 1], got "
                         f"{rate_feedforward!r}")
    params = design_params if design_params is not None else HFVParams()
    trim = design_trim if design_trim is not None else trim_cruise(7700.0, 85000.0, params)
    design = get_preset(parse_preset(preset) if isinstance(preset, str) else preset)
    changes = {f"{stage}__{gain}": _check_positive(f"{gain}_{stage}", v)
               for stage, gain, v in (("V", "k", k_V), ("h", "k", k_h),
                                      ("gamma", "k", k_gamma), ("theta", "k", k_theta),
                                      ("Q", "k", k_Q), ("V", "ki", ki_V), ("h", "ki", ki_h),
                                      ("gamma", "ki", ki_gamma))
               if v is not None}
    if (isinstance(soft_start_s, bool) or not isinstance(soft_start_s, (int, float))
            or not math.isfinite(soft_start_s) or soft_start_s < 0):
        raise ValueError(f"observer_controller: soft_start_s must be a finite time >= 0 s, "
                         f"got {soft_start_s!r}")
    k_start = (design.stage("gamma").k if k_gamma_start is None
               else _check_positive("k_gamma_start", k_gamma_start))
    if changes:
        design = design.replace(**changes)
    k_start = min(k_start, design.stage("gamma").k)  # a soft start never stiffens
    if np.any(controller_initial_state(design) != 0):
        raise ValueError(f"observer_controller: preset {preset!r} starts its estimates away "
                         "from zero; the block starts at zero")
    C = resolve_controller(design, params, trim)
    P = plant_constants(params)
    x_trim = np.asarray(trim.states, float)
    O = ObserverConstants(*omegas, tau, float(trim.inputs[0]), float(trim.inputs[1]),
                          float(x_trim[0]), float(x_trim[2]), float(x_trim[4]),
                          tuple(float(v) for v in x_trim[5:9]), *_gains(params, trim),
                          float(rate_feedforward), float(trim.alpha), float(soft_start_s),
                          float(k_start))
    n_law = len(CONTROLLER_STATES)
    soft = soft_start_s > 0  # structure: without one the graph has no ramp

    def law(t, x, u, prm):
        C, O, P = prm["controller"], prm["observer"], prm["plant"]
        V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot = u[0], u[1], u[2], u[3], u[4], \
            u[5], u[6], u[7]
        xo = x[n_law:]
        Phi_m, de_m = O.Phi_trim + xo[0], O.delta_e_trim + xo[1]
        rates = plant_derivatives(V, h, gamma, theta, Q, *O.eta, Phi_m, de_m, 0.0, 0.0, 0.0,
                                  P)
        known = (O.g_V * (Phi_m - O.Phi_trim) if "V" in lumped_set else rates[0],
                 O.g_gamma * (theta - gamma - O.alpha_trim) if "gamma" in lumped_set
                 else rates[2],
                 O.g_Q * (de_m - O.delta_e_trim) if "Q" in lumped_set else rates[4])
        obs = []
        for j, (meas, ref, f, w) in enumerate(((V, O.V_trim, known[0], O.omega_V),
                                               (gamma, O.gamma_trim, known[1], O.omega_gamma),
                                               (Q, O.Q_trim, known[2], O.omega_Q))):
            innovation = meas - (ref + xo[2 + 2 * j])
            obs += [f + xo[3 + 2 * j] + 2.0 * w * innovation, w * w * innovation]
        # the θ stage tracks χ_θ without its derivative: the rate of the γ compensation
        # goes to χ_Q, so θ follows it without the θ stage's lag
        offsets = (-xo[3] / O.g_V, -xo[5] / O.g_gamma,
                   -O.rate_feedforward * obs[3] / O.g_gamma, -xo[7] / O.g_Q)
        if soft:  # k_γ from k_gamma_start to the design's along the soft start
            ramp = np.minimum(t / O.soft_start_s, 1.0)
            k = C.k
            C = C._replace(k=(k[0], k[1], O.k_gamma_start + (k[2] - O.k_gamma_start) * ramp,
                              k[3], k[4]))
        out, der = controller_law(t, V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot,
                                  x[:n_law], C, offsets)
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
