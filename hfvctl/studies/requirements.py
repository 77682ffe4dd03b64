"""Requirements on a run and their robustness (SPEC 11): data, parsed once, evaluated on a row.

A requirement bounds one metric of a campaign row (:func:`hfvctl.studies.campaign.result_row`),
or is one of two named properties:

``envelope``
    the run stays in the physical envelope; robustness: the row's
    ``envelope_margin`` (:func:`hfvctl.sim.metrics.envelope_margin`: the
    smallest margin left to any bound over the run, as a fraction of the
    margin at trim; negative for a run that left it, however early).
``no chattering``
    the SPEC 10 verdict finds no chattering or burst; robustness: the row's
    ``chattering_margin`` (:func:`hfvctl.sim.metrics.chattering_margin`).
``METRIC <= BOUND``, ``abs(METRIC) <= BOUND`` (or ``>=``)
    a bound b > 0 on a column of the row; robustness (b − v) / b for ``<=``,
    (v − b) / b for ``>=``. Signed columns (``e_V_final``, ``e_h_final``) are
    bounded through ``abs(...)``.

Robustness is positive when the requirement holds, negative when it is
violated, and its size says how far, in units of the bound. A run that did
not reach its horizon (diverged, solver failure) or had no trim gives every
requirement its (negative) envelope robustness: its other metrics are
undefined. Several requirements: the smallest robustness.

Examples
--------
>>> from hfvctl.studies.requirements import parse_requirements, robustness
>>> reqs = parse_requirements(["abs(e_V_final) <= 1e-3", "envelope"])
>>> row = {"status": "ok", "e_V_final": -2.5e-4, "envelope_margin": 0.9}
>>> [round(r.robustness(row), 3) for r in reqs]
[0.75, 0.9]
>>> robustness(reqs, {"status": "diverged", "envelope_margin": -0.4})
-0.4
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

__all__ = ["Requirement", "parse_requirement", "parse_requirements", "robustness",
           "SIGNED_METRICS", "NAMED"]

#: Row columns that carry a sign: a bound on them must say ``abs(...)``.
SIGNED_METRICS = ("e_V_final", "e_h_final")
#: The named requirements and the row column holding their robustness.
NAMED = {"envelope": "envelope_margin", "no chattering": "chattering_margin"}
_ALIASES = {"envelope": "envelope", "stays in the envelope": "envelope",
            "no chattering": "no chattering", "no_chattering": "no chattering"}
# columns that are not metrics of the run's behaviour
_NOT_METRICS = {"run", "case", "controller", "status", "chattering", "chattering_reason",
                "diverged_at", "envelope_margin", "chattering_margin"}
_BOUND = re.compile(r"^\s*(?:(abs)\s*\(\s*([^()\s]+)\s*\)|([^()\s<>=]+))\s*(<=|>=|<|>)\s*"
                    r"(\S+)\s*$")


@dataclass(frozen=True)
class Requirement:
    """One requirement, as parsed by :func:`parse_requirement`."""

    text: str
    """The requirement as written, normalised (``abs(e_V_final) <= 0.001``)."""
    kind: str
    """``envelope``, ``no chattering`` or ``bound``."""
    metric: str | None = None
    """The row column a bound reads."""
    absolute: bool = False
    """Bound on ``abs(metric)``."""
    upper: bool = True
    """``<=`` (an upper bound) or ``>=``."""
    bound: float = math.nan
    """The bound b [unit of the metric], positive and finite."""

    def value(self, row: Mapping) -> float:
        """The quantity the requirement bounds (the robustness itself for the named ones);
        NaN when the row does not define it."""
        if self.kind != "bound":
            return _float(row.get(NAMED[self.kind]))
        v = _float(row.get(self.metric))
        return abs(v) if self.absolute else v

    def robustness(self, row: Mapping) -> float:
        """Signed, normalised distance to violation on a campaign row (module docstring)."""
        failed = _run_failed(row)
        if failed is not None:
            return failed
        v = self.value(row)
        if not math.isfinite(v):
            return -1.0  # not measured on a finished run (e.g. a window the run lacks)
        if self.kind != "bound":
            return v
        return (self.bound - v) / self.bound if self.upper else (v - self.bound) / self.bound


def _float(v) -> float:
    try:
        return math.nan if v is None else float(v)
    except (TypeError, ValueError):
        return math.nan


def _run_failed(row: Mapping) -> float | None:
    if row.get("status") == "ok":
        return None
    margin = _float(row.get("envelope_margin"))
    return margin if math.isfinite(margin) and margin < 0.0 else -1.0


def _known_metrics(columns: Iterable[str] | None) -> set[str] | None:
    if columns is None:
        return None
    return {c for c in columns if c not in _NOT_METRICS and not c.startswith("param.")}


def parse_requirement(text: str, columns: Iterable[str] | None = None) -> Requirement:
    """Parse one requirement.

    Parameters
    ----------
    text : str
        ``envelope``, ``no chattering``, ``METRIC <= BOUND``, ``abs(METRIC) <= BOUND``
        (``>=`` for a lower bound).
    columns : iterable of str, optional
        The row's columns (e.g. :meth:`hfvctl.studies.campaign.CampaignSpec.columns`): a
        metric outside them is refused. Default: the columns of a 200 s campaign.

    Raises
    ------
    ValueError
        Naming the requirement: unknown metric, malformed expression, a bound that
        is not a positive finite number, a signed metric without ``abs``.

    Examples
    --------
    >>> from hfvctl.studies.requirements import parse_requirement
    >>> parse_requirement("max_abs_e_h_after_20s <= 0.5").bound
    0.5
    >>> parse_requirement("e_V_final <= 1e-3")
    Traceback (most recent call last):
    ...
    ValueError: requirement 'e_V_final <= 1e-3': e_V_final is signed; bound abs(e_V_final)
    """
    if not isinstance(text, str):
        raise ValueError(f"a requirement must be text, got {text!r}")
    key = " ".join(text.strip().lower().split())
    if key in _ALIASES:
        kind = _ALIASES[key]
        return Requirement(text=kind, kind=kind)
    m = _BOUND.match(text)
    if m is None:
        raise ValueError(f"requirement {text!r}: expected 'envelope', 'no chattering', "
                         "'METRIC <= BOUND' or 'abs(METRIC) <= BOUND'")
    absolute, metric = m.group(1) is not None, m.group(2) or m.group(3)
    op, bound_text = m.group(4), m.group(5)
    known = _known_metrics(_default_columns() if columns is None else columns)
    if metric not in known:
        close = sorted(c for c in known if metric.lower() in c.lower() or c.lower() in
                       metric.lower())[:4]
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ValueError(f"requirement {text!r}: unknown metric {metric!r}{hint}; metrics are "
                         "the numeric columns of a campaign row (runs.csv)")
    if metric in SIGNED_METRICS and not absolute:
        raise ValueError(f"requirement {text!r}: {metric} is signed; bound abs({metric})")
    try:
        bound = float(bound_text)
    except ValueError:
        raise ValueError(f"requirement {text!r}: the bound {bound_text!r} is not a number"
                         ) from None
    if not (math.isfinite(bound) and bound > 0.0):
        raise ValueError(f"requirement {text!r}: the bound must be a positive finite number "
                         f"(robustness is normalised by it), got {bound_text}")
    upper = op.startswith("<")
    lhs = f"abs({metric})" if absolute else metric
    return Requirement(text=f"{lhs} {'<=' if upper else '>='} {bound:g}", kind="bound",
                       metric=metric, absolute=absolute, upper=upper, bound=bound)


def parse_requirements(texts: Sequence[str] | str,
                       columns: Iterable[str] | None = None) -> tuple[Requirement, ...]:
    """Parse several requirements (:func:`parse_requirement`); at least one, none twice."""
    if isinstance(texts, str):
        texts = [texts]
    cols = None if columns is None else list(columns)
    reqs = tuple(parse_requirement(t, cols) for t in texts)
    if not reqs:
        raise ValueError("give at least one requirement")
    seen = [r.text for r in reqs]
    if len(set(seen)) != len(seen):
        raise ValueError(f"a requirement is given twice: {seen}")
    return reqs


def robustness(requirements: Sequence[Requirement], row: Mapping) -> float:
    """The smallest robustness of ``requirements`` on ``row``."""
    return min(r.robustness(row) for r in requirements)


def _default_columns() -> list[str]:
    from hfvctl.studies.campaign import CampaignSpec

    return list(CampaignSpec(n=1, controllers=("aatc",)).columns())
