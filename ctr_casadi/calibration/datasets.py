"""Measured robot data: readers into one typed `Dataset` (SI units, MODEL.md conventions).

Two formats:

``ha-dupont``
    The whitespace-separated file of Ha & Dupont (``data/ha_dupont/README.md`` in the repository):
    19 columns per row, time stamp (s), ``alpha_1..3`` (rad), ``t_1..3`` (mm),
    tip ``x, y, z`` (mm), the tracker's sensor axes X, Y, Z (9 values). Mapped as
    ``beta_i = (t_i - t_1) / 1000`` m, measured tip in m, measured tip tangent
    ``= -X`` (normalised), and the model tip in the data frame is
    ``p(L) + (0, 0, t_1)``: the base plane moves with the outer tube's translation
    (`Dataset.axial_shift`, m, along the robot's base z axis).

``csv``
    A comma-separated file with a header row naming the columns
    ``alpha_1..alpha_n`` (rad), ``beta_1..beta_n`` (m, <= 0), ``x, y, z`` (m, the
    measured tip in the output frame) and, optionally, ``tx, ty, tz`` (the measured tip
    tangent; normalised on reading). ``n`` is the number of ``alpha_*`` columns; other
    columns (e.g. ``time``) are ignored. Blank lines and lines starting with ``#`` are
    skipped.

Any malformed row (a non-numeric or non-finite value, the wrong number of columns)
raises `InputError` naming the file, its line number and the column.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..description.checks import input_text, integer
from ..description.errors import InputError
from ..description.loads import q_columns

FORMATS = ("ha-dupont", "csv")

#: Column map of the ha-dupont format (README of the data set).
HA_DUPONT_COLUMNS = (
    ["time (s)"] + [f"alpha_{i} (rad)" for i in (1, 2, 3)] + [f"t_{i} (mm)" for i in (1, 2, 3)]
    + [f"{c} (mm)" for c in "xyz"] + [f"sensor {a}{c}" for a in "XYZ" for c in "xyz"])


@dataclass(frozen=True, eq=False)
class Dataset:
    """Configurations with measured tips, in file (time) order. SI units."""

    alpha: np.ndarray
    """(N, n) tube rotations, rad."""
    beta: np.ndarray
    """(N, n) tube translations, m (MODEL.md: <= 0)."""
    tip: np.ndarray
    """(N, 3) measured tip position, m, in the measurement frame."""
    tangent: np.ndarray | None
    """(N, 3) measured unit tip tangent, or None when the file has none."""
    rows: np.ndarray
    """(N,) 0-based index of each configuration among the file's data rows."""
    lines: np.ndarray
    """(N,) 1-based line number of each configuration in the file (for messages)."""
    axial_shift: np.ndarray = field(default=None)
    """(N,) shift (m) of the base plane along the robot's base z axis (ha-dupont: t_1)."""
    source: str = ""
    format: str = "csv"
    history_alpha: np.ndarray = field(default=None, repr=False)
    """(rows of the file, n) alpha of every data row of the file, in time order: the
    actuation history that `rows` index into (hysteresis models need all of it, also when
    this dataset is a subsample)."""
    history_beta: np.ndarray = field(default=None, repr=False)
    """(rows of the file, n) beta of every data row of the file, in time order (as
    ``history_alpha``)."""
    history_time: np.ndarray | None = field(default=None, repr=False)
    """(rows of the file,) time stamp (s) of every data row of the file, or None when the
    file has none."""

    def __post_init__(self):
        if self.axial_shift is None:
            object.__setattr__(self, "axial_shift", np.zeros(len(self.rows)))
        for name, values in (("history_alpha", self.alpha), ("history_beta", self.beta)):
            if getattr(self, name) is None:
                full = np.full((int(self.rows.max()) + 1 if len(self.rows) else 0,
                                values.shape[1]), np.nan)
                full[self.rows] = values
                object.__setattr__(self, name, full)

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def n(self) -> int:
        return self.alpha.shape[1]

    def subset(self, index) -> "Dataset":
        """The configurations ``index`` (an index array, slice or boolean mask), in order."""
        try:
            index = np.arange(len(self))[index]
        except (IndexError, TypeError, ValueError) as exc:
            raise InputError("index", f"must index the {len(self)} configurations (an index "
                                      f"array, slice or boolean mask): {exc}") from None
        return replace(self, alpha=self.alpha[index], beta=self.beta[index], tip=self.tip[index],
                       tangent=None if self.tangent is None else self.tangent[index],
                       rows=self.rows[index], lines=self.lines[index],
                       axial_shift=self.axial_shift[index])

    def every(self, k: int) -> "Dataset":
        """Every ``k``-th configuration (time order kept)."""
        return self.subset(slice(None, None, integer(k, "every")))

    def path(self, max_alpha: float = 0.1, max_beta: float = 2e-3
             ) -> tuple["Dataset", np.ndarray]:
        """``(path, kept)``: these rows with the recorded actuations between consecutive
        ones where rows were skipped (`every`), thinned to steps of at most ``max_alpha``
        (rad) and ``max_beta`` (m): the way the robot went, for a solve that follows it from
        row to row; ``kept`` indexes these rows in it. The added rows have no measured tip
        (NaN) and line 0."""
        known = np.all(np.isfinite(self.history_alpha), axis=1) & \
            np.all(np.isfinite(self.history_beta), axis=1)
        chosen = [int(self.rows[0])] if len(self) else []
        for r0, r1 in zip(self.rows[:-1], self.rows[1:]):
            last = r0
            for j in range(r0 + 1, r1):
                nxt = j + 1
                if not (known[j] and known[nxt]):
                    continue
                if np.max(np.abs(self.history_alpha[nxt] - self.history_alpha[last])) > max_alpha \
                        or np.max(np.abs(self.history_beta[nxt] - self.history_beta[last])) > max_beta:
                    chosen.append(j)
                    last = j
            chosen.append(int(r1))
        rows = np.array(chosen, dtype=int)
        if len(rows) == len(self):
            return self, np.arange(len(self))
        kept = np.searchsorted(rows, self.rows)

        def spread(values, fill, dtype=float):  # these rows' values at ``kept``, ``fill`` between
            out = np.full((len(rows),) + np.shape(values)[1:], fill, dtype=dtype)
            out[kept] = values
            return out
        return replace(self, alpha=self.history_alpha[rows], beta=self.history_beta[rows],
                       tip=spread(self.tip, np.nan),
                       tangent=None if self.tangent is None else spread(self.tangent, np.nan),
                       rows=rows, lines=spread(self.lines, 0, int),
                       axial_shift=spread(self.axial_shift, 0.0)), kept

    def split(self, train_fraction: float = 0.7) -> tuple["Dataset", "Dataset"]:
        """Contiguous time split: the first ``train_fraction`` of the rows, and the rest."""
        if not (isinstance(train_fraction, (int, float)) and 0 < train_fraction < 1):
            raise InputError("train_fraction", f"must be in (0, 1), got {train_fraction!r}")
        cut = int(round(train_fraction * len(self)))
        cut = min(max(cut, 1), len(self) - 1)
        return self.subset(slice(0, cut)), self.subset(slice(cut, None))


