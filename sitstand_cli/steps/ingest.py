"""The ``ingest`` step, declared: its code stays in :mod:`sitstand_cli.ingest` (the importers
read the files, ``ingest_subject`` / ``ingest_file`` write the dataset; the CLI and the tests
import them from there)."""

from __future__ import annotations

from ..ingest import ingest_subject
from ._common import StepSpec

# run(subject_folder, dataset, force=..., allow_implausible=...): the chain's first step
SPECS = (StepSpec("ingest", "ingest", ingest_subject,
                  outputs=("recordings/<rec>/{emg,markers,force,analogs,model_outputs,events}.parquet",)),)
