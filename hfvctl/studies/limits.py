"""The limit of disturbance rejection at cruise: what no law can beat at small signal.

The paper claims accurate tracking under bounded disturbances (Assumption 3). SPEC 9's
representative disturbances are band-limited noise on d_γ and d_Q and a sinusoid on
d_V. A law rejects a sinusoid exactly only with a model of it (a resonator at its
frequency) and noise never, so how small the altitude error can be under the noise is
a property of the plant, not of a law. This module computes it on the linearised
vehicle at cruise (the flexible modes, the δe → h zero at +3.5 rad/s) with the servos
as first-order lags:

- :func:`noise_shaping`: the spectral factor of
  :class:`~hfvctl.sim.disturbances.BandLimitedNoise` as the generator builds it (white
  noise filtered forward and backward by a Butterworth low-pass of order 4: power
  spectrum ∝ |B(jω)|⁴, so the factor is B(s)², scaled to the profile's rms);
- :func:`disturbance_plant`: the vehicle, the servos and those filters, driven by
  unit white noise ``w_d_gamma``, ``w_d_Q``;
- :func:`full_information_limit`: the H₂ optimum of the altitude (or velocity) error
  with cheap control, full information (every state and the disturbance filters'
  states measured without noise): the infimum over every stabilising causal law of
  the error's variance, reached as the control weight ρ → 0. For a linear plant and
  Gaussian disturbances no law, nonlinear or not, does better at small signal, and no
  sensor set does better than full information;
- :func:`output_feedback_limit`: the same with the sensors of :class:`Sensors` and their
  noise (LQG with cheap control: a Kalman filter on the same model);
- :func:`stationary_max_quantile`: what an rms means for the p95 of max |e_h| over a
  window: sample paths of the stationary closed-loop process.

The d_V sinusoid adds nothing to the bound (a resonator at 0.05 Hz rejects it exactly)
and constant disturbances neither (an integrator); both count for a law that lacks
them, and the p95 figures of a law are measured on the nonlinear plant.

Examples
--------
>>> from hfvctl.studies.limits import full_information_limit
>>> lim = full_information_limit(rhos=(1e-6,))
>>> bool(0 < lim.e_h < 1e-2)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.linalg import solve_continuous_lyapunov
from scipy.signal import butter

__all__ = ["Sensors", "Limit", "LQGDesign", "noise_shaping", "disturbance_plant",
           "estimation_limit", "full_information_limit", "output_feedback_limit", "lqg_design",
           "input_margins", "simultaneous_disk_margin",
           "stationary_max_quantile", "lqg_controller", "SPEC9_NOISE", "MEASURED",
           "COMMAND_SCALE", "VELOCITY_WEIGHT", "RHOS", "internal_models",
           "SINUSOID_DAMPING", "BIAS_POLE"]

#: SPEC 9's band-limited noises (``analysis/disturbances_spec9.toml``): signal → (rms, cutoff
#: [Hz]); d_γ [rad/s], d_Q [rad/s²].
SPEC9_NOISE = {"d_gamma": (1e-4, 0.5), "d_Q": (1e-3, 0.5)}

_STATE = {"d_V": "V", "d_gamma": "gamma", "d_Q": "Q"}
#: The signals :class:`Sensors` measures, in the order of its matrices' rows.
MEASURED = ("V", "h", "gamma", "theta", "Q")


def noise_shaping(rms: float, cutoff: float, order: int | None = None,
                  name: str = "shaping") -> ct.StateSpace:
    """The filter G(s) = k·B(s)² with B the analog Butterworth low-pass of ``order``
    (default :data:`hfvctl.sim.disturbances.NOISE_FILTER_ORDER`) at ``cutoff`` [Hz], and
    k such that unit-intensity white noise through G has variance ``rms`` squared: the power
    spectrum of :class:`~hfvctl.sim.disturbances.BandLimitedNoise` (zero-phase
    filtering applies |B|² to white noise's power; its digital filter's prewarped
    bilinear transform matches B to 1e-3 below the cutoff at the default grid)."""
    from hfvctl.sim.disturbances import NOISE_FILTER_ORDER

    order = NOISE_FILTER_ORDER if order is None else order
    if not (rms > 0 and math.isfinite(rms) and cutoff > 0 and math.isfinite(cutoff)):
        raise ValueError(f"rms and cutoff must be positive and finite, got {rms!r}, {cutoff!r}")
    b, a = butter(order, 2 * math.pi * cutoff, analog=True)
    B = ct.tf(b, a)
    G = ct.ss(B * B)
    norm = math.sqrt(float((G.C @ solve_continuous_lyapunov(G.A, -G.B @ G.B.T) @ G.C.T)[0, 0]))
    return ct.ss(G.A, G.B * (rms / norm), G.C, G.D, name=name)


#: Damping of the oscillator that stands for a sinusoid in a design model (a resonator:
#: the law holds a model of the sinusoid without an undamped mode in its equations).
SINUSOID_DAMPING = 1e-3
#: Pole of the near-integrator that stands for a constant in a design model [1/s].
BIAS_POLE = 1e-4


def _oscillator(amplitude: float, frequency: float, name: str) -> ct.StateSpace:
    w = 2 * math.pi * frequency
    z = SINUSOID_DAMPING
    # stationary variance of x1 for unit white noise on x2' is 1/(4 z w³): scaled to a²/2
    b = amplitude / math.sqrt(2.0) * math.sqrt(4 * z * w**3)
    return ct.ss([[0.0, 1.0], [-w * w, -2 * z * w]], [[0.0], [b]], [[1.0, 0.0]], [[0.0]],
                 name=name)


def _drift(intensity: float, name: str) -> ct.StateSpace:
    return ct.ss([[-BIAS_POLE]], [[intensity]], [[1.0]], [[0.0]], name=name)


def disturbance_plant(noise: dict | None = None, servo_tau: float = 0.03, params=None,
                      V: float = 7700.0, h: float = 85000.0, sinusoids: dict | None = None,
                      biases: dict | None = None) -> ct.StateSpace:
    """The linearised vehicle at (V, h) with servo lags of ``servo_tau`` [s] and models of
    its disturbances driven by unit white noise: ``noise`` {signal: (rms, cutoff)}
    (default :data:`SPEC9_NOISE`: :func:`noise_shaping` filters), and, for a design model,
    ``sinusoids`` {signal: (amplitude, frequency [Hz])} (a resonator of damping
    :data:`SINUSOID_DAMPING`, stationary rms amplitude/√2) and ``biases`` {signal:
    intensity} (a near-integrator, pole :data:`BIAS_POLE`, driven by white noise of that
    intensity).

    Inputs ``Phi_cmd``, ``delta_e_cmd``, then one white-noise input per model
    (``w_<signal>``, ``w_<signal>_sin``, ``w_<signal>_bias``); outputs the vehicle's 9 states
    (deviations from trim: ``V``, ``h`` are then e_V, e_h for constant commands) and each
    disturbance ``d_<signal>`` (the sum of its models).
    """
    from hfvctl.loop.stability import servo_lag
    from hfvctl.model.trim import linearize_cruise

    noise = SPEC9_NOISE if noise is None else noise
    sinusoids, biases = sinusoids or {}, biases or {}
    if not (isinstance(servo_tau, (int, float)) and math.isfinite(servo_tau) and servo_tau >= 0):
        raise ValueError(f"servo_tau must be >= 0 and finite [s], got {servo_tau!r}")
    for table, what in ((sinusoids, "sinusoid (amplitude, frequency)"),
                        (biases, "bias intensity")):
        for sig, v in table.items():
            vals = v if isinstance(v, tuple) else (v,)
            if not all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in vals):
                raise ValueError(f"{sig} {what} must be positive and finite, got {v!r}")
    unknown = (set(noise) | set(sinusoids) | set(biases)) - set(_STATE)
    if unknown:
        raise ValueError(f"unknown disturbance {sorted(unknown)}; expected {sorted(_STATE)}")
    lin = linearize_cruise(V, h, params)
    names = list(lin.state_labels)
    signals = [s for s in _STATE if s in noise or s in sinusoids or s in biases]
    Bd = np.zeros((lin.nstates, len(signals)))
    for j, s in enumerate(signals):
        Bd[names.index(_STATE[s]), j] = 1.0
    plant = ct.ss(lin.A, np.hstack([lin.B, Bd]), lin.C,
                  np.zeros((lin.nstates, 2 + len(signals))), states=names,
                  inputs=["Phi", "delta_e", *signals], outputs=names, name="hfv_lin")
    blocks = [plant, servo_lag("Phi", servo_tau).copy("Phi_servo"),
              servo_lag("delta_e", servo_tau).copy("delta_e_servo")]
    white = []
    for s in signals:
        parts = []
        models = [("", noise, lambda v, n: noise_shaping(*v, name=n)),
                  ("_sin", sinusoids, lambda v, n: _oscillator(*v, n)),
                  ("_bias", biases, lambda v, n: _drift(v, n))]
        for tag, table, make in models:
            if s in table:
                g = make(table[s], f"{s}{tag}_model")
                blocks.append(ct.ss(g.A, g.B, g.C, g.D, inputs=[f"w_{s}{tag}"],
                                    outputs=[f"{s}{tag}_part"], name=f"{s}{tag}_model"))
                white.append(f"w_{s}{tag}")
                parts.append(f"{s}{tag}_part")
        blocks.append(ct.summing_junction(inputs=parts, output=s, name=f"{s}_sum"))
    return ct.interconnect(blocks, inplist=["Phi_cmd", "delta_e_cmd", *white],
                           inputs=["Phi_cmd", "delta_e_cmd", *white],
                           outlist=[*names, *signals], outputs=[*names, *signals],
                           name="disturbed_vehicle")


@dataclass(frozen=True)
class Sensors:
    """What the flight computer measures, and how well (white noise of the given
    standard deviation per sample at ``rate``, i.e. of spectral density σ²/rate).

    The defaults are representative, not a particular vehicle's: an INS blended with
    GPS for V, h and the flight-path angle, the INS for θ, a rate gyro for Q."""

    V: float = 0.1
    """σ of the velocity [ft/s]."""
    h: float = 1.0
    """σ of the altitude [ft]."""
    gamma: float = 1e-4
    """σ of the flight-path angle [rad]."""
    theta: float = 1e-4
    """σ of the pitch angle [rad]."""
    Q: float = 1e-4
    """σ of the pitch rate [rad/s]."""
    gyro_bending: tuple[float, float] = (0.0, 0.0)
    """(k1, k2): the gyro reads Q + k1·η̇1 + k2·η̇2 [rad/s per (ft·slug^0.5/ft)/s]: the
    bending mode's slope at the gyro (0: a gyro at an antinode of slope)."""
    rate: float = 100.0
    """Sample rate of the sensors [Hz]."""

    def __post_init__(self) -> None:
        for f in ("V", "h", "gamma", "theta", "Q", "rate"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Sensors.{f} must be positive and finite, got {v!r}")
        if len(self.gyro_bending) != 2 or not all(math.isfinite(k) for k in self.gyro_bending):
            raise ValueError(f"Sensors.gyro_bending must be two finite numbers, got "
                             f"{self.gyro_bending!r}")

    def matrices(self, sys: ct.StateSpace) -> tuple[np.ndarray, np.ndarray]:
        """``(C, R)``: the measurements of ``sys``'s states (rows V, h, γ, θ, Q_gyro) and
        the noise's spectral density."""
        names = list(sys.output_labels)
        C = np.vstack([sys.C[names.index(s)] for s in MEASURED])
        k1, k2 = self.gyro_bending
        C[4] += k1 * sys.C[names.index("eta1_dot")] + k2 * sys.C[names.index("eta2_dot")]
        sigma = np.array([self.V, self.h, self.gamma, self.theta, self.Q])
        return C, np.diag(sigma**2 / self.rate)


#: Bryson's rule for the commands: a deviation of 0.05 in Φ or 0.05 rad in δe costs as
#: much as 1 ft of altitude error at ρ = 1 (the LQR baseline's scales).
COMMAND_SCALE = (0.05, 0.05)
#: The velocity error's weight against the altitude error's [ft²/(ft/s)²]: 0.1 ft/s of
#: e_V costs as much as 1 ft of e_h.
VELOCITY_WEIGHT = 100.0


@dataclass(frozen=True)
class Limit:
    """A bound: the rms errors at each control weight ρ, and at the smallest."""

    e_h: float
    """rms altitude error at the smallest ρ [ft]."""
    e_V: float
    """rms velocity error at the smallest ρ [ft/s]."""
    by_rho: dict = field(default_factory=dict)
    """{ρ: (rms e_h, rms e_V)} (the cost falls as ρ → 0 and levels off at the bound)."""
    closed_loop: ct.StateSpace | None = field(default=None, compare=False, repr=False)
    """The closed loop at the smallest ρ: unit white inputs, outputs e_V, e_h."""


def _weights(sys, rho: float, velocity_weight: float):
    names = list(sys.output_labels)
    Ce = np.vstack([sys.C[names.index("h")], sys.C[names.index("V")]])
    Q = Ce.T @ np.diag([1.0, velocity_weight]) @ Ce
    R = rho * np.diag([1.0 / s**2 for s in COMMAND_SCALE])
    return Q, R, Ce


def _rms(Acl, Bw, Ce) -> tuple[float, float]:
    P = solve_continuous_lyapunov(Acl, -Bw @ Bw.T)
    return tuple(math.sqrt(max(float(c @ P @ c), 0.0)) for c in Ce)


def _closed(Acl, Bw, Ce, nw) -> ct.StateSpace:
    return ct.ss(Acl, Bw, Ce[[1, 0]], np.zeros((2, nw)), outputs=["e_V", "e_h"])


def _check_weight(velocity_weight) -> float:
    if not (isinstance(velocity_weight, (int, float)) and math.isfinite(velocity_weight)
            and velocity_weight > 0):
        raise ValueError(f"velocity_weight must be positive and finite, got {velocity_weight!r}")
    return float(velocity_weight)


#: The control weights the limits are computed at, largest first (the bound is the last).
RHOS = (1.0, 1e-2, 1e-4, 1e-6, 1e-8)


def full_information_limit(velocity_weight: float = VELOCITY_WEIGHT, rhos=RHOS,
                           noise: dict | None = None, servo_tau: float = 0.03,
                           params=None) -> Limit:
    """The H₂ bound with full information (module docstring): for each ρ of ``rhos`` the
    LQR of the cost e_h² + ``velocity_weight``·e_V² + ρ·|u / COMMAND_SCALE|², and its
    closed loop's stationary rms errors (Lyapunov equation) under unit white noise into
    the filters."""
    velocity_weight = _check_weight(velocity_weight)
    sys = disturbance_plant(noise, servo_tau, params)
    nw = sys.ninputs - 2
    Bu, Bw = sys.B[:, :2], sys.B[:, 2:]
    by_rho, closed = {}, None
    for rho in sorted(rhos, reverse=True):
        Q, R, Ce = _weights(sys, rho, velocity_weight)
        K, _, _ = ct.lqr(sys.A, Bu, Q, R, method="scipy")
        Acl = sys.A - Bu @ K
        by_rho[rho] = _rms(Acl, Bw, Ce)
        closed = _closed(Acl, Bw, Ce, nw)
    e_h, e_V = by_rho[min(rhos)]
    return Limit(e_h, e_V, by_rho, closed)


def output_feedback_limit(velocity_weight: float = VELOCITY_WEIGHT,
                          sensors: Sensors | None = None, rhos=RHOS,
                          noise: dict | None = None, servo_tau: float = 0.03,
                          params=None) -> Limit:
    """As :func:`full_information_limit`, measuring only what ``sensors`` (default
    :class:`Sensors`) measure, with their noise: the LQG optimum (a Kalman filter of the
    same model; no law with these measurements does better on this cost). The closed
    loop's inputs are the process noise, then the measurement noise, each of unit
    intensity."""
    velocity_weight = _check_weight(velocity_weight)
    by_rho, closed = {}, None
    for rho in sorted(rhos, reverse=True):
        d = lqg_design(rho, 0.0, sensors, noise, servo_tau, params, velocity_weight)
        cl = d.closed_loop
        by_rho[rho] = _rms(cl.A, cl.B, cl.C[[1, 0]])
        closed = ct.ss(cl.A, cl.B, cl.C[:2], cl.D[:2], outputs=["e_V", "e_h"])
    e_h, e_V = by_rho[min(rhos)]
    return Limit(e_h, e_V, by_rho, closed)


def estimation_limit(sensors: Sensors | None = None, noise: dict | None = None,
                     servo_tau: float = 0.03, params=None) -> Limit:
    """The information bound: the stationary error of the best causal estimate (the
    Kalman filter) of h and V from ``sensors``. Whatever a law does, the error it
    leaves is the estimate's plus what it does with the estimate, which is uncorrelated
    with the estimate's error (the orthogonality of the filter), so no law, linear or
    not, brings the rms e_h or e_V below these at small signal, at any control cost and
    with any use of the throttle. ``Limit.closed_loop`` is the estimation error process
    (unit white process and measurement noise → ``e_V``, ``e_h``)."""
    sensors = Sensors() if sensors is None else sensors
    sys = disturbance_plant(noise, servo_tau, params)
    Bw = sys.B[:, 2:]
    Cm, Rm = sensors.matrices(sys)
    L, P, _ = ct.lqe(sys.A, Bw, Cm, np.eye(Bw.shape[1]), Rm, method="scipy")
    names = list(sys.output_labels)
    Ce = np.vstack([sys.C[names.index("h")], sys.C[names.index("V")]])
    e_h, e_V = (math.sqrt(max(float(c @ P @ c), 0.0)) for c in Ce)
    error = ct.ss(sys.A - L @ Cm, np.hstack([Bw, -L @ np.sqrt(Rm)]), Ce[[1, 0]],
                  np.zeros((2, Bw.shape[1] + Cm.shape[0])), outputs=["e_V", "e_h"])
    return Limit(e_h, e_V, {}, error)


@dataclass(frozen=True)
class LQGDesign:
    """A linear observer-based law: a Kalman filter of a design model (the vehicle, the
    servos and the disturbance models of :func:`disturbance_plant`) from
    :class:`Sensors`, and LQR state feedback of the estimate, u = −K x̂ (u: deviations of
    the commands from the trim). It is evaluated on ``truth``, the same vehicle with only
    the disturbances that are there (by default SPEC 9's noise)."""

    rho: float
    """Control weight of the LQR (cost e_h² + w_V·e_V² + ρ·|u / COMMAND_SCALE|²)."""
    ltr: float
    """Loop-transfer-recovery noise: fictitious white noise of this intensity at each plant
    input in the filter's model (0: none; larger recovers the state feedback's margins)."""
    sensors: Sensors
    model: ct.StateSpace = field(repr=False, compare=False)
    """The design model (:func:`disturbance_plant`)."""
    truth: ct.StateSpace = field(repr=False, compare=False)
    """What it is evaluated on (:func:`disturbance_plant`)."""
    K: np.ndarray = field(repr=False, compare=False)
    L: np.ndarray = field(repr=False, compare=False)

    @property
    def controller(self) -> ct.StateSpace:
        """y (the :data:`MEASURED` deviations) → u (``Phi_cmd``, ``delta_e_cmd``
        deviations)."""
        sys = self.model
        Cm, _ = self.sensors.matrices(sys)
        A = sys.A - sys.B[:, :2] @ self.K - self.L @ Cm
        return ct.ss(A, self.L, -self.K, np.zeros((2, Cm.shape[0])),
                     inputs=list(MEASURED), outputs=["Phi_cmd", "delta_e_cmd"], name="lqg")

    @property
    def closed_loop(self) -> ct.StateSpace:
        """``truth`` under the law: unit white process noise, then unit white measurement
        noise → ``e_V``, ``e_h``, ``Phi_cmd``, ``delta_e_cmd``."""
        p, k = self.truth, self.controller
        Cm, Rm = self.sensors.matrices(p)
        Bu, Bw = p.B[:, :2], p.B[:, 2:]
        n, nc, m, nw = p.nstates, k.nstates, Cm.shape[0], Bw.shape[1]
        A = np.block([[p.A, Bu @ k.C], [k.B @ Cm, k.A]])
        B = np.block([[Bw, np.zeros((n, m))], [np.zeros((nc, nw)), k.B @ np.sqrt(Rm)]])
        names = list(p.output_labels)
        C = np.vstack([np.hstack([p.C[names.index("V")], np.zeros(nc)]),
                       np.hstack([p.C[names.index("h")], np.zeros(nc)]),
                       np.hstack([np.zeros((2, n)), k.C])])
        return ct.ss(A, B, C, np.zeros((4, nw + m)),
                     outputs=["e_V", "e_h", "Phi_cmd", "delta_e_cmd"])

    def rms(self) -> dict[str, float]:
        """Stationary rms of e_V [ft/s], e_h [ft] and of the commands' deviations
        (Φ [-], δe [rad]) on ``truth``."""
        cl = self.closed_loop
        P = solve_continuous_lyapunov(cl.A, -cl.B @ cl.B.T)
        return {o: math.sqrt(max(float(cl.C[i] @ P @ cl.C[i]), 0.0))
                for i, o in enumerate(cl.output_labels)}


def lqg_design(rho: float, ltr: float = 0.0, sensors: Sensors | None = None,
               noise: dict | None = None, servo_tau: float = 0.03, params=None,
               velocity_weight: float = VELOCITY_WEIGHT, sinusoids: dict | None = None,
               biases: dict | None = None) -> LQGDesign:
    """The LQG law of :class:`LQGDesign` for ``rho`` and ``ltr`` (the cost of
    :func:`full_information_limit`), its design model the noise of ``noise`` plus the
    internal models ``sinusoids`` and ``biases`` (:func:`disturbance_plant`); its truth
    the noise alone."""
    if not (rho > 0 and math.isfinite(rho)) or not (ltr >= 0 and math.isfinite(ltr)):
        raise ValueError(f"rho must be positive and ltr non-negative, finite; got {rho!r}, "
                         f"{ltr!r}")
    sensors = Sensors() if sensors is None else sensors
    model = disturbance_plant(noise, servo_tau, params, sinusoids=sinusoids, biases=biases)
    truth = (model if not (sinusoids or biases)
             else disturbance_plant(noise, servo_tau, params))
    Bu, Bw = model.B[:, :2], model.B[:, 2:]
    Cm, Rm = sensors.matrices(model)
    G = np.hstack([Bw, Bu])
    W = np.diag([1.0] * Bw.shape[1] + [ltr**2] * 2)
    L, _, _ = ct.lqe(model.A, G, Cm, W, Rm, method="scipy")
    Q, R, _ = _weights(model, rho, _check_weight(velocity_weight))
    K, _, _ = ct.lqr(model.A, Bu, Q, R, method="scipy")
    return LQGDesign(rho, ltr, sensors, model, truth, np.asarray(K), np.asarray(L))


def input_margins(design: LQGDesign, omega: np.ndarray | None = None) -> dict[str, float]:
    """Symmetric disk margins α of ``design``'s loop at the plant input: at ``delta_e``
    and at ``Phi`` one loop at a time (the other closed), and ``simultaneous`` (both
    inputs perturbed at once, :func:`simultaneous_disk_margin`)."""
    sys = design.truth
    Cm, _ = design.sensors.matrices(sys)
    P = ct.ss(sys.A, sys.B[:, :2], Cm, np.zeros((Cm.shape[0], 2)))
    Kc = design.controller
    w = np.logspace(-4, 3, 2000) if omega is None else np.asarray(omega, float)
    # c = Kc y, y = P (c + w): T maps the perturbation at each input to the command, and
    # the loop at input j with the other closed is L_j = −T_jj / (1 + T_jj) (as
    # hfvctl.loop.stability.closed_loop_margins; only the disk margin: the classical ones
    # go through polynomials that overflow at this order)
    T = ct.feedback(ct.series(P, Kc), np.eye(2), sign=1)
    out = {}
    for j, loop in ((1, "delta_e"), (0, "Phi")):
        Tjj = ct.ss(T.A, T.B[:, [j]], T.C[[j], :], T.D[[j], [j]].reshape(1, 1))
        dm, _, _ = ct.disk_margins(ct.feedback(-Tjj, 1, sign=1), w, skew=0.0)
        out[loop] = float(np.min(dm))
    out["simultaneous"] = simultaneous_disk_margin(-Kc * P, w)
    return out


def internal_models(sinusoid_V: float = 0.0, bias_V: float = 0.0, bias_gamma: float = 0.0,
                    bias_Q: float = 0.0) -> dict:
    """``sinusoids`` and ``biases`` of :func:`lqg_design` from flat numbers (what a
    controller's keyword arguments can carry): ``sinusoid_V`` the frequency [Hz] of a
    resonator on d_V at SPEC 9's amplitude (0: none), ``bias_*`` the drift intensities
    of constants on d_V, d_γ, d_Q (0: none)."""
    biases = {s: v for s, v in (("d_V", bias_V), ("d_gamma", bias_gamma), ("d_Q", bias_Q))
              if v > 0}
    sinusoids = {"d_V": (0.5, sinusoid_V)} if sinusoid_V > 0 else {}
    return {"sinusoids": sinusoids, "biases": biases}


def _mu_diagonal(M: np.ndarray) -> float:
    """The structured singular value of ``M`` for a diagonal complex perturbation of
    scalars: its D-scaled upper bound min_D σ̄(D M D⁻¹), D = diag(d_1, …, d_{n−1}, 1),
    which equals μ for up to three blocks (Doyle, 1982). The bound is convex in log d
    (Doyle), so scipy's bounded scalar search finds it for two loops, Nelder–Mead for
    more."""
    from scipy.optimize import minimize, minimize_scalar

    n = M.shape[0]
    if n == 1:
        return float(abs(M[0, 0]))

    def scaled(logd):
        d = np.exp(np.append(logd, 0.0))
        return float(np.linalg.norm((d[:, None] * M) / d[None, :], 2))

    if n == 2:
        best = minimize_scalar(lambda x: scaled(np.array([x])), bounds=(-30.0, 30.0),
                               method="bounded", options={"xatol": 1e-9})
    else:
        best = minimize(scaled, np.zeros(n - 1), method="Nelder-Mead",
                        options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 2000})
    return min(float(best.fun), scaled(np.zeros(n - 1)))


