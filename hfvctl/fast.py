"""Fused closed-loop right-hand side: the same blocks, composed in signal order.

:func:`control.interconnect` is the user-facing model, but every call of its
right-hand side evaluates each block's output several times and gathers
signals through matrix products. The fused path composes the *same* pure
functions (:func:`hfvctl.model.plant_derivatives`,
:func:`hfvctl.controllers.controller_law`, the actuator maps of
:mod:`hfvctl.actuators`, the filter matrices) directly, in signal order
(filters → controller → actuators → plant), with no fixed-point loop and
no dicts or matrices built per call. The state vector has exactly the
layout of the system built by :meth:`hfvctl.closedloop.ClosedLoopSpec.build`,
so both backends compare element by element.

Two engines run the fused function:

* plain numpy (always available): the function is elementwise in the state,
  so ``x`` of shape ``(n, k)`` gives ``(n, k)``; a finite-difference
  Jacobian costs one call and outputs are computed over a whole time grid
  at once;
* numba (optional extra ``hfvctl[fast]``): the same Python source compiled
  (cached on disk after the first run), with a compiled Jacobian.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hfvctl.actuators import ActuatorSpec, bouc_wen_output, bouc_wen_rates, deadzone
from hfvctl.closedloop import CLOSED_LOOP_OUTPUTS, ClosedLoopSpec
from hfvctl.controllers import controller_law
from hfvctl.envelope import Envelope, smallest_margin
from hfvctl.model import forces, plant_constants, plant_derivatives

__all__ = ["FusedLoop", "fuse", "ActuatorConstants", "numba_available", "ENGINES"]

ENGINES = ("auto", "numpy", "numba")
_SQRT_EPS = math.sqrt(np.finfo(float).eps)


class ActuatorConstants(NamedTuple):
    """Float-only form of an :class:`~hfvctl.actuators.ActuatorSpec`."""

    kind: float
    """0 ideal, 1 dead-zone, 2 hysteresis."""
    servo: float
    """1 if the block has a (rate-limited) servo state."""
    u_a: float
    u_b: float
    k_r: float
    k_l: float
    a: float
    b: float
    c: float
    omega: float
    n: float
    tau: float
    lower: float
    upper: float
    rate: float


def actuator_constants(spec: ActuatorSpec) -> ActuatorConstants:
    """Pack an actuator spec for the fused path."""
    dz, bw, lim = spec.deadzone, spec.bouc_wen, spec.limits
    kind = {"ideal": 0.0, "deadzone": 1.0, "hysteresis": 2.0}[spec.kind]
    tau = bw.tau if spec.kind == "hysteresis" else lim.tau
    return ActuatorConstants(kind, 1.0 if spec.has_servo else 0.0, dz.u_a, dz.u_b, dz.k_r,
                             dz.k_l, bw.a, bw.b, bw.c, bw.omega, bw.n, tau, lim.lower,
                             lim.upper, lim.rate)


def _actuator_output(x, off, cmd, A):
    if A.kind == 2.0:
        v = bouc_wen_output(x[off], x[off + 1], A.a, A.b)
    else:
        u = x[off] if A.servo == 1.0 else cmd
        v = deadzone(u, A.u_a, A.u_b, A.k_r, A.k_l) if A.kind == 1.0 else u
    return np.minimum(np.maximum(v, A.lower), A.upper)


def _fused_rhs(t, x, dx, T, U, A, B, C, p, A1, A2, off1, off2, ip):
    """Write the closed-loop state derivative at (t, x) into ``dx``.

    The external inputs (V_c, h_c, d_V, d_gamma, d_Q) are the rows of ``U``
    on the time grid ``T``, interpolated linearly exactly as
    :func:`control.input_output_response` does; ``A``, ``B`` are the
    reference filter matrices; ``off1``, ``off2`` = first state of the Φ and
    δe actuators; ``ip`` = first plant state.
    """
    k = min(max(np.searchsorted(T, t), 1), T.shape[0] - 1)
    w = (t - T[k - 1]) / (T[k] - T[k - 1])
    V_c = U[0, k - 1] * (1.0 - w) + U[0, k] * w
    h_c = U[1, k - 1] * (1.0 - w) + U[1, k] * w
    d_V = U[2, k - 1] * (1.0 - w) + U[2, k] * w
    d_gamma = U[3, k - 1] * (1.0 - w) + U[3, k] * w
    d_Q = U[4, k - 1] * (1.0 - w) + U[4, k] * w
    c_out, c_der = controller_law(t, x[ip], x[ip + 1], x[ip + 2], x[ip + 3], x[ip + 4],
                                  x[0], x[2], x[3], x[4:14], C)
    Phi = _actuator_output(x, off1, c_out[0], A1)
    de = _actuator_output(x, off2, c_out[1], A2)
    # A @ x + B u exactly as python-control's StateSpace evaluates it, so the
    # two backends agree to the last bit (matmul rounds differently from a
    # hand-written sum) and their solvers take the same steps
    dV = A @ x[0:2]
    dh = A @ x[2:4]
    for j in range(2):
        dx[j] = dV[j] + B[j] * V_c
        dx[2 + j] = dh[j] + B[j] * h_c
    for k in range(10):
        dx[4 + k] = c_der[k]
    for off, cmd, A in ((off1, c_out[0], A1), (off2, c_out[1], A2)):
        if A.kind == 2.0:
            u_dot, ell_dot = bouc_wen_rates(cmd, x[off], x[off + 1], A.tau, A.c, A.omega, A.n,
                                            A.rate)
            dx[off] = u_dot
            dx[off + 1] = ell_dot
        elif A.servo == 1.0:
            dx[off] = np.minimum(np.maximum((cmd - x[off]) / A.tau, -A.rate), A.rate)
    d = plant_derivatives(x[ip], x[ip + 1], x[ip + 2], x[ip + 3], x[ip + 4], x[ip + 5],
                          x[ip + 6], x[ip + 7], x[ip + 8], Phi, de, d_V, d_gamma, d_Q, p)
    for k in range(9):
        dx[ip + k] = d[k]


def _fd_jacobian(t, x, J, f0, xp, fp, args):
    """Forward-difference Jacobian, steps √ε·max(|x_j|, 1), written into ``J``."""
    _fused_rhs(t, x, f0, *args)
    n = x.shape[0]
    for j in range(n):
        h = _SQRT_EPS * max(abs(x[j]), 1.0)
        for i in range(n):
            xp[i] = x[i]
        xp[j] = x[j] + h
        _fused_rhs(t, xp, fp, *args)
        for i in range(n):
            J[i, j] = (fp[i] - f0[i]) / h


_COMPILED: dict[str, Callable] = {}


def numba_available() -> bool:
    """True if numba can be imported (the ``hfvctl[fast]`` extra)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _compiled():
    """numba versions of the fused functions (compiled once, cached on disk)."""
    if not _COMPILED:
        import numba

        from hfvctl import model

        jit = numba.njit(cache=True, fastmath=False)
        # scalar exp from libm, as numba's own: keeps the two backends bit-identical
        cache: dict = {model._exp: jit(_scalar_exp)}
        rhs_c = _jit_tree(_fused_rhs, jit, cache)
        jac_c = _jit_tree(_fd_jacobian, jit, cache)
        _COMPILED.update(rhs=rhs_c, jac=jac_c, margin=_jit_tree(smallest_margin, jit, cache))
    return _COMPILED["rhs"], _COMPILED["jac"]


