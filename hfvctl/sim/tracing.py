"""Compile a python-control system into one CasADi function by tracing it.

:func:`trace` calls every block's own ``updfcn`` / ``outfcn`` once on CasADi
``SX`` symbols (an LTI block through its matrices; a bare transfer function
is converted with :func:`control.ss`, as ``interconnect`` converts it),
routes the signals with the interconnected system's ``connect_map``,
``input_map`` and ``output_map``, and returns a :class:`TracedSystem`: one
``casadi.Function`` ``(t, x, u, p) -> (dx, y)`` equal to the system's
``dynamics`` and ``output``. Nested interconnections trace too.

Direct feedthrough is resolved per signal, not per block: each block is
traced alone first, the sparsity of its outputs in its inputs says which
output reads which input, and the internal signals are then evaluated in
topological order. A true algebraic loop is refused.

**Parameters mean what they mean to python-control.** A block receives the
dict ``InterconnectedSystem._update_params`` gives it: its own ``params``,
updated by each enclosing interconnection's (the outer one last, so it
wins; ``interconnect`` merges its blocks' params into its own), updated by
the ``params`` of the call. A key a block did not declare reaches it too.
Every int and float in those dicts (nested in tuples, named tuples, lists,
dicts and numeric arrays) is an element of ``p``: changing it never
retraces. An element becomes *structure* (a constant of the graph, its
value part of :func:`structure_key`) only where the block asks a question a
symbol cannot answer: ``if ki != 0``, an index, a size (``range(n)``). It is
found from the construct that failed, one element at a time, and
remembered per structure. Booleans, strings and complex numbers are
structure from the start.

**What a block may do** (every refusal names the block, the construct and
its line, and what to write instead; all blocks of a system in one message):

* ``x`` and ``u`` arrive as numpy object arrays of scalar symbols: index,
  slice, unpack (``*u``), ``@`` with float matrices, ``np.array``,
  ``np.stack`` and arithmetic all work; numpy functions of a scalar or an
  object array work (``np.sin``, ``np.exp``, ``np.tanh``, ...);
  ``np.maximum``, ``np.minimum``, ``np.clip``, ``np.sign`` on scalars;
* refused: ``math.*``, ``float()``, ``int()``, ``bool()`` of a signal, a
  Python ``if`` / ``min`` / ``max`` / comparison on a signal, a signal used
  as an index (``alpha[int(gear) - 1]``), a scipy interpolator, a signal
  stored into a float array. Write :func:`select` for a branch,
  :func:`lookup_table` for a table, the numpy function for ``math``.

A trace is trusted only after it is compared with ``sys.dynamics`` /
``sys.output`` (:func:`compare`, which cannot pass on NaN); the engine
(:mod:`hfvctl.sim.engine`) compares at the initial state and nearby before a
run, and along the trajectory after it.

Examples
--------
>>> import numpy as np, control as ct
>>> from hfvctl.sim.tracing import trace
>>> sys = ct.nlsys(lambda t, x, u, p: -p["a"] * x + u, None, states=1, inputs=1,
...                outputs=1, params={"a": 2.0})
>>> ts = trace(sys)
>>> float(ts.dynamics(0.0, [1.0], [0.5], ts.parameter_values(sys))[0])
-1.5
"""

from __future__ import annotations

import dataclasses
import hashlib
import linecache
import math
import re
import sys as _interpreter
import threading
import traceback
import types
import uuid
import weakref
from dataclasses import dataclass, fields, is_dataclass
from sys import _getframe

import control as ct
import numpy as np

__all__ = ["TracedSystem", "UntraceableBlock", "UntraceableSystem", "UntraceableWarning",
           "trace", "parameter_values", "structure_key", "check_traceable", "select",
           "lookup_table", "LookupTable", "compare", "casadi_module", "forget_trace"]


def casadi_module():
    """CasADi, with numpy ufuncs on symbols returning symbols silently (CasADi's legacy mode)."""
    import casadi as ca

    try:
        ca.GlobalOptions.setNumpyMode(-1)
    except AttributeError:  # casadi < 3.7 has the legacy behaviour only
        pass
    return ca


def select(condition, if_true, if_false):
    """``if_true`` where ``condition`` holds, else ``if_false``: a branch that traces.

    Works on floats, numpy arrays and CasADi symbols (``casadi.if_else``).

    Examples
    --------
    >>> from hfvctl.sim.tracing import select
    >>> select(2.0 > 1.0, 3.0, 4.0)
    3.0
    """
    if isinstance(condition, np.ndarray) and condition.dtype != object:
        return np.where(condition, if_true, if_false)
    if isinstance(condition, (bool, np.bool_)):
        return if_true if condition else if_false
    ca = casadi_module()
    if isinstance(condition, (ca.SX, ca.MX, ca.DM)):
        return ca.if_else(condition, if_true, if_false)
    return if_true if condition else if_false


class LookupTable:
    """A 1-D table ``y(x)`` that traces (CasADi ``interpolant``) and gives the same numbers on
    floats: both paths evaluate the one CasADi function.

    ``linear`` extrapolates linearly beyond the grid (as ``np.interp`` does not);
    ``bspline`` (cubic) holds the end values outside the grid.
    """

    def __init__(self, grid, values, method: str = "linear"):
        grid = np.asarray(grid, dtype=float).ravel()
        values = np.asarray(values, dtype=float).ravel()
        if method not in ("linear", "bspline"):
            raise ValueError(f"lookup_table method must be 'linear' or 'bspline', got "
                             f"{method!r}")
        if grid.size < 2 or grid.size != values.size:
            raise ValueError(f"lookup_table needs a grid of at least 2 points and as many "
                             f"values (got {grid.size} and {values.size})")
        if not (np.all(np.isfinite(grid)) and np.all(np.isfinite(values))):
            raise ValueError("lookup_table grid and values must be finite")
        if np.any(np.diff(grid) <= 0):
            raise ValueError("lookup_table grid must be strictly increasing")
        if method == "bspline" and grid.size < 4:
            raise ValueError("a bspline lookup_table needs at least 4 points")
        self.grid, self.values, self.method = grid, values, method
        self._fn = casadi_module().interpolant("lookup", method, [grid], values)

    def __reduce__(self):
        return (LookupTable, (self.grid, self.values, self.method))

    def __hfvctl_fingerprint__(self):
        return (self.grid, self.values, self.method)

    def _clamped(self, x):
        if self.method == "linear":
            return x
        lo, hi = float(self.grid[0]), float(self.grid[-1])
        ca = casadi_module()
        if isinstance(x, (ca.SX, ca.MX)):
            return ca.fmin(ca.fmax(x, lo), hi)
        return np.clip(x, lo, hi)

    def __call__(self, x):
        ca = casadi_module()
        if isinstance(x, np.ndarray):
            if x.dtype == object:
                return np.array([self(v) for v in x.ravel()], dtype=object).reshape(x.shape)
            flat = np.asarray(x, dtype=float).ravel()
            if not flat.size:
                return np.zeros(x.shape)
            out = self._fn.map(flat.size)(self._clamped(flat).reshape(1, -1))
            return np.asarray(out, dtype=float).reshape(x.shape)
        if isinstance(x, (ca.SX, ca.MX)):
            return self._fn(self._clamped(x))
        return float(self._fn(float(self._clamped(float(x)))))


