"""The render pool without the drawing (``sitstand_cli/figpool.py``, docs/report.md "Where the
figures are drawn"): ``sitstand run`` hands figure specs to its render workers without loading
matplotlib's figures in its own process, and the report draws queued figures itself only when
that pays."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from concurrent.futures import Future

import pytest

from sitstand_cli import figpool
from sitstand_cli.report import _common as common
from sitstand_cli.report._figcache import _Panels

#: What loading the drawing brings in; none of it may be loaded by handing specs to a worker.
_DRAWING = ("matplotlib.figure", "matplotlib.pyplot", "matplotlib.backends.backend_agg",
            "sitstand_cli.figrender", "sitstand_cli.figdraw")


def _spec() -> tuple:
    rec = _Panels(4.0, 3.0, top=0.6)
    rec.axes.plot([0.0, 1.0, 2.0], [0.0, 1.0, 0.5], label="a <b>")
    rec.axes.set_title("knee & hip")
    common._figure_legend(rec, rec.axes)
    return rec.spec()


def _python(code: str) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_specs_go_to_a_worker_without_loading_the_drawing_here(tmp_path):
    """A fresh process that loads the chain and the report package, keys a figure (which reads
    every rcParam) and has a started worker draw it, has loaded none of the drawing; the worker's
    files are those of drawing the spec here."""
    out = tmp_path / "drawn.bin"
    printed = _python(f"""
        import pickle, sys
        import sitstand_cli.chain, sitstand_cli.report
        from sitstand_cli import figpool
        from sitstand_cli.report import _common as common
        from sitstand_cli.report._figcache import figure_key
        spec = pickle.loads({pickle.dumps(_spec())!r})
        figure_key("probe", "panels", spec, common._DPI, common._RC)
        with figpool.started_pool(1) as pool:
            drawn = pool.submit(figpool.render_spec, "panels", spec, common._DPI, common._RC).result()
        open({str(out)!r}, "wb").write(pickle.dumps(drawn))
        print([m for m in {_DRAWING!r} if m in sys.modules])
    """)
    assert printed.strip() == "[]"
    from sitstand_cli.figrender import render_spec

    png, svg, size = pickle.loads(out.read_bytes())
    assert png.startswith(b"\x89PNG") and size[0] > 100
    assert (png, svg, size) == render_spec("panels", _spec(), common._DPI, common._RC)


def test_load_drawing_soon_loads_it_once_in_the_background():
    printed = _python("""
        import sys
        from sitstand_cli import figpool
        before = figpool.drawing_loaded()
        thread = figpool.load_drawing_soon()
        thread.join()
        print(before, figpool.drawing_loaded(), "matplotlib.figure" in sys.modules, figpool.load_drawing_soon())
    """)
    assert printed.split() == ["False", "True", "True", "None"]


class _Queued(Future):
    """A figure still queued for a worker: not running, not done; ``result`` is the worker's."""

    def __init__(self, files):
        super().__init__()
        self.files, self.taken_back = files, False

    def cancel(self) -> bool:
        self.taken_back = True
        return True

    def result(self, timeout=None):
        return self.files


@pytest.mark.parametrize("queued, loaded, drawn_here", [(1, False, 0), (5, False, 0), (6, False, 6),
                                                        (1, True, 1), (5, True, 5)])
def test_the_report_draws_queued_figures_itself_only_when_it_pays(tmp_path, monkeypatch, queued, loaded,
                                                                  drawn_here):
    """Fewer than ``_DRAW_HERE_MIN`` queued figures are left to the workers unless this process
    has loaded the drawing already; the files are the same either way."""
    from sitstand_cli.figrender import render_spec

    files = render_spec("panels", _spec(), common._DPI, common._RC)
    monkeypatch.setattr(figpool, "drawing_loaded", lambda: loaded)
    fig_dir = tmp_path / "figures"
    fig_dir.mkdir()
    ctx = common._Context(tmp_path, fig_dir, {"steps": []})
    here: list[int] = []
    futures = []
    for i in range(queued):
        futures.append(_Queued(files))
        ctx._defer(futures[-1], lambda i=i: here.append(i) or files, f"f{i}", "alt", "")
    parts = {"s": "".join(f"\x00figure:{i}:0\x00" for i in range(queued))}
    ctx.finish_figures(parts)
    assert common._DRAW_HERE_MIN == 6
    assert len(here) == drawn_here and sum(f.taken_back for f in futures) == drawn_here
    assert sorted(p.name for p in fig_dir.iterdir()) == sorted(f"f{i}.{e}" for i in range(queued) for e in ("png", "svg"))
    assert all((fig_dir / f"f{i}.png").read_bytes() == files[0] for i in range(queued))
    assert parts["s"].count("<figure") == queued


def test_a_report_of_its_own_loads_the_drawing_while_it_reads(tmp_path, monkeypatch):
    """``build_report`` with workers but no pool started ahead loads the drawing in the background
    (it will draw the last queued figures itself); inside ``sitstand run``'s started pool it does
    not (the chain loaded it while simulate ran)."""
    import sitstand_cli.report as report
    from test_report import STAMP, make_dataset

    ds = make_dataset(tmp_path / "ds")
    calls: list[int] = []
    monkeypatch.setattr(report, "load_drawing_soon", lambda: calls.append(1))
    report.build_report(ds, tmp_path / "a" / "report.html", timestamp=STAMP, figure_workers=2)
    assert calls == [1]
    with figpool.started_pool(1):
        report.build_report(ds, tmp_path / "b" / "report.html", timestamp=STAMP, figure_workers=2)
    assert calls == [1]
    assert sorted(p.name for p in (tmp_path / "a" / "figures").iterdir()) == \
        sorted(p.name for p in (tmp_path / "b" / "figures").iterdir())