def _scalar_exp(x):
    return math.exp(x)


def _jit_tree(func, jit, cache: dict):
    """``func`` compiled, with every hfvctl function it calls compiled first and bound in.

    The pure functions of :mod:`hfvctl.model`, :mod:`hfvctl.controllers` and
    :mod:`hfvctl.actuators` stay plain Python (the numpy engine and the
    python-control blocks call them); only this path binds compiled copies.
    """
    import types

    if func not in cache:
        g = dict(func.__globals__)
        for name in func.__code__.co_names:
            obj = g.get(name)
            if isinstance(obj, types.FunctionType) and obj.__module__.startswith("hfvctl"):
                g[name] = _jit_tree(obj, jit, cache)
        cache[func] = jit(_rebind(func, g))
    return cache[func]


def _entry_point(dispatcher, *args):
    """Compiled entry point of ``dispatcher`` for the types of ``args``.

    Calling a numba dispatcher types every argument on every call (≈ 10 µs
    for the nested constant tuples here); the entry point of the matching
    overload skips that. Types are fixed per loop, so look them up once.
    """
    import numba

    dispatcher(*args)  # compiles or loads this signature
    return dispatcher.overloads[tuple(numba.typeof(a) for a in args)].entry_point


def _entry_points(args, n: int):
    """Compiled entry points of the fused rhs and Jacobian for these argument types."""
    rhs_c, jac_c = _compiled()
    x, dx = np.zeros(n), np.zeros(n)
    return (_entry_point(rhs_c, 0.0, x, dx, *args),
            _entry_point(jac_c, 0.0, x, np.zeros((n, n)), dx, np.zeros(n), np.zeros(n), args))


