"""Prototype: CasADi's CVODES on a symbolic graph of the fused closed loop.

Engine choice for the fused closed loop (SPEC 5.3, "Numerics"): SUNDIALS
CVODE through scikit-sundae with the numba right-hand side as a Python
callback, or CasADi's own CVODES integrating an SX graph built by calling the
SAME pure functions (:func:`hfvctl.controllers.controller_law`,
:func:`hfvctl.model.plant_derivatives`, the actuator maps of
:mod:`hfvctl.actuators`) on ``casadi.SX`` values. This script builds and
measures the second, next to the fast path (``scenarios.run(...,
backend="fast")`` with numba and solve_ivp LSODA, and, if the working tree
already has it, hfvctl's own scikit-sundae ``CVODE-Adams``), in ONE process,
so that the ratios mean something on a shared machine.

Nothing under ``hfvctl/`` is modified: the composition of
:func:`hfvctl.fast._fused_rhs` is mirrored here (constant commands as
parameters, no ``np.searchsorted``), and the blocks are the library's own.

Measured (median of ``--repeats`` after one warm-up):

* CasADi build (SX graph + ``casadi.integrator``, + gcc for the JIT
  variants) and solve (first call of a fresh integrator, and a re-call of
  the same integrator), for CVODES BDF / Adams, scalar abstol / per-state
  abstol (by state scaling, CasADi takes a scalar only), with / without JIT;
* the fast path per run (``SimulationResult.wall_time``);
* agreement of e_V(200), e_h(200), max |e_h| over t >= 20 s with the fast
  path (LSODA rtol 1e-8) and with a tight-tolerance reference;
* cold start: a fresh Python process doing one run (CasADi; fast path with
  the numba cache warm and with an empty NUMBA_CACHE_DIR);
* envelope events (CasADi's experimental ``zero`` + ``transition``), a
  Python step-and-check alternative, and what a diverging run (the paper
  preset) returns;
* a linearly interpolated disturbance grid (``casadi.interpolant``).

    python analysis/casadi_prototype.py                 # ≈ 3-5 min
    python analysis/casadi_prototype.py --repeats 2     # quicker
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CASES = ("hysteresis", "ideal")
T_FINAL = 200.0
RATE = 20.0
RTOL, ATOL, ATOL_LARGE = 1e-8, 1e-10, 1e-7
# states in ft or ft/s get the looser absolute tolerance, as scenarios.SolverSettings does
LARGE_STATES = ("hfv_V", "hfv_h", "V_filter_V_ref", "V_filter_V_ref_dot", "h_filter_h_ref",
                "h_filter_h_ref_dot")
COMMANDS = (8000.0, 86000.0)  # Scenario defaults V_c, h_c
VARIANTS = [(m, a, j) for j in (False, True) for a in ("scalar", "per_state")
            for m in ("bdf", "adams")]
_JIT_DIR = None


def _casadi():
    import casadi as ca

    # numpy ufuncs on SX (np.exp, np.maximum, np.abs, ...) return SX: casadi's
    # legacy behaviour, kept silently (3.8 warns once otherwise, issue #2959)
    try:
        ca.GlobalOptions.setNumpyMode(-1)
    except AttributeError:
        pass
    return ca


def vname(method: str, atol: str, jit: bool) -> str:
    return f"{method}/{atol}{'/jit' if jit else ''}"


# --------------------------------------------------------------------------- model


class Loop:
    """Everything one case needs, prepared once (trim, constants, x0)."""

    def __init__(self, case: str, preset: str = "tuned"):
        from hfvctl.closedloop import ClosedLoopSpec
        from hfvctl.fast import actuator_constants
        from hfvctl.model import plant_constants

        start = time.perf_counter()
        self.case = case
        self.spec = spec = ClosedLoopSpec(controller="aatc", actuators=case, preset=preset)
        sys_ = spec.build()
        self.labels = tuple(sys_.state_labels)
        self.x0 = spec.initial_state(sys_)
        A, B, _, _ = spec.filters.matrices()
        self.A, self.B = np.ascontiguousarray(A), np.ascontiguousarray(B[:, 0])
        self.C = spec.constants
        self.p = plant_constants(spec.params)
        acts = spec.actuator_specs
        self.A1 = actuator_constants(acts["Phi"])
        self.A2 = actuator_constants(acts["delta_e"])
        n1 = 2 if acts["Phi"].kind == "hysteresis" else int(acts["Phi"].has_servo)
        n2 = 2 if acts["delta_e"].kind == "hysteresis" else int(acts["delta_e"].has_servo)
        self.off1, self.off2, self.ip = 14, 14 + n1, 14 + n1 + n2
        self.n = self.ip + 9
        assert self.n == len(self.labels)
        assert self.labels[self.ip] == "hfv_V" and self.labels[0] == "V_filter_V_ref"
        self.large = [k for k, lab in enumerate(self.labels) if lab in LARGE_STATES]
        self.atol = np.array([ATOL_LARGE if lab in LARGE_STATES else ATOL
                              for lab in self.labels])
        self.prepare_s = time.perf_counter() - start


def fused_sx(loop: Loop, t, x, V_c, h_c, d_V, d_gamma, d_Q):
    """The closed-loop derivative as SX, composed exactly as ``fast._fused_rhs``.

    The library's pure functions are called unchanged on SX arguments; the
    only differences to ``_fused_rhs`` are the inputs (given here, instead of
    interpolated with ``np.searchsorted``, which cannot take an SX ``t``) and
    the output (a list instead of writes into a float array ``dx``).
    """
    ca = _casadi()
    from hfvctl.actuators import bouc_wen_rates
    from hfvctl.controllers import controller_law
    from hfvctl.fast import _actuator_output
    from hfvctl.model import plant_derivatives

    ip, off1, off2 = loop.ip, loop.off1, loop.off2
    c_out, c_der = controller_law(t, x[ip], x[ip + 1], x[ip + 2], x[ip + 3], x[ip + 4],
                                  x[0], x[2], x[3], x[4:14], loop.C)
    Phi = _actuator_output(x, off1, c_out[0], loop.A1)
    de = _actuator_output(x, off2, c_out[1], loop.A2)
    dx = [None] * loop.n
    dV = loop.A @ x[0:2]  # numpy matmul of a float matrix and an SX column gives SX
    dh = loop.A @ x[2:4]
    for j in range(2):
        dx[j] = dV[j] + loop.B[j] * V_c
        dx[2 + j] = dh[j] + loop.B[j] * h_c
    for k in range(10):
        dx[4 + k] = c_der[k]
    for off, cmd, A in ((off1, c_out[0], loop.A1), (off2, c_out[1], loop.A2)):
        if A.kind == 2.0:
            u_dot, ell_dot = bouc_wen_rates(cmd, x[off], x[off + 1], A.tau, A.c, A.omega, A.n,
                                            A.rate)
            dx[off] = u_dot
            dx[off + 1] = ell_dot
        elif A.servo == 1.0:
            dx[off] = np.minimum(np.maximum((cmd - x[off]) / A.tau, -A.rate), A.rate)
    d = plant_derivatives(x[ip], x[ip + 1], x[ip + 2], x[ip + 3], x[ip + 4], x[ip + 5],
                          x[ip + 6], x[ip + 7], x[ip + 8], Phi, de, d_V, d_gamma, d_Q, loop.p)
    for k in range(9):
        dx[ip + k] = d[k]
    return ca.vertcat(*dx)


def envelope_margins(loop: Loop, x, envelope):
    """Smooth envelope margins (negative outside), one per bound."""
    ca = _casadi()
    ip = loop.ip
    alpha = x[ip + 3] - x[ip + 2]
    amax = math.radians(envelope.alpha_max_deg)
    return ca.vertcat(amax - alpha, amax + alpha, x[ip] - envelope.V_min,
                      envelope.V_max - x[ip], x[ip + 1] - envelope.h_min,
                      envelope.h_max - x[ip + 1])


def grid_times() -> np.ndarray:
    dt = 1.0 / RATE
    t = np.arange(0.0, T_FINAL + 0.5 * dt, dt)
    t[-1] = min(t[-1], T_FINAL)
    return t


class CasadiRun:
    """A built CasADi integrator for one case and variant."""

    def __init__(self, loop: Loop, method: str, atol: str, jit: bool, grid=None,
                 envelope=None, disturbance=None, rtol=RTOL, abstol=ATOL, extra_opts=None):
        ca = _casadi()
        t0 = time.perf_counter()
        self.loop = loop
        n = loop.n
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", n)
        if disturbance is None:
            p = ca.SX.sym("p", 5)  # V_c, h_c, d_V, d_gamma, d_Q
            f = fused_sx(loop, t, x, p[0], p[1], p[2], p[3], p[4])
        else:
            # band-limited disturbance on a grid, interpolated linearly in t;
            # "fixed": the samples are baked into the interpolant (one build per
            # realisation); "parametric": they are parameters (one build for all)
            T_d, D, kind = disturbance
            if kind == "fixed":
                p = ca.SX.sym("p", 2)
                d = ca.interpolant("d", "linear", [T_d], D.T.ravel())(t)
            elif kind == "parametric":
                p = ca.SX.sym("p", 2 + 3 * T_d.size)
                d = ca.interpolant("d", "linear", [T_d], 3)(t, p[2:])
            else:
                raise ValueError(kind)
            f = fused_sx(loop, t, x, p[0], p[1], d[0], d[1], d[2])
        self.graph_s = time.perf_counter() - t0
        # per-state abstol: CVODES in CasADi takes one scalar abstol, so integrate
        # z = x / S with S_i = atol_i / ATOL (exactly the same weighted error norm)
        S = loop.atol / abstol if atol == "per_state" else np.ones(n)
        self.S = S
        if atol == "per_state":
            z = ca.SX.sym("z", n)
            f = ca.substitute(f, x, ca.DM(S) * z) / ca.DM(S)
            xs = z
        else:
            xs = x
        dae = {"t": t, "x": xs, "p": p, "ode": f}
        opts = {"reltol": rtol, "abstol": abstol, "max_num_steps": 500000,
                "linear_multistep_method": method, **(extra_opts or {})}
        self.n_aug = 0
        if envelope is not None:
            # terminal event emulated: the transition sets a flag that freezes the
            # state (CasADi has no terminal events) and stores the time and index
            flag, t_ev, which = ca.SX.sym("flag"), ca.SX.sym("t_ev"), ca.SX.sym("which")
            xa = ca.vertcat(xs, flag, t_ev, which)
            margins = envelope_margins(loop, ca.DM(S) * xs, envelope)
            dae = {"t": t, "x": xa, "p": p, "ode": ca.vertcat((1.0 - flag) * f, 0, 0, 0),
                   "zero": margins}
            idx = ca.SX.sym("index")
            tr = ca.Function("transition", {"index": idx, "t": t, "x": xa,
                                            "post_x": ca.vertcat(xs, 1.0, t, idx)},
                             ca.event_in(), ca.event_out())
            opts["transition"] = tr
            self.n_aug = 3
        if jit:
            opts.update(jit=True, compiler="shell",
                        jit_options={"flags": ["-O2"], "directory": _jit_dir()})
        self.grid = grid_times() if grid is None else grid
        cwd = os.getcwd()
        try:
            if jit:  # casadi writes the generated C source into the working directory
                os.chdir(_jit_dir())
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.F = ca.integrator("F", "cvodes", dae, 0.0, self.grid, opts)
        finally:
            os.chdir(cwd)
        self.build_s = time.perf_counter() - t0
        self.integrator_s = self.build_s - self.graph_s

    def solve(self, pvals):
        x0 = self.loop.x0 / self.S
        if self.n_aug:
            x0 = np.concatenate([x0, np.zeros(self.n_aug)])
        start = time.perf_counter()
        r = self.F(x0=x0, p=np.asarray(pvals, dtype=float))
        X = np.array(r["xf"])
        wall = time.perf_counter() - start
        aug = X[self.loop.n:] if self.n_aug else None
        X = X[:self.loop.n] * self.S[:, None]
        return X, aug, wall

    def stats(self) -> dict:
        st = self.F.stats()
        keep = ("nsteps", "nfevals", "nlinsetups", "netfails", "nniters", "n_call_jacF",
                "t_wall_daeF", "t_wall_jacF")
        return {k: st[k] for k in keep if k in st}


def finals(loop: Loop, t, X) -> dict:
    e_V = X[loop.ip] - X[0]
    e_h = X[loop.ip + 1] - X[2]
    m = t >= 20.0
    return {"e_V_200": float(e_V[-1]), "e_h_200": float(e_h[-1]),
            "max_abs_e_h_after_20s": float(np.max(np.abs(e_h[m])))}


def rel_diff(a: dict, b: dict) -> dict:
    return {k: abs(a[k] - b[k]) / abs(b[k]) for k in b}


def _jit_dir() -> str:
    global _JIT_DIR
    if _JIT_DIR is None:
        _JIT_DIR = tempfile.mkdtemp(prefix="casadi_jit_")
    return _JIT_DIR


# --------------------------------------------------------------------------- fast path


def fast_run(case: str, method: str = "LSODA", **scenario):
    """``scenarios.run(..., backend="fast")`` with an explicit solver method."""
    from hfvctl.scenarios import Scenario, SolverSettings, run

    scenario.setdefault("solver", SolverSettings(method))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(Scenario(case=case, controller="aatc", t_final=T_FINAL, **scenario),
                   backend="fast")


def cvode_method_available() -> bool:
    """True if hfvctl already offers scikit-sundae CVODE-Adams (option a, in progress)."""
    try:
        from hfvctl.integrate import cvode_available
        from hfvctl.scenarios import METHODS
    except ImportError:
        return False
    return "CVODE-Adams" in METHODS and cvode_available()


def fast_finals(r) -> dict:
    m = r.t >= 20.0
    return {"e_V_200": float(r["e_V"][-1]), "e_h_200": float(r["e_h"][-1]),
            "max_abs_e_h_after_20s": float(np.max(np.abs(r["e_h"][m])))}


# --------------------------------------------------------------------------- parts


def med(xs):
    return float(statistics.median(xs)) if xs else None


def timing(loops, repeats: int, log) -> dict:
    """Interleaved: every repetition runs the fast path and every CasADi variant."""
    cvode = cvode_method_available()
    rec = {c: {"fast": [], "cvode": [], **{vname(*v): {"build": [], "graph": [], "solve_first": [],
                                         "solve_reuse": []} for v in VARIANTS}}
           for c in loops}
    last = {}
    for rep in range(repeats + 1):
        for case, loop in loops.items():
            r = fast_run(case)
            if rep:
                rec[case]["fast"].append(r.wall_time)
            last[(case, "fast")] = r
            if cvode:
                rc = fast_run(case, "CVODE-Adams")
                if rep:
                    rec[case]["cvode"].append(rc.wall_time)
                last[(case, "cvode")] = rc
            for v in VARIANTS:
                cr = CasadiRun(loop, *v)
                X, _, w1 = cr.solve(COMMANDS + (0.0, 0.0, 0.0))
                _, _, w2 = cr.solve(COMMANDS + (0.0, 0.0, 0.0))
                if rep:
                    d = rec[case][vname(*v)]
                    d["build"].append(cr.build_s)
                    d["graph"].append(cr.graph_s)
                    d["solve_first"].append(w1)
                    d["solve_reuse"].append(w2)
                last[(case, vname(*v))] = (cr, X)
        log(f"  timing repetition {rep}/{repeats} done")
    out = {}
    for case, loop in loops.items():
        r = last[(case, "fast")]
        ref = fast_finals(r)
        fast_med = med(rec[case]["fast"])
        co = {"fast_lsoda": {"wall_s_median": fast_med, "wall_s_all": rec[case]["fast"],
                             "status": r.status, "solver_stats": r.solver_stats,
                             "finals": ref},
              "prepare_s (trim + spec.build + x0, paid by both paths)": loop.prepare_s,
              "casadi": {}}
        if cvode:
            rc = last[(case, "cvode")]
            fc = fast_finals(rc)
            co["fast_cvode_adams_sksundae"] = {
                "wall_s_median": med(rec[case]["cvode"]), "wall_s_all": rec[case]["cvode"],
                "status": rc.status, "solver_stats": rc.solver_stats, "finals": fc,
                "rel_diff_vs_fast_lsoda": rel_diff(fc, ref),
                "note": "hfvctl's own scenarios.run(solver=SolverSettings('CVODE-Adams')) as "
                        "found in the working tree at run time (option a, in progress)"}
        for v in VARIANTS:
            d = rec[case][vname(*v)]
            cr, X = last[(case, vname(*v))]
            fin = finals(loop, cr.grid, X)
            b, s1, s2 = med(d["build"]), med(d["solve_first"]), med(d["solve_reuse"])
            co["casadi"][vname(*v)] = {
                "build_s_median": b, "graph_s_median": med(d["graph"]),
                "solve_first_s_median": s1, "solve_reuse_s_median": s2,
                "build_plus_solve_s_median": med([x + y for x, y in zip(d["build"],
                                                                        d["solve_first"])]),
                "fast_over_solve": fast_med / s1 if s1 else None,
                "cvode_adams_over_solve": (med(rec[case]["cvode"]) / s1) if cvode else None,
                "fast_over_build_plus_solve": (fast_med / med(
                    [x + y for x, y in zip(d["build"], d["solve_first"])])),
                "stats": cr.stats(),
                "finals": fin, "rel_diff_vs_fast_lsoda": rel_diff(fin, ref)}
        out[case] = co
    return out


def rhs_check(loops) -> dict:
    """The SX graph evaluated numerically against the fused numpy rhs."""
    ca = _casadi()
    from hfvctl.fast import fuse

    out = {}
    for case, loop in loops.items():
        fl = fuse(loop.spec, COMMANDS + (0.0, 0.0, 0.0), "numpy", T_FINAL)
        t, x, p = ca.SX.sym("t"), ca.SX.sym("x", loop.n), ca.SX.sym("p", 5)
        f = ca.Function("f", [t, x, p], [fused_sx(loop, t, x, *[p[k] for k in range(5)])])
        rng = np.random.default_rng(1)
        worst = 0.0
        for tt in (0.0, 0.7, 13.0, 150.0):
            xx = loop.x0 * (1.0 + 1e-3 * rng.standard_normal(loop.n)) + 1e-4 * rng.standard_normal(
                loop.n)
            a = np.array(f(tt, xx, COMMANDS + (0.0, 0.0, 0.0))).ravel()
            b = fl.rhs(tt, xx)
            worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12))))
        out[case] = {"max_rel_diff_sx_vs_numpy_fused": worst,
                     "n_instructions": f.n_instructions()}
    return out


def numpy_mode_check(loop) -> dict:
    """Does the graph also build under casadi's opt-in numpy mode 1?"""
    ca = _casadi()
    res = {}
    try:
        ca.GlobalOptions.setNumpyMode(1)
        t, x, p = ca.SX.sym("t"), ca.SX.sym("x", loop.n), ca.SX.sym("p", 5)
        f = fused_sx(loop, t, x, *[p[k] for k in range(5)])
        F = ca.Function("f", [t, x, p], [f])
        a = np.array(F(1.0, loop.x0, COMMANDS + (0.0, 0.0, 0.0))).ravel()
        res["mode_1"] = {"builds": True, "n_instructions": F.n_instructions(),
                         "rhs_at_x0_finite": bool(np.all(np.isfinite(a)))}
    except Exception as e:  # noqa: BLE001 - recorded, not fatal
        res["mode_1"] = {"builds": False, "error": f"{type(e).__name__}: {str(e)[:300]}"}
    finally:
        ca.GlobalOptions.setNumpyMode(-1)
    return res


