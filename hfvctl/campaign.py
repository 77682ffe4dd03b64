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
    (:func:`hfvctl.uncertainty.sample_generator`), so the rows do not depend
    on the executor, the number of workers, their order or a restart.
store (:class:`CampaignStore`)
    ``DIR/campaign.toml`` (the full spec and hfvctl version) and one JSON
    record per finished run, each written atomically by the client (never
    by workers into a shared directory): an interrupted campaign loses at
    most the runs in flight, and the same command resumes it.
executor (:func:`execute`)
    serial, a local process pool, or Dask distributed (``LocalCluster`` on
    127.0.0.1, or a running scheduler by address or scheduler file); the
    runner only sees "submit tasks, receive records as they complete".

Examples
--------
>>> from hfvctl.campaign import CampaignSpec
>>> spec = CampaignSpec(n=2, dispersion="5%", t_final=5.0)
>>> [t for t in spec.tasks()][:2]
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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hfvctl import __version__, _toml
from hfvctl._io import atomic_write_text
from hfvctl.actuators import ACTUATOR_CASES
from hfvctl.closedloop import BUILTIN_CONTROLLERS
from hfvctl.controllers import PRESETS
from hfvctl.disturbances import Disturbances
from hfvctl.integrate import SolverSettings
from hfvctl.metrics import compute_metrics, max_abs_after, window_rms
from hfvctl.params import HFVParams
from hfvctl.scenarios import Scenario, run
from hfvctl.uncertainty import (
    DispersionSpec,
    dump_dispersion,
    parse_dispersion,
    sample_generator,
)

__all__ = ["CampaignSpec", "CampaignStore", "run_record", "execute", "run_campaign",
           "summarize", "summary_table", "read_rows", "ROW_COLUMNS", "ACCURATE_E_V",
           "EXECUTORS"]

#: |e_V(t_final)| at or below this [ft/s], with no chattering, counts as accurate tracking.
ACCURATE_E_V = 1e-3
#: The fixed columns of ``runs.csv`` (then the SPEC 10 figures, then ``param.*``).
ROW_COLUMNS = ("run", "case", "controller", "status", "diverged_at", "e_V_final", "e_h_final",
               "max_abs_e_V_after_20s", "max_abs_e_h_after_20s")
