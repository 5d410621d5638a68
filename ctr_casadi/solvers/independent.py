"""Independent forward solves, many at once: `solve_tips`.

For rows that do not follow each other (workspace samples, unrelated configurations), a
warm start from the previous row buys little and each row starts cold. Here the rows of
one family (`compiled.Family`: same layout, model and block structure; the step counts
are an input) are solved together, by one call of the family's compiled **Newton
kernel mapped over the rows** (`kernels.newton_kernel`, ``Function.map(m, "thread",
cores)``): `solve._newton` from the cold start, step for step, in C, the rows shared out
over the cores, with no Python between the steps. The rows it leaves unconverged follow
the continuation from the aligned, unloaded robot, batched the same way (one mapped call
per continuation step), and what is still unconverged then takes the rest of
`solve_tip`'s sequence (the other way round, IPOPT) one row at a time. Every row gets
the equilibrium a cold `solve_tip` of it finds, to the same tolerance (to rounding).

Where it pays: rows without a useful warm start (results/bench/fk.md). Along a path,
`solve_tip` warm-started from the previous row (one compiled quasi-Newton call per row)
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


class _Evaluator:
    """One family's kernels on a subset of its rows: one mapped call for a compiled family
    (at least `MIN_MAPPED` rows, more than one thread), else row by row
    (`compiled.Family.call`; on the VM that also accounts the time that makes the family
    compile when hot)."""

    def __init__(self, family, graphs, par: np.ndarray, steps: np.ndarray, nthreads: int):
        self.family, self.graphs, self.nthreads = family, graphs, nthreads
        self.par, self.steps = par, steps  # (N, size): every row's, read at ``rows``

    def pack(self, row: int, alpha, beta, params, loads) -> np.ndarray:
        return self.graphs[row].par.pack(alpha, beta, params, loads)

    def guess(self, rows, par, z=None) -> np.ndarray:
        """The unknowns the family's guess makes of ``z`` (default 0: a cold start)."""
        nz = self.graphs[rows[0]].nz
        return np.array([np.ravel(self.family.call(
            "guess", np.zeros(nz) if z is None else z[j], par[j])[0])
            for j in range(len(rows))])

    def newton(self, w0: np.ndarray, rows: np.ndarray):
        """The family's Newton kernel (`kernels.newton_kernel`: `solve._newton` from ``w0``
        without a matrix) for ``rows``: ``(w, max |g|, tip, inverse matrix (NaN: none),
        iterations)``, one row each."""
        m = len(rows)
        if self.family.backend == "compiled" and m >= MIN_MAPPED and self.nthreads > 1:
            out = _mapped(self.family, "newton", m, self.nthreads)(
                w0.T, self.par[rows].T, self.steps[rows].T, TOLERANCE)
            w, g, its, tip, inv, has = (np.asarray(o) for o in out)
            nz = w.shape[0]
            w, g, tip, its, has = w.T, g.T, tip.T, its.ravel(), has.ravel()
            inv = inv.reshape(nz, m, nz).transpose(1, 0, 2)
        else:
            outs = [self.family.call("newton", w0[j], self.par[r], self.steps[r], TOLERANCE)
                    for j, r in enumerate(rows)]
            w, g, its, tip, inv, has = (np.array(col) for col in zip(*outs))
            its, has = its.ravel(), has.ravel()
        inv = np.where(has[:, None, None] > 0, inv, np.nan)
        return w, _max_abs(g), tip, inv, its.astype(int)


def _max_abs(g: np.ndarray) -> np.ndarray:
    """Row-wise max |g| (inf where not finite), as `solve._max_abs`."""
    with np.errstate(invalid="ignore"):
        out = np.abs(g).max(axis=1)
    return np.where(np.all(np.isfinite(g), axis=1), out, np.inf)


