"""Dataset-level steps: read a step's inputs from the dataset, call the numerical core, write
the outputs with provenance, and record the step in the manifest.

Each ``run_*`` function is what the matching CLI command calls. A step whose parameters and
input hashes are those of its last run (and whose outputs are unchanged on disk) is skipped
and says so; ``force=True`` redoes it. Outputs are written atomically, the manifest last.

One module per step (``ingest``, ``filter``, ``phases``, ``synergies``, ``invdyn``,
``simulate``, ``report``), each declaring its steps (``SPECS``: name, parameters, inputs,
outputs) and running inside the one runner (``StepSpec.begin`` → :class:`StepRun`, ``_runner``);
the typed subject view in ``subject``; the shared plumbing in ``_common``; see docs/CONVENTIONS.md for the map. :data:`STEPS`
is the chain in order, :data:`CONFIG_TABLES` the tables a ``--config`` file may hold. The names
below are importable from ``sitstand_cli.steps`` as before the package was cut.
"""

from __future__ import annotations

from . import filter, ingest, invdyn, phases, report, simulate, synergies
from ._common import StepResult, StepSpec, _override, emg_model_map, emg_muscles, load_config, synergy_step
from ._runner import StepRun, UndeclaredInput
from ..subject_view import Subject
from .filter import FilterParams, run_filter
from .ingest import IngestResult, ingest_file, ingest_subject
from .invdyn import InvdynParams, run_invdyn
from .phases import KIN_BLOCKS, PhaseParams, run_segment_phases
from .report import run_report
from .simulate import (DESIGN_POSTURES, GAIN_ROWS_STEP, ROBUSTNESS, SimulateParams, _segment_params_from,
                       run_simulate)
from .synergies import SynergyParams, run_extract_synergies, run_synergies_table

#: Every dataset step, in the chain's order.
STEPS: tuple[StepSpec, ...] = (ingest.SPECS + filter.SPECS + phases.SPECS + invdyn.SPECS
                               + synergies.SPECS + simulate.SPECS + report.SPECS)

#: The tables a ``--config`` file may hold: one per command whose steps take parameters, and
#: [group], the cohort analysis' (``sitstand group``, ``run --group``; ``sitstand_cli.group.GroupParams``).
CONFIG_TABLES: tuple[str, ...] = tuple(dict.fromkeys(s.config_table for s in STEPS if s.config_table)) + ("group",)

__all__ = ["CONFIG_TABLES", "DESIGN_POSTURES", "GAIN_ROWS_STEP", "KIN_BLOCKS", "ROBUSTNESS", "STEPS", "FilterParams",
           "IngestResult", "InvdynParams", "PhaseParams", "SimulateParams", "StepResult", "StepRun", "StepSpec", "Subject", "SynergyParams", "UndeclaredInput", "emg_model_map", "emg_muscles", "ingest_file", "ingest_subject",
           "load_config", "run_extract_synergies", "run_filter", "run_invdyn", "run_report", "run_segment_phases",
           "run_simulate", "run_synergies_table", "synergy_step"]
