"""Disturbance profiles of the plant's additive inputs d_V, d_gamma, d_Q (SPEC 9).

The closed loop's external inputs are ``(V_c, h_c, d_V, d_gamma, d_Q)``
(d_V [ft/s²], d_gamma [rad/s], d_Q [rad/s²]), given to the simulators as an
input grid ``T`` (shape (N,)) and ``U`` (shape (5, N)) that they interpolate
linearly between grid points, like :func:`control.input_output_response`.
A profile (:class:`Constant`, :class:`Step`, :class:`Sinusoid`,
:class:`BandLimitedNoise`) gives a signal's values on a grid;
:class:`Disturbances` holds one profile (or None: zero) per input and builds
the grid (:meth:`Disturbances.input_grid`).

Band-limited noise is generated on the grid before the run from a seeded
generator, so a run is a pure function of its seed: white Gaussian samples,
filtered forward and backward (zero phase) by a Butterworth low-pass of
order :data:`NOISE_FILTER_ORDER`, then shifted to zero mean and scaled to
the requested RMS exactly over the grid.

Examples
--------
>>> from hfvctl.sim.disturbances import Disturbances, Sinusoid, Step
>>> d = Disturbances(d_V=Sinusoid(amplitude=0.5, frequency=0.05), d_Q=Step(t0=10.0, value=1e-3))
>>> T, U = d.input_grid(200.0, 8000.0, 86000.0)
>>> U.shape, float(T[1] - T[0]), float(T[-1])
((5, 20001), 0.01, 200.0)
>>> float(U[4, T == 10.0][0]), float(U[4, T == 10.01][0])   # the step rises over [10, 10.01]
(0.0, 0.001)
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np
from scipy.signal import butter, sosfiltfilt

from hfvctl import _toml
from hfvctl._check import finite_real as _real

__all__ = [
    "Constant",
    "Step",
    "Sinusoid",
    "BandLimitedNoise",
    "Disturbances",
    "Profile",
    "DISTURBANCE_SIGNALS",
    "DEFAULT_DT",
    "NOISE_FILTER_ORDER",
    "POINTS_PER_PERIOD",
    "load_disturbances",
    "dump_disturbances",
]

#: The disturbance inputs, in the order of the closed loop's inputs (after V_c, h_c).
DISTURBANCE_SIGNALS = ("d_V", "d_gamma", "d_Q")
#: Default spacing of a non-constant input grid [s]: 10 points per period of a
#: 10 Hz signal, finer than the loop's fastest stage (≈ 0.03 s) needs, and the
#: solver steps across every grid kink, so finer grids cost run time.
DEFAULT_DT = 0.01
#: Order of the Butterworth low-pass of :class:`BandLimitedNoise` (applied twice, zero phase).
NOISE_FILTER_ORDER = 4
#: Fewest grid points per period of a sinusoid, or of the noise cutoff, so
#: that linear interpolation between grid points follows the signal (peak
#: error of a sine sampled this way: 1 − cos(π/20) ≈ 1.2 %).
POINTS_PER_PERIOD = 20


def _positive(owner: str, name: str, value) -> float:
    value = _real(owner, name, value)
    if not value > 0.0:
        raise ValueError(f"{owner}.{name} must be positive, got {value!r}")
    return value


def _non_negative(owner: str, name: str, value) -> float:
    value = _real(owner, name, value)
    if value < 0.0:
        raise ValueError(f"{owner}.{name} must be >= 0, got {value!r}")
    return value


def _times(T) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.ndim != 1 or T.size == 0:
        raise ValueError(f"T must be a non-empty 1-D grid, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T must be finite")
    if np.any(np.diff(T) <= 0.0):
        raise ValueError("T must be strictly increasing")
    return T


def _check_resolution(owner: str, name: str, frequency: float, T: np.ndarray) -> None:
    if T.size < 2:
        return
    spacing = float(np.max(np.diff(T)))
    if spacing * frequency * POINTS_PER_PERIOD > 1.0 + 1e-9:
        raise ValueError(
            f"{owner}.{name} = {frequency!r} Hz needs a grid spacing <= "
            f"1/({POINTS_PER_PERIOD}·{name}) = {1.0 / (POINTS_PER_PERIOD * frequency):.4g} s, "
            f"got {spacing:.4g} s")


class Profile:
    """Base of the profiles: TOML/JSON form and the kind name."""

    kind: ClassVar[str] = ""
    #: Fields that may be left out (they have defaults).
    optional: ClassVar[tuple[str, ...]] = ()

    def values(self, T, rng: np.random.Generator | None = None) -> np.ndarray:
        """The profile on the grid ``T`` [s]."""
        raise NotImplementedError

    @property
    def is_constant(self) -> bool:
        """True for a profile that does not change in time."""
        return False

    def resolution(self) -> tuple[str, float] | None:
        """``(field, frequency [Hz])`` an input grid must resolve, or None."""
        return None

    def to_dict(self) -> dict[str, object]:
        """``{"kind": ..., field: value, ...}`` (a None seed is left out)."""
        d: dict[str, object] = {"kind": self.kind}
        d.update({f.name: getattr(self, f.name) for f in fields(self)
                  if getattr(self, f.name) is not None})
        return d


@dataclass(frozen=True)
class Constant(Profile):
    """A constant value.

    Examples
    --------
    >>> from hfvctl.sim.disturbances import Constant
    >>> Constant(0.5).values([0.0, 1.0, 2.0]).tolist()
    [0.5, 0.5, 0.5]
    """

    kind: ClassVar[str] = "constant"
    value: float
    """The value [unit of the signal]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _real("Constant", "value", self.value))

    @property
    def is_constant(self) -> bool:
        return True

    def values(self, T, rng: np.random.Generator | None = None) -> np.ndarray:
        return np.full(_times(T).shape, self.value)


