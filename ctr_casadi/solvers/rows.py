"""Many forward solves at once: `solve_tips`, for independent rows or for a path.

**Independent rows.** For rows that do not follow each other (workspace samples, unrelated
configurations), a warm start from the previous row buys little and each row starts cold.
Here the rows of one family (`compiled.Family`: same layout, model and block structure;
the step counts are an input) are solved together, by one call of the family's compiled
**Newton kernel mapped over the rows** (`newton_kernels`, ``Function.map(m, "thread",
cores)``): the forward solve's Newton from the cold start, in C, the rows shared out over
the cores, with no Python between the steps. The rows it leaves unconverged take
the rest of `solve_tip`'s sequence (`solve.fallbacks`: continuation, IPOPT) one row at a
time. Every row gets the equilibrium a cold `solve_tip` of it finds, to the same
tolerance (to rounding).

Where it pays: rows without a useful warm start (results/bench/fk.md). Along a path,
`solve_tip` warm-started from the previous row (one compiled Newton call per row)
is faster: that is what ``ctr solve --batch`` does unless told ``--independent``. Before
a family is compiled, its rows run the kernel one by one on the VM.

**A path** (``path=True``): each row starts from the last converged row's solution, as a
loop of `solve_tip` calls does, and gets the same equilibrium (to rounding). The rows of
one compiled family are solved by one call of its Newton kernel **folded over the rows**
(``Function.mapaccum``: the unknowns and the inverse Newton matrix of each row are the next
row's start), with no Python between the rows. A row the fold leaves unconverged takes
`solve_tip`'s whole sequence (cold start, continuation, IPOPT), and the fold goes on after
it. Rows without a compiled family are solved by `solve_tip`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..backend.compiled import Numeric
from ..backend.evaluators import FunctionEvaluator
from ..backend.function_cache import memoised
from ..backend.newton_kernels import NEWTON_PASSES
from ..description.checks import flag, instance, integer, real_array
from ..description.errors import InputError
from ..description.loads import Loads
from ..description.robot import Robot
from ..discretisation.strategies import make_method
from ..model.lazy_casadi import ca
from ..model.mechanics import check_model
from .result import Solution, SolverStats, TipSolution
from .solve import (TOLERANCE, fallbacks as solve_fallbacks, prepare_solve, solve_tip,
                    solver_stats, tip_solution, warm_start)

#: Fewest rows of a mapped call (a single row goes through ctypes, without casadi).
MIN_MAPPED = 2
#: Most rows of a folded call (`_fold`): its row counts are powers of two up to this, so
#: that a few folded Functions serve every path.
FOLD_ROWS = 64


def cores() -> int:
    """Threads of the mapped evaluations: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


# The Functions below are memoised per family: a family's library does not change once it
# is compiled (only compiled families get here).
@memoised()
def _mapped(family, name: str, columns: int, nthreads: int):
    """The compiled family function ``name`` mapped over ``columns`` rows on ``nthreads``
    threads (``casadi.external`` of the family's library, ``Function.map``)."""
    ext = _external(family, name)
    return ext.map(columns, "thread", nthreads) if nthreads > 1 else ext.map(columns)


@memoised()
def _folded(family, rows: int) -> FunctionEvaluator:
    """The compiled Newton kernel of ``family`` folded over ``rows`` rows
    (``Function.mapaccum`` on its ``w``, ``inv`` and ``has_inv``)."""
    return FunctionEvaluator(
        _external(family, "newton").mapaccum("newton_path", rows, [0, 1, 2], [0, 4, 5]))


@memoised()
def _external(family, name: str):
    """``casadi.external`` of a function of a compiled family's library."""
    return ca.external(family.meta["functions"][name], str(family.path))


def _newton_rows(graphs, w0: np.ndarray, par: np.ndarray, nthreads: int):
    """The Newton kernel (`newton_kernels`) of one family's rows (``graphs``, their cold
    starts ``w0`` and ``par``), without a matrix: one mapped call when the family is
    compiled (at least `MIN_MAPPED` rows, more than one thread), else row by row (on the
    VM that also accounts the time that makes the family compile when hot).
    ``(w, max |g|, tip, inverse matrices (None: none), iterations)``, one row each."""
    family, (m, nz) = graphs[0].numeric.family, w0.shape
    if family.backend == "compiled" and m >= MIN_MAPPED and nthreads > 1:
        steps = np.array([g.numeric.steps for g in graphs])
        out = _mapped(family, "newton", m, nthreads)(
            w0.T, np.zeros((nz, nz)), 0.0, par.T, steps.T, TOLERANCE, NEWTON_PASSES)
        w, g, its, tip, inv, has, _ = (np.asarray(o) for o in out)
        inv = [inv[:, j * nz:(j + 1) * nz] if has.ravel()[j] > 0 else None for j in range(m)]
        return w.T, _max_abs(g.T), tip.T, inv, its.ravel().astype(int)
    outs = [g.numeric.newton(w, None, p, TOLERANCE) for g, w, p in zip(graphs, w0, par)]
    return (np.array([o.w for o in outs]), np.array([o.residual for o in outs]),
            np.array([o.tip for o in outs]), [o.inverse for o in outs],
            np.array([o.iterations for o in outs]))


