"""Actuation hysteresis: rotational backlash (play) between the commanded and the actual
tube rotations.

A measured robot's tubes lag their commanded rotations: transmission backlash and the
friction between the tubes hold a tube until its command has moved far enough the other
way. The classic model is the *play operator* of half-width ``w_i`` per tube: the
effective rotation ``a`` follows the command ``c`` as

    a_k = c_k - w   if c_k - a_{k-1} > w      (pulled up)
    a_k = c_k + w   if c_k - a_{k-1} < -w     (pulled down)
    a_k = a_{k-1}   otherwise                  (held)

over the time-ordered history of commands (``a_0 = c_0``); angles are unwrapped first
(a command that crosses +-pi moves on, it does not jump back). The model then is solved at
``alpha = a``. The derivative of ``a_k`` with respect to ``w`` is carried along the same
recursion (exact, no finite differences): -1 or +1 while pulled, the held value's while held.

The robot file (``robot_file.py``) has no place for actuation properties yet, so a fitted
backlash is stored next to the robot file as ``<stem>.actuation.json``
(`actuation_path`); `ctr validate` uses it when present (and says so).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .data import Dataset
from .errors import InputError

SUFFIX = ".actuation.json"


@dataclass(frozen=True)
class Backlash:
    """Half-width (rad) of the rotational play of each tube, outermost first."""

    alpha: tuple[float, ...]

    def __post_init__(self):
        values = tuple(float(v) for v in self.alpha)
        if not all(math.isfinite(v) and v >= 0 for v in values):
            raise InputError("backlash.alpha", f"must be finite numbers >= 0 (rad), got {values}")
        object.__setattr__(self, "alpha", values)

    @property
    def is_zero(self) -> bool:
        return not any(self.alpha)

    def effective_alpha(self, data: Dataset) -> tuple[np.ndarray, np.ndarray]:
        """(alpha, d alpha / d width) at the rows of ``data``, (N, n) each, from the play
        operator run over the file's whole history (`Dataset.history_alpha`)."""
        if len(self.alpha) != data.n:
            raise InputError("backlash.alpha", f"needs {data.n} values (one per tube), got "
                                               f"{len(self.alpha)}")
        hist = data.history_alpha
        known = np.all(np.isfinite(hist), axis=1)
        if not known[data.rows].all():
            raise InputError("--data", "the actuation history is incomplete")
        eff, deriv = play(hist[known], np.asarray(self.alpha))
        index = np.cumsum(known) - 1  # file row -> row among the known ones
        return eff[index[data.rows]], deriv[index[data.rows]]

    def to_dict(self) -> dict:
        return {"backlash": {"alpha": list(self.alpha)}}


def play(commands: np.ndarray, width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The play operator on a (K, n) time series of angles (unwrapped first) with per-column
    half-widths ``width``; returns the effective angles and their derivative w.r.t. width."""
    c = np.unwrap(np.asarray(commands, dtype=float), axis=0)
    a = np.empty_like(c)
    d = np.zeros_like(c)
    a[0] = c[0]
    for k in range(1, len(c)):
        a[k], d[k] = a[k - 1], d[k - 1]
        gap = c[k] - a[k - 1]
        up = gap > width
        down = gap < -width
        a[k, up] = c[k, up] - width[up]
        d[k, up] = -1.0
        a[k, down] = c[k, down] + width[down]
        d[k, down] = 1.0
    return a, d


def actuation_path(robot_source: str | Path) -> Path | None:
    """The actuation file belonging to a robot file path or shipped robot name, if any."""
    path = Path(robot_source)
    if path.suffix == ".toml":
        candidate = path.with_name(path.stem + SUFFIX)
        return candidate if candidate.is_file() else None
    entry = resources.files("ctr_casadi.robots").joinpath(f"{robot_source}{SUFFIX}")
    return Path(str(entry)) if entry.is_file() else None


def load_actuation(path: str | Path) -> Backlash:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        values = data["backlash"]["alpha"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(str(path), f"not an actuation file ({{\"backlash\": {{\"alpha\": "
                                    f"[...]}}}}): {exc}") from None
    if not isinstance(values, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise InputError(f"{path}: backlash.alpha", f"must be a list of numbers, got {values!r}")
    return Backlash(tuple(values))


def save_actuation(backlash: Backlash, path: str | Path, comment: str = "") -> None:
    out = {"comment": comment, **backlash.to_dict()} if comment else backlash.to_dict()
    Path(path).write_text(json.dumps(out, indent=2) + "\n")
