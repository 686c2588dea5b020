"""The subject of a dataset as the steps see it: one typed, read-only view of the manifest's
``subject`` table (what ingest stored from subject.toml), with the documented defaults applied
here and nowhere else.

* ``sex`` — the subject file's, else ``"male"`` (the de Leva proportions the model then uses;
  ``sex_recorded`` keeps what the file said, None when it said nothing);
* ``chair_height_m`` — the subject file's, else None: each step says what it falls back on
  (invdyn: the seated hip, else :data:`DEFAULT_CHAIR_HEIGHT_M` scaled to the body; simulate:
  the chair invdyn used, else :data:`DEFAULT_CHAIR_HEIGHT_M`);
* ``group``, ``condition`` — the cohort analysis' labels (issue 24), None when not given;
  ``attributes`` every other scalar key of the table (``age_y = 71``), for the cohort tables.

``Subject.from_manifest`` is the one reader of ``manifest["subject"]``; the runner
(:mod:`sitstand_cli.steps._runner`) builds it once per step as ``run.subject``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from .model.skeleton import ChairParams

#: SPEC §6's chair height above the ankle joint, m (the sample subject's chair).
DEFAULT_CHAIR_HEIGHT_M: float = ChairParams().height_m
#: The sex whose de Leva proportions are used when the subject file gives none.
DEFAULT_SEX = "male"

#: Keys of the manifest's subject table that are no cohort attribute: the body, the labels, and
#: what ingest keeps of the subject file's channel maps and of where it came from.
_NOT_ATTRIBUTES = frozenset({
    "id", "body_mass_kg", "height_m", "sex", "chair_height_m", "group", "condition",
    "source_folder", "mvc", "landmark_map", "emg_map", "force_map", "force_platforms", "emg_muscles",
    "emg_model_map"})


def _text(value: Any) -> str | None:
    return None if value is None or value == "" else str(value)


def _number(value: Any) -> float | None:
    return None if value is None or isinstance(value, bool) else float(value)


@dataclass(frozen=True)
class Subject:
    """The dataset's subject (read-only); build it with :meth:`from_manifest`."""

    id: str | None = None
    mass_kg: float | None = None          # body mass; None for an EMG-only subject file
    height_m: float | None = None
    sex: str = DEFAULT_SEX                 # the sex the model uses (the file's, else DEFAULT_SEX)
    sex_recorded: str | None = None        # what the subject file said
    chair_height_m: float | None = None    # the subject file's chair height above the ankle, m
    group: str | None = None
    condition: str | None = None
    attributes: Mapping[str, Any] = field(default_factory=dict, hash=False)
    #: the body keys ingest stored as None (the subject file gave neither): invdyn and simulate need them
    missing_body: tuple[str, ...] = ()
    mvc: Mapping[str, float] = field(default_factory=dict, hash=False)       # MVC values given per muscle
    landmark_map: Mapping[str, Any] | None = field(default=None, hash=False)  # [markers] of the subject file
    emg_map: Mapping[str, Any] = field(default_factory=dict, hash=False)      # [emg]: model muscle -> channel

    @classmethod
    def from_manifest(cls, manifest: Mapping[str, Any]) -> "Subject":
        """The view of ``manifest["subject"]`` (an empty subject when the table is absent)."""
        return cls.from_table(manifest.get("subject") or {})

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | "Subject") -> "Subject":
        """The view of a subject table (the manifest's ``subject``); a Subject is returned as it is."""
        if isinstance(table, Subject):
            return table
        if not isinstance(table, Mapping):
            table = {}
        sex = _text(table.get("sex"))
        chair = _number(table.get("chair_height_m"))
        attributes = {k: v for k, v in table.items() if k not in _NOT_ATTRIBUTES
                      and isinstance(v, (str, int, float, bool)) and not isinstance(k, bool)}
        return cls(id=_text(table.get("id")), mass_kg=_number(table.get("body_mass_kg")),
                   height_m=_number(table.get("height_m")), sex=sex or DEFAULT_SEX, sex_recorded=sex,
                   chair_height_m=chair or None,  # 0 is no chair height (the subject file's range starts at 0.1 m)
                   group=_text(table.get("group")), condition=_text(table.get("condition")),
                   attributes=MappingProxyType(attributes),
                   # ingest writes both keys (None when not given); a dataset without them predates EMG-only subjects
                   missing_body=tuple(k for k in ("body_mass_kg", "height_m") if k in table and table[k] is None),
                   mvc=MappingProxyType(dict(table.get("mvc") or {})),
                   landmark_map=table.get("landmark_map") or None,
                   emg_map=MappingProxyType(dict(table.get("emg_map") or {})))
