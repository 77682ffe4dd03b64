"""``hfvctl export``: a controller (with its reference filters) as self-contained C at a
fixed rate, compiled and checked before anything is written."""

from __future__ import annotations

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    _controller_kwargs,
    _finite_float,
    _params,
    _preset,
    add_controller_kwarg,
    check_out,
    preset_help,
)

__all__ = ["add_parser", "cmd_export"]


def cmd_export(args) -> int:
    from hfvctl.export.build import build_export

    check_out(args.out)
    written = build_export(args.out, controller=args.controller, preset=args.preset,
                           rate=args.rate, substeps=args.substeps, name=args.name,
                           params=_params(args), controller_kwargs=_controller_kwargs(args),
                           fmu=args.fmu, vehicle_fmu=args.vehicle_fmu)
    for path in written:
        print(f"wrote {path}")
    return 0


def add_parser(sub) -> None:
    """Register ``export`` on the subparsers ``sub``."""
    sp = sub.add_parser("export", help=COMMANDS["export"])
    sp.add_argument("--controller", default="aatc",
                    metavar="aatc|catc|lqr|observer|MODULE:FUNCTION",
                    help="the law to export (a block of your own must trace)")
    sp.add_argument("--preset", type=_preset, default="tuned", metavar="NAME|FILE.toml",
                    help=preset_help())
    add_controller_kwarg(sp)
    sp.add_argument("--rate", type=_finite_float, required=True, metavar="HZ",
                    help="samples per second of the step")
    sp.add_argument("--substeps", type=int, default=None,
                    help="RK4 substeps per sample (default: substeps of at most 1 ms)")
    sp.add_argument("--name", default="hfv_law", help="C prefix of the files and functions")
    sp.add_argument("--params", help="vehicle parameter file of the design model (.toml)")
    sp.add_argument("--fmu", action="store_true",
                    help="also NAME.fmu: FMI 2.0 co-simulation, Linux 64-bit (needs FMPy)")
    sp.add_argument("--vehicle-fmu", choices=("ideal", "deadzone", "hysteresis"),
                    metavar="CASE", help="also NAME_vehicle.fmu: the vehicle with the actuators "
                    "of CASE (ideal, deadzone, hysteresis) as an FMI 2.0 model-exchange FMU "
                    "(needs FMPy)")
    sp.add_argument("--out", required=True, help="output directory")
    sp.set_defaults(func=cmd_export)
