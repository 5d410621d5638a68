"""Calibration: the fit of a robot's parameters to measured tips, on the same graph.

Calibration (`calibrate`) is a nonlinear least-squares fit of the tip positions over a
training set of configurations, by `scipy.optimize.least_squares` (trust-region reflective,
inside `parametrisation.BOUNDS`; the groups it fits are listed in `parametrisation`). The
Jacobian of every residual comes from the implicit-function-theorem sensitivities of the
forward solutions (`sensitivity.tip_sensitivity`: CasADi AD of the discretised BVP)
chained onto the fitted parameters, whose map to the robot's parameter vector is itself a
CasADi expression differentiated by AD: no finite differences.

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

import numpy as np
from scipy.optimize import least_squares

from ..analysis.sensitivity import tip_sensitivity
from ..backend.progress import progress as show_progress
from ..description.checks import flag, function, integer, real
from ..description.errors import InputError
from ..description.loads import ENCODER_TOLERANCE, Loads, project_actuation
from ..description.measurement import Backlash, Sensor
from ..description.robot import Robot
from .datasets import Dataset
from .parametrisation import (Actuated, Parametrisation, hat, left_jacobian, parse_fit,
                              rotation_vector, split_at_base)
from .validation import (ValidationResult, check_measurement, measurement_fields, sensor_points,
                         solve_rows, tips_of, validate, validate_split)


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    robot: Robot
    """The calibrated robot (offsets folded in: `parametrisation`, group offsets)."""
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
                **measurement_fields(self.backlash, self.sensor, self.loads),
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
    check_measurement(robot, train, backlash, sensor, loads, name="train")
    if test is not None:
        check_measurement(robot, test, name="test")
    flag(progress, "progress")
    if function(log, "log") is None:
        log = (lambda msg: print(msg, file=sys.stderr)) if progress else (lambda msg: None)
    integer(max_iter, "max_iter", 0)
    integer(fit_every, "fit_every")
    real(tol, "tol", 0, above=True)
    real(tolerance, "tolerance", 0, 1e-2, unit="m")
    real(tangent_weight, "tangent_weight", 0, unit="m/rad")
    if loss not in LOSSES:
        raise InputError("loss", f"unknown loss '{loss}'; allowed: {', '.join(LOSSES)}")
    real(loss_scale, "loss_scale", 0, above=True, unit="m")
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
    train_val, test_val = validate_split(final, train, test, backlash=final_backlash,
                                         sensor=final_sensor, loads=final_loads, model=model,
                                         method=method, progress=progress, tolerance=tolerance)
    listed = {u["line"] for u in unused}
    unused += [{"line": int(line), "why": why or "no equilibrium found (calibrated robot)"}
               for line, why, o in zip(train.lines, train_val.invalid, train_val.converged)
               if not o and int(line) not in listed]
    return CalibrationResult(final, parameters, groups, notes, train_val, test_val, history,
                             math.sqrt(sigma2), time.perf_counter() - t_start, N, split,
                             loss, final_backlash, final_sensor, final_loads, unused)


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
