"""Figures like the paper's: Fig. 1 (actuator curves) and Figs. 3-6 analogues.

Computing is separate from plotting: :func:`fig1_curves` returns data;
every ``plot_*`` function draws on the ``ax`` it is given and returns what
it drew; ``figure_*`` functions lay out whole figures from those.
Angles are plotted in degrees (the axis labels say so).

Examples
--------
>>> import matplotlib
>>> matplotlib.use("Agg")
>>> from hfvctl.studies.figures import figure_actuators
>>> fig = figure_actuators()
>>> len(fig.axes)
2
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy.integrate import solve_ivp

from hfvctl._io import atomic_write
from hfvctl.blocks.actuators import (
    FIG1_BOUC_WEN,
    FIG1_DEADZONE,
    BoucWenParams,
    DeadZoneParams,
    bouc_wen_ell_rate,
    bouc_wen_output,
    deadzone,
)

__all__ = ["fig1_curves", "plot_deadzone", "plot_hysteresis", "figure_actuators",
           "plot_signal", "figure_tracking", "figure_states_controls", "figure_error_summary",
           "save_figure", "CONTROLLER_STYLE", "error_bands", "plot_error_band", "plot_cdf",
           "plot_burst_correlations", "figure_campaign", "figure_sweep"]

#: Line style of each controller in comparison figures.
CONTROLLER_STYLE = {"aatc": dict(color="C0", lw=1.4, label="AATC"),
                    "catc": dict(color="C3", lw=1.1, ls="--", label="CATC")}
_DEG = 180.0 / np.pi


def fig1_curves(deadzone_params: DeadZoneParams = FIG1_DEADZONE,
                bouc_wen: BoucWenParams = FIG1_BOUC_WEN, amplitude: float = 4.0,
                frequency: float = 2.0, periods: float = 2.0, n: int = 2001) -> dict:
    """Input–output curves of Fig. 1: u(t) = A sin(ω t) through both models.

    u̇ is known analytically, so ℓ̇ = u̇ − c|u̇||ℓ|^(n−1)ℓ − ω u̇|ℓ|^n is
    integrated directly from ℓ(0) = 0 (no servo).
    Returns ``{"t", "u", "deadzone", "ell", "hysteresis"}``.
    """
    t = np.linspace(0.0, periods * 2 * np.pi / frequency, n)
    u = amplitude * np.sin(frequency * t)
    bw = bouc_wen

    def rhs(tt, ell):
        u_dot = amplitude * frequency * np.cos(frequency * tt)
        return bouc_wen_ell_rate(u_dot, ell, bw.c, bw.omega, bw.n)

    sol = solve_ivp(rhs, (t[0], t[-1]), [0.0], t_eval=t, rtol=1e-10, atol=1e-12)
    ell = sol.y[0]
    dz = deadzone_params
    return {"t": t, "u": u,
            "deadzone": deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l),
            "ell": ell, "hysteresis": bouc_wen_output(u, ell, bw.a, bw.b)}


def plot_deadzone(ax, curves: dict):
    """Dead-zone v(u) and the line v = u; returns the lines."""
    u = curves["u"]
    return [ax.plot(u, curves["deadzone"], color="C0", label="dead-zone v(u)")[0],
            ax.plot(u, u, color="0.6", lw=0.8, ls=":", label="v = u")[0]]


def plot_hysteresis(ax, curves: dict):
    """Bouc–Wen v(u) loop; returns the lines."""
    u = curves["u"]
    return [ax.plot(u, curves["hysteresis"], color="C1", label="Bouc–Wen v(u)")[0],
            ax.plot(u, u, color="0.6", lw=0.8, ls=":", label="v = u")[0]]


def figure_actuators(curves: dict | None = None):
    """Fig. 1: dead-zone and hysteresis input–output curves (paper's parameters)."""
    curves = fig1_curves() if curves is None else curves
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.8), constrained_layout=True)
    plot_deadzone(a1, curves)
    plot_hysteresis(a2, curves)
    a1.set_title("Dead-zone, Eq. (3)")
    a2.set_title("Bouc–Wen hysteresis, Eq. (4)")
    for ax in (a1, a2):
        ax.set_xlabel("u")
        ax.set_ylabel("v(u)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    return fig


def plot_signal(ax, results: dict, name: str, scale: float = 1.0, reference: str | None = None,
                absolute: bool = False):
    """Plot signal ``name`` of each result in ``{controller: SimulationResult}``.

    ``reference`` adds that signal (from the first result) as a thin black
    line; ``absolute`` plots |signal| (for log axes). Returns the lines.
    """
    lines = []
    for controller, res in results.items():
        y = res[name] * scale
        style = CONTROLLER_STYLE.get(controller, dict(label=controller))
        lines.append(ax.plot(res.t, np.abs(y) if absolute else y, **style)[0])
    if reference is not None and results:
        res = next(iter(results.values()))
        lines.append(ax.plot(res.t, res[reference] * scale, color="k", lw=0.8, ls=":",
                             label=reference)[0])
    ax.grid(alpha=0.3)
    return lines


def _grid(rows: int, cols: int, title: str):
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.6 * rows), sharex=True,
                             constrained_layout=True)
    fig.suptitle(title)
    return fig, np.atleast_1d(axes).ravel()


