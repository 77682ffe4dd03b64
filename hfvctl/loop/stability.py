"""Local stability of a controller design at the cruise trim.

The back-stepping law's proportional part (N̂ = 0, c = 0, so the robust and
|∫e| terms vanish) is a static state feedback. Closing it around the plant
with ideal actuators and the references held at the trim, and linearising
at the trim, gives the local picture: SPEC 5.1 explains why the paper
preset diverges (unstable poles near +35.7 and +3.4 1/s: k_h = 2 rad/ft on
an altitude error in feet) and SPEC 5.3 lists the tuned preset's poles
(≈ −30.9 V, −12.2 Q, −1.43 θ, −0.60 γ, −0.29 h).

A design with linear integral action (``StageGains.ki > 0``) has a linear
part larger than the proportional one: :func:`integral_stability` keeps the
integral state I_s of every stage whose k_i > 0 (still N̂ = 0, c = 0) and
:func:`loop_margins` breaks that loop at a plant input (δe or Φ) and
returns python-control's gain, phase and disk margins there.

Any closed loop (CATC, LQR, a block of your own) has the same margins by
another route: :func:`closed_loop_margins` linearises the python-control
system the simulations run, at its initial state, and reads each loop off
the map from a perturbation of a command to that command. For an AATC
design's linear part the two routes agree to 1e-8 (tests).

Examples
--------
>>> from hfvctl.loop.stability import local_stability
>>> ls = local_stability("tuned")
>>> ls.stable
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from hfvctl.blocks.controllers import (
    STAGES,
    ControllerParams,
    controller_law,
    get_preset,
    resolve_controller,
)
from hfvctl.model.equations import STATE_NAMES
from hfvctl.model.params import HFVParams
from hfvctl.model.plant import hfv_plant
from hfvctl.model.trim import _participation, central_jacobian, trim_cruise

__all__ = ["SERVO_TAU", "LocalStability", "proportional_part", "local_stability", "integral_part",
           "linear_loop", "integral_stability", "LoopMargins", "loop_margins", "design_margins",
           "margin_loops", "stability_report", "closed_loop_linearisation",
           "closed_loop_margins", "closed_loop_report", "NotAtRest", "servo_lag"]

#: The servo lag of ``hfvctl stability``'s reports and margins [s].
SERVO_TAU = 0.03


@dataclass(frozen=True)
class LocalStability:
    """Closed-loop eigenvalues of a design's proportional part at trim."""

    preset: str
    eigenvalues: np.ndarray
    dominant: tuple[str, ...]
    """The plant state with the largest participation in each eigenvalue."""
    system: ct.StateSpace
    """The closed-loop linearisation (states: the plant's)."""

    @property
    def stable(self) -> bool:
        """True if every eigenvalue has a negative real part."""
        return bool(np.all(self.eigenvalues.real < 0))

    @property
    def unstable(self) -> np.ndarray:
        """Eigenvalues with a non-negative real part."""
        return self.eigenvalues[self.eigenvalues.real >= 0]

    def as_rows(self) -> list[dict]:
        """One dict per eigenvalue (JSON-ready)."""
        return [{"real": float(l.real), "imag": float(l.imag), "dominant": d}
                for l, d in zip(self.eigenvalues, self.dominant)]


def proportional_part(design: ControllerParams) -> ControllerParams:
    """The design with c = 0, r = 0 and N̂(0) = 0 in every stage."""
    changes = {}
    for s in STAGES:
        changes.update({f"{s}__c": 0.0, f"{s}__r": 0.0, f"{s}__Nhat0": 0.0})
    return design.replace(**changes)


