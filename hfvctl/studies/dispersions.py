"""Parameter dispersions of the truth model (SPEC 9): what is uncertain, by how much, and draws.

A :class:`Dispersion` says how one field varies: a ``uniform`` or ``normal``
variate z (normal truncated at ±3σ by resampling), applied ``relative``
(value = nominal·(1 + spread·z)) or ``absolute`` (value = nominal +
spread·z). A :class:`DispersionSpec` is an ordered tuple of them, checked
as a whole when it is made, before anything runs. :meth:`DispersionSpec.sample`
turns a generator into a :class:`Sample`: the dispersed
:class:`~hfvctl.model.params.HFVParams` and actuator overrides, plus flat
``param.*`` record columns from which the sample can be rebuilt
(:func:`sample_from_columns`).

Field names
-----------
- any numeric :class:`~hfvctl.model.params.HFVParams` field (``m``, ``Iyy``,
  ``CL_a``, ``rho0``, ``hs``, ``omega1``, ``zeta1``, ...);
- ``beta``: the 8 thrust coefficients scaled by ONE common factor
  (SPEC 9 propulsion group; relative mode only, since the β_i have
  different units);
- ``<signal>.<field>`` with signal ``Phi`` or ``delta_e``: dead-zone
  ``u_a, u_b, k_r, k_l`` (nominal: :data:`~hfvctl.blocks.actuators.CASE1_DEADZONE`)
  or Bouc–Wen ``a, b, c, omega`` (nominal:
  :data:`~hfvctl.blocks.actuators.CASE2_HYSTERESIS`). Φ's dead-zone has k_l = 0,
  and a relative dispersion of 0 stays 0.

Constraints checked up front (every variate has a bounded support, ±1 or
±3σ, so each can be checked over the whole support):

- a relative spread must keep the sign of the nominal (support·spread < 1):
  an uncertainty of 100 % or more is not an uncertainty of a coefficient
  whose sign is known, and it is what keeps m, Iyy, ... and the common
  thrust factor positive;
- strictly positive over the support: m, Iyy, S, cbar, rho0, hs, omega1,
  omega2, g (as :class:`~hfvctl.model.params.HFVParams` requires), dead-zone
  k_r (a zero slope above the breakpoint disconnects the actuator),
  Bouc–Wen a and b (a·b > 0: the linear part keeps the sign of the command,
  which the controller relies on);
- non-negative: zeta1, zeta2, dead-zone k_l;
- u_b ≤ u_a for every pair in the support, and c + omega > 0 (Bouc–Wen,
  as :class:`~hfvctl.blocks.actuators.BoucWenParams` requires).

A sample is checked again when drawn (against the nominal actually given);
a violation raises ``ValueError`` naming the constraint.

Seeding (SPEC 9): run ``index`` of a campaign with master seed ``seed`` draws
from :func:`sample_generator`, so a run's sample does not depend on the
number of workers, their order or a restart. The fields are drawn in the
order of the spec's tuple, all of them whatever the actuator case, so the
same seed gives the same value of a field in every case.

Examples
--------
>>> from hfvctl.studies.dispersions import spec_at_level, sample_generator
>>> spec = spec_at_level(0.1)
>>> s = spec.sample(sample_generator(seed=1, index=0), actuator_case="hysteresis")
>>> 0.95 * 300.0 <= s.params.m <= 1.05 * 300.0   # m ± L/2
True
>>> sorted(s.actuators["delta_e"])                 # Bouc–Wen fields only in this case
['a', 'b', 'c', 'omega']
>>> s2 = spec.sample(sample_generator(seed=1, index=0), actuator_case="ideal")
>>> s2.params == s.params, s2.actuators
(True, {})
"""

from __future__ import annotations

import json
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from hfvctl import _toml
from hfvctl._check import finite_real as _real
from hfvctl.blocks.actuators import (
    ACTUATOR_CASES,
    BOUC_WEN_FIELDS,
    CASE1_DEADZONE,
    CASE2_HYSTERESIS,
    DEADZONE_FIELDS,
    apply_actuator_overrides,
)
from hfvctl.model.params import HFVParams

