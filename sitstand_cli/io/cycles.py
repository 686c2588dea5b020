"""Cycle-times files: the cycles of a pre-cut or continuous EMG recording, as events.

A cycle-times file is a small delimited table beside an EMG recording (musclesyneRgies'
``<trial>_cycles.csv``: ``stance_start_s,swing_start_s``, one row per touchdown). Two layouts:

* **starts** (the default): the first column holds the times at which each cycle starts
  (touchdowns, seat-leaving, …); cycle i runs from start i to start i+1, so n rows give n − 1
  cycles. The other columns (lift-offs) are not used.
* **start/end**: a column whose header names an end (``end``, ``stop``, ``offset``) beside a first
  column of starts: each row is one cycle, start → end.

Times are in seconds on the recording's clock (``_ms``, ``(ms)``, ``[ms]`` in a header: ms). Rows
that repeat the previous start (a duplicated touchdown) are dropped with a note; times that go
backwards or are not numbers are an error naming the file and the line.

:func:`cycle_events` returns the events ingest stores with the recording (labels
``cycle_start`` and ``cycle_end``; segment-phases pairs each start with the next end), and
:func:`pair_cycle_files` is how ``init`` finds the recording a cycles file belongs to.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Sequence
from pathlib import Path

from ..errors import SitstandError
from ..recording import Event
from ..textformat import read_text, sniff_delimited

#: The event labels a cycle-times file becomes (segment-phases ``--cycles events:cycle_start,cycle_end``).
CYCLE_START, CYCLE_END = "cycle_start", "cycle_end"
#: File-name endings of a cycle-times file (before the extension), case-blind.
CYCLE_FILE_SUFFIXES = ("_cycles", "-cycles", "_cycle", "_events_times", "_gait_cycles", "_cycletimes")
#: Endings taken off a recording's stem when pairing (``trial_emg.csv`` ↔ ``trial_cycles.csv``).
_RECORDING_SUFFIXES = ("_emg", "-emg", "_raw", "_raw_emg", "")
_END_WORDS = re.compile(r"(end|stop|offset|finish)", re.IGNORECASE)
_MS = re.compile(r"(_ms\b|\(ms\)|\[ms\])", re.IGNORECASE)
_MAX_ROWS = 100_000


def is_cycle_file(path: Path | str) -> bool:
    """Whether the file's name says it is a cycle-times file (``…_cycles.csv``)."""
    p = Path(path)
    return p.suffix.lower() in (".csv", ".tsv", ".txt") and any(
        p.stem.lower().endswith(s) for s in CYCLE_FILE_SUFFIXES)


def _stem_of_cycles(name: str) -> str:
    stem = Path(name).stem
    for s in CYCLE_FILE_SUFFIXES:
        if stem.lower().endswith(s):
            return stem[: -len(s)]
    return stem


def pair_cycle_files(names: Sequence[str]) -> dict[str, str]:
    """Cycle-times file → the recording it belongs to, by stem: ``T01_cycles.csv`` goes with
    ``T01.csv`` or ``T01_emg.csv`` (or ``_raw``). A cycles file with no recording of that stem,
    or with several, is left out (``init`` says so)."""
    pairs: dict[str, str] = {}
    recordings = [n for n in names if not is_cycle_file(n)]
    for n in names:
        if not is_cycle_file(n):
            continue
        base = _stem_of_cycles(n).lower()
        found = [r for r in recordings
                 if any(Path(r).stem.lower() == base + s for s in _RECORDING_SUFFIXES)]
        if len(found) == 1:
            pairs[n] = found[0]
    return pairs


def read_cycles(path: Path) -> list[tuple[float, float]]:
    """The cycles (start s, end s) of a cycle-times file, in time order (see the module doc)."""
    return _read_cycles(Path(path))[0]


def _read_cycles(path: Path) -> tuple[list[tuple[float, float]], int]:
    """The cycles and the number of rows dropped as repeats of the previous row."""
    try:
        text, _ = read_text(path)
    except OSError as exc:
        raise SitstandError(f"{path}: cycle-times file cannot be read ({exc.strerror or exc})") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) < 2:
        raise SitstandError(f"{path}: cycle-times file: expected a header line and at least one row of times")
    if len(lines) > _MAX_ROWS:
        raise SitstandError(f"{path}: cycle-times file has {len(lines) - 1} rows (more than {_MAX_ROWS}): "
                            "is it a signal rather than a list of cycle times?")
    delimiter, decimal = sniff_delimited("\n".join(lines[:50]))
    rows = list(csv.reader(io.StringIO("\n".join(lines)), delimiter=delimiter))
    header = [h.strip() for h in rows[0]]
    if not header or not header[0]:
        raise SitstandError(f"{path}: cycle-times file: the first line must name the columns (e.g. stance_start_s)")
    end_col = next((j for j, h in enumerate(header) if j > 0 and _END_WORDS.search(h)), None)
    cols = [0] if end_col is None else [0, end_col]
    per_s = {j: (1000.0 if _MS.search(header[j]) else 1.0) for j in cols}  # ms → s by division (exact for 1900 ms)
    values: list[list[float]] = []
    for i, row in enumerate(rows[1:], start=2):
        out = []
        for j in cols:
            cell = row[j].strip() if j < len(row) else ""
            try:
                v = float(cell.replace(decimal, ".") if decimal != "." else cell)
            except ValueError:
                raise SitstandError(f"{path}: line {i}, column {header[j]!r}: expected a time in seconds, "
                                    f"found {cell!r}") from None
            if not math.isfinite(v):
                raise SitstandError(f"{path}: line {i}, column {header[j]!r}: expected a finite time, found {cell!r}")
            out.append(v / per_s[j])
        values.append(out)
    if end_col is not None:
        cycles = [(a, b) for a, b in values]
        for i, (a, b) in enumerate(cycles, start=2):
            if not b > a:
                raise SitstandError(f"{path}: line {i}: the cycle ends at {b:g} s, not after its start {a:g} s")
        kept = sorted(set(cycles))
        return kept, len(cycles) - len(kept)
    starts = [v[0] for v in values]
    for i in range(1, len(starts)):
        if starts[i] < starts[i - 1]:
            raise SitstandError(f"{path}: line {i + 2}, column {header[0]!r}: {starts[i]:g} s comes before the "
                                f"previous row's {starts[i - 1]:g} s (expected the cycles' start times in order)")
    unique = [s for k, s in enumerate(starts) if k == 0 or s != starts[k - 1]]
    if len(unique) < 2:
        raise SitstandError(f"{path}: column {header[0]!r} holds {len(unique)} distinct start time(s): a cycle runs "
                            "from one start to the next, so at least two are needed")
    return list(zip(unique[:-1], unique[1:])), len(starts) - len(unique)


def cycle_events(path: Path, source: str) -> tuple[list[Event], list[str]]:
    """The ``cycle_start`` / ``cycle_end`` events of a cycle-times file (``source``: the file as
    named in the outputs) and the notes about it (duplicated rows dropped)."""
    cycles, dups = _read_cycles(Path(path))
    notes = []
    if dups:
        notes.append(f"{source}: {dups} row(s) repeat the previous cycle start: dropped (a cycle of zero length)")
    events: list[Event] = []
    for k, (a, b) in enumerate(cycles, start=1):
        events.append(Event(CYCLE_START, float(a), "", f"cycle {k} start ({source})"))
        events.append(Event(CYCLE_END, float(b), "", f"cycle {k} end ({source})"))
    events.sort(key=lambda e: (e.time_s, e.label != CYCLE_END))  # an end before the next start at the same time
    return events, notes
