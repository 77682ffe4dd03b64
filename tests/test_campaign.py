"""Campaigns: the same rows on every executor (serial, processes, a Dask LocalCluster, a
separately started dask scheduler + worker), after SIGINT / SIGKILL and a resume, and when
a row is rerun alone through ``hfvctl simulate``; bad input refused before anything runs;
the summary against hand counts."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from clirun import CLI as _CLI
from clirun import run_cli

from hfvctl.model.params import save_params
from hfvctl.studies.campaign import (
    CampaignSpec,
    CampaignStore,
    read_rows,
    run_campaign,
    summarize,
)
from hfvctl.studies.dispersions import sample_from_columns

SPEC = dict(n=2, seed=11, cases=("hysteresis",), controllers=("aatc", "catc"),
            dispersion="10%", t_final=25.0)


def _comparable(rows):
    # every column but the wall time is a pure function of the spec and the task
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def _same(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(_comparable(a), _comparable(b)):
        assert ra.keys() == rb.keys()
        for k in ra:
            va, vb = ra[k], rb[k]
            if isinstance(va, float) and math.isnan(va):
                assert isinstance(vb, float) and math.isnan(vb), k
            else:
                assert va == vb, (k, va, vb)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run_campaign(CampaignSpec(**SPEC), out, workers=1)
    return read_rows(out / "runs.csv")


def test_rows_are_a_function_of_the_spec_only(serial):
    assert [(r["run"], r["controller"]) for r in serial] == [(0, "aatc"), (0, "catc"),
                                                              (1, "aatc"), (1, "catc")]
    # pairwise comparison: both controllers fly the same truth sample
    for i in (0, 1):
        a, c = (r for r in serial if r["run"] == i)
        assert {k: v for k, v in a.items() if k.startswith("param.")} == \
               {k: v for k, v in c.items() if k.startswith("param.")}
    assert serial[0]["param.m"] != serial[2]["param.m"]   # different samples differ


def test_two_worker_processes_give_the_same_rows(serial, tmp_path):
    run_campaign(CampaignSpec(**SPEC), tmp_path, workers=2)
    _same(read_rows(tmp_path / "runs.csv"), serial)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_rows(serial, tmp_path):
    run_campaign(CampaignSpec(**SPEC), tmp_path, workers=2, scheduler="local")
    _same(read_rows(tmp_path / "runs.csv"), serial)


@pytest.mark.slow
def test_separate_dask_scheduler_and_worker_give_the_same_rows(serial, tmp_path):
    dask = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    assert dask, "the dask extra installs the 'dask' command"
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=_env())]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sched_file.exists(), "dask scheduler did not start"
        procs.append(subprocess.Popen([dask, "worker", "--scheduler-file", str(sched_file),
                                       "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                       "--host", "127.0.0.1"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=_env()))
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        out = tmp_path / "out"
        run_campaign(CampaignSpec(**SPEC), out, workers=1, scheduler=address)
        _same(read_rows(out / "runs.csv"), serial)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()




def _env() -> dict:
    """The environment of a dask scheduler / worker started here: they import the hfvctl
    under test (a worktree may not be the installed one)."""
    import hfvctl

    root = os.path.dirname(os.path.dirname(hfvctl.__file__))
    return {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}


def _stored(out) -> int:
    """Rows committed in a campaign's store, read by another process while it runs."""
    path = out / "store.sqlite"
    if not path.exists():
        return 0
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute("SELECT count(*) FROM evaluations").fetchone()[0]
        finally:
            con.close()
    except sqlite3.OperationalError:  # created but no table yet
        return 0
# 200 s runs: on the compiled engine 16 runs of 30 s finish (≈ 1 s) before the store's first
# 1 s batch is committed, so nothing would be left to interrupt
_INTERRUPT_ARGS = ["campaign", "--n", "8", "--seed", "5", "--t-final", "200", "--workers", "1",
                   "--dispersion", "5%", "--no-figures"]