def lookup_table(grid, values, method: str = "linear") -> LookupTable:
    """A table ``y(x)`` on ``grid``, for gain schedules and maps: traces, and evaluates floats
    to the same numbers (:class:`LookupTable`).

    Examples
    --------
    >>> from hfvctl.sim.tracing import lookup_table
    >>> gain = lookup_table([0.0, 10.0, 20.0], [1.0, 2.0, 4.0])
    >>> gain(15.0), gain(25.0)
    (3.0, 5.0)
    """
    return LookupTable(grid, values, method)


class UntraceableWarning(UserWarning):
    """A system that does not trace (or traced to another function) runs on python-control."""


class UntraceableBlock(ValueError):
    """A block that cannot be traced into CasADi: ``block`` names it, ``reason`` says why.

    ``construct`` is what it did (``math.tanh of a signal``), ``fix`` what to write
    instead, ``line`` where (``file:line: source``) if it could be found.
    """

    def __init__(self, block: str, reason: str, construct: str | None = None,
                 fix: str | None = None, line: str | None = None):
        self.block, self.reason = block, reason
        self.construct, self.fix, self.line = construct, fix, line
        super().__init__(self.describe())

    def describe(self) -> str:
        text = f"block {self.block!r} does not trace: {self.reason}"
        if self.line:
            text += f" (at {self.line})"
        if self.fix:
            text += f"; {self.fix}"
        return text


class UntraceableSystem(UntraceableBlock):
    """Every block of a system that does not trace, in one message (``problems``)."""

    def __init__(self, problems: list[UntraceableBlock]):
        self.problems = list(problems)
        first = self.problems[0]
        UntraceableBlock.__init__(self, first.block, first.reason, first.construct, first.fix,
                                  first.line)
        if len(self.problems) > 1:
            ValueError.__init__(self, f"{len(self.problems)} blocks do not trace: "
                                + "; ".join(p.describe().removeprefix("block ")
                                            for p in self.problems))


# --------------------------------------------------------------------------- the guard

_P_NAME = "hfvctl_p"
_LOCAL = threading.local()
_GUARD_LOCK = threading.Lock()
_GUARD_DEPTH = [0]
_ORIGINAL: dict = {}


class _SymbolicUse(TypeError):
    """A block asked a symbol for a number, a truth value or an index."""

    def __init__(self, kind: str, expr, stack, callees=None):
        super().__init__(f"{kind} of a symbolic expression")
        self.kind, self.expr, self.stack = kind, expr, stack
        self.callees = callees or {}


def _hook(kind: str, name: str):
    def method(self, *args):
        if self.is_constant():
            return _ORIGINAL[name](self, *args)
        raise _SymbolicUse(kind, self, traceback.extract_stack()[:-1], _callees(_getframe(1)))

    return method


def _callees(frame) -> dict:
    """What the names called on the caller's line are (``sin`` from ``from math import sin``,
    a scipy interpolator object): compiled code leaves no Python frame of its own."""
    try:
        line = linecache.getline(frame.f_code.co_filename, frame.f_lineno)
    except Exception:  # noqa: BLE001 - for the message only
        return {}
    out = {}
    for name in re.findall(r"([A-Za-z_][\w.]*)\s*\(", line):
        head, *rest = name.split(".")
        obj = frame.f_locals.get(head, frame.f_globals.get(head))
        for attr in rest:
            obj = getattr(obj, attr, None)
        if obj is None:
            continue
        # a function's own module; an object (an interpolator) by its type's
        module = obj.__module__ if isinstance(obj, (types.BuiltinFunctionType,
                                                    types.FunctionType)) \
            else type(obj).__module__
        out[name] = (module or "", getattr(obj, "__name__", type(obj).__name__))
    return out


_HOOKS = {"__float__": "float()", "__int__": "int()", "__bool__": "a truth value",
          "__index__": "an index", "__complex__": "complex()"}


class _Guard:
    """While a block is traced, a symbol asked for a number raises (CasADi's float() is NaN)."""

    def __enter__(self):
        ca = casadi_module()
        with _GUARD_LOCK:
            if _GUARD_DEPTH[0] == 0:
                for name, kind in _HOOKS.items():
                    _ORIGINAL[name] = getattr(ca.SX, name, _no_such(name))
                    setattr(ca.SX, name, _hook(kind, name))
            _GUARD_DEPTH[0] += 1
        return self

    def __exit__(self, *exc):
        ca = casadi_module()
        with _GUARD_LOCK:
            _GUARD_DEPTH[0] -= 1
            if _GUARD_DEPTH[0] == 0:
                for name in _HOOKS:
                    setattr(ca.SX, name, _ORIGINAL[name])
        return False


def _no_such(name):
    def method(self, *args):
        raise TypeError(f"SX has no {name}")

    return method


# --------------------------------------------------------------------------- parameters


def _numeric(v) -> bool:
    if type(v) is float or type(v) is int:  # the common case, without the isinstance chain
        return True
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_))


def _floats(tree) -> bool:
    """``tree`` is a tuple or list of Python floats only (the fast path of the walks below)."""
    for v in tree:
        if type(v) is not float:
            return False
    return True


def _flat(tree, out: list) -> list:
    """The numeric (parameter) elements of ``tree`` in a fixed order (dict keys sorted)."""
    if _numeric(tree):
        out.append(tree)
    elif isinstance(tree, (tuple, list)) and _floats(tree):
        out.extend(tree)
    elif isinstance(tree, np.ndarray) and tree.dtype.kind in "iuf":
        out.extend(tree.ravel().tolist())
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            _flat(tree[k], out)
    elif isinstance(tree, (tuple, list)):
        for v in tree:
            _flat(v, out)
    return out


def _rebuild(tree, element, pos: list):
    """``tree`` with its numeric elements replaced by ``element(index)`` (order of _flat)."""
    if _numeric(tree):
        pos[0] += 1
        return element(pos[0] - 1, tree)
    if isinstance(tree, np.ndarray) and tree.dtype.kind in "iuf":
        vals = tree.ravel().tolist()
        out = np.empty(len(vals), dtype=object)
        for i, v in enumerate(vals):
            out[i] = element(pos[0] + i, v)
        pos[0] += len(vals)
        out = out.reshape(tree.shape)
        return out if any(not _numeric(v) for v in out.ravel()) else out.astype(tree.dtype)
    if isinstance(tree, dict):
        return {k: _rebuild(tree[k], element, pos) for k in sorted(tree, key=str)}
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):  # a NamedTuple
        return type(tree)(*(_rebuild(v, element, pos) for v in tree))
    if isinstance(tree, (tuple, list)):
        return type(tree)(_rebuild(v, element, pos) for v in tree)
    return tree


def _as_system(sys):
    if isinstance(sys, ct.TransferFunction):  # as interconnect converts it
        return ct.ss(sys)
    return sys


