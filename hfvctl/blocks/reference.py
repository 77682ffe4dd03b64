"""Reference filters, Eq. (59)-(60), and their analysis.

y_ref / y_c = ωn² / (s² + 2ζωn s + ωn²) with ωn = 0.03 rad/s, ζ = 0.95, as a
python-control LTI block with states and outputs ``<y>_ref, <y>_ref_dot``.
Its state is the reference and its rate, so initialising it at the trim
value starts the reference where the vehicle is.

Examples
--------
>>> from hfvctl.blocks.reference import reference_filter, analyze_filter
>>> f = reference_filter("V")
>>> f.input_labels, f.output_labels
(['V_c'], ['V_ref', 'V_ref_dot'])
>>> round(analyze_filter().dc_gain, 12)
1.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

__all__ = ["FilterParams", "reference_filter", "FilterAnalysis", "analyze_filter",
           "filter_response"]

_SIGNALS = ("V", "h")


@dataclass(frozen=True)
class FilterParams:
    """Second-order reference filter settings (SPEC 4)."""

    omega_n: float = 0.03
    """Natural frequency ωn [rad/s]."""
    zeta: float = 0.95
    """Damping ratio ζ [-]."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.omega_n) and self.omega_n > 0):
            raise ValueError(f"FilterParams.omega_n must be positive, got {self.omega_n}")
        if not (math.isfinite(self.zeta) and self.zeta > 0):
            raise ValueError(f"FilterParams.zeta must be positive, got {self.zeta}")

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) with state (y_ref, y_ref_dot) and outputs equal to the state."""
        w, z = self.omega_n, self.zeta
        A = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
        B = np.array([[0.0], [w * w]])
        return A, B, np.eye(2), np.zeros((2, 1))


def reference_filter(signal: str, params: FilterParams | None = None,
                     name: str | None = None) -> ct.StateSpace:
    """The reference filter of ``signal`` (``V`` or ``h``) as an LTI block.

    Input ``<signal>_c``; states and outputs ``<signal>_ref``,
    ``<signal>_ref_dot``.
    """
    if signal not in _SIGNALS:
        raise ValueError(f"unknown reference signal {signal!r}; expected one of {_SIGNALS}")
    params = FilterParams() if params is None else params
    names = [f"{signal}_ref", f"{signal}_ref_dot"]
    return ct.ss(*params.matrices(), name=name or f"{signal}_filter", inputs=[f"{signal}_c"],
                 outputs=names, states=names)


@dataclass(frozen=True)
class FilterAnalysis:
    """Characteristics of the reference filter (from the V_ref output)."""

    poles: np.ndarray
    damping: float
    natural_frequency: float
    """[rad/s]"""
    bandwidth: float
    """Half-power (−3.01 dB) bandwidth [rad/s]."""
    dc_gain: float
    step_info: dict[str, float]
    """``control.step_info`` of the unit step response (times in s)."""

    def as_dict(self) -> dict:
        """JSON-ready view (poles as [re, im] pairs)."""
        return {"poles": [[float(p.real), float(p.imag)] for p in self.poles],
                "damping": self.damping, "natural_frequency": self.natural_frequency,
                "bandwidth": self.bandwidth, "dc_gain": self.dc_gain,
                "step_info": {k: float(v) for k, v in self.step_info.items()}}


def analyze_filter(params: FilterParams | None = None) -> FilterAnalysis:
    """Poles, damping, natural frequency, bandwidth, DC gain and step information."""
    sys = reference_filter("V", params)[0, 0]
    wn, zeta, poles = ct.damp(sys, doprint=False)
    return FilterAnalysis(
        poles=np.asarray(poles), damping=float(zeta[0]), natural_frequency=float(wn[0]),
        # half-power point (−3.0103 dB), not python-control's default of exactly −3 dB
        bandwidth=float(ct.bandwidth(sys, dbdrop=-10.0 * np.log10(2.0))),
        dc_gain=float(np.real(ct.dcgain(sys))),
        # a horizon past the peak (≈ 335 s for the defaults) so overshoot is seen
        step_info={k: float(v) for k, v in ct.step_info(
            sys, T=np.linspace(0.0, 40.0 / float(wn[0]), 8001)).items()})


def filter_response(params: FilterParams | None = None, t_final: float = 300.0,
                    n: int = 601) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit step response ``(t, y_ref, y_ref_dot)`` of the filter."""
    sys = reference_filter("V", params)
    t = np.linspace(0.0, t_final, n)
    resp = ct.step_response(sys, t)
    return t, resp.outputs[0, 0], resp.outputs[1, 0]
