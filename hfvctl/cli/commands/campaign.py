"""``hfvctl campaign``: a Monte Carlo robustness campaign."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    EXIT_INTERRUPTED,
    _actuator_blocks,
    _controller_kwargs,
    _disturbances,
    _finite_float,
    _solver,
    _write_json,
    add_controller_kwarg,
    executor_options,
    run_options,
)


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
    from hfvctl.loop.closedloop import takes_kwargs

    own = [c for c in controllers if takes_kwargs(c)]
    if len(own) != 1:
        raise ValueError(f"--controller-kwarg {next(iter(kwargs))}=... is a keyword argument "
                         "of a factory: name exactly one factory (observer or MODULE:FUNCTION) "
                         f"in --controllers, got {list(controllers)}")
    return {own[0]: kwargs}


def _refuse_flags(args) -> None:
    """What a campaign does not take, refused before anything runs."""
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.params:
        raise ValueError("campaign disperses the truth around HFVParams(); --params is not "
                         "supported here (give per-field dispersions in a --dispersion file)")
    if args.backend not in ("compiled", "fast"):
        raise ValueError("campaign runs on the compiled backend; --backend interconnect is "
                         "not supported here")
    if args.batch is not None and args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")


def _specs(args) -> dict:
    """``{name: CampaignSpec}``: one campaign, or one per ``--sweep`` level (``L10``, ...)."""
    from hfvctl.studies.dispersions import parse_dispersion, spec_at_level

    if args.sweep:
        try:
            levels = [_finite_float(v.strip().rstrip("%")) for v in args.sweep.split(",")]
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"--sweep {args.sweep!r}: {exc}") from None
        if any(v < 0 for v in levels):
            raise ValueError(f"--sweep levels must be >= 0 (percent), got {args.sweep!r}")
        return {f"L{v:g}": _campaign_spec(args, spec_at_level(v / 100.0)) for v in levels}
    return {"": _campaign_spec(args, parse_dispersion(args.dispersion))}


def _figure(out: Path, spec) -> None:
    """``campaign.png`` from the bounded subset of runs that keep histories."""
    from hfvctl.studies.campaign import HISTORY_RUNS, CampaignStore
    from hfvctl.studies.figures import figure_campaign, save_figure

    store = CampaignStore(out)
    try:
        records = store.load()
    finally:
        store.close()
    save_figure(figure_campaign([r["row"] for r in records], records, n_samples=spec.n,
                                shown=min(spec.n, HISTORY_RUNS)), out / "campaign.png")


def cmd_campaign(args) -> int:
    from hfvctl.cli.options import workers_of
    from hfvctl.studies.campaign import run_campaign, summary_table

    _refuse_flags(args)
    workers = workers_of(args)
    specs = _specs(args)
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
            _figure(out / name, spec)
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


def add_parser(sub) -> None:
    sp = sub.add_parser("campaign", help=COMMANDS["campaign"])
    run_options(sp)
    sp.set_defaults(func=cmd_campaign)
    sp.add_argument("--n", type=int, required=True, help="number of truth samples")
    sp.add_argument("--seed", type=int, default=0, help="master seed")
    sp.add_argument("--cases", default="hysteresis", help="comma-separated actuator cases")
    sp.add_argument("--controllers", default="aatc,catc",
                    help="comma-separated: aatc, catc, lqr, observer, MODULE:FUNCTION")
    add_controller_kwarg(sp)
    sp.add_argument("--dispersion", default="10%", metavar="LEVEL|FILE",
                    help="SPEC 9 groups at a level ('10%%') or a TOML file")
    sp.add_argument("--sweep", metavar="LEVELS", help="levels in percent, e.g. 0,5,10,20")
    sp.add_argument("--disturbance", metavar="FILE", help="disturbance profiles (TOML)")
    sp.add_argument("--design-model", choices=["nominal", "truth"], default="nominal")
    executor_options(sp, "worker processes of the local pool or local Dask cluster")
    sp.add_argument("--batch", type=int, default=None,
                    help="tasks per submission to a worker (default: 1, or enough for at "
                         "most 10 000 submissions)")
