"""Sphinx configuration of hfvctl's documentation (python-control's own docs are the model:
numpydoc, autosummary, executed notebooks).

Build: ``python -m sphinx -W -b html docs OUTDIR`` (warnings are errors).

* The notebooks in ``notebooks/`` are copied into ``docs/notebooks/`` (generated, not
  committed) and executed at build time through jupyter-cache (``docs/.jupyter_cache``),
  unless ``HFVCTL_EXECUTED_NOTEBOOKS`` names a directory where the notebook tests left
  them executed (``.ci/run``): then their outputs are used as they are, so CI runs each
  notebook once.
* Numbers on the results pages are templated from ``analysis/results/*.json`` (MyST
  substitutions: ``{{ results.tune_b.table }}``), the files the commands computing them
  write.
* A build-finished check fails the build if a public name (a module's ``__all__`` in
  ``model``, ``blocks``, ``loop``, ``sim``, ``studies``, ``export``, or ``hfvctl``'s own) is not in
  the API reference.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS))

import hfvctl  # noqa: E402

project = "hfvctl"
author = "the hfvctl developers"
copyright = "2026, the hfvctl developers"
release = version = hfvctl.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "sphinx.ext.doctest",
    "myst_nb",
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", ".jupyter_cache", "jupyter_execute", "**.ipynb_checkpoints",
                    "_tables.py"]
templates_path = ["_templates"]
html_theme = "alabaster"
html_static_path: list[str] = []

# ------------------------------------------------------------------ API reference
autosummary_generate = True
autosummary_ignore_module_all = False  # a module's public names are its __all__
autosummary_imported_members = False
autodoc_default_options: dict = {}
autodoc_typehints = "none"  # numpydoc shows the documented types
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()
numpydoc_xref_param_type = False
# docstrings name numpy's, python-control's and CasADi's objects in backticks: no links
default_role = "literal"
nitpicky = False

# ------------------------------------------------------------------ notebooks
NOTEBOOKS = ROOT / "notebooks"
EXECUTED = os.environ.get("HFVCTL_EXECUTED_NOTEBOOKS")


def _copy_notebooks() -> list[str]:
    """Put the notebooks where Sphinx reads them; the patterns not to execute (the
    copies the notebook tests executed)."""
    target = DOCS / "notebooks"
    target.mkdir(exist_ok=True)
    executed = Path(EXECUTED) if EXECUTED else None
    for nb in sorted(NOTEBOOKS.glob("*.ipynb")):
        source = executed / nb.name if executed and (executed / nb.name).is_file() else nb
        dest = target / nb.name
        if not dest.exists() or dest.read_bytes() != source.read_bytes():
            shutil.copyfile(source, dest)
    # executed copies are shown as the tests left them; every other page runs (cached)
    return ["notebooks/*"] if executed else []


nb_execution_excludepatterns = _copy_notebooks()
nb_execution_mode = "cache"
nb_execution_cache_path = str(DOCS / ".jupyter_cache")
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_in_temp = True
nb_merge_streams = True
myst_enable_extensions = ["substitution", "colon_fence", "dollarmath"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header"]  # pages moved from the README keep their levels


# ------------------------------------------------------------------ numbers from results
def _results() -> dict:
    out = {}
    for path in sorted((ROOT / "analysis" / "results").glob("*.json")):
        try:
            out[path.stem] = json.loads(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise RuntimeError(f"{path}: not JSON ({exc})") from None
    return out


import _tables  # noqa: E402

_RESULTS = _results()
myst_substitutions = {"results": _RESULTS, "tables": _tables.all_tables(_RESULTS),
                      "version": release}


# ------------------------------------------------------------------ every public name
def public_names() -> dict[str, list[str]]:
    """``{module: __all__}`` of the modules the reference covers."""
    import importlib
    import pkgutil

    out = {"hfvctl": [n for n in hfvctl.__all__ if n != "__version__"]}
    for layer in ("model", "blocks", "loop", "sim", "studies", "export"):
        pkg = importlib.import_module(f"hfvctl.{layer}")
        for info in pkgutil.iter_modules(pkg.__path__):
            name = f"hfvctl.{layer}.{info.name}"
            out[name] = list(getattr(importlib.import_module(name), "__all__", []))
    return out


def _check_reference(app, exception) -> None:
    if exception is not None or app.builder.name != "html":
        return
    from sphinx.util.inventory import InventoryFile

    with open(Path(app.outdir) / "objects.inv", "rb") as f:
        inv = InventoryFile.load(f, "", lambda base, uri: uri)
    import importlib

    documented = {name for kind in inv.values() for name in kind}
    by_last: dict[str, list[str]] = {}
    for full in documented:
        by_last.setdefault(full.rpartition(".")[2], []).append(full)

    def same_object(full: str, obj) -> bool:
        module, _, name = full.rpartition(".")
        try:
            return getattr(importlib.import_module(module), name) is obj
        except (ImportError, AttributeError):
            return False

    missing = []
    for module, names in public_names().items():
        for name in names:
            # a re-export (hfvctl's own names, a module's imported constant) is documented
            # where it is defined
            target = f"{module}.{name}"
            obj = getattr(importlib.import_module(module), name)
            if target not in documented and not any(same_object(f, obj)
                                                    for f in by_last.get(name, [])):
                missing.append(target)
    if missing:
        raise RuntimeError(f"public names missing from the API reference: {missing}")


_LITERAL = re.compile(r"(``.*?``|`[^`]*`)")


def _escape_bars(app, what, name, obj, options, lines) -> None:
    """The docstrings write absolute values as ``|e_h|``, as a reader would; in
    reStructuredText a bar opens a substitution. Escape bars outside literals, doctests
    and literal blocks."""
    literal_block, indent = False, 0
    for k, line in enumerate(lines):
        stripped = line.lstrip()
        depth = len(line) - len(stripped)
        if literal_block and stripped and depth <= indent:
            literal_block = False
        if literal_block or stripped.startswith((">>>", "...")) or "|" not in line:
            literal_block = literal_block or line.rstrip().endswith("::")
            indent = depth if line.rstrip().endswith("::") else indent
            continue
        parts = _LITERAL.split(line)
        lines[k] = "".join(part if i % 2 else part.replace("|", r"\|")
                           for i, part in enumerate(parts))
        if line.rstrip().endswith("::"):
            literal_block, indent = True, depth


def _check_notebooks(app, exception) -> None:
    """Every notebook draws: its page must show the figures (executed, not blank)."""
    if exception is not None or app.builder.name != "html" \
            or app.config.nb_execution_mode == "off":  # a quick build of the text only
        return
    blank = [nb.stem for nb in sorted(NOTEBOOKS.glob("*.ipynb"))
             if "<img" not in (Path(app.outdir) / "notebooks" / f"{nb.stem}.html").read_text()]
    if blank:
        raise RuntimeError(f"notebook pages without a figure (not executed?): {blank}")


def _check_substitutions(app, exception) -> None:
    """A number templated where MyST does not substitute (inline code, say) would show
    its template: no page may."""
    if exception is not None or app.builder.name != "html":
        return
    raw = [str(p.relative_to(app.outdir)) for p in Path(app.outdir).rglob("*.html")
           if re.search(r"\{\{\s*(results|tables)\.", p.read_text(encoding="utf-8"))]
    if raw:
        raise RuntimeError(f"pages showing a template instead of its number: {raw}")


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars, priority=400)
    app.connect("build-finished", _check_reference)
    app.connect("build-finished", _check_notebooks)
    app.connect("build-finished", _check_substitutions)
