"""Benchmark the compiled engine (8bc5fc7) against the previous one (fbc0391), side by side.

Two checkouts on one machine in one sitting: the new one (``--main``, CasADi
trace of the python-control loop + CasADi CVODES; ``compiled`` with and
without :func:`hfvctl.sim.integrate.prefer_jit`, and ``interconnect``) and the
old one (``--base``, ``fast`` = numba fused RHS + scikit-sundae CVODE-Adams,
and ``interconnect``). Every measurement runs in a child process of this
script with ``PYTHONPATH`` set to its checkout (``python -P``, working
directory a temporary folder, so neither the script's folder nor the working
directory can shadow it; each child checks ``hfvctl.__file__``). A child
does one warm-up run per scenario, then N timed runs of
:func:`hfvctl.sim.scenarios.run` (``time.perf_counter`` around the whole call)
and prints JSON. Children are repeated in rounds, old and new interleaved
(A B A B ...), and the medians are over all timed runs of all rounds.

Rows (all 200 s, preset ``tuned``):

1. hysteresis AATC: new JIT, new no-JIT, old fast, new and old interconnect;
2. the six comparison runs (ideal, deadzone, hysteresis x AATC, CATC):
   new JIT, new no-JIT, old fast, per run and in total;
3. notebook 05's PI back-stepping block (:func:`pi_backstepping`, a copy of
   the notebook's cell with ``np.maximum(V, 1.0)``) on hysteresis: new JIT,
   new no-JIT, new interconnect, old interconnect;
4. LQR on hysteresis: new JIT, new no-JIT, new interconnect, old ``fast``
   (which routes LQR to interconnect);
5. whole processes: ``python -m hfvctl.cli simulate --case hysteresis
   --t-final 200 --no-figures`` cold (old: empty ``NUMBA_CACHE_DIR``) and
   warm for both checkouts, interpreter / ``import control`` /
   ``import hfvctl.sim.scenarios`` times, and the phases of a warm new process.

Interconnect children warm up on a 10 s horizon (nothing is compiled on
that path) and time one 200 s run. Agreement: relative differences of
e_V(200), e_h(200) and max |e_h| over t >= 20 s of every full-horizon new
compiled run against old fast (old interconnect where the old checkout has
no fast path) and against new interconnect.

Run it from the new checkout (about 21 min on 2 busy cores; a third round of
the cheap children runs only if it fits in ``--budget-min``). The new engine
is imported from ``--new-root`` (default: the checkout itself); a snapshot
keeps edits made in the working tree during the run out of it, and
``--also-new`` times a second snapshot on row 1 (here: the commit that
introduced the engine)::

    cd /work/main && rm -rf /tmp/hfvctl_new_HEAD /tmp/hfvctl_8bc5fc7 \
      && mkdir /tmp/hfvctl_new_HEAD /tmp/hfvctl_8bc5fc7 \
      && git archive HEAD hfvctl | tar -x -C /tmp/hfvctl_new_HEAD \
      && git archive 8bc5fc7 hfvctl | tar -x -C /tmp/hfvctl_8bc5fc7 \
      && nice -n 5 python analysis/bench_engine.py --base /work/base \
         --new-root /tmp/hfvctl_new_HEAD --also-new /tmp/hfvctl_8bc5fc7 --also-label at8bc5fc7

Every child records a hash of the hfvctl sources it imported; the run is
flagged (``source_check``) if they differ or change before the end.

Writes ``analysis/results/bench_engine.json`` (atomically, also after each
child with ``"complete": false``) and prints a table.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

T_FINAL = 200.0
IC_WARMUP_T = 10.0
MARK = "@@BENCH_JSON@@"
SIX = tuple(f"{case}:{ctrl}" for case in ("ideal", "deadzone", "hysteresis")
            for ctrl in ("aatc", "catc"))
NOTEBOOK = Path("notebooks") / "05_your_own_controller.ipynb"
NOTE_BLOCK = ("pi_backstepping in this script is a copy of notebook 05's factory cell with "
              "np.maximum(V, 1.0) as chi_gamma's denominator: at commit 8bc5fc7 the cell used "
              "builtin max(V, 1.0), which does not trace (see at_8bc5fc7 / HEAD / working_tree "
              "for what the notebook says at the time of this run); the cell's imports (control, "
              "numpy, gain_signs) moved into the factory so that this script's module level "
              "imports only the standard library")


# ----------------------------------------------------------------------------- the user block

def pi_backstepping(design_params, trim, k_V=1.0, k_iV=0.05, k_h=0.2, k_ih=0.01,
                    k_gamma=5.0, k_theta=2.0, k_Q=15.0):
    import control as ct
    import numpy as np

    from hfvctl.blocks.controllers import gain_signs

    signs = gain_signs(trim)                 # n_V = +1, n_gamma = +1, n_Q = -1 here
    Phi_ff, de_ff, alpha_ff = trim.inputs[0], trim.inputs[1], trim.alpha

    def commands(x, u):
        V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot = u
        e_V, e_h = V - V_ref, h - h_ref
        Phi = Phi_ff - signs.n_V * (k_V * e_V + k_iV * x[0])
        chi_gamma = (h_ref_dot - k_h * e_h - k_ih * x[1]) / np.maximum(V, 1.0)
        chi_theta = alpha_ff - signs.n_gamma * k_gamma * (gamma - chi_gamma)
        chi_Q = -k_theta * (theta - chi_theta)
        de = de_ff - signs.n_Q * k_Q * (Q - chi_Q)
        return np.array([Phi, de]), (e_V, e_h)

    return ct.nlsys(
        lambda t, x, u, p: np.array(commands(x, u)[1]),
        lambda t, x, u, p: commands(x, u)[0],
        states=["I_V", "I_h"], name="pi_backstepping",
        inputs=["V", "h", "gamma", "theta", "Q", "V_ref", "h_ref", "h_ref_dot"],
        outputs=["Phi_cmd", "delta_e_cmd"])


def _notebook_block(main: Path) -> dict:
    """What notebook 05's factory cell says now (and at HEAD), compared with the copy above."""
    out: dict = {"note": NOTE_BLOCK}

    def cell_of(text: str) -> str | None:
        nb = json.loads(text)
        for c in nb["cells"]:
            src = "".join(c["source"])
            if c["cell_type"] == "code" and "def pi_backstepping" in src:
                return src
        return None

    def describe(src: str | None) -> dict:
        if src is None:
            return {"found": False}
        return {"found": True, "sha256": hashlib.sha256(src.encode()).hexdigest(),
                "uses_builtin_max": "max(V, 1.0)" in src.replace("np.maximum(V, 1.0)", ""),
                "uses_np_maximum": "np.maximum(V, 1.0)" in src}

    try:
        path = main / NOTEBOOK
        now = cell_of(path.read_text())
        out["working_tree"] = {**describe(now), "mtime": time.ctime(path.stat().st_mtime)}
        head = subprocess.run(["git", "-C", str(main), "show", f"HEAD:{NOTEBOOK.as_posix()}"],
                              capture_output=True, text=True, timeout=30)
        out["HEAD"] = describe(cell_of(head.stdout)) if head.returncode == 0 else {
            "error": head.stderr.strip()}
        old = subprocess.run(["git", "-C", str(main), "show", f"8bc5fc7:{NOTEBOOK.as_posix()}"],
                             capture_output=True, text=True, timeout=30)
        out["at_8bc5fc7"] = describe(cell_of(old.stdout)) if old.returncode == 0 else {
            "error": old.stderr.strip()}
        out["replacement_needed_now"] = bool(out["working_tree"].get("uses_builtin_max"))
        if now is not None:
            import inspect

            mine = inspect.getsource(pi_backstepping)
            strip = ("import control as ct", "import numpy as np",
                     "from hfvctl.blocks.controllers import gain_signs")
            norm = [ln.strip() for ln in mine.splitlines()
                    if ln.strip() and ln.strip() not in strip]
            theirs = [ln.strip() for ln in now.replace("max(V, 1.0)", "np.maximum(V, 1.0)")
                      .replace("np.np.maximum", "np.maximum").splitlines() if ln.strip()]
            out["copy_matches_working_tree_after_replacement"] = norm == theirs
    except (OSError, ValueError, KeyError, subprocess.SubprocessError) as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


