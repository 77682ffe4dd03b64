"""What every command shares: exit codes, argument types, the options that several commands
take (solver, disturbances, presets, controller keyword arguments, workers) and JSON output.

Commands import this module; it imports no command (the CLI's one direction).
"""

from __future__ import annotations

import argparse
import csv
import io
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


def _nonnegative_float(text: str) -> float:
    value = _finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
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


def executor_options(sp, workers_help: str = "worker processes") -> None:
    """``--workers`` and ``--scheduler``: where a study runs (:func:`workers_of` reads
    them)."""
    sp.add_argument("--workers", type=int, default=None,
                    help=f"{workers_help} (default min(2, CPUs); 1: serial)")
    sp.add_argument("--scheduler", metavar="ADDRESS|FILE|local",
                    help="run on Dask: 'local' starts a scheduler and workers on 127.0.0.1")


def workers_of(args) -> int:
    """The worker count of ``--workers`` / ``--scheduler`` (default min(2, CPUs)), checked:
    ``--workers`` sizes a local pool or cluster, not a running scheduler's."""

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler not in (None, "local") and args.workers is not None:
        raise ValueError("--workers sizes a local process pool or local Dask cluster; with "
                         f"--scheduler {args.scheduler} the cluster's own workers run the tasks")
    if args.scheduler is not None:
        from hfvctl.studies.executor import require_dask

        require_dask()
        if args.scheduler != "local":
            check_scheduler(args.scheduler)
    return args.workers or max(1, min(2, os.cpu_count() or 1))


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too)
        self.exit(EXIT_BAD_INPUT, f"hfvctl: error: {printable(message)}\n")


def _cplx(re, im) -> str:
    return f"{re:+.4f}" if abs(im) < 1e-12 else f"{re:+.4f} {im:+.4f}j"


def _csv_text(result) -> str:
    from hfvctl.loop.closedloop import OUTPUT_UNITS

    buf = io.StringIO()
    w = csv.writer(buf)
    names = list(result.output_labels)
    w.writerow(["t [s]"] + [f"{n} [{OUTPUT_UNITS.get(n, '-')}]" for n in names])
    data = np.vstack([result.t, result.outputs]).T
    for row in data:
        w.writerow([f"{v:.10g}" for v in row])
    return buf.getvalue()


def _stem(scenario) -> str:
    return f"{scenario.case}_{scenario.controller_name.replace(':', '.')}"


#: Seconds a scheduler has to accept a connection before the command is refused.
SCHEDULER_TIMEOUT = 3.0


def check_scheduler(scheduler: str, timeout: float = SCHEDULER_TIMEOUT) -> None:
    """Refuse a Dask scheduler nobody answers at, before any work (and any file) is made:
    one TCP connection to its address (a scheduler file's ``address``), then Dask's own
    handshake (a port that accepts but does not answer as a scheduler would otherwise
    hold the client for tens of seconds), ``timeout`` s each."""
    import socket
    from urllib.parse import urlsplit

    address = scheduler
    if os.path.isfile(scheduler):
        try:
            address = json.loads(Path(scheduler).read_text())["address"]
        except (ValueError, KeyError, OSError) as exc:
            raise ValueError(f"--scheduler {scheduler!r}: not a Dask scheduler file ({exc})") \
                from None
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise ValueError(f"--scheduler {scheduler!r}: expected HOST:PORT, tcp://HOST:PORT, "
                         "a scheduler file or 'local'")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise ValueError(f"--scheduler {scheduler!r}: no scheduler answers at {host}:{port} "
                         f"within {timeout:g} s ({exc.strerror or exc}); nothing was run or "
                         "written") from None
    if not _dask_handshake(f"{parts.scheme or 'tcp'}://{host}:{port}", timeout):
        raise ValueError(f"--scheduler {scheduler!r}: no scheduler answers at {host}:{port} "
                         f"within {timeout:g} s (it accepts connections but does not answer "
                         "Dask's handshake); nothing was run or written")


