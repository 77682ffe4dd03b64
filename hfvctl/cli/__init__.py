"""The command line: :mod:`hfvctl.cli.main` parses and dispatches, the commands live in
:mod:`hfvctl.cli.commands`. ``hfvctl.cli:main`` is the console entry point."""


def main(argv=None) -> int:
    """Run ``hfvctl`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    from hfvctl.cli.main import main as run

    return run(argv)
