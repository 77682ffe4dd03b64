"""``hfvctl compare``: the paper's comparison: 3 cases x AATC / CATC."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from hfvctl.cli.options import (
    EXIT_DIVERGED,
    _actuator_blocks,
    _csv_text,
    _params,
    _solver,
    _stem,
    _write_json,
    run_options,
)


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


def add_parser(sub) -> None:
    comparison_parser(sub, "compare", cmd_compare)


def comparison_parser(sub, name: str, func) -> None:
    """The options of ``compare`` and ``reproduce``."""
    from hfvctl.cli.commands import COMMANDS

    sp = sub.add_parser(name, help=COMMANDS[name])
    run_options(sp)
    sp.add_argument("--controllers", default="aatc,catc",
                    help="comma-separated: aatc, catc, lqr, observer, MODULE:FUNCTION")
    sp.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)),
                    help="parallel runs")
    sp.set_defaults(func=func)