def _dask_handshake(address: str, timeout: float) -> bool:
    """Whether ``address`` completes Dask's comm handshake within ``timeout`` s."""
    import asyncio

    from distributed.comm import connect
    from distributed.security import Security

    # TLS and other settings from Dask's configuration, as the client will use them
    args = Security().get_connection_args("client")

    async def probe() -> bool:
        try:
            comm = await asyncio.wait_for(connect(address, timeout=timeout, **args), timeout)
        except Exception:  # refused, timed out, closed, not Dask: not a scheduler to use
            return False
        await comm.close()
        return True

    return asyncio.run(probe())


def check_out(out) -> None:
    """Refuse an ``--out`` that cannot be the output directory before any work is done: a
    regular file, a path through a file, or a folder this process may not write in."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {str(path)!r} is a file, not a directory")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"--out {str(path)!r}: {str(parent)!r} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {str(path)!r}: {str(parent)!r} is not writable")


def printable(text) -> str:
    """``text`` for a terminal: control characters (a newline, an escape sequence from a
    file's string) shown escaped, as ``\\n`` or ``\\x1b``, so that one line stays one line
    and a file cannot drive the terminal."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


# ---------------------------------------------------------------- options several commands take

#: Names the parser offers before any library module is imported (python-control costs
#: seconds to import): tests/test_cli_registry.py checks them against the library's.
PRESET_NAMES = ("paper", "tuned", "tuned_floor", "robust")
CASE_NAMES = ("ideal", "deadzone", "hysteresis")
BACKEND_NAMES = ("compiled", "interconnect")


def preset_help() -> str:
    return (f"a preset name ({', '.join(PRESET_NAMES)}) or a preset file FILE.toml "
            "('hfvctl preset NAME > FILE.toml' writes one to start from); for the "
            "observer law the base of its back-stepping part (its own default robust "
            "under the default tuned: --controller-kwarg preset=tuned for tuned)")


def flight_condition(sp) -> None:
    """``--V``, ``--h``, ``--params``, ``--json``: the options of ``trim`` and ``linearize``."""
    sp.add_argument("--V", type=_positive_float, default=7700.0, help="speed [ft/s]")
    sp.add_argument("--h", type=_finite_float, default=85000.0, help="altitude [ft]")
    sp.add_argument("--params", help="parameter file (.toml or .json)")
    sp.add_argument("--json", action="store_true", help="print JSON")


def run_options(sp, defaults: bool = True, own_blocks: bool = True) -> None:
    """The options of a command that runs simulations.

    ``defaults=False`` leaves them unset (``simulate``: only the flags given override
    ``--scenario``); ``own_blocks=False`` for a command that runs the built-in blocks on
    the compiled loop only.
    """
    from hfvctl.sim.integrate import METHODS, SolverSettings

    d = (lambda v: v) if defaults else (lambda v: None)
    sp.add_argument("--preset", type=_preset, default=d("tuned"), metavar="NAME|FILE.toml",
                    help=preset_help() + ("" if defaults else "; default tuned"))
    sp.add_argument("--t-final", type=_positive_float, default=d(200.0), help="horizon [s]")
    if own_blocks:
        sp.add_argument("--backend", choices=list(BACKEND_NAMES) + ["fast"], default="compiled",
                        help="compiled (the loop traced into CasADi; 'fast' is its old "
                             "name) or interconnect (python-control's dynamics)")
    sp.add_argument("--method", choices=list(METHODS), default=None,
                    help=f"integrator, default {SolverSettings().method} (CVODE-*: CasADi's "
                         "CVODES on the compiled backend, scikit-sundae on interconnect; "
                         "others solve_ivp)")
    sp.add_argument("--rtol", type=_positive_float, default=None,
                    help=f"relative tolerance, default {SolverSettings().rtol:g} "
                         "(range per method: see README)")
    sp.add_argument("--sample-rate", type=_positive_float, default=d(20.0),
                    help="output samples per second [Hz]")
    if own_blocks:
        sp.add_argument("--actuator-phi", metavar="MODULE:FUNCTION",
                        help="a Phi actuator of your own: f('Phi') -> system")
        sp.add_argument("--actuator-de", metavar="MODULE:FUNCTION",
                        help="a delta_e actuator of your own: f('delta_e') -> system")
        sp.add_argument("--params", help="parameter file (.toml or .json)")
    sp.add_argument("--no-figures", action="store_true")
    sp.add_argument("--out", required=True, help="output directory")
