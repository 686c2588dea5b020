"""``init``: a first, commented ``subject.toml`` guessed from a lab's recording files.

What is guessed (and how; every guess is a commented line saying so, everything not guessed is a
commented ``NOT GUESSED`` line that says what to fill in):

* **markers**: each landmark from the usual spellings of Plug-in-Gait / Helen Hayes (LANK, LKNE,
  LASI, SACR / VSAC / LPSI, LSHO, C7…), OpenCap (``r_knee_study``, ``L.ASIS_study``, ``RHJC``…),
  OpenPose keypoints (``RKnee``), Qualisys (``R_FLE``, ``R_IAS``…) and plain words
  (``r knee``). Labels are compared case-blind without separators and without a Vicon subject
  prefix (``Subject:LASI``); only markers with data count;
* **EMG**: channels in volts whose label names a muscle (``TA``, ``Tib Ant``, ``Tibialis
  anterior``, ``R_TIB``, ``EMG_VL``…); one side (right when both are there) is mapped and the
  other side's channels are listed;
* **force**: channels whose label names the site and component (``Fz_seat``, ``Feet Fx``), or
  the force platform(s) under the feet — the plates whose outline holds each foot's
  median position (heel, toe, ankle markers) — and under the seat — a loaded plate, not under
  the feet, whose outline (10 cm margin) holds the pelvis centre during ≥ 20 % of the frames;
* **force files**: ``sts01_force.csv`` (``_forces``, ``_grf``, ``_fp``) is the ``force_file`` of
  ``sts01.c3d`` when both are given;
* **subject**: the id from the folder name; mass and height only when the file says so (Vicon
  PROCESSING:Bodymass/Height); otherwise they are left for the user (required).

The recording files are copied into the subject folder (which must hold them) unless they are
already inside it. An existing ``subject.toml`` is never overwritten silently.
"""

from __future__ import annotations

import json
import re
import shutil
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SitstandError
from ..guard import broken_path_reason, utf8_name
from .ingest import VOLT_UNITS
from ..plugins import choose_importer
from ..recording import Recording
from .session import SessionMetadata, Trials
from .store import sha256_file
from .subject import SUBJECT_FILE

SIDES = {"l": "L", "left": "L", "r": "R", "right": "R"}

#: Landmark -> normalised spellings (side-less; a side prefix l/r/left/right is added), in order
#: of preference. A spelling starting with "=" is a central marker (no side).
LANDMARK_SPELLINGS: dict[str, tuple[str, ...]] = {
    "ankle": ("ank", "ankle", "lm", "lmal", "latmal", "malleolus", "fal", "lat_ankle"),
    "knee": ("kne", "knee", "lek", "fle", "lfe", "knee1", "latknee", "lat_knee"),
    "trochanter": ("tro", "troch", "gt", "ftc", "hjc", "hip"),
    "asis": ("asi", "asis", "ias"),
    "posterior": ("=sacr", "=sacrum", "=vsac", "=vsacral", "=sac", "psi", "psis", "ips"),
    "shoulder": ("sho", "shoulder", "should", "acr", "acromion", "sae"),
    "thorax": ("=c7", "=cv7", "=clav", "=ij", "=neck"),
}
#: Foot markers used to find the platform under each foot.
FOOT_SPELLINGS = ("hee", "heel", "calc", "fcc", "toe", "bigtoe", "fm1", "fm5", "met", "mt1", "mt5", "5meta",
                  "ank", "ankle", "fal", "lm")
#: Pelvis markers used to find the platform under the seat.
PELVIS_SPELLINGS = LANDMARK_SPELLINGS["asis"] + tuple(s.lstrip("=") for s in LANDMARK_SPELLINGS["posterior"])

#: Muscle -> normalised spellings of EMG channel labels (after side and "emg" tokens are removed).
EMG_SPELLINGS: dict[str, tuple[str, ...]] = {
    "TA": ("ta", "tibant", "tibialisanterior", "tibialisant", "tib", "tibialis", "tibanterior"),
    "GAS": ("gas", "gast", "gastroc", "gastrocnemius", "gastrocnemiusmedialis", "gastrocnemiuslateralis",
            "gastrocmed", "gastroclat", "gasmed", "gaslat", "mg", "lg", "medgas", "latgas", "jum", "jumeaux",
            "gastromed", "gastrolat", "gastrocnemiusmed", "gastrocnemiuslat"),
    "SOL": ("sol", "soleus"),
    "RF": ("rf", "rectusfemoris", "recfem", "rectfem", "rectusfem", "rec", "rectus"),
    "VAS": ("vas", "vl", "vm", "vastus", "vastuslateralis", "vastusmedialis", "vaste", "vasteext", "vastlat",
            "vastmed", "vaslat", "vasmed", "vastusmed", "vastuslat"),
    "BFL": ("bf", "bfl", "bflh", "bicepsfemoris", "bicepsfemorislonghead", "bicepsfemoriscaputlongus",
            "bicepsfemoriscaputlongu", "bic", "biceps", "bicfem", "bicepsfem", "hamlat", "hamstring", "ischio"),
    "BFS": ("bfs", "bfsh", "bicepsfemorisshorthead", "bicepsfemoriscaputbreve"),
    "GMA": ("gma", "gmax", "glutmax", "glmax", "gluteusmaximus", "glutealmax", "gluteus", "glut"),
    "SAR": ("sar", "sart", "sartorius"),
    "RA": ("ra", "rabd", "rectusabdominis", "recabd", "rectabd", "rectusabd", "abd"),
    "ES": ("es", "erector", "erectorspinae", "erecspin", "ers", "paraspinal", "lumbarerector"),
    "LD": ("ld", "latdorsi", "latissimus", "latissimusdorsi", "lat"),
    "IL": ("il", "ilio", "iliopsoas", "iliacus", "psoas"),
}
REQUIRED_LANDMARKS = ("ankle", "knee", "asis", "posterior", "shoulder")
#: Landmarks whose every matching marker is listed (SACR and the PSIS pair; C7 and CLAV), as in
#: the kinematics' default map; for the others the first spelling found wins.
AVERAGED = ("posterior", "thorax")


def normalise(label: str) -> str:
    """Lower case, without a ``Subject:`` prefix, an OpenCap ``_study`` suffix and separators."""
    text = label.split(":")[-1].lower()
    text = re.sub(r"[_.\s-]*study$", "", text)
    return re.sub(r"[^a-z0-9]", "", text)


