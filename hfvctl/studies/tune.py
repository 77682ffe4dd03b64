"""Tune a controller against requirements over many plant models (SPEC 11, "Tuning").

A simulation-based tuner in the spirit of MATLAB's ``systune`` over an array of
models: tunable fields of a preset with ranges (or ``kw.NAME``, the keyword
arguments of a controller factory of your own, :class:`FactoryDesign`), a model set (the nominal
model, N dispersed samples at a level, optional worst samples found by
:mod:`hfvctl.studies.worstcase`, optional disturbance profiles applied to every model),
hard requirements that must hold on every model (``envelope``, ``no
chattering``, any bound of :mod:`hfvctl.studies.requirements`), and a soft objective
(a mean, median, extreme or quantile of a row metric over the set).

The search is CMA-ES (pycma) in the unit box of the tunables (a log range is
searched in log; an ``int`` keyword argument is a line cut into one equal share
per integer), started at the base preset. A candidate's cost is its
objective if every model meets every hard requirement, otherwise
``INFEASIBLE`` plus its violation (the mean over models of log(1 + max(0, −ρ)),
ρ the smallest robustness of a model; a run that did not reach its horizon
counts ``UNFINISHED`` more): any feasible candidate ranks before any
infeasible one, and infeasible ones are ranked by how far they miss, so the
search first keeps every run going, then finds feasibility, then improves the
objective.

Every model run is a campaign task (:func:`hfvctl.studies.campaign.sample_record`):
dispersed sample i is run i of ``hfvctl campaign --seed SEED`` (the same
truth and noise seed, so the models see common random numbers across
candidates), run by the campaign executors, committed to ``out/store.sqlite``
as it arrives. A rerun replays the store to the optimiser (deterministic given
its seed and what it was told) and runs only what is missing: a tune killed
at any point resumes without running a committed evaluation again.

Every tune ends with a validation on models it never saw: a campaign of
``validation`` samples at the same level on another seed, run for the tuned
design, the base design and any comparison presets, reported beside the
training set.

Examples
--------
>>> from hfvctl.studies.tune import parse_tunables, TuneSpec
>>> tun = parse_tunables({"h": {"k": [0.05, 2.0, "log"]}, "V": {"ki": [0.0, 30.0]}})
>>> [(t.field, t.low, t.high, t.scale) for t in tun]
[('h.k', 0.05, 2.0, 'log'), ('V.ki', 0.0, 30.0, 'lin')]
>>> spec = TuneSpec(tunables=tun, models=4, dispersion="20%")
>>> spec.n_models, round(float(spec.start()[0]), 4)  # tuned's h.k = 0.2 in [0.05, 2] (log)
(5, 0.3758)
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import ClassVar

import numpy as np

from hfvctl import _toml
from hfvctl.blocks.actuators import ACTUATOR_CASES
from hfvctl.blocks.controllers import (
    STAGES,
    ControllerParams,
    get_preset,
    preset_to_dict,
)
from hfvctl.loop.closedloop import check_controller_kwargs
from hfvctl.studies.campaign import CampaignSpec, variate_record, wilson_interval
from hfvctl.studies.dispersions import (
    DispersionSpec,
    sample_generator,
)
from hfvctl.studies.engine import Session
from hfvctl.studies.executor import Executor
from hfvctl.studies.requirements import Requirement, parse_requirements
from hfvctl.studies.settings import KeyedStudy, RunSettings, spec_toml, with_run_settings

__all__ = ["Tunable", "FactoryDesign", "design_to_dict", "parse_tunables", "load_tunables",
           "tunables_to_toml", "TuneSpec",
           "Objective", "parse_objective", "TuneResult", "tune", "validate", "evaluate_model",
           "worst_variates", "nominal_scenario", "INFEASIBLE", "UNFINISHED", "model_violation",
           "OPTIMISERS"]

#: Cost offset of a candidate that misses a hard requirement on some model: above any
#: feasible objective (the objectives are errors in ft, ft/s or robustness, far below).
INFEASIBLE = 1e9
#: Violation of a model whose run did not reach its horizon, beyond its envelope shortfall:
#: more than log(1 + v) of any finished run (v < 1e40), so finishing comes first.
UNFINISHED = 100.0
#: Optimisers of :attr:`TuneSpec.optimiser`.
OPTIMISERS = ("cma", "random")
_SCALES = ("lin", "log", "int")
_INT_MINSTD = 0.2  # pycma's integer_std_lower_bound_limit, in integer steps
_STAGE_NUMERIC = ("k", "varsigma", "r", "c", "error_scale", "iota_floor", "Nhat0", "ki")
_TOP_NUMERIC = ("iota_num", "iota_offset", "iota0")
#: Prefix of a tunable keyword argument of a factory of your own (``kw.gain``).
KW = "kw"


# ------------------------------------------------------------------ tunables

@dataclass(frozen=True)
class Tunable:
    """One tunable field of a preset and its range."""

    field: str
    """``STAGE.FIELD`` (``h.k``, ``V.ki``, ``Q.iota_floor``), a top-level numeric field
    (``iota_num``, ``iota_offset``, ``iota0``), or ``kw.NAME``: keyword argument ``NAME``
    of a controller factory of your own (:class:`FactoryDesign`)."""
    low: float
    """Lower bound [the field's unit]."""
    high: float
    """Upper bound [the field's unit], > ``low``."""
    scale: str = "lin"
    """``lin``, ``log`` (searched in log10; needs 0 < low) or ``int`` (a ``kw.NAME`` only,
    integer bounds: the unit line cut into one equal share per integer, which the factory
    receives as an ``int``)."""

    def __post_init__(self) -> None:
        stage, _, name = self.field.partition(".")
        if not ((stage in STAGES and name in _STAGE_NUMERIC) or
                (not name and stage in _TOP_NUMERIC) or (stage == KW and name.isidentifier())):
            raise ValueError(f"unknown tunable field {self.field!r}; expected STAGE.FIELD with "
                             f"STAGE in {list(STAGES)} and FIELD in {list(_STAGE_NUMERIC)}, "
                             f"one of {list(_TOP_NUMERIC)}, or kw.NAME (a keyword argument of "
                             "a factory of your own)")
        for name in ("low", "high"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"tunable {self.field}: {name} must be a finite number, "
                                 f"got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.scale not in _SCALES:
            raise ValueError(f"tunable {self.field}: unknown scale {self.scale!r}; expected "
                             f"one of {_SCALES}")
        if not self.low < self.high:
            raise ValueError(f"tunable {self.field}: the range needs low < high, got "
                             f"[{self.low:g}, {self.high:g}]")
        if self.scale == "log" and self.low <= 0:
            raise ValueError(f"tunable {self.field}: a log range must lie above 0, got "
                             f"[{self.low:g}, {self.high:g}] (use 'lin' to include 0)")
        if self.scale == "int":
            if self.keyword is None:
                raise ValueError(f"tunable {self.field}: the 'int' scale is for a factory's "
                                 "keyword arguments (kw.NAME); preset fields are real")
            if not (self.low.is_integer() and self.high.is_integer()):
                raise ValueError(f"tunable {self.field}: an 'int' range needs integer bounds, "
                                 f"got [{self.low:g}, {self.high:g}]")

    def value(self, u: float) -> float | int:
        """The field's value at unit coordinate ``u`` in [0, 1] (an ``int`` for the
        ``int`` scale: [0, 1] cut into one equal share per integer)."""
        u = min(1.0, max(0.0, float(u)))
        if self.scale == "log":
            return float(10.0 ** (math.log10(self.low) + u * (math.log10(self.high)
                                                              - math.log10(self.low))))
        if self.scale == "int":
            count = self.high - self.low + 1
            return int(self.low + min(count - 1, math.floor(u * count)))
        return self.low + u * (self.high - self.low)

    def unit(self, value: float) -> float:
        """The unit coordinate of ``value`` (outside [0, 1] if outside the range; an
        integer's share's centre for the ``int`` scale)."""
        if self.scale == "int":
            return (value - self.low + 0.5) / (self.high - self.low + 1)
        if self.scale == "log":
            return (math.log10(value) - math.log10(self.low)) / \
                (math.log10(self.high) - math.log10(self.low))
        return (value - self.low) / (self.high - self.low)

    @property
    def keyword(self) -> str | None:
        """``NAME`` of a ``kw.NAME`` tunable, else ``None``."""
        stage, _, name = self.field.partition(".")
        return name if stage == KW else None

    def get(self, design: ControllerParams | FactoryDesign) -> float:
        """The field's value in ``design`` (NaN if the design has no such field: a preset
        compared with a tune of a factory's keyword arguments)."""
        if isinstance(design, FactoryDesign) != (self.keyword is not None):
            return math.nan  # a preset field of a factory, or a keyword of a preset
        if self.keyword is not None:
            v = design.kwargs.get(self.keyword)
            numeric = isinstance(v, (int, float)) and not isinstance(v, bool)
            return float(v) if numeric else math.nan
        stage, _, name = self.field.partition(".")
        return float(getattr(getattr(design, stage), name) if name else getattr(design, stage))


@dataclass(frozen=True)
class FactoryDesign:
    """A candidate of a tune over a factory's keyword arguments: the factory
    ``f(design_params, design_trim, **kwargs)`` named ``controller``, and its ``kwargs``."""

    controller: str
    """``MODULE:FUNCTION`` of the factory."""
    kwargs: dict
    """Its keyword arguments (numbers, booleans, strings)."""
    name: str = "tuned"
    """A label (``base``, ``MODULE:FUNCTION-tune3``)."""

    def to_dict(self) -> dict:
        """Plain data: what a store keeps and ``tune.json`` reports."""
        return {"controller": self.controller, "controller_kwargs": dict(self.kwargs)}


#: A candidate design: a preset of ``aatc``/``catc``, or a factory with keyword arguments.
Design = ControllerParams | FactoryDesign


def design_to_dict(design: Design) -> dict:
    """A candidate as plain data: a preset's fields, or a factory and its keyword arguments."""
    return design.to_dict() if isinstance(design, FactoryDesign) else preset_to_dict(design)


def parse_tunables(data: Mapping, source: str = "tunables") -> tuple[Tunable, ...]:
    """Tunables from a TOML table: ``h.k = [0.05, 2.0, "log"]`` (dotted keys, i.e. a table
    per stage), ``iota0 = [0.01, 1.0]`` or ``kw.gain = [0.1, 10.0, "log"]`` (a keyword
    argument of a factory of your own); the scale defaults to ``lin``.

    A range that is not ``[low, high]`` or ``[low, high, scale]``, an unknown field,
    ``low >= high`` or a log range through 0 raise a ``ValueError`` naming ``source``.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: tunables are a table, got {type(data).__name__}")
    items: list[tuple[str, object]] = []
    for key, value in data.items():
        if isinstance(value, Mapping):
            if key not in STAGES and key != KW:
                raise ValueError(f"{source}: unknown stage [{key}]; expected one of "
                                 f"{list(STAGES)}, or [kw] (a factory's keyword arguments)")
            items += [(f"{key}.{name}", v) for name, v in value.items()]
        else:
            items.append((key, value))
    if not items:
        raise ValueError(f"{source}: no tunables (write e.g. h.k = [0.05, 2.0, \"log\"])")
    out = []
    for name, rng in items:
        if not (isinstance(rng, (list, tuple)) and len(rng) in (2, 3)):
            raise ValueError(f"{source}: {name} = {rng!r}; a range is [low, high] or "
                             "[low, high, \"lin\" | \"log\" | \"int\"]")
        try:
            out.append(Tunable(name, rng[0], rng[1], *(rng[2:] or ["lin"])))
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None
    return tuple(out)


def load_tunables(path: str | os.PathLike[str]) -> tuple[Tunable, ...]:
    """Read a tunables file (TOML, :func:`parse_tunables`)."""
    path = Path(path)
    return parse_tunables(_toml.loads(path.read_text(encoding="utf-8"), str(path)), str(path))


def tunables_to_toml(tunables: Sequence[Tunable]) -> str:
    """The tunables as a file :func:`load_tunables` reads back (dotted keys, in order: the
    order is the search's)."""
    return "".join(f'{t.field} = [{t.low!r}, {t.high!r}, "{t.scale}"]\n' for t in tunables)


def apply_values(base: ControllerParams | FactoryDesign, tunables: Sequence[Tunable],
                 values: Sequence[float], name: str = "tuned"
                 ) -> ControllerParams | FactoryDesign:
    """``base`` with each tunable field set to its value (validated as a preset)."""
    if isinstance(base, FactoryDesign):
        return FactoryDesign(base.controller, {**base.kwargs, **{
            t.keyword: int(round(v)) if t.scale == "int" else float(v)
            for t, v in zip(tunables, values)}}, name)
    changes = {}
    for t, v in zip(tunables, values):
        stage, _, fname = t.field.partition(".")
        changes[f"{stage}__{fname}" if fname else stage] = float(v)
    return base.replace(name=name, **changes)


# ------------------------------------------------------------------ objective

_AGG = re.compile(r"^\s*(?:(minimi[sz]e|maximi[sz]e)\s+)?(mean|median|max|min|p(\d+(?:\.\d+)?))"
                  r"\s*\(\s*(?:(abs)\s*\(\s*([^()\s]+)\s*\)|([^()\s]+))\s*\)\s*$")


@dataclass(frozen=True)
class Objective:
    """A soft objective: an aggregate over the model set of one row metric."""

    text: str
    """As written, e.g. ``p95(max_abs_e_h_after_20s)``, ``maximize min(rho)``."""
    aggregate: str
    """``mean``, ``median``, ``max``, ``min`` or ``pNN`` (NN-th percentile, numpy's linear
    interpolation)."""
    metric: str
    """A row column, or ``rho`` (a model's smallest hard-requirement robustness)."""
    absolute: bool = False
    """Aggregate |metric|."""
    maximize: bool = False
    """Maximise instead of minimise."""

    def value(self, rows: Sequence[Mapping], rhos: Sequence[float]) -> float:
        """The aggregate over the models (NaN if any model's value is not finite)."""
        v = np.array([rho if self.metric == "rho" else _num(row.get(self.metric))
                      for row, rho in zip(rows, rhos)], dtype=float)
        if self.absolute:
            v = np.abs(v)
        if not v.size or not np.all(np.isfinite(v)):
            return math.nan
        a = self.aggregate
        if a.startswith("p"):
            return float(np.percentile(v, float(a[1:])))
        return float(getattr(np, a)(v))


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def parse_objective(text: str, columns: Mapping[str, str] | None = None) -> Objective:
    """Parse ``[minimize|maximize] AGG(METRIC)`` or ``AGG(abs(METRIC))``; ``METRIC`` is a
    numeric row column (checked against ``columns``) or ``rho``."""
    m = _AGG.match(text) if isinstance(text, str) else None
    if m is None:
        raise ValueError(f"objective {text!r}: expected '[minimize|maximize] AGG(METRIC)' with "
                         "AGG mean, median, max, min or pNN, e.g. 'p95(max_abs_e_h_after_20s)'"
                         " or 'maximize min(rho)'")
    direction, agg, pct, absolute, abs_metric, metric = m.groups()
    if pct is not None and not 0.0 <= float(pct) <= 100.0:
        raise ValueError(f"objective {text!r}: a percentile must be in [0, 100]")
    metric = abs_metric or metric
    if metric != "rho" and columns is not None:
        if metric not in columns or columns[metric] not in ("REAL", "INTEGER"):
            numeric = sorted(c for c, t in columns.items() if t in ("REAL", "INTEGER")
                             and not c.startswith(("param.", "rms_")))
            raise ValueError(f"objective {text!r}: unknown metric {metric!r}; expected 'rho' or "
                             f"a numeric column of the campaign row, e.g. {numeric[:12]}")
    return Objective(text.strip(), agg, metric, bool(absolute),
                     bool(direction and direction.startswith("maxim")))


# ------------------------------------------------------------------ the spec

@with_run_settings(dispersion="20%")
@dataclass(frozen=True)
class TuneSpec(KeyedStudy):
    """What a tune runs. Every field is data (stored with the tune)."""

    KIND: ClassVar[str] = "tune"

    tunables: tuple[Tunable, ...]
    """The fields searched and their ranges."""
    controller: str = "aatc"
    """``aatc`` (the design itself), ``catc`` (:func:`hfvctl.blocks.controllers.catc` of it), or
    ``MODULE:FUNCTION``: a factory of your own ``f(design_params, design_trim, **kwargs)``
    whose ``kw.NAME`` tunables are searched (its blocks are traced and compiled like the
    built-ins, :mod:`hfvctl.sim.tracing`)."""
    case: str = "hysteresis"
    """Actuator case of every model."""
    requirements: tuple[str, ...] = ("envelope", "no chattering")
    """Hard requirements (:mod:`hfvctl.studies.requirements`): ρ ≥ 0 on every model."""
    objective: str = "p95(max_abs_e_h_after_20s)"
    """Soft objective (:func:`parse_objective`), over the model set."""
    models: int = 16
    """Dispersed samples in the model set [-], ≥ 0 (the nominal model is always in)."""
    seed: int = 0
    """Seed of the samples (run i of ``hfvctl campaign --seed SEED``), their noise and
    the optimiser."""
    worst: tuple[tuple[float, ...], ...] = ()
    """Extra models as variate vectors (one per dispersion, e.g. from a worst-case search's
    ``worstcase.json``, :func:`worst_variates`)."""
    budget: int = 60
    """Candidates evaluated [-], ≥ 1 (the base design first); each runs every model."""
    sigma0: float = 0.2
    """CMA-ES initial step in the unit box of the tunables, in (0, 1]."""
    popsize: int | None = None
    """Candidates per CMA-ES generation (default pycma's 4 + 3 ln d)."""
    optimiser: str = "cma"
    """``cma`` (CMA-ES, the default: in analysis/tune_choice.py it kept 14-20 of 48
    candidates feasible where random draws kept 1-3) or ``random`` (uniform draws in the
    unit box, in batches of the same size: the baseline)."""
    min_disk_margin: float = 0.0
    """Hard requirement on the candidate's linear loops [-]: the symmetric disk margin α of
    each loop :func:`hfvctl.loop.stability.design_margins` breaks (δe, Φ and, in the rate form,
    ḣ_cmd; nominal cruise, 0.03 s servo, as ``hfvctl stability``) at least this; 0: none.
    α = 0.6 guarantees gains 0.54-1.86 and ±33° at once. Computed once per candidate on
    the nominal model's worker and counted in that model's ρ (``rho_margin``), so the
    simulations' ranking and the margin share one cost (``systune``'s margin goal)."""
    controller_kwargs: dict | None = None
    """A factory's keyword arguments that are not tuned, and the start value of those that
    are (a ``kw.NAME`` tunable without one starts at the centre of its range: the
    geometric centre of a log range)."""
    run: RunSettings = field(default_factory=lambda: RunSettings(dispersion="20%"))
    """What every model run shares (:class:`hfvctl.studies.settings.RunSettings`; a tune's
    dispersion defaults to 20 %); each setting is also a keyword and an attribute. Its
    ``preset`` is the base design: the start point, and every field not tuned (of
    ``aatc``/``catc``)."""

    def __post_init__(self) -> None:
        self._check_tunables()
        if isinstance(self.requirements, str):
            object.__setattr__(self, "requirements", (self.requirements,))
        if not self.requirements:
            raise ValueError("a tune needs at least one hard requirement (e.g. 'envelope')")
        self._check_search()
        self._check_start()

    def _check_tunables(self) -> None:
        """Counts, the tunables, and whether they fit the controller."""
        for name, low in (("models", 0), ("seed", 0), ("budget", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))
        tun = tuple(self.tunables)
        if not tun or not all(isinstance(t, Tunable) for t in tun):
            raise ValueError("tunables must be a non-empty sequence of Tunable")
        names = [t.field for t in tun]
        if len(set(names)) != len(names):
            raise ValueError(f"a tunable field appears twice: {names}")
        object.__setattr__(self, "tunables", tun)
        if self.case not in ACTUATOR_CASES:
            raise ValueError(f"unknown case {self.case!r}; expected one of {ACTUATOR_CASES}")
        own = self.is_factory
        if not own and self.controller not in ("aatc", "catc"):
            raise ValueError(f"unknown controller {self.controller!r}; a tune adjusts a preset "
                             "of aatc or catc, or the keyword arguments of a factory of your own "
                             "(MODULE:FUNCTION)")
        kw = [t.field for t in tun if t.keyword is not None]
        if own and len(kw) != len(tun):
            raise ValueError(f"controller {self.controller!r} is a factory of your own: its "
                             f"tunables are its keyword arguments kw.NAME, got "
                             f"{[n for n in names if n not in kw]}")
        if not own and kw:
            raise ValueError(f"tunables {kw} are keyword arguments of a factory of your own; "
                             f"controller {self.controller!r} has a preset (pass "
                             "--controller MODULE:FUNCTION)")
        object.__setattr__(self, "controller_kwargs",
                           check_controller_kwargs(self.controller_kwargs, self.controller))

    def _check_search(self) -> None:
        """The optimiser's settings, the margin requirement and the worst samples."""
        if not (isinstance(self.sigma0, (int, float)) and 0.0 < self.sigma0 <= 1.0):
            raise ValueError(f"sigma0 must be in (0, 1], got {self.sigma0!r}")
        if self.optimiser not in OPTIMISERS:
            raise ValueError(f"unknown optimiser {self.optimiser!r}; expected one of "
                             f"{OPTIMISERS}")
        dm = self.min_disk_margin
        if isinstance(dm, bool) or not isinstance(dm, (int, float)) or not 0.0 <= dm < 2.0:
            raise ValueError(f"min_disk_margin must be a number in [0, 2) (a symmetric disk "
                             f"margin; 0: none), got {dm!r}")
        if dm > 0.0 and self.controller == "catc":
            raise ValueError("min_disk_margin needs controller 'aatc' (the margins of the "
                             "design's linear part, hfvctl stability) or a factory of your "
                             "own (those of its closed loop, hfvctl stability --controller)")
        object.__setattr__(self, "min_disk_margin", float(dm))
        p = self.popsize
        if p is not None and (isinstance(p, bool) or not isinstance(p, (int, np.integer))
                              or p < 2):
            raise ValueError(f"popsize must be an integer >= 2, got {p!r}")
        n_disp = len(self.dispersion.dispersions)
        worst = tuple(tuple(float(v) for v in z) for z in self.worst)
        for z in worst:
            if len(z) != n_disp or not all(math.isfinite(v) for v in z):
                raise ValueError(f"a worst sample needs {n_disp} finite variates (one per "
                                 f"dispersion), got {len(z)}")
        object.__setattr__(self, "worst", worst)

    def _check_start(self) -> None:
        """Where the tune starts, and what the campaign, the factory and the objective
        make of the spec (their errors now, before anything runs)."""
        self.base_preset  # noqa: B018 - the preset exists
        base = self.base
        for t in self.tunables:
            v = t.get(base)
            if not isinstance(v, float) or not math.isfinite(v):
                raise ValueError(f"tunable {t.field}: the start value "
                                 f"{(self.controller_kwargs or {}).get(t.keyword)!r} is not a "
                                 "number")
            if not t.low <= v <= t.high:
                raise ValueError(f"tunable {t.field}: the base preset's value {v:g} lies outside"
                                 f" [{t.low:g}, {t.high:g}]; the tune starts there")
            if t.scale == "int" and not v.is_integer():
                raise ValueError(f"tunable {t.field}: the start value {v:g} is not an integer "
                                 "(its scale is 'int')")
        self.campaign(self.seed)  # noqa: B018 - validates every campaign field
        self.graph_per_candidate  # noqa: B018 - builds the factory's block: its errors now
        object.__setattr__(self, "requirements", tuple(r.text for r in self.reqs))
        obj = self.objective_spec
        if obj.metric.endswith("_after_20s") and self.t_final <= 20.0:
            raise ValueError(f"objective {self.objective!r}: {obj.metric} needs a horizon "
                             f"beyond 20 s, got t_final = {self.t_final:g} s")

    @cached_property
    def base_preset(self) -> ControllerParams:
        """The preset (a name's, or the design given): the base design of ``aatc``/``catc``,
        the fields of every preset compared with a factory of your own."""
        return get_preset(self.preset, "aatc")

    @cached_property
    def base(self) -> ControllerParams | FactoryDesign:
        """The base design, candidate 0: the preset, or the factory with
        ``controller_kwargs`` (a tuned keyword argument it lacks at its range's centre)."""
        if not self.is_factory:
            return self.base_preset
        kwargs = dict(self.controller_kwargs or {})
        for t in self.tunables:
            kwargs.setdefault(t.keyword, t.value(0.5))
            v = kwargs[t.keyword]
            if t.scale == "int" and isinstance(v, float) and v.is_integer():
                kwargs[t.keyword] = int(v)  # --controller-kwarg n=2.0: the factory gets 2
        return FactoryDesign(self.controller, kwargs, "base")

    @cached_property
    def graph_per_candidate(self) -> bool:
        """True for a factory whose traced graph changes with its keyword arguments (values
        closed over rather than kept in the block's ``params``, README "tracing contract"):
        each candidate then compiles a loop of its own, so its runs decide alone whether
        machine code pays (:data:`hfvctl.studies.campaign.JIT_MIN_SAMPLES`). Found by building the
        block at two candidates (its errors surface here, before anything runs)."""
        if not self.is_factory:
            return False
        from hfvctl.loop.closedloop import ClosedLoopSpec
        from hfvctl.model.params import HFVParams
        from hfvctl.sim.tracing import structure_key

        keys = set()
        for u in (0.25, 0.75):
            d = self.design([u] * len(self.tunables))
            block = ClosedLoopSpec(controller=d.controller, controller_kwargs=d.kwargs,
                                   actuators=self.case,
                                   design_params=HFVParams()).controller_system
            keys.add(structure_key(block))
        return None in keys or len(keys) > 1

    @property
    def is_factory(self) -> bool:
        """``controller`` is a factory (``MODULE:FUNCTION`` or ``observer``), not a preset's
        law."""
        from hfvctl.loop.closedloop import takes_kwargs

        return takes_kwargs(self.controller)

    @property
    def label(self) -> str:
        """What is tuned, for titles: the preset's name or the factory's."""
        return self.controller if self.is_factory else self.base_preset.name

    @cached_property
    def reqs(self) -> tuple[Requirement, ...]:
        """The parsed hard requirements."""
        return parse_requirements(self.requirements, self.campaign(self.seed).columns())

    @cached_property
    def objective_spec(self) -> Objective:
        """The parsed objective."""
        return parse_objective(self.objective, self.campaign(self.seed).columns())

    @property
    def n_models(self) -> int:
        """Models per candidate: the nominal, the samples, the worst samples."""
        return 1 + self.models + len(self.worst)

    def campaign(self, seed: int, design: str | ControllerParams | FactoryDesign | None = None,
                 n: int | None = None) -> CampaignSpec:
        """The campaign whose run i is dispersed model i (of ``seed``), for ``design``: a
        preset runs as ``controller`` (as ``aatc`` beside a factory of your own), a
        :class:`FactoryDesign` as its factory with its keyword arguments."""
        # the run count decides whether workers compile their loops (JIT_MIN_SAMPLES)
        n = self.budget * self.n_models if n is None else n
        design = self.base if design is None else design
        if isinstance(design, FactoryDesign):
            # as given: the default name leaves the observer on its own base preset
            controller, preset = design.controller, self.preset
            kwargs = {controller: design.kwargs} if design.kwargs else None
        else:
            controller = "aatc" if self.is_factory else self.controller
            preset, kwargs = design, None
        return CampaignSpec(n=n, seed=seed, cases=(self.case,), controllers=(controller,),
                            controller_kwargs=kwargs, run=self.run, preset=preset)

    def model_set(self) -> list[tuple[int, str, tuple[float, ...]]]:
        """``(run index, kind, variates)`` of each model: the nominal (its noise seed that of
        run ``models``), the samples 0 … models − 1, the worst samples."""
        zero = tuple(0.0 for _ in self.dispersion.dispersions)
        out = [(self.models, "nominal", zero)]
        out += [(i, "sample", self.dispersion.draw(sample_generator(self.seed, i)))
                for i in range(self.models)]
        out += [(self.models + 1 + j, "worst", z) for j, z in enumerate(self.worst)]
        return out

    def start(self) -> np.ndarray:
        """The base design's unit coordinates (the CMA-ES start point)."""
        return np.array([t.unit(t.get(self.base)) for t in self.tunables])

    def design(self, u: Sequence[float], name: str = "tuned"
               ) -> ControllerParams | FactoryDesign:
        """The candidate at unit coordinates ``u``."""
        return apply_values(self.base, self.tunables, [t.value(x) for t, x in
                                                       zip(self.tunables, u)], name)

    def to_dict(self) -> dict:
        """Plain data (what the store keeps to recognise the tune on a rerun)."""
        d = {"seed": self.seed, **self.run.to_dict()}
        d.update(tunables={t.field: [t.low, t.high, t.scale] for t in self.tunables},
                 controller=self.controller, case=self.case,
                 requirements=list(self.requirements), objective=self.objective,
                 models=self.models, worst=[list(z) for z in self.worst], budget=self.budget,
                 sigma0=self.sigma0, popsize=self.popsize or 0, optimiser=self.optimiser)
        if self.min_disk_margin > 0.0:  # absent when off: a stored tune is still recognised
            d["min_disk_margin"] = self.min_disk_margin
        if self.controller_kwargs:
            d["controller_kwargs"] = dict(self.controller_kwargs)
        d["preset"] = preset_to_dict(self.base_preset)
        return d

    def columns(self) -> dict[str, str]:
        """Columns of a model row: the campaign row's, then ``evaluation``, ``model``,
        ``model_kind``, the design's tunable values ``x.<field>``, ``rho`` (the model's
        smallest hard robustness) and ``rho_1`` … (each requirement); with
        ``min_disk_margin``, ``disk_margin.<loop>`` and ``rho_margin`` (the nominal
        model's row only)."""
        cols = dict(self.campaign(self.seed).columns())
        cols.update(evaluation="INTEGER", model="INTEGER", model_kind="TEXT")
        cols.update({f"x.{t.field}": "REAL" for t in self.tunables})
        cols["rho"] = "REAL"
        cols.update({f"rho_{k}": "REAL" for k in range(1, len(self.requirements) + 1)})
        if self.min_disk_margin > 0.0:
            cols.update({f"disk_margin.{loop}": "REAL" for loop in self._margin_loops})
            cols["rho_margin"] = "REAL"
        return cols

    @property
    def _margin_loops(self) -> tuple[str, ...]:
        from hfvctl.loop.stability import margin_loops

        return ("delta_e", "Phi") if self.is_factory else margin_loops(self.base_preset)


def nominal_scenario(spec: TuneSpec, design: Design):
    """The scenario of ``design`` on the tune's nominal model: what its nominal row ran
    (:class:`hfvctl.sim.scenarios.Scenario`, e.g. to write as a scenario file)."""
    run_index, _, z = spec.model_set()[0]
    campaign = spec.campaign(spec.seed, design)
    return campaign.scenario(run_index, spec.case, campaign.controllers[0],
                             spec.dispersion.sample_at(z, actuator_case=spec.case))


def worst_variates(path: str | os.PathLike[str], dispersion: DispersionSpec
                   ) -> tuple[float, ...]:
    """The worst sample's variates from a worst-case search's ``worstcase.json``, in the
    order of ``dispersion`` (a field the search did not disperse is 0)."""
    import json

    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        variates = data["variates"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a worstcase.json with 'variates' ({exc})") from None
    known = {d.field for d in dispersion.dispersions}
    extra = sorted(set(variates) - known)
    if extra:
        raise ValueError(f"{path}: variates of fields the tune does not disperse: {extra}")
    return tuple(float(variates.get(d.field, 0.0)) for d in dispersion.dispersions)


# ------------------------------------------------------------------ one model run

def evaluate_model(spec: TuneSpec, task) -> dict:
    """Run ``task = (key, evaluation, design, seed, run index, model, kind, variates)``: a
    campaign record whose row also holds the evaluation, the model, the design's tunable
    values and the hard robustness. What a worker executes."""
    key, evaluation, design, seed, run_index, model, kind, z = task
    # a graph per candidate serves only its models; a validation runs one design on all
    campaign = spec.campaign(seed, design, spec.n_models if evaluation >= 0 and
                             spec.graph_per_candidate else None)
    record, rhos = variate_record(campaign, (run_index, spec.case, campaign.controllers[0]),
                                  z, spec.reqs, key)
    row = record["row"]
    row.update(evaluation=evaluation, model=model, model_kind=kind)
    row.update({f"x.{t.field}": t.get(design) for t in spec.tunables})
    if spec.min_disk_margin > 0.0 and kind == "nominal":
        rhos.append(_margin_robustness(spec, design, row))
    row["rho"] = min(rhos)
    return record


def _margin_robustness(spec: TuneSpec, design: Design, row: dict) -> float:
    """Write the design's disk margins into ``row``; their robustness (α_min − A)/A.

    A preset's are those of its linear part (``hfvctl stability``), a factory's those of
    its closed loop linearised at trim (``hfvctl stability --controller``)."""
    from hfvctl.loop.stability import (
        SERVO_TAU,
        closed_loop_report,
        design_margins,
        integral_stability,
    )

    try:
        # a disk margin is read off the sensitivity; it means nothing if the loop is unstable
        if isinstance(design, FactoryDesign):
            from hfvctl.loop.closedloop import ClosedLoopSpec

            report = closed_loop_report(ClosedLoopSpec(
                controller=design.controller, controller_kwargs=design.kwargs), SERVO_TAU)
            alphas = {loop: 0.0 if report["unstable"] else report["margins"][loop]
                      ["disk_margin"] for loop in spec._margin_loops}
        else:
            stable = integral_stability(design, servo_tau=SERVO_TAU).stable
            alphas = {loop: m.disk_margin if stable else 0.0
                      for loop, m in design_margins(design, servo_tau=SERVO_TAU).items()}
    except (ValueError, np.linalg.LinAlgError):  # no trim, not at rest: no margin
        alphas = {}
    alphas = {loop: a for loop, a in alphas.items() if loop in spec._margin_loops}
    row.update({f"disk_margin.{loop}": alphas.get(loop, math.nan)
                for loop in spec._margin_loops})
    smallest = min(alphas.values(), default=math.nan)
    rho = (smallest - spec.min_disk_margin) / spec.min_disk_margin
    row["rho_margin"] = rho if math.isfinite(rho) else -1.0  # unstable: α = NaN
    return row["rho_margin"]


def _same_value(stored, proposed: float) -> bool:
    stored = _num(stored)
    if math.isnan(stored) or math.isnan(proposed):  # a preset beside a factory: no such field
        return math.isnan(stored) and math.isnan(proposed)
    return math.isclose(stored, proposed, rel_tol=1e-12, abs_tol=0.0)


def _same_design(spec: TuneSpec, row: dict, task) -> str | None:
    design, run_index, z = task[2], task[4], task[7]
    if row["run"] != run_index or any(
            not _same_value(row[f"x.{t.field}"], t.get(design)) for t in spec.tunables):
        return "has another design or model than this tune proposes"
    if any(not math.isclose(row[k], v, rel_tol=1e-12, abs_tol=1e-300)
           for k, v in spec.dispersion.sample_at(z, actuator_case=spec.case).columns().items()
           if isinstance(v, float) and k in row):
        return "has another model than this tune proposes"
    return None


# ------------------------------------------------------------------ aggregate

@dataclass(frozen=True)
class Scores:
    """One design over a model set."""

    feasible: bool
    """Every model meets every hard requirement."""
    n_meeting: int
    """Models meeting every hard requirement."""
    n: int
    """Models."""
    violation: float
    """Mean over models of log(1 + max(0, −ρ))."""
    objective: float
    """The soft objective (NaN if a model has no finite value)."""
    cost: float
    """What the optimiser minimises."""
    worst_rho: float
    """The smallest ρ over the models."""
    interval_95: tuple[float, float] = field(init=False)
    """95 % Wilson score interval of ``n_meeting / n``, in percent ``(low, high)``
    (:func:`hfvctl.studies.campaign.wilson_interval`; NaN without models). Meaningful
    for held-out models, drawn independently of the tune; the training models are the
    ones the search fitted, so their fraction is biased upwards whatever its interval."""

    def __post_init__(self) -> None:
        low, high = (wilson_interval(int(self.n_meeting), int(self.n)) if self.n >= 1
                     else (math.nan, math.nan))
        object.__setattr__(self, "interval_95", (100.0 * low, 100.0 * high))


def model_violation(row: Mapping) -> float:
    """How far one model misses its hard requirements: log(1 + max(0, −ρ)) for a run that
    reached its horizon, :data:`UNFINISHED` + its envelope shortfall for one that did not.

    A run that diverged has a small |ρ| (its envelope value, in (−1, 0)), a finished run
    that misses a 1e-3 ft bound by 1 ft has ρ = −1000: without the offset a tuner would
    prefer candidates that diverge early."""
    rho = _num(row.get("rho"))
    if not math.isfinite(rho):
        rho = -1.0  # a NaN robustness is a violation
    if row.get("status", "ok") != "ok":
        return UNFINISHED + max(0.0, -rho)
    return math.log1p(max(0.0, -rho))


def score(spec: TuneSpec, rows: Sequence[Mapping]) -> Scores:
    """The cost and figures of one design from its model rows."""
    rhos = np.array([_num(r["rho"]) for r in rows], dtype=float)
    rhos = np.where(np.isfinite(rhos), rhos, -1.0)  # a NaN robustness is a violation
    violation = float(np.mean([model_violation(r) for r in rows]))
    obj = spec.objective_spec
    value = obj.value(rows, rhos)
    feasible = bool(np.all(rhos >= 0.0)) and math.isfinite(value)
    signed = -value if obj.maximize else value
    cost = float(np.clip(signed, -INFEASIBLE / 2, INFEASIBLE / 2)) if feasible else \
        INFEASIBLE + violation + (0.0 if np.any(rhos < 0) else 1.0)
    return Scores(feasible, int(np.sum(rhos >= 0.0)), len(rows), violation, value, cost,
                  float(rhos.min()))


# ------------------------------------------------------------------ the tune

@dataclass
class TuneResult:
    """A finished tune: each candidate's scores and rows, the best design."""

    spec: TuneSpec
    designs: list[Design]
    """Candidates in order (the base design first)."""
    scores: list[Scores]
    """Their scores on the training models."""
    ran: int
    """Model runs run by this call (the rest replayed from the store)."""
    validation: dict = field(default_factory=dict)
    """``{label: Scores-like dict}`` on the held-out models (:func:`validate`)."""

    @property
    def costs(self) -> np.ndarray:
        """Cost of each candidate, in order."""
        return np.array([s.cost for s in self.scores])

    @property
    def best_index(self) -> int:
        """The candidate with the smallest cost (the first of equals)."""
        return int(np.argmin(self.costs))

    @property
    def best(self) -> Design:
        """The tuned design."""
        return self.designs[self.best_index]

    def values(self, index: int | None = None) -> dict[str, float]:
        """Tunable values of a candidate (default: the best)."""
        d = self.designs[self.best_index if index is None else index]
        return {t.field: t.get(d) for t in self.spec.tunables}

    def history(self) -> list[dict]:
        """One row per candidate (``evaluations.csv``)."""
        return [{"evaluation": i, "cost": s.cost, "feasible": s.feasible,
                 "models_meeting": s.n_meeting, "models": s.n, "violation": s.violation,
                 "objective": s.objective, "worst_rho": s.worst_rho,
                 **{f"x.{k}": v for k, v in self.values(i).items()}}
                for i, s in enumerate(self.scores)]


def _model_tasks(spec: TuneSpec, evaluation: int, design: Design) -> list[tuple]:
    return [(evaluation * spec.n_models + m, evaluation, design, spec.seed, run, m, kind, z)
            for m, (run, kind, z) in enumerate(spec.model_set())]


class _Candidates:
    """Candidates in order: each design's model runs from the store where it has them, else
    through the executor; returns their costs."""

    def __init__(self, spec: TuneSpec, session: Session, study: str,
                 progress: Callable[[int, int, Scores | None], None] | None) -> None:
        self.spec, self.session, self.study = spec, session, study
        self.progress = progress
        self.designs: list[Design] = []
        self.scores: list[Scores] = []
        self.ran = 0

    @property
    def remaining(self) -> int:
        return self.spec.budget - len(self.designs)

    def __call__(self, points: Sequence[Sequence[float]],
                 designs: Sequence[Design] | None = None) -> list[float]:
        """Costs of the candidates at unit coordinates ``points`` (or of ``designs``)."""
        spec = self.spec
        start = len(self.designs)
        designs = list(designs) if designs is not None else \
            [spec.design(u, name=f"{spec.label}-tune{start + k}")
             for k, u in enumerate(points)]
        designs = designs[:self.remaining]
        tasks = [t for k, d in enumerate(designs) for t in _model_tasks(spec, start + k, d)]
        rows, ran = _evaluate(self.session, self.study, spec, tasks)
        self.ran += ran
        m = spec.n_models
        for k, d in enumerate(designs):
            self.designs.append(d)
            self.scores.append(score(spec, rows[k * m:(k + 1) * m]))
            if self.progress is not None:
                self.progress(len(self.designs), spec.budget, self.scores[-1])
        return [s.cost for s in self.scores[start:]]


def _run_cma(spec: TuneSpec, cand: _Candidates) -> None:
    from hfvctl.studies.optimiser import ask_tell

    x0 = np.clip(spec.start(), 0.0, 1.0)
    if x0.size == 1:  # pycma needs two dimensions: a one-field tune is a 1-D scipy search
        _run_scalar(spec, cand)
        return
    # an integer's share of the unit line is 1/count: keep the step at least pycma's own
    # integer floor (0.2 of an integer step, integer_std_lower_bound_limit) so the search
    # keeps comparing neighbouring integers instead of sitting on a plateau
    minstd = [_INT_MINSTD / (t.high - t.low + 1) if t.scale == "int" else 0.0
              for t in spec.tunables]
    ask_tell(x0, spec.sigma0, (0.0, 1.0), spec.seed + 1, cand, lambda: cand.remaining,
             spec.popsize, minstd)


def _popsize(spec: TuneSpec) -> int:
    return spec.popsize or 4 + int(3 * math.log(len(spec.tunables)))  # pycma's default


def _run_random(spec: TuneSpec, cand: _Candidates) -> None:
    rng = np.random.default_rng([spec.seed, 2])
    while cand.remaining > 0:
        cand(list(rng.random((_popsize(spec), len(spec.tunables)))))


def _run_scalar(spec: TuneSpec, cand: _Candidates) -> None:
    from scipy.optimize import minimize_scalar

    (t,) = spec.tunables
    if t.scale == "int":
        # a line search on a staircase re-runs the same integer: try each once instead,
        # nearest the start first (the start itself is candidate 0)
        start = t.value(float(np.clip(spec.start()[0], 0.0, 1.0)))
        for n in sorted(range(int(t.low), int(t.high) + 1), key=lambda n: (abs(n - start), n)):
            if cand.remaining <= 0:
                return
            if n != start:
                cand([[t.unit(n)]])
        return

    class Done(Exception):
        pass

    def f(u):
        if cand.remaining <= 0:
            raise Done
        return cand([[float(u)]])[0]

    try:
        minimize_scalar(f, bounds=(0.0, 1.0), method="bounded",
                        options={"maxiter": spec.budget, "xatol": 1e-4})
    except Done:
        pass


def tune(spec: TuneSpec, out: str | os.PathLike[str], workers: int = 1,
         scheduler: str | None = None, validation: int = 0, validation_seed: int | None = None,
         compare: Sequence[str | ControllerParams] = (),
         progress: Callable[[int, int, Scores | None], None] | None = None,
         executor: Executor | None = None) -> TuneResult:
    """Run (or resume) the tune ``spec``; its model runs in ``out/store.sqlite``.

    Parameters
    ----------
    spec : TuneSpec
    out : path
        Directory of the store (created). A rerun resumes.
    workers, scheduler
        As :func:`hfvctl.studies.executor.execute`: serial, a process pool, or Dask.
    validation : int
        Held-out samples (another seed) to validate on; 0: none.
    validation_seed : int, optional
        Their seed (default ``spec.seed + 1``); must differ from ``spec.seed``.
    compare : sequence
        Other presets (names or designs) validated on the same held-out samples (and
        scored on the training models).
    progress : callable, optional
        ``progress(done, budget, scores)`` after each candidate.
    executor : Executor, optional
        Workers to reuse.
    """
    vseed = spec.seed + 1 if validation_seed is None else int(validation_seed)
    if validation and vseed == spec.seed:
        raise ValueError(f"the validation seed must differ from the tuning seed {spec.seed}: "
                         "held-out samples are samples the tune never saw")
    with Session(out, executor, workers, scheduler) as session:
        _open(session, spec, "tune", "tune")
        cand = _Candidates(spec, session, "tune", progress)
        cand([], designs=[spec.base])  # the base design: the "before" of every table
        if cand.remaining > 0:
            (_run_cma if spec.optimiser == "cma" else _run_random)(spec, cand)
        result = TuneResult(spec, cand.designs, cand.scores, cand.ran)
        others = [(_label(c), get_preset(c, "aatc")) for c in compare]
        others = [(label, d) for label, d in others if d != spec.base]  # "before" already
        result.validation = {"training": _training_table(spec, result, others, session)}
        if validation:
            designs = [("result", result.best), ("before", spec.base)] + others
            result.validation["held_out"] = {
                label: dataclasses.asdict(validate(spec, d, validation, vseed, session,
                                                   f"validate-{label}"))
                for label, d in designs}
            result.validation["held_out_seed"] = vseed
            result.validation["held_out_n"] = validation
    return result


def _label(preset: str | ControllerParams) -> str:
    return preset if isinstance(preset, str) else preset.name


def _training_table(spec, result, others, session: Session) -> dict:
    table = {"result": dataclasses.asdict(result.scores[result.best_index]),
             "before": dataclasses.asdict(result.scores[0])}
    for label, design in others:
        study = _open(session, spec, f"train-{label}", "tune-training", design)
        rows, _ = _evaluate(session, study, spec, _model_tasks(spec, 0, design))
        table[label] = dataclasses.asdict(score(spec, rows))
    return table


def _evaluate(session: Session, study: str, spec: TuneSpec, tasks: Sequence) -> tuple:
    return session.evaluate(study, evaluate_model, spec, tasks,
                            lambda row, task: _same_design(spec, row, task))


def _open(session: Session, spec: TuneSpec, study: str, kind: str,
          design: Design | None = None, validation_seed: int | None = None) -> str:
    """Open ``study`` for ``spec`` (and ``design``, its validation seed) in the session's
    store, refusing a store that holds another (:func:`hfvctl.studies.engine.open_study`).
    The budget is left out of the comparison: a larger budget continues the same sequence
    of candidates (CMA-ES is told the same costs), so a tune can be extended in its
    store."""
    data = spec.to_dict()
    if design is not None:
        data["design"] = design_to_dict(design)
    if validation_seed is not None:
        data["validation_seed"] = int(validation_seed)
    return session.open(study, kind, spec_toml("tune", data, spec.run), spec.columns(),
                        ignore=("budget",))


def validate(spec: TuneSpec, design: Design, n: int, seed: int, session: Session,
             study: str) -> Scores:
    """``design`` on samples 0 … n − 1 of ``seed`` (run i of ``hfvctl campaign --seed
    SEED`` at the tune's level, case and controller), scored like a candidate, as
    ``study`` in ``session``'s store (:class:`hfvctl.studies.engine.Session`)."""
    if n < 1:
        raise ValueError(f"validation needs n >= 1 samples, got {n}")
    _open(session, spec, study, "tune-validation", design, seed)
    tasks = [(i, -1, design, seed, i, i, "held-out",
              spec.dispersion.draw(sample_generator(seed, i))) for i in range(n)]
    rows, _ = _evaluate(session, study, spec, tasks)
    return score(spec, rows)


def summary(result: TuneResult) -> dict:
    """What ``tune.json`` holds (JSON-ready, NaN as None)."""
    spec = result.spec

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):  # a Scores' interval_95 is a tuple
            return [clean(x) for x in v]
        return v

    best = result.scores[result.best_index]
    return clean({
        "best_evaluation": result.best_index, "evaluations": len(result.designs),
        "ran_now": result.ran, "feasible": best.feasible, "tuned": result.values(),
        "before": result.values(0), "best": dataclasses.asdict(best),
        "tables": result.validation, "tune": spec.to_dict(),
        "preset" if isinstance(result.best, ControllerParams) else "design":
            design_to_dict(result.best),
    })


def before_after_table(result: TuneResult) -> str:
    """A plain-text table: each design on the training and held-out models, the held-out
    fraction meeting every hard requirement as k/n with its 95 % Wilson interval."""
    obj = result.spec.objective_spec.text
    tables = result.validation
    train, held = tables.get("training", {}), tables.get("held_out", {})
    seed = tables.get("held_out_seed")
    head = (f"{'design':<14}{'train meet':>12}{'train ' + 'obj':>14}"
            f"{'held-out meet':>15}{'95 % interval':>17}{'held-out obj':>14}")
    lines = [f"objective: {obj}; meet = models meeting every hard requirement", head,
             "-" * len(head)]

    def cell(s, key):
        if s is None:
            return "—"
        if key == "meet":
            return f"{s['n_meeting']}/{s['n']}"
        if key == "interval":
            ci = s.get("interval_95")  # None, or None inside, once through tune.json
            if not ci or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in ci):
                return "—"
            return f"{ci[0]:.1f}–{ci[1]:.1f} %"
        v = s["objective"]
        return "—" if v is None or not math.isfinite(v) else f"{v:.4g}"

    for label in dict.fromkeys(list(train) + list(held)):
        a, b = train.get(label), held.get(label)
        lines.append(f"{label:<14}{cell(a, 'meet'):>12}{cell(a, 'obj'):>14}"
                     f"{cell(b, 'meet'):>15}{cell(b, 'interval'):>17}{cell(b, 'obj'):>14}")
    if held:
        lines += [f"95 % interval: Wilson score, of the held-out fraction meeting (seed {seed});",
                  "none for training: those are the models the tune fitted"]
    return "\n".join(lines)