__all__ = [
    "Dispersion",
    "DispersionSpec",
    "Sample",
    "DISTRIBUTIONS",
    "MODES",
    "NORMAL_TRUNCATION",
    "AERO_FIELDS",
    "DEADZONE_FIELDS",
    "BOUC_WEN_FIELDS",
    "ACTUATOR_SIGNALS",
    "spec_at_level",
    "load_dispersion",
    "dump_dispersion",
    "dispersion_from_dict",
    "parse_dispersion",
    "sample_generator",
    "sample_from_columns",
    "apply_actuator_overrides",
    "field_names",
]

#: Distributions of a variate: uniform on ±1, normal truncated at ±3.
DISTRIBUTIONS = ("uniform", "normal")
#: How a variate moves a field: nominal·(1 + spread·z) or nominal + spread·z.
MODES = ("relative", "absolute")
#: Normal variates are truncated at ±NORMAL_TRUNCATION σ (by resampling).
NORMAL_TRUNCATION = 3.0
#: SPEC 9 aero group, in the order they are drawn.
AERO_FIELDS = ("CL_a", "CL_de", "CL_0", "CD_a2", "CD_a", "CD_de2", "CD_de", "CD_0",
               "CM_a2", "CM_a", "CM_0", "c_e")
#: The actuated signals whose fields a dispersion may name (``Phi.u_a``, ...).
ACTUATOR_SIGNALS = ("Phi", "delta_e")

_PARAM_FIELDS = HFVParams.numeric_names()
_POSITIVE = {"m", "Iyy", "S", "cbar", "rho0", "hs", "omega1", "omega2", "g",
             "k_r", "a", "b"}
_NON_NEGATIVE = {"zeta1", "zeta2", "k_l"}
_PREFIX = "param."
_DEFAULT_NOMINAL = HFVParams()


def field_names() -> tuple[str, ...]:
    """Every field name a :class:`Dispersion` accepts.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import field_names
    >>> "beta" in field_names(), "delta_e.u_a" in field_names(), "source" in field_names()
    (True, True, False)
    """
    return _PARAM_FIELDS + tuple(f"{s}.{f}" for s in ACTUATOR_SIGNALS
                                 for f in DEADZONE_FIELDS + BOUC_WEN_FIELDS)


_ALL_FIELDS = frozenset(field_names())


def _split_actuator(name: str) -> tuple[str, str] | None:
    """``("delta_e", "u_a")`` for ``"delta_e.u_a"``, None for an HFVParams field."""
    if "." not in name:
        return None
    signal, _, fld = name.partition(".")
    return signal, fld


def _actuator_nominal(signal: str, fld: str) -> float:
    if fld in DEADZONE_FIELDS:
        return float(getattr(CASE1_DEADZONE[signal], fld))
    return float(getattr(CASE2_HYSTERESIS[signal], fld))


