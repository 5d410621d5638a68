"""Batch runs over CSV rows that never lose finished work.

Every input row gets one output row, in order. Each output row is appended with one
write, flushed and fsync'ed, so a crash or Ctrl-C leaves every finished row on disk.
``resume=True`` keeps the finished rows of an existing output file (dropping a torn
last line) and continues after them. A row whose evaluation raises a `CTRError` is
written with ``converged = False`` and the message in ``error``; the batch goes on.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Callable, Iterable

from tqdm import tqdm

from .errors import CTRError, InputError


def read_rows(path: str | Path) -> tuple[list[str], list[dict]]:
    """Header and rows of a CSV file (values left as strings)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("--batch", f"no such file '{path}'")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if not reader.fieldnames:
            raise InputError("--batch", f"'{path}' has no header row")
        header = [h.strip() for h in reader.fieldnames]
        rows = [{k.strip() if k else k: v for k, v in r.items()} for r in reader]
    return header, rows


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


def _line(fields: list[str], row: dict) -> str:
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n").writerow(row)
    return buf.getvalue()


def _finished_rows(out: Path, fields: list[str]) -> int:
    """Rows already complete in ``out``; rewrites it atomically without a torn last line."""
    if not out.is_file():
        return 0
    text = out.read_text()
    lines = text.splitlines(keepends=True)
    if not lines or [h.strip() for h in next(csv.reader([lines[0]]))] != fields:
        raise InputError("--resume", f"'{out}' was not written by this batch (its header differs)")
    keep = [lines[0]] + [ln for ln in lines[1:] if ln.endswith("\n")
                         and len(next(csv.reader([ln]))) == len(fields)]
    if len(keep) != len(lines):
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text("".join(keep))
        os.replace(tmp, out)
    return len(keep) - 1


def run_batch(rows: list[dict], out: str | Path, fields: list[str],
              evaluate: Callable[[dict, object], tuple[dict, object]], *, resume: bool = False,
              desc: str = "batch") -> dict:
    """Evaluate ``rows`` in order, writing ``fields`` of each result to ``out`` as it goes.

    ``evaluate(row, state) -> (output_row, new_state)`` carries a warm-start state from row
    to row. Returns counts of converged and failed rows.
    """
    out = Path(out)
    done = _finished_rows(out, fields) if resume else 0
    if not resume or not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(_line(fields, dict(zip(fields, fields))))
        os.replace(tmp, out)
    counts = {"rows": len(rows), "skipped": done, "converged": 0, "failed": 0}
    state = None
    with out.open("a", newline="") as fh:
        for row in tqdm(rows[done:], desc=desc, unit="row", initial=done, total=len(rows),
                        disable=None, leave=False):
            try:
                result, state = evaluate(row, state)
            except CTRError as exc:
                result = {**row, "converged": False, "error": str(exc)}
            ok = str(result.get("converged")) == "True"
            counts["converged" if ok else "failed"] += 1
            fh.write(_line(fields, result))
            fh.flush()
            os.fsync(fh.fileno())
    return counts


def iter_columns(prefix: str, n: int) -> Iterable[str]:
    return (f"{prefix}_{i}" for i in range(1, n + 1))