def reference_tight(loops, log) -> dict:
    """A tight-tolerance reference for both engines (who is closer to the truth?)."""
    from hfvctl.scenarios import SolverSettings

    out = {}
    for case, loop in loops.items():
        r = fast_run(case, solver=SolverSettings("LSODA", rtol=1e-10, atol=1e-12,
                                                 atol_large=1e-9))
        cr = CasadiRun(loop, "bdf", "per_state", False, rtol=1e-10, abstol=1e-12)
        X, _, w = cr.solve(COMMANDS + (0.0, 0.0, 0.0))
        out[case] = {"lsoda_rtol1e-10": {"finals": fast_finals(r), "wall_s": r.wall_time},
                     "casadi_bdf_rtol1e-10": {"finals": finals(loop, cr.grid, X),
                                              "solve_s": w, "stats": cr.stats()}}
        out[case]["rel_diff_casadi_vs_lsoda_at_1e-10"] = rel_diff(
            out[case]["casadi_bdf_rtol1e-10"]["finals"], out[case]["lsoda_rtol1e-10"]["finals"])
        log(f"  tight reference {case} done")
    return out


def against_tight(report) -> dict:
    """Relative difference of every rtol 1e-8 result to LSODA at rtol 1e-10."""
    out = {}
    for case, co in report["timing"].items():
        ref = report["tight_reference"][case]["lsoda_rtol1e-10"]["finals"]
        row = {"fast_lsoda": rel_diff(co["fast_lsoda"]["finals"], ref)}
        if "fast_cvode_adams_sksundae" in co:
            row["fast_cvode_adams_sksundae"] = rel_diff(
                co["fast_cvode_adams_sksundae"]["finals"], ref)
        for v, d in co["casadi"].items():
            row[f"casadi {v}"] = rel_diff(d["finals"], ref)
        row["casadi bdf/per_state rtol 1e-10"] = report["tight_reference"][case][
            "rel_diff_casadi_vs_lsoda_at_1e-10"]
        out[case] = row
    return out


