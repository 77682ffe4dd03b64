"""Input checks shared by the data classes: one message format for a bad number."""

from __future__ import annotations

import math
import numbers

__all__ = ["finite_real"]


def finite_real(owner: str, name: str, value) -> float:
    """``value`` as a float, or a ``ValueError`` naming ``owner.name`` (bools are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    return value
