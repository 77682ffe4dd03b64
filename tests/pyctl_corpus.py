"""A corpus of python-control's own nonlinear examples, for the tracing engine.

Every system here is written after an example shipped with python-control
(repository python-control/python-control): same equations, same parameter
values, same Python constructs (including the ones that do not trace: ``math.*``
on signals, a Python ``if`` on a signal, ``int(gear)`` list look-ups, scipy
interpolators), and the same time grid, inputs, initial state and call-time
params the example simulates with. The examples it follows:

* ``doc/iosys.rst`` (the predator-prey illustrative example with a feedback
  law; there is no ``examples/predprey.py`` in the repository),
* ``examples/cruise-control.py`` (vehicle with gear look-up, PI controller with
  anti-windup, the runs with ``params={'kaw': ...}`` and ``{'m': ...}``),
* ``examples/steering-gainsched.py`` (vehicle steering, hand-written gain
  schedule and the ``create_statefbk_iosystem`` gain schedule),
* ``examples/mrac_siso_mit.py`` and ``examples/mrac_siso_lyapunov.py``,
* ``examples/pvtol.py`` (the plant) with ``examples/cds112-L4b_pvtol-lqr.ipynb``
  (the LQR loop built by ``ct.create_statefbk_iosystem``).

No code was copied: each system was re-written here from the example's
equations and structure. Plotting is left out.

Each ``NAME_case()`` returns a :class:`Case`. ``expected`` says what the
tracing engine should do with the plain system ("compiled", or "fallback" to
python-control's own ``dynamics``, with ``construct`` a lowercase substring the
refusal names). For every "fallback" example ``NAME_contract_case()`` is the
same system rewritten to the tracing contract (numpy functions,
``hfvctl.sim.tracing.select``, ``hfvctl.sim.tracing.lookup_table``); it must compile and
give the same response. This module is not collected by pytest (no ``test_``
prefix); test files import it.
"""

from __future__ import annotations

import itertools
import math
import warnings
from cmath import sqrt as csqrt
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np


@dataclass(frozen=True)
class Case:
    """One simulation of one example: what to run and what the engine should make of it."""

    name: str
    source: str                 # file in python-control's repository
    sys: Any                    # the closed loop, as the example builds it
    timepts: np.ndarray
    inputs: Any                 # array, or a scalar, as the example passes it
    initial_state: Any
    params: dict | None         # call-time params of input_output_response
    expected: str               # "compiled" or "fallback"
    construct: str | None       # for "fallback": substring the refusal names
    note: str


# ============================================================================ predator-prey

_PREDPREY_SRC = "doc/iosys.rst"


def _predprey_closed(contract: bool):
    if contract:
        from hfvctl.sim.tracing import select

    def rhs(t, x, u, params):
        a = params.get('a', 3.2)
        b = params.get('b', 0.6)
        c = params.get('c', 50.)
        d = params.get('d', 0.56)
        k = params.get('k', 125)
        r = params.get('r', 1.6)
        hares, lynxes = x[0], x[1]
        # food may only be added, never taken away
        if contract:
            food = select(u[0] > 0, u[0], 0)
        else:
            food = u[0] if u[0] > 0 else 0
        eaten = (a * hares * lynxes) / (c + hares)
        return np.array([(r + food) * hares * (1 - hares / k) - eaten,
                         b * eaten - d * lynxes])

    plant = ct.nlsys(rhs, None, inputs=['u'], outputs=['Hares', 'Lynxes'],
                     states=['H', 'L'], name='predprey')

    # eigenvalue placement about the (unstable) equilibrium, lynxes as regulated output
    xeq, ueq = ct.find_operating_point(plant, [25, 20], 0)
    lin = ct.linearize(plant, xeq, ueq)
    K = ct.place(lin.A, lin.B, [-0.1, -0.2])
    Cl = np.array([[0, 1]])
    kf = -1 / (Cl @ np.linalg.inv(lin.A - lin.B @ K) @ lin.B)

    def law(t, x, u, params):
        Ld, pops = u[0], u[1:]
        return ueq - K @ (pops - xeq) + kf * (Ld - xeq[1])

    control = ct.nlsys(None, law, inputs=['Ld', 'H', 'L'], outputs=1, name='control')
    return ct.interconnect(
        [plant, control],
        connections=[['predprey.u', 'control.y[0]'],
                     ['control.H', 'predprey.Hares'],
                     ['control.L', 'predprey.Lynxes']],
        inplist=['control.Ld'], inputs='Ld',
        outlist=['predprey.Hares', 'predprey.Lynxes', 'control.y[0]'],
        outputs=['Hares', 'Lynxes', 'u0'], name='closed loop')


