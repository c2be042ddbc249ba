"""The tools' console scripts: each runs its tool's `main`, and an extra that is not installed is one line.

`altguard-plot` needs matplotlib (the `plot` extra), the simulator and what flies it numpy and scipy (`sim`),
`altguard-bench-filter` numpy and OSQP (`osqp`), `altguard-campaign --scheduler` Dask (`campaign`). Installed
without them, the tool would die with a traceback on its first import; through `run` it prints one line
naming the module and the extra to install, and exits 2 (what `gateway` does for its OSQP extra):

    altguard-plot: matplotlib is not installed: install the 'plot' extra (pip install 'altguard[plot]')

A missing module that belongs to no extra is a broken install, not a choice: its traceback is kept.
`sim-vehicle` has the same launcher in `sim_vehicle.launch` (the simulator does not import the tools).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping

EXIT_MISSING_EXTRA = 2

#: top-level module -> the extra (pyproject.toml's optional-dependencies) that installs it
EXTRAS: Mapping[str, str] = {
    "numpy": "sim", "scipy": "sim", "matplotlib": "plot", "osqp": "osqp", "dask": "campaign",
    "distributed": "campaign",
}


def missing_extra(prog: str, error: ImportError, extras: Mapping[str, str] = EXTRAS) -> str | None:
    """The one line for `error` (a module of an extra not installed), None if it is no extra's module."""
    name = getattr(error, "name", None) or ""
    top = name.split(".", 1)[0]
    extra = extras.get(top)
    if extra is None:
        return None
    return f"{prog}: {top} is not installed: install the {extra!r} extra (pip install 'altguard[{extra}]')"


def run(prog: str, target: str | Callable[[], int | None], extras: Mapping[str, str] = EXTRAS) -> int:
    """Import `target` ("module:function") and call it; a module of an extra not installed, missing at the
    import or while it runs (lazy imports), prints one line on stderr and returns EXIT_MISSING_EXTRA."""
    try:
        if isinstance(target, str):
            module, _, func = target.partition(":")
            target = getattr(importlib.import_module(module), func)
        code = target()
    except ModuleNotFoundError as e:
        line = missing_extra(prog, e, extras)
        if line is None:
            raise
        print(line, file=sys.stderr)
        return EXIT_MISSING_EXTRA
    return int(code or 0)


def require(prog: str, modules: tuple[str, ...], extras: Mapping[str, str] = EXTRAS) -> str | None:
    """The one line if one of `modules` (top-level names) cannot be imported, else None: for tools that
    need an extra only in the processes they start (a missing one would fail there, out of sight)."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            return missing_extra(prog, e, extras) or f"{prog}: {name} is not installed"
    return None


# ---- the console scripts (pyproject.toml [project.scripts])

def demo() -> int:
    return run("altguard-demo", "altguard_tools.fly:main")


def plot() -> int:
    return run("altguard-plot", "altguard_tools.plot_flight:main")


def paper() -> int:
    return run("altguard-paper", "altguard_tools.reproduce_paper:main")


def campaign() -> int:
    return run("altguard-campaign", "altguard_tools.campaign:main")


def bench_filter() -> int:
    return run("altguard-bench-filter", "altguard_tools.bench_filter:main", {**EXTRAS, "numpy": "osqp"})


def bench_router() -> int:
    return run("altguard-bench-router", "altguard_tools.bench_router:main")


def bench_sim() -> int:
    return run("altguard-bench-sim", "altguard_tools.bench_sim:main")


def bench_lockstep() -> int:
    return run("altguard-bench-lockstep", "altguard_tools.bench_lockstep:main")


def bench_fallback() -> int:
    return run("altguard-bench-fallback", "altguard_tools.bench_fallback:main")
