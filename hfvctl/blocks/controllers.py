"""AATC and CATC back-stepping controllers (SPEC 5.1-5.3) as python-control blocks.

Each of the five stages (V; h, γ, θ, Q) has the same law on its error e,

    u_s = −n_s [ k_s e + ς_s R(N̂_s, ê, ι_s) + c_s ê |I_s| + k_i,s I_s ],   ê = e / E_s,
    R(N̂, ê, ι) = N̂² ê / sqrt(N̂² ê² + ι²),
    dI_s/dt = ê,   dN̂_s/dt = r_s |ê|,   ι_s(t) = max(ι(t), ι_floor,s),

where n_s is the sign of the stage's control gain (Assumption 1; the c
term is the paper's −n₂ c e ∫e with n₂ = sign(g ∫e); the linear integral
term k_i I is hfvctl's option, 0 in the paper's law and in ``tuned``). The
stages chain as Eq. (16), (27)-(28), (32)-(33), (44):

    Φ_cmd = Φ_ff + u_V(V − V_ref)
    χ_γ   = u_h(h − h_ref)                          ("paper" altitude form)
    χ_γ   = (ḣ_ref + u_h(h − h_ref)) / V             ("rate" form, u_h in ft/s)
    χ_θ   = α_ff + u_γ(γ − χ_γ)
    χ_Q   = u_θ(θ − χ_θ)
    δe_cmd = δe_ff + u_Q(Q − χ_Q)

(Φ_ff, δe_ff, α_ff) are the design model's trim at the initial condition, or
its trim at (V_ref, h_ref) (``feedforward_schedule="reference"``).

AATC uses ι(t) = ι_num / (t² + ι_off) (1/(t² + 0.1) in the paper). CATC,
the paper's unnamed "conventional adaptive tracking control" comparator,
is defined by hfvctl (SPEC 5.2) as the same structure and gains with a
constant ι = ι0 = 0.1 and no |∫e| term (c = 0): the standard robust adaptive
back-stepping that guarantees only uniformly ultimately bounded errors.

Examples
--------
>>> from hfvctl.blocks.controllers import PRESETS, controller_block
>>> ctrl = controller_block(PRESETS["tuned"])
>>> ctrl.state_labels[:2], ctrl.output_labels[:2]
(['I_V', 'Nhat_V'], ['Phi_cmd', 'delta_e_cmd'])
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import control as ct
import numpy as np

from hfvctl import _toml
from hfvctl.model.equations import V_GUARD
from hfvctl.model.params import HFVParams

__all__ = [
    "STAGES",
    "CONTROLLER_STATES",
    "CONTROLLER_INPUTS",
    "CONTROLLER_OUTPUTS",
    "StageGains",
    "ControllerParams",
    "GainSigns",
    "PRESETS",
    "CONTROLLERS",
    "catc",
    "get_preset",
    "parse_preset",
    "preset_to_dict",
    "preset_from_dict",
    "preset_to_toml",
    "preset_from_toml",
    "load_preset",
    "gain_signs",
    "controller_constants",
    "trim_schedule",
    "ControllerConstants",
    "controller_law",
    "controller_block",
    "controller_initial_state",
    "resolve_controller",
]

#: Stage names, in the order of the states.
STAGES = ("V", "h", "gamma", "theta", "Q")
#: Controller states: the integral and the adaptive estimate of each stage.
CONTROLLER_STATES = tuple(n for s in STAGES for n in (f"I_{s}", f"Nhat_{s}"))
#: Controller inputs (plant states and references).
CONTROLLER_INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "h_ref", "h_ref_dot")
#: Controller outputs: commands, stage errors, virtual controls, estimates.
CONTROLLER_OUTPUTS = (
    "Phi_cmd", "delta_e_cmd", "e_V", "e_h", "e_gamma", "e_theta", "e_Q",
    "chi_gamma", "chi_theta", "chi_Q",
) + tuple(f"Nhat_{s}" for s in STAGES)
#: Controller names accepted by :func:`get_preset` and the closed loop.
CONTROLLERS = ("aatc", "catc")

_UNITS = {  # unit of each stage's error, for documentation and messages
    "V": "ft/s", "h": "ft", "gamma": "rad", "theta": "rad", "Q": "rad/s"}


@dataclass(frozen=True)
class StageGains:
    """Design settings of one back-stepping stage."""

    k: float
    """Proportional gain, on the unscaled error [output unit per error unit], > 0."""
    varsigma: float = 2.0
    """Robust-term gain ς [output unit per N̂ unit], ≥ 0."""
    r: float = 0.01
    """Adaptation rate: dN̂/dt = r |e/E| [N̂ unit/s], ≥ 0."""
    c: float = 1e-4
    """Gain of the −n c ê |∫ê| term [output unit/(s·(error/E)²)], ≥ 0."""
    error_scale: float = 1.0
    """E: the robust, adaptive and integral terms act on ê = e/E [error unit], > 0."""
    iota_floor: float = 0.0
    """Lower bound on this stage's ι(t) [-], ≥ 0."""
    Nhat0: float = 0.0
    """Initial adaptive estimate N̂(0) (not given by the paper) [-], ≥ 0."""
    ki: float = 0.0
    """Linear integral gain k_i: the stage output gets −n k_i I, I = ∫ê dt
    [output unit per (error/E)·s], ≥ 0. It reuses the stage's integral state
    (the one the −n c ê|I| term already uses), so it adds no state. 0 (the
    default, every published preset): the paper's law, unchanged."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            # a bool is an int to Python, but `k = true` in a preset file is a mistake
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"StageGains.{f.name} must be a finite number, got {v!r}")
        if self.k <= 0:
            raise ValueError(f"StageGains.k must be positive (gain signs come from the "
                             f"model, not from k), got {self.k}")
        if self.error_scale <= 0:
            raise ValueError(f"StageGains.error_scale must be positive, got {self.error_scale}")
        for name in ("varsigma", "r", "c", "iota_floor", "Nhat0", "ki"):
            if getattr(self, name) < 0:
                raise ValueError(f"StageGains.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class ControllerParams:
    """A complete controller design: per-stage gains and the structural options."""

    V: StageGains
    h: StageGains
    gamma: StageGains
    theta: StageGains
    Q: StageGains
    altitude_form: str = "paper"
    """``paper``: χ_γ = u_h (rad); ``rate``: u_h is a climb-rate command (ft/s)
    and χ_γ = (ḣ_ref + u_h)/V."""
    feedforward: bool = False
    """Add the trim Φ*, δe* to the commands and α* to χ_θ."""
    iota_law: str = "decaying"
    """``decaying``: ι(t) = iota_num/(t² + iota_offset) (AATC);
    ``constant``: ι = iota0 (CATC)."""
    iota_num: float = 1.0
    """Numerator of the decaying ι(t) [s²]."""
    iota_offset: float = 0.1
    """Offset of the decaying ι(t) [s²]."""
    iota0: float = 0.1
    """Constant ι of the ``constant`` law [-]."""
    name: str = "custom"
    """Label of this design (the preset name for presets)."""
    feedforward_schedule: str = "initial"
    """Where the trim feed-forward (``feedforward=True``) is taken.
    ``initial`` (default): the design model's trim Φ*, δe*, α* at the initial
    condition (V0, h0), constant (SPEC 5.3, change 2). ``reference``: the
    design model's trim at the current reference, Φ*(V_ref, h_ref) etc., as
    the quadratic in d_V = V_ref − V0, d_h = h_ref − h0

        y*(V_ref, h_ref) = y*(V0, h0) + a1 d_V + a2 d_h + a3 d_V² + a4 d_V d_h + a5 d_h²

    least-squares fitted (through the exact value at (V0, h0), so the run
    starts at the same command) to ``trim_cruise`` on a 5 × 5 grid over
    V0 ± ``schedule_span[0]``, h0 ± ``schedule_span[1]`` (γ = 0). The
    coefficients are floats of :class:`ControllerConstants`."""
    schedule_span: tuple = (500.0, 2000.0)
    """Half-widths (ΔV [ft/s], Δh [ft]) of the trim grid of the ``reference``
    feed-forward schedule, > 0."""

    def __post_init__(self) -> None:
        for s in STAGES:
            if not isinstance(getattr(self, s), StageGains):
                raise ValueError(f"ControllerParams.{s} must be a StageGains")
        if self.altitude_form not in ("paper", "rate"):
            raise ValueError(f"unknown altitude_form {self.altitude_form!r}; "
                             "expected 'paper' or 'rate'")
        if self.iota_law not in ("decaying", "constant"):
            raise ValueError(f"unknown iota_law {self.iota_law!r}; "
                             "expected 'decaying' or 'constant'")
        if not isinstance(self.feedforward, bool):
            raise ValueError(f"ControllerParams.feedforward must be true or false, got "
                             f"{self.feedforward!r}")
        if not isinstance(self.name, str):
            raise ValueError(f"ControllerParams.name must be a string, got {self.name!r}")
        if not self.name.isprintable():  # it is printed: a newline or ESC would drive the terminal
            raise ValueError(f"ControllerParams.name must be printable text (no newline, tab "
                             f"or escape character), got {self.name!r}")
        for n in ("iota_num", "iota_offset", "iota0"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v > 0):
                raise ValueError(f"ControllerParams.{n} must be positive and finite, got {v!r}")
        if self.feedforward_schedule not in ("initial", "reference"):
            raise ValueError(f"unknown feedforward_schedule {self.feedforward_schedule!r}; "
                             "expected 'initial' or 'reference'")
        span = tuple(self.schedule_span) if isinstance(self.schedule_span, (list, tuple)) else ()
        if len(span) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                     and math.isfinite(v) and v > 0 for v in span):
            raise ValueError(f"ControllerParams.schedule_span must be two positive numbers "
                             f"(ΔV ft/s, Δh ft), got {self.schedule_span!r}")
        object.__setattr__(self, "schedule_span", tuple(float(v) for v in span))

    def stage(self, name: str) -> StageGains:
        """Gains of stage ``name``."""
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}; expected one of {STAGES}")
        return getattr(self, name)

    def replace(self, **changes) -> ControllerParams:
        """Copy with fields changed; ``stage__field=value`` changes one stage gain."""
        stage_changes: dict[str, dict] = {}
        top = {}
        for key, value in changes.items():
            if "__" in key:
                s, f = key.split("__", 1)
                self.stage(s)
                stage_changes.setdefault(s, {})[f] = value
            else:
                top[key] = value
        for s, ch in stage_changes.items():
            top[s] = dataclasses.replace(getattr(self, s), **ch)
        return dataclasses.replace(self, **top)

    def to_dict(self) -> dict:
        """JSON-ready view."""
        return dataclasses.asdict(self)


_PAPER_STAGE = dict(varsigma=2.0, r=0.01, c=1e-4)

#: Presets as data. ``paper`` is Dong et al.'s printed design (diverges on
#: this model, SPEC 5.1); ``tuned`` is SPEC 5.3's working design;
#: ``tuned_floor`` adds ι ≥ 0.1 in the h, γ, θ stages for long runs;
#: ``robust`` (below) adds linear integral action and re-separated gains.
PRESETS: dict[str, ControllerParams] = {
    "paper": ControllerParams(
        V=StageGains(k=1.0, varsigma=1.0, r=0.01, c=1e-4),
        h=StageGains(k=2.0, **_PAPER_STAGE),
        gamma=StageGains(k=2.0, **_PAPER_STAGE),
        theta=StageGains(k=2.0, **_PAPER_STAGE),
        Q=StageGains(k=2.0, **_PAPER_STAGE),
        altitude_form="paper", feedforward=False, name="paper"),
    "tuned": ControllerParams(
        V=StageGains(k=1.0, varsigma=1.0, r=0.01, c=1e-4),
        h=StageGains(k=0.2, varsigma=2.0, r=1e-3, c=1e-4),
        gamma=StageGains(k=5.0, **_PAPER_STAGE),
        theta=StageGains(k=2.0, **_PAPER_STAGE),
        Q=StageGains(k=15.0, error_scale=0.01, **_PAPER_STAGE),
        altitude_form="rate", feedforward=True, name="tuned"),
}
PRESETS["tuned_floor"] = PRESETS["tuned"].replace(
    h__iota_floor=0.1, gamma__iota_floor=0.1, theta__iota_floor=0.1, name="tuned_floor")
#: ``robust``: ``tuned_floor`` (same ς, r, c, E, rate form, initial-trim
#: feed-forward, AATC's decaying ι(t) with ι ≥ 0.1 in h, γ, θ) plus three changes,
#: each measured by ``analysis/robust_preset.py`` (ablation there):
#:
#: 1. linear integral action on the integral states the law already has:
#:    k_i = 15 (V; Φ per ft/s·s), 0.2 (h; ft/s per ft·s), 10 (γ; 1/s), so the
#:    altitude chain is type 2 in h and in γ (the γ integral follows the ramp
#:    of χ_γ = (ḣ_ref + u_h)/V that a proportional γ stage lags);
#: 2. ι ≥ 0.1 in the Q stage too (without it the δe relay makes CVODE crawl in
#:    long holds: 17× the right-hand-side calls over 1000 s);
#: 3. gains re-separated for the integrators, from the linearisation
#:    (``hfvctl.loop.stability.integral_stability`` / ``loop_margins``): k_V = 1.5,
#:    k_h = 0.5, k_γ = 15, k_θ = 3, k_Q = 25. Linear-part poles at trim (servo
#:    τ = 0.03 s included) slowest first: −0.31 ± 0.34j (h), −0.69 ± 1.23j (γ),
#:    −2.95 (θ), −10.9 ± 13.2j (Q), V/I_V near −12 ± 34j and −16; disk margins
#:    1.04 at δe, 0.66 at Φ, 0.70 at the altitude stage's output.
PRESETS["robust"] = PRESETS["tuned_floor"].replace(
    V__k=1.5, V__ki=15.0,
    h__k=0.5, h__ki=0.2,
    gamma__k=15.0, gamma__ki=10.0,
    theta__k=3.0,
    Q__k=25.0, Q__iota_floor=0.1,
    name="robust")


def catc(params: ControllerParams, iota0: float = 0.1) -> ControllerParams:
    """The CATC comparator of a design: constant ι = ``iota0`` and c = 0 (SPEC 5.2)."""
    changes = {f"{s}__c": 0.0 for s in STAGES}
    return params.replace(iota_law="constant", iota0=iota0, **changes)


def get_preset(preset: str | ControllerParams, controller: str = "aatc") -> ControllerParams:
    """The preset design ``preset`` for ``controller`` (``aatc`` or ``catc``).

    Parameters
    ----------
    preset : str or ControllerParams
        A name in :data:`PRESETS`, or a design of your own (e.g. read by
        :func:`load_preset`): a preset like the named ones, its CATC being
        :func:`catc` of it.
    controller : str
        ``aatc`` (the design itself) or ``catc``.
    """
    if isinstance(preset, ControllerParams):
        design = preset
    elif isinstance(preset, str) and preset in PRESETS:
        design = PRESETS[preset]
    else:
        raise ValueError(f"unknown preset {preset!r}; expected one of {tuple(PRESETS)} "
                         "or a ControllerParams")
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; expected one of {CONTROLLERS}")
    return catc(design) if controller == "catc" else design


def preset_to_dict(params: ControllerParams) -> dict:
    """Plain data of a design: its :meth:`~ControllerParams.to_dict` fields, a table per stage.

    ``schedule_span`` becomes a list (TOML has no tuples); :func:`preset_from_dict`
    reads it back to an equal :class:`ControllerParams`.
    """
    d = params.to_dict()
    d["schedule_span"] = list(d["schedule_span"])
    return d


_STAGE_FIELDS = tuple(f.name for f in dataclasses.fields(StageGains))
_TOP_FIELDS = tuple(f.name for f in dataclasses.fields(ControllerParams) if f.name not in STAGES)


def preset_from_dict(data: Mapping, source: str = "preset") -> ControllerParams:
    """A :class:`ControllerParams` from :func:`preset_to_dict`'s data, validated.

    Every stage table (``[V]``, ``[h]``, ``[gamma]``, ``[theta]``, ``[Q]``) must be
    given; unknown keys, missing stages and values the constructors refuse
    (wrong sign, NaN, a wrong type) raise a ``ValueError`` naming ``source``
    and the field.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: a preset is a table of fields, got {type(data).__name__}")
    unknown = sorted(set(data) - set(STAGES) - set(_TOP_FIELDS))
    if unknown:
        raise ValueError(f"{source}: unknown preset field(s) {unknown}; expected the stage "
                         f"tables {list(STAGES)} and some of {list(_TOP_FIELDS)}")
    missing = [s for s in STAGES if s not in data]
    if missing:
        raise ValueError(f"{source}: missing stage table(s) {['[' + s + ']' for s in missing]}"
                         " (every stage's k is needed)")
    stages = {}
    try:
        for s in STAGES:
            table = data[s]
            if not isinstance(table, Mapping):
                raise ValueError(f"[{s}] must be a table of gains, got {table!r}")
            bad = sorted(set(table) - set(_STAGE_FIELDS))
            if bad:
                raise ValueError(f"[{s}]: unknown gain(s) {bad}; expected some of "
                                 f"{list(_STAGE_FIELDS)}")
            if "k" not in table:
                raise ValueError(f"[{s}]: k is required")
            try:
                stages[s] = StageGains(**table)
            except ValueError as exc:  # name the stage: "StageGains.k" alone is ambiguous
                raise ValueError(f"[{s}]: {exc}") from None
        top = {k: v for k, v in data.items() if k not in STAGES}
        return ControllerParams(**stages, **top)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def preset_to_toml(params: ControllerParams) -> str:
    """TOML text of a design (a preset file: ``hfvctl preset NAME > FILE.toml`` writes one).

    Floats are written in their shortest round-trip form, so
    ``preset_from_toml(preset_to_toml(p)) == p`` to the last bit.
    """
    from hfvctl import __version__

    return (f"# hfvctl preset {params.name!r}, written by hfvctl {__version__}\n"
            "# numbers only: a preset file never makes hfvctl import or run code\n"
            + _toml.dumps(preset_to_dict(params)))


