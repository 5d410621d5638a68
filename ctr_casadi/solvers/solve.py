"""Forward solves: the entry functions `solve` (the shape) and `solve_tip` (the tip only).

The discretised BVP ``g(w; par) = 0`` is solved by the Newton root-finder of
`newton_kernels` (one CasADi Function: dense or sparse LU, backtracking line search,
Broyden updates between Jacobians); a warm start from a previous solution of the same event order begins with
its inverse Newton matrix. When Newton fails, from the guess and from a cold start, the
solve follows the path from the unloaded, aligned robot to the requested rotations and
loads (continuation); when that fails too, IPOPT solves the feasibility problem
``min 0 s.t. g = 0`` from the same start; the last fallback follows that path with shorter
steps where a step fails and snaps where the branch folds (an unloaded robot always has an
equilibrium: it finds one, and says where it snapped)."""

from __future__ import annotations

import time
from dataclasses import replace
from functools import lru_cache

import numpy as np

from ..backend.compiled import get_graph
from ..backend.nlp import nlp_problem
from ..description.checks import flag, instance
from ..description.errors import ConvergenceError, InputError
from ..description.loads import Loads, check_actuation
from ..description.robot import Robot
from ..discretisation.strategies import make_method
from ..model.graph import Graph
from ..model.layout import layout_and_segments
from ..model.mechanics import check_model
from ..model.lazy_casadi import ca
from ..backend.newton_kernels import NewtonResult
from .result import Solution, SolverStats, Status, TipSolution

#: Max-norm of the residual accepted as converged (N, N m and state units).
TOLERANCE = 1e-10


def _ipopt(graph: Graph):
    """The feasibility problem ``min 0 s.t. g(w) = 0`` of ``graph``, parametric in ``(par,
    RK4 steps)``: on the family's looped residual when there is one (small, exact AD; one
    problem per family, compiled when hot, `nlp`), else on the graph's own."""
    num = graph.numeric

    def build():
        w = ca.MX.sym("w", graph.nw)
        par = ca.MX.sym("par", graph.par.size)
        steps = ca.MX.sym("steps", 0 if num is None else num.steps.size)
        g = graph.residual(w, par) if num is None else num.symbolic_tip(w, par, steps)[0]
        return {"x": w, "p": ca.vertcat(par, steps), "f": 0, "g": g}, {}
    return nlp_problem(
        "forward_ipopt", build, {"tol": 1e-12, "constr_viol_tol": TOLERANCE, "max_iter": 300},
        key=(num.nlp_key if num is not None else graph.key, "forward"),
        looped=num is not None and num.looped, source=__file__).solver


def graph_for(robot: Robot, beta, loads: Loads, model: str, method, previous=None) -> Graph:
    """The cached graph for this robot structure, transition-point order, model and method.

    ``previous`` (a graph key, e.g. of a warm-start solution) is reused when it has the
    same layout and its resolution is still within 1.5x of the requested step: nearby
    ``q`` then share one graph (batches, IK, planning) instead of re-rounding the counts."""
    layout, seg = layout_and_segments(robot.structure, beta, robot.section_lengths,
                                      [p.s for p in loads.point_forces])
    method = make_method(method)
    intervals = method.resolution(seg)
    if previous is not None and previous[3] != intervals and \
            previous[:3] == (layout, model, method):
        relaxed = _relaxed(method).resolution(seg)
        if all(old >= new for old, new in zip(previous[3], relaxed)):
            intervals = previous[3]
    return get_graph(layout, model, method, intervals)


@lru_cache(maxsize=32)
def _relaxed(method):
    """``method`` with a 1.5x coarser resolution (the reuse limit of `graph_for`)."""
    return replace(method, **{method.resolution_field: 1.5 * getattr(method,
                                                                     method.resolution_field)})


