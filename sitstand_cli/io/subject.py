"""The subject file (``subject.toml``): who was recorded, which files, which channel is what.

See the README ("The subject file") for a full example. Every problem is reported as one line
naming the file and the key. Paths in the file are relative to the subject folder and must stay
inside it.
"""

from __future__ import annotations

import difflib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..constants import FORCE_CHANNELS, MUSCLES

#: Sites whose force can come from force platforms (``[force] seat = "platform:2"``).
FORCE_SITES: tuple[str, ...] = ("seat", "foot")
#: Values of ``[force] forward``: the lab axis pointing forward.
FORWARD_AXES: tuple[str, ...] = ("+x", "-x", "+y", "-y")
from ..errors import SitstandError
from ..guard import read_toml

SUBJECT_FILE = "subject.toml"
LANDMARK_KEYS = ("ankle", "knee", "trochanter", "asis", "posterior", "shoulder", "thorax")
ROLES = ("sts", "mvc", "empty_chair", "static")

_TOP_KEYS = {"format", "subject", "recording", "emg", "markers", "force"}
_SUBJECT_KEYS = {"id", "body_mass_kg", "height_m", "sex", "chair_height_m"}
_RECORDING_KEYS = {"name", "file", "importer", "options", "force_file", "force_importer",
                   "force_options", "force_time_offset_s", "role", "cycles", "reference_angles", "cycles_file",
                   "reference_model"}

#: Human ranges of the subject's numbers (inclusive); outside them the subject file is refused
#: unless ``allow_implausible`` (then a warning). Wide on purpose: a small child of 10 kg and
#: 0.7 m (paediatric labs, issue 20) to a bariatric 300 kg and 2.5 m; the chair's seat 0.1 m to
#: 1.5 m above the ankle joint.
#: What they catch is a wrong unit or a typo (72000 kg in grams, 174 m in cm, 1e30).
PLAUSIBLE_RANGES: dict[str, tuple[float, float, str]] = {
    "body_mass_kg": (10.0, 300.0, "kg"),
    "height_m": (0.7, 2.5, "m"),
    "chair_height_m": (0.1, 1.5, "m"),
}

#: Ranges of the subject file's other numbers (of their magnitude; inclusive). An MVC value is in
#: the raw EMG channel's unit: 1e-9 to 1e9 holds volts (MVC amplitudes of 1e-5 V to 1e-2 V),
#: millivolts, microvolts and ADC counts alike, and keeps the normalised EMG (EMG / MVC) finite.
#: A force scale converts the channel's unit to newtons: 1e-6 to 1e6 N per unit holds amplifier
#: gains in N/V (100–5000), N/mV and counts; 0 is refused (it would erase the channel), a negative
#: factor flips the sign. An offset (subtracted before scaling, in the channel's unit) is at most
#: 1e9; a recording's ``force_time_offset_s`` at most a day. Outside them it is a wrong unit or a
#: typo (1e-300, 1e300), refused in one line.
NUMBER_RANGES: dict[str, tuple[float, float, str]] = {
    "emg.mvc": (1e-9, 1e9, "in the EMG channel's raw unit (V, mV, µV or counts)"),
    "force.scale": (1e-6, 1e6, "N per unit of the channel, in magnitude; negative flips the sign"),
    "force.offset": (0.0, 1e9, "in the channel's unit, in magnitude"),
    "force_time_offset_s": (0.0, 86_400.0, "s, in magnitude: a day"),
}


def _check_range(c: "_Checker", key: str, value: float, table: str) -> float:
    """``value`` (finite already) within :data:`NUMBER_RANGES` ``[table]`` in magnitude."""
    lo, hi, what = NUMBER_RANGES[table]
    if not lo <= abs(value) <= hi:
        raise c.fail(key, f"{value!r} is outside {lo:g}…{hi:g} ({what}): a wrong unit or a typo?")
    return value