def predprey_case() -> Case:
    return Case(
        name="predprey", source=_PREDPREY_SRC, sys=_predprey_closed(False),
        timepts=np.linspace(0, 70, 500), inputs=30, initial_state=[15, 20], params=None,
        expected="fallback", construct="if",
        note="the plant's `u[0] if u[0] > 0 else 0` is a Python if on a signal")


def predprey_contract_case() -> Case:
    return Case(
        name="predprey_contract", source=_PREDPREY_SRC, sys=_predprey_closed(True),
        timepts=np.linspace(0, 70, 500), inputs=30, initial_state=[15, 20], params=None,
        expected="compiled", construct=None,
        note="the food clamp written as select(u[0] > 0, u[0], 0)")


# ============================================================================ cruise control

_CRUISE_SRC = "examples/cruise-control.py"
_ALPHA = [40, 25, 16, 12, 10]       # gear ratio / wheel radius, gears 1..5


def _cruise_vehicle(contract: str | None):
    """contract None: as the example; "select": select chain on gear; "table": lookup_table."""
    if contract:
        from hfvctl.sim.tracing import select
    if contract == "table":
        from hfvctl.sim.tracing import lookup_table
        ratio_of = lookup_table(np.arange(1.0, 6.0), np.array(_ALPHA, dtype=float),
                                method="linear")

    def torque(omega, params={}):  # noqa: B006 (the example's own default)
        Tm = params.get('Tm', 190.)
        omega_m = params.get('omega_m', 420.)
        beta = params.get('beta', 0.4)
        T = Tm * (1 - beta * (omega / omega_m - 1)**2)
        return np.maximum(T, 0.0) if contract else np.clip(T, 0, None)

    def update(t, x, u, params={}):  # noqa: B006 (the example's own default)
        m = params.get('m', 1600.)
        g = params.get('g', 9.8)
        Cr = params.get('Cr', 0.01)
        Cd = params.get('Cd', 0.32)
        rho = params.get('rho', 1.3)
        A = params.get('A', 2.4)
        alpha = params.get('alpha', _ALPHA)
        v, gear, theta = x[0], u[1], u[2]
        throttle = np.clip(u[0], 0, 1)
        if contract is None:
            ratio = alpha[int(gear) - 1]
            sgn = math.copysign(1, v)
            slope = math.sin(theta)
            drag_v = abs(v)
        else:
            if contract == "select":      # int() truncation: gear in [n, n+1) -> alpha[n-1]
                ratio = alpha[4]
                for n in (4, 3, 2, 1):
                    ratio = select(gear < n + 1, alpha[n - 1], ratio)
            else:                         # exact at the integer gears
                ratio = ratio_of(gear)
            sgn = select(v < 0, -1.0, 1.0)
            slope = np.sin(theta)
            drag_v = np.abs(v)
        F = ratio * torque(ratio * v, params) * throttle
        Fd = m * g * slope + m * g * Cr * sgn + 0.5 * rho * Cd * A * drag_v * v
        return (F - Fd) / m

    return ct.nlsys(update, None, name='vehicle', inputs=('u', 'gear', 'theta'),
                    outputs=('v'), states=('v'))


