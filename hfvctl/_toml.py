"""TOML in and out for hfvctl's files: the standard reader, a small writer for nested tables.

Floats are written with ``repr`` (shortest round-trip form), so a value read
back is the same double to the last bit.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

__all__ = ["loads", "load", "dumps"]


def loads(text: str, source: str = "TOML") -> dict:
    """Parse ``text``; a syntax error becomes a ``ValueError`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from None


def load(path, what: str = "file") -> dict:
    """Read a TOML file; a missing file is a ``FileNotFoundError`` naming it (as ``what``)."""
    from hfvctl._io import read_text

    return loads(read_text(path, what), str(path))


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML cannot hold the non-finite value {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {type(v).__name__} to TOML")


def dumps(data: Mapping, prefix: str = "") -> str:
    """TOML text of nested mappings of numbers, strings, booleans and lists (no ``None``)."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items()
             if not isinstance(v, Mapping) and v is not None]
    for k, v in data.items():
        if isinstance(v, Mapping):
            name = f"{prefix}.{_key(k)}" if prefix else _key(k)
            lines.append(f"\n[{name}]")
            lines.append(dumps(v, name).rstrip("\n"))
    return "\n".join(lines) + "\n"
