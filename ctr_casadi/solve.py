"""Forward solves: the one entry function `solve`.

The discretised BVP ``g(w; par) = 0`` is solved by a Newton root-finder on the same
residual (dense or sparse LU, backtracking line search); when that fails, IPOPT solves the feasibility
problem ``min 0 s.t. g = 0`` from the same start; when that fails too, the solve follows
the path from the unloaded, aligned robot to the requested rotations and loads
(continuation). A solve warm-starts from a previous `Solution`.
"""

from __future__ import annotations

import time
from dataclasses import replace

import casadi as ca
import numpy as np

from .cache import FunctionCache
from .discretisation import make_method
from .errors import ConvergenceError, InputError
from .graph import Graph, get_graph
from .layout import event_position, make_layout
from .loads import Loads, check_actuation
from .result import Solution, SolverStats
from .robot import Robot

#: Max-norm of the residual accepted as converged (N, N m and state units).
TOLERANCE = 1e-10

_IPOPT = FunctionCache()


def _ipopt(graph: Graph) -> ca.Function:
    if graph.key not in _IPOPT:
        w = ca.MX.sym("w", graph.nw)
        par = ca.MX.sym("par", graph.par.size)
        # The family's looped residual when there is one (small, exact AD; no unrolled graph).
        num = graph.numeric
        g = num.symbolic_residual(w, par) if num is not None else graph.residual(w, par)
        nlp = {"x": w, "p": par, "f": 0, "g": g}
        _IPOPT[graph.key] = ca.nlpsol("forward_ipopt", "ipopt", nlp, {
            "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-12, "ipopt.constr_viol_tol": TOLERANCE, "ipopt.max_iter": 300,
            "error_on_fail": False, "show_eval_warnings": False,
            **getattr(num, "ipopt_options", {})})
    return _IPOPT[graph.key]


def graph_for(robot: Robot, beta, loads: Loads, model: str, method, previous=None) -> Graph:
    """The cached graph for this robot structure, transition-point order, model and method.

    ``previous`` (a graph key, e.g. of a warm-start solution) is reused when it has the
    same layout and its resolution is still within 1.5x of the requested step: nearby
    ``q`` then share one graph (batches, IK, planning) instead of re-rounding the counts."""
    lengths = [[s.length for s in t.sections] for t in robot.tubes]
    point_s = [p.s for p in loads.point_forces]
    layout = make_layout(robot.structure, beta, lengths, point_s)
    positions = [event_position(e, beta, lengths, point_s) for e in layout.events]
    seg = np.diff(np.r_[0.0, positions])
    method = make_method(method)
    if previous is not None and previous[:3] == (layout, model, method):
        relaxed = replace(method, **{method.resolution_field: 1.5 * getattr(
            method, method.resolution_field)}).resolution(seg)
        if all(old >= new for old, new in zip(previous[3], relaxed)):
            return get_graph(layout, model, method, previous[3])
    return get_graph(layout, model, method, method.resolution(seg))


def solve(robot: Robot, alpha, beta, loads: Loads | None = None, *, model: str = "multi",
          method="shooting", guess: Solution | None = None, raise_on_failure: bool = True
          ) -> Solution:
    """Solve the quasistatic equilibrium of ``robot`` at ``q = (alpha, beta)`` under ``loads``.

    ``model``: 'multi' (torsionally compliant multi-tube, the default), 'single'
    (single-tube approximation) or 'rigid' (torsionally rigid). ``method``: 'shooting',
    'collocation' or a `Shooting`/`Collocation` object. ``guess``: a previous solution to
    warm-start from. A solve that does not converge raises `ConvergenceError` (carrying
    the last iterate) unless ``raise_on_failure=False``, which returns it with
    ``converged=False``.
    """
    loads = Loads() if loads is None else loads
    if not isinstance(loads, Loads):
        raise InputError("loads", "must be a ctr_casadi.Loads")
    if guess is not None and not isinstance(guess, Solution):
        raise InputError("guess", "must be a Solution from a previous solve")
    alpha, beta = check_actuation(robot, alpha, beta)
    graph = graph_for(robot, beta, loads, model, method,
                      previous=None if guess is None else guess.graph_key)
    t0 = time.perf_counter()
    par = graph.par.pack(alpha, beta, robot.params(), loads.vector())
    w0 = _initial_guess(graph, par, guess)
    w, iters, how = _newton(graph, w0, par)
    res = _residual(graph, w, par)
    if not res <= TOLERANCE and guess is not None:  # the branch may have folded: start cold
        w0 = _initial_guess(graph, par, None)
        w_cold, it_cold, _ = _newton(graph, w0, par)
        iters += it_cold
        if _residual(graph, w_cold, par) < res:
            w, res, how = w_cold, _residual(graph, w_cold, par), "newton (cold start)"
    if not res <= TOLERANCE:
        w_ip, it_ip = _feasibility(graph, w0, par)
        iters += it_ip
        if _residual(graph, w_ip, par) < res:
            w, res, how = w_ip, _residual(graph, w_ip, par), "ipopt"
    if not res <= TOLERANCE:
        w_ct, it_ct = _continuation(robot, alpha, beta, loads, graph)
        iters += it_ct
        if w_ct is not None:
            res_ct = _residual(graph, w_ct, par)
            if res_ct < res:
                w, res, how = w_ct, res_ct, "newton+continuation"
    converged = bool(res <= TOLERANCE)
    stats = SolverStats(
        method=f"{graph.method.name}/{how}", iterations=int(iters), residual=float(res),
        seconds=time.perf_counter() - t0,
        message="" if converged else
        (f"no equilibrium found: residual {res:.3g} > {TOLERANCE:g} after Newton, IPOPT and load "
         "continuation; try a warm start from a nearby solved q, smaller loads, or a finer "
         "discretisation (Shooting(max_step=...))"))
    sol = _solution(robot, graph, w, par, alpha, beta, converged, stats)
    if not converged and raise_on_failure:
        raise ConvergenceError(stats.message, sol)
    return sol


