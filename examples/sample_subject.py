"""The sample subject through the Python API, as a notebook would do it (cells: ``# %%``).

    python examples/sample_subject.py [OUT]      # default OUT: ./out_api (about a minute)

It runs the chain that ``sitstand run sample_data --out OUT`` runs, through :mod:`sitstand`
alone, then reads the results as pandas tables: the repetitions, the number of synergies per
source, the synergies' muscle weights, the joint torques and the forward simulation's verdict
and errors. tests/test_examples.py runs it and checks its numbers against the command line's.
"""

# %% the chain for one subject (each step is skipped when its inputs and parameters are unchanged)
from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import sitstand

SUBJECT = Path(__file__).resolve().parents[1] / "sample_data" / "synth01"


def main(out: str | Path = "out_api", report: bool = True) -> dict[str, Any]:
    """Run the sample subject into ``out`` and return its headline numbers (and print them)."""
    with warnings.catch_warnings():  # the chain's notes (shown by a notebook) are stored in the manifest too
        warnings.simplefilter("ignore", sitstand.SitstandWarning)
        ds = sitstand.run(SUBJECT, out, report=report)

    # %% the repetitions: one row per seat-off found, the dropped ones with their reason
    reps = ds.repetitions
    kept = reps[~reps["dropped"]]
    print(f"{len(kept)} repetitions kept of {len(reps)} found; phase 4 starts at "
          f"{kept['phase4_s'].mean():.2f} ± {kept['phase4_s'].std():.2f} s of the window")

    # %% synergies: the chosen number per source, W with its muscle names
    n = {source: ds.synergies(source).n for source in ("emg", "invdyn", "invdyn_strength")}
    print("synergies chosen:", ", ".join(f"{s} {k}" for s, k in n.items()))
    emg = ds.synergies("emg")
    print("the EMG synergies' dominant muscle:", ", ".join(emg.W[c].idxmax() for c in emg.W.columns))

    # %% inverse dynamics: the repetitions' average (rep_id -1), peak joint torque per joint
    average = ds.torques[ds.torques["rep_id"] == -1]
    peaks = {j: float(average[f"T_JNT_{k}"].abs().max()) for k, j in enumerate(("ankle", "knee", "hip", "lumbar"), 1)}
    print("peak torque (N·m):", ", ".join(f"{j} {v:.0f}" for j, v in peaks.items()))

    # %% the forward simulation: did the model stand up, how far from the measured angles
    configured = ds.simulation_summary["configured"]
    rms = configured["errors"]["theta_rms_deg"]
    print(f"stood up: {configured['stood_up']['verdict']}; RMS angle error (deg): "
          + ", ".join(f"{j} {v:.2f}" for j, v in rms.items()))
    print("provenance:", ", ".join(f"{s} ({v})" for s, v in zip(ds.provenance["step"], ds.provenance["sitstand_version"])))
    return {"dataset": ds.path, "repetitions": len(kept), "repetitions_dropped": int(reps["dropped"].sum()),
            "n_synergies": n, "stood_up": configured["stood_up"]["verdict"], "rms_deg": rms, "peak_torque_nm": peaks}


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out_api")
