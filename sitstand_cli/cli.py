"""The ``sitstand`` command line: parses options, calls the step, shows the outcome.

The chain, one command per step::

    sitstand inspect FILE|SUBJECT_DIR              what a file holds (labels, events, platforms)
    sitstand init FILE... --out SUBJECT_DIR        a commented subject.toml guessed from the files
    sitstand ingest SUBJECT_DIR --out DATASET      raw C3D/CSV -> Parquet (importer plugins)
    sitstand filter DATASET                        EMG, marker and force filters
    sitstand segment-phases DATASET                sit-to-stand repetitions and their 4 phases
    sitstand extract-synergies DATASET             NMF, count selection, trapezoids
    sitstand invdyn DATASET                        joint torques and muscle activations
    sitstand simulate DATASET                      forward dynamics driven by the synergies
    sitstand report DATASET --out report.html      the paper's figures and tables
    sitstand export DATASET --format opensim       angles, torques, activations as .mot/.sto
    sitstand run SUBJECT_DIR... --out DIR          all of it, for one subject or a batch

No arithmetic lives here: every number comes from the core modules.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape
from rich.table import Table

from .cli_common import _call, _error, _options, app, err, out
from .cli_options import check_config, config_option, given, step_command, step_params


@app.command()
def importers() -> None:
    """List the importer plugins found (entry-point group sitstand.importers.v1)."""
    from .plugins import ENV_VAR, list_importers

    infos = _call(list_importers, refresh=True)
    table = Table(title="sitstand importer plugins")
    for col in ("name", "distribution", "version", "file kinds", "status"):
        table.add_column(col)
    for info in infos:
        style = "green" if info.loaded else "red"
        table.add_row(escape(info.name), escape(info.distribution), escape(info.version),
                      escape(", ".join(info.kinds)), f"[{style}]{escape(info.status)}[/]")
    out.print(table)
    if not infos:
        out.print("no importer plugins are installed (pip install plugins/sitstand-c3d plugins/sitstand-csv plugins/sitstand-opensim)")
    out.print(f"(restrict with {ENV_VAR}=name,name)", style="dim")


@app.command()
def ingest(
    source: Path = typer.Argument(..., help="A subject folder (with subject.toml) or one C3D/CSV/TRC/MOT/STO file."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Dataset folder to write."),
    force: bool = typer.Option(False, "--force", help="Redo even when the inputs are unchanged."),
    importer: Optional[str] = typer.Option(None, "--importer", help="Use this importer instead of choosing by file."),
    option: list[str] = typer.Option([], "--option", help="Importer option for a bare file, KEY=VALUE (repeatable), e.g. resample=true or rate_hz=1000."),
    allow_implausible: bool = typer.Option(False, "--allow-implausible", help="Accept a body mass, height or chair height outside the human range (a warning instead of an error)."),
    config: Optional[Path] = config_option(None),
) -> None:
    """Read raw recordings into a Parquet dataset (one file per stream, with provenance)."""
    from .steps.ingest import ingest as run_ingest

    check_config(config)
    if not source.exists():
        from .guard import broken_path_reason

        _error(f"{source}: {broken_path_reason(source) or 'no such file or folder'}")
    options = _options(option)
    if options and source.is_dir():
        _error("--option is for a bare file; for a subject folder set options in subject.toml [[recording]] options")
    kwargs: dict[str, Any] = {"options": options} if options else {}
    if allow_implausible:
        if not source.is_dir():
            _error("--allow-implausible is for a subject folder (it concerns subject.toml)")
        kwargs["allow_implausible"] = True
    result = _call(run_ingest, source, out_dir, force=force, importer=importer, **kwargs)
    if result.status == "up to date":
        out.print(f"{out_dir}: up to date (inputs unchanged); nothing to do — use --force to redo")
        return
    out.print(f"ingested {len(result.recordings)} recording(s) into {out_dir}: "
              f"{len(result.outputs)} file(s), {len(result.warnings)} warning(s)")


def _overrides(**values: Any) -> dict[str, Any]:
    """The options the user gave (not None)."""
    return {k: v for k, v in values.items() if v is not None}


def _done(result: Any, dataset: Path) -> bool:
    if result.status == "up to date":
        out.print(f"{result.step}: up to date (inputs and parameters unchanged); nothing to do — use --force to redo")
        return False
    out.print(f"{result.step}: wrote {len(result.outputs)} file(s) in {dataset}, {len(result.warnings)} warning(s)")
    return True


# The step commands: each option that sets a parameter has its help written from the parameter's
# declaration (cli_options.step_command; no default is repeated here), and --config FILE.

@app.command("filter", cls=step_command("filter"))
def filter_cmd(
    dataset: Path = typer.Argument(..., help="Dataset folder written by 'sitstand ingest'."),
    preset: str = typer.Option("default", "--preset", help="'default' (the parameters' defaults) or 'paper' (the paper's exact chain: no EMG envelope; options and --config apply over it)."),
    envelope_hz: Optional[str] = typer.Option(None, "--envelope-hz"),
    emg_highpass_hz: Optional[str] = typer.Option(None, "--emg-highpass-hz"),
    emg_lowpass_hz: Optional[str] = typer.Option(None, "--emg-lowpass-hz"),
    emg_order: Optional[int] = typer.Option(None, "--emg-order"),
    marker_cutoff_hz: Optional[float] = typer.Option(None, "--marker-cutoff-hz"),
    max_gap_s: Optional[float] = typer.Option(None, "--max-gap-s"),
    force_cutoff_hz: Optional[float] = typer.Option(None, "--force-cutoff-hz"),
    envelope_order: Optional[int] = typer.Option(None, "--envelope-order"),
    marker_order: Optional[int] = typer.Option(None, "--marker-order"),
    force_order: Optional[int] = typer.Option(None, "--force-order"),
    correct_cutoff: Optional[bool] = typer.Option(None, "--correct-cutoff/--no-correct-cutoff"),
    config: Optional[Path] = config_option("filter"),
    force: bool = typer.Option(False, "--force", help="Redo even when inputs and parameters are unchanged."),
) -> None:
    """Filter EMG (band-pass, rectify, envelope, MVC), markers (gaps, low-pass) and force (SPEC §2)."""
    from .steps import FilterParams, run_filter

    params = step_params(_call(FilterParams.preset, preset), config, "filter", given(FilterParams, dict(
        emg_envelope_hz=envelope_hz, emg_highpass_hz=emg_highpass_hz,
        emg_lowpass_hz=emg_lowpass_hz, emg_order=emg_order, marker_cutoff_hz=marker_cutoff_hz,
        max_gap_s=max_gap_s, force_cutoff_hz=force_cutoff_hz, correct_cutoff=correct_cutoff,
        emg_envelope_order=envelope_order, marker_order=marker_order, force_order=force_order)))
    result = _call(run_filter, dataset, params, force=force)
    if _done(result, dataset):
        sources = sorted(set(result.summary.get("mvc_source", {}).values()))
        out.print(f"EMG normalised by MVC from: {', '.join(sources) or 'n/a'}; envelope: "
                  f"{'none (paper)' if params.emg_envelope_hz is None else f'{params.emg_envelope_hz:g} Hz'}")


@app.command("segment-phases", cls=step_command("segment-phases"))
def segment_phases(
    dataset: Path = typer.Argument(..., help="Dataset folder (after 'sitstand filter')."),
    p1_m_s: Optional[float] = typer.Option(None, "--p1"),
    p2_n: Optional[float] = typer.Option(None, "--p2"),
    p4_m_s: Optional[float] = typer.Option(None, "--p4"),
    window_s: Optional[float] = typer.Option(None, "--window-s"),
    window_before_s: Optional[float] = typer.Option(None, "--window-before-s"),
    window_after_s: Optional[float] = typer.Option(None, "--window-after-s"),
    min_loaded_s: Optional[float] = typer.Option(None, "--min-loaded-s"),
    min_load_n: Optional[float] = typer.Option(None, "--min-load-n"),
    fine_rate_hz: Optional[float] = typer.Option(None, "--fine-rate-hz"),
    synergy_points: Optional[int] = typer.Option(None, "--synergy-points"),
    tare: Optional[str] = typer.Option(None, "--tare"),
    angles: Optional[str] = typer.Option(None, "--angles"),
    chain_lengths: Optional[str] = typer.Option(None, "--chain-lengths"),
    angle_lowpass_hz: Optional[str] = typer.Option(None, "--angle-lowpass-hz"),
    seat_off_source: Optional[str] = typer.Option(None, "--seat-off-source"),
    anatomical_zero: Optional[str] = typer.Option(None, "--anatomical-zero"),
    cycles: Optional[str] = typer.Option(None, "--cycles"),
    config: Optional[Path] = config_option("segment-phases"),
    force: bool = typer.Option(False, "--force", help="Redo even when inputs and parameters are unchanged."),
) -> None:
    """Find every sit-to-stand, its seat-off and four phase starts, and cut the windows (SPEC §4)."""
    from .steps import PhaseParams, run_segment_phases
    from .textformat import format_newtons

    params = step_params(PhaseParams(), config, "segment-phases", given(PhaseParams, dict(
        p1_m_s=p1_m_s, p2_n=p2_n, p4_m_s=p4_m_s, window_s=window_s, window_before_s=window_before_s,
        window_after_s=window_after_s, min_loaded_s=min_loaded_s, tare=tare, min_load_n=min_load_n,
        fine_rate_hz=fine_rate_hz, synergy_points=synergy_points, angles=angles, chain_lengths=chain_lengths,
        angle_lowpass_hz=angle_lowpass_hz, seat_off_source=seat_off_source, anatomical_zero=anatomical_zero,
        cycles=cycles)))
    result = _call(run_segment_phases, dataset, params, force=force)
    if not _done(result, dataset):
        return
    s = result.summary
    table = Table(title=f"{s['n']} repetitions ({s['n_dropped']} dropped) — paper: {s['paper_n']}")
    for col in ("phase start (window time)", "this subject", "paper"):
        table.add_column(col)
    for k in (1, 2, 3, 4):
        p = s[f"phase{k}_s"]
        mine = ("missing" if not p["n"] else f"{p['mean']:.2f} s (n=1)" if p["n"] == 1
                else f"{p['mean']:.2f} ± {p['sd']:.2f} s (n={p['n']})")
        paper = f"{p['paper_mean']:.2f}" + (f" ± {p['paper_sd']:.2f}" if p["paper_sd"] is not None else "") + " s"
        table.add_row(f"phase {k}", mine, paper)
    out.print(table)
    levels = ", ".join(f"{escape(n)} {format_newtons(v)}" for n, v in s.get("tare_level", {}).items())
    if levels:
        out.print(f"seat tare ({s.get('tare', 'auto')}): unloaded level subtracted: {levels}")
    for n, why in s.get("recordings_left_out", {}).items():
        out.print(f"[yellow]left out[/] {escape(n)}: {escape(why)}")
    for d in s.get("dropped", []):
        at = f" (seat-off {d['seat_off_s']:.3f} s)" if math.isfinite(d["seat_off_s"]) else ""
        out.print(f"[yellow]dropped[/] {escape(d['recording'])} repetition {d['repetition']}{at}: {escape(d['reason'])}")
    src = ", ".join(f"{escape(n)} {escape(str(v.get('source')))}" for n, v in s.get("seat_off_source", {}).items())
    if src:
        out.print(f"seat-off from: {src}")
    cyc = {n: v for n, v in s.get("cycles", {}).items() if v != "seat"}
    if cyc:
        out.print(f"cycles (time-normalised onto {s.get('window_duration_s', 0):.3f} s): "
                  + ", ".join(f"{escape(n)} {escape(v)}" for n, v in cyc.items()))
    az = s.get("anatomical_zero")
    if az:
        offs = ", ".join(f"{j} {v:+.1f}°" for j, v in az["offsets_deg"].items() if v is not None)
        out.print(f"anatomical zero ({escape(az['source'])}): offsets subtracted from θ: {offs}")


@app.command("extract-synergies", cls=step_command("extract-synergies"))
def extract_synergies(
    dataset: Optional[Path] = typer.Argument(None, help="Dataset folder (after 'segment-phases', or 'invdyn' with --source invdyn)."),
    source: Optional[str] = typer.Option(None, "--source"),
    table: Optional[Path] = typer.Option(None, "--table", help="Factorise an activation table instead (CSV or Parquet: one column per muscle, optional repetition and time columns)."),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Output folder for --table."),
    measure: Optional[str] = typer.Option(None, "--measure"),
    threshold: Optional[float] = typer.Option(None, "--threshold"),
    rule: Optional[str] = typer.Option(None, "--rule"),
    n_max: Optional[str] = typer.Option(None, "--n-max"),
    restarts: Optional[int] = typer.Option(None, "--restarts"),
    seed: Optional[int] = typer.Option(None, "--seed"),
    clip_negative: Optional[bool] = typer.Option(None, "--clip-negative/--no-clip-negative"),
    weighting: Optional[str] = typer.Option(None, "--weighting"),
    config: Optional[Path] = config_option("extract-synergies"),
    force: bool = typer.Option(False, "--force", help="Redo even when inputs and parameters are unchanged."),
) -> None:
    """Muscle synergies by NMF, the count chosen by R² + ANOVA + Tukey-Kramer, matched across repetitions (SPEC §5)."""
    from .steps import SynergyParams, run_extract_synergies, run_synergies_table

    params = step_params(SynergyParams(), config, "extract-synergies", given(SynergyParams, dict(
        source=source, measure=measure, threshold=threshold, rule=rule, n_max=n_max, restarts=restarts,
        seed=seed, clip_negative=clip_negative, weighting=weighting)))
    if table is not None:
        if out_dir is None:
            _error("--table needs --out: the folder to write the synergies into")
        if source is not None or dataset is not None:
            _error("--table factorises the given table: give neither DATASET_DIR nor --source with it")
        result = _call(run_synergies_table, table, out_dir, params)
        where = out_dir
    else:
        if dataset is None:
            _error("give a DATASET_DIR, or --table FILE --out DIR")
        result = _call(run_extract_synergies, dataset, params, force=force)
        where = dataset
    if not _done(result, where):
        return
    s = result.summary
    out.print(f"chosen number of synergies: [bold]{s['n']}[/] ({s['rule']} rule on {s['measure']}) — {escape(s['reason'])}")
    table_out = Table(title="synergies (mean over repetitions)")
    for col in ("synergy", "dominant muscles", "mean cosine similarity to reference"):
        table_out.add_column(col)
    for j, (muscles, sim) in enumerate(zip(s["dominant_muscles"], s["mean_similarity"]), start=1):
        table_out.add_row(str(j), escape(", ".join(muscles)), f"{sim:.3f}")
    out.print(table_out)


@app.command(cls=step_command("invdyn"))
def invdyn(
    dataset: Path = typer.Argument(..., help="Dataset folder (after 'segment-phases')."),
    per_repetition: Optional[bool] = typer.Option(None, "--per-repetition/--average"),
    segments: Optional[str] = typer.Option(None, "--segments"),
    muscles: Optional[Path] = typer.Option(None, "--muscles"),
    viscosity: Optional[float] = typer.Option(None, "--viscosity"),
    reserve_weight: Optional[str] = typer.Option(None, "--reserve-weight"),
    free_muscle_weight: Optional[float] = typer.Option(None, "--free-muscle-weight"),
    config: Optional[Path] = config_option("invdyn"),
    force: bool = typer.Option(False, "--force", help="Redo even when inputs and parameters are unchanged."),
) -> None:
    """Joint torques from markers and seat force, and the muscle activations that produce them (SPEC §8)."""
    from .steps import InvdynParams, run_invdyn

    params = step_params(InvdynParams(), config, "invdyn", given(InvdynParams, dict(
        per_repetition=per_repetition, segments=segments, muscles=muscles, viscosity_nms_per_rad=viscosity,
        reserve_weight=reserve_weight, free_muscle_weight=free_muscle_weight)))
    result = _call(run_invdyn, dataset, params, force=force)
    if not _done(result, dataset):
        return
    s = result.summary["average"]
    joints = ("ankle", "knee", "hip", "lumbar")
    table = Table(title="inverse dynamics of the repetitions' average")
    for col in ("joint", "peak torque N·m", "reserve: samples", "reserve: peak N·m", "at s", "reserve: RMS N·m"):
        table.add_column(col)
    for j in joints:
        table.add_row(j, f"{s['peak_torque_nm'][j]:.1f}", str(s["reserve"]["samples_per_joint"][j]),
                      f"{s['reserve']['peak_nm'][j]:.2f}", f"{s['reserve']['peak_time_s'][j]:.3f}",
                      f"{s['reserve']['rms_nm'][j]:.2f}")
    out.print(table)
    emap = result.summary.get("emg_model_map") or {}
    if emap.get("free"):
        out.print(f"muscles without EMG, free in the QP (cost weight {emap['free_muscle_weight']:g}): "
                  f"{escape(', '.join(emap['free']))}; EMG feeding the others: "
                  + escape("; ".join(f"{m} ← {' + '.join(v)}" for m, v in emap.get("feeds", {}).items())))
    check = s.get("foot_force_check")
    if check:
        rms, peak = check["rms_n"], check["peak_n"]
        share, pshare = check["rms_share_of_body_weight"], check["peak_share_of_body_weight"]
        out.print(f"foot force vs predicted ankle reaction: RMS Fx {rms['Fx']:.1f} N ({share['Fx']:.1%} BW), "
                  f"Fz {rms['Fz']:.1f} N ({share['Fz']:.1%} BW); peak Fx {peak['Fx']:.1f} N ({pshare['Fx']:.1%} BW), "
                  f"Fz {peak['Fz']:.1f} N ({pshare['Fz']:.1%} BW)")
    per = result.summary.get("per_repetition")
    if per:
        table = Table(title="every repetition")
        for col in ("repetition", "samples skipped", "reserve samples (ankle/knee/hip/lumbar)", "largest reserve N·m",
                    "foot force RMS, share of BW (Fx/Fz)", "m' − m RMS"):
            table.add_column(col)
        for rid, r in per.items():
            worst = r["reserve_worst_joint"]
            ff = r.get("foot_force_rms_share_of_body_weight")
            table.add_row(rid, str(r["samples_skipped"]), " / ".join(str(r["reserve_samples"][j]) for j in joints),
                          f"{r['reserve_peak_nm'][worst]:.1f} ({worst}, {r['reserve_peak_time_s'][worst]:.3f} s)"
                          if r["reserve_peak_nm"][worst] > 0 else "0",
                          f"{ff['Fx']:.1%} / {ff['Fz']:.1%}" if ff else "–", f"{r['tracking_rmse_mean']:.3f}")
        out.print(table)
    if result.summary.get("repetitions_left_out"):
        out.print(f"repetitions left out (no usable samples): {result.summary['repetitions_left_out']}")
        for rid, why in result.summary.get("repetitions_left_out_reasons", {}).items():
            out.print(f"  repetition {rid}: {escape(why)}")


@app.command(cls=step_command("simulate"))
def simulate(
    dataset: Path = typer.Argument(..., help="Dataset folder (after 'invdyn' and 'extract-synergies --source invdyn')."),
    preset: Optional[str] = typer.Option(None, "--preset"),
    gains: Optional[str] = typer.Option(None, "--gains"),
    gain_structure: Optional[str] = typer.Option(None, "--gain-structure"),
    synergy_weighting: Optional[str] = typer.Option(None, "--synergy-weighting"),
    chair_height_m: Optional[str] = typer.Option(None, "--chair-height-m"),
    delay_s: Optional[float] = typer.Option(None, "--delay-s"),
    dt_s: Optional[float] = typer.Option(None, "--dt-s"),
    viscosity: Optional[str] = typer.Option(None, "--viscosity"),
    kp_scale: Optional[float] = typer.Option(None, "--kp-scale"),
    kd_scale: Optional[float] = typer.Option(None, "--kd-scale"),
    synergy_scale: Optional[float] = typer.Option(None, "--synergy-scale"),
    drop_synergy: list[int] = typer.Option([], "--drop-synergy"),
    activation_source: Optional[str] = typer.Option(None, "--activation-source"),
    synergies: Optional[str] = typer.Option(None, "--synergies"),
    pos_mode: Optional[str] = typer.Option(None, "--pos-mode"),
    sweep: list[str] = typer.Option([], "--sweep"),
    muscles: Optional[Path] = typer.Option(None, "--muscles"),
    config: Optional[Path] = config_option("simulate"),
    force: bool = typer.Option(False, "--force", help="Redo even when inputs and parameters are unchanged."),
) -> None:
    """Forward simulation of standing up driven by the synergies, with a delayed PID and the chair (SPEC §9)."""
    from .steps import SimulateParams, run_simulate

    params = step_params(SimulateParams(), config, "simulate", given(SimulateParams, dict(
        drop_synergies=drop_synergy, sweep=sweep, preset=preset, gains=gains, gain_structure=gain_structure,
        synergy_weighting=synergy_weighting, chair_height_m=chair_height_m, delay_s=delay_s, dt_s=dt_s,
        viscosity_nms_per_rad=viscosity, kp_scale=kp_scale, kd_scale=kd_scale, synergy_scale=synergy_scale,
        activation_source=activation_source, synergy_source=synergies, pos_mode=pos_mode, muscles=muscles)))
    result = _call(run_simulate, dataset, params, force=force)
    if not _done(result, dataset):
        return
    s = result.summary
    table = Table(title="simulation against the measured average")
    for col in ("", "stood up", "RMS error ankle/knee/hip/lumbar (deg)", "posture-controller share", "muscle share"):
        table.add_column(col)
    runs = [("as configured", s["configured"]), ("all synergies off", s["all_synergies_off"])]
    runs += [(r["label"], r) for r in s.get("robustness") or []]
    if s.get("paper_preset"):
        runs.append(("paper preset", s["paper_preset"]))
    for label, r in runs:
        rms = " / ".join(f"{v:.1f}" for v in r["errors"]["theta_rms_deg"].values())
        verdict = "yes" if r["stood_up"]["verdict"] else f"no ({r['stood_up']['reason']})"
        table.add_row(label, escape(verdict), rms, f"{r['torque_shares']['all']['posture']:.0%}",
                      f"{r['torque_shares']['all']['muscle']:.0%}")
    out.print(table)
    d = s.get("design")
    if d:
        g = s["gains"]["table"]
        if s["gains"].get("matrices"):  # full structure: the diagonals (the matrices are in the summary)
            g = [[row[k] for k, row in enumerate(s["gains"]["matrices"][m])] for m in ("Kq", "Kq", "Kq", "Kdq")]
        out.print(f"designed gains ({escape(s['gains']['pos_mode'])} mode, {escape(s['gains'].get('structure', ''))}): "
                  f"Kp^q {' / '.join(f'{v:.0f}' for v in g[0])} N·m/rad, "
                  f"Kp^q̇ {' / '.join(f'{v:.1f}' for v in g[3])} N·m·s/rad; worst rightmost root {d['worst_root_per_s']:+.2f} 1/s "
                  f"at t = {d['worst_time_s']:.2f} s ({d['elapsed_s']:.1f} s)")
        half = len(d["roots_per_s"]) // 2
        out.print("roots along the rise (t s: 1/s, muscles at m' | at the synergy drive): " + ", ".join(
            f"{t:.2f}: {a:+.2f} | {b:+.2f}" for t, a, b in zip(d["posture_time_s"][:half], d["roots_per_s"][:half], d["roots_per_s"][half:])))
    if "sweep" in s:
        out.print(f"sweep: {s['sweep']['stood_up']} of {s['sweep']['conditions']} conditions stand up (simulate/sweep.parquet)")


@app.command()
def synth(
    out_dir: Path = typer.Option(..., "--out", "-o", help="Subject folder to create (must be new or empty)."),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same files."),
    recordings: Optional[int] = typer.Option(None, "--recordings", help="Number of recordings (default 2; --layout opencap: 1)."),
    repetitions: int = typer.Option(5, "--repetitions", help="Sit-to-stand repetitions per recording."),
    duration_s: Optional[float] = typer.Option(None, "--duration-s", help="Length of each recording, s."),
    body_mass_kg: Optional[float] = typer.Option(None, "--body-mass-kg", help="Body mass, kg."),
    height_m: Optional[float] = typer.Option(None, "--height-m", help="Body height, m."),
    sex: Optional[str] = typer.Option(None, "--sex", help="'male' or 'female' (de Leva segments; default male)."),
    n_synergies: Optional[int] = typer.Option(None, "--synergies", help="Number of planted synergies, 1-4 (default 4)."),
    muscles: Optional[Path] = typer.Option(None, "--muscles", help="Muscle parameter file for the plausibility check (default: the packaged one)."),
    allow_implausible: bool = typer.Option(False, "--allow-implausible", help="Write the subject even if the muscles cannot produce its motion (a warning instead of an error)."),
    cohort: Optional[str] = typer.Option(None, "--cohort", help="Write a cohort instead of one subject: 'planted' (two groups, control and test; the test group's momentum-transfer phase 20 % longer, 10° more trunk flexion, the 4th synergy missing in 30 % of its subjects) or 'null' (no effect); --per-group subjects each, --recordings (default 1) × --repetitions (--repetitions 2 keeps the chain short). docs/synth.md."),
    per_group: int = typer.Option(10, "--per-group", help="Subjects per group of --cohort."),
    layout: str = typer.Option("lab", "--layout", help="'lab' (subject.toml, C3D recordings of several sit-to-stands with a seat and a foot force, force CSV; default), 'opencap' (an OpenCap session: TRC, GRF and IK .mot, sessionMetadata.yaml; no EMG, no seat sensor; then `sitstand init`), 'trials' (one C3D clip per rise, starting already rising, with Seating/Standing events and a foot force; --repetitions clips) 'emg-only' (one raw-EMG CSV per rise, 2 kHz, 8 muscles × 2 legs, no markers or force; --recordings files; then `sitstand init`) or 'chair' (a sensorised chair's feet plate: one CSV of the feet's vertical force in raw volts per recording, --repetitions rises each, no markers or EMG; then `sitstand init`). docs/synth.md."),
) -> None:
    """Write a synthetic subject folder whose every hidden quantity is known (ground truth included)."""
    from .synth import make_subject, make_trials_subject

    if cohort is not None:
        from .synth import make_cohort

        if layout != "lab" or any(v is not None for v in (duration_s, body_mass_kg, height_m, sex, n_synergies, muscles)):
            _error("--cohort takes --seed, --per-group, --recordings and --repetitions only (the bodies and the "
                   "synergies are drawn per subject; docs/synth.md)")
        plan = _call(make_cohort, out_dir, effect=cohort, per_group=per_group, seed=seed,
                     recordings=1 if recordings is None else recordings,
                     repetitions=repetitions)
        out.print(f"wrote a {escape(cohort)} cohort of {len(plan['subjects'])} subjects in {escape(str(out_dir))} "
                  f"(groups control and test; the plan in cohort.json); then: sitstand run {escape(str(out_dir))} "
                  f"--out OUT --group", soft_wrap=True)
        return

    if layout == "emg-only":
        from .synth import make_emg_only

        eo = _call(make_emg_only, out_dir, seed=seed, recordings=6 if recordings is None else recordings,
                   **_overrides(n_synergies=n_synergies))
        out.print(f"wrote {len(eo.files)} EMG-only file(s) in {escape(str(eo.folder))} (one sit-to-stand each, "
                  f"{len(eo.channels)} channels at 2 kHz); ground truth in {escape(str(eo.truth_json))}; "
                  f"then: sitstand init {escape(str(eo.folder))}/*.csv --out SUBJECT", soft_wrap=True)
        return
    if layout == "chair":
        from .synth import make_chair_subject

        if duration_s is not None or n_synergies is not None or sex is not None or muscles is not None:
            _error("--duration-s, --synergies, --sex and --muscles are not options of --layout chair (forces only)")
        folder = _call(make_chair_subject, out_dir, seed=seed, recordings=1 if recordings is None else recordings,
                       n_rises=repetitions, **_overrides(body_mass_kg=body_mass_kg, height_m=height_m))
        out.print(f"wrote sensorised-chair recordings in {escape(str(folder))} (feet plate only, raw volts: no \\"
                  f"[force.scale]); ground truth in {escape(str(folder / 'truth.json'))}; "
                  f"then: sitstand init {escape(str(folder))}/chair*.csv --out SUBJECT", soft_wrap=True)
        return
    if layout == "opencap":
        from .synth import make_opencap_session

        session = _call(make_opencap_session, out_dir, seed=seed, repetitions=repetitions,
                        allow_implausible=allow_implausible,
                        **_overrides(recordings=recordings, duration_s=duration_s, body_mass_kg=body_mass_kg,
                                     height_m=height_m, sex=sex, n_synergies=n_synergies, muscles=muscles))
        out.print(f"wrote synthetic OpenCap session {escape(str(session.out_dir))}: {escape(session.trc.name)}, "
                  f"{escape(session.grf.name)}, {escape(session.ik.name)}, {escape(session.metadata.name)}; "
                  f"ground truth in {escape(str(session.truth_json))}", soft_wrap=True)
        out.print(f"then: sitstand init {escape(str(session.out_dir))} --out SUBJECT", soft_wrap=True)
        return
    if layout == "trials":
        if duration_s is not None or n_synergies is not None:
            _error("--duration-s and --synergies are not options of --layout trials (clips of 0.9–1.4 s, 4 synergies)")
        result = _call(make_trials_subject, out_dir, seed=seed, clips=repetitions, allow_implausible=allow_implausible,
                       **_overrides(body_mass_kg=body_mass_kg, height_m=height_m, sex=sex, muscles=muscles))
    elif layout == "lab":
        result = _call(make_subject, out_dir, seed=seed, recordings=2 if recordings is None else recordings,
                       repetitions=repetitions, allow_implausible=allow_implausible,
                       **_overrides(duration_s=duration_s, body_mass_kg=body_mass_kg, height_m=height_m,
                                    sex=sex, n_synergies=n_synergies, muscles=muscles))
    else:
        _error(f"invalid value {layout!r} for --layout: expected 'lab', 'opencap', 'trials', 'emg-only' or 'chair'")
    out.print(f"wrote synthetic subject {escape(str(result.subject_file))} ({len(result.recordings)} recording(s)); "
              f"ground truth in {escape(str(result.truth_json))}")


@app.command()
def report(
    dataset: Path = typer.Argument(..., help="Dataset folder (after any of the steps)."),
    out_html: Optional[Path] = typer.Option(None, "--out", "-o", help="HTML file to write (default: DATASET/report/report.html); figures and summary.json go beside it."),
    force: bool = typer.Option(False, "--force", help="Redo even when nothing changed."),
    config: Optional[Path] = config_option(None),
) -> None:
    """The paper's figures and tables as a self-contained HTML page, with provenance and every warning (SPEC §10)."""
    from .steps import run_report

    check_config(config)
    result = _call(run_report, dataset, out_html, force=force)
    if result.status == "up to date":
        out.print(f"report: up to date: {escape(result.outputs[0])}")
    else:
        out.print(f"report written: {escape(result.outputs[0])}")


