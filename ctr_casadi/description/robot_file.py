"""Reading robot files (TOML, SI units) into validated `Robot` objects.

A tube is either *simple* (``length``, ``curved_length``, ``curvature``) or a
list of ``[[tube.section]]`` tables (proximal to distal, each with ``length``
and ``curvature``). Stiffness comes from geometry and material
(``outer_diameter``, ``inner_diameter``, ``youngs_modulus`` and
``poisson_ratio`` or ``shear_modulus``) or directly (``bending_stiffness``,
``torsional_stiffness`` or ``poisson_ratio``); a section may override any
tube-level stiffness field. ``I = pi (OD^4 - ID^4) / 64``, ``J = 2 I``,
``G = E / (2 (1 + nu))`` (MODEL.md "A tube").

Optional tables hold what a calibration fits beyond the mechanics (`MeasurementModel`,
read by `load_measurement_model`; `load_robot` validates them and returns the mechanics):

``[actuation]``
    ``backlash`` (rad) and ``translational_play`` (m): the half-width of the play of each
    tube's rotation and translation, one value per tube, outermost first; ``delay`` (s):
    how far the measured tips lag the recorded commands (`actuation.Backlash`).
``[sensor]``
    ``offset`` (m): the measured point's offset from the tube tip in the innermost tube's
    frame at its distal end, ``[x, y, along the tip tangent]`` (`actuation.Sensor`).
``[loads]``
    ``distributed_force`` (N/m, base frame): a load on every configuration, e.g. the
    robot's weight (`ctr validate` and `ctr calibrate` apply it; `ctr solve` takes loads
    from its options only).
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .checks import input_text, instance
from .errors import InputError
from .loads import Loads
from .measurement import Backlash, Sensor
from .robot import Base, Robot, RobotWarning, Section, Tube

STIFFNESS_KEYS = ("outer_diameter", "inner_diameter", "youngs_modulus", "poisson_ratio",
                  "shear_modulus", "bending_stiffness", "torsional_stiffness")
TUBE_KEYS = ("name", "length", "curved_length", "curvature", "section") + STIFFNESS_KEYS
SECTION_KEYS = ("length", "curvature") + STIFFNESS_KEYS
TOP_KEYS = ("name", "tube", "base", "actuation", "sensor", "loads")


@dataclass(frozen=True)
class MeasurementModel:
    """The optional tables of a robot file: each None when the file has none."""

    backlash: Backlash | None = None
    sensor: Sensor | None = None
    loads: Loads | None = None


def shipped_robots() -> list[str]:
    """Names of the example robots shipped with the package."""
    return sorted(p.name[:-5] for p in resources.files("ctr_casadi.robots").iterdir()
                  if p.name.endswith(".toml"))


def _robot_text(source: str | Path) -> tuple[str, str]:
    """(text, default name) of a robot file path or shipped robot name."""
    if not isinstance(source, (str, Path)):
        raise InputError("ROBOT", f"must be a robot file's path or a shipped robot's name "
                                  f"({', '.join(shipped_robots())}), got {source!r}")
    path = Path(source)
    if path.suffix != ".toml" and str(source) in shipped_robots():
        return (resources.files("ctr_casadi.robots").joinpath(f"{source}.toml").read_text(),
                str(source))
    text = input_text(path, "ROBOT", instead="give a .toml path or one of the shipped robots: "
                                            f"{', '.join(shipped_robots())}")
    return text, path.stem


def load_robot(source: str | Path) -> Robot:
    """Load a robot from a TOML file path or the name of a shipped robot."""
    text, name = _robot_text(source)
    return parse_robot(text, name=name)


def load_measurement_model(source: str | Path) -> MeasurementModel:
    """The ``[actuation]``, ``[sensor]`` and ``[loads]`` tables of a robot file (path or
    shipped name), validated."""
    text, name = _robot_text(source)
    return parse_measurement_model(text, name=name)


def _toml(text: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError("robot file", f"malformed TOML: {exc}") from None


def parse_robot(text: str, *, name: str = "robot") -> Robot:
    """Parse robot-file text; raises `InputError` naming the field on any problem."""
    if not isinstance(text, str):
        raise InputError("text", f"must be a robot file's text (TOML), got {type(text).__name__}")
    data = _toml(text)
    _check_keys(data, TOP_KEYS, "robot file")
    tubes_data = data.get("tube")
    if not isinstance(tubes_data, list) or not tubes_data:
        raise InputError("tube", "the robot file needs one [[tube]] table per tube, outermost first")
    tubes = tuple(_parse_tube(t, i) for i, t in enumerate(tubes_data, start=1))
    base = _parse_base(data["base"]) if "base" in data else Base()
    _parse_measurement(data, len(tubes))  # validated here too: a bad table fails on load
    if not isinstance(data.get("name", name), str):
        raise InputError("name", f"the robot's name must be text in quotes, got {data['name']!r}")
    robot = Robot(tubes=tubes, name=data.get("name", name), base=base)
    _warn_unphysical_torsion(robot.tubes)  # (of a valid robot: its stiffnesses are > 0)
    return robot


def parse_measurement_model(text: str, *, name: str = "robot") -> MeasurementModel:
    """The optional tables of robot-file text (the tubes are validated as well)."""
    robot = parse_robot(text, name=name)
    return _parse_measurement(_toml(text), robot.n)


def _number_list(value, where: str, size: int, *, nonnegative=False) -> tuple[float, ...]:
    if not (isinstance(value, list) and len(value) == size and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise InputError(where, f"must be a list of {size} numbers, got {value!r}")
    out = tuple(_as_float(v) for v in value)
    if not all(math.isfinite(v) for v in out):
        raise InputError(where, f"must be finite, got {list(out)}")
    if nonnegative and any(v < 0 for v in out):
        raise InputError(where, f"must be >= 0 (a play half-width), got {list(out)}")
    return out


def _parse_measurement(data: dict, n: int) -> MeasurementModel:
    backlash = sensor = loads = None
    if "actuation" in data:
        table = data["actuation"]
        _check_keys(table, ("backlash", "translational_play", "delay"), "actuation")
        if not table:
            raise InputError("actuation", "give backlash (rad) and/or translational_play (m), "
                                          "one value per tube, and/or delay (s)")
        alpha = _number_list(table.get("backlash", [0.0] * n), "actuation.backlash", n,
                             nonnegative=True)
        beta = _number_list(table["translational_play"], "actuation.translational_play", n,
                            nonnegative=True) if "translational_play" in table else ()
        delay = table.get("delay", 0.0)
        if isinstance(delay, bool) or not isinstance(delay, (int, float)):
            raise InputError("actuation.delay", f"must be a number (s), got {delay!r}")
        backlash = Backlash(alpha, beta, delay)
    if "sensor" in data:
        table = data["sensor"]
        _check_keys(table, ("offset",), "sensor")
        if "offset" not in table:
            raise InputError("sensor.offset", "missing (3 numbers, m: x, y, along the tip "
                                              "tangent, in the innermost tube's frame)")
        sensor = Sensor(_number_list(table["offset"], "sensor.offset", 3))
    if "loads" in data:
        table = data["loads"]
        _check_keys(table, ("distributed_force",), "loads")
        if "distributed_force" not in table:
            raise InputError("loads.distributed_force", "missing (3 numbers, N/m, base frame)")
        loads = Loads(distributed_force=_number_list(table["distributed_force"],
                                                     "loads.distributed_force", 3))
    return MeasurementModel(backlash, sensor, loads)


def _check_keys(table: dict, allowed: tuple[str, ...], where: str) -> None:
    if not isinstance(table, dict):
        raise InputError(where, "must be a table")
    for key in table:
        if key not in allowed:
            raise InputError(f"{where}.{key}", f"unknown field; allowed: {', '.join(allowed)}")


def _as_float(value: int | float) -> float:
    """A TOML number as a float: an integer beyond floats (hundreds of digits) as +-inf."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _number(table: dict, key: str, where: str, *, required=True, positive=False,
            nonnegative=False, default=None):
    if key not in table:
        if required:
            raise InputError(f"{where}.{key}", "missing (a number in SI units)")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}.{key}", f"must be a number, got {value!r}")
    value = _as_float(value)
    if not math.isfinite(value):
        raise InputError(f"{where}.{key}", f"must be finite, got {value}")
    if positive and value <= 0:
        raise InputError(f"{where}.{key}", f"must be > 0, got {value}")
    if nonnegative and value < 0:
        raise InputError(f"{where}.{key}", f"must be >= 0, got {value}")
    return value