def simultaneous_disk_margin(L: ct.StateSpace, omega: np.ndarray) -> float:
    """The symmetric (skew 0) disk margin of the MIMO loop ``L`` (negative feedback) for
    independent perturbations of every loop at once: min over ``omega`` of
    1/μ(S − I/2), S = (I + L)⁻¹, μ for a diagonal complex perturbation
    (:func:`_mu_diagonal`). The definition python-control's ``disk_margins`` computes for
    a MIMO loop with SLICOT's μ bound (``ab13md``); here without slycot, which would
    change python-control's other numerical paths (Riccati solvers, realisations,
    polynomial margins) for every caller."""
    Ljw = np.asarray(L(1j * np.asarray(omega, float)))
    if Ljw.ndim == 2:
        Ljw = Ljw[:, :, None]
    n = Ljw.shape[0]
    eye = np.eye(n)
    worst = 0.0
    for k in range(Ljw.shape[2]):
        S = np.linalg.inv(eye + Ljw[:, :, k])
        worst = max(worst, _mu_diagonal(S - 0.5 * eye))
    return 1.0 / worst if worst > 0 else math.inf


def lqg_controller(design_params=None, design_trim=None, rho: float = 1.0, ltr: float = 0.0,
                   sinusoid_V: float = 0.0, bias_V: float = 0.0, bias_gamma: float = 0.0,
                   bias_Q: float = 0.0, name: str = "controller") -> ct.NonlinearIOSystem:
    """:func:`lqg_design` as a controller block of a closed loop (the contract of a
    controller of your own: ``f(design_params, design_trim, **kwargs)``): it reads the
    measured ``V, h, gamma, theta, Q`` and writes ``Phi_cmd``, ``delta_e_cmd`` = the trim
    inputs + the law's deviations; states the filter's estimate. A regulator about the
    trim it is designed at: for the commands held there (the disturbance study), not
    for a climb."""
    from hfvctl.model.trim import trim_cruise

    trim = design_trim if design_trim is not None else trim_cruise(7700.0, 85000.0,
                                                                    design_params)
    d = lqg_design(rho, ltr, params=design_params, **internal_models(
        sinusoid_V, bias_V, bias_gamma, bias_Q))
    K = d.controller
    y0 = np.asarray(trim.states[:len(MEASURED)], float)   # V, h, γ, θ, Q lead the states
    u0 = np.asarray(trim.inputs[:2], float)
    A, B, C = K.A, K.B, K.C

    def updfcn(t, x, u, params):
        return A @ x + B @ (np.asarray(u) - y0)

    def outfcn(t, x, u, params):
        return u0 + C @ x

    return ct.nlsys(updfcn, outfcn, name=name, states=[f"xhat{i}" for i in range(A.shape[0])],
                    inputs=list(MEASURED), outputs=["Phi_cmd", "delta_e_cmd"])


