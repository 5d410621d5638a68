"""External loads and actuation, validated, and their flat numeric packing."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .checks import flag, real, real_array
from .errors import InputError
from .robot import Robot


def _vec3(value, name: str) -> tuple[float, float, float]:
    """``value`` as three floats (a sequence or array of three real numbers: not text, not a
    set, whose order is not the components')."""
    arr = real_array(value, (3,), finite=False)
    if arr is None:
        raise InputError(name, f"must be three numbers FX,FY,FZ, got {value!r}")
    out = tuple(arr.tolist())
    if not all(math.isfinite(v) for v in out):
        raise InputError(name, f"must be finite numbers, got {out}")
    return out


@dataclass(frozen=True)
class PointForce:
    """A concentrated force ``force`` (N, base frame) at arc length ``s`` (m, 0 < s < L)."""

    s: float
    force: tuple[float, float, float]

    def __post_init__(self):
        object.__setattr__(self, "s", real(self.s, "point_force.s", 0, above=True, unit="m"))
        object.__setattr__(self, "force", _vec3(self.force, "point_force.force"))


@dataclass(frozen=True)
class Loads:
    """External loads on the robot. All vectors are in the base (world) frame unless
    ``tip_frame`` is set, in which case ``tip_force`` and ``tip_moment`` are given in
    the tip frame ``R_tip = R(L) Rz(theta_n(L))``, the innermost tube's material frame (MODEL.md:
    body-frame loads are R_tip times their body value)."""

    tip_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """N, applied at s = L."""
    tip_moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """N m, applied at s = L."""
    distributed_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """N/m along the whole robot (e.g. its weight), base frame."""
    distributed_moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """N m/m along the whole robot, base frame."""
    point_forces: tuple[PointForce, ...] = field(default_factory=tuple)
    """Concentrated forces at given arc lengths."""
    tip_frame: bool = False
    """Read ``tip_force`` and ``tip_moment`` in the tip frame instead of the base frame."""

    def __post_init__(self):
        object.__setattr__(self, "tip_frame", flag(self.tip_frame, "tip_frame"))
        for name in ("tip_force", "tip_moment", "distributed_force", "distributed_moment"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        try:
            points = tuple(self.point_forces)
        except TypeError:
            raise InputError("point_forces", f"must be a sequence of PointForce, got "
                                             f"{self.point_forces!r}") from None
        for k, p in enumerate(points, start=1):
            if not isinstance(p, PointForce):
                raise InputError(f"point_forces[{k}]", f"must be a PointForce(s, force), got {p!r}")
        object.__setattr__(self, "point_forces", points)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.vector()[:18]) and not any(any(p.force) for p in self.point_forces)

    def vector(self) -> np.ndarray:
        """[F_world, M_world, F_tip_frame, M_tip_frame, f, l, (s_k, P_k) per point force]."""
        if "_vector" not in self.__dict__:  # computed once: the loads are immutable
            object.__setattr__(self, "_vector", self._pack())
        return self._vector.copy()

    def _pack(self) -> np.ndarray:
        zero = (0.0, 0.0, 0.0)
        tip = [zero, zero, self.tip_force, self.tip_moment] if self.tip_frame else \
            [self.tip_force, self.tip_moment, zero, zero]
        parts = [np.ravel(tip), self.distributed_force, self.distributed_moment]
        parts += [np.r_[p.s, p.force] for p in self.point_forces]
        return np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts])

    def toward(self, other: "Loads", t: float) -> "Loads":
        """The loads a fraction ``t`` of the way from these to ``other``, linear in every
        component (the sub-steps of a path); ``other`` itself where the two cannot be mixed
        (another tip frame or other point-force positions)."""
        if other == self or other.tip_frame != self.tip_frame or \
                [p.s for p in other.point_forces] != [p.s for p in self.point_forces]:
            return other
        mix = lambda a, b: tuple((1 - t) * x + t * y for x, y in zip(a, b))  # noqa: E731
        return Loads(mix(self.tip_force, other.tip_force), mix(self.tip_moment, other.tip_moment),
                     mix(self.distributed_force, other.distributed_force),
                     mix(self.distributed_moment, other.distributed_moment),
                     tuple(PointForce(p.s, mix(p.force, q.force))
                           for p, q in zip(self.point_forces, other.point_forces)),
                     self.tip_frame)

    def scaled(self, factor: float) -> "Loads":
        """These loads times ``factor`` (for load continuation)."""
        s = lambda v: tuple(factor * x for x in v)  # noqa: E731
        return Loads(s(self.tip_force), s(self.tip_moment), s(self.distributed_force),
                     s(self.distributed_moment),
                     tuple(PointForce(p.s, s(p.force)) for p in self.point_forces),
                     self.tip_frame)