def _side_split(label: str) -> tuple[str | None, str]:
    """(side, the rest normalised) of a label: a leading or trailing l/r/left/right token, or
    else a leading l/r letter (``LASI``); the rest may still start with l/r when no side."""
    raw = label.split(":")[-1].lower()
    raw = re.sub(r"[_.\s-]*study$", "", raw)
    tokens = [t for t in re.split(r"[^a-z0-9]+", raw) if t]
    if tokens and tokens[0] in SIDES and len(tokens) > 1:
        return SIDES[tokens[0]], "".join(tokens[1:])
    if tokens and tokens[-1] in SIDES and len(tokens) > 1:
        return SIDES[tokens[-1]], "".join(tokens[:-1])
    joined = "".join(tokens)
    for word in ("left", "right"):
        if joined.startswith(word) and len(joined) > len(word):
            return SIDES[word], joined[len(word):]
    return None, joined


def _sided(label: str) -> list[tuple[str | None, str]]:
    """Readings of a label as (side, rest): the side split, and a leading l/r letter."""
    side, rest = _side_split(label)
    out = [(side, rest)]
    if side is None and len(rest) > 1 and rest[0] in "lr":
        out.append((SIDES[rest[0]], rest[1:]))
    return out


def _match_markers(labels: Sequence[str], spellings: Iterable[str]) -> list[str]:
    """Labels (both sides, file order) of the first spelling that matches any label."""
    for spelling in spellings:
        if spelling.startswith("="):
            found = [lab for lab in labels if normalise(lab) == spelling[1:]]
        else:
            found = [lab for lab in labels if any(s is not None and rest == spelling for s, rest in _sided(lab))]
        if found:
            return found
    return []


@dataclass
class Guess:
    """What ``init`` found in the files (the TOML is written from it)."""

    landmarks: dict[str, list[str]] = field(default_factory=dict)
    emg: dict[str, str] = field(default_factory=dict)
    emg_other_side: dict[str, str] = field(default_factory=dict)
    emg_unmapped: list[str] = field(default_factory=list)  # live channels first, then the flat ones
    emg_side: str | None = None
    emg_flat: list[str] = field(default_factory=list)  # channels without signal (mapped or not)
    foot_plates: list[int] = field(default_factory=list)
    seat_plates: list[int] = field(default_factory=list)
    plate_notes: list[str] = field(default_factory=list)
    platforms: int = 0
    #: seat_Fx… -> analog channel whose label names the site and the component (when no platform)
    force_channels: dict[str, str] = field(default_factory=dict)
    force_units: dict[str, str] = field(default_factory=dict)
    body_mass_kg: float | None = None
    height_m: float | None = None
    #: where the mass / height / sex came from (the subject file's comments); None: the file's
    #: PROCESSING parameters (mass, height) or nowhere (sex)
    mass_source: str | None = None
    height_source: str | None = None
    sex: str | None = None
    sex_source: str | None = None


#: Medial partners of the joint markers: when present they are listed with the lateral ones, so
#: the landmark is the epicondyles' / malleoli's mid-point, the joint centre (OpenCap
#: ``r_mknee_study``, ``r_mankle_study``; Qualisys ``R_FME``, ``R_TAM``; Plug-in Gait ``RKNM``,
#: ``RMMA``). docs/filtering_and_phases.md §2.2 measures the maps against OpenSim IK.
MEDIAL_SPELLINGS: dict[str, tuple[str, ...]] = {
    "knee": ("mknee", "medknee", "kneemed", "fme", "knm", "mkn", "mfe"),
    "ankle": ("mankle", "medankle", "anklemed", "tam", "mma", "mmal", "mmed", "med"),
}


def guess_landmarks(rec: Recording) -> dict[str, list[str]]:
    """Landmark -> marker labels (with data) from the usual spellings. OpenCap's augmented
    anatomical markers (``*_study``) are preferred to the video keypoints beside them
    (``RKnee``, ``RShoulder``…), which are the keypoint detector's guesses of the joints, where
    both are present; the lateral joint markers are joined by their medial partners when every
    side has one."""
    if rec.markers is None:
        return {}
    valid = np.isfinite(rec.markers.positions_m).all(axis=2).any(axis=0)
    labels = [lab for k, lab in enumerate(rec.markers.labels) if valid[k]]
    study = [lab for lab in labels if re.search(r"[_.\s-]study$", lab, re.I)]
    out = {}
    for landmark, spellings in LANDMARK_SPELLINGS.items():
        for pool in ([study, labels] if study else [labels]):
            if landmark in AVERAGED:  # every marker present is averaged, as the default map does
                found = [lab for sp in spellings for lab in _match_markers(pool, [sp])]
                found = list(dict.fromkeys(found))
            else:
                found = _match_markers(pool, spellings)
            if found:
                medial = [lab for lab in _match_markers(pool, MEDIAL_SPELLINGS.get(landmark, ())) if lab not in found]
                sides = lambda labs: sorted(_side_split(lab)[0] or "" for lab in labs)  # noqa: E731
                # only a partner for every side (one medial marker alone would pull its side's average)
                out[landmark] = found + (medial if medial and sides(medial) == sides(found) else [])
                break
    return out


def _emg_name(label: str) -> list[tuple[str | None, str, str | None]]:
    """Readings of an EMG channel label: (side, recorded muscle name, model muscle or None).

    A label naming one of the model's muscles (:data:`EMG_SPELLINGS`) is named by it; else a
    name the muscle map knows (:mod:`sitstand_cli.io.muscle_map`: ``SM`` → a proxy of BFL, ``GMED``
    → no counterpart) is kept under its own name, for synergies and the map at ingest."""
    from .muscle_map import ALIASES, NO_COUNTERPART, base_name

    out: list[tuple[str | None, str, str | None]] = []
    for side, rest in _emg_readings(label):
        bare = re.sub(r"emg\d*", "", rest)
        forms = (rest, bare, re.sub(r"\d+$", "", bare))
        muscle = next((m for form in forms for m, sp in EMG_SPELLINGS.items() if form in sp), None)
        if muscle is not None:
            out.append((side, muscle, muscle))
    if not out:
        key = base_name(re.sub(r"(?i)emg\d*", " ", label.split(":")[-1]).strip())
        if key in ALIASES or key in NO_COUNTERPART:
            side = next((s for s, _ in _sided(label) if s is not None), None)
            squashed = re.sub(r"emg\d*", "", normalise(label))
            if side is None and len(squashed) == len(key) + 1:  # a side letter glued on: SemiTendL, RGlutMed
                glued = squashed[-1] if squashed[:-1] == key.lower() else squashed[0] if squashed[1:] == key.lower() else ""
                side = SIDES.get(glued)
            out.append((side, key, ALIASES[key][0] if key in ALIASES else None))
    return out