def _vector(value, where: str, size: int) -> tuple[float, ...]:
    if isinstance(value, (list, tuple)) and len(value) == size and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(_as_float(v))
            for v in value):
        return tuple(float(v) for v in value)
    raise InputError(where, f"must be a list of {size} finite numbers, got {value!r}")


def _curvature(table: dict, where: str) -> tuple[float, float]:
    value = table.get("curvature", 0.0)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = _as_float(value)
        if not math.isfinite(value):
            raise InputError(f"{where}.curvature", f"must be finite, got {value}")
        return (value, 0.0)  # a scalar means (curvature, 0): MODEL.md
    return _vector(value, f"{where}.curvature", 2)


#: Keys of a table that each give the same stiffness (at most one of each group).
_SAME_STIFFNESS = (("bending_stiffness", "youngs_modulus"),
                   ("torsional_stiffness", "shear_modulus", "poisson_ratio"))


def _one_stiffness_each(table: dict, where: str) -> None:
    """A table that gives a stiffness twice (e.g. poisson_ratio and shear_modulus) is refused:
    one of them would silently win."""
    for group in _SAME_STIFFNESS:
        given = [k for k in group if k in table]
        if len(given) > 1:
            raise InputError(f"{where}.{given[1]}", f"{' and '.join(given)} both set the "
                                                    f"same stiffness: give one of "
                                                    f"{', '.join(group)}")


