"""Validation against measured tips: `validate` solves every configuration of a `Dataset` in time order, each
warm-started from the previous one (the physical history: near a snapping region the
branch a real robot is on depends on where it came from), and compares the model's tip
(the robot's ``base`` pose applied) with the measured one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from ..analysis.stability import stability
from ..backend.progress import progress as show_progress
from ..description.errors import InputError
from ..description.checks import flag, instance, real
from ..description.loads import ENCODER_TOLERANCE, Loads, project_actuation
from ..description.measurement import Backlash, Sensor
from ..description.robot import Robot
from ..solvers.result import Solution
from ..solvers.solve import graph_for, solve
from .datasets import Dataset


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

def _own_graph_guess(robot: Robot, beta, guess, model, method, loads: Loads):
    """``guess`` such that the solve lands on the default-resolution graph of ``beta``.

    `solve` keeps a warm start's graph when its resolution is close enough, so a solution's
    discretisation would depend on the path to it (and `tip_sensitivity`, which rebuilds the
    graph from the default resolution, would differentiate another discretisation). A guess
    from another graph is handed over by its base unknowns only, which solves on the
    default graph."""
    if guess is None or guess.graph_key is None:
        return guess
    key = graph_for(robot, beta, loads, model, method).key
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


def measurement_fields(backlash: Backlash | None, sensor: Sensor | None,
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
        return {"robot": self.robot.name, "data": self.data.source, "rows": int(len(self.data)),
                "failed": int((~self.converged).sum()),
                "projected": sum(f.startswith("projected") for f in flags),
                "invalid": sum(f.startswith("invalid") for f in flags),
                **measurement_fields(self.backlash, self.sensor, self.loads),
                "tip_error": error_stats(self.tip_error), "worst": self.worst(),
                "tangent_error_deg": None if self.tangent_error is None else
                error_stats(self.tangent_error), "seconds": self.seconds}


def check_measurement(robot, data, backlash=None, sensor=None, loads=None, name="data"):
    """The types of a validation's or calibration's inputs (an `InputError` naming the
    parameter, not an AttributeError deep inside)."""
    instance(robot, Robot, "robot", "load_robot(NAME_OR_FILE)")
    instance(data, Dataset, name, "load_dataset(PATH, FORMAT)")
    for field, value, kind in (("backlash", backlash, Backlash), ("sensor", sensor, Sensor),
                               ("loads", loads, Loads)):
        if value is not None:
            instance(value, kind, field, "or None")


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
    check_measurement(robot, data, backlash, sensor, loads)
    real(tolerance, "tolerance", 0, 1e-2, unit="m")
    flag(progress, "progress")
    flag(follow, "follow")
    if first_guess is not None:
        instance(first_guess, Solution, "first_guess")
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
    terr = None if data.tangent is None else angle_deg(tang, data.tangent)  # (NaN where tang is)
    return ValidationResult(robot, data, pred, tang, ok, err, terr, time.perf_counter() - t0,
                            rows.moved[kept], tuple(rows.invalid[k] for k in kept), sols,
                            backlash, sensor, loads)


def validate_split(robot: Robot, train: Dataset, test: Dataset | None, **options
                   ) -> tuple[ValidationResult, ValidationResult | None]:
    """`validate` on ``train``, then on ``test`` (None when it is None or empty) continuing
    the physical history from the last converged training row: held-out rows are the ones
    measured after the training rows. ``options``: those of `validate`."""
    train_val = validate(robot, train, **options, desc="train")
    if test is None or not len(test):
        return train_val, None
    last = next((s for s in reversed(train_val.solutions) if s.converged), None)
    return train_val, validate(robot, test, **options, first_guess=last, desc="held-out")
