"""``hfvctl worstcase``: search the uncertainty box for the sample that breaks a requirement
(:mod:`hfvctl.studies.worstcase`); ``--margin`` for the largest level with no violation found."""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import CASE_NAMES, executor_options, run_options, workers_of

__all__ = ["add_parser", "cmd_worstcase"]


def add_parser(sub) -> None:
    """Register ``worstcase`` on the subparsers ``sub``."""
    from hfvctl.studies.worstcase import OPTIMISERS

    sp = sub.add_parser("worstcase", help=COMMANDS["worstcase"])
    run_options(sp, own_blocks=False)
    sp.add_argument("--require", action="append", required=True, metavar="REQUIREMENT",
                    help="'envelope', 'no chattering', 'METRIC <= BOUND' or "
                         "'abs(METRIC) <= BOUND' (metrics: runs.csv columns); repeat for "
                         "several (the search minimises the smallest robustness)")
    sp.add_argument("--budget", type=int, default=100, help="evaluations (runs) per search")
    sp.add_argument("--seed", type=int, default=0, help="seed of the search and the noise")
    sp.add_argument("--case", choices=list(CASE_NAMES), default="hysteresis")
    sp.add_argument("--controller", choices=["aatc", "catc", "lqr", "observer"], default="aatc")
    sp.add_argument("--dispersion", default="10%", metavar="LEVEL|FILE",
                    help="the box: SPEC 9 groups at a level ('20%%') or a TOML file")
    sp.add_argument("--disturbance", metavar="FILE", help="disturbance profiles (TOML)")
    sp.add_argument("--design-model", choices=["nominal", "truth"], default="nominal")
    sp.add_argument("--optimiser", choices=[o for o in OPTIMISERS if o != "random"],
                    default="cma", help="after the screening: CMA-ES (default) or scipy's "
                                        "differential evolution")
    sp.add_argument("--screening", type=int, default=None,
                    help="screening evaluations, the nominal model first (default "
                         "min(16, budget/5))")
    sp.add_argument("--margin", metavar="LEVELS",
                    help="levels in percent, e.g. 5,10,20,30: the largest with no violation "
                         "found (budget per level); replaces --dispersion")
    sp.add_argument("--no-monte-carlo", action="store_true",
                    help="skip the Monte Carlo of the same budget the figure compares with")
    executor_options(sp)
    sp.set_defaults(func=cmd_worstcase)


def _spec(args, dispersion):
    from hfvctl.cli.options import _disturbances, _solver
    from hfvctl.studies.worstcase import SearchSpec

    return SearchSpec(requirements=tuple(args.require), budget=args.budget, seed=args.seed,
                      case=args.case, controller=args.controller, preset=args.preset,
                      dispersion=dispersion, disturbances=_disturbances(args),
                      t_final=args.t_final, sample_rate=args.sample_rate, solver=_solver(args),
                      design_model=args.design_model, optimiser=args.optimiser,
                      screening=args.screening)


class _Progress:
    def __init__(self, label: str, every: float = 5.0) -> None:
        self.label, self.every, self.next = label, every, 0.0

    def __call__(self, done: int, budget: int, worst: float | None) -> None:
        import time

        now = time.monotonic()
        if worst is None and now < self.next:
            return
        self.next = now + self.every
        tail = "" if worst is None else f", worst robustness {worst:.4g}" + \
            (" (violated)" if worst < 0 else "")
        print(f"  {self.label}: {done}/{budget} evaluations{tail}", flush=True)


def _write_csv(rows: list[dict], path: Path) -> Path:
    from hfvctl._io import atomic_write_text

    cols = list(rows[0])
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())
    return path


def _report(res, out: Path, label: str, figures: bool, mc=None) -> list[Path]:
    from hfvctl.studies.worstcase import worst_sample_files

    written = worst_sample_files(res, out)
    written.append(_write_csv(res.rows, out / "evaluations.csv"))
    if figures:
        from hfvctl.studies.figures import figure_worstcase, save_figure

        written.append(save_figure(figure_worstcase(res, mc), out / "convergence.png"))
    s = res.summary()
    verdict = "VIOLATED" if s["violated"] else "not violated within the budget"
    print(f"{label}: worst robustness {s['robustness']:.4g} at evaluation {s['evaluation']} "
          f"of {s['evaluations']} ({verdict}; status {s['status']})")
    for r in s["requirements"]:
        print(f"  {r['requirement']}: robustness {r['robustness']:.4g}")
    if s["at_bound"]:
        print(f"  at a bound: {', '.join(s['at_bound'])}")
    return written


def cmd_worstcase(args) -> int:
    from hfvctl.cli.options import EXIT_INTERRUPTED, _finite_float, _write_json
    from hfvctl.studies.dispersions import parse_dispersion, spec_at_level
    from hfvctl.studies.worstcase import margin, search

    if args.budget < 1:
        raise ValueError(f"--budget must be >= 1, got {args.budget}")
    workers = workers_of(args)
    out = Path(args.out)
    try:
        if args.margin:
            try:
                levels = [_finite_float(v.strip().rstrip("%")) / 100.0
                          for v in args.margin.split(",")]
            except argparse.ArgumentTypeError as exc:
                raise ValueError(f"--margin {args.margin!r}: {exc}") from None
            if any(v < 0 for v in levels):
                raise ValueError(f"--margin levels must be >= 0 (percent), got {args.margin!r}")
            spec = _spec(args, spec_at_level(max(levels)))  # validated before anything runs
            result = margin(spec, levels, out, workers, args.scheduler,
                            progress=lambda L, d, b, w: _Progress(f"L = {100 * L:g} %")(d, b, w))
            _write_json(out / "margin.json", result)
            first = result["first_violated_level"]
            first_text = "none" if first is None else f"{100 * first:g} %"
            print(f"margin: {100 * result['margin']:g} % (largest level with no violation in "
                  f"{spec.budget} evaluations per level; first violated level: {first_text}); "
                  "a budget-bounded estimate")
            print(f"wrote {out / 'margin.json'}")
            return 0
        spec = _spec(args, parse_dispersion(args.dispersion))
        res = search(spec, out, workers, args.scheduler, progress=_Progress("worstcase"))
        mc = None
        if not args.no_monte_carlo:
            import dataclasses

            mc = search(dataclasses.replace(spec, optimiser="random"), out, workers,
                        args.scheduler, study="montecarlo", progress=_Progress("monte carlo"))
        for p in _report(res, out, "worstcase", not args.no_figures, mc):
            print(f"wrote {p}")
        if mc is not None:
            m = mc.summary()
            print(f"monte carlo of the same budget: worst robustness {m['robustness']:.4g}"
                  f" ({'violated' if m['violated'] else 'not violated'})")
        return 0
    except KeyboardInterrupt:
        print(f"interrupted: evaluations so far are kept in {out}; run the same command again "
              "to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
