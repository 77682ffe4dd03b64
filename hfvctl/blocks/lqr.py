"""A linear baseline: LQR state feedback with integral action, designed with python-control.

The design model is the plant linearised at a cruise trim
(:func:`hfvctl.model.trim.linearize_cruise`), reduced to its rigid-body states
``V, h, gamma, theta, Q`` and augmented with the integrals of the tracking
errors e_V = V − V_ref and e_h = h − h_ref:

    z = [V − V_ref, h − h_ref, γ − γ_ref, θ − θ_ref, Q, I_V, I_h],
    İ_V = e_V,   İ_h = e_h,   ż = A z + B ũ,   ũ = [Φ − Φ*, δe − δe*].

:func:`control.lqr` gives the gain K that minimises ∫ (zᵀ Q z + ũᵀ R ũ) dt
(Q and R diagonal, from :class:`LQRParams`), and the controller applies

    Φ_cmd, δe_cmd = (Φ*, δe*) − K z,

with the trim inputs (Φ*, δe*) as feed-forward.

The reference state follows the filters: V_ref, h_ref, γ_ref = asin(ḣ_ref/V_ref),
θ_ref = α* + γ_ref, Q_ref = 0 (:func:`lqr_controller`).

Flexible modes. The two bending modes (21.6 and 50.5 rad/s, ζ = 0.02) are
removed from the design model by residualisation (:func:`control.modred`,
``method="matchdc"``): η̇ = η̈ = 0, the bending follows α quasi-statically
and the reduced model keeps the DC gain of the full one. In this model the
η equations then give η̈ = 0 in Q̇ = (M + ψ1 η̈1 + ψ2 η̈2)/Iyy, so the
residualised rigid model is the same for every ψ, and with the default
ψ1 = ψ2 = 0 (the rigid rows of A do not see η) it is exactly the truncated
one. The controller does not measure η.

The design is checked on the full 9-state model: :attr:`LQRDesign.full_poles`
are its closed-loop poles with the rigid-body gain, and
:attr:`LQRDesign.margins` the loop margins at each plant input. With the
default weights the closed-loop rigid poles lie between 0.75 and 2.1 rad/s,
the Φ loop crosses over at 1.2 rad/s and the δe loop at 6.9 rad/s, 3.1×
below ω1 (|L_δe(jω1)| = 0.33); the δe loop cannot be much slower, since it
must stabilise the short-period divergence at +1.69 1/s. With ψ = 0 the
bending does not act on the rigid body and the gain does not see it, so the
full closed loop has the rigid poles plus the open-loop bending poles, all
stable. With inertial coupling (along ψ2 = −0.75 ψ1) the rigid-body gain
destabilises the first bending mode once ψ1 ≳ 180 slug^0.5·ft with the
default N coefficients (≈ 320 with the tests' coupled N set, whose
ψ = 400, −300 gives closed-loop poles +0.057 ± 18.5j). A
vehicle coupled that strongly needs the bending in the design model or a
notch filter, which this baseline does not have.

Examples
--------
>>> from hfvctl.blocks.lqr import design_lqr, lqr_controller
>>> design = design_lqr()
>>> bool(all(design.poles.real < 0) and all(design.full_poles.real < 0))
True
>>> ctrl = lqr_controller(design)
>>> ctrl.state_labels, ctrl.output_labels
(['I_V', 'I_h'], ['Phi_cmd', 'delta_e_cmd', 'e_V', 'e_h'])
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import control as ct
import numpy as np

from hfvctl.model.equations import INPUT_NAMES, STATE_NAMES, V_GUARD
from hfvctl.model.params import HFVParams
from hfvctl.model.trim import TrimResult, linearize_cruise, trim_cruise

__all__ = [
    "RIGID_STATES",
    "FLEXIBLE_STATES",
    "INTEGRAL_STATES",
    "LQR_INPUTS",
    "LQR_OUTPUTS",
    "LQRParams",
    "LoopMargins",
    "LQRDesign",
    "design_lqr",
    "loop_transfer",
    "lqr_controller",
]

#: Plant states fed back by the LQR controller (the rigid body).
RIGID_STATES = ("V", "h", "gamma", "theta", "Q")
#: Plant states left out of the design model (residualised).
FLEXIBLE_STATES = ("eta1", "eta1_dot", "eta2", "eta2_dot")
#: Controller states: I_V = ∫(V − V_ref) dt [ft·s], I_h = ∫(h − h_ref) dt [ft·s].
INTEGRAL_STATES = ("I_V", "I_h")
#: Inputs of :func:`lqr_controller` (plant states and references).
LQR_INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "h_ref", "h_ref_dot")
#: Outputs of :func:`lqr_controller`.
LQR_OUTPUTS = ("Phi_cmd", "delta_e_cmd", "e_V", "e_h")

_DESIGN_STATES = RIGID_STATES + INTEGRAL_STATES


@dataclass(frozen=True)
class LQRParams:
    """Diagonal LQR weights: J = ∫ (Σ w_z z_k² + w_Φ Φ̃² + w_δe δ̃e²) dt.

    Each weight is 1/(the deviation that costs as much as the others)²
    (Bryson's rule), so its unit is the inverse square of the signal's unit
    and J is in seconds; only the ratios matter. z are the deviations from
    the reference state (and the error integrals), Φ̃ and δ̃e the deviations
    from the trim inputs.

    The defaults are Bryson's rule with these deviations: V 10 ft/s and h
    10 ft; I_V and I_h 2 ft·s (strong integral action: the slow errors of the
    climb are driven out within the 200 s run); Φ 0.05 and δe 0.05 rad
    (2.9°); γ, θ and Q unweighted (the short period is stabilised through the
    h weight and the elevator cost; a γ weight of 1e4 1/rad², i.e. 0.01 rad,
    changes K by 0.6 %). Larger input weights slow the loops, but not much:
    the elevator must stabilise the short-period divergence (+1.69 1/s), and
    as w_Φ = w_δe → ∞ the δe loop crossover only falls from 6.9 to
    ≈ 3.3 rad/s.
    """

    V: float = 0.01
    """Weight on (V − V_ref)² [1/(ft/s)²]."""
    h: float = 0.01
    """Weight on (h − h_ref)² [1/ft²]."""
    gamma: float = 0.0
    """Weight on (γ − γ_ref)² [1/rad²]."""
    theta: float = 0.0
    """Weight on (θ − θ_ref)² [1/rad²]."""
    Q: float = 0.0
    """Weight on Q² [1/(rad/s)²]."""
    I_V: float = 0.25
    """Weight on I_V² = (∫ e_V dt)² [1/(ft·s)²]."""
    I_h: float = 0.25
    """Weight on I_h² = (∫ e_h dt)² [1/(ft·s)²]."""
    Phi: float = 400.0
    """Weight on (Φ − Φ*)² [-] (Φ is dimensionless)."""
    delta_e: float = 400.0
    """Weight on (δe − δe*)² [1/rad²]."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"LQRParams.{f.name} must be a finite number, got {v!r}")
            if v < 0:
                raise ValueError(f"LQRParams.{f.name} must be >= 0, got {v!r}")
        for name in ("Phi", "delta_e"):
            if getattr(self, name) <= 0:
                raise ValueError(f"LQRParams.{name} must be positive (R must be positive "
                                 f"definite), got {getattr(self, name)!r}")

    def state_weights(self) -> np.ndarray:
        """Q: diagonal weight on ``V, h, gamma, theta, Q, I_V, I_h``."""
        return np.diag([float(getattr(self, n)) for n in _DESIGN_STATES])

    def input_weights(self) -> np.ndarray:
        """R: diagonal weight on ``Phi, delta_e``."""
        return np.diag([float(self.Phi), float(self.delta_e)])


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of one loop broken at a plant input, the other loop closed.

    Computed on the SISO loop transfer function of :func:`loop_transfer`
    (negative feedback: the closed loop is stable for the loop gain k = 1).
    """

    signal: str
    """The plant input at which the loop is broken (``Phi`` or ``delta_e``)."""
    gain_margin_lower: float
    """Smallest factor k on the loop gain with a stable loop for all gains in
    (k, 1] [-]; 0 if every reduction is stable, NaN if the nominal loop is
    unstable."""
    gain_margin_upper: float
    """Largest factor k with a stable loop for all gains in [1, k) [-]; inf if
    every increase is stable, NaN if the nominal loop is unstable."""
    phase_margin: float
    """Phase margin (smallest in magnitude over the gain crossovers) [deg]."""
    gain_crossover: float
    """Frequency of that phase margin, where |L(jω)| = 1 [rad/s]."""
    stability_margin: float
    """min |1 + L(jω)| over 1e-4 … 1e3 rad/s: the distance of the Nyquist curve
    to −1 [-]."""

    def as_dict(self) -> dict:
        """JSON-ready view."""
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class LQRDesign:
    """An LQR design at a trim, with its analysis.

    Attributes
    ----------
    K : ndarray, shape (2, 7)
        Gain on ``[V, h, gamma, theta, Q, I_V, I_h]`` (rows ``Phi, delta_e``):
        ũ = −K z, units [input unit per state unit].
    A, B : ndarray
        The augmented rigid design model (7×7, 7×2).
    S : ndarray
        Solution of the algebraic Riccati equation (7×7).
    poles : ndarray
        Eigenvalues of A − B K [1/s].
    full_poles : ndarray
        Closed-loop poles of the full 9-state linear model plus the two
        integrators, with the rigid-body gain applied (the controller does
        not feed back η) [1/s].
    margins : dict[str, LoopMargins]
        Loop margins at each plant input (``Phi``, ``delta_e``) of the full
        flexible linear model.
    design_margins : dict[str, LoopMargins]
        The same on the rigid design model (where LQR guarantees a phase
        margin of at least 60° and a gain reduction margin of at least 1/2).
    trim : TrimResult
        The trim the design is built at.
    weights : LQRParams
        The weights used.
    linear_model : control.StateSpace
        The full linearisation at the trim (9 states).
    design_model : control.StateSpace
        The residualised rigid model (5 states ``RIGID_STATES``).
    """

    K: np.ndarray
    A: np.ndarray
    B: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    full_poles: np.ndarray
    margins: dict
    design_margins: dict
    trim: TrimResult
    weights: LQRParams
    linear_model: ct.StateSpace
    design_model: ct.StateSpace

    @property
    def state_labels(self) -> tuple[str, ...]:
        """Labels of the columns of :attr:`K` (and rows of :attr:`A`)."""
        return _DESIGN_STATES


def _augment(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[[A, 0], [C, 0]], [[B], [0]]: integrators of C x appended to the state."""
    n, m, k = A.shape[0], B.shape[1], C.shape[0]
    Aa = np.block([[A, np.zeros((n, k))], [C, np.zeros((k, k))]])
    return Aa, np.vstack([B, np.zeros((k, m))])


def _integrated(states: tuple[str, ...]) -> np.ndarray:
    """Rows selecting V and h from ``states``."""
    C = np.zeros((2, len(states)))
    C[0, states.index("V")] = C[1, states.index("h")] = 1.0
    return C


def loop_transfer(A: np.ndarray, B: np.ndarray, K: np.ndarray, i: int) -> ct.StateSpace:
    """SISO loop transfer function at plant input ``i`` with the other input's loop closed.

    The loop ẋ = A x + B u, u = −K x is cut at input ``i``: with
    u_j = −K_j x (j ≠ i) kept, a signal w injected at input i returns as
    −K_i x, so L(s) = K_i (sI − A + B_j K_j)⁻¹ B_i and the closed loop is
    the negative feedback of L (the :func:`control.stability_margins`
    convention).

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.blocks.lqr import loop_transfer
    >>> L = loop_transfer(np.array([[0.0]]), np.array([[1.0, 0.0]]),
    ...                   np.array([[2.0], [0.0]]), 0)
    >>> round(float(np.real(L(0.0 + 2.0j) * 2.0j)), 12)   # L = 2/s
    2.0
    """
    A, B, K = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, K))
    if i not in range(B.shape[1]):
        raise ValueError(f"input index {i!r} out of range for {B.shape[1]} inputs")
    others = [j for j in range(B.shape[1]) if j != i]
    Acl = A - B[:, others] @ K[others]
    return ct.ss(Acl, B[:, [i]], K[[i]], np.zeros((1, 1)))


