"""Validation against measured tips, and calibration on the same graph.

Validation (`validate`) solves every configuration of a `Dataset` in time order, each
warm-started from the previous one (the physical history: near a snapping region the
branch a real robot is on depends on where it came from), and compares the model's tip
(the robot's ``base`` pose applied) with the measured one.

Calibration (`calibrate`) is a nonlinear least-squares fit of the tip positions over a
training set of configurations, by `scipy.optimize.least_squares` (trust-region reflective,
inside `BOUNDS`). The Jacobian of every residual comes from the implicit-function-theorem
sensitivities of the forward solutions (`sensitivity.tip_sensitivity`: CasADi AD of the
discretised BVP) chained onto the fitted parameters, whose map to the robot's parameter
vector is itself a CasADi expression differentiated by AD: no finite differences.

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

The fit minimises the squared tip position errors ('l2') or, with ``loss='soft-l1'``, about
the sum of the tip errors; ``tangent_weight`` adds the tip tangents. The standard errors
are those of the Gauss-Newton covariance ``sigma^2 (J^T J)^-1`` with
``sigma^2 = SSR / (m - p)``; they assume independent residuals, which model error (correlated
along the trajectory) violates: read them as lower bounds.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from scipy.optimize import least_squares

from ..analysis.sensitivity import tip_sensitivity
from ..analysis.stability import stability
from ..backend.progress import progress as show_progress
from ..description.errors import InputError
from ..description.loads import ENCODER_TOLERANCE, Loads, project_actuation
from ..description.measurement import Backlash, Sensor
from ..description.parameters import parameter_name, tube_sections
from ..description.robot import SECTION_PARAMS, Base, Robot
from ..model.lazy_casadi import ca
from ..solvers.solve import graph_for, solve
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


# --------------------------------------------------------------------------- errors

def error_stats(values) -> dict:
    """mean, median, rms and max of ``values`` (NaN ignored)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": math.nan, "median": math.nan, "rms": math.nan, "max": math.nan}
    return {"mean": float(v.mean()), "median": float(np.median(v)),
            "rms": float(np.sqrt(np.mean(v ** 2))), "max": float(v.max())}


def angle_deg(a, b) -> np.ndarray:
    """Angle (deg) between unit vectors, row by row."""
    a, b = np.asarray(a), np.asarray(b)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


# --------------------------------------------------------------------------- forward solves

def _own_graph_guess(robot: Robot, beta, guess, model, method, loads=None):
    """``guess`` such that the solve lands on the default-resolution graph of ``beta``.

    `solve` keeps a warm start's graph when its resolution is close enough, so a solution's
    discretisation would depend on the path to it (and `tip_sensitivity`, which rebuilds the
    graph from the default resolution, would differentiate another discretisation). A guess
    from another graph is handed over by its base unknowns only, which solves on the
    default graph."""
    if guess is None or guess.graph_key is None:
        return guess
    key = graph_for(robot, beta, Loads() if loads is None else loads, model, method).key
    if guess.graph_key == key:
        return guess
    return replace(guess, graph_key=(None,) + tuple(guess.graph_key[1:]))


class Rows(NamedTuple):
    """The solves of a dataset's rows (`solve_rows`)."""

    solutions: list
    """Per row, its `Solution` (``converged`` False also for an invalid row)."""
    moved: np.ndarray
    """(N,) how far (m) each row's actuation was moved onto the feasible set (0: as given)."""
    invalid: list
    """Per row, why its actuation is not one the robot can take ('' when it is)."""


def solve_rows(robot: Robot, data: Dataset, *, alpha=None, beta=None, loads: Loads | None = None,
               model: str = "multi", method="shooting", guesses=None, first_guess=None,
               progress: bool = True, desc: str = "solve",
               tolerance: float = ENCODER_TOLERANCE) -> Rows:
    """Solve every configuration of ``data`` for ``robot``, in order.

    Each solve warm-starts from ``guesses[k]`` when given (the same configuration solved
    for nearby parameters), else from the previous row's solution (the physical history;
    the first row from ``first_guess``). A failed warm start is retried cold. ``alpha``
    (N, n) replaces the data's rotations, ``beta`` its translations (e.g. after a play
    model); ``loads`` act on every row. An actuation that breaks ``beta <= 0`` or the
    telescoping by at most ``tolerance`` (m: encoder-level) is moved onto the feasible set
    (`project_actuation`, ``moved``); one beyond it is reported (``invalid``, not
    converged) and the run goes on.
    """
    if data.n != robot.n:
        raise InputError("data", f"'{data.source}' has {data.n} tubes per configuration, the "
                                   f"robot '{robot.name}' has {robot.n}")
    alpha = data.alpha if alpha is None else alpha
    beta = data.beta if beta is None else beta
    loads = Loads() if loads is None else loads
    sols, prev = [], first_guess
    moved, invalid = np.zeros(len(data)), [""] * len(data)
    for k in show_progress(range(len(data)), desc=desc, unit="row",
                           show=None if progress else False):
        try:
            a_k, b_k, moved[k] = project_actuation(robot, alpha[k], beta[k], tolerance)
        except InputError as exc:  # (solved where it is moved to, for its shape; not used)
            invalid[k] = f"line {data.lines[k]}: {exc.field}: {exc.message}"
            a_k, b_k, moved[k] = project_actuation(robot, alpha[k], beta[k], math.inf)
        first = guesses[k] if guesses is not None and guesses[k] is not None else prev
        starts = [first] + ([prev] if prev is not None and prev is not first else []) + [None]
        for start in starts:  # the warm start, the previous row, then cold
            sol = solve(robot, a_k, b_k, loads, model=model, method=method,
                        guess=_own_graph_guess(robot, b_k, start, model, method, loads),
                        raise_on_failure=False)
            if sol.converged:
                break
        if invalid[k]:
            sol = replace(sol, converged=False)
        sols.append(sol)
        if sol.converged:
            prev = sol
    return Rows(sols, moved, invalid)


