"""The synergies package's rooms (docs/CONVENTIONS.md "synergies/"): what each may import, the
size bound, and that every name of the analysis still imports from
``sitstand_cli.synergies.analysis`` (and, lazily, from ``sitstand_cli.synergies``)."""

from __future__ import annotations

from pathlib import Path

from test_simulate_layout import _imports  # the same AST reading of a room's imports

import sitstand_cli.synergies as syn
import sitstand_cli.synergies.analysis as an

PACKAGE = Path(syn.__file__).parent
CORE = {"sitstand_cli.errors", "sitstand_cli.textformat"}
ROOM = "sitstand_cli.synergies."

#: room -> the rooms it may import (docs/CONVENTIONS.md), in the order of the chain.
ALLOWED = {
    "__init__": set(),  # loads the analysis on first use of a name (importlib), imports nothing itself
    "_nnlskernel": set(),
    "_nmfkernel": {"_nnlskernel"},  # the NNLS sub-problem solvers
    "nmf": {"_nmfkernel", "sitstand_cli.synergies"},  # the compiled kernel, on first use (relative and absolute)
    "_common": set(),
    "inputs": {"_common"},
    "factorise": {"_common", "inputs", "nmf"},
    "count": {"_common", "factorise"},
    "matching": {"_common"},
    "_trf": set(),  # scipy's TRF without least_squares' per-call wrappers (issue 25)
    "trapezoids": {"factorise", "_trf"},
    "analysis": {"_common", "inputs", "factorise", "count", "matching", "trapezoids", "nmf"},
}


def _rooms_imported(room: str) -> set[str]:
    names = set()
    for name in _imports(PACKAGE / f"{room}.py"):
        if any(name == c or name.startswith(c + ".") for c in CORE):
            continue
        names.add(name[len(ROOM):] if name.startswith(ROOM) else name)
    return names


def test_every_room_is_listed():
    assert {p.stem for p in PACKAGE.glob("*.py")} == set(ALLOWED)


def test_rooms_import_only_what_the_map_allows():
    extra = {room: sorted(_rooms_imported(room) - ALLOWED[room]) for room in ALLOWED}
    assert not any(extra.values()), f"imports not allowed by docs/CONVENTIONS.md: {extra}"


def test_rooms_are_at_most_600_lines():
    lines = {room: len((PACKAGE / f"{room}.py").read_text().splitlines()) for room in ALLOWED}
    assert max(lines.values()) <= 600, lines


def test_every_name_of_the_analysis_imports_from_where_it_did():
    """The names the analysis module defined before it was cut (README, docs, tests, steps)."""
    before = {"MEASURES", "RULES", "REFERENCES", "check_threshold", "CheckedMatrices", "check_matrices",
              "ActivationMatrices", "TEXT_SUFFIXES", "PARQUET_SUFFIXES", "read_activation_table",
              "matrices_from_table", "FitMeasures", "fit_measures", "Factorisation", "factorise_repetitions",
              "CountSelection", "linear_fit_count", "tukey_kramer_neighbours", "select_count", "cosine_similarity",
              "MatchedSynergies", "match_synergies", "trapezoid", "TrapezoidFit", "fit_trapezoids", "SynergyResult",
              "strength_weights", "DriveSynergies", "drive_synergies", "extract_synergies"}
    assert set(an.__all__) == before
    for name in before:
        assert getattr(an, name) is getattr(syn, name), name
    assert an.select_count.__module__ == "sitstand_cli.synergies.count"
    assert an.extract_synergies.__module__ == "sitstand_cli.synergies.analysis"
