"""Report section 8: subject, recordings, every step with its parameters, inputs/outputs and
hashes, every warning."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .. import __version__
from ..io.store import dumps, sha256_file
from ._common import _Context, _clean, _compact, _e, _table


# --------------------------------------------------------------------------------------------
# 8. provenance


def _kv_table(d: Mapping[str, Any]) -> str:
    return _table(["key", "value"], [[_e(k), _e(_compact(v))] for k, v in d.items()], "kv")


def _file_status(dataset: Path, rel: str, digest: Any) -> str:
    path = dataset / rel
    if not path.is_file():
        return "missing"
    try:
        return "ok" if sha256_file(path) == digest else "changed since the step"
    except OSError:
        return "unreadable"


def _sec_provenance(ctx: _Context, generated: str, report_warnings: list[str]) -> tuple[str, dict[str, Any]]:
    m = ctx.manifest
    body: list[str] = []
    subject = m.get("subject") or {}
    body.append("<h3>Subject</h3>")
    body.append(_kv_table(subject) if isinstance(subject, Mapping) and subject else '<p class="na">No subject.</p>')
    recs = m.get("recordings") or {}
    if isinstance(recs, Mapping) and recs:
        body.append("<h3>Recordings</h3>")
        rows = []
        for name, r in recs.items():
            r = r if isinstance(r, Mapping) else {"": r}
            rows.append([_e(name), _e(r.get("role", "")), _e(r.get("source", "")), _e(_compact(r.get("streams", "")))])
        body.append(_table(["recording", "role", "source", "streams"], rows))
    steps_out = []
    by_step: dict[str, list[str]] = {}
    body.append("<h3>Steps</h3>")
    body.append(f"<p>Report generated {_e(generated)} by sitstand {_e(__version__)} from "
                f"<code>{_e(ctx.dataset)}</code>. Output status: the file's sha256 now vs the one the step "
                f"recorded.</p>")
    for entry in m.get("steps", []) or []:
        if not isinstance(entry, Mapping) or entry.get("step") == "report":
            continue  # the previous report is being replaced by this one
        name = str(entry.get("step", "?"))
        inputs = entry.get("inputs") or {}
        outputs = entry.get("outputs") or {}
        warns = [str(w) for w in (entry.get("warnings") or [])]
        by_step[name] = warns
        status = {rel: _file_status(ctx.dataset, str(rel), h) for rel, h in outputs.items()}
        steps_out.append({"step": name, "time": entry.get("time"), "sitstand_version": entry.get("sitstand_version"),
                          "parameters": entry.get("parameters"), "inputs": inputs, "outputs": outputs,
                          "output_status": status, "warnings": warns})
        bad = sum(v != "ok" for v in status.values())
        body.append(f'<section class="step"><h4><code>{_e(name)}</code> — {_e(entry.get("time", ""))}, '
                    f"sitstand {_e(entry.get('sitstand_version', '?'))}"
                    + (f', <span class="bad">{bad} output(s) changed or missing</span>' if bad
                       else f", {len(status)} output(s) unchanged" if status else "")
                    + f", {len(warns)} warning(s)</h4>")
        params = entry.get("parameters") or {}
        if isinstance(params, Mapping) and params:
            inline = ", ".join(f"<code>{_e(k)}</code> = {_e(_compact(v, 80))}" for k, v in params.items())
            body.append(f"<p>Parameters: {inline}</p>" if len(inline) < 600 else
                        f"<details><summary>parameters ({len(params)})</summary>{_kv_table(params)}</details>")
        else:
            body.append("<p>Parameters: none.</p>")
        body.append(f"<details><summary>inputs ({len(inputs)})</summary>"
                    + _table(["input", "sha256"], [[_e(k), f"<code>{_e(v)}</code>"] for k, v in inputs.items()], "hash")
                    + "</details>")
        body.append(f"<details><summary>outputs ({len(outputs)})</summary>"
                    + _table(["output", "sha256", "status"],
                             [[_e(k), f"<code>{_e(v)}</code>", _e(status[k])] for k, v in outputs.items()], "hash")
                    + "</details>")
        summ = entry.get("summary")
        if summ:
            body.append(f"<details><summary>summary</summary><pre>{_e(dumps(_clean(summ)))}</pre></details>")
        body.append("</section>")
    if not steps_out:
        body.append('<p class="na">The manifest lists no step.</p>')
    skipped = m.get("chain_skipped") or {}
    if isinstance(skipped, Mapping) and skipped:
        body.append("<h4>Steps skipped by <code>sitstand run</code> (their inputs are absent)</h4>")
        body.append(_table(["step", "reason"], [[f"<code>{_e(k)}</code>", _e(v)] for k, v in skipped.items()]))
    n_warn = sum(len(v) for v in by_step.values())
    body.append(f'<h3 id="warnings">Warnings ({n_warn} from the chain, {len(report_warnings)} from the report)</h3>')
    if n_warn == 0 and not report_warnings:
        body.append("<p>No step raised a warning.</p>")
    for name, warns in by_step.items():
        if warns:
            body.append(f"<h4><code>{_e(name)}</code></h4><ul class='warnings'>"
                        + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul>")
    if report_warnings:
        body.append("<h4><code>report</code></h4><ul class='warnings'>"
                    + "".join(f"<li>{_e(w)}</li>" for w in report_warnings) + "</ul>")
    return "\n".join(body), {"subject": subject, "recordings": recs, "steps": steps_out,
                             "skipped": dict(skipped) if isinstance(skipped, Mapping) else {},
                             "warnings": {"by_step": by_step, "report": list(report_warnings)}}