def preset_from_toml(text: str, source: str = "preset") -> ControllerParams:
    """Read a preset written by :func:`preset_to_toml` (or by hand)."""
    return preset_from_dict(_toml.loads(text, source), source)


def load_preset(path: str | Path) -> ControllerParams:
    """Read a preset file; a missing file is a ``FileNotFoundError`` naming it."""
    return preset_from_dict(_toml.load(path, "preset file"), str(path))


def parse_preset(text: str) -> str | ControllerParams:
    """A ``--preset`` value: a name in :data:`PRESETS` (kept as the name), else a preset file.

    Returns the name itself, so that what is stored (campaign and scenario
    files) stays the name, or the :class:`ControllerParams` read from the
    file, so that what is stored is the file's contents, not its path.
    """
    if text in PRESETS:
        return text
    path = Path(text)
    if path.suffix.lower() == ".toml" or path.exists():
        return load_preset(path)
    raise ValueError(f"unknown preset {text!r}; expected one of {tuple(PRESETS)} "
                     "or a preset file (FILE.toml)")


@dataclass(frozen=True)
class GainSigns:
    """Signs of the control gains (Assumption 1) and the values they come from."""

    n_V: float
    n_gamma: float
    n_Q: float
    g_V: float = field(default=math.nan)
    """∂V̇/∂Φ at trim [ft/s²]."""
    g_gamma: float = field(default=math.nan)
    """∂γ̇/∂θ at trim [1/s]."""
    g_Q: float = field(default=math.nan)
    """∂Q̇/∂δe at trim [1/s² per rad]."""

    def __post_init__(self) -> None:
        for n in ("n_V", "n_gamma", "n_Q"):
            if getattr(self, n) not in (1.0, -1.0):
                raise ValueError(f"GainSigns.{n} must be +1 or -1, got {getattr(self, n)!r}")


