"""The README says what the program does: its code runs and gives the numbers its comments
state, its command table is the command registry, and it stays a README (≤ 200 lines,
issue 25).

References: the comments of the README's own code (α = 1.6459° at trim, the δe→h zero at
+3.50 rad/s, SPEC 4 / Table 1 of the paper) and the CLI's registry.
"""

import math
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
TEXT = README.read_text(encoding="utf-8")


def test_the_readme_is_short():
    assert len(TEXT.splitlines()) <= 200


def test_the_command_table_is_the_registry():
    from hfvctl.cli.commands import COMMANDS

    listed = re.findall(r"^\| `hfvctl (\w+)", TEXT, re.M)
    assert listed == list(COMMANDS)


def test_the_two_commands_are_the_ones_ci_runs():
    ci = (README.parent / ".ci" / "run").read_text()
    assert 'pip install -e ".[test,dask]" && python -m pytest -m "slow or not slow"' in TEXT
    assert 'python -m pip install --quiet -e ".[test,dask,docs]"' in ci
    assert 'python -m pytest -m "slow or not slow"' in ci
    assert "hfvctl reproduce --out results" in TEXT


@pytest.fixture(scope="module")
def tour(tmp_path_factory, monkeypatch_module):
    blocks = re.findall(r"```python\n(.*?)```", TEXT, re.S)
    assert len(blocks) == 2
    monkeypatch_module.chdir(tmp_path_factory.mktemp("readme"))
    ns: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), ns)
    return ns


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as mp:
        yield mp


def test_the_tour_gives_the_numbers_its_comments_state(tour):
    tr = tour["tr"]
    assert math.degrees(tr.alpha) == pytest.approx(1.6459, abs=5e-5)
    assert math.degrees(tr.inputs[1]) == pytest.approx(12.543, abs=5e-4)
    assert tr.inputs[0] == pytest.approx(0.2681, abs=5e-5)
    zeros = tour["modal_summary"](tour["lin"]).zeros_de_h
    assert min(abs(z - 3.50) for z in zeros) < 0.005
    assert tour["sys"].input_labels == ["V_c", "h_c", "d_V", "d_gamma", "d_Q"]
    res = tour["res"]
    assert res.status == "ok" and abs(res["e_V"][-1]) < 1e-3
    v_end = tour["resp"].outputs[list(tour["sys"].output_labels).index("V"), -1]
    assert 7700.0 < v_end < 7800.0
    rows, ran = tour["rows"], tour["ran"]
    assert len(rows) == 9 and ran == 9
