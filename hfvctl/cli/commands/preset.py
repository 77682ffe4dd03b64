"""``hfvctl preset``: print a preset as a preset file (TOML)."""

from __future__ import annotations

import sys

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import _preset, preset_help


def cmd_preset(args) -> int:
    from hfvctl.blocks.controllers import get_preset, preset_to_toml

    sys.stdout.write(preset_to_toml(get_preset(args.preset, args.controller)))
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("preset", help=COMMANDS["preset"])
    sp.add_argument("preset", type=_preset, metavar="NAME|FILE.toml", help=preset_help())
    sp.add_argument("--controller", choices=["aatc", "catc"], default="aatc",
                    help="catc: the preset's CATC comparator (constant iota, c = 0)")
    sp.set_defaults(func=cmd_preset)
