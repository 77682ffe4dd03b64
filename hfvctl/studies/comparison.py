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
from hfvctl.studies.executor import imap_unordered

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


def _run_one(args):
    scenario, backend = args
    return run(scenario, backend=backend)


def run_many(scenarios: Sequence[Scenario], backend: str = "compiled", jobs: int = 1,
             on_done: Callable[[int, int, SimulationResult], None] | None = None
             ) -> list[SimulationResult]:
    """Run scenarios, ``jobs`` at a time in worker processes; results in input order.

    ``on_done(k, n, result)`` is called as each run finishes (progress).
    Ctrl-C (a run that reports ``interrupted``, or the signal in this
    process) stops the workers at once and raises ``KeyboardInterrupt``.
    """
    if int(jobs) < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs!r}")
    results: list[SimulationResult | None] = [None] * len(scenarios)
    done = 0

    def take(k, res):
        nonlocal done
        if res.status == "interrupted":
            raise KeyboardInterrupt
        results[k] = res
        done += 1
        if on_done:
            on_done(done, len(scenarios), res)

    if jobs == 1 or len(scenarios) == 1:
        for k, s in enumerate(scenarios):
            take(k, run(s, backend=backend))
        return results
    done_runs = imap_unordered(_indexed, enumerate((s, backend) for s in scenarios),
                               jobs)
    try:
        for k, res in done_runs:
            take(k, res)
    finally:
        done_runs.close()  # stops the workers if a run was interrupted
    return results


def _indexed(item):
    k, args = item
    return k, _run_one(args)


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
        v_ratio = eVc / eVa if eVa > 0 else float("inf")
        h_ratio = ehc / eha if eha > 0 else float("inf")
        v_text = ("velocity error keeps shrinking (accurate tracking)" if shrinking
                  else "velocity error does not keep shrinking")
        h_text = ("altitude error is also far below CATC's" if h_ratio >= 20
                  else f"altitude error stays bounded at {eha:.3g} ft, "
                       f"{'close to' if 0.2 < h_ratio < 5 else 'unlike'} CATC's {ehc:.3g} ft")
        out.append(f"{case}: AATC's {v_text}: |e_V| = {eVa:.2g} ft/s at the end, "
                   f"{v_ratio:.0f}× below CATC's {eVc:.2g} ft/s; the {h_text}.")
    return out
