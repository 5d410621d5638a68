"""Inverse kinematics under load, on the same graph as the forward solve.

One IPOPT problem per transition-point order: the decision variables are the
discretised BVP unknowns ``w`` and the actuation ``q = (alpha, beta)``; the BVP
residual ``g(w, q) = 0`` (the forward model, exactly) and ``tip(w, q) = target`` are
equality constraints. Among the redundant solutions it returns the one **closest to
q0**: it minimises ``|alpha - alpha0|^2 + |(beta - beta0) / L|^2`` (radians and robot
lengths ``L``, the innermost tube's length). Joint limits always hold: ``beta_i <= 0``,
``beta_i > -L_i`` (no tube entirely behind the base), telescoping distal ends, optional
user bounds; the NLP also keeps the event order of its graph. When a start fails, other
starts are tried: the actuations among random samples (seeded, reproducible) whose tips are
nearest the target. The nearest is tried before q0 where q0's tip is not near the target
(`NEAR_START`), the sample's is nearer, and it lies in another event order than q0: an NLP
from q0 cannot leave q0's order, and would end infeasible after tens of iterations. Then the closest point is searched (from q0 and the nearest sample),
restarted across the border of its event order where it stops there: the target may lie
in another order, which one NLP cannot reach; a closest point near the target restarts
the exact NLP from it (`POLISH_DISTANCE`). A target out of reach ends with
``converged=False`` and the closest reachable point.

An answer counts only where the robot goes: its angles are wrapped to the 2 pi equivalents
nearest ``q0``, and the path from the aligned, unloaded robot to it (`path.solve_stable`,
what ``ctr solve --stable`` does) must reach a stable equilibrium with the tip where the
NLP put it; otherwise the next start is tried. An NLP answer whose tip misses the target
(it stopped short, e.g. on its event order's border) is judged that way only when no answer
reaches the target. Every target draws its starts from one set of random samples per
robot, loads and bounds (solved once in a process). The closest point of an unreachable target
is searched from the same starts whatever the warm start (``warm``, as a batch passes),
so that it is the same alone and in a batch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cache
from itertools import chain

import numpy as np

from ..backend.function_cache import memoised
from ..backend.nlp import IpoptOptions, check_ipopt, nlp_problem
from ..backend.progress import progress as show_progress
from ..description.errors import ConvergenceError, InputError, as_field
from ..description.checks import flag, instance, integer, point3, real, real_array
from ..description.loads import Loads, check_actuation
from ..description.robot import SECTION_PARAMS, Robot
from ..model.graph import Graph
from ..discretisation.strategies import make_method
from ..model.layout import layout_and_segments
from ..model.mechanics import check_model
from ..model.lazy_casadi import ca
from ..analysis.path import solve_stable
from ..analysis.stability import Stability, stability
from ..solvers.rows import solve_tips
from ..solvers.result import Solution
from ..solvers.solve import graph_for, solve, solve_tip

#: Tip error (m) below which an IK answer counts as reaching its target.
IK_TOLERANCE = 1e-6
#: How often one closest-point answer is restarted across its event order's border.
BORDER_CROSSINGS = 2
#: A closest-point answer this near the target (m) restarts the exact IK NLP from it (the
#: target is likely reachable there; the closest-point objective is flat near its minimum).
POLISH_DISTANCE = 1e-3
#: A q0 whose tip is this near the target (m) is always the first start (as in a plan, from
#: the last waypoint's answer).
NEAR_START = 0.01


@dataclass(frozen=True)
class IKResult:
    converged: bool
    alpha: np.ndarray
    beta: np.ndarray
    target: np.ndarray
    tip_position: np.ndarray
    """Tip at the returned q, re-solved by the forward model (output frame)."""
    error: float
    """|tip - target| (m)."""
    direction_error_deg: float | None
    solution: Solution
    """The equilibrium at the returned q that the robot reaches (`path.solve_stable`)."""
    stability: Stability
    starts: int
    seconds: float
    message: str = ""

    def to_dict(self) -> dict:
        out = {"converged": self.converged, "alpha": self.alpha.tolist(),
               "beta": self.beta.tolist(), "target": self.target.tolist(),
               "tip": {"position": self.tip_position.tolist(),
                       "tangent": self.solution.tip_tangent.tolist(),
                       "rotation": self.solution.tip_rotation.tolist()},
               "stability": self.stability.to_dict(),
               "error": self.error, "starts": self.starts, "seconds": self.seconds}
        if self.direction_error_deg is not None:
            out["direction_error_deg"] = self.direction_error_deg
        if self.message:
            out["message"] = self.message
        return out


def joint_bounds(robot: Robot, beta_min=None, beta_max=None, margin: float = 1e-4):
    """Box bounds on beta: user bounds intersected with (-L_i + margin, 0]."""
    lo = -robot.lengths + margin
    hi = np.zeros(robot.n)
    for name, value, is_lo in (("beta_min", beta_min, True), ("beta_max", beta_max, False)):
        if value is None:
            continue
        arr = real_array(value)
        if arr is None or arr.size not in (1, robot.n):
            raise InputError(name, f"must be one finite number or {robot.n} (m, one per tube), "
                                   f"got {value!r}")
        v = np.broadcast_to(arr.ravel(), (robot.n,))
        if is_lo:
            lo = np.maximum(lo, v)
        else:
            hi = np.minimum(hi, v)
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise InputError("beta_min/beta_max", f"empty range for beta[{i + 1}]: "
                                                  f"[{lo[i]:.6g}, {hi[i]:.6g}]")
    return lo, hi


def parameter_symbols(pl, sym):
    """Symbols of the robot's section parameters and of the loads in ``pl``'s layout."""
    robot_size = len(SECTION_PARAMS) * pl.n_sections
    return sym("robot", robot_size), sym("loads", pl.size - 2 * pl.n - robot_size)


class Constraints:
    """The constraints ``lbg <= g <= ubg`` of an IPOPT problem (IK, plan, design), in the
    order they are added."""

    def __init__(self):
        self.g, self.lbg, self.ubg = [], [], []

    def add(self, expr, lower: float = 0.0, upper: float = 0.0) -> range:
        """``lower <= expr <= upper`` for every entry of ``expr``; returns its rows in g."""
        start, size = len(self.lbg), expr.numel()
        self.g.append(expr)
        self.lbg += [float(lower)] * size
        self.ubg += [float(upper)] * size
        return range(start, start + size)

    def problem(self, x, f, p) -> tuple[dict, dict]:
        """``(nlp, {"lbg", "ubg"})`` of variables ``x``, objective ``f``, parameters ``p``."""
        return {"x": x, "f": f, "g": ca.vertcat(*self.g), "p": p}, \
            {"lbg": self.lbg, "ubg": self.ubg}


def add_limits(constraints: Constraints, num, par, beta, lengths) -> None:
    """Add a configuration's joint limits to an IPOPT problem's ``constraints``: the distal
    ends telescoping and the event order of its graph (margins >= 0)."""
    ends = beta + lengths
    if beta.numel() > 1:
        constraints.add(ends[1:] - ends[:-1], 0, ca.inf)
    constraints.add(num.symbolic_order(par), 0, ca.inf)


def ik_nlp(graph: Graph, with_direction: bool, reach: bool, ipopt: IpoptOptions | None = None):
    """The parametric IK solver of ``graph`` (built once, re-called fast), with its
    constraint bounds.

    Variables ``x = [w, alpha, beta]``; parameters ``p = [robot params, loads, target,
    direction, alpha0, beta0, length, tube lengths, RK4 steps per segment]`` (the steps:
    one problem serves every resolution of a family, `nlp`). ``reach=True`` drops the tip
    constraint and minimises the tip distance instead (the closest reachable point)."""
    num = graph.numeric
    return nlp_problem("ik", lambda: _ik_problem(graph, with_direction, reach), {
        "max_iter": 200, "tol": 1e-10, "constr_viol_tol": 1e-11,
        "hessian_approximation": "limited-memory"},  # cheap to build, fast here
        key=(num.nlp_key, with_direction, reach), looped=num.looped, source=__file__,
        ipopt=ipopt)[:3]


def _ik_problem(graph: Graph, with_direction: bool, reach: bool):
    """`ik_nlp`'s problem: ``(nlp, {"lbg", "ubg"})``."""
    num = graph.numeric
    n, pl = graph.par.n, graph.par
    sym = ca.MX.sym if num.looped else ca.SX.sym
    w = sym("w", graph.nw)
    alpha = sym("alpha", n)
    beta = sym("beta", n)
    robot_p, load_p = parameter_symbols(pl, sym)
    target = sym("target", 3)
    direction = sym("direction", 3)
    alpha0 = sym("alpha0", n)
    beta0 = sym("beta0", n)
    length = sym("length")
    lengths = sym("tube_lengths", n)
    steps = sym("steps", num.steps.size)
    par = ca.vertcat(alpha, beta, robot_p, load_p)
    residual, p_tip, R_tip = num.symbolic_tip(w, par, steps)
    regular = ca.sumsqr(alpha - alpha0) + ca.sumsqr((beta - beta0) / length)
    constraints = Constraints()
    constraints.add(residual)
    if reach:
        f = ca.sumsqr(p_tip - target) / length ** 2 + 1e-8 * regular
    else:
        f = regular
        constraints.add(p_tip - target)
    if with_direction:
        t = R_tip[:, 2]
        # Two vectors orthogonal to the direction: t must have no component along them.
        helper = ca.if_else(ca.fabs(direction[0]) < 0.9, ca.DM([1, 0, 0]), ca.DM([0, 1, 0]))
        e1 = ca.cross(direction, helper)
        e1 = e1 / ca.norm_2(e1)
        e2 = ca.cross(direction, e1)
        if reach:
            f = f + ca.dot(t, e1) ** 2 + ca.dot(t, e2) ** 2
        else:
            constraints.add(ca.dot(t, e1))
            constraints.add(ca.dot(t, e2))
        constraints.add(ca.dot(t, direction), 0, ca.inf)
    add_limits(constraints, num, par, beta, lengths)
    return constraints.problem(ca.vertcat(w, alpha, beta), f,
                               ca.vertcat(robot_p, load_p, target, direction, alpha0, beta0,
                                          length, lengths, steps))


