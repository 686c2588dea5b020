"""Regenerate tests/golden/group_small.json: the tables `sitstand group` makes of the small
hand-built cohort (tests/group_fixtures.py). Run deliberately: python tests/golden/group_golden.py"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from group_fixtures import small_cohort  # noqa: E402
from test_group import GOLDEN, _golden_view  # noqa: E402

from sitstand_cli.group import run_group  # noqa: E402

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        small_cohort(Path(tmp) / "out")
        res = run_group([Path(tmp) / "out"], Path(tmp) / "out" / "group", report=False)
        GOLDEN.write_text(json.dumps(_golden_view(res), indent=1, default=float) + "\n", encoding="utf-8")
    print(f"wrote {GOLDEN}")