def _continuation(ev: _Evaluator, loads, robot, alpha, beta, rows, steps=8):
    """`solve._continuation`'s first path (the rotations the short way round, from the
    aligned, unloaded robot, in ``steps`` cold-matrix Newton solves), for ``rows`` at once:
    ``(w, max |g|, tip, iterations)`` (max |g| = inf where the path stops)."""
    n = robot.n
    params = robot.params()
    target = ev.par[rows].copy()
    aligned = np.repeat(alpha[rows, :1], n, axis=1)
    turn = np.mod(alpha[rows] - aligned + np.pi, 2 * np.pi) - np.pi
    m = len(rows)
    w = np.zeros((m, ev.graphs[rows[0]].nw))
    live = np.arange(m)  # rows whose path has not stopped
    iters = np.zeros(m, dtype=int)
    for step_k, t in enumerate(np.linspace(0, 1, steps + 1)):
        k = rows[live]
        ev.par[k] = [ev.pack(r, aligned[j] + t * turn[j], beta[r], params,
                          loads[r].scaled(t).vector()) for j, r in zip(live, k)]
        start = ev.guess(k, ev.par[k]) if step_k == 0 else w[live]
        w_t, gmax, _, _, its = ev.newton(start, k)
        iters[live] += its
        w[live] = w_t
        live = live[gmax <= TOLERANCE]
        if live.size == 0:
            break
    ev.par[rows] = target
    gmax = np.full(m, np.inf)
    tip = np.full((m, 12), np.nan)
    if live.size:  # at the requested q, up to whole turns: the same equilibrium
        k = rows[live]
        start = ev.guess(k, ev.par[k], w[live, :ev.graphs[k[0]].nz])
        w_t, gmax[live], tip[live], _, its = ev.newton(start, k)
        w[live] = w_t
        iters[live] += its
    return w, gmax, tip, iters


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
        rows = np.array(members)
        par = np.zeros((N, len(pars[members[0]])))
        steps = np.zeros((N, graphs[members[0]].numeric.steps.size))
        for k in members:
            par[k], steps[k] = pars[k], graphs[k].numeric.steps
        ev = _Evaluator(graphs[members[0]].numeric.family, graphs, par, steps, nthreads)
        w, gmax, tip, inv, iters = ev.newton(ev.guess(rows, par[rows]), rows)
        how = np.full(len(rows), "newton (mapped)", dtype=object)
        bad = np.flatnonzero(~(gmax <= TOLERANCE))
        if bad.size:  # as `solve._equilibrium`: continuation after a failed cold Newton
            wc, gc, tc, itc = _continuation(ev, loads, robot, alpha, beta, rows[bad])
            iters[bad] += itc
            ok = gc <= TOLERANCE
            won = bad[ok]
            w[won], gmax[won], tip[won] = wc[ok], gc[ok], tc[ok]
            inv[won] = np.nan
            how[won] = "newton+continuation (mapped)"
        seconds = (time.perf_counter() - t0) / len(rows)
        for j, k in enumerate(members):
            if gmax[j] <= TOLERANCE:
                stats = SolverStats(f"{graphs[k].method.name}/{how[j]}", int(iters[j]),
                                    float(gmax[j]), seconds)
                out[k] = _from_kernel(robot, loads[k], graphs[k], alpha[k], beta[k], w[j], tip[j],
                                      inv[j], stats)
        for j in np.flatnonzero(~(gmax <= TOLERANCE)):  # `solve_tip`'s remaining fallbacks
            k = members[j]
            t1 = time.perf_counter()
            best = (w[j], int(iters[j]), float(gmax[j]), str(how[j]), None)
            wf, its, res, how_f, _ = fallbacks(robot, alpha[k], beta[k], loads[k], graphs[k],
                                               pars[k], ev.guess(rows[j:j + 1], par[[k]])[0],
                                               best, short_tried=True)
            out[k] = tip_solution(robot, loads[k], graphs[k], alpha[k].copy(), beta[k].copy(), wf,
                                   *graphs[k].numeric.tip(wf, pars[k]),
                                   solver_stats(graphs[k], how_f, its, res, t1), None)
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
