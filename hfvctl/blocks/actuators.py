"""Actuator blocks: ideal, dead-zone (Eq. 3) and Bouc–Wen hysteresis (Eq. 4).

Every actuator is its own python-control block between the controller and
the plant, with input ``<u>_cmd`` and output ``<u>`` (``u`` is ``Phi`` or
``delta_e``). The input–output maps are pure functions (:func:`deadzone`,
:func:`bouc_wen_rates`, :func:`bouc_wen_output`) shared with the fast
simulation path.

Bouc–Wen needs the input rate u̇. The block contains a first-order servo
u_s' = (u_cmd − u_s)/τ and uses u_s as the hysteresis input and u_s' as u̇;
both u_s and the hysteretic variable ℓ are states of the block. For τ small
against the command's time scale (the loop's fastest stage is ≈ 0.08 s)
results barely depend on τ (SPEC 5.3: τ from 0.02 to 0.1 s changes them by
less than 0.5 %); default τ = 0.03 s.

Examples
--------
>>> from hfvctl.blocks.actuators import deadzone_actuator, CASE1_DEADZONE
>>> act = deadzone_actuator("delta_e", CASE1_DEADZONE["delta_e"])
>>> act.input_labels, act.output_labels
(['delta_e_cmd'], ['delta_e'])
>>> float(act.output(0.0, [], [0.25])[0])
0.15
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass

import control as ct
import numpy as np

__all__ = [
    "apply_actuator_overrides", "DEADZONE_FIELDS", "BOUC_WEN_FIELDS",
    "DeadZoneParams",
    "BoucWenParams",
    "ActuatorLimits",
    "CASE1_DEADZONE",
    "CASE2_HYSTERESIS",
    "FIG1_DEADZONE",
    "FIG1_BOUC_WEN",
    "ACTUATOR_CASES",
    "deadzone",
    "bouc_wen_ell_rate",
    "bouc_wen_rates",
    "bouc_wen_output",
    "bouc_wen_loading_curve",
    "ideal_actuator",
    "deadzone_actuator",
    "hysteresis_actuator",
    "ActuatorSpec",
    "case_actuators",
]

#: The paper's actuator cases: no nonlinearity, dead-zone, Bouc–Wen hysteresis.
ACTUATOR_CASES = ("ideal", "deadzone", "hysteresis")
_SIGNALS = ("Phi", "delta_e")


def _finite(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ValueError(f"{owner}.{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class DeadZoneParams:
    """Dead-zone, Eq. (3): v = k_r(u − u_a) above u_a, k_l(u − u_b) below u_b, else 0."""

    u_a: float = 0.1
    """Right breakpoint [input unit]."""
    u_b: float = -0.1
    """Left breakpoint, ≤ u_a [input unit]."""
    k_r: float = 1.0
    """Right slope [-], ≥ 0."""
    k_l: float = 1.0
    """Left slope [-], ≥ 0 (0 gives v = 0 for every u ≤ u_a)."""

    def __post_init__(self) -> None:
        _finite("DeadZoneParams", u_a=self.u_a, u_b=self.u_b, k_r=self.k_r, k_l=self.k_l)
        if self.u_b > self.u_a:
            raise ValueError(f"DeadZoneParams.u_b ({self.u_b}) must be <= u_a ({self.u_a})")
        for name in ("k_r", "k_l"):
            if getattr(self, name) < 0:
                raise ValueError(f"DeadZoneParams.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class BoucWenParams:
    """Bouc–Wen hysteresis, Eq. (4) in its standard form (SPEC 3).

    ``v = a b u + (1 − a) b ℓ``,  ``ℓ̇ = u̇ − c |u̇| |ℓ|^(n−1) ℓ − ω u̇ |ℓ|^n``.
    """

    a: float = 0.5
    """Ratio of the linear part [-] (Case 2: a b = 0.5)."""
    b: float = 1.0
    """Gain [-] (Case 2: (1 − a) b = 0.5)."""
    c: float = 0.3
    """Shape constant [1/input unit^n]."""
    omega: float = 0.05
    """Shape constant ω [1/input unit^n]."""
    n: float = 1.0
    """Smoothness exponent [-], ≥ 1."""
    tau: float = 0.03
    """Time constant of the servo that provides u̇ [s]."""

    def __post_init__(self) -> None:
        _finite("BoucWenParams", a=self.a, b=self.b, c=self.c, omega=self.omega,
                n=self.n, tau=self.tau)
        if self.n < 1.0:
            raise ValueError(f"BoucWenParams.n must be >= 1, got {self.n}")
        if self.tau <= 0.0:
            raise ValueError(f"BoucWenParams.tau must be positive, got {self.tau} s")
        if self.c + self.omega <= 0.0:
            raise ValueError(
                f"BoucWenParams needs c + omega > 0 for a bounded loop, got {self.c + self.omega}")


@dataclass(frozen=True)
class ActuatorLimits:
    """Optional saturation and rate limit of an actuator (off by default)."""

    lower: float = -math.inf
    """Lower position limit [input unit]."""
    upper: float = math.inf
    """Upper position limit [input unit]."""
    rate: float = math.inf
    """Rate limit [input unit/s]; a finite value adds a servo state."""
    tau: float = 0.03
    """Servo time constant used when a rate limit is set [s]."""

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "rate", "tau"):
            if math.isnan(getattr(self, name)):
                raise ValueError(f"ActuatorLimits.{name} must not be NaN")
        if self.lower >= self.upper:
            raise ValueError(f"ActuatorLimits.lower ({self.lower}) must be < upper ({self.upper})")
        if self.rate <= 0:
            raise ValueError(f"ActuatorLimits.rate must be positive, got {self.rate}")
        if not (0 < self.tau < math.inf):
            raise ValueError(f"ActuatorLimits.tau must be positive and finite, got {self.tau}")


#: Case 1 dead-zones, Eq. (61)-(62): Φ has v = 0 for every u ≤ 0.1.
CASE1_DEADZONE = {
    "Phi": DeadZoneParams(u_a=0.1, u_b=-0.1, k_r=1.0, k_l=0.0),
    "delta_e": DeadZoneParams(u_a=0.1, u_b=-0.1, k_r=1.0, k_l=1.0),
}
#: Case 2 hysteresis, Eq. (63)-(64), on both inputs.
CASE2_HYSTERESIS = {
    "Phi": BoucWenParams(a=0.5, b=1.0, c=0.3, omega=0.05, n=1.0),
    "delta_e": BoucWenParams(a=0.5, b=1.0, c=0.3, omega=0.05, n=1.0),
}
#: The paper's Fig. 1 settings.
FIG1_DEADZONE = DeadZoneParams(u_a=0.1, u_b=-0.1, k_r=10 / 9, k_l=10 / 9)
#: The paper's Fig. 1 Bouc–Wen settings.
FIG1_BOUC_WEN = BoucWenParams(a=1 / 3, b=3.0, c=1.0, omega=0.5, n=1.0)


def deadzone(u, u_a, u_b, k_r, k_l):
    """Dead-zone map, Eq. (3); continuous, branch-free, elementwise."""
    return k_r * np.maximum(u - u_a, 0.0) + k_l * np.minimum(u - u_b, 0.0)


def bouc_wen_ell_rate(u_dot, ell, c, omega, n):
    """``ℓ̇ = u̇ − c |u̇| |ℓ|^(n−1) ℓ − ω u̇ |ℓ|^n`` (standard Bouc–Wen, SPEC 3)."""
    abs_ell = np.abs(ell)
    return u_dot - c * np.abs(u_dot) * abs_ell ** (n - 1.0) * ell - omega * u_dot * abs_ell ** n


def bouc_wen_rates(u_cmd, u_servo, ell, tau, c, omega, n, rate_limit=np.inf):
    """Servo rate u̇ = (u_cmd − u_s)/τ (rate limited) and ℓ̇ of the Bouc–Wen block."""
    u_dot = np.minimum(np.maximum((u_cmd - u_servo) / tau, -rate_limit), rate_limit)
    return u_dot, bouc_wen_ell_rate(u_dot, ell, c, omega, n)


def bouc_wen_output(u_servo, ell, a, b):
    """Bouc–Wen output v = a b u + (1 − a) b ℓ."""
    return a * b * u_servo + (1.0 - a) * b * ell


def bouc_wen_loading_curve(u: float, params: BoucWenParams) -> float:
    """ℓ reached from ℓ = 0 at u = 0 by moving monotonically to ``u``.

    On the loading branch dℓ/du = 1 − (c + ω)|ℓ|^n (odd in u). For n = 1,
    ℓ = sign(u)(1 − exp(−(c + ω)|u|))/(c + ω) (SPEC 5.3).
    """
    k = params.c + params.omega
    if params.n == 1.0:
        return float(np.sign(u) * -np.expm1(-k * abs(u)) / k)
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda _, ell: 1.0 - k * np.abs(ell) ** params.n, (0.0, abs(u)), [0.0],
                    rtol=1e-12, atol=1e-14)
    return float(np.sign(u) * sol.y[0, -1])


def _check_signal(signal: str) -> None:
    if signal not in _SIGNALS:
        raise ValueError(f"unknown actuator signal {signal!r}; expected one of {_SIGNALS}")


def _clip(v, limits: ActuatorLimits):
    """Saturate a scalar signal (no-op without limits; scalars so that it traces)."""
    if not math.isinf(limits.lower):
        v = np.maximum(v, limits.lower)
    if not math.isinf(limits.upper):
        v = np.minimum(v, limits.upper)
    return v


def _static_or_servo(signal: str, name: str | None, limits: ActuatorLimits, vmap,
                     params: dict):
    """Block applying ``vmap(u, params)`` to the command, through a rate-limited servo if asked.

    The map's constants are python-control parameters (``params``), so a compiled
    loop takes another dead-zone as new values (:mod:`hfvctl.sim.tracing`).
    """
    name = name or f"{signal}_actuator"
    inputs, outputs = [f"{signal}_cmd"], [signal]
    if math.isinf(limits.rate):
        return ct.nlsys(None, lambda t, x, u, p: np.array([_clip(vmap(u[0], p), limits)]),
                        name=name, inputs=inputs, outputs=outputs, params=params)

    def servo(t, x, u, p):
        return np.array([np.minimum(np.maximum((u[0] - x[0]) / limits.tau, -limits.rate),
                                    limits.rate)])

    return ct.nlsys(servo, lambda t, x, u, p: np.array([_clip(vmap(x[0], p), limits)]),
                    name=name, inputs=inputs, outputs=outputs, states=[f"{signal}_servo"],
                    params=params)


def _unit_map(u, params):
    return u


def ideal_actuator(signal: str, limits: ActuatorLimits | None = None,
                   name: str | None = None) -> ct.NonlinearIOSystem:
    """Ideal actuator v = u (optionally saturated and rate limited).

    Examples
    --------
    >>> from hfvctl.blocks.actuators import ideal_actuator
    >>> float(ideal_actuator("Phi").output(0, [], [0.3])[0])
    0.3
    """
    _check_signal(signal)
    return _static_or_servo(signal, name, limits or ActuatorLimits(), _unit_map, {})


def _deadzone_map(key: str):
    def vmap(u, params):
        return deadzone(u, *params[key])

    return vmap


def deadzone_actuator(signal: str, params: DeadZoneParams | None = None,
                      limits: ActuatorLimits | None = None,
                      name: str | None = None) -> ct.NonlinearIOSystem:
    """Dead-zone actuator, Eq. (3) (Case 1 settings of ``signal`` by default).

    Its breakpoints and slopes are the block's python-control parameter
    ``<signal>_deadzone = (u_a, u_b, k_r, k_l)`` (named per signal: ``interconnect``
    merges every block's parameters into one dict).
    """
    _check_signal(signal)
    dz = CASE1_DEADZONE[signal] if params is None else params
    values = (float(dz.u_a), float(dz.u_b), float(dz.k_r), float(dz.k_l))
    key = f"{signal}_deadzone"
    return _static_or_servo(signal, name, limits or ActuatorLimits(), _deadzone_map(key),
                            {key: values})


def hysteresis_actuator(signal: str, params: BoucWenParams | None = None,
                        limits: ActuatorLimits | None = None,
                        name: str | None = None) -> ct.NonlinearIOSystem:
    """Bouc–Wen hysteresis actuator with its servo (Case 2 settings by default).

    States ``<u>_servo`` (the servo position, the hysteresis input) and
    ``<u>_ell`` (ℓ). No feed-through: the output depends on the states only.
    A rate limit in ``limits`` clips u̇; ``limits.tau`` is not used (the
    servo time constant is ``params.tau``). The block's python-control
    parameter ``<signal>_bouc_wen = (a, b, c, omega, tau)`` holds the values a run may
    change; the exponent n is structural.
    """
    _check_signal(signal)
    bw = CASE2_HYSTERESIS[signal] if params is None else params
    limits = limits or ActuatorLimits()
    n = float(bw.n)
    key = f"{signal}_bouc_wen"

    def updfcn(t, x, u, p):
        a, b, c, omega, tau = p[key]
        return np.array(bouc_wen_rates(u[0], x[0], x[1], tau, c, omega, n, limits.rate))

    def outfcn(t, x, u, p):
        a, b, c, omega, tau = p[key]
        return np.array([_clip(bouc_wen_output(x[0], x[1], a, b), limits)])

    values = (float(bw.a), float(bw.b), float(bw.c), float(bw.omega), float(bw.tau))
    return ct.nlsys(updfcn, outfcn, name=name or f"{signal}_actuator",
                    inputs=[f"{signal}_cmd"], outputs=[signal],
                    states=[f"{signal}_servo", f"{signal}_ell"], params={key: values})


@dataclass(frozen=True)
class ActuatorSpec:
    """Everything that defines one actuator: its kind, parameters and limits.

    The python-control block (:meth:`block`), its initial state
    (:meth:`initial_state`) and the fast simulation path are all made from
    this one description.
    """

    kind: str = "ideal"
    """``ideal``, ``deadzone`` or ``hysteresis``."""
    deadzone: DeadZoneParams = DeadZoneParams()
    """Dead-zone settings (used when ``kind == "deadzone"``)."""
    bouc_wen: BoucWenParams = BoucWenParams()
    """Bouc–Wen settings (used when ``kind == "hysteresis"``)."""
    limits: ActuatorLimits = ActuatorLimits()
    """Optional saturation and rate limit."""

    def __post_init__(self) -> None:
        if self.kind not in ACTUATOR_CASES:
            raise ValueError(f"unknown actuator kind {self.kind!r}; expected one of "
                             f"{ACTUATOR_CASES}")

    @property
    def has_servo(self) -> bool:
        """True if the block has a servo state."""
        return self.kind == "hysteresis" or not math.isinf(self.limits.rate)

    def block(self, signal: str, name: str | None = None) -> ct.NonlinearIOSystem:
        """The python-control block for ``signal`` (``Phi`` or ``delta_e``)."""
        if self.kind == "ideal":
            return ideal_actuator(signal, self.limits, name)
        if self.kind == "deadzone":
            return deadzone_actuator(signal, self.deadzone, self.limits, name)
        return hysteresis_actuator(signal, self.bouc_wen, self.limits, name)

    def initial_state(self, u0: float) -> np.ndarray:
        """Block state for a first command ``u0``: servo at ``u0``, ℓ on the loading curve."""
        if self.kind == "hysteresis":
            return np.array([u0, bouc_wen_loading_curve(u0, self.bouc_wen)])
        return np.array([u0]) if self.has_servo else np.zeros(0)

    def output(self, u):
        """Steady output for a constant input ``u`` held from the initial state."""
        if self.kind == "deadzone":
            dz = self.deadzone
            v = deadzone(u, dz.u_a, dz.u_b, dz.k_r, dz.k_l)
        elif self.kind == "hysteresis":
            v = bouc_wen_output(u, bouc_wen_loading_curve(u, self.bouc_wen),
                                self.bouc_wen.a, self.bouc_wen.b)
        else:
            v = u
        return _clip(v, self.limits)


def case_actuators(case: str, limits: dict[str, ActuatorLimits] | None = None,
                   servo_tau: float | None = None) -> dict[str, ActuatorSpec]:
    """Actuator specs ``{"Phi": .., "delta_e": ..}`` of a paper case.

    ``case`` is ``ideal``, ``deadzone`` (Case 1, Eq. 61-62) or
    ``hysteresis`` (Case 2, Eq. 63-64); ``servo_tau`` [s] replaces the
    Bouc–Wen servo time constant (default 0.03 s).
    """
    if case not in ACTUATOR_CASES:
        raise ValueError(f"unknown actuator case {case!r}; expected one of {ACTUATOR_CASES}")
    limits = limits or {}
    unknown = set(limits) - set(_SIGNALS)
    if unknown:
        raise ValueError(f"unknown actuator signal(s) in limits: {sorted(unknown)}")
    bouc_wen = dict(CASE2_HYSTERESIS)
    if servo_tau is not None:
        bouc_wen = {s: dataclasses.replace(bw, tau=servo_tau) for s, bw in bouc_wen.items()}
    return {s: ActuatorSpec(kind=case, deadzone=CASE1_DEADZONE[s],
                            bouc_wen=bouc_wen[s],
                            limits=limits.get(s, ActuatorLimits()))
            for s in _SIGNALS}


#: The dead-zone and Bouc–Wen fields an override (a dispersed sample) may replace.
DEADZONE_FIELDS = ("u_a", "u_b", "k_r", "k_l")
#: The Bouc–Wen fields an override may replace.
BOUC_WEN_FIELDS = ("a", "b", "c", "omega")


def apply_actuator_overrides(specs: Mapping[str, ActuatorSpec],
                             overrides: Mapping[str, Mapping[str, float]]
                             ) -> dict[str, ActuatorSpec]:
    """Actuator specs with dead-zone / Bouc–Wen fields replaced.

    ``specs`` as made by :func:`hfvctl.blocks.actuators.case_actuators`;
    ``overrides`` as in :attr:`Sample.actuators`. Both the dead-zone and the
    Bouc–Wen settings are replaced whatever the spec's kind (the kind picks
    which one the block uses).

    Examples
    --------
    >>> from hfvctl.blocks.actuators import case_actuators
    >>> from hfvctl.blocks.actuators import apply_actuator_overrides
    >>> out = apply_actuator_overrides(case_actuators("deadzone"), {"delta_e": {"u_a": 0.12}})
    >>> out["delta_e"].deadzone.u_a, out["Phi"].deadzone.u_a
    (0.12, 0.1)
    """
    out = dict(specs)
    for signal, fields_ in overrides.items():
        if signal not in out:
            raise ValueError(f"actuator override for unknown signal {signal!r}; expected one "
                             f"of {tuple(out)}")
        dz = {f: v for f, v in fields_.items() if f in DEADZONE_FIELDS}
        bw = {f: v for f, v in fields_.items() if f in BOUC_WEN_FIELDS}
        bad = sorted(set(fields_) - set(dz) - set(bw))
        if bad:
            raise ValueError(f"actuator override {signal}: unknown field(s) {', '.join(bad)}; "
                             f"expected {DEADZONE_FIELDS + BOUC_WEN_FIELDS}")
        spec = out[signal]
        try:
            deadzone: DeadZoneParams = dataclasses.replace(spec.deadzone, **dz)
            bouc_wen: BoucWenParams = dataclasses.replace(spec.bouc_wen, **bw)
        except ValueError as exc:
            raise ValueError(f"actuator override {signal}: {exc}") from None
        out[signal] = dataclasses.replace(spec, deadzone=deadzone, bouc_wen=bouc_wen)
    return out
