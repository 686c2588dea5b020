"""The group report: one self-contained HTML page (figures inline as PNG), the subject report's
conventions (docs/report.md): every text that came from an input (subject names, attribute
values, reasons, muscle names) is escaped; figures draw names literally (no mathtext).

Sections: the cohort (included and excluded subjects with reasons), the statistics table of
the scalars, group mean ± SD curves of the paper's quantities (joint angles, trunk flexion,
torques per kg) with the SPM clusters shaded and the SPM{t} curves, the other curves' SPM
clusters, the synergy clusters (mean W ± SD, mean C ± SD, members, the subject × subject
similarity)."""

from __future__ import annotations

import base64
import io
import math
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..report._common import _DPI, _RC, _e, _f, _g, _table
from .tables import JOINTS

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1180px;margin:1.5em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.82em;margin:.6em 0}th,td{border:1px solid #ddd;padding:.2em .45em;text-align:right;white-space:nowrap}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}.sig{background:#fff3cd}
figure{margin:.8em 0}figure img{max-width:100%}figcaption{font-size:.85em;color:#555}.na{color:#777}
.scroll{overflow-x:auto}
"""
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")
#: The paper's figures, as group curves (name, title, unit).
MAIN_CURVES = tuple([(f"angle_{j}_deg", f"{j} angle θ", "deg") for j in JOINTS] + [("trunk_flexion_deg", "trunk flexion", "deg")]
                    + [(f"torque_{j}_nm_per_kg", f"{j} torque", "N·m/kg") for j in JOINTS])


def _png(fig: Figure, alt: str, caption: str = "") -> str:
    buf = io.BytesIO()
    FigureCanvasAgg(fig)
    fig.savefig(buf, format="png", dpi=_DPI)
    b64 = base64.b64encode(buf.getvalue()).decode("ascii")
    cap = f"<figcaption>{caption}</figcaption>" if caption else ""
    return f'<figure><img src="data:image/png;base64,{b64}" alt="{_e(alt)}">{cap}</figure>'


def _grid(n: int, cols: int = 3, w: float = 3.6, h: float = 2.4) -> tuple[Figure, list]:
    rows = max(1, math.ceil(n / cols))
    fig = Figure(figsize=(w * cols, h * rows))
    axes = [fig.add_subplot(rows, cols, i + 1) for i in range(n)]
    fig.subplots_adjust(left=0.07, right=0.98, top=0.93, bottom=0.08, hspace=0.55, wspace=0.3)
    return fig, axes


def _curve_figures(result, curves: list[tuple[str, str, str]]) -> str:
    spm = {(r.curve, r.level_a, r.level_b): r for r in result.spm}
    subjects = result.cohort.subjects
    key = result.design.paired_by or result.design.by
    levels = sorted(subjects[key].astype(str).unique())
    present = [c for c in curves if c[0] in result.cohort.curves]
    if not present:
        return '<p class="na">No curves: the datasets hold no segmented windows with invdyn outputs.</p>'
    x = np.linspace(0, 100, next(iter(result.cohort.curves.values())).shape[1])
    html = []
    with matplotlib.rc_context(_RC):
        fig, axes = _grid(len(present))
        for ax, (name, title, unit) in zip(axes, present):
            y = result.cohort.curves[name]
            for i, lv in enumerate(levels):
                rows = y[subjects[key].astype(str).to_numpy() == lv]
                rows = rows[np.isfinite(rows).all(axis=1)]  # the subjects that have this curve
                if not len(rows):
                    continue
                m, s = rows.mean(0), (rows.std(0, ddof=1) if len(rows) > 1 else np.zeros(len(x)))
                ax.plot(x, m, color=_COLOURS[i % 6], label=f"{lv} (n={len(rows)})")
                ax.fill_between(x, m - s, m + s, color=_COLOURS[i % 6], alpha=0.18, lw=0)
            for r in [r for (c, _, _), r in spm.items() if c == name]:
                for cl in r.clusters:
                    ax.axvspan(cl["start_pct"], cl["end_pct"], color="#999", alpha=0.25, lw=0)
            ax.set_title(title)
            ax.set_ylabel(unit)
            ax.set_xlabel("rise, %")
        axes[0].legend(loc="best")
        html.append(_png(fig, "group means ± SD over the rise", "Group means ± SD over the rise (0 % = phase 1 start, "
                         "100 % = phase 4 start); grey: the SPM clusters (p &lt; α)."))
        tested = [r for r in result.spm if r.curve in {c[0] for c in present} and np.isfinite(r.threshold)]
        if tested:
            fig, axes = _grid(len(tested))
            for ax, r in zip(axes, tested):
                ax.plot(x, r.t, color="k")
                ax.axhline(r.threshold, color="#d62728", ls="--", lw=1)
                ax.axhline(-r.threshold, color="#d62728", ls="--", lw=1)
                for cl in r.clusters:
                    ax.axvspan(cl["start_pct"], cl["end_pct"], color="#999", alpha=0.3, lw=0)
                ax.set_title(f"SPM{{t}} {r.curve}: {r.level_a} − {r.level_b}")
                ax.set_xlabel("rise, %")
            html.append(_png(fig, "SPM t curves", "SPM{t} of each curve with the two-tailed threshold t* (dashed) "
                             "and its supra-threshold clusters (grey)."))
    return "\n".join(html)


def _spm_table(result) -> str:
    rows = []
    for r in result.spm:
        if r.clusters:
            for c in r.clusters:
                rows.append([_e(r.curve), _e(f"{r.level_a} vs {r.level_b}"), _e(r.design), f"{r.n_a} / {r.n_b}",
                             _f(r.threshold, 2), f"{_f(c['start_pct'], 1)}–{_f(c['end_pct'], 1)}", _g(c["p"], 3),
                             "a &gt; b" if c["sign"] > 0 else "a &lt; b"])
        else:
            rows.append([_e(r.curve), _e(f"{r.level_a} vs {r.level_b}"), _e(r.design), f"{r.n_a} / {r.n_b}",
                         _f(r.threshold, 2), _e(r.note) or "none", "—", "—"])
    return _table(["curve", "comparison", "design", "n", "t*", "cluster (% of rise)", "p", "direction"], rows)


def _stats_table(result, alpha: float) -> str:
    sc = result.scalars
    if sc.empty:
        return '<p class="na">No scalar comparisons.</p>'
    rows = []
    for r in sc.itertuples():
        sig = (r.p_t_holm < alpha) or (r.p_u_holm < alpha)
        cells = [_e(r.outcome), _e(f"{r.level_a} vs {r.level_b}"), f"{r.n_a} / {r.n_b}",
                 f"{_g(r.mean_a, 4)} ± {_g(r.sd_a, 2)}", f"{_g(r.mean_b, 4)} ± {_g(r.sd_b, 2)}", _g(r.difference, 3),
                 _g(r.t, 3), _g(r.p_t, 3), _g(r.p_t_holm, 3), _g(r.p_u, 3), _g(r.p_u_holm, 3), _f(r.hedges_g, 2),
                 _f(r.rank_biserial, 2), _e(r.normality), "yes" if r.equal_n else "no"]
        rows.append(cells if not sig else [f'<span class="sig">{c}</span>' for c in cells])
    paired = sc["design"].iloc[0] == "paired"
    head = ["outcome", "comparison", "n", "a: mean ± SD", "b: mean ± SD", "a − b", "t",
            "p (paired t)" if paired else "p (Welch)", "p Holm", "p (Wilcoxon)" if paired else "p (Mann–Whitney)",
            "p Holm", "Hedges' g" + ("_z" if paired else ""), "rank-biserial", "normality", "equal N"]
    return f'<div class="scroll">{_table(head, rows)}</div>'


def _cohort_section(result) -> str:
    subj = result.cohort.subjects
    key = result.design.paired_by or result.design.by
    cols = [c for c in ("subject", "subject_id", key, "condition" if key != "condition" else "group", "n_repetitions",
                        "n_dropped", "dropped_reasons", "chain_skipped") if c in subj.columns]
    rows = [[_e(v) if not isinstance(v, float) or math.isfinite(v) else "—" for v in r] for r in subj[cols].itertuples(index=False)]
    html = [f"<p>{len(subj)} subject(s) included.</p>", f'<div class="scroll">{_table([_e(c) for c in cols], rows)}</div>']
    if result.cohort.excluded:
        html.append("<h3>Excluded</h3>" + _table(["subject", "reason"], [[_e(s), _e(r)] for s, r in result.cohort.excluded]))
    for s, notes in result.cohort.notes.items():
        html.append(f"<p class='na'>{_e(s)}: {_e('; '.join(notes))}</p>")
    return "\n".join(html)


def _synergy_section(result, source: str) -> str:
    cl = result.clustering
    if cl is None:
        return '<p class="na">No synergy clustering: ' + _e("; ".join(result.warnings) or "no synergies") + "</p>"
    html = [f"<p>Source <code>synergies/{_e(source)}</code>; {len(cl.subjects)} subjects on {len(cl.muscles)} shared "
            f"muscles ({_e(', '.join(cl.muscles))}); k = {cl.k} clusters ({_e(cl.rule)}); converged in {cl.rounds} "
            "round(s).</p>"]
    if cl.muscles_left_out:
        html.append("<p class='na'>Muscles not shared, left out: " + _e("; ".join(f"{s}: {', '.join(m)}" for s, m in
                                                                            cl.muscles_left_out.items())) + "</p>")
    rows = [[str(c.index), "shared" if c.shared else "not shared", str(len(c.members)), _f(c.mean_similarity, 3),
             _f(min((m[2] for m in c.members), default=math.nan), 3), _e(", ".join(c.missing)) or "—"] for c in cl.clusters]
    html.append(_table(["cluster", "", "members", "mean similarity to the cluster mean", "lowest", "subjects without it"], rows))
    if cl.unassigned:
        html.append("<p>Subject-specific synergies (no cluster): " + _e(", ".join(f"{s} #{n} (best {v:.2f})" for s, n, v
                                                                                   in cl.unassigned)) + "</p>")
    with matplotlib.rc_context(_RC):
        n = len(cl.clusters)
        fig = Figure(figsize=(10.5, 2.3 * n))
        fig.subplots_adjust(left=0.06, right=0.98, top=0.95, bottom=0.06, hspace=0.6, wspace=0.2)
        x = np.arange(len(cl.muscles))
        for i, c in enumerate(cl.clusters):
            ax = fig.add_subplot(n, 2, 2 * i + 1)
            ax.bar(x, c.W_mean, yerr=c.W_sd, color="#4a78a8", capsize=2)
            ax.set_xticks(x, cl.muscles, rotation=90, fontsize=7)
            ax.set_title(f"cluster {c.index}: W mean ± SD (n = {len(c.members)})")
            ax = fig.add_subplot(n, 2, 2 * i + 2)
            if c.C_mean is not None:
                t = np.linspace(0, 100, len(c.C_mean))
                ax.plot(t, c.C_mean, color="k")
                ax.fill_between(t, c.C_mean - c.C_sd, c.C_mean + c.C_sd, color="#888", alpha=0.3, lw=0)
            ax.set_title(f"cluster {c.index}: C mean ± SD")
            ax.set_xlabel("window, % (synergy grid)")
        html.append(_png(fig, "synergy clusters", "Each cluster's mean synergy vector W ± SD (unit vectors on the "
                         "shared muscles) and mean activation coefficient C ± SD over the synergy window."))
        fig = Figure(figsize=(5.5, 4.8))
        ax = fig.add_subplot(1, 1, 1)
        low = float(np.nanmin(cl.similarity)) if np.isfinite(cl.similarity).any() else 0.0
        im = ax.imshow(cl.similarity, vmin=max(0.0, math.floor(low * 10) / 10), vmax=1, cmap="viridis")
        ticks = np.arange(len(cl.subjects))
        if len(cl.subjects) <= 40:
            ax.set_xticks(ticks, cl.subjects, rotation=90, fontsize=6)
            ax.set_yticks(ticks, cl.subjects, fontsize=6)
        ax.grid(False)
        fig.colorbar(im, ax=ax, shrink=0.8)
        fig.subplots_adjust(left=0.2, bottom=0.2)
        html.append(_png(fig, "subject similarity", "Subject × subject similarity: the mean cosine similarity of two "
                         "subjects' synergies matched one to one (Hungarian assignment)."))
    rows = [[str(c.index), _e(s), str(k), _f(v, 3)] for c in cl.clusters for s, k, v in c.members]
    html.append(f"<details><summary>members ({len(rows)})</summary>{_table(['cluster', 'subject', 'synergy', 'similarity'], rows)}</details>")
    return "\n".join(html)


def build_group_report(result, summary: dict[str, Any]) -> str:
    """The whole page (module docstring)."""
    alpha = summary["design"]["alpha"]
    d = result.design
    title = f"sitstand group report — by {d.paired_by or d.by}" + (" (paired)" if d.paired_by else "")
    levels = ", ".join(f"{k}: {v}" for k, v in summary["levels"].items())
    other = [(n, n, "") for n in result.cohort.curves if n.startswith("mprime_")]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f"<p>Levels {_e(levels)}; α = {alpha:g}; scalar tests Holm-corrected over {summary['outcomes_tested']} "
        f"outcomes (docs/group.md).</p>",
        "<h2>1. Subjects</h2>", _cohort_section(result),
        "<h2>2. Statistics of the scalars</h2>", _stats_table(result, alpha),
        "<h2>3. Curves over the rise (group means ± SD, SPM)</h2>", _curve_figures(result, list(MAIN_CURVES)),
        "<h3>m′ (activations from invdyn)</h3>", _curve_figures(result, other) if other else "<p class='na'>none</p>",
        "<h3>SPM clusters of every curve</h3>", f'<div class="scroll">{_spm_table(result)}</div>',
        "<h2>4. Synergies across subjects</h2>",
        _synergy_section(result, (summary.get("synergy_clusters") or {}).get("source", "emg")),
    ]
    if result.warnings:
        parts += ["<h2>Warnings</h2><ul>"] + [f"<li>{_e(w)}</li>" for w in result.warnings] + ["</ul>"]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