def solve(robot: Robot, alpha, beta, loads: Loads | None = None, *, model: str = "multi",
          method="shooting", guess: Solution | TipSolution | None = None,
          raise_on_failure: bool = True) -> Solution:
    """Solve the quasistatic equilibrium of ``robot`` at ``q = (alpha, beta)`` under ``loads``.

    ``model``: 'multi' (torsionally compliant multi-tube, the default), 'single'
    (single-tube approximation) or 'rigid' (torsionally rigid). ``method``: 'shooting',
    'collocation' or a `Shooting`/`Collocation` object. ``guess``: a previous solution to
    warm-start from. A solve that does not converge raises `ConvergenceError` (carrying
    the last iterate) unless ``raise_on_failure=False``, which returns it with
    ``converged=False``.
    """
    flag(raise_on_failure, "raise_on_failure")
    loads, alpha, beta, graph = prepare_solve(robot, alpha, beta, loads, model, method, guess)
    t0 = time.perf_counter()
    par = graph.par.pack(alpha, beta, robot.params(), loads.vector())
    w, iters, res, how, matrix, _ = _equilibrium(robot, alpha, beta, loads, graph, par, guess)
    stats = solver_stats(graph, how, iters, res, t0)
    sol = _solution(robot, loads, graph, w, par, alpha, beta, stats, matrix)
    if not sol.converged and raise_on_failure:
        raise ConvergenceError(stats.message, sol)
    return sol


def solve_tip(robot: Robot, alpha, beta, loads: Loads | None = None, *, model: str = "multi",
              method="shooting", guess: Solution | TipSolution | None = None,
              raise_on_failure: bool = True) -> TipSolution:
    """The tip pose of the equilibrium `solve` finds (same arguments, same tolerance),
    without the shape: the fast path for batches and loops over many ``q``.

    Warm-started from a ``guess`` of the same transition-point order, the Newton
    iteration starts from its inverse matrix (Broyden steps, one compiled call of the
    kernel, `newton_kernels`); the fallbacks are `solve`'s (cold start, continuation,
    IPOPT)."""
    flag(raise_on_failure, "raise_on_failure")
    loads, alpha, beta, graph = prepare_solve(robot, alpha, beta, loads, model, method, guess)
    t0 = time.perf_counter()
    par = graph.par.pack(alpha, beta, robot.params(), loads.vector())
    w, iters, res, how, matrix, tip = _equilibrium(robot, alpha, beta, loads, graph, par, guess)
    p_tip, r_tip = _numeric(graph).tip(w, par) if tip is None else \
        (tip[:3], tip[3:12].reshape(3, 3).T)
    sol = tip_solution(robot, loads, graph, alpha, beta, w, p_tip, r_tip,
                       solver_stats(graph, how, iters, res, t0), matrix)
    if not sol.converged and raise_on_failure:
        raise ConvergenceError(sol.solver.message, sol)
    return sol


def tip_solution(robot, loads, graph: Graph, alpha, beta, w, p_tip, r_tip,
                 stats: SolverStats, matrix) -> TipSolution:
    """The `TipSolution` of ``w`` with tip ``p_tip, r_tip`` in the base frame (output frame)."""
    p_tip, r_tip = robot.base.apply_pose(np.asarray(p_tip, dtype=float).reshape(3),
                                         np.asarray(r_tip, dtype=float).reshape(3, 3))
    return TipSolution(model=graph.model.name, converged=stats.residual <= TOLERANCE,
                       alpha=alpha, beta=beta, tip_position=p_tip, tip_rotation=r_tip,
                       solver=stats, w=w, graph_key=graph.key, newton_matrix=matrix,
                       robot=robot, loads=loads)


def prepare_solve(robot, alpha, beta, loads, model, method, guess, previous=None):
    """Validated inputs and the graph of a solve (`graph_for` near the ``guess``'s graph, or
    near the graph key ``previous`` without a guess)."""
    instance(robot, Robot, "robot", "load_robot(NAME_OR_FILE) makes one")
    check_model(model)
    loads = instance(Loads() if loads is None else loads, Loads, "loads")
    if guess is not None and not isinstance(guess, (Solution, TipSolution)):
        raise InputError("guess", "must be a Solution or TipSolution of a previous solve")
    if guess is not None and len(guess.alpha) != robot.n:
        raise InputError("guess", f"is a solution of a robot of {len(guess.alpha)} tubes; this "
                                  f"one has {robot.n}: give one of its own, or none")
    alpha, beta = check_actuation(robot, alpha, beta)
    graph = graph_for(robot, beta, loads, model, method,
                      previous=previous if guess is None else guess.graph_key)
    return loads, alpha, beta, graph


