"""Markerless (OpenCap-style) sessions for ``init``: the session's metadata file, the trial's
reference joint angles (an OpenSim IK ``.mot``) and the body height estimated from the markers.

* :func:`read_session_metadata`: ``sessionMetadata.yaml``'s flat top-level ``key: value`` lines
  (``mass_kg``, ``height_m``, ``gender_mf``, ``subjectID``). Read with the standard library: the
  project does not depend on PyYAML, and the keys used are plain scalars at the top level.
  Nested blocks (``checkerBoard:`` …) and lists are skipped.
* :func:`is_reference_angles`: an OpenSim storage file of generalised coordinates (``inDegrees``
  in its header, columns such as ``knee_angle_r``, ``hip_flexion_r``, ``ankle_angle_r``,
  ``lumbar_extension``) and no ground reactions: kept as a trial's ``reference_angles``, not a
  recording.
* :func:`estimate_height`: the stature from a standing frame's markers, vertical = lab +z (the
  importers' axes): the top of the head when a head-top marker is there, else the shoulders'
  height divided by :data:`SHOULDER_HEIGHT_FRACTION` (Winter, *Biomechanics and Motor Control of
  Human Movement*, 4th ed. 2009, Fig. 4.1: the acromion at 0.818 H). Heights are taken frame by
  frame above the lowest foot marker of the same frame (so a lab floor that is not at z = 0, or
  a slightly tilted ground, does not matter), and the standing frame is the 95th percentile of
  those heights over the recording (a sit-to-stand stands part of the time; walking all of it).
  Foot markers sit a little above the floor (≈ 1–3 cm), which lowers the estimate by about that
  much over 0.818. Measured: OpenCap walk (shared data) 1.89 m for a stated 1.86 m (+1.4 %);
  gait2354 1.77 m from the shoulders, 1.77 m from ``Top.Head``, for 1.8 m.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SitstandError
from ..recording import MarkerStream, Recording
from ..textformat import read_text

#: Session metadata file names (OpenCap's), compared case-blind.
METADATA_NAMES = ("sessionmetadata.yaml", "sessionmetadata.yml")
#: Shoulder (acromion) height / stature (Winter 2009, Fig. 4.1).
SHOULDER_HEIGHT_FRACTION = 0.818
#: Percentile of the per-frame heights taken as the standing frame.
STANDING_PERCENTILE = 95.0
#: Columns that mark an OpenSim coordinates file (IK) usable as reference angles.
REFERENCE_COORDINATES = ("knee_angle_r", "knee_angle_l", "hip_flexion_r", "hip_flexion_l",
                         "ankle_angle_r", "ankle_angle_l", "lumbar_extension")

#: Normalised marker names (lower case, no separators, no ``_study``) of the top of the head.
_HEAD_TOP = ("tophead", "headtop", "vertex", "top")
#: Normalised shoulder marker names (sided: l/r/left/right prefix or suffix removed).
_SHOULDER = ("sho", "shoulder", "acromion", "acromium", "acr", "sae")
#: Normalised foot marker names (sided).
_FOOT = ("hee", "heel", "calc", "toe", "bigtoe", "smalltoe", "5meta", "mt1", "mt5", "fm1", "fm5", "fcc",
         "toetip", "toelat", "toemed", "midfootsup", "midfootlat", "met")


def is_metadata_file(path: Path) -> bool:
    """Whether ``path`` is a session metadata file (``sessionMetadata.yaml``)."""
    return Path(path).name.lower() in METADATA_NAMES


@dataclass(frozen=True)
class SessionMetadata:
    """What a session metadata file says about the subject (None: not given)."""

    path: Path
    body_mass_kg: float | None = None
    height_m: float | None = None
    sex: str | None = None
    subject_id: str | None = None


def _scalar(text: str) -> str:
    text = text.split(" #", 1)[0].strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        text = text[1:-1]
    return text


def read_session_metadata(path: Path) -> SessionMetadata:
    """Mass, height, sex and subject id from the top-level lines of ``sessionMetadata.yaml``.

    ``mass_kg`` and ``height_m`` must be numbers when present; ``gender_mf`` ``m``/``f`` (or
    ``male``/``female``) gives the sex, anything else is ignored (no sex)."""
    path = Path(path)
    try:
        text, _ = read_text(path)
    except OSError as exc:
        raise SitstandError(f"{path}: cannot read the session metadata ({exc.strerror or exc})") from None
    top: dict[str, str] = {}
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(.*)$", line)  # top level only: no indentation
        if m and m.group(2).strip():
            top[m.group(1)] = _scalar(m.group(2))
    numbers: dict[str, float | None] = {}
    for key in ("mass_kg", "height_m"):
        value = top.get(key)
        if value is None or value.lower() in ("null", "~", ""):
            numbers[key] = None
            continue
        try:
            numbers[key] = float(value)
        except ValueError:
            raise SitstandError(f"{path}: {key}: expected a number, found {value!r}") from None
    sex = {"m": "male", "male": "male", "f": "female", "female": "female"}.get(top.get("gender_mf", "").lower())
    return SessionMetadata(path, numbers["mass_kg"], numbers["height_m"], sex, top.get("subjectID") or None)


def is_reference_angles(rec: Recording) -> bool:
    """An OpenSim coordinates file (IK result): storage with ``inDegrees``, coordinate columns such
    as ``knee_angle_r``, no ground reactions and no markers."""
    if rec.markers is not None or rec.platforms or rec.analogs is None:
        return False
    header = rec.metadata.get("header") if isinstance(rec.metadata.get("header"), dict) else {}
    if rec.metadata.get("format") not in ("mot", "sto") or "inDegrees" not in header:
        return False
    return any(lab in REFERENCE_COORDINATES for lab in rec.analogs.labels)


def _normal(label: str) -> str:
    text = label.split(":")[-1].lower()
    text = re.sub(r"[_.\s-]*study$", "", text)
    return re.sub(r"[^a-z0-9]", "", text)


def _unsided(label: str) -> str:
    """The normalised name without a side (``r_shoulder`` → ``shoulder``, ``LHEE`` → ``hee``)."""
    raw = label.split(":")[-1].lower()
    raw = re.sub(r"[_.\s-]*study$", "", raw)
    tokens = [t for t in re.split(r"[^a-z0-9]+", raw) if t]
    if len(tokens) > 1 and tokens[0] in ("l", "r", "left", "right"):
        tokens = tokens[1:]
    elif len(tokens) > 1 and tokens[-1] in ("l", "r", "left", "right"):
        tokens = tokens[:-1]
    joined = "".join(tokens)
    for word in ("left", "right"):
        if joined.startswith(word) and len(joined) > len(word):
            return joined[len(word):]
    if len(joined) > 2 and joined[0] in "lr" and joined[1:] in _SHOULDER + _FOOT:
        return joined[1:]
    return joined


def _columns(markers: MarkerStream, names: Sequence[str], sided: bool) -> list[int]:
    key = _unsided if sided else _normal
    return [k for k, lab in enumerate(markers.labels) if key(lab) in names
            and np.isfinite(markers.positions_m[:, k, 2]).any()]


@dataclass(frozen=True)
class HeightEstimate:
    """A stature estimated from markers, and how (for the subject file's comment)."""

    height_m: float
    how: str


def estimate_height(markers: MarkerStream | None) -> HeightEstimate | None:
    """The body height from a standing frame's markers (module docstring), or None when the
    recording has no foot markers or no head-top/shoulder markers."""
    if markers is None:
        return None
    z = markers.positions_m[..., 2]
    feet = _columns(markers, _FOOT, sided=True)
    if not feet:
        return None
    with np.errstate(invalid="ignore"):
        floor = np.fmin.reduce(z[:, feet], axis=1)
    head = _columns(markers, _HEAD_TOP, sided=False)
    shoulders = _columns(markers, _SHOULDER, sided=True)
    for idx, factor, what in ((head, 1.0, "the head-top marker"),
                              (shoulders, SHOULDER_HEIGHT_FRACTION, "the shoulder markers")):
        if not idx:
            continue
        finite = np.isfinite(z[:, idx])
        with np.errstate(invalid="ignore", divide="ignore"):  # frames without any: NaN
            top = np.where(finite, z[:, idx], 0.0).sum(axis=1) / finite.sum(axis=1)
        above = top - floor
        above = above[np.isfinite(above)]
        if above.size == 0:
            continue
        standing = float(np.percentile(above, STANDING_PERCENTILE))
        if not standing > 0:
            continue
        labels = ", ".join(markers.labels[k] for k in idx)
        if factor == 1.0:
            how = (f"estimated from the markers: {what} ({labels}) {standing:.3f} m above the lowest foot marker "
                   f"in a standing frame ({STANDING_PERCENTILE:g}th percentile over the recording)")
        else:
            how = (f"estimated from the markers: {what} ({labels}) {standing:.3f} m above the lowest foot marker "
                   f"in a standing frame ({STANDING_PERCENTILE:g}th percentile), / {factor} (acromion height / "
                   f"stature, Winter 2009); ±5 %: write the measured height if you have it")
        return HeightEstimate(round(standing / factor, 3), how)
    return None


#: Stem suffixes of a trial's IK file (``walk_ik.mot``), compared case-blind.
IK_SUFFIXES = ("_ik", "-ik", "_kinematics", "-kinematics", "_ik_results")


@dataclass
class Trials:
    """How ``init`` groups a session's files into trials."""

    #: force file -> the recording it belongs to
    force_files: dict[str, str]
    #: recording -> its reference angles (IK .mot)
    references: dict[str, str]
    #: files that are neither recordings nor paired, with why (commented in the subject file)
    unpaired: dict[str, str]
    #: paired file -> how it was paired (the subject file's comment)
    how: dict[str, str] = field(default_factory=dict)


def _tokens(stem: str) -> list[str]:
    return [t for t in re.split(r"[_\-.\s]+", stem.lower()) if t]


def _match(stem: str, candidates: Sequence[str], suffixes: Sequence[str] = ()) -> list[str]:
    """Recordings (names) whose stem is ``stem`` (less a suffix), or a run of its tokens."""
    low = stem.lower()
    for suffix in suffixes:
        if low.endswith(suffix) and len(low) > len(suffix):
            low = low[: -len(suffix)]
            break
    exact = [c for c in candidates if Path(c).stem.lower() == low]
    if exact:
        return exact
    toks = _tokens(low)
    out = []
    for c in candidates:
        ct = _tokens(Path(c).stem)
        if ct and any(toks[i:i + len(ct)] == ct for i in range(len(toks) - len(ct) + 1)):
            out.append(c)
    return out


def group_trials(entries: Sequence[tuple[str, Recording]], name_pairs: dict[str, str]) -> Trials:
    """Group a session's files into trials.

    * ``name_pairs`` (force file -> recording, from the file names: ``sts01_force.csv``) stand;
    * a ground-reaction storage file (``.mot``/``.sto`` with force platforms, no markers) goes
      with the recording of the same stem, or whose stem is a run of its name's tokens
      (``walk`` in ``GRF_walk.mot``); else, when it is the session's only one, with the only
      recording (with markers) that has no force file yet;
    * an OpenSim IK file (:func:`is_reference_angles`) is a recording's reference angles by the
      same rules (``walk_ik.mot`` → ``walk.trc``);
    * whatever is left of these two kinds is listed as unpaired (not a recording)."""
    kinds: dict[str, str] = {}
    for name, rec in entries:
        if name in name_pairs:
            kinds[name] = "force"
        elif is_reference_angles(rec):
            kinds[name] = "ik"
        elif rec.platforms and rec.markers is None and rec.metadata.get("format") in ("mot", "sto"):
            kinds[name] = "grf"
        else:
            kinds[name] = "recording"
    recordings = [n for n, _ in entries if kinds[n] == "recording"]
    with_markers = {n for n, rec in entries if kinds[n] == "recording" and rec.markers is not None}
    force_files = dict(name_pairs)
    references: dict[str, str] = {}
    unpaired: dict[str, str] = {}
    how = {f: "guessed from the file names" for f in name_pairs}
    for kind, target, suffixes, what in (("grf", force_files, (), "ground-reaction file"),
                                         ("ik", references, IK_SUFFIXES, "IK file (reference angles)")):
        files = [n for n, _ in entries if kinds[n] == kind]
        for f in files:
            taken = set(target.values()) if kind == "grf" else set(target)
            free = [r for r in recordings if r not in taken and r in with_markers]
            found = _match(Path(f).stem, free, suffixes)
            how[f] = "guessed from the file names"
            if len(found) != 1 and len(files) == 1 and len(free) == 1:
                found = free  # the session's only file of its kind with its only trial
                how[f] = f"the session's only {what} with its only recording: check"
            if len(found) == 1:
                if kind == "grf":
                    target[f] = found[0]
                else:
                    target[found[0]] = f
            else:
                unpaired[f] = (f"{'an' if kind == 'ik' else 'a'} {what} that goes with none of the recordings"
                               + (f" (it could be any of {', '.join(found)})" if found else "")
                               + (": name it after its trial (TRIAL.trc, TRIAL_ik.mot)" if kind == "ik" else
                                  ": give it as force_file of its [[recording]]"))
    return Trials(force_files, references, unpaired, {f: h for f, h in how.items() if f not in unpaired})
