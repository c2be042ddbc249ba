#!/usr/bin/env python3
"""The policy table (`gateway.guards.policy`) as Markdown, for docs/policy.md.

    python tools/policy_table.py                         # print the tables
    python tools/policy_table.py --write docs/policy.md  # rewrite the part of the file between the markers
    python tools/policy_table.py --check docs/policy.md  # exit 1 if that part is not current

The generated part sits between `<!-- policy-table:start -->` and `<!-- policy-table:end -->`
(tools/doc_section.py). tests/test_policy.py fails when docs/policy.md is not current.
"""

from __future__ import annotations

import sys

if __package__:                                  # installed: altguard_tools.policy_table
    from .doc_section import Section
else:                                            # python tools/policy_table.py
    from doc_section import Section

from gateway.guards.policy import markdown_table

SECTION = Section("policy-table", markdown_table)
DOC = "docs/policy.md"                           # the file the tables live in, from the repository root


def main(argv: list[str] | None = None) -> int:
    return SECTION.main(argv, __doc__.split("\n\n")[0])


if __name__ == "__main__":
    sys.exit(main())