def q_columns(n: int) -> list[str]:
    """The column names of an actuation of ``n`` tubes (batch files, data sets):
    alpha_1..n, then beta_1..n."""
    return [f"{q}_{i}" for q in ("alpha", "beta") for i in range(1, n + 1)]


#: The largest base rotation (rad): beyond it a float does not hold an angle to the
#: solver's tolerance (1e-10; at 1e20 rad not even to a turn).
MAX_ROTATION = 1e5


def check_actuation(robot: Robot, alpha, beta) -> tuple[np.ndarray, np.ndarray]:
    """Validate q = (alpha, beta) against MODEL.md "Actuation"; returns numpy arrays.
    (Checked on Python floats: a batch row calls this once, numpy reductions on 3 values
    cost more than the checks.)"""
    n = robot.n
    arrays, values = [], []
    for name, value in (("alpha", alpha), ("beta", beta)):
        arr = real_array(value, finite=False)  # (finiteness is said below)
        if arr is None:
            raise InputError(name, f"must be {n} real numbers, got {value!r}")
        arr = arr.ravel()
        if arr.size != n:
            raise InputError(name, f"needs {n} values (one per tube, outermost first), "
                                   f"got {arr.size}")
        vals = arr.tolist()
        if not all(map(math.isfinite, vals)):
            raise InputError(name, f"must be finite, got {vals}")
        arrays.append(arr)
        values.append(vals)
    for i, a in enumerate(values[0], start=1):
        if abs(a) > MAX_ROTATION:
            raise InputError(f"alpha[{i}]", f"|alpha| must be at most {MAX_ROTATION:g} rad (about "
                                            f"{MAX_ROTATION / (2 * math.pi):,.0f} turns; "
                                            f"rotations are in radians), got {a:g}")
    beta_values = values[1]
    for i, b in enumerate(beta_values, start=1):
        if b > 0:
            raise InputError(f"beta[{i}]", f"must be <= 0 (the proximal end of tube {i} lies "
                                           f"behind the base), got {b}")
    lengths = robot.tube_lengths
    ends = [b + length for b, length in zip(beta_values, lengths)]
    for i, d in enumerate(ends, start=1):
        if d <= 0:
            raise InputError(f"beta[{i}]", f"tube {i} is pulled entirely behind the base "
                                           f"(distal end at {d:.6g} m); need beta > {-lengths[i - 1]:.6g}")
    for i in range(1, n):
        if ends[i] < ends[i - 1] - 1e-12:
            raise InputError(f"beta[{i + 1}]",
                             f"distal ends must telescope (inner tubes end at or beyond outer ones): "
                             f"tube {i + 1} ends at {ends[i]:.9g} m, {ends[i - 1] - ends[i]:.3g} m "
                             f"inside tube {i} which ends at {ends[i - 1]:.9g} m")
    return tuple(arrays)


#: Measured actuations may break ``beta <= 0`` or the telescoping of the distal ends by
#: encoder-level amounts; up to this much (m) `project_actuation` moves them onto the
#: feasible set.
ENCODER_TOLERANCE = 5e-4


def project_actuation(robot: Robot, alpha, beta, tolerance: float = ENCODER_TOLERANCE
                      ) -> tuple[np.ndarray, np.ndarray, float]:
    """``(alpha, beta, moved)``: ``beta`` moved onto the feasible set (``beta <= 0``, every
    tube in front of the base, distal ends telescoping: the least change, inner tubes pushed
    out first), ``moved`` the largest change (m; 0 for a feasible ``beta``). A ``beta``
    more than ``tolerance`` away raises the `InputError` of `check_actuation`."""
    try:
        return (*check_actuation(robot, alpha, beta), 0.0)
    except InputError as exc:
        if not exc.field.startswith("beta["):
            raise
        error = exc
    given = np.array(beta, dtype=float).ravel()
    lengths = np.asarray(robot.tube_lengths, dtype=float)
    b = np.clip(given, -lengths + 1e-9, 0.0)
    for i in range(1, robot.n):  # an inner tube that ends inside the outer one: out
        b[i] = min(max(b[i], b[i - 1] + lengths[i - 1] - lengths[i]), 0.0)
    for i in range(robot.n - 2, -1, -1):  # (an inner tube at beta = 0: the outer ones back)
        b[i] = min(b[i], b[i + 1] + lengths[i + 1] - lengths[i])
    moved = float(np.max(np.abs(b - given)))
    if moved > tolerance:
        raise error
    alpha, b = check_actuation(robot, alpha, b)
    return alpha, b, moved