@dataclass(frozen=True)
class Dispersion:
    """How one field is dispersed.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import Dispersion
    >>> Dispersion("m", spread=0.05).support()
    (-1.0, 1.0)
    >>> Dispersion("m", "normal", spread=0.02).bounds(300.0)
    (282.0, 318.0)
    """

    field: str
    """Field name: an HFVParams field, ``beta`` or ``<signal>.<field>`` (module docstring)."""
    distribution: str = "uniform"
    """``uniform`` (z ~ U(−1, 1)) or ``normal`` (z ~ N(0, 1) truncated at ±3)."""
    mode: str = "relative"
    """``relative``: nominal·(1 + spread·z); ``absolute``: nominal + spread·z."""
    spread: float = 0.0
    """Half-width (uniform) or standard deviation (normal) [-] when relative,
    [unit of the field] when absolute; ≥ 0."""

    def __post_init__(self) -> None:
        if not isinstance(self.field, str) or self.field not in _ALL_FIELDS:
            raise ValueError(f"unknown dispersion field {self.field!r}; expected an HFVParams "
                             f"field, 'beta', or '<Phi|delta_e>.<"
                             f"{'|'.join(DEADZONE_FIELDS + BOUC_WEN_FIELDS)}>'")
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"dispersion of {self.field!r}: unknown distribution "
                             f"{self.distribution!r}; expected one of {DISTRIBUTIONS}")
        if self.mode not in MODES:
            raise ValueError(f"dispersion of {self.field!r}: unknown mode {self.mode!r}; "
                             f"expected one of {MODES}")
        spread = _real(f"Dispersion[{self.field}]", "spread", self.spread)
        if spread < 0.0:
            raise ValueError(f"dispersion of {self.field!r}: spread must be >= 0, got {spread!r}")
        object.__setattr__(self, "spread", spread)
        if self.field == "beta" and self.mode != "relative":
            raise ValueError("dispersion of 'beta': the 8 thrust coefficients share one "
                             "relative factor (they have different units); mode must be "
                             f"'relative', got {self.mode!r}")
        lo, _ = self.support()
        if self.mode == "relative" and 1.0 + lo * spread <= 0.0:
            raise ValueError(
                f"dispersion of {self.field!r}: relative spread {spread!r} "
                f"({self.distribution}, support ±{-lo:g}) can flip the sign of the nominal "
                f"(factor down to {1.0 + lo * spread:g}); it must be < {1.0 / -lo:g}")

    def support(self) -> tuple[float, float]:
        """Range of the variate z: (−1, 1) for uniform, (−3, 3) for the truncated normal."""
        k = 1.0 if self.distribution == "uniform" else NORMAL_TRUNCATION
        return -k, k

    def apply(self, nominal: float, z: float) -> float:
        """The dispersed value for a variate ``z``."""
        if self.mode == "relative":
            return nominal * (1.0 + self.spread * z)
        return nominal + self.spread * z

    def bounds(self, nominal: float) -> tuple[float, float]:
        """Smallest and largest value over the support, for a scalar ``nominal``."""
        lo, hi = self.support()
        a, b = self.apply(nominal, lo), self.apply(nominal, hi)
        return min(a, b), max(a, b)

    def draw(self, rng: np.random.Generator) -> float:
        """One variate z from ``rng`` (normal: resampled until |z| ≤ 3, so the
        sequence stays a pure function of the generator's state)."""
        if self.distribution == "uniform":
            return float(rng.uniform(-1.0, 1.0))
        while True:
            z = float(rng.standard_normal())
            if abs(z) <= NORMAL_TRUNCATION:
                return z

    def to_dict(self) -> dict[str, object]:
        """``{"distribution", "mode", "spread"}`` (the field is the key outside)."""
        return {"distribution": self.distribution, "mode": self.mode, "spread": self.spread}


def _nominal_of(name: str, nominal: HFVParams) -> float | tuple[float, ...]:
    act = _split_actuator(name)
    if act is not None:
        return _actuator_nominal(*act)
    return getattr(nominal, name)


def _check_value(name: str, value: float, what: str, detail: str = "") -> None:
    """Raise if ``value`` of field ``name`` breaks its sign constraint."""
    short = name.rpartition(".")[2]
    if short in _POSITIVE and not value > 0.0:
        raise ValueError(f"{what}: {name} must be positive, got {value!r}{detail}")
    if short in _NON_NEGATIVE and not value >= 0.0:
        raise ValueError(f"{what}: {name} must be >= 0, got {value!r}{detail}")


