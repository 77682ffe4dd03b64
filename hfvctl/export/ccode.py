"""A discrete law (:class:`hfvctl.export.discrete.DiscreteLaw`) as self-contained C.

:func:`write_c` writes, into one directory,

``NAME.h``
    the API: ``NAME_default_params(params)``, ``NAME_init(state, params)``,
    ``NAME_step(state, inputs, outputs)``; the parameters as a struct with one named
    field per parameter (its origin, unit and exported value in a comment), the
    inputs and outputs with their units, the rate;
``NAME.c``
    the step: CasADi's generated code of the traced RK4 step (``NAME_casadi.c``,
    included here) called with work arrays on the stack. No heap allocation and no
    writable global state (``nm`` shows no ``D``/``B`` symbols, no ``malloc``): all
    the law remembers is in the caller's ``NAME_state``, so the functions are
    reentrant;
``NAME_casadi.c``, ``NAME_casadi.h``
    CasADi's code generator's output, unchanged;
``NAME_harness.c``
    a program that reads input vectors (CSV, one sample per line) from standard
    input and writes, per sample, the outputs and the next state with ``%.17g`` (they
    round-trip to the same doubles).

Everything compiles with ``gcc -std=c99 -pedantic -Wall -Wextra -Werror -O2``
(:data:`CFLAGS`). CasADi's generated functions keep its calling convention, whose
work-array and memory arguments a small function does not use: ``NAME.c`` includes
that file between ``#pragma GCC diagnostic`` lines that silence ``-Wunused-parameter``
for it alone.

:func:`compile_shared` builds a shared library from the same sources and
:class:`CLaw` calls it through :mod:`ctypes` (what the back-to-back tests use).
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from hfvctl._io import atomic_write_text

__all__ = ["write_c", "compile_shared", "compile_harness", "CLaw", "CFLAGS", "c_compiler",
           "UNITS", "casadi_sources"]

#: The compiler flags every generated file compiles with, warnings as errors.
CFLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2")

#: Units of the signals and states the built-in flight software reads and writes.
UNITS = {"V_c": "ft/s", "h_c": "ft", "V": "ft/s", "h": "ft", "gamma": "rad", "theta": "rad",
         "Q": "rad/s", "alpha": "rad", "Phi_cmd": "-", "delta_e_cmd": "rad", "t": "s",
         "V_filter_V_ref": "ft/s", "V_filter_V_ref_dot": "ft/s^2", "h_filter_h_ref": "ft",
         "h_filter_h_ref_dot": "ft/s"}
_FIELD_UNITS = {"Phi_ff": "-", "delta_e_ff": "rad", "alpha_ff": "rad", "ff_V0": "ft/s",
                "ff_h0": "ft", "iota_num": "-", "iota_offset": "s^2", "iota0": "-"}


def c_compiler() -> str:
    """The system C compiler (``$CC``, else ``gcc``, else ``cc``); ``ValueError`` if none."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    raise ValueError("no C compiler found (set CC, or install gcc): the export needs one to "
                     "build and check the code")


def _ident(name: str) -> str:
    s = re.sub(r"[^0-9A-Za-z_]", "_", name).strip("_")
    s = re.sub(r"_+", "_", s)
    return s if s and not s[0].isdigit() else f"p_{s}"


def _unit(name: str) -> str:
    leaf = re.sub(r"\[\d+\]$", "", name).rsplit(".", 1)[-1]
    return UNITS.get(name) or _FIELD_UNITS.get(leaf) or "the block's units"


def _fields(law) -> list[tuple[str, str, float, str]]:
    """``(C field, origin, value, unit)`` of each parameter, the law's then the initial
    state's (without t, which init sets to 0)."""
    out, seen = [], set()
    for name, value in zip(law.parameter_names, law.parameters):
        field = _ident(name)
        while field in seen:
            field += "_"
        seen.add(field)
        out.append((field, name, float(value), _unit(name)))
    for label, value in zip(law.state_labels[:-1], law.initial_state[:-1]):
        field = _ident(f"x0_{label}")
        while field in seen:
            field += "_"
        seen.add(field)
        out.append((field, f"initial state {label}", float(value), UNITS.get(label, "-")))
    return out


