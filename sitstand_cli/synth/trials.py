"""The trial-based layout (``sitstand synth --layout trials``, issue 20): one short C3D clip per
sit-to-stand, cut from a synthetic recording so that each clip starts already rising (after its
seat-off, no seated period) and lasts 0.9–1.4 s, with the lab's ``Seating<N>``/``Standing<N>``
events in the file's EVENT group (and, in every clip but the last, the next trial's
``Standing<N+1>`` while the child is seated again, after the clip's last frame: the event that
``--seat-off-source events`` mistook for a seat-off). Each clip keeps the capture's clock (its
first frame is the frame it was cut at), says the subject's mass and height as Vicon Nexus does
(PROCESSING:Bodymass in kg, Height in mm), has a foot-plate force file beside it (no seat sensor),
and the subject file says ``cycles = "events:Seating,Standing"`` for every clip — what
``sitstand init`` writes for such files. docs/synth.md, *Trial-based clips*.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError

from ._common import (_output_target, EMG_RATE_HZ, FORCE_COLUMNS, MARKER_LABELS, MARKER_MAP, MARKER_RATE_HZ,
                      WINDOW_HALF_S)
from .files import SynthResult, _move_into_place, _toml_value, _umask, make_subject

#: The smallest body whose motion the packaged (adult, unscaled: issue 21) muscles can produce:
#: synth designs bodies from HEIGHT_RANGE_M[0] = 1.2 m, but its muscle check refuses 1.2 m
#: (23 and 34 kg: "leaves 25.1 / 15.3 N·m no activation can produce") and 1.4 m (30 kg: 13.2 N·m);
#: 1.5 m, 40 kg (a 12-year-old) passes (measured, seed 0, 4 clips). A younger child's body
#: (14.5 kg, ~1 m) waits for scaled muscles; ``check_muscles=False`` writes one unchecked.
CHILD_HEIGHT_M: float = 1.5
CHILD_MASS_KG: float = 40.0
#: Clip lengths (s) and where a clip starts after the seat-off (s): already rising.
CLIP_S: tuple[float, float] = (0.9, 1.4)
CLIP_START_AFTER_SEAT_OFF_S: tuple[float, float] = (0.05, 0.15)
CYCLES = "events:Seating,Standing"


def _write_clip(path: Path, points_mm: np.ndarray, analogs: np.ndarray, labels: list[str], first_frame: int,
                events: list[tuple[str, float]], mass_kg: float, height_m: float, subject: str) -> None:
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(MARKER_RATE_HZ)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(MARKER_LABELS)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [float(EMG_RATE_HZ)]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = labels
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["V"] * len(labels)
    pts = np.ones((4,) + points_mm.shape[1:])
    pts[:3] = points_mm
    c["data"]["points"] = pts
    c["data"]["analogs"] = analogs[None, :, :]
    c["header"]["points"]["first_frame"] = first_frame - 1  # 0-based in ezc3d
    c.add_parameter("EVENT", "USED", [len(events)])
    c.add_parameter("EVENT", "LABELS", [lab for lab, _ in events])
    c.add_parameter("EVENT", "CONTEXTS", ["General"] * len(events))
    c.add_parameter("EVENT", "TIMES", np.array([[0.0] * len(events), [t for _, t in events]]))
    # as Vicon Nexus writes the subject: mass in kg, height in mm (what init reads)
    c.add_parameter("PROCESSING", "Bodymass", [float(mass_kg)])
    c.add_parameter("PROCESSING", "Height", [float(height_m) * 1000.0])
    c.add_parameter("SUBJECTS", "NAMES", [subject])
    c.write(str(path))


def _trials_toml(sid: str, mass: float, height: float, sex: str, chair_h: float, clips: list[tuple[str, str, str]],
                 mvc: list[float]) -> str:
    lines = ["# Synthetic trial-based subject written by sitstand synth --layout trials; see docs/synth.md.",
             "format = 1", "", "[subject]"]
    for k, v in (("id", sid), ("body_mass_kg", float(mass)), ("height_m", float(height)), ("sex", sex),
                 ("chair_height_m", float(chair_h))):
        lines.append(f"{k} = {_toml_value(v)}")
    for name, c3d_name, csv_name in clips:
        lines += ["", "[[recording]]", f"name = {_toml_value(name)}", f"file = {_toml_value(c3d_name)}",
                  f"force_file = {_toml_value(csv_name)}", "force_time_offset_s = 0.0", f"cycles = {_toml_value(CYCLES)}"]
    lines += ["", "[emg]"] + [f'{m} = "EMG_{m}"' for m in MUSCLES]
    lines += ["", "[emg.mvc]"] + [f"{m} = {float(v):.6g}" for m, v in zip(MUSCLES, mvc)]
    lines += ["", "[markers]"] + [f"{k} = {_toml_value(v)}" for k, v in MARKER_MAP.items()]
    lines += ["", "[force]"] + [f'{k} = "{FORCE_COLUMNS[k]}"' for k in ("foot_Fx", "foot_Fz")]
    return "\n".join(lines) + "\n"


def make_trials_subject(out_dir: str | Path, *, seed: int = 0, subject_id: str = "child01", clips: int = 4,
                        body_mass_kg: float = CHILD_MASS_KG, height_m: float = CHILD_HEIGHT_M, sex: str = "male",
                        check_muscles: bool = True, allow_implausible: bool = False, muscles=None,
                        overwrite: bool = False) -> SynthResult:
    """Write a trial-based subject folder (module docstring): ``clips`` C3D clips ``trialNN.c3d``
    with ``trialNN_force.csv`` (foot plate, 64 Hz, the capture's clock), ``subject.toml`` and
    ``truth.json`` (per clip: its span, the seat-off before it, the phase times, the events).
    The motion is :func:`~sitstand_cli.synth.make_subject`'s (one recording of ``clips``
    repetitions, no marker gaps) for the body given (default the smallest synth designs,
    :data:`CHILD_HEIGHT_M`, :data:`CHILD_MASS_KG`); options are checked by it. Atomic like it."""
    if isinstance(clips, bool) or not isinstance(clips, int) or not 1 <= clips <= 100:
        raise SitstandError(f"invalid value {clips!r} for clips (--repetitions): expected an integer in 1..100")
    out = Path(out_dir)
    target = _output_target(out, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=target.parent))
    os.chmod(staging, 0o777 & ~_umask())
    done = False
    try:
        full = make_subject(staging / ".full", seed=seed, subject_id=subject_id, recordings=1, repetitions=clips,
                            body_mass_kg=body_mass_kg, height_m=height_m, sex=sex, marker_gaps=False,
                            check_muscles=check_muscles, allow_implausible=allow_implausible, muscles=muscles)
        summary = _cut_clips(full, staging, seed, clips)
        shutil.rmtree(staging / ".full")
        _move_into_place(staging, target)
        done = True
    finally:
        if not done:
            shutil.rmtree(staging, ignore_errors=True)
    recs = tuple((c["name"], out / c["file"], out / c["force_file"]) for c in summary["clips"])
    return SynthResult(out, out / "subject.toml", recs, out / "truth.json", out / "truth.json", summary,
                       tuple(summary["warnings"]))


def _cut_clips(full: SynthResult, out: Path, seed: int, clips: int) -> dict:
    import ezc3d

    truth = full.summary
    rec = truth["recordings"][0]
    c = ezc3d.c3d(str(full.recordings[0][1]))
    points = np.asarray(c["data"]["points"])[:3]  # (3, M, T) mm
    analogs = np.asarray(c["data"]["analogs"])[0]  # (C, T_a)
    labels = [str(x) for x in c["parameters"]["ANALOG"]["LABELS"]["value"]]
    per_frame = EMG_RATE_HZ // MARKER_RATE_HZ
    force = np.loadtxt(full.recordings[0][2], delimiter=",", skiprows=1)  # time, seat x z, foot x z
    rng = np.random.default_rng([int(seed), 20])
    seat_off = np.asarray(rec["seat_off_s"], float)
    phases = np.asarray(rec["phase_window_s"], float) + (seat_off[:, None] - WINDOW_HALF_S)
    written, files = [], []
    for k in range(clips):
        start = seat_off[k] + rng.uniform(*CLIP_START_AFTER_SEAT_OFF_S)
        length = rng.uniform(*CLIP_S)
        i0 = int(math.ceil(start * MARKER_RATE_HZ))
        n = int(round(length * MARKER_RATE_HZ)) + 1
        t_first, t_last = i0 / MARKER_RATE_HZ, (i0 + n - 1) / MARKER_RATE_HZ
        name = f"trial{k + 1:02d}"
        events = [(f"Seating{k + 1}", t_first + 1.0 / MARKER_RATE_HZ), (f"Standing{k + 1}", t_last - 0.02)]
        if k + 1 < clips:  # the next trial's, while seated again: after the clip's data
            events.append((f"Standing{k + 2}", t_last + 1.5))
        _write_clip(out / f"{name}.c3d", points[:, :, i0:i0 + n], analogs[:, i0 * per_frame:(i0 + n) * per_frame],
                    labels, i0 + 1, events, truth["body_mass_kg"], truth["height_m"], truth["subject_id"])
        # the plate's samples over the clip, one either side (64 Hz: its own clock's samples)
        inside = np.flatnonzero((force[:, 0] >= t_first - 1e-9) & (force[:, 0] <= t_last + 1e-9))
        rows = force[max(int(inside[0]) - 1, 0):int(inside[-1]) + 2]
        head = f"time,{FORCE_COLUMNS['foot_Fx']} [N],{FORCE_COLUMNS['foot_Fz']} [N]"
        body = [f"{r[0]:.6f},{r[3]:.4f},{r[4]:.4f}" for r in rows]
        (out / f"{name}_force.csv").write_text("\n".join([head, *body]) + "\n", encoding="utf-8")
        files.append((name, f"{name}.c3d", f"{name}_force.csv"))
        written.append({"name": name, "file": f"{name}.c3d", "force_file": f"{name}_force.csv",
                        "first_frame": i0 + 1, "start_s": t_first, "end_s": t_last, "duration_s": t_last - t_first,
                        "seat_off_s": float(seat_off[k]), "phase_abs_s": phases[k].tolist(),
                        "events": [{"label": lab, "time_s": t} for lab, t in events]})
    (out / "subject.toml").write_text(_trials_toml(truth["subject_id"], truth["body_mass_kg"], truth["height_m"],
                                                   truth["sex"], truth["chair"]["height_m"], files, truth["mvc_v"]),
                                      encoding="utf-8")
    summary = {"format": 1, "layout": "trials", "seed": int(seed), "subject_id": truth["subject_id"],
               "body_mass_kg": truth["body_mass_kg"], "height_m": truth["height_m"], "sex": truth["sex"],
               "cycles": CYCLES, "clips": written, "W": truth["W"], "muscles": truth["muscles"],
               "n_synergies": truth["n_synergies"], "source_recording": rec, "warnings": truth["warnings"],
               "sitstand_version": truth["sitstand_version"]}
    (out / "truth.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return summary