def _check_actuator_sets(values: Mapping[str, Mapping[str, tuple[float, float]]],
                         what: str) -> None:
    """Cross-field actuator constraints on value intervals ``{signal: {field: (lo, hi)}}``."""
    def interval(signal: str, fld: str) -> tuple[float, float]:
        if fld in values[signal]:
            return values[signal][fld]
        v = _actuator_nominal(signal, fld)
        return v, v

    for signal in values:
        (a_lo, _), (_, b_hi) = interval(signal, "u_a"), interval(signal, "u_b")
        if b_hi > a_lo:
            raise ValueError(f"{what}: {signal}.u_b (up to {b_hi:g}) must stay <= "
                             f"{signal}.u_a (down to {a_lo:g})")
        (c_lo, _), (o_lo, _) = interval(signal, "c"), interval(signal, "omega")
        if not c_lo + o_lo > 0.0:
            raise ValueError(f"{what}: {signal}.c + {signal}.omega must stay positive "
                             f"(down to {c_lo + o_lo:g})")


@dataclass(frozen=True)
class Sample:
    """One draw of a :class:`DispersionSpec`: the truth parameters and actuator overrides.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import Dispersion, DispersionSpec, sample_generator
    >>> spec = DispersionSpec((Dispersion("m", spread=0.1), Dispersion("Phi.k_r", spread=0.2)))
    >>> s = spec.sample(sample_generator(0, 3))
    >>> sorted(s.columns())
    ['param.Phi.k_r', 'param.m']
    """

    params: HFVParams
    """The nominal parameters with the dispersed fields replaced."""
    actuators: dict[str, dict[str, float]] = field(default_factory=dict)
    """Dispersed actuator fields used by the run: ``{signal: {field: value}}``
    (for :func:`apply_actuator_overrides`)."""
    fields: tuple[str, ...] = ()
    """Names of the dispersed HFVParams fields (``beta`` included), in draw order."""

    def columns(self) -> dict[str, float]:
        """Flat record columns: ``param.<field>`` (``param.beta_1`` … ``param.beta_8``) and
        ``param.<signal>.<field>``, the values actually used."""
        out: dict[str, float] = {}
        for name in self.fields:
            if name == "beta":
                out.update({f"{_PREFIX}beta_{k}": float(b)
                            for k, b in enumerate(self.params.beta, start=1)})
            else:
                out[_PREFIX + name] = float(getattr(self.params, name))
        for signal, fields_ in self.actuators.items():
            out.update({f"{_PREFIX}{signal}.{f}": float(v) for f, v in fields_.items()})
        return out


def _make_sample(nominal: HFVParams, param_values: dict[str, object],
                 actuators: dict[str, dict[str, float]], what: str) -> Sample:
    try:
        params = nominal.replace(**param_values) if param_values else nominal
    except ValueError as exc:
        raise ValueError(f"{what}: {exc}") from None
    for signal, fields_ in actuators.items():
        for fld, v in fields_.items():
            _check_value(f"{signal}.{fld}", v, what)
    _check_actuator_sets({s: {f: (v, v) for f, v in fs.items()}
                          for s, fs in actuators.items()}, what)
    return Sample(params, actuators, tuple(param_values))


