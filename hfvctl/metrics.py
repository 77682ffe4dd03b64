"""Metrics of a run (SPEC 7): tracking errors, control use, chattering, cost.

The functions on arrays (:func:`error_at`, :func:`window_rms`,
:func:`chattering`) are independent of the simulation and can be checked on
synthetic signals; :func:`compute_metrics` applies them to a
:class:`~hfvctl.scenarios.SimulationResult`.

Examples
--------
>>> import numpy as np
>>> from hfvctl.metrics import chattering
>>> t = np.linspace(0.0, 10.0, 10001)
>>> rate_changes, _ = chattering(t, np.sin(2 * np.pi * t), (0.0, 10.0))
>>> round(rate_changes, 1)  # a 1 Hz sine's rate changes sign twice a second
2.0
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["error_at", "max_abs_after", "window_rms", "chattering", "compute_metrics",
           "SAMPLE_TIMES"]

#: Times at which errors are reported [s].
SAMPLE_TIMES = (50.0, 100.0, 150.0, 200.0)


def _check_grid(t: np.ndarray, y: np.ndarray) -> None:
    if t.ndim != 1 or y.shape != t.shape:
        raise ValueError(f"t and signal must be 1-D of equal length, got {t.shape}, {y.shape}")
    if t.size and np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")


def error_at(t, e, times=SAMPLE_TIMES) -> dict[str, float | None]:
    """Error at given times (linear interpolation); ``None`` past the end of ``t``."""
    t, e = np.asarray(t, float), np.asarray(e, float)
    _check_grid(t, e)
    out = {}
    for tk in times:
        key = f"{tk:g}"
        out[key] = (float(np.interp(tk, t, e)) if t.size and t[0] <= tk <= t[-1] + 1e-9
                    else None)
    return out


def max_abs_after(t, e, t_start: float = 20.0) -> float | None:
    """max |e| over t ≥ ``t_start`` (``None`` if no sample is there)."""
    t, e = np.asarray(t, float), np.asarray(e, float)
    _check_grid(t, e)
    sel = t >= t_start
    return float(np.max(np.abs(e[sel]))) if np.any(sel) else None


def window_rms(t, e, width: float = 50.0) -> dict[str, float]:
    """RMS of ``e`` over consecutive windows [k·width, (k+1)·width].

    Uses the trapezoidal rule in time, so the result does not depend on the
    sample rate for a smooth signal. Keys are ``"0-50"``, ``"50-100"``, ...
    """
    t, e = np.asarray(t, float), np.asarray(e, float)
    _check_grid(t, e)
    out: dict[str, float] = {}
    if t.size < 2:
        return out
    n_win = int(math.floor((t[-1] - t[0]) / width + 1e-9))
    for k in range(n_win):
        a, b = t[0] + k * width, t[0] + (k + 1) * width
        sel = (t >= a - 1e-9) & (t <= b + 1e-9)
        if np.count_nonzero(sel) < 2:
            continue
        ts, es = t[sel], e[sel]
        out[f"{a:g}-{b:g}"] = float(math.sqrt(np.trapezoid(es * es, ts) / (ts[-1] - ts[0])))
    return out


def chattering(t, u, window: tuple[float, float]) -> tuple[float, float]:
    """Chattering of a control signal over ``window``: (sign changes of u̇ per second, RMS u̇).

    u̇ is the centred finite difference on the sample grid; a sign change
    is counted between consecutive non-zero rates of opposite sign.
    """
    t, u = np.asarray(t, float), np.asarray(u, float)
    _check_grid(t, u)
    a, b = window
    if not b > a:
        raise ValueError(f"window must have end > start, got {window}")
    if t.size < 3:
        return math.nan, math.nan
    rate = np.gradient(u, t)
    sel = (t >= a - 1e-9) & (t <= b + 1e-9)
    r = rate[sel]
    if r.size < 2:
        return math.nan, math.nan
    signs = np.sign(r)
    signs = signs[signs != 0]
    changes = int(np.count_nonzero(signs[1:] != signs[:-1]))
    span = t[sel][-1] - t[sel][0]
    return float(changes / span), float(math.sqrt(np.mean(r * r)))


def compute_metrics(result, sample_times=SAMPLE_TIMES, after: float = 20.0,
                    window: float = 50.0, chatter_window: float = 50.0) -> dict:
    """All SPEC 7 metrics of a run, as a JSON-ready dict.

    Parameters
    ----------
    result : SimulationResult
    sample_times : sequence of float
        Times at which e_V, e_h are reported [s].
    after : float
        Start of the "after the initial transient" interval [s].
    window : float
        RMS window width [s].
    chatter_window : float
        Length of the final interval where chattering is measured [s].
    """
    t = result.t
    m: dict = {"status": result.status, "message": result.message,
               "t_end": float(t[-1]) if t.size else 0.0,
               "diverged_at": result.diverged_at, "diverged_signal": result.diverged_signal,
               "backend": result.backend, "wall_time_s": result.wall_time,
               "solver": {"method": result.scenario.solver.method,
                          "rtol": result.scenario.solver.rtol, **result.solver_stats}}
    if t.size < 2:
        return m
    for name in ("e_V", "e_h"):
        e = result[name]
        m[name] = {"at": error_at(t, e, sample_times), "max_abs_after": max_abs_after(t, e, after),
                   "after_s": after, "rms": window_rms(t, e, window), "final": float(e[-1])}
    m["ranges"] = {}
    for name, unit in (("Phi", "-"), ("delta_e", "rad"), ("Phi_cmd", "-"),
                       ("delta_e_cmd", "rad"), ("alpha", "rad")):
        x = result[name]
        m["ranges"][name] = {"min": float(np.min(x)), "max": float(np.max(x)), "unit": unit}
    m["Nhat_final"] = {s: float(result[f"Nhat_{s}"][-1])
                       for s in ("V", "h", "gamma", "theta", "Q")}
    a = max(t[0], t[-1] - chatter_window)
    m["chattering"] = {"window": [float(a), float(t[-1])]}
    for name in ("delta_e_cmd", "Phi_cmd", "delta_e", "Phi"):
        changes, rms = chattering(t, result[name], (a, t[-1]))
        m["chattering"][name] = {"sign_changes_per_s": changes, "rate_rms": rms}
    return m