def _envelope_cls():
    try:
        from hfvctl.scenarios import Envelope
    except ImportError:  # pragma: no cover - the module is being reorganised
        from hfvctl.envelope import Envelope
    return Envelope


def events(loops, repeats: int, log) -> dict:
    """CasADi's experimental zero-crossing events as the envelope check."""
    Envelope = _envelope_cls()
    loop = loops["hysteresis"]
    out = {}
    base = CasadiRun(loop, "bdf", "per_state", False)
    ev = CasadiRun(loop, "bdf", "per_state", False, envelope=Envelope())
    tb, te = [], []
    for k in range(min(repeats, 3) + 1):
        Xb, _, w = base.solve(COMMANDS + (0.0, 0.0, 0.0))
        Xe, aug, w2 = ev.solve(COMMANDS + (0.0, 0.0, 0.0))
        if k:
            tb.append(w)
            te.append(w2)
    out["real_envelope_no_crossing"] = {
        "solve_s_without_events": med(tb), "solve_s_with_events": med(te),
        "stats_without": base.stats(), "stats_with": ev.stats(),
        "fired": bool(aug[0, -1] == 1.0),
        "rel_diff_finals_with_vs_without": rel_diff(finals(loop, ev.grid, Xe),
                                                    finals(loop, base.grid, Xb))}
    # an envelope the climb crosses: h_max = 85500 ft
    tight = Envelope(h_max=85500.0)
    ev2 = CasadiRun(loop, "bdf", "per_state", False, envelope=tight)
    X2, aug2, w3 = ev2.solve(COMMANDS + (0.0, 0.0, 0.0))
    fired = bool(aug2[0, -1] == 1.0)
    r = fast_run("hysteresis", envelope=tight)
    t_ev = float(aug2[1, -1]) if fired else None
    k_ev = int(np.searchsorted(ev2.grid, t_ev)) if fired else None
    out["h_max_85500"] = {
        "casadi_fired": fired, "casadi_t_event": t_ev,
        "casadi_event_index": int(aug2[2, -1]) if fired else None,
        "casadi_h_at_freeze": float(X2[loop.ip + 1, -1]),
        "casadi_state_frozen_after_event": bool(fired and np.all(X2[:, -1] == X2[:, k_ev])),
        "casadi_solve_s": w3,
        "fast_status": r.status, "fast_diverged_at": r.diverged_at,
        "fast_signal": r.diverged_signal, "fast_wall_s": r.wall_time}
    if cvode_method_available():
        rc = fast_run("hysteresis", "CVODE-Adams", envelope=tight)
        out["h_max_85500"].update(cvode_status=rc.status, cvode_diverged_at=rc.diverged_at,
                                  cvode_signal=rc.diverged_signal, cvode_wall_s=rc.wall_time)
    out["step_and_check"] = {f"chunk_{c:g}s": chunked(loop, c, repeats) for c in (1.0, 0.05)}
    for d in out["step_and_check"].values():
        d["rel_diff_vs_single_call"] = rel_diff(d["finals"], finals(loop, base.grid, Xb))
    out["paper_preset_divergence"] = divergence(log)
    out["toy_x_dot_1_guard_0.5"] = toy_events()
    log("  events done")
    return out


