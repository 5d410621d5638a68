"""Immutable, validated description of a concentric tube robot.

A robot is a tuple of tubes, outermost first. A tube is a tuple of sections,
proximal to distal; each section has a length, a precurvature vector
``(ux, uy)`` in the tube's own frame, a bending stiffness ``kxy = E I`` and a
torsional stiffness ``kz = G J`` (MODEL.md "A tube"). Everything a solver needs
is packed into one flat parameter vector (`Robot.params`) so that the same
symbolic graph serves any robot of the same *structure* (number of tubes and
sections per tube): design and calibration make those parameters decision
variables.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .checks import instance, real_array
from .errors import InputError

#: Recoverable strain of superelastic NiTi used for the strain warning and as
#: the default design limit (Duerig et al.: up to about 8 %; designs often use 6 %).
NITI_STRAIN_LIMIT = 0.08

#: Parameters stored per section in `Robot.params`, in this order.
SECTION_PARAMS = ("length", "ux", "uy", "kxy", "kz")


class RobotWarning(UserWarning):
    """A robot that is valid but physically doubtful (e.g. beyond the strain limit)."""


@dataclass(frozen=True)
class Section:
    """One section of a tube with constant properties."""

    length: float
    """Arc length of the section (m), > 0."""
    curvature: tuple[float, float]
    """Precurvature ``(ux, uy)`` in the tube frame (1/m); ``(0, 0)`` is straight."""
    bending_stiffness: float
    """``E I`` (N m^2), > 0."""
    torsional_stiffness: float
    """``G J`` (N m^2), > 0."""

    def __post_init__(self):
        # Held as plain floats (an array given is copied: the section cannot change after, is
        # hashable and is written to a robot file as numbers); what is not a real number is
        # left as it is, for the robot's check to name.
        for key in ("length", "bending_stiffness", "torsional_stiffness"):
            _hold_float(self, key)
        u = self.curvature
        if isinstance(u, (tuple, list, np.ndarray)) and np.ndim(u) == 1:
            values = [_real(c) for c in u]
            object.__setattr__(self, "curvature", tuple(u) if None in values else tuple(values))


@dataclass(frozen=True)
class Tube:
    """One tube: its sections proximal to distal, and (optionally) its diameters."""

    name: str
    sections: tuple[Section, ...]
    outer_diameter: float | None = None
    """m; used for the nesting check and the strain warning."""
    inner_diameter: float | None = None

    def __post_init__(self):  # (as Section's numbers)
        for key in ("outer_diameter", "inner_diameter"):
            _hold_float(self, key)

    @property
    def length(self) -> float:
        return float(sum(sec.length for sec in self.sections))

    @property
    def curved_length(self) -> float:
        """Length of the distal run of curved sections."""
        total = 0.0
        for sec in reversed(self.sections):
            if sec.curvature == (0.0, 0.0):
                break
            total += sec.length
        return total


@dataclass(frozen=True)
class Base:
    """Pose of the robot's base frame in the measurement (output) frame."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def __post_init__(self):  # numpy forms, once (every solve's tip is mapped with them)
        rot, pos = real_array(self.rotation, (3, 3)), real_array(self.position, (3,))
        if pos is None:
            raise InputError("base.position", f"must be three finite numbers (m), got "
                                              f"{self.position!r}")
        if rot is None or not (np.allclose(rot @ rot.T, np.eye(3), atol=1e-6)
                               and np.linalg.det(rot) > 0):
            raise InputError("base.rotation", "must be a proper rotation matrix (3 rows of 3 "
                                              f"numbers, orthonormal, det +1), got {self.rotation!r}")
        # Held as tuples of floats (an array given is copied: the base cannot change after),
        # and as read-only arrays (`real_array`'s, copies too).
        object.__setattr__(self, "position", tuple(pos.tolist()))
        object.__setattr__(self, "rotation", tuple(map(tuple, rot.tolist())))
        rot.flags.writeable = pos.flags.writeable = False
        object.__setattr__(self, "_arrays", (rot, pos))
        object.__setattr__(self, "_identity", rot.shape == (3, 3) and pos.shape == (3,)
                           and not pos.any() and bool((rot == np.eye(3)).all()))

    @property
    def is_identity(self) -> bool:
        return np.allclose(self.position, 0) and np.allclose(self.rotation, np.eye(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (..., 3) from the robot base frame to the measurement frame."""
        rot, pos = self._arrays
        return np.asarray(points) @ rot.T + pos

    def apply_pose(self, position: np.ndarray, rotation: np.ndarray):
        """A pose (position (3,), frame (3, 3)) from the base frame to the measurement frame
        (the arrays themselves when the base is exactly the identity)."""
        if self._identity:
            return position, rotation
        rot, pos = self._arrays
        return rot @ position + pos, rot @ rotation


@dataclass(frozen=True)
class Robot:
    """A concentric tube robot; tubes listed outermost first."""

    tubes: tuple[Tube, ...]
    name: str = "robot"
    base: Base = field(default_factory=Base)

    def __post_init__(self):
        _check_robot(self)
        # Derived arrays, computed once (the robot is immutable); callers get copies.
        object.__setattr__(self, "_lengths", np.array([t.length for t in self.tubes]))
        object.__setattr__(self, "_structure", tuple(len(t.sections) for t in self.tubes))
        object.__setattr__(self, "_tube_lengths", tuple(t.length for t in self.tubes))
        object.__setattr__(self, "_section_lengths",
                           tuple(tuple(sec.length for sec in t.sections) for t in self.tubes))
        object.__setattr__(self, "_params", np.array(
            [v for tube in self.tubes for sec in tube.sections
             for v in (sec.length, sec.curvature[0], sec.curvature[1], sec.bending_stiffness,
                       sec.torsional_stiffness)], dtype=float))

    @property
    def n(self) -> int:
        return len(self.tubes)

    @property
    def structure(self) -> tuple[int, ...]:
        """Sections per tube: robots with equal structure share symbolic graphs."""
        return self._structure

    @property
    def lengths(self) -> np.ndarray:
        return self._lengths.copy()

    @property
    def tube_lengths(self) -> tuple[float, ...]:
        """Tube lengths (m) as floats (what per-solve checks read)."""
        return self._tube_lengths

    @property
    def section_lengths(self) -> tuple[tuple[float, ...], ...]:
        """Per tube, its section lengths (m), proximal first."""
        return self._section_lengths

    def params(self) -> np.ndarray:
        """Flat parameter vector: per tube, per section, `SECTION_PARAMS`."""
        return self._params.copy()

    def with_params(self, values) -> "Robot":
        """A copy of this robot with its section parameters replaced by ``values``."""
        size = self._params.size
        values = real_array(np.ravel(values) if np.size(values) == size else values, (size,))
        if values is None:
            raise InputError("values", f"must be {size} finite numbers (`params()`: per tube, "
                                       f"per section, {', '.join(SECTION_PARAMS)})")
        it = iter(values.reshape(-1, len(SECTION_PARAMS)))
        tubes = []
        for tube in self.tubes:
            secs = []
            for _ in tube.sections:
                length, ux, uy, kxy, kz = (float(v) for v in next(it))
                secs.append(Section(length, (ux, uy), kxy, kz))
            tubes.append(replace(tube, sections=tuple(secs)))
        return replace(self, tubes=tuple(tubes))


def _hold_float(obj, key: str):
    """Set the field ``key`` of the frozen ``obj`` to its value as a float, if it is a real
    number (None and what is not a number stay)."""
    value = _real(getattr(obj, key))
    if value is not None:
        object.__setattr__(obj, key, value)


def _real(value) -> float | None:
    """``value`` as a float, or None if it is not a real number (bools are not numbers)."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


#: Longest tube accepted (m): beyond it a length is a unit error (mm for m), and its
#: discretisation would not fit in memory.
MAX_TUBE_LENGTH = 10.0


def _check_robot(robot: Robot) -> None:
    instance(robot.base, Base, "base")
    if not isinstance(robot.tubes, tuple) or not robot.tubes:
        raise InputError("tube", "a robot needs a tuple of at least one Tube (outermost first)")
    for i, tube in enumerate(robot.tubes, start=1):
        if not isinstance(tube, Tube):
            raise InputError(f"tube[{i}]", f"must be a ctr_casadi.Tube, got {type(tube).__name__}")
        where = f"tube[{i}] ('{tube.name}')"
        if not isinstance(tube.sections, tuple) or not tube.sections:
            raise InputError(f"{where}.section", "a tube needs a tuple of at least one Section")
        for j, sec in enumerate(tube.sections, start=1):
            f = f"{where}.section[{j}]"
            if not isinstance(sec, Section):
                raise InputError(f, f"must be a ctr_casadi.Section, got {type(sec).__name__}")
            for key in ("length", "bending_stiffness", "torsional_stiffness"):
                value = _real(getattr(sec, key))
                if value is None or not (math.isfinite(value) and value > 0):
                    raise InputError(f"{f}.{key}",
                                     f"must be a finite number > 0, got {getattr(sec, key)!r}")
            u = sec.curvature
            if not (isinstance(u, (tuple, list)) and len(u) == 2
                    and all(_real(c) is not None and math.isfinite(_real(c)) for c in u)):
                raise InputError(f"{f}.curvature", f"must be two finite numbers (ux, uy) in 1/m, "
                                                   f"got {u!r}")
        od, idia = tube.outer_diameter, tube.inner_diameter
        for key, value in (("outer_diameter", od), ("inner_diameter", idia)):
            if value is not None:
                v = _real(value)
                if v is None or not math.isfinite(v) or v < 0 or (key == "outer_diameter" and v == 0):
                    raise InputError(f"{where}.{key}", f"must be a finite number > 0 m (or None), "
                                                       f"got {value!r}")
        if od is not None and idia is not None and not idia < od:
            raise InputError(f"{where}.inner_diameter",
                             f"must be smaller than outer_diameter ({od} m), got {idia} m")
        if od is not None:
            kappa, j = max((math.hypot(*s.curvature), j) for j, s in enumerate(tube.sections, 1))
            strain = kappa * od / 2
            if strain > NITI_STRAIN_LIMIT:
                field_ = f"{where}.curvature" if len(tube.sections) <= 2 else \
                    f"{where}.section[{j}].curvature"
                warnings.warn(
                    f"{field_}: bending strain curvature x outer_diameter / 2 = "
                    f"{kappa:.4g} /m x {od:.4g} m / 2 = {strain:.3f} ({100 * strain:.1f} %) exceeds "
                    f"the NiTi recoverable strain limit {NITI_STRAIN_LIMIT} "
                    f"({100 * NITI_STRAIN_LIMIT:.0f} %): such a tube sets permanently when "
                    f"straightened; allowed: curvature <= {2 * NITI_STRAIN_LIMIT / od:.4g} /m "
                    f"(solving anyway)", RobotWarning, stacklevel=3)
    if not isinstance(robot.name, str):
        raise InputError("name", f"the robot's name must be text, got {robot.name!r}")
    seen: dict = {}
    for i, tube in enumerate(robot.tubes, start=1):
        if not isinstance(tube.name, str) or not tube.name.strip() or "." in tube.name:
            raise InputError(f"tube[{i}].name", f"must be non-empty text without '.' (design, "
                                                "sweep and calibration parameters are named "
                                                f"TUBE.QUANTITY), got {tube.name!r}")
        if tube.name[:1] in "tT" and tube.name[1:].isdigit() and \
                1 <= int(tube.name[1:]) <= len(robot.tubes) and int(tube.name[1:]) != i:
            raise InputError(f"tube[{i}].name", f"'{tube.name}' is the name of tube {tube.name[1:]}'s "
                                                f"place (t1..tn: the tubes outermost first): "
                                                f"rename it, e.g. t{i}")
        if tube.name in seen:
            raise InputError(f"tube[{i}].name", f"'{tube.name}' names tube[{seen[tube.name]}] "
                                                "already: tube names must be unique (design and "
                                                "sweep parameters are named by them)")
        seen[tube.name] = i
        if tube.length > MAX_TUBE_LENGTH:
            raise InputError(f"tube[{i}] ('{tube.name}').length",
                             f"{tube.length:g} m is longer than any concentric tube robot "
                             f"(at most {MAX_TUBE_LENGTH:g} m; lengths are in metres)")
    for i in range(1, robot.n):
        outer, inner = robot.tubes[i - 1], robot.tubes[i]
        if outer.inner_diameter is not None and inner.outer_diameter is not None \
                and not inner.outer_diameter < outer.inner_diameter:
            raise InputError(
                f"tube[{i + 1}] ('{inner.name}').outer_diameter",
                f"{inner.outer_diameter} m does not fit inside tube[{i}] ('{outer.name}') whose "
                f"inner_diameter is {outer.inner_diameter} m: tubes are listed outermost first "
                f"and each must nest inside the previous one (outer_diameter < "
                f"{outer.inner_diameter} m)")
