"""``hfvctl simulate``: one closed-loop run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    CASE_NAMES,
    EXIT_BAD_INPUT,
    EXIT_DIVERGED,
    EXIT_INTERRUPTED,
    _actuator_blocks,
    _actuator_overrides,
    _controller_kwargs,
    _csv_text,
    _design_params,
    _disturbances,
    _finite_float,
    _params,
    _progress_printer,
    _stem,
    _write_json,
    add_controller_kwarg,
    run_options,
)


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

    from hfvctl.loop.closedloop import (
        DEFAULT_PRESET,
        OWN_PRESET_CONTROLLERS,
        is_custom_controller,
    )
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
    kwargs = scenario.controller_kwargs or {}
    if (args.preset is not None and is_custom_controller(scenario.controller)
            and scenario.controller not in OWN_PRESET_CONTROLLERS):
        raise ValueError(f"--preset is not read by --controller {scenario.controller}: "
                         "lqr designs itself on the design model, a block of your own takes "
                         "its design as --controller-kwarg NAME=VALUE")
    if (args.preset == DEFAULT_PRESET and scenario.controller in OWN_PRESET_CONTROLLERS
            and "preset" not in kwargs):
        # '--preset tuned' given: meant, not the default that leaves the law on its own
        scenario = dataclasses.replace(scenario,
                                       controller_kwargs={**kwargs, "preset": DEFAULT_PRESET})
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


def add_parser(sub) -> None:
    sp = sub.add_parser("simulate", help=COMMANDS["simulate"])
    sp.add_argument("--scenario", metavar="FILE", help="a scenario file (scenario.toml); the "
                    "flags given override it")
    sp.add_argument("--case", choices=list(CASE_NAMES), default=None,
                    help="actuators (default ideal)")
    sp.add_argument("--controller", default=None, metavar="aatc|catc|lqr|observer|MODULE:FUNCTION",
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