@dataclass(frozen=True)
class RecordingSpec:
    """One recording named in the subject file."""

    name: str
    file: Path  # absolute, inside the subject folder
    role: str = "sts"
    importer: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    force_file: Path | None = None
    force_importer: str | None = None
    force_options: dict[str, Any] = field(default_factory=dict)
    force_time_offset_s: float = 0.0
    #: how segment-phases cuts this recording into repetitions ('seat', 'whole',
    #: 'events:START,END'; None: 'auto'), docs/filtering_and_phases.md §7
    cycles: str | None = None
    #: an OpenSim IK ``.mot`` of this trial (joint angles), shown against ours by ``report``
    reference_angles: Path | None = None
    #: the OpenSim model (``.osim``) that IK used: the knee's reference is then θ2 of the model's
    #: markers at the IK pose (docs/filtering_and_phases.md §2.2); needs ``reference_angles``
    reference_model: Path | None = None
    #: a cycle-times file (one row per cycle start, :mod:`sitstand_cli.io.cycles`): its cycles
    #: become the recording's ``cycle_start`` / ``cycle_end`` events at ingest
    cycles_file: Path | None = None


@dataclass(frozen=True)
class Subject:
    """The parsed subject file."""

    folder: Path
    path: Path
    id: str
    #: None when the subject file gives none: an EMG-only subject needs neither (invdyn and
    #: simulate do, and say so)
    body_mass_kg: float | None
    height_m: float | None
    sex: str | None
    chair_height_m: float | None
    recordings: tuple[RecordingSpec, ...]
    emg: dict[str, str]            # recorded muscle (any name) -> channel label
    mvc: dict[str, float]          # recorded muscle -> MVC value in the channel's units
    markers: dict[str, list[str]]  # landmark -> candidate labels
    force: dict[str, str]          # seat_Fx… -> channel label
    force_scale: dict[str, float]  # channel -> factor to newtons
    force_offset: dict[str, float]  # channel -> offset subtracted before scaling
    #: Implausible values accepted with ``allow_implausible`` (one message each, for the outputs).
    warnings: tuple[str, ...] = ()
    emg_model_map: dict[str, str] = field(default_factory=dict)  # recorded -> model muscle or "none"
    #: site ("seat", "foot") -> force platforms (1-based, summed) giving its Fx and Fz
    force_platforms: dict[str, tuple[int, ...]] = field(default_factory=dict)
    #: the lab axis that points forward ("+x", "-y", …) for platform forces; None: from the markers
    force_forward: str | None = None
    #: the [subject] table's other scalar keys (group, condition, age_y, …; issue 24), in file order
    attributes: dict[str, Any] = field(default_factory=dict)

    def relative(self, path: Path) -> str:
        """A path inside the subject folder, as written in the outputs (POSIX, relative)."""
        return Path(path).resolve().relative_to(self.folder.resolve()).as_posix()


