"""Trim and linearisation of the HFV plant at a cruise or climb condition.

Examples
--------
>>> import numpy as np
>>> from hfvctl.model.trim import trim_cruise
>>> tr = trim_cruise(7700.0, 85000.0)
>>> round(float(np.degrees(tr.alpha)), 4), round(float(tr.inputs[0]), 4)
(1.6459, 0.2681)
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np

from hfvctl.model.equations import INPUT_NAMES, STATE_NAMES
from hfvctl.model.params import HFVParams
from hfvctl.model.plant import hfv_plant

__all__ = [
    "NoTrimError",
    "TrimResult",
    "trim_cruise",
    "linearize_cruise",
    "calibrate_flexible_forcing",
    "Mode",
    "ModalSummary",
    "modal_summary",
    "TRIM_TOLERANCE",
    "PAPER_TABLE1",
    "table1_comparison",
]

#: A trim is accepted when the largest scaled derivative residual is below this.
TRIM_TOLERANCE = 1e-9


class NoTrimError(ValueError):
    """The vehicle has no physical trim at the requested condition."""

_FIXED_STATES = [0, 1, 2, 4, 6, 8]  # V, h, gamma given; Q, eta dots zero
_ZERO_DERIVS = [0, 2, 4, 6, 8]  # V, gamma, Q, eta1_dot, eta2_dot rates vanish
# Trim answers must be physical: a root outside these is not a cruise trim.
_ALPHA_LIMIT = math.radians(20.0)
_PHI_RANGE = (0.0, 1.5)
_DELTA_E_LIMIT = math.radians(45.0)


@dataclass(frozen=True)
class TrimResult:
    """A trimmed flight condition.

    Attributes
    ----------
    V, h, gamma : float
        The requested condition [ft/s, ft, rad].
    states : ndarray
        The 9 plant states in :data:`hfvctl.model.equations.STATE_NAMES` order.
    inputs : ndarray
        ``[Phi, delta_e]`` [-, rad].
    alpha : float
        Angle of attack θ − γ [rad].
    residual : float
        Largest absolute value of the constrained state derivatives at the
        solution (V̇ [ft/s²], γ̇ [rad/s], Q̇ [rad/s²], η̈ [1/s²]).
    params : HFVParams
        Parameters used.
    """

    V: float
    h: float
    gamma: float
    states: np.ndarray
    inputs: np.ndarray
    alpha: float
    residual: float
    params: HFVParams

    def as_dict(self) -> dict[str, float]:
        """Named trim values in internal units (rad), plus degree copies."""
        d = {n: float(v) for n, v in zip(STATE_NAMES, self.states)}
        d.update({n: float(v) for n, v in zip(INPUT_NAMES, self.inputs)})
        d["alpha"] = float(self.alpha)
        d["alpha_deg"] = math.degrees(self.alpha)
        d["theta_deg"] = math.degrees(self.states[3])
        d["gamma_deg"] = math.degrees(self.gamma)
        d["delta_e_deg"] = math.degrees(self.inputs[1])
        d["residual"] = float(self.residual)
        return d


def _check_condition(V: float, h: float, gamma: float) -> tuple[float, float, float]:
    for name, value in (("V", V), ("h", h), ("gamma", gamma)):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if float(V) <= 0.0:
        raise ValueError(f"V must be positive, got {V!r} ft/s")
    if abs(float(gamma)) >= math.pi / 2:
        raise ValueError(f"gamma must be within ±90°, got {gamma!r} rad")
    return float(V), float(h), float(gamma)


def trim_cruise(V: float = 7700.0, h: float = 85000.0, params: HFVParams | None = None,
                gamma: float = 0.0) -> TrimResult:
    """Trim the plant in steady flight at speed ``V``, altitude ``h``.

    Solves V̇ = γ̇ = Q̇ = η̈1 = η̈2 = 0 with Q = η̇1 = η̇2 = 0 for θ, η1, η2,
    Φ and δe using :func:`control.find_operating_point`.

    Parameters
    ----------
    V : float
        Airspeed [ft/s], positive.
    h : float
        Altitude [ft].
    params : HFVParams, optional
        Model parameters (SPEC defaults if omitted).
    gamma : float
        Flight-path angle [rad]; non-zero gives a steady climb (ḣ = V sin γ).

    Returns
    -------
    TrimResult

    Raises
    ------
    ValueError
        If the condition is invalid (not a number, not finite, V ≤ 0,
        |γ| ≥ 90°).
    NoTrimError
        (a ``ValueError``) If there is no trim with |α| < 20°, 0 ≤ Φ ≤ 1.5,
        |δe| < 45°. The message says why: the dynamic pressure overflows,
        the model is not finite, the solver found no solution (its scaled
        residual is given), or the solution breaks the named bound.
    """
    V, h, gamma = _check_condition(V, h, gamma)
    params = HFVParams() if params is None else params
    try:
        return _trim_memo(V, h, gamma, params)
    except TypeError:  # a parameter set that cannot be hashed (an array field): no memo
        return _trim(V, h, gamma, params)


@functools.lru_cache(maxsize=512)
def _trim_memo(V: float, h: float, gamma: float, params: HFVParams) -> TrimResult:
    # a tune or a campaign trims the same vehicles again for every design and law
    return _trim(V, h, gamma, params)


def _trim(V: float, h: float, gamma: float, params: HFVParams) -> TrimResult:
    where = f"V = {V:g} ft/s, h = {h:g} ft, gamma = {math.degrees(gamma):g} deg"
    density_ratio, qbar = _density_ratio_and_qbar(V, h, params)
    if not math.isfinite(qbar):
        raise NoTrimError(
            f"no trim at {where}: the dynamic pressure rho(h) V^2 / 2 overflows "
            f"(rho/rho0 = {density_ratio:.3g}); this is not a flight condition of the model")
    plant = hfv_plant(params)
    scale = _derivative_scale(params, V)

    attempts = []
    # The residual is a polynomial in α; two guesses catch the root reliably.
    for alpha0, phi0, de0 in ((0.03, 0.3, 0.2), (0.0, 0.1, 0.0)):
        x0 = np.zeros(9)
        x0[0], x0[1], x0[2], x0[3] = V, h, gamma, gamma + alpha0
        # Far from any trim the solver's iterates can overflow; every such case
        # is classified below, so numpy's floating-point warnings are silenced.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            # find_operating_point counts unconstrained outputs as constraints
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            op = ct.find_operating_point(
                plant, x0, [phi0, de0], ix=_FIXED_STATES, idx=_ZERO_DERIVS,
                return_result=True, root_kwargs={"tol": 1e-14})
            states = np.asarray(op.states, dtype=float)
            inputs = np.asarray(op.inputs, dtype=float)
            dx = np.asarray(plant.dynamics(0.0, states, inputs), dtype=float)
        finite = bool(np.all(np.isfinite(dx)) and np.all(np.isfinite(states))
                      and np.all(np.isfinite(inputs)))
        residual = float(np.max(np.abs(dx[_ZERO_DERIVS]))) if finite else math.inf
        scaled = float(np.max(np.abs(dx[_ZERO_DERIVS]) / scale)) if finite else math.inf
        alpha = float(states[3] - states[2])
        violations = _bound_violations(alpha, inputs)
        if scaled < TRIM_TOLERANCE and not violations:
            states.flags.writeable = inputs.flags.writeable = False  # shared by the memo
            return TrimResult(V, h, gamma, states, inputs, alpha, residual, params)
        attempts.append((scaled, alpha, inputs, violations, finite))
    raise NoTrimError(_no_trim_reason(where, attempts, qbar, density_ratio))


def _density_ratio_and_qbar(V: float, h: float, params: HFVParams) -> tuple[float, float]:
    """ρ(h)/ρ0 and q̄ = ρ V²/2 [lbf/ft²] in Python floats (inf on overflow, no warning)."""
    try:
        ratio = math.exp(-(h - params.h0) / params.hs)
    except OverflowError:
        return math.inf, math.inf
    return ratio, 0.5 * params.rho0 * ratio * V * V


def _bound_violations(alpha: float, inputs: np.ndarray) -> list[str]:
    """The physical trim bounds a candidate breaks, as phrases naming each bound."""
    out = []
    phi, de = float(inputs[0]), float(inputs[1])
    if not abs(alpha) < _ALPHA_LIMIT:
        out.append(f"|alpha| = {abs(math.degrees(alpha)):.3g} deg is not below its bound "
                   f"{math.degrees(_ALPHA_LIMIT):g} deg")
    if not phi >= _PHI_RANGE[0]:
        out.append(f"Phi = {phi:.3g} is below its lower bound {_PHI_RANGE[0]:g}")
    elif not phi <= _PHI_RANGE[1]:
        out.append(f"Phi = {phi:.3g} is above its upper bound {_PHI_RANGE[1]:g}")
    if not abs(de) < _DELTA_E_LIMIT:
        out.append(f"|delta_e| = {abs(math.degrees(de)):.3g} deg is not below its bound "
                   f"{math.degrees(_DELTA_E_LIMIT):g} deg")
    return out


def _no_trim_reason(where: str, attempts: list, qbar: float, density_ratio: float) -> str:
    """Why no attempt gave a trim: an unphysical solution, no solution, or overflow."""
    at = f"(qbar = {qbar:.3g} lbf/ft^2, rho/rho0 = {density_ratio:.3g})"
    solved = [a for a in attempts if a[0] < TRIM_TOLERANCE]
    if solved:
        scaled, alpha, inputs, violations, _ = solved[0]
        return (f"no physical trim at {where} {at}: the trim equations are solved "
                f"(scaled residual {scaled:.3g}) but {'; '.join(violations)} "
                f"(alpha = {math.degrees(alpha):.3g} deg, Phi = {inputs[0]:.3g}, "
                f"delta_e = {math.degrees(inputs[1]):.3g} deg)")
    finite = [a for a in attempts if a[4]]
    if not finite:
        return (f"no trim at {where} {at}: the model's forces are not finite at the "
                f"solver's iterates (overflow), so the trim equations cannot be solved")
    scaled, alpha, inputs, violations, _ = min(finite, key=lambda a: a[0])
    where_stopped = (f"alpha = {math.degrees(alpha):.3g} deg, Phi = {inputs[0]:.3g}, "
                     f"delta_e = {math.degrees(inputs[1]):.3g} deg")
    extra = f"; that point also breaks: {'; '.join(violations)}" if violations else ""
    return (f"no trim at {where} {at}: the solver found no solution of the trim "
            f"equations (best scaled residual {scaled:.3g} against the tolerance "
            f"{TRIM_TOLERANCE:g}, at {where_stopped}){extra}")


def _derivative_scale(params: HFVParams, V: float) -> np.ndarray:
    """Typical size of each constrained derivative, to make residuals relative."""
    return np.array([params.g, params.g / V, 1.0, params.omega1**2, params.omega2**2])


def calibrate_flexible_forcing(params: HFVParams | None = None, V: float = 7700.0,
                               h: float = 85000.0, eta1: float = 0.97,
                               eta2: float = 0.7967) -> HFVParams:
    """Return ``params`` with N1^α, N2^α set so that the trim has ``eta1, eta2``.

    SPEC section 2: N_i = N_i^α α with N_i^α = ω_i² η_i*/α*, α* the trim
    angle of attack at (V, h, γ = 0); the other N coefficients are zeroed.
    This is exact only for ψ1 = ψ2 = 0 (then the rigid trim does not depend
    on the flexible states).
    """
    params = HFVParams() if params is None else params
    if params.psi1 != 0.0 or params.psi2 != 0.0:
        raise ValueError("calibrate_flexible_forcing needs psi1 = psi2 = 0")
    zeroed = params.replace(N1_a2=0.0, N1_a=0.0, N1_0=0.0, N2_a2=0.0, N2_a=0.0,
                            N2_de=0.0, N2_0=0.0)
    alpha = trim_cruise(V, h, zeroed).alpha
    return zeroed.replace(N1_a=params.omega1**2 * eta1 / alpha,
                          N2_a=params.omega2**2 * eta2 / alpha)


def linearize_cruise(V: float = 7700.0, h: float = 85000.0,
                     params: HFVParams | None = None, gamma: float = 0.0,
                     trim: TrimResult | None = None) -> ct.StateSpace:
    """Linearise the plant at its trim; states, inputs and outputs keep their names.

    The outputs are the 9 states (C = I, D = 0). Pass ``trim`` to reuse a
    trim already computed.

    Examples
    --------
    >>> from hfvctl.model.trim import linearize_cruise
    >>> sys = linearize_cruise()
    >>> sys.input_labels
    ['Phi', 'delta_e']
    """
    trim = trim_cruise(V, h, params, gamma) if trim is None else trim
    plant = hfv_plant(trim.params)
    A, B = _central_jacobians(plant, trim.states, trim.inputs)
    return ct.ss(A, B, np.eye(9), np.zeros((9, 2)), name="hfv_lin",
                 states=list(STATE_NAMES), inputs=list(INPUT_NAMES),
                 outputs=list(STATE_NAMES))


def central_jacobian(fun, z, rel_step: float = 1e-5) -> np.ndarray:
    """∂fun/∂z by central differences with steps ``rel_step``·max(|z_j|, 1).

    ``control.linearize`` uses one forward step (1e-6) for every variable;
    with h ≈ 85000 ft that leaves ~1e-5 relative error in the h column.
    Steps scaled to each variable and central differences give O(step²).
    """
    z = np.asarray(z, dtype=float)
    cols = []
    for j in range(z.size):
        step = rel_step * max(abs(z[j]), 1.0)
        zp, zm = z.copy(), z.copy()
        zp[j] += step
        zm[j] -= step
        cols.append((np.asarray(fun(zp)) - np.asarray(fun(zm))) / (2.0 * step))
    return np.column_stack(cols)


def _central_jacobians(plant, x, u):
    """(A, B) of ``plant`` at (x, u) by :func:`central_jacobian`."""
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    A = central_jacobian(lambda z: plant.dynamics(0.0, z, u), x)
    B = central_jacobian(lambda z: plant.dynamics(0.0, x, z), u)
    return A, B


#: The paper's Table 1 (initial states), in its own units.
PAPER_TABLE1 = (
    ("V", 7700.0, "ft/s"), ("h", 85000.0, "ft"), ("gamma", 0.0, "deg"),
    ("theta", 1.6325, "deg"), ("Q", 0.0, "deg/s"), ("eta1", 0.97, "ft·slug^0.5/ft"),
    ("eta1_dot", 0.0, "ft/s·slug^0.5/ft"), ("eta2", 0.7967, "ft·slug^0.5/ft"),
    ("eta2_dot", 0.0, "ft/s·slug^0.5/ft"),
)


def table1_comparison(trim: TrimResult | None = None) -> list[dict]:
    """The paper's Table 1 beside this model's trim at 7700 ft/s, 85000 ft.

    θ differs by 0.8 % (1.6459° against 1.6325°); no published parameter
    explains it and hfvctl does not tune it away (SPEC 2).
    """
    trim = trim_cruise(7700.0, 85000.0) if trim is None else trim
    rows = []
    for (name, paper, unit), ours in zip(PAPER_TABLE1, trim.states):
        value = math.degrees(ours) if unit.startswith("deg") else float(ours)
        rows.append({"state": name, "unit": unit, "paper": paper, "hfvctl": value,
                     "difference": value - paper})
    return rows


@dataclass(frozen=True)
class Mode:
    """One eigenvalue of a linearisation, with its label."""

    label: str
    eigenvalue: complex
    damping: float
    frequency: float
    """Natural frequency |λ| [rad/s]."""
    dominant_state: str


@dataclass(frozen=True)
class ModalSummary:
    """Labelled open-loop modes and transmission zeros."""

    modes: tuple[Mode, ...]
    zeros_de_h: np.ndarray
    zeros_mimo: np.ndarray

    def mode(self, label: str) -> list[Mode]:
        """All modes carrying ``label``."""
        found = [m for m in self.modes if m.label == label]
        if not found:
            raise ValueError(f"no mode labelled {label!r}")
        return found


def _participation(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and participation factors |v_ki w_ik| (scale invariant)."""
    eigvals, right = np.linalg.eig(A)
    left = np.linalg.inv(right)
    return eigvals, np.abs(right * left.T)