def _to_base(robot: Robot, target, direction):
    Rb = np.asarray(robot.base.rotation)
    t = Rb.T @ (np.asarray(target, dtype=float) - np.asarray(robot.base.position))
    d = None if direction is None else Rb.T @ direction
    return t, d


def _solve_from(robot, q, target_b, direction_b, loads, model, method, lo, hi, q_ref, reach,
                ipopt, start=None):
    """One IPOPT run of the IK NLP started at q (its FK tip solve ``start`` gives w; solved
    here if not given): ``(alpha, beta, graph, distance of the answer's tip from the
    target)``."""
    alpha, beta = q
    if start is None:
        start = solve_tip(robot, alpha, beta, loads, model=model, method=method,
                          raise_on_failure=False)
    graph = graph_for(robot, beta, loads, model, method, previous=start.graph_key)
    solver, lbg, ubg = ik_nlp(graph, direction_b is not None, reach, ipopt)
    n = robot.n
    p = np.concatenate([robot.params(), loads.vector(), target_b,
                        np.zeros(3) if direction_b is None else direction_b,
                        q_ref[0], q_ref[1], [robot.lengths[-1]], robot.lengths,
                        graph.numeric.steps])
    lbx = np.r_[-np.inf * np.ones(graph.nw), -np.inf * np.ones(n), lo]
    ubx = np.r_[np.inf * np.ones(graph.nw), np.inf * np.ones(n), hi]
    x0 = np.r_[start.w, alpha, np.clip(beta, lo, hi)]
    out = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    x = np.asarray(out["x"]).ravel()
    alpha, beta = x[graph.nw:graph.nw + n], x[graph.nw + n:]
    tip, _ = graph.numeric.tip(x[:graph.nw], graph.par.pack(alpha, beta, robot.params(),
                                                            loads.vector()))
    return alpha, beta, graph, float(np.linalg.norm(np.ravel(tip) - target_b))


