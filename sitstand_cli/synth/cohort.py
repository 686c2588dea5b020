"""A synthetic cohort with known effects (``sitstand synth --cohort``, issue 24).

:func:`make_cohort` writes a batch folder of subject folders in two groups, ``control`` and
``test``, each made by :func:`~sitstand_cli.synth.files.make_subject` with its own seed and
body, and ``cohort.json`` with what was planted. The planted cohort (``effect="planted"``)
gives the test group a momentum-transfer phase (seat-off → phase 3) 20 % longer (0.504 s
against 0.42 s, SD 0.02 s over repetitions), 10° more trunk flexion at its deepest after
seat-off, and leaves out the fourth planted synergy ("balance") in ``missing_synergy`` of its
subjects (default 30 %, at least 1); the null cohort (``effect="null"``) draws both groups from one model. Between-subject
variability: body mass N(72, 8) kg and height N(1.74, 0.06) m (clipped to synth's ranges), a
subject-level trunk-lean offset N(0, 2)°; every other draw is synth's own (docs/synth.md,
*Cohorts*).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError
from ._common import _output_target
from .files import _move_into_place, make_subject

GROUPS = ("control", "test")
EFFECTS = ("planted", "null")
#: The planted effects (docs/synth.md, *Cohorts*).
MOMENTUM_TRANSFER_S = 0.42           # control's mean seat-off → phase 3, s
MOMENTUM_TRANSFER_FACTOR = 1.20      # the test group's, × control's
MOMENTUM_TRANSFER_SD_S = 0.02        # over repetitions
TRUNK_LEAN_DEG = 10.0                # the test group's extra trunk flexion after seat-off
SUBJECT_LEAN_SD_DEG = 2.0            # between subjects, both groups


def make_cohort(out_dir: str | Path, *, effect: str = "planted", per_group: int = 10, seed: int = 0,
                recordings: int = 1, repetitions: int = 2, missing_synergy: int | None = None,
                check_muscles: bool = True) -> dict[str, Any]:
    """Write the cohort into ``out_dir`` (new or empty): one subject folder per subject
    (``control01`` …, ``test01`` …) and ``cohort.json`` (the plan: per subject its group, seed,
    body, planted momentum-transfer mean, trunk lean and synergy count). Returns the plan.
    Options are checked first (one line naming the option); the subjects are written in a
    staging folder renamed into place at the end, so a failure leaves nothing."""
    if missing_synergy is None and isinstance(per_group, int) and not isinstance(per_group, bool):
        missing_synergy = max(1, round(0.3 * per_group))  # 3 of 10
    if effect not in EFFECTS:
        raise SitstandError(f"invalid value {effect!r} for the cohort's effect: expected 'planted' or 'null'")
    for name, value, lo, hi in (("per_group", per_group, 2, 200), ("recordings", recordings, 1, 10),
                                ("repetitions", repetitions, 1, 20), ("seed", seed, 0, 2**31 - 1),
                                ("missing_synergy", missing_synergy, 0, per_group if isinstance(per_group, int) else 0)):
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise SitstandError(f"{name} must be an integer in {lo}..{hi}, got {value!r}")
    out = _output_target(out_dir, False)
    rng = np.random.default_rng(seed)
    plan: dict[str, Any] = {"effect": effect, "per_group": per_group, "seed": seed, "recordings": recordings,
                            "repetitions": repetitions, "groups": list(GROUPS), "subjects": []}
    if effect == "planted":
        plan["planted"] = {"momentum_transfer_s": {"control": MOMENTUM_TRANSFER_S,
                                                   "test": MOMENTUM_TRANSFER_S * MOMENTUM_TRANSFER_FACTOR},
                           "trunk_lean_deg": {"control": 0.0, "test": TRUNK_LEAN_DEG},
                           "missing_synergy": {"group": "test", "subjects": missing_synergy, "synergy": 4,
                                               "name": "balance"}}
    subjects = []
    for g, group in enumerate(GROUPS):
        for i in range(per_group):
            test = effect == "planted" and group == "test"
            subjects.append({
                "name": f"{group}{i + 1:02d}", "group": group, "seed": int(seed * 1000 + g * per_group + i),
                "body_mass_kg": round(float(np.clip(rng.normal(72.0, 8.0), 55.0, 95.0)), 1),
                "height_m": round(float(np.clip(rng.normal(1.74, 0.06), 1.60, 1.90)), 3),
                "age_y": int(rng.integers(20, 35)),  # the same in both groups: an attribute, not an effect
                "momentum_transfer_s": MOMENTUM_TRANSFER_S * (MOMENTUM_TRANSFER_FACTOR if test else 1.0),
                "trunk_lean_deg": round(float(np.clip((TRUNK_LEAN_DEG if test else 0.0)
                                                      + rng.normal(0.0, SUBJECT_LEAN_SD_DEG), -15, 15)), 2),
                "n_synergies": 3 if test and i < missing_synergy else 4,
            })
    plan["subjects"] = subjects
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    try:
        for s in subjects:
            make_subject(staging / s["name"], seed=s["seed"], subject_id=s["name"], recordings=recordings,
                         repetitions=repetitions, body_mass_kg=s["body_mass_kg"], height_m=s["height_m"],
                         n_synergies=s["n_synergies"], check_muscles=check_muscles,
                         momentum_transfer_s=(s["momentum_transfer_s"], MOMENTUM_TRANSFER_SD_S),
                         trunk_lean_deg=s["trunk_lean_deg"],
                         attributes={"group": s["group"], "condition": "standard_chair", "age_y": s["age_y"]})
        (staging / "cohort.json").write_text(json.dumps(plan, indent=1) + "\n", encoding="utf-8")
        _move_into_place(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return plan