@dataclass(frozen=True)
class DispersionSpec:
    """An ordered set of dispersions, validated as a whole at construction.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import Dispersion, DispersionSpec
    >>> DispersionSpec((Dispersion("m", spread=0.1),)).fields()
    ('m',)
    >>> DispersionSpec((Dispersion("m", "uniform", "absolute", 300.0),))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: dispersion spec: m must be positive, got 0.0 at the low end of uniform absolute...
    """

    dispersions: tuple[Dispersion, ...] = ()
    """The dispersions, in the order they are drawn."""
    level: float | None = None
    """SPEC 9 level L this spec starts from (:func:`spec_at_level`), or None; a label,
    also written by :func:`dump_dispersion`."""

    def __post_init__(self) -> None:
        items = tuple(self.dispersions)
        for d in items:
            if not isinstance(d, Dispersion):
                raise ValueError(f"DispersionSpec.dispersions must hold Dispersion objects, "
                                 f"got {d!r}")
        names = [d.field for d in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"dispersion spec: duplicate field(s) {', '.join(dup)}")
        object.__setattr__(self, "dispersions", items)
        if self.level is not None:
            object.__setattr__(self, "level", _real("DispersionSpec", "level", self.level))
        self.validate()

    def fields(self) -> tuple[str, ...]:
        """Dispersed field names, in draw order."""
        return tuple(d.field for d in self.dispersions)

    def get(self, name: str) -> Dispersion | None:
        """The dispersion of field ``name``, or None."""
        return next((d for d in self.dispersions if d.field == name), None)

    def validate(self, nominal: HFVParams | None = None) -> None:
        """Check every constraint over the whole support against ``nominal``
        (default :class:`HFVParams()`); raise ``ValueError`` naming the field."""
        nominal = _DEFAULT_NOMINAL if nominal is None else nominal
        act: dict[str, dict[str, tuple[float, float]]] = {}
        for d in self.dispersions:
            if d.field == "beta":
                continue  # relative only, and Dispersion keeps the factor positive
            lo, hi = d.bounds(_nominal_of(d.field, nominal))
            _check_value(d.field, lo, "dispersion spec",
                         f" at the low end of {d.distribution} {d.mode} spread {d.spread!r}")
            sig = _split_actuator(d.field)
            if sig is not None:
                act.setdefault(sig[0], {})[sig[1]] = (lo, hi)
        _check_actuator_sets(act, "dispersion spec")

    def to_dict(self) -> dict[str, object]:
        """Plain data of the file format: ``{"level": L, "fields": {name: {...}}}``
        (either key left out when empty).

        With ``level`` set only the fields that differ from (or are added to)
        :func:`spec_at_level` at that level are listed; this needs the spec to
        hold the whole level table in its order (as :func:`spec_at_level` and
        :func:`load_dispersion` make it), else ``ValueError``.
        :func:`dispersion_from_dict` is the inverse.
        """
        items = self.dispersions
        out: dict[str, object] = {}
        if self.level is not None:
            base = spec_at_level(self.level).dispersions
            if self.fields()[:len(base)] != tuple(d.field for d in base):
                raise ValueError(
                    f"cannot write a spec with level = {self.level!r}: its fields do not start "
                    "with the SPEC 9 table at that level in order; build it with "
                    "spec_at_level / load_dispersion, or set level=None")
            out["level"] = self.level
            items = tuple(d for d, b in zip(items, base) if d != b) + items[len(base):]
        if items:
            out["fields"] = {d.field: d.to_dict() for d in items}
        return out

    def sample(self, rng: np.random.Generator, nominal: HFVParams | None = None,
               actuator_case: str | None = None) -> Sample:
        """Draw one :class:`Sample`.

        Parameters
        ----------
        rng : numpy.random.Generator
            Usually :func:`sample_generator` ``(seed, index)``.
        nominal : HFVParams, optional
            The nominal (design) parameters; default :class:`HFVParams()`.
        actuator_case : str, optional
            ``ideal``, ``deadzone`` or ``hysteresis``: :attr:`Sample.actuators`
            keeps only the fields that case uses (none, dead-zone, Bouc–Wen).
            None keeps all. Every field is drawn in any case, so the values do
            not depend on the case.

        Returns
        -------
        Sample
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        # drawn even when unused: fixed order, same values in every case
        return self.sample_at(self.draw(rng), nominal, actuator_case)

    def draw(self, rng: np.random.Generator) -> tuple[float, ...]:
        """The variates :meth:`sample` draws from ``rng``, in :attr:`dispersions` order
        (``draw(sample_generator(seed, i))``: sample i of a campaign with ``seed``)."""
        return tuple(d.draw(rng) for d in self.dispersions)

    def box(self) -> np.ndarray:
        """The supports of the variates, ``(len(dispersions), 2)``: the search space of a
        worst-case search (uniform ±1, normal ±3), in :attr:`dispersions` order."""
        return np.array([d.support() for d in self.dispersions], dtype=float).reshape(-1, 2)

    def sample_at(self, z, nominal: HFVParams | None = None,
                  actuator_case: str | None = None) -> Sample:
        """The :class:`Sample` of given variates ``z`` (one per dispersion, in
        :attr:`dispersions` order, inside :meth:`box`): what :meth:`sample` gives
        for the variates it draws.

        Examples
        --------
        >>> import numpy as np
        >>> from hfvctl.studies.dispersions import Dispersion, DispersionSpec
        >>> spec = DispersionSpec((Dispersion("m", spread=0.1),))
        >>> spec.sample_at([-1.0]).params.m      # the lower end of m's ±10 %
        270.0
        """
        nominal = _DEFAULT_NOMINAL if nominal is None else nominal
        if not isinstance(nominal, HFVParams):
            raise ValueError(f"nominal must be HFVParams, got {type(nominal).__name__}")
        if actuator_case is not None and actuator_case not in ACTUATOR_CASES:
            raise ValueError(f"unknown actuator case {actuator_case!r}; expected one of "
                             f"{ACTUATOR_CASES}")
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.size != len(self.dispersions):
            raise ValueError(f"expected {len(self.dispersions)} variates (one per dispersed "
                             f"field), got {z.size}")
        box = self.box()
        bad = [f"{d.field} = {v!r}" for d, v, (lo, hi) in zip(self.dispersions, z, box)
               if not lo - 1e-12 <= v <= hi + 1e-12]  # NaN fails both
        if bad:
            raise ValueError(f"variates outside their support: {', '.join(bad)}")
        self.validate(nominal)
        used = {None: DEADZONE_FIELDS + BOUC_WEN_FIELDS, "ideal": (),
                "deadzone": DEADZONE_FIELDS, "hysteresis": BOUC_WEN_FIELDS}[actuator_case]
        params: dict[str, object] = {}
        actuators: dict[str, dict[str, float]] = {}
        for d, zi in zip(self.dispersions, z.tolist()):
            sig = _split_actuator(d.field)
            if d.field == "beta":
                params["beta"] = tuple(d.apply(b, zi) for b in nominal.beta)
            elif sig is None:
                params[d.field] = d.apply(getattr(nominal, d.field), zi)
            elif sig[1] in used:
                actuators.setdefault(sig[0], {})[sig[1]] = d.apply(_actuator_nominal(*sig), zi)
        return _make_sample(nominal, params, actuators, "dispersed sample")


def spec_at_level(L: float) -> DispersionSpec:
    """The SPEC 9 dispersion groups at level ``L``, all independent uniform relative.

    aero (12 coefficients) ±L; beta (one common factor) ±L; m, Iyy ±L/2;
    rho0 ±L/2, hs ±L/4; omega1, omega2 ±L/2, zeta1, zeta2 ±L; dead-zone
    u_a, u_b, k_r, k_l and Bouc–Wen a, b, c, omega ±2L on Phi and delta_e.
    ``L = 0`` keeps the full table with zero spreads, so every sample is the
    nominal and a campaign table has the same columns at every level. The
    actuators' ±2L limits L to < 0.5.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import spec_at_level
    >>> spec = spec_at_level(0.1)
    >>> spec.get("hs").spread, spec.get("delta_e.omega").spread, len(spec.dispersions)
    (0.025, 0.2, 37)
    """
    try:
        L = _real("spec_at_level", "L", L)
    except ValueError as exc:
        raise ValueError(f"dispersion level must be a finite number, got {L!r}") from exc
    if L < 0.0:
        raise ValueError(f"dispersion level must be >= 0, got {L!r}")
    spreads = [(n, L) for n in AERO_FIELDS] + [
        ("beta", L), ("m", L / 2), ("Iyy", L / 2), ("rho0", L / 2), ("hs", L / 4),
        ("omega1", L / 2), ("omega2", L / 2), ("zeta1", L), ("zeta2", L)]
    spreads += [(f"{s}.{f}", 2 * L) for s in ACTUATOR_SIGNALS
                for f in DEADZONE_FIELDS + BOUC_WEN_FIELDS]
    try:
        return DispersionSpec(tuple(Dispersion(n, spread=s) for n, s in spreads), level=L)
    except ValueError as exc:
        raise ValueError(f"dispersion level L = {L!r} is too large: {exc}") from None


_FIELD_KEYS = ("distribution", "mode", "spread")


def dispersion_from_dict(data: Mapping, source: str = "dispersion") -> DispersionSpec:
    """A spec from the plain data of a dispersion file (``level``, ``fields``);
    errors name ``source``. Inverse of :meth:`DispersionSpec.to_dict`.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import dispersion_from_dict, spec_at_level
    >>> spec = dispersion_from_dict({"level": 0.1, "fields": {"m": {"spread": 0.01}}})
    >>> spec.get("m").spread, spec.get("Iyy") == spec_at_level(0.1).get("Iyy")
    (0.01, True)
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: expected a table with 'level' and 'fields', got {data!r}")
    unknown = sorted(set(data) - {"level", "fields"})
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; "
                         f"expected 'level' and [fields.<name>] tables")
    level = data.get("level")
    try:
        base = spec_at_level(level) if level is not None else DispersionSpec()
    except ValueError as exc:
        raise ValueError(f"{source}: level: {exc}") from None
    items = list(base.dispersions)
    index = {d.field: k for k, d in enumerate(items)}
    tables = data.get("fields", {})
    if not isinstance(tables, Mapping):
        raise ValueError(f"{source}: 'fields' must be a table of [fields.<name>] tables")
    for name, table in tables.items():
        if not isinstance(table, Mapping):
            raise ValueError(f"{source}: fields.{name} must be a table with keys "
                             f"{', '.join(_FIELD_KEYS)}")
        bad = sorted(set(table) - set(_FIELD_KEYS))
        if bad:
            raise ValueError(f"{source}: fields.{name}: unknown key(s) "
                             f"{', '.join(map(repr, bad))}; expected {', '.join(_FIELD_KEYS)}")
        old = items[index[name]] if name in index else None
        if old is None and "spread" not in table:
            raise ValueError(f"{source}: fields.{name}: missing key 'spread'")
        try:
            new = Dispersion(name, **{**(old.to_dict() if old else {}), **table})
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{source}: fields.{name}: {exc}") from None
        if old is None:
            index[name] = len(items)
            items.append(new)
        else:
            items[index[name]] = new
    try:
        return DispersionSpec(tuple(items), level=base.level)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def load_dispersion(path: str | os.PathLike[str]) -> DispersionSpec:
    """Read a dispersion spec from a TOML file.

    ``level = L`` (optional) starts from :func:`spec_at_level` ``(L)``; each
    ``[fields.<name>]`` table (keys ``distribution``, ``mode``, ``spread``)
    overrides that field (missing keys keep the level's values) or adds it
    at the end (defaults uniform, relative; ``spread`` required).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from hfvctl.studies.dispersions import load_dispersion
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "d.toml"
    >>> _ = p.write_text('level = 0.1\\n[fields.m]\\ndistribution = "normal"\\nspread = 0.02\\n')
    >>> load_dispersion(p).get("m")
    Dispersion(field='m', distribution='normal', mode='relative', spread=0.02)
    """
    return dispersion_from_dict(_toml.load(path, 'dispersion file'), str(path))