def _emg_readings(label: str) -> list[tuple[str | None, str]]:
    """:func:`_sided`'s readings of an EMG label, then a trailing side letter glued on
    (``RectFemL``, ``VastusMedR``, ``TibAntL``: the lab's side suffix without a separator)."""
    out = _sided(label)
    for side, rest in list(out):
        if side is None and len(rest) > 2 and rest[-1] in "lr":
            out.append((SIDES[rest[-1]], rest[:-1]))
    return out


def guess_emg(rec: Recording) -> tuple[dict[str, str], dict[str, str], list[str], str | None]:
    """Recorded muscle -> channel of one side (right when both), the other side's channels, the
    volt channels left unmapped, and the side chosen.

    Channels of one side naming the same model muscle (VM and VL: the vasti) are all kept, under
    the names the muscle map knows (their mean feeds the model muscle at ingest)."""
    from .muscle_map import ALIASES, base_name

    if rec.analogs is None:
        return {}, {}, [], None
    a = rec.analogs
    volts = [lab for lab, u in zip(a.labels, a.units) if u.strip().lower() in VOLT_UNITS]
    # a file without units (a CSV of EMG only, no units row): every channel is a candidate
    unitless = [lab for lab, u in zip(a.labels, a.units) if not u.strip()]
    if not any(u.strip() for u in a.units):
        volts = unitless
    candidates = volts + [lab for lab in unitless if lab not in volts and _emg_name(lab)]
    per_side: dict[str | None, list[tuple[str, str]]] = {}
    used: set[str] = set()
    for lab in candidates:
        readings = _emg_name(lab)
        if readings:
            side, name, _ = readings[0]
            per_side.setdefault(side, []).append((name, lab))
            used.add(lab)
    side = "R" if "R" in per_side else ("L" if "L" in per_side else None)

    def named(items: list[tuple[str, str]]) -> dict[str, str]:
        out: dict[str, str] = {}
        for name, lab in items:
            if name in out:  # a second channel for that muscle: both under their own known names
                first = out.pop(name)
                for label in (first, lab):
                    key = base_name(re.sub(r"(?i)emg\d*", " ", label.split(":")[-1]).strip())
                    out[key if key in ALIASES and key not in out else name] = label
            else:
                out[name] = lab
        return out

    chosen = named(per_side.get(side, []))
    other: dict[str, str] = {}
    if side is not None:  # channels without a side fill in muscles the chosen side lacks
        for name, lab in named(per_side.get(None, [])).items():
            if name in chosen:
                other.setdefault(name, lab)
            else:
                chosen[name] = lab
    for s, items in per_side.items():
        if s not in (side, None):
            for name, lab in named(items).items():
                other.setdefault(name, lab)
    unmapped = [lab for lab in volts if lab not in used]
    return chosen, other, unmapped, side


#: A channel with fewer distinct finite values than this is flat (a dead or unplugged channel).
FLAT_DISTINCT_VALUES = 4


def flat_channels(rec: Recording, labels: Sequence[str]) -> list[str]:
    """The ``labels`` of analog channels without signal: all NaN, or fewer than
    :data:`FLAT_DISTINCT_VALUES` distinct values (a constant, or a dead channel's 1–2 ADC steps)."""
    if rec.analogs is None:
        return []
    a = rec.analogs
    flat = []
    for lab in labels:
        if lab not in a.labels:
            continue
        x = a.data[:, a.labels.index(lab)]
        x = x[np.isfinite(x)]
        if np.unique(x).size < FLAT_DISTINCT_VALUES:
            flat.append(lab)
    return flat


