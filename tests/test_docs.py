"""The documentation site's sources (``docs/``), checked without building it (``.ci/run``
builds it with warnings as errors, and its build fails if a public name is missing
from the API reference):

* every module the reference covers declares ``__all__`` (autosummary documents a
  module's ``__all__``), every name in it exists and has a docstring of its own;
* the API reference's recursive autosummary covers every layer, and its list of the
  names importable from ``hfvctl`` is ``hfvctl``'s own;
* every page, command and file format the guide promises exists;
* every number templated from ``analysis/results/*.json`` resolves (a key that a
  script stopped writing is an error, not an empty string).
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import inspect
import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
LAYERS = ("model", "blocks", "loop", "sim", "studies", "export")


@functools.cache
def _conf():
    sys.path.insert(0, str(DOCS))
    try:
        spec = importlib.util.spec_from_file_location("hfvctl_docs_conf", DOCS / "conf.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(DOCS))


def _modules() -> list[str]:
    return sorted(f"hfvctl.{layer}.{p.stem}" for layer in LAYERS
                  for p in (ROOT / "hfvctl" / layer).glob("*.py") if p.stem != "__init__")


@pytest.mark.parametrize("module", _modules())
def test_every_public_name_exists_and_says_what_it_is(module):
    mod = importlib.import_module(module)
    names = getattr(mod, "__all__", None)
    assert names, f"{module} declares no __all__: autosummary would document nothing"
    for name in names:
        obj = getattr(mod, name)  # AttributeError: a stale name in __all__
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert (obj.__doc__ or "").strip(), f"{module}.{name} has no docstring"


def test_the_reference_covers_every_layer_and_hfvctl_s_own_names():
    import hfvctl

    api = (DOCS / "api" / "index.rst").read_text()
    block = api.split(":recursive:", 1)[1]
    assert re.findall(r"^\s+(hfvctl\.\w+)\s*$", block, re.M) == [f"hfvctl.{x}" for x in LAYERS]
    listed = re.findall(r"``(\w+)``", api.split(".. autosummary::")[0])
    assert sorted(set(listed) & set(hfvctl._LAZY)) == sorted(hfvctl._LAZY)
    # what the build-time check compares against
    names = _conf().public_names()
    assert set(names["hfvctl"]) == set(hfvctl._LAZY)
    assert set(names) == {"hfvctl", *_modules()}


def test_the_guide_has_a_page_per_command_and_per_file_format():
    from hfvctl.cli.commands import COMMANDS

    pages = {p.stem for p in (DOCS / "guide" / "commands").glob("*.md")}
    assert pages == {"index", *COMMANDS}
    index = (DOCS / "guide" / "commands" / "index.md").read_text()
    assert all(f"\n{c}\n" in index for c in COMMANDS)  # each in the toctree
    formats = {"presets", "params", "actuator-params", "scenario", "dispersion",
               "disturbances", "tunables", "study-directory"}
    assert {p.stem for p in (DOCS / "guide" / "files").glob("*.md")} == {"index", *formats}
    for page in ("guide/quickstart", "guide/your-own-designs", "guide/what-a-file-can-do",
                 "results/reproduction", "results/robust-preset", "results/robustness",
                 "results/worst-case", "results/tuning", "results/model-decisions",
                 "results/flight-computer",
                 "performance", "architecture"):
        assert (DOCS / f"{page}.md").is_file(), page
        assert page in (DOCS / "index.md").read_text(), f"{page} not in the toctree"


def _pages() -> list[Path]:
    return sorted(DOCS.rglob("*.md"))


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(DOCS)))
def test_every_templated_number_resolves(page):
    import jinja2

    results = {p.stem: json.loads(p.read_text(encoding="utf-8"))
               for p in (ROOT / "analysis" / "results").glob("*.json")}
    assert _conf().myst_substitutions["results"] == results
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    env = jinja2.Environment(undefined=jinja2.StrictUndefined)
    for m in re.finditer(r"\{\{(.*?)\}\}", text, re.S):
        rendered = env.from_string("{{" + m.group(1) + "}}").render(
            **_conf().myst_substitutions)
        assert rendered.strip(), f"{page}: {{{{{m.group(1)}}}}} renders empty"


def test_the_comparison_the_docs_show_is_what_compare_gives_today(tmp_path):
    """The reproduction page's table (``analysis/results/comparison.json``) against a fresh
    ``hfvctl compare`` with the same flags: a change that moves the results must re-record
    them (``python analysis/record_comparison.py``). Deterministic runs; 1e-4 relative
    leaves room for another CVODES build or BLAS, far below the table's 3 digits."""
    sys.path.insert(0, str(ROOT / "analysis"))
    try:
        import record_comparison
    finally:
        sys.path.remove(str(ROOT / "analysis"))
    from hfvctl.cli.main import main

    recorded = json.loads(record_comparison.OUT.read_text())["table"]
    assert main([*record_comparison.ARGV, "--out", str(tmp_path)]) == 0
    fresh = json.loads((tmp_path / "metrics.json").read_text())
    for case, by in recorded.items():
        for controller, row in by.items():
            now = record_comparison._row(fresh[case][controller])
            for key, value in now.items():
                if isinstance(value, float):
                    assert value == pytest.approx(row[key], rel=1e-4, abs=1e-9), \
                        (case, controller, key)
                else:
                    assert value == row[key], (case, controller, key)
