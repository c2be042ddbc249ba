"""Child processes for the tools and the tests: output to log files, a clean stop, nothing left running.

`ManagedProcess` is one child: its stdout and stderr go to `<prefix>.stdout` and `<prefix>.stderr` (or,
`combined`, both to `<prefix>.log`), and stopping it sends the stop signal (SIGINT: the gateway and
`sim-vehicle` shut down cleanly on SIGINT or SIGTERM and flush their logs), waits, then kills it.
`Processes` is a group of them started one after the other and stopped together, newest first.
Both are context managers; leaving the block stops what is still running.

`free_udp_port` / `free_tcp_port` probe a loopback port that is free now and release it for a child to
bind: another process may take it in between, so prefer a child that binds port 0 and reports its port
(`wait_for_line`: the gateway's start banner and `sim-vehicle`'s first line name the ports they bound).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import IO, Sequence

STOP_TIMEOUT_S = 10.0
"""How long a child gets to exit after the stop signal (and again after the kill), in seconds."""


def wait_for_line(path: Path, pattern: str, proc: subprocess.Popen[bytes], timeout: float = 30.0) -> re.Match[str]:
    """The first match of the regular expression `pattern` in the log file `path` a child `proc` writes,
    read again every 20 ms until it appears; RuntimeError if the child exits first or after `timeout` s."""
    regex = re.compile(pattern)
    deadline = time.monotonic() + timeout
    while True:
        text = path.read_text(errors="replace") if path.exists() else ""
        match = regex.search(text)
        if match is not None:
            return match
        if proc.poll() is not None or time.monotonic() > deadline:
            why = f"exited with {proc.returncode}" if proc.poll() is not None else f"not within {timeout:g} s"
            raise RuntimeError(f"{path.name}: no line matching {pattern!r} ({why}); it says: {text[-600:]}")
        time.sleep(0.02)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on `host` that is free right now (bound and released by the OS)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on `host` that is free right now (bound and released by the OS)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class ManagedProcess:
    """One child process with its output in files, stopped (SIGINT, then SIGKILL) on exit.

    `env` is added to this process's environment (with PYTHONUNBUFFERED=1, so a Python child's log is
    current while it runs); `cwd` None runs it in the current directory. Use as a context manager::

        with ManagedProcess([sys.executable, "-m", "sim_vehicle.cli", ...], tmp_path / "sim") as sim:
            ...
    """

    def __init__(self, argv: Sequence[str], log_prefix: Path, env: dict[str, str] | None = None,
                 cwd: Path | None = None, combined: bool = False) -> None:
        self.argv = list(argv)
        self.cwd = None if cwd is None else Path(cwd)
        self.combined = combined
        self.stdout_path = Path(f"{log_prefix}.log" if combined else f"{log_prefix}.stdout")
        self.stderr_path = self.stdout_path if combined else Path(f"{log_prefix}.stderr")
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None
        self._files: list[IO[bytes]] = []

    def start(self) -> subprocess.Popen[bytes]:
        """Start the child (once); return its Popen."""
        assert self.proc is None, "already started"
        self.stdout_path.parent.mkdir(parents=True, exist_ok=True)
        out = open(self.stdout_path, "wb")
        self._files = [out]
        if self.combined:
            err: IO[bytes] | int = subprocess.STDOUT
        else:
            err = open(self.stderr_path, "wb")
            self._files.append(err)
        self.proc = subprocess.Popen(self.argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                     env=self.env, cwd=self.cwd)
        return self.proc

    def __enter__(self) -> "ManagedProcess":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def returncode(self) -> int | None:
        assert self.proc is not None
        return self.proc.poll()

    def signal_stop(self, sig: int = signal.SIGINT) -> None:
        """Send the stop signal if the child still runs (no wait: see `wait_stopped`)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait_stopped(self, timeout: float = STOP_TIMEOUT_S) -> int | None:
        """Wait up to `timeout` s for the child to exit, then kill it; close its log files. Return its
        exit code (None if it never started)."""
        if self.proc is not None:
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout)
        for f in self._files:
            f.close()
        return None if self.proc is None else self.proc.returncode

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int | None:
        """Ask the process to stop (SIGINT), wait up to `timeout` s, then kill it. Return its exit code."""
        self.signal_stop()
        return self.wait_stopped(timeout)

    def stderr_text(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stdout_text(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""


class Processes:
    """Child processes, each with its stdout and stderr in one file `<prefix>.log` and MAVLINK20=1 set;
    `stop_all` (or leaving the `with` block) signals every one, newest first, then waits for each."""

    def __init__(self) -> None:
        self.procs: list[ManagedProcess] = []

    def start(self, argv: list[str], log_prefix: Path) -> subprocess.Popen[bytes]:
        child = ManagedProcess(argv, log_prefix, env={"MAVLINK20": "1"}, combined=True)
        self.procs.append(child)
        return child.start()

    def stop_all(self) -> None:
        for child in reversed(self.procs):
            child.signal_stop()
        for child in reversed(self.procs):
            child.wait_stopped()
        self.procs.clear()

    def __enter__(self) -> "Processes":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()
