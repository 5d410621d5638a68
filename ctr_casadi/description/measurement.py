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

**Delay.** The tracker and the actuators are sampled by different systems: a measured tip
may belong to the robot as it was a little earlier than the commands recorded beside it.
With a delay ``tau`` (s, > 0: the measurement lags), the tip measured at time ``t`` is the
model's at the effective actuation of time ``t - tau``, linearly interpolated in time
between the file's rows (held at the first row's before it; the time stamps come from the
data file). It acts after the play: the play runs over the rows, then its output is read
``tau`` earlier. The derivative with respect to ``tau`` is minus the slope of that
interpolation (exact, no finite differences).

**Sensor offset.** The tracker measures the point ``p(L) + R(L) Rz(theta_n(L)) d`` with
``d`` fixed in the innermost tube's own (material) frame at its distal end, the frame its
precurvature vectors are given in (MODEL.md: tube i's material frame is ``R Rz(theta_i)``):
``d_z`` is along the tip tangent (> 0: beyond the tip), ``d_x, d_y`` lateral.

Both are stored in the robot file (`description.robot_file`) as the optional tables
``[actuation]`` (``backlash``, rad, and ``translational_play``, m, one half-width per tube,
outermost first; ``delay``, s) and ``[sensor]`` (``offset``, m); `ctr validate` applies
them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

# ``data`` below is a measured data set (`calibration.datasets.Dataset`): its time-ordered
# command history (``history_alpha``, ``history_beta``, ``history_time``), the ``rows`` of it
# that were measured, ``n`` and ``source``.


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
    """What the ``[actuation]`` table holds: half-widths of the play of each tube, outermost
    first, ``alpha`` of the rotations (rad), ``beta`` of the translations (m; empty: none),
    and the ``delay`` (s) of the measurement behind the commands (see the module
    docstring)."""

    alpha: tuple[float, ...]
    beta: tuple[float, ...] = ()
    delay: float = 0.0

    def __post_init__(self):
        try:
            delay = float(self.delay)
        except (TypeError, ValueError):
            raise InputError("actuation.delay", f"must be a number (s), got {self.delay!r}") \
                from None
        if not (math.isfinite(delay) and delay >= 0):
            raise InputError("actuation.delay", f"must be a finite number >= 0 (s: the measured "
                                                f"tips lag the commands), got {delay}")
        object.__setattr__(self, "delay", delay)
        object.__setattr__(self, "alpha", _widths(self.alpha, "actuation.backlash", "rad"))
        object.__setattr__(self, "beta",
                           _widths(self.beta, "actuation.translational_play", "m"))
        if self.beta and len(self.beta) != len(self.alpha):
            raise InputError("actuation.translational_play",
                             f"needs {len(self.alpha)} values (one per tube, as backlash), "
                             f"got {len(self.beta)}")

    @property
    def is_zero(self) -> bool:
        return not any(self.alpha) and not any(self.beta) and not self.delay

    @property
    def moves_beta(self) -> bool:
        """Whether the translations the model sees differ from the commanded ones."""
        return bool(any(self.beta) or self.delay)

    @property
    def beta_widths(self) -> tuple[float, ...]:
        return self.beta if self.beta else (0.0,) * len(self.alpha)

    def effective_alpha(self, data, delay_rate: bool = False):
        """(alpha, d alpha / d width, d alpha / d delay) at the rows of ``data``, (N, n)
        each, from the play operator run over the file's whole history
        (`Dataset.history_alpha`), read ``delay`` earlier. The last is None unless the
        delay is non-zero or ``delay_rate``."""
        return self._run(data, data.history_alpha, np.asarray(self.alpha), True, delay_rate)

    def effective_beta(self, data, delay_rate: bool = False):
        """(beta, d beta / d width, d beta / d delay) at the rows of ``data``, (N, n) each,
        from the play operator on the translations over the file's whole history (as
        `effective_alpha`)."""
        return self._run(data, data.history_beta, np.asarray(self.beta_widths), False,
                         delay_rate)

    def to_dict(self) -> dict:
        out = {"backlash": list(self.alpha)}
        if any(self.beta):
            out["translational_play"] = list(self.beta)
        if self.delay:
            out["delay"] = self.delay
        return out

    def _run(self, data, hist, width, unwrap, delay_rate):
        if len(self.alpha) != data.n:
            raise InputError("actuation.backlash", f"needs {data.n} values (one per tube), "
                                                   f"got {len(self.alpha)}")
        known = np.all(np.isfinite(hist), axis=1)
        if not known[data.rows].all():
            raise InputError("data", "the actuation history is incomplete")
        eff, deriv = play(hist[known], width, unwrap=unwrap)
        index = (np.cumsum(known) - 1)[data.rows]  # file row -> row among the known ones
        if not (self.delay or delay_rate):
            return eff[index], deriv[index], None
        times = _times(data, known)
        return _delayed(times, eff, deriv, times[index] - self.delay)


def _times(data, known) -> np.ndarray:
    """The time stamps of the known rows of the file, checked to increase."""
    if data.history_time is None:
        raise InputError("actuation.delay", f"needs the time stamp of every row, and "
                                            f"'{data.source}' has none (csv format: add a "
                                            "'time' column, s), or set the delay to 0")
    times = np.asarray(data.history_time, dtype=float)[known]
    bad = np.flatnonzero(~(np.diff(times) > 0))
    if len(bad):
        k = int(np.flatnonzero(known)[bad[0] + 1])
        raise InputError("actuation.delay", f"needs time stamps that increase from row to row;"
                                            f" '{data.source}' data row {k} is at "
                                            f"{times[bad[0] + 1]:g} s after {times[bad[0]]:g} s")
    return times


def _delayed(times, eff, deriv, query):
    """``eff`` and ``deriv`` (K, n) interpolated linearly in time at ``query`` (N,), held at
    the ends, and d value / d delay = - d value / d t there."""
    if len(times) == 1:
        return eff[[0] * len(query)], deriv[[0] * len(query)], np.zeros((len(query),
                                                                        eff.shape[1]))
    # A query on a row takes the interval before it: d/d delay is the backward slope.
    j = np.clip(np.searchsorted(times, query, side="left") - 1, 0, len(times) - 2)
    dt = times[j + 1] - times[j]
    f = np.clip((query - times[j]) / dt, 0.0, 1.0)[:, None]
    inside = ((query > times[0]) & (query <= times[-1]))[:, None]
    slope = (eff[j + 1] - eff[j]) / dt[:, None]
    return ((1 - f) * eff[j] + f * eff[j + 1], (1 - f) * deriv[j] + f * deriv[j + 1],
            np.where(inside, -slope, 0.0))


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