def local_stability(preset: str | ControllerParams = "tuned",
                    params: HFVParams | None = None, V: float = 7700.0,
                    h: float = 85000.0) -> LocalStability:
    """Linearise the plant under the proportional part of a design at the trim.

    Parameters
    ----------
    preset : str or ControllerParams
        A preset name (``paper``, ``tuned``, ``tuned_floor``) or a design.
    params : HFVParams, optional
    V, h : float
        Trim condition [ft/s, ft]; the references are held there.
    """
    design = get_preset(preset) if isinstance(preset, str) else preset
    label = preset if isinstance(preset, str) else design.name
    trim = trim_cruise(V, h, params)
    C = resolve_controller(proportional_part(design), trim.params, trim)
    xc = np.zeros(2 * len(STAGES))
    V_ref, h_ref = trim.states[0], trim.states[1]

    def law(t, x, u, _p):
        out, _ = controller_law(0.0, u[0], u[1], u[2], u[3], u[4], V_ref, h_ref, 0.0, xc, C)
        return np.array([out[0], out[1]])

    feedback = ct.nlsys(None, law, name="proportional_law",
                        inputs=["V", "h", "gamma", "theta", "Q"],
                        outputs=["Phi", "delta_e"])
    plant = hfv_plant(trim.params)
    loop = ct.interconnect([plant, feedback], inplist=[], outlist=list(STATE_NAMES),
                           outputs=list(STATE_NAMES), name="proportional_loop",
                           check_unused=False)
    A = central_jacobian(lambda x: loop.dynamics(0.0, x, []), trim.states)
    lin = ct.ss(A, np.zeros((9, 0)), np.eye(9), np.zeros((9, 0)), states=list(STATE_NAMES),
                outputs=list(STATE_NAMES), name="proportional_loop_lin")
    eigvals, part = _participation(A)
    order = np.argsort(-eigvals.real)
    eigvals, part = eigvals[order], part[:, order]
    dominant = tuple(STATE_NAMES[int(np.argmax(part[:, k]))] for k in range(len(eigvals)))
    return LocalStability(label, eigvals, dominant, lin)


def integral_part(design: ControllerParams) -> ControllerParams:
    """The design's linear part: c = 0, r = 0, N̂(0) = 0, the linear integral gains kept."""
    return proportional_part(design)


def _integral_stages(design: ControllerParams) -> tuple[int, ...]:
    return tuple(j for j, s in enumerate(STAGES) if design.stage(s).ki > 0)


def linear_loop(design: str | ControllerParams = "tuned", params: HFVParams | None = None,
                V: float = 7700.0, h: float = 85000.0, servo_tau: float = 0.0
                ) -> ct.StateSpace:
    """Linearisation at trim of the plant under the linear part of a design.

    The linear part is :func:`integral_part`: the proportional terms, the
    trim feed-forward and the ``-n k_i I`` terms (N̂ = 0, c = 0, so the robust
    and |∫e| terms vanish). References are held at the trim (V, h).
    ``servo_tau`` > 0 puts a first-order lag of that time constant [s] between
    each command and the plant (the hysteresis actuators' servo, SPEC 5.3;
    the Bouc–Wen loop itself has unit gain at small amplitude only, and is
    not linearised).

    Returns
    -------
    control.StateSpace
        States: the plant's, then ``I_<stage>`` of every stage with k_i > 0.
        Inputs ``w_Phi``, ``w_delta_e``: additive perturbations at the plant
        inputs (Φ = Φ_cmd + w_Φ, δe = δe_cmd + w_δe); ``w_h_ref_dot``: a
        perturbation of the ḣ_ref the law sees [ft/s] (in the rate form it
        enters χ_γ exactly as the altitude stage's output does). Outputs ``Phi_cmd``,
        ``delta_e_cmd``, ``e_V``, ``e_h``: the loop closed through the
        controller, so ``A`` is the closed loop.
    """
    design = get_preset(design) if isinstance(design, str) else design
    trim = trim_cruise(V, h, params)
    lin_design = integral_part(design)
    C = resolve_controller(lin_design, trim.params, trim)
    stages = _integral_stages(lin_design)
    V_ref, h_ref = trim.states[0], trim.states[1]
    n_p, n_i = len(STATE_NAMES), len(stages)
    plant = hfv_plant(trim.params)
    u0 = np.asarray(trim.inputs, dtype=float)

    def law(x, w_hdot=0.0):
        xc = np.zeros(2 * len(STAGES))
        for k, j in enumerate(stages):
            xc[2 * j] = x[n_p + k]
        out, der = controller_law(0.0, x[0], x[1], x[2], x[3], x[4], V_ref, h_ref, w_hdot,
                                  xc, C)
        return out, der

    n_s = 2 if servo_tau > 0 else 0

    def f(z):
        x, w = z[:n_p + n_i + n_s], z[n_p + n_i + n_s:]
        out, der = law(x, w[2])
        u = np.array([out[0], out[1]]) + w[:2]
        if n_s:
            act = x[n_p + n_i:]
            dx = plant.dynamics(0.0, x[:n_p], act)
            dact = (u - act) / servo_tau
        else:
            dx = plant.dynamics(0.0, x[:n_p], u)
            dact = np.zeros(0)
        return np.concatenate([dx, [der[2 * j] for j in stages], dact])

    def g(z):
        x, w = z[:n_p + n_i + n_s], z[n_p + n_i + n_s:]
        out, _ = law(x, w[2])
        return np.array([out[0], out[1], out[2], out[3]])

    z0 = np.concatenate([trim.states, np.zeros(n_i), u0[:n_s], np.zeros(3)])
    out0, _ = law(z0[:n_p + n_i])
    if not np.allclose([out0[0], out0[1]], u0, rtol=0, atol=1e-9) and lin_design.feedforward:
        raise ValueError("the design's command at trim is not the trim input")
    Jf, Jg = central_jacobian(f, z0), central_jacobian(g, z0)
    n = n_p + n_i + n_s
    states = (list(STATE_NAMES) + [f"I_{STAGES[j]}" for j in stages]
              + (["Phi_servo", "delta_e_servo"] if n_s else []))
    return ct.ss(Jf[:, :n], Jf[:, n:], Jg[:, :n], Jg[:, n:], states=states,
                 inputs=["w_Phi", "w_delta_e", "w_h_ref_dot"],
                 outputs=["Phi_cmd", "delta_e_cmd", "e_V", "e_h"], name="linear_loop")


