"""Dataset-level steps: read a step's inputs from the dataset, call the numerical core, write
the outputs with provenance, and record the step in the manifest.

Each ``run_*`` function is what the matching CLI command calls. A step whose parameters and
input hashes are those of its last run (and whose outputs are unchanged on disk) is skipped
and says so; ``force=True`` redoes it. Outputs are written atomically, the manifest last.

One module per step (``filter``, ``phases``, ``synergies``, ``invdyn``, ``simulate``,
``report``), the shared plumbing in ``_common``; see docs/CONVENTIONS.md for the map. The names
below are importable from ``sitstand_cli.steps`` as before the package was cut.
"""

from __future__ import annotations

from ._common import StepResult, _override, emg_model_map, emg_muscles, load_config, synergy_step
from .filter import FilterParams, run_filter
from .invdyn import InvdynParams, run_invdyn
from .phases import KIN_BLOCKS, PhaseParams, run_segment_phases
from .report import run_report
from .simulate import (DESIGN_POSTURES, GAIN_ROWS_STEP, ROBUSTNESS, SimulateParams, _segment_params_from,
                       run_simulate)
from .synergies import SynergyParams, run_extract_synergies, run_synergies_table

__all__ = ["DESIGN_POSTURES", "GAIN_ROWS_STEP", "KIN_BLOCKS", "ROBUSTNESS", "FilterParams", "InvdynParams",
           "PhaseParams", "SimulateParams", "StepResult", "SynergyParams", "emg_model_map", "emg_muscles",
           "load_config", "run_extract_synergies", "run_filter", "run_invdyn", "run_report", "run_segment_phases",
           "run_simulate", "run_synergies_table", "synergy_step"]
