"""Blocks of a user's own, imported by the tests as ``userblocks.<module>:<function>``.

``tests/conftest.py`` puts ``tests/`` on this process's path (and spawned workers inherit
it); a CLI subprocess needs :data:`ENV`.
"""

import os
from pathlib import Path

#: The directory that holds this package.
ROOT = str(Path(__file__).resolve().parent.parent)
#: The environment of a subprocess that imports ``userblocks`` (``ROOT`` on PYTHONPATH).
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [ROOT, os.environ.get(
    "PYTHONPATH")]))}
