"""The Newton root-finder, as a CasADi Function: the whole iteration in one call, with no
Python between the steps. One algorithm serves every root-finding of the package: the
forward solve (cold, or warm from a nearby solution's inverse matrix), the rows of a batch
mapped over threads (``Function.map``), the continuation steps and the snap map's
arclength corrector (`newton_kernel` of any residual).

A pass: converged (max |g| <= tol) ends it; with an inverse matrix, a Broyden step
(Sherman-Morrison update of the inverse) is kept if it halves |g|; otherwise a Newton step
with a fresh Jacobian, damped by a backtracking line search on |g| (t = 1, 1/2, ... while
t > 1e-4). Only an undamped Newton step keeps its (Broyden-updated) inverse for the next
pass: far from the root the next step takes a new Jacobian. A quasi-Newton iterate just
inside the tolerance takes one more step (it converges superlinearly, not quadratically,
and finite differences of solutions would see its error). Sparse systems (``dense=False``)
solve each Newton step by sparse LU (SuperLU, `sparse_lu`) and take a Jacobian every pass.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..model.lazy_casadi import ca

#: Most passes (the ``passes`` input may ask for fewer), and line-search trials per Newton
#: step (t = 1, 1/2, .. while t > 1e-4).
NEWTON_PASSES = 40
LINE_SEARCH_TRIALS = 14
#: Most passes of the arclength corrector (a step that needs more is halved).
CORRECTOR_PASSES = 12


class NewtonResult(NamedTuple):
    w: np.ndarray
    iterations: int
    """Passes taken (`NEWTON_PASSES`, or the ``passes`` asked for, when not converged)."""
    residual: float
    """max |g(w)| (inf where not finite)."""
    inverse: np.ndarray | None
    """The inverse Newton matrix at ``w`` where the last pass kept one (a warm start's)."""
    tip: np.ndarray
    """The residual function's second output at ``w`` (a forward solve: [p(L); vec R_tip],
    the tip frame, column-major)."""
    jacobians: int
    """Newton steps taken (fresh Jacobians): 0 when the given matrix sufficed."""


def run(call, w0, inverse, par, steps, tol, passes=NEWTON_PASSES, *, dense: bool = True
        ) -> NewtonResult:
    """One evaluation of a kernel through ``call`` (numpy in, numpy out, e.g.
    `compiled.Family.call` bound to ``"newton"``), from ``w0`` and an optional ``inverse``
    matrix (used when it is an (nw, nw) array and the kernel is ``dense``)."""
    w0 = np.asarray(w0, dtype=float).ravel()
    n = w0.size
    has = dense and isinstance(inverse, np.ndarray) and inverse.shape == (n, n)
    inv0 = inverse.ravel(order="F") if has else np.zeros(n * n if dense else 0)
    w, g, its, tip, inv, has_inv, jacs = call(w0, inv0, float(has), par, steps, tol,
                                              float(passes))
    gmax = float(np.abs(g).max()) if g.size else 0.0  # NaN propagates: reported as inf
    inv = np.asarray(inv).reshape(n, n, order="F") if inv.size and has_inv.item() > 0 else None
    return NewtonResult(np.asarray(w).ravel(), int(its.item()),
                        gmax if gmax <= np.inf else np.inf, inv, np.asarray(tip).ravel(),
                        int(jacs.item()))


def _norm(g):
    """|g|, inf where g is not finite (a NaN fails every comparison)."""
    n = ca.norm_2(g)
    return ca.if_else(n < ca.inf, n, ca.inf)


def _max_abs(g, norm):
    return ca.if_else(norm < ca.inf, ca.mmax(ca.fabs(g)), ca.inf)


def _broyden(inv, step, dg):
    """Broyden's update of an inverse Jacobian after ``step`` changed g by ``dg``, and
    whether the update is valid."""
    h = ca.mtimes(inv, dg)
    denom = ca.dot(step, h)
    ok = (ca.fabs(denom) >= 1e-300) * (ca.fabs(denom) < ca.inf)
    return inv + ca.mtimes(step - h, ca.mtimes(step.T, inv)) / denom, ok


def superlu_solve(jac, rhs) -> np.ndarray:
    """``jac^-1 rhs`` for a sparse CasADi matrix ``jac`` by SuperLU (scipy's ``splu``,
    fill-reducing column order), one factorisation for every column of ``rhs``."""
    sp = jac.sparsity()
    return _superlu(np.array(jac.nonzeros()), np.array(sp.row()), np.array(sp.colind()),
                    jac.shape, np.asarray(rhs, dtype=float))


def _superlu(data, row, colind, shape, rhs) -> np.ndarray:
    """``A^-1 rhs`` for ``A`` in compressed columns (CasADi's nonzero order)."""
    from scipy.sparse import csc_matrix
    from scipy.sparse.linalg import splu
    return splu(csc_matrix((data, row, colind), shape=shape)).solve(rhs)


def sparse_lu(name: str, sparsity):
    """A Function ``x = A^-1 b`` for a sparse ``A`` of ``sparsity`` (SuperLU, as
    `superlu_solve`, on the nonzeros' buffers), inside a kernel on the VM; NaN where ``A``
    is singular. Keep a reference while the kernel lives (CasADi does not)."""
    row, colind = np.array(sparsity.row()), np.array(sparsity.colind())
    n = sparsity.size1()

    class SparseLU(ca.Callback):  # (defined here: importing casadi only when used)
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct(name, {})

        def get_n_in(self):
            return 2

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return sparsity if i == 0 else ca.Sparsity.dense(n, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(n, 1)

        def has_eval_buffer(self):
            return True

        def eval_buffer(self, args, res):
            out = np.frombuffer(res[0], dtype=float)
            try:
                out[:] = _superlu(np.frombuffer(args[0], dtype=float), row, colind, (n, n),
                                  np.frombuffer(args[1], dtype=float))
            except RuntimeError:  # singular
                out[:] = np.nan
            return 0

    return SparseLU()


def newton_kernel(res_tip: ca.Function, res_jac: ca.Function, prefix: str, *,
                  sparse_solve=None, max_passes: int = NEWTON_PASSES) -> ca.Function:
    """``newton(w0, inv0, has_inv0, par, steps, tol, passes) -> (w, g, iterations, tip, inv,
    has_inv, jacobians)`` for ``res_tip(w, par, steps) -> (g, tip)`` and ``res_jac(w, par,
    steps) -> (g, dg/dw)`` (module docstring); ``inv0`` is used where ``has_inv0``. With a
    ``sparse_solve`` (of the Jacobian's sparsity) the matrices are 0 x 0 (no inverse is
    kept). ``passes`` (at run time) is at most ``max_passes`` (unrolled in the Function)."""
    MX = ca.MX
    nz, npar, nseg = res_tip.size1_in(0), res_tip.size1_in(1), res_tip.size1_in(2)
    dense = sparse_solve is None
    ntip, ni = res_tip.size1_out(1), nz if dense else 0
    par, steps, tol = MX.sym("par", npar), MX.sym("steps", nseg), MX.sym("tol")
    w, g, tip, inv = MX.sym("w", nz), MX.sym("g", nz), MX.sym("tip", ntip), MX.sym("inv", ni, ni)
    nrm, has_inv, quasi = MX.sym("norm"), MX.sym("has_inv"), MX.sym("quasi")
    its, jacs = MX.sym("its"), MX.sym("jacs")
    state = [w, g, nrm, tip, inv, has_inv, quasi, its, jacs]
    extra = [par, steps, tol]

    def function(name, outs):
        return ca.Function(f"{prefix}_nk_{name}", state + extra, outs)

    def choose(cond, new, old):
        return [ca.if_else(cond, a, b) for a, b in zip(new, old)]

    def conditional(name, when_false, when_true):
        return ca.Function.conditional(f"{prefix}_nk_{name}", [when_false], when_true)

    gmax = _max_abs(g, nrm)
    identity = function("same", state)
    if dense:
        # Converged after a quasi-Newton step: one more step, if it helps.
        trial = w - ca.mtimes(inv, g)
        g_t, tip_t = res_tip(trial, par, steps)
        better = _max_abs(g_t, _norm(g_t)) < gmax
        finish = conditional("finish_if", identity, function(
            "finish", choose(better, [trial, g_t, _norm(g_t), tip_t], state[:4]) + state[4:]))
        # A quasi-Newton step, kept only if |g| halves (then the pass is over).
        step = -ca.mtimes(inv, g)
        trial = w + step
        g_t, tip_t = res_tip(trial, par, steps)
        n_t = _norm(g_t)
        kept = (n_t < ca.inf) * (n_t <= 0.5 * nrm)
        inv_b, valid = _broyden(inv, step, g_t - g)
        quasi_step = conditional("quasi_if", function("no_quasi", state[:7] + [MX(0)]), function(
            "quasi", choose(kept, [trial, g_t, n_t, tip_t, inv_b, valid, 1], state[:7])
            + [kept]))
    # A Newton step: fresh Jacobian, backtracking line search (t = 1, 1/2, ...).
    jac = res_jac(w, par, steps)[1]
    if dense:
        inv_j = ca.solve(jac, MX.eye(nz))
        step = -ca.mtimes(inv_j, g)
    else:
        step = -sparse_solve(jac, g)
    found, t_found = MX(0), MX(0)
    new = [w, g, nrm, tip]
    t_sym, step_sym = MX.sym("t"), MX.sym("step", nz)
    cur_sym = [MX.sym(f"c{k}", v.sparsity()) for k, v in enumerate(new)]
    trial = w + t_sym * step_sym
    g_t, tip_t = res_tip(trial, par, steps)
    n_t = _norm(g_t)
    good = (n_t < ca.inf) * (n_t <= (1 - 1e-4 * t_sym) * nrm)
    try_args = [w, nrm, step_sym, t_sym, par, steps] + cur_sym
    trial_if = ca.Function.conditional(
        f"{prefix}_nk_trial_if",
        [ca.Function(f"{prefix}_nk_trial", try_args,
                     choose(good, [trial, g_t, n_t, tip_t], cur_sym) + [good])],
        ca.Function(f"{prefix}_nk_trial_skip", try_args, cur_sym + [MX(1)]))
    t = 1.0
    for _ in range(LINE_SEARCH_TRIALS):  # t = 1, 1/2, ... until a trial is good
        out = trial_if(found, w, nrm, step, t, par, steps, *new)
        new, found_now = list(out[:4]), out[4]
        t_found = ca.if_else(found, t_found, ca.if_else(found_now, t, 0))
        found = found + (1 - found) * found_now
        t /= 2
    if dense:
        inv_n, valid_n = _broyden(inv_j, step, new[1] - g)
        keep = (t_found == 1) * valid_n
        kept_inv = [ca.if_else(keep, inv_n, ca.DM.nan(nz, nz)), keep]
    else:
        kept_inv = [inv, MX(0)]
    newton_step = function("newton", choose(found, new + kept_inv + [0], state[:7])
                           + [its, jacs + 1, found])
    # One pass: converged (finish, stop), or a kept quasi-Newton step, or a Newton step
    # (none found: stop).
    if dense:
        q_out = list(quasi_step(has_inv, *state, *extra))
    else:
        q_out = state[:7] + [MX(0)]
    q_state = q_out[:7] + [its, jacs]
    n_out = list(conditional("newton_if", newton_step, function(
        "no_newton", state + [MX(1)]))(q_out[7], *q_state, *extra))
    work = function("work", n_out[:7] + [its + n_out[9], n_out[8], n_out[9]])
    fin = list(finish(quasi, *state, *extra)) if dense else state
    body = conditional("body", function("done", fin + [MX(0)]), work)
    active, limit = MX.sym("active"), MX.sym("limit")
    out = list(body(1 - (gmax <= tol), *state, *extra))
    pass_in = state + [active] + extra
    pass_if = conditional("pass_if", ca.Function(f"{prefix}_nk_stopped", pass_in,
                                                 state + [active]),
                          ca.Function(f"{prefix}_nk_pass", pass_in, out))
    w0, par0, steps0, tol0 = MX.sym("w0", nz), MX.sym("par", npar), MX.sym("steps", nseg), \
        MX.sym("tol")
    inv0, has0 = MX.sym("inv0", ni, ni), MX.sym("has_inv0")
    g0, tip0 = res_tip(w0, par0, steps0)
    cur = [w0, g0, _norm(g0), tip0, inv0, has0 if dense else MX(0), MX(0), MX(0), MX(0),
           MX(1)]
    for k in range(max_passes):  # (a stopped iteration passes its state through)
        cur = list(pass_if(cur[9] * (k < limit), *cur, par0, steps0, tol0))
    # Still going after the passes asked for: all of them counted.
    its_out = ca.if_else(cur[9], ca.fmin(limit, max_passes), cur[7])
    return ca.Function(f"{prefix}_newton", [w0, inv0, has0, par0, steps0, tol0, limit],
                       [cur[0], cur[1], its_out, cur[3], cur[4], cur[5], cur[8]],
                       ["w0", "inv0", "has_inv0", "par", "steps", "tol", "passes"],
                       ["w", "g", "iterations", "tip", "inv", "has_inv", "jacobians"])


def arclength_kernel(residual: ca.Function, coordinate: ca.Function, prefix: str
                     ) -> ca.Function:
    """`newton_kernel` of the pseudo-arclength corrector of an equilibrium curve in the plane
    of (a parameter ``a``, a scalar ``c`` of the solution): unknowns ``y = [w; a]``,
    parameters ``p = [par0; t (2); target (2); dpar; cp]``, residual ``F = [g(w, par0 + a
    dpar); t . ((a, c(w, par, cp)) - target)]``; its second output is ``c``.
    ``residual(w, par, steps) -> g`` (first output), ``coordinate(w, par, steps, cp) -> c``."""
    nw, npar, nseg = residual.size1_in(0), residual.size1_in(1), residual.size1_in(2)
    ncp = coordinate.size1_in(3)
    y, p, steps = ca.MX.sym("y", nw + 1), ca.MX.sym("p", 2 * npar + 4 + ncp), \
        ca.MX.sym("steps", nseg)
    w, a = y[:nw], y[nw]
    t, target = p[npar:npar + 2], p[npar + 2:npar + 4]
    par = p[:npar] + a * p[npar + 4:2 * npar + 4]
    c = coordinate(w, par, steps, p[2 * npar + 4:])
    F = ca.vertcat(residual.call([w, par, steps])[0],
                   t[0] * (a - target[0]) + t[1] * (c - target[1]))
    return newton_kernel(ca.Function(f"{prefix}_arc_residual", [y, p, steps], [F, c]),
                         ca.Function(f"{prefix}_arc_jacobian", [y, p, steps],
                                     [F, ca.jacobian(F, y)]), f"{prefix}_arc",
                         max_passes=CORRECTOR_PASSES)