def gain_signs(trim) -> GainSigns:
    """Signs of g_V, g_γ, g_Q from the plant linearised at ``trim``.

    g_V = ∂V̇/∂Φ, g_γ = ∂γ̇/∂θ and g_Q = ∂Q̇/∂δe (∝ c_e) at the trim
    (:class:`hfvctl.model.trim.TrimResult`); the model decides, not a constant.
    """
    try:
        key = (trim.params, np.asarray(trim.states, float).tobytes(),
               np.asarray(trim.inputs, float).tobytes())
        hash(key)
    except TypeError:  # parameters that cannot be hashed: no memo
        return _gain_signs(trim)
    if key not in _GAIN_SIGNS:
        if len(_GAIN_SIGNS) > 512:
            _GAIN_SIGNS.pop(next(iter(_GAIN_SIGNS)))
        _GAIN_SIGNS[key] = _gain_signs(trim)
    return _GAIN_SIGNS[key]


# every run of a campaign linearises the same design model at the same trim
_GAIN_SIGNS: dict = {}


def _gain_signs(trim) -> GainSigns:
    from hfvctl.model.trim import linearize_cruise

    lin = linearize_cruise(trim=trim)
    g_V, g_gamma, g_Q = float(lin.B[0, 0]), float(lin.A[2, 3]), float(lin.B[4, 1])
    for name, g in (("g_V", g_V), ("g_gamma", g_gamma), ("g_Q", g_Q)):
        if g == 0.0 or not math.isfinite(g):
            raise ValueError(f"control gain {name} = {g} at trim: its sign is undefined")
    return GainSigns(math.copysign(1.0, g_V), math.copysign(1.0, g_gamma),
                     math.copysign(1.0, g_Q), g_V, g_gamma, g_Q)


