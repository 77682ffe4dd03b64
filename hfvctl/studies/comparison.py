"""The paper's comparison: every case × controller, run and summarised.

Examples
--------
>>> from hfvctl.studies.comparison import comparison_scenarios
>>> [s.label() for s in comparison_scenarios(cases=("ideal",))]
['ideal/aatc/tuned', 'ideal/catc/tuned']
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from hfvctl.blocks.actuators import ACTUATOR_CASES
from hfvctl.blocks.controllers import CONTROLLERS, ControllerParams
from hfvctl.sim.metrics import compute_metrics
from hfvctl.sim.scenarios import Scenario, SimulationResult, SolverSettings, run
from hfvctl.studies.executor import Executor

__all__ = ["comparison_scenarios", "run_many", "run_comparison", "comparison_metrics",
           "comparison_table", "conclusions"]


def comparison_scenarios(cases: Sequence[str] = ACTUATOR_CASES,
                         controllers: Sequence[str] = CONTROLLERS,
                         preset: str | ControllerParams = "tuned",
                         t_final: float = 200.0, solver: SolverSettings | None = None,
                         **fields) -> list[Scenario]:
    """One :class:`Scenario` per (case, controller), in that order.

    ``preset`` is a name or a design used as a preset (CATC: ``catc()`` of it).
    """
    solver = SolverSettings() if solver is None else solver
    return [Scenario(case=c, controller=k, preset=preset, t_final=t_final, solver=solver,
                     **fields) for c in cases for k in controllers]


def _run_indexed(backend: str, task: tuple[int, Scenario]) -> tuple[int, SimulationResult]:
    k, scenario = task
    return k, run(scenario, backend=backend)


def run_many(scenarios: Sequence[Scenario], backend: str = "compiled", jobs: int = 1,
             on_done: Callable[[int, int, SimulationResult], None] | None = None
             ) -> list[SimulationResult]:
    """Run scenarios, ``jobs`` at a time in worker processes (the studies' one
    :class:`~hfvctl.studies.executor.Executor`); results in input order.

    ``on_done(k, n, result)`` is called as each run finishes (progress).
    Ctrl-C (a run that reports ``interrupted``, or the signal in this
    process) stops the workers at once and raises ``KeyboardInterrupt``.
    """
    if int(jobs) < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs!r}")
    results: list[SimulationResult | None] = [None] * len(scenarios)
    done = 0

    def take(record: tuple[int, SimulationResult]) -> None:
        nonlocal done
        k, res = record
        if res.status == "interrupted":
            raise KeyboardInterrupt
        results[k] = res
        done += 1
        if on_done:
            on_done(done, len(scenarios), res)

    with Executor(min(int(jobs), max(1, len(scenarios)))) as executor:
        executor.run(_run_indexed, backend, list(enumerate(scenarios)), take)
    return results


def run_comparison(cases: Sequence[str] = ACTUATOR_CASES,
                   controllers: Sequence[str] = CONTROLLERS,
                   preset: str | ControllerParams = "tuned",
                   t_final: float = 200.0, solver: SolverSettings | None = None,
                   backend: str = "compiled", jobs: int = 1, on_done=None, **fields
                   ) -> dict[str, dict[str, SimulationResult]]:
    """Run the comparison; ``{case: {controller: SimulationResult}}``."""
    scenarios = comparison_scenarios(cases, controllers, preset, t_final, solver, **fields)
    flat = run_many(scenarios, backend, jobs, on_done)
    out: dict[str, dict[str, SimulationResult]] = {}
    for s, r in zip(scenarios, flat):
        out.setdefault(s.case, {})[s.controller] = r
    return out


def comparison_metrics(results: dict[str, dict[str, SimulationResult]]) -> dict:
    """``{case: {controller: metrics}}`` (:func:`hfvctl.sim.metrics.compute_metrics`)."""
    return {case: {k: compute_metrics(r) for k, r in by.items()} for case, by in results.items()}


def _fmt(v, spec=".3g"):
    return "—" if v is None else format(v, spec)


def comparison_table(metrics: dict) -> str:
    """A plain-text table of the headline numbers of a comparison."""
    head = (f"{'case':<11}{'ctrl':<6}{'status':<9}{'|e_V(100)|':>11}{'|e_V(200)|':>11}"
            f"{'ratio':>8}{'|e_h(200)|':>11}{'max|e_h|>20s':>13}{'dδe flips/s':>12}"
            f"{'wall s':>8}")
    lines = [head, "-" * len(head)]
    for case, by in metrics.items():
        for k, m in by.items():
            k = k if len(k) <= 5 else k[:4] + "…"
            eV = m.get("e_V", {}).get("at", {})
            eh = m.get("e_h", {}).get("at", {})
            ratio = None
            if k == "catc" and "aatc" in by:
                a = by["aatc"].get("e_V", {}).get("at", {}).get("200")
                b = eV.get("200")
                if a not in (None, 0.0) and b is not None:
                    ratio = abs(b) / abs(a)
            chat = m.get("chattering", {}).get("delta_e_cmd", {}).get("sign_changes_per_s")
            lines.append(
                f"{case:<11}{k:<6}{m['status']:<9}"
                f"{_fmt(abs(eV['100']) if eV.get('100') is not None else None):>11}"
                f"{_fmt(abs(eV['200']) if eV.get('200') is not None else None):>11}"
                f"{_fmt(ratio, '.0f') + ('×' if ratio else ''):>8}"
                f"{_fmt(abs(eh['200']) if eh.get('200') is not None else None):>11}"
                f"{_fmt(m.get('e_h', {}).get('max_abs_after')):>13}{_fmt(chat):>12}"
                f"{m['wall_time_s']:>8.1f}")
    return "\n".join(lines)


def conclusions(metrics: dict) -> list[str]:
    """Plain-words conclusions that follow from the numbers in ``metrics``.

    Every sentence is decided by a measured comparison (no text typed in
    advance of the numbers): whether e_V keeps shrinking under AATC and by
    how much it beats CATC at the end, and whether e_h does the same.
    """
    out = []
    for case, by in metrics.items():
        a, c = by.get("aatc"), by.get("catc")
        if a is None or c is None:
            continue
        if a["status"] != "ok" or c["status"] != "ok":
            out.append(f"{case}: not every run finished ({a['status']}, {c['status']}).")
            continue
        rms_a = a["e_V"]["rms"]
        keys = list(rms_a)
        shrinking = len(keys) >= 2 and rms_a[keys[-1]] < 0.1 * rms_a[keys[1]]
        eVa, eVc = abs(a["e_V"]["final"]), abs(c["e_V"]["final"])
        eha, ehc = abs(a["e_h"]["final"]), abs(c["e_h"]["final"])
        v_text = ("velocity error keeps shrinking (accurate tracking)" if shrinking
                  else "velocity error does not keep shrinking")
        out.append(f"{case}: AATC's {v_text}: |e_V| = {eVa:.2g} ft/s at the end, "
                   f"{_relative(eVa, eVc)} CATC's {eVc:.2g} ft/s; the altitude error ends at "
                   f"{eha:.3g} ft, {_relative(eha, ehc)} CATC's {ehc:.3g} ft.")
    return out


def _relative(a: float, c: float) -> str:
    """How ``a`` compares with ``c`` in words that carry the ratio: ``"5.3× below"``,
    ``"2.1× above"``, or ``"within 25 % of"``."""
    if a == c or (c > 0 and 0.8 <= a / c <= 1.25):
        return "within 25 % of"
    if a < c:
        return "far below" if a == 0 else f"{_times(c / a)} below"
    return "far above" if c == 0 else f"{_times(a / c)} above"


def _times(r: float) -> str:
    return f"{r:.0f}×" if r >= 10 else f"{r:.2g}×"