@dataclass(frozen=True)
class Step(Profile):
    """``before`` up to and including t0, ``value`` after it.

    On a grid holding t0 (as :meth:`Disturbances.input_grid` makes it) the
    linearly interpolated input rises within the one grid interval that
    starts at t0.

    Examples
    --------
    >>> from hfvctl.sim.disturbances import Step
    >>> Step(t0=1.0, value=2.0).values([0.0, 1.0, 1.01, 3.0]).tolist()
    [0.0, 0.0, 2.0, 2.0]
    """

    kind: ClassVar[str] = "step"
    optional: ClassVar[tuple[str, ...]] = ("before",)
    t0: float
    """Time of the step [s], ≥ 0."""
    value: float
    """Value after the step [unit of the signal]."""
    before: float = 0.0
    """Value up to the step [unit of the signal]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t0", _non_negative("Step", "t0", self.t0))
        object.__setattr__(self, "value", _real("Step", "value", self.value))
        object.__setattr__(self, "before", _real("Step", "before", self.before))

    def values(self, T, rng: np.random.Generator | None = None) -> np.ndarray:
        return np.where(_times(T) <= self.t0, self.before, self.value)


@dataclass(frozen=True)
class Sinusoid(Profile):
    """``offset + amplitude·sin(2π·frequency·t + phase)``.

    :meth:`Disturbances.input_grid` needs :data:`POINTS_PER_PERIOD` grid points
    per period (linear interpolation follows the sine to 1.2 %).

    Examples
    --------
    >>> from hfvctl.sim.disturbances import Sinusoid
    >>> Sinusoid(2.0, 0.25, offset=1.0).values([0.0, 1.0, 2.0]).round(12).tolist()
    [1.0, 3.0, 1.0]
    """

    kind: ClassVar[str] = "sinusoid"
    optional: ClassVar[tuple[str, ...]] = ("phase", "offset")
    amplitude: float
    """Amplitude [unit of the signal], ≥ 0 (the sign is the phase's business)."""
    frequency: float
    """Frequency [Hz], > 0."""
    phase: float = 0.0
    """Phase at t = 0 [rad]."""
    offset: float = 0.0
    """Constant part [unit of the signal]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude",
                           _non_negative("Sinusoid", "amplitude", self.amplitude))
        object.__setattr__(self, "frequency", _positive("Sinusoid", "frequency", self.frequency))
        object.__setattr__(self, "phase", _real("Sinusoid", "phase", self.phase))
        object.__setattr__(self, "offset", _real("Sinusoid", "offset", self.offset))

    def resolution(self) -> tuple[str, float] | None:
        return "frequency", self.frequency

    def values(self, T, rng: np.random.Generator | None = None) -> np.ndarray:
        T = _times(T)
        return self.offset + self.amplitude * np.sin(2.0 * np.pi * self.frequency * T
                                                     + self.phase)


@dataclass(frozen=True)
class BandLimitedNoise(Profile):
    """Zero-mean Gaussian noise, low-pass filtered, with an exact RMS over the grid.

    White N(0, 1) samples on a uniform grid of the grid's median spacing h
    (the grid itself when it is uniform), filtered by
    :func:`scipy.signal.sosfiltfilt` with a Butterworth low-pass of order
    :data:`NOISE_FILTER_ORDER` at ``cutoff``, interpolated linearly to the
    grid, shifted to zero mean and scaled so that the RMS over the grid's
    samples is ``rms`` (to rounding). The values are a pure function of the
    seed and the grid.

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.sim.disturbances import BandLimitedNoise
    >>> T = np.arange(0.0, 100.0, 0.01)
    >>> v = BandLimitedNoise(rms=1e-3, cutoff=0.5, seed=7).values(T)
    >>> round(float(np.sqrt(np.mean(v**2))), 12)
    0.001
    """

    kind: ClassVar[str] = "noise"
    optional: ClassVar[tuple[str, ...]] = ("seed",)
    rms: float
    """Root mean square over the grid [unit of the signal], > 0."""
    cutoff: float
    """Cutoff frequency of the low-pass [Hz], > 0; the grid needs
    :data:`POINTS_PER_PERIOD` points per cutoff period."""
    seed: int | None = None
    """Seed of the white samples; None takes them from the ``rng`` given to
    :meth:`values` (a campaign's per-run generator)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "rms", _positive("BandLimitedNoise", "rms", self.rms))
        object.__setattr__(self, "cutoff", _positive("BandLimitedNoise", "cutoff", self.cutoff))
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, numbers.Integral)
                                      or self.seed < 0):
            raise ValueError(f"BandLimitedNoise.seed must be an integer >= 0 or None, "
                             f"got {self.seed!r}")
        if self.seed is not None:
            object.__setattr__(self, "seed", int(self.seed))

    def resolution(self) -> tuple[str, float] | None:
        return "cutoff", self.cutoff

    def values(self, T, rng: np.random.Generator | None = None) -> np.ndarray:
        T = _times(T)
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        elif not isinstance(rng, np.random.Generator):
            raise ValueError("BandLimitedNoise.seed is None: values() needs a "
                             "numpy.random.Generator as rng")
        if T.size < 2:
            raise ValueError("BandLimitedNoise needs a grid of at least 2 points")
        _check_resolution("BandLimitedNoise", "cutoff", self.cutoff, T)
        h = float(np.median(np.diff(T)))
        n = int(math.ceil((T[-1] - T[0]) / h - 1e-9)) + 1
        t_aux = T[0] + h * np.arange(n)
        sos = butter(NOISE_FILTER_ORDER, self.cutoff, fs=1.0 / h, output="sos")
        white = rng.standard_normal(n)
        # the default padding needs more points than a short grid may have
        pad = min(3 * (2 * len(sos) + 1), n - 1)
        y = sosfiltfilt(sos, white, padlen=pad)
        v = np.interp(T, t_aux, y)
        v = v - np.mean(v)
        return v * (self.rms / math.sqrt(float(np.mean(v * v))))