def _inside(points_xy: np.ndarray, corners_xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """Whether points (N, 2) lie inside a convex quadrilateral (4, 2), grown by ``margin_m``."""
    centre = corners_xy.mean(axis=0)
    inside = np.isfinite(points_xy).all(axis=1)
    for k in range(4):
        a, b = corners_xy[k], corners_xy[(k + 1) % 4]
        edge = b - a
        normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
        if normal @ (centre - a) > 0:
            normal = -normal  # outward
        with np.errstate(invalid="ignore"):
            inside &= (points_xy - a) @ normal <= margin_m
    return inside


def _quiet_nan(fn, *args, **kwargs):
    """``np.nanmean``/``np.nanmedian`` without the warning for all-NaN slices (NaN is the answer)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(*args, **kwargs)


SIDE_NAMES = {"L": "left ", "R": "right ", "?": ""}


def guess_plates(rec: Recording) -> tuple[list[int], list[int], list[str]]:
    """The platforms under the feet and under the seat, read from where the markers stand."""
    notes: list[str] = []
    if not rec.platforms:
        return [], [], notes
    if rec.markers is None:
        return [], [], ["no markers: cannot tell which platform is under the feet or the seat"]
    m = rec.markers
    feet: dict[str, list[int]] = {}
    for lab in _match_markers_all(m.labels, FOOT_SPELLINGS):
        side = next((s for s, _ in _sided(lab) if s is not None), "?")
        feet.setdefault(side, []).append(m.labels.index(lab))
    foot_plates: list[int] = []
    for side, idx in sorted(feet.items()):
        median = _quiet_nan(np.nanmedian, m.positions_m[:, idx, :2].reshape(-1, 2), axis=0)[None]
        for p in rec.platforms:
            if _inside(median, p.corners_m[:, :2])[0] and p.number not in foot_plates:
                foot_plates.append(p.number)
                notes.append(f"the {SIDE_NAMES.get(side, '')}foot markers stand on platform {p.number}")
    if feet and not foot_plates:
        notes.append("the foot markers stand on none of the platforms")
    if not feet:
        notes.append("no heel/toe/ankle markers: cannot tell which platform is under the feet")
    pelvis = [m.labels.index(lab) for lab in _match_markers_all(m.labels, PELVIS_SPELLINGS)]
    seat_plates: list[int] = []
    if pelvis:
        centre = _quiet_nan(np.nanmean, m.positions_m[:, pelvis, :2], axis=1)
        for p in rec.platforms:
            if p.number in foot_plates:
                continue
            load = p.force_n @ p.normal
            if not np.nanmax(load, initial=0.0) > 50.0:
                continue
            above = _inside(centre, p.corners_m[:, :2], 0.10)
            share = float(above.mean())
            # a seat carries the body while no foot stands on it (walking over a floor plate:
            # the pelvis passes above it while a foot loads it)
            foot_on = np.zeros(centre.shape[0], dtype=bool)
            for idx in feet.values():
                for k in idx:
                    foot_on |= _inside(m.positions_m[:, k, :2], p.corners_m[:, :2])
            frame_load = _frame_values(load, p.time_s, m.time_s)
            loaded_above = above & (frame_load > 50.0)
            if share >= 0.20 and loaded_above.any() and (loaded_above & ~foot_on).mean() >= 0.8 * loaded_above.mean():
                seat_plates.append(p.number)
                notes.append(f"the pelvis is above platform {p.number} in {100 * share:.0f} % of the frames")
        if not seat_plates:
            notes.append("no loaded platform under the pelvis: the seat force is not on a platform of this file")
    else:
        notes.append("no pelvis markers: cannot tell which platform is under the seat")
    return sorted(foot_plates), sorted(seat_plates), notes


def _frame_values(values: np.ndarray, time_s: np.ndarray, frame_time_s: np.ndarray) -> np.ndarray:
    """``values`` sampled at the marker frames (nearest earlier analog sample)."""
    idx = np.clip(np.searchsorted(time_s, frame_time_s), 0, values.size - 1)
    return values[idx]


def _match_markers_all(labels: Sequence[str], spellings: Iterable[str]) -> list[str]:
    """Every sided label matching any of the spellings (central ones too)."""
    out = []
    for lab in labels:
        readings = _sided(lab)
        if any(rest == s.lstrip("=") for _, rest in readings for s in spellings):
            out.append(lab)
    return out


SITE_WORDS = {"seat": ("seat", "chair", "stool", "bench"), "foot": ("foot", "feet", "floor", "ground")}


def guess_force_channels(rec: Recording) -> tuple[dict[str, str], dict[str, str]]:
    """seat_Fx, seat_Fz, foot_Fx, foot_Fz from analog labels naming a site and a component
    (``Fz_seat``, ``Seat Fz``, ``FeetFx``…), with their units."""
    if rec.analogs is None:
        return {}, {}
    found: dict[str, str] = {}
    units: dict[str, str] = {}
    for lab, unit in zip(rec.analogs.labels, rec.analogs.units):
        tokens = [t for t in re.split(r"[^a-z0-9]+", lab.lower()) if t]
        joined = "".join(tokens)
        for site, words in SITE_WORDS.items():
            if not any(w in joined for w in words):
                continue
            for comp in ("fx", "fz"):
                if comp in tokens or joined.startswith(comp) or joined.endswith(comp):
                    key = f"{site}_F{comp[1]}"
                    if key not in found:
                        found[key] = lab
                        units[key] = unit
    return found, units


def guess(recs: Sequence[Recording]) -> Guess:
    """The mapping guessed from the first recording with markers / EMG / platforms."""
    g = Guess()
    for rec in recs:
        if not g.landmarks:
            g.landmarks = guess_landmarks(rec)
        if not g.emg:
            g.emg, g.emg_other_side, g.emg_unmapped, g.emg_side = guess_emg(rec)
            g.emg_flat = flat_channels(rec, [*g.emg.values(), *g.emg_other_side.values(), *g.emg_unmapped])
            g.emg_unmapped = ([lab for lab in g.emg_unmapped if lab not in g.emg_flat]
                              + [lab for lab in g.emg_unmapped if lab in g.emg_flat])
        if not g.force_channels:
            g.force_channels, g.force_units = guess_force_channels(rec)
        if rec.platforms and not g.platforms:
            g.platforms = len(rec.platforms)
            g.foot_plates, g.seat_plates, g.plate_notes = guess_plates(rec)
        info = rec.metadata.get("subject", {}) if isinstance(rec.metadata.get("subject"), dict) else {}
        g.body_mass_kg = g.body_mass_kg or info.get("body_mass_kg")
        g.height_m = g.height_m or info.get("height_m")
    force_labels = set(g.force_channels.values())  # a channel mapped as a force is no unmapped EMG channel
    g.emg_unmapped = [lab for lab in g.emg_unmapped if lab not in force_labels]
    return g


def _q(text: str) -> str:
    """A TOML basic string. JSON's escapes are TOML's, but JSON leaves DEL (U+007F) as it is, which
    TOML forbids unescaped, and a lone surrogate (a byte of a name that is not UTF-8, as Python
    decodes it) is no character TOML can hold: it becomes U+FFFD."""
    text = re.sub(r"[\ud800-\udfff]", "\ufffd", text)
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def recording_name_ok(name: str) -> bool:
    """What ``ingest`` accepts as a recording name (io/subject.py): letters, digits, '-', '_' and
    '.', not starting with '.'."""
    return bool(name) and not name.startswith(".") and all(ch.isalnum() or ch in "-_." for ch in name)


def recording_name(stem: str, taken: set[str]) -> str:
    """A recording name ``ingest`` accepts, made from a file's name without extension: every other
    character becomes '_' (``my trial 01`` -> ``my_trial_01``), leading dots are dropped, and a
    name already in ``taken`` gets ``_2``, ``_3`` …"""
    name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in stem).lstrip(".") or "recording"
    base, k = name, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    return name


def _c(text: str) -> str:
    """Text from a file made safe inside a TOML comment (no control characters, no lone surrogates)."""
    return re.sub(r"[\x00-\x1f\x7f]", " ", re.sub(r"[\ud800-\udfff]", "\ufffd", text))


def _list(labels: Sequence[str]) -> str:
    return "[" + ", ".join(_q(x) for x in labels) + "]"


def _role(name: str) -> str:
    low = name.lower()
    if "mvc" in low:
        return "mvc"
    if "empty" in low or "calib" in low:
        return "empty_chair"
    return "sts"


FORCE_FILE_SUFFIXES = ("_force", "_forces", "_grf", "_fp", "-force", "-forces", "-grf")


def pair_force_files(names: Sequence[str]) -> dict[str, str]:
    """Force file -> the recording it belongs to: ``sts01_force.csv`` (or ``_forces``, ``_grf``,
    ``_fp``) goes with the file whose name without extension is ``sts01``."""
    stems = {Path(n).stem: n for n in names}
    pairs = {}
    for n in names:
        stem = Path(n).stem
        for suffix in FORCE_FILE_SUFFIXES:
            if stem.lower().endswith(suffix) and stem[: -len(suffix)] in stems and stems[stem[: -len(suffix)]] != n:
                pairs[n] = stems[stem[: -len(suffix)]]
                break
    return pairs


#: A trial-based clip (issue 20): at most this long, s (one rise; a five-times test lasts ≥ 8 s) …
TRIAL_CLIP_MAX_S = 4.0
#: … with events naming a rise's start and end (case-insensitive, after a Left/Right/General
#: prefix and a trailing trial number are set aside: "Seating4", "General Standing4").
_RISE_START = re.compile(r"^(seat(ing|ed)?|sit(ting)?|sit[ _-]?down|start|begin|onset|rise[ _-]?(start|onset)|sts[ _-]?start)$")
_RISE_END = re.compile(r"^(stand(ing)?|stood|stand[ _-]?up|end|finish|offset|rise[ _-]?end|sts[ _-]?end)$")


def trial_cycles(rec: Recording) -> str | None:
    """``"events:START,END"`` for a file that looks like one trial of a trial-based protocol — a
    clip of at most :data:`TRIAL_CLIP_MAX_S` whose events name the start and the end of a rise
    and pair into at least one cycle (signals/cycles.py) — else None."""
    from ..signals.cycles import pair_events

    spans = [s.time_s for s in (rec.markers, rec.analogs) if s is not None and s.time_s.size > 1]
    if not rec.events or not spans or max(float(t[-1] - t[0]) for t in spans) > TRIAL_CLIP_MAX_S:
        return None
    bases: dict[str, str] = {}  # folded base label -> as written in the file
    for e in rec.events:
        bare = re.sub(r"^\s*(left|right|general)\s+", "", e.label.strip(), flags=re.IGNORECASE)
        base = re.sub(r"[\s_-]*\d+$", "", bare) or bare
        bases.setdefault(" ".join(base.split()).casefold(), base)
    starts = [b for k, b in bases.items() if _RISE_START.match(k)]
    ends = [b for k, b in bases.items() if _RISE_END.match(k)]
    pairs = [(a, b) for a in starts for b in ends]
    events = [(e.label, e.time_s) for e in rec.events]
    for a, b in pairs:
        if pair_events(events, a, b)[0]:
            return f"events:{a},{b}"
    return None


def render(subject_id: str, files: Sequence[tuple[str, Recording]], g: Guess,
           force_files: dict[str, str] | None = None, references: dict[str, str] | None = None,
           unpaired: dict[str, str] | None = None, how: dict[str, str] | None = None,
           cycles_files: dict[str, str] | None = None, reference_model: str | None = None) -> str:
    """The commented subject.toml text (``cycles_files``: cycle-times file → its recording;
    ``reference_model``: the OpenSim model of the IK files, named beside each ``reference_angles``)."""
    emg_only = _emg_only(files, g)
    L: list[str] = [
        "# subject.toml written by `sitstand init` — check every line before you ingest.",
        "# Lines marked NOT GUESSED need you; commented alternatives show what else the files hold.",
        "# Format: README, \"The subject file\". Then: sitstand ingest <this folder> --out DATASET",
        "format = 1",
        "",
        "[subject]",
        f"id = {_q(subject_id)}",
    ]
    if g.body_mass_kg:
        L.append(f"body_mass_kg = {g.body_mass_kg:g}        # {_c(g.mass_source or 'from the file (PROCESSING:Bodymass)')}")
    elif emg_only:
        L.append("# body_mass_kg = 70.0     # optional for EMG only (invdyn and simulate need it): the mass, kg")
    else:
        L.append("# body_mass_kg = 70.0     # NOT GUESSED (required): the subject's mass, kg")
    if g.height_m and g.height_source and g.height_source.startswith("estimated"):
        L.append(f"# height_m: {_c(g.height_source)}")
        L.append(f"height_m = {g.height_m:g}            # ESTIMATED from the markers (note above): check it")
    elif g.height_m:
        L.append(f"height_m = {g.height_m:g}            # {_c(g.height_source or 'from the file (PROCESSING:Height)')}")
    elif emg_only:
        L.append("# height_m = 1.70         # optional for EMG only (invdyn and simulate need it): the height, m")
    else:
        L.append("# height_m = 1.70         # NOT GUESSED (required): the subject's height, m")
    if g.sex:
        L.append(f"sex = {_q(g.sex)}            # {_c(g.sex_source or 'from the file')}")
    else:
        L.append("# sex = \"female\"           # optional: \"male\" or \"female\" (anthropometric tables)")
    L += ["# chair_height_m = 0.45    # optional: seat height above the ankle joint, m (without it: from the "
          "seated hip height, docs/lab_files.md)", ""]
    force_files = force_files or {}
    by_recording = {rec_name: f for f, rec_name in force_files.items()}
    references, unpaired = references or {}, unpaired or {}
    reference_files = set(references.values())
    for name, why in unpaired.items():
        L.append(f"# {_c(name)}: {_c(why)} (not a recording)")
    # the names ingest will give: the file's name without extension when it is a valid, unused name
    reserved = {Path(name).stem for name, _ in files
                if name not in force_files and name not in reference_files and name not in unpaired
                and recording_name_ok(Path(name).stem)}
    given: set[str] = set()
    for name, rec in files:
        if name in force_files or name in reference_files or name in unpaired:
            continue
        role = _role(Path(name).stem)
        L += ["[[recording]]", f"file = {_q(name)}"]
        stem = Path(name).stem
        if recording_name_ok(stem) and stem not in given:
            given.add(stem)  # ingest names the recording after its file
        else:
            why = ("is the name of another recording" if recording_name_ok(stem)
                   else "is not a recording name ingest accepts (letters, digits, '-', '_', '.')")
            rec_name = recording_name(stem, given | reserved)
            given.add(rec_name)
            L.append(f"name = {_q(rec_name)}   # the file's own name {_c(_q(stem))} {why}")
        cycles_of = {r: c for c, r in (cycles_files or {}).items()}
        if name in cycles_of:
            L.append(f"cycles_file = {_q(cycles_of[name])}   # guessed from the file names: each cycle is a repetition")
        if name in by_recording:
            why = (how or {}).get(by_recording[name], "guessed from the file names")
            L += [f"force_file = {_q(by_recording[name])}         # {_c(why)}",
                  "force_time_offset_s = 0.0        # check: added to the force file's times (its clock -> the recording's)"]
        if name in references:
            why = (how or {}).get(references[name], "guessed from the file names")
            L.append(f"reference_angles = {_q(references[name])}   # OpenSim IK of this trial ({_c(why)}): report "
                     f"shows ours against it")
            if reference_model is not None:
                L.append(f"reference_model = {_q(reference_model)}   # the model of that IK (given to init): the "
                         f"knee is compared through its markers (docs/filtering_and_phases.md §2.2)")
        L.append(f"role = {_q(role)}" + ("                  # guessed from the file name" if role != "sts" else "")
                 if role != "sts" else "# role = \"sts\"             # or \"mvc\", \"empty_chair\"")
        cycles = trial_cycles(rec)
        if cycles:
            L.append(f"cycles = {_q(cycles)}   # a short clip with a rise's start and end events: one repetition each")
        if rec.events:
            shown = _c(", ".join(f"{e.label} {e.time_s:.2f} s" for e in rec.events[:8]))
            more = f" … ({len(rec.events)} in all)" if len(rec.events) > 8 else ""
            L.append(f"# events in the file: {shown}{more} (stored with the recording)")
        L.append("")
    L.append("[markers]                  # landmark = marker labels (left/right averaged)")
    no_markers = not g.landmarks and all(rec.markers is None for _, rec in files)
    if emg_only:
        L.append("# none: the files hold EMG only (no markers, no force): the EMG synergies need neither; "
                 "`sitstand run` skips invdyn and simulate")
    elif no_markers:  # e.g. a sensorised chair's force files (issue 20, protocol 4)
        L.append("# none in the files: segment-phases finds the seat-offs from the force alone (phases 1, 3, 4 "
                 "missing); `sitstand run` skips invdyn and simulate")
    for lm in ("ankle", "knee", "trochanter", "asis", "posterior", "shoulder", "thorax") if not (emg_only or no_markers) else ():
        if lm in g.landmarks:
            L.append(f"{lm} = {_list(g.landmarks[lm])}")
        elif lm in REQUIRED_LANDMARKS:
            L.append(f"# {lm} = [\"?\", \"?\"]        # NOT GUESSED (required by segment-phases): the {lm} markers")
        else:
            L.append(f"# {lm} = [\"?\", \"?\"]        # not found (optional)")
    L += ["", "[emg]                      # muscle = analog channel label"]
    if g.emg_side:
        L.append(f"# the {'right' if g.emg_side == 'R' else 'left'} side is mapped; the other side's channels are "
                 f"in comments")
    from ..constants import MUSCLES

    from .muscle_map import ALIASES

    feeds: dict[str, list[str]] = {}
    for name in g.emg:
        model = name if name in MUSCLES else ALIASES.get(name, (None, ""))[0]
        if model is not None:
            feeds.setdefault(model, []).append(name)
    for muscle in MUSCLES:
        if muscle in g.emg:
            other = f"   # other side: {_c(_q(g.emg_other_side[muscle]))}" if muscle in g.emg_other_side else ""
            L.append(f"{muscle} = {_q(g.emg[muscle])}{other}")
        elif muscle in feeds:
            L.append(f"# {muscle}: from {', '.join(feeds[muscle])} (below; the muscle map at ingest)")
        elif emg_only:
            L.append(f"# {muscle} = \"?\"{' ' * (4 - len(muscle))}          # not found (optional)")
        else:
            L.append(f"# {muscle} = \"?\"{' ' * (4 - len(muscle))}          # NOT GUESSED")
    for name in g.emg:
        if name in MUSCLES:
            continue
        model, kind = ALIASES.get(name, (None, ""))
        what = (f"feeds {model}" + (" (a proxy: a synergist)" if kind == "proxy" else "") if model
                else "no counterpart in the model: synergies only")
        other = f"; other side: {_c(_q(g.emg_other_side[name]))}" if name in g.emg_other_side else ""
        L.append(f"{name} = {_q(g.emg[name])}   # {what}{other}")
    L += _unmapped_lines(g)
    L += ["", "[force]                    # forces on the body: x forward, z up (N)"]
    for note in g.plate_notes:
        L.append(f"# {note}")
    if emg_only:
        L.append("# none in the files (EMG only)")
    for site, plates in (("foot", g.foot_plates), ("seat", g.seat_plates)) if not emg_only else ():
        channels = {k: v for k, v in g.force_channels.items() if k.startswith(site + "_")}
        if plates:
            L.append(f"{site} = \"platform:{'+'.join(map(str, plates))}\"")
        elif channels:
            for key, label in sorted(channels.items()):
                unit = g.force_units.get(key, "")
                note = ("" if unit == "N" else "   # unit not given in the file: if not N, give [force.scale]" if not unit
                        else f"   # in {unit}: give [force.scale] and [force.offset] to make newtons")
                L.append(f"{key} = {_q(label)}{note}")
            L.append(f"# check that {site} Fx points forward and Fz up (force on the body); a negative "
                     f"[force.scale] flips a channel")
        elif site == "foot":
            L.append("# foot = \"platform:N\"       # NOT GUESSED: the platform(s) under the feet, or foot_Fx/foot_Fz "
                     "= \"<channel>\"")
        elif g.foot_plates or any(k.startswith("foot_") for k in g.force_channels):
            L.append("# seat = \"platform:N\"       # no seat force found: segment-phases then finds seat-off from the "
                     "feet or the hip, invdyn estimates the seat force (a platform, seat_Fz = \"<channel>\" if you have one)")
        else:
            L.append("# seat = \"platform:N\"       # NOT GUESSED (segment-phases needs the seat force): a platform, "
                     "seat_Fz = \"<channel>\", or a force_file in [[recording]]")
    if g.platforms:
        L.append(f"# the file has {g.platforms} force platform(s); sums are allowed (\"platform:1+3\")")
    if g.foot_plates or g.seat_plates:
        L.append("# forward = \"+x\"           # optional: the lab axis pointing forward (default: from the markers)")
    return "\n".join(L) + "\n"


def _wrapped(head: str, labels: Sequence[str], width: int = 100) -> list[str]:
    """``# head: a, b, c`` over as many comment lines as it takes (every label, none cut)."""
    lines, line = [], f"# {head}:"
    for k, lab in enumerate(labels):
        item = f" {_c(lab)}" + ("," if k < len(labels) - 1 else "")
        if len(line) + len(item) > width and line != f"# {head}:":
            lines.append(line)
            line = "#  "
        line += item
    return lines + [line]


def _unmapped_lines(g: Guess) -> list[str]:
    """The EMG-like channels init did not map: the live ones first, then the flat (dead) ones
    apart, every one listed; and the mapped channels that are flat."""
    live = [lab for lab in g.emg_unmapped if lab not in g.emg_flat]
    flat = [lab for lab in g.emg_unmapped if lab in g.emg_flat]
    out: list[str] = []
    if live:
        out += _wrapped(f"channels with signal not mapped ({len(live)}; map a muscle as name = \"<channel>\")", live)
    if flat:
        out += _wrapped(f"flat channels, no signal (dead or unplugged; {len(flat)})", flat)
    dead_mapped = [f"{name} = {lab}" for name, lab in g.emg.items() if lab in g.emg_flat]
    if dead_mapped:
        out += _wrapped("mapped above but flat in the file (a dead electrode? check)", dead_mapped)
    return out


def _emg_only(files: Sequence[tuple[str, Recording]], g: Guess) -> bool:
    """The files hold EMG and nothing else of the chain: no markers, no platforms, no force channel."""
    return (bool(g.emg) and not g.landmarks and not g.platforms and not g.force_channels
            and all(rec.markers is None and not rec.platforms for _, rec in files))


@dataclass
class InitResult:
    """What ``init`` wrote."""

    path: Path
    copied: list[str]
    guess: Guess
    text: str

    @property
    def not_guessed(self) -> list[str]:
        """The keys left for the user (commented NOT GUESSED lines)."""
        keys = (re.match(r"^#\s*([A-Za-z_]+)\s*=", line) for line in self.text.splitlines() if "NOT GUESSED" in line)
        return [k.group(1) for k in keys if k]


def init_subject(files: Sequence[Path], out: Path, *, force: bool = False, importer: str | None = None) -> InitResult:
    """Write ``out/subject.toml`` guessed from ``files`` (copied into ``out`` when outside it)."""
    out = Path(out)
    if not files:
        raise SitstandError("init: give at least one recording file")
    target = out / SUBJECT_FILE
    if target.exists() and not force:
        raise SitstandError(f"{target}: already exists; not overwritten (use --force to replace it)")
    if out.exists() and not out.is_dir():
        raise SitstandError(f"{out}: exists and is not a folder")
    from .session import group_trials, is_metadata_file, read_session_metadata

    paths = _expand_folders([Path(f) for f in files])
    from_folders = {f for f in paths if f not in [Path(x) for x in files]}
    skipped: dict[str, str] = {}  # a folder's file its importer cannot read: left out, said in a comment
    for f in paths:
        if not f.is_file():
            raise SitstandError(f"{f}: {broken_path_reason(f) or 'file not found'}")
    metadata_files = [f for f in paths if is_metadata_file(f)]
    session = read_session_metadata(metadata_files[0]) if metadata_files else None
    names = [utf8_name(p.name) for p in paths]  # a copy of a file whose name is not UTF-8 gets a UTF-8 name
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SitstandError(f"init: two files are called {dup[0]!r}; rename one (they would share a name in {out})")
    recs: list[tuple[str, Recording]] = []
    to_copy: list[tuple[Path, Path]] = []
    cycles, paths = _cycle_files(paths)
    models = [f for f in paths if f.suffix.lower() == ".osim"]   # the IK's OpenSim model (docs §2.2)
    if len(models) > 1:
        raise SitstandError(f"init: {len(models)} OpenSim models given ({', '.join(f.name for f in models)}); give the "
                            "one the IK files were computed with")
    paths = [f for f in paths if f not in models]
    model_rel = None
    for f in models:
        model_rel, dest = _subject_rel(f, out)
        if dest is not None:
            to_copy.append((f, dest))
    if not paths:
        raise SitstandError("init: only cycle-times files given; give the recording files too")
    for f in paths + cycles:
        if f in cycles:
            rel, dest = _subject_rel(f, out)
            if dest is not None:
                to_copy.append((f, dest))
            continue
        try:
            rec = (Recording(path=f, metadata={"format": "session metadata"}) if f in metadata_files
                   else choose_importer(f, importer).read(f, {}))
        except SitstandError as exc:
            if f not in from_folders:
                raise
            skipped[f.name] = f"left out: {exc}"
            continue
        try:
            rel = f.resolve().relative_to(out.resolve()).as_posix()
            if utf8_name(rel) != rel:  # a raw file is never renamed; subject.toml (UTF-8) cannot name it
                raise SitstandError(f"{f}: the file name is not UTF-8 text, which subject.toml cannot hold; "
                                    f"rename it (e.g. to {utf8_name(rel)!r})")
        except ValueError:
            rel = utf8_name(f.name)
            dest = out / rel
            if dest.exists() and sha256_file(dest) != sha256_file(f):
                raise SitstandError(f"{dest}: a different file of that name is already in the subject folder")
            if not dest.exists():
                to_copy.append((f, dest))
        recs.append((rel, rec))
    meta_rels = {rel for rel, rec in recs if rec.metadata.get("format") == "session metadata"}
    readable = [(rel, rec) for rel, rec in recs if rel not in meta_rels]
    trials = group_trials(readable, pair_force_files([rel for rel, _ in readable]))
    g = guess(_with_force_files(readable, trials.force_files) + [r for _, r in readable])
    if not g.foot_plates and g.platforms:  # ground-reaction files' plates carry the feet
        grf = [p.number for f in trials.force_files for rel, r in readable if rel == f
               for p in r.platforms if p.type == 0]
        if grf:
            g.foot_plates = [n for n in dict.fromkeys(grf) if n not in g.seat_plates]  # numbered per file
            g.plate_notes.append(f"the ground-reaction columns' plates {'+'.join(map(str, g.foot_plates))} are taken "
                                 f"as the feet's (a ground-reaction .mot: check)")
    _subject_numbers(g, session, readable, trials)
    subject_id = re.sub(r"[^A-Za-z0-9_.-]", "_", out.resolve().name) or "subject"
    cycles_pairs = _pair_cycles(cycles, out, [rel for rel, _ in readable])
    unused_model = ({model_rel: "an OpenSim model, and no IK file (reference angles) to compare through it"}
                    if model_rel is not None and not trials.references else {})
    text = render(subject_id, readable, g, trials.force_files, trials.references,
                  trials.unpaired | {rel: "session metadata (read for the subject's mass, height and sex)"
                                     for rel in meta_rels} | skipped | unused_model, trials.how, cycles_pairs,
                  reference_model=model_rel)
    copied = _write_folder(out, target, text, to_copy)
    return InitResult(target, copied, g, text)


def _write_folder(out: Path, target: Path, text: str, to_copy: list[tuple[Path, Path]]) -> list[str]:
    """Copy the recordings into ``out`` and write ``subject.toml``, each through a fresh temporary
    file renamed into place. Nothing is written through a symbolic link: a ``subject.toml`` or a
    recording's name in ``out`` that is a link is refused, naming it, before the first write (its
    target keeps its bytes)."""
    import os

    from .store import atomic_path, refuse_link

    for path in [target, *(dest for _, dest in to_copy)]:
        refuse_link(path)
    out.mkdir(parents=True, exist_ok=True)
    mask = os.umask(0)
    os.umask(mask)
    copied = []
    for src, dest in to_copy:
        with atomic_path(dest) as tmp:
            shutil.copyfile(src, tmp)
            os.chmod(tmp, 0o666 & ~mask)  # a temporary file is private (0o600); the subject's files are not
        copied.append(dest.name)
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
        os.chmod(tmp, 0o666 & ~mask)
    return copied


def _expand_folders(paths: list[Path]) -> list[Path]:
    """The files of a folder given in place of files (not recursive), in name order: those an
    importer reads (by their name), a session metadata file and an OpenSim model (``.osim``);
    files given stay as they are."""
    from ..plugins import loaded_importers
    from .session import is_metadata_file

    importers = list(loaded_importers().values())
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")
                           and f.name != SUBJECT_FILE
                           and (is_metadata_file(f) or f.suffix.lower() == ".osim"
                                or any(i.can_read(f) for i in importers)))
            if not found:
                raise SitstandError(f"{p}: no recording file in the folder that an importer can read")
            out += found
        else:
            out.append(p)
    return out