def _initial_guess(graph: Graph, par, guess: Solution | None) -> np.ndarray:
    if guess is not None and guess.graph_key == graph.key and guess.w is not None:
        return guess.w
    z = np.zeros(graph.nz)
    if guess is not None and guess.graph_key is not None and guess.graph_key[1:3] == graph.key[1:3]:
        z = guess.w[:graph.nz]  # same model and method, other layout: reuse base unknowns
    return np.asarray(_numeric(graph).guess(z, par)).ravel()


def _residual(graph: Graph, w, par) -> float:
    g = np.asarray(_numeric(graph).residual(w, par)).ravel()
    return float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else np.inf


def _newton(graph: Graph, w0, par, max_iter: int = 40):
    """Damped Newton on g(w) = 0 with a backtracking line search on |g|."""
    w = np.asarray(w0, dtype=float).copy()
    g = np.asarray(_numeric(graph).residual(w, par)).ravel()
    norm = np.linalg.norm(g) if np.all(np.isfinite(g)) else np.inf
    for it in range(max_iter):
        if np.max(np.abs(g)) <= TOLERANCE:
            return w, it, "newton"
        _, jac = _numeric(graph).residual_jacobian(w, par)
        try:
            step = -linear_solve(jac, g)
        except (np.linalg.LinAlgError, RuntimeError):
            break
        t = 1.0
        while t > 1e-4:
            trial = w + t * step
            g_trial = np.asarray(_numeric(graph).residual(trial, par)).ravel()
            n_trial = np.linalg.norm(g_trial)
            if np.isfinite(n_trial) and n_trial <= (1 - 1e-4 * t) * norm:
                break
            t /= 2
        else:
            break
        w, g, norm = trial, g_trial, n_trial
    return w, max_iter, "newton"


def _numeric(graph: Graph):
    """Where the Newton loop evaluates ``graph``: its `compiled.Numeric` (compiled C or the VM
    through function buffers), else the graph's own Functions."""
    return graph.numeric if graph.numeric is not None else graph


def linear_solve(jac: ca.DM, rhs: np.ndarray) -> np.ndarray:
    """Solve jac x = rhs: dense LU for small systems, sparse LU (SuperLU) for large ones."""
    if isinstance(jac, np.ndarray):  # dense, from compiled.Numeric
        return np.linalg.solve(jac, rhs)
    if jac.size1() <= 300:
        return np.linalg.solve(jac.full(), rhs)
    from scipy.sparse import csc_matrix
    from scipy.sparse.linalg import splu
    rows, cols = jac.sparsity().get_triplet()
    mat = csc_matrix((np.array(jac.nonzeros()), (rows, cols)), shape=jac.shape)
    return splu(mat).solve(rhs)


def _feasibility(graph: Graph, w0, par):
    solver = _ipopt(graph)
    out = solver(x0=w0, p=par, lbg=0, ubg=0)
    return np.asarray(out["x"]).ravel(), solver.stats().get("iter_count", 0)


def _continuation(robot, alpha, beta, loads, graph, steps=8):
    """Follow the path from the unloaded robot with all tubes aligned (alpha_i = alpha_1, a
    configuration with a unique, stable equilibrium) to the requested alpha and loads, in
    ``steps`` Newton solves, each warm-started from the last."""
    w = None
    iters = 0
    aligned = np.full_like(alpha, alpha[0])
    for t in np.linspace(0, 1, steps + 1):
        par = graph.par.pack(aligned + t * (alpha - aligned), beta, robot.params(),
                             loads.scaled(t).vector())
        num = _numeric(graph)
        start = np.asarray(num.guess(np.zeros(graph.nz), par)).ravel() if w is None else w
        w, it, _ = _newton(graph, start, par)
        iters += it
        if not _residual(graph, w, par) <= TOLERANCE:
            return None, iters
    return w, iters


def _solution(robot, graph: Graph, w, par, alpha, beta, converged, stats) -> Solution:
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
        model=graph.model.name, converged=converged, alpha=alpha, beta=beta, s=s[keep], p=p, R=R,
        n=nf, m=m, u=out["u"].T[keep], theta=np.where(present, full_theta[keep], np.nan),
        u_z=np.where(present, out["u_z"].T[keep], np.nan),
        tube_ends=beta + robot.lengths, twist_base=full_theta[0].copy(), twist_tip=twist_tip,
        solver=stats, tube_names=tuple(t.name for t in robot.tubes),
        base_position=np.asarray(robot.base.position, dtype=float),
        base_rotation=np.asarray(robot.base.rotation, dtype=float), w=w, graph_key=graph.key)


def _rod_arrays(graph: Graph, X):
    off = graph.model.nx - 18
    p = X[:, off:off + 3]
    R = X[:, off + 3:off + 12].reshape(-1, 3, 3).transpose(0, 2, 1)  # stored column-major
    return p, R, X[:, off + 12:off + 15], X[:, off + 15:off + 18]
