"""Report sections 1 and 2: the number of synergies (fit vs N, ANOVA and Tukey–Kramer marks) and
each synergy's muscle weights and activation coefficient, per synergy source."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..constants import MUSCLES
from ..errors import SitstandError
from ._common import _Context, _EXPECTED, _Skip, _cols, _e, _f, _g, _missing, _num, _table


_MEASURE_LABEL = {"r2": "R²", "vaf": "VAF", "r2_grand": "R² (grand mean)"}


# --------------------------------------------------------------------------------------------
# 1. number of synergies


#: Synergy sources in the order shown (``synergies/<source>/``); other folders follow, sorted.
_SYNERGY_SOURCES = ("emg", "invdyn", "invdyn_strength", "table")
_SOURCE_TEXT = {
    "emg": "from the filtered EMG (synergies/emg)",
    "invdyn": "from invdyn's activations m′ (synergies/invdyn: the paper's Figs 4–5, SPEC §5 unweighted)",
    "invdyn_strength": "from invdyn's activations m′, strength-weighted (synergies/invdyn_strength: what drives the simulation)",
    "table": "from a user's activation table (synergies/table)",
}
_SYNERGY_FILES = ("selection.json", "fits.parquet", "W.parquet")


def _synergy_sources(ctx: _Context) -> list[str]:
    """Sources with synergy outputs: sub-folders of ``synergies/`` holding any of their files."""
    root = ctx.dataset / "synergies"
    if not root.is_dir():
        return []
    found = [d.name for d in root.iterdir() if d.is_dir() and any((d / f).is_file() for f in _SYNERGY_FILES)]
    skipped = ctx.manifest.get("chain_skipped") or {}  # `run` skipped it: files there are an earlier run's
    found = [s for s in found if f"extract-synergies:{s}" not in skipped]
    return [s for s in _SYNERGY_SOURCES if s in found] + sorted(s for s in found if s not in _SYNERGY_SOURCES)


def _file_key(source: str) -> str:
    """A source name usable in a file name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in source)


def _per_source(ctx: _Context, what: str, fn) -> tuple[str, dict[str, Any]]:
    """Run ``fn(ctx, source)`` for every synergy source; a broken source is a warning, not the end."""
    sources = _synergy_sources(ctx)
    if not sources:
        raise _Skip(_missing([f"synergies/<source>/{f}" for f in _SYNERGY_FILES[:2]], "extract-synergies"))
    body, out = [], {}
    for src in sources:
        body.append(f"<h3>Synergies {_e(_SOURCE_TEXT.get(src, f'from synergies/{src}'))}</h3>")
        try:
            html_part, out[src] = fn(ctx, src)
            body.append(html_part)
        except _Skip as skip:
            body.append(str(skip))
        except _EXPECTED as exc:
            ctx.warn(f"report: {what} of synergies/{src} could not be drawn ({type(exc).__name__}: {exc})")
            body.append(f'<p class="na">Could not be built: {_e(exc)}</p>')
    if not out:
        raise _Skip("\n".join(body))
    return "\n".join(body), out


def _sec_synergy_count(ctx: _Context) -> tuple[str, dict[str, Any]]:
    return _per_source(ctx, "the fit vs N", _synergy_count)