def _header(law, name: str, fields) -> str:
    up = name.upper()
    n, m, k = len(law.state_labels), len(law.input_labels), len(law.output_labels)
    ins = "\n".join(f" *   inputs[{i}]  {s} [{UNITS.get(s, '-')}]"
                    for i, s in enumerate(law.input_labels))
    outs = "\n".join(f" *   outputs[{i}] {s} [{UNITS.get(s, '-')}]"
                     for i, s in enumerate(law.output_labels))
    states = "\n".join(f" *   x[{i}] {s} [{UNITS.get(s, '-')}]"
                       for i, s in enumerate(law.state_labels))
    members = "\n".join(f"    double {f}; /* {origin} [{unit}]: {value!r} */"
                        for f, origin, value, unit in fields)
    from hfvctl import __version__

    return f"""/* {name}.h: {law.system.name} as a discrete step, written by hfvctl {__version__}.
 *
 * Rate {law.rate:g} Hz (sample time {law.period:.17g} s). The continuous states are
 * advanced over one sample by classical Runge-Kutta (RK4) in {law.substeps} substeps
 * with the inputs held (zero-order hold); the outputs are computed at the sample,
 * from the state and inputs of that sample, before the state is advanced.
 *
 * Reads, each sample:
{ins}
 * Writes, each sample:
{outs}
 * State (x; the last element is the time of the sample, read by the law):
{states}
 *
 * No heap allocation and no writable global state: everything the law remembers is in
 * the caller's {name}_state, so the functions are reentrant (one state per instance).
 * The parameters hold the design, its trim feed-forward and the initial state: C does
 * not solve trim, {name}_default_params gives the values exported.
 */
#ifndef {up}_H
#define {up}_H

#define {up}_RATE_HZ {law.rate!r}
#define {up}_N_STATES {n}
#define {up}_N_INPUTS {m}
#define {up}_N_OUTPUTS {k}
#define {up}_N_LAW_PARAMS {len(law.parameters)}
#define {up}_N_PARAMS {len(fields)}

typedef struct {{
{members}
}} {name}_params;

typedef struct {{
    double x[{up}_N_STATES];
    {name}_params params;
}} {name}_state;

/* The exported parameter values. */
void {name}_default_params({name}_params *params);
/* Start at the initial state of params (t = 0); keeps a copy of params. Returns 0. */
int {name}_init({name}_state *state, const {name}_params *params);
/* One sample: outputs from (x, inputs), then x advanced one sample. 0, or 1 on a
 * failure of the generated code. */
int {name}_step({name}_state *state, const double inputs[{up}_N_INPUTS],
                double outputs[{up}_N_OUTPUTS]);

#endif
"""


def _source(law, name: str, fields) -> str:
    up = name.upper()
    f = law.step
    sizes = {"arg": f.sz_arg(), "res": f.sz_res(), "iw": f.sz_iw(), "w": f.sz_w()}
    defaults = "\n".join(f"    params->{fld} = {value!r};" for fld, _, value, _ in fields)
    nlaw = len(law.parameters)
    x0 = "\n".join(f"    state->x[{i}] = params->{fields[nlaw + i][0]};"
                   for i in range(len(law.state_labels) - 1))
    return f"""/* {name}.c: see {name}.h. */
#include <string.h>

#include "{name}.h"

/* CasADi's generated step, unchanged; its calling convention passes work arrays and a
 * memory index that this function does not use. */
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
#include "{name}_casadi.c"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

/* the parameters are read as one array of doubles: a struct of doubles has no padding */
typedef char {name}_params_are_doubles[
    (sizeof({name}_params) == {up}_N_PARAMS * sizeof(double)) ? 1 : -1];

void {name}_default_params({name}_params *params)
{{
{defaults}
}}

int {name}_init({name}_state *state, const {name}_params *params)
{{
    state->params = *params;
{x0}
    state->x[{up}_N_STATES - 1] = 0.0;
    return 0;
}}

int {name}_step({name}_state *state, const double inputs[{up}_N_INPUTS],
                double outputs[{up}_N_OUTPUTS])
{{
    const casadi_real *arg[{max(sizes['arg'], 1)}];
    casadi_real *res[{max(sizes['res'], 1)}];
    casadi_int iw[{max(sizes['iw'], 1)}];
    casadi_real w[{max(sizes['w'], 1)}];
    casadi_real x_next[{up}_N_STATES];
    arg[0] = state->x;
    arg[1] = inputs;
    arg[2] = (const casadi_real *) &state->params;
    res[0] = x_next;
    res[1] = outputs;
    if ({name}_casadi_step(arg, res, iw, w, 0)) return 1;
    memcpy(state->x, x_next, sizeof x_next);
    return 0;
}}
"""


def _harness(law, name: str) -> str:
    up = name.upper()
    return f"""/* {name}_harness.c: reads input vectors ({up}_N_INPUTS numbers per line, comma
 * separated) from standard input; per line, runs one step and writes the outputs and
 * then the next state, comma separated, with %.17g (they round-trip). Starts from
 * {name}_default_params. Exit status 1 on a malformed line or a failed step. */
#include <stdio.h>
#include <stdlib.h>

#include "{name}.h"

int main(void)
{{
    {name}_state state;
    {name}_params params;
    char line[8192];
    {name}_default_params(&params);
    {name}_init(&state, &params);
    while (fgets(line, sizeof line, stdin)) {{
        double u[{up}_N_INPUTS], y[{up}_N_OUTPUTS];
        char *p = line, *end;
        int i;
        for (i = 0; i < {up}_N_INPUTS; i++) {{
            u[i] = strtod(p, &end);
            if (end == p) return 1;
            p = end;
            while (*p == ',' || *p == ' ') p++;
        }}
        if ({name}_step(&state, u, y)) return 1;
        for (i = 0; i < {up}_N_OUTPUTS; i++) printf(i ? ",%.17g" : "%.17g", y[i]);
        for (i = 0; i < {up}_N_STATES; i++) printf(",%.17g", state.x[i]);
        printf("\\n");
    }}
    return 0;
}}
"""