def load_dataset(path: str | Path, fmt: str = "csv", *, option: str = "path") -> Dataset:
    """Read measured data in format ``fmt`` ('ha-dupont' or 'csv')."""
    if fmt not in FORMATS:
        raise InputError("fmt", f"unknown format '{fmt}'; allowed: {', '.join(FORMATS)}")
    text = input_text(path, option)
    data = read_ha_dupont(text, str(path)) if fmt == "ha-dupont" else read_csv(text, str(path))
    if len(data) == 0:
        raise InputError(option, f"'{path}' holds no data rows")
    return data


def _cell(value: str, where: str) -> float:
    try:
        out = float(value)
    except ValueError:
        raise InputError(where, f"not a number: {value!r}") from None
    if not math.isfinite(out):
        raise InputError(where, f"must be finite, got {value!r}")
    return out


def _data_lines(text: str) -> list[tuple[int, str]]:
    """(1-based line number, line) of every line that is not blank or a ``#`` comment."""
    return [(k, ln) for k, ln in enumerate(text.splitlines(), start=1)
            if ln.strip() and not ln.lstrip().startswith("#")]


def _unit(vectors: np.ndarray, source: str, lines, columns: str) -> np.ndarray:
    """(N, 3) ``vectors`` normalised; a zero one raises `InputError` naming its line and
    ``columns``."""
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    for k in np.flatnonzero(norm.ravel() == 0):
        raise InputError(f"{source} line {lines[k]} columns {columns}", "zero vector")
    return vectors / norm


def _columns(n: int) -> list[str]:
    """alpha_1..n, beta_1..n, x, y, z: the columns the csv format needs."""
    return q_columns(n) + ["x", "y", "z"]


