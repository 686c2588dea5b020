"""Names shared by every step (SPEC §1, §3, §6). SI units throughout."""

from __future__ import annotations

#: The 13 muscles, in the order used for every array with a muscle axis (SPEC §1).
MUSCLES: tuple[str, ...] = (
    "TA", "GAS", "SOL", "RF", "VAS", "BFL", "BFS", "GMA", "SAR", "RA", "ES", "LD", "IL",
)

#: Segments k = 1..4, ankle up (SPEC §3, §6); index 0..3 in arrays.
SEGMENTS: tuple[str, ...] = ("shank", "thigh", "pelvis", "HAT")

#: Joint at the lower end of each segment, same order as SEGMENTS.
JOINTS: tuple[str, ...] = ("ankle", "knee", "hip", "lumbar")

#: Model landmarks in the sagittal plane, from the ground up (SPEC §3).
LANDMARKS: tuple[str, ...] = ("ankle", "knee", "hip", "lumbar", "shoulder")

#: Force channels the chain uses (SPEC §1).
FORCE_CHANNELS: tuple[str, ...] = ("seat_Fx", "seat_Fz", "foot_Fx", "foot_Fz")

#: Standard gravity, m/s² (SPEC §6).
GRAVITY_M_S2: float = 9.80665

#: Stream names stored in a dataset.
STREAMS: tuple[str, ...] = ("emg", "markers", "force")
