"""The physical envelope of a run: leaving it ends the run as diverged.

The envelope is one scalar root function for the integrators, the smallest
margin to any bound (:func:`smallest_margin`, a pure function the fused path
compiles); which bound was crossed is found afterwards
(:meth:`Envelope.describe`), so the solver tracks one root, not five.

Examples
--------
>>> import numpy as np
>>> from hfvctl.model.envelope import Envelope
>>> env = Envelope()
>>> labels = ("hfv_V", "hfv_h", "hfv_gamma", "hfv_theta")
>>> x = np.array([7700.0, 85000.0, 0.0, np.radians(25.0)])
>>> bool(env.margin_function(labels)(0.0, x) < 0)
True
>>> env.describe(labels, x)[1]
'|alpha| reached 25 deg, envelope ±20 deg'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Envelope", "smallest_margin", "margins", "ENVELOPE_STATES"]

#: Closed-loop state labels the envelope reads (V, h, γ, θ of the plant block).
ENVELOPE_STATES = ("hfv_V", "hfv_h", "hfv_gamma", "hfv_theta")


def margins(x, iV, ih, ig, it, bounds):
    """The five margins (α, V low, V high, h low, h high), each negative outside its bound.

    Arithmetic and ``np.abs`` only, so it also takes CasADi symbols (the compiled
    loop's envelope check, :mod:`hfvctl.sim.integrate`).
    """
    alpha_max, V_min, V_max, h_min, h_max = bounds
    return (alpha_max - np.abs(x[it] - x[ig]), x[iV] - V_min, V_max - x[iV], x[ih] - h_min,
            h_max - x[ih])


def smallest_margin(x, iV, ih, ig, it, bounds):
    """Smallest distance of state ``x`` to the envelope (negative outside, −1 if not finite).

    ``bounds`` is :meth:`Envelope.bounds`; ``iV, ih, ig, it`` index V, h, γ, θ in ``x``.
    """
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            return -1.0
    return float(min(margins(x, iV, ih, ig, it, bounds)))


@dataclass(frozen=True)
class Envelope:
    """Physical envelope; leaving it ends a run as diverged."""

    alpha_max_deg: float = 20.0
    """Largest |α| [deg]."""
    V_min: float = 3000.0
    """Lowest airspeed [ft/s]."""
    V_max: float = 15000.0
    """Highest airspeed [ft/s]."""
    h_min: float = 0.0
    """Lowest altitude [ft]."""
    h_max: float = 200000.0
    """Highest altitude [ft]."""

    def __post_init__(self) -> None:
        for name in ("alpha_max_deg", "V_min", "V_max", "h_min", "h_max"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Envelope.{name} must be a finite number, got {v!r}")
        if self.alpha_max_deg <= 0:
            raise ValueError(f"Envelope.alpha_max_deg must be positive, got {self.alpha_max_deg}")
        if not self.V_min < self.V_max:
            raise ValueError(f"Envelope.V_min ({self.V_min}) must be < V_max ({self.V_max})")
        if not self.h_min < self.h_max:
            raise ValueError(f"Envelope.h_min ({self.h_min}) must be < h_max ({self.h_max})")

    def bounds(self) -> tuple[float, float, float, float, float]:
        """``(α_max [rad], V_min, V_max, h_min, h_max)`` as :func:`smallest_margin` takes them."""
        return (math.radians(self.alpha_max_deg), float(self.V_min), float(self.V_max),
                float(self.h_min), float(self.h_max))

    @staticmethod
    def indices(labels: Sequence[str]) -> tuple[int, int, int, int]:
        """Positions of V, h, γ, θ among the closed loop's state ``labels``."""
        try:
            return tuple(list(labels).index(s) for s in ENVELOPE_STATES)  # type: ignore[return-value]
        except ValueError:
            raise ValueError(f"the closed loop needs states {ENVELOPE_STATES} for the envelope "
                             f"check; it has {tuple(labels)}") from None

    def margin_function(self, labels: Sequence[str]) -> Callable[[float, np.ndarray], float]:
        """``margin(t, x)``: the smallest margin, for closed-loop states named ``labels``."""
        iV, ih, ig, it = self.indices(labels)
        bounds = self.bounds()
        return lambda t, x: smallest_margin(x, iV, ih, ig, it, bounds)

    def describe(self, labels: Sequence[str], x: np.ndarray) -> tuple[str, str]:
        """``(signal, text)`` for the bound that ``x`` crossed (or the first non-finite state)."""
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            bad = [lab for lab, v in zip(labels, x) if not np.isfinite(v)][0]
            return bad, f"{bad} not finite"
        iV, ih, ig, it = self.indices(labels)
        alpha, V, h = x[it] - x[ig], x[iV], x[ih]
        checks = [
            ("alpha", math.radians(self.alpha_max_deg) - abs(alpha),
             f"|alpha| reached {abs(math.degrees(alpha)):.3g} deg, "
             f"envelope ±{self.alpha_max_deg:g} deg"),
            ("V", V - self.V_min, f"V = {V:.6g} ft/s below {self.V_min:g} ft/s"),
            ("V", self.V_max - V, f"V = {V:.6g} ft/s above {self.V_max:g} ft/s"),
            ("h", h - self.h_min, f"h = {h:.6g} ft below {self.h_min:g} ft"),
            ("h", self.h_max - h, f"h = {h:.6g} ft above {self.h_max:g} ft"),
        ]
        name, _, text = min(checks, key=lambda c: c[1])
        return name, text
