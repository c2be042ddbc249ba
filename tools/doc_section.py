"""A generated part of a Markdown file between two markers: print it, rewrite it, or check it is current.

The part sits between `<!-- NAME:start -->` and `<!-- NAME:end -->`; nothing outside the markers is touched.
Used by tools/policy_table.py and tools/param_table.py (the tables of docs/policy.md and docs/parameters.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable


class Section:
    """The part of a file named `name`, whose current text `generate()` returns."""

    def __init__(self, name: str, generate: Callable[[], str]) -> None:
        self.name = name
        self.generate = generate
        self.start = f"<!-- {name}:start -->"
        self.end = f"<!-- {name}:end -->"

    def between_markers(self, text: str) -> str:
        """The text between the markers (without the newline right after the start marker)."""
        start = text.index(self.start) + len(self.start)
        return text[start:text.index(self.end, start)].removeprefix("\n")

    def replaced(self, text: str, generated: str) -> str:
        """`text` with the part between the markers replaced by `generated`."""
        start = text.index(self.start) + len(self.start)
        return text[:start] + "\n" + generated + text[text.index(self.end, start):]

    def main(self, argv: list[str] | None, description: str) -> int:
        """The command line: no option prints the part; --write FILE rewrites it in FILE (--readme FILE is the
        old name of it); --check FILE exits 1 (saying how to fix it) if FILE's part is not current."""
        ap = argparse.ArgumentParser(description=description)
        group = ap.add_mutually_exclusive_group()
        group.add_argument("--write", "--readme", dest="write", type=Path,
                           help="rewrite the part between the markers of this file")
        group.add_argument("--check", type=Path, help="exit 1 if the part between the markers is not current")
        args = ap.parse_args(argv)
        generated = self.generate()
        if args.write is not None:
            text = args.write.read_text(encoding="utf-8")
            args.write.write_text(self.replaced(text, generated), encoding="utf-8")
            return 0
        if args.check is not None:
            current = self.between_markers(args.check.read_text(encoding="utf-8")) == generated
            if not current:
                print(f"{args.check}: the {self.name} is stale; run python {sys.argv[0]} --write {args.check}",
                      file=sys.stderr)
            return 0 if current else 1
        sys.stdout.write(generated)
        return 0