def modal_summary(sys: ct.StateSpace) -> ModalSummary:
    """Label the modes of a plant linearisation and compute its zeros.

    Labels: a mode whose participation factors are dominated by ``eta1`` /
    ``eta2`` (or their rates) is ``flexible 1`` / ``flexible 2``; of the
    rigid modes, a slow oscillatory pair (|λ| < 0.5 rad/s) is ``phugoid``,
    a near-zero real mode (|λ| < 1e-3) is ``altitude``, and the rest (the
    fast real pair of this vehicle) ``short period``. Zeros are transmission zeros of the
    minimal realisation (modes that cannot be seen are removed first, so
    decoupled flexible modes do not show up as zeros).
    """
    eigvals, part = _participation(sys.A)
    names = list(sys.state_labels)
    modes = []
    for k, lam in enumerate(eigvals):
        dom = names[int(np.argmax(part[:, k]))]
        if dom in ("eta1", "eta1_dot"):
            label = "flexible 1"
        elif dom in ("eta2", "eta2_dot"):
            label = "flexible 2"
        elif abs(lam.imag) > 0.0 and abs(lam) < 0.5:
            label = "phugoid"
        elif abs(lam) < 1e-3:
            label = "altitude"
        else:
            label = "short period"
        freq = abs(lam)
        damping = -lam.real / freq if freq > 0 else 1.0
        modes.append(Mode(label, complex(lam), float(damping), float(freq), dom))
    order = ["short period", "phugoid", "altitude", "flexible 1", "flexible 2"]
    modes.sort(key=lambda m: (order.index(m.label), m.eigenvalue.real, m.eigenvalue.imag))
    ih = names.index("h")
    iV = names.index("V")
    zeros_de_h = _transmission_zeros(sys.A, sys.B[:, [1]], np.eye(len(names))[[ih]])
    zeros_mimo = _transmission_zeros(sys.A, sys.B, np.eye(len(names))[[iV, ih]])
    return ModalSummary(tuple(modes), zeros_de_h, zeros_mimo)