def _across_border(graph, robot, alpha, beta, loads, lo, hi, step: float = 2e-3):
    """``beta`` moved ``step`` (m) across the margins of ``graph``'s event order that are
    active at ``(alpha, beta)`` (an NLP answer on its order's border), or None where none is.
    The margins are linear in beta: their differences give the exact gradient."""
    def margins(b):
        par = graph.par.pack(alpha, b, robot.params(), loads.vector())
        return np.asarray(graph.numeric.symbolic_order(par), dtype=float).ravel()
    m0 = margins(beta)
    active = m0 < 1e-7
    if not active.any():
        return None
    G = np.column_stack([(margins(beta + 1e-3 * e) - m0) / 1e-3 for e in np.eye(robot.n)])
    d = -np.linalg.lstsq(G[active], np.ones(int(active.sum())), rcond=None)[0]
    if not np.linalg.norm(d):
        return None
    return np.clip(beta + step * d / np.linalg.norm(d), lo, hi)


def _evaluate(robot, q, target, direction, loads, model, method):
    """``(solution, stability, tip error, tangent error, reached by the robot)`` at q: the
    equilibrium the robot reaches there (the path from the aligned, unloaded robot), or,
    where that path reaches no stable one, the equilibrium a cold solve finds (flagged
    False); None where there is none."""
    try:
        alpha, beta = check_actuation(robot, *q)
    except InputError:
        return None
    path = solve_stable(robot, alpha, beta, loads, model=model, method=method)
    sol, stab, robot_goes = path.solution, path.stability, True
    if not path.reached:
        sol = solve(robot, alpha, beta, loads, model=model, method=method,
                    raise_on_failure=False)
        if not sol.converged:
            return None
        stab, robot_goes = stability(sol), False
    err = float(np.linalg.norm(sol.tip_position - target))
    derr = None
    if direction is not None:
        t = sol.tip_tangent
        derr = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(t, direction)), t @ direction)))
    return sol, stab, err, derr, robot_goes


