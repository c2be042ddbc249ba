"""Shared helpers for end-to-end tests: free ports, managed processes, waiting on conditions.

End-to-end tests start real processes (simulator, gateway) on loopback UDP ports chosen free at run time
and always clean them up. They wait on conditions with timeouts, never on fixed sleeps.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Sequence, TypeVar

REPO_ROOT = Path(__file__).resolve().parent.parent

T = TypeVar("T")


def free_udp_port(host: str = "127.0.0.1") -> int:
    """Return a UDP port on `host` that is free right now (bound and released by the OS)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port on `host` that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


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


class ManagedProcess:
    """A child process whose stdout/stderr go to files, stopped (SIGINT, then SIGKILL) on exit. It runs in
    `cwd` (default: the repository root; give a temporary directory to programs that write files there).

    Use as a context manager::

        with ManagedProcess([sys.executable, "-m", "sim_vehicle.cli", ...], tmp_path / "sim") as sim:
            ...
    """

    def __init__(self, argv: Sequence[str], log_prefix: Path, env: dict[str, str] | None = None,
                 cwd: Path | None = None) -> None:
        self.argv = list(argv)
        self.cwd = REPO_ROOT if cwd is None else Path(cwd)
        self.stdout_path = Path(f"{log_prefix}.stdout")
        self.stderr_path = Path(f"{log_prefix}.stderr")
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> "ManagedProcess":
        self.stdout_path.parent.mkdir(parents=True, exist_ok=True)
        self._out = open(self.stdout_path, "wb")
        self._err = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(self.argv, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL,
                                     env=self.env, cwd=self.cwd)
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def returncode(self) -> int | None:
        assert self.proc is not None
        return self.proc.poll()

    def stop(self, timeout: float = 10.0) -> int | None:
        """Ask the process to stop (SIGINT), wait up to `timeout` s, then kill it. Return its exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout)
        self._out.close()
        self._err.close()
        return self.proc.returncode

    def stderr_text(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stdout_text(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""


def python_module(module: str, *args: str) -> list[str]:
    """argv that runs `python -m module args...` with the interpreter running the tests."""
    return [sys.executable, "-m", module, *args]
