"""Issue 23 item 5: examples/sample_subject.py — the sample subject through the Python API alone —
reproduces ``sitstand run sample_data``.

The example computes its own datasets (about a minute). Then the command line's ``sitstand run``
on the same folder finds every step up to date: it would have redone any step whose parameters
or inputs differed from its own defaults, so the API wrote exactly what the CLI writes. Its
printed table and the chain run by the CLI's own code on the sample subject (the session's
``sample_chain``, shared with the golden test) give the same numbers.
"""

from __future__ import annotations

import json
import math
import re
import runpy
import warnings
from pathlib import Path

from click.testing import CliRunner
from typer.main import get_command

from sitstand_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]


def test_the_example_reproduces_sitstand_run(tmp_path: Path, sample_chain: Path) -> None:
    example = runpy.run_path(str(ROOT / "examples" / "sample_subject.py"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the chain's notes; the example silences them itself
        got = example["main"](tmp_path / "api", report=False)

    cli = CliRunner().invoke(get_command(app), ["run", str(ROOT / "sample_data"), "--out", str(tmp_path / "api"), "--no-report",
                                   "--workers", "1"], env={"COLUMNS": "250"})
    assert cli.exit_code == 0, cli.output
    row = next(ln for ln in cli.output.splitlines() if ln.startswith("│ synth01"))  # the table's row
    cells = [c.strip() for c in re.split(r"[│┃]", row) if c.strip()]
    assert cells[1] == "0 run, 8 up to date", row  # nothing for the CLI to redo
    assert cells[2] == str(got["repetitions"])
    assert cells[3] == f"{got['n_synergies']['emg']} / {got['n_synergies']['invdyn']}"
    assert cells[4] == ("yes" if got["stood_up"] else "no")

    # the chain as `sitstand run` runs it, computed on its own (tests/conftest.py)
    reference = json.loads((sample_chain / "simulate" / "summary.json").read_text())["summary"]["configured"]
    manifest = json.loads((sample_chain / "manifest.json").read_text())
    summaries = {s["step"]: s.get("summary", {}) for s in manifest["steps"]}
    assert got["repetitions"] == summaries["segment-phases"]["n"] == 10
    assert got["n_synergies"] == {k: summaries[f"extract-synergies:{k}"]["n"] for k in ("emg", "invdyn", "invdyn_strength")}
    assert got["stood_up"] is reference["stood_up"]["verdict"] is True
    for joint, value in reference["errors"]["theta_rms_deg"].items():
        assert math.isclose(got["rms_deg"][joint], value, rel_tol=1e-6), joint
