#!/usr/bin/env python
"""Write the parameter tables of docs/reliability.md from the declarations of the step
parameters (sitstand_cli/params.py): key, unit, default, allowed values, CLI option, meaning.

    python scripts/parameter_tables.py          # rewrite the block in docs/reliability.md
    python scripts/parameter_tables.py --check  # exit 1 when the docs differ (the test does the same)
"""

from __future__ import annotations

import sys
from pathlib import Path

from sitstand_cli import steps
from sitstand_cli.params import BEGIN_TABLES, END_TABLES, markdown_tables

DOC = Path(__file__).resolve().parents[1] / "docs" / "reliability.md"


def tables() -> str:
    """The block for every step with parameters, once per parameter class, in the chain's order,
    then the cohort analysis' [group]."""
    from sitstand_cli.group import GroupParams

    seen = {spec.params: spec.config_table for spec in steps.STEPS if spec.params is not None}
    return markdown_tables([(table, cls) for cls, table in seen.items()] + [("group", GroupParams)])


def updated(text: str) -> str:
    start, end = text.index(BEGIN_TABLES), text.index(END_TABLES) + len(END_TABLES)
    return text[:start] + tables() + text[end:]


def main(argv: list[str]) -> int:
    text = DOC.read_text(encoding="utf-8")
    new = updated(text)
    if "--check" in argv:
        return 0 if new == text else 1
    DOC.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
