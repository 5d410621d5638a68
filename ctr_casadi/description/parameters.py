"""Names of a robot's parameters: one scheme for design, sweep and calibration.

A name is ``TUBE.QUANTITY`` or ``TUBE.SECTION.QUANTITY``:

- ``TUBE`` is a tube's name (``outer``) or its place, ``t1`` .. ``tn`` (outermost first);
  names are written with the tube's name.
- ``SECTION`` is a section of that tube, counted from 1 at its proximal end; without it, a
  section quantity means the tube's last (distal) section.
- Section quantities: ``ux``, ``uy`` (the precurvature vector's components, 1/m) and
  ``curvature`` (its magnitude, the direction held), ``length``, ``kxy``, ``kz``
  (`robot.SECTION_PARAMS`: the entries of `Robot.params`).
- Tube quantities: ``curved_length`` (the last, curved section's length; what a design
  gives it the straight section before it gives up) and the tube-wide factors and offsets
  a calibration fits (``stiffness_ratio``, ``transmission_stiffening``, ``alpha_offset``,
  ``beta_offset``, ``curvature_gradient``, ``backlash``, ``play``).

Names without a tube (calibration only): ``base.rotation.x``, ``base.position.x``,
``poisson_ratio``, ``delay``, ``sensor.offset.x``, ``distributed_force.x``.

Examples: ``t1.curvature`` (= ``outer.curvature``), ``middle.2.uy``,
``inner.stiffness_ratio``.
"""

from __future__ import annotations

from typing import NamedTuple

from .errors import InputError
from .robot import SECTION_PARAMS, Robot

#: Quantities of one section (a section index may be given).
SECTION_QUANTITIES = ("curvature",) + SECTION_PARAMS


class ParameterName(NamedTuple):
    tube: int
    """0-based, outermost first."""
    section: int | None
    """0-based within the tube; ``None``: a tube quantity, or a section quantity of the
    tube's last section."""
    quantity: str


def tube_index(robot: Robot, token: str, option: str) -> int:
    """The index of the tube ``token`` names (its name, or ``t1`` .. ``tn``)."""
    names = [t.name for t in robot.tubes]
    if token in names:
        return names.index(token)
    if token[:1] in "tT" and token[1:].isdigit() and 1 <= int(token[1:]) <= robot.n:
        return int(token[1:]) - 1
    raise InputError(option, f"unknown tube '{token}': use t1..t{robot.n} or a tube name "
                             f"({', '.join(names)})")


def parameter_name(robot: Robot, tube: int, quantity: str, section: int | None = None) -> str:
    """The written name: ``outer.curvature``, ``middle.2.uy`` (``section`` 0-based)."""
    where = robot.tubes[tube].name if section is None else \
        f"{robot.tubes[tube].name}.{section + 1}"
    return f"{where}.{quantity}"


def parse_name(robot: Robot, text: str, quantities, option: str) -> ParameterName:
    """``TUBE.QUANTITY`` or ``TUBE.SECTION.QUANTITY`` with a quantity of ``quantities``
    (a section only for `SECTION_QUANTITIES`)."""
    parts = str(text).strip().split(".")
    example = f"e.g. t1.{quantities[0]}, {robot.tubes[-1].name}.{quantities[0]}"
    if len(parts) not in (2, 3) or parts[-1] not in quantities:
        raise InputError(option, f"unknown parameter '{text}': write TUBE.QUANTITY or "
                                 f"TUBE.SECTION.QUANTITY with QUANTITY one of "
                                 f"{', '.join(quantities)} ({example})")
    tube = tube_index(robot, parts[0], option)
    section = None
    if len(parts) == 3:
        count = len(robot.tubes[tube].sections)
        if parts[-1] not in SECTION_QUANTITIES:
            raise InputError(option, f"'{text}': {parts[-1]} is a quantity of a whole tube; "
                                     f"write {parts[0]}.{parts[-1]}")
        if not parts[1].isdigit() or not 1 <= int(parts[1]) <= count:
            raise InputError(option, f"'{text}': tube '{robot.tubes[tube].name}' has sections "
                                     f"1..{count}, not '{parts[1]}'")
        section = int(parts[1]) - 1
    return ParameterName(tube, section, parts[-1])


def tube_sections(robot: Robot, tube: int) -> range:
    """The places of a tube's sections among all sections (the rows of
    ``Robot.params().reshape(-1, len(SECTION_PARAMS))``)."""
    start = sum(robot.structure[:tube])
    return range(start, start + robot.structure[tube])


def param_index(robot: Robot, tube: int, section: int, quantity: str) -> int:
    """The entry of `Robot.params` holding a `SECTION_PARAMS` quantity of a section."""
    return len(SECTION_PARAMS) * tube_sections(robot, tube)[section] + \
        SECTION_PARAMS.index(quantity)


__all__ = ["ParameterName", "SECTION_QUANTITIES", "param_index", "parameter_name", "parse_name",
           "tube_index", "tube_sections"]