def _max_abs(g: np.ndarray) -> np.ndarray:
    """Row-wise max |g| (inf where not finite)."""
    with np.errstate(invalid="ignore"):
        out = np.abs(g).max(axis=1)
    return np.where(np.all(np.isfinite(g), axis=1), out, np.inf)


def solve_tips(robot: Robot, alpha, beta, loads: Loads | Sequence[Loads] | None = None, *,
               model: str = "multi", method="shooting", threads: int | None = None,
               path: bool = False, guess: TipSolution | None = None,
               fallbacks: bool = True) -> list[TipSolution]:
    """Tip poses of the rows ``alpha[k], beta[k]`` ((N, n) each), solved together (module
    docstring), with ``converged=False`` where no equilibrium is found. ``loads``: one
    `Loads` for every row or one per row. Invalid rows raise `InputError` naming the row.

    ``path=False``: independent rows, each the equilibrium a cold `solve_tip` of it finds;
    ``threads``: threads of the mapped evaluations (default: every core).
    ``path=True``: the rows follow each other, each warm-started from the last converged
    row's solution (the first from ``guess``, a previous solution, if given): the
    equilibria of `solve_tip` calls made so, one compiled call for many rows.
    ``fallbacks=False`` (independent rows of a compiled family): a row the mapped Newton
    leaves unconverged is returned so, without `solve_tip`'s fallbacks (seconds a row where
    no equilibrium is found; starts for a search need not pay them)."""
    instance(robot, Robot, "robot")
    check_model(model)  # (here: no row may check them)
    make_method(method)
    rows = []
    for name, value in (("alpha", alpha), ("beta", beta)):
        arr = real_array(value, finite=False)  # (a row that is not finite fails on its own)
        arr = None if arr is None else np.atleast_2d(arr)
        if arr is None or arr.ndim != 2 or arr.shape[1] != robot.n:
            raise InputError(name, f"must be rows of {robot.n} real numbers (one row per "
                                   "configuration)")
        rows.append(arr)
    alpha, beta = rows
    if alpha.shape != beta.shape:
        raise InputError("alpha/beta", f"need one row each per configuration, got shapes "
                                       f"{alpha.shape} and {beta.shape}")
    N = len(alpha)
    loads = [Loads() if loads is None else loads] * N if loads is None or \
        isinstance(loads, Loads) else list(loads) if isinstance(loads, (list, tuple)) else None
    if loads is None or len(loads) != N or not all(isinstance(lo, Loads) for lo in loads):
        raise InputError("loads", f"needs one Loads for every row or one per row ({N})")
    flag(path, "path")
    flag(fallbacks, "fallbacks")
    if threads is not None:
        integer(threads, "threads")
    if guess is not None and not isinstance(guess, (Solution, TipSolution)):
        raise InputError("guess", "must be a Solution or TipSolution of a previous solve")
    if path and not fallbacks:
        raise InputError("fallbacks", "False applies to independent rows (path=False)")
    if path:
        return _path(robot, alpha, beta, loads, model, method, guess)
    if guess is not None:
        raise InputError("guess", "warm-starts a path: give it with path=True")
    nthreads = cores() if threads is None else max(1, int(threads))
    graphs, pars = [], []
    for k in range(N):
        loads[k], alpha[k], beta[k], graph = _prepare_row(k, robot, alpha[k], beta[k],
                                                          loads[k], model, method)
        graphs.append(graph)
        pars.append(graph.par.pack(alpha[k], beta[k], robot.params(), loads[k].vector()))
    out: list[TipSolution | None] = [None] * N
    groups: dict = {}
    for k, graph in enumerate(graphs):
        if isinstance(graph.numeric, Numeric) and graph.nw == graph.nz:
            groups.setdefault(graph.numeric.family.name, []).append(k)
    for members in groups.values():
        t0 = time.perf_counter()
        fam = [graphs[k] for k in members]
        par = np.array([pars[k] for k in members])
        w0 = np.array([np.ravel(g.numeric.guess(np.zeros(g.nz), p)) for g, p in zip(fam, par)])
        w, gmax, tip, inv, iters = _newton_rows(fam, w0, par, nthreads)
        seconds = (time.perf_counter() - t0) / len(members)
        for j, k in enumerate(members):
            if gmax[j] <= TOLERANCE:
                stats = SolverStats(f"{graphs[k].method.name}/newton (mapped)", int(iters[j]),
                                    float(gmax[j]), seconds)
                out[k] = _from_kernel(robot, loads[k], graphs[k], alpha[k], beta[k], w[j],
                                      tip[j], inv[j], stats)
                continue
            t1 = time.perf_counter()  # as `solve._equilibrium`: the fallbacks, row by row
            wf, its, res, how, _ = best = (w[j], int(iters[j]), float(gmax[j]), "newton", None)
            if fallbacks:
                wf, its, res, how, _ = solve_fallbacks(robot, alpha[k], beta[k], loads[k],
                                                       graphs[k], pars[k], w0[j], best)
            out[k] = tip_solution(robot, loads[k], graphs[k], alpha[k].copy(), beta[k].copy(),
                                  wf, *graphs[k].numeric.tip(wf, pars[k]),
                                  solver_stats(graphs[k], how, its, res, t1), None)
    for k in range(N):  # no family: `solve_tip` one by one
        if out[k] is None:
            out[k] = solve_tip(robot, alpha[k], beta[k], loads[k], model=model, method=method,
                               raise_on_failure=False)
    return out


