"""Tip-force constrained planning along waypoints on a surface, as one NLP.

At waypoint ``k`` the tip touches the surface and the surface pushes on the robot along
the unit ``normal`` (from the surface toward the robot) with magnitude ``f_k`` in
``[force_min, force_max]``: the tip load is ``f_k * normal``, ``f_k`` a decision
variable. The variables of all waypoints (BVP unknowns ``w_k``, actuation ``q_k`` and
``f_k``) form one IPOPT problem on the forward model's graphs, with the tip at each
waypoint, joint limits and each graph's event order as constraints. The objective keeps
consecutive actuations close (smooth motion):
``sum_k |alpha_{k+1} - alpha_k|^2 + |(beta_{k+1} - beta_k) / L|^2``, plus ``1e-6`` times
the distance to the sequential IK answers that start it (to pick one among equals).
The joint problem has no stability constraint: where the robot does not reach its answer
by a stable equilibrium (the forward re-solve, warm-started from the sequential IK answers'
equilibria, lands elsewhere or on an unstable one), or where IPOPT fails, the sequential
IK plan is returned (each waypoint reached stably at the mid force; less smooth), and the
``message`` says so.

The problem is built on the families' looped functions (`compiled.Numeric.symbolic_tip`,
the RK4 step counts and everything but the variables as parameters): one problem per
sequence of families, whatever the waypoints, loads and resolution, that runs on the
CasADi VM and compiles into the disk cache when hot (`nlp`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..analysis.stability import stability
from ..backend.progress import progress as show_progress
from ..backend.nlp import IpoptOptions, nlp_problem
from ..description.errors import ConvergenceError, InputError
from ..description.checks import instance, point3, points3, real
from ..description.loads import Loads
from ..description.robot import Robot
from ..model.lazy_casadi import ca
from ..solvers.solve import graph_for, solve
from .ik import (Constraints, IKResult, add_limits, inverse_kinematics, joint_bounds,
                 parameter_symbols)

PLAN_TOLERANCE = 1e-6


@dataclass(frozen=True)
class PlanResult:
    converged: bool
    alpha: np.ndarray
    """(K, n)"""
    beta: np.ndarray
    forces: np.ndarray
    """(K,) force magnitudes f_k (N)."""
    tip_forces: np.ndarray
    """(K, 3) force on the robot at each waypoint, f_k * normal (output frame)."""
    waypoints: np.ndarray
    tip_positions: np.ndarray
    """(K, 3) tips re-solved by the forward model with those forces."""
    errors: np.ndarray
    solutions: tuple
    stability: tuple
    """Per waypoint, the `Stability` of its equilibrium (None where it did not converge)."""
    seconds: float
    message: str = ""
    normal: np.ndarray | None = None
    """(3,) the unit surface normal (output frame), from the surface toward the robot."""

    def to_dict(self) -> dict:
        return {"converged": self.converged, "seconds": self.seconds, "message": self.message,
                "normal": None if self.normal is None else self.normal.tolist(),
                "waypoints": [
                    {"target": wp.tolist(), "alpha": a.tolist(), "beta": b.tolist(),
                     "force": float(f), "tip_force": tf.tolist(),
                     # the whole tip force of its forward solve, in the base frame (where
                     # `solve`'s loads and `ctr solve --tip-force` are): it reproduces the tip
                     "solve_tip_force": list(s.loads.tip_force) if s.loads else None,
                     "tip": {"position": p.tolist()}, "error": float(e),
                     "stability": None if st is None else st.to_dict()}
                    for wp, a, b, f, tf, s, p, e, st in zip(
                        self.waypoints, self.alpha, self.beta, self.forces, self.tip_forces,
                        self.solutions, self.tip_positions, self.errors, self.stability)]}


def _check_plan_input(waypoints, normal, force_min, force_max):
    waypoints = points3(waypoints, "waypoints")
    normal = point3(normal, "normal")
    if np.linalg.norm(normal) == 0:
        raise InputError("normal", "must not be zero")
    low, high = (real(f, "force_min/force_max", 0, unit="N") for f in (force_min, force_max))
    if not low <= high:
        raise InputError("force_min/force_max",
                         f"need 0 <= force_min <= force_max, got {force_min!r}, {force_max!r}")
    return waypoints, normal / np.linalg.norm(normal)


def _plan_nlp(graphs, ipopt: IpoptOptions | None = None):
    """The joint problem of waypoints on ``graphs`` (built once per sequence of families,
    re-called fast; compiled when hot, `nlp`), with its constraint bounds.

    Variables ``x = [w_k, alpha_k, beta_k, f_k]`` per waypoint; parameters ``p = [robot
    params, loads (tip force: the part not from the surface), normal, tube lengths, L,
    waypoints, sequential IK answers q_k, RK4 steps of every waypoint]``. Constraints per
    waypoint: the BVP residual under the tip load ``tip force + f_k * normal`` (the forward
    model exactly), the tip at the waypoint, the event order of its graph, telescoping."""
    nums = [g.numeric for g in graphs]
    looped = all(num.looped for num in nums)
    return nlp_problem("plan", lambda: _plan_problem(graphs), {
        "max_iter": 300, "tol": 1e-10, "constr_viol_tol": 1e-11,
        # exact second derivatives (also through the looped functions): with a
        # quasi-Newton Hessian the joint problem does not converge (the IK problem does)
        "hessian_approximation": "exact"},
        key=(f"{len(graphs)} waypoints", tuple(num.nlp_key for num in nums)), looped=looped,
        source=__file__, ipopt=ipopt)[:3]


def _plan_problem(graphs):
    """`_plan_nlp`'s problem: ``(nlp, {"lbg", "ubg"})``."""
    nums = [g.numeric for g in graphs]
    looped = all(num.looped for num in nums)
    pl = graphs[0].par
    n, K = pl.n, len(graphs)
    sym = ca.MX.sym if looped else ca.SX.sym
    robot_p, load_p = parameter_symbols(pl, sym)
    normal, lengths, length = sym("normal", 3), sym("tube_lengths", n), sym("length")
    targets = [sym(f"waypoint{k}", 3) for k in range(K)]
    refs = [sym(f"q_ref{k}", 2 * n) for k in range(K)]
    steps = [sym(f"steps{k}", num.steps.size) for k, num in enumerate(nums)]
    x, qs, constraints = [], [], Constraints()
    for k, (graph, num) in enumerate(zip(graphs, nums)):
        w, alpha, beta, f = (sym(f"w{k}", graph.nw), sym(f"alpha{k}", n), sym(f"beta{k}", n),
                             sym(f"f{k}"))
        load_k = ca.vertcat(load_p[:3] + f * normal, load_p[3:])
        par = ca.vertcat(alpha, beta, robot_p, load_k)
        residual, p_tip, _ = num.symbolic_tip(w, par, steps[k])
        constraints.add(residual)
        constraints.add(p_tip - targets[k])
        add_limits(constraints, num, par, beta, lengths)
        x += [w, alpha, beta, f]
        qs.append((alpha, beta))
    obj = 0
    for (a0, b0), (a1, b1) in zip(qs[:-1], qs[1:]):
        obj += ca.sumsqr(a1 - a0) + ca.sumsqr((b1 - b0) / length)
    for (a, b), ref in zip(qs, refs):
        obj += 1e-6 * (ca.sumsqr(a - ref[:n]) + ca.sumsqr((b - ref[n:]) / length))
    return constraints.problem(ca.vertcat(*x), obj, ca.vertcat(robot_p, load_p, normal, lengths,
                                                              length, *targets, *refs, *steps))


