"""The synth package's rooms (docs/CONVENTIONS.md "synth/"): what each may import, the size bound,
that every name callers use imports from ``sitstand_cli.synth``, and that the helpers tests
replace live in the room that calls them."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_simulate_layout import _imports  # the same AST reading of a room's imports

import sitstand_cli.synth as sy

PACKAGE = Path(sy.__file__).parent
CORE = {"sitstand_cli.constants", "sitstand_cli.errors", "sitstand_cli.model"}

#: room -> the rooms and other sitstand_cli modules it may import (docs/CONVENTIONS.md).
ALLOWED = {
    "_common": set(),
    "motion": {"_common"},
    "events": {"_common", "motion"},
    "capacity": {"_common", "motion"},
    "drive": {"_common"},
    "markers": {"_common", "sitstand_cli.signals.landmarks"},
    "design": {"_common", "motion"},
    "files": {"_common", "motion", "events", "capacity", "drive", "markers", "design", "sitstand_cli.__version__"},
    "trials": {"_common", "files"},
    "rises": {"_common", "files"},
    "opencap": {"_common", "files", "markers"},
    "emg_only": {"_common", "drive", "files"},
    "cohort": {"_common", "files"},
    "__init__": {"_common", "motion", "events", "capacity", "drive", "markers", "design", "files", "trials", "rises", "opencap", "emg_only",
                 "cohort"},
}

#: Names imported from sitstand_cli.synth outside the package (tests, benchmarks, scripts, cli.py).
USED = ("make_subject", "default_lengths", "planted_synergies", "muscle_capacity", "MARKER_LABELS", "MARKER_MAP",
        "MARKER_RATE_HZ", "REF_HEIGHT_M", "SMOOTH_SIGMA_S", "_Rep", "_Smoothed", "_body_chair", "_lab_markers",
        "_lean_com_x", "_place_reachable", "_sagittal_markers", "_seated_hip_x", "_validate_options",
        "_refine_crossing", "_refine_maximum", "_min_duration_s", "force_rises", "make_chair_subject", "make_cohort")


def test_every_room_is_listed():
    assert {p.stem for p in PACKAGE.glob("*.py")} == set(ALLOWED)


def _outside_map(room: str) -> list[str]:
    """Project modules ``room`` imports that the map does not allow it (the core always may)."""
    core = lambda name: any(name == c or name.startswith(c + ".") for c in CORE)  # noqa: E731
    return sorted(name for name in _imports(PACKAGE / f"{room}.py") if not core(name) and name not in ALLOWED[room])


def test_rooms_import_only_what_the_map_allows():
    extra = {room: _outside_map(room) for room in ALLOWED}
    assert not any(extra.values()), f"imports not allowed by docs/CONVENTIONS.md: {extra}"


def test_rooms_are_at_most_600_lines():
    lines = {room: len((PACKAGE / f"{room}.py").read_text().splitlines()) for room in ALLOWED}
    assert max(lines.values()) <= 600, lines


def test_public_and_used_names_import_from_the_package():
    for name in sy.__all__ + list(USED):
        assert hasattr(sy, name), name
    assert sy.make_subject.__module__ == "sitstand_cli.synth.files"


@pytest.mark.parametrize("room, caller, helper", [
    ("files", "_write_subject", "_write_force_csv"),
    ("files", "_write_subject", "_capacity_figures"),
    ("events", "_place_reachable", "_place_events"),
    ("capacity", "muscle_capacity", "_LP_BATCH"),
])
def test_replaced_helpers_are_looked_up_in_the_callers_room(room, caller, helper):
    """tests/test_synth.py and tests/test_data_quality.py monkeypatch these on the room: the
    caller must read them from its own module's globals there."""
    mod = getattr(sy, room)
    assert hasattr(mod, helper)
    assert helper in getattr(mod, caller).__code__.co_names
