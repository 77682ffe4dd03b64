"""The package's layers point down: no module imports a layer above its own, and no import
cycle, counting imports inside functions too (they are dependencies all the same).

Layers, bottom up: the private helpers (``_check``, ``_io``, ``_toml``), ``model``,
``blocks``, ``loop``, ``sim``, ``studies`` and ``export`` (side by side), ``cli``. Read
from the source with ``ast``, so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "hfvctl"
LAYERS = {"_check": 0, "_io": 0, "_toml": 0, "model": 1, "blocks": 2, "loop": 3, "sim": 4,
          "studies": 5, "export": 5, "cli": 6}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ("hfvctl",) + path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module an import of ``name`` loads (a name inside a module: that module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> set[str]:
    tree = ast.parse(MODULES[module].read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            if n.startswith("hfvctl"):
                target = _resolve(n)
                if target and target != module:
                    found.add(target)
    return found


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


GRAPH = {m: _imports(m) for m in MODULES}


def test_every_module_has_a_layer():
    assert [m for m in MODULES if m != "hfvctl" and _layer(m) is None] == []


def test_no_module_imports_a_layer_above_its_own():
    upward = [(m, d) for m, deps in GRAPH.items() for d in deps
              if d != "hfvctl" and m != "hfvctl" and _layer(d) > _layer(m)]
    assert upward == []


def test_the_package_root_imports_nothing_up_front():
    # `import hfvctl` must not import python-control or CasADi (its names are lazy)
    tree = ast.parse(MODULES["hfvctl"].read_text())
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert top == []


def test_there_is_no_import_cycle():
    state: dict[str, int] = {}
    cycles = []

    def visit(m, path):
        state[m] = 1
        for d in sorted(GRAPH[m]):
            if d == "hfvctl":
                continue
            if state.get(d) == 1:
                cycles.append(path[path.index(d):] + [d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_the_roots_lazy_names_are_the_modules_names():
    import importlib

    import hfvctl

    for name, module in hfvctl._LAZY.items():
        assert getattr(hfvctl, name) is getattr(importlib.import_module(module), name)


def test_no_module_is_left_beside_the_package_that_replaced_it():
    # hfvctl/model.py beside hfvctl/model/ would be shadowed, silently, by the package
    stale = [p.name for p in PACKAGE.glob("*.py") if (PACKAGE / p.stem).is_dir()]
    assert stale == []
