"""Campaigns at scale (issue 15): the transactional store (exactly once, whole batches after a
SIGKILL, legacy JSON directories imported), lazy tasks and a bounded number in flight, the
summary from the store against the in-memory one, real Dask processes killed mid-campaign,
and every campaign flag honoured or refused."""

from __future__ import annotations

import json
import math
import operator
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
from clirun import CLI as _CLI
from clirun import run_cli

from hfvctl.model.params import HFVParams
from hfvctl.studies.campaign import (
    HISTORY_RUNS,
    CampaignSpec,
    CampaignStore,
    read_rows,
    run_campaign,
    run_record,
    summarize,
    summarize_store,
)
from hfvctl.studies.executor import execute
from hfvctl.studies.store import Store


def _env() -> dict:
    """The environment of a dask scheduler / worker started here: they import the hfvctl
    under test (a worktree may not be the installed one)."""
    import hfvctl

    root = os.path.dirname(os.path.dirname(hfvctl.__file__))
    return {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}


def _stored(out) -> int:
    path = out / "store.sqlite"
    if not path.exists():
        return 0
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute("SELECT count(*) FROM evaluations").fetchone()[0]
        finally:
            con.close()
    except sqlite3.OperationalError:
        return 0


def _close(a, b, path="summary"):
    """Equal structure; numbers equal to 1e-13 relative (the lerp's last bit may differ)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-13, abs=0), path
    else:
        assert a == b, path


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


# ---------------------------------------------------------------- the store

def test_a_key_is_stored_once_and_a_failed_batch_leaves_nothing(tmp_path):
    s = Store(tmp_path / "s.sqlite")
    s.open_study("wc", "search", "spec", {"z.m": "REAL", "rho": "REAL"})
    assert s.write("wc", [(3, {"z.m": 0.5, "rho": -0.1}), (1, {"z.m": -1.0, "rho": 0.2})]) == 2
    # a repeated execution (a Dask retry, a resumed client) changes nothing
    assert s.write("wc", [(3, {"z.m": 9.0, "rho": 9.0})]) == 0
    with pytest.raises(sqlite3.Error):   # the second row cannot be bound: the batch fails
        s.write("wc", [(7, {"z.m": 1.0, "rho": 1.0}), (8, {"z.m": object(), "rho": 1.0})])
    assert list(s.keys("wc")) == [1, 3]          # nothing of the failed batch
    assert [r["z.m"] for r in s.rows("wc")] == [-1.0, 0.5]
    # a second study beside it, with columns of its own and a key space of its own
    s.open_study("tune", "tuner", "spec2", {"gain.k_V": "REAL", "rho": "REAL"})
    s.write("tune", [(3, {"gain.k_V": 2.0, "rho": 0.3})])
    assert list(s.columns("tune")) == ["gain.k_V", "rho"]
    assert [r["rho"] for r in s.rows("tune")] == [0.3]
    assert s.count("wc") == 2 and s.count("tune") == 1
    s.close()


_WRITER = """
import sys
from hfvctl.model.params import HFVParams
from hfvctl.studies.store import Store
s = Store(sys.argv[1])
cols = {f"c{i}": "REAL" for i in range(40)}
s.open_study("x", "test", "spec", cols)
k = 0
while True:
    s.write("x", [(k + j, {c: float(k + j) for c in cols}) for j in range(100)])
    k += 100
    print(k, flush=True)