class _Checker:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, message: str) -> SitstandError:
        return SitstandError(f"{self.path}: {key}: {message}")

    def table(self, data: dict[str, Any], key: str, required: bool = False) -> dict[str, Any]:
        value = data.get(key.split(".")[-1])
        if value is None:
            if required:
                raise self.fail(f"[{key}]", "missing table")
            return {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, found {type(value).__name__}")
        return value

    def unknown(self, data: dict[str, Any], allowed: set[str], where: str) -> None:
        for key in data:
            if key not in allowed:
                raise self.fail(f"{where}{key}", f"unknown key (expected one of {', '.join(sorted(allowed))})")

    def number(self, data: dict[str, Any], key: str, where: str, *, required: bool = True,
               positive: bool = True, default: float | None = None) -> float | None:
        if key not in data:
            if required:
                raise self.fail(f"{where}{key}", "missing (a number is required)")
            return default
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(f"{where}{key}", f"expected a number, found {value!r}")
        if positive and value <= 0:
            raise self.fail(f"{where}{key}", f"expected a positive number, found {value!r}")
        return float(value)

    def string(self, data: dict[str, Any], key: str, where: str, required: bool = True) -> str | None:
        if key not in data:
            if required:
                raise self.fail(f"{where}{key}", "missing (a string is required)")
            return None
        value = data[key]
        if not isinstance(value, str) or not value.strip():
            raise self.fail(f"{where}{key}", f"expected a non-empty string, found {value!r}")
        return value

    def inside(self, folder: Path, value: str, key: str) -> Path:
        if "\0" in value:
            raise self.fail(key, f"{value!r} holds a NUL character, which no file name can")
        rel = Path(value)
        if rel.is_absolute():
            raise self.fail(key, f"{value!r} is an absolute path; paths must be relative to the subject folder")
        # Symbolic links are followed first: a link whose target is inside the folder is inside.
        try:
            resolved = (folder / rel).resolve()
        except (RuntimeError, OSError):  # a link loop: RuntimeError up to Python 3.12, OSError (ELOOP) after
            raise self.fail(key, f"{value!r} is a symbolic link loop (following the link leads back to it)") from None
        try:
            resolved.relative_to(folder.resolve())
        except ValueError:
            if ".." not in Path(os.path.normpath(rel)).parts:  # written inside, led out by a link
                raise self.fail(key, f"{value!r} is a symbolic link (or in a linked folder) to {str(resolved)!r}, "
                                     f"outside the subject folder; move the file into the folder") from None
            raise self.fail(key, f"{value!r} leaves the subject folder") from None
        return resolved


def _plausible(c: _Checker, subj: dict[str, Any], allow: bool, notes: list[str]) -> None:
    """Refuse (or, with ``allow``, note) a mass, height or chair height outside PLAUSIBLE_RANGES."""
    for key, (lo, hi, unit) in PLAUSIBLE_RANGES.items():
        value = subj.get(key)
        if value is None or lo <= value <= hi:
            continue
        what = f"{value:g} {unit} is outside the human range {lo:g}–{hi:g} {unit} (a wrong unit?)"
        if not allow:
            raise c.fail(f"subject.{key}", f"{what}; --allow-implausible accepts it")
        notes.append(f"{c.path}: subject.{key}: {what}; accepted (--allow-implausible)")


def load_subject(folder: Path, *, allow_implausible: bool = False) -> Subject:
    """Parse and check ``folder/subject.toml``; body mass, height and chair height must lie in
    :data:`PLAUSIBLE_RANGES` unless ``allow_implausible`` (then ``Subject.warnings`` says so)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SitstandError(f"{folder}: subject folder not found")
    path = folder / SUBJECT_FILE
    if not path.is_file():
        raise SitstandError(f"{folder}: no {SUBJECT_FILE} in the subject folder (see the README for its format)")
    data = read_toml(path, "subject file")
    c = _Checker(path)
    c.unknown(data, _TOP_KEYS, "")
    fmt = data.get("format", 1)
    if fmt != 1:
        raise c.fail("format", f"unsupported format {fmt!r} (this sitstand reads format 1)")

    subj = c.table(data, "subject", required=True)
    attributes = _attributes(c, {k: v for k, v in subj.items() if k not in _SUBJECT_KEYS})
    sid = c.string(subj, "id", "subject.")
    # optional for an EMG-only subject ([emg] without [markers] and [force]): the steps that need
    # them (invdyn, simulate) say so; required as soon as the file maps markers or forces
    emg_only = bool(c.table(data, "emg")) and not c.table(data, "markers") and not c.table(data, "force")
    mass = c.number(subj, "body_mass_kg", "subject.", required=not emg_only)
    height = c.number(subj, "height_m", "subject.", required=not emg_only)
    sex = c.string(subj, "sex", "subject.", required=False)
    if sex is not None and sex not in ("male", "female"):
        raise c.fail("subject.sex", f"expected 'male' or 'female', found {sex!r}")
    chair = c.number(subj, "chair_height_m", "subject.", required=False)
    notes: list[str] = []
    _plausible(c, {"body_mass_kg": mass, "height_m": height, "chair_height_m": chair}, allow_implausible, notes)

    emg, mvc, model_map = _emg_tables(c, c.table(data, "emg"))

    markers: dict[str, list[str]] = {}
    for landmark, labels in c.table(data, "markers").items():
        if landmark not in LANDMARK_KEYS:
            raise c.fail(f"markers.{landmark}", f"unknown landmark (expected one of {', '.join(LANDMARK_KEYS)})")
        if isinstance(labels, str):
            labels = [labels]
        if not isinstance(labels, list) or not labels or not all(isinstance(x, str) and x for x in labels):
            raise c.fail(f"markers.{landmark}", f"expected a list of marker labels, found {labels!r}")
        markers[landmark] = list(labels)

    force_table = c.table(data, "force")
    force: dict[str, str] = {}
    scale: dict[str, float] = {}
    offset: dict[str, float] = {}
    platforms: dict[str, tuple[int, ...]] = {}
    forward: str | None = None
    for key, value in force_table.items():
        if key in FORCE_SITES:
            platforms[key] = _platform_numbers(c, f"force.{key}", value)
            continue
        if key == "forward":
            if value not in FORWARD_AXES:
                raise c.fail("force.forward", f"expected one of {', '.join(FORWARD_AXES)} (the lab axis pointing "
                                              f"forward), found {value!r}")
            forward = value
            continue
        if key in ("scale", "offset"):
            if not isinstance(value, dict):
                raise c.fail(f"force.{key}", "expected a table of channel = number")
            for chan in value:
                if chan not in FORCE_CHANNELS:
                    raise c.fail(f"force.{key}.{chan}", f"unknown force channel (expected one of {', '.join(FORCE_CHANNELS)})")
                num = c.number(value, chan, f"force.{key}.", positive=False)
                if key == "scale" and num == 0:
                    raise c.fail(f"force.scale.{chan}", "expected a non-zero factor (negative flips the sign)")
                if num != 0:
                    _check_range(c, f"force.{key}.{chan}", num, f"force.{key}")
                (scale if key == "scale" else offset)[chan] = num  # type: ignore[assignment]
            continue
        if key not in FORCE_CHANNELS:
            raise c.fail(f"force.{key}", f"unknown force channel (expected one of "
                                         f"{', '.join(FORCE_CHANNELS + FORCE_SITES)}, forward, scale, offset)")
        if not isinstance(value, str) or not value.strip():
            raise c.fail(f"force.{key}", f"expected a channel label, found {value!r}")
        if value.strip().lower().startswith("platform:"):
            raise c.fail(f"force.{key}", f"{value!r}: platforms give a whole site; write "
                                         f"{key.split('_')[0]} = {value!r} instead")
        force[key] = value
    for site in platforms:
        both = [ch for ch in force if ch.startswith(site + "_")]
        if both:
            raise c.fail(f"force.{both[0]}", f"the {site} force comes from force.{site} (platforms); "
                                             f"remove force.{both[0]}")

    raw_recs = data.get("recording")
    if not raw_recs:
        raise c.fail("[[recording]]", "no recordings listed")
    if not isinstance(raw_recs, list):
        raise c.fail("recording", "expected an array of tables [[recording]]")
    recordings: list[RecordingSpec] = []
    names: set[str] = set()
    for i, rec in enumerate(raw_recs, start=1):
        where = f"recording[{i}]."
        if not isinstance(rec, dict):
            raise c.fail(f"recording[{i}]", "expected a table")
        c.unknown(rec, _RECORDING_KEYS, where)
        file_value = c.string(rec, "file", where)
        file = c.inside(folder, file_value, where + "file")  # type: ignore[arg-type]
        name = c.string(rec, "name", where, required=False) or Path(file_value).stem  # type: ignore[arg-type]
        if not all(ch.isalnum() or ch in "-_." for ch in name) or name.startswith("."):
            raise c.fail(where + "name", f"{name!r}: use letters, digits, '-', '_' and '.' only")
        if name in names:
            raise c.fail(where + "name", f"duplicate recording name {name!r}")
        names.add(name)
        role = rec.get("role", "sts")
        if role not in ROLES:
            raise c.fail(where + "role", f"expected one of {', '.join(ROLES)}, found {role!r}")
        force_file = None
        if "force_file" in rec:
            force_file = c.inside(folder, c.string(rec, "force_file", where), where + "force_file")  # type: ignore[arg-type]
        reference = None
        if "reference_angles" in rec:
            reference = c.inside(folder, c.string(rec, "reference_angles", where),  # type: ignore[arg-type]
                                 where + "reference_angles")
        model = None
        if "reference_model" in rec:
            if reference is None:
                raise c.fail(where + "reference_model", "needs reference_angles (the IK file computed with this model)")
            model = c.inside(folder, c.string(rec, "reference_model", where), where + "reference_model")  # type: ignore[arg-type]
        cycles_file = None
        if "cycles_file" in rec:
            cycles_file = c.inside(folder, c.string(rec, "cycles_file", where), where + "cycles_file")  # type: ignore[arg-type]
        for opt in ("options", "force_options"):
            if opt in rec and not isinstance(rec[opt], dict):
                raise c.fail(where + opt, "expected a table")
        cycles = c.string(rec, "cycles", where, required=False)
        if cycles is not None:
            from ..signals.cycles import parse_cycles

            try:
                parse_cycles(cycles, "cycles")
            except SitstandError as exc:
                raise c.fail(where + "cycles", str(exc).removeprefix(f"invalid value {cycles!r} for cycles: ")) from None
        recordings.append(RecordingSpec(
            name=name, file=file, role=role,
            importer=c.string(rec, "importer", where, required=False),
            options=dict(rec.get("options", {})),
            force_file=force_file,
            force_importer=c.string(rec, "force_importer", where, required=False),
            force_options=dict(rec.get("force_options", {})),
            force_time_offset_s=_check_range(c, f"{where}force_time_offset_s", c.number(  # type: ignore[arg-type]
                rec, "force_time_offset_s", where, required=False, positive=False, default=0.0), "force_time_offset_s"),
            cycles=cycles,
            reference_angles=reference,
            reference_model=model,
            cycles_file=cycles_file,
        ))
    return Subject(folder=folder, path=path, id=sid, body_mass_kg=mass, height_m=height,  # type: ignore[arg-type]
                   sex=sex, chair_height_m=chair, recordings=tuple(recordings), emg=emg, mvc=mvc,
                   markers=markers, force=force, force_scale=scale, force_offset=offset,
                   warnings=tuple(notes), emg_model_map=model_map, force_platforms=platforms,
                   force_forward=forward, attributes=attributes)


#: Keys of the manifest's subject entry that an attribute may not take (they hold the subject's
#: own record; steps/ingest.py), besides the [subject] keys themselves.
RESERVED_ATTRIBUTES = frozenset({"source_folder", "mvc", "landmark_map", "emg_map", "force_map", "force_platforms",
                                 "emg_muscles", "emg_model_map", "attributes"})
#: An attribute's name: an identifier (a table column in `sitstand group`), at most 64 characters.
_ATTRIBUTE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
#: The longest string value of an attribute (a group or condition label, a note).
ATTRIBUTE_TEXT_MAX = 200


def _attributes(c: _Checker, extra: dict[str, Any]) -> dict[str, Any]:
    """The [subject] keys besides id, body_mass_kg, height_m, sex, chair_height_m: group,
    condition, age_y … — scalars only (a string of at most ATTRIBUTE_TEXT_MAX characters, an
    integer, a finite number or a boolean), named as identifiers."""
    out: dict[str, Any] = {}
    for key, value in extra.items():
        where = f"subject.{key}"
        if not _ATTRIBUTE_NAME.match(key) or key in RESERVED_ATTRIBUTES:
            why = "a reserved name" if key in RESERVED_ATTRIBUTES else "not a name of letters, digits and '_' (≤ 64, not starting with a digit)"
            raise c.fail(where, f"unknown key, {why} (expected {', '.join(sorted(_SUBJECT_KEYS))} or a subject "
                                "attribute such as group, condition, age_y)")
        near = difflib.get_close_matches(key, sorted(_SUBJECT_KEYS), n=1, cutoff=0.8)
        if near:  # a typo of a known key would silently become an attribute
            raise c.fail(where, f"unknown key: did you mean {near[0]}? (an attribute needs a name unlike the "
                                f"subject keys {', '.join(sorted(_SUBJECT_KEYS))})")
        if isinstance(value, str):
            if not value.strip() or len(value) > ATTRIBUTE_TEXT_MAX or any(ord(ch) < 32 for ch in value):
                raise c.fail(where, f"expected a non-empty one-line string of at most {ATTRIBUTE_TEXT_MAX} characters, "
                                    f"found {value[:40]!r}{'…' if len(value) > 40 else ''}")
        elif isinstance(value, float):
            if not math.isfinite(value):
                raise c.fail(where, f"expected a finite number, found {value!r}")
        elif not isinstance(value, (bool, int)):
            raise c.fail(where, f"expected a scalar (a string, a number or a boolean) for a subject attribute, "
                                f"found a {type(value).__name__}")
        out[key] = value
    return out


#: Recorded muscle names: they become column names (``emg_<name>``) in the dataset.
_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
_EMG_SUBTABLES = ("mvc", "model_map")


def _emg_tables(c: _Checker, emg_table: dict[str, Any]) -> tuple[dict[str, str], dict[str, float], dict[str, str]]:
    """``[emg]`` (recorded muscle = channel label, any muscle names), ``[emg.mvc]`` (recorded
    muscle = MVC value) and ``[emg.model_map]`` (recorded muscle = model muscle or "none")."""
    emg: dict[str, str] = {}
    for muscle, label in emg_table.items():
        if muscle in _EMG_SUBTABLES:
            continue
        if not _NAME_OK.match(muscle) or muscle.lower() == "time":
            raise c.fail(f"emg.{muscle}", "a muscle name needs letters, digits, '_', '-' or '.' only "
                                          "(and not 'time')")
        if isinstance(label, dict):
            raise c.fail(f"emg.{muscle}", f"expected a channel label, found a table (the sub-tables of [emg] are "
                                          f"{', '.join(_EMG_SUBTABLES)})")
        if not isinstance(label, str) or not label.strip():
            raise c.fail(f"emg.{muscle}", f"expected a channel label, found {label!r}")
        emg[muscle] = label
    folded: dict[str, str] = {}
    for muscle in emg:
        if muscle.lower() in folded:
            raise c.fail(f"emg.{muscle}", f"the same muscle name as emg.{folded[muscle.lower()]} (names are compared "
                                          "ignoring case)")
        folded[muscle.lower()] = muscle
    mvc_table = emg_table.get("mvc", {})
    if not isinstance(mvc_table, dict):
        raise c.fail("emg.mvc", "expected a table of muscle = value")
    mvc: dict[str, float] = {}
    for muscle in mvc_table:
        if muscle not in emg:
            raise c.fail(f"emg.mvc.{muscle}", f"an MVC value for a muscle not mapped in [emg] (add {muscle} = \"<channel>\" "
                                              f"to [emg]; listed: {', '.join(emg) or 'none'})")
        mvc[muscle] = _check_range(c, f"emg.mvc.{muscle}", c.number(mvc_table, muscle, "emg.mvc."), "emg.mvc")  # type: ignore[arg-type]
    map_table = emg_table.get("model_map", {})
    if not isinstance(map_table, dict):
        raise c.fail("emg.model_map", "expected a table of recorded muscle = model muscle")
    model_map: dict[str, str] = {}
    choices = f"one of {', '.join(MUSCLES)}, or \"none\""
    for muscle, target in map_table.items():
        if muscle not in emg:
            raise c.fail(f"emg.model_map.{muscle}", f"not a muscle listed in [emg] (listed: {', '.join(emg) or 'none'})")
        if not isinstance(target, str) or (target not in MUSCLES and target.lower() != "none"):
            raise c.fail(f"emg.model_map.{muscle}", f"expected a model muscle ({choices}), found {target!r}")
        model_map[muscle] = "none" if target.lower() == "none" else target
    return emg, mvc, model_map


def _platform_numbers(c: _Checker, key: str, value: Any) -> tuple[int, ...]:
    """``"platform:2"`` or ``"platform:1+3"`` -> (2,) or (1, 3): the plates summed for a site."""
    text = value.strip() if isinstance(value, str) else ""
    head, _, numbers = text.partition(":")
    parts = [p.strip() for p in numbers.split("+")]
    if head.strip().lower() != "platform" or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise c.fail(key, f"expected \"platform:N\" or \"platform:N+M…\" (force platforms numbered from 1, "
                          f"as in the file), found {value!r}")
    plates = tuple(int(p) for p in parts)
    if len(set(plates)) != len(plates):
        raise c.fail(key, f"{value!r} names a platform twice")
    return plates
