"""Shared test setup: headless matplotlib, and the independent oracle on sys.path.

pytest runs with ``--import-mode=importlib``, which does not put ``tests/`` on
``sys.path``; the oracle (``tests/oracle.py``, written from SPEC only) is
imported as a plain module by the test files.
"""

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import fsolve

os.environ["MPLBACKEND"] = "Agg"
# compiled outputs (hfvctl.sim.native) go to this run's own folder, not the user's cache
if not os.environ.get("HFVCTL_CACHE_DIR"):
    import atexit
    import shutil
    import tempfile

    os.environ["HFVCTL_CACHE_DIR"] = tempfile.mkdtemp(prefix="hfvctl_test_native_")
    atexit.register(shutil.rmtree, os.environ["HFVCTL_CACHE_DIR"], True)

_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)
import oracle  # noqa: E402

#: Plant state order, typed from SPEC section 1 (the public contract).
SPEC_STATES = ("V", "h", "gamma", "theta", "Q", "eta1", "eta1_dot", "eta2", "eta2_dot")


def _oracle_rhs(x, u, P, d=(0.0, 0.0, 0.0)):
    """oracle.plant_rhs on plain vectors (SPEC_STATES order, u = [Phi, delta_e])."""
    dx = oracle.plant_rhs(dict(zip(SPEC_STATES, map(float, x))),
                          {"Phi": float(u[0]), "delta_e": float(u[1])}, P, d)
    return np.array([dx[n] for n in SPEC_STATES])


def _oracle_trim(V, h, P, gamma=0.0):
    """Independent trim: fsolve on the 5 trim equations of oracle.plant_rhs.

    Unknowns theta, eta1, eta2, Phi, delta_e (Q = eta dots = 0); equations
    Vdot = gammadot = Qdot = eta1_ddot = eta2_ddot = 0, scaled to O(1).
    Returns (x, u) as arrays.
    """
    def build(z):
        th, e1, e2, phi, de = z
        return np.array([V, h, gamma, th, 0.0, e1, 0.0, e2, 0.0]), np.array([phi, de])

    def eqs(z):
        r = _oracle_rhs(*build(z), P)
        return [r[0] / P["g"], r[2] * V / P["g"], r[4], r[6] / P["omega1"] ** 2,
                r[8] / P["omega2"] ** 2]

    z = fsolve(eqs, [gamma + 0.03, 1.0, 1.0, 0.3, 0.2], xtol=1e-14, full_output=True)[0]
    # Judge convergence by the residual (fsolve may report xtol as too tight
    # once it sits at rounding level).
    assert np.max(np.abs(eqs(z))) < 1e-12, eqs(z)
    return build(z)


@pytest.fixture(scope="session")
def oracle_rhs():
    """Vector form of the oracle's plant right-hand side."""
    return _oracle_rhs


@pytest.fixture(scope="session")
def oracle_trim():
    """Callable ``(V, h, P, gamma=0) -> (x, u)``: trim of the oracle's equations."""
    return _oracle_trim
