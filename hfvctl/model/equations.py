"""The HFV equations of motion, Eq. (1)-(2), as pure functions.

These functions are the single place where the physics is written. The
python-control block (:func:`hfvctl.model.plant.hfv_plant`) calls them, and the
compiled loop is traced through that block (:mod:`hfvctl.sim.tracing`). They use
only arithmetic and numpy ufuncs, so they work on floats, on numpy arrays
(vectorised over a time grid) and on CasADi symbols.

``p`` is an :class:`~hfvctl.model.params.HFVParams` or its float-only mirror
:class:`PlantConstants` (same field names).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hfvctl.model.params import HFVParams

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "PlantConstants",
    "plant_constants",
    "air_density",
    "forces",
    "plant_derivatives",
    "V_GUARD",
]

#: Plant state names, in order (the public contract, SPEC section 1).
STATE_NAMES = ("V", "h", "gamma", "theta", "Q", "eta1", "eta1_dot", "eta2", "eta2_dot")
#: Plant control input names, in order.
INPUT_NAMES = ("Phi", "delta_e")

#: Floor on V in 1/V terms [ft/s]. python-control evaluates blocks at zero
#: signals; the simulation envelope stops any run long before V gets near it.
V_GUARD = 1.0


class PlantConstants(NamedTuple):
    """Float-only mirror of :class:`HFVParams` (for compiled code)."""

    m: float
    Iyy: float
    g: float
    S: float
    cbar: float
    z_T: float
    rho0: float
    h0: float
    hs: float
    CL_a: float
    CL_de: float
    CL_0: float
    CD_a2: float
    CD_a: float
    CD_de2: float
    CD_de: float
    CD_0: float
    CM_a2: float
    CM_a: float
    CM_0: float
    c_e: float
    beta: tuple
    zeta1: float
    zeta2: float
    omega1: float
    omega2: float
    psi1: float
    psi2: float
    N1_a2: float
    N1_a: float
    N1_0: float
    N2_a2: float
    N2_a: float
    N2_de: float
    N2_0: float


def plant_constants(params: HFVParams) -> PlantConstants:
    """Return the float-only mirror of ``params`` (every value a float: a run-time parameter
    of the compiled loop, :mod:`hfvctl.sim.tracing`)."""
    def as_float(v):
        return tuple(float(b) for b in v) if isinstance(v, (tuple, list)) else float(v)

    return PlantConstants(**{n: as_float(getattr(params, n)) for n in PlantConstants._fields})


def _exp(x):
    # Scalars use the C library's exp (as compiled code does); numpy's vectorised
    # exp may differ by 1 ulp. Symbols go to np.exp, which CasADi overloads.
    return math.exp(x) if isinstance(x, float) else np.exp(x)


def air_density(h, p):
    """Exponential atmosphere ρ(h) = ρ0 exp(−(h − h0)/hs) [slug/ft³]."""
    return p.rho0 * _exp(-(h - p.h0) / p.hs)


def forces(V, h, alpha, Phi, delta_e, p):
    """Dynamic pressure, thrust, drag, lift, moment and generalised forces.

    Returns ``(qbar, T, D, L, M, N1, N2)`` in lbf/ft² and lbf/ft (M in
    lbf·ft/ft). Works elementwise on arrays.
    """
    b = p.beta
    qbar = 0.5 * air_density(h, p) * V * V
    a2 = alpha * alpha
    a3 = a2 * alpha
    T = ((b[0] * Phi + b[1]) * a3 + (b[2] * Phi + b[3]) * a2
         + (b[4] * Phi + b[5]) * alpha + (b[6] * Phi + b[7]))
    qS = qbar * p.S
    D = qS * (p.CD_a2 * a2 + p.CD_a * alpha + p.CD_de2 * delta_e * delta_e
              + p.CD_de * delta_e + p.CD_0)
    L = qS * (p.CL_a * alpha + p.CL_de * delta_e + p.CL_0)
    M = p.z_T * T + qS * p.cbar * (p.CM_a2 * a2 + p.CM_a * alpha + p.CM_0
                                   + p.c_e * delta_e)
    N1 = p.N1_a2 * a2 + p.N1_a * alpha + p.N1_0
    N2 = p.N2_a2 * a2 + p.N2_a * alpha + p.N2_de * delta_e + p.N2_0
    return qbar, T, D, L, M, N1, N2


def plant_derivatives(V, h, gamma, theta, Q, eta1, eta1_dot, eta2, eta2_dot,
                      Phi, delta_e, d_V, d_gamma, d_Q, p):
    """Right-hand side of Eq. (1) with additive disturbances.

    ``d_V`` [ft/s²], ``d_gamma`` [rad/s] and ``d_Q`` [rad/s²] add to V̇, γ̇
    and Q̇. The two flexible equations are linear in (η̈1, η̈2) and are
    solved exactly; their determinant 1 + (ψ1² + ψ2²)/Iyy is never zero.
    Returns the 9 state derivatives as a tuple, in :data:`STATE_NAMES` order.
    """
    alpha = theta - gamma
    _, T, D, L, M, N1, N2 = forces(V, h, alpha, Phi, delta_e, p)
    Vg = np.maximum(V, V_GUARD)
    V_dot = (T * np.cos(alpha) - D) / p.m - p.g * np.sin(gamma) + d_V
    h_dot = V * np.sin(gamma)
    gamma_dot = (T * np.sin(alpha) + L) / (p.m * Vg) - p.g * np.cos(gamma) / Vg + d_gamma

    # k1 η̈1 + c η̈2 = F1,  c η̈1 + k2 η̈2 = F2
    c = p.psi1 * p.psi2 / p.Iyy
    k1 = 1.0 + p.psi1 * p.psi1 / p.Iyy
    k2 = 1.0 + p.psi2 * p.psi2 / p.Iyy
    F1 = (-2.0 * p.zeta1 * p.omega1 * eta1_dot - p.omega1 * p.omega1 * eta1 + N1
          - p.psi1 * M / p.Iyy)
    F2 = (-2.0 * p.zeta2 * p.omega2 * eta2_dot - p.omega2 * p.omega2 * eta2 + N2
          - p.psi2 * M / p.Iyy)
    det = k1 * k2 - c * c
    eta1_ddot = (k2 * F1 - c * F2) / det
    eta2_ddot = (k1 * F2 - c * F1) / det
    Q_dot = (M + p.psi1 * eta1_ddot + p.psi2 * eta2_ddot) / p.Iyy + d_Q
    return (V_dot, h_dot, gamma_dot, Q, Q_dot, eta1_dot, eta1_ddot, eta2_dot, eta2_ddot)