class ControllerConstants(NamedTuple):
    """Float-only form of a design, its gain signs and feed-forward (for compiled code)."""

    k: tuple
    varsigma: tuple
    r: tuple
    c: tuple
    E: tuple
    iota_floor: tuple
    n: tuple
    """Gain sign of each stage (h and θ stages: +1, their gains V and 1 are positive)."""
    rate_form: bool
    """Structural: the altitude stage's rate form (a constant of the compiled graph)."""
    iota_constant: bool
    """Structural: constant ι (CATC) instead of the decaying law."""
    iota_num: float
    iota_offset: float
    iota0: float
    Phi_ff: float
    delta_e_ff: float
    alpha_ff: float
    ki: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Linear integral gain of each stage."""
    ff_scheduled: bool = False
    """Structural: the feed-forward follows the trim schedule in (V_ref, h_ref)."""
    ff_V0: float = 0.0
    """Centre of the schedule [ft/s]."""
    ff_h0: float = 0.0
    """Centre of the schedule [ft]."""
    Phi_coef: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Schedule coefficients (d_V, d_h, d_V², d_V d_h, d_h²) of Φ*."""
    delta_e_coef: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Same, δe*."""
    alpha_coef: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Same, α*."""


_ZERO5 = (0.0, 0.0, 0.0, 0.0, 0.0)


