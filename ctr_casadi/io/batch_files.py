"""Batch runs over CSV rows that never lose finished work, and a batch's rows only.

Every input row gets one output row, in order: the input's columns, then the columns the
batch writes (``outputs``; an input column of the same name is replaced: an output cell
is always this run's, empty where it has no value). Each output row is appended with one
write and flushed, so a crash, a kill or Ctrl-C of the process leaves every finished row
in the file; the file is fsync'ed at least once a second and at the end, so even a crash
of the machine loses at most the last second of rows (an fsync per row would cost more
than a warm solve).
``resume=True`` keeps the finished rows of an existing output file (dropping a torn
last line) after checking that they belong to the same input rows and that the output's
record binds it to the same robot, loads and options (`batch_record`), and continues
after them.
A row whose evaluation raises a `CTRError` (bad cell, invalid q, ...) is written with
``converged = False`` and the message in ``error``; so is one that hits an internal
error (``error`` starts with "internal error"; set CTR_DEBUG=1 to stop with the
traceback instead). The batch goes on either way. One batch at a time writes an output
(`batch_record.exclusive`).
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path
from typing import Callable, Iterable

from ..description.errors import CTRError, InputError
from .batch_record import (check_binding, exclusive, read_record, remove_record,
                           write_record)
from .progress import progress

#: Longest time between fsyncs of a batch's output (s).
SYNC_SECONDS = 1.0


def read_rows(path: str | Path, option: str = "--batch") -> tuple[list[str], list[dict]]:
    """Header and rows of a CSV file (values left as strings); errors name ``option``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(option, f"no such file '{path}'")
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if not reader.fieldnames:
                raise InputError(option, f"'{path}' has no header row")
            header = [h.strip() for h in reader.fieldnames]
            _unique(header, path, option, reader.line_num)
            rows = [{k.strip() if k else k: v for k, v in r.items()} for r in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(option, f"cannot read '{path}': {exc}") from None
    return header, rows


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


def _write_atomically(path: Path, text: str):
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_batch(rows: list[dict], out: str | Path, header: list[str], outputs: list[str],
              evaluate: Callable[[dict, object], tuple[dict, object]], *, binding: dict,
              resume: bool = False, desc: str = "batch") -> dict:
    """Evaluate ``rows`` in order, writing each to ``out`` as it goes: the input's
    ``header`` columns, then the ``outputs`` it lacks.

    ``evaluate(row, state) -> (outputs, new_state)`` carries a warm-start state from row
    to row; ``outputs`` holds the values of (some of) the ``outputs`` columns, the others
    are written empty. ``binding`` (JSON-able) is what determines the rows, recorded with
    the output and checked by ``resume=True``. Returns counts over every row of the
    output (``converged``, ``failed``), of which ``skipped`` were kept from a previous run.
    """
    out = Path(out)
    fields = header + [c for c in outputs if c not in header]
    written = set(outputs)
    inputs = [c for c in fields if c not in written]
    out.parent.mkdir(parents=True, exist_ok=True)
    with exclusive(out):
        if resume and out.is_file():
            finished, text, torn = _finished_rows(out, fields, inputs, rows)
            check_binding(read_record(out), binding, out)
            if torn:
                _write_atomically(out, text)
        else:
            finished = []
            remove_record(out)  # a crash before the new record: nothing claims the old rows
            _write_atomically(out, _line(fields, dict(zip(fields, fields))))
        write_record(out, binding)
        done = len(finished)
        ok_before = sum(_converged(r) for r in finished)
        counts = {"rows": len(rows), "skipped": done, "converged": ok_before,
                  "failed": done - ok_before}
        state = None
        synced = time.monotonic()
        with out.open("a", newline="") as fh:
            for row in progress(rows[done:], desc=desc, unit="row", initial=done,
                                total=len(rows), leave=False):
                result, state = _evaluate(evaluate, row, state)
                counts["converged" if _converged(result) else "failed"] += 1
                fh.write(_line(fields, {**{c: row.get(c, "") for c in inputs},
                                        **{c: result.get(c, "") for c in written}}))
                fh.flush()
                if time.monotonic() - synced >= SYNC_SECONDS:
                    os.fsync(fh.fileno())
                    synced = time.monotonic()
            os.fsync(fh.fileno())
    return counts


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


def _converged(row: dict) -> bool:
    return str(row.get("converged")) == "True"


def iter_columns(prefix: str, n: int) -> Iterable[str]:
    return (f"{prefix}_{i}" for i in range(1, n + 1))