def _rebind(func, globals_):
    """Copy of ``func`` whose global names resolve in ``globals_``."""
    import types

    new = types.FunctionType(func.__code__, globals_, func.__name__, func.__defaults__,
                             func.__closure__)
    new.__module__ = func.__module__
    new.__qualname__ = func.__qualname__
    return new


@dataclass(frozen=True)
class FusedLoop:
    """A fused closed loop for fixed external inputs."""

    rhs: Callable[[float, np.ndarray], np.ndarray]
    """``rhs(t, x)``: state derivative; ``x`` of shape ``(n,)`` or, on the
    numpy engine, ``(n, k)``."""
    rhs_into: Callable[[float, np.ndarray, np.ndarray], None]
    """``rhs_into(t, x, out)``: the derivative written into ``out`` (no allocation)."""
    jac: Callable[[float, np.ndarray], np.ndarray]
    """``jac(t, x)``: forward-difference Jacobian (n + 1 evaluations)."""
    outputs: Callable[[np.ndarray, np.ndarray], np.ndarray]
    """``outputs(t, x)``: closed-loop outputs on a time grid (``x`` of shape ``(n, k)``)."""
    nstates: int
    output_labels: tuple[str, ...]
    engine: str
    vectorized: bool
    margin: Callable[[float, np.ndarray], float] | None = None
    """``margin(t, x)``: smallest envelope margin (:mod:`hfvctl.envelope`), if an
    envelope was given."""


