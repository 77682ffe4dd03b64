"""Metrics of a run (SPEC 7): tracking errors, control use, chattering and bursts, cost.

The functions on arrays (:func:`error_at`, :func:`window_rms`,
:func:`chattering`, :func:`burst_metrics`, :func:`chattering_verdict`) are
independent of the simulation and can be checked on synthetic signals;
:func:`compute_metrics` applies them to a
:class:`~hfvctl.sim.scenarios.SimulationResult`.

Chattering and bursts (SPEC 10) are measured on the output grid (20 Hz by
default) of δe_cmd, Φ_cmd, δe and Φ, over windows after the initial
transient (:func:`burst_windows`), with four figures per window: rate sign
changes per second, total variation per second, the number of jumps
(|Δu| > J between consecutive samples) and the largest |Δu|. The verdict's
thresholds are :data:`CHATTER_THRESHOLDS`.

Examples
--------
>>> import numpy as np
>>> from hfvctl.sim.metrics import chattering
>>> t = np.linspace(0.0, 10.0, 10001)
>>> rate_changes, _ = chattering(t, np.sin(2 * np.pi * t), (0.0, 10.0))
>>> round(rate_changes, 1)  # a 1 Hz sine's rate changes sign twice a second
2.0
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["error_at", "max_abs_after", "window_rms", "chattering", "compute_metrics",
           "SAMPLE_TIMES", "burst_metrics", "burst_windows", "chattering_verdict",
           "CHATTER_THRESHOLDS", "CHATTER_SIGNALS", "BURST_START", "BURST_WIDTH",
           "MIN_PARTIAL_WINDOW", "chattering_margin", "envelope_margin"]

#: Times at which errors are reported [s].
SAMPLE_TIMES = (50.0, 100.0, 150.0, 200.0)

#: Signals whose chattering and bursts are measured (SPEC 10).
CHATTER_SIGNALS = ("delta_e_cmd", "Phi_cmd", "delta_e", "Phi")
#: Start of the burst windows, after the initial transient [s].
BURST_START = 20.0
#: Width of the burst windows [s].
BURST_WIDTH = 50.0
#: A final partial window shorter than this is merged into the one before it [s].
MIN_PARTIAL_WINDOW = 10.0


def _thresholds(jump: float, unit: str) -> dict[str, float | int | str]:
    return {"unit": unit, "jump": jump, "jumps": 0, "total_variation_per_s": 2.0 * jump,
            "sign_changes_per_s": 2.0, "sign_change_total_variation_per_s": 0.5 * jump}


#: Thresholds of the chattering verdict, per signal (units: ``unit``, per output sample
#: for ``jump``, per second for the rest). Calibrated on the nominal runs (ideal,
#: deadzone, hysteresis × AATC, CATC; ``tuned`` and ``tuned_floor``, 200 s; also
#: ``tuned_floor`` 600 s and ``tuned`` 400 s), whose worst windows after 20 s have no
#: jump, |Δu| ≤ 1.2e-5 rad (δe) and 1.6e-4 (Φ), total variation ≤ 1.03e-4 rad/s and
#: 1.41e-3 /s, and in 200 s at most 0.02 rate sign changes per second. A window is
#: flagged if
#:
#: - ``jumps``: more than this many samples (0: any) have |Δu| > ``jump`` (SPEC 10: J =
#:   0.5 deg for δe, 0.01 for Φ, a rate of 10 deg/s or 0.2 /s held for one 20 Hz sample);
#: - ``total_variation_per_s``: the mean |rate| exceeds 2·J per second (1 deg/s,
#:   0.02 /s), a tenth of the jump rate held over the whole window: 170× and 14×
#:   above the nominal runs;
#: - ``sign_changes_per_s``: the rate reverses more than twice a second (a back-and-forth
#:   faster than 1 Hz, where neither the references, ωn = 0.03 rad/s, nor the h, γ and
#:   θ stages, poles ≥ −1.43 1/s, have content) AND the total variation per second
#:   exceeds ``sign_change_total_variation_per_s`` = J/2 per second (0.25 deg/s,
#:   5e-3 /s). Sign changes alone do not flag: ``tuned_floor`` in 600 s runs has δe's
#:   rate reversing about 10 times a second with a total variation of at most
#:   4.6e-6 rad/s (an oscillation of ~1e-5 deg) and Φ's with at most 2.3e-4 /s; a
#:   smooth oscillation that small is not chattering of the actuator. The gate is
#:   950× and 22× above those.
CHATTER_THRESHOLDS: dict[str, dict[str, float | int | str]] = {
    "delta_e_cmd": _thresholds(math.radians(0.5), "rad"),
    "delta_e": _thresholds(math.radians(0.5), "rad"),
    "Phi_cmd": _thresholds(0.01, "-"),
    "Phi": _thresholds(0.01, "-"),
}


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


def _window_select(t: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    a, b = window
    return (t >= a - 1e-9) & (t <= b + 1e-9)


def burst_metrics(t, u, window: tuple[float, float], jump_threshold: float) -> dict:
    """Chattering and burst figures of a sampled signal over ``window`` (SPEC 10).

    Parameters
    ----------
    t, u : array_like
        The output grid [s] and the signal on it.
    window : (float, float)
        ``(a, b)`` [s]; the samples with a ≤ t ≤ b are used.
    jump_threshold : float
        J, per sample [unit of ``u``].

    Returns
    -------
    dict
        ``sign_changes_per_s`` (of the rate, as :func:`chattering` counts them),
        ``total_variation_per_s`` = Σ|Δu| / window length, ``jumps`` = number of
        consecutive-sample differences with |Δu| > J, ``max_jump`` = largest |Δu|.
        The window length is the time the samples span (b − a when the grid has
        samples on both ends). Fewer than two samples give ``jumps = 0`` and NaN.

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.sim.metrics import burst_metrics
    >>> t = np.arange(0.0, 10.01, 0.05)
    >>> u = np.where(t >= 5.0, 1.0, 0.0)      # one step of height 1
    >>> fig = burst_metrics(t, u, (0.0, 10.0), 0.5)
    >>> fig["jumps"], fig["max_jump"], fig["total_variation_per_s"]
    (1, 1.0, 0.1)
    """
    t, u = np.asarray(t, float), np.asarray(u, float)
    _check_grid(t, u)
    a, b = window
    if not b > a:
        raise ValueError(f"window must have end > start, got {window}")
    J = float(jump_threshold)
    if not (math.isfinite(J) and J > 0.0):
        raise ValueError(f"jump_threshold must be positive and finite, got {jump_threshold!r}")
    sel = _window_select(t, window)
    ts, us = t[sel], u[sel]
    if not np.all(np.isfinite(us)):
        raise ValueError(f"signal has non-finite samples in window {window}")
    if ts.size < 2:
        return {"sign_changes_per_s": math.nan, "total_variation_per_s": math.nan,
                "jumps": 0, "max_jump": math.nan}
    du = np.abs(np.diff(us))
    changes = chattering(t, u, window)[0] if t.size >= 3 else math.nan
    return {"sign_changes_per_s": float(changes),
            "total_variation_per_s": float(np.sum(du) / (ts[-1] - ts[0])),
            "jumps": int(np.count_nonzero(du > J)), "max_jump": float(np.max(du))}


def burst_windows(t_end: float, start: float = BURST_START,
                  width: float = BURST_WIDTH) -> list[tuple[float, float]]:
    """Windows [start, start + width], [start + width, start + 2 width], ... up to ``t_end``.

    A last partial window of at least :data:`MIN_PARTIAL_WINDOW` (10 s) is kept
    as is; a shorter one is merged into the window before it, so every sample
    after ``start`` is in a window and no window is shorter than 10 s (per-second
    figures over a few seconds are noise). A run that ends less than
    ``width`` after ``start`` has the one window [start, t_end]; none if
    ``t_end <= start``.

    Examples
    --------
    >>> from hfvctl.sim.metrics import burst_windows
    >>> burst_windows(200.0)
    [(20.0, 70.0), (70.0, 120.0), (120.0, 170.0), (170.0, 200.0)]
    >>> burst_windows(175.0)[-1]    # 5 s tail merged into the last full window
    (120.0, 175.0)
    """
    for name, v in (("t_end", t_end), ("start", start), ("width", width)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
    if not width > 0.0:
        raise ValueError(f"width must be positive, got {width!r} s")
    if t_end <= start:
        return []
    n_full = int(math.floor((t_end - start) / width + 1e-9))
    edges = [start + k * width for k in range(n_full + 1)]
    tail = t_end - edges[-1]
    if tail > 1e-9:
        if tail >= MIN_PARTIAL_WINDOW - 1e-9 or n_full == 0:
            edges.append(t_end)
        else:
            edges[-1] = t_end
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]


def _display(value: float, unit: str) -> str:
    return f"{math.degrees(value):.3g} deg" if unit == "rad" else f"{value:.3g}"


def _flags(name: str, fig: dict, thr: dict, window: tuple[float, float]) -> list[dict]:
    """Which thresholds ``fig`` exceeds, each with a one-line description."""
    unit, where = thr["unit"], f"in [{window[0]:g}, {window[1]:g}] s"
    rate_unit = "deg/s" if unit == "rad" else "/s"

    def per_s(v: float) -> str:
        return f"{math.degrees(v) if unit == 'rad' else v:.3g} {rate_unit}"

    out = []
    if fig["jumps"] > thr["jumps"]:
        out.append({"figure": "jumps", "value": fig["jumps"], "threshold": thr["jumps"],
                    "text": f"{name}: {fig['jumps']} jumps > {_display(thr['jump'], unit)} "
                            f"{where}, largest {_display(fig['max_jump'], unit)}"})
    tv = fig["total_variation_per_s"]
    if tv > thr["total_variation_per_s"]:
        out.append({"figure": "total_variation_per_s", "value": tv,
                    "threshold": thr["total_variation_per_s"],
                    "text": f"{name}: total variation {per_s(tv)} > "
                            f"{per_s(thr['total_variation_per_s'])} {where}"})
    sc = fig["sign_changes_per_s"]
    if sc > thr["sign_changes_per_s"] and tv > thr["sign_change_total_variation_per_s"]:
        out.append({"figure": "sign_changes_per_s", "value": sc,
                    "threshold": thr["sign_changes_per_s"],
                    "text": f"{name}: rate changes sign {sc:.3g} times/s > "
                            f"{thr['sign_changes_per_s']:g} with total variation {per_s(tv)} > "
                            f"{per_s(thr['sign_change_total_variation_per_s'])} {where}"})
    for f in out:
        f.update(signal=name, window=[window[0], window[1]])
    return out


def _figure_margins(fig: dict, thr: dict) -> list[float]:
    """Signed distances of one window's figures to the thresholds of :func:`_flags`,
    each normalised by its threshold: negative exactly where :func:`_flags` flags."""
    out = []
    if thr["jumps"] == 0:  # any jump flags: how far the largest step is from J
        if math.isfinite(fig["max_jump"]):
            out.append((thr["jump"] - fig["max_jump"]) / thr["jump"])
    else:  # more than k jumps flag: a count, normalised by k + 1/2 so that k jumps stay > 0
        k = thr["jumps"] + 0.5
        out.append((k - fig["jumps"]) / k)
    tv, sc = fig["total_variation_per_s"], fig["sign_changes_per_s"]
    if math.isfinite(tv):
        tv_max = thr["total_variation_per_s"]
        out.append((tv_max - tv) / tv_max)
        if math.isfinite(sc):  # flagged only when both exceed: the larger margin counts
            gate = thr["sign_change_total_variation_per_s"]
            out.append(max((thr["sign_changes_per_s"] - sc) / thr["sign_changes_per_s"],
                           (gate - tv) / gate))
    return out


def chattering_margin(verdict: dict) -> float:
    """Continuous robustness of "no chattering" (SPEC 11) from :func:`chattering_verdict`.

    The smallest, over signals, windows and figures, of (threshold − value) /
    threshold: > 0 when no figure is flagged, < 0 when the verdict detects
    chattering, |value| how far (the sign-change figure counts only with its
    total-variation gate, so its margin is the larger of the two). ``1.0`` when
    the run has no window to judge (it ended before the windows start).

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.sim.metrics import chattering_margin, chattering_verdict
    >>> t = np.arange(0.0, 100.0 + 0.025, 0.05)
    >>> de = 0.2 + 1e-3 * np.sin(0.1 * t)
    >>> round(chattering_margin(chattering_verdict(t, {"delta_e": de})), 3)
    0.986
    >>> de[1500] += np.radians(1.0)            # one 1 deg step: twice the 0.5 deg jump
    >>> round(chattering_margin(chattering_verdict(t, {"delta_e": de})), 3)
    -1.0
    """
    margins = [m for name, sig in verdict["signals"].items()
               for fig in sig["windows"].values()
               for m in _figure_margins(fig, verdict["thresholds"][name])]
    return float(min(margins)) if margins else 1.0


def envelope_margin(result) -> float:
    """Continuous robustness of "stays in the envelope" (SPEC 11) of a run.

    A run that reached its horizon: the smallest, over the output samples and
    the five bounds of :func:`hfvctl.model.envelope.margins`, of the margin the
    vehicle kept as a fraction of the margin it was asked to keep: for V and h
    the margin of the reference (``V_ref``, ``h_ref``; the initial trim when
    the loop has no such output), for |α| the margin at the initial trim. 1
    for a vehicle that follows its references at its trim α, near 0 for one
    that nearly left. Normalising by the reference keeps a commanded climb from
    counting as lost margin: with the trim as the yardstick every run of the
    paper's manoeuvre would score ≈ 0.959 (the h_ref step to 85 000 ft + 4 700
    ft eats 4 % of the h_max margin), whatever its dynamics.

    A run that left the envelope (or whose solver failed) at t_d of a horizon
    T: −max((T − t_d) / T, 1e-3), in [−1, −0.001], the earlier the more
    negative; a run with no trim: −1.

    Examples
    --------
    >>> from hfvctl.sim.metrics import envelope_margin
    >>> from hfvctl.sim.scenarios import Scenario, run
    >>> 0.9 < envelope_margin(run(Scenario(t_final=5.0))) <= 1.0
    True
    """
    from hfvctl.model.envelope import margins

    sc = result.scenario
    if result.status == "no_trim" or result.t.size == 0:
        return -1.0
    if result.status != "ok":
        t_d = result.diverged_at if result.diverged_at is not None else float(result.t[-1])
        return -max((sc.t_final - t_d) / sc.t_final, 1e-3)
    x = result.states
    idx = sc.envelope.indices(result.state_labels)
    bounds = sc.envelope.bounds()
    kept = np.array(margins(x, *idx, bounds))  # (5, samples): |α|, V low, V high, h low, h high
    asked = np.repeat(kept[:, :1], x.shape[1], axis=1)
    alpha_max, V_min, V_max, h_min, h_max = bounds
    labels = result.output_labels
    if "V_ref" in labels:
        V_ref = result["V_ref"]
        asked[1], asked[2] = V_ref - V_min, V_max - V_ref
    if "h_ref" in labels:
        h_ref = result["h_ref"]
        asked[3], asked[4] = h_ref - h_min, h_max - h_ref
    if not np.all(asked > 0.0):  # trim or reference outside the envelope: nothing to keep
        return -1.0
    return float(np.min(kept / asked))


def chattering_verdict(t, signals: dict, start: float = BURST_START,
                       width: float = BURST_WIDTH, thresholds: dict | None = None) -> dict:
    """Does a run chatter or burst? SPEC 10, over :func:`burst_windows`.

    Parameters
    ----------
    t : array_like
        Output grid [s].
    signals : dict
        ``{name: samples}``, names among :data:`CHATTER_SIGNALS` (or the keys of
        ``thresholds``).
    start, width : float
        First window start and window width [s].
    thresholds : dict, optional
        Per-signal thresholds, default :data:`CHATTER_THRESHOLDS`.

    Returns
    -------
    dict
        ``detected`` (any figure above its threshold in any window, any signal),
        ``reason`` (the first flagged window of each flagged signal, ``"none"``
        otherwise), ``flags`` (every flagged figure: signal, window, figure,
        value, threshold, text), ``windows``, ``thresholds`` and ``signals``:
        ``{name: {"totals": figures over [start, end], "windows": {"20-70": figures}}}``
        with the four figures of :func:`burst_metrics`. JSON-ready.

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.sim.metrics import chattering_verdict
    >>> t = np.arange(0.0, 100.0 + 0.025, 0.05)
    >>> de = 0.2 + 1e-3 * np.sin(0.1 * t)
    >>> de[1500] += 0.05                      # one spike at t = 75 s
    >>> v = chattering_verdict(t, {"delta_e": de})
    >>> v["detected"], v["reason"]
    (True, 'delta_e: 2 jumps > 0.5 deg in [70, 100] s, largest 2.86 deg')
    """
    t = np.asarray(t, float)
    thresholds = CHATTER_THRESHOLDS if thresholds is None else thresholds
    unknown = sorted(set(signals) - set(thresholds))
    if unknown:
        raise ValueError(f"no chattering thresholds for signal(s) {', '.join(unknown)}; "
                         f"expected {', '.join(thresholds)}")
    t_end = float(t[-1]) if t.size else start
    windows = burst_windows(t_end, start, width)
    out: dict = {"detected": False, "reason": "none", "flags": [], "start": float(start),
                 "width": float(width), "windows": [[a, b] for a, b in windows],
                 "thresholds": {n: dict(thresholds[n]) for n in signals}, "signals": {}}
    reasons = []
    for name, u in signals.items():
        thr = thresholds[name]
        per_window, flagged = {}, []
        for w in windows:
            fig = burst_metrics(t, u, w, thr["jump"])
            per_window[f"{w[0]:g}-{w[1]:g}"] = fig
            flagged += _flags(name, fig, thr, w)
        totals = (burst_metrics(t, u, (start, t_end), thr["jump"]) if windows else
                  {"sign_changes_per_s": math.nan, "total_variation_per_s": math.nan,
                   "jumps": 0, "max_jump": math.nan})
        out["signals"][name] = {"totals": totals, "windows": per_window}
        if flagged:
            n_win = len({tuple(f["window"]) for f in flagged})
            more = f" (flagged in {n_win} of {len(windows)} windows)" if n_win > 1 else ""
            reasons.append(flagged[0]["text"] + more)
        out["flags"] += flagged
    if reasons:
        out["detected"], out["reason"] = True, "; ".join(reasons)
    return out


def compute_metrics(result, sample_times=SAMPLE_TIMES, after: float = 20.0,
                    window: float = 50.0, chatter_window: float = 50.0,
                    burst_width: float = BURST_WIDTH) -> dict:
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
        Length of the final interval where the rate sign changes and RMS of
        ``m["chattering"][signal]`` are measured [s].
    burst_width : float
        Width of the SPEC 10 windows, which start at ``after`` [s].

    Notes
    -----
    ``m["bursts"]`` holds the SPEC 10 figures (:func:`chattering_verdict`:
    windows, per-signal totals and per-window figures, flags, thresholds) and
    ``m["chattering"]["detected"]``, ``m["chattering"]["reason"]`` its verdict.
    """
    t = result.t
    m: dict = {"status": result.status, "message": result.message,
               "t_end": float(t[-1]) if t.size else 0.0,
               "diverged_at": result.diverged_at, "diverged_signal": result.diverged_signal,
               "backend": result.backend, "wall_time_s": result.wall_time,
               "controller": getattr(result.scenario, "controller_name", None),
               "solver": {"method": result.scenario.solver.method,
                          "rtol": result.scenario.solver.rtol, **result.solver_stats},
               # a result without states (a user's stand-in) has no envelope to measure
               "envelope_margin": envelope_margin(result) if hasattr(result, "states")
               else None}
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
    try:  # AATC / CATC have adaptive estimates; a block of your own need not
        m["Nhat_final"] = {s: float(result[f"Nhat_{s}"][-1])
                           for s in ("V", "h", "gamma", "theta", "Q")}
    except KeyError:
        pass
    a = max(t[0], t[-1] - chatter_window)
    m["chattering"] = {"window": [float(a), float(t[-1])]}
    for name in ("delta_e_cmd", "Phi_cmd", "delta_e", "Phi"):
        changes, rms = chattering(t, result[name], (a, t[-1]))
        m["chattering"][name] = {"sign_changes_per_s": changes, "rate_rms": rms}
    verdict = chattering_verdict(t, {n: result[n] for n in CHATTER_SIGNALS}, after, burst_width)
    m["chattering"]["margin"] = chattering_margin(verdict)
    m["chattering"]["detected"] = verdict.pop("detected")
    m["chattering"]["reason"] = verdict.pop("reason")
    m["bursts"] = verdict
    return m