def _float_gains(g: StageGains) -> StageGains:
    # every gain a float: a run-time parameter of the compiled loop, never a graph constant
    return dataclasses.replace(g, **{f.name: float(getattr(g, f.name))
                                     for f in dataclasses.fields(g)})


def controller_constants(params: ControllerParams, signs: GainSigns,
                         feedforward: tuple[float, float, float] = (0.0, 0.0, 0.0),
                         schedule: tuple | None = None) -> ControllerConstants:
    """Pack a design with its gain signs and (Φ*, δe*, α*) feed-forward.

    ``schedule`` is ``(V0, h0, Phi_coef, delta_e_coef, alpha_coef)`` of the
    ``reference`` feed-forward schedule (:func:`trim_schedule`); it is used
    only when the design asks for it (``feedforward`` and
    ``feedforward_schedule == "reference"``).
    """
    st = [_float_gains(params.stage(s)) for s in STAGES]
    ff = feedforward if params.feedforward else (0.0, 0.0, 0.0)
    scheduled = params.feedforward and params.feedforward_schedule == "reference"
    if scheduled and schedule is None:
        raise ValueError("this design schedules its feed-forward on the reference: pass "
                         "schedule= (see trim_schedule)")
    V0, h0, cP, cd, ca = schedule if scheduled else (0.0, 0.0, _ZERO5, _ZERO5, _ZERO5)
    return ControllerConstants(
        k=tuple(g.k for g in st), varsigma=tuple(g.varsigma for g in st),
        r=tuple(g.r for g in st), c=tuple(g.c for g in st),
        E=tuple(g.error_scale for g in st), iota_floor=tuple(g.iota_floor for g in st),
        n=(float(signs.n_V), 1.0, float(signs.n_gamma), 1.0, float(signs.n_Q)),
        rate_form=params.altitude_form == "rate",
        iota_constant=params.iota_law == "constant",
        iota_num=float(params.iota_num), iota_offset=float(params.iota_offset),
        iota0=float(params.iota0),
        Phi_ff=float(ff[0]), delta_e_ff=float(ff[1]), alpha_ff=float(ff[2]),
        ki=tuple(float(g.ki) for g in st), ff_scheduled=bool(scheduled),
        ff_V0=float(V0), ff_h0=float(h0), Phi_coef=tuple(float(v) for v in cP),
        delta_e_coef=tuple(float(v) for v in cd), alpha_coef=tuple(float(v) for v in ca))