def check_q(robot: Robot, q, name: str) -> tuple[np.ndarray, np.ndarray]:
    """An actuation ``q = (alpha, beta)`` checked (`check_actuation`; errors named ``name``:
    ``q0``, ``warm``)."""
    try:
        alpha, beta = q
    except (TypeError, ValueError):
        raise InputError(name, f"must be (alpha, beta), got {q!r}") from None
    with as_field(name):
        return check_actuation(robot, alpha, beta)


def inverse_kinematics(robot: Robot, target, *, direction=None, loads: Loads | None = None,
                       q0=None, beta_min=None, beta_max=None, model: str = "multi",
                       method="shooting", starts: int = 4, seed: int = 0,
                       tolerance: float = IK_TOLERANCE, direction_tolerance_deg: float = 1e-3,
                       raise_on_failure: bool = False, warm=None,
                       ipopt: IpoptOptions | None = None) -> IKResult:
    """Actuation that puts the tip at ``target`` (output frame, m), optionally with tip
    tangent ``direction``, under ``loads``. See the module docstring for the objective.
    ``warm``: an actuation to try first (e.g. the previous answer of a batch; ``q0`` stays
    the reference); ``ipopt``: options of the IK problem (`IpoptOptions`)."""
    t0 = time.perf_counter()
    # (checked here: a start that fails on an input error is only a start that failed)
    instance(robot, Robot, "robot")
    loads = instance(Loads() if loads is None else loads, Loads, "loads")
    check_model(model)
    make_method(method)
    check_ipopt(ipopt)
    target = point3(target, "target")
    if direction is not None:
        direction = point3(direction, "direction")
        if not np.linalg.norm(direction):
            raise InputError("direction", "must not be zero")
        direction = direction / np.linalg.norm(direction)
    integer(starts, "starts")
    integer(seed, "seed", 0)
    flag(raise_on_failure, "raise_on_failure")
    real(tolerance, "tolerance", 0, 1e-2, above=True, unit="m")
    real(direction_tolerance_deg, "direction_tolerance_deg", 0, 10, above=True, unit="deg")
    lo, hi = joint_bounds(robot, beta_min, beta_max)
    q_ref = (np.zeros(robot.n), feasible_beta(robot, lo, hi, 0.5)) if q0 is None else \
        check_q(robot, q0, "q0")
    target_b, direction_b = _to_base(robot, target, direction)

    @cache
    def tip_at_ref():
        """The tip solve at q_ref (solved once, when first needed; None where the robot
        ends there before a point force acts)."""
        try:
            return solve_tip(robot, *q_ref, loads, model=model, method=method,
                             raise_on_failure=False)
        except InputError:
            return None

    @cache
    def nearest():
        """The nearest random samples and their tips' distances (drawn once, when first
        needed)."""
        ref = tip_at_ref()
        return _nearest_samples(robot, target, loads, model, method, lo, hi, seed, starts - 1,
                                thorough=ref is None or ref.converged)

    def nearest_first() -> bool:
        """Whether the nearest sample is a better first start than q_ref: q_ref's tip is not
        near the target, the sample's is nearer, and it lies in another event order (the
        target's neighbourhood is there, which an NLP from q_ref cannot leave: it would end
        infeasible after tens of iterations)."""
        ref = tip_at_ref()
        miss = np.linalg.norm(ref.tip_position - target) if ref and ref.converged else np.inf
        if miss <= NEAR_START or not nearest()[0]:
            return False
        samples, distances = nearest()
        return distances[0] < miss and (ref is None or  # (q_ref cannot bear the loads)
                                         _order(robot, samples[0][1], loads)
                                         != _order(robot, q_ref[1], loads))

    def candidates(count, reordered=True):
        """q_ref, then the nearest random samples; with ``reordered``, the nearest first
        where it is the better start (`nearest_first`)."""
        lead = 1 if reordered and count > 1 and nearest_first() else 0
        yield from nearest()[0][:1] if lead else ()
        yield q_ref
        if count > 1:
            yield from nearest()[0][lead:count - 1]

    first = [] if warm is None else [check_q(robot, warm, "warm")]
    # |p(L)| <= L, the longest distal end: farther targets go to the closest-point search.
    beyond = np.linalg.norm(target_b) > np.max(hi + robot.lengths)

    def answers(q, reach):
        """The NLP's answer from q; for the closest point (``reach``), then from across its
        event order's border where the answer stops on it (one NLP keeps its order)."""
        for _ in range(1 + (BORDER_CROSSINGS if reach else 0)):
            try:
                alpha, beta, graph, miss = _solve_from(
                    robot, q, target_b, direction_b, loads, model, method, lo, hi, q_ref,
                    reach, ipopt, tip_at_ref() if q is q_ref else None)
            except (InputError, ConvergenceError):
                return
            alpha = q_ref[0] + np.remainder(alpha - q_ref[0] + np.pi, 2 * np.pi) - np.pi
            beta = np.clip(beta, lo, hi)  # IPOPT keeps bounds to its tolerance only
            if reach and tolerance < miss < POLISH_DISTANCE:
                yield from answers((alpha, beta), False)
            yield alpha, beta, miss
            across = _across_border(graph, robot, alpha, beta, loads, lo, hi)
            if across is None:
                return
            q = (alpha, across)

    def attempts():
        """Every NLP answer in the order tried: from the starts, then the closest point."""
        for reach in (False, True) if not beyond else (True,):
            for q in (chain(first, candidates(starts)) if not reach else
                      candidates(2, reordered=False)):
                yield from answers(q, reach)

    ref = tip_at_ref() if starts > 1 else None
    if ref is not None and not ref.converged and not np.isfinite(nearest()[1]).any():
        raise ConvergenceError(  # (every NLP start would spend seconds failing the same)
            f"no equilibrium found under these loads at q0, nor by Newton from a cold start "
            f"at any of {SAMPLES} sampled actuations: the loads are beyond what the robot "
            "bears or the solver follows (check their units)")
    best, tried = None, 0
    unreached = 0  # NLP answers the robot does not reach (unstable or another branch)
    missed = []  # NLP answers whose tip misses the target: judged only if none reaches it

    def judge(alpha, beta):
        nonlocal best, unreached
        got = _evaluate(robot, (alpha, beta), target, direction, loads, model, method)
        if got is None:
            return False
        unreached += not got[4]
        reached = _reached(got, tolerance, direction_tolerance_deg)
        score = (not reached, not got[4], got[2] + (0 if got[3] is None else 1e-3 * got[3]))
        if best is None or score < best[1]:
            best = ((alpha, beta), score, got)
        return reached

    for alpha, beta, miss in show_progress(attempts(), desc="ik: NLP solves", unit="NLP"):
        tried += 1
        if miss > tolerance:
            missed.append((alpha, beta))
        elif judge(alpha, beta):
            break
    else:  # no answer reached the target: the closest the robot reaches
        for alpha, beta in missed:
            judge(alpha, beta)
    if best is None:
        raise ConvergenceError("inverse kinematics found no valid actuation from any start; "
                               "try --q0 near a known configuration or wider beta bounds")
    (alpha, beta), _, (sol, stab, err, derr, robot_goes) = best
    ok = robot_goes and _reached(best[2], tolerance, direction_tolerance_deg)
    message = "" if ok else (f"target not reached: closest tip is {err:.3g} m away"
                             + ("" if derr is None else f", tangent off by {derr:.3g} deg")
                             + "; the target may be out of reach under these loads and limits")
    if not ok and direction is not None and 2 * robot.n < 5:
        message += (f"; a position and a tip direction are 5 conditions and this robot has "
                    f"{2 * robot.n} actuators: it reaches only targets whose direction is the "
                    "one its tip has there")
    if not robot_goes:
        message += (f"; {unreached} answer(s) of the NLP, this one too, are equilibria the robot "
                    "does not reach (UNSTABLE, or another branch than the path from the "
                    "aligned, unloaded robot finds): try another --q0")
    result = IKResult(ok, np.asarray(alpha), np.asarray(beta), target, sol.tip_position, err,
                      derr, sol, stab, tried, time.perf_counter() - t0, message)
    if not ok and raise_on_failure:
        raise ConvergenceError(message, result)
    return result


