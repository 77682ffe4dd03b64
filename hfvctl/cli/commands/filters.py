"""``hfvctl filters``: the reference filters' poles, damping, bandwidth and step."""

from __future__ import annotations

import sys

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    _cplx,
    _dumps,
)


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


def add_parser(sub) -> None:
    sp = sub.add_parser("filters", help=COMMANDS["filters"])
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_filters)
