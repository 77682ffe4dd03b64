"""``hfvctl tune``: tune a preset's fields (or a factory's keyword arguments) against
requirements over a model set (:mod:`hfvctl.studies.tune`), validated on held-out samples."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import CASE_NAMES, executor_options, run_options, workers_of

__all__ = ["add_parser", "cmd_tune"]


def add_parser(sub) -> None:
    """Register ``tune`` on the subparsers ``sub``."""

    sp = sub.add_parser("tune", help=COMMANDS["tune"])
    run_options(sp, own_blocks=False)
    sp.add_argument("--tunables", required=True, metavar="FILE",
                    help="TOML of ranges over preset fields, e.g. h.k = [0.05, 2.0, \"log\"], "
                         "V.ki = [0, 40], or over a factory's keyword arguments, "
                         "kw.gain = [0.1, 10, \"log\"]")
    sp.add_argument("--require", action="append", metavar="REQUIREMENT",
                    help="a hard requirement on every model (as `hfvctl worstcase "
                         "--require`); repeat; default: 'envelope' and 'no chattering'")
    sp.add_argument("--objective", default="p95(max_abs_e_h_after_20s)",
                    help="soft objective over the models: '[minimize|maximize] AGG(METRIC)', "
                         "AGG mean|median|max|min|pNN, METRIC a runs.csv column, abs(COLUMN) "
                         "or rho (a model's smallest hard robustness)")
    sp.add_argument("--models", type=int, default=16,
                    help="dispersed samples in the model set, beside the nominal")
    sp.add_argument("--dispersion", default="20%", metavar="LEVEL|FILE",
                    help="SPEC 9 groups at a level ('20%%') or a TOML file")
    sp.add_argument("--seed", type=int, default=0,
                    help="seed of the samples (run i of `hfvctl campaign --seed`), their noise "
                         "and the optimiser")
    sp.add_argument("--worst", action="append", metavar="worstcase.json",
                    help="add a worst-case search's worst sample to the model set; repeat")
    sp.add_argument("--case", choices=list(CASE_NAMES), default="hysteresis")
    sp.add_argument("--controller", default="aatc", metavar="aatc|catc|MODULE:FUNCTION",
                    help="the preset's law, or a factory of your own f(design_params, "
                         "design_trim, **kwargs) whose kw.NAME tunables are searched")
    from hfvctl.cli.options import add_controller_kwarg

    add_controller_kwarg(sp, "; fixed, or the start of a kw.NAME tunable (default: the "
                             "centre of its range)")
    sp.add_argument("--disturbance", metavar="FILE",
                    help="disturbance profiles (TOML) applied to every model")
    sp.add_argument("--design-model", choices=["nominal", "truth"], default="nominal")
    sp.add_argument("--budget", type=int, default=60,
                    help="candidates (the preset first, then CMA-ES); each runs every model")
    sp.add_argument("--sigma0", type=float, default=0.2,
                    help="CMA-ES initial step in the unit box of the tunables")
    sp.add_argument("--popsize", type=int, default=None,
                    help="candidates per CMA-ES generation (default 4 + 3 ln d)")
    sp.add_argument("--optimiser", choices=["cma", "random"], default="cma",
                    help="CMA-ES (default, chosen by measurement) or uniform random draws "
                         "(the baseline)")
    sp.add_argument("--min-disk-margin", type=float, default=0.0, metavar="ALPHA",
                    help="hard requirement: every linear loop of the candidate (hfvctl "
                         "stability; a factory's: hfvctl stability --controller) has a disk "
                         "margin >= ALPHA, e.g. 0.6; 0: none")
    sp.add_argument("--validate", type=int, default=200, metavar="N",
                    help="held-out samples (another seed) the result is validated on; 0: none")
    sp.add_argument("--validation-seed", type=int, default=None,
                    help="their seed (default --seed + 1)")
    sp.add_argument("--compare", action="append", metavar="NAME|FILE.toml", default=[],
                    help="another preset scored on the same models; repeat")
    executor_options(sp)
    sp.set_defaults(func=cmd_tune)


def _spec(args):
    from hfvctl.cli.options import _disturbances, _solver
    from hfvctl.studies.dispersions import parse_dispersion
    from hfvctl.studies.tune import TuneSpec, load_tunables, worst_variates

    dispersion = parse_dispersion(args.dispersion)
    return TuneSpec(tunables=load_tunables(args.tunables), preset=args.preset,
                    controller=args.controller, case=args.case,
                    requirements=tuple(args.require or ("envelope", "no chattering")),
                    objective=args.objective, models=args.models, dispersion=dispersion,
                    seed=args.seed, worst=tuple(worst_variates(p, dispersion)
                                                for p in args.worst or ()),
                    disturbances=_disturbances(args), t_final=args.t_final,
                    sample_rate=args.sample_rate, solver=_solver(args),
                    design_model=args.design_model, budget=args.budget, sigma0=args.sigma0,
                    popsize=args.popsize, optimiser=args.optimiser,
                    min_disk_margin=args.min_disk_margin,
                    controller_kwargs=dict(args.controller_kwarg or ()) or None)


class _Progress:
    def __init__(self) -> None:
        self.best = None

    def __call__(self, done: int, budget: int, s) -> None:
        if self.best is None or s.cost < self.best.cost:
            self.best = s
        b = self.best
        what = (f"feasible, objective {b.objective:.4g}" if b.feasible else
                f"{b.n_meeting}/{b.n} models meet, violation {b.violation:.3g}")
        print(f"  tune: {done}/{budget} candidates; best so far: {what}", flush=True)


def _tuned_files(spec, res, out: Path, s: dict) -> list[Path]:
    """The tuned design as a file (a preset, or a scenario naming your factory), its linear
    margins in ``s`` (``stability``, ``stability_command``)."""
    from hfvctl._io import atomic_write_text
    from hfvctl.blocks.controllers import preset_to_toml
    from hfvctl.loop.stability import closed_loop_report, stability_report
    from hfvctl.sim.scenario_file import save_scenario
    from hfvctl.studies.tune import FactoryDesign, nominal_scenario

    if isinstance(res.best, FactoryDesign):
        # the values travel as data, the factory by name (simulate --scenario asks for it)
        scenario_path = out / "tuned_scenario.toml"
        save_scenario(nominal_scenario(spec, res.best), scenario_path)
        s["rerun_command"] = (f"hfvctl simulate --scenario {scenario_path} --controller "
                              f"{spec.controller}")
        from hfvctl import _toml
        from hfvctl.loop.closedloop import ClosedLoopSpec

        try:
            s["stability"] = closed_loop_report(ClosedLoopSpec(
                controller=spec.controller, controller_kwargs=res.best.kwargs))
        except ValueError as exc:  # not at rest at trim: say so, do not fail
            s["stability"] = {"error": str(exc)}
        s["stability_command"] = " ".join(
            [f"hfvctl stability --controller {spec.controller}"]
            + [shlex.quote(f"--controller-kwarg={k}={_toml._value(v)}")
               for k, v in res.best.kwargs.items()])
        return [scenario_path]
    preset_path = out / "tuned_preset.toml"
    atomic_write_text(preset_path, preset_to_toml(res.best))
    try:
        s["stability"] = stability_report(res.best)
    except ValueError as exc:  # no trim for the linearisation: say so, do not fail
        s["stability"] = {"error": str(exc)}
    s["stability_command"] = f"hfvctl stability --preset {preset_path}"
    return [preset_path]


def _tables(res, out: Path) -> tuple[list[Path], str]:
    """``evaluations.csv`` and ``table.txt`` (the before / after table, also returned)."""
    import csv
    import io

    from hfvctl._io import atomic_write_text
    from hfvctl.studies.tune import before_after_table

    buf = io.StringIO()
    history = res.history()
    w = csv.DictWriter(buf, fieldnames=list(history[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(history)
    atomic_write_text(out / "evaluations.csv", buf.getvalue())
    table = before_after_table(res)
    atomic_write_text(out / "table.txt", table + "\n")
    return [out / "evaluations.csv", out / "table.txt"], table


def _report(res, s: dict, table: str) -> None:
    import json

    best = res.scores[res.best_index]
    print(f"tuned: candidate {res.best_index} of {len(res.designs)} "
          f"({'feasible' if best.feasible else 'NOT feasible'}: {best.n_meeting}/{best.n} "
          f"models meet every hard requirement; objective {best.objective:.4g})")
    print("  " + json.dumps({k: round(v, 6) for k, v in res.values().items()}))
    print(table)
    st = s["stability"]
    if "rerun_command" in s:
        print(f"the tuned controller on the nominal model: {s['rerun_command']}")
    if "error" in st:
        print(f"no linear margins: {st['error']}")
    elif "unstable" in st:  # a factory's loop (hfvctl stability --controller)
        disks = ", ".join(f"{k} {m['disk_margin']:.2f}" for k, m in st["margins"].items())
        print(f"closed loop at trim: {'UNSTABLE' if st['unstable'] else 'no unstable pole'}"
              f"{'; disk margins ' + disks if disks else ''} ({s['stability_command']})")
    else:
        full = st["with_integrals_and_servo"]
        disks = ", ".join(f"{k} {m['disk_margin']:.2f}" for k, m in st["margins"].items())
        print(f"linear part at trim: {'stable' if full['stable'] else 'UNSTABLE'}; disk "
              f"margins {disks} ({s['stability_command']})")


def cmd_tune(args) -> int:
    from hfvctl.cli.options import EXIT_INTERRUPTED, _preset, _write_json
    from hfvctl.studies.tune import summary, tune

    for flag, v, low in (("--budget", args.budget, 1), ("--models", args.models, 0),
                         ("--validate", args.validate, 0)):
        if v < low:
            raise ValueError(f"{flag} must be >= {low}, got {v}")
    workers = workers_of(args)
    spec = _spec(args)  # everything validated before anything runs or is written
    compare = [_preset(c) for c in args.compare]
    if args.validate and (args.validation_seed if args.validation_seed is not None
                          else args.seed + 1) == args.seed:
        raise ValueError(f"--validation-seed must differ from --seed {args.seed}")
    out = Path(args.out)
    print(f"tune: {len(spec.tunables)} fields of '{spec.label}', {spec.budget} candidates × "
          f"{spec.n_models} models, then {args.validate} held-out samples", flush=True)
    try:
        res = tune(spec, out, workers, args.scheduler, validation=args.validate,
                   validation_seed=args.validation_seed, compare=compare, progress=_Progress())
    except KeyboardInterrupt:
        print(f"interrupted: the model runs so far are kept in {out}; run the same command "
              "again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    s = summary(res)
    written = _tuned_files(spec, res, out, s)
    written.append(_write_json(out / "tune.json", s))
    tables, table = _tables(res, out)
    written += tables
    if not args.no_figures:
        from hfvctl.studies.figures import figure_tune, save_figure

        written.append(save_figure(figure_tune(res), out / "convergence.png"))
    _report(res, s, table)
    for p in written:
        print(f"wrote {p}")
    return 0