def _stiffness(table: dict, where: str) -> tuple[float, float]:
    """(kxy, kz) from direct stiffness or from geometry and material."""
    kxy = _number(table, "bending_stiffness", where, required=False, positive=True)
    kz = _number(table, "torsional_stiffness", where, required=False, positive=True)
    nu = _number(table, "poisson_ratio", where, required=False)
    if nu is not None and not -1 < nu <= 0.5:
        raise InputError(f"{where}.poisson_ratio", f"must be in (-1, 0.5], got {nu}")
    G = _number(table, "shear_modulus", where, required=False, positive=True)
    second_moment = None
    if kxy is None or (kz is None and G is not None):
        od = _number(table, "outer_diameter", where, positive=True)
        idia = _number(table, "inner_diameter", where, nonnegative=True)
        if idia >= od:
            raise InputError(f"{where}.inner_diameter",
                             f"must be smaller than outer_diameter ({od} m), got {idia} m")
        try:
            second_moment = math.pi * (od ** 4 - idia ** 4) / 64
        except OverflowError:  # (od ** 4 beyond a float: a diameter of ~1e77 m)
            raise InputError(f"{where}.outer_diameter", f"{od:g} m is too large for its "
                                                        "stiffness to be computed (diameters "
                                                        "are in metres)") from None
    if kxy is None:
        E = _number(table, "youngs_modulus", where, positive=True)
        kxy = E * second_moment
    if second_moment is not None and second_moment < sys.float_info.min:
        raise InputError(f"{where}.outer_diameter", f"{od:g} m is too small for its stiffness "
                                                    "to be computed (diameters are in metres)")
    if kz is None:
        if G is not None:
            kz = G * 2 * second_moment  # J = 2 I
        elif nu is not None:
            kz = kxy / (1 + nu)  # G J = E/(2(1+nu)) * 2 I
        else:
            raise InputError(f"{where}.poisson_ratio",
                             "missing: give poisson_ratio (0.3 for NiTi), shear_modulus "
                             "or torsional_stiffness")
    return kxy, kz


def _warn_unphysical_torsion(tubes) -> None:
    """One warning naming the sections whose torsional/bending stiffness ratio implies a
    Poisson ratio outside NiTi's [0, 0.5] (an isotropic tube: kz = kxy / (1 + nu))."""
    implied = [(f"tube[{i}] ('{t.name}').section[{j}]", s.bending_stiffness / s.torsional_stiffness - 1)
               for i, t in enumerate(tubes, start=1) for j, s in enumerate(t.sections, start=1)]
    odd = [(where, nu) for where, nu in implied if not -1e-9 <= nu <= 0.5 + 1e-9]
    if odd:
        warnings.warn(f"{odd[0][0]}" + (f" and {len(odd) - 1} other section(s)" if len(odd) > 1
                                          else "")
                      + f": torsional_stiffness / bending_stiffness implies a Poisson ratio of "
                      f"{odd[0][1]:.3g}, outside NiTi's [0, 0.5] (torsion stiffer than bending, "
                      "or far softer); a calibration may have absorbed another effect in it "
                      "(`ctr calibrate --fit transmission` names one)", RobotWarning,
                      stacklevel=3)