def toy_events() -> dict:
    """x' = 1 from 0 on [0, 1], guard at x = 0.5: what casadi's events do by themselves."""
    ca = _casadi()
    t, x, m = ca.SX.sym("t"), ca.SX.sym("x"), ca.SX.sym("m")
    grid = list(np.linspace(0.1, 1.0, 10))
    out = {}
    cases = {"no_transition (+ to -)": (ca.vertcat(1.0, 0.0), 0.5 - x, False),
             "freeze_transition (+ to -)": ((1.0 - m) * ca.vertcat(1.0, 0.0), 0.5 - x, True),
             "freeze_transition (- to +)": ((1.0 - m) * ca.vertcat(1.0, 0.0), x - 0.5, True)}
    for label, (ode, zero, with_tr) in cases.items():
        X = ca.vertcat(x, m)
        opts = {}
        if with_tr:
            opts["transition"] = ca.Function("tr", {"t": t, "x": X, "post_x": ca.vertcat(x, 1.0)},
                                             ca.event_in(), ca.event_out())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            F = ca.integrator("F", "cvodes", {"t": t, "x": X, "ode": ode, "zero": zero}, 0.0,
                              grid, opts)
        out[label] = [round(v, 12) for v in np.array(F(x0=[0.0, 0.0])["xf"])[0]]
    out["expected x(t) without events"] = [round(v, 12) for v in grid]
    return out