def _leaf_params(sys, call: dict | None, path=(), above=()):
    """(leaf, path, {key: value}, {key: source}) in state order: the dict python-control's
    ``_update_params`` gives each block. ``source`` is the path of the system whose params
    supplied the value, or ``("call",)``."""
    if isinstance(sys, ct.InterconnectedSystem):
        inner = ((path, sys.params or {}),) + above
        for i, sub in enumerate(sys.syslist):
            yield from _leaf_params(sub, call, path + (i,), inner)
        return
    values, sources = {}, {}
    layers = ((path, getattr(sys, "params", None) or {}),) + above
    if call:
        layers = layers + ((("call",), call),)
    for src, d in layers:  # the innermost first: each enclosing one overrides it
        for k, v in d.items():
            values[k], sources[k] = v, src
    yield sys, path, values, sources


def _slot_values(sys, call) -> dict:
    """``{(source, key): [numeric elements]}`` of a system (and a call's params)."""
    table: dict = {}
    for _, _, values, sources in _leaf_params(sys, call):
        for k, v in values.items():
            slot = (sources[k], k)
            if slot not in table:
                table[slot] = _flat(v, [])
    return table


def parameter_values(sys: ct.InputOutputSystem, params: dict | None = None) -> np.ndarray:
    """The parameter vector ``p`` of ``sys`` (called with ``params``) for its trace."""
    return trace(sys, params=params).parameter_values(sys, params)


# --------------------------------------------------------------------------- structure key


class _NoKey(Exception):
    pass