_KINDS: dict[str, type[Profile]] = {c.kind: c for c in (Constant, Step, Sinusoid,
                                                        BandLimitedNoise)}


def _profile_from_dict(table, where: str) -> Profile:
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: must be a table with a 'kind' key, got {table!r}")
    if "kind" not in table:
        raise ValueError(f"{where}: missing key 'kind' (one of {', '.join(_KINDS)})")
    kind = table["kind"]
    if kind not in _KINDS:
        raise ValueError(f"{where}: unknown kind {kind!r}; expected one of {', '.join(_KINDS)}")
    cls = _KINDS[kind]
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(names) - {"kind"})
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} for kind "
                         f"{kind!r}; expected {', '.join(names)}")
    missing = [n for n in names if n not in table and n not in cls.optional]
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(map(repr, missing))} for kind "
                         f"{kind!r}")
    try:
        return cls(**{k: v for k, v in table.items() if k != "kind"})
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class Disturbances:
    """One profile (or None: zero) per disturbance input.

    Examples
    --------
    >>> from hfvctl.sim.disturbances import Disturbances, Constant
    >>> d = Disturbances(d_V=Constant(0.5))
    >>> d.is_constant
    True
    >>> T, U = d.input_grid(200.0, 8000.0, 86000.0)
    >>> T.tolist(), U[:, 0].tolist()
    ([0.0, 200.0], [8000.0, 86000.0, 0.5, 0.0, 0.0])
    """

    d_V: Profile | None = None
    """Velocity disturbance [ft/s²]."""
    d_gamma: Profile | None = None
    """Flight-path-angle rate disturbance [rad/s]."""
    d_Q: Profile | None = None
    """Pitch acceleration disturbance [rad/s²]."""

    def __post_init__(self) -> None:
        for name in DISTURBANCE_SIGNALS:
            p = getattr(self, name)
            if p is not None and not isinstance(p, Profile):
                raise ValueError(f"Disturbances.{name} must be a profile (Constant, Step, "
                                 f"Sinusoid, BandLimitedNoise) or None, got {p!r}")

    @classmethod
    def from_constants(cls, d_V: float = 0.0, d_gamma: float = 0.0,
                       d_Q: float = 0.0) -> Disturbances:
        """Constant disturbances (a zero value gives None)."""
        values = {"d_V": d_V, "d_gamma": d_gamma, "d_Q": d_Q}
        return cls(**{k: (Constant(v) if v != 0.0 else None) for k, v in values.items()})

    @property
    def is_constant(self) -> bool:
        """True if every input is None or :class:`Constant`."""
        return all(p is None or p.is_constant for p in self.profiles())

    def profiles(self) -> tuple[Profile | None, ...]:
        """``(d_V, d_gamma, d_Q)``."""
        return tuple(getattr(self, n) for n in DISTURBANCE_SIGNALS)

    def grid(self, t_final: float, dt: float = DEFAULT_DT) -> np.ndarray:
        """The time grid of :meth:`input_grid` [s]."""
        t_final = _positive("input_grid", "t_final", t_final)
        dt = _positive("input_grid", "dt", dt)
        if self.is_constant:
            return np.array([0.0, t_final])
        n = int(math.floor(t_final / dt + 1e-9))
        T = dt * np.arange(n + 1, dtype=float)
        if t_final - T[-1] > 1e-9 * dt:
            T = np.append(T, t_final)  # a shorter last interval
        else:
            T[-1] = t_final
        # each step gets a grid point exactly at t0: the input rises over [t0, next point]
        for p in self.profiles():
            if isinstance(p, Step) and 0.0 < p.t0 < t_final:
                k = int(np.argmin(np.abs(T - p.t0)))
                if abs(T[k] - p.t0) <= 1e-6 * dt:
                    T[k] = p.t0
                else:
                    T = np.insert(T, int(np.searchsorted(T, p.t0)), p.t0)
        return T

    def input_grid(self, t_final: float, V_c: float, h_c: float, dt: float = DEFAULT_DT,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Input grid ``(T, U)`` of the closed loop, ``U`` rows ``(V_c, h_c, d_V, d_gamma, d_Q)``.

        Parameters
        ----------
        t_final : float
            Horizon [s], the last grid point.
        V_c, h_c : float
            Constant commands [ft/s, ft].
        dt : float
            Grid spacing for non-constant profiles [s], default :data:`DEFAULT_DT`
            (0.01 s). The last interval is shorter if ``t_final`` is not a
            multiple of ``dt``; each :class:`Step` adds (or moves) a point to t0.
        rng : numpy.random.Generator, optional
            Source of the noise profiles without a seed, drawn in the order
            d_V, d_gamma, d_Q.

        Returns
        -------
        T : ndarray, shape (N,)
            ``[0, t_final]`` if every profile is constant (what the simulators
            use for constant inputs), else the grid of spacing ``dt``.
        U : ndarray, shape (5, N)
        """
        V_c = _real("input_grid", "V_c", V_c)
        h_c = _real("input_grid", "h_c", h_c)
        T = self.grid(t_final, dt)
        if self.is_constant:
            d = [0.0 if p is None else p.value for p in self.profiles()]
            return T, np.tile(np.array((V_c, h_c, *d), dtype=float)[:, None], (1, 2))
        U = np.zeros((5, T.size))
        U[0], U[1] = V_c, h_c
        for k, (name, p) in enumerate(zip(DISTURBANCE_SIGNALS, self.profiles())):
            if p is None:
                continue
            try:
                if p.resolution() is not None:
                    _check_resolution(type(p).__name__, *p.resolution(), T)
                U[2 + k] = p.values(T, rng)
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from None
        return T, U

    def to_dict(self) -> dict[str, dict[str, object]]:
        """``{signal: profile.to_dict()}`` for the inputs that have a profile."""
        return {n: p.to_dict() for n, p in zip(DISTURBANCE_SIGNALS, self.profiles())
                if p is not None}

    @classmethod
    def from_dict(cls, data: Mapping, source: str = "disturbances") -> Disturbances:
        """Inverse of :meth:`to_dict`; errors name ``source``, the signal and the key."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: expected a table of signals, got {data!r}")
        unknown = sorted(set(data) - set(DISTURBANCE_SIGNALS))
        if unknown:
            raise ValueError(f"{source}: unknown disturbance signal(s) "
                             f"{', '.join(map(repr, unknown))}; expected "
                             f"{', '.join(DISTURBANCE_SIGNALS)}")
        return cls(**{n: _profile_from_dict(t, f"{source}: [{n}]") for n, t in data.items()})