def chunked(loop: Loop, chunk_s: float, repeats: int) -> dict:
    """Step-and-check: one integrator over ``chunk_s``, called in a Python loop.

    The envelope is checked on the output samples after each call, and a
    solver failure loses only the current chunk (a single casadi.integrator
    call over 200 s is all-or-nothing). The time-varying law needs the chunk's
    start time: it enters as a parameter.
    """
    ca = _casadi()
    Envelope = _envelope_cls()
    env = Envelope()
    start = time.perf_counter()
    t, z, p = ca.SX.sym("t"), ca.SX.sym("z", loop.n), ca.SX.sym("p", 6)
    S = loop.atol / ATOL
    f = fused_sx(loop, t + p[5], ca.DM(S) * z, p[0], p[1], p[2], p[3], p[4]) / ca.DM(S)
    k = int(round(chunk_s * RATE))
    grid = np.arange(k + 1) / RATE
    F = ca.integrator("F", "cvodes", {"t": t, "x": z, "p": p, "ode": f}, 0.0, grid,
                      {"reltol": RTOL, "abstol": ATOL, "max_num_steps": 500000})
    build = time.perf_counter() - start
    amax = math.radians(env.alpha_max_deg)
    walls = []
    for rep in range(min(repeats, 3) + 1):
        start = time.perf_counter()
        zk, chunks, t0 = loop.x0 / S, [], 0.0
        while t0 < T_FINAL - 1e-9:
            Z = np.array(F(x0=zk, p=[*COMMANDS, 0.0, 0.0, 0.0, t0])["xf"])
            X = Z * S[:, None]
            a = X[loop.ip + 3] - X[loop.ip + 2]
            if np.any(np.abs(a) > amax) or np.any(X[loop.ip] < env.V_min):
                break
            chunks.append(X[:, 1:])  # its first sample is the previous last
            zk, t0 = Z[:, -1], t0 + chunk_s
        if rep:
            walls.append(time.perf_counter() - start)
    X = np.hstack([loop.x0[:, None]] + chunks)
    return {"chunk_s": chunk_s, "calls": len(chunks), "build_s": build,
            "solve_s_median": med(walls), "finals": finals(loop, grid_times(), X)}


