"""Compile a python-control system into one CasADi function by tracing it.

:func:`trace` calls every block's own ``updfcn`` / ``outfcn`` once on CasADi
``SX`` symbols (an LTI block through its matrices), routes the signals with
the interconnected system's ``connect_map``, ``input_map`` and
``output_map``, and returns a :class:`TracedSystem`: one
``casadi.Function`` ``(t, x, u, p) -> (dx, y)`` equal to the system's
``dynamics`` and ``output``. Nested interconnections trace too.

Direct feedthrough is resolved per signal, not per block: each block is
traced alone first, the sparsity of its outputs in its inputs says which
output reads which input, and the internal signals are then evaluated in
topological order. (With static actuators the controller and plant blocks
form a cycle although no signal does.) A true algebraic loop is refused.

**What varies from run to run enters as parameters.** Every float in a
block's python-control ``params`` (``ct.nlsys(..., params={...})``, nested
in tuples, named tuples, lists and dicts) becomes an element of ``p``;
:func:`parameter_values` reads them from another system of the same
structure. Booleans, integers, strings and arrays stay constants of the
graph. Everything else a block's functions close over is baked in, and is
part of :func:`structure_key`, so two systems share a compiled function
only if they differ in parameter values alone.

**The contract for a block of your own** (:func:`check_traceable` names the
first block that breaks it, and why):

* ``x`` and ``u`` arrive as numpy object arrays of scalar symbols: index,
  slice, unpack (``*u``), ``@`` with float matrices, ``np.array``,
  ``np.stack`` and arithmetic all work;
* numpy functions of one scalar or of an object array work (``np.sin``,
  ``np.exp``, ``np.sqrt``, ``np.abs``, ``np.arcsin``, ``np.tanh``, ...);
  ``np.maximum``, ``np.minimum``, ``np.clip``, ``np.sign`` work on *scalar*
  signals (``np.maximum(u[0], 1.0)``), not on object arrays;
* no Python ``if``, ``min``, ``max``, ``abs``-free branching on a signal
  value, no ``math.*`` function or ``float()`` of a signal: use
  ``np.maximum`` / ``np.minimum`` / ``np.abs`` on scalars, or
  :func:`select` (``select(cond, a, b)``) for a branch;
* numbers that change between runs go in the block's ``params`` (they
  become parameters); ``if`` on a structural constant (a flag of the
  design, not a signal) is fine.

A loop that does not trace runs on python-control's own ``dynamics``
(:mod:`hfvctl.scenarios`), with one warning naming the block.

Examples
--------
>>> import numpy as np, control as ct
>>> from hfvctl.tracing import trace
>>> sys = ct.nlsys(lambda t, x, u, p: -p["a"] * x + u, None, states=1, inputs=1,
...                outputs=1, params={"a": 2.0})
>>> ts = trace(sys)
>>> float(ts.dynamics(0.0, [1.0], [0.5], [2.0])[0])
-1.5
"""

from __future__ import annotations

import hashlib
import math
import types
from dataclasses import dataclass, fields, is_dataclass

import control as ct
import numpy as np