def _equilibrium(robot, alpha, beta, loads, graph: Graph, par, guess):
    """Newton from the guess (with its inverse matrix, where it applies), a cold start,
    continuation, IPOPT, until one converges: ``(w, iterations, max |g|, how, inverse
    Newton matrix, tip)``, ``tip`` the kernel's [p(L); vec R_tip] (None after a fallback)."""
    w0, matrix = warm_start(graph, par, guess)
    best = _newton(graph, w0, par, matrix)
    how = "quasi-newton" if matrix is not None and best.jacobians == 0 else "newton"
    iters = best.iterations
    if not best.residual <= TOLERANCE and guess is not None:  # the branch may have folded:
        w0 = _initial_guess(graph, par, None)  # start cold
        cold = _newton(graph, w0, par)
        iters += cold.iterations
        if cold.residual < best.residual:
            best, how = cold, "newton (cold start)"
    if not best.residual <= TOLERANCE:
        return (*fallbacks(robot, alpha, beta, loads, graph, par, w0,
                           (best.w, iters, best.residual, how, best.inverse)), None)
    return best.w, iters, best.residual, how, best.inverse, best.tip


def fallbacks(robot, alpha, beta, loads, graph: Graph, par, w0, best):
    """After Newton failed (``best``: its ``(w, iterations, max |g|, how, matrix)``):
    continuation, then IPOPT from the cold start ``w0``; the same tuple, of the best."""
    w, iters, res, how, matrix = best
    # continuation first: a few ms, where IPOPT takes ~0.1 s (compiled) to 0.5 s
    w_ct, it_ct, res_ct, _ = _continuation(robot, alpha, beta, loads, graph)
    iters += it_ct
    if res_ct < res:
        w, res, how, matrix = w_ct, res_ct, "newton+continuation", None
    if not res <= TOLERANCE:
        w_ip, it_ip = _feasibility(graph, w0, par)
        iters += it_ip
        res_ip = _residual(graph, w_ip, par)
        if res_ip < res:
            w, res, how, matrix = w_ip, res_ip, "ipopt", None
    if not res <= TOLERANCE:  # the last: the path from the aligned robot, snapping at folds
        w_sn, it_sn, res_sn, snaps = _continuation(robot, alpha, beta, loads, graph, snap=True)
        iters += it_sn
        if res_sn < res:  # (the branch: the one that path reaches; where it snapped)
            w, res, matrix = w_sn, res_sn, None
            how = "continuation from the aligned robot" + (
                "" if not snaps else " (snapped at t = " + ", ".join(f"{t:.3g}" for t in snaps)
                + " of the path)")
    return w, iters, res, how, matrix


def solver_stats(graph: Graph, how: str, iters: int, res: float, t0: float) -> SolverStats:
    converged = res <= TOLERANCE
    return SolverStats(
        method=f"{graph.method.name}/{how}", iterations=int(iters), residual=float(res),
        seconds=time.perf_counter() - t0,
        message="" if converged else
        (f"no equilibrium found: residual {res:.3g} > {TOLERANCE:g} after Newton, load "
         "continuation, IPOPT and continuation with snaps; try a warm start from a nearby "
         "solved q, smaller loads, or a finer discretisation (Shooting(max_step=...))"),
        status=Status.NOT_CONVERGED if not converged else
        Status.SNAPPED if "snapped at" in how else Status.CONVERGED)


def warm_start(graph: Graph, par, guess):
    """Where the Newton iteration of a solve of ``graph`` at ``par`` starts from ``guess``
    (None: cold): its unknowns, and the inverse Newton matrix where one applies (else None)."""
    return _initial_guess(graph, par, guess), _warm_matrix(guess, graph)


