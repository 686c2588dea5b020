"""Report section 5: the phase-timing table beside the paper's, seat-off and the anatomical zero."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..constants import JOINTS
from ._common import _Context, _PHASES, _Skip, _clean, _e, _f, _missing, _num, _pm, _table


_PHASE_TEXT = {
    "phase1_s": "trunk bends forward (shoulder vx > p1)",
    "phase2_s": "hip rises (seat force < p2: seat-off)",
    "phase3_s": "body extends (knee most forward)",
    "phase4_s": "posture stabilises (shoulder vz < p4)",
}


# --------------------------------------------------------------------------------------------
# 5. phases


def _sec_phases(ctx: _Context) -> tuple[str, dict[str, Any]]:
    reps = ctx.table("phases/repetitions.parquet")
    if reps is None:
        raise _Skip(_missing(["phases/repetitions.parquet"], "segment-phases"))
    from ..signals.phases import PAPER_N_REPETITIONS, PAPER_PHASES, summarise

    if "dropped" not in reps:
        reps = reps.assign(dropped=False)
    missing_cols = [c for c in _PHASES if c not in reps]
    for c in missing_cols:
        reps = reps.assign(**{c: np.nan})
    s = summarise(reps)
    rows = []
    for i, col in enumerate(_PHASES, start=1):
        d = s[col]
        pm, psd = PAPER_PHASES[col]
        diff = d["mean"] - pm if math.isfinite(_num(d["mean"])) else math.nan
        rows.append([f"phase {i}", _e(_PHASE_TEXT[col]), _pm(d["mean"], d["sd"]), str(d["n"]),
                     _pm(pm, psd if psd is not None else math.nan), _f(diff, 2)])
    modes = sorted({str(m) for m in reps["cycles"] if m and str(m) != "seat"}) if "cycles" in reps else []
    where = ("the window starts 1 s before the seat-off, so phase 2 is at 1.00 s by construction" if not modes else
             f"repetitions cut as {', '.join(modes)} (docs/filtering_and_phases.md §7), each time-normalised onto "
             "the window grid; a phase absent inside a cycle (a clip that starts already rising has no seat-off) "
             "is not counted")
    body = [f"<p>Start of each phase in window time (s; {_e(where)}), mean ± SD (ddof 1) over the kept repetitions, "
            f"beside the paper's (§3.1, {PAPER_N_REPETITIONS} repetitions).</p>",
            _table(["phase", "event", f"this dataset (n = {s['n']})", "n", f"paper (n = {PAPER_N_REPETITIONS})",
                    "difference (s)"], rows, "num phases")]
    body.append(f'<p class="result">Repetitions kept: <strong>{s["n"]}</strong>, dropped: {s["n_dropped"]} '
                f"(paper: {PAPER_N_REPETITIONS}).</p>")
    dropped = reps[reps["dropped"].astype(bool)]
    drop_list = []
    if len(dropped):
        for _, r in dropped.iterrows():
            drop_list.append({"recording": str(r.get("recording", "")), "repetition": _clean(r.get("repetition")),
                              "reason": str(r.get("reason", ""))})
        body.append("<h3>Dropped repetitions</h3>")
        body.append(_table(["recording", "repetition", "reason"],
                           [[_e(d["recording"]), _e(d["repetition"]), _e(d["reason"])] for d in drop_list]))
    kept = reps[~reps["dropped"].astype(bool)]
    cols = [c for c in ("recording", "repetition", "rep_id", "seat_off_s", *_PHASES) if c in kept]
    prow = []
    for _, r in kept.iterrows():
        prow.append([_e(r[c]) if c in ("recording", "repetition", "rep_id") else _f(r[c], 3) for c in cols])
    body.append(f"<details><summary>every kept repetition ({len(kept)})</summary>"
                + _table([_e(c) for c in cols], prow, "num") + "</details>")
    if missing_cols:
        ctx.warn(f"phases/repetitions.parquet: no column(s) {', '.join(missing_cols)}")
    body.append(_seat_off_and_zero(ctx))
    return "\n".join(body), {"repetitions": {"n": s["n"], "n_dropped": s["n_dropped"], "paper_n": s["paper_n"],
                                             "dropped": drop_list},
                             "phase_timing": {c: s[c] for c in _PHASES}}


def _seat_off_and_zero(ctx: _Context) -> str:
    """Where the seat-offs came from and the anatomical zero (issue 14), from the segment-phases
    summary in the manifest."""
    summ = (ctx.step("segment-phases") or {}).get("summary") or {}
    body = []
    src = summ.get("seat_off_source")
    if isinstance(src, Mapping) and src:
        rows = [[_e(n), _e((v or {}).get("source", "") + (f" ({v['method']})" if v.get("method") else ""))
                 if isinstance(v, Mapping) else _e(v)] for n, v in src.items()]  # method: issue 20 (foot)
        body.append("<h3>Seat-off source</h3>")
        if any(isinstance(v, Mapping) and v.get("source") != "seat" for v in src.values()):
            body.append('<p class="na">Some recordings have no seat force: their seat-offs come from another signal '
                        "(docs/filtering_and_phases.md §5).</p>")
        body.append(_table(["recording", "seat-off from"], rows))
    az = summ.get("anatomical_zero")
    if isinstance(az, Mapping):
        offs, stand, model = (az.get(k) or {} for k in ("offsets_deg", "standing_deg", "model_standing_deg"))
        rez = az.get("rezeroed") or {}
        rows = [[_e(j), _f(stand.get(j), 1), _f(model.get(j), 1), _f(offs.get(j), 1), "yes" if rez.get(j) else "no"]
                for j in JOINTS]
        body.append("<h3>Anatomical zero</h3>")
        body.append(f"<p>Upright posture measured on: {_e(az.get('source', ''))} ({_e(az.get('samples', 0))} samples). "
                    f"A joint further than {_f(az.get('min_deg'), 0)}° from the model's upright θ is re-zeroed (its offset "
                    "is subtracted from θ before invdyn); closer, its standing angle is taken as the subject's posture.</p>")
        body.append(_table(["joint", "upright θ measured (°)", "model upright θ (°)", "offset subtracted (°)", "re-zeroed"],
                           rows, "num"))
    return "\n".join(body)