@app.command()
def export(
    dataset: Path = typer.Argument(..., help="Dataset folder (after 'segment-phases'; torques and activations after 'invdyn')."),
    fmt: str = typer.Option("opensim", "--format", help="Output format: 'opensim' (.mot joint angles, .sto joint torques and activations)."),
    force: bool = typer.Option(False, "--force", help="Redo even when the inputs are unchanged."),
) -> None:
    """Write the results in another program's formats, into DATASET/export/FORMAT/ (docs/dataset_layout.md)."""
    from .export import export_dataset

    result = _call(export_dataset, dataset, fmt, force=force)
    if result.status == "up to date":
        out.print(f"{result.step}: up to date (inputs unchanged); nothing to do — use --force to redo")
        return
    out.print(f"{result.step}: wrote {result.summary['files']} file(s) in {escape(str(dataset / result.summary['folder']))} "
              f"(series: {escape(', '.join(result.summary['series']))}), {len(result.warnings)} warning(s)")


@app.command()
def run(
    subjects: list[Path] = typer.Argument(..., help="Subject folders, or folders of subject folders (a batch)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Folder for the datasets (one sub-folder per subject)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Cores to use (default: all): subjects run in up to that many processes, spare cores become threads inside a subject. Not used with --scheduler."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Run the subjects on a Dask distributed cluster at this address (tcp://host:port)."),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML file with \\[filter], \\[segment-phases], \\[invdyn], \\[extract-synergies], \\[simulate] tables (and \\[group], for --group)."),
    no_report: bool = typer.Option(False, "--no-report", help="Skip the HTML report."),
    force: bool = typer.Option(False, "--force", help="Redo every step."),
    allow_implausible: bool = typer.Option(False, "--allow-implausible", help="Accept body masses, heights or chair heights outside the human range (a warning instead of an error)."),
    group: bool = typer.Option(False, "--group", help="Then the cohort analysis of every dataset in --out by the subjects' 'group' attribute, into OUT/group (sitstand group; docs/group.md)."),
) -> None:
    """The whole chain for one subject or a batch; unchanged steps are skipped."""
    import time as _time

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from .chain import STEPS, ChainOptions, find_subjects, run_batch

    if workers is not None and workers < 1:
        _error(f"invalid value {workers} for --workers: expected 1 or more")
    folders = _call(find_subjects, subjects)
    from .guard import load_config_file

    raw = _call(load_config_file, config) if config is not None else {}
    options = _call(ChainOptions.from_config, raw, str(config))
    options.report = not no_report
    options.force = force
    options.allow_implausible = allow_implausible
    steps_total = len(STEPS) - (1 if no_report else 0)
    started = _time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} steps"),
                  TimeElapsedColumn(), console=err, transient=False) as progress:
        tasks = {f.name: progress.add_task(f"{escape(f.name)}: waiting", total=steps_total) for f in folders}

        def event(subject: str, step: str, status: str, elapsed: float) -> None:
            task = tasks[subject]
            if status == "running":
                progress.update(task, description=f"{escape(subject)}: {step} …")
            else:
                progress.update(task, advance=1 if status != "failed" else 0,
                                description=f"{escape(subject)}: {step} {status} ({elapsed:.1f} s)")

        outcomes = _call(run_batch, folders, out_dir, options, workers=workers, scheduler=scheduler, event=event)
    table = Table(title=f"sitstand run: {len(outcomes)} subject(s) in {_time.perf_counter() - started:.1f} s")
    for col in ("subject", "steps", "repetitions", "N (EMG / m')", "stood up", "result"):
        table.add_column(col)
    for o in outcomes:
        done = sum(v == "done" for v in o.steps.values())
        skipped = sum(v == "up to date" for v in o.steps.values())
        absent = "".join(f"\n[yellow]skipped[/] {escape(st)}: {escape(why)}" for st, why in o.skipped.items())
        r = o.results
        n = " / ".join("–" if r.get(k) is None else str(r[k]) for k in ("n_synergies_emg", "n_synergies_invdyn")) if o.ok else "–"
        stood = {True: "yes", False: "no", None: "–"}[r.get("stood_up")] if o.ok else "–"
        reps = str(r.get("repetitions", "–")) + (f" ({r['repetitions_dropped']} dropped)" if r.get("repetitions_dropped") else "")
        table.add_row(escape(o.subject), f"{done} run, {skipped} up to date" + (f", {len(o.skipped)} skipped" if o.skipped else "")
                      + absent, reps if o.ok else "–",
                      n, stood, "[green]ok[/]" if o.ok else f"[red]failed[/] {escape(o.error.splitlines()[0])}")
    out.print(table)
    for o in outcomes:  # in full: the table's column may be cut to the terminal's width
        for st, why in o.skipped.items():
            out.print(f"skipped: {escape(o.subject)}: {escape(st)}: {escape(why)}", soft_wrap=True)
        for w in o.warnings:
            err.print(f"warning: {escape(o.subject)}: {escape(w)}", soft_wrap=True)
        if not o.ok:
            lines = o.error.splitlines() or ["unknown error"]
            err.print(f"error: {escape(o.subject)}: {escape(lines[0])}", soft_wrap=True)
            if "internal error" in lines[0]:  # a bug: keep the traceback for the report
                err.print(escape("\n".join(lines[1:])), soft_wrap=True)
    failed = [o for o in outcomes if not o.ok]
    for o in outcomes:
        if o.ok and o.steps.get("report") in ("done", "up to date"):
            out.print(f"report: {escape(str(Path(o.dataset) / 'report' / 'report.html'))}")
    if group:
        from .chain import group_after_batch

        _print_group(_call(group_after_batch, out_dir, outcomes, options))
    if failed:
        raise typer.Exit(1)


