"""Machine code for CasADi functions (``hfvctl.sim.native``) against CasADi's own virtual machine.

The reference is the same CasADi function evaluated by CasADi itself: the compiled
library must give its numbers bit for bit (``-ffp-contract=off`` forbids the fused
multiply-adds that would change the last bit), because a campaign's rows must not
depend on which of the two evaluated a run. The cache is a folder of files: a
library built by one process is loaded by the next without a compiler.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import uuid

import casadi as ca
import control as ct
import numpy as np
import pytest

import hfvctl
from hfvctl.sim import engine, native
from hfvctl.sim.native import CACHE_ENV


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "native"))
    monkeypatch.setattr(native, "_LOADED", {})
    # the engine forgets which structures it has run, so a run here is a first one again
    monkeypatch.setattr(engine, "_OUTPUTS", {})
    return tmp_path / "native"


def _awkward(name="awkward"):
    """Operations whose evaluation order or libm call could differ between the two."""
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    y = ca.vertcat(ca.sin(x[0]) * ca.exp(-p[0] * x[1]) + x[2] * x[1] * p[1],
                   ca.sqrt(x[0] * x[0] + p[1]) / (1.0 + ca.tanh(x[1])),
                   ca.if_else(x[0] > p[0], ca.atan2(x[1], x[2]), ca.fmin(x[0], x[2]) ** 3),
                   ca.fabs(x[2]) ** 0.37 + 1.0 / 3.0 * x[0] - 0.1 * p[0] * p[1] * x[1],
                   ca.log1p(x[0] * x[0]) + ca.erf(x[1]) + ca.fmod(x[2] * 7.0, 1.3))
    return ca.Function(name, [x, p], [y])


def _on_points(fn, n=2000, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(scale=3.0, size=(3, n))
    P = np.vstack([rng.normal(size=n), rng.uniform(0.1, 5.0, size=n)])
    return np.asarray(fn.map(n)(X, P))


def test_the_library_gives_the_virtual_machines_numbers_bit_for_bit(cache):
    f = _awkward()
    g = native.native(f, build=True)
    assert g is not None and g.name() == f.name()
    a, b = _on_points(f), _on_points(g)
    assert np.all(np.isfinite(a))
    assert np.array_equal(a, b)


def test_a_library_built_once_is_loaded_by_another_process_without_a_compiler(cache):
    f = _awkward("shared_fn")
    assert native.native(f, build=False) is None  # nothing on disk yet, and no build asked
    assert not cache.exists() or not list(cache.glob("*.so"))
    assert native.native(f, build=True) is not None
    libs = list(cache.glob("shared_fn_*.so"))
    assert len(libs) == 1 and not list(cache.glob(".build_*"))  # no half-written leftovers
    # a second process, with no C compiler on its path, loads what the first built
    code = textwrap.dedent(f"""
        import casadi as ca, numpy as np, sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_native import _awkward, _on_points
        from hfvctl.sim import native
        g = native.native(_awkward("shared_fn"), build=True)
        assert g is not None, "not loaded"
        np.save(sys.argv[1], _on_points(g))
    """)
    out = cache.parent / "second.npy"
    env = {**os.environ, "CC": "no-such-compiler", "PATH": os.path.dirname(sys.executable)}
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=env, timeout=120)
    assert np.array_equal(np.load(out), _on_points(f))
    assert list(cache.glob("shared_fn_*.so")) == libs


def test_without_a_compiler_there_is_no_library_and_no_error(cache, monkeypatch):
    monkeypatch.setattr(native, "_compiler", lambda: None)
    assert native.native(_awkward("no_cc"), build=True) is None


def test_a_damaged_library_is_not_loaded(cache):
    f = _awkward("damaged")
    assert native.native(f, build=True) is not None
    (lib,) = cache.glob("damaged_*.so")
    # a new file under the name (writing into the loaded one would crash this process)
    (cache / "garbage").write_bytes(b"not a library")
    os.replace(cache / "garbage", lib)
    native._LOADED.clear()
    assert native.native(f, build=False) is None


def _unique_system():
    """A small loop of a structure no other test traces (its own signal names)."""
    tag = uuid.uuid4().hex[:8]

    def rhs(t, x, u, params):
        k = params.get("k", 2.0)
        return np.array([x[1], -k * np.sin(x[0]) - 0.3 * x[1] + u[0]])

    def out(t, x, u, params):
        return np.array([x[0], x[1] * x[1] + np.cos(x[0]) * u[0]])

    return ct.nlsys(rhs, out, name=f"pendulum_{tag}", states=["th", "om"], inputs=["tau"],
                    outputs=["th", "p"], params={"k": 2.0})


def test_a_first_run_builds_nothing_a_second_builds_once_and_both_give_the_same_bits(cache):
    sys_ = _unique_system()
    T = np.linspace(0.0, 20.0, 2001)
    U = 0.2 * np.sin(0.5 * T)
    first = hfvctl.input_output_response(sys_, T, U, [0.5, 0.0])
    assert not list(cache.glob("hfvctl_outputs_*.so"))  # gcc's 0.3 s is not a first run's
    second = hfvctl.input_output_response(sys_, T, U, [0.5, 0.0])
    assert len(list(cache.glob("hfvctl_outputs_*.so"))) == 1
    F = engine.trace(sys_).function
    assert engine._OUTPUTS[id(F)][2] is not None  # the second run's outputs were machine code
    assert np.array_equal(first.outputs, second.outputs)
    assert np.array_equal(first.states, second.states)
    third = hfvctl.input_output_response(sys_, T, U, [0.5, 0.0])
    assert len(list(cache.glob("hfvctl_outputs_*.so"))) == 1  # built once
    assert np.array_equal(third.outputs, first.outputs)


def test_the_hfv_loops_outputs_are_the_same_bits_from_either(cache):
    from hfvctl.sim.scenarios import Scenario, run

    sc = Scenario(case="hysteresis", t_final=20.0)
    vm = run(sc)
    assert not list(cache.glob("hfvctl_outputs_*.so"))
    compiled = run(sc)  # the second run of the structure: its outputs are machine code
    assert len(list(cache.glob("hfvctl_outputs_*.so"))) == 1
    assert vm.status == compiled.status == "ok"
    assert np.array_equal(vm.outputs, compiled.outputs)
    assert np.array_equal(vm.states, compiled.states)
