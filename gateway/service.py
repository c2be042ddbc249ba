"""The systemd unit the package ships (gateway/data/altguard-gateway.service), as `gateway --print-service`
prints it: ExecStart runs the gateway executable that printed it.

That executable is the console script the command was started as (`sys.argv[0]`, made absolute with its
symbolic links resolved: a pipx or `/usr/local/bin` link names the script inside its virtual
environment, whose interpreter the script's first line names); started as `python -m gateway.cli`, it is
that interpreter with `-m gateway.cli`. A path under /home or /root cannot run under the unit's
ProtectHome=true: `home_warning` says so.
"""

from __future__ import annotations

import os
import shlex
import sys
from importlib import resources
from pathlib import Path

UNIT_PATH = Path(str(resources.files("gateway") / "data" / "altguard-gateway.service"))
_EXEC_START = "ExecStart="
_HOMES = (Path("/home"), Path("/root"))


def gateway_command(argv0: str | None = None) -> list[str]:
    """The command that runs this gateway: the resolved console script, else `python -m gateway.cli`."""
    script = Path(sys.argv[0] if argv0 is None else argv0)
    if script.name == "gateway" and script.exists() and os.access(script, os.X_OK):
        return [str(script.resolve())]
    return [str(Path(sys.executable).absolute()), "-m", "gateway.cli"]


def unit_text(command: list[str]) -> str:
    """The packaged unit with ExecStart's executable replaced by `command` (its arguments kept)."""
    lines = UNIT_PATH.read_text(encoding="utf-8").splitlines(keepends=True)
    for i, line in enumerate(lines):
        if line.startswith(_EXEC_START):
            _exe, _, rest = line[len(_EXEC_START):].partition(" ")
            lines[i] = f"{_EXEC_START}{shlex.join(command)} {rest}"
            break
    return "".join(lines)


def home_warning(command: list[str]) -> str | None:
    """One line if the command lives under a home directory (hidden from the service by ProtectHome)."""
    exe = Path(command[0])
    if any(exe.is_relative_to(home) for home in _HOMES):
        return (f"{exe} is under a home directory, which the unit's ProtectHome=true hides from the service: "
                "install into /opt/altguard (python3 -m venv /opt/altguard) or give pipx PIPX_HOME=/opt/pipx "
                "PIPX_BIN_DIR=/usr/local/bin")
    return None