def _pi_controller():
    def pi_out(t, x, u, params={}):  # noqa: B006 (the example's own default)
        kp = params.get('kp', 0.5)
        ki = params.get('ki', 0.1)
        return kp * (u[1] - u[0]) + ki * x[0]

    def pi_upd(t, x, u, params={}):  # noqa: B006 (the example's own default)
        ki = params.get('ki', 0.1)
        kaw = params.get('kaw', 2)
        ua = pi_out(t, x, u, params)
        # anti-windup: bleed the integrator while the throttle saturates
        aw = kaw / ki * (np.clip(ua, 0, 1) - ua) if ki != 0 else 0
        return (u[1] - u[0]) + aw

    return ct.nlsys(pi_upd, pi_out, name='control', inputs=['v', 'vref'], outputs=['u'],
                    states=['z'], params={'kp': 0.5, 'ki': 0.1})


def _cruise_pi(contract):
    return ct.interconnect(
        (_cruise_vehicle(contract), _pi_controller()), name='cruise',
        connections=[['vehicle.u', 'control.u'], ['control.v', 'vehicle.v']],
        inplist=['control.vref', 'vehicle.gear', 'vehicle.theta'],
        outlist=['control.u', 'vehicle.v'], outputs=['u', 'v'])


def _cruise_tf(contract):
    Kp, Ki = 0.5, 0.1
    pi_tf = ct.tf([Kp, Ki], [1, 0.01 * Ki / Kp], name='control', inputs='u', outputs='y')
    return ct.interconnect(
        (pi_tf, _cruise_vehicle(contract)), name='cruise',
        connections=[['control.u', '-vehicle.v'], ['vehicle.u', 'control.y']],
        inplist=['control.u', 'vehicle.gear', 'vehicle.theta'], inputs=['vref', 'gear', 'theta'],
        outlist=['vehicle.v', 'vehicle.u'], outputs=['v', 'u'])


def _hill(T, t0, deg):
    """Road slope: flat, then a one-second ramp to `deg` degrees at t0."""
    top = deg / 180. * math.pi
    return np.array([0 if t <= t0 else top * (t - t0) if t <= t0 + 1 else top for t in T])


def _cruise_pi_x0(sys):
    # equilibrium on the T = [0, 30] grid of the example: v = 20 in gear 4 on flat road
    return ct.find_operating_point(sys, [20, 0], [20, 4, 0], y0=[0, 20], iu=[1, 2], iy=[1])[0]


def _cruise_pi_run(name, contract, Tf, deg, params, note, construct="int()"):
    sys = _cruise_pi(contract)
    T = np.linspace(0, Tf, 101)
    inputs = np.vstack([20 * np.ones(T.shape), 4 * np.ones(T.shape), _hill(T, 5, deg)])
    return Case(name=name, source=_CRUISE_SRC, sys=sys, timepts=T, inputs=inputs,
                initial_state=_cruise_pi_x0(sys), params=params,
                expected="compiled" if contract else "fallback",
                construct=None if contract else construct, note=note)


_GEAR_NOTE = "`alpha[int(gear)-1]` (int() of a signal) fails first; math.sin/copysign follow"


def cruise_case() -> Case:
    """Figure 4.3: PI cruise control on a 4 degree hill."""
    return _cruise_pi_run("cruise", None, 30, 4., None, _GEAR_NOTE)


def cruise_windup_case() -> Case:
    """Example 11.5: 6 degree hill, anti-windup off (call-time kaw = 0, an int)."""
    return _cruise_pi_run("cruise_windup", None, 70, 6., {'kaw': 0}, _GEAR_NOTE)


def cruise_antiwindup_case() -> Case:
    """Example 11.6: 6 degree hill, anti-windup on (call-time kaw = 2.)."""
    return _cruise_pi_run("cruise_antiwindup", None, 70, 6., {'kaw': 2.}, _GEAR_NOTE)