def divergence(log) -> dict:
    """The paper preset leaves the envelope at t ≈ 0.22 s (SPEC 5.1): what does CasADi return?"""
    Envelope = _envelope_cls()
    r = fast_run("ideal", preset="paper")
    loop = Loop("ideal", "paper")
    out = {"fast_lsoda": {"status": r.status, "message": r.message,
                          "diverged_at": r.diverged_at, "t_last_sample": float(r.t[-1])}}
    for label, env, extra in (("no_events", None, None),
                              ("no_events_error_on_fail_false", None, {"error_on_fail": False}),
                              ("events", Envelope(), None),
                              ("events_error_on_fail_false", Envelope(), {"error_on_fail": False})):
        try:
            cr = CasadiRun(loop, "bdf", "per_state", False, envelope=env, extra_opts=extra)
            X, aug, w = cr.solve(COMMANDS + (0.0, 0.0, 0.0))
            fin = np.all(np.isfinite(X), axis=0)
            res = {"raised": False, "solve_s": w, "finite_samples": int(fin.sum()),
                   "all_zero_after_first_bad": bool(np.all(X[:, int(np.argmin(fin)):] == 0))
                   if not fin.all() else None}
            if aug is not None:
                res.update(fired=bool(aug[0, -1] == 1.0), t_event=float(aug[1, -1]),
                           event_index=int(aug[2, -1]))
            st = cr.F.stats()
            res["success"] = st.get("success")
            res["return_status"] = st.get("return_status")
        except Exception as e:  # noqa: BLE001 - the failure mode is the measurement
            msg = str(e)
            res = {"raised": True, "error": msg[msg.find("CVode returned"):][:160] or msg[-300:]}
        out[f"casadi_{label}"] = res
    log("  paper-preset divergence done")
    return out


def _lsoda_on_grid(loop, T, U):
    """The fast path's solver on a disturbance grid (fuse + solve_ivp LSODA, no events)."""
    from scipy.integrate import solve_ivp

    from hfvctl.fast import fuse

    start = time.perf_counter()
    fl = fuse(loop.spec, (T, U), "auto")
    t_eval = grid_times()
    sol = solve_ivp(fl.rhs, (0.0, T_FINAL), loop.x0, method="LSODA", t_eval=t_eval,
                    rtol=RTOL, atol=loop.atol, jac=fl.jac)
    return sol, time.perf_counter() - start


def input_grid(loops, repeats: int, log) -> dict:
    """A band-limited disturbance grid, linearly interpolated, in both engines."""
    from scipy.signal import butter, filtfilt

    loop = loops["hysteresis"]
    T = grid_times()
    rng = np.random.default_rng(0)
    b, a = butter(2, 1.0, fs=RATE)  # 1 Hz band limit, 20 Hz samples
    scale = (0.05, 1e-5, 1e-4)  # ft/s², rad/s, rad/s² (std)
    D = np.array([s * (lambda w: w / np.std(w))(filtfilt(b, a, rng.standard_normal(T.size)))
                  for s in scale])
    U = np.vstack([np.full(T.size, COMMANDS[0]), np.full(T.size, COMMANDS[1]), D])
    out = {"grid": f"{T.size} samples at {RATE:g} Hz, 2nd-order Butterworth 1 Hz, std {scale}",
           "how": "casadi.interpolant('d', 'linear', [T], values) called on the SX time "
                  "symbol (an SX call node; the 'inline' option fails on SX: 'eval_sx' not "
                  "defined for class Low)"}
    ws, wl, wb = [], [], []
    for k in range(min(repeats, 3) + 1):
        cr = CasadiRun(loop, "bdf", "per_state", False, disturbance=(T, D, "fixed"))
        X, _, w = cr.solve(COMMANDS)
        sol, w2 = _lsoda_on_grid(loop, T, U)
        if k:
            wb.append(cr.build_s)
            ws.append(w)
            wl.append(w2)
    fc = finals(loop, cr.grid, X)
    fl = finals(loop, sol.t, sol.y)
    out["fixed_interpolant"] = {
        "casadi_build_s_median": med(wb), "casadi_solve_s_median": med(ws),
        "casadi_stats": cr.stats(), "lsoda_s_median": med(wl),
        "lsoda_over_casadi_build_plus_solve": med(wl) / (med(wb) + med(ws)),
        "lsoda_nfev": int(sol.nfev), "lsoda_status": int(sol.status),
        "casadi_finals": fc, "lsoda_finals": fl, "rel_diff": rel_diff(fc, fl)}
    crp = CasadiRun(loop, "bdf", "per_state", False, disturbance=(T, D, "parametric"))
    Xp, _, wp = crp.solve(np.concatenate([COMMANDS, D.T.ravel()]))  # point-major
    out["parametric_interpolant"] = {
        "casadi_build_s": crp.build_s, "casadi_solve_s": wp, "casadi_stats": crp.stats(),
        "rel_diff_vs_fixed": rel_diff(finals(loop, crp.grid, Xp), fc),
        "note": "samples as 12 000 integrator parameters: same numbers, but every rhs call "
                "pays for them"}
    out["integrator_u_route"] = (
        "tried in development, not kept: disturbance as 3 extra states d' = u with u the "
        "slope per output interval (casadi.integrator's piecewise-constant 'u' input); "
        "CVODES failed with CV_ERR_FAILURE ('error test failed repeatedly') at t = 0.25-31 s")
    log("  input grid done")
    return out


