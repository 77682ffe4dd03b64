"""Atomic file writes: a reader never sees a half-written result."""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write_text", "atomic_write", "read_text"]

_ATTEMPTS = 100


def _create_temporary(path: Path) -> Path:
    """Create an empty, new file beside ``path`` with mode 0666 less the umask.

    ``tempfile.mkstemp`` would create it 0600 whatever the umask; opening with
    ``O_CREAT | O_EXCL`` and mode 0o666 lets the kernel apply the umask (and
    any default ACL) exactly as for a file the program writes directly, with
    no need to read the process-wide umask.
    """
    for _ in range(_ATTEMPTS):
        tmp = path.parent / f".{path.stem}.{secrets.token_hex(6)}{path.suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"could not create a temporary file beside {path}")


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it.

    The result has the permissions of a newly created file (0666 less the
    umask). If ``write`` raises, ``path`` is left as it was and the
    temporary file is removed.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from hfvctl._io import atomic_write
    >>> with tempfile.TemporaryDirectory() as d:
    ...     atomic_write(Path(d) / "a.txt", lambda tmp: tmp.write_text("hi"))
    ...     (Path(d) / "a.txt").read_text()
    'hi'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create_temporary(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    atomic_write(Path(path), lambda tmp: tmp.write_text(text))


def read_text(path, what: str = "file") -> str:
    """The text of the file ``path``, or an error that names it (as ``what``): missing
    (``FileNotFoundError``), a directory, or not UTF-8 text (``ValueError``).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from hfvctl._io import read_text
    >>> with tempfile.TemporaryDirectory() as d:
    ...     (Path(d) / "b.toml").write_bytes(b"\\xff\\xfe")
    ...     try:
    ...         read_text(Path(d) / "b.toml", "preset file")
    ...     except ValueError as exc:
    ...         print(str(exc).split(": ")[1])
    2
    not UTF-8 text (byte 0xff at position 0)
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {str(path)!r} is a directory, not a file")
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {str(path)!r}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} {str(path)!r}: not UTF-8 text (byte "
                         f"0x{exc.object[exc.start]:02x} at position {exc.start})") from None
