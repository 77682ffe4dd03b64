"""``hfvctl trim``: trim at a flight condition."""

from __future__ import annotations

import math
import sys

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    _dumps,
    _finite_float,
    _params,
    flight_condition,
)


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


def add_parser(sub) -> None:
    sp = sub.add_parser("trim", help=COMMANDS["trim"])
    flight_condition(sp)
    sp.add_argument("--gamma", type=_finite_float, default=0.0, help="flight-path angle [deg]")
    sp.set_defaults(func=cmd_trim)