def _fingerprint(obj, h, seen: set, depth: int = 0) -> None:
    """Feed what ``obj`` is made of into the hash ``h``; raise _NoKey if unsure."""
    if depth > 40:
        raise _NoKey
    if obj is None or isinstance(obj, (bool, int, str, bytes)):
        h.update(repr(obj).encode())
    elif isinstance(obj, float):
        h.update(obj.hex().encode())
    elif isinstance(obj, (complex, np.complexfloating)):
        h.update(b"complex" + float(obj.real).hex().encode() + float(obj.imag).hex().encode())
    elif isinstance(obj, (np.floating, np.integer, np.bool_)):
        h.update(repr(obj.item()).encode() if not isinstance(obj, np.floating)
                 else float(obj).hex().encode())
    elif isinstance(obj, np.ndarray):
        if obj.dtype == object:
            h.update(str(obj.shape).encode())
            for v in obj.ravel():
                _fingerprint(v, h, seen, depth + 1)
            return
        h.update(str((obj.dtype.str, obj.shape)).encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif hasattr(type(obj), "__hfvctl_fingerprint__"):
        h.update(type(obj).__qualname__.encode())
        _fingerprint(obj.__hfvctl_fingerprint__(), h, seen, depth + 1)
    elif isinstance(obj, (tuple, list, frozenset, set)):
        h.update(type(obj).__name__.encode())
        items = sorted(obj, key=repr) if isinstance(obj, (set, frozenset)) else obj
        for v in items:
            _fingerprint(v, h, seen, depth + 1)
    elif isinstance(obj, dict):
        h.update(b"dict")
        for k in sorted(obj, key=repr):
            _fingerprint(k, h, seen, depth + 1)
            _fingerprint(obj[k], h, seen, depth + 1)
    elif isinstance(obj, (types.FunctionType, types.LambdaType)):
        if id(obj) in seen:
            h.update(b"<recursion>")
            return
        seen.add(id(obj))
        h.update(f"{obj.__module__}.{obj.__qualname__}".encode())
        _code(obj.__code__, h)
        _fingerprint(obj.__defaults__, h, seen, depth + 1)
        _fingerprint(obj.__kwdefaults__, h, seen, depth + 1)
        names = _global_names(obj.__code__)
        for cell in obj.__closure__ or ():
            try:
                value = cell.cell_contents
            except ValueError:  # an empty cell
                value = None
            if isinstance(value, types.ModuleType):
                _module_members(value, names, h, seen, depth)
            else:
                _fingerprint(value, h, seen, depth + 1)
        # module globals the code reads: a table or gain defined at module level, the
        # functions it calls (a notebook cell run again redefines a helper under its name),
        # and what it reads of a module of your own
        for name in sorted(names):
            if name in obj.__globals__:
                value = obj.__globals__[name]
                h.update(name.encode())
                if isinstance(value, types.ModuleType):
                    _module_members(value, names, h, seen, depth)
                elif not isinstance(value, types.BuiltinFunctionType):
                    _fingerprint(value, h, seen, depth + 1)
    elif isinstance(obj, type):
        _class_fingerprint(obj, h, seen, depth)
    elif isinstance(obj, (types.BuiltinFunctionType, np.ufunc, types.ModuleType)):
        h.update(repr(obj).encode())
    elif isinstance(obj, types.MethodType):
        _fingerprint(obj.__func__, h, seen, depth + 1)
        _fingerprint(obj.__self__, h, seen, depth + 1)
    elif isinstance(obj, ct.InputOutputSystem):
        _system_fingerprint(obj, h, seen, depth + 1)
    elif is_dataclass(obj):
        _class_fingerprint(type(obj), h, seen, depth)  # its methods too: a cell run again
        for f in fields(obj):
            _fingerprint(getattr(obj, f.name), h, seen, depth + 1)
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("hfvctl"):
        h.update(type(obj).__qualname__.encode())
        _fingerprint(vars(obj), h, seen, depth + 1)
    else:
        raise _NoKey  # an object we cannot see into: no sharing, trace it for itself


#: Top-level packages whose classes change only with a new process: named, not read.
_LIBRARIES = frozenset({"numpy", "scipy", "casadi", "control", "hfvctl"}) | frozenset(
    getattr(_interpreter, "stdlib_module_names", ()))


def _module_members(module: types.ModuleType, names: set, h, seen: set, depth: int) -> None:
    """A module by name and, for a module of your own, the members of it that code naming
    ``names`` reads (``mod.helper``: changed by ``importlib.reload``)."""
    h.update(repr(module).encode())
    if _library(module.__name__):
        return
    members = vars(module)
    for attr in sorted(names & members.keys()):
        if not isinstance(members[attr], types.ModuleType):
            h.update(attr.encode())
            _fingerprint(members[attr], h, seen, depth + 1)


def _library(module_name) -> bool:
    return str(module_name).split(".")[0] in _LIBRARIES


def _class_fingerprint(cls: type, h, seen: set, depth: int) -> None:
    """A class by name and, for a class of your own, the functions it defines (its own and
    its bases'): a class redefined under its name is another class."""
    h.update(f"{cls.__module__}.{cls.__qualname__}".encode())
    if _library(cls.__module__):
        return
    if id(cls) in seen:
        h.update(b"<recursion>")
        return
    seen.add(id(cls))
    for base in cls.__mro__:
        if base is object or _library(base.__module__):
            continue
        for name, member in sorted(vars(base).items()):
            if isinstance(member, (staticmethod, classmethod)):
                member = member.__func__
            elif isinstance(member, property):
                member = member.fget
            if isinstance(member, types.FunctionType):
                h.update(name.encode())
                _fingerprint(member, h, seen, depth + 1)


def _global_names(code: types.CodeType) -> set:
    names = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            names |= _global_names(c)
    return names


_CODE_DIGESTS: dict = {}


def _code(code: types.CodeType, h) -> None:
    digest = _CODE_DIGESTS.get(code)
    if digest is None:  # code objects are immutable: one digest each
        part = hashlib.sha256(code.co_code)
        part.update(repr(code.co_names).encode())
        for c in code.co_consts:
            if isinstance(c, types.CodeType):
                _code(c, part)
            else:
                part.update(repr(c).encode())
        digest = _CODE_DIGESTS[code] = part.digest()
        if len(_CODE_DIGESTS) > 4096:
            _CODE_DIGESTS.clear()
    h.update(digest)


def _structure(tree, h) -> None:
    """The params tree with numeric elements as placeholders (their values are parameters)."""
    if _numeric(tree):
        h.update(b"<p>")
    elif isinstance(tree, np.ndarray) and tree.dtype.kind in "iuf":
        h.update(f"<p{tree.shape}>".encode())
    elif isinstance(tree, dict):
        h.update(b"dict")
        for k in sorted(tree, key=str):
            h.update(repr(k).encode())
            _structure(tree[k], h)
    elif isinstance(tree, (tuple, list)):
        h.update(type(tree).__qualname__.encode())
        if _floats(tree):  # the same bytes as one placeholder per element
            h.update(b"<p>" * len(tree))
            return
        for v in tree:
            _structure(v, h)
    else:
        _fingerprint(tree, h, set())


def _system_fingerprint(sys, h, seen, depth=0) -> None:
    h.update(type(sys).__name__.encode())
    h.update(repr((sys.name, list(sys.state_labels), list(sys.input_labels),
                   list(sys.output_labels))).encode())
    if isinstance(sys, ct.InterconnectedSystem):
        for m in (sys.connect_map, sys.input_map, sys.output_map):
            _fingerprint(np.asarray(m, dtype=float), h, seen, depth + 1)
        for sub in sys.syslist:
            _system_fingerprint(sub, h, seen, depth + 1)
    elif isinstance(sys, ct.StateSpace):
        if sys.isdtime(strict=True):
            raise _NoKey
        for m in (sys.A, sys.B, sys.C, sys.D):
            _fingerprint(np.asarray(m), h, seen, depth + 1)
    elif isinstance(sys, ct.NonlinearIOSystem):
        _fingerprint(sys.updfcn, h, seen, depth + 1)
        _fingerprint(sys.outfcn, h, seen, depth + 1)
        _fingerprint(sys.dt, h, seen, depth + 1)
    else:
        raise _NoKey


def _base_key(sys, call) -> str | None:
    h = hashlib.sha256()
    # python-control hands every block each key of the call and of the interconnections
    # above it: the same value's structure is hashed once per key, not once per block
    digests: dict = {}
    try:
        _system_fingerprint(sys, h, set())
        for _, path, values, sources in _leaf_params(sys, call):
            h.update(repr(path).encode())
            for k in sorted(values, key=str):
                h.update(repr((k, sources[k])).encode())
                slot = (sources[k], k)
                if slot not in digests:
                    part = hashlib.sha256()
                    _structure(values[k], part)
                    digests[slot] = part.digest()
                h.update(digests[slot])
    except _NoKey:
        return None
    return h.hexdigest()


#: base key -> the parameter elements found to be structure ((source, key), index)
_STRUCTURAL: dict[str, frozenset] = {}


def _full_key(base: str, structural: frozenset, table: dict) -> str:
    h = hashlib.sha256(base.encode())
    for slot, j in sorted(structural, key=repr):
        h.update(repr((slot, j)).encode())
        _fingerprint(table[slot][j], h, set())
    return h.hexdigest()


def structure_key(sys: ct.InputOutputSystem, params: dict | None = None) -> str | None:
    """A digest of everything in ``sys`` (called with ``params``) but its parameter values,
    or ``None`` if unknowable.

    Two systems with the same key trace to the same function; ``None`` means a block
    holds an object whose contents cannot be inspected (it is then traced for
    itself, never shared). Parameter elements found to be structure
    (``if ki != 0``) enter with their values.
    """
    sys = _as_system(sys)
    base = _base_key(sys, params)
    if base is None:
        return None
    return _full_key(base, _STRUCTURAL.get(base, frozenset()), _slot_values(sys, params))


# --------------------------------------------------------------------------- tracing


@dataclass(frozen=True)
class TracedSystem:
    """One CasADi function for a whole python-control system."""

    function: object
    """``casadi.Function`` ``(t, x, u, p) -> (dx, y)``."""
    state_labels: tuple[str, ...]
    input_labels: tuple[str, ...]
    output_labels: tuple[str, ...]
    nparams: int
    key: str | None
    """:func:`structure_key` of the traced system."""
    layout: tuple = ()
    """``((source, key), index)`` of each element of ``p``."""
    structural: frozenset = frozenset()
    """Parameter elements traced as constants (a condition, index or size read them)."""
    signals: object = None
    """For an interconnection, ``casadi.Function`` ``(t, x, u, p) -> u_int``: the inputs of
    its blocks, in python-control's order (``ulist`` of ``_compute_static_io``)."""

    @property
    def nstates(self) -> int:
        return len(self.state_labels)

    def parameter_values(self, sys, params: dict | None = None) -> np.ndarray:
        """``p`` for ``sys`` called with ``params`` (a system of this structure)."""
        table = _slot_values(_as_system(sys), params)
        try:
            return np.array([table[slot][j] for slot, j in self.layout], dtype=float)
        except (KeyError, IndexError):
            raise ValueError("this system's parameters do not fit the trace: it is not of "
                             "the traced structure") from None

    def dynamics(self, t, x, u, p) -> np.ndarray:
        """ẋ at one point, as a float array."""
        return self.function(t, x, u, p)[0].full().ravel()

    def output(self, t, x, u, p) -> np.ndarray:
        """y at one point, as a float array."""
        return self.function(t, x, u, p)[1].full().ravel()


def _objects(sx, n: int) -> np.ndarray:
    arr = np.empty(n, dtype=object)
    for i in range(n):
        arr[i] = sx[i]
    return arr


def _column(value, n: int, what: str):
    """A block's return value as an SX column of length ``n``."""
    ca = casadi_module()
    if isinstance(value, (ca.SX, ca.DM)):
        col = ca.reshape(ca.SX(value), -1, 1)
    else:
        arr = np.asarray(value, dtype=object).ravel()
        col = ca.vertcat(*[v if isinstance(v, ca.SX) else ca.SX(_plain(v)) for v in arr]) \
            if arr.size else ca.SX(0, 1)
    if col.numel() != n:
        raise ValueError(f"{what} returned {col.numel()} values, expected {n}")
    return col


def _plain(v):
    ca = casadi_module()
    if isinstance(v, (ca.SX, ca.DM, ca.MX)):
        return v
    if isinstance(v, (complex, np.complexfloating)):
        if v.imag != 0:
            raise ValueError("a complex value in the block's result")
        v = v.real
    return float(v)


def _user_frame(frames) -> traceback.FrameSummary | None:
    """The innermost frame of the block's own code (not numpy, CasADi, scipy or this module)."""
    for fr in reversed(list(frames)):
        f = fr.filename.replace("\\", "/")
        if any(part in f for part in ("/casadi/", "/numpy/", "/scipy/", "/hfvctl/sim/tracing.py",
                                      "<__array_function__")):
            continue
        return fr
    return None


def _where(fr) -> str | None:
    if fr is None:
        return None
    line = fr.line or linecache.getline(fr.filename, fr.lineno).strip()
    return f"{fr.filename}:{fr.lineno}: {line}" if line else f"{fr.filename}:{fr.lineno}"


def _explain(use: _SymbolicUse | None, exc: BaseException, stack) -> tuple[str, str]:
    """(construct, fix) for a failed trace."""
    fr = _user_frame(stack)
    line = (fr.line or "") if fr is not None else ""
    in_scipy = any("/scipy/" in f.filename.replace("\\", "/") for f in stack)
    if use is not None:
        m = re.search(r"\bmath\.(\w+)", line)
        for module, fname in use.callees.values():
            if module in ("math", "cmath") and use.kind in ("float()", "complex()", "int()"):
                return (f"{module}.{fname} of a signal", f"use np.{fname}")
            if module.startswith("scipy"):
                in_scipy = True
        if in_scipy:
            return ("a scipy function (an interpolator?) called on a signal",
                    "use hfvctl.sim.tracing.lookup_table(grid, values) for a table, or numpy")
        if m and use.kind in ("float()", "int()", "complex()"):
            return (f"math.{m.group(1)} of a signal", f"use np.{m.group(1)}")
        if use.kind == "float()" and re.search(r"\w\s*\[[^]]*\]\s*=[^=]", line):
            return ("a signal stored into a float array (a = np.zeros(n); a[i] = signal)",
                    "build the result with np.array([...]) or np.zeros(n, dtype=object)")
        if use.kind == "a truth value":
            return ("a Python `if`, `while`, `and`/`or`, `min`, `max` or comparison on a "
                    "signal value", "use hfvctl.sim.tracing.select(cond, a, b), or np.maximum / "
                    "np.minimum on scalars")
        if use.kind in ("an index", "int()"):
            return ("int() of a signal or a signal used as an index (an integer lookup such "
                    "as alpha[int(gear) - 1])", "use select() chains or "
                    "hfvctl.sim.tracing.lookup_table")
        return (f"{use.kind} of a signal", "keep it symbolic (drop the conversion)")
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if "setting an array element with a sequence" in msg:
        return ("a signal stored into a float array (np.zeros(n) then a[i] = signal, or "
                "dtype=float)", "build the result with np.array([...]) or dtype=object")
    if "truth value" in msg:
        return ("np.maximum / np.minimum / np.sign / np.where on an object array, or a "
                "comparison of arrays of signals", "apply them to scalar signals, or use "
                "hfvctl.sim.tracing.select")
    if in_scipy:
        return ("a scipy function (an interpolator?) called on a signal",
                "use hfvctl.sim.tracing.lookup_table(grid, values) for a table, or numpy")
    return (f"{type(exc).__name__}: {msg}"[:300], "see hfvctl.sim.tracing for what a block may "
            "do")


def _find_use(exc: BaseException) -> _SymbolicUse | None:
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, _SymbolicUse):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


