"""CMA-ES (pycma) by batches, for a study that evaluates each generation through the
executors and stops when its budget ends: one ask/tell loop for the worst-case search
and the tuner."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["ask_tell"]


def ask_tell(x0: np.ndarray, sigma0: float, bounds: tuple[float, float], seed: int,
             evaluate: Callable[[list[np.ndarray]], Sequence[float]],
             remaining: Callable[[], int], popsize: int | None = None,
             minstd: Sequence[float] | None = None) -> None:
    """Minimise by CMA-ES from ``x0`` inside ``bounds`` until ``remaining()`` is 0.

    ``evaluate(population)`` returns the cost of each candidate in order; fewer when the
    budget ends inside the generation (then nothing more is told). pycma draws from
    numpy's global generator: it gets its own, seeded by ``seed``, and the caller's is left
    untouched, so a study is a pure function of its spec. ``minstd``: the smallest step
    size per coordinate (pycma's option; 0 for none), which keeps a coordinate that is
    rounded to an integer from collapsing onto one value before it has compared its
    neighbours.
    """
    import cma

    opts = {"bounds": list(bounds), "seed": seed, "verbose": -9, "verb_log": 0,
            "verb_disp": 0, "tolfun": 0, "tolx": 0, "tolfunhist": 0,
            "tolstagnation": 10**9}
    if popsize:
        opts["popsize"] = popsize
    if minstd is not None and any(m > 0 for m in minstd):
        opts["minstd"] = [float(m) for m in minstd]
    outer = np.random.get_state()
    try:
        es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
        mine = np.random.get_state()
    finally:
        np.random.set_state(outer)
    while remaining() > 0:
        outer = np.random.get_state()
        try:
            np.random.set_state(mine)
            pop = es.ask()
            mine = np.random.get_state()
        finally:
            np.random.set_state(outer)
        costs = evaluate([np.asarray(p, float) for p in pop])
        if len(costs) < len(pop):
            return
        es.tell(pop, list(costs))