def _print_group(res: Any) -> None:
    """The summary lines of ``sitstand group`` (and ``run --group``)."""
    subj = res.cohort.subjects
    key = res.design.paired_by or res.design.by
    levels = ", ".join(f"{escape(str(k))} {v}" for k, v in subj[key].astype(str).value_counts().sort_index().items())
    out.print(f"group: {len(subj)} subject(s) by {escape(key)} ({levels}); {len(res.cohort.excluded)} excluded "
              f"in {res.seconds:.1f} s", soft_wrap=True)
    for name, reason in res.cohort.excluded:
        out.print(f"excluded: {escape(name)}: {escape(reason)}", soft_wrap=True)
    sc = res.scalars
    if len(sc):
        hits = sc[(sc["p_t_holm"] < 0.05) | (sc["p_u_holm"] < 0.05)]
        out.print(f"scalars: {len(sc)} comparison(s), {len(hits)} with Holm-corrected p < 0.05"
                  + "".join(f"\n  {escape(r.outcome)}: {escape(r.level_a)} − {escape(r.level_b)} = {r.difference:.4g} "
                            f"(Welch/paired t p_Holm = {r.p_t_holm:.2g}, rank test p_Holm = {r.p_u_holm:.2g}, g = {r.hedges_g:.2f})"
                            for r in hits.itertuples()), soft_wrap=True)
    marked = [r for r in res.spm if r.clusters]
    out.print(f"SPM: {len(res.spm)} curve test(s), {len(marked)} with clusters"
              + "".join(f"\n  {escape(r.curve)}: " + ", ".join(f"{c['start_pct']:.0f}–{c['end_pct']:.0f} % (p = {c['p']:.2g})"
                                                      for c in r.clusters) for r in marked), soft_wrap=True)
    cl = res.clustering
    if cl is not None:
        out.print(f"synergy clusters: k = {cl.k} on {len(cl.muscles)} shared muscles; "
                  + "; ".join(f"{c.index}: {len(c.members)} members, similarity {c.mean_similarity:.2f}"
                              + (f", not in {escape(', '.join(c.missing))}" if c.missing else "") for c in cl.clusters),
                  soft_wrap=True)
    if "report.html" in res.outputs:
        out.print(f"group report: {escape(str((res.out / 'report.html').resolve()))}", soft_wrap=True)


