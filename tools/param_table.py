#!/usr/bin/env python3
"""The AG_* parameter table (`gateway.params.PARAMS`) as Markdown, for docs/parameters.md.

    python tools/param_table.py                             # print the table
    python tools/param_table.py --write docs/parameters.md  # rewrite the part of the file between the markers
    python tools/param_table.py --check docs/parameters.md  # exit 1 if that part is not current

Defaults are the packaged config file's (`gateway.config.load_config()`). The generated part sits between
`<!-- param-table:start -->` and `<!-- param-table:end -->` (tools/doc_section.py).
tests/test_param_table.py fails when docs/parameters.md is not current.
"""

from __future__ import annotations

import sys

if __package__:                                  # installed: altguard_tools.param_table
    from .doc_section import Section
else:                                            # python tools/param_table.py
    from doc_section import Section

from gateway.config import load_config
from gateway.params import markdown_table


def table() -> str:
    """The Markdown table with the packaged config's defaults."""
    return markdown_table(load_config())


SECTION = Section("param-table", table)
DOC = "docs/parameters.md"                       # the file the table lives in, from the repository root


def main(argv: list[str] | None = None) -> int:
    return SECTION.main(argv, __doc__.split("\n\n")[0])


if __name__ == "__main__":
    sys.exit(main())