def _prepare_row(k: int, robot, alpha, beta, loads, model, method, guess=None, previous=None):
    """`prepare_solve` of row ``k`` (an error names the row)."""
    try:
        return prepare_solve(robot, alpha, beta, loads, model, method, guess, previous)
    except InputError as exc:
        raise InputError(f"row {k + 1}: {exc.field}", exc.message) from None


def _path(robot, alpha, beta, loads, model, method, guess) -> list[TipSolution]:
    """The rows of a path in order (`solve_tips` with ``path=True``): the rows of one
    compiled family by `_fold`, at most `FOLD_ROWS` (a power of two) a call; the others,
    and a row the fold leaves unconverged, by `solve_tip`."""
    out: list[TipSolution] = []
    previous, k, N = guess, 0, len(alpha)
    rows: list = []  # rows k, k+1, ... of one compiled family, prepared with their graphs
    while k < N:
        key = rows[-1][3].key if rows else None if previous is None else previous.graph_key
        for j in range(k + len(rows), min(N, k + FOLD_ROWS)):  # the graphs solve_tip would use
            lo, a, b, graph = _prepare_row(j, robot, alpha[j], beta[j], loads[j], model,
                                           method, previous if j == k else None, key)
            num = graph.numeric
            foldable = isinstance(num, Numeric) and graph.nw == graph.nz and \
                num.backend == "compiled"
            if not foldable or (rows and num.family is not rows[0][3].numeric.family):
                break
            rows.append((lo, a, b, graph, graph.par.pack(a, b, robot.params(), lo.vector())))
            key = graph.key
        m = 1 << (len(rows).bit_length() - 1) if rows else 0
        done = _fold(robot, rows[:m], previous) if m > 1 else []
        # Every row folded converged: the rows prepared beyond the power of two stay valid
        # (each from the one before), for the next fold.
        rows = rows[m:] if m > 1 and len(done) == m else []
        if len(done) < max(m, 1):  # a row not folded, or the first the fold left unconverged
            j = k + len(done)
            done.append(solve_tip(robot, alpha[j], beta[j], loads[j], model=model,
                                  method=method, guess=previous if not done else done[-1],
                                  raise_on_failure=False))
        for sol in done:
            out.append(sol)
            previous = sol if sol.converged else previous
        k += len(done)
    return out


def _fold(robot, rows, previous) -> list[TipSolution]:
    """Rows of one compiled family (``(loads, alpha, beta, graph, par)``, in order) by one
    call of the family's Newton kernel folded over them, the first from ``previous``: the
    solutions up to the first row that did not converge."""
    t0 = time.perf_counter()
    graph0 = rows[0][3]
    w0, matrix = warm_start(graph0, rows[0][4], previous)
    nz, m = w0.size, len(rows)
    has = matrix is not None
    w, g, its, tip, inv, has_inv, jacs = _folded(graph0.numeric.family, m)(
        w0, matrix.ravel(order="F") if has else np.zeros(nz * nz), float(has),
        np.concatenate([r[4] for r in rows]), np.concatenate([r[3].numeric.steps for r in rows]),
        np.full(m, TOLERANCE), np.full(m, float(NEWTON_PASSES)))
    gmax, seconds = _max_abs(g.T), (time.perf_counter() - t0) / m
    had = np.r_[float(has), has_inv.ravel()[:-1]] > 0  # whether row j started with a matrix
    out = []
    for j, (lo, a, b, graph, _) in enumerate(rows):
        if not gmax[j] <= TOLERANCE:
            break
        how = "quasi-newton" if had[j] and jacs[0, j] == 0 else "newton"
        stats = replace(solver_stats(graph, how, int(its[0, j]), float(gmax[j]), t0),
                        seconds=seconds)
        inv_j = inv[:, j * nz:(j + 1) * nz] if has_inv[0, j] > 0 else None
        out.append(_from_kernel(robot, lo, graph, a, b, w[:, j], tip[:, j], inv_j, stats))
    return out


def _from_kernel(robot, loads, graph, alpha, beta, w, tip, inv, stats) -> TipSolution:
    """``tip``: [p(L); R_tip column-major] (the tip frame), base frame; ``inv``: the inverse
    Newton matrix the kernel kept (None: none)."""
    keep = inv is not None and np.all(np.isfinite(inv))
    return tip_solution(robot, loads, graph, alpha.copy(), beta.copy(), w.copy(), tip[:3],
                         tip[3:].reshape(3, 3).T, stats, inv.copy() if keep else None)


__all__ = ["cores", "solve_tips"]
