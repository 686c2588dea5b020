"""The ``report`` step: the HTML report of a dataset, skipped while no output it shows changed."""

from __future__ import annotations

from pathlib import Path

from ..io.lock import locked
from ..io.store import load_manifest, record_step, sha256_file, step_entry, step_is_current, verify_inputs
from ._common import StepResult, StepSpec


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
    manifest = load_manifest(dataset)
    out_html = Path(out_html) if out_html is not None else dataset / "report" / "report.html"
    # the report depends on every other step's outputs: their hashes are its inputs
    hashes = {rel: digest for s in manifest.get("steps", [])
              if s.get("step") != "report" and not str(s.get("step")).startswith("export:")  # exports are not shown
              for rel, digest in s.get("outputs", {}).items()}
    params = {"out": str(out_html.resolve())}
    if (not force and out_html.is_file() and step_is_current(dataset, manifest, "report", params, hashes)
            and _external_current((step_entry(manifest, "report") or {}).get("summary", {}).get("external_outputs", {}))):
        return StepResult("report", "up to date", [str(out_html)])
    # what the report reads must still be what the steps wrote (a missing file is a section's note)
    verify_inputs(dataset, manifest, {rel: sha256_file(dataset / rel) for rel in hashes if (dataset / rel).is_file()},
                  "'report'")
    result = build_report(dataset, out_html)
    outputs, external = [], {}
    for p in [Path(result.html), Path(result.summary), *map(Path, result.figures)]:
        try:
            outputs.append(p.resolve().relative_to(dataset.resolve()).as_posix())
        except ValueError:  # a report written outside the dataset: tracked by absolute path and hash
            external[str(p.resolve())] = sha256_file(p)
    record_step(dataset, manifest, "report", params, hashes, outputs, list(result.warnings),
                summary={"html": str(out_html), "external_outputs": external})
    return StepResult("report", "written", [str(out_html)], list(result.warnings), {"html": str(out_html)})


# its inputs are the outputs of every step before it
SPECS = (StepSpec("report", "report", run_report,
                  outputs=("report/report.html", "report/summary.json", "report/figures/*.{png,svg}")),)