def _cruise_mass_run(name, contract, m=1200):
    sys = _cruise_tf(contract)
    T = np.linspace(0, 25, 101)
    x0, _ = ct.find_operating_point(sys, [0, 20], [20, 4, 0], iu=[1, 2], y0=[20, 0], iy=[0],
                                    params={'m': m})
    inputs = np.vstack([20 * np.ones(T.shape), 4 * np.ones(T.shape), _hill(T, 5, 4.)])
    return Case(name=name, source=_CRUISE_SRC, sys=sys, timepts=T, inputs=inputs,
                initial_state=x0, params={'m': m},
                expected="compiled" if contract else "fallback",
                construct=None if contract else "int()",
                note=("PI as a transfer function, mass set at call time; " +
                      ("gear by select chain" if contract else _GEAR_NOTE)))


def cruise_mass_case() -> Case:
    """Section 4.1: the transfer-function PI loop, first mass of the loop (m = 1200)."""
    return _cruise_mass_run("cruise_mass", None)


_SEL = "gear by a select chain (int() truncation), np.sin, select for the sign"


def cruise_contract_case() -> Case:
    return _cruise_pi_run("cruise_contract", "select", 30, 4., None, _SEL)


def cruise_windup_contract_case() -> Case:
    return _cruise_pi_run("cruise_windup_contract", "select", 70, 6., {'kaw': 0}, _SEL)


def cruise_antiwindup_contract_case() -> Case:
    return _cruise_pi_run("cruise_antiwindup_contract", "select", 70, 6., {'kaw': 2.}, _SEL)


def cruise_mass_contract_case() -> Case:
    return _cruise_mass_run("cruise_mass_contract", "select")


def cruise_table_contract_case() -> Case:
    """As cruise_contract_case, the gear ratio from lookup_table on the integer gears."""
    return _cruise_pi_run("cruise_table_contract", "table", 30, 4., None,
                          "gear ratio by lookup_table(1..5, alpha), exact at integer gears")


# ============================================================================ vehicle steering

_STEER_SRC = "examples/steering-gainsched.py"
_STEER_T = np.linspace(0, 5, 100)


def _steer_vehicle():
    def upd(t, x, u, params):
        l = params.get('wheelbase', 3.)
        phimax = params.get('maxsteer', 0.5)
        phi = np.clip(u[1], -phimax, phimax)
        return np.array([np.cos(x[2]) * u[0], np.sin(x[2]) * u[0], (u[0] / l) * np.tan(phi)])

    return ct.nlsys(upd, lambda t, x, u, params: x, states=3, name='vehicle',
                    inputs=('v', 'phi'), outputs=('x', 'y', 'theta'),
                    params={'wheelbase': 3, 'maxsteer': 0.5})


def _steer_trajgen():
    def out(t, x, u, params):
        vref, yref = u
        return np.array([vref * t, yref, 0, vref, 0])     # straight line at yref

    return ct.nlsys(None, out, name='trajgen', inputs=('vref', 'yref'),
                    outputs=('xd', 'yd', 'thetad', 'vd', 'phid'))


# the lateral poles as the example gives them: a complex pair (cmath.sqrt(-7))
_STEER_CTRL_PARAMS = {'longpole': -2, 'latpole1': -1 / 2 + csqrt(-7) / 2,
                      'latpole2': -1 / 2 - csqrt(-7) / 2, 'wheelbase': 3}


def _steer_controller(contract: bool):
    if contract:
        from hfvctl.sim.tracing import select

    def out(t, x, u, params):
        longpole = params.get('longpole', -2.)
        p1 = params.get('latpole1', -1 / 2 + csqrt(-7) / 2)
        p2 = params.get('latpole2', -1 / 2 - csqrt(-7) / 2)
        l = params.get('wheelbase', 3)
        ex, ey, etheta, vd, phid = u
        a1 = -np.real(p1 + p2)
        a2 = np.real(p1 * p2)
        v = -longpole * ex                  # no feedforward, as in the example
        if contract:
            moving = vd != 0
            vd_ = select(moving, vd, 1.0)   # both branches are evaluated: keep 1/vd finite
            phi = select(moving, phid + (a1 * l) / vd_ * ey + (a2 * l) / vd_ * etheta, phid)
        elif vd != 0:
            phi = phid + (a1 * l) / vd * ey + (a2 * l) / vd * etheta
        else:
            phi = phid                      # standing still: wheel straight
        return np.array([v, phi])

    return ct.nlsys(None, out, name='controller',
                    inputs=('ex', 'ey', 'etheta', 'vd', 'phid'), outputs=('v', 'phi'),
                    params=dict(_STEER_CTRL_PARAMS))


