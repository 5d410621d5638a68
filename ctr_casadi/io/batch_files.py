"""Batch runs over CSV rows that never lose finished work, and a batch's rows only.

Every input row gets one output row, in order: the input's columns, then the columns the
batch writes (``outputs``; an input column of the same name is replaced: an output cell
is always this run's, empty where it has no value). Each output row is appended with one
write and flushed, so a crash, a kill or Ctrl-C of the process leaves every finished row
in the file; the file is fsync'ed at least once a second and at the end, so even a crash
of the machine loses at most the last second of rows (an fsync per row would cost more
than a warm solve).

One batch at a time writes an output (`batch_record.exclusive`), and the output's record
says what produced it (`batch_record`). ``resume=True`` keeps the finished rows of an
existing output file (dropping a torn last line) after checking that they belong to the
same input rows and the same binding, and continues after them from the state the
uninterrupted batch would have had: the state saved when the batch was interrupted
(Ctrl-C), or else the state of replaying the finished rows (``warm``: each row evaluated
again, not written, and checked against the row on file).

A row whose evaluation raises a `CTRError` (bad cell, invalid q, ...) is written with
``converged = False`` and the message in ``error``; so is one that hits an internal
error (``error`` starts with "internal error"; set CTR_DEBUG=1 to stop with the
traceback instead). The batch goes on either way.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..description.checks import input_text
from ..description.errors import CTRError, InputError
from .batch_record import (check_binding, exclusive, read_record, remove_record,
                           write_atomically, write_record)
from ..backend.progress import progress

#: Longest time between fsyncs of a batch's output (s).
SYNC_SECONDS = 1.0


def read_rows(path: str | Path, option: str = "--batch") -> tuple[list[str], list[dict]]:
    """Header and rows (at least one) of a CSV file (values left as strings); errors
    name ``option``."""
    reader = csv.DictReader(io.StringIO(input_text(path, option), newline=""))
    try:
        if not reader.fieldnames:
            raise InputError(option, f"'{path}' has no header row")
        header = [h.strip() for h in reader.fieldnames]
        _unique(header, path, option, reader.line_num)
        rows = [{k.strip() if k else k: v for k, v in r.items()} for r in reader]
    except csv.Error as exc:
        raise InputError(option, f"cannot read '{path}': {exc}") from None
    if not rows:
        raise InputError(option, f"'{path}' has a header but no rows")
    return header, rows


def read_points(path: str | Path, option: str) -> list[list[float]]:
    """The x, y, z cells (m) of every row of a CSV file (targets, waypoints); errors name
    ``option``, the file, the row and the column."""
    header, rows = read_rows(path, option)
    missing = [c for c in ("x", "y", "z") if c not in header]
    if missing:
        raise InputError(option, f"'{path}' lacks columns {', '.join(missing)} (x,y,z in m)")
    points = []
    for k, row in enumerate(rows, start=1):
        try:
            points.append([number(row, c) for c in ("x", "y", "z")])
        except InputError as exc:
            raise InputError(option, f"'{path}' row {k}, column {exc.field}: "
                                     f"{exc.message}") from None
    return points


def _unique(header: list[str], path: Path, option: str, line: int):
    """Refuse a column named twice (a row would silently keep its last cell)."""
    seen: dict[str, int] = {}
    for k, name in enumerate(header, start=1):
        if name in seen:
            raise InputError(option, f"line {line} of '{path}' names column '{name}' twice "
                                     f"(columns {seen[name]} and {k}): which one is meant? "
                                     "Rename or remove one")
        seen[name] = k


def number(row: dict, key: str, *, default=None) -> float:
    """A float cell of a batch row; `InputError` naming the column otherwise."""
    value = row.get(key)
    if value is None or str(value).strip() == "":
        if default is not None:
            return default
        raise InputError(key, "missing value")
    try:
        out = float(value)
    except ValueError:
        raise InputError(key, f"not a number: {value!r}") from None
    if out != out or out in (float("inf"), float("-inf")):
        raise InputError(key, f"must be finite, got {value!r}")
    return out


def _one_line(value):
    """A cell without line breaks, so that every output row is exactly one line."""
    if isinstance(value, str):
        return " ".join(value.splitlines()) if ("\n" in value or "\r" in value) else value
    return value


def _line(fields: list[str], row: dict) -> str:
    """One CSV line of ``row``'s ``fields`` (missing ones empty)."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_one_line(row.get(k, "")) for k in fields])
    return buf.getvalue()


