"""Independent forward solves, many at once: `solve_tips`.

For rows that do not follow each other (workspace samples, unrelated configurations), a
warm start from the previous row buys little and each row starts cold. Here the rows of
one family (`compiled.Family`: same layout, model and block structure; the step counts
are an input) are solved together, by one call of the family's compiled **Newton
kernel mapped over the rows** (`newton_kernels`, ``Function.map(m, "thread",
cores)``): the forward solve's Newton from the cold start, in C, the rows shared out
over the cores, with no Python between the steps. The rows it leaves unconverged take
the rest of `solve_tip`'s sequence (`solve.fallbacks`: continuation, IPOPT) one row at a
time. Every row gets the equilibrium a cold `solve_tip` of it finds, to the same
tolerance (to rounding).

Where it pays: rows without a useful warm start (results/bench/fk.md). Along a path,
`solve_tip` warm-started from the previous row (one compiled Newton call per row)
is faster: that is what ``ctr solve --batch`` does unless told ``--independent``. Before
a family is compiled, its rows run the kernel one by one on the VM.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np

from ..backend.compiled import Numeric
from ..backend.function_cache import FunctionCache
from ..backend.newton_kernels import NEWTON_PASSES
from ..description.errors import InputError
from ..description.loads import Loads
from ..description.robot import Robot
from ..model.lazy_casadi import ca
from .result import SolverStats, TipSolution
from .solve import TOLERANCE, fallbacks, prepare_solve, solve_tip, solver_stats, tip_solution

#: Fewest rows of a mapped call (a single row goes through ctypes, without casadi).
MIN_MAPPED = 2
_MAPS = FunctionCache()  # (library, function, columns, threads) -> mapped Function
_EXTERNALS = FunctionCache()  # (library, function) -> casadi.external


def cores() -> int:
    """Threads of the mapped evaluations: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _mapped(family, name: str, columns: int, nthreads: int):
    """The compiled family function ``name`` mapped over ``columns`` rows on ``nthreads``
    threads (``casadi.external`` of the family's library, ``Function.map``)."""
    key = (str(family.path), name, columns, nthreads)
    f = _MAPS.get(key)
    if f is None:
        ext = key[:2]
        if ext not in _EXTERNALS:
            _EXTERNALS[ext] = ca.external(family.meta["functions"][name], str(family.path))
        f = _MAPS[key] = _EXTERNALS[ext].map(columns, "thread", nthreads) if nthreads > 1 \
            else _EXTERNALS[ext].map(columns)
    return f


def _newton_rows(graphs, w0: np.ndarray, par: np.ndarray, nthreads: int):
    """The Newton kernel (`newton_kernels`) of one family's rows (``graphs``, their cold
    starts ``w0`` and ``par``), without a matrix: one mapped call when the family is
    compiled (at least `MIN_MAPPED` rows, more than one thread), else row by row (on the
    VM that also accounts the time that makes the family compile when hot).
    ``(w, max |g|, tip, inverse matrix (NaN: none), iterations)``, one row each."""
    family, (m, nz) = graphs[0].numeric.family, w0.shape
    if family.backend == "compiled" and m >= MIN_MAPPED and nthreads > 1:
        steps = np.array([g.numeric.steps for g in graphs])
        out = _mapped(family, "newton", m, nthreads)(
            w0.T, np.zeros((nz, nz)), 0.0, par.T, steps.T, TOLERANCE, NEWTON_PASSES)
        w, g, its, tip, inv, has, _ = (np.asarray(o) for o in out)
        inv = np.where(has.ravel()[:, None, None] > 0,
                       inv.reshape(nz, m, nz).transpose(1, 0, 2), np.nan)
        return w.T, _max_abs(g.T), tip.T, inv, its.ravel().astype(int)
    outs = [g.numeric.newton(w, None, p, TOLERANCE) for g, w, p in zip(graphs, w0, par)]
    inv = [np.full((nz, nz), np.nan) if o.inverse is None else o.inverse for o in outs]
    return (np.array([o.w for o in outs]), np.array([o.residual for o in outs]),
            np.array([o.tip for o in outs]), np.array(inv),
            np.array([o.iterations for o in outs]))


def _max_abs(g: np.ndarray) -> np.ndarray:
    """Row-wise max |g| (inf where not finite)."""
    with np.errstate(invalid="ignore"):
        out = np.abs(g).max(axis=1)
    return np.where(np.all(np.isfinite(g), axis=1), out, np.inf)


def solve_tips(robot: Robot, alpha, beta, loads: Loads | Sequence[Loads] | None = None, *,
               model: str = "multi", method="shooting", threads: int | None = None
               ) -> list[TipSolution]:
    """Tip poses of independent rows ``alpha[k], beta[k]`` ((N, n) each), solved together
    (module docstring): the equilibrium a cold `solve_tip` of each row finds, with
    ``converged=False`` where none is found. ``loads``: one `Loads` for every row or one
    per row. ``threads``: threads of the mapped evaluations (default: every core).
    Invalid rows raise `InputError` naming the row."""
    alpha = np.atleast_2d(np.asarray(alpha, dtype=float))
    beta = np.atleast_2d(np.asarray(beta, dtype=float))
    if alpha.shape != beta.shape:
        raise InputError("alpha/beta", f"need one row each per configuration, got shapes "
                                       f"{alpha.shape} and {beta.shape}")
    N = len(alpha)
    loads = [Loads() if loads is None else loads] * N if loads is None or \
        isinstance(loads, Loads) else list(loads)
    if len(loads) != N:
        raise InputError("loads", f"needs one Loads per row ({N}), got {len(loads)}")
    nthreads = cores() if threads is None else max(1, int(threads))
    graphs, pars = [], []
    for k in range(N):
        try:
            loads[k], a, b, graph = prepare_solve(robot, alpha[k], beta[k], loads[k], model, method,
                                           None)
        except InputError as exc:
            raise InputError(f"row {k + 1}: {exc.field}", exc.message) from None
        alpha[k], beta[k] = a, b
        graphs.append(graph)
        pars.append(graph.par.pack(a, b, robot.params(), loads[k].vector()))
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
            best = (w[j], int(iters[j]), float(gmax[j]), "newton", None)
            wf, its, res, how, _ = fallbacks(robot, alpha[k], beta[k], loads[k], graphs[k],
                                             pars[k], w0[j], best)
            out[k] = tip_solution(robot, loads[k], graphs[k], alpha[k].copy(), beta[k].copy(),
                                  wf, *graphs[k].numeric.tip(wf, pars[k]),
                                  solver_stats(graphs[k], how, its, res, t1), None)
    for k in range(N):  # no family: `solve_tip` one by one
        if out[k] is None:
            out[k] = solve_tip(robot, alpha[k], beta[k], loads[k], model=model, method=method,
                               raise_on_failure=False)
    return out


def _from_kernel(robot, loads, graph, alpha, beta, w, tip, inv, stats) -> TipSolution:
    """``tip``: [p(L); R_tip column-major] (the tip frame), base frame; ``inv``: the inverse Newton matrix
    (NaN: none)."""
    return tip_solution(robot, loads, graph, alpha.copy(), beta.copy(), w.copy(), tip[:3],
                         tip[3:].reshape(3, 3).T, stats,
                         inv.copy() if np.all(np.isfinite(inv)) else None)


__all__ = ["cores", "solve_tips"]
