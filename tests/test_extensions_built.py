"""The optional C extensions are built wherever they can be.

setup.py marks the three extensions (the simulator's step, the data plane, the safety kernel) `optional`, so
an install without a C compiler still works on the Python paths. The price of that: with a compiler present,
a C error in one of them also falls back to Python without a word at install time (only `gateway --version`
and the status line say which path runs). This holds the build to it: where a C compiler and Python's
headers are present, every extension imports, and a module built beside its source is not older than it
(an editable install whose rebuild failed keeps the stale module).
"""

from __future__ import annotations

import importlib
import shutil
import sysconfig
from pathlib import Path

import pytest

EXTENSIONS = ("sim_vehicle._cstep", "gateway.mavlink._dataplane", "gateway.safety._ckernel")


def _can_build() -> bool:
    """A C compiler on PATH (the one Python was built with) and Python's headers."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    headers = Path(sysconfig.get_paths()["include"]) / "Python.h"
    return shutil.which(cc) is not None and headers.is_file()


@pytest.mark.parametrize("name", EXTENSIONS)
def test_each_extension_is_built_from_its_source_where_a_compiler_is_present(name: str) -> None:
    can_build = _can_build()
    try:
        module = importlib.import_module(name)
    except ImportError:
        assert not can_build, f"{name} is not built although a C compiler and Python.h are present"
        return
    built = Path(module.__file__ or "")
    source = built.parent / (name.rsplit(".", 1)[1] + ".c")
    if source.is_file():
        assert built.stat().st_mtime >= source.stat().st_mtime, \
            f"{built.name} is older than {source.name}: its rebuild failed (run `pip install -e .` and read the error)"