EXECUTORS = ("serial", "processes", "dask")
_HISTORY_RATE = 1.0  # Hz of the |e_V|, |e_h| histories kept for the band figures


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
    preset: str = "tuned"
    """Controller preset."""
    dispersion: DispersionSpec | str = "10%"
    """Dispersion of the truth model (a spec, a level such as ``"10%"`` or a TOML path)."""
    disturbances: Disturbances | None = None
    """Disturbance profiles; noise without its own seed gets one per sample."""
    t_final: float = 200.0
    """Horizon [s]."""
    solver: SolverSettings = field(default_factory=SolverSettings)
    """Integrator settings."""
    design_model: str = "nominal"
    """``nominal``: the controller is designed on ``HFVParams()`` (SPEC 9); ``truth``:
    on the sample itself (perfect model knowledge)."""
    actuator_blocks: dict[str, str] | None = None
    """Actuators of your own, ``{"Phi" | "delta_e": "MODULE:FUNCTION"}`` (they run on the
    interconnect backend)."""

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
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; expected one of {tuple(PRESETS)}")
        if isinstance(self.dispersion, str):
            object.__setattr__(self, "dispersion", parse_dispersion(self.dispersion))
        if not isinstance(self.dispersion, DispersionSpec):
            raise ValueError(f"CampaignSpec.dispersion must be a DispersionSpec or a level, got "
                             f"{type(self.dispersion).__name__}")
        if self.disturbances is not None and not isinstance(self.disturbances, Disturbances):
            raise ValueError("CampaignSpec.disturbances must be a Disturbances or None")
        t = self.t_final
        if not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
            raise ValueError(f"CampaignSpec.t_final must be positive and finite, got {t!r}")
        if self.design_model not in ("nominal", "truth"):
            raise ValueError(f"unknown design_model {self.design_model!r}; expected 'nominal' "
                             "or 'truth'")

    def tasks(self) -> list[tuple[int, str, str]]:
        """Every ``(run, case, controller)``, sample-major."""
        return [(i, c, k) for i in range(self.n) for c in self.cases for k in self.controllers]

    def sample(self, run_index: int, case: str):
        """Sample ``run_index``'s truth (:class:`hfvctl.uncertainty.Sample`) for ``case``."""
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
                        t_final=float(self.t_final), solver=self.solver, params=sample.params,
                        design_params=HFVParams() if self.design_model == "nominal" else None,
                        actuator_overrides=sample.actuators or None,
                        disturbances=self.disturbances, seed=noise_seed,
                        actuator_blocks=dict(self.actuator_blocks) if self.actuator_blocks
                        else None)

    def to_dict(self) -> dict:
        """Plain data (what ``campaign.toml`` holds, less the version)."""
        d = {"n": self.n, "seed": self.seed, "cases": list(self.cases),
             "controllers": list(self.controllers), "preset": self.preset,
             "t_final": float(self.t_final), "design_model": self.design_model,
             "solver": {"method": self.solver.method, "rtol": self.solver.rtol,
                        "atol": self.solver.atol, "atol_large": self.solver.atol_large}}
        if self.solver.max_step != math.inf:
            d["solver"]["max_step"] = self.solver.max_step
        if self.actuator_blocks:
            d["actuator_blocks"] = dict(self.actuator_blocks)
        return d

    def to_toml(self) -> str:
        """``campaign.toml``: this spec, its dispersion and disturbances, and the hfvctl version."""
        data = {"hfvctl_version": __version__, **self.to_dict(),
                # each reader owns its format: store the data it reads back
                "dispersion": _toml.loads(dump_dispersion(self.dispersion))}
        if self.disturbances is not None:
            data["disturbances"] = self.disturbances.to_dict()
        return f"# hfvctl campaign, written by hfvctl {__version__}\n" + _toml.dumps(data)

    @classmethod
    def from_toml(cls, text: str, source: str = "campaign.toml") -> CampaignSpec:
        """Read a spec written by :meth:`to_toml`."""
        from hfvctl.uncertainty import dispersion_from_dict

        data = _toml.loads(text, source)
        data.pop("hfvctl_version", None)
        solver = SolverSettings(**data.pop("solver", {}))
        disp, dist = data.pop("dispersion", {}), data.pop("disturbances", None)
        dispersion = dispersion_from_dict(disp, source)
        disturbances = Disturbances.from_dict(dist, source) if dist is not None else None
        return cls(dispersion=dispersion, disturbances=disturbances, solver=solver,
                   **{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


# ------------------------------------------------------------------ one task

def _task_key(task: tuple[int, str, str]) -> str:
    return f"run{task[0]:06d}.{task[1]}.{task[2]}"


def run_record(spec: CampaignSpec, task: tuple[int, str, str]) -> dict:
    """Run one task and return its record: ``row`` (one line of ``runs.csv``) and ``history``.

    ``row`` has :data:`ROW_COLUMNS`, the RMS windows of e_V and e_h, the SPEC 10
    figures (jumps, largest jump, total variation and rate sign changes per
    second over [20 s, end] of δe_cmd, Φ_cmd, δe, Φ), ``chattering`` and its
    reason, solver figures, ``wall_time_s`` and the ``param.*`` values used.
    """
    from hfvctl.integrate import prefer_jit

    prefer_jit()  # a campaign process runs many loops of one structure: machine code pays
    run_index, case, controller = task
    sample = spec.sample(run_index, case)
    scenario = spec.scenario(run_index, case, controller, sample)
    result = run(scenario)
    if result.status == "interrupted":  # Ctrl-C inside the solver: not a record, stop here
        raise KeyboardInterrupt
    row: dict = {"run": run_index, "case": case, "controller": controller,
                 "status": result.status, "diverged_at": result.diverged_at,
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
            for window, value in window_rms(t, e, 50.0).items():
                row[f"rms_{name}_{window}"] = value
        for signal, figs in m["bursts"]["signals"].items():
            fig = figs["totals"]
            for k in ("jumps", "max_jump", "total_variation_per_s", "sign_changes_per_s"):
                row[f"{signal}.{k}"] = fig[k]
        row["chattering"] = bool(m["chattering"]["detected"])
        row["chattering_reason"] = m["chattering"]["reason"]
        step = max(1, int(round(scenario.sample_rate / _HISTORY_RATE)))
        history = {"t": t[::step].tolist(), "abs_e_V": np.abs(result["e_V"][::step]).tolist(),
                   "abs_e_h": np.abs(result["e_h"][::step]).tolist()}
    else:
        row["chattering"] = False
        row["chattering_reason"] = "not run" if result.status == "no_trim" else "no samples"
    row["rhs_evaluations"] = result.solver_stats.get("rhs_evaluations", 0)
    row["wall_time_s"] = result.wall_time
    row.update(sample.columns())
    return {"key": _task_key(task), "row": row, "history": history, "message": result.message}


def _none_to_nan(v):
    return math.nan if v is None else float(v)


# ------------------------------------------------------------------ store

class CampaignStore:
    """A campaign directory: ``campaign.toml``, ``records/*.json``, then the tables."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.dir = Path(directory)
        self.records = self.dir / "records"

    def open(self, spec: CampaignSpec) -> None:
        """Create the directory for ``spec``, or check that it holds the same campaign."""
        text = spec.to_toml()
        path = self.dir / "campaign.toml"
        if path.exists():
            old = CampaignSpec.from_toml(path.read_text(), str(path))
            if old != spec:
                raise ValueError(f"{self.dir} holds a different campaign ({path}); use another "
                                 "--out or remove it")
        else:
            self.records.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, text)
        self.records.mkdir(parents=True, exist_ok=True)

    def done(self) -> set[str]:
        """Keys of the records already written."""
        if not self.records.is_dir():
            return set()
        return {p.stem for p in self.records.glob("run*.json")}

    def write(self, record: dict) -> None:
        """Write one record atomically."""
        atomic_write_text(self.records / f"{record['key']}.json",
                          json.dumps(record, allow_nan=True) + "\n")

    def load(self) -> list[dict]:
        """Every record, in task order."""
        recs = [json.loads(p.read_text()) for p in self.records.glob("run*.json")]
        return sorted(recs, key=lambda r: r["key"])


# ------------------------------------------------------------------ executors

def _local_cluster(workers: int):
    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        host="127.0.0.1", dashboard_address=None)


def _dask_client(scheduler: str, workers: int):
    from distributed import Client

    if scheduler == "local":
        cluster = _local_cluster(workers)
        return Client(cluster), cluster
    if os.path.isfile(scheduler):  # a scheduler file (dask scheduler --scheduler-file)
        return Client(scheduler_file=scheduler), None
    # TLS and other security settings come from Dask's own configuration
    return Client(scheduler), None


def execute(fn: Callable, spec: CampaignSpec, tasks: Sequence, on_done: Callable[[dict], None],
            workers: int = 1, scheduler: str | None = None) -> None:
    """Run ``fn(spec, task)`` for every task and call ``on_done(record)`` as each completes.

    Serial for ``workers == 1`` and no scheduler; a process pool for
    ``workers > 1``; Dask distributed when ``scheduler`` is ``"local"`` (a
    ``LocalCluster`` of ``workers`` processes on 127.0.0.1) or the address or
    scheduler file of a running scheduler. Dask retries the tasks of a lost
    worker (twice). Ctrl-C cancels what has not finished and re-raises.
    """
    if scheduler is not None:
        from distributed import as_completed

        client, cluster = _dask_client(scheduler, workers)
        try:
            futures = client.map(fn, [spec] * len(tasks), list(tasks), pure=False, retries=2)
            try:
                for fut in as_completed(futures):
                    on_done(fut.result())
            except BaseException:
                client.cancel(futures)
                raise
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return
    if workers <= 1:
        for task in tasks:
            on_done(fn(spec, task))
        return
    from hfvctl._pool import imap_unordered

    results = imap_unordered(_call, [(fn, spec, task) for task in tasks], workers)
    try:
        for record in results:
            on_done(record)
    finally:
        results.close()  # stops the workers if on_done or Ctrl-C ended the loop early


def _call(args):
    fn, spec, task = args
    return fn(spec, task)


def run_campaign(spec: CampaignSpec, out: str | os.PathLike[str], workers: int = 1,
                 scheduler: str | None = None,
                 progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """Run (or resume) ``spec`` into ``out`` and write the tables and summary.

    Returns the summary (:func:`summarize`). Records already in ``out`` are
    not run again; ``progress(done, total, record)`` is called per new record.
    """
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    store = CampaignStore(out)
    store.open(spec)
    done = store.done()
    todo = [t for t in spec.tasks() if _task_key(t) not in done]
    total, count = len(spec.tasks()), len(spec.tasks()) - len(todo)

    def on_done(record):
        nonlocal count
        store.write(record)
        count += 1
        if progress is not None:
            progress(count, total, record)

    if todo:
        execute(run_record, spec, todo, on_done, workers, scheduler)
    return finish(store)


def finish(store: CampaignStore) -> dict:
    """Write ``runs.csv`` (and ``runs.parquet`` with pyarrow) and ``summary.json``."""
    records = store.load()
    rows = [r["row"] for r in records]
    atomic_write_text(store.dir / "runs.csv", rows_to_csv(rows))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from hfvctl._io import atomic_write

        table = pa.Table.from_pylist(_uniform_rows(rows))
        atomic_write(store.dir / "runs.parquet", lambda tmp: pq.write_table(table, tmp))
    except ImportError:
        pass
    summary = summarize(rows)
    atomic_write_text(store.dir / "summary.json",
                      json.dumps(summary, indent=2, allow_nan=True) + "\n")
    return summary


def _columns(rows: Iterable[dict]) -> list[str]:
    cols = list(ROW_COLUMNS)
    for row in rows:
        cols += [k for k in row if k not in cols]
    params = sorted(c for c in cols if c.startswith("param."))
    return [c for c in cols if not c.startswith("param.")] + params


def _uniform_rows(rows: list[dict]) -> list[dict]:
    cols = _columns(rows)
    return [{c: r.get(c) for c in cols} for r in rows]


def rows_to_csv(rows: list[dict]) -> str:
    """``runs.csv`` text: one row per run, floats to the last bit (repr)."""
    cols = _columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else repr(r[c]) if isinstance(r.get(c), float)
                    else r[c] for c in cols])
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

def _quantiles(values) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return {"p5": None, "p50": None, "p95": None}
    q = np.quantile(v, [0.05, 0.5, 0.95])
    return {"p5": float(q[0]), "p50": float(q[1]), "p95": float(q[2])}


def summarize(rows: list[dict]) -> dict:
    """Per ``case/controller``: counts, % ok / diverged / no_trim / accurate / chattering,
    and the 5, 50, 95 % quantiles of |e_V(T)|, |e_h(T)|, max |e_h| after 20 s (ok runs)."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(f"{r['case']}/{r['controller']}", []).append(r)
    out = {}
    for key, rs in sorted(groups.items()):
        n = len(rs)
        ok = [r for r in rs if r["status"] == "ok"]
        accurate = [r for r in ok if abs(r["e_V_final"]) <= ACCURATE_E_V and not r["chattering"]]
        out[key] = {
            "runs": n,
            "pct_ok": 100.0 * len(ok) / n,
            "pct_diverged": 100.0 * sum(r["status"] in ("diverged", "failed") for r in rs) / n,
            "pct_no_trim": 100.0 * sum(r["status"] == "no_trim" for r in rs) / n,
            "pct_accurate_velocity": 100.0 * len(accurate) / n,
            "pct_chattering": 100.0 * sum(bool(r["chattering"]) for r in rs) / n,
            "abs_e_V_final": _quantiles(abs(r["e_V_final"]) for r in ok),
            "abs_e_h_final": _quantiles(abs(r["e_h_final"]) for r in ok),
            "max_abs_e_h_after_20s": _quantiles(r["max_abs_e_h_after_20s"] for r in ok),
        }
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
    return "\n".join(line.rstrip() for line in lines)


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