# --------------------------------------------------------------------------- cold start


def child(mode: str, case: str) -> None:
    """One run in this (fresh) process; prints its own phase times as JSON."""
    t0 = time.perf_counter()
    import hfvctl.scenarios  # noqa: F401 - python-control, scipy, hfvctl
    t_imp = time.perf_counter() - t0
    if mode in ("lsoda", "cvode"):
        r = fast_run(case, "LSODA" if mode == "lsoda" else "CVODE-Adams")
        print(json.dumps({"import_hfvctl_s": t_imp, "run_s": time.perf_counter() - t0 - t_imp,
                          "status": r.status,
                          "e_V_200": float(r["e_V"][-1])}))
        return
    _, method, atol, jit = mode.split(":")
    _casadi()
    t1 = time.perf_counter()
    loop = Loop(case)
    cr = CasadiRun(loop, method, atol, jit == "jit")
    X, _, w = cr.solve(COMMANDS + (0.0, 0.0, 0.0))
    print(json.dumps({"import_hfvctl_s": t_imp, "import_casadi_s": t1 - t0 - t_imp,
                      "prepare_s": loop.prepare_s,
                      "build_s": cr.build_s, "solve_s": w,
                      "e_V_200": float(X[loop.ip, -1] - X[0, -1])}))
    if _JIT_DIR:
        shutil.rmtree(_JIT_DIR, ignore_errors=True)


def cold_start(repeats: int, log) -> dict:
    """Whole-process wall time of a fresh interpreter doing one run."""
    def spawn(mode, env=None):
        start = time.perf_counter()
        p = subprocess.run([sys.executable, "-W", "ignore", str(Path(__file__).resolve()),
                            "--child", mode, "--case", "hysteresis"], capture_output=True,
                           text=True, cwd=str(ROOT), env=env, check=False)
        wall = time.perf_counter() - start
        if p.returncode:
            return {"wall_s": wall, "error": p.stderr[-800:]}
        return {"wall_s": wall, **json.loads(p.stdout.strip().splitlines()[-1])}

    modes = {"casadi bdf/per_state": "casadi:bdf:per_state:nojit",
             "casadi bdf/per_state/jit": "casadi:bdf:per_state:jit",
             "fast lsoda (numba cache warm)": "lsoda"}
    if cvode_method_available():
        modes["fast cvode-adams/sksundae (numba cache warm)"] = "cvode"
    out = {}
    spawn("lsoda")  # make sure the on-disk numba cache is warm for this source
    n = max(1, min(repeats, 3))
    for _ in range(n):
        for label, mode in modes.items():
            out.setdefault(label, []).append(spawn(mode))
    cache = tempfile.mkdtemp(prefix="numba_cache_")
    try:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out["fast lsoda (empty NUMBA_CACHE_DIR: first-ever compile)"] = [spawn("lsoda", env)]
        out["fast lsoda (that NUMBA_CACHE_DIR, now filled)"] = [spawn("lsoda", env)]
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    summary = {}
    for label, runs in out.items():
        summary[label] = {"wall_s_median": med([r["wall_s"] for r in runs]), "runs": runs}
    log("  cold start done")
    return summary


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed repetitions (after a warm-up)")
    ap.add_argument("--out", default=str(HERE / "results" / "casadi_prototype.json"))
    ap.add_argument("--skip", nargs="*", default=[],
                    choices=["tight", "events", "grid", "cold"], help="parts to skip")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--case", default="hysteresis", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child, args.case)
        return 0

    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", flush=True)

    ca = _casadi()
    import numba
    import scipy

    loops = {c: Loop(c) for c in CASES}
    fast_run("hysteresis")  # warm imports and the numba cache before anything is timed
    log("prepared")
    report = {
        "what": "CasADi CVODES on an SX graph of the fused loop vs the fast path "
                "(numba + solve_ivp LSODA), aatc/tuned, 200 s, 20 Hz output grid",
        "settings": {"rtol": RTOL, "abstol_scalar": ATOL,
                     "abstol_per_state": {"large_states": ATOL_LARGE, "others": ATOL,
                                          "large": list(LARGE_STATES)},
                     "repeats": args.repeats, "warmup": 1,
                     "commands": COMMANDS, "t_final": T_FINAL, "grid_hz": RATE},
        "versions": {"python": platform.python_version(), "casadi": ca.__version__,
                     "numpy": np.__version__, "scipy": scipy.__version__,
                     "numba": numba.__version__, "gcc": shutil.which("gcc"),
                     "machine": platform.machine(), "cpus": os.cpu_count()},
        "sx_compatibility": {
            "hfvctl_changes": "none: controller_law, _stage, plant_derivatives, forces, "
                              "air_density/_exp, bouc_wen_rates, bouc_wen_ell_rate, "
                              "bouc_wen_output, deadzone and fast._actuator_output take SX "
                              "unchanged (numpy ufuncs dispatch to casadi)",
            "not_reusable": "fast._fused_rhs itself: np.searchsorted(T, t) (fast.py:96) needs "
                            "a float t, and it writes into a float array dx; mirrored here",
            "rhs_check": rhs_check(loops),
            "numpy_mode": numpy_mode_check(loops["ideal"]),
        },
    }
    log("rhs check done")
    report["timing"] = timing(loops, args.repeats, log)
    if "tight" not in args.skip:
        report["tight_reference"] = reference_tight(loops, log)
        report["agreement_vs_tight_lsoda_1e-10"] = against_tight(report)
    if "events" not in args.skip:
        report["events"] = events(loops, args.repeats, log)
    if "grid" not in args.skip:
        report["input_grid"] = input_grid(loops, args.repeats, log)
    if "cold" not in args.skip:
        report["cold_start"] = cold_start(args.repeats, log)
    report["total_s"] = time.perf_counter() - t_start
    if _JIT_DIR:
        shutil.rmtree(_JIT_DIR, ignore_errors=True)

    from hfvctl._io import atomic_write_text

    atomic_write_text(Path(args.out), json.dumps(report, indent=2, default=float) + "\n")
    print_summary(report)
    print(f"wrote {args.out}")
    return 0