def trim_schedule(trim, span: tuple[float, float] = (500.0, 2000.0), points: int = 5
                  ) -> tuple:
    """Quadratic fit of the trim (Φ*, δe*, α*) around ``trim`` in (V, h).

    Trims the design model (``trim.params``) at γ = 0 on a ``points`` ×
    ``points`` grid over V0 ± span[0], h0 ± span[1] and fits, for each of
    Φ*, δe*, α*, the five coefficients of d_V, d_h, d_V², d_V d_h, d_h²
    (d_V = V − V0, d_h = h − h0) by least squares, the constant being the
    trim at (V0, h0) itself. Grid points without a trim are skipped (at least
    six must remain).

    Returns
    -------
    tuple
        ``(V0, h0, Phi_coef, delta_e_coef, alpha_coef)``, floats.
    """
    from hfvctl.model.trim import NoTrimError, trim_cruise

    V0, h0 = float(trim.states[0]), float(trim.states[1])
    y0 = np.array([trim.inputs[0], trim.inputs[1], trim.alpha], dtype=float)
    rows, ys = [], []
    grid = np.linspace(-1.0, 1.0, points)
    for a in grid:
        for b in grid:
            if a == 0.0 and b == 0.0:
                continue
            try:
                tr = trim_cruise(V0 + a * span[0], h0 + b * span[1], trim.params)
            except NoTrimError:
                continue
            rows.append([a, b, a * a, a * b, b * b])
            ys.append(np.array([tr.inputs[0], tr.inputs[1], tr.alpha]) - y0)
    if len(rows) < 6:
        raise ValueError(f"trim schedule: only {len(rows)} grid points trim around "
                         f"({V0:g} ft/s, {h0:g} ft); reduce schedule_span")
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(ys), rcond=None)
    scale = np.array([1 / span[0], 1 / span[1], 1 / span[0] ** 2, 1 / (span[0] * span[1]),
                      1 / span[1] ** 2])
    coef = coef * scale[:, None]
    return (V0, h0, tuple(coef[:, 0]), tuple(coef[:, 1]), tuple(coef[:, 2]))


