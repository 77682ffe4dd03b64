"""Command-line interface: ``hfvctl <command> ...``.

The CLI only parses arguments and does file I/O; every number comes from the
library. Exit status: 0 success, 2 bad input (one line on stderr), 3 a
simulation that diverged (one line "diverged at t = … s (…)" on stderr; the
time histories up to that point are still written).
"""

from __future__ import annotations

import sys

from hfvctl.cli.commands import COMMANDS, module
from hfvctl.cli.options import EXIT_BAD_INPUT, EXIT_INTERRUPTED, _Parser, check_out, printable

__all__ = ["main"]

DESCRIPTION = ("Hypersonic flight vehicle control (Dong et al. 2021): trim, linearisation, "
               "AATC vs CATC simulations.")


def _named_command(argv: list[str]) -> str | None:
    """The command ``argv`` names (its first word that is one), if any."""
    return next((a for a in argv if a in COMMANDS), None)


def _parser(command: str | None = None, full: bool = True):
    """The parser: every command in full (``full``), or only ``command`` in full and the
    others as names with their help line, so that a command line imports one command."""
    p = _Parser(prog="hfvctl", description=DESCRIPTION)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, helptext in COMMANDS.items():
        if full or name == command:
            module(name).add_parser(sub)
        else:
            sub.add_parser(name, help=helptext)
    return p


def _warning_line(message, category, filename, lineno, file=None, line=None):
    # a warning is one line on stderr, like an error, never a source excerpt
    print(f"hfvctl: warning: {printable(message)}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hfvctl`` console script; returns the exit status."""
    import warnings

    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser(_named_command(argv), full=False)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, one line)
        return int(exc.code or 0)
    if getattr(args, "jobs", 1) < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    with warnings.catch_warnings():
        warnings.showwarning = _warning_line
        try:
            if getattr(args, "out", None) is not None:
                check_out(args.out)
            return int(args.func(args) or 0)
        except (ValueError, FileNotFoundError, OSError) as exc:
            print(f"hfvctl: error: {printable(exc)}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt:  # worker processes are stopped by the runners
            print("hfvctl: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