def _parse_tube(data: dict, i: int) -> Tube:
    where = f"tube[{i}]"
    _check_keys(data, TUBE_KEYS, where)
    name = data.get("name", f"tube{i}")
    if not isinstance(name, str):
        raise InputError(f"tube[{i}].name", f"must be text in quotes, got {name!r}")
    where = f"tube[{i}] ('{name}')"
    od = _number(data, "outer_diameter", where, required=False, positive=True)
    idia = _number(data, "inner_diameter", where, required=False, nonnegative=True)
    if od is not None and idia is not None and idia >= od:
        raise InputError(f"{where}.inner_diameter",
                         f"must be smaller than outer_diameter ({od} m), got {idia} m")
    tube_stiff = {k: data[k] for k in STIFFNESS_KEYS if k in data}
    _one_stiffness_each(tube_stiff, where)
    if "section" in data:
        for key in ("length", "curved_length", "curvature"):
            if key in data:
                raise InputError(f"{where}.{key}", "give either [[tube.section]] tables or "
                                                   "length/curved_length/curvature, not both")
        secs_data = data["section"]
        if not isinstance(secs_data, list) or not secs_data:
            raise InputError(f"{where}.section", "must be a list of [[tube.section]] tables")
        sections = []
        for j, sd in enumerate(secs_data, start=1):
            sw = f"{where}.section[{j}]"
            _check_keys(sd, SECTION_KEYS, sw)
            length = _number(sd, "length", sw, positive=True)
            _one_stiffness_each(sd, sw)
            # a section's stiffness replaces the tube's: keys of its groups, not the tube's
            own = {k for group in _SAME_STIFFNESS if any(g in sd for g in group) for k in group}
            kxy, kz = _stiffness({**{k: v for k, v in tube_stiff.items() if k not in own},
                                  **sd}, sw)
            sections.append(Section(length, _curvature(sd, sw), kxy, kz))
    else:
        length = _number(data, "length", where, positive=True)
        curved = _number(data, "curved_length", where, required=False, nonnegative=True,
                         default=length)
        if curved > length:
            raise InputError(f"{where}.curved_length",
                             f"must be <= length ({length} m), got {curved} m")
        curvature = _curvature(data, where)
        kxy, kz = _stiffness(tube_stiff, where)
        sections = []
        if length - curved > 0:
            sections.append(Section(length - curved, (0.0, 0.0), kxy, kz))
        if curved > 0:
            sections.append(Section(curved, curvature, kxy, kz))
    return Tube(name=name, sections=tuple(sections), outer_diameter=od, inner_diameter=idia)


def _parse_base(data: dict) -> Base:
    _check_keys(data, ("position", "rotation", "quaternion"), "base")
    position = _vector(data.get("position", [0, 0, 0]), "base.position", 3)
    if "rotation" in data and "quaternion" in data:
        raise InputError("base.rotation", "give rotation (3x3 rows) or quaternion, not both")
    if "quaternion" in data:
        w, x, y, z = _vector(data["quaternion"], "base.quaternion", 4)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if norm == 0:
            raise InputError("base.quaternion", "must be non-zero [w, x, y, z]")
        w, x, y, z = (c / norm for c in (w, x, y, z))
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    else:
        rows = data.get("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
        if not isinstance(rows, list) or len(rows) != 3:
            raise InputError("base.rotation", "must be 3 rows of 3 numbers")
        rot = np.array([_vector(r, "base.rotation", 3) for r in rows])
    # (Base checks that it is a rotation)
    return Base(position=position, rotation=tuple(tuple(float(v) for v in r) for r in rot))


def robot_to_toml(robot: Robot, measurement: MeasurementModel | None = None) -> str:
    """Write a robot (and the optional tables of ``measurement``) as a sectioned robot file
    (the form `parse_robot` and `parse_measurement_model` read back exactly)."""
    instance(robot, Robot, "robot")
    lines = [f"name = {_string(robot.name)}", ""]
    if not robot.base.is_identity:
        lines += ["[base]", f"position = {list(robot.base.position)!r}",
                  f"rotation = {[list(r) for r in robot.base.rotation]!r}", ""]
    m = measurement or MeasurementModel()
    if m.backlash is not None:
        lines += ["[actuation]  # play half-widths per tube, outermost first; delay",
                  f"backlash = {list(m.backlash.alpha)!r}  # rad"]
        if m.backlash.beta:
            lines.append(f"translational_play = {list(m.backlash.beta)!r}  # m")
        if m.backlash.delay:
            lines.append(f"delay = {m.backlash.delay!r}  # s, of the measurement behind the "
                         "commands")
        lines.append("")
    if m.sensor is not None:
        lines += ["[sensor]  # innermost tube's frame at its tip: x, y, along the tangent",
                  f"offset = {list(m.sensor.offset)!r}  # m", ""]
    if m.loads is not None:
        lines += ["[loads]  # base frame, on every configuration",
                  f"distributed_force = {list(m.loads.distributed_force)!r}  # N/m", ""]
    for tube in robot.tubes:
        lines += ["[[tube]]", f"name = {_string(tube.name)}"]
        if tube.outer_diameter is not None:
            lines.append(f"outer_diameter = {tube.outer_diameter!r}")
        if tube.inner_diameter is not None:
            lines.append(f"inner_diameter = {tube.inner_diameter!r}")
        for sec in tube.sections:
            lines += ["[[tube.section]]", f"length = {sec.length!r}",
                      f"curvature = {list(sec.curvature)!r}",
                      f"bending_stiffness = {sec.bending_stiffness!r}",
                      f"torsional_stiffness = {sec.torsional_stiffness!r}"]
        lines.append("")
    return "\n".join(lines)


def _string(text: str) -> str:
    """``text`` as a TOML basic string (JSON's escapes are TOML's)."""
    return json.dumps(text, ensure_ascii=False)