class _NeedStructure(Exception):
    def __init__(self, elements):
        super().__init__("structure")
        self.elements = frozenset(elements)


def _nonfinite_constant(fn) -> bool:
    ca = casadi_module()
    for k in range(fn.n_instructions()):
        if fn.instruction_id(k) == ca.OP_CONST and not math.isfinite(fn.instruction_constant(k)):
            return True
    return False


class _Context:
    """What every block of one trace shares: the parameter symbols and the structure."""

    def __init__(self, sys, call, structural: frozenset):
        ca = casadi_module()
        self.table = _slot_values(sys, call)
        self.structural = structural
        self.layout = tuple((slot, j) for slot, vals in self.table.items()
                            for j in range(len(vals)) if (slot, j) not in structural)
        self.index = {e: i for i, e in enumerate(self.layout)}
        # one named symbol per element (a vector of length 1 would drop the index)
        self.p = ca.vertcat(*[ca.SX.sym(f"{_P_NAME}_{i}") for i in range(len(self.layout))]) \
            if self.layout else ca.SX(0, 1)
        self.call = call

    def params_for(self, values: dict, sources: dict, extra: frozenset = frozenset()) -> dict:
        out = {}
        for k in sorted(values, key=str):
            slot = (sources[k], k)

            def element(j, v, slot=slot):
                if (slot, j) in self.structural or (slot, j) in extra:
                    return v
                return self.p[self.index[(slot, j)]]

            out[k] = _rebuild(values[k], element, [0])
        return {k: out[k] for k in values}  # python-control's key order

    def elements_of(self, expr) -> tuple[set, bool]:
        """The parameter elements ``expr`` reads, and whether it reads anything else."""
        ca = casadi_module()
        found, other = set(), False
        for s in ca.symvar(ca.SX(expr)):
            name = s.name()
            if name.startswith(_P_NAME + "_"):
                found.add(self.layout[int(name.rsplit("_", 1)[1])])
            else:
                other = True
        return found, other