def write_c(law, out: str | os.PathLike[str], name: str = "hfv_law") -> list[Path]:
    """Write the C files of ``law`` into ``out`` (module docstring); returns their paths.
    Each file is written whole (temporary file, then rename)."""
    import casadi as ca

    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(f"name must be a C identifier, got {name!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fields = _fields(law)
    step = law.step
    renamed = ca.Function(f"{name}_casadi_step", step.sx_in(), step.call(step.sx_in()),
                          step.name_in(), step.name_out())
    generated = casadi_sources(renamed, f"{name}_casadi")
    written = []
    for fname, text in [*generated.items(), (f"{name}.h", _header(law, name, fields)),
                        (f"{name}.c", _source(law, name, fields)),
                        (f"{name}_harness.c", _harness(law, name))]:
        atomic_write_text(out / fname, text)
        written.append(out / fname)
    return written


def casadi_sources(fn, stem: str) -> dict[str, str]:
    """``{file name: text}`` of CasADi's C for ``fn``: ``STEM.c`` and ``STEM.h`` (doubles,
    ``long long`` integers, no memory functions), generated in a temporary directory."""
    import casadi as ca

    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{stem}.c", {"with_header": True, "with_mem": False,
                                            "casadi_real": "double",
                                            "casadi_int": "long long int"})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        return {p.name: p.read_text() for p in Path(tmp).iterdir()}


def _run(cmd: list[str]) -> None:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0 or res.stderr.strip():
        raise ValueError(f"{' '.join(cmd)} failed: {(res.stderr or res.stdout).strip()}")


def compile_shared(directory: str | os.PathLike[str], name: str = "hfv_law") -> Path:
    """Build ``lib{name}.so`` from ``{name}.c`` with :data:`CFLAGS` (and ``-fPIC``): any
    warning is an error."""
    d = Path(directory)
    lib = d / f"lib{name}.so"
    _run([c_compiler(), *CFLAGS, "-fPIC", "-shared", str(d / f"{name}.c"), "-o", str(lib),
          "-lm"])
    return lib


def compile_harness(directory: str | os.PathLike[str], name: str = "hfv_law") -> Path:
    """Build the harness program ``{name}_harness`` with :data:`CFLAGS`."""
    d = Path(directory)
    exe = d / f"{name}_harness"
    _run([c_compiler(), *CFLAGS, str(d / f"{name}_harness.c"), str(d / f"{name}.c"), "-o",
          str(exe), "-lm"])
    return exe


class CLaw:
    """The compiled C law through :mod:`ctypes`: ``init`` and ``step`` as the header
    declares them, and ``step_at(x, u)`` (one step from a given state)."""

    def __init__(self, library: str | os.PathLike[str], law, name: str = "hfv_law") -> None:
        self.n, self.m = len(law.state_labels), len(law.input_labels)
        self.k, self.q = len(law.output_labels), len(_fields(law))
        self._lib = ctypes.CDLL(str(library))
        dbl = ctypes.POINTER(ctypes.c_double)
        self._params_type = ctypes.c_double * self.q
        self._state_type = ctypes.c_double * (self.n + self.q)  # {x, params}: all doubles
        self._default = getattr(self._lib, f"{name}_default_params")
        self._init = getattr(self._lib, f"{name}_init")
        self._step = getattr(self._lib, f"{name}_step")
        self._default.argtypes = [dbl]
        self._init.argtypes = [dbl, dbl]
        self._step.argtypes = [dbl, dbl, dbl]
        self._init.restype = self._step.restype = ctypes.c_int
        self.params = self._params_type()
        self._default(self.params)
        self.state = self._state_type()
        self.init()

    def init(self, params=None) -> None:
        """``{name}_init`` with ``params`` (default: the exported values)."""
        if params is not None:
            self.params = self._params_type(*np.asarray(params, float))
        self._init(self.state, self.params)

    @property
    def x(self) -> np.ndarray:
        """The state's ``x``."""
        return np.ctypeslib.as_array(self.state)[:self.n].copy()

    def step(self, u) -> np.ndarray:
        """``{name}_step``: the outputs; the state advances."""
        u = (ctypes.c_double * self.m)(*np.asarray(u, float))
        y = (ctypes.c_double * self.k)()
        if self._step(self.state, u, y):
            raise RuntimeError("the C step failed")
        return np.array(y[:])

    def step_at(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """One step from state ``x``: ``(x_next, y)``."""
        np.ctypeslib.as_array(self.state)[:self.n] = np.asarray(x, float)
        y = self.step(u)
        return self.x, y