def _stable(A: np.ndarray) -> bool:
    return bool(np.max(np.linalg.eigvals(A).real) < 0.0)


def _margins(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> dict[str, LoopMargins]:
    """:class:`LoopMargins` at each plant input of the loop (A, B, −K).

    The gain margins are found from :func:`control.stability_margins`: the
    closed loop kL can only change stability where k L(jω) = −1, i.e. at
    the gains 1/|L| of the phase crossovers. Between consecutive candidate
    gains stability is decided by the closed-loop eigenvalues.
    """
    out = {}
    w = np.logspace(-4, 3, 4000)
    for i, signal in enumerate(INPUT_NAMES):
        L = loop_transfer(A, B, K, i)
        gms, pms, _, _, wgcs, _ = ct.stability_margins(L, returnall=True)
        others = [j for j in range(B.shape[1]) if j != i]
        Acl = A - B[:, others] @ K[others]

        def stable(k, Acl=Acl, i=i):
            return _stable(Acl - k * B[:, [i]] @ K[[i]])

        gms = np.asarray(gms, dtype=float)
        # gains below 1e-9 come from L(0) = ∞ (the integrators): k → 0 itself
        cands = np.sort(gms[np.isfinite(gms) & (gms > 1e-9)])
        lower = [g for g in cands if g < 1.0]
        upper = [g for g in cands if g > 1.0]
        lo = hi = math.nan  # no margin: the nominal loop is unstable
        if stable(1.0):
            # walk out from k = 1 to the first candidate interval that is unstable
            prev = 1.0
            for g in reversed(lower):
                if not stable(math.sqrt(g * prev)):
                    lo = prev
                    break
                prev = g
            else:
                lo = 0.0 if stable(0.5 * prev) else prev
            prev = 1.0
            for g in upper:
                if not stable(math.sqrt(g * prev)):
                    hi = prev
                    break
                prev = g
            else:
                hi = math.inf if stable(2.0 * prev) else prev
        if len(pms):
            k = int(np.argmin(np.abs(pms)))
            pm, wgc = float(pms[k]), float(wgcs[k])
        else:
            pm, wgc = math.inf, math.nan
        resp = L(1j * w)
        sm = float(np.min(np.abs(1.0 + np.asarray(resp).ravel())))
        out[signal] = LoopMargins(signal, float(lo), float(hi), pm, wgc, sm)
    return out


def design_lqr(design_params: HFVParams | None = None, trim: TrimResult | None = None,
               weights: LQRParams | None = None) -> LQRDesign:
    """Design the LQR + integral controller at a trim with :func:`control.lqr`.

    Parameters
    ----------
    design_params : HFVParams, optional
        Design model; the SPEC defaults if omitted (and ``trim`` not given).
    trim : TrimResult, optional
        Design point; trimmed at 7700 ft/s, 85000 ft, γ = 0 under
        ``design_params`` if omitted.
    weights : LQRParams, optional
        LQR weights (:class:`LQRParams` defaults if omitted).

    Returns
    -------
    LQRDesign

    Raises
    ------
    ValueError
        If an argument has the wrong type or ``design_params`` disagrees
        with ``trim.params``. An unstable closed loop on the full flexible
        model is not an error: it shows in :attr:`LQRDesign.full_poles` (and
        NaN gain margins).

    Examples
    --------
    >>> from hfvctl.blocks.lqr import design_lqr
    >>> d = design_lqr()
    >>> d.K.shape, d.state_labels[5:]
    ((2, 7), ('I_V', 'I_h'))
    """
    if design_params is not None and not isinstance(design_params, HFVParams):
        raise ValueError(f"design_params must be an HFVParams, got "
                         f"{type(design_params).__name__}")
    if trim is None:
        trim = trim_cruise(7700.0, 85000.0, design_params)
    elif not isinstance(trim, TrimResult):
        raise ValueError(f"trim must be a TrimResult, got {type(trim).__name__}")
    elif design_params is not None and design_params != trim.params:
        raise ValueError("design_params differ from trim.params; pass one of them")
    weights = LQRParams() if weights is None else weights
    if not isinstance(weights, LQRParams):
        raise ValueError(f"weights must be an LQRParams, got {type(weights).__name__}")

    lin = linearize_cruise(trim=trim)
    red = ct.modred(lin, list(FLEXIBLE_STATES), method="matchdc", warn_unstable=False)
    rigid = ct.ss(red.A, red.B, np.eye(5), np.zeros((5, 2)), name="hfv_rigid",
                  states=list(RIGID_STATES), inputs=list(INPUT_NAMES),
                  outputs=list(RIGID_STATES))
    C = _integrated(RIGID_STATES)
    Q, R = weights.state_weights(), weights.input_weights()
    # scipy's Riccati solver whether or not slycot is installed: the same design either way
    K, S, poles = ct.lqr(rigid, Q, R, integral_action=C, method="scipy")
    K, S = np.asarray(K), np.asarray(S)
    A, B = _augment(rigid.A, rigid.B, C)

    # The full model with the rigid gain: K is zero on the eta columns.
    Af, Bf = _augment(lin.A, lin.B, _integrated(STATE_NAMES))
    Kf = np.zeros((2, Af.shape[0]))
    for j, name in enumerate(_DESIGN_STATES):
        Kf[:, (STATE_NAMES + INTEGRAL_STATES).index(name)] = K[:, j]
    full_poles = np.linalg.eigvals(Af - Bf @ Kf)

    return LQRDesign(K=K, A=A, B=B, S=S, poles=np.asarray(poles),
                     full_poles=np.sort_complex(full_poles), margins=_margins(Af, Bf, Kf),
                     design_margins=_margins(A, B, K), trim=trim, weights=weights,
                     linear_model=lin, design_model=rigid)


def lqr_controller(design: LQRDesign | None = None, name: str = "controller",
                   flight_path_reference: str = "climb") -> ct.NonlinearIOSystem:
    """Create the LQR controller block of a design.

    The block applies u = u* − K z (module docstring) with the reference
    state, for ``flight_path_reference="climb"`` (default),

        V_ref, h_ref (from the filters),   γ_ref = asin(ḣ_ref / V_ref),
        θ_ref = α* + γ_ref,   Q_ref = 0,

    so the filters' climb rate is the flight-path reference and the loop
    does not fight the commanded climb. With ``"trim"`` the reference is the
    trim's γ*, θ* = α* + γ*, which leaves the climb to the h feedback and
    the integrators: in the standard 200 s climb max |e_h| after 20 s is then
    0.41 ft instead of 0.033 ft. V_ref is floored at
    :data:`hfvctl.model.equations.V_GUARD` in the division, so the block is finite for
    all-zero inputs.

    This is a :func:`control.nlsys` block rather than
    :func:`control.create_statefbk_iosystem`, which would make every desired
    state and the feed-forward u* an input signal: here γ_ref and θ_ref are
    computed from the references and u* is a constant of the design, and no
    block of the closed loop supplies such signals (:func:`control.interconnect`
    would leave them at zero). Given the same x_d and u_d the two blocks
    agree (see the tests).

    Parameters
    ----------
    design : LQRDesign, optional
        The design (:func:`design_lqr` defaults if omitted).
    name : str
        System name.
    flight_path_reference : {"climb", "trim"}
        Reference for γ and θ: from the filters' climb rate, or the trim's.

    Returns
    -------
    control.NonlinearIOSystem
        States :data:`INTEGRAL_STATES` (zero at the start of a run), inputs
        :data:`LQR_INPUTS`, outputs :data:`LQR_OUTPUTS` (``Phi_cmd`` [-],
        ``delta_e_cmd`` [rad], ``e_V`` [ft/s], ``e_h`` [ft]).

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.blocks.lqr import design_lqr, lqr_controller
    >>> d = design_lqr()
    >>> ctrl = lqr_controller(d)
    >>> x = d.trim.states
    >>> u = [x[0], x[1], x[2], x[3], x[4], x[0], x[1], 0.0]   # at trim, refs at trim
    >>> bool(np.allclose(ctrl.output(0.0, [0.0, 0.0], u)[:2], d.trim.inputs, rtol=0, atol=0))
    True
    >>> bool(np.isfinite(ctrl.output(0.0, [0.0, 0.0], np.zeros(8))).all())
    True
    """
    design = design_lqr() if design is None else design
    if not isinstance(design, LQRDesign):
        raise ValueError(f"design must be an LQRDesign, got {type(design).__name__}")
    K = np.array(design.K, dtype=float)
    u_star = np.array(design.trim.inputs, dtype=float)
    alpha_star, gamma_star = float(design.trim.alpha), float(design.trim.gamma)
    if flight_path_reference not in ("climb", "trim"):
        raise ValueError(f"unknown flight_path_reference {flight_path_reference!r}; "
                         "expected 'climb' or 'trim'")
    climb = flight_path_reference == "climb"

    def law(x, u):
        V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot = u
        if climb:
            # numpy on scalars, not math.asin / min / max: the block traces (hfvctl.sim.tracing)
            gamma_ref = np.arcsin(np.minimum(1.0, np.maximum(-1.0, h_ref_dot
                                                             / np.maximum(V_ref, V_GUARD))))
        else:
            gamma_ref = gamma_star
        e_V, e_h = V - V_ref, h - h_ref
        z = np.array([e_V, e_h, gamma - gamma_ref, theta - (alpha_star + gamma_ref), Q,
                      x[0], x[1]])
        cmd = u_star - K @ z
        return cmd, e_V, e_h

    def updfcn(t, x, u, _params):
        _, e_V, e_h = law(x, u)
        return np.array([e_V, e_h])

    def outfcn(t, x, u, _params):
        cmd, e_V, e_h = law(x, u)
        return np.array([cmd[0], cmd[1], e_V, e_h])

    return ct.nlsys(updfcn, outfcn, name=name, states=list(INTEGRAL_STATES),
                    inputs=list(LQR_INPUTS), outputs=list(LQR_OUTPUTS))