def figure_tracking(results: dict, case: str):
    """Figs. 3/5 analogue: V, h with references, their errors, γ, θ, α."""
    fig, ax = _grid(4, 2, f"Tracking and attitude — {case} actuators")
    panels = [("V", 1.0, "V_ref", "V [ft/s]"), ("h", 1.0, "h_ref", "h [ft]"),
              ("e_V", 1.0, None, "e_V [ft/s]"), ("e_h", 1.0, None, "e_h [ft]"),
              ("gamma", _DEG, None, "γ [deg]"), ("theta", _DEG, None, "θ [deg]"),
              ("alpha", _DEG, None, "α [deg]")]
    for a, (name, scale, ref, label) in zip(ax, panels):
        plot_signal(a, results, name, scale, ref)
        a.set_ylabel(label)
    ax[0].legend(fontsize=8)
    plot_signal(ax[7], results, "e_V", absolute=True)
    ax[7].set_yscale("log")
    ax[7].set_ylabel("|e_V| [ft/s] (log)")
    for a in ax[-2:]:
        a.set_xlabel("t [s]")
    return fig


def figure_states_controls(results: dict, case: str):
    """Figs. 4/6 analogue: flexible states, Φ and δe, and the N̂ estimates."""
    fig, ax = _grid(3, 2, f"Flexible states, controls and estimates — {case} actuators")
    panels = [("eta1", 1.0, "η1 [ft·slug^0.5/ft]"), ("eta2", 1.0, "η2 [ft·slug^0.5/ft]"),
              ("Phi", 1.0, "Φ (delivered) [-]"), ("delta_e", _DEG, "δe (delivered) [deg]")]
    for a, (name, scale, label) in zip(ax, panels):
        plot_signal(a, results, name, scale)
        a.set_ylabel(label)
    ax[0].legend(fontsize=8)
    for a, names in ((ax[4], ("Nhat_V", "Nhat_h")), (ax[5], ("Nhat_gamma", "Nhat_theta",
                                                               "Nhat_Q"))):
        for k, nm in enumerate(names):
            for controller, res in results.items():
                # a block of your own keeps its states under its name (controller_*); a law
                # without adaptive estimates (the LQR) has none to draw
                label = next((n for n in (nm, f"controller_{nm}") if n in res.state_labels),
                             None)
                if label is None:
                    continue
                style = dict(CONTROLLER_STYLE.get(controller, {}))
                style.update(color=f"C{k}", label=f"{nm} {controller.upper()}")
                a.plot(res.t, res[label], **style)
        a.set_ylabel("N̂")
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
        a.set_xlabel("t [s]")
    return fig


def figure_error_summary(results: dict):
    """``|e_V|`` and ``|e_h|`` on log axes for every case and controller.

    ``results`` is ``{case: {controller: SimulationResult}}``. Accurate
    tracking shows as an error that keeps falling on the log axis.
    """
    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 5.6),
                             sharex=True, sharey="row", constrained_layout=True, squeeze=False)
    for j, (case, by_ctrl) in enumerate(results.items()):
        for i, (name, unit) in enumerate((("e_V", "ft/s"), ("e_h", "ft"))):
            ax = axes[i, j]
            plot_signal(ax, by_ctrl, name, absolute=True)
            ax.set_yscale("log")
            ax.set_title(f"{case}: |{name}|")
            if j == 0:
                ax.set_ylabel(f"|{name}| [{unit}]")
            if i == 1:
                ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Tracking error magnitude (log): AATC vs CATC")
    return fig