__all__ = ["TracedSystem", "UntraceableBlock", "trace", "parameter_values", "structure_key",
           "check_traceable", "select", "casadi_module"]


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
    >>> from hfvctl.tracing import select
    >>> select(2.0 > 1.0, 3.0, 4.0)
    3.0
    """
    if isinstance(condition, (bool, np.bool_)) or isinstance(condition, np.ndarray):
        return np.where(condition, if_true, if_false) if isinstance(condition, np.ndarray) \
            else (if_true if condition else if_false)
    ca = casadi_module()
    return ca.if_else(condition, if_true, if_false)


class UntraceableBlock(ValueError):
    """A block that cannot be traced into CasADi: ``block`` names it, ``reason`` says why."""

    def __init__(self, block: str, reason: str):
        super().__init__(f"block {block!r} does not trace: {reason}")
        self.block, self.reason = block, reason


# --------------------------------------------------------------------------- parameters


def _is_param(v) -> bool:
    return isinstance(v, (float, np.floating)) and not isinstance(v, bool)


def _leaves(tree, out: list) -> None:
    """Float leaves of ``tree`` in a fixed order (dict keys sorted)."""
    if _is_param(tree):
        out.append(float(tree))
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            _leaves(tree[k], out)
    elif isinstance(tree, (tuple, list)):
        for v in tree:
            _leaves(v, out)


def _rebuild(tree, symbols, pos: list):
    """``tree`` with its float leaves replaced by ``symbols`` (same order as :func:`_leaves`)."""
    if _is_param(tree):
        s = symbols[pos[0]]
        pos[0] += 1
        return s
    if isinstance(tree, dict):
        return {k: _rebuild(tree[k], symbols, pos) for k in sorted(tree, key=str)}
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):  # a NamedTuple
        return type(tree)(*(_rebuild(v, symbols, pos) for v in tree))
    if isinstance(tree, (tuple, list)):
        return type(tree)(_rebuild(v, symbols, pos) for v in tree)
    return tree


def _block_params(sys, inherited: dict) -> dict:
    # the block's own parameters, with the values an enclosing interconnection gives them
    # (interconnect merges every block's params into its own, as _update_params reads them)
    own = dict(getattr(sys, "params", None) or {})
    return {k: inherited.get(k, v) for k, v in own.items()}


def _subsystems(sys, inherited: dict):
    """(block, its params) in state order, flattened through nested interconnections."""
    if isinstance(sys, ct.InterconnectedSystem):
        inner = {**inherited, **(sys.params or {})}
        for sub in sys.syslist:
            yield from _subsystems(sub, inner)
    else:
        yield sys, _block_params(sys, inherited)


def parameter_values(sys: ct.InputOutputSystem) -> np.ndarray:
    """The parameter vector ``p`` of ``sys`` for its :class:`TracedSystem` (same order)."""
    out: list = []
    for block, params in _subsystems(sys, {}):
        if isinstance(block, ct.NonlinearIOSystem):
            _leaves(params, out)
    return np.array(out, dtype=float)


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
    elif isinstance(obj, (np.floating, np.integer, np.bool_)):
        h.update(repr(obj.item()).encode() if not isinstance(obj, np.floating)
                 else float(obj).hex().encode())
    elif isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise _NoKey
        h.update(str((obj.dtype.str, obj.shape)).encode())
        h.update(np.ascontiguousarray(obj).tobytes())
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
        for cell in obj.__closure__ or ():
            try:
                value = cell.cell_contents
            except ValueError:  # an empty cell
                value = None
            _fingerprint(value, h, seen, depth + 1)
    elif isinstance(obj, (types.BuiltinFunctionType, np.ufunc, types.ModuleType, type)):
        h.update(repr(obj).encode())
    elif isinstance(obj, types.MethodType):
        _fingerprint(obj.__func__, h, seen, depth + 1)
        _fingerprint(obj.__self__, h, seen, depth + 1)
    elif isinstance(obj, ct.InputOutputSystem):
        _system_fingerprint(obj, h, seen, depth + 1)
    elif is_dataclass(obj):
        h.update(type(obj).__qualname__.encode())
        for f in fields(obj):
            _fingerprint(getattr(obj, f.name), h, seen, depth + 1)
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("hfvctl"):
        h.update(type(obj).__qualname__.encode())
        _fingerprint(vars(obj), h, seen, depth + 1)
    else:
        raise _NoKey  # an object we cannot see into: no sharing, trace it for itself


def _code(code: types.CodeType, h) -> None:
    h.update(code.co_code)
    h.update(repr(code.co_names).encode())
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            _code(c, h)
        else:
            h.update(repr(c).encode())


def _structure(tree, h) -> None:
    """The params tree with float leaves as placeholders (their values are parameters)."""
    if _is_param(tree):
        h.update(b"<p>")
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            h.update(repr(k).encode())
            _structure(tree[k], h)
    elif isinstance(tree, (tuple, list)):
        h.update(type(tree).__name__.encode())
        for v in tree:
            _structure(v, h)
    else:
        _fingerprint(tree, h, set())


def _system_fingerprint(sys, h, seen, depth=0, inherited=None) -> None:
    h.update(type(sys).__name__.encode())
    h.update(repr((sys.name, list(sys.state_labels), list(sys.input_labels),
                   list(sys.output_labels))).encode())
    if isinstance(sys, ct.InterconnectedSystem):
        for m in (sys.connect_map, sys.input_map, sys.output_map):
            _fingerprint(np.asarray(m, dtype=float), h, seen, depth + 1)
        inner = {**(inherited or {}), **(sys.params or {})}
        for sub in sys.syslist:
            _system_fingerprint(sub, h, seen, depth + 1, inner)
    elif isinstance(sys, ct.StateSpace):
        for m in (sys.A, sys.B, sys.C, sys.D):
            _fingerprint(np.asarray(m, dtype=float), h, seen, depth + 1)
    elif isinstance(sys, ct.NonlinearIOSystem):
        _fingerprint(sys.updfcn, h, seen, depth + 1)
        _fingerprint(sys.outfcn, h, seen, depth + 1)
        _structure(_block_params(sys, inherited or {}), h)
    else:
        raise _NoKey


def structure_key(sys: ct.InputOutputSystem) -> str | None:
    """A digest of everything in ``sys`` but its parameter values, or ``None`` if unknowable.

    Two systems with the same key trace to the same function; ``None`` means
    a block holds an object whose contents cannot be inspected (it is then
    traced for itself, never shared).
    """
    h = hashlib.sha256()
    try:
        _system_fingerprint(sys, h, set())
    except _NoKey:
        return None
    return h.hexdigest()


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

    @property
    def nstates(self) -> int:
        return len(self.state_labels)

    def dynamics(self, t, x, u, p) -> np.ndarray:
        """ẋ at one point, as a float array."""
        return np.array(self.function(t, x, u, p)[0], dtype=float).ravel()

    def output(self, t, x, u, p) -> np.ndarray:
        """y at one point, as a float array."""
        return np.array(self.function(t, x, u, p)[1], dtype=float).ravel()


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
        col = ca.vertcat(*[ca.SX(v) if not isinstance(v, ca.SX) else v for v in arr]) \
            if arr.size else ca.SX(0, 1)
    if col.numel() != n:
        raise ValueError(f"{what} returned {col.numel()} values, expected {n}")
    return col


class _Block:
    """One leaf block traced alone: SX functions of (t, x, u, p) and the feedthrough sparsity."""

    def __init__(self, sys, params: dict, name: str):
        ca = casadi_module()
        self.sys, self.name = sys, name
        nx, nu, ny = sys.nstates, sys.ninputs, sys.noutputs
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        if isinstance(sys, ct.StateSpace):
            if sys.isdtime(strict=True):
                raise UntraceableBlock(name, "discrete-time block")
            A, B = np.asarray(sys.A, float), np.asarray(sys.B, float)
            C, D = np.asarray(sys.C, float), np.asarray(sys.D, float)
            xo, uo = _objects(x, nx), _objects(u, nu)
            dx = _column(A @ xo + B @ uo if nx else [], nx, "the LTI block")
            y = _column(C @ xo + D @ uo, ny, "the LTI block")
            self.nparams, p = 0, ca.SX(0, 1)
        elif isinstance(sys, ct.NonlinearIOSystem):
            if sys.isdtime(strict=True):
                raise UntraceableBlock(name, "discrete-time block")
            leaves: list = []
            _leaves(params, leaves)
            self.nparams = len(leaves)
            p = ca.SX.sym("p", self.nparams)
            sym_params = _rebuild(params, [p[i] for i in range(self.nparams)], [0])
            xo, uo = _objects(x, nx), _objects(u, nu)
            try:
                with np.errstate(all="ignore"):
                    dx = _column(sys.updfcn(t, xo, uo, sym_params), nx, "updfcn") if nx \
                        else ca.SX(0, 1)
                    if sys.outfcn is None:
                        y = x[:ny]
                    else:
                        y = _column(sys.outfcn(t, xo, uo, sym_params), ny, "outfcn")
            except UntraceableBlock:
                raise
            except Exception as exc:  # what the block did to a symbol, in one line
                raise UntraceableBlock(name, _reason(exc)) from None
        else:
            raise UntraceableBlock(name, f"{type(sys).__name__} is not a NonlinearIOSystem or "
                                   "StateSpace")
        self.f = ca.Function("block_f", [t, x, u, p], [dx])
        self.g = ca.Function("block_g", [t, x, u, p], [y])
        self.reads = _feedthrough(y, u)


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


def _reason(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else ""
    if "truth value" in msg:
        msg = ("a Python `if`, `min`, `max` or comparison on a signal value, or np.maximum / "
               "np.minimum / np.sign on an object array (use np.maximum on scalars, or "
               "hfvctl.tracing.select)")
    elif isinstance(exc, TypeError) and ("real number" in msg or "float" in msg):
        msg = f"a math.* function or float() on a signal ({msg}); use the numpy function"
    return f"{type(exc).__name__}: {msg}"[:300]


class _Composite:
    """An interconnection of traced parts, evaluated signal by signal."""

    def __init__(self, sys, parts):
        self.sys, self.parts = sys, parts
        self.connect = np.asarray(sys.connect_map, dtype=float)
        self.input_map = np.asarray(sys.input_map, dtype=float)
        self.output_map = np.asarray(sys.output_map, dtype=float)

    def evaluate(self, t, x, u, p):
        """(dx, y) as lists of SX scalars, given lists x, u and the parameter list p."""
        ca = casadi_module()
        n_in_total, n_out_total = self.connect.shape
        # slices per part
        xs, us, ys, ps = [], [], [], []
        ix = iu = iy = ip = 0
        for part in self.parts:
            s = part.sys
            xs.append(slice(ix, ix + s.nstates))
            us.append(slice(iu, iu + s.ninputs))
            ys.append(slice(iy, iy + s.noutputs))
            ps.append(slice(ip, ip + part.nparams))
            ix, iu, iy, ip = ix + s.nstates, iu + s.ninputs, iy + s.noutputs, ip + part.nparams
        owner = np.empty(n_out_total, dtype=int)
        for k, sl in enumerate(ys):
            owner[sl] = k
        u_int: list = [None] * n_in_total
        y_int: list = [None] * n_out_total
        state = {"visiting": set()}

        def output(j):
            if y_int[j] is not None:
                return y_int[j]
            k = owner[j]
            local = j - ys[k].start
            part = self.parts[k]
            if j in state["visiting"]:
                raise UntraceableBlock(part.sys.name, "algebraic loop: its output "
                                       f"{part.sys.output_labels[local]!r} depends on itself "
                                       "through the interconnection")
            state["visiting"].add(j)
            needed = part.reads[local]
            u_part = [signal(us[k].start + i) if i in needed else 0.0
                      for i in range(part.sys.ninputs)]
            y_int[j] = part.output(local, t, x[xs[k]], u_part, p[ps[k]])
            state["visiting"].discard(j)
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
                                                                          us[k].stop)],
                                      p[ps[k]]))
        ylist = [output(j) for j in range(n_out_total)] + u_int
        y = []
        for r in range(self.output_map.shape[0]):
            acc = 0.0
            for c in np.flatnonzero(self.output_map[r]):
                acc = acc + self.output_map[r, c] * ylist[c]
            y.append(ca.SX(acc))
        return dx, y


class _Part:
    """A traced piece of the loop: SX functions ``f``, ``g`` of (t, x, u, p), its feedthrough."""

    sys: object
    nparams: int
    f: object
    g: object
    reads: list

    def output(self, local, t, x, u, p):
        return self.g(t, _vec(x), _vec(u), _vec(p))[local]

    def derivative(self, t, x, u, p):
        if not self.sys.nstates:
            return []
        d = self.f(t, _vec(x), _vec(u), _vec(p))
        return [d[i] for i in range(self.sys.nstates)]


class _Leaf(_Part):
    def __init__(self, block: _Block):
        self.sys, self.nparams = block.sys, block.nparams
        self.f, self.g, self.reads = block.f, block.g, block.reads


class _Nested(_Part):
    """A nested interconnection, as a part of its parent."""

    def __init__(self, comp: _Composite, nparams: int):
        ca = casadi_module()
        self.sys, self.nparams = comp.sys, nparams
        s = comp.sys
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", s.nstates)
        u = ca.SX.sym("u", s.ninputs)
        p = ca.SX.sym("p", nparams)
        dx, y = comp.evaluate(t, [x[i] for i in range(s.nstates)],
                              [u[i] for i in range(s.ninputs)], [p[i] for i in range(nparams)])
        yv = ca.vertcat(*y) if y else ca.SX(0, 1)
        self.reads = _feedthrough(yv, u)
        self.f = ca.Function("f", [t, x, u, p], [ca.vertcat(*dx) if dx else ca.SX(0, 1)])
        self.g = ca.Function("g", [t, x, u, p], [yv])


def _vec(items):
    ca = casadi_module()
    items = list(items)
    return ca.vertcat(*[ca.SX(v) for v in items]) if items else ca.SX(0, 1)


def _part(sys, inherited, prefix=""):
    """A traced part (leaf or nested interconnection) and its parameter count."""
    if isinstance(sys, ct.InterconnectedSystem):
        inner = {**inherited, **(sys.params or {})}
        parts = [_part(sub, inner, f"{prefix}{sys.name}.") for sub in sys.syslist]
        comp = _Composite(sys, parts)
        return _Nested(comp, sum(q.nparams for q in parts))
    return _Leaf(_Block(sys, _block_params(sys, inherited), f"{prefix}{sys.name}"))


_TRACED: dict[str, TracedSystem] = {}


def trace(sys: ct.InputOutputSystem, cache: bool = True) -> TracedSystem:
    """Trace ``sys`` (a NonlinearIOSystem, StateSpace or InterconnectedSystem) into CasADi.

    Parameters
    ----------
    sys : control.InputOutputSystem
    cache : bool
        Reuse the function of an earlier system with the same
        :func:`structure_key` (only its parameter values may differ).

    Returns
    -------
    TracedSystem

    Raises
    ------
    UntraceableBlock
        Naming the first block that does not trace, and why.
    """
    ca = casadi_module()
    if not isinstance(sys, ct.InputOutputSystem):
        raise ValueError(f"trace needs a python-control system, got {type(sys).__name__}")
    key = structure_key(sys) if cache else None
    if key is not None and key in _TRACED:
        return _TRACED[key]
    part = _part(sys, {})
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", sys.nstates)
    u = ca.SX.sym("u", sys.ninputs)
    p = ca.SX.sym("p", part.nparams)
    dx, y = part.f(t, x, u, p), part.g(t, x, u, p)
    # one flat graph: blocks evaluated once per output they feed are merged again
    dx, y = ca.cse(dx), ca.cse(y)
    fn = ca.Function("closed_loop", [t, x, u, p], [dx, y], ["t", "x", "u", "p"], ["dx", "y"])
    traced = TracedSystem(fn, tuple(sys.state_labels), tuple(sys.input_labels),
                          tuple(sys.output_labels), part.nparams, key)
    if key is not None:
        _TRACED[key] = traced
    return traced


def check_traceable(sys: ct.InputOutputSystem) -> UntraceableBlock | None:
    """``None`` if ``sys`` traces, else the :class:`UntraceableBlock` naming the first block."""
    try:
        trace(sys)
    except UntraceableBlock as exc:
        return exc
    return None


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    scale = np.maximum(np.abs(b), 1.0)
    return float(np.max(np.abs(a - b) / scale)) if a.size else 0.0


def verify(traced: TracedSystem, sys, t: float, x, u, tol: float = 1e-9) -> float:
    """Largest relative difference of the traced ẋ, y from ``sys.dynamics`` / ``sys.output``.

    Checked at ``(t, x, u)`` and at a nearby point (every state moved by up to 0.1 %, unevenly,
    so that errors that vanish at a trim show). Raises ``UntraceableBlock`` if it exceeds
    ``tol``: a block that traced but computes something else on symbols (for
    example a branch on ``isinstance(x, float)``).
    """
    p = parameter_values(sys)
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    err = 0.0
    # a fixed, uneven nudge: differences of states (V − V_ref) must move too
    nudge = 1e-3 * np.sin(np.arange(1.0, x.size + 1.0))
    for xk in (x, x * (1.0 + nudge) + 0.1 * nudge):
        with np.errstate(all="ignore"):
            d_ref = np.asarray(sys.dynamics(t, xk, u), dtype=float)
            y_ref = np.asarray(sys.output(t, xk, u), dtype=float)
        err = max(err, _rel(traced.dynamics(t, xk, u, p), d_ref),
                  _rel(traced.output(t, xk, u, p), y_ref))
    if not math.isfinite(err) or err > tol:
        raise UntraceableBlock(sys.name, f"the traced function differs from the system's own "
                               f"dynamics by {err:.2g} (relative) near the initial state")
    return err
