"""The report's figure cache (docs/report.md "Figure cache"): a figure made from a spec
(``sitstand_cli.figdraw``) is reused when its content key is unchanged — from the last report's
files or drawn ahead by the chain's render workers — and drawn again when anything it shows
changed; the files are the same bytes either way."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_report import N_SYN, SOURCES, STAMP, make_dataset

import sitstand_cli.report._common as common
from sitstand_cli.report._figcache import figure_key
from sitstand_cli import figrender
from sitstand_cli.io.store import read_table, write_table
from sitstand_cli.report import build_report, prerender

#: figures the chain hands to its workers ahead after invdyn and the synergy steps: fit vs N and each
#: synergy, per source; invdyn's torques (after simulate: the rest, below)
AHEAD_FIGURES = len(SOURCES) * (1 + N_SYN) + 1
#: every figure (each made from a spec): those and the simulation's angles, seat force, stick
#: figure and torques
SPEC_FIGURES = AHEAD_FIGURES + 4


@pytest.fixture()
def drawn(monkeypatch):
    """The names of the spec figures drawn in this process."""
    names: list[str] = []
    real = common.render_spec

    def counting(draw, args, dpi, rc):
        names.append(draw + (f":{args[0]}" if isinstance(args[0], str) else "")
                     + (f":{args[1]}" if draw == "synergy" else ""))
        return real(draw, args, dpi, rc)

    monkeypatch.setattr(common, "render_spec", counting)
    return names


def _same_files(a, b) -> None:
    assert [p.name for p in a.figures] == [p.name for p in b.figures]
    for x, y in zip(a.figures, b.figures):
        assert x.read_bytes() == y.read_bytes(), x.name
    assert a.html.read_text(encoding="utf-8").replace(str(a.html.parent), "") == \
        b.html.read_text(encoding="utf-8").replace(str(b.html.parent), "")


def test_unchanged_figures_are_reused_and_changed_ones_drawn(tmp_path, drawn):
    ds = make_dataset(tmp_path)
    out = tmp_path / "out" / "report.html"
    first = build_report(ds, out, timestamp=STAMP, figure_workers=1)
    assert len(drawn) == SPEC_FIGURES
    keys = json.loads((out.parent / "figures" / ".figure_keys.json").read_text())
    assert len(keys) == SPEC_FIGURES and all(len(v["key"]) == 64 for v in keys.values())
    before = {p.name: p.read_bytes() for p in first.figures}

    drawn.clear()
    again = build_report(ds, out, timestamp=STAMP, figure_workers=1)
    assert drawn == []  # every spec figure taken from the last report's files
    assert {p.name: p.read_bytes() for p in again.figures} == before

    # emg's synergy 2 weights change: exactly that figure is drawn again
    W, meta = read_table(ds / "synergies/emg/W.parquet")
    cols = {c: W[c].to_numpy() for c in W.columns}
    cols["W2_mean"] = cols["W2_mean"] * 0.5
    write_table(ds / "synergies/emg/W.parquet", cols, meta)
    drawn.clear()
    changed = build_report(ds, out, timestamp=STAMP, figure_workers=1)
    assert drawn == ["synergy:emg:2"]
    fresh = build_report(ds, tmp_path / "fresh" / "report.html", timestamp=STAMP, figure_workers=1)
    _same_files(changed, fresh)
    assert (out.parent / "figures" / "synergy_emg_2.png").read_bytes() != before["synergy_emg_2.png"]
    assert (out.parent / "figures" / "synergy_invdyn_2.png").read_bytes() == before["synergy_invdyn_2.png"]


def test_a_cached_file_changed_since_is_drawn_again(tmp_path, drawn):
    ds = make_dataset(tmp_path)
    out = tmp_path / "out" / "report.html"
    first = build_report(ds, out, timestamp=STAMP, figure_workers=1)
    good = (out.parent / "figures" / "fit_vs_n_emg.svg").read_bytes()
    (out.parent / "figures" / "fit_vs_n_emg.svg").write_bytes(good.replace(b"</svg>", b"<!-- edited --></svg>"))
    (out.parent / "figures" / "synergy_invdyn_1.png").unlink()
    drawn.clear()
    again = build_report(ds, out, timestamp=STAMP, figure_workers=1)
    assert sorted(drawn) == ["fit_vs_n:emg", "synergy:invdyn:1"]
    _same_files(first, again)
    assert (out.parent / "figures" / "fit_vs_n_emg.svg").read_bytes() == good

    # a broken key file is no cache: everything is drawn, nothing fails
    (out.parent / "figures" / ".figure_keys.json").write_text("{not json")
    drawn.clear()
    third = build_report(ds, out, timestamp=STAMP, figure_workers=1)
    assert len(drawn) == SPEC_FIGURES and not third.warnings
    _same_files(first, third)


def test_the_key_covers_every_argument():
    def key_of(name, draw, args):
        return figure_key(name, draw, args, common._DPI, common._RC)

    t = np.linspace(0.0, 1.0, 5)
    args = ("emg", 1, ["a", "b"], np.array([0.5, 0.2]), np.zeros(2), (t, t, t), None, {"phase1_s": 0.3})
    key = key_of("synergy_emg_1", "synergy", args)
    assert key == key_of("synergy_emg_1", "synergy", tuple(args))
    moved = args[:3] + (np.array([0.5, 0.2 + 1e-15]),) + args[4:]
    assert key_of("synergy_emg_1", "synergy", moved) != key
    assert key_of("synergy_emg_2", "synergy", args) != key
    assert key_of("synergy_emg_1", "synergy", args[:-1] + ({"phase1_s": 0.31},)) != key


def test_figures_drawn_ahead_are_taken_by_the_report(tmp_path, drawn):
    """``sitstand run`` hands a synergy source's figures to its started render workers when the
    source's step is done (report.prerender); the report takes them (none drawn here) and the
    files are those of a report drawn in this process."""
    ds = make_dataset(tmp_path)
    serial = build_report(ds, tmp_path / "serial" / "report.html", timestamp=STAMP, figure_workers=1)
    assert prerender(ds, "extract-synergies:emg") == 0  # no started pool: nothing to do
    drawn.clear()
    with figrender.started_pool(1):
        assert prerender(ds, "extract-synergies:emg") == 1 + N_SYN
        assert prerender(ds, "extract-synergies:invdyn") == 1 + N_SYN
        assert prerender(ds, "extract-synergies:invdyn") == 0  # already in hand
        assert prerender(ds, "invdyn") == 1 and prerender(ds, "phases") == 0
        assert prerender(ds, "simulate") == SPEC_FIGURES - AHEAD_FIGURES
        assert len(common._AHEAD) == SPEC_FIGURES
        for future in common._AHEAD.values():  # drawn (the report would draw one not started itself)
            future.result(timeout=120)
        ahead = build_report(ds, tmp_path / "ahead" / "report.html", timestamp=STAMP, figure_workers=2)
    assert drawn == [] and common._AHEAD == {}
    _same_files(serial, ahead)


def test_figures_drawn_ahead_from_other_inputs_are_not_used(tmp_path, drawn):
    ds = make_dataset(tmp_path)
    with figrender.started_pool(1):
        assert prerender(ds, "extract-synergies:emg") == 1 + N_SYN
        sel = json.loads((ds / "synergies/emg/selection.json").read_text())
        sel["selection"]["n"] = 3  # the chosen N changes after the figures went ahead
        (ds / "synergies/emg/selection.json").write_text(json.dumps(sel))
        res = build_report(ds, tmp_path / "ahead" / "report.html", timestamp=STAMP, figure_workers=2)
    assert common._AHEAD == {}
    fresh = build_report(ds, tmp_path / "fresh" / "report.html", timestamp=STAMP, figure_workers=1)
    _same_files(res, fresh)
    assert "fit_vs_n:emg" in drawn  # drawn afresh (here: the fresh report has no pool)


def test_the_chain_hands_each_synergy_source_over_once_its_step_is_done(tmp_path, monkeypatch):
    """``sitstand run`` calls ``prerender_figures`` after invdyn and each synergy step that did
    work, when a report follows (not for a step up to date, not without the report)."""
    from sitstand_cli import chain
    from sitstand_cli.chain import SubjectOutcome
    from sitstand_cli.io.store import save_manifest
    from sitstand_cli.steps import StepResult
    import sitstand_cli.steps.report as report_step

    save_manifest(tmp_path, {"format": 1, "steps": []})
    calls: list[tuple[str, str]] = []
    monkeypatch.setattr(report_step, "prerender_figures", lambda ds, step: calls.append((str(ds), step)) or 0)

    def step(status):
        return lambda: StepResult("x", status)

    plan = [("filter", step("written")), ("invdyn", step("written")), ("extract-synergies:emg", step("written")), ("extract-synergies:invdyn", step("up to date")),
            ("extract-synergies:invdyn_strength", step("written")), ("simulate", step("written")),
            ("report", step("written"))]
    chain._run_plan(plan, SubjectOutcome("s", str(tmp_path), False), tmp_path, lambda *a: None)
    assert calls == [(str(tmp_path), s) for s in ("invdyn", "extract-synergies:emg", "extract-synergies:invdyn_strength",
                                                  "simulate")]
    calls.clear()
    chain._run_plan(plan[:-1], SubjectOutcome("s", str(tmp_path), False), tmp_path, lambda *a: None)
    assert calls == []


def test_recorded_panels_draw_the_same_bytes_as_drawing_directly():
    """``_Panels`` records the axes calls a section makes; ``figdraw.panels`` replays them: the
    same files as making the calls on a real figure."""
    import matplotlib

    from sitstand_cli import figdraw
    from sitstand_cli.figrender import render, render_spec
    from sitstand_cli.report._figcache import _Panels

    t = np.linspace(0.0, 2.0, 101)

    def draw(fig, axes, legend):
        for k, ax in enumerate(axes.flat, start=1):
            ax.plot(t, np.sin(k * t), color="C0", label="simulated", linewidth=1.3)
            ax.axhline(0, color="0.5", linewidth=0.6)
            ax.axvline(1.2, color="C3", linewidth=1.0, label="diverged")
            ax.set_xlim(t[0], t[-1])
            ax.set_title(f"joint {k}")
            ax.set_ylabel("torque (N·m)")
        for ax in axes[1]:
            ax.set_xlabel("time (s)")
        legend(fig, axes[0, 0])

    with matplotlib.rc_context(common._RC):
        real = figdraw.new_figure(10.0, 5.4, grid=(2, 2), top=0.65, hspace=0.4)
        draw(real, real.subplots(2, 2, sharex=True), figdraw.figure_legend)
    direct = render(real, common._DPI, common._RC)
    rec = _Panels(10.0, 5.4, grid=(2, 2), sharex=True, top=0.65, hspace=0.4)
    draw(rec, rec.axes, common._figure_legend)
    assert rec.legend_panel == 0 and len(rec.ops) == 4 * 6 + 2
    assert render_spec("panels", rec.spec(), common._DPI, common._RC) == direct
    one = _Panels(7.0, 3.0, top=0.55)
    assert one.axes.index == 0 and _Panels(10.0, 2.9, grid=(1, 2)).axes.shape == (2,)


def test_the_drawing_module_imports_only_numpy_and_matplotlib():
    """A render worker loads ``figdraw`` to build specs: it must not pull in the report package
    (every section, scipy) or anything else of sitstand."""
    import ast
    from pathlib import Path

    from sitstand_cli import figdraw

    names = set()
    for node in ast.walk(ast.parse(Path(figdraw.__file__).read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add("." if node.level else node.module.split(".")[0])
    assert names <= {"__future__", "contextlib", "inspect", "math", "collections", "threading", "numpy", "matplotlib"}, names
