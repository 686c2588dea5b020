"""A synthetic sit-to-stand subject whose every hidden quantity is known (``sitstand synth``).

:func:`make_subject` writes a complete subject folder that ``sitstand ingest`` reads like a real
one — ``subject.toml``, one C3D (17 markers at 200 Hz, 13 raw EMG channels at 1000 Hz) and one
force CSV (seat and foot forces at 64 Hz) per recording — plus the ground truth
(``truth.npz`` and a readable ``truth.json``). ``docs/synth.md`` explains every choice.

The motion is designed as a C² function of time — the absolute pelvis and HAT angles are sums
of quintic smooth-steps, and the shank and thigh angles solve two designed targets, the hip
height and the whole-body centre of mass's forward position (quintic Hermite pieces; seated: the
hip on the chair's spring at the height that carries the static seat load, CoM given by the
trunk) — and then smoothed: the final joint angles are a Gaussian sum (σ = 40 ms, −3 dB at
3.3 Hz) over the designed ones, C^∞, with exact derivatives at any time, so the true
accelerations carry nothing a 10 Hz marker chain cannot recover. Designing the CoM path keeps
the ankle torque within what the muscles (one weak dorsiflexor) can give and the CoM over the
feet after seat-off. Each repetition's pieces are anchored to four times that are shifted until
SPEC §4's phase definitions, applied to the noise-free smoothed signals, give the drawn phase
starts. Forces come from the body model (:mod:`sitstand_cli.model.skeleton`): the seat force
is the chair model at the true state, the joint torques are inverse dynamics with that force,
the foot force is the ankle reaction. Plausibility (centre of mass and centre of pressure over
the feet, muscle capacity through an LP and a bounded least-squares fit of the 13 muscles of
:mod:`sitstand_cli.model.muscles`) is measured and returned, never assumed; a shortfall is a
:class:`SitstandError` (nothing written) unless ``allow_implausible`` makes it a warning. Output
is atomic (a staging folder beside ``out_dir``, renamed into place at the end). EMG is band-limited noise modulated by envelopes built from planted
synergies W (13 × N) and their activation coefficients C on each repetition's window.

The package's rooms (docs/CONVENTIONS.md "synth/"): :mod:`._common` (rates, names, smooth
building blocks), :mod:`.motion` (body lengths and the motion design), :mod:`.events` (SPEC §4
events and their placement), :mod:`.capacity` (the muscle-capacity LPs), :mod:`.drive` (the
muscle drive), :mod:`.markers`, :mod:`.design` (the reference body, the schedule, the option
checks), :mod:`.files` (:func:`make_subject`, writing the folder), :mod:`.trials`
(:func:`make_trials_subject`: the trial-based layout, one C3D clip per rise with its events), :mod:`.rises`
(:func:`force_rises`: seat and foot forces of slow rises, issue 20), :mod:`.opencap`
(:func:`make_opencap_session`, the same subject in an OpenCap session's layout) and :mod:`.emg_only` (:func:`make_emg_only`, the EMG-only layout). Callers import every name
from ``sitstand_cli.synth``; a test that replaces a helper patches the room that calls it.
"""

from __future__ import annotations

from ._common import (EMG_RATE_HZ, FORCE_COLUMNS, FORCE_RATE_HZ, MARKER_LABELS, MARKER_MAP, MARKER_RATE_HZ,
                      P1_M_S, P2_N, P4_M_S, PAPER_PHASES_S, WINDOW_HALF_S)
from .capacity import CAPACITY_STEP, muscle_capacity
from .design import (BMI_RANGE, BODY_MASS_RANGE_KG, HEIGHT_RANGE_M, REF_HEIGHT_M, _body_chair, _lean_com_x, _min_duration_s, _seated_hip_x,
                     _validate_options, default_duration_s)
from .drive import paper_chain_gain, planted_synergies
from .emg_only import EMG_ONLY_MUSCLES, EmgOnlyResult, emg_only_channels, make_emg_only
from .events import _place_reachable, _refine_crossing, _refine_maximum, measure_events
from .files import SynthResult, make_subject
from .markers import PELVIS_DEPTH_M, PELVIS_TILT_RAD, _lab_markers, _sagittal_markers
from .motion import SMOOTH_SIGMA_S, _Rep, _Smoothed, default_lengths
from .trials import make_trials_subject
from .rises import CHAIR_COLUMNS, ForceRises, force_rises, make_chair_subject
from .opencap import OpenCapSession, make_opencap_session
from .cohort import make_cohort

__all__ = [
    "SynthResult",
    "make_subject",
    "make_trials_subject",
    "make_opencap_session",
    "OpenCapSession",
    "default_lengths",
    "PAPER_PHASES_S",
    "MARKER_LABELS",
    "EMG_RATE_HZ",
    "MARKER_RATE_HZ",
    "FORCE_RATE_HZ",
    "WINDOW_HALF_S",
    "planted_synergies",
    "paper_chain_gain",
    "measure_events",
    "muscle_capacity",
    "default_duration_s",
    "CAPACITY_STEP",
    "SMOOTH_SIGMA_S",
    "HEIGHT_RANGE_M",
    "BODY_MASS_RANGE_KG",
    "BMI_RANGE",
    "REF_HEIGHT_M",
    "ForceRises",
    "force_rises",
    "make_chair_subject",
    "CHAIR_COLUMNS",
    "EMG_ONLY_MUSCLES",
    "EmgOnlyResult",
    "emg_only_channels",
    "make_emg_only",
    "make_cohort",
]