def _steering(contract: bool):
    trajgen, vehicle, ctrl = _steer_trajgen(), _steer_vehicle(), _steer_controller(contract)
    return ct.interconnect(
        (trajgen, ctrl, vehicle), name='steering',
        connections=(['controller.ex', 'trajgen.xd', '-vehicle.x'],
                     ['controller.ey', 'trajgen.yd', '-vehicle.y'],
                     ['controller.etheta', 'trajgen.thetad', '-vehicle.theta'],
                     ['controller.vd', 'trajgen.vd'],
                     ['controller.phid', 'trajgen.phid'],
                     ['vehicle.v', 'controller.v'],
                     ['vehicle.phi', 'controller.phi']),
        inplist=['trajgen.vref', 'trajgen.yref'], inputs=['yref', 'vref'],
        outlist=['vehicle.x', 'vehicle.y', 'vehicle.theta', 'controller.v', 'controller.phi'],
        outputs=['x', 'y', 'theta', 'v', 'phi'],
        params=trajgen.params | vehicle.params | ctrl.params)


def _steer_inputs(vref, yref=1):
    # the first input (labelled 'yref' by the example) feeds trajgen.vref
    return np.vstack([vref * np.ones(len(_STEER_T)), yref * np.ones(len(_STEER_T))])


def steering_case(vref=8) -> Case:
    """First run of the example's loop over vref in (8, 10, 12)."""
    return Case(
        name="steering", source=_STEER_SRC, sys=_steering(False), timepts=_STEER_T,
        inputs=_steer_inputs(vref), initial_state=0, params=None,
        expected="fallback", construct="if",
        note="`if vd != 0:` on the controller's vd input; latpole1/2 are complex params")


def steering_contract_case(vref=8) -> Case:
    return Case(
        name="steering_contract", source=_STEER_SRC, sys=_steering(True), timepts=_STEER_T,
        inputs=_steer_inputs(vref), initial_state=0, params=None,
        expected="compiled", construct=None,
        note="the vd != 0 branch as select(); complex pole params kept as the example has them")


def _steer_schedule():
    """The example's design points (speed, angle) and LQR gains at each."""
    vehicle = _steer_vehicle()
    points = list(itertools.product([1, 10, 20], np.linspace(-math.pi, math.pi, 4)))
    Q, R = np.diag([1, 1, 1]), np.diag([0.1, 0.1])
    gains = [np.array(ct.lqr(vehicle.linearize([0, 0, ang], [spd, 0]), Q, R)[0])
             for spd, ang in points]
    return vehicle, gains, points