class _Block:
    """One leaf block traced alone: SX functions of (t, x, u, p) and the feedthrough sparsity."""

    def __init__(self, sys, values: dict, sources: dict, name: str, ctx: _Context):
        ca = casadi_module()
        self.sys, self.name = sys, name
        nx, nu, ny = sys.nstates, sys.ninputs, sys.noutputs
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        if isinstance(sys, ct.StateSpace):
            if sys.isdtime(strict=True):
                raise UntraceableBlock(name, "a discrete-time block",
                                       fix="the engine integrates continuous time only")
            mats = [np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D)]
            if any(np.iscomplexobj(m) for m in mats):
                raise UntraceableBlock(name, "a state space with complex matrices")
            A, B, C, D = (np.asarray(m, float) for m in mats)
            xo, uo = _objects(x, nx), _objects(u, nu)
            dx = _column(A @ xo + B @ uo if nx else [], nx, "the LTI block")
            y = _column(C @ xo + D @ uo, ny, "the LTI block")
        elif isinstance(sys, ct.NonlinearIOSystem):
            if sys.isdtime(strict=True):
                raise UntraceableBlock(name, "a discrete-time block",
                                       fix="the engine integrates continuous time only")
            dx, y = self._call(sys, values, sources, ctx, t, x, u, name)
        else:
            raise UntraceableBlock(name, f"{type(sys).__name__} is not a NonlinearIOSystem or "
                                   "StateSpace")
        self.f = ca.Function("block_f", [t, x, u, ctx.p], [dx])
        self.g = ca.Function("block_g", [t, x, u, ctx.p], [y])
        if _nonfinite_constant(self.f) or _nonfinite_constant(self.g):
            raise UntraceableBlock(name, "its traced graph holds a NaN or infinite constant",
                                   fix="a non-finite number in the block's equations would "
                                   "be integrated as it is: give the bound or value a finite "
                                   "number")
        self.reads = _feedthrough(y, u)

    @staticmethod
    def _evaluate(sys, params, t, x, u):
        ca = casadi_module()
        nx, ny = sys.nstates, sys.noutputs
        xo, uo = _objects(x, nx), _objects(u, sys.ninputs)
        with np.errstate(all="ignore"), _Guard():
            dx = _column(sys.updfcn(t, xo, uo, params), nx, "updfcn") if nx \
                else ca.SX(0, 1)
            y = x[:ny] if sys.outfcn is None else _column(sys.outfcn(t, xo, uo, params), ny,
                                                          "outfcn")
        return dx, y

    def _call(self, sys, values, sources, ctx, t, x, u, name):
        try:
            return self._evaluate(sys, ctx.params_for(values, sources), t, x, u)
        except UntraceableBlock:
            raise
        except Exception as exc:  # noqa: BLE001 - what the block did to a symbol
            use = _find_use(exc)
            if use is not None:
                found, other = ctx.elements_of(use.expr)
                if found and not other:  # `if ki != 0`: that parameter is structure
                    raise _NeedStructure(found) from None
            elif self._arrays_as_structure(sys, values, sources, ctx, t, x, u):
                raise _NeedStructure(self._needed) from None
            stack = use.stack if use is not None else traceback.extract_tb(exc.__traceback__)
            construct, fix = _explain(use, exc, stack)
            raise UntraceableBlock(name, construct, construct, fix,
                                   _where(_user_frame(stack))) from None

    def _arrays_as_structure(self, sys, values, sources, ctx, t, x, u) -> bool:
        """A numpy routine that refused object arrays: one array parameter as constants?"""
        arrays = [(sources[k], k) for k, v in values.items()
                  if isinstance(v, np.ndarray) and v.size > 1 and v.dtype.kind in "iuf"]
        candidates = [frozenset((slot, j) for j in range(len(ctx.table[slot])))
                      for slot in arrays]
        if len(candidates) > 1:
            candidates.append(frozenset().union(*candidates))
        for extra in candidates:
            try:
                self._evaluate(sys, ctx.params_for(values, sources, extra), t, x, u)
            except Exception:  # noqa: BLE001
                continue
            self._needed = extra
            return True
        return False


def _feedthrough(y, u) -> list[set]:
    """For each output, the inputs it reads directly (the sparsity of ∂y/∂u)."""
    ca = casadi_module()
    if not (y.numel() and u.numel()):
        return [set() for _ in range(y.numel())]
    sp = ca.jacobian(y, u).sparsity()
    rows, cols = sp.row(), sp.get_col()
    reads: list[set] = [set() for _ in range(y.numel())]
    for k in range(sp.nnz()):
        reads[rows[k]].add(cols[k])
    return reads


class _Composite:
    """An interconnection of traced parts, evaluated signal by signal."""

    def __init__(self, sys, parts):
        self.sys, self.parts = sys, parts
        self.connect = np.asarray(sys.connect_map, dtype=float)
        self.input_map = np.asarray(sys.input_map, dtype=float)
        self.output_map = np.asarray(sys.output_map, dtype=float)

    def evaluate(self, t, x, u, p):
        """(dx, y, u_int) as lists of SX scalars, given lists x, u and the parameter vector
        p; u_int are the blocks' inputs (python-control's ``ulist``)."""
        ca = casadi_module()
        n_in_total, n_out_total = self.connect.shape
        xs, us, ys = [], [], []
        ix = iu = iy = 0
        for part in self.parts:
            s = part.sys
            xs.append(slice(ix, ix + s.nstates))
            us.append(slice(iu, iu + s.ninputs))
            ys.append(slice(iy, iy + s.noutputs))
            ix, iu, iy = ix + s.nstates, iu + s.ninputs, iy + s.noutputs
        owner = np.empty(n_out_total, dtype=int)
        for k, sl in enumerate(ys):
            owner[sl] = k
        u_int: list = [None] * n_in_total
        y_int: list = [None] * n_out_total
        visiting: set = set()

        def output(j):
            if y_int[j] is not None:
                return y_int[j]
            k = owner[j]
            local = j - ys[k].start
            part = self.parts[k]
            if j in visiting:
                raise UntraceableBlock(part.sys.name, "algebraic loop: its output "
                                       f"{part.sys.output_labels[local]!r} depends on itself "
                                       "through the interconnection")
            visiting.add(j)
            needed = part.reads[local]
            u_part = [signal(us[k].start + i) if i in needed else 0.0
                      for i in range(part.sys.ninputs)]
            y_int[j] = part.output(local, t, x[xs[k]], u_part, p)
            visiting.discard(j)
            return y_int[j]

        def signal(i):
            if u_int[i] is None:
                acc = 0.0
                for j in np.flatnonzero(self.connect[i]):
                    acc = acc + self.connect[i, j] * output(j)
                for m in np.flatnonzero(self.input_map[i]):
                    acc = acc + self.input_map[i, m] * u[m]
                u_int[i] = acc
            return u_int[i]

        for i in range(n_in_total):
            signal(i)
        dx = []
        for k, part in enumerate(self.parts):
            dx.extend(part.derivative(t, x[xs[k]], [u_int[i] for i in range(us[k].start,
                                                                          us[k].stop)], p))
        ylist = [output(j) for j in range(n_out_total)] + u_int
        y = []
        for r in range(self.output_map.shape[0]):
            acc = 0.0
            for c in np.flatnonzero(self.output_map[r]):
                acc = acc + self.output_map[r, c] * ylist[c]
            y.append(ca.SX(acc))
        return dx, y, u_int


class _Part:
    """A traced piece of the loop: SX functions ``f``, ``g`` of (t, x, u, p), its feedthrough."""

    sys: object
    f: object
    g: object
    reads: list

    def output(self, local, t, x, u, p):
        return self.g(t, _vec(x), _vec(u), p)[local]

    def derivative(self, t, x, u, p):
        if not self.sys.nstates:
            return []
        d = self.f(t, _vec(x), _vec(u), p)
        return [d[i] for i in range(self.sys.nstates)]


class _Leaf(_Part):
    def __init__(self, block: _Block):
        self.sys, self.f, self.g, self.reads = block.sys, block.f, block.g, block.reads


class _Nested(_Part):
    """A nested interconnection, as a part of its parent."""

    def __init__(self, comp: _Composite, p):
        ca = casadi_module()
        self.sys = s = comp.sys
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", s.nstates)
        u = ca.SX.sym("u", s.ninputs)
        dx, y, u_int = comp.evaluate(t, [x[i] for i in range(s.nstates)],
                                     [u[i] for i in range(s.ninputs)], p)
        yv = ca.vertcat(*y) if y else ca.SX(0, 1)
        self.reads = _feedthrough(yv, u)
        self.f = ca.Function("f", [t, x, u, p], [ca.vertcat(*dx) if dx else ca.SX(0, 1)])
        self.g = ca.Function("g", [t, x, u, p], [yv])
        self.s = ca.Function("s", [t, x, u, p], [_vec(u_int)])


