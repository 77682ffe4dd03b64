"""Scenario files: every :class:`~hfvctl.sim.scenarios.Scenario` field in TOML, and back.

``hfvctl simulate`` writes ``scenario.toml`` next to its results; running
``hfvctl simulate --scenario DIR/scenario.toml`` reproduces the run to the
last digit (floats are written in their shortest round-trip form). A block
of your own travels as its ``"MODULE:FUNCTION"`` name; a Python object
cannot be written; the keyword arguments a factory of your own is called
with are a ``[controller_kwargs]`` table (values only: the file names no
code beyond the controller's own name). A named preset is written as its name (``preset =
"robust"``); a design used as a preset (``--preset FILE.toml``) as its
contents, a ``[preset]`` table with a table per stage (never a path).

Reading a file imports nothing; :func:`code_references` lists the
``MODULE:FUNCTION`` names a scenario would import when it runs, so that the
CLI can refuse the ones the user did not give on the command line.

Examples
--------
>>> from hfvctl.sim.scenarios import Scenario
>>> from hfvctl.sim.scenario_file import scenario_from_toml, scenario_to_toml
>>> sc = Scenario(case="hysteresis", V_c=7900.0, t_final=50.0)
>>> scenario_from_toml(scenario_to_toml(sc)) == sc
True
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from hfvctl import __version__, _toml
from hfvctl._io import atomic_write_text
from hfvctl.blocks.controllers import ControllerParams, preset_from_dict, preset_to_dict
from hfvctl.model.envelope import Envelope
from hfvctl.model.params import HFVParams
from hfvctl.sim.disturbances import Disturbances
from hfvctl.sim.integrate import SolverSettings
from hfvctl.sim.scenarios import Scenario

__all__ = ["scenario_to_dict", "scenario_from_dict", "scenario_to_toml", "scenario_from_toml",
           "save_scenario", "load_scenario", "code_references"]

_SCALARS = ("case", "controller", "preset", "t_final", "V_c", "h_c", "V0", "h0", "d_V",
            "d_gamma", "d_Q", "sample_rate", "servo_tau", "seed")
_TABLES = ("solver", "envelope", "params", "design_params", "design", "actuator_overrides",
           "actuator_blocks", "disturbances", "controller_kwargs")


def _named(value, what: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"cannot write a scenario whose {what} is a Python object "
                         f"({type(value).__name__}); give it as 'MODULE:FUNCTION'")
    return value


def scenario_to_dict(sc: Scenario) -> dict:
    """Plain data of every field (``None`` fields left out)."""
    d: dict = {k: getattr(sc, k) for k in _SCALARS}
    d["controller"] = _named(sc.controller, "controller")
    if isinstance(sc.preset, ControllerParams):  # its contents, a table: a file travels whole
        d["preset"] = preset_to_dict(sc.preset)
    solver = dataclasses.asdict(sc.solver)
    if solver["max_step"] == math.inf:
        del solver["max_step"]
    d["solver"] = solver
    d["envelope"] = dataclasses.asdict(sc.envelope)
    d["params"] = sc.params.to_dict()
    if sc.design_params is not None:
        d["design_params"] = sc.design_params.to_dict()
    if sc.design is not None:
        d["design"] = preset_to_dict(sc.design)
    if sc.actuator_overrides:
        d["actuator_overrides"] = {s: dict(f) for s, f in sc.actuator_overrides.items()}
    if sc.actuator_blocks:
        d["actuator_blocks"] = {s: _named(b, f"{s} actuator")
                                for s, b in sc.actuator_blocks.items()}
    if sc.disturbances is not None:
        d["disturbances"] = sc.disturbances.to_dict()
    if sc.controller_kwargs:
        d["controller_kwargs"] = dict(sc.controller_kwargs)
    return d


def scenario_from_dict(data: dict, source: str = "scenario") -> Scenario:
    """A :class:`Scenario` from :func:`scenario_to_dict`'s data; unknown keys are refused."""
    data = dict(data)
    data.pop("hfvctl_version", None)
    unknown = sorted(set(data) - set(_SCALARS) - set(_TABLES))
    if unknown:
        raise ValueError(f"{source}: unknown scenario key(s) {unknown}; expected some of "
                         f"{list(_SCALARS + _TABLES)}")
    kw = {k: data[k] for k in _SCALARS if k in data}
    if isinstance(data.get("preset"), dict):
        kw["preset"] = preset_from_dict(data["preset"], f"{source}: [preset]")

    def build(key, make):
        if key in data:
            try:
                kw[key] = make(data[key])
            except TypeError as exc:  # an unknown or missing field of the table
                raise ValueError(f"{source}: [{key}]: {exc}") from None

    build("solver", lambda t: SolverSettings(**t))
    build("envelope", lambda t: Envelope(**t))
    build("params", HFVParams.from_dict)
    build("design_params", HFVParams.from_dict)
    if "design" in data:
        kw["design"] = preset_from_dict(data["design"], f"{source}: [design]")
    build("actuator_overrides", lambda t: {s: dict(f) for s, f in t.items()})
    build("actuator_blocks", dict)
    if "controller_kwargs" in data:
        kw["controller_kwargs"] = data["controller_kwargs"]
    build("disturbances", lambda t: Disturbances.from_dict(t, f"{source} [disturbances]"))
    try:
        return Scenario(**kw)
    except TypeError as exc:
        raise ValueError(f"{source}: {exc}") from None


def code_references(sc: Scenario) -> list[tuple[str, str]]:
    """The ``MODULE:FUNCTION`` names ``sc`` imports when it runs, as ``(what, name)``.

    ``what`` is ``controller`` or ``<signal> actuator``. Reading a scenario
    file imports nothing: running it imports these.
    """
    refs = []
    if isinstance(sc.controller, str) and ":" in sc.controller:
        refs.append(("controller", sc.controller))
    for signal, block in (sc.actuator_blocks or {}).items():
        if isinstance(block, str):
            refs.append((f"{signal} actuator", block))
    return refs


def scenario_to_toml(sc: Scenario) -> str:
    """TOML text of ``sc`` with the hfvctl version that wrote it."""
    return (f"# hfvctl scenario, written by hfvctl {__version__}\n"
            f'hfvctl_version = "{__version__}"\n' + _toml.dumps(scenario_to_dict(sc)))


def scenario_from_toml(text: str, source: str = "scenario") -> Scenario:
    """Read a scenario written by :func:`scenario_to_toml` (or by hand)."""
    return scenario_from_dict(_toml.loads(text, source), source)


def save_scenario(sc: Scenario, path) -> Path:
    """Write ``sc`` to ``path`` atomically."""
    path = Path(path)
    atomic_write_text(path, scenario_to_toml(sc))
    return path


def load_scenario(path) -> Scenario:
    """Read a scenario file."""
    return scenario_from_dict(_toml.load(path), str(path))
