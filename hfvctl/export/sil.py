"""Software in the loop: the exported C step flying the continuous vehicle.

The vehicle and its actuators stay continuous; the flight software is the compiled C
of :mod:`hfvctl.export.ccode`, loaded as a CasADi ``external`` (CasADi's generated
step inside the library, the code ``NAME_step`` calls), so the whole run is one
CasADi call and no sample goes through Python. Each sample k, at t_k = k/rate:

1. the C step reads the commands and the vehicle's measured outputs at t_k and
   writes (Φ_cmd, δe_cmd) and its next state;
2. the commands are held (zero-order hold) over [t_k, t_k+1], or, with ``delay``,
   the previous sample's commands are (one sample of computational latency);
3. the vehicle and actuators are advanced over the sample by RK4 in substeps of at
   most :data:`PLANT_SUBSTEP`.

Metrics are read on the sample instants (what the flight computer sees), so the
hold's staircase does not alias into the burst figures.

Examples
--------
>>> from hfvctl.export.sil import sil_run
>>> from hfvctl.loop.closedloop import ClosedLoopSpec
>>> r = sil_run(ClosedLoopSpec(controller="lqr"), rate=200.0, t_final=2.0)
>>> r["t"].shape, float(r["t"][-1]), float(r["V"][0])
((401,), 2.0, 7700.0)
"""

from __future__ import annotations

import math
import tempfile
import warnings

import control as ct
import numpy as np

__all__ = ["sil_run", "plant_system", "sampled_margins", "PLANT_SUBSTEP"]

#: Longest RK4 substep of the vehicle and actuators [s] (the bending mode at 50 rad/s
#: and the 0.03 s servo: |λ h| ≤ 0.05).
PLANT_SUBSTEP = 1e-3


def plant_system(spec) -> ct.InterconnectedSystem:
    """The actuators and the vehicle of ``spec`` joined by name: inputs ``Phi_cmd``,
    ``delta_e_cmd`` and the disturbances, outputs the vehicle's."""
    blocks, _ = spec.blocks()
    from hfvctl.export.discrete import VEHICLE_BLOCKS

    onboard = [b for b in blocks if b.name in VEHICLE_BLOCKS]
    hfv = onboard[-1]
    inputs = ["Phi_cmd", "delta_e_cmd", "d_V", "d_gamma", "d_Q"]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Unused output", category=UserWarning)
        return ct.interconnect(onboard, inplist=inputs, inputs=inputs,
                               outlist=list(hfv.output_labels),
                               outputs=list(hfv.output_labels), name="vehicle")


