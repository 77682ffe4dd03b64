"""The restructuring guard: a small campaign, worst-case search and tune store the rows they
stored when ``tests/data/study_rows.json`` was recorded (``analysis/record_study_rows.py``).

In the environment that recorded them the rows must be equal value for value (the
same code does the same arithmetic); with other library builds (CI's other Python
versions bring other numpy wheels) floats may differ in their last bits, so there
they are compared to 1e-9 relative, far below any change a refactoring could make
to a 2 s closed-loop run, and everything else exactly.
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


def _same(a, b, exact: bool) -> bool:
    if isinstance(a, float) and isinstance(b, float) and not exact:
        return a == b or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-300)
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("kind", ["campaign", "worstcase", "tune"])
def test_a_study_stores_the_rows_it_stored_before(kind, tmp_path):
    rows = recorder.study_rows(kind, recorder.specs()[kind], tmp_path / kind)
    want = RECORDED[kind]
    exact = recorder.environment() == RECORDED["environment"]
    assert len(rows) == len(want)
    for got, ref in zip(rows, want):
        assert sorted(got) == sorted(ref)
        bad = [k for k in ref if not _same(got[k], ref[k], exact)]
        assert not bad, {k: (got[k], ref[k]) for k in bad}
