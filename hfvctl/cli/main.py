"""Command-line interface: ``hfvctl <command> ...``.

The CLI only parses arguments and does file I/O; every number comes from the
library. Exit status: 0 success, 2 bad input (one line on stderr), 3 a
simulation that diverged (one line "diverged at t = … s (…)" on stderr; the
time histories up to that point are still written).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from hfvctl.cli.options import (
    EXIT_BAD_INPUT,
    EXIT_DIVERGED,
    EXIT_INTERRUPTED,
    _actuator_blocks,
    _actuator_overrides,
    _controller_kwargs,
    _design_params,
    _disturbances,
    _dumps,
    _finite_float,
    _params,
    _positive_float,
    _preset,
    _progress_printer,
    _solver,
    _write_json,
    add_controller_kwarg,
)

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too)
        self.exit(EXIT_BAD_INPUT, f"hfvctl: error: {message}\n")


# ---------------------------------------------------------------- commands

def cmd_trim(args) -> int:
    from hfvctl.model.trim import trim_cruise

    tr = trim_cruise(args.V, args.h, _params(args), math.radians(args.gamma))
    d = tr.as_dict()
    if args.json:
        sys.stdout.write(_dumps(d))
        return 0
    print(f"Trim at V = {tr.V:g} ft/s, h = {tr.h:g} ft, gamma = {args.gamma:g} deg")
    print(f"  alpha    = {d['alpha_deg']:.4f} deg")
    print(f"  theta    = {d['theta_deg']:.4f} deg")
    print(f"  Phi      = {d['Phi']:.4f}")
    print(f"  delta_e  = {d['delta_e_deg']:.3f} deg")
    print(f"  eta1     = {d['eta1']:.4f}")
    print(f"  eta2     = {d['eta2']:.4f}")
    print(f"  residual = {d['residual']:.2e}")
    return 0


def _linearization_summary(args) -> dict:
    from hfvctl.model.trim import linearize_cruise, modal_summary, trim_cruise

    tr = trim_cruise(args.V, args.h, _params(args))
    lin = linearize_cruise(trim=tr)
    ms = modal_summary(lin)
    return {
        "V": tr.V, "h": tr.h,
        "modes": [{"label": m.label, "real": m.eigenvalue.real, "imag": m.eigenvalue.imag,
                   "damping": m.damping, "frequency": m.frequency,
                   "dominant_state": m.dominant_state} for m in ms.modes],
        "zeros_delta_e_to_h": [[z.real, z.imag] for z in ms.zeros_de_h],
        "zeros_Phi_delta_e_to_V_h": [[z.real, z.imag] for z in ms.zeros_mimo],
        "A": lin.A, "B": lin.B, "states": list(lin.state_labels),
        "inputs": list(lin.input_labels),
    }


def _cplx(re, im) -> str:
    return f"{re:+.4f}" if abs(im) < 1e-12 else f"{re:+.4f} {im:+.4f}j"


def cmd_linearize(args) -> int:
    d = _linearization_summary(args)
    if args.json:
        sys.stdout.write(_dumps(d))
        return 0
    print(f"Open-loop modes at V = {d['V']:g} ft/s, h = {d['h']:g} ft (1/s)")
    print(f"  {'mode':<14}{'eigenvalue':>24}{'damping':>10}{'|λ| rad/s':>11}")
    for m in d["modes"]:
        print(f"  {m['label']:<14}{_cplx(m['real'], m['imag']):>24}{m['damping']:>10.4f}"
              f"{m['frequency']:>11.4f}")
    print("Transmission zeros delta_e -> h: "
          + ", ".join(_cplx(*z) for z in d["zeros_delta_e_to_h"]))
    print("Transmission zeros (Phi, delta_e) -> (V, h): "
          + (", ".join(_cplx(*z) for z in d["zeros_Phi_delta_e_to_V_h"]) or "none"))
    return 0


def cmd_filters(args) -> int:
    from hfvctl.blocks.reference import analyze_filter

    a = analyze_filter()
    if args.json:
        sys.stdout.write(_dumps(a.as_dict()))
        return 0
    print("Reference filters V_ref/V_c = h_ref/h_c = wn^2/(s^2 + 2 zeta wn s + wn^2)")
    print("  poles             : " + ", ".join(_cplx(p.real, p.imag) for p in a.poles))
    print(f"  damping           : {a.damping:.4f}")
    print(f"  natural frequency : {a.natural_frequency:.4f} rad/s")
    print(f"  bandwidth (-3 dB) : {a.bandwidth:.5f} rad/s")
    print(f"  DC gain           : {a.dc_gain:.6f}")
    for k in ("RiseTime", "SettlingTime", "Overshoot", "PeakTime"):
        unit = " %" if k == "Overshoot" else " s"
        print(f"  {k:<18}: {a.step_info[k]:.4g}{unit}")
    return 0


def cmd_figure(args) -> int:
    from hfvctl.studies.figures import figure_actuators, save_figure

    out = Path(args.out)
    path = save_figure(figure_actuators(), out / "fig1_actuators.png")
    print(f"wrote {path}")
    return 0


def cmd_preset(args) -> int:
    from hfvctl.blocks.controllers import get_preset, preset_to_toml

    sys.stdout.write(preset_to_toml(get_preset(args.preset, args.controller)))
    return 0


def cmd_stability(args) -> int:
    from hfvctl.loop.stability import (
        SERVO_TAU,
        design_margins,
        integral_stability,
        local_stability,
        stability_report,
    )

    if args.controller is not None:
        return _stability_of_a_loop(args)
    if args.controller_kwarg:
        raise ValueError("--controller-kwarg needs --controller MODULE:FUNCTION (a factory "
                         "of your own)")
    if args.json:
        sys.stdout.write(_dumps(stability_report(args.preset, _params(args))))
        return 0
    ls = local_stability(args.preset, _params(args))
    full = integral_stability(args.preset, _params(args), servo_tau=SERVO_TAU)
    margins = design_margins(args.preset, _params(args), servo_tau=SERVO_TAU)
    print(f"Proportional part of preset '{ls.preset}' (N̂ = 0, c = 0) closed around the plant "
          "at the 7700 ft/s, 85000 ft trim:")
    for row in ls.as_rows():
        print(f"  {_cplx(row['real'], row['imag']):>24}  (dominant: {row['dominant']})")
    if ls.stable:
        print("locally stable: every eigenvalue in the left half plane")
    else:
        fastest = float(np.max(ls.unstable.real))
        print(f"UNSTABLE: {len(ls.unstable)} eigenvalue(s) in the right half plane; "
              f"the fastest grows e-fold every {1.0 / fastest:.3g} s" if fastest > 0 else
              f"UNSTABLE: {len(ls.unstable)} eigenvalue(s) on the imaginary axis")
    print(f"With the integral terms (k_i) and a {SERVO_TAU:g} s servo: "
          f"{'stable' if full.stable else 'UNSTABLE'}, rightmost pole "
          f"{_cplx(full.eigenvalues[0].real, full.eigenvalues[0].imag)}")
    if full.stable:
        _print_margins({loop: m.as_dict() for loop, m in margins.items()})
    return 0


def _print_margins(margins: dict) -> None:
    for loop, m in margins.items():
        lo, hi = m["disk_gain_margin"]
        print(f"  loop broken at {loop:<8} disk margin {m['disk_margin']:.2f} (gain "
              f"{lo:.2f}-{hi:.2f}, phase ±{m['disk_phase_margin_deg']:.1f} deg), phase margin "
              f"{m['phase_margin_deg']:.1f} deg at {m['gain_crossover_rad_s']:.3g} rad/s")


def _stability_of_a_loop(args) -> int:
    """``hfvctl stability --controller NAME``: the closed loop the simulations run,
    linearised at trim (any controller)."""
    from hfvctl.loop.closedloop import ClosedLoopSpec
    from hfvctl.loop.stability import NEUTRAL, SERVO_TAU, closed_loop_report

    spec = ClosedLoopSpec(controller=args.controller, preset=args.preset,
                          params=_params(args), controller_kwargs=_controller_kwargs(args))
    report = closed_loop_report(spec, SERVO_TAU)
    if args.json:
        sys.stdout.write(_dumps(report))
        return 0
    ev = report["eigenvalues"]
    moving = [e for e in ev if abs(e["real"]) > NEUTRAL]
    print(f"Closed loop of {args.controller} linearised at its initial state, the "
          f"{spec.trim.V:g} ft/s, {spec.trim.h:g} ft trim (actuators as {SERVO_TAU:g} s "
          f"lags, commands held): {len(ev)} states; rightmost poles off the axis")
    for e in moving[:6]:
        print(f"  {_cplx(e['real'], e['imag']):>24}")
    if report["unstable"]:
        print(f"UNSTABLE: {report['unstable']} eigenvalue(s) in the right half plane")
        return 0
    neutral = report["neutral"]
    print("stable: every eigenvalue in the left half plane" if not neutral else
          f"no eigenvalue in the right half plane; {neutral} neutral mode(s) (Re = 0: an "
          "integrator or estimate the linearisation leaves at rest)")
    _print_margins(report["margins"])
    return 0


def _csv_text(result) -> str:
    from hfvctl.loop.closedloop import OUTPUT_UNITS

    buf = io.StringIO()
    w = csv.writer(buf)
    names = list(result.output_labels)
    w.writerow(["t [s]"] + [f"{n} [{OUTPUT_UNITS.get(n, '-')}]" for n in names])
    data = np.vstack([result.t, result.outputs]).T
    for row in data:
        w.writerow([f"{v:.10g}" for v in row])
    return buf.getvalue()


def _stem(scenario) -> str:
    return f"{scenario.case}_{scenario.controller_name.replace(':', '.')}"


def _write_run(result, out: Path, figures: bool) -> list[Path]:
    from hfvctl._io import atomic_write_text
    from hfvctl.sim.metrics import compute_metrics
    from hfvctl.studies.figures import figure_states_controls, figure_tracking, save_figure

    out.mkdir(parents=True, exist_ok=True)
    sc = result.scenario
    stem = _stem(sc)
    written = [out / f"{stem}.csv"]
    atomic_write_text(written[0], _csv_text(result))
    if figures and result.t.size > 1:
        by = {sc.controller: result}
        written.append(save_figure(figure_tracking(by, sc.case), out / f"{stem}_tracking.png"))
        written.append(save_figure(figure_states_controls(by, sc.case),
                                   out / f"{stem}_states_controls.png"))
    written.append(_write_json(out / "metrics.json", compute_metrics(result)))
    return written


#: The flag that names each kind of code reference on the command line.
_CODE_FLAGS = {"controller": "--controller", "Phi actuator": "--actuator-phi",
               "delta_e actuator": "--actuator-de"}


def _refuse_code_from_file(scenario, args) -> None:
    """Files are data: a ``MODULE:FUNCTION`` that only the scenario file names is refused.

    Allowed: ``--allow-code``, or the same name given on the command line (the user typed
    it). Raises ``ValueError`` (one line: the file, the name, the flag to pass).
    """
    from hfvctl.sim.scenario_file import code_references

    if args.allow_code:
        return
    typed = {args.controller, args.actuator_phi, args.actuator_de} - {None}
    for what, ref in code_references(scenario):
        if ref not in typed:
            raise ValueError(f"{args.scenario} names code to import ({what} {ref!r}); a file "
                             f"does not make hfvctl run code: pass {_CODE_FLAGS[what]} {ref} "
                             "or --allow-code if you trust it")


def _scenario(args):
    """The run: a ``--scenario`` file (or the defaults), then every flag given on top."""
    import dataclasses

    from hfvctl.sim.scenarios import Scenario

    if args.scenario:
        from hfvctl.sim.scenario_file import load_scenario

        base = load_scenario(args.scenario)
        if args.preset is not None:  # the preset given replaces the file's design too
            base = dataclasses.replace(base, design=None)
    else:
        base = Scenario()
    changes = {f: getattr(args, f) for f in ("case", "controller", "preset", "t_final",
                                             "sample_rate", "V_c", "h_c", "V0", "h0", "seed")
               if getattr(args, f) is not None}
    solver = {k: v for k, v in (("method", args.method), ("rtol", args.rtol)) if v is not None}
    if solver:
        changes["solver"] = dataclasses.replace(base.solver, **solver)
    if args.params:
        changes["params"] = _params(args)
    if args.design_params is not None:
        changes["design_params"] = _design_params(args)
    if args.actuator_params:
        changes["actuator_overrides"] = _actuator_overrides(args)
    if args.disturbance:
        changes["disturbances"] = _disturbances(args)
    blocks = _actuator_blocks(args, base.actuator_blocks)
    if blocks:
        changes["actuator_blocks"] = blocks
    if args.controller_kwarg:
        changes["controller_kwargs"] = _controller_kwargs(args, base.controller_kwargs)
    scenario = dataclasses.replace(base, **changes)
    if args.scenario:
        _refuse_code_from_file(scenario, args)
    return scenario


def _requirements(texts, scenario):
    from hfvctl.studies.campaign import CampaignSpec
    from hfvctl.studies.requirements import parse_requirements

    # the metric names a campaign of this horizon would have in its rows
    columns = CampaignSpec(n=1, controllers=("aatc",), t_final=scenario.t_final).columns()
    return parse_requirements(texts, columns)


def _add_robustness(result, requirements, path: Path) -> None:
    from hfvctl.studies.campaign import result_row

    row, _ = result_row(result)
    m = json.loads(path.read_text())
    m["requirements"] = [{"requirement": r.text, "value": r.value(row),
                          "robustness": r.robustness(row)} for r in requirements]
    m["robustness"] = min(x["robustness"] for x in m["requirements"])
    _write_json(path, m)


def cmd_simulate(args) -> int:
    from hfvctl.sim.scenario_file import save_scenario
    from hfvctl.sim.scenarios import run

    scenario = _scenario(args)
    requirements = _requirements(args.require, scenario) if args.require else ()
    result = run(scenario, backend=args.backend,
                 progress=_progress_printer(scenario.label()))
    if result.status == "no_trim":
        print(f"hfvctl: error: {result.message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    written = _write_run(result, Path(args.out), figures=not args.no_figures)
    if requirements:
        _add_robustness(result, requirements, Path(args.out) / "metrics.json")
    written.append(save_scenario(scenario, Path(args.out) / "scenario.toml"))
    for p in written:
        print(f"wrote {p}")
    if result.status == "interrupted":
        print(result.message, file=sys.stderr)
        return EXIT_INTERRUPTED
    if not result.ok:
        print(result.message, file=sys.stderr)
        return EXIT_DIVERGED
    m = json.loads(Path(args.out, "metrics.json").read_text())
    print(f"{scenario.label()}: e_V(t_final) = {m['e_V']['final']:.3g} ft/s, "
          f"e_h(t_final) = {m['e_h']['final']:.3g} ft, wall {result.wall_time:.1f} s")
    return 0


def _comparison(args, out: Path):
    from hfvctl.studies.comparison import (
        comparison_metrics,
        comparison_table,
        conclusions,
        run_comparison,
    )
    from hfvctl.studies.figures import (
        figure_error_summary,
        figure_states_controls,
        figure_tracking,
        save_figure,
    )

    def on_done(k, n, res):
        print(f"[{k}/{n}] {res.scenario.label()}: {res.status} in {res.wall_time:.1f} s",
              flush=True)

    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    blocks = _actuator_blocks(args)
    extra = {"actuator_blocks": blocks} if blocks else {}
    results = run_comparison(controllers=controllers, preset=args.preset,
                             t_final=args.t_final, solver=_solver(args),
                             backend=args.backend, jobs=args.jobs, on_done=on_done,
                             sample_rate=args.sample_rate, params=_params(args), **extra)
    metrics = comparison_metrics(results)
    out.mkdir(parents=True, exist_ok=True)
    from hfvctl._io import atomic_write_text
    from hfvctl.sim.scenario_file import save_scenario

    for by in results.values():  # the time histories and how to rerun each one
        for r in by.values():
            atomic_write_text(out / f"{_stem(r.scenario)}.csv", _csv_text(r))
            save_scenario(r.scenario, out / f"{_stem(r.scenario)}.scenario.toml")
    _write_json(out / "metrics.json", metrics)
    print(f"wrote {out / 'metrics.json'}")
    if not args.no_figures:
        for case, by in results.items():
            if all(r.t.size > 1 for r in by.values()):
                save_figure(figure_tracking(by, case), out / f"{case}_tracking.png")
                save_figure(figure_states_controls(by, case), out / f"{case}_states_controls.png")
        save_figure(figure_error_summary(results), out / "error_summary.png")
        print(f"wrote figures to {out}")
    table = comparison_table(metrics)
    text = table + "\n\n" + "\n".join(conclusions(metrics)) + "\n"
    atomic_write_text(out / "comparison.txt", text)
    print(text)
    failed = [r for by in results.values() for r in by.values() if not r.ok]
    for r in failed:
        print(f"{r.scenario.label()}: {r.message}", file=sys.stderr)
    return EXIT_DIVERGED if failed else 0


def cmd_compare(args) -> int:
    return _comparison(args, Path(args.out))


def cmd_reproduce(args) -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.blocks.reference import analyze_filter
    from hfvctl.loop.stability import local_stability
    from hfvctl.model.trim import table1_comparison
    from hfvctl.studies.figures import figure_actuators, save_figure

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"wrote {save_figure(figure_actuators(), out / 'fig1_actuators.png')}")
    rows = table1_comparison()
    lines = [f"{'state':<10}{'unit':<20}{'paper':>12}{'hfvctl':>14}{'difference':>13}"]
    for r in rows:
        lines.append(f"{r['state']:<10}{r['unit']:<20}{r['paper']:>12.6g}{r['hfvctl']:>14.6g}"
                     f"{r['difference']:>13.3g}")
    table1 = "\n".join(lines) + "\n"
    atomic_write_text(out / "table1.txt", table1)
    print("Table 1 (initial states): paper vs this model's trim\n" + table1)
    stab = {p: local_stability(p) for p in ("paper", "tuned")}
    _write_json(out / "stability.json", {p: {"stable": s.stable, "eigenvalues": s.as_rows()}
                                         for p, s in stab.items()})
    for p, s in stab.items():
        worst = max(s.eigenvalues.real)
        print(f"preset {p}: proportional loop {'stable' if s.stable else 'UNSTABLE'} "
              f"(largest real part {worst:+.3g} 1/s)")
    _write_json(out / "filters.json", analyze_filter().as_dict())
    return _comparison(args, out)


class _CampaignProgress:
    """A tqdm bar with ETA on a terminal; otherwise a line at the start (``0/n``, workers
    starting) and every few seconds with runs/s and the ETA."""

    def __init__(self, label: str, what: str = "", every: float = 5.0):
        self.label, self.what, self.every, self.bar, self.next = label, what, every, None, 0.0
        self.start = self.t1 = self.d1 = None

    def __call__(self, done: int, total: int, record: dict | None) -> None:
        import time

        now = time.monotonic()
        if record is None:  # before the first task: say so at once, whatever n is
            self.start = now
            if sys.stdout.isatty():
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=done, desc=self.label, unit="run")
            print(f"  {self.label}: {done}/{total} runs ({self.what})", flush=True)
            self.next = now + self.every
            return
        if self.bar is not None:
            self.bar.update(1)
            return
        if self.t1 is None:  # the rate counts from the first result: start-up is not a rate
            self.t1, self.d1, self.next = now, done, now + self.every
            print(f"  {self.label}: {done}/{total} runs, first result after "
                  f"{now - self.start:.1f} s ({record['key']}: {record['row']['status']})",
                  flush=True)
            return
        if now >= self.next or done == total:
            self.next = now + self.every
            rate = (done - self.d1) / max(now - self.t1, 1e-9)
            eta = (total - done) / rate if rate > 0 else math.inf
            print(f"  {self.label}: {done}/{total} runs, {rate:.3g} runs/s, ETA "
                  f"{_duration(eta)} ({record['key']}: {record['row']['status']})", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    d, rest = divmod(s, 86400)
    return (f"{d}d " if d else "") + f"{rest // 3600:d}:{rest % 3600 // 60:02d}:{rest % 60:02d}"


def _campaign_spec(args, dispersion):
    from hfvctl.studies.campaign import CampaignSpec

    return CampaignSpec(n=args.n, seed=args.seed, cases=args.cases,
                        controllers=args.controllers, preset=args.preset,
                        dispersion=dispersion, disturbances=_disturbances(args),
                        t_final=args.t_final, sample_rate=args.sample_rate,
                        solver=_solver(args),
                        design_model=args.design_model, actuator_blocks=_actuator_blocks(args),
                        controller_kwargs=_factory_kwargs(args, args.controllers))


def _factory_kwargs(args, controllers) -> dict | None:
    """``--controller-kwarg`` flags for the one MODULE:FUNCTION among ``controllers``."""
    kwargs = _controller_kwargs(args)
    if kwargs is None:
        return None
    if isinstance(controllers, str):
        controllers = [c.strip() for c in controllers.split(",") if c.strip()]
    own = [c for c in controllers if ":" in c]
    if len(own) != 1:
        raise ValueError(f"--controller-kwarg {next(iter(kwargs))}=... is a keyword argument "
                         "of a factory of your own: name exactly one MODULE:FUNCTION in "
                         f"--controllers, got {list(controllers)}")
    return {own[0]: kwargs}


def cmd_campaign(args) -> int:
    from hfvctl.studies.campaign import run_campaign, summary_table
    from hfvctl.studies.dispersions import parse_dispersion, spec_at_level

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.params:
        raise ValueError("campaign disperses the truth around HFVParams(); --params is not "
                         "supported here (give per-field dispersions in a --dispersion file)")
    if args.backend not in ("compiled", "fast"):
        raise ValueError("campaign runs on the compiled backend; --backend interconnect is "
                         "not supported here")
    from hfvctl.cli.options import workers_of

    workers = workers_of(args)
    if args.batch is not None and args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")
    if args.sweep:
        try:
            levels = [_finite_float(v.strip().rstrip("%")) for v in args.sweep.split(",")]
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"--sweep {args.sweep!r}: {exc}") from None
        if any(v < 0 for v in levels):
            raise ValueError(f"--sweep levels must be >= 0 (percent), got {args.sweep!r}")
        specs = {f"L{v:g}": _campaign_spec(args, spec_at_level(v / 100.0)) for v in levels}
    else:
        specs = {"": _campaign_spec(args, parse_dispersion(args.dispersion))}
    out = Path(args.out)
    summaries = {}
    for name, spec in specs.items():
        what = ("serial" if workers == 1 and args.scheduler is None else
                f"starting {workers} worker processes" if args.scheduler is None else
                f"starting a local Dask cluster of {workers} workers" if args.scheduler == "local"
                else f"connecting to {args.scheduler}")
        progress = _CampaignProgress(name or "campaign", what)
        try:
            summaries[name] = run_campaign(spec, out / name, workers, args.scheduler,
                                           progress, batch=args.batch)
        except KeyboardInterrupt:
            progress.close()
            print(f"interrupted: records so far are kept in {out / name}; run the same "
                  "command again to resume", file=sys.stderr)
            return EXIT_INTERRUPTED
        progress.close()
        if not args.no_figures:
            from hfvctl.studies.campaign import HISTORY_RUNS, CampaignStore
            from hfvctl.studies.figures import figure_campaign, save_figure

            # the figure reads the bounded subset of runs that keep histories
            store = CampaignStore(out / name)
            try:
                records = store.load()
            finally:
                store.close()
            save_figure(figure_campaign([r["row"] for r in records], records,
                                        n_samples=spec.n, shown=min(spec.n, HISTORY_RUNS)),
                        out / name / "campaign.png")
        table = summary_table(summaries[name])
        from hfvctl._io import atomic_write_text

        atomic_write_text(out / name / "summary.txt", table + "\n")
        print(f"{name or 'campaign'} ({out / name}):\n{table}")
    if args.sweep:
        from hfvctl.studies.figures import figure_sweep, save_figure

        levels = {name: float(name[1:]) for name in specs}
        _write_json(out / "sweep.json", {"levels": levels, "summaries": summaries})
        if not args.no_figures:
            save_figure(figure_sweep(levels, summaries), out / "sweep.png")
        print(f"wrote {out / 'sweep.json'}")
    return 0


# ---------------------------------------------------------------- parser

def _parser() -> argparse.ArgumentParser:
    from hfvctl.blocks.actuators import ACTUATOR_CASES
    from hfvctl.blocks.controllers import PRESETS
    from hfvctl.sim.scenarios import BACKENDS, METHODS, SolverSettings

    p = _Parser(prog="hfvctl", description="Hypersonic flight vehicle control (Dong et al. "
                "2021): trim, linearisation, AATC vs CATC simulations.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def condition(sp):
        sp.add_argument("--V", type=_positive_float, default=7700.0, help="speed [ft/s]")
        sp.add_argument("--h", type=_finite_float, default=85000.0, help="altitude [ft]")
        sp.add_argument("--params", help="parameter file (.toml or .json)")
        sp.add_argument("--json", action="store_true", help="print JSON")

    sp = sub.add_parser("trim", help="trim at a flight condition")
    condition(sp)
    sp.add_argument("--gamma", type=_finite_float, default=0.0, help="flight-path angle [deg]")
    sp.set_defaults(func=cmd_trim)

    sp = sub.add_parser("linearize", help="linearise at trim: modes and zeros")
    condition(sp)
    sp.set_defaults(func=cmd_linearize)

    sp = sub.add_parser("filters", help="reference filter analysis")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_filters)

    sp = sub.add_parser("figure", help="draw a figure")
    sp.add_argument("which", choices=["actuators"])
    sp.add_argument("--out", required=True, help="output directory")
    sp.set_defaults(func=cmd_figure)

    preset_help = (f"a preset name ({', '.join(PRESETS)}) or a preset file FILE.toml "
                   "('hfvctl preset NAME > FILE.toml' writes one to start from)")

    sp = sub.add_parser("preset", help="print a preset as a preset file (TOML)")
    sp.add_argument("preset", type=_preset, metavar="NAME|FILE.toml", help=preset_help)
    sp.add_argument("--controller", choices=["aatc", "catc"], default="aatc",
                    help="catc: the preset's CATC comparator (constant iota, c = 0)")
    sp.set_defaults(func=cmd_preset)

    sp = sub.add_parser("stability", help="local stability and loop margins at trim")
    sp.add_argument("--preset", type=_preset, default="tuned", metavar="NAME|FILE.toml",
                    help=preset_help)
    sp.add_argument("--controller", default=None, metavar="aatc|catc|lqr|MODULE:FUNCTION",
                    help="linearise the closed loop the simulations run with this controller "
                         "(any, a block of your own too) instead of the AATC preset's linear "
                         "part")
    add_controller_kwarg(sp)
    sp.add_argument("--params", help="parameter file (.toml or .json)")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_stability)

    def run_options(sp, defaults=True, own_blocks=True):
        # simulate leaves them unset, so that only the flags given override --scenario;
        # own_blocks=False: a command that runs the built-in blocks on the compiled loop only
        d = (lambda v: v) if defaults else (lambda v: None)
        sp.add_argument("--preset", type=_preset, default=d("tuned"), metavar="NAME|FILE.toml",
                        help=preset_help + ("" if defaults else "; default tuned"))
        sp.add_argument("--t-final", type=_positive_float, default=d(200.0), help="horizon [s]")
        if own_blocks:
            sp.add_argument("--backend", choices=list(BACKENDS) + ["fast"], default="compiled",
                            help="compiled (the loop traced into CasADi; 'fast' is its old "
                                 "name) or interconnect (python-control's dynamics)")
        sp.add_argument("--method", choices=list(METHODS), default=None,
                        help=f"integrator, default {SolverSettings().method} (CVODE-*: CasADi's "
                             "CVODES on the compiled backend, scikit-sundae on interconnect; "
                             "others solve_ivp)")
        sp.add_argument("--rtol", type=_positive_float, default=None,
                        help=f"relative tolerance, default {SolverSettings().rtol:g} "
                             "(range per method: see README)")
        sp.add_argument("--sample-rate", type=_positive_float, default=d(20.0),
                        help="output samples per second [Hz]")
        if own_blocks:
            sp.add_argument("--actuator-phi", metavar="MODULE:FUNCTION",
                            help="a Phi actuator of your own: f('Phi') -> system")
            sp.add_argument("--actuator-de", metavar="MODULE:FUNCTION",
                            help="a delta_e actuator of your own: f('delta_e') -> system")
            sp.add_argument("--params", help="parameter file (.toml or .json)")
        sp.add_argument("--no-figures", action="store_true")
        sp.add_argument("--out", required=True, help="output directory")

    sp = sub.add_parser("simulate", help="one closed-loop run")
    sp.add_argument("--scenario", metavar="FILE", help="a scenario file (scenario.toml); the "
                    "flags given override it")
    sp.add_argument("--case", choices=list(ACTUATOR_CASES), default=None,
                    help="actuators (default ideal)")
    sp.add_argument("--controller", default=None, metavar="aatc|catc|lqr|MODULE:FUNCTION",
                    help="default aatc; MODULE:FUNCTION is a block or factory of your own")
    for flag, what in (("--V-c", "speed command [ft/s]"), ("--h-c", "altitude command [ft]"),
                       ("--V0", "initial trim speed [ft/s]"),
                       ("--h0", "initial trim altitude [ft]")):
        sp.add_argument(flag, type=_finite_float, default=None, help=what)
    run_options(sp, defaults=False)
    sp.add_argument("--design-params", metavar="FILE|nominal",
                    help="the controller's design model (default: the vehicle's --params)")
    sp.add_argument("--actuator-params", metavar="FILE",
                    help="TOML {signal: {field: value}} for dead-zone / Bouc-Wen fields")
    sp.add_argument("--disturbance", metavar="FILE", help="disturbance profiles (TOML)")
    sp.add_argument("--seed", type=int, default=None,
                    help="seed of noise profiles that carry none (default 0)")
    sp.add_argument("--require", action="append", metavar="REQUIREMENT",
                    help="report this requirement's robustness in metrics.json (as "
                         "`hfvctl worstcase --require`); repeat for several")
    add_controller_kwarg(sp)
    sp.add_argument("--allow-code", action="store_true",
                    help="let the --scenario file's MODULE:FUNCTION blocks be imported and run "
                         "(refused otherwise, unless given as --controller/--actuator-* too)")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("campaign", help="Monte Carlo robustness campaign")
    run_options(sp)
    sp.set_defaults(func=cmd_campaign)
    sp.add_argument("--n", type=int, required=True, help="number of truth samples")
    sp.add_argument("--seed", type=int, default=0, help="master seed")
    sp.add_argument("--cases", default="hysteresis", help="comma-separated actuator cases")
    sp.add_argument("--controllers", default="aatc,catc",
                    help="comma-separated: aatc, catc, lqr, MODULE:FUNCTION")
    add_controller_kwarg(sp)
    sp.add_argument("--dispersion", default="10%", metavar="LEVEL|FILE",
                    help="SPEC 9 groups at a level ('10%%') or a TOML file")
    sp.add_argument("--sweep", metavar="LEVELS", help="levels in percent, e.g. 0,5,10,20")
    sp.add_argument("--disturbance", metavar="FILE", help="disturbance profiles (TOML)")
    sp.add_argument("--design-model", choices=["nominal", "truth"], default="nominal")
    sp.add_argument("--workers", type=int, default=None,
                    help="worker processes of the local pool or local Dask cluster (default "
                         "min(2, CPUs); 1: serial)")
    sp.add_argument("--scheduler", metavar="ADDRESS|FILE|local",
                    help="run on Dask: 'local' starts a scheduler and workers on 127.0.0.1")
    sp.add_argument("--batch", type=int, default=None,
                    help="tasks per submission to a worker (default: 1, or enough for at "
                         "most 10 000 submissions)")

    jobs = max(1, min(2, os.cpu_count() or 1))
    for name, func, helptext in (("compare", cmd_compare, "3 cases × AATC/CATC"),
                                 ("reproduce", cmd_reproduce, "everything the paper shows")):
        sp = sub.add_parser(name, help=helptext)
        run_options(sp)
        sp.add_argument("--controllers", default="aatc,catc",
                        help="comma-separated: aatc, catc, lqr, MODULE:FUNCTION")
        sp.add_argument("--jobs", type=int, default=jobs, help="parallel runs")
        sp.set_defaults(func=func)

    from hfvctl.cli.commands import tune, worstcase

    worstcase.add_parser(sub, lambda sp, **kw: run_options(sp, own_blocks=False))
    tune.add_parser(sub, lambda sp, **kw: run_options(sp, own_blocks=False))
    return p


def _warning_line(message, category, filename, lineno, file=None, line=None):
    # a warning is one line on stderr, like an error, never a source excerpt
    print(f"hfvctl: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hfvctl`` console script; returns the exit status."""
    import warnings

    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, one line)
        return int(exc.code or 0)
    if getattr(args, "jobs", 1) < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    with warnings.catch_warnings():
        warnings.showwarning = _warning_line
        try:
            return int(args.func(args) or 0)
        except (ValueError, FileNotFoundError, OSError) as exc:
            print(f"hfvctl: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt:  # worker processes are stopped by the runners
            print("hfvctl: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