def sil_run(spec, rate: float, t_final: float = 200.0, commands=(8000.0, 86000.0),
            delay: bool = False, substeps: int | None = None, law=None,
            library=None, name: str = "hfv_law") -> dict[str, np.ndarray]:
    """Fly ``spec``'s flight software, exported as C at ``rate`` [Hz], on its vehicle for
    ``t_final`` s with the commands ``(V_c, h_c)`` held (the climb of the paper by
    default). Returns the signals at the sample instants: ``t``, the vehicle's outputs,
    ``Phi_cmd``, ``delta_e_cmd``, ``e_V``, ``e_h`` (against the flight software's own
    references) and ``x_controller``.

    ``law`` and ``library``: a discretised law and its compiled library to reuse
    (default: built and compiled here, :func:`hfvctl.export.build_export`'s steps).
    """
    import casadi as ca

    from hfvctl.export.ccode import compile_shared, write_c
    from hfvctl.export.discrete import (
        checked_trace,
        discretise,
        flight_software,
        onboard_initial_state,
    )

    if not (isinstance(t_final, (int, float)) and math.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final must be positive and finite, got {t_final!r}")
    if law is None:
        sw = flight_software(spec)
        law = discretise(sw, rate, substeps, onboard_initial_state(spec, sw))
    with tempfile.TemporaryDirectory() as tmp:
        if library is None:
            write_c(law, tmp, name)
            library = compile_shared(tmp, name)
        step = ca.external(f"{name}_casadi_step", str(library))
        vehicle = plant_system(spec)
        own = spec.block_initial_states()
        xv0 = np.concatenate([own[b.name] for b in vehicle.syslist])
        traced = checked_trace(vehicle, xv0, "software in the loop would fly another vehicle")
        p_v = traced.parameter_values(vehicle)
        n_samples = int(round(t_final * law.rate)) + 1   # the last one at t_final
        sample = _sample_function(ca, law, traced, p_v, step, commands, delay)
        # with a delay, the first sample applies the commands the vehicle is trimmed at
        X0 = np.concatenate([xv0, law.initial_state, spec.initial_commands()])
        Xs, Ys = _accumulate(sample, X0, law.parameters, n_samples)
    return _signals(law, traced, Xs, Ys, X0, n_samples, commands)


#: Samples per CasADi call: mapaccum's cost per sample grows with its length (measured
#: 9 µs at 5 000, 100 µs at 200 000), so a run is a few hundred calls of this many.
SAMPLES_PER_CALL = 2000


def _accumulate(sample, X0, P, n: int) -> tuple[np.ndarray, np.ndarray]:
    full = sample.mapaccum("sil", min(n, SAMPLES_PER_CALL))
    xs, ys, x, done = [], [], X0, 0
    while done < n:
        k = min(SAMPLES_PER_CALL, n - done)
        run = full if k == full.size2_out(0) else sample.mapaccum("sil_last", k)
        X, Y = run(x, P)
        X, Y = np.asarray(X), np.asarray(Y)
        xs.append(X)
        ys.append(Y)
        x, done = X[:, -1], done + k
    return np.hstack(xs), np.hstack(ys)


def _vehicle_functions(ca, law, traced, p_v):
    """The vehicle's measured outputs and its RK4 advance over one sample, as SX
    functions (their operations inlined: the per-sample cost of a CasADi call)."""
    nv, nu = traced.nstates, len(traced.input_labels)
    x = ca.SX.sym("x", nv)
    cmd = ca.SX.sym("cmd", 2)
    t = ca.SX.sym("t")
    f = traced.function
    u = ca.vertcat(cmd, ca.SX.zeros(nu - 2))
    measure = ca.Function("measure", [t, x], [f(t, x, ca.SX.zeros(nu), p_v)[1]])
    from hfvctl.export.discrete import rk4

    substeps = max(1, math.ceil(1.0 / (law.rate * PLANT_SUBSTEP) - 1e-9))
    xs = rk4(f, t, x, u, p_v, 1.0 / law.rate, substeps)
    return measure, ca.Function("advance", [t, x, cmd], [xs])


def _sample_function(ca, law, traced, p_v, step, commands, delay):
    nv, nc = traced.nstates, len(law.state_labels)
    measure, advance = _vehicle_functions(ca, law, traced, p_v)
    X = ca.MX.sym("X", nv + nc + 2)   # vehicle, flight software, commands held from before
    P = ca.MX.sym("P", law.parameters.size)
    xv, xc, held = X[:nv], X[nv:nv + nc], X[nv + nc:]
    t = xc[nc - 1]
    y_meas = measure(t, xv)   # the vehicle's outputs do not read its inputs
    outputs = list(traced.output_labels)
    u_law = ca.vertcat(*[commands[0] if s == "V_c" else commands[1] if s == "h_c"
                         else y_meas[outputs.index(s)] for s in law.input_labels])
    xc_next, y = step(xc, u_law, P)
    applied = held if delay else y
    record = ca.vertcat(y_meas, y, applied)
    return ca.Function("sample", [X, P], [ca.vertcat(advance(t, xv, applied), xc_next, y),
                                          record])


def _signals(law, traced, Xs, Ys, X0, n, commands) -> dict[str, np.ndarray]:
    nv, nc = traced.nstates, len(law.state_labels)
    no = len(traced.output_labels)
    xc = np.column_stack([X0[nv:nv + nc], Xs[nv:nv + nc, :]])[:, :n]
    out = {"t": np.arange(n) / law.rate, "x_controller": xc}
    for i, s in enumerate(traced.output_labels):
        out[s] = Ys[i]
    out["Phi_cmd"], out["delta_e_cmd"] = Ys[no], Ys[no + 1]
    out["Phi_applied"], out["delta_e_applied"] = Ys[no + 2], Ys[no + 3]
    labels = list(law.state_labels)
    if "V_filter_V_ref" in labels:
        out["e_V"] = out["V"] - xc[labels.index("V_filter_V_ref")]
        out["e_h"] = out["h"] - xc[labels.index("h_filter_h_ref")]
    return out


def sampled_margins(spec, rate: float, servo_tau: float = 0.03, t: float = 0.0) -> dict:
    """Disk margins of the sampled loop at each command (``Phi``, ``delta_e``; the other
    loop closed): the exported law's step at ``rate`` (zero-order hold) on the vehicle
    with the actuators as first-order lags of ``servo_tau`` [s], linearised exactly
    (CasADi's derivatives of the traced step) at the trim, time frozen at ``t`` (as
    :func:`hfvctl.loop.stability.closed_loop_linearisation` does in continuous time).
    Returns ``{loop: LoopMargins}``; the continuous loop's are its limit as the rate
    grows."""
    import dataclasses

    import casadi as ca

    from hfvctl.export.discrete import (
        checked_trace,
        discretise,
        flight_software,
        onboard_initial_state,
    )
    from hfvctl.loop.stability import _command_margins, servo_lag

    linear = dataclasses.replace(spec, actuator_blocks={s: servo_lag(s, servo_tau)
                                                        for s in ("Phi", "delta_e")})
    sw = flight_software(linear)
    law = discretise(sw, rate, None, onboard_initial_state(linear, sw))
    vehicle = plant_system(linear)
    own = linear.block_initial_states()
    xv0 = np.concatenate([own[b.name] for b in vehicle.syslist])
    traced = checked_trace(vehicle, xv0, "the margins would be another vehicle's")
    p_v = traced.parameter_values(vehicle)
    measure, advance = _vehicle_functions(ca, law, traced, p_v)
    nv, nc = traced.nstates, len(law.state_labels) - 1
    X = ca.SX.sym("X", nv + nc)
    w = ca.SX.sym("w", 2)
    xv, xc = X[:nv], X[nv:]
    outputs = list(traced.output_labels)
    y_meas = measure(t, xv)
    trim = linear.trim
    u_law = ca.vertcat(*[trim.V if s == "V_c" else trim.h if s == "h_c"
                         else y_meas[outputs.index(s)] for s in law.input_labels])
    xc_next, c = law.step(ca.vertcat(xc, t), u_law, law.parameters)
    X_next = ca.vertcat(advance(t, xv, c + w), xc_next[:nc])
    X0 = np.concatenate([xv0, law.initial_state[:-1]])
    jac = ca.Function("sampled_loop_jacobian", [X, w],
                      [ca.jacobian(X_next, X), ca.jacobian(X_next, w), ca.jacobian(c, X),
                       ca.jacobian(c, w)])
    A, B, C, D = (np.asarray(m) for m in jac(X0, np.zeros(2)))
    T = ct.ss(A, B, C, D, 1.0 / rate, inputs=["w_Phi", "w_delta_e"],
              outputs=["Phi_cmd", "delta_e_cmd"])
    nyquist = np.pi * rate
    with warnings.catch_warnings():  # python-control's note that it uses frequency data
        warnings.filterwarnings("ignore", message="stability_margins: Falling back",
                                category=UserWarning)
        return _command_margins(T, np.logspace(-4, np.log10(0.999 * nyquist), 4000))
