"""Independent forward solves, many at once: `solve_tips`.

For rows that do not follow each other (workspace samples, unrelated configurations), a
warm start from the previous row buys little and each row starts cold. Here the rows of
one family (`compiled.Family`: same layout, model and block structure; the step counts
are an input) are solved together: the family's residual and Jacobian are evaluated for
all of them in one call of the CasADi function **mapped over the rows**
(``Function.map(m, "thread", threads)``: compiled C, or the VM before the family is
compiled), and the Newton steps of all rows are one batched dense solve in numpy. The
iteration is `solve`'s cold Newton (backtracking line search on |g|), with a fresh
Jacobian every step; the rows it leaves unconverged follow the continuation from the
aligned, unloaded robot, batched the same way, and what is still unconverged then takes
`solve_tip`'s whole sequence (cold Newton, continuation, IPOPT) one row at a time. Every
row gets the equilibrium a cold `solve_tip` of it finds, to the same tolerance.

Where it pays: rows without a useful warm start, several per family (the mapped call
runs the rows on every core; the Python work per Newton step is shared by the batch).
Along a path, `solve_tip` warm-started from the previous row (one compiled quasi-Newton
call per row) is faster: that is what ``ctr solve --batch`` does unless told
``--independent``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np

from ._casadi import ca
from .loads import Loads
from .result import SolverStats, TipSolution
from .robot import Robot
from .compiled import Numeric
from .errors import InputError
from .solve import TOLERANCE, _fallbacks, _setup, _stats, solve_tip

#: Fewest rows of a mapped call: fewer go one by one (a thread map's start-up costs more).
MIN_MAPPED = 8
_MAPS: dict = {}  # (library, function, columns, threads) -> mapped Function
_EXTERNALS: dict = {}  # (library, function) -> casadi.external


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
    """One family's functions on a subset of the rows: one mapped call for a compiled
    family and at least `MIN_MAPPED` rows, else row by row (`compiled.Family.call`; on the
    VM that also accounts the time that makes the family compile when hot)."""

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

    def _call(self, name: str, w: np.ndarray, rows: np.ndarray) -> list[np.ndarray]:
        """The outputs of ``name`` for each row, stacked: (m, size) or (m, rows, cols)."""
        m = len(rows)
        if self.family.backend == "compiled" and m >= MIN_MAPPED and self.nthreads > 1:
            out = _mapped(self.family, name, m, self.nthreads)(
                w.T, self.par[rows].T, self.steps[rows].T)
            stacked = []
            for o in out:
                a = np.asarray(o)
                r, c = a.shape[0], a.shape[1] // m
                stacked.append(a.T if c == 1 else a.reshape(r, m, c).transpose(1, 0, 2))
            return stacked
        outs = [self.family.call(name, w[j], self.par[r], self.steps[r])
                for j, r in enumerate(rows)]
        return [np.array(col) for col in zip(*outs)]

    def residual(self, w, rows):
        """(g, tip) of the rows: (m, nz), (m, 12) (tip = [p(L); R(L) column-major])."""
        return self._call("residual_tip", w, rows)

    def jacobian(self, w, rows):
        """dg/dw of the rows: (m, nz, nz)."""
        return self._call("residual_jacobian", w, rows)[1]


def _max_abs(g: np.ndarray) -> np.ndarray:
    """Row-wise max |g| (inf where not finite), as `solve._max_abs`."""
    with np.errstate(invalid="ignore"):
        out = np.abs(g).max(axis=1)
    return np.where(np.all(np.isfinite(g), axis=1), out, np.inf)


def _broyden(inv, step, dg):
    """`solve._broyden` for a stack of rows: (updated inverses, where the update is valid)."""
    h = np.einsum("kij,kj->ki", inv, dg)
    denom = np.einsum("ki,ki->k", step, h)
    ok = np.isfinite(denom) & (np.abs(denom) >= 1e-300)
    s_inv = np.einsum("ki,kij->kj", step, inv)
    with np.errstate(divide="ignore", invalid="ignore"):
        new = inv + (step - h)[:, :, None] * s_inv[:, None, :] / denom[:, None, None]
    return new, ok


def _apply(inv, g):
    return np.einsum("kij,kj->ki", inv, g)


def _newton(ev: _Evaluator, w0: np.ndarray, rows: np.ndarray, max_iter: int = 40):
    """`solve._newton` from a cold start (no matrix), for ``rows`` at once, step for step
    (Newton steps with a backtracking line search; Broyden steps between Jacobians while
    they halve |g|): ``(w, max |g|, tip, inverse matrix (NaN: none), iterations)``."""
    m, nz = w0.shape
    w = w0.copy()
    g, tip = ev.residual(w, rows)
    norm = np.where(np.all(np.isfinite(g), axis=1), np.linalg.norm(g, axis=1), np.inf)
    inv = np.full((m, nz, nz), np.nan)
    has_inv = np.zeros(m, dtype=bool)
    quasi = np.zeros(m, dtype=bool)  # the last step was a quasi-Newton one
    active = np.ones(m, dtype=bool)
    iters = np.full(m, max_iter)

    def update(k, w_new, g_new, tip_new):
        w[k], g[k], tip[k] = w_new, g_new, tip_new
        norm[k] = np.linalg.norm(g_new, axis=1)

    for it in range(max_iter):
        gmax = _max_abs(g)
        done = np.flatnonzero(active & (gmax <= TOLERANCE))
        fin = done[quasi[done]]  # one more step after a quasi-Newton one (`solve._newton`)
        if fin.size:
            trial = w[fin] - _apply(inv[fin], g[fin])
            g_t, tip_t = ev.residual(trial, rows[fin])
            better = _max_abs(g_t) < gmax[fin]
            update(fin[better], trial[better], g_t[better], tip_t[better])
        active[done], iters[done] = False, it
        act = np.flatnonzero(active)
        if act.size == 0:
            break
        need = act[~has_inv[act]]
        q = act[has_inv[act]]
        if q.size:  # quasi-Newton steps, kept only if |g| falls fast
            step = -_apply(inv[q], g[q])
            trial = w[q] + step
            g_t, tip_t = ev.residual(trial, rows[q])
            n_t = np.linalg.norm(g_t, axis=1)
            keep = np.isfinite(n_t) & (n_t <= 0.5 * norm[q])
            new_inv, valid = _broyden(inv[q[keep]], step[keep], g_t[keep] - g[q[keep]])
            kq = q[keep]
            inv[kq], has_inv[kq] = new_inv, valid
            update(kq, trial[keep], g_t[keep], tip_t[keep])
            quasi[kq] = True
            need = np.sort(np.r_[need, q[~keep]])
        if need.size == 0:
            continue
        jac = ev.jacobian(w[need], rows[need])
        ok = np.all(np.isfinite(jac), axis=(1, 2))
        ok[ok] = np.abs(np.linalg.det(jac[ok])) > 1e-300
        active[need[~ok]] = False  # a singular Jacobian: `solve._newton` stops
        need, jac = need[ok], jac[ok]
        if need.size == 0:
            continue
        inv_j = np.linalg.inv(jac)
        step = -_apply(inv_j, g[need])
        t = np.ones(need.size)
        todo = np.arange(need.size)
        while todo.size:  # the line search, for every row still searching
            k = need[todo]
            trial = w[k] + t[todo, None] * step[todo]
            g_t, tip_t = ev.residual(trial, rows[k])
            n_t = np.linalg.norm(g_t, axis=1)
            good = np.isfinite(n_t) & (n_t <= (1 - 1e-4 * t[todo]) * norm[k])
            took = todo[good]
            full = t[took] == 1.0  # far from the solution: the next step takes a Jacobian
            new_inv, valid = _broyden(inv_j[took], step[took], g_t[good] - g[k[good]])
            inv[k[good]] = np.where((full & valid)[:, None, None], new_inv, np.nan)
            has_inv[k[good]] = full & valid
            quasi[k[good]] = False
            update(k[good], trial[good], g_t[good], tip_t[good])
            t[todo[~good]] /= 2
            stuck = todo[~good][t[todo[~good]] <= 1e-4]
            active[need[stuck]] = False
            todo = todo[~good][t[todo[~good]] > 1e-4]
    inv[~has_inv] = np.nan
    return w, _max_abs(g), tip, inv, iters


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
        w_t, gmax, _, _, its = _newton(ev, start, k)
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
        w_t, gmax[live], tip[live], _, its = _newton(ev, start, k)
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
            loads[k], a, b, graph = _setup(robot, alpha[k], beta[k], loads[k], model, method,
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
        w, gmax, tip, inv, iters = _newton(ev, ev.guess(rows, par[rows]), rows)
        how = np.full(len(rows), "newton (mapped)", dtype=object)
        bad = np.flatnonzero(~(gmax <= TOLERANCE))
        if bad.size:  # as `solve._equilibrium`: continuation after a failed cold Newton
            wc, gc, tc, itc = _continuation(ev, loads, robot, alpha, beta, rows[bad])
            iters[bad] += itc
            won = bad[gc <= TOLERANCE]
            w[won], gmax[won], tip[won] = wc[gc <= TOLERANCE], gc[gc <= TOLERANCE], \
                tc[gc <= TOLERANCE]
            inv[won] = np.nan
            how[won] = "newton+continuation (mapped)"
        seconds = (time.perf_counter() - t0) / len(rows)
        for j, k in enumerate(members):
            if gmax[j] <= TOLERANCE:
                stats = SolverStats(f"{graphs[k].method.name}/{how[j]}", int(iters[j]),
                                    float(gmax[j]), seconds)
                out[k] = _tip_solution(robot, graphs[k], alpha[k], beta[k], w[j], tip[j],
                                       inv[j], stats)
        for j in np.flatnonzero(~(gmax <= TOLERANCE)):  # `solve_tip`'s remaining fallbacks
            k = members[j]
            t1 = time.perf_counter()
            best = (w[j], int(iters[j]), float(gmax[j]), str(how[j]), None)
            wf, its, res, how_f, _ = _fallbacks(robot, alpha[k], beta[k], loads[k], graphs[k],
                                               pars[k], ev.guess(rows[j:j + 1], par[[k]])[0],
                                               best, short_tried=True)
            p_f, r_f = graphs[k].numeric.tip(wf, pars[k])
            out[k] = _tip_solution(robot, graphs[k], alpha[k], beta[k], wf,
                                   np.r_[p_f, r_f.T.ravel()], None,
                                   _stats(graphs[k], how_f, its, res, t1))
    for k in range(N):  # no family: `solve_tip` one by one
        if out[k] is None:
            out[k] = solve_tip(robot, alpha[k], beta[k], loads[k], model=model, method=method,
                               raise_on_failure=False)
    return out


def _tip_solution(robot, graph, alpha, beta, w, tip, inv, stats) -> TipSolution:
    """``tip``: [p(L); R(L) column-major], base frame; ``inv``: the inverse Newton matrix
    (None, or NaN: none)."""
    p_tip, r_tip = robot.base.apply_pose(tip[:3].copy(), tip[3:].reshape(3, 3).T.copy())
    return TipSolution(model=graph.model.name, converged=stats.residual <= TOLERANCE,
                       alpha=alpha.copy(), beta=beta.copy(), tip_position=p_tip, tip_rotation=r_tip, solver=stats,
                       w=w.copy(), graph_key=graph.key,
                       newton_matrix=None if inv is None or not np.all(np.isfinite(inv))
                       else inv.copy())


__all__ = ["cores", "solve_tips"]
