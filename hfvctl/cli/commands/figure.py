"""``hfvctl figure``: draw one of the paper's figures."""

from __future__ import annotations

from pathlib import Path

from hfvctl.cli.commands import COMMANDS


def cmd_figure(args) -> int:
    from hfvctl.studies.figures import figure_actuators, save_figure

    out = Path(args.out)
    path = save_figure(figure_actuators(), out / "fig1_actuators.png")
    print(f"wrote {path}")
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("figure", help=COMMANDS["figure"])
    sp.add_argument("which", choices=["actuators"])
    sp.add_argument("--out", required=True, help="output directory")
    sp.set_defaults(func=cmd_figure)