def _synergy_count(ctx: _Context, source: str) -> tuple[str, dict[str, Any]]:
    base = f"synergies/{source}"
    sel_doc = ctx.json(f"{base}/selection.json")
    fits = ctx.table(f"{base}/fits.parquet")
    if sel_doc is None and fits is None:
        raise _Skip(_missing([f"{base}/selection.json", f"{base}/fits.parquet"], f"extract-synergies --source {source}"))
    sel = dict((sel_doc or {}).get("selection") or {})
    measure = str(sel.get("measure") or "r2")
    step = ctx.step(f"extract-synergies:{source}") or ctx.step("extract-synergies") or {}
    alpha = _num((step.get("parameters") or {}).get("alpha", 0.05))
    alpha = alpha if 0 < alpha < 1 else 0.05
    if sel.get("summary"):
        rows = [dict(r) for r in sel["summary"]]
        ns = np.array([int(r["n"]) for r in rows])
        mean = np.array([_num(r.get("mean")) for r in rows])
        sd = np.array([_num(r.get("sd", r.get("std"))) for r in rows])
        count = np.array([int(_num(r.get("count", 0)) if math.isfinite(_num(r.get("count"))) else 0) for r in rows])
    elif fits is not None and measure in fits:
        g = fits.groupby("n")[measure]
        ns = np.array(sorted(fits["n"].unique()), dtype=int)
        mean = g.mean().reindex(ns).to_numpy(float)
        sd = g.std().reindex(ns).to_numpy(float)
        count = g.count().reindex(ns).to_numpy(int)
    else:
        raise SitstandError(f"{base}/fits.parquet: no column {measure!r} and no summary in selection.json")
    order = np.argsort(ns)
    ns, mean, sd, count = ns[order], mean[order], sd[order], count[order]
    chosen = int(sel["n"]) if sel.get("n") is not None else None
    threshold = _num(sel.get("threshold"))
    tukey = [dict(r) for r in (sel.get("tukey") or [])]
    anova = sel.get("anova") or None
    mlabel = _MEASURE_LABEL.get(measure, measure)

    dots = None
    if fits is not None and measure in fits and "n" in fits:
        dots = (fits["n"].to_numpy(float), fits[measure].to_numpy(float))
    sig_pairs = []
    for r in tukey:
        p = _num(r.get("p"))
        if math.isfinite(p) and p < alpha:
            sig_pairs.append((int(r["n"]), int(r["n_next"]), p))

    n_rep = int(np.nanmax(count)) if count.size else 0
    cap = [f"Mean ± SD of {_e(mlabel)} over {n_rep} repetitions for N = {int(ns.min())}…{int(ns.max())} "
           f"(grey dots: single repetitions)."]
    if math.isfinite(threshold):
        cap.append(f"Dashed: threshold {_e(f'{threshold:g}')}.")
    if chosen is not None:
        cap.append(f"Ring: chosen N = {chosen} (rule <code>{_e(sel.get('rule'))}</code>).")
    sweep = sel.get("sweep") or {}
    if sweep.get("mode") == "adaptive" and sweep.get("stop"):
        cap.append(f"Adaptive rank sweep: {_e(sweep['stop'])}; the tests are the full sweep's, bounded over the "
                   "N not factorised (p: smallest…largest).")
    if anova and anova.get("bounds"):  # an adaptive sweep: the full sweep's F and p, bounded
        cap.append(f"One-way ANOVA over N = 1…{_e(sweep.get('n_max', '?'))}: F ≥ {_e(_g(anova.get('F'), 4))}, "
                   f"p ≤ {_e(_g(anova.get('p'), 3))}.")
    elif anova:
        cap.append(f"One-way ANOVA over N: F = {_e(_g(anova.get('F'), 4))}, p = {_e(_g(anova.get('p'), 3))}.")
    else:
        cap.append("No ANOVA was run.")
    if tukey:
        cap.append(f"Tukey–Kramer between neighbouring N: * p &lt; {alpha:g}, ** p &lt; 0.01, *** p &lt; 0.001.")
    body = [ctx.figure(f"fit_vs_n_{_file_key(source)}", f"{mlabel} vs number of synergies ({source})", " ".join(cap),
                       "fit_vs_n", source, mlabel, ns, mean, sd, dots, threshold, chosen, sig_pairs)]
    if chosen is not None:
        body.append(f'<p class="result">Chosen number of synergies: <strong>N = {chosen}</strong>. '
                    f"{_e(sel.get('reason', ''))}</p>")
    step_p = {int(r["n"]): _num(r.get("p")) for r in tukey}
    # an adaptive sweep's p-values are intervals [p_min, p] over the fits of the ranks not factorised
    step_p_min = {int(r["n"]): _num(r.get("p_min")) for r in tukey if "p_min" in r}
    rows = []
    for k, m, s, c in zip(ns, mean, sd, count):
        p = step_p.get(int(k), math.nan)
        mark = ("significant" if p < alpha else "n.s.") if math.isfinite(p) else "—"
        p_txt = _g(p, 3)
        if int(k) in step_p_min and math.isfinite(p):
            lo = step_p_min[int(k)]
            p_txt = f"{_g(lo, 3)}…{_g(p, 3)}"
            if not p < alpha and not lo >= alpha:
                mark = "open"
        rows.append([str(int(k)) + (" (chosen)" if chosen == int(k) else ""), _f(m, 4), _f(s, 4), str(int(c)),
                     p_txt, mark])
    body.append(_table(["N", f"mean {_e(mlabel)}", "SD", "repetitions", "Tukey p (N→N+1)", f"at α = {alpha:g}"],
                       rows, "num"))
    summary = {
        "n": chosen, "rule": sel.get("rule"), "measure": measure, "threshold": sel.get("threshold"),
        "reason": sel.get("reason"), "anova": anova, "alpha": alpha, "sweep": sweep or None,
        "fit": [{"n": int(k), "mean": m, "sd": s, "count": int(c)} for k, m, s, c in zip(ns, mean, sd, count)],
        "significant_steps": [{"n": a, "n_next": b, "p": p} for a, b, p in sig_pairs],
    }
    return "\n".join(body), summary