def _finished_rows(out: Path, fields: list[str], inputs: list[str], rows: list[dict]
                   ) -> tuple[list[dict], str, bool]:
    """Rows already complete in ``out``, the text they make (header included) and whether
    a torn last line follows them (nothing is changed here).

    Every kept row must repeat its input row (the ``inputs`` columns), otherwise ``out``
    belongs to another batch and resuming would mix the two.
    """
    try:
        text = out.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("--resume", f"cannot read '{out}': {exc}") from None
    lines = [ln + "\n" for ln in text.split("\n")[:-1]]  # rows end with \n; cells have none
    if text and not text.endswith("\n"):
        lines.append(text.rsplit("\n", 1)[-1])  # a torn last row
    if not lines or [h.strip() for h in next(csv.reader([lines[0]]))] != fields:
        raise InputError("--resume", f"'{out}' was not written by this batch (its header differs "
                                     f"from {','.join(fields)}); remove it or give another --out")
    keep = [lines[0]]
    for k, ln in enumerate(lines[1:], start=2):
        whole = ln.endswith("\n") and len(next(csv.reader([ln]))) == len(fields)
        if not whole and k < len(lines):  # only the last row can be torn by a crash
            raise InputError("--resume", f"line {k} of '{out}' is damaged ({len(fields)} cells "
                                         "expected); fix or remove it")
        if whole:
            keep.append(ln)
    finished = list(csv.DictReader(io.StringIO("".join(keep))))
    if len(finished) > len(rows):
        raise InputError("--resume", f"'{out}' has {len(finished)} rows but the input has only "
                                     f"{len(rows)}: it was written for another input file")
    for k, (done, row) in enumerate(zip(finished, rows), start=1):
        differ = [c for c in inputs if c in row and _one_line(row[c] or "") != done.get(c)]
        if differ:
            raise InputError("--resume", f"row {k} of '{out}' does not match row {k} of the input "
                                         f"(column {differ[0]}: {done[differ[0]]!r} vs "
                                         f"{row[differ[0]]!r}): it was written for another input")
    return finished, "".join(keep), len(keep) != len(lines)


def write_table(path: str | Path, columns: dict | list[dict], *, fields: list[str] | None = None):
    """Equal-length columns (or rows: dicts, with the columns ``fields``, by default the
    first row's keys) as a CSV file, written atomically: cells as `table_line` writes them."""
    if isinstance(columns, dict):
        fields = list(columns)
        columns = [dict(zip(fields, values)) for values in zip(*columns.values())]
    elif fields is None:
        fields = list(columns[0] if columns else ())
    write_atomically(Path(path), _line(fields, dict(zip(fields, fields)))
                     + "".join(table_line(fields, row) for row in columns))


def table_line(fields: list[str], row: dict) -> str:
    """One CSV line of ``row``'s ``fields``: numbers to 12 significant digits (NaN, None and
    missing cells empty), booleans and text as they are (line breaks folded)."""
    return _line(fields, {k: _cell(row.get(k)) for k in fields})


def _cell(v) -> str:
    if isinstance(v, str):
        return v
    if v is None:
        return ""
    if isinstance(v, bool) or type(v).__name__ in ("bool", "bool_"):  # (numpy's too)
        return str(bool(v))
    return "" if v != v else f"{v:.12g}"


@dataclass(frozen=True)
class WarmStart:
    """How `run_batch` restores the state an evaluation carries from row to row when it
    resumes a batch: the state saved at the interruption (``dump`` makes it JSON-able,
    ``load`` makes it back; either may raise, then the rows are replayed), or the state of
    replaying the finished rows; ``agrees(row_on_file, replayed_row)`` is None when a
    replayed row is the one on file, else what differs."""

    dump: Callable[[object], object]
    load: Callable[[object], object]
    agrees: Callable[[dict, dict], str | None] = lambda done, again: None


#: Largest tip distance (m) between a finished row on file and its replay by ``--resume``
#: (the solver's tolerance, a VM or compiled backend: far below a jump between branches).
REPLAY_TOLERANCE = 1e-7


def tips_agree(columns) -> Callable[[dict, dict], str | None]:
    """`WarmStart.agrees` of rows whose tip position (m) is in the three ``columns``: None
    when a replayed row is the row on file (converged alike, the tips within
    `REPLAY_TOLERANCE`), else how not."""
    def agrees(done: dict, again: dict) -> str | None:
        if str(done.get("converged")) != str(again.get("converged")):
            return f"converged {done.get('converged')} on file, {again.get('converged')} now"
        if str(again.get("converged")) == "True":
            try:
                d = max(abs(float(done[c]) - float(again[c])) for c in columns)
            except (KeyError, ValueError):
                return "its tip on file is not a number"
            if not d <= REPLAY_TOLERANCE:
                return f"a tip {1e3 * d:.4g} mm from the one on file"
        return None
    return agrees


def _evaluate(evaluate, row: dict, state) -> tuple[dict, object]:
    """``evaluate(row, state)``, a failure as a failed row (the state kept)."""
    try:
        return evaluate(row, state)
    except CTRError as exc:
        return {"converged": False, "error": str(exc)}, state
    except Exception as exc:  # an internal error: keep the batch going, say so
        if os.environ.get("CTR_DEBUG"):
            raise
        return {"converged": False, "error": f"internal error: {type(exc).__name__}: {exc}"}, state


