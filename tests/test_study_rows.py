"""The restructuring guard: a small campaign, worst-case search and tune store the rows they
stored when ``tests/data/study_rows.json`` was recorded (``analysis/record_study_rows.py``).

In the environment that recorded them the rows must be equal value for value (the
same code does the same arithmetic). Other library builds (CI's Python 3.13 brings
NumPy 2.5) move the adaptive solver onto another step sequence: measured there,
``rhs_evaluations`` 1764 against 1692 and the final errors 6e-6 relative apart,
the solver's tolerance at work. So elsewhere the solver's step counters are not
compared and floats are compared to 1e-4 relative or 1e-6 absolute, and everything
else exactly:
a guard against a change of meaning, not of rounding.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("record_study_rows",
                                               ROOT / "analysis" / "record_study_rows.py")
recorder = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(recorder)
RECORDED = json.loads((ROOT / "tests" / "data" / "study_rows.json").read_text())


#: How much work the solver did: the same run on another step sequence counts otherwise.
SOLVER_COUNTERS = ("rhs_evaluations",)


def _same(key: str, a, b, exact: bool) -> bool:
    if not exact and key in SOLVER_COUNTERS:
        return True
    if isinstance(a, float) and isinstance(b, float) and not exact:
        # 1e-6 absolute: the solver's atol on V and h is 1e-7, and a final error of 2e-4 ft/s
        # moved by 1.3e-7 on NumPy 2.5 (3e-4 of itself)
        return a == b or math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-6)
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("kind", ["campaign", "worstcase", "tune"])
def test_a_study_stores_the_rows_it_stored_before(kind, tmp_path):
    rows = recorder.study_rows(kind, recorder.specs()[kind], tmp_path / kind)
    want = RECORDED[kind]
    exact = recorder.environment() == RECORDED["environment"]
    assert len(rows) == len(want)
    for got, ref in zip(rows, want):
        assert sorted(got) == sorted(ref)
        bad = [k for k in ref if not _same(k, got[k], ref[k], exact)]
        assert not bad, {k: (got[k], ref[k]) for k in bad}