def _vec(items):
    ca = casadi_module()
    items = list(items)
    return ca.vertcat(*[ca.SX(v) for v in items]) if items else ca.SX(0, 1)


def _part(sys, leaves: dict, ctx: _Context, problems: list, path=(), prefix=""):
    """A traced part (leaf or nested interconnection); blocks that fail go to ``problems``."""
    if isinstance(sys, ct.InterconnectedSystem):
        parts = [_part(sub, leaves, ctx, problems, path + (i,), f"{prefix}{sys.name}.")
                 for i, sub in enumerate(sys.syslist)]
        if any(q is None for q in parts):
            return None
        return _Nested(_Composite(sys, parts), ctx.p)
    values, sources = leaves[path]
    try:
        return _Leaf(_Block(sys, values, sources, f"{prefix}{sys.name}", ctx))
    except UntraceableBlock as exc:
        problems.append(exc)
        return None


_TRACED: dict[str, TracedSystem] = {}
_BY_OBJECT: dict = {}
_MAX_STRUCTURE_ROUNDS = 64


def trace(sys: ct.InputOutputSystem, params: dict | None = None,
          cache: bool = True) -> TracedSystem:
    """Trace ``sys`` (a NonlinearIOSystem, StateSpace, TransferFunction or
    InterconnectedSystem), as called with ``params``, into CasADi.

    Parameters
    ----------
    sys : control.InputOutputSystem
    params : dict, optional
        The call's parameters (``input_output_response(..., params=)``): they
        override every block's, as in python-control.
    cache : bool
        Reuse the function of an earlier system with the same
        :func:`structure_key` (only its parameter values may differ).

    Returns
    -------
    TracedSystem

    Raises
    ------
    UntraceableSystem
        Naming every block that does not trace, the construct and the fix.
    """
    ca = casadi_module()
    sys = _as_system(sys)
    if not isinstance(sys, ct.InputOutputSystem):
        raise ValueError(f"trace needs a python-control system, got {type(sys).__name__}")
    if params is not None and not isinstance(params, dict):
        raise ValueError(f"params must be a dict, got {type(params).__name__}")
    base = _base_key(sys, params) if cache else None
    structural = _STRUCTURAL.get(base, frozenset()) if base is not None else frozenset()
    key = _full_key(base, structural, _slot_values(sys, params)) if base is not None else None
    if key is not None and key in _TRACED:
        return _TRACED[key]
    # contents we cannot inspect (a scipy object in a closure): the same system object, called
    # with the same parameter names, is the same trace (the engine's checks still run)
    by_object = (id(sys), tuple(sorted(map(str, params or {}))))
    if cache and base is None and by_object in _BY_OBJECT:
        ref, traced = _BY_OBJECT[by_object]
        if ref() is sys:
            return traced
    leaves = {path: (values, sources) for _, path, values, sources in _leaf_params(sys, params)}
    for _ in range(_MAX_STRUCTURE_ROUNDS):
        ctx = _Context(sys, params, structural)
        problems: list = []
        try:
            part = _part(sys, leaves, ctx, problems)
        except _NeedStructure as need:
            structural = structural | need.elements
            continue
        break
    else:  # pragma: no cover - a block asking about ever more parameters
        raise UntraceableBlock(sys.name, "too many parameters used as structure")
    if problems:
        raise UntraceableSystem(problems)
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", sys.nstates)
    u = ca.SX.sym("u", sys.ninputs)
    dx, y = part.f(t, x, u, ctx.p), part.g(t, x, u, ctx.p)
    # one flat graph: blocks evaluated once per output they feed are merged again
    dx, y = ca.cse(dx), ca.cse(y)
    fn = ca.Function("closed_loop", [t, x, u, ctx.p], [dx, y], ["t", "x", "u", "p"],
                     ["dx", "y"])
    if base is not None:
        _STRUCTURAL[base] = structural
        key = _full_key(base, structural, ctx.table)
    signals = (ca.Function("signals", [t, x, u, ctx.p], [ca.cse(part.s(t, x, u, ctx.p))],
                           ["t", "x", "u", "p"], ["u_int"])
               if isinstance(part, _Nested) else None)
    traced = TracedSystem(fn, tuple(sys.state_labels), tuple(sys.input_labels),
                          tuple(sys.output_labels), len(ctx.layout), key, ctx.layout,
                          structural, signals)
    if key is not None:
        if len(_TRACED) > 256:  # systems that differ in structure every call pile up
            _TRACED.clear()
        _TRACED[key] = traced
    elif cache:
        if len(_BY_OBJECT) > 64:
            _BY_OBJECT.clear()
        # a key of its own, so that its integrators are built once too
        traced = dataclasses.replace(traced, key=f"object-{uuid.uuid4().hex}")
        _BY_OBJECT[by_object] = (weakref.ref(sys), traced)
    return traced


def forget_trace(sys: ct.InputOutputSystem, params: dict | None = None) -> bool:
    """Drop the trace kept for ``sys`` (called with ``params``), so that the next
    :func:`trace` traces it again; ``True`` if one was kept.

    The engine calls it when a kept trace disagrees with the system: what the structure
    key cannot see may have changed since it was traced (an object of your own changed in
    place, ``gain.k = 5.0``; a module member looked up by a string, ``getattr(mod,
    name)``, after ``importlib.reload``), which only a new trace can tell.
    """
    sys = _as_system(sys)
    key = structure_key(sys, params)
    if key is not None:
        return _TRACED.pop(key, None) is not None
    by_object = (id(sys), tuple(sorted(map(str, params or {}))))
    entry = _BY_OBJECT.get(by_object)
    if entry is None or entry[0]() is not sys:
        return False
    del _BY_OBJECT[by_object]
    return True


def check_traceable(sys: ct.InputOutputSystem,
                    params: dict | None = None) -> UntraceableBlock | None:
    """``None`` if ``sys`` traces, else the :class:`UntraceableSystem` naming every block."""
    try:
        trace(sys, params=params)
    except UntraceableBlock as exc:
        return exc
    return None


# --------------------------------------------------------------------------- comparison

#: Largest relative difference (per entry, scale max(|ref|, 1e-6·max(‖ref‖∞, 1))) between a
#: trace and python-control's evaluation that is still rounding: CasADi orders the same
#: operations differently (a few ulp of the largest term); a wrong term is O(1).
COMPARE_TOL = 1e-7