def _piecewise_linear_feedback(points, gains):
    """u = ud - K(mu) (x - xd), K(mu) as scipy's LinearNDInterpolator (Delaunay, linear on
    each triangle) with NearestNDInterpolator outside the hull, in select() chains."""
    from scipy.spatial import Delaunay

    from hfvctl.sim.tracing import select

    P, G = np.asarray(points, float), np.stack(gains)
    tri = Delaunay(P)                       # the triangulation LinearNDInterpolator uses
    eps = 100 * np.finfo(float).eps

    def law(mu, dx, ud):
        # nearest design point (what the example falls back to outside the hull)
        best_d, best_u = None, None
        for p, K in zip(P, G):
            d = (mu[0] - p[0])**2 + (mu[1] - p[1])**2
            u_p = [ud[k] - Kdx for k, Kdx in enumerate(K @ dx)]
            if best_d is None:
                best_d, best_u = d, u_p
            else:
                closer = d < best_d
                best_u = [select(closer, a, b) for a, b in zip(u_p, best_u)]
                best_d = select(closer, d, best_d)
        out = best_u
        for s in reversed(range(len(tri.simplices))):
            Tm = tri.transform[s]
            b01 = Tm[:2] @ (mu - Tm[2])
            bary = [b01[0], b01[1], 1 - b01[0] - b01[1]]
            Kdx = [G[v] @ dx for v in tri.simplices[s]]     # K at each vertex, times dx
            u_s = [ud[k] - sum(w * kd[k] for w, kd in zip(bary, Kdx)) for k in range(len(ud))]
            inside = np.minimum(np.minimum(bary[0], bary[1]), bary[2]) >= -eps
            out = [select(inside, a, b) for a, b in zip(u_s, out)]
        return np.array(out)

    return law


def _steering_gainsched(contract: bool):
    vehicle, gains, points = _steer_schedule()
    trajgen = _steer_trajgen()
    params = vehicle.params | _STEER_CTRL_PARAMS
    if not contract:
        ctrl, _ = ct.create_statefbk_iosystem(
            vehicle, (gains, points), name='controller', ud_labels=['vd', 'phid'],
            gainsched_indices=['vd', 'theta'], gainsched_method='linear', params=params)
    else:
        law = _piecewise_linear_feedback(points, gains)

        def out(t, x, u, params):
            xd, ud, xv = u[0:3], u[3:5], u[5:8]
            mu = np.array([u[3], u[7]])      # scheduled on (vd, theta)
            return law(mu, xv - xd, ud)

        ctrl = ct.nlsys(None, out, name='controller',
                        inputs=['xd[0]', 'xd[1]', 'xd[2]', 'vd', 'phid', 'x', 'y', 'theta'],
                        outputs=['v', 'phi'])
    return ct.interconnect(
        (trajgen, ctrl, vehicle), name='steering',
        connections=(['controller.xd[0]', 'trajgen.xd'],
                     ['controller.xd[1]', 'trajgen.yd'],
                     ['controller.xd[2]', 'trajgen.thetad'],
                     ['controller.x', 'vehicle.x'],
                     ['controller.y', 'vehicle.y'],
                     ['controller.theta', 'vehicle.theta'],
                     ['controller.vd', ('trajgen', 'vd', 0.2)],     # deliberate error
                     ['controller.phid', 'trajgen.phid'],
                     ['vehicle.v', 'controller.v'],
                     ['vehicle.phi', 'controller.phi']),
        inplist=['trajgen.vref', 'trajgen.yref'], inputs=['yref', 'vref'],
        outlist=['vehicle.x', 'vehicle.y', 'vehicle.theta', 'controller.v', 'controller.phi'],
        outputs=['x', 'y', 'theta', 'v', 'phi'],
        params=trajgen.params | vehicle.params | _STEER_CTRL_PARAMS)


def steering_gainsched_case(vref=8) -> Case:
    """The example's second formulation: create_statefbk_iosystem with a gain table."""
    return Case(
        name="steering_gainsched", source=_STEER_SRC, sys=_steering_gainsched(False),
        timepts=_STEER_T, inputs=_steer_inputs(vref), initial_state=0, params=None,
        expected="fallback", construct="scipy",
        note="gains from scipy.interpolate.LinearNDInterpolator (then np.isnan / Nearest)")


def steering_gainsched_contract_case(vref=8) -> Case:
    return Case(
        name="steering_gainsched_contract", source=_STEER_SRC, sys=_steering_gainsched(True),
        timepts=_STEER_T, inputs=_steer_inputs(vref), initial_state=0, params=None,
        expected="compiled", construct=None,
        note="the 2-D schedule as select() over the Delaunay triangles, nearest point outside")