def _transmission_zeros(A, B, C) -> np.ndarray:
    """Invariant zeros of (A, B, C, 0) less the input/output decoupling zeros.

    A decoupling zero is an eigenvalue μ of A whose mode cannot be seen
    (C v = 0, v the right eigenvector) or moved (w B = 0, w the left
    eigenvector). Removing them gives the zeros of the minimal realisation
    without slycot (the decoupled flexible modes are such zeros when ψ = 0).
    """
    D = np.zeros((C.shape[0], B.shape[1]))
    z = np.asarray(ct.zeros(ct.ss(A, B, C, D)), dtype=complex)
    z = z[np.isfinite(z)]
    eigvals, right = np.linalg.eig(A)
    left = np.linalg.inv(right)
    hidden = []
    for k, mu in enumerate(eigvals):
        v = right[:, k] / np.linalg.norm(right[:, k])
        w = left[k] / np.linalg.norm(left[k])
        seen = np.linalg.norm(C @ v) / max(np.linalg.norm(C), 1e-300)
        moved = np.linalg.norm(w @ B) / max(np.linalg.norm(B), 1e-300)
        if min(seen, moved) < 1e-9:
            hidden.append(mu)
    keep = [lam for lam in z
            if not any(abs(lam - mu) < 1e-6 * max(1.0, abs(mu)) for mu in hidden)]
    return np.sort_complex(np.array(keep, dtype=complex))