def integral_stability(design: str | ControllerParams = "tuned",
                       params: HFVParams | None = None, V: float = 7700.0,
                       h: float = 85000.0, servo_tau: float = 0.0) -> LocalStability:
    """Closed-loop eigenvalues of the design's linear part, integral states included.

    For a design without integral gains (and ``servo_tau = 0``) this equals
    :func:`local_stability`. ``servo_tau``: see :func:`linear_loop`.
    """
    sys = linear_loop(design, params, V, h, servo_tau)
    label = design if isinstance(design, str) else design.name
    eigvals, part = _participation(sys.A)
    order = np.argsort(-eigvals.real)
    eigvals, part = eigvals[order], part[:, order]
    names = sys.state_labels
    dominant = tuple(names[int(np.argmax(part[:, k]))] for k in range(len(eigvals)))
    closed = ct.ss(sys.A, np.zeros((sys.nstates, 0)), np.eye(sys.nstates),
                   np.zeros((sys.nstates, 0)), states=names, outputs=names,
                   name="linear_loop_closed")
    return LocalStability(label, eigvals, dominant, closed)


@dataclass(frozen=True)
class LoopMargins:
    """Margins of a design's linear loop broken at one point."""

    loop: str
    """``delta_e`` or ``Phi``: broken at that plant input (the other stays closed);
    ``h``: broken at the altitude stage's output ḣ_cmd (rate form), the inner
    γ, θ, Q and V stages closed."""
    gain_margin: float
    """Upper gain margin [-] (python-control ``stability_margins``; inf if none)."""
    phase_margin: float
    """Phase margin [deg]."""
    phase_crossover: float
    """Frequency of the gain margin [rad/s]."""
    gain_crossover: float
    """Frequency of the phase margin [rad/s]."""
    disk_margin: float
    """Symmetric disk margin α [-] (python-control ``disk_margins``, skew 0)."""
    disk_gain_margin: tuple[float, float]
    """Gain range (1 − α/2)/(1 + α/2) … (1 + α/2)/(1 − α/2) the disk guarantees [-]."""
    disk_phase_margin: float
    """Phase change the disk guarantees [deg]."""
    loop_transfer: ct.StateSpace
    """L(s): the loop transfer at the break, negative-feedback convention."""

    def as_dict(self) -> dict:
        """JSON-ready view (without the transfer function)."""
        return {"loop": self.loop, "gain_margin": self.gain_margin,
                "phase_margin_deg": self.phase_margin,
                "phase_crossover_rad_s": self.phase_crossover,
                "gain_crossover_rad_s": self.gain_crossover, "disk_margin": self.disk_margin,
                "disk_gain_margin": list(self.disk_gain_margin),
                "disk_phase_margin_deg": self.disk_phase_margin}