# ============================================================================ MRAC

_MRAC_T = np.arange(0, 100, 0.1)


def _mrac_reference():
    from scipy import signal
    r = np.zeros((2, len(_MRAC_T)))
    r[0, :] = signal.square(2 * np.pi * 0.05 * _MRAC_T)
    r[1, :] = r[0, :]
    return r


def _mrac_closed(ctrl):
    plant = ct.ss(-1., 0.5, 1, 0, inputs=('u'), outputs=('x'), states=('x'), name='plant')
    ref = ct.ss(-2, 2, 1, 0, inputs=('r'), outputs=('xm'), states=('xm'), name='ref_model')
    return ct.interconnect(
        [plant, ref, ctrl],
        connections=[['plant.u', 'control.u'], ['control.xm', 'ref_model.xm'],
                     ['control.x', 'plant.x']],
        inplist=['control.r', 'ref_model.r'], outlist=['plant.x', 'control.u'], dt=0)


_MRAC_PARAMS = {"gam": 1, "Am": -2, "Bm": 2, "signB": np.sign(0.5)}


def _gains_output(kr_index, kx_index):
    def out(t, xc, uc, params):
        r, x = uc[0], uc[2]
        return [xc[kx_index] * x + xc[kr_index] * r]
    return out


def mrac_mit_case(gam=0.2) -> Case:
    """MIT rule; the first of the example's runs (gam = 0.2, 1.0, 5.0)."""
    def upd(t, xc, uc, params):
        gam, Am, signB = params["gam"], params["Am"], params["signB"]
        r, xm, x = uc[0], uc[1], uc[2]
        e = xm - x
        # sensitivity filters (states 0, 2) and the MIT-rule gains kr, kx (states 1, 3)
        return [Am * xc[0] + Am * r, -gam * xc[0] * e * signB,
                Am * xc[2] + Am * x, -gam * xc[2] * e * signB]

    ctrl = ct.nlsys(upd, _gains_output(1, 3), inputs=('r', 'xm', 'x'), outputs=('u'),
                    states=4, params=dict(_MRAC_PARAMS), name='control', dt=0)
    return Case(
        name="mrac_mit", source="examples/mrac_siso_mit.py", sys=_mrac_closed(ctrl),
        timepts=_MRAC_T, inputs=_mrac_reference(), initial_state=np.zeros((6, 1)),
        params={"gam": gam}, expected="compiled", construct=None,
        note="plain numpy arithmetic returning lists; gam is an int in the block, a float at call")


def mrac_lyapunov_case(gam=0.2) -> Case:
    """Lyapunov rule; the first of the example's runs (gam = 0.2, 1.0, 5.0)."""
    def upd(_t, xc, uc, params):
        gam, signB = params["gam"], params["signB"]
        r, xm, x = uc[0], uc[1], uc[2]
        e = xm - x
        return [gam * r * e * signB, gam * x * e * signB]

    ctrl = ct.nlsys(upd, _gains_output(0, 1), inputs=('r', 'xm', 'x'), outputs=('u'),
                    states=2, params=dict(_MRAC_PARAMS), name='control', dt=0)
    return Case(
        name="mrac_lyapunov", source="examples/mrac_siso_lyapunov.py", sys=_mrac_closed(ctrl),
        timepts=_MRAC_T, inputs=_mrac_reference(), initial_state=np.zeros((4, 1)),
        params={"gam": gam}, expected="compiled", construct=None,
        note="plain numpy arithmetic returning lists; gam is an int in the block, a float at call")


# ============================================================================ PVTOL with LQR

_PVTOL_SRC = "examples/cds112-L4b_pvtol-lqr.ipynb"
_PVTOL_PARAMS = {'m': 4., 'J': 0.0475, 'r': 0.25, 'g': 9.8, 'c': 0.05}


