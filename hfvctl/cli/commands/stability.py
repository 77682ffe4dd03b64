"""``hfvctl stability``: local stability and loop margins at trim."""

from __future__ import annotations

import sys

import numpy as np

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    _controller_kwargs,
    _cplx,
    _dumps,
    _nonnegative_float,
    _params,
    _preset,
    add_controller_kwarg,
    preset_help,
)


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
    if args.time:
        raise ValueError("--time needs --controller (the preset's linear part does not "
                         "depend on time)")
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
    report = closed_loop_report(spec, SERVO_TAU, args.time)
    if args.json:
        sys.stdout.write(_dumps(report))
        return 0
    ev = report["eigenvalues"]
    moving = [e for e in ev if abs(e["real"]) > NEUTRAL]
    print(f"Closed loop of {args.controller} linearised at its initial state, the "
          f"{spec.trim.V:g} ft/s, {spec.trim.h:g} ft trim, with the law at t = {args.time:g} s "
          f"(actuators as {SERVO_TAU:g} s lags, commands held): {len(ev)} states; "
          "rightmost poles off the axis")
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


def add_parser(sub) -> None:
    sp = sub.add_parser("stability", help=COMMANDS["stability"])
    sp.add_argument("--preset", type=_preset, default="tuned", metavar="NAME|FILE.toml",
                    help=preset_help())
    sp.add_argument("--controller", default=None, metavar="aatc|catc|lqr|observer|MODULE:FUNCTION",
                    help="linearise the closed loop the simulations run with this controller "
                         "(any, a block of your own too) instead of the AATC preset's linear "
                         "part")
    add_controller_kwarg(sp)
    sp.add_argument("--time", type=_nonnegative_float, default=0.0, metavar="SECONDS",
                    help="with --controller: the time the law is linearised at, for a law "
                         "that changes with time (the observer's soft start: k_γ 18 at 0 s, "
                         "its design's from 5 s; default 0)")
    sp.add_argument("--params", help="parameter file (.toml or .json)")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_stability)
