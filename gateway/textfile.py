"""Reading the small text files a person gives the gateway (the config file, the parameter file): regular
files only, at most MAX_TEXT_FILE_BYTES, UTF-8, each refusal one clear `ConfigError` naming the file.

A FIFO or device is not read (`--config /dev/zero` would otherwise grow without bound; a FIFO would block
the start); the file is opened non-blocking and checked with fstat before a byte is read.

`parse_yaml` is the one YAML parser of those files: safe YAML, and a key given twice in one mapping is an
error naming the key (dotted, from the top) and both lines, not the last value silently winning
(`ceiling_height_m: 10` then `ceiling_height_m: 100` would otherwise fly with a 100 m ceiling).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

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


class DuplicateKeyError(yaml.YAMLError):
    """A key given twice in one YAML mapping. key: dotted from the top ("safety.ceiling_height_m");
    line, first_line: 1-based lines of the repeat and of the first."""

    def __init__(self, key: str, line: int, first_line: int) -> None:
        super().__init__(f"duplicate key {key!r} at line {line} (first at line {first_line})")
        self.key = key
        self.line = line
        self.first_line = first_line


class UniqueKeyLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` that raises `DuplicateKeyError` for a key given twice in one mapping (checked on
    the composed document before anything is constructed; merge keys `<<` are left to the loader)."""

    def construct_document(self, node: Node) -> Any:
        _check_unique_keys(node, "", set())
        return super().construct_document(node)


_MERGE_TAG = "tag:yaml.org,2002:merge"


def _check_unique_keys(node: Node, path: str, seen_nodes: set[int]) -> None:
    if id(node) in seen_nodes:                 # an alias of a node already checked (or a recursive one)
        return
    seen_nodes.add(id(node))
    if isinstance(node, MappingNode):
        first: dict[tuple[str, str], int] = {}
        for key_node, value_node in node.value:
            name = key_node.value if isinstance(key_node, ScalarNode) else "?"
            if isinstance(key_node, ScalarNode) and key_node.tag != _MERGE_TAG:
                key = (key_node.tag, key_node.value)
                line = key_node.start_mark.line + 1
                if key in first:
                    raise DuplicateKeyError(f"{path}{name}", line, first[key])
                first[key] = line
            _check_unique_keys(value_node, f"{path}{name}.", seen_nodes)
    elif isinstance(node, SequenceNode):
        for i, item in enumerate(node.value):
            _check_unique_keys(item, f"{path[:-1]}[{i}].", seen_nodes)


def parse_yaml(text: str, source: str) -> Any:
    """The data of the YAML document `text` (`UniqueKeyLoader`); `source` names it (the file path) in the
    ConfigError raised for a duplicate key or invalid YAML, one line with the line and column."""
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)
    except DuplicateKeyError as e:
        raise ConfigError(source, str(e)) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(source, f"not valid YAML{where}: {problem}") from None