@app.command("group", cls=step_command("group"))
def group_cmd(
    inputs: list[Path] = typer.Argument(..., help="The --out folder of 'sitstand run' (a folder of datasets), or datasets."),
    by: Optional[str] = typer.Option(None, "--by"),
    paired_by: Optional[str] = typer.Option(None, "--paired-by"),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for the tables and the report (default: the first input's group/)."),
    synergy_source: Optional[str] = typer.Option(None, "--synergy-source"),
    clusters: Optional[int] = typer.Option(None, "--clusters"),
    outcomes: Optional[list[str]] = typer.Option(None, "--outcomes"),
    alpha: Optional[float] = typer.Option(None, "--alpha"),
    report: Optional[bool] = typer.Option(None, "--report/--no-report"),
    config: Optional[Path] = config_option("group"),
) -> None:
    """The cohort analysis: tidy tables, synergies across subjects, group statistics and SPM, one group report."""
    from dataclasses import asdict

    from .group import GroupParams, run_group

    target = out_dir if out_dir is not None else Path(inputs[0]) / "group"
    names = [o.strip() for item in outcomes for o in item.split(",") if o.strip()] if outcomes else None
    params = step_params(GroupParams(), config, "group", given(GroupParams, dict(
        by=by, paired_by=paired_by, synergy_source=synergy_source, clusters=clusters, outcomes=names,
        alpha=alpha, report=report)))
    res = _call(run_group, list(inputs), target, **asdict(params))
    _print_group(res)


from . import cli_setup  # noqa: E402,F401  (registers `inspect` and `init`)

if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
