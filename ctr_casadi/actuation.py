"""What lies between a measured robot's commands and its measured tips, beyond its mechanics:
the play (backlash) of the tube rotations and translations, and the tracker sensor's offset
from the tube tip.

**Play.** A measured robot's tubes lag their commanded rotations and translations:
transmission backlash and the friction between the tubes hold a tube until its command has
moved far enough the other way. The classic model is the *play operator* of half-width ``w``
per tube and joint: the effective value ``a`` follows the command ``c`` as

    a_k = c_k - w   if c_k - a_{k-1} > w      (pulled up)
    a_k = c_k + w   if c_k - a_{k-1} < -w     (pulled down)
    a_k = a_{k-1}   otherwise                  (held)

over the time-ordered history of commands (``a_0 = c_0``); rotations are unwrapped first
(a command that crosses +-pi moves on, it does not jump back). The model then is solved at
the effective ``alpha`` and ``beta``. The derivative of ``a_k`` with respect to ``w`` is
carried along the same recursion (exact, no finite differences): -1 or +1 while pulled, the
held value's while held.

**Sensor offset.** The tracker measures the point ``p(L) + R(L) Rz(theta_n(L)) d`` with
``d`` fixed in the innermost tube's own (material) frame at its distal end, the frame its
precurvature vectors are given in (MODEL.md: tube i's material frame is ``R Rz(theta_i)``):
``d_z`` is along the tip tangent (> 0: beyond the tip), ``d_x, d_y`` lateral.

Both are stored in the robot file (`robot_file.py`) as the optional tables
``[actuation]`` (``backlash``, rad, and ``translational_play``, m, one half-width per tube,
outermost first) and ``[sensor]`` (``offset``, m); `ctr validate` applies them. The
side file ``<stem>.actuation.json`` of earlier versions is still read when a robot file has
no ``[actuation]`` table (`actuation_path`, `load_actuation`).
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


def _widths(values, field: str, unit: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a list of numbers >= 0 ({unit}), got {values!r}") \
            from None
    if not all(math.isfinite(v) and v >= 0 for v in out):
        raise InputError(field, f"must be finite numbers >= 0 ({unit}), got {out}")
    return out


@dataclass(frozen=True)
class Backlash:
    """Half-widths of the play of each tube, outermost first: ``alpha`` of the rotations
    (rad), ``beta`` of the translations (m; empty: none)."""

    alpha: tuple[float, ...]
    beta: tuple[float, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "alpha", _widths(self.alpha, "actuation.backlash", "rad"))
        object.__setattr__(self, "beta",
                           _widths(self.beta, "actuation.translational_play", "m"))
        if self.beta and len(self.beta) != len(self.alpha):
            raise InputError("actuation.translational_play",
                             f"needs {len(self.alpha)} values (one per tube, as backlash), "
                             f"got {len(self.beta)}")

    @property
    def is_zero(self) -> bool:
        return not any(self.alpha) and not any(self.beta)

    @property
    def beta_widths(self) -> tuple[float, ...]:
        return self.beta if self.beta else (0.0,) * len(self.alpha)

    def _check(self, data: Dataset):
        if len(self.alpha) != data.n:
            raise InputError("actuation.backlash", f"needs {data.n} values (one per tube), "
                                                   f"got {len(self.alpha)}")

    def effective_alpha(self, data: Dataset) -> tuple[np.ndarray, np.ndarray]:
        """(alpha, d alpha / d width) at the rows of ``data``, (N, n) each, from the play
        operator run over the file's whole history (`Dataset.history_alpha`)."""
        self._check(data)
        return _run(data.history_alpha, data.rows, np.asarray(self.alpha), unwrap=True)

    def effective_beta(self, data: Dataset) -> tuple[np.ndarray, np.ndarray]:
        """(beta, d beta / d width) at the rows of ``data``, (N, n) each, from the play
        operator on the translations over the file's whole history."""
        self._check(data)
        return _run(data.history_beta, data.rows, np.asarray(self.beta_widths), unwrap=False)

    def to_dict(self) -> dict:
        out = {"backlash": list(self.alpha)}
        if any(self.beta):
            out["translational_play"] = list(self.beta)
        return out


def _run(hist, rows, width, unwrap):
    known = np.all(np.isfinite(hist), axis=1)
    if not known[rows].all():
        raise InputError("--data", "the actuation history is incomplete")
    eff, deriv = play(hist[known], width, unwrap=unwrap)
    index = np.cumsum(known) - 1  # file row -> row among the known ones
    return eff[index[rows]], deriv[index[rows]]


def play(commands: np.ndarray, width: np.ndarray, unwrap: bool = True
         ) -> tuple[np.ndarray, np.ndarray]:
    """The play operator on a (K, n) time series (angles unwrapped first when ``unwrap``)
    with per-column half-widths ``width``; returns the effective values and their
    derivative w.r.t. width."""
    c = np.asarray(commands, dtype=float)
    if unwrap:
        c = np.unwrap(c, axis=0)
    width = np.asarray(width, dtype=float)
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


@dataclass(frozen=True)
class Sensor:
    """Offset (m) of the measured point from the tube tip, in the innermost tube's material
    frame at its distal end: (lateral x, lateral y, along the tip tangent)."""

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        value = self.offset
        if not (isinstance(value, (list, tuple, np.ndarray)) and len(value) == 3):
            raise InputError("sensor.offset", f"must be a list of 3 numbers (m), got {value!r}")
        try:
            out = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise InputError("sensor.offset", f"must be 3 numbers (m), got {value!r}") from None
        if not all(math.isfinite(v) for v in out):
            raise InputError("sensor.offset", f"must be finite, got {out}")
        object.__setattr__(self, "offset", out)

    @property
    def is_zero(self) -> bool:
        return not any(self.offset)


def rz(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def drz(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


# ----------------------------------------------------------------------- the old side file

def actuation_path(robot_source: str | Path) -> Path | None:
    """The side file ``<stem>.actuation.json`` of a robot file path or shipped robot name
    (written by earlier versions), if there is one."""
    path = Path(robot_source)
    if path.suffix == ".toml":
        candidate = path.with_name(path.stem + SUFFIX)
        return candidate if candidate.is_file() else None
    entry = resources.files("ctr_casadi.robots").joinpath(f"{robot_source}{SUFFIX}")
    return Path(str(entry)) if entry.is_file() else None


def load_actuation(path: str | Path) -> Backlash:
    """Read a side file ``{"backlash": {"alpha": [...]}}`` (rad per tube)."""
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