def stationary_max_quantile(closed: ct.StateSpace, window=(20.0, 200.0), n: int = 200,
                            seed: int = 0, q: float = 95.0, dt: float = 0.005,
                            output: str = "e_h") -> float:
    """The ``q``-th percentile of max |``output``| over ``window`` [s] on ``n`` sample
    paths of ``closed`` (unit-intensity white inputs) started in its stationary
    distribution: exact discretisation over steps of ``dt`` [s] (the state's covariance
    added per step by Van Loan's method), one generator per path from
    ``SeedSequence(seed).spawn(n)``."""
    from scipy.linalg import expm

    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not (math.isfinite(dt) and dt > 0 and 0 <= window[0] < window[1]
            and math.isfinite(window[1])):
        raise ValueError(f"need dt > 0 and 0 <= window[0] < window[1], finite; got dt = "
                         f"{dt!r}, window = {window!r}")
    if not 0 <= q <= 100:
        raise ValueError(f"q must be a percentile in [0, 100], got {q!r}")
    if output not in closed.output_labels:
        raise ValueError(f"unknown output {output!r}; the loop has {closed.output_labels}")
    if np.max(np.linalg.eigvals(closed.A).real) >= 0:
        raise ValueError("the closed loop is not stable: it has no stationary distribution")
    A, B = closed.A, closed.B
    nx = B.shape[0]
    Ad = expm(A * dt)
    M = expm(np.block([[-A, B @ B.T], [np.zeros_like(A), A.T]]) * dt)
    Qd = Ad @ M[:nx, nx:]
    row = closed.C[list(closed.output_labels).index(output)]

    def factor(S):
        w, V = np.linalg.eigh(0.5 * (S + S.T))
        return V * np.sqrt(np.clip(w, 0.0, None))

    Fq = factor(Qd)
    Fp = factor(solve_continuous_lyapunov(A, -B @ B.T))
    rngs = [np.random.default_rng(c) for c in np.random.SeedSequence(seed).spawn(n)]
    X = np.column_stack([Fp @ r.standard_normal(nx) for r in rngs])
    peak = np.zeros(n)
    first, steps = int(round(window[0] / dt)), int(round(window[1] / dt))
    chunk = 500
    for start in range(0, steps, chunk):
        k_end = min(start + chunk, steps)
        # each path's draws from its own generator, in time order: (steps, nx, path)
        draws = np.stack([r.standard_normal((k_end - start, nx)) for r in rngs], axis=-1)
        for k in range(start, k_end):
            X = Ad @ X + Fq @ draws[k - start]
            if k + 1 >= first:
                np.maximum(peak, np.abs(row @ X), out=peak)
    return float(np.percentile(peak, q))
