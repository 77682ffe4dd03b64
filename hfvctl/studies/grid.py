"""A grid sweep: every point of a full-factorial grid over chosen dispersion fields.

The proposer is :meth:`GridSpec.points` (each field at evenly spaced variates across its
support, the others nominal); the executor, the store and resuming (a rerun runs only
the points it lacks) are the study engine's (:class:`hfvctl.studies.engine.Session`).

Examples
--------
>>> from hfvctl.studies.grid import GridSpec
>>> spec = GridSpec(levels={"m": 3, "Iyy": 2}, dispersion="10%", t_final=5.0)
>>> names = [d.field for d in spec.dispersion.dispersions]
>>> [{n: z[names.index(n)] for n in ("m", "Iyy")} for _, z in spec.points()[:3]]
[{'m': -1.0, 'Iyy': -1.0}, {'m': -1.0, 'Iyy': 1.0}, {'m': 0.0, 'Iyy': -1.0}]
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np

from hfvctl.blocks.actuators import ACTUATOR_CASES
from hfvctl.studies.campaign import CampaignSpec, variate_record
from hfvctl.studies.engine import Session
from hfvctl.studies.executor import Executor
from hfvctl.studies.requirements import parse_requirements
from hfvctl.studies.settings import KeyedStudy, RunSettings, with_run_settings

__all__ = ["GridSpec", "sweep", "evaluate_point"]

STUDY = "grid"  # the sweep's name in its store


@with_run_settings()
@dataclass(frozen=True)
class GridSpec(KeyedStudy):
    """What a grid sweep runs. Every field is data (it is stored with the sweep)."""

    KIND: ClassVar[str] = "grid sweep"

    levels: Mapping[str, int]
    """Dispersed field → number of levels [-], ≥ 1, evenly spaced over its variate's support
    (uniform ±1, normal ±3; 1 level: the nominal). The last field varies fastest."""
    case: str = "hysteresis"
    """Actuator case."""
    controller: str = "aatc"
    """Controller (``aatc``, ``catc``, ``lqr``, ``observer``)."""
    seed: int = 0
    """Seed of each point's disturbance noise (point i: run i of a campaign)."""
    requirements: tuple[str, ...] = ()
    """Requirements (:mod:`hfvctl.studies.requirements`) whose robustness each row holds."""
    run: RunSettings = field(default_factory=RunSettings)
    """What every point shares (:class:`hfvctl.studies.settings.RunSettings`)."""

    def __post_init__(self) -> None:
        if not isinstance(self.levels, Mapping) or not self.levels:
            raise ValueError("levels must map at least one dispersed field to a count")
        known = [d.field for d in self.dispersion.dispersions]
        for name, k in self.levels.items():
            if name not in known:
                raise ValueError(f"grid field {name!r} is not dispersed; expected one of {known}")
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise ValueError(f"grid levels of {name!r} must be an integer >= 1, got {k!r}")
        object.__setattr__(self, "levels", {n: int(k) for n, k in self.levels.items()})
        if self.case not in ACTUATOR_CASES:
            raise ValueError(f"unknown case {self.case!r}; expected one of {ACTUATOR_CASES}")
        if isinstance(self.requirements, str):
            object.__setattr__(self, "requirements", (self.requirements,))
        object.__setattr__(self, "requirements", tuple(r.text for r in self.reqs))

    @cached_property
    def campaign(self) -> CampaignSpec:
        """The campaign whose task ``(i, case, controller)`` is point i (its scenario and
        noise seed), on the point's sample instead of draw i."""
        return CampaignSpec(n=int(np.prod(list(self.levels.values()))), seed=self.seed,
                            cases=(self.case,), controllers=(self.controller,), run=self.run)

    @cached_property
    def reqs(self):
        """The parsed requirements."""
        return parse_requirements(self.requirements, self.campaign.columns()) \
            if self.requirements else ()

    def points(self) -> list[tuple[int, tuple[float, ...]]]:
        """``(index, variates)`` of every point in grid order (one variate per dispersion)."""
        disp = self.dispersion.dispersions
        pos = {d.field: i for i, d in enumerate(disp)}
        axes = [np.linspace(*disp[pos[n]].support(), k) if k > 1 else [0.0]
                for n, k in self.levels.items()]
        out = []
        for index, values in enumerate(itertools.product(*axes)):
            z = [0.0] * len(disp)
            for name, v in zip(self.levels, values):
                z[pos[name]] = float(v)
            out.append((index, tuple(z)))
        return out

    def columns(self) -> dict[str, str]:
        """A campaign row's columns, then the variates ``z.<field>`` and ``rho_1`` …"""
        cols = dict(self.campaign.columns())
        cols.update({f"z.{d.field}": "REAL" for d in self.dispersion.dispersions})
        cols.update({f"rho_{k}": "REAL" for k in range(1, len(self.requirements) + 1)})
        return cols

    def to_dict(self) -> dict:
        """Plain data (what the store keeps to recognise the sweep on a rerun)."""
        return {"seed": self.seed, **self.run.to_dict(), "levels": dict(self.levels),
                "case": self.case, "controller": self.controller,
                "requirements": list(self.requirements)}


def evaluate_point(spec: GridSpec, task: tuple[int, tuple[float, ...]]) -> dict:
    """Run point ``task = (index, z)``: a campaign record whose row also holds the variates
    and each requirement's robustness. What a worker executes."""
    index, z = task
    record, _ = variate_record(spec.campaign, (index, spec.case, spec.controller), z,
                               spec.reqs, index)
    record["row"].update({f"z.{d.field}": v for d, v in zip(spec.dispersion.dispersions, z)})
    return record


def sweep(spec: GridSpec, out: str | os.PathLike[str], workers: int = 1,
          scheduler: str | None = None, executor: Executor | None = None,
          progress: Callable[[int, int], None] | None = None) -> tuple[list[dict], int]:
    """Run (or resume) the sweep ``spec`` into ``out/store.sqlite`` (study ``"grid"``).

    ``workers``, ``scheduler``, ``executor``: as every study
    (:class:`hfvctl.studies.engine.Session`). ``progress(done, total)`` per point run.
    Returns the rows in grid order and the number of points run by this call.
    """
    points = spec.points()
    with Session(out, executor, workers, scheduler) as session:
        study = session.open(STUDY, "grid", spec.to_toml(), spec.columns())
        done = [session.store.count(study)]

        def on_row(row: dict) -> None:
            done[0] += 1
            progress is None or progress(done[0], len(points))

        return session.evaluate(study, evaluate_point, spec, points, on_row=on_row)