def error_bands(records: list[dict], case: str, controller: str, signal: str):
    """``(t, p5, p50, p95)`` of ``abs_e_V`` or ``abs_e_h`` over a campaign's finished runs.

    Uses the 1 Hz histories of the records (:func:`hfvctl.studies.campaign.run_record`);
    runs that stopped early are left out (they are counted in the summary).
    """
    hs = [r["history"] for r in records
          if r["row"]["case"] == case and r["row"]["controller"] == controller
          and r["row"]["status"] == "ok" and r["history"]]
    if not hs:
        return None
    n = min(len(h["t"]) for h in hs)
    values = np.array([h[signal][:n] for h in hs])
    p5, p50, p95 = np.quantile(values, [0.05, 0.5, 0.95], axis=0)
    return np.asarray(hs[0]["t"][:n]), p5, p50, p95


def plot_error_band(ax, records: list[dict], case: str, signal: str,
                    controllers=("aatc", "catc")):
    """Median and 5-95 % band of ``|e|(t)`` per controller, log axis."""
    for k in controllers:
        band = error_bands(records, case, k, signal)
        if band is None:
            continue
        t, p5, p50, p95 = band
        # every error starts at exactly zero: keep the log axis readable (and a horizon
        # under 1 s keeps its second half, not nothing: an empty log axis cannot be drawn)
        keep = t >= min(1.0, 0.5 * float(t[-1]))
        t, p5, p50, p95 = t[keep], p5[keep], p50[keep], p95[keep]
        style = CONTROLLER_STYLE.get(k, dict(label=k.upper()))
        ax.fill_between(t, np.maximum(p5, 1e-12), np.maximum(p95, 1e-12), alpha=0.25,
                        color=style.get("color"))
        ax.plot(t, np.maximum(p50, 1e-12), **style)
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    return ax


def plot_cdf(ax, rows: list[dict], case: str, key: str = "e_V_final",
             controllers=("aatc", "catc")):
    """Empirical CDF of |``key``| per controller over the ok runs (log x axis)."""
    for k in controllers:
        v = np.sort([abs(r[key]) for r in rows if r["case"] == case and r["controller"] == k
                     and r["status"] == "ok"])
        if v.size:
            ax.step(np.maximum(v, 1e-12), np.arange(1, v.size + 1) / v.size, where="post",
                    **CONTROLLER_STYLE.get(k, dict(label=k.upper())))
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    return ax