# ----------------------------------------------------------------------------- children

def _jsonable(o):
    if hasattr(o, "item"):
        return o.item()
    return str(o)


def _tree_hash(root: Path) -> str:
    """sha256 over the hfvctl package's .py files under ``root`` (paths and contents)."""
    h = hashlib.sha256()
    for f in sorted((Path(root) / "hfvctl").rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _git_tree_hash(repo: Path, rev: str) -> str | None:
    """:func:`_tree_hash` of the hfvctl package at commit ``rev`` of ``repo`` (read-only)."""
    import io
    import tarfile

    r = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", rev, "hfvctl"],
                       capture_output=True, timeout=60)
    if r.returncode != 0:
        return None
    h = hashlib.sha256()
    with tarfile.open(fileobj=io.BytesIO(r.stdout)) as tf:
        members = sorted((m for m in tf.getmembers() if m.isfile() and m.name.endswith(".py")),
                         key=lambda m: m.name)
        for m in members:
            h.update(m.name.encode() + b"\0" + tf.extractfile(m).read() + b"\0")
    return h.hexdigest()


def _max_abs_diff(values: list, ref) -> float | None:
    """max |v - ref| over ``values`` (``None`` where a value is missing)."""
    if ref is None or any(v is None for v in values):
        return None
    return max(abs(v - ref) for v in values)


def _emit(obj: dict) -> None:
    print(MARK + json.dumps(obj, default=_jsonable), flush=True)


def _figures(r) -> dict:
    import numpy as np

    t = np.asarray(r.t, float)
    out = {"status": r.status, "backend": r.backend, "t_end": float(t[-1]) if t.size else None,
           "integration_s": float(r.solver_stats.get("wall_time_s", float("nan")))}
    if t.size:
        eh = np.asarray(r["e_h"], float)
        sel = t >= 20.0
        out.update(e_V=float(r["e_V"][-1]), e_h=float(eh[-1]),
                   max_abs_e_h_after_20=float(np.max(np.abs(eh[sel]))) if sel.any() else None)
    return out


def _check_root(expect: str) -> str:
    import hfvctl

    root = str(Path(hfvctl.__file__).resolve().parent.parent)
    if root != str(Path(expect).resolve()):
        raise SystemExit(f"child imported hfvctl from {root}, expected {expect}")
    return hfvctl.__file__


