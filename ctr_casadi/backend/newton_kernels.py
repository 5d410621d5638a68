"""Newton iterations as CasADi functions of a family (compiled with it, `compiled`): a
whole root-finding loop in one call, with no Python between the steps.

- `quasi_newton_kernel`: Broyden steps from a nearby solution and its inverse matrix (a
  warm-started `solve_tip`);
- `newton_kernel`: `solve._newton` from a start without a matrix (a cold start, or one
  continuation step), step for step: Broyden steps between Jacobians while they halve
  |g|, else a Newton step with a backtracking line search. Mapped over the rows of a batch
  (``Function.map``, threads) it solves independent rows together (`batched`).

Both take and give ``tip`` = [p(L); R_tip column-major] (the tip frame) at the returned ``w``.
"""

from __future__ import annotations

from ..model.lazy_casadi import ca

#: Most Broyden steps of the quasi-Newton kernel (a warm start needs 2-4).
QUASI_NEWTON_STEPS = 6
#: Most passes of the Newton kernel, and line-search trials per Newton step: as
#: `solve._newton` (``max_iter``; t = 1, 1/2, .. while t > 1e-4).
NEWTON_PASSES = 40
LINE_SEARCH_TRIALS = 14


def quasi_newton_kernel(res_tip: ca.Function, prefix: str, nz: int, npar: int, nseg: int
                        ) -> ca.Function:
    """``quasi_newton(w, inv, par, steps, tol) -> (w, inv, g, iterations, tip)``: from a
    nearby solution's unknowns ``w`` and inverse Newton matrix ``inv``, Broyden steps on
    g(w) = 0 (inverse update in Sherman-Morrison form), each kept only if it halves |g|;
    it stops at max |g| <= tol, at the first step that is not kept, or after
    `QUASI_NEWTON_STEPS`: one compiled call per warm-started solve."""
    w, g, tip = ca.MX.sym("w", nz), ca.MX.sym("g", nz), ca.MX.sym("tip", 12)
    inv = ca.MX.sym("inv", nz, nz)
    nrm, par, steps = ca.MX.sym("norm"), ca.MX.sym("par", npar), ca.MX.sym("steps", nseg)
    state = [w, inv, g, nrm, tip]
    step = -ca.mtimes(inv, g)
    w1 = w + step
    g1, tip1 = res_tip(w1, par, steps)
    n1 = ca.norm_2(g1)
    inv1 = _broyden(inv, step, g1 - g)[0]
    kept = n1 <= 0.5 * nrm  # false for NaN
    one = ca.Function(f"{prefix}_qn_step", state + [par, steps],
                      [w1, inv1, g1, n1, tip1, kept])
    skip = ca.Function(f"{prefix}_qn_skip", state + [par, steps], state + [ca.MX(0)])
    cond = ca.Function.conditional(f"{prefix}_qn_cond", [skip], one)
    w0, inv0 = ca.MX.sym("w", nz), ca.MX.sym("inv", nz, nz)
    par0, steps0, tol = ca.MX.sym("par", npar), ca.MX.sym("steps", nseg), ca.MX.sym("tol")
    g0, tip0 = res_tip(w0, par0, steps0)
    cur = [w0, inv0, g0, ca.norm_2(g0), tip0]
    going, count = ca.MX(1), ca.MX(0)
    for _ in range(QUASI_NEWTON_STEPS):
        going = going * (ca.mmax(ca.fabs(cur[2])) > tol)
        out = cond(going, *cur, par0, steps0)
        ok = out[5]
        cur = [ca.if_else(ok, new, old) for new, old in zip(out[:5], cur)]
        going, count = going * ok, count + going * ok
    return ca.Function(f"{prefix}_quasi_newton", [w0, inv0, par0, steps0, tol],
                       [cur[0], cur[1], cur[2], count, cur[4]],
                       ["w0", "inv0", "par", "steps", "tol"],
                       ["w", "inv", "g", "iterations", "tip"])


def _norm(g):
    """|g|, inf where g is not finite (a NaN fails every comparison)."""
    n = ca.norm_2(g)
    return ca.if_else(n < ca.inf, n, ca.inf)


def _max_abs(g, norm):
    return ca.if_else(norm < ca.inf, ca.mmax(ca.fabs(g)), ca.inf)


def _broyden(inv, step, dg):
    """`solve._broyden`: the updated inverse and whether the update is valid."""
    h = ca.mtimes(inv, dg)
    denom = ca.dot(step, h)
    ok = (ca.fabs(denom) >= 1e-300) * (ca.fabs(denom) < ca.inf)
    return inv + ca.mtimes(step - h, ca.mtimes(step.T, inv)) / denom, ok


