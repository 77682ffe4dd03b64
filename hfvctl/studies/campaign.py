"""Robustness campaigns: many dispersed runs, on one machine or a Dask cluster (SPEC 9).

A campaign is four pieces, each replaceable without touching the others:

spec (:class:`CampaignSpec`)
    what to run: n samples of the truth model drawn from a dispersion, each
    run for every case × controller on the same truth, so the controllers
    are compared pairwise; the design model is nominal by default.
task (:func:`run_record`)
    one run → one record (a row of the table plus 1 Hz error histories). A
    pure function of the spec and the task's ``(run, case, controller)``:
    sample ``run`` draws from its own generator
    (:func:`hfvctl.studies.dispersions.sample_generator`), so the rows do not depend
    on the executor, the number of workers, their order or a restart.
store (:class:`CampaignStore`)
    ``DIR/store.sqlite``, one transactional file (:class:`hfvctl.studies.store.Store`,
    study ``"campaign"``, keyed by the task's index), written by the client
    only (never by workers into a shared directory) in batches: a killed
    campaign loses at most the batch in flight, and the same command resumes
    it. ``DIR/campaign.toml`` is a readable copy of the spec.
executor (:func:`execute`)
    serial, a local process pool, or Dask distributed (a local Dask cluster on
    127.0.0.1, or a running scheduler by address or scheduler file). Tasks
    are generated lazily and a bounded number is in flight (a few per
    worker, topped up as results arrive), so memory and scheduler load do
    not grow with n; the runner only sees "submit tasks, receive records as
    they complete".

Examples
--------
>>> from hfvctl.studies.campaign import CampaignSpec
>>> spec = CampaignSpec(n=2, dispersion="5%", t_final=5.0)
>>> list(spec.tasks())[:2]
[(0, 'hysteresis', 'aatc'), (0, 'hysteresis', 'catc')]
>>> spec.scenario(1, "hysteresis", "aatc").params.m != 300.0   # a dispersed truth
True
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hfvctl import _toml
from hfvctl._io import atomic_write_text, read_text
from hfvctl.blocks.actuators import ACTUATOR_CASES
from hfvctl.blocks.controllers import preset_from_dict
from hfvctl.loop.closedloop import BUILTIN_CONTROLLERS, check_controller_kwargs
from hfvctl.model.params import HFVParams
from hfvctl.sim.disturbances import Disturbances
from hfvctl.sim.integrate import SolverSettings
from hfvctl.sim.metrics import compute_metrics, envelope_margin, max_abs_after, window_rms
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.studies.dispersions import sample_generator
from hfvctl.studies.engine import STORE_FILE as _STORE_FILE
from hfvctl.studies.executor import _chunks, auto_batch
from hfvctl.studies.settings import RunSettings, spec_toml, with_run_settings

__all__ = ["CampaignSpec", "CampaignStore", "run_record", "run_campaign",
           "summarize", "summarize_store", "summary_table", "read_rows", "finish", "ROW_COLUMNS",
           "sample_record", "variate_record", "result_row", "ACCURATE_E_V", "HISTORY_RUNS",
           "wilson_interval", "INTERVAL_METHOD", "PCT_FIELDS"]

#: ``|e_V(t_final)|`` at or below this [ft/s], with no chattering, counts as accurate tracking.
ACCURATE_E_V = 1e-3
#: The fixed columns of ``runs.csv`` (then the SPEC 10 figures, then ``param.*``).
ROW_COLUMNS = ("run", "case", "controller", "status", "diverged_at", "e_V_final", "e_h_final",
               "max_abs_e_V_after_20s", "max_abs_e_h_after_20s")
_HISTORY_RATE = 1.0  # Hz of the |e_V|, |e_h| histories kept for the band figures
_RMS_WINDOW = 50.0  # s, width of the rms_e_V_* / rms_e_h_* windows
#: Runs 0 to ``HISTORY_RUNS - 1`` keep their ``|e_V|``, ``|e_h|`` histories in the store: the band
#: figures' per-time quantiles come from this bounded, unbiased subset (runs are i.i.d.).
HISTORY_RUNS = 1000
#: The study name of a campaign in its store.
STUDY = "campaign"


def _tuple_of(name: str, values, allowed: Sequence[str], own: bool = False
              ) -> tuple[str, ...]:
    if isinstance(values, str):
        values = tuple(v.strip() for v in values.split(",") if v.strip())
    values = tuple(values)
    if not values:
        raise ValueError(f"{name} must name at least one of {tuple(allowed)}")
    bad = [v for v in values if v not in allowed and not (own and ":" in v)]
    if bad:
        raise ValueError(f"unknown {name} {', '.join(map(repr, bad))}; expected some of "
                         f"{tuple(allowed)}")
    if len(set(values)) != len(values):
        raise ValueError(f"{name} repeats a name: {values}")
    return values


@with_run_settings()
@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign runs. Every field is data: it round-trips through ``campaign.toml``."""

    n: int
    """Number of truth samples [-], ≥ 1."""
    seed: int = 0
    """Master seed: sample i draws from ``SeedSequence(seed).spawn(n)[i]``."""
    cases: tuple[str, ...] = ("hysteresis",)
    """Actuator cases, each run on every sample."""
    controllers: tuple[str, ...] = ("aatc", "catc")
    """Controllers, each run on every sample and case (compared pairwise)."""
    actuator_blocks: dict[str, str] | None = None
    """Actuators of your own, ``{"Phi" | "delta_e": "MODULE:FUNCTION"}`` (they run on the
    interconnect backend)."""
    controller_kwargs: dict[str, dict[str, float | int | bool | str]] | None = None
    """Keyword arguments of each controller factory of your own, ``{"MODULE:FUNCTION":
    {name: value}}``: every run of that controller calls ``f(design_params, design_trim,
    **kwargs)``; stored in ``campaign.toml`` (a ``[controller_kwargs."MODULE:FUNCTION"]``
    table), so the campaign reruns."""
    run: RunSettings = field(default_factory=RunSettings)
    """What every run shares (:class:`hfvctl.studies.settings.RunSettings`): ``preset``,
    ``dispersion``, ``disturbances``, ``t_final``, ``sample_rate``, ``solver``,
    ``design_model``; each is also a keyword of the constructor and an attribute."""

    def __post_init__(self) -> None:
        for name in ("n", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (name == "n"):
                raise ValueError(f"CampaignSpec.{name} must be an integer >= "
                                 f"{int(name == 'n')}, got {v!r}")
            object.__setattr__(self, name, int(v))
        object.__setattr__(self, "cases", _tuple_of("case", self.cases, ACTUATOR_CASES))
        object.__setattr__(self, "controllers", _tuple_of(
            "controller", self.controllers, BUILTIN_CONTROLLERS, own=True))
        blocks = self.actuator_blocks or {}
        if any(s not in ("Phi", "delta_e") or not isinstance(b, str) or ":" not in b
               for s, b in blocks.items()):
            raise ValueError(f"actuator_blocks must map Phi / delta_e to 'MODULE:FUNCTION', got "
                             f"{blocks!r}")
        object.__setattr__(self, "controller_kwargs", self._checked_kwargs())

    def _checked_kwargs(self) -> dict | None:
        kwargs = self.controller_kwargs or {}
        if not isinstance(kwargs, Mapping):
            raise ValueError("controller_kwargs must map MODULE:FUNCTION to a table of "
                             f"keyword arguments, got {type(kwargs).__name__}")
        out = {}
        for controller, table in kwargs.items():
            if controller not in self.controllers:
                raise ValueError(f"controller_kwargs for {controller!r}, which the campaign "
                                 f"does not run (controllers {list(self.controllers)})")
            checked = check_controller_kwargs(table, controller)
            if checked:
                out[controller] = checked
        return out or None

    @property
    def n_tasks(self) -> int:
        """Number of tasks: n × cases × controllers."""
        return self.n * len(self.cases) * len(self.controllers)

    def tasks(self, skip: Iterable[int] = ()) -> Iterator[tuple[int, str, str]]:
        """Every ``(run, case, controller)``, sample-major, generated lazily.

        ``skip``: task indices (:meth:`task_index`) to leave out, in increasing
        order (the keys a store already holds): merged, not collected, so
        memory does not grow with n.
        """
        skip = iter(skip)
        nxt = next(skip, None)
        per_run = len(self.cases) * len(self.controllers)
        for i in range(self.n):
            for j, c in enumerate(self.cases):
                for m, k in enumerate(self.controllers):
                    index = i * per_run + j * len(self.controllers) + m
                    while nxt is not None and nxt < index:
                        nxt = next(skip, None)
                    if nxt == index:
                        continue
                    yield (i, c, k)

    def task_index(self, task: tuple[int, str, str]) -> int:
        """Position of ``task`` in :meth:`tasks` order: its key in the store."""
        run_index, case, controller = task
        return ((run_index * len(self.cases) + self.cases.index(case)) * len(self.controllers)
                + self.controllers.index(controller))

    def columns(self) -> dict[str, str]:
        """The columns of a row of this campaign, name → type (:mod:`hfvctl.studies.store`), in
        ``runs.csv`` order: a function of the spec, not of the rows that happen to exist."""
        from hfvctl.sim.metrics import CHATTER_SIGNALS

        cols = {c: "REAL" for c in ROW_COLUMNS}
        cols.update(run="INTEGER", case="TEXT", controller="TEXT", status="TEXT")
        t_end = float(self.t_final)
        n_win = int(math.floor(t_end / _RMS_WINDOW + 1e-9))  # as metrics.window_rms counts
        for name in ("e_V", "e_h"):
            for k in range(n_win):
                cols[f"rms_{name}_{k * _RMS_WINDOW:g}-{(k + 1) * _RMS_WINDOW:g}"] = "REAL"
        for signal in CHATTER_SIGNALS:
            for k in ("jumps", "max_jump", "total_variation_per_s", "sign_changes_per_s"):
                cols[f"{signal}.{k}"] = "REAL"
        cols.update(chattering="BOOLEAN", chattering_reason="TEXT", chattering_margin="REAL",
                    envelope_margin="REAL", rhs_evaluations="INTEGER", wall_time_s="REAL")
        params: set[str] = set()
        for case in self.cases:  # the sampled fields differ by case (actuator fields)
            params.update(self.sample(0, case).columns())
        cols.update({c: "REAL" for c in sorted(params)})
        return cols

    def sample(self, run_index: int, case: str):
        """Sample ``run_index``'s truth (:class:`hfvctl.studies.dispersions.Sample`) for
        ``case``."""
        return self.dispersion.sample(sample_generator(self.seed, run_index),
                                      actuator_case=case)

    def scenario(self, run_index: int, case: str, controller: str,
                 sample=None) -> Scenario:
        """The scenario of one task: sample ``run_index``'s truth, the nominal design model."""
        sample = self.sample(run_index, case) if sample is None else sample
        # noise seeds from a child of the sample's own sequence: independent of how
        # many parameter draws the dispersion makes
        noise_seed = int(np.random.SeedSequence(self.seed, spawn_key=(run_index, 1))
                         .generate_state(1)[0])
        return Scenario(case=case, controller=controller, preset=self.preset,
                        t_final=float(self.t_final), sample_rate=float(self.sample_rate),
                        solver=self.solver, params=sample.params,
                        design_params=HFVParams() if self.design_model == "nominal" else None,
                        actuator_overrides=sample.actuators or None,
                        disturbances=self.disturbances, seed=noise_seed,
                        actuator_blocks=dict(self.actuator_blocks) if self.actuator_blocks
                        else None,
                        controller_kwargs=(self.controller_kwargs or {}).get(controller))

    def to_dict(self) -> dict:
        """Plain data (what ``campaign.toml`` holds, less the version)."""
        d = {"n": self.n, "seed": self.seed, "cases": list(self.cases),
             "controllers": list(self.controllers), **self.run.to_dict()}
        if self.actuator_blocks:
            d["actuator_blocks"] = dict(self.actuator_blocks)
        if self.controller_kwargs:  # absent when none: older campaign.toml files still match
            d["controller_kwargs"] = {c: dict(kw) for c, kw in self.controller_kwargs.items()}
        return d

    def to_toml(self) -> str:
        """``campaign.toml``: this spec, its dispersion and disturbances, and the hfvctl version."""
        return spec_toml("campaign", self.to_dict(), self.run)

    @classmethod
    def from_toml(cls, text: str, source: str = "campaign.toml") -> CampaignSpec:
        """Read a spec written by :meth:`to_toml`."""
        from hfvctl.studies.dispersions import dispersion_from_dict

        data = _toml.loads(text, source)
        data.pop("hfvctl_version", None)
        solver = SolverSettings(**data.pop("solver", {}))
        disp, dist = data.pop("dispersion", {}), data.pop("disturbances", None)
        dispersion = dispersion_from_dict(disp, source)
        disturbances = Disturbances.from_dict(dist, source) if dist is not None else None
        if isinstance(data.get("preset"), dict):
            data["preset"] = preset_from_dict(data["preset"], f"{source}: [preset]")
        return cls(dispersion=dispersion, disturbances=disturbances, solver=solver,
                   **{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


# ------------------------------------------------------------------ one task

def _task_key(task: tuple[int, str, str]) -> str:
    return f"run{task[0]:06d}.{task[1]}.{task[2]}"


#: A campaign of at least this many truth samples JIT-compiles its loops in every worker.
JIT_MIN_SAMPLES = 64


def run_record(spec: CampaignSpec, task: tuple[int, str, str]) -> dict:
    """Run one task and return its record: ``row`` (one line of ``runs.csv``) and ``history``.

    ``row`` has :data:`ROW_COLUMNS`, the RMS windows of e_V and e_h, the SPEC 10
    figures (jumps, largest jump, total variation and rate sign changes per
    second over [20 s, end] of δe_cmd, Φ_cmd, δe, Φ), ``chattering`` and its
    reason, the envelope and chattering robustness (``envelope_margin``,
    ``chattering_margin``: :func:`hfvctl.sim.metrics.envelope_margin`,
    :func:`hfvctl.sim.metrics.chattering_margin`), solver figures, ``wall_time_s``
    and the ``param.*`` values used.
    """
    return sample_record(spec, task, spec.sample(task[0], task[1]))


def sample_record(spec: CampaignSpec, task: tuple[int, str, str], sample) -> dict:
    """:func:`run_record` of ``task`` on a given truth ``sample`` (a worst-case search's
    candidate) instead of the one the campaign draws; the noise seed is still the task's."""
    from hfvctl.sim.integrate import prefer_jit

    # machine code pays after tens of runs of one loop structure in a process (gcc takes
    # 3-6 s per structure, then ≈ 1.5-1.8x per run): large campaigns compile, small do not
    prefer_jit(spec.n >= JIT_MIN_SAMPLES)
    run_index, case, controller = task
    scenario = spec.scenario(run_index, case, controller, sample)
    result = run(scenario)
    if result.status == "interrupted":  # Ctrl-C inside the solver: not a record, stop here
        raise KeyboardInterrupt
    row, history = result_row(result)
    row = {"run": run_index, "case": case, "controller": controller, **row}
    row.update(sample.columns())
    return {"key": _task_key(task), "index": spec.task_index(task), "row": row,
            # histories are kept for the band figures' first runs only
            "history": history if run_index < HISTORY_RUNS else {}, "message": result.message}


def variate_record(spec: CampaignSpec, task: tuple[int, str, str], z, reqs: Sequence,
                   index: int) -> tuple[dict, list[float]]:
    """:func:`sample_record` of ``task`` on the truth at variates ``z`` (a worst-case
    candidate, a tune's model, a grid point), keyed ``index``, its row holding each
    requirement's robustness ``rho_1`` …; no history. Returns the record and the
    robustness values (what a proposer's worker executes)."""
    sample = spec.dispersion.sample_at(z, actuator_case=task[1])
    record = sample_record(spec, task, sample)
    rhos = [r.robustness(record["row"]) for r in reqs]
    record["row"].update({f"rho_{k}": v for k, v in enumerate(rhos, start=1)})
    record["history"] = {}
    record["index"] = index
    return record, rhos


def result_row(result) -> tuple[dict, dict]:
    """The metric columns of a campaign row for one run (no run/case/controller/param.*
    columns), and its downsampled |e_V|, |e_h| history (empty if it has no samples)."""
    row: dict = {"status": result.status, "diverged_at": result.diverged_at,
                 "e_V_final": math.nan, "e_h_final": math.nan,
                 "max_abs_e_V_after_20s": math.nan, "max_abs_e_h_after_20s": math.nan}
    history: dict = {}
    if result.t.size >= 2:
        t = result.t
        m = compute_metrics(result)
        if result.ok:
            row["e_V_final"] = float(result["e_V"][-1])
            row["e_h_final"] = float(result["e_h"][-1])
        for name in ("e_V", "e_h"):
            e = result[name]
            row[f"max_abs_{name}_after_20s"] = _none_to_nan(max_abs_after(t, e, 20.0))
            for window, value in window_rms(t, e, _RMS_WINDOW).items():
                row[f"rms_{name}_{window}"] = value
        for signal, figs in m["bursts"]["signals"].items():
            fig = figs["totals"]
            for k in ("jumps", "max_jump", "total_variation_per_s", "sign_changes_per_s"):
                row[f"{signal}.{k}"] = fig[k]
        row["chattering"] = bool(m["chattering"]["detected"])
        row["chattering_reason"] = m["chattering"]["reason"]
        row["chattering_margin"] = m["chattering"]["margin"]
        row["envelope_margin"] = m["envelope_margin"]
        step = max(1, int(round(result.scenario.sample_rate / _HISTORY_RATE)))
        history = {"t": t[::step].tolist(), "abs_e_V": np.abs(result["e_V"][::step]).tolist(),
                   "abs_e_h": np.abs(result["e_h"][::step]).tolist()}
    else:
        row["chattering"] = False
        row["chattering_reason"] = "not run" if result.status == "no_trim" else "no samples"
        row["chattering_margin"] = math.nan
        row["envelope_margin"] = envelope_margin(result)
    row["rhs_evaluations"] = result.solver_stats.get("rhs_evaluations", 0)
    row["wall_time_s"] = result.wall_time
    return row, history


def _none_to_nan(v):
    return math.nan if v is None else float(v)


# ------------------------------------------------------------------ store

def _data(spec: CampaignSpec) -> dict:
    """A campaign spec as the plain data its TOML holds (dispersion and disturbances too)."""
    return _toml.loads(spec.to_toml())


class CampaignStore:
    """A campaign directory: ``store.sqlite`` (:class:`hfvctl.studies.store.Store`, study
    ``"campaign"``), ``campaign.toml`` (a readable copy of the spec), then the tables.

    A directory written by hfvctl ≤ 0.1 (``records/*.json``) is migrated on
    :meth:`open`: its records are imported (in transactions; an interrupted
    import is repeated, never duplicated) and ``records/`` is renamed
    ``records.imported/``.
    """

    def __init__(self, directory: str | os.PathLike[str], store=None) -> None:
        self.dir = Path(directory)
        self._store = store  # a session's (hfvctl.studies.engine.Session), or opened here
        self.spec: CampaignSpec | None = None

    @property
    def store(self):
        """The underlying :class:`hfvctl.studies.store.Store` (opened on first use)."""
        if self._store is None:
            from hfvctl.studies.store import Store

            if not (self.dir / _STORE_FILE).exists() and (self.dir / "records").is_dir():
                raise ValueError(f"{self.dir} holds a campaign in the JSON-record format of "
                                 "hfvctl 0.1; run the same `hfvctl campaign` command (or "
                                 "CampaignStore.open(spec)) once to import it")
            self._store = Store(self.dir / _STORE_FILE)
        return self._store

    def close(self) -> None:
        """Close the store file."""
        if self._store is not None:
            self._store.close()
            self._store = None

    def open(self, spec: CampaignSpec) -> None:
        """Create the store for ``spec``, or check that it holds the same campaign
        (:func:`hfvctl.studies.engine.open_study`) and that ``campaign.toml`` still says
        so."""
        from hfvctl.studies.engine import open_study, refuse_different, spec_difference

        toml_path = self.dir / "campaign.toml"
        in_file = (CampaignSpec.from_toml(read_text(toml_path, "campaign file"), str(toml_path))
                   if toml_path.exists() else None)
        store = self.store
        have = store.study_spec(STUDY)
        if have is not None and in_file is not None:
            held = CampaignSpec.from_toml(have[1], str(store.path))
            if in_file != held:
                # the data was made with the store's spec: a file that says otherwise lies
                raise ValueError(f"{toml_path} was edited after this campaign began: "
                                 f"{spec_difference(_data(in_file), _data(held))} in the "
                                 f"file, as against the store {store.path}; restore it, or use "
                                 "another --out")
        where = f"{self.dir} ({toml_path})"
        if have is None and in_file is not None:  # a directory prepared by hand, no store yet
            refuse_different(_data(spec), _data(in_file), "campaign", STUDY, where)
        open_study(store, STUDY, "campaign", spec.to_toml(), spec.columns(), where=where)
        self.spec = spec
        if not toml_path.exists():
            atomic_write_text(toml_path, spec.to_toml())
        legacy = self.dir / "records"
        if legacy.is_dir():
            self._import_json(legacy)

    def _import_json(self, legacy: Path) -> None:
        batch: list[dict] = []
        for path in sorted(legacy.glob("run*.json")):
            batch.append(json.loads(path.read_text()))
            if len(batch) >= 1000:
                self.write_many(batch)
                batch = []
        self.write_many(batch)
        os.replace(legacy, legacy.with_name("records.imported"))

    def count(self) -> int:
        """Number of rows stored."""
        return self.store.count(STUDY)

    def pending(self, spec: CampaignSpec) -> Iterator[tuple[int, str, str]]:
        """The tasks of ``spec`` not stored yet, lazily (the stored keys are read in pages)."""
        return spec.tasks(skip=self.store.keys(STUDY))

    def write(self, record: dict) -> None:
        """Write one record (one transaction; :meth:`write_many` for a batch)."""
        self.write_many([record])

    def write_many(self, records: Sequence[dict]) -> int:
        """Write records in one transaction (:func:`hfvctl.studies.engine.commit`); a task
        already stored is kept as it was. Histories are kept for runs below
        :data:`HISTORY_RUNS` only. Returns the number of rows newly stored."""
        from hfvctl.studies.engine import commit

        spec = self.spec
        if spec is None:
            raise ValueError("CampaignStore.open(spec) first")
        keyed = []
        for rec in records:
            row = rec["row"]
            keyed.append({"index": spec.task_index((row["run"], row["case"], row["controller"])),
                          "row": row,
                          "history": rec.get("history") if row["run"] < HISTORY_RUNS else None})
        return commit(self.store, STUDY, keyed)

    def rows(self, where: str = "", params: Sequence = ()) -> Iterator[dict]:
        """Rows in task order, streamed (``where``: an SQL condition, e.g. ``'"run" < ?'``)."""
        for r in self.store.rows(STUDY, where=where, params=params):
            r.pop("key")
            yield r

    def load(self) -> list[dict]:
        """Records ``{"key", "row", "history"}`` of runs below :data:`HISTORY_RUNS` (all runs
        of a campaign that small), in task order: what the band figures read."""
        hist = dict(self.store.histories(STUDY))
        out = []
        for r in self.store.rows(STUDY, where='"run" < ?', params=(HISTORY_RUNS,)):
            key = r.pop("key")
            h = {name: np.frombuffer(b, dtype=np.float64).tolist()
                 for name, b in hist.get(key, {}).items()}
            out.append({"key": _task_key((r["run"], r["case"], r["controller"])), "row": r,
                        "history": h})
        return out



def run_campaign(spec: CampaignSpec, out: str | os.PathLike[str], workers: int = 1,
                 scheduler: str | None = None,
                 progress: Callable[[int, int, dict | None], None] | None = None,
                 in_flight: int | None = None, batch: int | None = None) -> dict:
    """Run (or resume) ``spec`` into ``out`` and write the tables and summary.

    Returns the summary (:func:`summarize_store`). Tasks already in ``out``'s
    store are not run again. ``progress(done, total, record)`` is called once
    with ``record=None`` before the first task is submitted (workers
    starting), then per new record. ``in_flight`` and ``batch``: see
    :func:`hfvctl.studies.executor.execute`; ``batch=None``: :func:`auto_batch` of the
    tasks. Records are committed as every study's are
    (:meth:`hfvctl.studies.engine.Session.execute`).
    """
    from hfvctl.studies.engine import Session

    batch = auto_batch(spec.n_tasks) if batch is None else batch
    with Session(out, workers=workers, scheduler=scheduler, in_flight=in_flight,
                 batch=batch) as session:
        store = CampaignStore(out, session.store)
        store.open(spec)
        count, total = store.count(), spec.n_tasks
        if progress is not None:
            progress(count, total, None)

        def on_record(record: dict) -> None:
            nonlocal count
            count += 1
            if progress is not None:
                progress(count, total, record)

        if count < total:
            session.execute(STUDY, run_record, spec, store.pending(spec), on_record)
        return finish(store)


def finish(store: CampaignStore) -> dict:
    """Write ``runs.csv`` (and ``runs.parquet`` with pyarrow) and ``summary.json`` from the
    store, streaming: memory does not grow with the number of rows."""
    columns = store.store.columns(STUDY)
    _write_csv(store, columns, store.dir / "runs.csv")
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pass
    else:
        _write_parquet(store, columns, store.dir / "runs.parquet")
    summary = summarize_store(store)
    atomic_write_text(store.dir / "summary.json",
                      json.dumps(summary, indent=2, allow_nan=True) + "\n")
    return summary


def _cell(v) -> str:
    if v is None:
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def _write_csv(store: CampaignStore, columns: dict[str, str], path: Path) -> None:
    from hfvctl._io import atomic_write

    names = _ordered(columns)

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(names)
            for r in store.rows():
                w.writerow([_cell(r.get(c)) for c in names])
    atomic_write(path, write)


def _write_parquet(store: CampaignStore, columns: dict[str, str], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from hfvctl._io import atomic_write

    names = _ordered(columns)
    types = {"TEXT": pa.string(), "INTEGER": pa.int64(), "REAL": pa.float64(),
             "BOOLEAN": pa.bool_()}
    schema = pa.schema([(c, types[columns[c]]) for c in names])

    def write(tmp):
        with pq.ParquetWriter(tmp, schema) as w:
            for chunk in _chunks(store.rows(), 4096):  # ~10 MB of row dicts at a time
                w.write_table(pa.Table.from_pylist(chunk, schema=schema))
    atomic_write(path, write)


def _ordered(columns: Iterable[str]) -> list[str]:
    # the fixed columns, then the figures, then the param.* values (as runs.csv always had)
    cols = list(ROW_COLUMNS) + [c for c in columns if c not in ROW_COLUMNS]
    return [c for c in cols if not c.startswith("param.")] + \
        sorted(c for c in cols if c.startswith("param."))


def _columns(rows: Iterable[dict]) -> list[str]:
    cols = list(ROW_COLUMNS)
    for row in rows:
        cols += [k for k in row if k not in cols]
    return _ordered(cols)


def rows_to_csv(rows: list[dict]) -> str:
    """``runs.csv`` text of a list of rows: one row per run, floats to the last bit (repr)."""
    cols = _columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def read_rows(path: str | os.PathLike[str]) -> list[dict]:
    """Rows of a ``runs.csv`` (numbers as float, ``run`` as int, ``chattering`` as bool)."""
    out = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row: dict = {}
            for k, v in r.items():
                if k in ("case", "controller", "status", "chattering_reason"):
                    row[k] = v
                elif k == "run":
                    row[k] = int(v)
                elif k == "chattering":
                    row[k] = v == "True"
                else:
                    row[k] = None if v == "" else float(v)
            out.append(row)
    return out


# ------------------------------------------------------------------ summary

#: How :func:`wilson_interval` is named in ``summary.json`` and the tables.
INTERVAL_METHOD = "Wilson score, 95 %"
#: The percentages of a summary group that get a 95 % interval (``interval_95``).
PCT_FIELDS = ("pct_ok", "pct_diverged", "pct_no_trim", "pct_accurate_velocity",
              "pct_chattering")


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``k / n`` (as fractions).

    scipy's :meth:`scipy.stats.binomtest` ``proportion_ci(method="wilson")``: unlike
    the normal approximation it stays inside [0, 1] and is not empty at ``k = 0`` or
    ``k = n`` (at k = 0 its upper end is z² / (n + z²), 1.88 % for n = 200).

    Parameters
    ----------
    k : int
        Successes, 0 ≤ k ≤ n.
    n : int
        Trials, ≥ 1.
    confidence : float
        Confidence level, in (0, 1).

    Examples
    --------
    >>> from hfvctl.studies.campaign import wilson_interval
    >>> [round(100 * x, 3) for x in wilson_interval(0, 200)]
    [0.0, 1.885]
    """
    from scipy.stats import binomtest

    for name, v in (("k", k), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {v!r}")
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"a proportion needs n >= 1 and 0 <= k <= n, got k = {k!r}, n = {n!r}")
    if not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _quantiles(values) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return {"p5": None, "p50": None, "p95": None}
    q = np.quantile(v, [0.05, 0.5, 0.95])
    return {"p5": float(q[0]), "p50": float(q[1]), "p95": float(q[2])}


def _abs(x):
    return None if x is None else abs(x)


def summarize(rows: Iterable[dict]) -> dict:
    """Per ``case/controller``: counts, % ok / diverged / no_trim / accurate / chattering,
    each with its 95 % Wilson score interval (``interval_95``: ``{pct field: [low, high]}``
    in percent, :func:`wilson_interval`; ``interval_method`` names it), and the 5, 50,
    95 % quantiles of |e_V(T)|, |e_h(T)|, max |e_h| after 20 s (ok runs).

    For rows in memory; :func:`summarize_store` computes the same from a store, streaming.
    """
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(f"{r['case']}/{r['controller']}", []).append(r)
    out = {}
    for key, rs in sorted(groups.items()):
        n = len(rs)
        ok = [r for r in rs if r["status"] == "ok"]
        accurate = [r for r in ok if r["e_V_final"] is not None
                    and abs(r["e_V_final"]) <= ACCURATE_E_V and not r["chattering"]]
        out[key] = {"runs": n, **_percentages(n, {
            "pct_ok": len(ok),
            "pct_diverged": sum(r["status"] in ("diverged", "failed") for r in rs),
            "pct_no_trim": sum(r["status"] == "no_trim" for r in rs),
            "pct_accurate_velocity": len(accurate),
            "pct_chattering": sum(bool(r["chattering"]) for r in rs)}),
            "abs_e_V_final": _quantiles(_abs(r["e_V_final"]) for r in ok),
            "abs_e_h_final": _quantiles(_abs(r["e_h_final"]) for r in ok),
            "max_abs_e_h_after_20s": _quantiles(r["max_abs_e_h_after_20s"] for r in ok),
        }
    return out


def _percentages(n: int, counts: Mapping[str, int]) -> dict:
    """A group's ``pct_*`` from its counts, each with its 95 % Wilson interval
    (``interval_95``, in percent) and the interval's name: one code path for
    :func:`summarize` and :func:`summarize_store`, so they agree to the bit."""
    return {**{name: 100.0 * int(counts[name]) / n for name in PCT_FIELDS},
            "interval_95": {name: [100.0 * x for x in wilson_interval(int(counts[name]), n)]
                            for name in PCT_FIELDS},
            "interval_method": INTERVAL_METHOD}


_QUANTILE_COLUMNS = (("abs_e_V_final", "e_V_final"), ("abs_e_h_final", "e_h_final"),
                     ("max_abs_e_h_after_20s", "max_abs_e_h_after_20s"))


def _store_quantiles(db, case: str, controller: str, column: str) -> dict:
    """numpy's linear-rule 5/50/95 % quantiles of ``column`` of the narrow temporary table
    ``q`` (|values| of the ok rows) over a group, from one sorted scan (SQLite's sorter
    spills to disk: memory does not grow with the rows)."""
    where = f"g1 = ? AND g2 = ? AND {column} IS NOT NULL AND {column} < 1e999"
    args = (case, controller)
    k = db.query(f"SELECT count(*) FROM temp.q WHERE {where}", args).fetchone()[0]
    if not k:
        return {"p5": None, "p50": None, "p95": None}
    qs = {"p5": 0.05, "p50": 0.5, "p95": 0.95}
    pos = {name: (k - 1) * q for name, q in qs.items()}
    ranks = {r for p in pos.values() for r in (math.floor(p), min(math.floor(p) + 1, k - 1))}
    top, at = max(ranks), {}
    cur = db.query(f"SELECT {column} FROM temp.q WHERE {where} ORDER BY {column}", args)
    for i, (v,) in enumerate(cur):
        if i in ranks:
            at[i] = v
        if i >= top:
            break
    cur.close()
    out = {}
    for name, p in pos.items():
        lo = math.floor(p)
        a, b = at[lo], at[min(lo + 1, k - 1)]
        out[name] = float(a + (b - a) * (p - lo))
    return out


def summarize_store(store: CampaignStore) -> dict:
    """:func:`summarize` of a campaign's store, by SQL and sorted scans: memory bounded
    independently of the number of rows."""
    db = store.store
    db.large_cache()
    groups = db.query(
        'SELECT "case", "controller", count(*), sum("status" = \'ok\'), '
        'sum("status" IN (\'diverged\', \'failed\')), sum("status" = \'no_trim\'), '
        'sum("status" = \'ok\' AND abs("e_V_final") <= ? AND NOT coalesce("chattering", 0)), '
        'sum(coalesce("chattering", 0) != 0) FROM evaluations WHERE study = ? '
        'GROUP BY "case", "controller"', (ACCURATE_E_V, STUDY)).fetchall()
    # one scan of the wide table into a narrow one (on disk: SQLite's temp store), so the
    # six sorts below read 5 columns, not 70
    db.query("DROP TABLE IF EXISTS temp.q")
    db.query('CREATE TEMP TABLE q AS SELECT "case" AS g1, "controller" AS g2, '
             + ", ".join(f'abs("{col}") AS v{i}' for i, (_, col) in enumerate(_QUANTILE_COLUMNS))
             + ' FROM evaluations WHERE study = ? AND "status" = \'ok\'', (STUDY,))
    try:
        out = {}
        for case, ctrl, n, ok, div, no_trim, accurate, chat in sorted(
                groups, key=lambda g: f"{g[0]}/{g[1]}"):
            out[f"{case}/{ctrl}"] = {
                "runs": n, **_percentages(n, {
                    "pct_ok": ok, "pct_diverged": div, "pct_no_trim": no_trim,
                    "pct_accurate_velocity": accurate, "pct_chattering": chat}),
                **{name: _store_quantiles(db, case, ctrl, f"v{i}")
                   for i, (name, _) in enumerate(_QUANTILE_COLUMNS)},
            }
    finally:
        db.query("DROP TABLE IF EXISTS temp.q")
    return out


def summary_table(summary: dict) -> str:
    """The summary as a printable table."""
    def q(x):
        return " / ".join("-" if x[p] is None else f"{x[p]:.3g}" for p in ("p5", "p50", "p95"))

    cols = ("|e_V(T)| p5/p50/p95", "|e_h(T)| p5/p50/p95", "max|e_h|>20s p5/p50/p95")
    rows = [(key, s, [q(s[k]) for k in ("abs_e_V_final", "abs_e_h_final",
                                        "max_abs_e_h_after_20s")])
            for key, s in summary.items()]
    widths = [max([len(c)] + [len(r[2][i]) for r in rows]) for i, c in enumerate(cols)]
    name_w = max([15] + [len(k) for k in summary])
    head = (f"{'case/controller':<{name_w}}  {'runs':>5}{'ok%':>6}{'div%':>6}{'notrim%':>8}"
            f"{'accur%':>7}{'chat%':>6}  " + "  ".join(f"{c:<{w}}" for c, w in zip(cols, widths)))
    lines = [head]
    for key, s, qs in rows:
        lines.append(f"{key:<{name_w}}  {s['runs']:>5}{s['pct_ok']:>6.0f}{s['pct_diverged']:>6.0f}"
                     f"{s['pct_no_trim']:>8.0f}{s['pct_accurate_velocity']:>7.0f}"
                     f"{s['pct_chattering']:>6.0f}  "
                     + "  ".join(f"{x:<{w}}" for x, w in zip(qs, widths)).rstrip())
        ci = s.get("interval_95")
        if ci:  # a summary written before the intervals has none
            lines.append(f"{'':<{name_w}}  95 % Wilson interval, % (n = {s['runs']}): "
                         + ", ".join(
                             f"{_SHORT[f]} {_pct(ci[f][0])}–{_pct(ci[f][1])}"
                             for f in PCT_FIELDS if f in ci))
    return "\n".join(line.rstrip() for line in lines)


_SHORT = {"pct_ok": "ok", "pct_diverged": "div", "pct_no_trim": "notrim",
          "pct_accurate_velocity": "accur", "pct_chattering": "chat"}


def _pct(x: float) -> str:
    # one decimal, but 0 and 100 as themselves: the bounds k = 0, k = n are exact
    return f"{x:.0f}" if x in (0.0, 100.0) else f"{x:.1f}"


def burst_correlations(rows: list[dict], controller: str = "aatc", top: int = 8
                       ) -> list[tuple[str, float]]:
    """Dispersed parameters most rank-correlated (Spearman) with δe_cmd jumps, strongest first."""
    from scipy.stats import spearmanr

    rs = [r for r in rows if r["controller"] == controller and r["status"] == "ok"
          and "delta_e_cmd.jumps" in r]
    if len(rs) < 3:
        return []
    jumps = np.array([r["delta_e_cmd.jumps"] for r in rs], dtype=float)
    if np.ptp(jumps) == 0:
        return []
    out = []
    for c in sorted({k for r in rs for k in r if k.startswith("param.")}):
        x = np.array([r.get(c, math.nan) for r in rs], dtype=float)
        if np.all(np.isfinite(x)) and np.ptp(x) > 0:
            rho = float(spearmanr(x, jumps).statistic)
            if math.isfinite(rho):
                out.append((c, rho))
    out.sort(key=lambda p: -abs(p[1]))
    return out[:top]