# --------------------------------------------------------------------------------------------
# 2. synergies


def _sec_synergies(ctx: _Context) -> tuple[str, dict[str, Any]]:
    return _per_source(ctx, "the synergies", _synergies)


def _synergies(ctx: _Context, source: str) -> tuple[str, dict[str, Any]]:
    base = f"synergies/{source}"
    W = ctx.table(f"{base}/W.parquet")
    if W is None:
        raise _Skip(_missing([f"{base}/W.parquet"], f"extract-synergies --source {source}"))
    from ..synergies.analysis import trapezoid

    C = ctx.table(f"{base}/C.parquet")
    traps = ctx.table(f"{base}/trapezoids.parquet")
    sim = ctx.table(f"{base}/similarity.parquet")
    phases = ctx.phase_means()
    names = [str(m) for m in W["muscle"]]
    order = [names.index(m) for m in MUSCLES if m in names] + [i for i, m in enumerate(names) if m not in MUSCLES]
    labels = [names[i] for i in order]
    js = _cols(W, "W")
    if not js:
        raise SitstandError(f"{base}/W.parquet: no W<j>_mean columns")
    body, out = [], []
    if C is None:
        body.append(_missing([f"{base}/C.parquet"], f"extract-synergies --source {source}"))
    for j in js:
        wm = W[f"W{j}_mean"].to_numpy(float)[order]
        ws = W[f"W{j}_sd"].to_numpy(float)[order] if f"W{j}_sd" in W else np.zeros_like(wm)
        entry: dict[str, Any] = {"synergy": j,
                                 "weights": {m: {"mean": a, "sd": b} for m, a, b in zip(labels, wm, ws)}}
        top_i = np.argsort(np.nan_to_num(wm))[::-1]
        dominant = [labels[i] for i in top_i[:4] if np.isfinite(wm[i]) and wm[i] >= 0.5 * wm[top_i[0]]]
        entry["dominant_muscles"] = dominant
        trap_txt, coefficient, trap_curve = "", None, None
        if C is not None and f"C{j}_mean" in C:
            t = C["time"].to_numpy(float)
            cm = C[f"C{j}_mean"].to_numpy(float)
            cs = C[f"C{j}_sd"].to_numpy(float) if f"C{j}_sd" in C else np.zeros_like(cm)
            coefficient = (t, cm, cs)
            if traps is not None and "synergy" in traps:
                row = traps[traps["synergy"].astype(int) == j]
                if len(row):
                    r = row.iloc[0].to_dict()  # a dict: a pandas row's item access costs ~0.3 ms each
                    pars = [float(r[k]) for k in ("onset", "plateau_start", "plateau_end", "offset", "height")]
                    trap_curve = trapezoid(t, *pars)
                    entry["trapezoid"] = {k: _num(v) for k, v in r.items() if k != "synergy"}
                    trap_txt = (f"trapezoid onset {pars[0]:.2f} s, plateau {pars[1]:.2f}–{pars[2]:.2f} s, "
                                f"offset {pars[3]:.2f} s, height {pars[4]:.2f}"
                                + (f", R² {_num(r['r2']):.2f}" if "r2" in r else ""))
        if sim is not None and f"synergy_{j}" in sim:
            entry["mean_similarity"] = float(np.nanmean(sim[f"synergy_{j}"].to_numpy(float)))
        cap = f"Synergy {j}: dominant muscles {_e(', '.join(dominant) or '—')}"
        if trap_txt:
            cap += f"; {_e(trap_txt)}"
        if "mean_similarity" in entry:
            cap += f"; mean cosine similarity to the reference {entry['mean_similarity']:.2f}"
        body.append(ctx.figure(f"synergy_{_file_key(source)}_{j}", f"synergy {j} ({source})", cap + ".",
                               "synergy", source, j, labels, wm, ws, coefficient, trap_curve, phases))
        out.append(entry)
    lines = (" Dotted lines: mean phase starts P1–P4 (phases/repetitions.parquet)." if phases
             else " Phase starts not available (run <code>sitstand segment-phases</code>).")
    body.insert(0, f"<p>{len(js)} synergies; muscles in the order {_e(', '.join(labels))}. Activation "
                   f"coefficients over window time, mean ± SD over repetitions, the fitted trapezoid "
                   f"dashed.{lines}</p>")
    return "\n".join(body), {"synergies": out}
