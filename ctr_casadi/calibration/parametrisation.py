"""What a calibration fits: the parameter groups, their physical bounds, and the map of
the fitted vector onto a `Robot` (and onto the measurement model: play, delay, sensor
offset, distributed force).

Fitted parameter groups (``groups``):

``base``
    the 6 rigid degrees of freedom of the robot base in the measurement frame
    (a rotation vector left-multiplying the initial one, and the translation); ``[base]``.
``curvature``
    per tube, the precurvature vector ``(ux, uy)`` of each curved section. When ``base``
    is fitted too, the direction of the outer tube's first curved section is held (only
    its magnitude is fitted): a common rotation of every tube about z is the base's
    rotation about z (a gauge freedom).
``gradient``
    per tube whose distal curved section is cut into pieces of equal precurvature (a robot
    prepared so), a precurvature that varies linearly along it, piecewise constant: piece k
    (midpoint at fraction f_k of the run) has ``u (1 + g (f_k - 1/2))``, ``g`` the relative
    change from the run's proximal to its distal end; the pieces share one fitted curvature
    vector ``u`` (``curvature``).
``stiffness``
    bending stiffness ratios ``kxy_i / kxy_1`` of tubes 2..n (each tube's sections
    scaled together; ``kz`` scales with ``kxy``). Unloaded shapes depend on ratios only.
``poisson``
    one Poisson ratio ``nu`` for every tube, ``kz = kxy / (1 + nu)``.
``transmission``
    per tube, a stiffening factor (>= 1) of the part behind the base in every training row
    (its transmission: carriage, collet, guides), torsion and bending together. What a
    fit of ``poisson`` alone explained with torsion stiffer than bending (an unphysical
    Poisson ratio below 0): a transmission that twists less than a free tube of that
    length. A section that crosses that point is cut there first (mechanically the same).
``offsets``
    actuator zero offsets per tube: ``alpha`` (rad) and ``beta`` (m). An alpha offset of
    tube i is exactly a rotation of all its precurvature vectors by that angle (the model
    depends on ``Rz(theta_i) uhat_i`` only), so it is written into the robot file that way;
    it is not fitted for tubes whose curvature vectors are fitted (it would be the same
    freedom twice), nor for the outer tube when ``base`` is fitted. A beta offset of tube i
    moves the tube distally by ``b_i`` and is written as a change of the length of its
    proximal section (its proximal end, and so the transmission length behind the base,
    stays where the data put it). Beta offsets are fitted only for tubes whose beta varies
    in the training data: for a tube held at one beta, the offset is a tube-length change.
``lengths``
    per tube whose distal section is curved, that section's length (m; the manufacturing
    tolerance of shape setting moves the straight/curved transition). Where the straight
    section before it has its end (the transition) in front of the base in some training
    row, the straight section gives up what the curved one gains: the tube's length (and
    so its distal end) is held and the transition moves. Where the tube has no straight
    section before the curved one, or the transition lies at or behind the base in every
    training row (moving it proximally would not be seen, a kink at the nominal), only the
    curved length changes: the tube's distal end moves. With the tube's beta offset fitted
    (``offsets``) the two are the same freedom (the offset is a change of the proximal
    section's length). Steps that would break the telescoping of the distal ends over the
    training rows are projected back onto it (an outer tube never ends beyond the next).
``transitions``
    as ``lengths``, only for the tubes whose transition moves (a straight section before the
    curved one, its end in front of the base in some training row): tube lengths held.
``backlash``
    the half-width of each tube's rotational play (`actuation.Backlash`: the tube lags its
    commanded rotation until the command has moved that far back), run over the data's time
    history; fitted for tubes whose alpha varies, kept >= 0 (a bound). It is
    not robot mechanics: `ctr calibrate` writes it to the robot file's ``[actuation]`` table.
``play``
    the half-width (m) of each tube's translational play (the play operator on ``beta``),
    for tubes whose beta varies; kept >= 0; written to ``[actuation]`` as
    ``translational_play``.
``delay``
    the delay (s) of the measured tips behind the recorded commands (`actuation.Backlash`:
    the model is solved at the actuation of ``delay`` earlier, interpolated in time between
    the rows); one value for all tubes, written to ``[actuation]`` as ``delay``. Needs the
    data's time stamps.
``sensor``
    the tracker sensor's offset ``d`` from the tube tip, in the innermost tube's material
    frame at its distal end (`actuation.Sensor`): the measured point is
    ``p(L) + R(L) Rz(theta_n(L)) d``; 3 components. ``sensor_axial`` fits only the
    component along the tip tangent. Written to the robot file's ``[sensor]`` table.
``gravity``
    a distributed force (N/m, base frame, uniform along the robot: its weight, in the
    robot file's stiffness scale, which unloaded data do not fix). Written to the robot
    file's ``[loads]`` table.

Fitted parameters are named as in `parameters` (``outer.1.curvature``, ``middle.2.uy``,
``inner.stiffness_ratio``, ``inner.beta_offset``; ``base.position.x``, ``delay``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..description.errors import InputError
from ..description.loads import Loads
from ..description.measurement import Backlash, Sensor
from ..description.parameters import parameter_name, tube_sections
from ..description.robot import SECTION_PARAMS, Base, Robot
from ..model.lazy_casadi import ca
from .datasets import Dataset

FIT_GROUPS = ("base", "curvature", "stiffness", "poisson", "transmission", "offsets", "lengths",
              "transitions",
              "gradient", "backlash", "play", "delay",
              "sensor", "sensor_axial", "gravity")
NP = len(SECTION_PARAMS)


# --------------------------------------------------------------------------- rotations

def hat(v) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], dtype=float)


def rotation_from_vector(phi) -> np.ndarray:
    """Rodrigues: exp(hat(phi))."""
    phi = np.asarray(phi, dtype=float)
    angle = float(np.linalg.norm(phi))
    K = hat(phi)
    if angle < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(angle) / angle * K + (1 - math.cos(angle)) / angle ** 2 * K @ K


def left_jacobian(phi) -> np.ndarray:
    """SO(3)'s J_l: ``exp(hat(phi + d)) = exp(hat(J_l d)) exp(hat(phi))`` to first order."""
    t, K = float(np.linalg.norm(phi)), hat(phi)
    if t < 1e-8:
        return np.eye(3) + K / 2
    return np.eye(3) + (1 - math.cos(t)) / t ** 2 * K + (t - math.sin(t)) / t ** 3 * K @ K


