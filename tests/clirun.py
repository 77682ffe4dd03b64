"""The CLI for the tests: in this process (``run_cli``), or as a process (``CLI``) where the
process is the point (signals, kills, resumes, workers, the console script itself).

``run_cli`` calls :func:`hfvctl.cli.main.main` with stdout and stderr captured and the
warning filters a console run starts with (Python's defaults: DeprecationWarning and its
kin ignored), so that its exit status and its lines are the ones a terminal shows.
"""

from __future__ import annotations

import contextlib
import io
import sys
import warnings
from dataclasses import dataclass

#: ``python -m hfvctl.cli``, for the tests that need a process of its own.
CLI = [sys.executable, "-m", "hfvctl.cli"]


@dataclass(frozen=True)
class CliResult:
    """What a CLI call gave: as :class:`subprocess.CompletedProcess` names it."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(args) -> CliResult:
    """``hfvctl ARGS`` in this process."""
    from hfvctl.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        warnings.resetwarnings()
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                         ResourceWarning):
            warnings.simplefilter("ignore", category)
        code = main([str(a) for a in args])
    return CliResult(int(code), out.getvalue(), err.getvalue())
