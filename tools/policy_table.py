#!/usr/bin/env python3
"""The policy table (`gateway.guards.policy`) as Markdown, for the README's "What reaches the vehicle".

    python tools/policy_table.py                    # print the tables
    python tools/policy_table.py --readme README.md # rewrite the part of README.md between the markers
    python tools/policy_table.py --check README.md  # exit 1 if that part is not current

The generated part sits between `<!-- policy-table:start -->` and `<!-- policy-table:end -->`; nothing
outside the markers is touched. tests/test_policy.py fails when the README is not current.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gateway.guards.policy import markdown_table

START = "<!-- policy-table:start -->"
END = "<!-- policy-table:end -->"


def between_markers(text: str) -> str:
    """The text between the markers (without the newlines right after START and before END)."""
    start = text.index(START) + len(START)
    end = text.index(END, start)
    return text[start:end].removeprefix("\n")


def with_table(text: str, table: str) -> str:
    """`text` with the part between the markers replaced by `table`."""
    start = text.index(START) + len(START)
    end = text.index(END, start)
    return text[:start] + "\n" + table + text[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--readme", type=Path, help="rewrite the table between the markers of this file")
    group.add_argument("--check", type=Path, help="exit 1 if the table between the markers is not current")
    args = ap.parse_args(argv)
    table = markdown_table()
    if args.readme is not None:
        text = args.readme.read_text(encoding="utf-8")
        args.readme.write_text(with_table(text, table), encoding="utf-8")
        return 0
    if args.check is not None:
        current = between_markers(args.check.read_text(encoding="utf-8")) == table
        if not current:
            print(f"{args.check}: policy table is stale; run python tools/policy_table.py --readme {args.check}",
                  file=sys.stderr)
        return 0 if current else 1
    sys.stdout.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