def _stage(e, I, Nhat, iota, j, C):
    """One stage's output and its ê (the integrand and |ê| the adaptation rate)."""
    ehat = e / C.E[j]
    ne = Nhat * ehat
    robust = Nhat * ne / np.sqrt(ne * ne + iota * iota)
    return -C.n[j] * (C.k[j] * e + C.varsigma[j] * robust + C.c[j] * ehat * np.abs(I)
                      + C.ki[j] * I), ehat


def _scheduled(y0, a, dV, dh):
    """y0 + the quadratic schedule ``a`` in (dV, dh)."""
    return y0 + (a[0] * dV + a[1] * dh + a[2] * dV * dV + a[3] * dV * dh + a[4] * dh * dh)


def controller_law(t, V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot, xc, C,
                   offsets=(0.0, 0.0, 0.0, 0.0)):
    """Evaluate the back-stepping law once (pure function, elementwise).

    Parameters
    ----------
    t : float or array
        Time [s] (ι(t) depends on it).
    V, h, gamma, theta, Q : float or array
        Plant states [ft/s, ft, rad, rad, rad/s].
    V_ref, h_ref, h_ref_dot : float or array
        References [ft/s, ft, ft/s].
    xc : sequence
        Controller states in :data:`CONTROLLER_STATES` order.
    C : ControllerConstants
    offsets : sequence of 4
        Added to Φ_cmd, χ_θ, χ_Q and δe_cmd (the compensation of an observer-based law,
        :mod:`hfvctl.blocks.observer`; zero for AATC and CATC).

    Returns
    -------
    outputs : tuple
        Values of :data:`CONTROLLER_OUTPUTS` in order.
    derivatives : tuple
        d/dt of :data:`CONTROLLER_STATES` in order.
    """
    if C.iota_constant:
        iota = C.iota0 + 0.0 * t
    else:
        iota = C.iota_num / (t * t + C.iota_offset)

    if C.ff_scheduled:
        dV = V_ref - C.ff_V0
        dh = h_ref - C.ff_h0
        Phi_ff = _scheduled(C.Phi_ff, C.Phi_coef, dV, dh)
        delta_e_ff = _scheduled(C.delta_e_ff, C.delta_e_coef, dV, dh)
        alpha_ff = _scheduled(C.alpha_ff, C.alpha_coef, dV, dh)
    else:
        Phi_ff = C.Phi_ff
        delta_e_ff = C.delta_e_ff
        alpha_ff = C.alpha_ff

    e_V = V - V_ref
    u_V, eh_V = _stage(e_V, xc[0], xc[1], np.maximum(iota, C.iota_floor[0]), 0, C)
    Phi_cmd = Phi_ff + u_V + offsets[0]

    e_h = h - h_ref
    u_h, eh_h = _stage(e_h, xc[2], xc[3], np.maximum(iota, C.iota_floor[1]), 1, C)
    if C.rate_form:
        chi_gamma = (h_ref_dot + u_h) / np.maximum(V, V_GUARD)
    else:
        chi_gamma = u_h

    e_gamma = gamma - chi_gamma
    u_g, eh_g = _stage(e_gamma, xc[4], xc[5], np.maximum(iota, C.iota_floor[2]), 2, C)
    chi_theta = alpha_ff + u_g + offsets[1]

    e_theta = theta - chi_theta
    u_t, eh_t = _stage(e_theta, xc[6], xc[7], np.maximum(iota, C.iota_floor[3]), 3, C)
    chi_Q = u_t + offsets[2]

    e_Q = Q - chi_Q
    u_Q, eh_Q = _stage(e_Q, xc[8], xc[9], np.maximum(iota, C.iota_floor[4]), 4, C)
    delta_e_cmd = delta_e_ff + u_Q + offsets[3]

    outputs = (Phi_cmd, delta_e_cmd, e_V, e_h, e_gamma, e_theta, e_Q,
               chi_gamma, chi_theta, chi_Q, xc[1], xc[3], xc[5], xc[7], xc[9])
    derivs = (eh_V, C.r[0] * np.abs(eh_V), eh_h, C.r[1] * np.abs(eh_h),
              eh_g, C.r[2] * np.abs(eh_g), eh_t, C.r[3] * np.abs(eh_t),
              eh_Q, C.r[4] * np.abs(eh_Q))
    return outputs, derivs