def rotation_vector(R) -> np.ndarray:
    """log of a rotation matrix as an axis-angle vector."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R) - 1) / 2, -1, 1)
    angle = math.acos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    if angle < 1e-9:
        return w
    if math.pi - angle < 1e-6:  # near pi: from the symmetric part
        axis = np.sqrt(np.clip((np.diag(R) + 1) / 2, 0, None))
        k = int(np.argmax(axis))
        axis = (R[:, k] + R[k, :]) / 2 / max(axis[k], 1e-12)
        axis[k] = np.sqrt(max((R[k, k] + 1) / 2, 0))
        return angle * axis / np.linalg.norm(axis)
    return angle / math.sin(angle) * w


# --------------------------------------------------------------------------- parametrisation

@dataclass(frozen=True)
class FitParameter:
    name: str
    group: str
    unit: str
    """SI unit of ``value``."""
    display: tuple[str, float]
    """(unit, factor) for human-readable output: value * factor in unit (`DISPLAY`)."""
    lower: float = -math.inf
    """The physical range of the value (`BOUNDS`); the fit stays inside it."""
    upper: float = math.inf


#: The unit (and factor) each SI unit's values are shown in (`FitParameter.display`).
DISPLAY = {"rad": ("deg", 180 / math.pi), "m": ("mm", 1e3), "s": ("ms", 1e3), "1": ("", 1.0),
           "1/m": ("1/m", 1.0), "N/m": ("N/m", 1.0)}


#: The physical ranges of the fitted values, by group: NiTi's Poisson ratio; a tube's
#: bending stiffness relative to the outer tube's within a factor of 4 of its nominal
#: ratio (wall and modulus tolerances); precurvatures within 50 % of nominal (shape
#: setting); curved lengths within 50 %; a curvature gradient that does not reverse the
#: curvature; plays, delay >= 0; a transmission stiffening of at least 1 (a guide or
#: collet can only stiffen the tube behind the base).
BOUNDS = {"poisson": (0.0, 0.5), "stiffness": (0.25, 4.0), "curvature": 0.5, "lengths": 0.5,
          "gradient": (-1.0, 1.0), "backlash": (0.0, math.inf), "play": (0.0, math.inf),
          "delay": (0.0, math.inf), "transmission": (1.0, 100.0)}


def parse_fit(text) -> tuple[str, ...]:
    """'base,curvature,...' (or a list) -> validated group names, in canonical order."""
    try:
        items = text.split(",") if isinstance(text, str) else list(text)
        items = [s.strip() for s in items if s.strip()]
    except (TypeError, AttributeError):
        raise InputError("groups", f"must be group names (text, or a list of them), e.g. "
                                   f"'base,curvature'; allowed: {', '.join(FIT_GROUPS)}") from None
    aliases = {"poisson_ratio": "poisson", "stiffness_ratios": "stiffness", "offset": "offsets"}
    out = []
    for item in items:
        item = aliases.get(item, item)
        if item not in FIT_GROUPS:
            raise InputError("groups", f"unknown parameter group '{item}'; allowed: "
                                      f"{', '.join(FIT_GROUPS)}")
        out.append(item)
    if not out:
        raise InputError("groups", f"give at least one of {', '.join(FIT_GROUPS)}")
    return tuple(g for g in FIT_GROUPS if g in out)


class Parametrisation:
    """The fitted vector ``x = [base (6), mechanics, extras]`` and its map onto a `Robot`.

    The base part is a rotation vector ``phi`` (the rotation ``exp(hat(phi)) R0``, ``R0``
    the initial one) and the translation (m). The mechanics map onto
    ``Robot.params()`` by a CasADi expression (so its Jacobian is AD, exact). The extras
    (``self.extras``: play widths, sensor offset components, distributed force components)
    act on the actuation (`actuation`), the measured point (`sensor`) and the loads
    (`loads`).
    """

    def __init__(self, robot: Robot, groups, data: Dataset, backlash: Backlash | None = None,
                 sensor: Sensor | None = None, loads: Loads | None = None):
        self.robot0 = robot
        self.groups = tuple(groups)
        self.notes: list[str] = []
        self.params: list[FitParameter] = []
        self._x0: list[float] = []
        self._syms: list = []
        if "base" in self.groups:
            for c in "xyz":
                self._add(f"base.rotation.{c}", "base", "rad", 0.0)
            for j, c in enumerate("xyz"):
                self._add(f"base.position.{c}", "base", "m", robot.base.position[j])
        self.n_base = len(self._x0)
        # The mechanics: section parameters as expressions, from the nominal numbers; each
        # group (in this order) changes them.
        nominal = robot.params().reshape(-1, NP)
        self._secs = [[[ca.SX(float(v)) for v in nominal[k]]
                       for k in tube_sections(self.robot0, i)] for i in range(robot.n)]
        self._curved = [[j for j, sec in enumerate(t.sections) if sec.curvature != (0.0, 0.0)]
                        for t in robot.tubes]
        self._runs = self._curved_runs()
        self._distal_lengths: dict[int, int] = {}  # tube -> index in x (`_fit_lengths`)
        for group, fit in (("curvature", self._fit_curvature), ("gradient", self._fit_gradient),
                           ("stiffness", self._fit_stiffness), ("poisson", self._fit_poisson),
                           ("transmission", self._fit_transmission),
                           ("offsets", self._fit_offsets)):
            if group in self.groups:
                fit(data)
        if {"lengths", "transitions"} & set(self.groups):
            self._fit_lengths(data)
        # Telescoping over the training rows: max over rows of d_i - d_{i+1} is
        # gap[i] + L_i - L_{i+1}.
        self._gap = [float(np.max(data.beta[:, i] - data.beta[:, i + 1]))
                     for i in range(robot.n - 1)]
        self.n_map = len(self._syms)
        theta = ca.vertcat(*self._syms) if self._syms else ca.SX(0, 1)
        vec = ca.vertcat(*[v for tube_secs in self._secs for sec in tube_secs for v in sec])
        self._map = ca.Function("fit_params", [theta], [vec, ca.jacobian(vec, theta)])
        # The rest acts on the actuation, the measured point or the loads, not on
        # Robot.params(): play widths, sensor offset, distributed force come last, each
        # entry ``(kind, index)`` in ``self.extras``.
        self.backlash0 = np.zeros(robot.n) if backlash is None else np.array(backlash.alpha)
        self.play0 = np.zeros(robot.n) if backlash is None else \
            np.array(backlash.beta_widths)
        self.delay0 = np.zeros(1) if backlash is None else np.array([backlash.delay])
        self.sensor0 = np.zeros(3) if sensor is None else np.array(sensor.offset)
        self.force0 = np.zeros(3) if loads is None else np.array(loads.distributed_force)
        self.extras: list[tuple[str, int]] = []
        self._fit_extras(data)
        self.x0 = np.array(self._x0, dtype=float)
        if not self.params:
            raise InputError("groups", f"nothing to fit in {', '.join(self.groups)} on "
                                       f"'{robot.name}'" + "".join(f"; {note}" for note in
                                                                    self.notes)
                             + f" (groups: {', '.join(FIT_GROUPS)})")
        self.lower = np.array([q.lower for q in self.params])
        self.upper = np.array([q.upper for q in self.params])

    def _add(self, name, group, unit, value, lower=-math.inf, upper=math.inf, extra=None):
        """A fitted value in ``unit`` (shown in `DISPLAY`'s): a symbol of the mechanics' map
        (returned), or with ``extra`` (an index) the entry ``(group, extra)`` of `extras`, or
        (the base) neither."""
        self.params.append(FitParameter(name, group, unit, DISPLAY[unit], lower, upper))
        self._x0.append(float(value))
        if extra is not None:
            self.extras.append((group, extra))
        elif group != "base":
            s = ca.SX.sym(name.replace(".", "_").replace("'", ""))
            self._syms.append(s)
            return s
        return None

    def _curved_runs(self) -> list[list[list[int]]]:
        """Per tube, its runs of curved sections fitted as one: with 'gradient', consecutive
        sections of equal nominal precurvature (one curved section cut into pieces) share one
        vector."""
        runs: list[list[list[int]]] = []
        for i, tube in enumerate(self.robot0.tubes):
            runs.append([])
            for j in self._curved[i]:
                if "gradient" in self.groups and runs[i] and runs[i][-1][-1] == j - 1 and \
                        tube.sections[j].curvature == tube.sections[j - 1].curvature:
                    runs[i][-1].append(j)
                else:
                    runs[i].append([j])
        return runs

    def _fit_curvature(self, data):
        for i, tube in enumerate(self.robot0.tubes):
            for run in self._runs[i]:
                j = run[0]
                ux, uy = tube.sections[j].curvature
                if i == 0 and j == self._curved[0][0] and "base" in self.groups:
                    mag = math.hypot(ux, uy)
                    name = parameter_name(self.robot0, i, "curvature", j)
                    k = self._add(name, "curvature", "1/m", mag,
                                  (1 - BOUNDS["curvature"]) * mag, (1 + BOUNDS["curvature"]) * mag)
                    vx, vy = k * (ux / mag), k * (uy / mag)
                    self.notes.append(f"the direction of {tube.name}'s curvature (section "
                                      f"{j + 1}) is held: with the base fitted, a common "
                                      "rotation of all tubes about z is the base's")
                else:
                    d = BOUNDS["curvature"] * math.hypot(ux, uy)
                    name = parameter_name(self.robot0, i, "ux", j)
                    vx = self._add(name, "curvature", "1/m", ux, ux - d, ux + d)
                    name = parameter_name(self.robot0, i, "uy", j)
                    vy = self._add(name, "curvature", "1/m", uy, uy - d, uy + d)
                for jj in run:
                    self._secs[i][jj][1], self._secs[i][jj][2] = vx, vy

    def _fit_gradient(self, data):
        for i, tube in enumerate(self.robot0.tubes):
            run = self._runs[i][-1] if self._runs[i] else []
            if len(run) < 2 or run[-1] != len(tube.sections) - 1:
                self.notes.append(f"curvature gradient of {tube.name} not fitted: its "
                                  "distal curved run is one section (cut it into pieces)")
                continue
            name = parameter_name(self.robot0, i, "curvature_gradient")
            g = self._add(name, "gradient", "1", 0.0, *BOUNDS["gradient"])
            lens = [tube.sections[jj].length for jj in run]
            total = sum(lens)
            for jj, mid in zip(run, np.cumsum(lens) - np.array(lens) / 2):
                factor = 1 + g * (mid / total - 0.5)
                sec = self._secs[i][jj]
                sec[1:3] = [u * factor for u in sec[1:3]]  # ux, uy

    def _fit_stiffness(self, data):
        # (of the distal sections: a stiffened transmission behind the base is apart)
        k1 = self.robot0.tubes[0].sections[-1].bending_stiffness
        for i in range(1, self.robot0.n):
            tube = self.robot0.tubes[i]
            ratio0 = tube.sections[-1].bending_stiffness / k1
            lo, hi = BOUNDS["stiffness"]
            name = parameter_name(self.robot0, i, "stiffness_ratio")
            r = self._add(name, "stiffness", "1", ratio0, lo * ratio0, hi * ratio0)
            for sec in self._secs[i]:
                sec[3:5] = [k * (r / ratio0) for k in sec[3:5]]  # kxy, kz

    def _fit_poisson(self, data):
        ratios = [s.bending_stiffness / s.torsional_stiffness - 1
                  for t in self.robot0.tubes for s in t.sections]
        nu0 = float(np.clip(np.mean(ratios), *BOUNDS["poisson"]))
        nu = self._add("poisson_ratio", "poisson", "1", nu0, *BOUNDS["poisson"])
        for tube_secs in self._secs:
            for sec in tube_secs:
                sec[4] = sec[3] / (1 + nu)

    def _fit_transmission(self, data):
        robot = self.robot0
        for i, tube in enumerate(robot.tubes):
            # The sections behind the base in every training row: the transmission.
            behind = [j for j, end in enumerate(np.cumsum(robot.section_lengths[i]))
                      if float(np.max(data.beta[:, i])) + end <= 1e-12]
            if not behind:
                self.notes.append(f"transmission of {tube.name} not fitted: none of its "
                                  "sections lies behind the base in every training row")
                continue
            name = parameter_name(self.robot0, i, "transmission_stiffening")
            f = self._add(name, "transmission", "1", 1.0, *BOUNDS["transmission"])
            for j in behind:
                self._secs[i][j][3:5] = [k * f for k in self._secs[i][j][3:5]]  # kxy, kz
            self.notes.append(
                f"transmission of {tube.name}: the stiffness of its first "
                f"{1e3 * sum(robot.section_lengths[i][:len(behind)]):.4g} mm (behind the "
                "base in every training row: carriage, collet, guides) times the fitted "
                "factor; torsion and bending together, their ratio kept")

    def _fit_offsets(self, data):
        for i, tube in enumerate(self.robot0.tubes):
            if "curvature" in self.groups and self._curved[i]:
                self.notes.append(f"alpha offset of {tube.name} not fitted: it is the "
                                  "direction of its fitted curvature vector(s)")
            elif i == 0 and "base" in self.groups:
                self.notes.append(f"alpha offset of {tube.name} not fitted: with the base "
                                  "fitted it is the base's rotation about z")
            elif self._curved[i]:
                a = self._add(parameter_name(self.robot0, i, "alpha_offset"), "offsets", "rad",
                              0.0)
                c, s = ca.cos(a), ca.sin(a)
                for j in self._curved[i]:
                    ux, uy = self._secs[i][j][1], self._secs[i][j][2]
                    self._secs[i][j][1] = c * ux - s * uy
                    self._secs[i][j][2] = s * ux + c * uy
        for i, tube in enumerate(self.robot0.tubes):
            column = data.beta[:, i]
            if np.ptp(column) <= 1e-9:
                self.notes.append(f"beta offset of {tube.name} not fitted: its beta is "
                                  f"constant ({column[0]:.6g} m) in the training data, so an "
                                  "offset is a change of the tube's length")
                continue
            name = parameter_name(self.robot0, i, "beta_offset")
            b = self._add(name, "offsets", "m", 0.0)
            self._secs[i][0][0] = self._secs[i][0][0] + b

    def _fit_lengths(self, data):
        """Curved lengths ('lengths'; 'transitions': only where the transition moves); the
        distal-end-moving ones go into ``_distal_lengths``."""
        only_transitions = "lengths" not in self.groups
        for i, tube in enumerate(self.robot0.tubes):
            j = len(tube.sections) - 1
            if not self._curved[i] or self._curved[i][-1] != j:
                self.notes.append(f"curved length of {tube.name} not fitted: its distal "
                                  "section is straight")
                continue
            L0 = tube.sections[j].length
            straight = j >= 1 and tube.sections[j - 1].curvature == (0.0, 0.0)
            transition = float(np.max(data.beta[:, i])) + \
                sum(sec.length for sec in tube.sections[:j])
            moves = straight and transition > 1e-12
            if only_transitions and not moves:
                self.notes.append(f"curved length of {tube.name} not fitted (transitions):"
                                  " its straight/curved transition is not in front of the "
                                  "base in any training row")
                continue
            name = parameter_name(self.robot0, i, "curved_length")
            lc = self._add(name, "lengths", "m", L0,
                           (1 - BOUNDS["lengths"]) * L0, (1 + BOUNDS["lengths"]) * L0)
            self._secs[i][j][0] = self._secs[i][j][0] + (lc - L0)
            if moves:
                self._secs[i][j - 1][0] = self._secs[i][j - 1][0] - (lc - L0)
                self.notes.append(f"curved length of {tube.name}: its straight section "
                                  "gives up what the curved one gains (the transition "
                                  "moves, the tube's length is held)")
            else:
                self._distal_lengths[i] = len(self._x0) - 1
                why = "it has no straight section before it" if not straight else \
                    (f"its transition lies at or behind the base in every training row "
                     f"(at most {1e3 * transition:.4g} mm)")
                self.notes.append(f"curved length of {tube.name}: {why}, so only the "
                                  "curved length changes (the tube's distal end moves)")

    def _fit_extras(self, data):
        """Play widths, delay, sensor offset, distributed force (`extras`)."""
        robot = self.robot0
        if "backlash" in self.groups:
            for i, tube in enumerate(robot.tubes):
                if np.ptp(np.unwrap(data.alpha[:, i])) <= 1e-9:
                    self.notes.append(f"backlash of {tube.name} not fitted: its alpha is "
                                      "constant in the training data")
                    continue
                name = parameter_name(self.robot0, i, "backlash")
                self._add(name, "backlash", "rad", self.backlash0[i], *BOUNDS["backlash"], extra=i)
        if "play" in self.groups:
            for i, tube in enumerate(robot.tubes):
                if np.ptp(data.beta[:, i]) <= 1e-9:
                    self.notes.append(f"translational play of {tube.name} not fitted: its beta "
                                      "is constant in the training data")
                    continue
                name = parameter_name(self.robot0, i, "play")
                self._add(name, "play", "m", self.play0[i], *BOUNDS["play"], extra=i)
        if "delay" in self.groups:
            if data.history_time is None:
                raise InputError("groups", f"delay needs the data's time stamps, and "
                                          f"'{data.source}' has none (csv format: a 'time' "
                                          "column, s)")
            self._add("delay", "delay", "s", self.delay0[0], *BOUNDS["delay"], extra=0)
        if "sensor" in self.groups and "sensor_axial" in self.groups:
            raise InputError("groups", "give sensor (all 3 offset components) or sensor_axial "
                                      "(the one along the tip tangent), not both")
        comps = (0, 1, 2) if "sensor" in self.groups else (2,) if "sensor_axial" in \
            self.groups else ()
        for c in comps:
            self._add(f"sensor.offset.{'xyz'[c]}", "sensor", "m", self.sensor0[c], extra=c)
        if "gravity" in self.groups:
            for c in range(3):
                self._add(f"distributed_force.{'xyz'[c]}", "gravity", "N/m", self.force0[c],
                          extra=c)

    @property
    def size(self) -> int:
        return len(self.params)

    def robot_params(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(Robot.params() vector, its Jacobian w.r.t. the non-base part of x)."""
        vec, jac = self._map(np.asarray(x[self.n_base:self.n_base + self.n_map], dtype=float))
        return np.asarray(vec).ravel(), np.asarray(jac)

    def _extra(self, x, kind, initial):
        out = initial.copy()
        start = self.n_base + self.n_map
        for k, (kk, i) in enumerate(self.extras):
            if kk == kind:
                out[i] = x[start + k]
        return out

    def project(self, x) -> np.ndarray:
        """``x`` clipped to every parameter's physical range (`BOUNDS`; within 1e-6 of a bound:
        on it), its curved lengths moved to keep the training rows telescoping."""
        x = np.clip(np.array(x, dtype=float), self.lower, self.upper)
        for b in (self.lower, self.upper):  # (trf only nears them, from inside)
            near = np.isfinite(b) & (np.abs(x - b) <= 1e-6 * np.maximum(1.0, np.abs(b)))
            x[near] = b[near]
        if self._distal_lengths:
            x = self._telescope(x)
        return x

    def _tube_lengths(self, x) -> np.ndarray:
        vec, _ = self.robot_params(x)
        vec = vec.reshape(-1, NP)
        return np.array([vec[list(tube_sections(self.robot0, i)), 0].sum()
                         for i in range(self.robot0.n)])

    def _telescope(self, x) -> np.ndarray:
        """``x`` with the distal-end-moving curved lengths moved (the least, in x) so that
        no tube ends beyond the next one in any training row."""
        for _ in range(self.robot0.n):  # a pass per tube pair settles a chain of ties
            moved = False
            for i in range(self.robot0.n - 1):
                L = self._tube_lengths(x)
                v = self._gap[i] + L[i] - L[i + 1]
                if v <= 0:
                    continue
                own = [k for k in (self._distal_lengths.get(i), self._distal_lengths.get(i + 1))
                       if k is not None]
                if not own:
                    continue  # not ours to fix: the step is rejected as before
                if len(own) == 2:
                    x[own[0]] -= v / 2
                    x[own[1]] += v / 2
                elif i in self._distal_lengths:
                    x[own[0]] -= v
                else:
                    x[own[0]] += v
                moved = True
            if not moved:
                break
        return x

    def backlash(self, x) -> Backlash:
        """The tubes' rotational and translational play at ``x`` (InputError if a width is
        negative)."""
        play = self._extra(x, "play", self.play0)
        return Backlash(tuple(self._extra(x, "backlash", self.backlash0)),
                        tuple(play) if any(play) or "play" in self.groups else (),
                        float(self._extra(x, "delay", self.delay0)[0]))

    def sensor(self, x) -> Sensor:
        return Sensor(tuple(self._extra(x, "sensor", self.sensor0)))

    def loads(self, x) -> Loads:
        return Loads(distributed_force=tuple(self._extra(x, "gravity", self.force0)))

    def actuation(self, x, data: Dataset) -> Actuated:
        """The actuation the model sees at the rows of ``data`` at ``x``, with its
        derivatives."""
        bl = self.backlash(x)
        rate = "delay" in self.groups
        a, da, a_delay = bl.effective_alpha(data, rate)
        if bl.beta or bl.delay or rate:  # play widths fitted (even at 0), or a delay
            b, db, b_delay = bl.effective_beta(data, rate)
        else:
            b, db, b_delay = data.beta, np.zeros_like(data.beta), None
        return Actuated(a, da, b, db, a_delay, b_delay)

    def robot(self, x, base_rotation: np.ndarray) -> Robot:
        """The robot at ``x``; the base rotation is ``exp(x_rot) base_rotation``."""
        vec, _ = self.robot_params(x)
        robot = self.robot0.with_params(vec)
        if self.n_base:
            rot = rotation_from_vector(x[:3]) @ base_rotation
            u, _, vt = np.linalg.svd(rot)  # re-orthonormalise
            rot = u @ vt
            robot = replace(robot, base=Base(tuple(float(v) for v in x[3:6]),
                                             tuple(tuple(float(v) for v in r) for r in rot)))
        return robot


class Actuated(NamedTuple):
    """The effective actuation at the rows of a dataset, (N, n) each."""

    alpha: np.ndarray
    alpha_width: np.ndarray
    """d alpha / d backlash width (per tube)."""
    beta: np.ndarray
    beta_width: np.ndarray
    """d beta / d translational play width (per tube)."""
    alpha_delay: np.ndarray | None
    """d alpha / d delay (None unless the delay is fitted or non-zero)."""
    beta_delay: np.ndarray | None


def split_at_base(robot: Robot, data: Dataset, margin: float = 1e-3) -> Robot:
    """``robot`` with the section of each tube that holds the most proximal base position of
    ``data`` (``-max beta``) cut there (into two of the same parameters, when the cut is at
    least ``margin`` from the section's ends): mechanically the same robot, whose first
    sections are behind the base in every row."""
    tubes = []
    for i, tube in enumerate(robot.tubes):
        cut, start, secs = -float(np.max(data.beta[:, i])), 0.0, []
        for sec in tube.sections:
            if start + margin < cut < start + sec.length - margin:
                secs += [replace(sec, length=cut - start),
                         replace(sec, length=start + sec.length - cut)]
            else:
                secs.append(sec)
            start += sec.length
        tubes.append(replace(tube, sections=tuple(secs)))
    return replace(robot, tubes=tuple(tubes))
