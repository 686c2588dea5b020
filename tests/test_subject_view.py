"""The typed subject view of a dataset (sitstand_cli/subject_view.py): the manifest's subject
table read once, its documented defaults applied in that one place."""

from __future__ import annotations

import dataclasses

import pytest

from sitstand_cli.model.skeleton import ChairParams
from sitstand_cli.subject_view import DEFAULT_CHAIR_HEIGHT_M, DEFAULT_SEX, Subject

#: what ingest stores (steps/ingest.py) for a subject file with a body, plus the cohort keys (issue 24)
TABLE = {"id": "p07", "body_mass_kg": 64, "height_m": 1.62, "sex": "female", "chair_height_m": 0.47,
         "source_folder": "/data/p07", "mvc": {"TA": 0.5}, "landmark_map": {"hip": ["LTRO"]}, "emg_map": {"TA": "EMG1"},
         "force_map": {}, "force_platforms": {}, "emg_muscles": ["TA"], "emg_model_map": None,
         "group": "older", "condition": "pre", "age_y": 71, "dominant_side": "right", "notes": ["a", "list"]}


def test_a_full_table() -> None:
    s = Subject.from_manifest({"subject": TABLE})
    assert (s.id, s.mass_kg, s.height_m, s.sex, s.sex_recorded) == ("p07", 64.0, 1.62, "female", "female")
    assert isinstance(s.mass_kg, float) and s.chair_height_m == 0.47
    assert (s.group, s.condition) == ("older", "pre")
    # every other scalar key, and nothing ingest keeps for the chain (maps, the folder) nor a list
    assert dict(s.attributes) == {"age_y": 71, "dominant_side": "right"}
    assert dict(s.mvc) == {"TA": 0.5} and s.landmark_map == {"hip": ["LTRO"]} and dict(s.emg_map) == {"TA": "EMG1"}
    assert s.missing_body == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mass_kg = 70.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.attributes["age_y"] = 72  # type: ignore[index]


def test_the_defaults_are_applied_here() -> None:
    s = Subject.from_manifest({"subject": {"id": "x", "body_mass_kg": None, "height_m": None, "sex": None,
                                           "chair_height_m": None}})
    assert s.sex == DEFAULT_SEX == "male" and s.sex_recorded is None
    assert s.chair_height_m is None and DEFAULT_CHAIR_HEIGHT_M == ChairParams().height_m == 0.555
    assert s.missing_body == ("body_mass_kg", "height_m")  # an EMG-only subject file gave neither
    assert (s.group, s.condition, dict(s.attributes)) == (None, None, {})
    # a dataset ingested before EMG-only subjects has no such keys: nothing is missing
    empty = Subject.from_manifest({})
    assert empty.missing_body == () and empty.mass_kg is None and empty.sex == "male"
    assert Subject.from_table(s) is s


def test_the_steps_take_the_view(tmp_path) -> None:
    """The helpers that took the manifest's table take the view (or the table) alike."""
    from sitstand_cli.steps.invdyn import _check_estimated_seat
    from sitstand_cli.steps.simulate import SimulateParams, _chair_height
    from sitstand_cli.model.segments import segment_params
    import numpy as np

    manifest = {"subject": TABLE, "steps": []}
    assert _chair_height(SimulateParams(), manifest) == 0.47
    assert _chair_height(SimulateParams(), {"subject": {"chair_height_m": None}, "steps": []}) == DEFAULT_CHAIR_HEIGHT_M
    seat = np.zeros((1, 3, 2))
    seat[..., 1] = 600.0
    time = np.array([0.0, 0.5, 1.0])
    a = _check_estimated_seat(seat, Subject.from_table(TABLE), segment_params("table1"), time, [])
    b = _check_estimated_seat(seat, TABLE, segment_params("table1"), time, [])
    assert a == b and a["plausible"]