def _with_force_files(recs: Sequence[tuple[str, Recording]], force_files: dict[str, str]) -> list[Recording]:
    """Each recording paired with a force file that has platforms (a ground-reaction .mot) as one
    recording: its markers over the force file's plates, so that the plates under the feet and
    the seat are found from the markers."""
    by_name = dict(recs)
    out = []
    for force, name in force_files.items():
        rec, frec = by_name.get(name), by_name.get(force)
        if rec is not None and frec is not None and frec.platforms and not rec.platforms:
            out.append(Recording(path=rec.path, markers=rec.markers, analogs=rec.analogs, platforms=frec.platforms,
                                 metadata=rec.metadata))
    return out


def _subject_numbers(g: Guess, session: SessionMetadata | None, recs: Sequence[tuple[str, Recording]],
                     trials: Trials) -> None:
    """Mass, height and sex from the session metadata where the files gave none; a height
    estimated from the markers where nothing gives one (said in the subject file)."""
    from .session import estimate_height

    if not g.body_mass_kg and session is not None and session.body_mass_kg:
        g.body_mass_kg, g.mass_source = session.body_mass_kg, f"from {session.path.name} (mass_kg)"
    if not g.height_m and session is not None and session.height_m:
        g.height_m, g.height_source = session.height_m, f"from {session.path.name} (height_m)"
    if session is not None and session.sex:
        g.sex, g.sex_source = session.sex, f"from {session.path.name} (gender_mf)"
    if not g.height_m:
        skip = set(trials.force_files) | set(trials.references.values()) | set(trials.unpaired)
        for rel, rec in recs:
            if rel in skip or rec.markers is None:
                continue
            est = estimate_height(rec.markers)
            if est is not None:
                g.height_m, g.height_source = est.height_m, f"{est.how} ({rel})"
                break