def sensor_points(sols, sensor: Sensor | None) -> np.ndarray:
    """(N, 3) offset of the measured point from the tip, base frame: R(L) Rz(theta_n(L)) d."""
    if sensor is None or sensor.is_zero:
        return np.zeros((len(sols), 3))
    d = np.asarray(sensor.offset)
    return np.array([s.R_tip @ d if s.converged else np.full(3, np.nan) for s in sols])


def tips_of(robot: Robot, data: Dataset, sols, sensor: Sensor | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """Model tip positions (the sensor's point, with ``sensor``) and tangents in the
    measurement frame, (N, 3) each."""
    Rb = np.asarray(robot.base.rotation)
    tb = np.asarray(robot.base.position)
    p = np.array([s.p[-1] for s in sols]) + np.outer(data.axial_shift, [0, 0, 1])
    p = p + sensor_points(sols, sensor)
    t = np.array([s.R[-1][:, 2] for s in sols])
    return p @ Rb.T + tb, t @ Rb.T


def _measurement_fields(backlash: Backlash | None, sensor: Sensor | None,
                        loads: Loads | None) -> dict:
    """The measurement model's values for JSON (None where there is none)."""
    return {"backlash": None if backlash is None else list(backlash.alpha),
            "translational_play": None if backlash is None else list(backlash.beta_widths),
            "delay": None if backlash is None else backlash.delay,
            "sensor_offset": None if sensor is None else list(sensor.offset),
            "distributed_force": None if loads is None else list(loads.distributed_force)}


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """Model against measurement, row by row (SI: m, deg)."""

    robot: Robot
    data: Dataset
    predicted: np.ndarray
    """(N, 3) model tips, measurement frame, NaN where the solve failed."""
    predicted_tangent: np.ndarray
    converged: np.ndarray
    tip_error: np.ndarray
    """(N,) |model tip - measured tip|, m (NaN where the solve failed)."""
    tangent_error: np.ndarray | None
    """(N,) angle between model and measured tip tangents, deg (None without tangents)."""
    seconds: float
    moved: np.ndarray
    """(N,) how far (m) each row's actuation was moved onto the feasible set (encoder-level
    violations of beta <= 0 or telescoping; 0: as measured)."""
    invalid: tuple
    """Per row, why its actuation is not one the robot can take ('' when it is)."""
    solutions: list = field(repr=False, default_factory=list)
    backlash: Backlash | None = None
    sensor: Sensor | None = None
    loads: Loads | None = None

    def stable(self) -> np.ndarray:
        """(N,) whether each converged row's equilibrium is stable (the Jacobi test; False
        where the solve failed)."""
        return np.array([bool(s.converged) and stability(s).stable for s in self.solutions])

    def flags(self) -> list[str]:
        """Per row: '' (as measured), 'projected by X m' or 'invalid: why'."""
        return [f"invalid: {why}" if why else f"projected by {d:.3g} m" if d else ""
                for d, why in zip(self.moved, self.invalid)]

    def worst(self, count: int = 5) -> list[dict]:
        """The ``count`` rows with the largest tip errors: row, line, error (m)."""
        order = [k for k in np.argsort(-np.nan_to_num(self.tip_error, nan=-1.0))
                 if np.isfinite(self.tip_error[k])][:count]
        return [{"row": int(self.data.rows[k]), "line": int(self.data.lines[k]),
                 "tip_error": float(self.tip_error[k])} for k in order]

    def table(self) -> dict:
        """Per row (columns): its data row and line, predicted and measured tip (m,
        measurement frame), error (m), converged, stable and flag."""
        return {"row": self.data.rows, "line": self.data.lines,
                **{c: self.predicted[:, i] for i, c in enumerate("xyz")},
                **{f"measured_{c}": self.data.tip[:, i] for i, c in enumerate("xyz")},
                "tip_error": self.tip_error, "converged": self.converged,
                "stable": self.stable(), "flagged": self.flags()}

    def summary(self) -> dict:
        flags = self.flags()
        out = {"robot": self.robot.name, "data": self.data.source, "rows": int(len(self.data)),
               "failed": int((~self.converged).sum()),
               "projected": sum(f.startswith("projected") for f in flags),
               "invalid": sum(f.startswith("invalid") for f in flags),
               **_measurement_fields(self.backlash, self.sensor, self.loads),
               "tip_error": error_stats(self.tip_error), "worst": self.worst()}
        out["tangent_error_deg"] = None if self.tangent_error is None else \
            error_stats(self.tangent_error)
        out["seconds"] = self.seconds
        return out


def validate(robot: Robot, data: Dataset, *, backlash: Backlash | None = None,
             sensor: Sensor | None = None, loads: Loads | None = None,
             model: str = "multi", method="shooting", first_guess=None, progress: bool = True,
             desc: str = "validate", follow: bool = True,
             tolerance: float = ENCODER_TOLERANCE) -> ValidationResult:
    """Solve every row of ``data`` in time order (warm-started) and compare tips.
    ``backlash``: the tubes' rotational and translational play (`actuation.Backlash`), run
    over the data's whole time history; ``sensor``: the measured point's offset from the tip
    (`actuation.Sensor`); ``loads``: acting on every row (e.g. a fitted weight). Where rows
    were skipped (``data.every(K)``), ``follow`` solves along the recorded actuations between
    them (`Dataset.path`), so the equilibria are those of the dense data, also where the
    robot is bistable. ``tolerance``: see `solve_rows`."""
    t0 = time.perf_counter()
    path, kept = data.path() if follow else (data, np.arange(len(data)))
    alpha = None if backlash is None else backlash.effective_alpha(path)[0]
    beta = None if backlash is None or not backlash.moves_beta else \
        backlash.effective_beta(path)[0]
    rows = solve_rows(robot, path, alpha=alpha, beta=beta, loads=loads, model=model,
                      method=method, first_guess=first_guess, progress=progress, desc=desc,
                      tolerance=tolerance)
    sols = [rows.solutions[k] for k in kept]
    pred, tang = tips_of(robot, data, sols, sensor)
    ok = np.array([s.converged for s in sols])
    pred[~ok] = np.nan
    tang[~ok] = np.nan
    err = np.linalg.norm(pred - data.tip, axis=1)
    terr = None if data.tangent is None else angle_deg(tang, data.tangent)
    if terr is not None:
        terr[~ok] = np.nan
    return ValidationResult(robot, data, pred, tang, ok, err, terr, time.perf_counter() - t0,
                            rows.moved[kept], tuple(rows.invalid[k] for k in kept), sols,
                            backlash, sensor, loads)


# --------------------------------------------------------------------------- parametrisation

@dataclass(frozen=True)
class FitParameter:
    name: str
    group: str
    unit: str
    """SI unit of ``value``."""
    display: tuple[str, float]
    """(unit, factor) for human-readable output: value * factor in unit."""
    lower: float = -math.inf
    """The physical range of the value (`BOUNDS`); the fit stays inside it."""
    upper: float = math.inf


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
    items = text.split(",") if isinstance(text, str) else list(text)
    items = [s.strip() for s in items if s.strip()]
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
                self._add(f"base.rotation.{c}", "base", "rad", ("deg", 180 / math.pi), 0.0)
            for j, c in enumerate("xyz"):
                self._add(f"base.position.{c}", "base", "m", ("mm", 1e3), robot.base.position[j])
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
            raise InputError("groups", "nothing to fit")
        self.lower = np.array([q.lower for q in self.params])
        self.upper = np.array([q.upper for q in self.params])

    def _add(self, name, group, unit, display, value, lower=-math.inf, upper=math.inf,
             extra=None):
        """A fitted value: a symbol of the mechanics' map (returned), or with ``extra``
        (``(kind, index)``) one of `extras`, or (the base) neither."""
        self.params.append(FitParameter(name, group, unit, display, lower, upper))
        self._x0.append(float(value))
        if extra is not None:
            self.extras.append(extra)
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
                    k = self._add(name, "curvature", "1/m", ("1/m", 1.0), mag,
                                  (1 - BOUNDS["curvature"]) * mag, (1 + BOUNDS["curvature"]) * mag)
                    vx, vy = k * (ux / mag), k * (uy / mag)
                    self.notes.append(f"the direction of {tube.name}'s curvature (section "
                                      f"{j + 1}) is held: with the base fitted, a common "
                                      "rotation of all tubes about z is the base's")
                else:
                    d = BOUNDS["curvature"] * math.hypot(ux, uy)
                    name = parameter_name(self.robot0, i, "ux", j)
                    vx = self._add(name, "curvature", "1/m", ("1/m", 1.0), ux,
                                   ux - d, ux + d)
                    name = parameter_name(self.robot0, i, "uy", j)
                    vy = self._add(name, "curvature", "1/m", ("1/m", 1.0), uy,
                                   uy - d, uy + d)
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
            g = self._add(name, "gradient", "1", ("", 1.0), 0.0,
                          *BOUNDS["gradient"])
            lens = [tube.sections[jj].length for jj in run]
            total = sum(lens)
            for jj, mid in zip(run, np.cumsum(lens) - np.array(lens) / 2):
                factor = 1 + g * (mid / total - 0.5)
                self._secs[i][jj][1] = self._secs[i][jj][1] * factor
                self._secs[i][jj][2] = self._secs[i][jj][2] * factor

    def _fit_stiffness(self, data):
        # (of the distal sections: a stiffened transmission behind the base is apart)
        k1 = self.robot0.tubes[0].sections[-1].bending_stiffness
        for i in range(1, self.robot0.n):
            tube = self.robot0.tubes[i]
            ratio0 = tube.sections[-1].bending_stiffness / k1
            lo, hi = BOUNDS["stiffness"]
            name = parameter_name(self.robot0, i, "stiffness_ratio")
            r = self._add(name, "stiffness", "1", ("", 1.0), ratio0,
                          lo * ratio0, hi * ratio0)
            for sec in self._secs[i]:
                sec[3] = sec[3] * (r / ratio0)
                sec[4] = sec[4] * (r / ratio0)

    def _fit_poisson(self, data):
        ratios = [s.bending_stiffness / s.torsional_stiffness - 1
                  for t in self.robot0.tubes for s in t.sections]
        nu0 = float(np.clip(np.mean(ratios), *BOUNDS["poisson"]))
        nu = self._add("poisson_ratio", "poisson", "1", ("", 1.0), nu0, *BOUNDS["poisson"])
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
            f = self._add(name, "transmission", "1",
                          ("", 1.0), 1.0, *BOUNDS["transmission"])
            for j in behind:
                self._secs[i][j][3] = self._secs[i][j][3] * f
                self._secs[i][j][4] = self._secs[i][j][4] * f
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
                              ("deg", 180 / math.pi), 0.0)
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
            b = self._add(name, "offsets", "m", ("mm", 1e3), 0.0)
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
            lc = self._add(name, "lengths", "m", ("mm", 1e3), L0,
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
                self._add(name, "backlash", "rad", ("deg", 180 / math.pi),
                          self.backlash0[i], *BOUNDS["backlash"], extra=("backlash", i))
        if "play" in self.groups:
            for i, tube in enumerate(robot.tubes):
                if np.ptp(data.beta[:, i]) <= 1e-9:
                    self.notes.append(f"translational play of {tube.name} not fitted: its beta "
                                      "is constant in the training data")
                    continue
                name = parameter_name(self.robot0, i, "play")
                self._add(name, "play", "m", ("mm", 1e3), self.play0[i],
                          *BOUNDS["play"], extra=("play", i))
        if "delay" in self.groups:
            if data.history_time is None:
                raise InputError("groups", f"delay needs the data's time stamps, and "
                                          f"'{data.source}' has none (csv format: a 'time' "
                                          "column, s)")
            self._add("delay", "delay", "s", ("ms", 1e3), self.delay0[0], *BOUNDS["delay"],
                      extra=("delay", 0))
        if "sensor" in self.groups and "sensor_axial" in self.groups:
            raise InputError("groups", "give sensor (all 3 offset components) or sensor_axial "
                                      "(the one along the tip tangent), not both")
        comps = (0, 1, 2) if "sensor" in self.groups else (2,) if "sensor_axial" in \
            self.groups else ()
        for c in comps:
            self._add(f"sensor.offset.{'xyz'[c]}", "sensor", "m", ("mm", 1e3), self.sensor0[c],
                      extra=("sensor", c))
        if "gravity" in self.groups:
            for c in range(3):
                self._add(f"distributed_force.{'xyz'[c]}", "gravity", "N/m", ("N/m", 1.0),
                          self.force0[c], extra=("gravity", c))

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


# --------------------------------------------------------------------------- calibration

@dataclass(frozen=True, eq=False)
class CalibrationResult:
    robot: Robot
    """The calibrated robot (offsets folded in, see the module docstring)."""
    parameters: list
    """Per fitted parameter: dict(name, group, unit, value, initial, std_error, display)."""
    groups: tuple[str, ...]
    notes: list
    train: ValidationResult
    test: ValidationResult | None
    history: list
    """Per accepted iterate (0: the start): dict(iteration, cost (sum of the squared
    residuals), tip_rms, tip_mean, lambda (None: scipy's trf has none), seconds)."""
    sigma: float
    """Residual standard deviation per coordinate (m; of the loss's residual for soft-l1)."""
    seconds: float
    fit_rows: int
    split: str
    loss: str = "l2"
    backlash: Backlash | None = None
    """The fitted (or given) rotational and translational play of the tubes; None without."""
    sensor: Sensor | None = None
    """The fitted (or given) sensor offset; None without one."""
    loads: Loads | None = None
    """The fitted (or given) distributed force; None without one."""
    unused: list = field(default_factory=list)
    """The training rows left out of the fit: dict(line, why)."""

    def to_dict(self) -> dict:
        return {"robot": self.robot.name, "groups": list(self.groups), "split": self.split,
                "fit_rows": self.fit_rows, "loss": self.loss, "unused_rows": self.unused,
                **_measurement_fields(self.backlash, self.sensor, self.loads),
                "parameters": self.parameters, "notes": self.notes,
                "sigma": self.sigma, "train": self.train.summary(),
                "test": None if self.test is None else self.test.summary(),
                "iterations": len(self.history) - 1, "history": self.history,
                "seconds": self.seconds}


LOSSES = ("l2", "soft-l1")


def _residuals(robot: Robot, data: Dataset, sols, tangent_weight: float,
               sensor: Sensor | None = None):
    pred, tang = tips_of(robot, data, sols, sensor)
    r = [(pred - data.tip).ravel()]
    if tangent_weight and data.tangent is not None:
        r.append(tangent_weight * (tang - data.tangent).ravel())
    return np.concatenate(r)


def _robust(r, J, loss: str, scale: float):
    """The least-squares form of ``loss`` on each 3-vector block of ``r``: 'l2' leaves it;
    'soft-l1' maps a block e to rho = e (|e|^2 + scale^2)^(-1/4), so that |rho|^2 is about
    |e| for |e| >> scale (the sum then is the sum of the tip errors, whose mean is what a
    user reads), with the exact Jacobian of that map."""
    if loss == "l2":
        return r, J
    e = r.reshape(-1, 3)
    q = np.sum(e ** 2, axis=1) + scale ** 2
    f = q ** -0.25
    rho = (e * f[:, None]).ravel()
    if J is None:
        return rho, None
    Jb = J.reshape(e.shape[0], 3, -1)
    proj = np.einsum("ki,kj->kij", e, e) / (2 * q)[:, None, None]
    M = (np.eye(3)[None] - proj) * f[:, None, None]
    return rho, np.einsum("kij,kjp->kip", M, Jb).reshape(J.shape)


def point_sensitivity(sol, sensor: Sensor | None):
    """IFT sensitivities at ``sol`` (base frame, per unit of each graph parameter):
    (d measured point / d par (3, npar), d tip tangent / d par (3, npar)). The measured
    point is ``p(L) + R_tip d``; the tip frame ``R_tip = R(L) Rz(theta_n(L))`` moves by a
    small rotation ``dphi`` (``dR_tip = hat(dphi) R_tip``)."""
    sens = tip_sensitivity(sol)
    R, rot = sol.R[-1], sens.rotation
    point = sens.position.copy()
    if sensor is not None and not sensor.is_zero:
        v = sol.R_tip @ np.asarray(sensor.offset)
        point -= hat(v) @ rot
    tangent = np.cross(rot, R[:, 2], axis=0)
    return point, tangent


def _jacobian(par: Parametrisation, x, robot: Robot, data: Dataset, sols, tangent_weight: float,
              loads: Loads, progress: bool, act: Actuated, sensor: Sensor | None = None):
    """d residual / d x, (3N [+ 3N], p), by IFT/AD sensitivities and the chain rule.
    ``act``: the effective actuation at ``x`` with its derivatives w.r.t. the play widths
    and the delay; ``sensor``: the measured point's offset at ``x``."""
    n = robot.n
    _, dparams = par.robot_params(x)
    Rb = np.asarray(robot.base.rotation)
    N = len(sols)
    use_t = bool(tangent_weight) and data.tangent is not None
    Jp = np.zeros((N, 3, par.size))
    Jt = np.zeros((N, 3, par.size))
    k0 = 2 * n
    kl = 2 * n + len(robot.params())  # the loads; the distributed force at kl + 12..15
    offsets = sensor_points(sols, sensor)
    start = par.n_base + par.n_map
    Jl = left_jacobian(x[:3]) if par.n_base else None  # d (left rotation) / d phi
    for k, sol in enumerate(show_progress(sols, desc="sensitivities", unit="row",
                                          show=None if progress else False)):
        P, T = point_sensitivity(sol, sensor)
        p_base = sol.p[-1] + np.array([0, 0, data.axial_shift[k]]) + offsets[k]
        t_base = sol.R[-1][:, 2]
        if par.n_base:
            Jp[k, :, 0:3] = -hat(Rb @ p_base) @ Jl
            Jp[k, :, 3:6] = np.eye(3)
            Jt[k, :, 0:3] = -hat(Rb @ t_base) @ Jl
        if dparams.shape[1]:
            cols = slice(par.n_base, start)
            Jp[k, :, cols] = Rb @ P[:, k0:k0 + dparams.shape[0]] @ dparams
            Jt[k, :, cols] = Rb @ T[:, k0:k0 + dparams.shape[0]] @ dparams
        frame = sol.R_tip
        for c, (kind, i) in enumerate(par.extras):
            col = start + c
            if kind == "backlash":  # d tip / d alpha_i * d alpha_i / d width_i
                Jp[k, :, col] = Rb @ P[:, i] * act.alpha_width[k, i]
                Jt[k, :, col] = Rb @ T[:, i] * act.alpha_width[k, i]
            elif kind == "play":  # d tip / d beta_i * d beta_i / d width_i
                Jp[k, :, col] = Rb @ P[:, n + i] * act.beta_width[k, i]
                Jt[k, :, col] = Rb @ T[:, n + i] * act.beta_width[k, i]
            elif kind == "delay":  # sum over tubes of d tip / d (alpha, beta) * d . / d delay
                rate = np.concatenate([act.alpha_delay[k], act.beta_delay[k]])
                Jp[k, :, col] = Rb @ P[:, :2 * n] @ rate
                Jt[k, :, col] = Rb @ T[:, :2 * n] @ rate
            elif kind == "sensor":
                Jp[k, :, col] = Rb @ frame[:, i]
            elif kind == "gravity":
                Jp[k, :, col] = Rb @ P[:, kl + 12 + i]
                Jt[k, :, col] = Rb @ T[:, kl + 12 + i]
    J = [Jp.reshape(3 * N, -1)]
    if use_t:
        J.append(tangent_weight * Jt.reshape(3 * N, -1))
    return np.vstack(J)


def calibrate(robot: Robot, train: Dataset, groups, *, test: Dataset | None = None,
              model: str = "multi", method="shooting", tangent_weight: float = 0.0,
              loss: str = "l2", loss_scale: float = 1e-3, backlash: Backlash | None = None,
              sensor: Sensor | None = None, loads: Loads | None = None, max_iter: int = 30,
              tol: float = 1e-6, fit_every: int = 1, tolerance: float = ENCODER_TOLERANCE,
              progress: bool = True, log=None, name: str | None = None,
              split: str = "") -> CalibrationResult:
    """Fit ``groups`` of ``robot`` to the measured tips of ``train`` (`least_squares`, trf,
    inside `BOUNDS`; AD Jacobian; on every ``fit_every``-th row only); validate the result
    on ``train`` and ``test``.

    Every training row stays an actuation the robot can take (within the encoder
    ``tolerance``, m, of `solve_rows`) under the fitted parameters: a step that would break
    that for a row (e.g. beta offsets past a telescoping limit), make the robot invalid or
    fail a solve is refused (a NaN residual: the trust region shrinks; noted). Rows that
    cannot be used (infeasible as measured, or whose solve fails at the start) are left out
    of the fit and listed (``unused``); the fit is never lost to them. It stops after
    ``max_iter`` accepted steps (0: none), a relative cost decrease below ``tol`` (``ftol``)
    or a step that moves no parameter by 1e-3 of its size (of 1e-3 for smaller ones).

    ``tangent_weight`` (m per rad) adds the tip tangents to the residual. ``loss``: 'l2'
    (least squares of the tip position errors) or 'soft-l1' (about the sum of the tip errors,
    less pulled by the rows no quasistatic model reproduces; ``loss_scale``, m, is where
    it turns from quadratic to linear). ``backlash``: the tubes' rotational play to start
    from (fitted with the groups 'backlash' and 'play', else held); ``sensor``, ``loads``:
    the sensor offset and distributed force to start from (fitted with 'sensor' or
    'sensor_axial', and 'gravity', else held). ``log`` takes one line of progress
    text (default: stderr when ``progress``).
    """
    t_start = time.perf_counter()
    groups = parse_fit(groups)
    if log is None:
        log = (lambda msg: print(msg, file=sys.stderr)) if progress else (lambda msg: None)
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 0:
        raise InputError("max_iter", f"must be an integer >= 0, got {max_iter!r}")
    if not (isinstance(tangent_weight, (int, float)) and math.isfinite(tangent_weight)
            and tangent_weight >= 0):
        raise InputError("tangent_weight", f"must be a number >= 0, got {tangent_weight!r}")
    if loss not in LOSSES:
        raise InputError("loss", f"unknown loss '{loss}'; allowed: {', '.join(LOSSES)}")
    if not (isinstance(loss_scale, (int, float)) and loss_scale > 0):
        raise InputError("loss_scale", f"must be a number > 0 (m), got {loss_scale!r}")
    if len(train) == 0:
        raise InputError("train", "no training configurations")
    if "transmission" in groups:
        robot = split_at_base(robot, train)
    par = Parametrisation(robot, groups, train, backlash, sensor, loads)
    x0, base_rot = par.x0, np.asarray(robot.base.rotation, dtype=float)
    current = par.robot(x0, base_rot)
    # The rows that must stay feasible: every training row that is, as measured.
    keep_feasible = _feasible(current, par.actuation(x0, train), tolerance)
    fit_data, fit_rows = train.every(fit_every), np.arange(len(train))[::fit_every]
    start = validate(current, fit_data, backlash=par.backlash(x0), sensor=par.sensor(x0),
                     loads=par.loads(x0), model=model, method=method, progress=progress,
                     desc="initial solves", tolerance=tolerance)
    sols, ok = start.solutions, start.converged
    unused = [{"line": int(line), "why": why or "no equilibrium found at the start"}
              for line, why, o in zip(fit_data.lines, start.invalid, ok) if not o]
    if not ok.all():
        log(f"leaving out {int((~ok).sum())} training rows that cannot be used (lines "
            f"{', '.join(str(v) for v in fit_data.lines[~ok][:10])}): invalid actuations or "
            "no equilibrium at the start")
        fit_data, fit_rows = fit_data.subset(ok), fit_rows[ok]
        sols = [s for s, o in zip(sols, ok) if o]
    N = len(fit_data)
    if 3 * N <= par.size:
        raise InputError("train", f"{N} configurations cannot determine {par.size} parameters")

    history, path = [], []  # (path: the last two accepted points' evaluations)
    tried = scipy_z = stop = limit = None  # (limit: the line of a training row that refused)

    def at(x, sols=None):
        """The fit at ``par.project(x)`` (the start: at ``x``, its ``sols``), kept for the
        next call: dict(key, x, robot, act, sols, r, rho (None: refused), J)."""
        nonlocal tried, limit
        if tried is not None and np.array_equal(tried["key"], x):
            return tried
        y = x if sols is not None else par.project(x)
        e = tried = {"key": np.array(x, dtype=float), "x": y, "rho": None, "J": None}
        try:
            rob = par.robot(y, base_rot)
            act = par.actuation(y, train)  # (the play runs over the whole history anyway)
            broken = np.flatnonzero(keep_feasible & ~_feasible(rob, act, tolerance))
            if len(broken):
                limit = int(train.lines[broken[0]])
                return e
            act = Actuated._make(None if a is None else a[fit_rows] for a in act)
            sols = sols or solve_rows(
                rob, fit_data, alpha=act.alpha, beta=act.beta, loads=par.loads(y), model=model,
                method=method, guesses=path[-1]["sols"], progress=progress,
                desc=f"iteration {len(history)}", tolerance=tolerance).solutions
        except InputError:  # e.g. a robot the step makes invalid
            return e
        if all(s.converged for s in sols):
            r = _residuals(rob, fit_data, sols, tangent_weight, par.sensor(y))
            e.update(robot=rob, act=act, sols=sols, r=r, rho=_robust(r, None, loss, loss_scale)[0])
        return e

    def jac(e):  # (scipy asks at its start and at every accepted point)
        if e["J"] is None:
            J = _jacobian(par, e["x"], e["robot"], fit_data, e["sols"], tangent_weight,
                          par.loads(e["x"]), progress, e["act"], par.sensor(e["x"]))
            e["J"] = _robust(e["r"], J, loss, loss_scale)[1]
        return e["J"]

    def record(e):
        tips = e["r"][:3 * N].reshape(-1, 3)
        path[:] = [*path[-1:], e]
        history.append({"iteration": len(history), "cost": float(e["rho"] @ e["rho"]),
                        "tip_rms": math.sqrt(float(np.mean(np.sum(tips ** 2, axis=1)))),
                        "tip_mean": float(np.mean(np.linalg.norm(tips, axis=1))),
                        "lambda": None, "seconds": time.perf_counter() - t_start})
        h = history[-1]
        log(f"iteration {h['iteration']}: tip error mean {1e3 * h['tip_mean']:.4f} mm, RMS "
            f"{1e3 * h['tip_rms']:.4f} mm" + (f"; relative decrease "
            f"{1 - h['cost'] / history[-2]['cost']:.2e}" if len(path) > 1 else ""))

    def fun(z):
        nonlocal scipy_z
        scipy_z = np.array(z) if scipy_z is None else scipy_z  # (its start, inside the bounds)
        rho = at(x_of(z))["rho"]
        return np.full(path[-1]["rho"].size, np.nan) if rho is None else rho

    def step(intermediate_result):  # after every trf iteration
        nonlocal scipy_z, stop
        if np.array_equal(intermediate_result.x, scipy_z):
            return  # (no step accepted)
        scipy_z = np.array(intermediate_result.x)
        record(at(x_of(scipy_z)))
        y = path[-1]["x"]
        small = np.max(np.abs(y - path[-2]["x"]) / np.maximum(np.abs(y), 1e-3)) < 1e-3
        stop = "max_iter reached" if len(history) > max_iter else \
            "the parameters stopped moving" if small else None
        if stop:
            raise StopIteration

    log(f"calibrate: {par.size} parameters, {N} configurations, loss {loss}")
    record(at(x0, sols))
    # scipy's variables: z = 1 + scale (x - x0), scale the column norms of the Jacobian at the
    # start (z's steps in metres of tip). trf's first trust radius, the norm of its (scaled)
    # start, is then large (the first step Gauss-Newton's), not ~0 for parameters from 0.
    scale = np.linalg.norm(jac(path[0]), axis=0)
    scale[scale == 0] = 1.0
    x_of = lambda z: x0 + (z - 1) / scale  # noqa: E731
    if max_iter:  # (no gradient test, as before; xtol: no step left)
        fit = least_squares(fun, np.ones(par.size), lambda z: jac(at(x_of(z))) / scale,
                            bounds=(1 + scale * (par.lower - x0), 1 + scale * (par.upper - x0)),
                            method="trf", ftol=tol, gtol=None, x_scale="jac", callback=step)
        log(f"stopped after {len(history) - 1} iterations: {stop or fit.message}")
    x, current, rho, J = path[-1]["x"], path[-1]["robot"], path[-1]["rho"], jac(path[-1])
    notes = list(par.notes) + ([] if limit is None else [
        f"steps that would make training row line {limit} (or others) an actuation the robot "
        "cannot take (telescoping, beta <= 0) were refused: the fit may stop at that limit"])
    dof = max(rho.size - par.size, 1)
    sigma2 = float(rho @ rho) / dof
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    final = current if name is None else replace(current, name=name)
    parameters = []
    rv_final = rotation_vector(final.base.rotation)
    rv_initial = rotation_vector(robot.base.rotation)
    for k, p in enumerate(par.params):
        value, initial = float(x[k]), float(par.x0[k])
        if p.name.startswith("base.rotation"):
            c = "xyz".index(p.name[-1])
            value, initial = float(rv_final[c]), float(rv_initial[c])
        bound = "lower" if x[k] <= p.lower + 1e-9 * max(1.0, abs(p.lower)) else \
            "upper" if x[k] >= p.upper - 1e-9 * max(1.0, abs(p.upper)) else None
        parameters.append({"name": p.name, "group": p.group, "unit": p.unit, "value": value,
                           "initial": initial, "std_error": float(se[k]),
                           "display_unit": p.display[0], "display_factor": p.display[1],
                           "bounds": [p.lower, p.upper], "active_bound": bound})
    log("validating the calibrated robot (time order, warm-started)")
    final_backlash = par.backlash(x) if {"backlash", "play", "delay"} & set(groups) or \
        backlash is not None else None
    final_sensor = par.sensor(x) if {"sensor", "sensor_axial"} & set(groups) or \
        sensor is not None else None
    final_loads = par.loads(x) if "gravity" in groups or loads is not None else None
    extra = dict(backlash=final_backlash, sensor=final_sensor, loads=final_loads,
                 tolerance=tolerance)
    train_val = validate(final, train, **extra, model=model, method=method,
                         progress=progress, desc="train")
    listed = {u["line"] for u in unused}
    unused += [{"line": int(line), "why": why or "no equilibrium found (calibrated robot)"}
               for line, why, o in zip(train.lines, train_val.invalid, train_val.converged)
               if not o and int(line) not in listed]
    test_val = None
    if test is not None and len(test):
        last = next((s for s in reversed(train_val.solutions) if s.converged), None)
        test_val = validate(final, test, **extra, model=model, method=method,
                            first_guess=last,
                            progress=progress, desc="held-out")
    return CalibrationResult(final, parameters, groups, notes, train_val, test_val, history,
                             math.sqrt(sigma2), time.perf_counter() - t_start, N, split,
                             loss, final_backlash, final_sensor, final_loads, unused)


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


def _feasible(robot: Robot, act: Actuated, tolerance: float) -> np.ndarray:
    """(N,) whether each row's actuation is one ``robot`` can take (within ``tolerance``,
    `project_actuation`)."""
    out = np.ones(len(act.alpha), dtype=bool)
    for k, (a, b) in enumerate(zip(act.alpha, act.beta)):
        try:
            project_actuation(robot, a, b, tolerance)
        except InputError:
            out[k] = False
    return out


def format_parameters(parameters) -> list[str]:
    """Human-readable lines: name, value +- standard error (display units), initial."""
    lines = []
    for p in parameters:
        f = p["display_factor"]
        unit = p["display_unit"]
        bound = p.get("active_bound")
        at = "" if bound is None else \
            f", AT ITS {bound.upper()} BOUND {p['bounds'][bound == 'upper'] * f:.5g}"
        lines.append(f"  {p['name']:<34} {p['value'] * f:12.5g} +- {p['std_error'] * f:<10.3g}"
                     f"{unit:<4} (initial {p['initial'] * f:.5g}{at})")
    return lines