def plan(robot: Robot, waypoints, normal, force_min: float, force_max: float, *,
         loads: Loads | None = None, q0=None, model: str = "multi", method="shooting",
         beta_min=None, beta_max=None, ipopt: IpoptOptions | None = None) -> PlanResult:
    """Plan actuations and contact forces through ``waypoints`` (output frame, m);
    ``ipopt``: options of its IPOPT problems (the sequential IKs and the joint problem).
    Raises `ConvergenceError` when the sequential IK that starts the plan does not reach a
    waypoint; a plan that misses one is returned with ``converged=False``."""
    t0 = time.perf_counter()
    instance(robot, Robot, "robot")
    loads = instance(Loads() if loads is None else loads, Loads, "loads")
    waypoints, normal = _check_plan_input(waypoints, normal, force_min, force_max)
    Rb = np.asarray(robot.base.rotation)
    normal_b = Rb.T @ normal
    f_mid = 0.5 * (force_min + force_max)
    lo, hi = joint_bounds(robot, beta_min, beta_max)

    def with_force(f):
        return Loads(tuple(np.asarray(loads.tip_force) + f * normal_b), loads.tip_moment,
                     loads.distributed_force, loads.distributed_moment, loads.point_forces, False)

    if loads.tip_frame:
        raise InputError("loads.tip_frame", "planning takes base-frame loads only")
    # Sequential IK at the mid force: the start (and the tie-breaker) of the joint NLP.
    starts: list[IKResult] = []
    q_prev = q0
    bar = show_progress(total=2 * len(waypoints) + 1, desc="plan", unit="step")
    bar.set_postfix_str("sequential IK")
    for k, wp in enumerate(waypoints):
        res = inverse_kinematics(robot, wp, loads=with_force(f_mid), q0=q_prev, model=model,
                                 method=method, beta_min=beta_min, beta_max=beta_max,
                                 ipopt=ipopt)
        if not res.converged:  # no plan (not a bad input: IK's unreachable target is not either)
            raise ConvergenceError(f"waypoint {k + 1} is not reachable with a tip force of "
                                   f"{f_mid} N along the normal: {res.message}")
        starts.append(res)
        q_prev = (res.alpha, res.beta)
        bar.update()

    n = robot.n
    graphs = [graph_for(robot, res.beta, with_force(f_mid), model, method,
                        previous=res.solution.graph_key) for res in starts]
    solver, lbg, ubg = _plan_nlp(graphs, ipopt)
    x0, lbx, ubx = [], [], []
    for graph, res in zip(graphs, starts):
        x0 += [res.solution.w, res.alpha, res.beta, [f_mid]]
        lbx += [-np.inf * np.ones(graph.nw), -np.inf * np.ones(n), lo, [force_min]]
        ubx += [np.inf * np.ones(graph.nw), np.inf * np.ones(n), hi, [force_max]]
    load_vec = loads.vector()
    p = np.concatenate([robot.params(), load_vec, normal_b, robot.lengths,
                        [robot.lengths[-1]]]
                       + [Rb.T @ (wp - np.asarray(robot.base.position)) for wp in waypoints]
                       + [np.r_[r.alpha, r.beta] for r in starts]
                       + [g.numeric.steps for g in graphs])
    bar.set_postfix_str("joint NLP")
    out = solver(x0=np.concatenate([np.ravel(v) for v in x0]), p=p, lbx=np.concatenate(lbx),
                 ubx=np.concatenate(ubx), lbg=lbg, ubg=ubg)
    bar.update()
    bar.set_postfix_str("check and stability")
    sol_x = np.asarray(out["x"]).ravel()
    alphas, betas, forces = [], [], []
    offset = 0
    for k, res in enumerate(starts):
        nw = graphs[k].nw
        alphas.append(sol_x[offset + nw:offset + nw + n])
        betas.append(sol_x[offset + nw + n:offset + nw + 2 * n])
        forces.append(sol_x[offset + nw + 2 * n])
        offset += nw + 2 * n + 1
    ipopt_ok = bool(solver.stats().get("success", False))

    def check(alphas, betas, forces):
        """The equilibria the robot reaches at a plan's waypoints (from the sequential IK
        answers' equilibria), their tips' distances from the waypoints and stability, and
        whether every waypoint is reached (converged, within 10 `PLAN_TOLERANCE`)."""
        sols = []
        for a, b, f, res in zip(alphas, betas, forces, starts):
            sols.append(solve(robot, a, b, with_force(float(f)), model=model, method=method,
                              guess=res.solution, raise_on_failure=False))
            bar.update()
        errors = np.linalg.norm(np.array([s.tip_position for s in sols]) - waypoints, axis=1)
        stab = tuple(stability(s) if s.converged else None for s in sols)
        reached = all(s.converged for s in sols) and bool(np.all(errors <= 10 * PLAN_TOLERANCE))
        return sols, errors, stab, reached

    message = ""
    if ipopt_ok:
        sols, errors, stab, ok = check(alphas, betas, forces)
        # (the NLP has no stability constraint: it can slide onto another branch)
        if not (ok and all(st.stable for st in stab)):
            message = ("the joint NLP's plan is not one the robot reaches stably (its waypoints "
                       "left the sequential IK answers' branch); returned the sequential IK plan")
    else:
        message = "joint NLP did not converge; returned the sequential IK plan"
    if message:  # the sequential IK answers: each reached by a stable equilibrium, less smooth
        alphas, betas = [r.alpha for r in starts], [r.beta for r in starts]
        forces = [f_mid] * len(starts)
        sols, errors, stab, ok = check(alphas, betas, forces)
    bar.close()
    tips = np.array([s.tip_position for s in sols])
    forces = np.clip(np.array(forces, dtype=float), force_min, force_max)
    if not ok:
        message = (message + "; " if message else "") + \
            f"waypoints missed by up to {errors.max():.3g} m"
    unstable = [k + 1 for k, st in enumerate(stab) if st is not None and not st.stable]
    if unstable:
        message = (message + "; " if message else "") + \
            f"UNSTABLE equilibrium at waypoint(s) {', '.join(map(str, unstable))}"
    return PlanResult(ok, np.array(alphas), np.array(betas), forces,
                      forces[:, None] * normal[None, :], waypoints, tips, errors, tuple(sols),
                      stab, time.perf_counter() - t0, message, normal=normal)


__all__ = ["PlanResult", "plan"]
