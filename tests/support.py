"""Shared helpers for end-to-end tests: managed processes, waiting on conditions.

End-to-end tests start real processes (simulator, gateway) on loopback UDP ports they bind themselves
(asked for port 0, read back from what they print) and always clean them up. They wait on conditions with
timeouts, never on fixed sleeps.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Callable, Sequence, TypeVar

from altguard_tools import processes

__all__ = ["REPO_ROOT", "ManagedProcess", "python_module", "wait_until"]

REPO_ROOT = Path(__file__).resolve().parent.parent

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout: float, interval: float = 0.02, what: str = "condition") -> T:
    """Poll `predicate` until it returns a truthy value; return it. Raise AssertionError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")
        time.sleep(interval)


class ManagedProcess(processes.ManagedProcess):
    """`altguard_tools.processes.ManagedProcess` running in the repository root unless `cwd` is given (a
    temporary directory for programs that write files there)."""

    def __init__(self, argv: Sequence[str], log_prefix: Path, env: dict[str, str] | None = None,
                 cwd: Path | None = None) -> None:
        super().__init__(argv, log_prefix, env, REPO_ROOT if cwd is None else cwd)


def python_module(module: str, *args: str) -> list[str]:
    """argv that runs `python -m module args...` with the interpreter running the tests."""
    return [sys.executable, "-m", module, *args]


def truth_flushed(truth_log: Path, timeout: float = 10.0) -> Path:
    """Wait until a running simulator has flushed its truth log (once a second) after this call: its last
    row is more than half a second later than when called. Returns the path."""
    def last_t() -> float:
        lines = truth_log.read_text().splitlines() if truth_log.exists() else []
        return float(lines[-1].split(",", 1)[0]) if len(lines) > 1 else -1.0
    start = last_t()
    wait_until(lambda: last_t() > start + 0.5, timeout, interval=0.05, what=f"{truth_log.name} flushed")
    return truth_log