def print_summary(rep: dict) -> None:
    for case, co in rep["timing"].items():
        f = co["fast_lsoda"]
        st = f["solver_stats"]
        print(f"\n{case}: fast LSODA {f['wall_s_median']:.3f} s/run "
              f"(rhs calls {st.get('nfev', st.get('rhs_calls'))}, "
              f"jacobians {st.get('njev', st.get('jacobians'))})")
        if "fast_cvode_adams_sksundae" in co:
            c = co["fast_cvode_adams_sksundae"]
            st = c["solver_stats"]
            print(f"  fast CVODE-Adams (sksundae) {c['wall_s_median']:.3f} s/run (rhs calls "
                  f"{st.get('rhs_calls')}), rel diff e_V(200) vs LSODA "
                  f"{c['rel_diff_vs_fast_lsoda']['e_V_200']:.1e}")
        print(f"  {'variant':24s} {'build':>7s} {'solve':>7s} {'reuse':>7s} {'x fast':>7s} "
              f"{'nfev':>7s} {'rel dV200':>9s} {'rel dh200':>9s} {'rel dmaxh':>9s}")
        for v, d in co["casadi"].items():
            rd = d["rel_diff_vs_fast_lsoda"]
            print(f"  {v:24s} {d['build_s_median']:7.3f} {d['solve_first_s_median']:7.3f} "
                  f"{d['solve_reuse_s_median']:7.3f} {d['fast_over_solve']:7.1f} "
                  f"{d['stats'].get('nfevals', 0):7d} {rd['e_V_200']:9.1e} {rd['e_h_200']:9.1e} "
                  f"{rd['max_abs_e_h_after_20s']:9.1e}")
    if "agreement_vs_tight_lsoda_1e-10" in rep:
        print("\nrel. diff of e_V(200) / e_h(200) vs LSODA rtol 1e-10:")
        for case, row in rep["agreement_vs_tight_lsoda_1e-10"].items():
            print(f"  {case}")
            for k, d in row.items():
                print(f"    {k:34s} {d['e_V_200']:9.1e} {d['e_h_200']:9.1e}")
    if "events" in rep:
        e = rep["events"]
        a, b = e["real_envelope_no_crossing"], e["h_max_85500"]
        print(f"\nevents: solve {a['solve_s_without_events']:.3f} s without, "
              f"{a['solve_s_with_events']:.3f} s with the envelope roots; h_max = 85500 ft: "
              f"casadi t = {b['casadi_t_event']}, fast LSODA t = {b['fast_diverged_at']}")
    if "input_grid" in rep:
        g = rep["input_grid"]["fixed_interpolant"]
        print(f"input grid: casadi build {g['casadi_build_s_median']:.3f} + solve "
              f"{g['casadi_solve_s_median']:.3f} s, LSODA {g['lsoda_s_median']:.3f} s, "
              f"rel diff e_V(200) {g['rel_diff']['e_V_200']:.1e}; parametric solve "
              f"{rep['input_grid']['parametric_interpolant']['casadi_solve_s']:.3f} s")
    if "cold_start" in rep:
        print("\ncold start (whole process, hysteresis):")
        for k, v in rep["cold_start"].items():
            print(f"  {k:55s} {v['wall_s_median']:.2f} s")


if __name__ == "__main__":
    sys.exit(main())