def _child_run(a) -> None:
    import warnings

    t0 = time.perf_counter()
    load0 = os.getloadavg()
    from hfvctl.sim.scenarios import Scenario, run
    import_s = time.perf_counter() - t0
    out: dict = {"mode": a.tag, "hfvctl": _check_root(a.expect_root), "import_s": import_s,
                 "hfvctl_sha256": _tree_hash(Path(a.expect_root)),
                 "backend_requested": a.backend, "jit": a.jit, "warmup": {}, "runs": {},
                 "solver_stats": {}, "warnings": [], "structure_key_is_none": {}}
    if a.jit:
        from hfvctl.sim.integrate import prefer_jit

        prefer_jit(True)
    scen = {}
    for item in a.cases.split(","):
        case, ctrl = item.split(":")
        c = pi_backstepping if ctrl == "nb05" else ctrl
        scen[item] = Scenario(case=case, controller=c, preset="tuned", t_final=a.t_final)
    seen: set = set()

    def one(sc):
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            t = time.perf_counter()
            r = run(sc, backend=a.backend)
            wall = time.perf_counter() - t
        for m in w:
            text = f"{m.category.__name__}: {str(m.message)[:300]}"
            if text not in seen:
                seen.add(text)
                out["warnings"].append(text)
        return r, {"wall_s": wall, **_figures(r)}

    for label, sc in scen.items():
        wsc = sc.replace(t_final=a.warmup_t) if a.warmup_t else sc
        _, fig = one(wsc)
        out["warmup"][label] = {**fig, "t_final": wsc.t_final}
        out["runs"][label] = []
        if a.backend == "compiled":
            from hfvctl.sim.tracing import structure_key

            out["structure_key_is_none"][label] = structure_key(sc.closed_loop().build()) is None
    for _ in range(a.runs):
        for label, sc in scen.items():
            r, fig = one(sc)
            out["runs"][label].append(fig)
            out["solver_stats"][label] = dict(r.solver_stats)
    out["child_s"] = time.perf_counter() - t0
    out["loadavg"] = [load0, os.getloadavg()]
    _emit(out)


def _timed(acc: dict, name: str, fn):
    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - t
            acc[name + "#calls"] = acc.get(name + "#calls", 0) + 1
    return wrapper


def _child_phases(a) -> None:
    """A warm new process doing what ``hfvctl simulate`` does, its phases timed."""
    t0 = time.perf_counter()
    imports = {}
    for mod in ("control", "hfvctl.sim.scenarios", "casadi", "hfvctl.cli.main"):
        t = time.perf_counter()
        __import__(mod)
        imports[mod] = time.perf_counter() - t
    root = _check_root(a.expect_root)
    import hfvctl.cli.commands.simulate as cli_sim
    import hfvctl.cli.main as cli
    import hfvctl.loop.closedloop as cl
    import hfvctl.model.trim as trim_mod
    import hfvctl.sim.integrate as ig
    import hfvctl.sim.scenario_file as sf
    import hfvctl.sim.scenarios as sm
    import hfvctl.sim.tracing as tr

    try:  # the engine entry; a checkout from before it ran these steps in scenarios
        import hfvctl.sim.engine as en
        engine = ((en, "trace", "tracing.trace"), (en, "compare", "tracing.verify"),
                  (en, "integrate", "integrate"),
                  (en, "_mapped_outputs", "output_function_build"))
    except ImportError:
        engine = ((tr, "trace", "tracing.trace"), (tr, "verify", "tracing.verify"),
                  (sm, "integrate", "integrate"),
                  (sm, "_mapped_outputs", "output_function_build"))
    acc: dict = {}
    for owner, name, label in ((trim_mod, "trim_cruise", "trim"),
                               (cl.ClosedLoopSpec, "build", "ClosedLoopSpec.build"),
                               *engine,
                               (ig, "_build_integrator", "integrator_build"),
                               (sm, "_package", "outputs_and_package"),
                               (sm, "run", "run"), (cli_sim, "_scenario", "cli_scenario"),
                               (cli_sim, "_write_run", "write_csv_metrics"),
                               (sf, "save_scenario", "write_scenario_toml")):
        setattr(owner, name, _timed(acc, label, getattr(owner, name)))
    phases = []
    argv = ["simulate", "--case", "hysteresis", "--t-final", str(a.t_final), "--no-figures",
            "--out", a.out]
    t = time.perf_counter()
    rc = cli.main(argv)
    phases.append({"what": "first run: hfvctl.cli.main.main(simulate ...)", "rc": rc,
                   "total_s": time.perf_counter() - t, **acc})
    acc.clear()
    t = time.perf_counter()
    r = sm.run(sm.Scenario(case="hysteresis", t_final=a.t_final))
    phases.append({"what": "second run: scenarios.run in the same process",
                   "total_s": time.perf_counter() - t, **acc, **_figures(r)})
    for p in phases:
        p["integration_only_s"] = p.get("integrate", 0.0) - p.get("integrator_build", 0.0)
        inside = ("trim", "ClosedLoopSpec.build", "tracing.trace", "tracing.verify",
                  "integrate", "outputs_and_package")
        p["run_other_s"] = p.get("run", 0.0) - sum(p.get(k, 0.0) for k in inside)
    _emit({"mode": "phases", "hfvctl": root, "imports_s": imports, "phases": phases,
           "hfvctl_sha256": _tree_hash(Path(a.expect_root)),
           "solver_stats": dict(r.solver_stats), "child_s": time.perf_counter() - t0,
           "note": "casadi imported up front (a real CLI process imports it inside its first "
                   "tracing.trace); integrate includes integrator_build; outputs_and_package "
                   "includes output_function_build"})


# ----------------------------------------------------------------------------- parent