def read_ha_dupont(text: str, source: str = "<text>") -> Dataset:
    """Parse the ha-dupont format (see the module docstring)."""
    ncol = len(HA_DUPONT_COLUMNS)
    values, lines = [], []
    for number, line in _data_lines(text):
        cells = line.split()
        if len(cells) != ncol:
            raise InputError(f"{source} line {number}",
                             f"expected {ncol} whitespace-separated columns (time, alpha_1..3, "
                             f"t_1..3, x, y, z, sensor X, Y, Z axes), got {len(cells)}")
        values.append([_cell(c, f"{source} line {number} column {j + 1} ({HA_DUPONT_COLUMNS[j]})")
                       for j, c in enumerate(cells)])
        lines.append(number)
    arr = np.array(values, dtype=float).reshape(-1, ncol)
    t = arr[:, 4:7] / 1000.0
    beta = t - t[:, :1]
    sensor_x = _unit(arr[:, 10:13], source, lines, "10-12 (sensor X)")
    return Dataset(alpha=arr[:, 1:4], beta=beta, tip=arr[:, 7:10] / 1000.0,
                   tangent=-sensor_x, rows=np.arange(len(lines)), lines=np.array(lines),
                   axial_shift=t[:, 0].copy(), source=source, format="ha-dupont",
                   history_time=arr[:, 0].copy())


def read_csv(text: str, source: str = "<text>") -> Dataset:
    """Parse the generic CSV format (see the module docstring)."""
    numbered = _data_lines(text)
    if not numbered:
        raise InputError(source, "empty file: needs a header row alpha_1..n, beta_1..n, x, y, z")
    header_line, header_text = numbered[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    n = 0
    while f"alpha_{n + 1}" in header:
        n += 1
    if n == 0:
        raise InputError(f"{source} line {header_line}",
                         "the header names no alpha_1 column (needs alpha_1..n, beta_1..n, "
                         "x, y, z); a Ha & Dupont tracker file (numbers from its first line) "
                         "is read with --format ha-dupont (fmt='ha-dupont' in Python)")
    needed = _columns(n)
    missing = [c for c in needed if c not in header]
    if missing:
        raise InputError(f"{source} line {header_line}", f"missing columns {', '.join(missing)}")
    tangent_cols = ["tx", "ty", "tz"]
    has_tangent = any(c in header for c in tangent_cols)
    if has_tangent and not all(c in header for c in tangent_cols):
        raise InputError(f"{source} line {header_line}", "give all of tx, ty, tz or none")
    wanted = needed + (tangent_cols if has_tangent else []) + \
        (["time"] if "time" in header else [])
    index = {c: header.index(c) for c in wanted}
    values, lines = [], []
    for number, line in numbered[1:]:
        cells = next(csv.reader([line]))
        if len(cells) != len(header):
            raise InputError(f"{source} line {number}",
                             f"expected {len(header)} comma-separated columns (as the header), "
                             f"got {len(cells)}")
        values.append([_cell(cells[index[c]].strip(), f"{source} line {number} column '{c}'")
                       for c in wanted])
        lines.append(number)
    arr = np.array(values, dtype=float).reshape(-1, len(wanted))
    tangent = _unit(arr[:, 2 * n + 3:2 * n + 6], source, lines, "'tx, ty, tz'") \
        if has_tangent else None
    times = arr[:, -1].copy() if "time" in header else None
    return Dataset(alpha=arr[:, :n], beta=arr[:, n:2 * n], tip=arr[:, 2 * n:2 * n + 3],
                   tangent=tangent, rows=np.arange(len(lines)), lines=np.array(lines),
                   source=source, format="csv", history_time=times)


def write_csv(data: Dataset, path: str | Path) -> None:
    """Write ``data`` in the generic CSV format (the model's base frame is not involved)."""
    n = data.n
    header = _columns(n) + (["tx", "ty", "tz"] if data.tangent is not None else []) \
        + (["time"] if data.history_time is not None else [])
    lines = [",".join(header)]
    for k in range(len(data)):
        vals = list(data.alpha[k]) + list(data.beta[k]) + list(data.tip[k])
        if data.tangent is not None:
            vals += list(data.tangent[k])
        if data.history_time is not None:
            vals.append(data.history_time[data.rows[k]])
        lines.append(",".join(f"{v:.12g}" for v in vals))
    Path(path).write_text("\n".join(lines) + "\n")