"""


def test_sigkill_while_writing_leaves_whole_batches_and_whole_rows(tmp_path):
    path = tmp_path / "s.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE,
                            text=True)
    committed = 0
    while committed < 3000:
        committed = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    con = sqlite3.connect(path)
    n = con.execute("SELECT count(*) FROM evaluations").fetchone()[0]
    assert n >= committed and n % 100 == 0          # no committed row lost, whole batches
    cols = [f'"c{i}"' for i in range(40)]
    bad = con.execute(f"SELECT count(*) FROM evaluations WHERE {' OR '.join(f'{c} IS NULL OR {c} != key' for c in cols)}").fetchone()[0]  # noqa: E501
    assert bad == 0                                  # no half row
    assert con.execute("SELECT max(key) FROM evaluations").fetchone()[0] == n - 1
    con.close()


SMALL = dict(n=3, seed=2, t_final=2.0, dispersion="5%")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("small")
    summary = run_campaign(CampaignSpec(**SMALL), out)
    return out, summary, read_rows(out / "runs.csv")


def test_the_columns_follow_from_the_spec(small):
    out, _, rows = small
    spec = CampaignSpec(**SMALL)
    # no column was added on the fly: the spec predicted every one the runs produced
    keys = set()
    for task in list(spec.tasks())[:2]:
        keys |= set(run_record(spec, task)["row"])
    assert keys == set(spec.columns())
    assert set(rows[0]) == set(spec.columns())
    assert CampaignSpec(n=1, t_final=120.0).columns().keys() >= {"rms_e_V_50-100"}
    assert "rms_e_V_100-150" not in CampaignSpec(n=1, t_final=120.0).columns()


def test_summary_from_the_store_equals_the_in_memory_summary(small, tmp_path):
    out, summary, rows = small
    _close(summary, summarize(rows))
    # synthetic rows with ties, NaN (stored as NULL), inf and every status
    rng = np.random.default_rng(4)
    spec = CampaignSpec(n=400, seed=1, t_final=2.0, dispersion="5%")
    store = CampaignStore(tmp_path / "syn")
    store.open(spec)
    recs, mem = [], []
    for i, c, k in spec.tasks():
        status = ("ok", "ok", "ok", "diverged", "no_trim", "failed")[int(rng.integers(6))]
        e_v = float(rng.choice([rng.standard_normal() * 1e-3, 0.5, math.nan, math.inf]))
        row = {"run": i, "case": c, "controller": k, "status": status, "e_V_final": e_v,
               "e_h_final": float(rng.standard_normal()),
               "max_abs_e_h_after_20s": float(rng.uniform(0, 50)),
               "chattering": bool(rng.integers(2))}
        recs.append({"row": row, "history": {}})
        mem.append({**row, "e_V_final": None if math.isnan(e_v) else e_v})
    store.write_many(recs)
    got, want = summarize_store(store), summarize(mem)
    _close(got, want)
    assert got["hysteresis/aatc"]["runs"] == 400
    store.close()


def test_a_legacy_json_directory_is_imported_on_resume(small, tmp_path):
    out, _, rows = small
    spec = CampaignSpec(**SMALL)
    legacy = tmp_path / "legacy"
    (legacy / "records").mkdir(parents=True)
    (legacy / "campaign.toml").write_text(spec.to_toml())
    for task in list(spec.tasks())[:4]:      # hfvctl 0.1: one JSON file per finished run
        rec = run_record(spec, task)
        (legacy / "records" / f"{rec['key']}.json").write_text(json.dumps(rec, allow_nan=True))
    with pytest.raises(ValueError, match="JSON-record format"):
        _ = CampaignStore(legacy).store   # read without the spec: refused, says what to do
    run_campaign(spec, legacy)
    assert not (legacy / "records").exists() and (legacy / "records.imported").is_dir()
    assert _strip(read_rows(legacy / "runs.csv")) == _strip(rows)
    assert len(CampaignStore(legacy).load()) == spec.n_tasks


def test_histories_are_kept_for_a_bounded_subset(small):
    out, _, _ = small
    recs = CampaignStore(out).load()
    assert len(recs) == 6 and all(len(r["history"]["t"]) == 3 for r in recs)   # 0, 1, 2 s
    assert HISTORY_RUNS <= 1000  # the band figures read at most this many runs per group


# ---------------------------------------------------------------- streaming

def test_tasks_are_lazy_and_skip_merges_the_stored_keys():
    spec = CampaignSpec(n=10 ** 8, cases=("ideal", "hysteresis"), controllers=("aatc", "catc"))
    t0 = time.perf_counter()
    first = list(zip(range(5), spec.tasks()))
    assert time.perf_counter() - t0 < 1.0
    assert [t for _, t in first] == [(0, "ideal", "aatc"), (0, "ideal", "catc"),
                                     (0, "hysteresis", "aatc"), (0, "hysteresis", "catc"),
                                     (1, "ideal", "aatc")]
    assert spec.n_tasks == 4 * 10 ** 8
    small = CampaignSpec(n=3, controllers=("aatc", "catc"))
    assert [small.task_index(t) for t in small.tasks()] == list(range(6))
    assert list(small.tasks(skip=iter([0, 3, 4]))) == [(0, "hysteresis", "catc"),
                                                        (1, "hysteresis", "aatc"),
                                                        (2, "hysteresis", "catc")]


def _counting(n, seen):
    for i in range(n):
        seen.append(i)
        yield i


def test_the_pool_keeps_a_bounded_number_in_flight():
    from hfvctl.studies.executor import imap_unordered

    seen, got, gap = [], [], []
    for r in imap_unordered(math.sqrt, _counting(200, seen), 2, in_flight=3):
        got.append(r)
        gap.append(len(seen) - len(got))
    assert sorted(got) == [math.sqrt(i) for i in range(200)]
    assert max(gap) <= 3        # never more than 3 submitted and not yet returned


def test_a_batch_submits_that_many_tasks_at_a_time():
    # one submission in flight: while its records are handed over one by one, the tasks taken
    # from the generator and not yet handed over are the rest of that submission's batch
    for batch in (1, 3):
        seen, got, gap = [], [], []

        def on_done(r, got=got, gap=gap, seen=seen):
            got.append(r)
            gap.append(len(seen) - len(got))
        execute(operator.add, 1000, _counting(30, seen), on_done, workers=2, in_flight=1,
                batch=batch)
        assert sorted(got) == [1000 + i for i in range(30)]
        assert max(gap) == batch - 1


def test_chunks_ramp_up_so_the_first_result_comes_after_one_task():
    from hfvctl.studies.executor import _ramped_chunks

    chunks = list(_ramped_chunks(range(20), 8))
    assert [len(c) for c in chunks] == [1, 2, 4, 8, 5]
    assert [t for c in chunks for t in c] == list(range(20))
    for n, b in ((123_457, 13), (10_000, 1), (5, 64)):
        count = sum(1 for _ in _ramped_chunks(range(n), b))
        assert math.ceil(n / b) <= count <= math.ceil(n / b) + math.ceil(math.log2(b)) + 1
    # through the pool with a batch of 50: the first record arrives with one task taken
    seen, gap = [], []

    def on_done(r):
        gap.append(len(seen) - len(gap) - 1)
    execute(operator.add, 1000, _counting(30, seen), on_done, workers=2, in_flight=1,
            batch=50)
    assert len(gap) == 30 and gap[0] == 0


def test_automatic_batch_bounds_the_number_of_submissions():
    from hfvctl.studies.executor import MAX_SUBMISSIONS, auto_batch

    for n in (1, 999, MAX_SUBMISSIONS, MAX_SUBMISSIONS + 1, 123_457, 10**8):
        b = auto_batch(n)
        assert math.ceil(n / b) <= MAX_SUBMISSIONS          # bounded submissions
        assert b == 1 or math.ceil(n / (b - 1)) > MAX_SUBMISSIONS  # and no larger than needed


def test_batch_flag_reaches_the_executor(tmp_path, monkeypatch):
    import hfvctl.studies.campaign as campaign
    from hfvctl.cli.main import main

    seen = {}

    def fake_run(spec, out, workers, scheduler, progress, batch=None):
        seen["batch"] = batch
        return {}
    monkeypatch.setattr(campaign, "run_campaign", fake_run)
    monkeypatch.setattr(campaign, "summary_table", lambda s: "")
    args = ["campaign", "--n", "2", "--no-figures", "--out", str(tmp_path / "o")]
    assert main(args + ["--batch", "7"]) == 0 and seen["batch"] == 7
    assert main(args) == 0 and seen["batch"] is None       # None: automatic
    assert main(args + ["--batch", "0"]) == 2


@pytest.mark.slow
def test_dask_keeps_a_bounded_number_in_flight():
    seen, got, gap = [], [], []

    def on_done(r):
        got.append(r)
        gap.append(len(seen) - len(got))
    # operator.add(spec, task) with spec = 1000: a picklable task the workers import
    execute(operator.add, 1000, _counting(60, seen), on_done, workers=2, scheduler="local",
            in_flight=4)
    assert sorted(got) == [1000 + i for i in range(60)]
    assert max(gap) <= 4


def test_first_progress_line_at_n_1e8_within_seconds(tmp_path):
    out = tmp_path / "c"
    t0 = time.monotonic()
    proc = subprocess.Popen(_CLI + ["campaign", "--n", "100000000", "--t-final", "1",
                                    "--workers", "1", "--no-figures", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    elapsed = time.monotonic() - t0
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert line.strip() == "campaign: 0/200000000 runs (serial)", line
    assert elapsed < 10, elapsed
    assert proc.returncode == 130, err


@pytest.mark.slow
def test_a_terminals_ctrl_c_on_a_local_cluster_stops_everything_at_once_in_one_line(tmp_path):
    import psutil

    from hfvctl.studies.store import Store

    out = tmp_path / "c"
    argv = _CLI + ["campaign", "--n", "40", "--t-final", "20", "--scheduler", "local",
                   "--workers", "2", "--no-figures", "--out", str(out)]
    # its own session, so that the SIGINT reaches its whole process group, as a terminal's
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 180
    committed = 0
    while committed == 0 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.5)
        if (out / "store.sqlite").exists():
            with Store(out / "store.sqlite") as st:
                committed = st.count("campaign") if st.study_spec("campaign") else 0
    assert committed > 0 and proc.poll() is None, "no row before the deadline"
    group = psutil.Process(proc.pid).children(recursive=True)
    assert len(group) >= 3     # the scheduler and two workers (and their nannies' children)
    os.killpg(proc.pid, signal.SIGINT)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=60)
    # before: a 30 s wait for the scheduler that died under the client, ~90 lines of Dask
    # tracebacks, exit 2
    assert time.monotonic() - t0 < 15 and proc.returncode == 130, err
    assert err.strip().splitlines() == [f"interrupted: records so far are kept in {out}; run "
                                        "the same command again to resume"], err
    time.sleep(1.0)
    alive = [p.pid for p in group if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert alive == [], alive
    again = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    with Store(out / "store.sqlite") as st:
        assert st.count("campaign") == 80


# ---------------------------------------------------------------- bad input, flags

@pytest.mark.parametrize("argv, match", [
    (["campaign", "--n", "2", "--sample-rate", "1e8"], "2e+06"),
    (["campaign", "--n", "2", "--t-final", "1e9"], "t_final × sample_rate"),
    (["simulate", "--t-final", "1e9"], "t_final × sample_rate"),
    (["simulate", "--sample-rate", "1e9"], "t_final × sample_rate"),
    (["campaign", "--n", "2", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "--workers"),
])
def test_horizon_rate_and_meaningless_flags_are_refused_before_anything_runs(
        argv, match, tmp_path):
    out = tmp_path / "out"
    proc = run_cli(argv + ["--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hfvctl: error:"), proc.stderr
    assert match in lines[0]
    assert not out.exists()


def test_missing_dask_names_the_extra(tmp_path):
    out = tmp_path / "out"
    code = ("import sys; sys.modules['distributed'] = None; from hfvctl.cli.main import main; "
            f"sys.exit(main(['campaign', '--n', '2', '--scheduler', 'tcp://127.0.0.1:1', "
            f"'--out', {str(out)!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == ['hfvctl: error: running on Dask needs the dask extra: '
                     'pip install "hfvctl[dask]"']
    assert not out.exists()


def _campaign_args(extra):
    from hfvctl.cli.main import _parser

    return _parser().parse_args(["campaign", "--n", "2", "--out", "X"] + extra)


def _spec(extra):
    from hfvctl.cli.commands.campaign import _campaign_spec
    from hfvctl.studies.dispersions import parse_dispersion

    args = _campaign_args(extra)
    return _campaign_spec(args, parse_dispersion(args.dispersion))


_FLAG_CHECKS = {
    # flag: (argv, what must change)
    "preset": (["--preset", "paper"], lambda s: s.scenario(0, s.cases[0], "aatc").preset
               == "paper"),
    "t_final": (["--t-final", "7"], lambda s: s.scenario(0, s.cases[0], "aatc").t_final == 7.0),
    "method": (["--method", "LSODA"], lambda s: s.scenario(0, s.cases[0], "aatc").solver.method
               == "LSODA"),
    "rtol": (["--rtol", "1e-7"], lambda s: s.scenario(0, s.cases[0], "aatc").solver.rtol
             == 1e-7),
    "sample_rate": (["--sample-rate", "5"], lambda s: s.scenario(0, s.cases[0], "aatc")
                    .sample_rate == 5.0),
    "actuator_phi": (["--actuator-phi", "m:f"], lambda s: s.scenario(
        0, s.cases[0], "aatc").actuator_blocks == {"Phi": "m:f"}),
    "actuator_de": (["--actuator-de", "m:g"], lambda s: s.scenario(
        0, s.cases[0], "aatc").actuator_blocks == {"delta_e": "m:g"}),
    "controller_kwarg": (["--controllers", "aatc,m:f", "--controller-kwarg", "g=2"],
                         lambda s: s.scenario(0, s.cases[0], "m:f").controller_kwargs
                         == {"g": 2}),
    "n": (["--n", "5"], lambda s: s.n_tasks == 10),
    "seed": (["--seed", "9"], lambda s: s.scenario(0, s.cases[0], "aatc").params
             != _spec([]).scenario(0, "hysteresis", "aatc").params),
    "cases": (["--cases", "ideal,deadzone"], lambda s: [t[1] for t in s.tasks()][:4]
              == ["ideal", "ideal", "deadzone", "deadzone"]),
    "controllers": (["--controllers", "lqr"], lambda s: {t[2] for t in s.tasks()} == {"lqr"}),
    "dispersion": (["--dispersion", "0%"], lambda s: s.scenario(1, s.cases[0], "aatc").params
                   == HFVParams()),
    "design_model": (["--design-model", "truth"], lambda s: s.scenario(
        0, s.cases[0], "aatc").design_params is None),
}
# flags checked end to end elsewhere (the test named), or refused with a message
_FLAGS_ELSEWHERE = {
    "out": "every campaign test writes where --out says",
    "no_figures": "test_no_figures_and_workers_do_what_they_say",
    "workers": "test_no_figures_and_workers_do_what_they_say",
    "scheduler": "test_campaign.py: Dask LocalCluster / separate scheduler give the same rows",
    "sweep": "test_sweep_runs_each_level_it_names",
    "disturbance": "test_disturbance_file_reaches_every_run",
    "backend": "refused unless fast (test below)", "params": "refused (test_campaign.py)",
    "batch": "test_batch_flag_reaches_the_executor",
}


@pytest.mark.parametrize("flag", sorted(_FLAG_CHECKS))
def test_each_campaign_flag_changes_what_it_says(flag):
    argv, check = _FLAG_CHECKS[flag]
    assert check(_spec(argv)), flag
    assert not check(_spec([])), f"{flag}: the check does not tell the default apart"


def test_every_campaign_flag_is_covered():
    from hfvctl.cli.main import _parser

    sub = next(a for a in _parser()._actions if a.dest == "command").choices["campaign"]
    dests = {a.dest for a in sub._actions if a.dest not in ("help",)}
    assert dests == set(_FLAG_CHECKS) | set(_FLAGS_ELSEWHERE)


def test_disturbance_file_reaches_every_run(tmp_path):
    from hfvctl.sim.disturbances import load_disturbances

    path = tmp_path / "d.toml"
    path.write_text('[d_V]\nkind = "constant"\nvalue = 0.25\n')
    spec = _spec(["--disturbance", str(path)])
    assert spec.disturbances == load_disturbances(path) and spec.disturbances is not None
    assert all(spec.scenario(i, "hysteresis", k).disturbances == spec.disturbances
               for i in range(2) for k in ("aatc", "catc"))
    assert _spec([]).scenario(0, "hysteresis", "aatc").disturbances is None


def test_sweep_runs_each_level_it_names(tmp_path):
    out = tmp_path / "sw"
    proc = subprocess.run(_CLI + ["campaign", "--n", "1", "--t-final", "1", "--controllers",
                                  "catc", "--workers", "1", "--sweep", "0,20", "--no-figures",
                                  "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    sweep = json.loads((out / "sweep.json").read_text())
    assert sweep["levels"] == {"L0": 0.0, "L20": 20.0}
    l0, l20 = read_rows(out / "L0" / "runs.csv"), read_rows(out / "L20" / "runs.csv")
    assert l0[0]["param.m"] == HFVParams().m          # level 0: the nominal truth
    assert abs(l20[0]["param.m"] / HFVParams().m - 1) <= 0.1 and l20[0]["param.m"] != 300.0


def test_campaign_refuses_the_interconnect_backend(tmp_path):
    proc = run_cli(["campaign", "--n", "1", "--backend", "interconnect", "--out",
                    str(tmp_path / "o")])
    assert proc.returncode == 2 and "--backend" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_no_figures_and_workers_do_what_they_say(tmp_path):
    base = ["campaign", "--n", "1", "--t-final", "1", "--controllers", "catc"]
    # in this process: the workers are processes of their own either way
    a = run_cli(base + ["--workers", "1", "--out", str(tmp_path / "a")])
    b = run_cli(base + ["--workers", "2", "--no-figures", "--out", str(tmp_path / "b")])
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    assert "(serial)" in a.stdout and "(starting 2 worker processes)" in b.stdout
    assert (tmp_path / "a" / "campaign.png").exists()
    assert not (tmp_path / "b" / "campaign.png").exists()
    assert _strip(read_rows(tmp_path / "a" / "runs.csv")) == \
        _strip(read_rows(tmp_path / "b" / "runs.csv"))


# ---------------------------------------------------------------- cluster realism

# long enough that the client commits (every 1 s, engine.COMMIT_EVERY) between 20 stored
# rows and the end: with 40 runs of 30 s one worker ran the rest inside one commit window
KILL_SPEC = dict(n=40, seed=8, t_final=60.0, dispersion="5%")
_KILL_ARGS = ["campaign", "--n", "40", "--seed", "8", "--t-final", "60", "--dispersion", "5%",
              "--no-figures"]
_KILL_TASKS = 80  # n samples x the two default controllers


def _dask_bin():
    dask = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    assert dask, "the dask extra installs the 'dask' command"
    return dask


def _wait(pred, timeout=120.0, what=""):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.slow
def test_dask_worker_and_client_sigkilled_then_rerun_stores_every_task_once(tmp_path):
    spec = CampaignSpec(**KILL_SPEC)
    ref_dir = tmp_path / "ref"
    run_campaign(spec, ref_dir, workers=2)
    reference = _strip(read_rows(ref_dir / "runs.csv"))
    dask = _dask_bin()
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=_env())]
    try:
        _wait(sched_file.exists, 60, "the scheduler")
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):  # no nanny: a SIGKILL is the end of that worker
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--no-nanny", "--nthreads", "1", "--no-dashboard",
                 "--host", "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=_env()))
        out = tmp_path / "out"
        client = subprocess.Popen(_CLI + _KILL_ARGS + ["--scheduler", address, "--out",
                                                       str(out)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env=_env())
        first = client.stdout.readline()
        assert first.strip() == f"campaign: 0/{_KILL_TASKS} runs (connecting to {address})"
        _wait(lambda: _stored(out) >= 4, 180, "4 rows")
        procs[1].send_signal(signal.SIGKILL)                 # a worker dies mid-campaign
        procs[1].wait(timeout=30)
        _wait(lambda: _stored(out) >= 20, 180, "half the rows")
        client.send_signal(signal.SIGKILL)                   # then the client
        client.wait(timeout=30)
        half = _stored(out)
        assert 20 <= half < _KILL_TASKS, half
        again = subprocess.run(_CLI + _KILL_ARGS + ["--scheduler", address, "--out", str(out)],
                               capture_output=True, text=True, timeout=600, env=_env())
        assert again.returncode == 0, again.stderr
        assert f"campaign: {half}/{_KILL_TASKS} runs" in again.stdout.splitlines()[0]
        rows = read_rows(out / "runs.csv")
        keys = [(r["run"], r["case"], r["controller"]) for r in rows]
        assert len(keys) == len(set(keys)) == _KILL_TASKS   # each task exactly once
        assert _strip(rows) == reference                      # equal to an uninterrupted run
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_the_figure_says_when_it_shows_a_subset(small):
    import matplotlib

    matplotlib.use("Agg")
    from hfvctl.studies.figures import figure_campaign

    out, _, _ = small
    recs = CampaignStore(out).load()
    rows = [r["row"] for r in recs]
    fig = figure_campaign(rows, recs, n_samples=5000, shown=3)
    assert fig._suptitle.get_text() == "Campaign: 5000 truth samples (the first 3 shown)"
    fig = figure_campaign(rows, recs)
    assert fig._suptitle.get_text() == "Campaign: 3 truth samples"
