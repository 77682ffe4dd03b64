"""Fused closed-loop right-hand side: the same blocks, composed in signal order.

:func:`control.interconnect` is the user-facing model, but every call of its
right-hand side evaluates each block's output several times and gathers
signals through matrix products. :func:`fused_rhs` composes the same pure
functions (:func:`hfvctl.model.plant_derivatives`,
:func:`hfvctl.controllers.controller_law`, the actuator maps, the filter
matrices) directly, in signal order (filters → controller → actuators →
plant), with no fixed-point loop. The state vector has exactly the layout of
the interconnected system built by :meth:`hfvctl.closedloop.ClosedLoopSpec.build`,
so results of both backends compare element by element.

The fused function is elementwise in the state: given ``x`` of shape
``(n, k)`` it returns ``(n, k)``, so a solver's finite-difference Jacobian
costs one call (``vectorized=True`` in :func:`scipy.integrate.solve_ivp`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hfvctl.actuators import bouc_wen_output, bouc_wen_rates, deadzone
from hfvctl.closedloop import CLOSED_LOOP_OUTPUTS, ClosedLoopSpec
from hfvctl.controllers import controller_law
from hfvctl.model import forces, plant_constants, plant_derivatives

__all__ = ["FusedLoop", "fuse"]


@dataclass(frozen=True)
class FusedLoop:
    """A fused closed loop: right-hand side and output map for fixed external inputs."""

    rhs: Callable[[float, np.ndarray], np.ndarray]
    """``rhs(t, x)``: state derivative; ``x`` may be ``(n,)`` or ``(n, k)``."""
    outputs: Callable[[np.ndarray, np.ndarray], np.ndarray]
    """``outputs(t, x)``: closed-loop outputs on a grid (``x`` of shape ``(n, k)``)."""
    nstates: int
    state_labels: tuple[str, ...]
    output_labels: tuple[str, ...]


def _actuator_parts(spec, offset):
    """(output(x, cmd), rates(x, cmd) or None, nstates) for one actuator spec."""
    lim = spec.limits
    lo, hi = lim.lower, lim.upper

    def clip(v):
        return np.minimum(np.maximum(v, lo), hi)

    if spec.kind == "hysteresis":
        bw = spec.bouc_wen

        def out(x, cmd):
            return clip(bouc_wen_output(x[offset], x[offset + 1], bw.a, bw.b))

        def rates(x, cmd):
            return bouc_wen_rates(cmd, x[offset], x[offset + 1], bw.tau, bw.c, bw.omega, bw.n,
                                  lim.rate)

        return out, rates, 2

    if spec.kind == "deadzone":
        dz = spec.deadzone

        def vmap(u):
            return deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l)
    else:
        def vmap(u):
            return u

    if spec.has_servo:
        def out(x, cmd):
            return clip(vmap(x[offset]))

        def rates(x, cmd):
            return (np.minimum(np.maximum((cmd - x[offset]) / lim.tau, -lim.rate), lim.rate),)

        return out, rates, 1

    def out(x, cmd):
        return clip(vmap(cmd))

    return out, None, 0


def fuse(spec: ClosedLoopSpec, inputs: tuple[float, float, float, float, float],
         state_labels: tuple[str, ...] | None = None) -> FusedLoop:
    """Fuse the closed loop of ``spec`` for constant external inputs.

    Parameters
    ----------
    spec : ClosedLoopSpec
    inputs : tuple
        ``(V_c, h_c, d_V, d_gamma, d_Q)``, held constant.
    state_labels : tuple, optional
        Labels to attach (those of ``spec.build()``); for information only.
    """
    V_c, h_c, d_V, d_gamma, d_Q = (float(v) for v in inputs)
    A, B, _, _ = spec.filters.matrices()
    a10, a11, b1 = A[1, 0], A[1, 1], B[1, 0]
    C = spec.constants
    p = plant_constants(spec.params)
    acts = spec.actuator_specs
    out_Phi, rate_Phi, n_Phi = _actuator_parts(acts["Phi"], 14)
    out_de, rate_de, n_de = _actuator_parts(acts["delta_e"], 14 + n_Phi)
    ip = 14 + n_Phi + n_de  # first plant state
    n = ip + 9

    def parts(t, x):
        # signal order: filters and plant states are states; controller, actuators follow
        xc = x[4:14]
        V, h, gamma, theta, Q = x[ip], x[ip + 1], x[ip + 2], x[ip + 3], x[ip + 4]
        c_out, c_der = controller_law(t, V, h, gamma, theta, Q, x[0], x[2], x[3], xc, C)
        Phi = out_Phi(x, c_out[0])
        de = out_de(x, c_out[1])
        return c_out, c_der, Phi, de

    def rhs(t, x):
        c_out, c_der, Phi, de = parts(t, x)
        dx = np.empty_like(x, dtype=float)
        dx[0] = x[1]
        dx[1] = a10 * x[0] + a11 * x[1] + b1 * V_c
        dx[2] = x[3]
        dx[3] = a10 * x[2] + a11 * x[3] + b1 * h_c
        dx[4:14] = c_der
        if rate_Phi is not None:
            dx[14:14 + n_Phi] = rate_Phi(x, c_out[0])
        if rate_de is not None:
            dx[14 + n_Phi:ip] = rate_de(x, c_out[1])
        dx[ip:] = plant_derivatives(*x[ip:], Phi, de, d_V, d_gamma, d_Q, p)
        return dx

    def outputs(t, x):
        c_out, _, Phi, de = parts(t, x)
        xp = x[ip:]
        alpha = xp[3] - xp[2]
        f = forces(xp[0], xp[1], alpha, Phi, de, p)
        shape = np.shape(x[0])
        rows = [*xp, alpha, *f, x[0], x[1], x[2], x[3], *c_out, Phi, de]
        return np.stack([np.broadcast_to(r, shape) for r in rows])

    labels = tuple(state_labels) if state_labels is not None else ()
    return FusedLoop(rhs, outputs, n, labels, CLOSED_LOOP_OUTPUTS)
