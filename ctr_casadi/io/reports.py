"""What a command or a study writes for a reader: JSON of results holding numpy values, and
markdown tables of rows."""

from __future__ import annotations

import json
import math

import numpy as np


def json_text(obj, indent: int = 2) -> str:
    """``obj`` as JSON text: numpy arrays as lists, numpy scalars as numbers, and a value
    that is not finite (the residual of a failed solve, say) as null: JSON has no NaN or
    Infinity."""
    plain = json.loads(json.dumps(obj, default=_plain))
    return json.dumps(_finite(plain), indent=indent, allow_nan=False)


def _plain(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON-able")


def _finite(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_finite(v) for v in o]
    return o


def markdown_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A markdown table of ``rows``; ``columns`` are (key, header, format spec): a cell is
    ``format(value, spec)``, ``str(value)`` with an empty spec, and '-' where the value is
    None or a number that is not finite."""
    lines = ["| " + " | ".join(h for _, h, _ in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        cells = []
        for key, _, spec in columns:
            v = row[key]
            missing = v is None or (isinstance(v, float) and not math.isfinite(v))
            cells.append("-" if missing else format(v, spec) if spec else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