def _warm_matrix(guess, graph: Graph):
    """The guess's inverse Newton matrix where it applies to ``graph``'s unknowns: the same
    event order, model and method, or (condensed shooting, w = z) the same model and
    method across event orders: the Jacobian changes continuously when two events pass
    each other. None otherwise."""
    if guess is None or guess.graph_key is None or guess.newton_matrix is None:
        return None
    if guess.graph_key[:3] == graph.key[:3] or (guess.graph_key[1:3] == graph.key[1:3]
                                                 and graph.nw == graph.nz == guess.w.size):
        return guess.newton_matrix
    return None


def _initial_guess(graph: Graph, par, guess: Solution | None) -> np.ndarray:
    if guess is not None and guess.graph_key == graph.key and guess.w is not None:
        return guess.w
    z = np.zeros(graph.nz)
    if guess is not None and guess.graph_key is not None and guess.graph_key[1] == graph.key[1]:
        # Same model, another layout or discretisation: every strategy puts the base
        # unknowns z first in w, so they carry over (a coarse solution refined, say).
        z = guess.w[:graph.nz]
    return np.asarray(_numeric(graph).guess(z, par)).ravel()


def _residual(graph: Graph, w, par) -> float:
    g = np.asarray(_numeric(graph).residual(w, par)).ravel()
    return float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else np.inf


def _newton(graph: Graph, w0, par, matrix=None) -> NewtonResult:
    """The Newton kernel of ``graph``'s numerics (`newton_kernels`) on g(w) = 0 from ``w0``
    and, optionally, the inverse Newton matrix of a nearby solve."""
    return _numeric(graph).newton(w0, matrix, par, TOLERANCE)


def _numeric(graph: Graph):
    """Where the Newton loop evaluates ``graph``: its `compiled.Numeric` (compiled C or the VM
    through function buffers), else the graph's own Functions."""
    return graph.numeric if graph.numeric is not None else graph


def _feasibility(graph: Graph, w0, par):
    solver = _ipopt(graph)
    steps = np.zeros(0) if graph.numeric is None else graph.numeric.steps
    out = solver(x0=w0, p=np.concatenate([par, steps]), lbg=0, ubg=0)
    return np.asarray(out["x"]).ravel(), solver.stats().get("iter_count", 0)


def _continuation(robot, alpha, beta, loads, graph, steps=8, snap=False, min_step=1 / 256):
    """Follow the path from the unloaded robot with all tubes aligned (alpha_i = alpha_1, a
    configuration with a unique, stable equilibrium) to the requested alpha and loads, by
    Newton solves each warm-started from the last, in steps of ``1 / steps`` of the path:
    ``(w, iterations, max |g|, snaps)`` at the requested q (``(None, iterations, inf, ())``
    if no path gets there). The equations are 2 pi-periodic in each alpha_i: the rotations
    go the short way first (relative rotations wrapped to [-pi, pi)), then, if that path
    ends, the way the alpha are written.

    Without ``snap`` the path ends where a step fails. With ``snap`` a failed step is
    halved (down to ``min_step``); where even that fails the branch has folded: the robot
    snaps, to an equilibrium off the lost branch (`snap_starts`), and the path goes on
    from it (``snaps``: the fractions of the path where it did). An unloaded robot always
    has an equilibrium; this path finds one."""
    min_step = min_step if snap else 1.0 / steps
    iters = 0
    aligned = np.full_like(alpha, alpha[0])
    short = np.mod(alpha - aligned + np.pi, 2 * np.pi) - np.pi
    turns = [short] + \
        ([alpha - aligned] if not np.allclose(short, alpha - aligned) else [])
    num = _numeric(graph)
    par = graph.par.pack(alpha, beta, robot.params(), loads.vector())

    def at(t):
        return at_alpha(aligned + t * turn, t)

    def at_alpha(a, t):
        return graph.par.pack(a, beta, robot.params(), loads.scaled(t).vector())

    for turn in turns:
        w, it, res, *_ = _newton(graph, _initial_guess(graph, at(0.0), None), at(0.0))
        iters += it
        t, h, snaps = 0.0, 1.0 / steps, []
        while res <= TOLERANCE and t < 1:
            t_next = min(1.0, t + h)
            w_next, it, res, *_ = _newton(graph, w, at(t_next))
            iters += it
            if not res <= TOLERANCE and h > min_step:
                h, res = h / 2, 0.0  # (a steep part: a shorter step)
                continue
            if not res <= TOLERANCE and snap:  # a fold: where the robot snaps to, there or
                for t_try in np.unique(np.minimum(1.0, t_next + np.arange(steps + 1) / steps)):
                    counted = []  # (further on)

                    def newton_at(a, start, t_try=t_try):
                        par_a = at_alpha(a, t_try)
                        w0 = _initial_guess(graph, par_a, None) if start is None else start
                        w_a, it_a, res_a, *_ = _newton(graph, w0, par_a)
                        counted.append(it_a)
                        return w_a if res_a <= TOLERANCE else None
                    found = next(snap_starts(aligned + t_try * turn, w, newton_at), None)
                    iters += sum(counted)
                    if found is not None:
                        w_next, res, t_next = found, 0.0, float(t_try)
                        snaps.append(t_next)
                        break
            w, t, h = w_next, t_next, min(2 * h, 1.0 / steps)
        if res <= TOLERANCE:  # the path's end is the requested q, up to whole turns
            w, it, res, *_ = _newton(graph, np.asarray(num.guess(w[:graph.nz], par)).ravel(), par)
            iters += it
            if res <= TOLERANCE:
                return w, iters, res, tuple(snaps)
    return None, iters, np.inf, ()


