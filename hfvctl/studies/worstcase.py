"""Worst-case search over the uncertainty box (SPEC 11): the sample that breaks a requirement.

A Monte Carlo campaign answers "how often"; the search answers "how bad can it
get inside the stated uncertainty". It minimises the robustness ρ of the
requirements (:mod:`hfvctl.studies.requirements`) over the box of the dispersion
variates z (uniform ±1, normal ±3), as the falsification tools do
(S-TaLiRo, Breach, PSY-TaLiRo): a cheap screening (the nominal model, then
Latin-hypercube points over the box), then CMA-ES (pycma, bounded) started
from the worst screened point. The optimiser was chosen by measurement
(``analysis/worstcase_choice.py``).

Every evaluation is a campaign run (:func:`hfvctl.studies.campaign.sample_record` on
the candidate's sample) executed by the campaign's executors (serial, process
pool, Dask) in batches the search fixes (its screening, then one CMA-ES
generation at a time), and stored in the study's store
(:class:`hfvctl.studies.store.Store`) with its variates and robustness. A rerun of the
same search replays the stored evaluations to the optimiser (which is
deterministic given its seed and what it was told) and runs only the missing
ones, so a search killed at any point resumes without running a committed
evaluation again, and a search gives the same sequence serially and in
parallel. Disturbance noise is seeded per evaluation.

Examples
--------
>>> from hfvctl.studies.worstcase import SearchSpec
>>> spec = SearchSpec(requirements=("envelope",), budget=20, preset="robust",
...                   dispersion="20%")
>>> len(spec.active_fields()), spec.n_screening
(29, 4)
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import ClassVar

import numpy as np

from hfvctl import _toml
from hfvctl.blocks.actuators import ACTUATOR_CASES
from hfvctl.studies.campaign import CampaignSpec, variate_record
from hfvctl.studies.dispersions import (
    BOUC_WEN_FIELDS,
    DEADZONE_FIELDS,
    sample_generator,
    spec_at_level,
)
from hfvctl.studies.engine import Session
from hfvctl.studies.executor import Executor
from hfvctl.studies.requirements import Requirement, parse_requirements
from hfvctl.studies.settings import KeyedStudy, RunSettings, with_run_settings

__all__ = ["SearchSpec", "SearchResult", "search", "margin", "OPTIMISERS", "evaluate",
           "worst_sample_files"]

#: ``cma``: screening, then CMA-ES (the default, chosen by measurement); ``de``: screening,
#: then scipy's differential evolution; ``random``: Monte Carlo (the campaign's own draws
#: of the same seed), the baseline a search must beat.
OPTIMISERS = ("cma", "de", "random")
#: Screening designs (:attr:`SearchSpec.screen`).
SCREENS = ("corners", "mixed", "lhs")
_AT_BOUND = 0.999  # |z| / support at or beyond this: the field sits at a bound


@with_run_settings()
@dataclass(frozen=True)
class SearchSpec(KeyedStudy):
    """What a worst-case search runs. Every field is data (it is stored with the search)."""

    KIND: ClassVar[str] = "worst-case search"

    requirements: tuple[str, ...]
    """Requirements (:func:`hfvctl.studies.requirements.parse_requirement`); the search minimises
    the smallest of their robustness."""
    budget: int = 100
    """Evaluations (runs) [-], ≥ 1."""
    seed: int = 0
    """Seed of the screening points, the optimiser and the noise of each evaluation."""
    case: str = "hysteresis"
    """Actuator case."""
    controller: str = "aatc"
    """Controller (``aatc``, ``catc``, ``lqr``, ``observer``)."""
    optimiser: str = "cma"
    """One of :data:`OPTIMISERS`."""
    screening: int | None = None
    """Screening evaluations before the optimiser (the nominal model first); default
    ``min(16, budget // 5)`` (at least 1)."""
    screen: str = "corners"
    """Screening design after the nominal: ``corners`` (random vertices of the box),
    ``lhs`` (a Latin hypercube) or ``mixed`` (half each). Corners by measurement
    (analysis/worstcase_choice.py)."""
    sigma0: float = 0.5
    """CMA-ES initial step in the normalised box [-1, 1]^d."""
    stop_on_violation: bool = False
    """End the search after the batch in which a violation is found (falsification: the
    number of simulations to the first counterexample)."""
    run: RunSettings = field(default_factory=RunSettings)
    """What every evaluation shares (:class:`hfvctl.studies.settings.RunSettings`; its
    dispersion is the uncertainty box); each setting is also a keyword and an
    attribute."""

    def __post_init__(self) -> None:
        for name, low in (("budget", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))
        if isinstance(self.requirements, str):
            object.__setattr__(self, "requirements", (self.requirements,))
        object.__setattr__(self, "requirements", tuple(self.requirements))
        if self.case not in ACTUATOR_CASES:
            raise ValueError(f"unknown case {self.case!r}; expected one of {ACTUATOR_CASES}")
        if self.optimiser not in OPTIMISERS:
            raise ValueError(f"unknown optimiser {self.optimiser!r}; expected one of "
                             f"{OPTIMISERS}")
        if self.screen not in SCREENS:
            raise ValueError(f"unknown screen {self.screen!r}; expected one of {SCREENS}")
        if not (isinstance(self.sigma0, (int, float)) and 0.0 < self.sigma0 <= 2.0):
            raise ValueError(f"sigma0 must be in (0, 2], got {self.sigma0!r}")
        s = self.screening
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer))
                              or not 1 <= s <= self.budget):
            raise ValueError(f"screening must be an integer in [1, budget = {self.budget}], "
                             f"got {s!r}")
        self.campaign  # noqa: B018 - validates every campaign field before anything runs
        # the requirements' names against the columns of this search's rows
        object.__setattr__(self, "requirements",
                           tuple(r.text for r in parse_requirements(
                               self.requirements, self.campaign.columns())))

    @cached_property
    def campaign(self) -> CampaignSpec:
        """The campaign whose task ``(i, case, controller)`` is evaluation i (its scenario,
        noise seed and row), on the candidate's sample instead of draw i."""
        return CampaignSpec(n=self.budget, seed=self.seed, cases=(self.case,),
                            controllers=(self.controller,), run=self.run)

    @cached_property
    def reqs(self) -> tuple[Requirement, ...]:
        """The parsed requirements."""
        return parse_requirements(self.requirements, self.campaign.columns())

    @property
    def n_screening(self) -> int:
        """Screening evaluations (the nominal model first)."""
        if self.screening is not None:
            return self.screening
        return max(1, min(16, self.budget // 5))

    def active_fields(self) -> tuple[str, ...]:
        """The dispersed fields that change this case's runs (an actuator field of the other
        case, or a spread of 0, does not): the dimensions searched; the others stay at 0."""
        unused = {"ideal": DEADZONE_FIELDS + BOUC_WEN_FIELDS, "deadzone": BOUC_WEN_FIELDS,
                  "hysteresis": DEADZONE_FIELDS}[self.case]
        from hfvctl.studies.dispersions import _actuator_nominal

        out = []
        for d in self.dispersion.dispersions:
            if d.spread == 0.0 or ("." in d.field and d.field.split(".", 1)[1] in unused):
                continue
            if "." in d.field and d.mode == "relative" and \
                    _actuator_nominal(*d.field.split(".", 1)) == 0.0:
                continue  # a relative spread of a zero (Phi's k_l) leaves it zero
            out.append(d.field)
        return tuple(out)

    def level(self) -> float | None:
        """The dispersion's SPEC 9 level, or None for a spec of its own."""
        return self.dispersion.to_dict().get("level")

    def to_dict(self) -> dict:
        """Plain data: the campaign fields, the requirements, budget and optimiser."""
        d = {"seed": self.seed, **self.run.to_dict()}
        d.update(requirements=list(self.requirements), budget=self.budget,
                 case=self.case, controller=self.controller, optimiser=self.optimiser,
                 screening=self.n_screening, screen=self.screen, sigma0=self.sigma0,
                 stop_on_violation=self.stop_on_violation)
        return d

    def columns(self) -> dict[str, str]:
        """Columns of an evaluation row: the campaign row's, then ``phase``, the variates
        ``z.<field>``, ``rho`` (the objective) and ``rho_1`` … (each requirement)."""
        cols = dict(self.campaign.columns())
        cols["phase"] = "TEXT"
        cols.update({f"z.{d.field}": "REAL" for d in self.dispersion.dispersions})
        cols["rho"] = "REAL"
        cols.update({f"rho_{k}": "REAL" for k in range(1, len(self.requirements) + 1)})
        return cols


def evaluate(spec: SearchSpec, task: tuple[int, tuple[float, ...], str]) -> dict:
    """Run evaluation ``task = (index, z, phase)``: a campaign record whose row also holds
    the variates, the phase and the robustness. What a worker executes."""
    index, z, phase = task
    record, rhos = variate_record(spec.campaign, (index, spec.case, spec.controller), z,
                                  spec.reqs, index)
    row = record["row"]
    row["phase"] = phase
    row.update({f"z.{d.field}": float(v) for d, v in zip(spec.dispersion.dispersions, z)})
    row["rho"] = min(rhos)
    return record


@dataclass
class SearchResult:
    """A finished search: every evaluation row in order and where the worst one is."""

    spec: SearchSpec
    rows: list[dict]
    """Evaluation rows in index order (the campaign columns, ``phase``, ``z.*``, ``rho*``)."""
    ran: int
    """Evaluations run by this call (the rest were replayed from the store)."""

    @property
    def objective(self) -> np.ndarray:
        """ρ of each evaluation, in order."""
        return np.array([r["rho"] for r in self.rows], dtype=float)

    @property
    def worst_index(self) -> int:
        """Index of the evaluation with the smallest ρ (the first of equals)."""
        return int(np.argmin(self.objective))

    @property
    def worst(self) -> dict:
        """The worst evaluation's row."""
        return self.rows[self.worst_index]

    @property
    def violated(self) -> bool:
        """Whether any evaluation violates a requirement (ρ < 0)."""
        return bool(self.objective.min() < 0.0)

    def first_violation(self) -> int | None:
        """1-based number of evaluations until the first violation, or None."""
        hits = np.flatnonzero(self.objective < 0.0)
        return int(hits[0]) + 1 if hits.size else None

    def z(self, row: dict | None = None) -> np.ndarray:
        """The variates of ``row`` (default: the worst), in dispersion order."""
        row = self.worst if row is None else row
        return np.array([row[f"z.{d.field}"] for d in self.spec.dispersion.dispersions])

    def summary(self) -> dict:
        """What ``worstcase.json`` holds (JSON-ready)."""
        spec, row = self.spec, self.worst
        disp = spec.dispersion.dispersions
        z = self.z()
        at_bound = [d.field for d, zi in zip(disp, z)
                    if d.field in spec.active_fields() and abs(zi) >= _AT_BOUND * d.support()[1]]
        reqs = [{"requirement": r.text, "value": _json_float(r.value(row)),
                 "robustness": row[f"rho_{k}"]} for k, r in enumerate(spec.reqs, start=1)]
        return {
            "requirements": reqs, "robustness": row["rho"], "violated": self.violated,
            "evaluation": self.worst_index, "evaluations": len(self.rows),
            "first_violation_after": self.first_violation(), "ran_now": self.ran,
            "nominal_robustness": self.rows[0]["rho"] if self.rows[0]["phase"] == "nominal"
            else None,
            "status": row["status"], "diverged_at": row["diverged_at"],
            "level": spec.level(), "variates": {d.field: float(v) for d, v in zip(disp, z)},
            "params": {k: v for k, v in row.items() if k.startswith("param.")},
            "at_bound": at_bound, "search": spec.to_dict(),
            "noise_seed": spec.campaign.scenario(self.worst_index, spec.case,
                                                 spec.controller).seed,
        }


def _json_float(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


# ------------------------------------------------------------------ proposers

def _screening_points(spec: SearchSpec, n: int) -> np.ndarray:
    """The nominal model (u = 0), then vertices of the normalised box and/or Latin-hypercube
    points (:attr:`SearchSpec.screen`)."""
    from scipy.stats import qmc

    d = len(spec.active_fields())
    rng = np.random.default_rng([spec.seed, 1])
    rest = n - 1
    n_corners = {"corners": rest, "lhs": 0, "mixed": (rest + 1) // 2}[spec.screen]
    pts = [np.zeros(d)]
    # a requirement's worst case often sits at a bound of several fields at once (SPEC 11's
    # "extremes"): vertices find those combinations far more often than interior points
    pts += list(rng.choice([-1.0, 1.0], size=(n_corners, d)))
    if rest - n_corners > 0:
        lhs = qmc.LatinHypercube(d, seed=rng)
        pts += list(2.0 * lhs.random(rest - n_corners) - 1.0)
    return np.array(pts).reshape(n, d)


class _Budget(Exception):
    """The budget is spent (ends scipy's optimiser from inside its map)."""


class _Evaluator:
    """Evaluations in order: a batch of normalised points → ρ, from the store where it has
    them (a rerun), else through the executor; each record committed as it arrives."""

    def __init__(self, spec: SearchSpec, session: Session, study: str,
                 progress: Callable[[int, int, float | None], None] | None) -> None:
        self.spec, self.session, self.study = spec, session, study
        self.progress = progress
        self.rows: list[dict] = []
        self.ran = 0
        disp = spec.dispersion.dispersions
        active = spec.active_fields()
        self._pos = [i for i, d in enumerate(disp) if d.field in active]
        self._scale = np.array([disp[i].support()[1] for i in self._pos])
        self._n = len(disp)

    @property
    def remaining(self) -> int:
        if self.spec.stop_on_violation and any(r["rho"] < 0.0 for r in self.rows):
            return 0
        return self.spec.budget - len(self.rows)

    def variates(self, u: np.ndarray) -> tuple[float, ...]:
        z = np.zeros(self._n)
        z[self._pos] = np.clip(u, -1.0, 1.0) * self._scale
        return tuple(float(v) for v in z)

    def __call__(self, points: Sequence[np.ndarray] | None, phase: str | Sequence[str],
                 variates: Sequence[tuple[float, ...]] | None = None) -> list[float]:
        """ρ of each point (normalised coordinates of the active fields) or of each full
        variate vector, evaluated in order as the next evaluations; fewer when the budget
        ends inside the batch."""
        zs = [self.variates(np.asarray(u, float)) for u in points] if variates is None \
            else list(variates)
        zs = zs[:self.remaining]
        phases = [phase] * len(zs) if isinstance(phase, str) else list(phase)[:len(zs)]
        start = len(self.rows)
        tasks = [(start + k, z, ph) for k, (z, ph) in enumerate(zip(zs, phases))]

        def check(row: dict, task) -> str | None:
            _, z, ph = task
            return None if self._z(row) == z and row["phase"] == ph else \
                "has other variates than this search proposes"

        def on_row(row: dict) -> None:
            if self.progress is not None:
                self.progress(len(self.rows) + counted[0], self.spec.budget, None)
            counted[0] += 1

        counted = [1]
        rows, ran = self.session.evaluate(self.study, evaluate, self.spec, tasks, check, on_row)
        self.ran += ran
        self.rows += rows
        if self.progress is not None:
            self.progress(len(self.rows), self.spec.budget, min(r["rho"] for r in self.rows))
        return [r["rho"] for r in rows]

    def _z(self, row: dict) -> tuple[float, ...]:
        return tuple(row[f"z.{d.field}"] for d in self.spec.dispersion.dispersions)


def _run_cma(spec: SearchSpec, ev: _Evaluator) -> None:
    from hfvctl.studies.optimiser import ask_tell

    best = min(range(len(ev.rows)), key=lambda i: ev.rows[i]["rho"])
    x0 = _normalised(spec, ev, ev.rows[best])
    if x0.size == 1:  # pycma needs two dimensions: search the one active field by screening
        return
    ask_tell(x0, spec.sigma0, (-1.0, 1.0), spec.seed + 1, lambda pop: ev(pop, "cma"),
             lambda: ev.remaining)


def _run_de(spec: SearchSpec, ev: _Evaluator) -> None:
    from scipy.optimize import differential_evolution

    d = len(spec.active_fields())
    best = min(ev.rows, key=lambda r: r["rho"])

    def batch_map(func, population):
        pts = [np.asarray(p, float) for p in population]
        if ev.remaining <= 0:
            raise _Budget
        rho = ev(pts, "de")
        if len(rho) < len(pts):
            raise _Budget
        return rho

    try:
        differential_evolution(lambda u: 0.0, [(-1.0, 1.0)] * d, popsize=1, maxiter=10**6,
                               seed=spec.seed + 1, updating="deferred", workers=batch_map,
                               polish=False, init="latinhypercube", tol=0, atol=0,
                               x0=_normalised(spec, ev, best))
    except _Budget:
        pass


def _normalised(spec: SearchSpec, ev: _Evaluator, row: dict) -> np.ndarray:
    disp = spec.dispersion.dispersions
    return np.array([row[f"z.{disp[i].field}"] for i in ev._pos]) / ev._scale


def search(spec: SearchSpec, out: str | os.PathLike[str], workers: int = 1,
           scheduler: str | None = None, study: str = "worstcase",
           progress: Callable[[int, int, float | None], None] | None = None,
           executor: Executor | None = None) -> SearchResult:
    """Run (or resume) the search ``spec``, its evaluations in ``out/store.sqlite``.

    Parameters
    ----------
    spec : SearchSpec
    out : path
        Directory of the store (created). A rerun resumes: stored evaluations are
        replayed, the missing ones run.
    workers, scheduler
        As :func:`hfvctl.studies.executor.execute`: serial, a process pool, or Dask.
    study : str
        The study's name in the store (several searches can share one store).
    progress : callable, optional
        ``progress(done, budget, worst_rho)``: per evaluation (``worst_rho`` None)
        and per batch.
    executor : Executor, optional
        Workers to reuse (a margin search runs one search per level on them).

    Returns
    -------
    SearchResult
    """
    with Session(out, executor, workers, scheduler) as session:
        study = session.open(study, "worstcase", spec.to_toml(), spec.columns())
        ev = _Evaluator(spec, session, study, progress)
        if spec.optimiser == "random":
            # the campaign's own draws: the Monte Carlo a search is compared with
            ev(None, "random", variates=[spec.dispersion.draw(sample_generator(spec.seed, i))
                                         for i in range(spec.budget)])
        elif not spec.active_fields():  # a box of zero width: one model to run
            ev([np.zeros(0)], "nominal")
        else:
            ev(_screening_points(spec, spec.n_screening),
               ["nominal"] + ["screening"] * (spec.n_screening - 1))
            if ev.remaining > 0:
                (_run_cma if spec.optimiser == "cma" else _run_de)(spec, ev)
            if ev.remaining > 0:  # a one-field box, or an optimiser that stopped early
                rng = np.random.default_rng([spec.seed, 2])
                ev(list(2.0 * rng.random((ev.remaining, len(ev._pos))) - 1.0), "random")
    return SearchResult(spec, ev.rows, ev.ran)


def margin(spec: SearchSpec, levels: Sequence[float], out: str | os.PathLike[str],
           workers: int = 1, scheduler: str | None = None,
           progress: Callable[[float, int, int, float | None], None] | None = None) -> dict:
    """The largest SPEC 9 level at which the search finds no violation within its budget.

    One search of ``spec`` (its budget per level, ending at the first violation) at each
    level of ``levels`` (fractions, e.g. ``[0.05, 0.1, 0.2]``), in increasing order, each
    its own study (``worstcase-L20``) in ``out``'s store, up to the first level with a
    violation (the box of a larger level contains it). The margin is the largest level
    searched without one (0 if the smallest already fails): an estimate bounded by the
    budget, not a proof. Each level's entry also says which requirements any of its
    evaluations violated.
    """
    levels = sorted(float(v) for v in levels)
    if not levels or any(not math.isfinite(v) or v < 0 for v in levels):
        raise ValueError(f"margin levels must be finite and >= 0, got {levels}")
    per_level, found = {}, None
    with Executor(workers, scheduler) as ex:
        for L in levels:
            s = dataclasses.replace(spec, dispersion=spec_at_level(L), stop_on_violation=True)
            res = search(s, out, study=f"worstcase-L{100 * L:g}", executor=ex,
                         progress=None if progress is None else
                         (lambda d, b, w, L=L: progress(L, d, b, w)))
            entry = res.summary()
            entry["violated_requirements"] = [
                r.text for k, r in enumerate(s.reqs, start=1)
                if any(row[f"rho_{k}"] < 0.0 for row in res.rows)]
            per_level[f"{100 * L:g}%"] = entry
            if res.violated:
                found = L
                break
    passed = [L for L in levels if found is None or L < found]
    return {"margin": max(passed) if passed else 0.0, "first_violated_level": found,
            "levels": per_level, "budget_per_level": spec.budget,
            "note": "budget-bounded estimate: no violation found within the budget at the "
                    "margin level, not a proof that none exists"}


def worst_sample_files(result: SearchResult, out: str | os.PathLike[str]) -> list[Path]:
    """Write the worst sample: ``worst_param.toml`` (``simulate --params``),
    ``worst_act.toml`` (``--actuator-params``), ``worst_scenario.toml`` (``--scenario``)
    and ``worstcase.json``; each written whole (temporary file, then rename)."""
    from hfvctl._io import atomic_write_text
    from hfvctl.model.params import save_params
    from hfvctl.sim.scenario_file import save_scenario

    spec, out = result.spec, Path(out)
    sample = spec.dispersion.sample_at(result.z(), actuator_case=spec.case)
    written = [save_params(sample.params, out / "worst_param.toml")]
    act = out / "worst_act.toml"
    atomic_write_text(act, "# the worst sample's actuator fields\n" + _toml.dumps(
        {s: dict(f) for s, f in sample.actuators.items()}))
    written.append(act)
    scenario = spec.campaign.scenario(result.worst_index, spec.case, spec.controller, sample)
    written.append(save_scenario(scenario, out / "worst_scenario.toml"))
    summary = result.summary()
    summary["rerun"] = (f"hfvctl simulate --scenario {out / 'worst_scenario.toml'} "
                        + " ".join(f"--require {json.dumps(r)}" for r in spec.requirements)
                        + " --out DIR")
    atomic_write_text(out / "worstcase.json", json.dumps(summary, indent=2) + "\n")
    written.append(out / "worstcase.json")
    return written
