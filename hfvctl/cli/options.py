"""What every command shares: exit codes, argument types, the options that several commands
take (solver, disturbances, presets, controller keyword arguments, workers) and JSON output.

Commands import this module; it imports no command (the CLI's one direction).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np

EXIT_BAD_INPUT = 2


EXIT_DIVERGED = 3


EXIT_INTERRUPTED = 130


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _kwarg(text: str) -> tuple[str, object]:
    """``--controller-kwarg NAME=VALUE``: VALUE read as a TOML value (``0.5``, ``true``,
    ``"text"``), else kept as text."""
    from hfvctl import _toml

    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier() or not value.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name, _toml.loads(f"v = {value.strip()}", "--controller-kwarg")["v"]
    except ValueError:
        return name, value.strip()


def add_controller_kwarg(sp, extra: str = "") -> None:
    """The ``--controller-kwarg NAME=VALUE`` flag (repeatable) on the parser ``sp``."""
    sp.add_argument("--controller-kwarg", type=_kwarg, action="append", metavar="NAME=VALUE",
                    help="a keyword argument of your MODULE:FUNCTION factory, f(design_params, "
                         "design_trim, NAME=VALUE); VALUE a number, true/false or text; repeat"
                         + extra)


def _controller_kwargs(args, base=None) -> dict | None:
    """The factory's keyword arguments: ``base`` (a scenario file's), then the flags."""
    kwargs = dict(base or {})
    kwargs.update(args.controller_kwarg or ())
    return kwargs or None


def _preset(text: str):
    """``--preset NAME|FILE.toml``: the name, or the file's design (validated here, so a bad
    file stops the command before anything is written)."""
    from hfvctl.blocks.controllers import parse_preset

    try:
        return parse_preset(text)
    except (ValueError, FileNotFoundError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _params(args):
    from hfvctl.model.params import HFVParams, load_params

    return load_params(args.params) if getattr(args, "params", None) else HFVParams()


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _dumps(obj) -> str:
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=True) + "\n"


def _write_json(path: Path, obj) -> Path:
    from hfvctl._io import atomic_write_text

    atomic_write_text(path, _dumps(obj))
    return path


def _progress_printer(label: str):
    # progress goes to stdout: stderr carries only the error or divergence line
    def progress(t, t_final):
        print(f"  {label}: t = {t:6.1f} / {t_final:g} s", flush=True)
    return progress


def _solver(args):
    from hfvctl.sim.scenarios import SolverSettings

    d = SolverSettings()
    return SolverSettings(method=args.method or d.method,
                          rtol=args.rtol if args.rtol is not None else d.rtol)


def _design_params(args):
    from hfvctl.model.params import HFVParams, load_params

    if args.design_params is None:
        return None
    return HFVParams() if args.design_params == "nominal" else load_params(args.design_params)


def _actuator_overrides(args):
    if not args.actuator_params:
        return None
    from hfvctl import _toml

    path = Path(args.actuator_params)
    data = _toml.load(path, "actuator parameter file")
    for signal, fields in data.items():
        if not isinstance(fields, dict) or not all(isinstance(v, (int, float))
                                                    for v in fields.values()):
            raise ValueError(f"{path}: [{signal}] must hold numbers, e.g. [delta_e] u_a = 0.1")
    return data


def _disturbances(args):
    if not getattr(args, "disturbance", None):
        return None
    from hfvctl.sim.disturbances import load_disturbances

    return load_disturbances(args.disturbance)


def _actuator_blocks(args, base=None):
    blocks = dict(base or {})
    for flag, signal in (("actuator_phi", "Phi"), ("actuator_de", "delta_e")):
        if getattr(args, flag, None):
            blocks[signal] = getattr(args, flag)
    return blocks or None


def workers_of(args) -> int:
    """The worker count of ``--workers`` / ``--scheduler`` (default min(2, CPUs)), checked:
    ``--workers`` sizes a local pool or cluster, not a running scheduler's."""

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler not in (None, "local") and args.workers is not None:
        raise ValueError("--workers sizes a local process pool or local Dask cluster; with "
                         f"--scheduler {args.scheduler} the cluster's own workers run the tasks")
    if args.scheduler is not None:
        from hfvctl.studies.campaign import _require_dask

        _require_dask()
    return args.workers or max(1, min(2, os.cpu_count() or 1))