def loop_margins(design: str | ControllerParams = "tuned", loop: str = "delta_e",
                 params: HFVParams | None = None, V: float = 7700.0, h: float = 85000.0,
                 omega: np.ndarray | None = None, servo_tau: float = 0.0) -> LoopMargins:
    """Gain, phase and disk margins of the design's linear part, broken at one point.

    ``loop = "delta_e"``: opened at the elevator (which closes the h, γ, θ and
    Q stages), ``"Phi"``: at the throttle (the V stage); the other input stays
    closed. ``"h"``: opened at the altitude stage's output ḣ_cmd (rate form
    only), so L(s) = (k_h + k_i/s)·P(s) with P the loop from ḣ_cmd to e_h
    with every other stage closed: the altitude chain's own margins.
    L(s) = −(signal at the break)/(perturbation at the break), so the closed
    loop is 1/(1 + L). With the loop opened at δe the open loop contains the
    unstable short-period pole, so the classical margins are read with the
    Nyquist count in mind (python-control reports the smallest, which may be
    a lower gain margin < 1); the disk margin (which needs the closed loop
    stable) is the more telling figure. ``servo_tau``: see :func:`linear_loop`.
    """
    if loop not in ("delta_e", "Phi", "h"):
        raise ValueError(f"unknown loop {loop!r}; expected 'delta_e', 'Phi' or 'h'")
    design = get_preset(design) if isinstance(design, str) else design
    if loop == "h":
        if design.altitude_form != "rate":
            raise ValueError("loop 'h' needs the rate-form altitude stage")
        gh = design.h
        # the altitude stage switched off (k > 0 is required: 1e-300 contributes nothing)
        sys = linear_loop(design.replace(h__k=1e-300, h__ki=0.0), params, V, h, servo_tau)
        P = ct.ss(sys.A, sys.B[:, [2]], sys.C[[3], :], sys.D[[3], [2]].reshape(1, 1))
        # PI as a state space (k + k_i/s): a transfer function here sent the whole
        # 14th-order loop through tf2ss and back, which is badly conditioned
        Ch = (ct.ss([[0.0]], [[1.0]], [[gh.ki / gh.error_scale]], [[gh.k]]) if gh.ki > 0
              else gh.k)
        L = ct.ss(ct.series(P, Ch), name="L_h")
    else:
        sys = linear_loop(design, params, V, h, servo_tau)
        j = 1 if loop == "delta_e" else 0
        A, B, Cm, D = sys.A, sys.B, sys.C, sys.D
        # x' = A x + B w with A = A_p + B_j K_j + B_o K_o; opening input j removes B_j K_j
        Kj = Cm[j, :]
        A_open = A - np.outer(B[:, j], Kj)
        L = ct.ss(A_open, B[:, [j]], -Kj[None, :], -D[[j], [j]].reshape(1, 1),
                  name=f"L_{loop}")
    return _margins_of(loop, L, omega)


def _margins_of(loop: str, L: ct.StateSpace, omega: np.ndarray | None) -> LoopMargins:
    """Classical and disk margins of the loop transfer ``L`` (negative feedback)."""
    # python-control polishes the crossings of a high-order polynomial, which overflows
    # (or meets NaN) harmlessly for some designs; its results agree with a dense
    # frequency response and with a second linearisation (tests)
    with np.errstate(over="ignore", invalid="ignore"):
        gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(L)
    w = np.logspace(-4, 3, 4000) if omega is None else np.asarray(omega, float)
    dm, dgm, dpm = ct.disk_margins(L, w, skew=0.0)
    alpha = float(np.min(dm))
    return LoopMargins(loop, float(gm), float(pm), float(wpc), float(wgc), alpha,
                       (float((1 - alpha / 2) / (1 + alpha / 2)),
                        float((1 + alpha / 2) / (1 - alpha / 2)) if alpha < 2 else math.inf),
                       float(np.min(dpm)), L)


