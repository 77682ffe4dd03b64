"""CasADi functions as machine code, built once per machine and kept on disk.

A function's C source (CasADi's code generator) is hashed; the shared library the
system C compiler builds from it lives in :func:`cache_folder` under that hash, so
a later process loads in about a millisecond what an earlier one built (gcc takes
0.3-0.6 s for the HFV loop's outputs). The build keeps IEEE semantics: ``-O2`` with
``-ffp-contract=off``, so no multiply-add is fused and the library gives the
numbers of CasADi's own virtual machine bit for bit (``tests/test_native.py``), and
a campaign's rows do not depend on which of the two evaluated them.

Without a C compiler, or if a build fails, :func:`native` returns ``None`` and the
caller keeps the virtual machine: slower, the same numbers.

Examples
--------
>>> import casadi as ca
>>> from hfvctl.sim.native import native
>>> x = ca.SX.sym("x")
>>> f = ca.Function("twice_sine", [x], [2 * ca.sin(x)])
>>> g = native(f)  # None without a C compiler
>>> g is None or float(g(0.5)) == float(f(0.5))
True
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["native", "cache_folder", "CACHE_ENV", "COMPILE_FLAGS"]

#: Environment variable naming the folder of compiled functions (default: the user's cache).
CACHE_ENV = "HFVCTL_CACHE_DIR"
#: What the C compiler is given besides the source and the output.
COMPILE_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")

_LOADED: dict = {}  # source hash -> the loaded function, for this process


def cache_folder() -> Path:
    """Where compiled functions are kept: ``$HFVCTL_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/hfvctl/native``, else ``~/.cache/hfvctl/native``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hfvctl" / "native"


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def _source(fn) -> str:
    import casadi as ca

    gen = ca.CodeGenerator(f"{fn.name()}.c", {})
    gen.add(fn)
    return gen.dump()


def native(fn, build: bool = True):
    """``fn`` (a CasADi ``Function``) compiled to machine code, or ``None``.

    Parameters
    ----------
    fn : casadi.Function
    build : bool
        Run the C compiler if no earlier process did; with ``False`` only a library
        already on disk is loaded.

    Returns
    -------
    casadi.Function or None
        A function with ``fn``'s name, inputs and outputs that calls the library.
    """
    import casadi as ca

    src = _source(fn)
    key = hashlib.sha256(f"{ca.__version__}\n{COMPILE_FLAGS}\n{src}".encode()).hexdigest()[:32]
    if key in _LOADED:
        return _LOADED[key]
    folder = cache_folder()
    lib = folder / f"{fn.name()}_{key}.so"
    if not lib.exists():
        cc = _compiler()
        if not build or cc is None:
            return None
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder, prefix=".build_") as tmp:
                c_file, so_file = Path(tmp) / f"{fn.name()}.c", Path(tmp) / "lib.so"
                c_file.write_text(src)
                subprocess.run([cc, *COMPILE_FLAGS, str(c_file), "-o", str(so_file), "-lm"],
                               check=True, capture_output=True, timeout=120)
                os.replace(so_file, lib)  # whole or not at all, if two processes race
        except (OSError, subprocess.SubprocessError):
            return None
    try:
        loaded = ca.external(fn.name(), str(lib))
    except RuntimeError:  # a damaged file: the caller keeps the virtual machine
        return None
    _LOADED[key] = loaded
    return loaded
