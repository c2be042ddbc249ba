#!/usr/bin/env python3
"""The AG_* parameter table (`gateway.params.PARAMS`) as Markdown, for the README's "Parameters".

    python tools/param_table.py                    # print the table
    python tools/param_table.py --readme README.md # rewrite the part of README.md between the markers
    python tools/param_table.py --check README.md  # exit 1 if that part is not current

Defaults are the packaged config file's (`gateway.config.load_config()`). The generated part sits between
`<!-- param-table:start -->` and `<!-- param-table:end -->`; nothing outside the markers is touched.
tests/test_param_table.py fails when the README is not current.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gateway.config import load_config
from gateway.params import markdown_table

START = "<!-- param-table:start -->"
END = "<!-- param-table:end -->"


def table() -> str:
    """The Markdown table with the packaged config's defaults."""
    return markdown_table(load_config())


def between_markers(text: str) -> str:
    """The text between the markers (without the newline right after START)."""
    start = text.index(START) + len(START)
    end = text.index(END, start)
    return text[start:end].removeprefix("\n")


def with_table(text: str, generated: str) -> str:
    """`text` with the part between the markers replaced by `generated`."""
    start = text.index(START) + len(START)
    end = text.index(END, start)
    return text[:start] + "\n" + generated + text[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--readme", type=Path, help="rewrite the table between the markers of this file")
    group.add_argument("--check", type=Path, help="exit 1 if the table between the markers is not current")
    args = ap.parse_args(argv)
    generated = table()
    if args.readme is not None:
        text = args.readme.read_text(encoding="utf-8")
        args.readme.write_text(with_table(text, generated), encoding="utf-8")
        return 0
    if args.check is not None:
        current = between_markers(args.check.read_text(encoding="utf-8")) == generated
        if not current:
            print(f"{args.check}: parameter table is stale; run python tools/param_table.py --readme {args.check}",
                  file=sys.stderr)
        return 0 if current else 1
    sys.stdout.write(generated)
    return 0


if __name__ == "__main__":
    sys.exit(main())