def plot_burst_correlations(ax, correlations: list[tuple[str, float]]):
    """Horizontal bars: Spearman correlation of each dispersed parameter with δe_cmd jumps."""
    if not correlations:
        ax.text(0.5, 0.5, "no bursts: nothing to correlate", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return ax
    names = [c[0].removeprefix("param.") for c in correlations][::-1]
    ax.barh(names, [c[1] for c in correlations][::-1], color="C2")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlim(-1, 1)
    ax.set_xlabel("Spearman ρ with δe_cmd jumps (AATC)")
    return ax


def figure_campaign(rows: list[dict], records: list[dict], n_samples: int | None = None,
                    shown: int | None = None):
    """A campaign on one page: per case, |e_V|(t) and |e_h|(t) bands, the CDF of |e_V(T)|,
    and the parameters most correlated with bursts.

    ``rows`` and ``records`` may be a subset (the first ``shown`` of
    ``n_samples`` truth samples, :data:`hfvctl.studies.campaign.HISTORY_RUNS`): the
    title says so."""
    from hfvctl.studies.campaign import burst_correlations

    cases = sorted({r["case"] for r in rows})
    fig, axes = plt.subplots(len(cases), 4, figsize=(17, 3.6 * len(cases)),
                             constrained_layout=True, squeeze=False)
    for i, case in enumerate(cases):
        plot_error_band(axes[i, 0], records, case, "abs_e_V")
        axes[i, 0].set_title(f"{case}: |e_V| median, 5-95 %")
        axes[i, 0].set_ylabel("|e_V| [ft/s]")
        plot_error_band(axes[i, 1], records, case, "abs_e_h")
        axes[i, 1].set_title(f"{case}: |e_h| median, 5-95 %")
        axes[i, 1].set_ylabel("|e_h| [ft]")
        plot_cdf(axes[i, 2], rows, case)
        axes[i, 2].set_title(f"{case}: CDF of |e_V(T)|")
        axes[i, 2].set_xlabel("|e_V(T)| [ft/s]")
        plot_burst_correlations(axes[i, 3], burst_correlations(
            [r for r in rows if r["case"] == case]))
        axes[i, 3].set_title(f"{case}: what bursts correlate with")
        for a in axes[i, :2]:
            a.set_xlabel("t [s]")
        axes[i, 0].legend(fontsize=8)
    n = len({r["run"] for r in rows}) if n_samples is None else n_samples
    part = f" (the first {shown} shown)" if shown is not None and shown < n else ""
    fig.suptitle(f"Campaign: {n} truth samples{part}")
    return fig


def figure_sweep(levels: dict[str, float], summaries: dict[str, dict]):
    """Fraction of runs with accurate velocity tracking vs dispersion level, per case/controller."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    keys = sorted({k for s in summaries.values() for k in s})
    order = sorted(levels, key=levels.get)
    for key in keys:
        x = [levels[n] for n in order if key in summaries[n]]
        y = [summaries[n][key]["pct_accurate_velocity"] for n in order if key in summaries[n]]
        ctrl = key.split("/")[1]
        style = dict(CONTROLLER_STYLE.get(ctrl, {}))
        style["label"] = key
        ax.plot(x, y, marker="o", **style)
    ax.set_xlabel("dispersion level L [%]")
    ax.set_ylabel("runs with accurate velocity tracking [%]")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def plot_convergence(ax, objective, label: str, **style) -> None:
    """The smallest robustness found after each evaluation (a search's convergence)."""
    rho = np.minimum.accumulate(np.asarray(objective, dtype=float))
    ax.step(np.arange(1, rho.size + 1), rho, where="post", label=label, **style)


def figure_worstcase(result, monte_carlo=None):
    """Worst robustness against evaluations, beside a Monte Carlo of the same budget; the
    robustness of each evaluation as dots. ``result``, ``monte_carlo``:
    :class:`hfvctl.studies.worstcase.SearchResult`."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    n = len(result.rows)
    ax.plot(np.arange(1, n + 1), result.objective, ".", color="C0", alpha=0.35, ms=4)
    plot_convergence(ax, result.objective, f"search ({result.spec.optimiser})", color="C0",
                     lw=2)
    if monte_carlo is not None:
        ax.plot(np.arange(1, len(monte_carlo.rows) + 1), monte_carlo.objective, ".",
                color="C1", alpha=0.35, ms=4)
        plot_convergence(ax, monte_carlo.objective, "Monte Carlo", color="C1", lw=2)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("evaluations")
    ax.set_ylabel("robustness ρ (min over requirements)")
    ax.set_title("; ".join(result.spec.requirements), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def plot_tune_violation(ax, history: list[dict]) -> None:
    """Each candidate's violation (mean log(1 + max(0, −ρ)) over the models; 0: feasible)
    and the smallest so far. ``history``: :meth:`hfvctl.studies.tune.TuneResult.history`."""
    v = np.array([h["violation"] for h in history])
    k = np.arange(1, v.size + 1)
    ax.plot(k, v, ".", color="C3", alpha=0.5, ms=4)
    ax.step(k, np.minimum.accumulate(v), where="post", color="C3", lw=2, label="smallest")
    ax.set_ylabel("violation")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def plot_tune_objective(ax, history: list[dict], maximize: bool, label: str) -> None:
    """The objective of each feasible candidate and the best so far."""
    k = np.arange(1, len(history) + 1)
    obj = np.array([h["objective"] if h["feasible"] else np.nan for h in history], float)
    ax.plot(k, obj, ".", color="C0", alpha=0.5, ms=4)
    best = np.fmax.accumulate(obj) if maximize else np.fmin.accumulate(obj)
    ax.step(k, best, where="post", color="C0", lw=2, label="best feasible")
    ax.set_ylabel(label, fontsize=8)
    ax.set_xlabel("candidates")
    ax.grid(alpha=0.3)
    if np.isfinite(obj).any():
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no feasible candidate", transform=ax.transAxes, ha="center")


def figure_tune(result):
    """Convergence of a tune (:class:`hfvctl.studies.tune.TuneResult`): violation, then the
    objective of the feasible candidates."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True, constrained_layout=True)
    history = result.history()
    plot_tune_violation(a, history)
    obj = result.spec.objective_spec
    plot_tune_objective(b, history, obj.maximize, obj.text)
    a.set_title(f"tune of {result.spec.label}: {len(history)} candidates × "
                f"{result.spec.n_models} models", fontsize=9)
    return fig


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` atomically (temporary file, then rename) and close it."""
    path = Path(path)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:] or "png"))
    plt.close(fig)
    return path