def load_disturbances(path: str | os.PathLike[str]) -> Disturbances:
    """Read :class:`Disturbances` from a TOML file: one ``[d_V]``, ``[d_gamma]``,
    ``[d_Q]`` table per disturbed input, with ``kind`` (``constant``, ``step``,
    ``sinusoid``, ``noise``) and the fields of that profile.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from hfvctl.sim.disturbances import load_disturbances
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "d.toml"
    >>> _ = p.write_text('[d_Q]\\nkind = "noise"\\nrms = 1e-3\\ncutoff = 0.5\\nseed = 7\\n')
    >>> load_disturbances(p).d_Q
    BandLimitedNoise(rms=0.001, cutoff=0.5, seed=7)
    """
    return Disturbances.from_dict(_toml.load(path, 'disturbance file'), str(path))


def _toml_value(value) -> str:
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, numbers.Integral):
        return str(int(value))
    return repr(float(value))


def dump_disturbances(d: Disturbances) -> str:
    """TOML text that :func:`load_disturbances` reads back to an equal :class:`Disturbances`.

    Examples
    --------
    >>> from hfvctl.sim.disturbances import Disturbances, Step, dump_disturbances
    >>> print(dump_disturbances(Disturbances(d_gamma=Step(t0=5.0, value=1e-4))), end="")
    [d_gamma]
    kind = "step"
    t0 = 5.0
    value = 0.0001
    before = 0.0
    """
    if not isinstance(d, Disturbances):
        raise ValueError(f"expected Disturbances, got {type(d).__name__}")
    blocks = []
    for name, table in d.to_dict().items():
        blocks.append("\n".join([f"[{name}]"] + [f"{k} = {_toml_value(v)}"
                                                 for k, v in table.items()]))
    return "\n\n".join(blocks) + "\n" if blocks else "# no disturbances\n"
