"""What every run of a study shares: one frozen :class:`RunSettings`.

A campaign, a worst-case search, a tune and a grid sweep differ in what they
propose (samples, candidates, points); they run the same kind of run. Its
settings (the controller preset, the truth dispersion, the disturbances, the
horizon, the output rate, the solver and the design model) live in one object,
embedded in each spec as its ``run`` field, validated once and written to the
spec's TOML by one function.

Each spec also takes the settings as keywords of its own (``CampaignSpec(n=4,
t_final=5.0)``) and reads them as attributes (``spec.t_final``):
:func:`with_run_settings` gives a spec class both, without repeating a field.

Examples
--------
>>> from hfvctl.studies.settings import RunSettings
>>> s = RunSettings(t_final=5.0, dispersion="5%")
>>> s.t_final, s.dispersion.to_dict()["level"]
(5.0, 0.05)
>>> RunSettings(t_final=-1.0)
Traceback (most recent call last):
...
ValueError: t_final must be positive and finite, got -1.0
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import ClassVar

from hfvctl import __version__, _toml
from hfvctl.blocks.controllers import PRESETS, ControllerParams, preset_to_dict
from hfvctl.sim.disturbances import Disturbances
from hfvctl.sim.integrate import SolverSettings
from hfvctl.studies.dispersions import DispersionSpec, dump_dispersion, parse_dispersion

__all__ = ["RunSettings", "RUN_FIELDS", "with_run_settings", "spec_toml", "KeyedStudy"]


@dataclass(frozen=True)
class RunSettings:
    """The settings every run of a study shares. Every field is data (it round-trips
    through a study's TOML)."""

    preset: str | ControllerParams = "tuned"
    """Controller preset: a name in ``PRESETS`` (stored by name) or a design used as a
    preset, e.g. read from a preset file (stored as its contents, a ``[preset]`` table)."""
    dispersion: DispersionSpec | str = "10%"
    """Dispersion of the truth model (a spec, a level such as ``"10%"`` or a TOML path)."""
    disturbances: Disturbances | None = None
    """Disturbance profiles; noise without its own seed gets one per run."""
    t_final: float = 200.0
    """Horizon [s]."""
    sample_rate: float = 20.0
    """Output samples per second of every run [Hz] (the burst figures are per sample)."""
    solver: SolverSettings = field(default_factory=SolverSettings)
    """Integrator settings."""
    design_model: str = "nominal"
    """``nominal``: the controller is designed on ``HFVParams()`` (SPEC 9); ``truth``:
    on the sampled truth itself (perfect model knowledge)."""

    def __post_init__(self) -> None:
        from hfvctl.sim.scenarios import Scenario

        if not (isinstance(self.preset, ControllerParams) or self.preset in PRESETS):
            raise ValueError(f"unknown preset {self.preset!r}; expected one of {tuple(PRESETS)} "
                             "or a ControllerParams")
        if isinstance(self.dispersion, str):
            object.__setattr__(self, "dispersion", parse_dispersion(self.dispersion))
        if not isinstance(self.dispersion, DispersionSpec):
            raise ValueError(f"dispersion must be a DispersionSpec or a level, got "
                             f"{type(self.dispersion).__name__}")
        if self.disturbances is not None and not isinstance(self.disturbances, Disturbances):
            raise ValueError("disturbances must be a Disturbances or None")
        if not isinstance(self.solver, SolverSettings):
            raise ValueError(f"solver must be a SolverSettings, got "
                             f"{type(self.solver).__name__}")
        for name in ("t_final", "sample_rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.design_model not in ("nominal", "truth"):
            raise ValueError(f"unknown design_model {self.design_model!r}; expected 'nominal' "
                             "or 'truth'")
        # the run's own bound on horizon x rate (what one run holds in memory), before any run
        Scenario(t_final=self.t_final, sample_rate=self.sample_rate)

    def to_dict(self) -> dict:
        """Plain data, as a study's TOML holds it (the dispersion and disturbances are
        written by their own readers' format, :func:`hfvctl.studies.campaign.spec_toml`)."""
        s = self.solver
        d = {"preset": (preset_to_dict(self.preset) if isinstance(self.preset, ControllerParams)
                        else self.preset),  # a name stays a name (old study files)
             "t_final": self.t_final, "sample_rate": self.sample_rate,
             "design_model": self.design_model,
             "solver": {"method": s.method, "rtol": s.rtol, "atol": s.atol,
                        "atol_large": s.atol_large}}
        if s.max_step != math.inf:
            d["solver"]["max_step"] = s.max_step
        return d


def spec_toml(kind: str, data: dict, run: RunSettings) -> str:
    """A study's spec as TOML (a campaign, a search, a tune): its plain ``data``, the run
    settings' dispersion and disturbances as their readers write them, and the hfvctl
    version. What a store keeps to recognise the study on a rerun."""
    out = {"hfvctl_version": __version__, **data,
           # each reader owns its format: store the data it reads back
           "dispersion": _toml.loads(dump_dispersion(run.dispersion))}
    if run.disturbances is not None:
        out["disturbances"] = run.disturbances.to_dict()
    return f"# hfvctl {kind}, written by hfvctl {__version__}\n" + _toml.dumps(out)


class KeyedStudy:
    """What a study spec whose task's key is its first element shares (a search, a tune,
    a grid): its TOML, written by :func:`spec_toml` under the class's ``KIND``."""

    KIND: ClassVar[str] = "study"

    def to_toml(self) -> str:
        """The spec as TOML (what its store holds, to recognise it on a rerun)."""
        return spec_toml(self.KIND, self.to_dict(), self.run)

    def task_index(self, task) -> int:
        """A task's key: its first element (an evaluation's or a point's index)."""
        return int(task[0])


#: The names of :class:`RunSettings`' fields, in order.
RUN_FIELDS = tuple(f.name for f in dataclasses.fields(RunSettings))


def with_run_settings(**defaults):
    """Class decorator for a frozen spec dataclass with a ``run: RunSettings`` field: its
    constructor also takes the settings as keywords (merged into ``run``, ``defaults``
    first: a tune's dispersion defaults to 20 %), and each setting reads as a property.

    ``dataclasses.replace(spec, t_final=5.0)`` works too: it calls the constructor.
    """
    def decorate(cls):
        init = cls.__init__

        def __init__(self, *args, **kwargs):
            flat = {k: kwargs.pop(k) for k in RUN_FIELDS if k in kwargs}
            run = kwargs.get("run")
            if run is None:
                run = RunSettings(**{**defaults, **flat})
            elif not isinstance(run, RunSettings):
                raise ValueError(f"{cls.__name__}.run must be a RunSettings, got "
                                 f"{type(run).__name__}")
            elif flat:
                run = dataclasses.replace(run, **flat)
            kwargs["run"] = run
            init(self, *args, **kwargs)

        __init__.__doc__ = init.__doc__
        __init__.__signature__ = _signature(init, defaults)
        cls.__init__ = __init__
        for name in RUN_FIELDS:
            setattr(cls, name, property(lambda self, n=name: getattr(self.run, n),
                                        doc=f"``run.{name}`` (:class:`RunSettings`)."))
        return cls

    return decorate


def _signature(init, defaults):
    """The constructor's signature with the settings as keyword-only parameters (what
    ``help()`` and the API reference show)."""
    import inspect

    sig = inspect.signature(init)
    base = {f.name: f for f in dataclasses.fields(RunSettings)}
    extra = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY,
                               default=defaults.get(n, base[n].default
                                                    if base[n].default is not dataclasses.MISSING
                                                    else SolverSettings()))
             for n in RUN_FIELDS]
    return sig.replace(parameters=list(sig.parameters.values()) + extra)