def _restore(warm: WarmStart | None, rows, finished, saved, text: str, evaluate, out, desc):
    """The state after the ``finished`` rows: saved at the interruption if it was saved
    right after them, else by replaying them (each checked against the row on file)."""
    if warm is None or not finished or len(finished) == len(rows):  # nothing to continue
        return None
    if isinstance(saved, dict) and saved.get("rows") == len(finished) and \
            saved.get("sha256") == hashlib.sha256(text.encode()).hexdigest():
        try:
            return warm.load(saved.get("state"))
        except Exception:  # noqa: BLE001 - a damaged record: replaying restores the state
            pass
    state = None
    for k, (row, done) in enumerate(progress(list(zip(rows, finished)), desc=f"{desc} (replay)",
                                             unit="row"), start=1):
        again, state = _evaluate(evaluate, row, state)
        differ = warm.agrees(done, again)
        if differ:
            raise InputError("--resume", f"replaying row {k} of '{out}' to restore the warm "
                                         f"start gives another result ({differ}): its rows "
                                         "were not computed as this run computes them; run "
                                         "without --resume to start afresh, or give another "
                                         "--out")
    return state


def run_batch(rows: list[dict], out: str | Path, header: list[str], outputs: list[str],
              evaluate: Callable[[dict, object], tuple[dict, object]], *, binding: dict,
              resume: bool = False, warm: WarmStart | None = None, desc: str = "batch") -> dict:
    """Evaluate ``rows`` in order, writing each to ``out`` as it goes: the input's
    ``header`` columns, then the ``outputs`` it lacks.

    ``evaluate(row, state) -> (outputs, new_state)`` carries a warm-start state from row
    to row; ``outputs`` holds the values of (some of) the ``outputs`` columns, the others
    are written empty. ``binding`` (JSON-able) is what determines the rows, recorded with
    the output and checked by ``resume=True``; ``warm`` says how a resumed batch gets the
    state back (None: it starts from ``state = None``). Returns counts over every row of
    the output (``converged``, ``failed``, and ``unstable``: rows whose ``stable`` column
    is False), of which ``skipped`` were kept from a previous run.
    """
    out = Path(out)
    fields = header + [c for c in outputs if c not in header]
    written = set(outputs)
    inputs = [c for c in fields if c not in written]
    out.parent.mkdir(parents=True, exist_ok=True)
    with exclusive(out):
        saved = None
        if resume and out.is_file():
            finished, text, torn = _finished_rows(out, fields, inputs, rows)
            record = read_record(out)
            check_binding(record, binding, out)
            saved = record.get("interrupted")
            if torn:
                write_atomically(out, text)
        else:
            finished, text = [], _line(fields, dict(zip(fields, fields)))
            remove_record(out)  # a crash before the new record: nothing claims the old rows
            write_atomically(out, text)
        state = _restore(warm, rows, finished, saved, text, evaluate, out, desc)
        write_record(out, binding)
        done = len(finished)
        ok_before = sum(_converged(r) for r in finished)
        counts = {"rows": len(rows), "skipped": done, "converged": ok_before,
                  "failed": done - ok_before, "unstable": sum(_unstable(r) for r in finished)}
        digest = hashlib.sha256(text.encode())
        synced = time.monotonic()
        with out.open("a", newline="") as fh:
            try:
                for row in progress(rows[done:], desc=desc, unit="row", initial=done,
                                    total=len(rows)):
                    result, new_state = _evaluate(evaluate, row, state)
                    counts["converged" if _converged(result) else "failed"] += 1
                    counts["unstable"] += _unstable(result)
                    line = _line(fields, {**{c: row.get(c, "") for c in inputs},
                                          **{c: result.get(c, "") for c in written}})
                    fh.write(line)
                    fh.flush()
                    digest.update(line.encode())
                    done += 1
                    state = new_state
                    if time.monotonic() - synced >= SYNC_SECONDS:
                        os.fsync(fh.fileno())
                        synced = time.monotonic()
            except BaseException:  # Ctrl-C, say: keep the state for --resume
                if warm is not None:
                    _save_state(out, binding, warm, state, done, digest)
                raise
            os.fsync(fh.fileno())
    return counts


def _save_state(out, binding, warm: WarmStart, state, rows: int, digest):
    try:
        write_record(out, binding, {"rows": rows, "sha256": digest.hexdigest(),
                                    "state": warm.dump(state)})
    except Exception:  # noqa: BLE001 - never hide the interruption; a resume replays instead
        pass


def _converged(row: dict) -> bool:
    return str(row.get("converged")) == "True"


def _unstable(row: dict) -> bool:
    return str(row.get("stable")) == "False"

