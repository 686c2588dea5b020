"""``sitstand synth --layout emg-only``: a lab's EMG-only protocol, pre-cut (issue 20, protocol 3).

One CSV per sit-to-stand (each file is one repetition, start to end of the rise), raw EMG at
2 kHz of 8 muscles × 2 legs named as such labs name them (``RectFemL``, ``VastusMedR``,
``HamLatL``, ``GastroMedR``, ``TibAntL`` …), a ``time`` column in s and one header line: no units
row, no markers, no force. The values are in mV (the file does not say so; nothing downstream
needs the unit). Each file lasts a different time (a person's rises differ), so recovering the
planted synergies needs the files time-normalised.

The drive is the synth's planted paper-like synergies (:func:`~.drive.planted_synergies`, the
rows of the model muscles each recorded muscle is), the same on both legs up to a 10 % jitter,
with activation coefficients C on the normalised rise (:func:`~.drive._synergy_coefficients` on
the 2 s window of the paper's phases, stretched onto each file's length). EMG = envelope × a
20–450 Hz band-limited carrier, plus electrode noise. ``truth.json`` holds W (muscles × N), C
on a 200-point normalised grid per file, the durations and the seed.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError

from ._common import _output_target, PAPER_PHASES_S, WINDOW_HALF_S
from .drive import _bandlimited_noise, _synergy_coefficients, planted_synergies
from .files import _move_into_place, _umask

#: The layout's recorded muscles (one leg; ``L``/``R`` appended) and the model muscle each is.
EMG_ONLY_MUSCLES: tuple[tuple[str, str], ...] = (
    ("RectFem", "RF"), ("VastusMed", "VAS"), ("VastusLat", "VAS"), ("HamLat", "BFL"),
    ("GastroMed", "GAS"), ("Sol", "SOL"), ("TibAnt", "TA"), ("GlutMax", "GMA"),
)
EMG_ONLY_RATE_HZ = 2000.0
#: A rise lasts 1.8–2.6 s from the first burst to quiet standing (drawn per file).
DURATION_RANGE_S = (1.8, 2.6)
TRUTH_POINTS = 200


@dataclass(frozen=True)
class EmgOnlyResult:
    """What :func:`make_emg_only` wrote."""

    folder: Path
    files: tuple[Path, ...]
    truth_json: Path
    channels: tuple[str, ...]


def emg_only_channels() -> list[str]:
    """The 16 channel labels, left leg first: ``RectFemL`` … ``GlutMaxL``, ``RectFemR`` …"""
    return [f"{name}{side}" for side in "LR" for name, _ in EMG_ONLY_MUSCLES]


def make_emg_only(out_dir: str | Path, *, seed: int = 0, recordings: int = 6, n_synergies: int = 4,
                  rate_hz: float = EMG_ONLY_RATE_HZ, emg_mv: float = 0.4, noise_mv: float = 0.005,
                  overwrite: bool = False) -> EmgOnlyResult:
    """Write ``recordings`` CSV files (``rise01.csv`` …), one sit-to-stand each, and ``truth.json``
    into ``out_dir`` (absent or empty unless ``overwrite``; written in a staging folder beside it
    and renamed into place). ``emg_mv``: the EMG's SD at full activation, mV; ``noise_mv``: the
    electrode noise SD, mV."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise SitstandError(f"invalid value {seed!r} for seed: expected an integer in 0..4294967295")
    if isinstance(recordings, bool) or not isinstance(recordings, int) or not 1 <= recordings <= 500:
        raise SitstandError(f"invalid value {recordings!r} for recordings (--recordings): expected an integer in 1..500")
    for name, value in (("rate_hz", rate_hz), ("emg_mv", emg_mv)):
        if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
            raise SitstandError(f"invalid value {value!r} for {name}: expected a positive number")
    if not rate_hz >= 1000.0:
        raise SitstandError(f"invalid value {rate_hz!r} for rate_hz: expected ≥ 1000 Hz (a 20–450 Hz EMG carrier)")
    if not (isinstance(noise_mv, (int, float)) and np.isfinite(noise_mv) and noise_mv >= 0):
        raise SitstandError(f"invalid value {noise_mv!r} for noise_mv: expected a number ≥ 0")
    rng = np.random.default_rng(seed)
    W13 = planted_synergies(n_synergies, rng)  # 13 × N, unit columns
    rows = [MUSCLES.index(model) for _, model in EMG_ONLY_MUSCLES] * 2
    W = W13[rows] * np.clip(1.0 + 0.1 * rng.standard_normal((len(rows), n_synergies)), 0.2, None)
    W /= np.linalg.norm(W, axis=0)
    labels = emg_only_channels()
    window_s = 2.0 * WINDOW_HALF_S
    grid = np.linspace(0.0, 1.0, TRUTH_POINTS)
    files: list[tuple[str, str]] = []
    truth_c, durations = [], []
    for k in range(recordings):
        duration = float(rng.uniform(*DURATION_RANGE_S))
        phases = np.array([max(0.05, rng.normal(m, 0.5 * sd)) if sd else m for m, sd in PAPER_PHASES_S])
        phases = np.clip(np.sort(phases), 0.05, window_s - 0.3)
        n = int(round(duration * rate_hz))
        t = np.arange(n) / rate_hz
        tau = t / duration * window_s  # the file's time on the 2 s window of the phases
        C, _ = _synergy_coefficients(tau, phases, rng, n_synergies)
        envelope = np.clip(W @ C, 0.0, None) + 0.02  # (16, T): a small resting tone
        carrier = _bandlimited_noise(rng, n, rate_hz, 20.0, 450.0, len(labels))
        noise = _bandlimited_noise(rng, n, rate_hz, 20.0, 450.0, len(labels)) * noise_mv
        emg = emg_mv * envelope * carrier + noise
        text = io.StringIO()
        np.savetxt(text, np.column_stack([t, emg.T]), fmt=["%.4f"] + ["%.6g"] * len(labels), delimiter=",",
                   header="time," + ",".join(labels), comments="")
        files.append((f"rise{k + 1:02d}.csv", text.getvalue()))
        truth_c.append(np.stack([np.interp(grid * duration, t, c) for c in C]).tolist())
        durations.append(duration)
    truth = {"layout": "emg-only", "seed": seed, "rate_hz": rate_hz, "units": "mV", "channels": labels,
             "model_muscle": {lab: model for lab, (_, model) in zip(labels, list(EMG_ONLY_MUSCLES) * 2)},
             "W": W.tolist(), "n_synergies": n_synergies, "durations_s": durations,
             "C_normalised": truth_c, "C_grid": "200 points from the file's start (0) to its end (1)",
             "emg_mv": emg_mv, "noise_mv": noise_mv}
    out = Path(out_dir)
    target = _output_target(out, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=target.parent))
    try:
        os.chmod(staging, 0o777 & ~_umask())
        for name, text in files:
            (staging / name).write_text(text, encoding="utf-8")
        (staging / "truth.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
        _move_into_place(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return EmgOnlyResult(out, tuple(out / name for name, _ in files), out / "truth.json", tuple(labels))
