"""The chain's steps as functions: the same steps, parameters and checks as the command line."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from sitstand_cli.errors import SitstandError, SitstandWarning

from ._dataset import Dataset, open_dataset


def _params(cls: type, values: dict[str, Any], step: str, base: Any = None) -> Any:
    """A step's parameter object: ``values`` (the names of its ``--config`` table) over ``base``
    (default: the class' defaults), checked by the declarations (:func:`sitstand_cli.params.check_params`)."""
    return (base if base is not None else cls()).with_overrides(dict(values), f"sitstand.{step}")


def _path(ds: Dataset | str | Path) -> Path:
    return ds.path if isinstance(ds, Dataset) else Path(ds)


def ingest(subject: str | Path, out: str | Path, *, force: bool = False, allow_implausible: bool = False) -> Dataset:
    """Read a subject folder (with ``subject.toml``) or one recording file into a dataset.

    Parameters
    ----------
    subject : str or path-like
        The subject folder, or a bare C3D/CSV/TRC/MOT file.
    out : str or path-like
        The dataset folder to write.
    force : bool
        Redo even when the inputs are unchanged.
    allow_implausible : bool
        Accept a body mass, height or chair height outside the human range (a warning).

    Returns
    -------
    Dataset

    Examples
    --------
    >>> ds = sitstand.ingest(subject_path, tmp / "ds")
    >>> ds.recordings
    ['sts01']
    """
    from sitstand_cli.steps.ingest import ingest as run_ingest

    kwargs = {"allow_implausible": True} if allow_implausible else {}
    run_ingest(Path(subject), Path(out), force=force, **kwargs)
    return open_dataset(out)


def filter(ds: Dataset | str | Path, *, preset: str = "default", force: bool = False, **params: Any) -> Dataset:  # noqa: A001
    """Filter EMG, markers and force (SPEC §2): the ``filter`` step.

    Parameters
    ----------
    ds : Dataset or path
        The dataset (after :func:`ingest`).
    preset : {'default', 'paper'}
        The defaults, or the paper's chain (no EMG envelope); ``params`` apply over it.
    force : bool
        Redo even when inputs and parameters are unchanged.
    **params
        Any parameter of the ``[filter]`` table (``marker_cutoff_hz=6``, ``emg_envelope_hz=None``;
        docs/reliability.md lists them with their ranges).

    Returns
    -------
    Dataset

    Examples
    --------
    >>> ds = sitstand.filter(sitstand.ingest(subject_path, tmp / "ds"), marker_cutoff_hz=8.0)
    >>> ds.provenance.set_index("step").loc["filter", "parameters"]["marker_cutoff_hz"]
    8.0
    >>> sitstand.filter(ds, marker_cutoff_hz=-1)
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: sitstand.filter: filter parameter marker_cutoff_hz = -1: expected a number (0.1…50000 Hz)
    """
    from sitstand_cli.steps import FilterParams, run_filter

    run_filter(_path(ds), _params(FilterParams, params, "filter", FilterParams.preset(preset)), force=force)
    return open_dataset(_path(ds))


def segment_phases(ds: Dataset | str | Path, *, force: bool = False, **params: Any) -> Dataset:
    """Find the sit-to-stands, their seat-off and phases, and cut the windows (SPEC §4).

    Parameters
    ----------
    ds : Dataset or path
        The dataset (after :func:`filter`).
    force : bool
        Redo even when inputs and parameters are unchanged.
    **params
        Any parameter of the ``[segment-phases]`` table (``p2_n=8``, ``window_s=1.5`` (both sides),
        ``cycles='whole'`` …; docs/reliability.md lists them with their units, defaults and ranges).

    Returns
    -------
    Dataset
        The dataset, its results read afresh.

    Examples
    --------
    >>> ds = sitstand.filter(sitstand.ingest(subject_path, tmp / "ds"))
    >>> ds = sitstand.segment_phases(ds, window_s=1.2)
    >>> int((~ds.repetitions["dropped"]).sum())
    2
    >>> float(ds.windows("fine")["time"].max())
    2.4
    >>> sitstand.segment_phases(ds, synergy_point=100)
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: sitstand.segment-phases: unknown segment-phases parameter 'synergy_point' (expected one of ... synergy_points, tare, window_after_s, window_before_s)
    """
    from sitstand_cli.steps import PhaseParams, run_segment_phases

    run_segment_phases(_path(ds), _params(PhaseParams, params, "segment-phases"), force=force)
    return open_dataset(_path(ds))


def extract_synergies(ds: Dataset | str | Path, *, force: bool = False, **params: Any) -> Dataset:
    """Muscle synergies by NMF, their number chosen by the count rule (SPEC §5); read them with
    ``ds.synergies(source)``.

    Parameters
    ----------
    ds : Dataset or path
        The dataset (after :func:`segment_phases`, or :func:`invdyn` with ``source='invdyn'``).
    force : bool
        Redo even when inputs and parameters are unchanged.
    **params
        Any parameter of the ``[extract-synergies]`` table (``source='invdyn'``,
        ``weighting='strength'``, ``rule='threshold'`` …; docs/reliability.md lists them with their
        units, defaults and ranges).

    Returns
    -------
    Dataset
        The dataset, its results read afresh.

    Examples
    --------
    >>> import shutil
    >>> ds = sitstand.extract_synergies(shutil.copytree(dataset_path, tmp / "ds"), rule="threshold", restarts=0)
    >>> syn = ds.synergies("emg")
    >>> syn.selection["rule"], syn.W.shape == (len(syn.muscles), syn.n)
    ('threshold', True)
    """
    from sitstand_cli.steps import SynergyParams, run_extract_synergies

    run_extract_synergies(_path(ds), _params(SynergyParams, params, "extract-synergies"), force=force)
    return open_dataset(_path(ds))


def invdyn(ds: Dataset | str | Path, *, force: bool = False, **params: Any) -> Dataset:
    """Joint torques and the muscle activations m′ that produce them (SPEC §8).

    Parameters
    ----------
    ds : Dataset or path
        The dataset (after :func:`segment_phases`).
    force : bool
        Redo even when inputs and parameters are unchanged.
    **params
        Any parameter of the ``[invdyn]`` table (``per_repetition=True``, ``segments='table1'`` …;
        docs/reliability.md lists them with their units, defaults and ranges).

    Returns
    -------
    Dataset
        The dataset, its results read afresh.

    Examples
    --------
    >>> sitstand.invdyn(dataset_path, segments="tabel1")
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: sitstand.invdyn: invdyn parameter segments = 'tabel1': expected 'subject', 'table1', 'de_leva_male' or 'de_leva_female'

    On a dataset after segment-phases, ``sitstand.invdyn(ds, per_repetition=True).torques``
    holds the torques of the average (``rep_id`` −1) and of every repetition.
    """
    from sitstand_cli.steps import InvdynParams, run_invdyn

    run_invdyn(_path(ds), _params(InvdynParams, params, "invdyn"), force=force)
    return open_dataset(_path(ds))


def simulate(ds: Dataset | str | Path, *, force: bool = False, **params: Any) -> Dataset:
    """The forward simulation driven by the synergies (SPEC §9).

    Parameters
    ----------
    ds : Dataset or path
        The dataset (after :func:`invdyn` and ``extract_synergies(ds, source='invdyn',
        weighting='strength')``).
    force : bool
        Redo even when inputs and parameters are unchanged.
    **params
        Any parameter of the ``[simulate]`` table (``gains='preset'``, ``delay_s=0.12``,
        ``drop_synergies=[1]``, ``sweep=['kp_scale=0.8:1.2:0.2']`` …; docs/reliability.md lists them
        with their units, defaults and ranges).

    Returns
    -------
    Dataset
        The dataset, its results read afresh.

    Examples
    --------
    >>> sitstand.simulate(dataset_path, delay_s=0, gains="design")
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: sitstand.simulate: simulate parameters: delay_s = 0 with gains = 'design': the gain design needs a delay > 0 (it places the roots of the delayed loop); give delay_s > 0, or gains = 'preset' for a controller without delay
    """
    from sitstand_cli.steps import SimulateParams, run_simulate

    run_simulate(_path(ds), _params(SimulateParams, params, "simulate"), force=force)
    return open_dataset(_path(ds))


def report(ds: Dataset | str | Path, out: str | Path | None = None, *, force: bool = False) -> Path:
    """The HTML report of a dataset, with its figures and ``summary.json`` beside it.

    Parameters
    ----------
    ds : Dataset or path
        The dataset (after any of the steps).
    out : str or path-like, optional
        The HTML file to write (default ``DATASET/report/report.html``).
    force : bool
        Redo even when no result it shows changed.

    Returns
    -------
    pathlib.Path
        The report's HTML file.

    Examples
    --------
    >>> sitstand.report(tmp / "nothing")
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: ...nothing: not a sitstand dataset (manifest.json not found; run 'sitstand ingest' first)
    """
    from sitstand_cli.steps import run_report

    return Path(run_report(_path(ds), None if out is None else Path(out), force=force).outputs[0])


#: The keyword of each ``--config`` table in :func:`run` (``segment-phases`` → ``segment_phases``).
def _tables() -> dict[str, str]:
    from sitstand_cli.steps import CONFIG_TABLES

    return {t.replace("-", "_"): t for t in CONFIG_TABLES if t != "group"}  # [group]: the cohort analysis


def run(subject: str | Path, out: str | Path, *, config: str | Path | None = None, report: bool = True,
        force: bool = False, allow_implausible: bool = False, **tables: dict[str, Any]) -> Dataset:
    """The whole chain for one subject, as ``sitstand run SUBJECT --out OUT``.

    Parameters
    ----------
    subject : str or path-like
        The subject folder (with ``subject.toml``).
    out : str or path-like
        The folder of the datasets: the subject's is ``out/<subject folder name>``.
    config : str or path-like, optional
        A TOML file as ``sitstand run --config`` takes.
    report : bool
        Write the HTML report too.
    force : bool
        Redo every step.
    allow_implausible : bool
        Accept a body outside the human range (a warning).
    **tables
        One dict per ``--config`` table, named with ``_`` for ``-``: ``filter={...}``,
        ``segment_phases={...}``, ``invdyn={...}``, ``extract_synergies={...}``,
        ``simulate={...}`` (over ``config``'s tables).

    Returns
    -------
    Dataset
        The subject's dataset. The chain's warnings are issued again as
        :class:`SitstandWarning`; a step that fails raises :class:`SitstandError` naming it.

    Examples
    --------
    >>> sitstand.run(subject_path, tmp / "out", simulate={"delay": 0.1})
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: sitstand.run [simulate]: unknown simulate parameter 'delay' (expected one of activation_source, chair_height_m, delay_s, ...)
    """
    from sitstand_cli.chain import ChainOptions, run_subject
    from sitstand_cli.guard import check_config_tables, load_config_file
    from sitstand_cli.io.subject import SUBJECT_FILE

    names = _tables()
    raw: dict[str, Any] = load_config_file(Path(config)) if config is not None else {}
    unknown = [k for k in tables if k not in names]
    if unknown:
        raise SitstandError(f"sitstand.run: unknown keyword {unknown[0]!r} (the tables are {', '.join(names)})")
    source = str(config) if config is not None else "sitstand.run"
    check_config_tables(raw, source, tuple(names.values()))
    for key, values in tables.items():
        if not isinstance(values, dict):
            raise SitstandError(f"sitstand.run: {key} must be a dict of {names[key]} parameters, got {values!r}")
        raw[names[key]] = {**raw.get(names[key], {}), **values}
    options = ChainOptions.from_config(raw, source)
    options.report, options.force, options.allow_implausible = report, force, allow_implausible
    options.check()
    if not (Path(subject) / SUBJECT_FILE).is_file():
        raise SitstandError(f"{subject}: not a subject folder (no {SUBJECT_FILE}); sitstand.run takes one subject")
    outcome = run_subject(Path(subject), Path(out), options)
    for w in outcome.warnings:
        warnings.warn(w, SitstandWarning, stacklevel=2)
    if not outcome.ok:
        raise SitstandError(f"{outcome.subject}: {outcome.error.splitlines()[0] if outcome.error else 'failed'}")
    return open_dataset(outcome.dataset)
