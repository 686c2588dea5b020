"""The whole chain on sample_data compared with its committed golden outputs.

The golden file is regenerated only by ``python tests/golden/golden.py`` (see README,
"Golden files"), never by a test run. Tolerances per quantity: tests/golden/golden.py."""

from __future__ import annotations

import fnmatch
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "golden"))
from golden import GOLDEN, TOLERANCES, summarise  # noqa: E402


def _tolerance(path: str) -> float:
    for pattern, tol in TOLERANCES.items():
        if fnmatch.fnmatchcase(path, pattern):
            return tol
    raise KeyError(f"no tolerance stated for {path}")


def _leaves(d: dict, prefix: str = ""):
    for k, v in d.items():
        p = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _leaves(v, p)
        else:
            yield p


def _compare(new: Any, old: Any, path: str, problems: list[str]) -> None:
    if isinstance(old, dict):
        assert isinstance(new, dict) and set(new) == set(old), f"{path}: keys {sorted(new)} vs {sorted(old)}"
        for k in old:
            _compare(new[k], old[k], f"{path}.{k}" if path else k, problems)
        return
    tol = _tolerance(path)
    a, b = np.asarray(new, dtype=float), np.asarray(old, dtype=float)
    if a.shape != b.shape:
        problems.append(f"{path}: shape {a.shape} vs golden {b.shape}")
        return
    both_nan = np.isnan(a) & np.isnan(b)
    diff = np.where(both_nan, 0.0, np.abs(a - b))
    if not np.all(diff <= tol):
        problems.append(f"{path}: differs by up to {np.nanmax(diff):.3g} (tolerance {tol:g})")


def test_chain_matches_golden_outputs(sample_chain: Path) -> None:
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN} is missing: create it with 'python tests/golden/golden.py'")
    golden = json.loads(GOLDEN.read_text())
    problems: list[str] = []
    _compare(summarise(sample_chain), golden, "", problems)
    assert not problems, "golden outputs changed (regenerate deliberately with 'python tests/golden/golden.py'):\n" + "\n".join(problems)


def test_every_golden_quantity_has_a_tolerance() -> None:
    for path in _leaves(json.loads(GOLDEN.read_text())):
        _tolerance(path)