#: Turns (rad) of the inner tubes from which `snap_starts` looks for another branch.
SNAP_TURNS = (0.5, -0.5, 1.0, -1.0, 2.0, -2.0)


def snap_starts(alpha, lost, solve_at):
    """Where a robot that lost its branch (``lost``, a start) at rotations ``alpha`` may snap
    to: ``solve_at(alpha, None)`` (a cold start), then, for each of `SNAP_TURNS`, the
    equilibrium with the inner tubes turned by it (``solve_at(alpha + turn, lost)``: the
    robot approaching ``alpha`` from either side in rotation) taken back to ``alpha``.
    Yields each equilibrium ``solve_at`` returns (None: it did not converge), in that order.
    The forward solve's snapping path calls it with Newton solves, `path.snap_target` with
    full solves."""
    found = solve_at(alpha, None)
    if found is not None:
        yield found
    inner = np.arange(len(alpha)) > 0
    for turn in SNAP_TURNS:
        bent = solve_at(alpha + turn * inner, lost)
        if bent is not None:
            found = solve_at(alpha, bent)
            if found is not None:
                yield found


def _solution(robot, loads, graph: Graph, w, par, alpha, beta, stats, matrix=None) -> Solution:
    out = {k: np.asarray(v) for k, v in _numeric(graph).nodes(w=w, par=par).items()}
    s = out["s"].ravel()
    full_theta = out["theta"].T
    twist_tip = np.array([full_theta[k, i] for i, k in enumerate(graph.tube_end_nodes)])
    # Zero-length segments (tied transition points) repeat a node: keep its first copy.
    keep = np.r_[True, np.diff(s) > 0]
    X = out["x"].T[keep]
    p, R, nf, m = _rod_arrays(graph, X)
    present = out["present"].T[keep].astype(bool)
    return Solution(
        model=graph.model.name, converged=stats.residual <= TOLERANCE, alpha=alpha, beta=beta,
        s=s[keep], p=p, R=R,
        n=nf, m=m, u=out["u"].T[keep], theta=np.where(present, full_theta[keep], np.nan),
        u_z=np.where(present, out["u_z"].T[keep], np.nan),
        tube_ends=beta + robot.lengths, twist_base=full_theta[0].copy(), twist_tip=twist_tip,
        solver=stats, tube_names=tuple(t.name for t in robot.tubes),
        base_position=np.asarray(robot.base.position, dtype=float),
        base_rotation=np.asarray(robot.base.rotation, dtype=float), w=w, graph_key=graph.key,
        newton_matrix=matrix, robot=robot, loads=loads)


def _rod_arrays(graph: Graph, X):
    off = graph.model.nx - 18
    p = X[:, off:off + 3]
    R = X[:, off + 3:off + 12].reshape(-1, 3, 3).transpose(0, 2, 1)  # stored column-major
    return p, R, X[:, off + 12:off + 15], X[:, off + 15:off + 18]