def newton_kernel(res_tip: ca.Function, res_jac: ca.Function, prefix: str, nz: int,
                  npar: int, nseg: int) -> ca.Function:
    """``newton(w0, par, steps, tol) -> (w, g, iterations, tip, inv, has_inv)``: `solve._newton`
    from ``w0`` without a matrix, pass for pass (`NEWTON_PASSES`); ``iterations`` as it
    counts them, ``inv`` the inverse matrix it returns where ``has_inv``."""
    MX = ca.MX
    par, steps, tol = MX.sym("par", npar), MX.sym("steps", nseg), MX.sym("tol")
    w, g, tip, inv = MX.sym("w", nz), MX.sym("g", nz), MX.sym("tip", 12), MX.sym("inv", nz, nz)
    nrm, has_inv, quasi, its = MX.sym("norm"), MX.sym("has_inv"), MX.sym("quasi"), MX.sym("its")
    state = [w, g, nrm, tip, inv, has_inv, quasi, its]
    extra = [par, steps, tol]

    def function(name, outs):
        return ca.Function(f"{prefix}_nk_{name}", state + extra, outs)

    def choose(cond, new, old):
        return [ca.if_else(cond, a, b) for a, b in zip(new, old)]

    identity = function("same", state)
    # Converged at the start of a pass; after a quasi-Newton step, one more (if it helps).
    gmax = _max_abs(g, nrm)
    trial = w - ca.mtimes(inv, g)
    g_t, tip_t = res_tip(trial, par, steps)
    better = _max_abs(g_t, _norm(g_t)) < gmax
    finish = ca.Function.conditional(f"{prefix}_nk_finish_if", [identity], function(
        "finish", choose(better, [trial, g_t, _norm(g_t), tip_t], state[:4]) + state[4:]))
    # A quasi-Newton step, kept only if |g| halves (then the pass is over).
    step = -ca.mtimes(inv, g)
    trial = w + step
    g_t, tip_t = res_tip(trial, par, steps)
    n_t = _norm(g_t)
    kept = (n_t < ca.inf) * (n_t <= 0.5 * nrm)
    inv_b, valid = _broyden(inv, step, g_t - g)
    quasi_step = function("quasi", choose(kept, [trial, g_t, n_t, tip_t, inv_b, valid, 1],
                                          state[:7]) + [kept])
    # A Newton step: fresh Jacobian, backtracking line search (t = 1, 1/2, ...).
    jac = res_jac(w, par, steps)[1]
    inv_j = ca.solve(jac, MX.eye(nz))
    step = -ca.mtimes(inv_j, g)
    found, t_found = MX(0), MX(0)
    new = [w, g, nrm, tip]
    t_sym, step_sym = MX.sym("t"), MX.sym("step", nz)
    cur_sym = [MX.sym(f"c{k}", v.sparsity()) for k, v in enumerate(new)]
    trial = w + t_sym * step_sym
    g_t, tip_t = res_tip(trial, par, steps)
    n_t = _norm(g_t)
    good = (n_t < ca.inf) * (n_t <= (1 - 1e-4 * t_sym) * nrm)
    try_args = [w, nrm, step_sym, t_sym, par, steps] + cur_sym
    trial_fn = ca.Function(f"{prefix}_nk_trial", try_args,
                           choose(good, [trial, g_t, n_t, tip_t], cur_sym) + [good])
    skip_fn = ca.Function(f"{prefix}_nk_trial_skip", try_args, cur_sym + [MX(1)])
    trial_if = ca.Function.conditional(f"{prefix}_nk_trial_if", [trial_fn], skip_fn)
    t = 1.0
    for _ in range(LINE_SEARCH_TRIALS):  # t = 1, 1/2, ... until a trial is good
        out = trial_if(found, w, nrm, step, t, par, steps, *new)
        new, found_now = list(out[:4]), out[4]
        t_found = ca.if_else(found, t_found, ca.if_else(found_now, t, 0))
        found = found + (1 - found) * found_now
        t /= 2
    inv_n, valid_n = _broyden(inv_j, step, new[1] - g)
    full = t_found == 1
    newton_step = function("newton", choose(
        found, new + [ca.if_else(full * valid_n, inv_n, ca.DM.nan(nz, nz)),
                      full * valid_n, 0], state[:7]) + [found])
    # One pass: converged (finish, stop), or a kept quasi-Newton step, or a Newton step
    # (none found: stop, as `solve._newton`'s break).
    active = MX.sym("active")
    pass_in = state + [active] + extra
    done = gmax <= tol
    fin = list(finish(quasi, *state, *extra))
    q_out = list(ca.Function.conditional(f"{prefix}_nk_quasi_if", [function(
        "no_quasi", state[:7] + [MX(0)])], quasi_step)(has_inv, *state, *extra))
    q_state = q_out[:7] + [its]
    n_out = list(ca.Function.conditional(f"{prefix}_nk_newton_if", [newton_step], function(
        "no_newton", state[:7] + [MX(1)]))(q_out[7], *q_state, *extra))
    work = ca.Function(f"{prefix}_nk_work", state + extra,
                       n_out[:7] + [its + n_out[7]] + [n_out[7]])
    finished = ca.Function(f"{prefix}_nk_done", state + extra, fin + [MX(0)])
    body = ca.Function.conditional(f"{prefix}_nk_body", [finished], work)
    out = list(body(1 - done, *state, *extra))
    one_pass = ca.Function(f"{prefix}_nk_pass", pass_in, out[:8] + [active * out[8]])
    stopped = ca.Function(f"{prefix}_nk_stopped", pass_in, state + [MX(0)])
    pass_if = ca.Function.conditional(f"{prefix}_nk_pass_if", [stopped], one_pass)
    w0, par0, steps0, tol0 = MX.sym("w0", nz), MX.sym("par", npar), MX.sym("steps", nseg), \
        MX.sym("tol")
    g0, tip0 = res_tip(w0, par0, steps0)
    cur = [w0, g0, _norm(g0), tip0, ca.DM.nan(nz, nz), MX(0), MX(0), MX(0), MX(1)]
    for _ in range(NEWTON_PASSES):
        cur = list(pass_if(cur[8], *cur[:8], cur[8], par0, steps0, tol0))
    # A row still active after every pass: `solve._newton` reports max_iter iterations.
    its_out = ca.if_else(cur[8], NEWTON_PASSES, cur[7])
    return ca.Function(f"{prefix}_newton", [w0, par0, steps0, tol0],
                       [cur[0], cur[1], its_out, cur[3], cur[4], cur[5]],
                       ["w0", "par", "steps", "tol"],
                       ["w", "g", "iterations", "tip", "inv", "has_inv"])
