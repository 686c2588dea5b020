"""The doctests of the public package ``sitstand`` (``python -m pytest`` runs them: pyproject's
``--doctest-modules``): the names its examples use, made once per session on a small synthetic
subject (one recording, two sit-to-stands; seconds, not the sample subject's minute).

* ``sitstand`` — the package;
* ``subject_path`` — that subject's folder (``sitstand synth``'s lab layout);
* ``dataset_path`` — its dataset after ingest, filter, segment-phases and the EMG synergies
  (read-only: an example that runs a step makes its own under ``tmp``);
* ``tmp`` — a fresh temporary folder for each docstring.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import pytest

_MADE: dict[str, Path] = {}


def _doctest_data(factory: Any) -> dict[str, Path]:
    if not _MADE:
        import sitstand
        from sitstand_cli.synth import make_subject

        root = factory.mktemp("sitstand_doctests")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            subject = make_subject(root / "synth01", seed=0, recordings=1, repetitions=2).subject_file.parent
            ds = sitstand.ingest(subject, root / "ds")
            ds = sitstand.segment_phases(sitstand.filter(ds))
            sitstand.extract_synergies(ds, restarts=0)
        _MADE.update(subject_path=subject, dataset_path=root / "ds")
    return _MADE


@pytest.fixture(autouse=True)
def _sitstand_doctest_names(request: pytest.FixtureRequest, doctest_namespace: dict[str, Any]) -> None:
    if not isinstance(request.node, pytest.DoctestItem):
        return
    import sitstand

    doctest_namespace.update(_doctest_data(request.getfixturevalue("tmp_path_factory")), sitstand=sitstand,
                             tmp=request.getfixturevalue("tmp_path"))