def _cycle_files(paths: Sequence[Path]) -> tuple[list[Path], list[Path]]:
    """(cycle-times files, the other files): a cycle-times file (``…_cycles.csv``, io/cycles.py)
    is checked here, and not read as a recording."""
    from .cycles import is_cycle_file, read_cycles

    cycles = [p for p in paths if is_cycle_file(p)]
    for p in cycles:
        read_cycles(p)  # a malformed file: one line now, not at ingest
    return cycles, [p for p in paths if p not in cycles]


def _subject_rel(f: Path, out: Path) -> tuple[str, Path | None]:
    """The file's path in the subject folder, and where to copy it (None when already inside)."""
    try:
        return f.resolve().relative_to(out.resolve()).as_posix(), None
    except ValueError:
        dest = out / f.name
        if dest.exists() and sha256_file(dest) != sha256_file(f):
            raise SitstandError(f"{dest}: a different file of that name is already in the subject folder") from None
        return f.name, (None if dest.exists() else dest)


def _pair_cycles(cycles: Sequence[Path], out: Path, recordings: Sequence[str]) -> dict[str, str]:
    """Cycle-times file (as written in subject.toml) → its recording, by the files' stems; a
    cycles file that matches no recording, or several, is an error naming it."""
    from .cycles import pair_cycle_files

    rels = [_subject_rel(p, out)[0] for p in cycles]
    pairs = pair_cycle_files([*recordings, *rels])
    for p, rel in zip(cycles, rels):
        if rel not in pairs:
            raise SitstandError(f"{p}: a cycle-times file, but no one recording among the files has its stem "
                                f"(expected e.g. {Path(rel).stem.rsplit('_', 1)[0]}.csv or …_emg.csv beside it)")
    return pairs