def _nearest_samples(robot, target, loads, model, method, lo, hi, seed: int, count: int, *,
                     thorough: bool = True) -> tuple[list, np.ndarray]:
    """The ``count`` actuations among `SAMPLES` random ones (seeded) whose tips lie
    nearest ``target``, and their tips' distances from it: starts in the target's
    neighbourhood, and so mostly in its event order, which one NLP cannot leave.
    ``thorough`` (`_sample_tips`): False where q_ref's solve found no equilibrium."""
    if count == 0:
        return [], []
    alphas, betas, tips = _sample_tips(robot, loads, model, method, tuple(lo), tuple(hi), seed,
                                       thorough)
    dist = np.linalg.norm(tips - target, axis=1)
    dist = np.where(np.isnan(dist), np.inf, dist)
    near = np.argsort(dist, kind="stable")[:count]
    return [(alphas[k], betas[k]) for k in near], dist[near]


#: Random actuations `_nearest_samples` chooses starts from.
SAMPLES = 64


@memoised(maxsize=16)
def _sample_tips(robot, loads, model, method, lo, hi, seed, thorough=True):
    """`SAMPLES` random actuations within the bounds (seeded: the same for every target)
    and their tips (NaN where no equilibrium is found), solved once per robot, loads and
    bounds in a process: a batch of targets draws its starts from one set. Each is solved
    by Newton from its cold start first; the samples it leaves take the forward solve's
    fallbacks where one converged or (``thorough``) q_ref's solve did: where neither did,
    the loads are beyond what the solver follows (1e6 N, say), and every sample would
    spend seconds failing them."""
    rng = np.random.default_rng(seed)
    alphas = rng.uniform(-np.pi, np.pi, (SAMPLES, robot.n))
    betas = np.array([feasible_beta(robot, np.array(lo), np.array(hi),
                                    rng.uniform(0.05, 0.95, robot.n)) for _ in range(SAMPLES)])
    # (a sample whose robot ends before a point force acts: no tip, not an input error)
    s_max = max((p.s for p in loads.point_forces), default=0.0)
    bears = np.max(betas + robot.lengths, axis=1) > s_max
    tips = np.full((SAMPLES, 3), np.nan)
    if bears.any():
        tips[bears] = [t.tip_position if t.converged else np.full(3, np.nan)
                       for t in solve_tips(robot, alphas[bears], betas[bears], loads,
                                           model=model, method=method, fallbacks=False)]
    left = bears & np.isnan(tips[:, 0])
    if left.any() and (thorough or not np.all(np.isnan(tips[:, 0]))):
        tips[left] = [t.tip_position if t.converged else np.full(3, np.nan)
                      for t in solve_tips(robot, alphas[left], betas[left], loads,
                                          model=model, method=method)]
    for a in (alphas, betas, tips):
        a.flags.writeable = False
    return alphas, betas, tips


def _order(robot: Robot, beta, loads: Loads):
    """The event order (layout) of the transition points at ``beta``."""
    return layout_and_segments(robot.structure, beta, robot.section_lengths,
                               [p.s for p in loads.point_forces])[0]


def _reached(got, tolerance, direction_tolerance_deg):
    return got[4] and got[2] <= tolerance and (got[3] is None or
                                               got[3] <= direction_tolerance_deg)


def feasible_beta(robot: Robot, lo, hi, fraction) -> np.ndarray:
    """A telescoping beta inside [lo, hi]: distal ends placed at ``fraction`` of their range."""
    fraction = np.broadcast_to(np.asarray(fraction, dtype=float), (robot.n,))
    return telescoped(robot, lo + fraction * (hi - lo), lo, hi)


def telescoped(robot: Robot, beta, lo, hi) -> np.ndarray:
    """``beta`` with inner tubes pushed out until the distal ends telescope, in [lo, hi]."""
    ends = np.maximum.accumulate(beta + robot.lengths)
    return np.clip(ends - robot.lengths, lo, hi)
