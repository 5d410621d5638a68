"""Checks of plain arguments, for every layer: whole numbers, real numbers in a range,
flags, types, points (x, y, z) and rows of them, and input files. Each refuses text, booleans
and complex numbers with an `InputError` naming the parameter and the range."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import InputError


def integer(value, name: str, least: int = 1, most: int | None = None) -> int:
    """``value`` as an int in ``[least, most]``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or \
            value < least or (most is not None and value > most):
        bound = f">= {least}" + ("" if most is None else f" and <= {most}")
        raise InputError(name, f"must be an integer {bound}, got {value!r}")
    return int(value)


def real(value, name: str, low: float = -math.inf, high: float = math.inf, *,
         above: bool = False, unit: str = "") -> float:
    """``value`` as a finite float in ``[low, high]`` (``above``: greater than ``low``)."""
    ok = not isinstance(value, (bool, np.bool_)) and \
        isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value) and \
        (value > low if above else value >= low) and value <= high
    if not ok:
        parts = ([f"{'>' if above else '>='} {low:g}"] if low > -math.inf else []) + \
            ([f"<= {high:g}"] if high < math.inf else [])
        bound = " and ".join(parts) if parts else "(finite)"
        raise InputError(name, f"must be a number {bound}{' ' + unit if unit else ''}, got "
                               f"{value!r}")
    return float(value)


def flag(value, name: str) -> bool:
    """``value`` as a bool (text such as 'False' is not one)."""
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(name, f"must be True or False, got {value!r}")
    return bool(value)


def instance(value, kind: type, name: str, hint: str = ""):
    """``value`` if it is a ``kind`` (a `Robot`, `Loads`, ...); ``hint``: how to make one."""
    if not isinstance(value, kind):
        raise InputError(name, f"must be a {kind.__name__}"
                               f"{f' ({hint})' if hint else ''}, got {type(value).__name__}")
    return value


def function(value, name: str):
    """``value`` if it is None or can be called (a callback)."""
    if value is not None and not callable(value):
        raise InputError(name, f"must be a function (or None), got {value!r}")
    return value


def real_array(value, shape: tuple | None = None, *, finite: bool = True):
    """``value`` as a float array (of ``shape``) if it holds real numbers only (no text,
    booleans or complex numbers, not ragged; with ``finite``, finite ones), else None."""
    try:
        arr = np.array(value)
    except (TypeError, ValueError):
        return None
    if arr.dtype.kind not in "iuf" or (shape is not None and arr.shape != shape) or \
            (finite and not np.all(np.isfinite(arr))) or \
            (not isinstance(value, np.ndarray) and _holds_bool(value)):
        return None
    return arr.astype(float)


def _holds_bool(value) -> bool:
    """Whether the (nested) sequence ``value`` holds a boolean, which numpy would take as
    0 or 1 beside numbers (``[0, True, 0]``)."""
    if isinstance(value, (list, tuple)):
        return any(map(_holds_bool, value))
    return isinstance(value, (bool, np.bool_))


def point3(value, name: str) -> np.ndarray:
    """``value`` as three finite real numbers (a target, a direction, a normal)."""
    arr = real_array(value)
    if arr is None or arr.shape not in ((3,), (3, 1), (1, 3)):
        raise InputError(name, f"must be three finite numbers X,Y,Z, got {value!r}")
    return arr.ravel()


def points3(value, name: str) -> np.ndarray:
    """``value`` as rows of three finite real numbers (targets, waypoints; one point may be
    given as a row of its own), at least one."""
    arr = real_array(value)
    if arr is not None and arr.shape == (3,):
        arr = arr[None, :]
    if arr is None or arr.ndim != 2 or arr.shape[1] != 3 or not len(arr):
        raise InputError(name, "needs rows of x,y,z (m), finite numbers, at least one")
    return arr


def input_text(path, name: str, *, instead: str = "") -> str:
    """The text of the input file ``path``: UTF-8 (a spreadsheet's byte-order mark dropped),
    line ends as they are (for a CSV reader). A directory, a missing, unreadable or not UTF-8
    file is an `InputError` naming ``name``; ``instead`` says what else to give."""
    if not isinstance(path, (str, Path)) or not str(path):
        raise InputError(name, f"must be a file's path, got {path!r}")
    path = Path(path)
    if path.is_dir():
        raise InputError(name, f"'{path}' is a directory: name a file")
    if not path.is_file():
        raise InputError(name, f"no such file '{path}'" + (f" ({instead})" if instead else ""))
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            return fh.read()
    except UnicodeDecodeError as exc:
        raise InputError(name, f"'{path}' is not UTF-8 text: {exc.reason} at byte "
                               f"{exc.start}") from None
    except OSError as exc:
        raise InputError(name, f"cannot read '{path}': {exc.strerror or exc}") from None


__all__ = ["flag", "function", "input_text", "instance", "integer", "point3", "points3",
           "real", "real_array"]