def _toml_key(name: str) -> str:
    return json.dumps(name) if "." in name else name


def dump_dispersion(spec: DispersionSpec) -> str:
    """TOML text that :func:`load_dispersion` reads back to an equal spec.

    The file holds :meth:`DispersionSpec.to_dict`: with ``spec.level`` set,
    ``level`` and only the fields that differ from (or are added to)
    :func:`spec_at_level` at that level.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import spec_at_level, dump_dispersion
    >>> print(dump_dispersion(spec_at_level(0.05)))
    level = 0.05
    <BLANKLINE>
    """
    if not isinstance(spec, DispersionSpec):
        raise ValueError(f"expected a DispersionSpec, got {type(spec).__name__}")
    data = spec.to_dict()
    lines = [f"level = {data['level']!r}"] if "level" in data else []
    for name, table in data.get("fields", {}).items():
        lines += ["", f"[fields.{_toml_key(name)}]",
                  f"distribution = {json.dumps(table['distribution'])}",
                  f"mode = {json.dumps(table['mode'])}", f"spread = {table['spread']!r}"]
    return "\n".join(lines) + "\n"


def parse_dispersion(text: str) -> DispersionSpec:
    """A CLI argument as a spec: ``"10%"`` or ``"0.1"`` → level 0.1, ``"0"`` → no
    dispersion, anything else a TOML file path.

    A number always wins over a file of that name.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import parse_dispersion
    >>> parse_dispersion("10%").level, parse_dispersion("0.2").level
    (0.1, 0.2)
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"dispersion must be a level ('10%', '0.1') or a TOML file, "
                         f"got {text!r}")
    s = text.strip()
    if s.endswith("%"):
        try:
            value = float(s[:-1])
        except ValueError:
            raise ValueError(f"dispersion level {text!r} is not a percentage") from None
        return spec_at_level(value / 100.0)
    try:
        value = float(s)
    except ValueError:
        return load_dispersion(s)
    return spec_at_level(value)


def sample_generator(seed: int, index: int) -> np.random.Generator:
    """Generator of run ``index`` of a campaign with master ``seed`` (SPEC 9).

    The same draws as ``numpy.random.SeedSequence(seed).spawn(index + 1)[index]``,
    without spawning the ``index`` siblings.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import sample_generator
    >>> float(sample_generator(7, 2).uniform()) == float(sample_generator(7, 2).uniform())
    True
    """
    for name, v in (("seed", seed), ("index", index)):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))


def sample_from_columns(columns: Mapping[str, float],
                        nominal: HFVParams | None = None) -> Sample:
    """Rebuild a :class:`Sample` from its :meth:`Sample.columns` (e.g. a campaign row).

    Keys not starting with ``param.`` are ignored (a row holds other
    columns too); an unknown ``param.*`` key raises ``ValueError``.

    Examples
    --------
    >>> from hfvctl.studies.dispersions import spec_at_level, sample_generator, sample_from_columns
    >>> s = spec_at_level(0.2).sample(sample_generator(3, 5))
    >>> sample_from_columns(s.columns()) == s
    True
    """
    nominal = _DEFAULT_NOMINAL if nominal is None else nominal
    params: dict[str, object] = {}
    beta: dict[int, float] = {}
    actuators: dict[str, dict[str, float]] = {}
    for key, value in columns.items():
        if not isinstance(key, str) or not key.startswith(_PREFIX):
            continue
        name = key[len(_PREFIX):]
        try:
            value = _real("columns", key, value)
        except ValueError as exc:
            raise ValueError(f"sample column {key!r} must be a finite number, "
                             f"got {value!r}") from exc
        sig = _split_actuator(name)
        if name.startswith("beta_") and name[5:] in {str(k) for k in range(1, 9)}:
            params.setdefault("beta", None)  # keeps beta's place in the field order
            beta[int(name[5:])] = value
        elif name in _ALL_FIELDS and name != "beta":
            if sig is None:
                params[name] = value
            else:
                actuators.setdefault(sig[0], {})[sig[1]] = value
        else:
            raise ValueError(f"unknown sample column {key!r}")
    if "beta" in params:
        missing = [f"{_PREFIX}beta_{k}" for k in range(1, 9) if k not in beta]
        if missing:
            raise ValueError(f"sample columns miss {', '.join(missing)}")
        params["beta"] = tuple(beta[k] for k in range(1, 9))
    return _make_sample(nominal, params, actuators, "sample columns")