def stability_report(preset: str | ControllerParams = "tuned",
                     params: HFVParams | None = None, servo_tau: float = SERVO_TAU) -> dict:
    """What ``hfvctl stability --json`` prints: the proportional part's eigenvalues, those
    with the integral terms and a ``servo_tau`` servo, and the loop margins at δe, Φ and
    the altitude stage (those the design has), JSON-ready."""
    ls = local_stability(preset, params)
    full = integral_stability(preset, params, servo_tau=servo_tau)
    margins = {loop: m.as_dict() for loop, m in design_margins(preset, params, servo_tau).items()}
    return {"preset": ls.preset, "stable": ls.stable, "eigenvalues": ls.as_rows(),
            "with_integrals_and_servo": {"stable": full.stable, "eigenvalues": full.as_rows()},
            "margins": margins}


def design_margins(preset: str | ControllerParams = "tuned", params: HFVParams | None = None,
                   servo_tau: float = SERVO_TAU) -> dict[str, LoopMargins]:
    """:func:`loop_margins` of every loop the design has: δe, Φ and (rate form) ḣ_cmd."""
    design = get_preset(preset) if isinstance(preset, str) else preset
    return {loop: loop_margins(design, loop, params, servo_tau=servo_tau)
            for loop in margin_loops(design)}


def margin_loops(design: ControllerParams) -> tuple[str, ...]:
    """The loops :func:`design_margins` breaks: ḣ_cmd only in the rate form (the paper's
    altitude form has no ḣ_cmd to break at)."""
    return ("delta_e", "Phi", "h") if design.altitude_form == "rate" else ("delta_e", "Phi")


# ------------------------------------------------------------------ any closed loop

class NotAtRest(ValueError):
    """The closed loop is not at an equilibrium at its initial state: nothing to
    linearise about."""


#: A state derivative at the initial state below this (relative to the state's size,
#: at least 1) counts as rest.
REST_TOLERANCE = 1e-8


def servo_lag(signal: str, servo_tau: float = SERVO_TAU) -> ct.StateSpace:
    """The actuator of ``signal`` as a first-order lag of ``servo_tau`` [s] (a unit gain
    if 0): ``{signal}_cmd`` → ``{signal}``, what the linearisations put in place of the
    dead-zone and Bouc–Wen blocks."""
    if servo_tau > 0:
        return ct.ss([[-1.0 / servo_tau]], [[1.0 / servo_tau]], [[1.0]], [[0.0]],
                     inputs=[f"{signal}_cmd"], outputs=[signal], states=["lag"])
    return ct.ss([], [], [], [[1.0]], inputs=[f"{signal}_cmd"], outputs=[signal])


def closed_loop_linearisation(spec, servo_tau: float = SERVO_TAU, t: float = 0.0
                              ) -> ct.StateSpace:
    """The closed loop of ``spec`` (a :class:`hfvctl.loop.closedloop.ClosedLoopSpec`, any
    controller: ``aatc``, ``catc``, ``lqr`` or a block of your own) linearised at its
    initial state, the trim.

    Unlike :func:`linear_loop`, which linearises the AATC law's linear part by hand,
    this linearises the python-control system the simulations run: the reference
    filters, the controller block, the plant; the commands held at the trim (V, h), no
    disturbance. The actuators are replaced by first-order lags of ``servo_tau`` [s]
    (none if 0): dead-zone and Bouc–Wen have no useful linearisation. Central
    differences at time ``t`` (a law that schedules on time, such as a decaying ι, is
    linearised at that instant).

    Returns
    -------
    control.StateSpace
        Inputs ``w_Phi``, ``w_delta_e``: perturbations added to the commands (before
        the servo); outputs ``Phi_cmd``, ``delta_e_cmd``; ``A`` is the closed loop.

    Raises
    ------
    NotAtRest
        If the loop is not at rest at its initial state (which state moves, how fast):
        a controller of your own that does not hold the trim with its states at zero.
    """
    import dataclasses

    from hfvctl.loop.closedloop import _SIGNALS, EXTERNAL_INPUTS

    linear = dataclasses.replace(spec, actuator_blocks={s_: servo_lag(s_, servo_tau)
                                                        for s_ in _SIGNALS})
    loop = linear.build("linearised_loop", perturb_commands=True)
    x0 = linear.initial_state(loop)  # a lag starts at the first command, the servo at rest
    labels = list(loop.state_labels)
    held = np.zeros(len(EXTERNAL_INPUTS))
    held[:2] = spec.trim.V, spec.trim.h
    u0 = np.concatenate([np.zeros(len(_SIGNALS)), held])
    dx = np.asarray(loop.dynamics(t, x0, u0), float)
    moving = np.abs(dx) / np.maximum(np.abs(x0), 1.0)
    if not np.all(moving <= REST_TOLERANCE):
        k = int(np.argmax(np.where(np.isfinite(moving), moving, np.inf)))
        raise NotAtRest(f"the closed loop is not at rest at its initial state (the trim): "
                        f"d{labels[k]}/dt = {dx[k]:.3g} at {labels[k]} = {x0[k]:.6g}; a "
                        "linearisation needs an equilibrium (does the controller hold the "
                        "trim command with its states at their initial values?)")
    rows = [list(loop.output_labels).index(f"{s_}_cmd") for s_ in _SIGNALS]
    A = central_jacobian(lambda z: loop.dynamics(t, z, u0), x0)
    B = central_jacobian(lambda w: loop.dynamics(t, x0, np.concatenate([w, held])), u0[:2])
    C = central_jacobian(lambda z: np.asarray(loop.output(t, z, u0))[rows], x0)
    D = central_jacobian(lambda w: np.asarray(loop.output(t, x0, np.concatenate([w, held])))
                         [rows], u0[:2])
    return ct.ss(A, B, C, D, states=labels, inputs=["w_Phi", "w_delta_e"],
                 outputs=[f"{s_}_cmd" for s_ in _SIGNALS], name="linearised_loop")