def _difference(a: np.ndarray, b: np.ndarray) -> float:
    """Relative difference of the columns of ``a`` from ``b`` (one column a point), infinite
    where exactly one side is not finite; scale per entry max(|b|, 1e-6·max(‖b‖∞, 1))."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim < 2:
        a, b = a.reshape(-1, 1), b.reshape(-1, 1)
    if a.shape != b.shape:
        return math.inf
    if not a.size:
        return 0.0
    fa, fb = np.isfinite(a), np.isfinite(b)
    if np.any(fa != fb):
        return math.inf
    with np.errstate(invalid="ignore"):
        bb = np.where(fb, b, 0.0)
        col = np.maximum(np.max(np.abs(bb), axis=0), 1.0)
        scale = np.maximum(np.abs(bb), 1e-6 * col)
        rel = np.where(fb, np.abs(np.where(fa, a, 0.0) - bb) / scale, 0.0)
    return float(np.max(rel))


_COMPARE_MAPS: dict = {}


def _mapped(traced: TracedSystem, n: int):
    """``(t, x, u, p) -> (dx, y[, u_int])`` over ``n`` points in one CasADi call."""
    key = (id(traced.function), n)
    if key not in _COMPARE_MAPS or _COMPARE_MAPS[key][0] is not traced.function:
        if len(_COMPARE_MAPS) > 64:
            _COMPARE_MAPS.clear()
        F = traced.function
        if traced.signals is not None:
            ca = casadi_module()
            args = [ca.SX.sym(nm, F.size1_in(i)) for i, nm in enumerate(("t", "x", "u", "p"))]
            F = ca.Function("compared", args, [*F(*args), traced.signals(*args)])
        _COMPARE_MAPS[key] = (traced.function, F.map(n))
    return _COMPARE_MAPS[key][1]


def _call_mapped(fn, *columns: np.ndarray) -> list[np.ndarray]:
    """``fn`` (a CasADi map over points, one column a point) on numpy arrays through
    CasADi's buffers: converting to and from ``DM`` element by element costs more than
    the evaluation."""
    n = columns[0].shape[1]
    args = [np.ascontiguousarray(c.T) for c in columns]  # column-major = the transposes
    out = [np.empty((n, fn.size1_out(i))) for i in range(fn.n_out())]
    buf, evaluate = fn.buffer()
    for i, a in enumerate(args):
        buf.set_arg(i, memoryview(a))
    for i, o in enumerate(out):
        buf.set_res(i, memoryview(o))
    evaluate()
    return [o.T for o in out]


def compare(traced: TracedSystem, sys, points, params: dict | None = None,
            p: np.ndarray | None = None) -> float:
    """Largest difference of the traced ẋ, y from ``sys.dynamics`` / ``sys.output`` over
    ``points`` (``(t, x, u)`` triples), with ``params`` as in python-control.

    For an interconnection the trace also gives its blocks' inputs ``u_int``: each block's
    own ``_out`` and ``_rhs`` are evaluated once at them, and python-control's connection
    maps applied to those outputs must give ``u_int`` back. Those are the equations
    python-control's ``_compute_static_io`` iterates to their one solution (the trace has
    no algebraic loop), so the check is python-control's evaluation with one pass per
    point instead of one per feed-through level.

    NaN-aware: a non-finite value on one side only is ``inf``, and so is a failing
    evaluation of ``sys`` on floats; the result is never NaN.
    """
    sys = _as_system(sys)
    p = traced.parameter_values(sys, params) if p is None else p
    points = list(points)
    if not points:
        return 0.0
    n = len(points)
    ts = np.array([float(t) for t, _, _ in points])
    xs = np.column_stack([np.asarray(x, dtype=float).ravel() for _, x, _ in points]) \
        if traced.nstates else np.zeros((0, n))
    us = np.column_stack([np.asarray(u, dtype=float).ravel() for _, _, u in points]) \
        if len(traced.input_labels) else np.zeros((0, n))
    res = _call_mapped(_mapped(traced, n), ts.reshape(1, -1), xs, us,
                       np.broadcast_to(p.reshape(-1, 1), (p.size, n)))
    D, Y = res[0], res[1]
    one_pass = traced.signals is not None and _plain_interconnection(sys)
    refs = []
    with np.errstate(all="ignore"):
        try:
            if one_pass:
                S = res[2]
                sys._update_params(params)
                for k, (t, _, _) in enumerate(points):
                    refs.append(_one_pass(sys, t, xs[:, k], us[:, k], S[:, k]))
            else:
                for t, x, u in points:
                    refs.append(_own_evaluation(sys, t, np.asarray(x, dtype=float),
                                                np.asarray(u, dtype=float), params))
        except Exception:  # noqa: BLE001 - the system itself fails on floats there
            return math.inf
    worst = max(_difference(D, np.column_stack([r[0] for r in refs])),
                _difference(Y, np.column_stack([r[1] for r in refs])))
    if one_pass:
        worst = max(worst, _difference(S, np.column_stack([r[2] for r in refs])))
    return worst if math.isfinite(worst) else math.inf


def _one_pass(sys, t, x, u, u_int):
    """python-control's dynamics and output of an interconnection (params already set) with
    its blocks' inputs ``u_int``, and the inputs its connection maps make of their outputs."""
    noutputs = sys.connect_map.shape[1]
    ylist = np.empty(noutputs + u_int.size)
    dx = np.zeros(sys.nstates)
    ix = iu = iy = 0
    for sub in sys.syslist:
        xs_, us_ = x[ix:ix + sub.nstates], u_int[iu:iu + sub.ninputs]
        ylist[iy:iy + sub.noutputs] = np.asarray(sub._out(t, xs_, us_), dtype=float).ravel()
        if sub.nstates:
            dx[ix:ix + sub.nstates] = sub._rhs(t, xs_, us_)
        ix, iu, iy = ix + sub.nstates, iu + sub.ninputs, iy + sub.noutputs
    ylist[noutputs:] = u_int
    back = sys.connect_map @ ylist[:noutputs] + sys.input_map @ u
    return dx, np.asarray(sys.output_map @ ylist, dtype=float), back


def _plain_interconnection(sys) -> bool:
    """An interconnection evaluated by python-control's own ``_rhs`` / ``_out`` (not a
    subclass of one that evaluates itself otherwise)."""
    return (isinstance(sys, ct.InterconnectedSystem)
            and type(sys)._rhs is ct.InterconnectedSystem._rhs
            and type(sys)._out is ct.InterconnectedSystem._out)


def _own_evaluation(sys, t, x, u, params):
    """``sys.dynamics`` and ``sys.output`` at one point, python-control's own code: for an
    interconnection its ``_rhs`` and ``_out`` steps with the static signals found once."""
    if not _plain_interconnection(sys):
        return (np.asarray(sys.dynamics(t, x, u, params), dtype=float),
                np.asarray(sys.output(t, x, u, params), dtype=float))
    sys._update_params(params)
    ulist, ylist = sys._compute_static_io(t, x, u)
    dx = np.zeros(sys.nstates)
    ix = iu = 0
    for sub in sys.syslist:
        if sub.nstates:
            dx[ix:ix + sub.nstates] = sub._rhs(t, x[ix:ix + sub.nstates],
                                               ulist[iu:iu + sub.ninputs])
        ix, iu = ix + sub.nstates, iu + sub.ninputs
    return dx, np.asarray(sys.output_map @ ylist, dtype=float)


def nearby_points(t: float, x, u, n: int = 2) -> list:
    """``(t, x, u)`` and points nearby: every state moved by up to 0.1 %, unevenly, so that
    differences of states (V − V_ref) move too."""
    x = np.asarray(x, dtype=float)
    out = [(t, x, u)]
    for k in range(1, n):
        nudge = 1e-3 * np.sin(k * np.arange(1.0, x.size + 1.0))
        out.append((t, x * (1.0 + nudge) + 0.1 * nudge, u))
    return out
