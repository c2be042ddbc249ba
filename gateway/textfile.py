"""Reading the small text files a person gives the gateway (the config file, the parameter file): regular
files only, at most MAX_TEXT_FILE_BYTES, UTF-8, each refusal one clear `ConfigError` naming the file.

A FIFO or device is not read (`--config /dev/zero` would otherwise grow without bound; a FIFO would block
the start); the file is opened non-blocking and checked with fstat before a byte is read. `yaml_error`
puts a YAML parser's error, several lines with a caret, in one line.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import yaml

from gateway.safety.config import ConfigError

MAX_TEXT_FILE_BYTES = 1_000_000

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


def read_text_file(path: str | Path) -> str:
    """The UTF-8 text of the regular file `path` (at most MAX_TEXT_FILE_BYTES).

    Raises OSError when it cannot be opened or read (FileNotFoundError when it does not exist), and
    ConfigError(str(path), reason) when it is not a regular file, is too large or is not UTF-8."""
    p = Path(path)
    fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _KINDS if test(mode)), "a special file")
            raise ConfigError(str(p), f"is {kind}, not a regular file")
        data = os.read(fd, MAX_TEXT_FILE_BYTES + 1)
    finally:
        os.close(fd)
    if len(data) > MAX_TEXT_FILE_BYTES:
        raise ConfigError(str(p), f"larger than {MAX_TEXT_FILE_BYTES // 1_000_000} MB: not a config file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise ConfigError(str(p), f"not UTF-8 text (byte 0x{data[e.start]:02x} at line {line})") from None



def yaml_error(e: yaml.YAMLError) -> str:
    """`not valid YAML at line L, column C: PROBLEM` (the position of the problem, else of its context)."""
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(e, "problem", None) or str(e).splitlines()[0]
    return f"not valid YAML{where}: {problem}"