def closed_loop_margins(spec, servo_tau: float = SERVO_TAU, t: float = 0.0,
                        omega: np.ndarray | None = None) -> dict[str, LoopMargins]:
    """Loop margins of any closed loop at each command, the other loop closed.

    From :func:`closed_loop_linearisation`'s T(s) (perturbation at the command to
    the command): the loop transfer at break j is L_j = −T_jj / (1 + T_jj), since the
    command c_j = −L_j (c_j + w_j). For an AATC design's linear part this is the
    :func:`loop_margins` of ``delta_e`` and ``Phi`` by another route (tests).
    """
    return _command_margins(closed_loop_linearisation(spec, servo_tau, t), omega)


def _command_margins(T: ct.StateSpace, omega: np.ndarray | None = None
                     ) -> dict[str, LoopMargins]:
    """:func:`closed_loop_margins` of a linearisation ``T`` already made."""
    out = {}
    for loop in ("delta_e", "Phi"):
        j = T.output_labels.index(f"{loop}_cmd")
        Tjj = ct.ss(T.A, T.B[:, [j]], T.C[[j], :], T.D[[j], [j]].reshape(1, 1), T.dt)
        out[loop] = _margins_of(loop, ct.ss(ct.feedback(-Tjj, 1, sign=1), name=f"L_{loop}"),
                                omega)
    return out


#: |Re λ| below this [1/s] counts as a neutral mode (an integrator or adaptive estimate
#: the linearisation leaves at rest), neither stable nor unstable.
NEUTRAL = 1e-9


def closed_loop_report(spec, servo_tau: float = SERVO_TAU, t: float = 0.0) -> dict:
    """What ``hfvctl stability --controller NAME`` prints (JSON-ready): the eigenvalues of
    :func:`closed_loop_linearisation` (rightmost first) and :func:`closed_loop_margins`."""
    T = closed_loop_linearisation(spec, servo_tau, t)
    ev = np.linalg.eigvals(T.A)
    ev = ev[np.argsort(-ev.real, kind="stable")]
    unstable, neutral = int(np.sum(ev.real > NEUTRAL)), int(np.sum(np.abs(ev.real) <= NEUTRAL))
    margins = {} if unstable else {
        loop: m.as_dict() for loop, m in _command_margins(T).items()}
    return {"controller": str(spec.controller), "servo_tau": servo_tau, "t": t,
            "states": list(T.state_labels), "unstable": unstable, "neutral": neutral,
            "eigenvalues": [{"real": float(e.real), "imag": float(e.imag)} for e in ev],
            "margins": margins}