def fuse(spec: ClosedLoopSpec, inputs, engine: str = "auto", t_final: float = 1.0,
         envelope: Envelope | None = None) -> FusedLoop:
    """Fuse the closed loop of ``spec``.

    Parameters
    ----------
    spec : ClosedLoopSpec
    inputs : tuple or (T, U)
        Constant ``(V_c, h_c, d_V, d_gamma, d_Q)``, or a time grid ``T``
        (shape ``(N,)``) with values ``U`` (shape ``(5, N)``), interpolated
        linearly as :func:`control.input_output_response` does.
    engine : str
        ``numpy``, ``numba`` or ``auto`` (numba if installed, unless the
        environment variable ``HFVCTL_ENGINE`` says otherwise).
    t_final : float
        End of the grid used for constant inputs [s] (only matters for the
        last bit of the interpolated constant).
    envelope : Envelope, optional
        Compile its margin function for the solver's root finding.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {ENGINES}")
    if engine == "auto":
        engine = os.environ.get("HFVCTL_ENGINE", "numba" if numba_available() else "numpy")
        if engine not in ENGINES[1:]:
            raise ValueError(f"HFVCTL_ENGINE must be 'numpy' or 'numba', got {engine!r}")
    if len(inputs) == 2:
        T = np.ascontiguousarray(inputs[0], dtype=float)
        U = np.ascontiguousarray(inputs[1], dtype=float)
    else:
        T = np.array([0.0, float(t_final)])
        U = np.tile(np.asarray(inputs, dtype=float)[:, None], (1, 2))
    if U.shape != (5, T.size) or T.size < 2 or np.any(np.diff(T) <= 0):
        raise ValueError(f"inputs must be 5 values or a grid T (N >= 2, increasing) with U "
                         f"of shape (5, N); got T {T.shape}, U {U.shape}")
    A, B, _, _ = spec.filters.matrices()
    A, B = np.ascontiguousarray(A), np.ascontiguousarray(B[:, 0])
    C = spec.constants
    p = plant_constants(spec.params)
    acts = spec.actuator_specs
    A1, A2 = actuator_constants(acts["Phi"]), actuator_constants(acts["delta_e"])
    n1 = 2 if acts["Phi"].kind == "hysteresis" else int(acts["Phi"].has_servo)
    n2 = 2 if acts["delta_e"].kind == "hysteresis" else int(acts["delta_e"].has_servo)
    off1, off2, ip = 14, 14 + n1, 14 + n1 + n2
    n = ip + 9
    args = (T, U, A, B, C, p, A1, A2, off1, off2, ip)

    if envelope is not None:  # the closed loop's state layout, as ClosedLoopSpec.build names it
        idx = (ip, ip + 1, ip + 2, ip + 3)
        bounds = envelope.bounds()
    if engine == "numba":
        rhs_ep, jac_ep = _entry_points(args, n)

        def rhs(t, x):
            dx = np.empty(n)
            rhs_ep(float(t), np.ascontiguousarray(x, dtype=float), dx, *args)
            return dx

        def rhs_into(t, x, out):  # CVODE's arrays are float64 and contiguous already
            rhs_ep(t, x, out, *args)

        margin = None
        if envelope is not None:
            margin_ep = _entry_point(_COMPILED["margin"], np.zeros(n), *idx, bounds)

            def margin(t, x):
                return margin_ep(x, *idx, bounds)

        def jac(t, x):
            J = np.empty((n, n))
            jac_ep(float(t), np.ascontiguousarray(x, dtype=float), J, np.empty(n), np.empty(n),
                   np.empty(n), args)
            return J
    else:
        def rhs(t, x):
            dx = np.empty_like(x, dtype=float)
            _fused_rhs(t, x, dx, *args)
            return dx

        def rhs_into(t, x, out):
            _fused_rhs(t, x, out, *args)

        def jac(t, x):
            h = _SQRT_EPS * np.maximum(np.abs(x), 1.0)
            return (rhs(t, x[:, None] + np.diag(h)) - rhs(t, x)[:, None]) / h

        margin = None
        if envelope is not None:
            def margin(t, x):
                return smallest_margin(x, *idx, bounds)

    def outputs(t, x):
        c_out, _ = controller_law(t, x[ip], x[ip + 1], x[ip + 2], x[ip + 3], x[ip + 4],
                                  x[0], x[2], x[3], x[4:14], C)
        Phi = _actuator_output(x, off1, c_out[0], A1)
        de = _actuator_output(x, off2, c_out[1], A2)
        xp = x[ip:]
        alpha = xp[3] - xp[2]
        f = forces(xp[0], xp[1], alpha, Phi, de, p)
        shape = np.shape(x[0])
        rows = [*xp, alpha, *f, x[0], x[1], x[2], x[3], *c_out, Phi, de]
        return np.stack([np.broadcast_to(r, shape) for r in rows])

    return FusedLoop(rhs, rhs_into, jac, outputs, n, CLOSED_LOOP_OUTPUTS, engine,
                     engine == "numpy", margin)