class Bench:
    def __init__(self, args):
        self.a = args
        self.start = time.perf_counter()
        self.tmp = Path(tempfile.mkdtemp(prefix="bench_engine_"))
        self.numba_dir = self.tmp / "numba_cache_old"
        self.numba_dir.mkdir()
        # children run a copy, so that edits to this file during the run cannot reach them
        self.script = str(self.tmp / "bench_engine_child.py")
        shutil.copy2(Path(__file__).resolve(), self.script)
        self.new = args.new_root
        self.failures: list = []
        self.children: list = []
        self.data: dict = {}

    def env(self, root: Path) -> dict:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(root)
        env.pop("NUMBA_CACHE_DIR", None)
        if root == self.a.base:
            env["NUMBA_CACHE_DIR"] = str(self.numba_dir)
        return env

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def proc(self, cmd: list, root: Path | None, env: dict | None = None,
             timeout: float = 600) -> dict:
        """Run a process in the temporary folder; its wall time, rc, output tails."""
        env = env if env is not None else (self.env(root) if root else dict(os.environ))
        if root is None:
            env.pop("PYTHONPATH", None)
        t = time.perf_counter()
        try:
            p = subprocess.run(cmd, cwd=self.tmp, env=env, capture_output=True, text=True,
                               timeout=timeout)
            rc, so, se = p.returncode, p.stdout, p.stderr
        except subprocess.TimeoutExpired as exc:
            rc, so, se = "timeout", exc.stdout or "", exc.stderr or ""
            so = so.decode() if isinstance(so, bytes) else so
            se = se.decode() if isinstance(se, bytes) else se
        return {"wall_s": time.perf_counter() - t, "rc": rc, "stdout": so, "stderr": se}

    def child(self, key: tuple, root: Path, extra: list, timeout: float = 600) -> dict | None:
        cmd = [sys.executable, "-P", self.script, "--child", "run", "--tag", "/".join(key),
               "--expect-root", str(root), "--t-final", str(self.a.t_final)] + extra
        res = self.proc(cmd, root, timeout=timeout)
        found = [ln for ln in res["stdout"].splitlines() if ln.startswith(MARK)]
        print(f"[{self.elapsed():7.1f} s] {'/'.join(key):<38} {res['wall_s']:6.1f} s "
              f"rc={res['rc']}", file=sys.stderr, flush=True)
        if res["rc"] != 0 or not found:
            self.failures.append({"child": "/".join(key), "rc": res["rc"],
                                  "stderr_tail": res["stderr"][-2000:]})
            return None
        out = json.loads(found[-1][len(MARK):])
        out["process_wall_s"] = res["wall_s"]
        return out

    # --------------------------------------------------------------- rows 1-4

    def plan(self) -> list:
        """(row, mode, checkout, child args, cheap) in round order: old and new alternate."""
        m, b, q = self.new, self.a.base, self.a.quick
        n5, n3 = ("1", "1") if q else ("5", "3")
        wu = ["--warmup-t", str(IC_WARMUP_T)]
        hy, nb, lq = "hysteresis:aatc", "hysteresis:nb05", "hysteresis:lqr"
        comp = ["--backend", "compiled"]
        return [
            ("hysteresis_aatc", "new_jit", m, comp + ["--jit", "--cases", hy, "--runs", n5], 1),
            ("hysteresis_aatc", "old_fast", b, ["--backend", "fast", "--cases", hy, "--runs", n5],
             1),
            ("hysteresis_aatc", "new_nojit", m, comp + ["--cases", hy, "--runs", n5], 1),
            *(((("hysteresis_aatc", f"{self.a.also_label}_nojit", self.a.also_new,
                 comp + ["--cases", hy, "--runs", n5], 1),
                ("hysteresis_aatc", f"{self.a.also_label}_jit", self.a.also_new,
                 comp + ["--jit", "--cases", hy, "--runs", n5], 1))) if self.a.also_new else ()),
            ("hysteresis_aatc", "old_interconnect", b,
             ["--backend", "interconnect", "--cases", hy, "--runs", "1"] + wu, 0),
            ("hysteresis_aatc", "new_interconnect", m,
             ["--backend", "interconnect", "--cases", hy, "--runs", "1"] + wu, 0),
            ("six_runs", "old_fast", b, ["--backend", "fast", "--cases", ",".join(SIX),
                                         "--runs", n3], 1),
            ("six_runs", "new_nojit", m, comp + ["--cases", ",".join(SIX), "--runs", n3], 1),
            ("six_runs", "new_jit", m, comp + ["--jit", "--cases", ",".join(SIX), "--runs", n3],
             1),
            ("user_block_nb05", "old_interconnect", b,
             ["--backend", "interconnect", "--cases", nb, "--runs", "1"] + wu, 0),
            ("user_block_nb05", "new_jit", m, comp + ["--jit", "--cases", nb, "--runs", n5], 1),
            ("user_block_nb05", "new_interconnect", m,
             ["--backend", "interconnect", "--cases", nb, "--runs", "1"] + wu, 0),
            ("user_block_nb05", "new_nojit", m, comp + ["--cases", nb, "--runs", n5], 1),
            ("lqr", "old_fast", b, ["--backend", "fast", "--cases", lq, "--runs", "1"] + wu, 0),
            ("lqr", "new_jit", m, comp + ["--jit", "--cases", lq, "--runs", n5], 1),
            ("lqr", "new_interconnect", m,
             ["--backend", "interconnect", "--cases", lq, "--runs", "1"] + wu, 0),
            ("lqr", "new_nojit", m, comp + ["--cases", lq, "--runs", n5], 1),
        ]

    def rows(self) -> None:
        plan = self.plan()
        done = self.data.setdefault("children", {})
        took: dict = {}
        rounds = 1 if self.a.quick else self.a.rounds
        for rnd in range(rounds + 1):
            last = rnd == rounds  # the extra round: cheap children only, if it fits
            if last and self.a.quick:
                break
            todo = [p for p in plan if p[4]] if last else plan
            if last:
                need = sum(took.get((p[0], p[1]), 60.0) for p in todo)
                left = self.a.budget_min * 60 - self.elapsed()
                if need > left:
                    self.data["extra_round"] = (f"skipped: needs ~{need:.0f} s, "
                                                f"{left:.0f} s left of the budget")
                    break
                self.data["extra_round"] = f"ran (cheap children only, ~{need:.0f} s)"
            for row, mode, root, extra, _cheap in todo:
                key = (row, mode, f"r{rnd}")
                left = self.a.budget_min * 60 - self.elapsed()
                if rnd and took.get((row, mode), 60.0) > left:  # round 1 always runs whole
                    self.failures.append({"child": "/".join(key), "rc": "skipped",
                                          "stderr_tail": f"not run: {left:.0f} s left of the "
                                                         f"--budget-min {self.a.budget_min:g}"})
                    continue
                out = self.child(key, root, extra)
                took[(row, mode)] = out["process_wall_s"] if out else 60.0
                done.setdefault(f"{row}/{mode}", []).append(out)
                self.save(complete=False)

    # --------------------------------------------------------------- row 5

    def processes(self) -> None:
        d = self.data.setdefault("processes", {})
        m, b = self.new, self.a.base

        def cli(root: Path, tag: str) -> dict:
            outdir = self.tmp / f"cli_{tag}"
            cmd = [sys.executable, "-P", "-m", "hfvctl.cli", "simulate", "--case", "hysteresis",
                   "--t-final", str(self.a.t_final), "--no-figures", "--out", str(outdir)]
            r = self.proc(cmd, root)
            line = [ln for ln in r["stdout"].splitlines() if "wall" in ln]
            print(f"[{self.elapsed():7.1f} s] cli {tag:<33} {r['wall_s']:6.1f} s rc={r['rc']}",
                  file=sys.stderr, flush=True)
            if r["rc"] != 0:
                self.failures.append({"child": f"cli/{tag}", "rc": r["rc"],
                                      "stderr_tail": r["stderr"][-2000:]})
            return {"wall_s": r["wall_s"], "rc": r["rc"], "summary": line[-1] if line else None}

        d["command"] = ("python -P -m hfvctl.cli simulate --case hysteresis --t-final "
                        f"{self.a.t_final:g} --no-figures --out DIR (cwd: a temporary folder)")
        d["cold"] = {"new": cli(m, "new_cold"), "old": cli(b, "old_cold_empty_numba_cache")}
        d["cold"]["old"]["numba_cache_files_after"] = sum(1 for _ in self.numba_dir.rglob("*"))
        d["warm"] = {"new": [], "old": []}
        for i in range(3):
            d["warm"]["new"].append(cli(m, f"new_warm{i}"))
            d["warm"]["old"].append(cli(b, f"old_warm{i}"))
        self.save(complete=False)
        imp = d.setdefault("imports", {"python -c pass": [], "python -c 'import control'": [],
                                       "new: import hfvctl.sim.scenarios": [],
                                       "old: import hfvctl.sim.scenarios": []})
        for _ in range(3):
            imp["python -c pass"].append(self.proc([sys.executable, "-P", "-c", "pass"],
                                                   None)["wall_s"])
            imp["python -c 'import control'"].append(
                self.proc([sys.executable, "-P", "-c", "import control"], None)["wall_s"])
            for tag, root in (("new", m), ("old", b)):
                code = ("import hfvctl.sim.scenarios, hfvctl, sys; "
                        f"sys.exit(0 if hfvctl.__file__.startswith({str(root)!r}) else 3)")
                r = self.proc([sys.executable, "-P", "-c", code], root)
                if r["rc"] != 0:
                    self.failures.append({"child": f"import/{tag}", "rc": r["rc"],
                                          "stderr_tail": r["stderr"][-2000:]})
                imp[f"{tag}: import hfvctl.sim.scenarios"].append(r["wall_s"])
        d["phases_new"] = []
        for i in range(2):
            cmd = [sys.executable, "-P", self.script, "--child", "phases", "--expect-root",
                   str(m), "--t-final", str(self.a.t_final), "--out",
                   str(self.tmp / f"phases{i}")]
            r = self.proc(cmd, m)
            found = [ln for ln in r["stdout"].splitlines() if ln.startswith(MARK)]
            print(f"[{self.elapsed():7.1f} s] phases {i:<30} {r['wall_s']:6.1f} s "
                  f"rc={r['rc']}", file=sys.stderr, flush=True)
            if r["rc"] != 0 or not found:
                self.failures.append({"child": f"phases{i}", "rc": r["rc"],
                                      "stderr_tail": r["stderr"][-2000:]})
                continue
            out = json.loads(found[-1][len(MARK):])
            out["process_wall_s"] = r["wall_s"]
            d["phases_new"].append(out)
        self.save(complete=False)

    # --------------------------------------------------------------- summary

    def save(self, complete: bool) -> None:
        self.data["complete"] = complete
        self.data["failures"] = self.failures
        self.data["elapsed_s"] = self.elapsed()
        self.a.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.a.out.with_name(self.a.out.name + ".tmp")
        tmp.write_text(json.dumps(self.data, indent=1, default=_jsonable) + "\n")
        os.replace(tmp, self.a.out)

    def meta(self) -> None:
        def git(root: Path, *args) -> str:
            r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                               timeout=30)
            return r.stdout.strip()

        vers = {}
        for pkg in ("control", "casadi", "numba", "scikit-sundae", "numpy", "scipy"):
            try:
                vers[pkg] = metadata.version(pkg)
            except metadata.PackageNotFoundError:
                vers[pkg] = None
        self.data["meta"] = {
            "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "python": platform.python_version(),
            "platform": platform.platform(), "cpus": os.cpu_count(), "niceness": os.nice(0),
            "loadavg_start": os.getloadavg(), "packages": vers, "gcc": shutil.which("gcc"),
            "main": {"path": str(self.a.main),
                     "commit": git(self.a.main, "rev-parse", "HEAD"),
                     "dirty": git(self.a.main, "status", "--porcelain").splitlines()},
            "new": self.describe_root(self.new),
            "old": {**self.describe_root(self.a.base),
                    "commit": git(self.a.base, "rev-parse", "HEAD"),
                    "dirty": git(self.a.base, "status", "--porcelain").splitlines()},
            "t_final": self.a.t_final, "rounds": self.a.rounds, "quick": self.a.quick,
            "command": "cd /work/main && nice -n 5 python analysis/bench_engine.py "
                       + " ".join(sys.argv[1:]),
            "method": "each child: warm-up run per scenario, then N timed runs of "
                      "hfvctl.sim.scenarios.run (perf_counter around the call); medians over all "
                      "timed runs of all rounds; interconnect children warm up on a "
                      f"{IC_WARMUP_T:g} s horizon and time 1 run",
        }
        if self.a.also_new:
            self.data["meta"]["also_new"] = {"label": self.a.also_label,
                                             **self.describe_root(self.a.also_new)}
        self.data["user_block"] = _notebook_block(self.a.main)

    def describe_root(self, root: Path) -> dict:
        """Path and source hash of a checkout, and which commits of --main have that source."""
        out = {"path": str(root), "hfvctl_sha256": _tree_hash(root)}
        revs = {"HEAD": "HEAD", "8bc5fc7": "8bc5fc7", "fbc0391": "fbc0391"}
        out["hfvctl_source_equals"] = [name for name, rev in revs.items()
                                       if _git_tree_hash(self.a.main, rev) == out["hfvctl_sha256"]]
        return out

    def check_sources(self) -> None:
        """Every child of a checkout imported the same source, and it is unchanged at the end."""
        seen: dict = {}
        for outs in self.data.get("children", {}).values():
            for o in outs:
                if o:
                    seen.setdefault(o["hfvctl"], set()).add(o["hfvctl_sha256"])
        for p in self.data.get("processes", {}).get("phases_new", []):
            seen.setdefault(p["hfvctl"], set()).add(p["hfvctl_sha256"])
        ends = {str(r): _tree_hash(r) for r in {self.new, self.a.base, self.a.also_new} if r}
        self.data["source_check"] = {
            "child_hashes": {k: sorted(v) for k, v in seen.items()}, "end_hashes": ends,
            "consistent": all(len(v) == 1 for v in seen.values())
            and ends[str(self.new)] == self.data["meta"]["new"]["hfvctl_sha256"]
            and ends[str(self.a.base)] == self.data["meta"]["old"]["hfvctl_sha256"]}
        if not self.data["source_check"]["consistent"]:
            self.failures.append({"child": "source_check", "rc": "changed",
                                  "stderr_tail": "hfvctl sources changed during the run"})

    def summarize(self) -> None:
        ch = self.data.get("children", {})

        def runs(row: str, mode: str, label: str) -> list:
            return [r for out in ch.get(f"{row}/{mode}", []) if out
                    for r in out["runs"].get(label, [])]

        def warmups(row: str, mode: str, label: str) -> list:
            return [out["warmup"][label] for out in ch.get(f"{row}/{mode}", []) if out
                    and label in out["warmup"]]

        def med(row, mode, label):
            w = [r["wall_s"] for r in runs(row, mode, label)]
            return statistics.median(w) if w else None

        def ratio(x, y):
            return x / y if x is not None and y else None

        modes = ("new_jit", "new_nojit", "old_fast", "new_interconnect", "old_interconnect")
        if self.a.also_new:
            modes += (f"{self.a.also_label}_jit", f"{self.a.also_label}_nojit")
        table = {}
        for row, label in (("hysteresis_aatc", "hysteresis:aatc"),
                           ("user_block_nb05", "hysteresis:nb05"), ("lqr", "hysteresis:lqr")):
            e = {m_: med(row, m_, label) for m_ in modes}
            e["n_timed"] = {m_: len(runs(row, m_, label)) for m_ in modes}
            e["backend_ran"] = {m_: sorted({r["backend"] for r in runs(row, m_, label)})
                                for m_ in modes}
            old = e["old_fast"] if e["old_fast"] is not None else e["old_interconnect"]
            e["old_reference"] = "old_fast" if e["old_fast"] is not None else "old_interconnect"
            e["ratio_new_jit_over_old"] = ratio(e["new_jit"], old)
            e["ratio_new_nojit_over_old"] = ratio(e["new_nojit"], old)
            e["ratio_new_jit_over_new_interconnect"] = ratio(e["new_jit"], e["new_interconnect"])
            e["ratio_new_nojit_over_new_interconnect"] = ratio(e["new_nojit"],
                                                               e["new_interconnect"])
            e["ratio_old_fast_over_old_interconnect"] = ratio(e["old_fast"],
                                                              e["old_interconnect"])
            e["outside_integration_s_median"] = {
                m_: (statistics.median([r["wall_s"] - r["integration_s"]
                                        for r in runs(row, m_, label)])
                     if runs(row, m_, label) else None) for m_ in modes}
            e["integration_s_median"] = {
                m_: (statistics.median([r["integration_s"] for r in runs(row, m_, label)])
                     if runs(row, m_, label) else None) for m_ in modes}
            table[row] = e
        six = {}
        for label in SIX:
            six[label] = {m_: med("six_runs", m_, label) for m_ in ("new_jit", "new_nojit",
                                                                    "old_fast")}
            six[label]["ratio_new_jit_over_old_fast"] = ratio(six[label]["new_jit"],
                                                              six[label]["old_fast"])
            six[label]["ratio_new_nojit_over_old_fast"] = ratio(six[label]["new_nojit"],
                                                                six[label]["old_fast"])
        tot = {}
        for m_ in ("new_jit", "new_nojit", "old_fast"):
            vals = [six[label][m_] for label in SIX]
            tot[m_] = sum(vals) if all(v is not None for v in vals) else None
        tot["ratio_new_jit_over_old_fast"] = ratio(tot["new_jit"], tot["old_fast"])
        tot["ratio_new_nojit_over_old_fast"] = ratio(tot["new_nojit"], tot["old_fast"])
        six["total_of_six"] = tot
        table["six_runs"] = six
        self.data["medians_s"] = table

        # agreement: every full-horizon new compiled run against the references
        agree = []
        keys = ("e_V", "e_h", "max_abs_e_h_after_20")
        for row, labels in (("hysteresis_aatc", ["hysteresis:aatc"]), ("six_runs", list(SIX)),
                            ("user_block_nb05", ["hysteresis:nb05"]),
                            ("lqr", ["hysteresis:lqr"])):
            for label in labels:
                refs = {}
                for ref in ("old_fast", "old_interconnect", "new_interconnect"):
                    rr = [r for r in runs(row, ref, label) if r.get("e_V") is not None]
                    if rr:
                        spread = {k: _max_abs_diff([r[k] for r in rr], rr[0][k]) for k in keys}
                        refs[ref] = (rr[0], spread, len(rr))
                for mode in modes:
                    if mode.endswith("interconnect") or mode == "old_fast":
                        continue
                    news = [r for r in runs(row, mode, label) + warmups(row, mode, label)
                            if r.get("e_V") is not None
                            and abs((r.get("t_end") or 0.0) - self.a.t_final) < 1e-9]
                    if not news:
                        continue
                    for ref, (r0, spread, nref) in refs.items():
                        rel = {k: [abs(n[k] - r0[k]) / abs(r0[k])
                                   if r0[k] and n[k] is not None else None
                                   for n in news] for k in keys}
                        agree.append({
                            "row": row, "scenario": label, "new": mode, "reference": ref,
                            "n_new_runs": len(news), "n_reference_runs": nref,
                            "reference_values": {k: r0[k] for k in keys},
                            "new_values_first": {k: news[0][k] for k in keys},
                            "max_rel_diff": {k: max((v for v in rel[k] if v is not None),
                                                    default=None) for k in keys},
                            "new_spread_abs": {k: _max_abs_diff([n[k] for n in news],
                                                                news[0][k]) for k in keys},
                            "reference_spread_abs": spread,
                            "status": sorted({n["status"] for n in news}),
                            "reference_status": r0["status"]})
        self.data["agreement"] = agree

        d = self.data.get("processes", {})
        if d:
            cw = {"cold_new_s": d["cold"]["new"]["wall_s"],
                  "cold_old_s": d["cold"]["old"]["wall_s"],
                  "warm_new_median_s": statistics.median(x["wall_s"] for x in d["warm"]["new"]),
                  "warm_old_median_s": statistics.median(x["wall_s"] for x in d["warm"]["old"])}
            cw["imports_median_s"] = {k: statistics.median(v) for k, v in d["imports"].items()
                                      if v}
            if d.get("phases_new"):
                ph = {}
                for k in d["phases_new"][0]["imports_s"]:
                    ph[f"import {k}"] = statistics.median(p["imports_s"][k]
                                                          for p in d["phases_new"])
                for i, name in enumerate(("first", "second")):
                    for k, v in d["phases_new"][0]["phases"][i].items():
                        if isinstance(v, float) and "#" not in k and k not in (
                                "e_V", "e_h", "max_abs_e_h_after_20", "t_end"):
                            vals = [p["phases"][i].get(k) for p in d["phases_new"]]
                            vals = [x for x in vals if isinstance(x, float)]
                            ph[f"{name} run: {k}"] = statistics.median(vals)
                ph["phase child process wall"] = statistics.median(
                    p["process_wall_s"] for p in d["phases_new"])
                cw["phases_new_median_s"] = ph
            self.data["cold_warm"] = cw

    def print_table(self) -> None:
        t = self.data["medians_s"]

        def f(x, w=8, p=2):
            return f"{x:>{w}.{p}f}" if isinstance(x, float) else f"{'n/a':>{w}}"

        def r(x):
            return f"{x:>7.3f}" if isinstance(x, float) else f"{'n/a':>7}"

        def ratio_(x, y):
            return x / y if x is not None and y else None

        print("\nmedian wall of run() [s]; ratios: JIT/old, noJIT/old, JIT/new-ic, noJIT/new-ic")
        print(f"{'row':<22}{'new-JIT':>8}{'new':>8}{'old-fast':>9}{'new-ic':>8}{'old-ic':>8}"
              f"{'J/old':>7}{'N/old':>7}{'J/nic':>7}{'N/nic':>7}")
        for row in ("hysteresis_aatc", "user_block_nb05", "lqr"):
            e = t[row]
            print(f"{row:<22}{f(e['new_jit'])}{f(e['new_nojit'])}{f(e['old_fast'], 9)}"
                  f"{f(e['new_interconnect'])}{f(e['old_interconnect'])}"
                  f"{r(e['ratio_new_jit_over_old'])}{r(e['ratio_new_nojit_over_old'])}"
                  f"{r(e['ratio_new_jit_over_new_interconnect'])}"
                  f"{r(e['ratio_new_nojit_over_new_interconnect'])}")
        if self.a.also_new:
            e, lab = t["hysteresis_aatc"], self.a.also_label
            print(f"{'  at ' + lab:<22}{f(e[lab + '_jit'])}{f(e[lab + '_nojit'])}"
                  f"{f(e['old_fast'], 9)}{f(e['new_interconnect'])}{'':>8}"
                  f"{r(ratio_(e[lab + '_jit'], e['old_fast']))}"
                  f"{r(ratio_(e[lab + '_nojit'], e['old_fast']))}")
        for label, e in t["six_runs"].items():
            print(f"{'six: ' + label:<22}{f(e['new_jit'])}{f(e['new_nojit'])}"
                  f"{f(e['old_fast'], 9)}{'':>16}{r(e['ratio_new_jit_over_old_fast'])}"
                  f"{r(e['ratio_new_nojit_over_old_fast'])}")
        cw = self.data.get("cold_warm")
        if cw:
            print(f"\nhfvctl simulate process: cold new {cw['cold_new_s']:.1f} s, cold old "
                  f"{cw['cold_old_s']:.1f} s (empty numba cache); warm new "
                  f"{cw['warm_new_median_s']:.1f} s, warm old {cw['warm_old_median_s']:.1f} s")
            for k, v in cw["imports_median_s"].items():
                print(f"  {k:<34}{v:7.2f} s")
            for k, v in cw.get("phases_new_median_s", {}).items():
                print(f"  phases: {k:<40}{v:7.3f} s")
        print("\nagreement (max relative difference over the new runs)")
        for a in self.data["agreement"]:
            m = a["max_rel_diff"]
            print(f"  {a['scenario']:<20}{a['new']:<10} vs {a['reference']:<17}"
                  + "".join(f" {k}={m[k]:.2e}" if m[k] is not None else f" {k}=n/a"
                            for k in m))
        if self.failures:
            print("\nFAILURES:")
            for x in self.failures:
                print(f"  {x['child']}: rc={x['rc']}: {x['stderr_tail'][-300:]}")
        print(f"\nwrote {self.a.out} ({self.elapsed():.0f} s)")


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parents[1]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", choices=("run", "phases"))
    p.add_argument("--tag", default="")
    p.add_argument("--expect-root", default="")
    p.add_argument("--backend", default="compiled")
    p.add_argument("--jit", action="store_true")
    p.add_argument("--cases", default="hysteresis:aatc")
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--warmup-t", type=float, default=0.0)
    p.add_argument("--t-final", type=float, default=T_FINAL)
    p.add_argument("--main", type=Path, default=here, help="new checkout (default: this one)")
    p.add_argument("--base", type=Path, default=Path("/work/base"), help="old checkout")
    p.add_argument("--new-root", type=Path, default=None,
                   help="where the new engine is imported from (default: --main); e.g. a "
                        "`git archive` snapshot, so that edits in the working tree during the "
                        "run cannot mix versions")
    p.add_argument("--also-new", type=Path, default=None,
                   help="another new-engine source tree, timed on row 1 only")
    p.add_argument("--also-label", default="also", help="its label in the results")
    p.add_argument("--out", default=None)
    p.add_argument("--rounds", type=int, default=2, help="rounds of every child (default 2)")
    p.add_argument("--budget-min", type=float, default=23.0,
                   help="after round 1 a child runs only if it fits (the third round, of the "
                        "cheap children, only if all of it fits)")
    p.add_argument("--quick", action="store_true", help="smoke test: 1 round, 1 run each")
    a = p.parse_args(argv)
    if a.child == "run":
        _child_run(a)
        return 0
    if a.child == "phases":
        _child_phases(a)
        return 0
    a.main, a.base = a.main.resolve(), a.base.resolve()
    a.new_root = (a.new_root or a.main).resolve()
    a.also_new = a.also_new.resolve() if a.also_new else None
    a.out = Path(a.out) if a.out else a.main / "analysis" / "results" / "bench_engine.json"
    if os.nice(0) < 5:  # the machine is shared: at least nice 5, children inherit it
        os.nice(5 - os.nice(0))
    b = Bench(a)
    try:
        b.meta()
        b.save(complete=False)
        b.processes()
        b.rows()
        b.data["meta"]["loadavg_end"] = os.getloadavg()
        b.check_sources()
        b.summarize()
        b.save(complete=True)
        b.print_table()
    finally:
        shutil.rmtree(b.tmp, ignore_errors=True)
    return 0 if not b.failures else 1


if __name__ == "__main__":
    sys.exit(main())