def _pvtol_plant(contract: bool):
    sin, cos = (np.sin, np.cos) if contract else (math.sin, math.cos)

    def upd(t, x, u, params):
        m = params.get('m', 4.)
        J = params.get('J', 0.0475)
        r = params.get('r', 0.25)
        g = params.get('g', 9.8)
        c = params.get('c', 0.05)
        x, y, theta, xdot, ydot, thetadot = x
        F1, F2 = u
        F2 = np.clip(F2, 0, 1.5 * m * g)            # thrust limits
        F1 = np.clip(F1, -0.1 * F2, 0.1 * F2)
        return np.array([xdot, ydot, thetadot,
                         (F1 * cos(theta) - F2 * sin(theta) - c * xdot) / m,
                         (F1 * sin(theta) + F2 * cos(theta) - m * g - c * ydot) / m,
                         (r * F1) / J])

    # examples/pvtol.py makes this a flatsys.FlatSystem; the flat maps play no part here
    return ct.nlsys(upd, lambda t, x, u, params: x, name='pvtol',
                    states=[f'x{i}' for i in range(6)], inputs=['F1', 'F2'],
                    outputs=[f'x{i}' for i in range(6)], params=dict(_PVTOL_PARAMS))


def _pvtol_run(name, contract):
    plant = _pvtol_plant(contract)
    xeq, ueq = ct.find_operating_point(plant, np.zeros(6), np.zeros(2), y0=np.zeros(6),
                                       iy=[0, 1])
    K, _, _ = ct.lqr(plant.linearize(xeq, ueq), np.diag([1, 1, 1, 1, 1, 1]), np.diag([1, 1]))
    with warnings.catch_warnings():     # "cannot verify system output is system state"
        warnings.simplefilter("ignore", UserWarning)
        _, closed = ct.create_statefbk_iosystem(plant, K)
    T = np.linspace(0, 15, 100)
    ref = np.vstack([np.outer([1, 0, 0, 0, 0, 0], np.ones_like(T)),
                     np.outer(ueq, np.ones_like(T))])      # unit step in x
    return Case(
        name=name, source=_PVTOL_SRC, sys=closed, timepts=T, inputs=ref, initial_state=xeq,
        params=None, expected="compiled" if contract else "fallback",
        construct=None if contract else "math.",
        note=("plant of examples/pvtol.py with np.sin/np.cos" if contract else
              "plant of examples/pvtol.py uses math.sin/math.cos on theta"))


def pvtol_lqr_case() -> Case:
    return _pvtol_run("pvtol_lqr", False)


def pvtol_lqr_contract_case() -> Case:
    return _pvtol_run("pvtol_lqr_contract", True)


# ============================================================================ the corpus

CASES: list[Callable[[], Case]] = [
    predprey_case, predprey_contract_case,
    cruise_case, cruise_contract_case, cruise_table_contract_case,
    cruise_windup_case, cruise_windup_contract_case,
    cruise_antiwindup_case, cruise_antiwindup_contract_case,
    cruise_mass_case, cruise_mass_contract_case,
    steering_case, steering_contract_case,
    steering_gainsched_case, steering_gainsched_contract_case,
    mrac_mit_case, mrac_lyapunov_case,
    pvtol_lqr_case, pvtol_lqr_contract_case,
]

#: contract case factory -> the plain case factory it must reproduce
CONTRACT_OF: dict[Callable[[], Case], Callable[[], Case]] = {
    predprey_contract_case: predprey_case,
    cruise_contract_case: cruise_case,
    cruise_table_contract_case: cruise_case,
    cruise_windup_contract_case: cruise_windup_case,
    cruise_antiwindup_contract_case: cruise_antiwindup_case,
    cruise_mass_contract_case: cruise_mass_case,
    steering_contract_case: steering_case,
    steering_gainsched_contract_case: steering_gainsched_case,
    pvtol_lqr_contract_case: pvtol_lqr_case,
}

#: contract cases that need hfvctl.sim.tracing.lookup_table
NEEDS_LOOKUP_TABLE = frozenset({"cruise_table_contract"})
