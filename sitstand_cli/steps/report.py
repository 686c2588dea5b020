"""The ``report`` step: the HTML report of a dataset, skipped while no output it shows changed."""

from __future__ import annotations

from pathlib import Path

from ..io.lock import locked
from ..io.store import sha256_file, step_entry
from ._common import StepResult, StepSpec
from ._runner import StepRun


# -- report -----------------------------------------------------------------------------------

def _external_current(files: dict[str, str]) -> bool:
    """Every file written outside the dataset is still there, unchanged."""
    return all(Path(p).is_file() and sha256_file(Path(p)) == digest for p, digest in files.items())


@locked()
def run_report(dataset: Path, out_html: Path | None = None, *, force: bool = False) -> StepResult:
    """The HTML report of a dataset (default ``DATASET/report/report.html``), with its figures
    and summary JSON; skipped when no output of the chain changed since the last report."""
    from ..report import build_report

    dataset = Path(dataset)
    out_html = Path(out_html) if out_html is not None else dataset / "report" / "report.html"
    with SPECS[0].begin(dataset, {"out": str(out_html.resolve())}, force=force) as run:
        external = ((step_entry(run.manifest, "report") or {}).get("summary") or {}).get("external_outputs", {})
        if run.is_current(also=lambda: out_html.is_file() and _external_current(external)):
            return run.up_to_date([str(out_html)])
        result = build_report(dataset, out_html)
        outputs, external = [], {}
        for p in [Path(result.html), Path(result.summary), *map(Path, result.figures)]:
            try:
                outputs.append(p.resolve().relative_to(dataset.resolve()).as_posix())
            except ValueError:  # a report written outside the dataset: tracked by absolute path and hash
                external[str(p.resolve())] = sha256_file(p)
        run.warnings.extend(result.warnings)
        run.commit({"html": str(out_html), "external_outputs": external}, outputs=outputs)
    return StepResult("report", "written", [str(out_html)], list(result.warnings), {"html": str(out_html)})


def prerender_figures(dataset: Path, step: str) -> int:
    """The report's figures that chain step ``step`` decides (invdyn, a synergy source, simulate) handed to
    the render workers ``sitstand run`` started, once that step is done
    (:func:`sitstand_cli.report.prerender`): drawn while the later steps run, taken by the
    report when their inputs are unchanged."""
    from ..report import prerender

    return prerender(Path(dataset), step)


def _select(run: StepRun) -> list[str]:
    """What the report shows: every output of the other steps (exports are not shown), by the
    hashes their steps recorded (checked against the files before the report is built)."""
    return [rel for s in run.manifest.get("steps", [])
            if s.get("step") != "report" and not str(s.get("step")).startswith("export:")
            for rel in s.get("outputs", {})]


# its inputs are the outputs of every other step before it (the report package reads them)
SPECS = (StepSpec("report", "report", run_report, reads=("*",), select=_select, recorded_hashes=True,
                  outputs=("report/report.html", "report/summary.json", "report/figures/*.{png,svg}")),)