def resolve_controller(params: ControllerParams, plant_params: HFVParams | None = None,
                       trim=None) -> ControllerConstants:
    """Gain signs and feed-forward for a design, from the trim (computed if not given).

    The trim defaults to 7700 ft/s, 85000 ft, γ = 0 (the scenarios' start).
    """
    if trim is None:
        from hfvctl.model.trim import trim_cruise

        trim = trim_cruise(7700.0, 85000.0, plant_params)
    signs = gain_signs(trim)
    schedule = None
    if params.feedforward and params.feedforward_schedule == "reference":
        schedule = trim_schedule(trim, params.schedule_span)
    return controller_constants(params, signs,
                                (trim.inputs[0], trim.inputs[1], trim.alpha), schedule)


def controller_block(params: ControllerParams, plant_params: HFVParams | None = None,
                     trim=None, name: str = "controller") -> ct.NonlinearIOSystem:
    """Create the AATC / CATC controller block of a design.

    Parameters
    ----------
    params : ControllerParams
        The design (e.g. ``PRESETS["tuned"]`` or ``catc(PRESETS["tuned"])``).
    plant_params : HFVParams, optional
        Model used for the gain signs and trim feed-forward.
    trim : TrimResult, optional
        Trim giving gain signs and feed-forward; computed at 7700 ft/s,
        85000 ft if omitted.
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        States :data:`CONTROLLER_STATES`, inputs :data:`CONTROLLER_INPUTS`,
        outputs :data:`CONTROLLER_OUTPUTS`. The initial state is
        ``I = 0, N̂ = N̂(0)`` (:func:`controller_initial_state`).
    """
    if not isinstance(params, ControllerParams):
        raise ValueError(f"params must be a ControllerParams, got {type(params).__name__}")
    # gains, signs and feed-forward are python-control parameters (``params["controller"]``):
    # a compiled loop takes another design of the same structure as new values
    def updfcn(t, x, u, params):
        return np.array(controller_law(t, *u, x, params["controller"])[1])

    def outfcn(t, x, u, params):
        return np.array(controller_law(t, *u, x, params["controller"])[0])

    return ct.nlsys(updfcn, outfcn, name=name, states=list(CONTROLLER_STATES),
                    inputs=list(CONTROLLER_INPUTS), outputs=list(CONTROLLER_OUTPUTS),
                    params={"controller": resolve_controller(params, plant_params, trim)})


def controller_initial_state(params: ControllerParams) -> np.ndarray:
    """Initial controller state: integrals zero, estimates at N̂(0)."""
    return np.array([v for s in STAGES for v in (0.0, params.stage(s).Nhat0)])