@pytest.fixture(scope="module")
def interrupt_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    spec = CampaignSpec(n=8, seed=5, t_final=200.0, dispersion="5%")
    run_campaign(spec, out)
    return read_rows(out / "runs.csv")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_campaign_resumes_without_losing_or_repeating_runs(
        sig, tmp_path, interrupt_reference):
    out = tmp_path / "c"
    proc = subprocess.Popen(_CLI + _INTERRUPT_ARGS + ["--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if _stored(out) >= 3:
            break
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    done = _stored(out)
    assert 3 <= done < 16, done      # interrupted part-way
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert err.strip().splitlines()[-1].startswith("interrupted")
    else:
        assert proc.returncode == -signal.SIGKILL
    again = run_cli(_INTERRUPT_ARGS + ["--out", str(out)])
    assert again.returncode == 0, again.stderr
    rows = read_rows(out / "runs.csv")
    keys = [(r["run"], r["case"], r["controller"]) for r in rows]
    assert len(keys) == len(set(keys)) == 16       # none lost, none repeated
    _same(rows, interrupt_reference)


def test_a_row_rerun_alone_through_simulate_gives_the_same_numbers(serial, tmp_path):
    for row in serial[1:3]:
        sample = sample_from_columns(row)
        params = save_params(sample.params, tmp_path / f"truth{row['run']}.toml")
        act = tmp_path / f"act{row['run']}.toml"
        act.write_text("".join(
            f"[{s}]\n" + "".join(f"{k} = {v!r}\n" for k, v in f.items())
            for s, f in sample.actuators.items()))
        out = tmp_path / f"sim{row['run']}{row['controller']}"
        proc = run_cli([
            "simulate", "--case", row["case"], "--controller", row["controller"],
            "--t-final", str(SPEC["t_final"]), "--params", str(params), "--design-params",
            "nominal", "--actuator-params", str(act), "--no-figures", "--out", str(out)])
        assert proc.returncode == 0, proc.stderr
        m = json.loads((out / "metrics.json").read_text())
        for key, name in (("e_V_final", "e_V"), ("e_h_final", "e_h")):
            assert m[name]["final"] == pytest.approx(row[key], rel=1e-9, abs=0)


@pytest.mark.parametrize("args, match", [
    (["--n", "0"], "--n"),
    (["--cases", "gusty"], "'gusty'"),
    (["--controllers", "aatc,pid"], "'pid'"),
    (["--dispersion=-5%"], "level"),
    (["--dispersion", "nope.toml"], "nope.toml"),
    (["--dispersion", "BAD_FIELD"], "bad_field.toml"),
    (["--dispersion", "NEG_SPREAD"], "spread"),
    (["--dispersion", "MASS_NEGATIVE"], "m"),
    (["--disturbance", "BAD_KIND"], "kind"),
    (["--disturbance", "nope.toml"], "nope.toml"),
    (["--sweep", "0,x"], "not a number"),
    (["--params", "p.toml"], "--params"),
])
def test_bad_campaign_input_is_one_line_exit_2_and_runs_nothing(args, match, tmp_path):
    files = {"BAD_FIELD": ("bad_field.toml", "[fields.wingspan]\nspread = 0.1\n"),
             "NEG_SPREAD": ("neg.toml", "[fields.m]\nspread = -0.1\n"),
             "MASS_NEGATIVE": ("mass.toml", "[fields.m]\nspread = 1.5\n"),
             "BAD_KIND": ("dist.toml", '[d_V]\nkind = "gust"\n')}
    args = list(args)
    for i, a in enumerate(args):
        if a in files:
            name, text = files[a]
            (tmp_path / name).write_text(text)
            args[i] = str(tmp_path / name)
    out = tmp_path / "out"
    proc = run_cli(["campaign", "--n", "2", "--out", str(out)] + args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hfvctl: error:"), proc.stderr
    assert match in lines[0]
    assert not out.exists()      # nothing started


def test_a_directory_of_another_campaign_is_refused(tmp_path):
    spec = CampaignSpec(n=1, t_final=2.0, dispersion="5%")
    CampaignStore(tmp_path).open(spec)
    with pytest.raises(ValueError, match="different campaign"):
        CampaignStore(tmp_path).open(CampaignSpec(n=1, t_final=2.0, dispersion="10%"))
    CampaignStore(tmp_path).open(spec)   # the same one is a resume


def test_campaign_toml_round_trips():
    from hfvctl.sim.disturbances import Disturbances, Sinusoid
    from hfvctl.sim.scenarios import SolverSettings

    spec = CampaignSpec(n=3, seed=4, cases=("ideal", "deadzone"), controllers=("catc",),
                        dispersion="20%", t_final=50.0, solver=SolverSettings("LSODA", 1e-9),
                        disturbances=Disturbances(d_V=Sinusoid(amplitude=0.5, frequency=0.05)))
    assert CampaignSpec.from_toml(spec.to_toml()) == spec


def test_summary_counts_by_hand():
    def row(i, status, e_V, chat=False):
        return {"run": i, "case": "ideal", "controller": "aatc", "status": status,
                "e_V_final": e_V, "e_h_final": 2.0 * i, "max_abs_e_h_after_20s": 10.0 + i,
                "chattering": chat}

    rows = [row(0, "ok", 1e-4), row(1, "ok", -5e-4, chat=True), row(2, "ok", 2e-3),
            row(3, "diverged", math.nan), row(4, "no_trim", math.nan)]
    s = summarize(rows)["ideal/aatc"]
    assert s["runs"] == 5
    assert s["pct_ok"] == 60.0 and s["pct_diverged"] == 20.0 and s["pct_no_trim"] == 20.0
    # accurate: |e_V| <= 1e-3 and no chattering -> only run 0
    assert s["pct_accurate_velocity"] == 20.0 and s["pct_chattering"] == 20.0
    # quantiles over the 3 ok runs, numpy's linear rule: p50 of |e_h| = {0, 2, 4} -> 2
    assert s["abs_e_h_final"]["p50"] == 2.0
    assert s["max_abs_e_h_after_20s"]["p5"] == pytest.approx(10.0 + 0.05 * 2)
