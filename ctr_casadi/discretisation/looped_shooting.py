"""Condensed shooting in looped form: the transcription `Shooting(condensed=True)` makes of a
graph, restated with loops so that it is small enough to compile and serves every
resolution (the RK4 step counts per segment are an input).

One RK4 step function per set of tubes present (at most ``n`` of them), and blocks of 1, 2,
4, 8, ... of its steps (each built by doubling the one before); a segment runs the blocks
whose bit is set in its step count. The Jacobian comes from forward sensitivities (RK4
applied to the variational equations, which is forward-mode AD of the RK4 recursion). The
functions are built from a graph's own ingredients (`Graph.source`: the `Problem`, the
segment parameters, the model's right-hand side, `strategies.rk4`) and reproduce the
graph's numbers to rounding (tests/test_compiled.py). `backend.compiled` makes a *family*
of them per (event order, model, capacity).
"""

from __future__ import annotations

from ..model.graph import N_LOAD, Graph, load_dict
from ..model.lazy_casadi import ca
from ..model.mechanics import tip_pose
from .strategies import rk4


def looped_functions(graph: Graph, prefix: str, bits: int) -> tuple[dict, dict]:
    """The looped numerics of ``graph``'s family and their metadata.

    Functions (``steps``: RK4 steps per segment, integers as floats):
    ``residual(w, par, steps) -> g``, ``residual_jacobian(w, par, steps) -> (g, jac_g_w)``,
    ``guess(z, par) -> w`` and ``nodes(w, par, steps) -> rows [s; x; u; theta; u_z]`` of
    every node slot (`backend.compiled.Numeric` picks the key's nodes and takes the tip from the last);
    for the IPOPT problems ``residual_tip(w, par, steps) -> (g, [p(L); R_tip])`` (the tip
    frame, `mechanics.tip_pose`) and
    ``order(par)``. A segment of ``steps < 2**bits`` steps runs the blocks of ``2**j`` steps (``j < bits``)
    whose bit is set in ``steps``."""
    src = graph.source
    if src is None:
        raise ValueError("looped_functions needs a built graph (Graph.source)")
    prob, par_sx, z_sx, seg_sp = src["problem"], src["par"], src["z"], src["segments"]
    model, pl, layout = graph.model, graph.par, graph.layout
    n, nx, nz, nseg = pl.n, prob.nx, prob.nz, len(prob.lengths)
    assert graph.nw == nz, "condensed shooting: w = z"
    nn = 1 + nx + 3 + 2 * n  # node rows: s, x, u, theta, u_z
    alpha_sx, _, _, load_sx = pl.split(par_sx)
    xs = ca.SX.sym("x", nx)
    Xs = ca.SX.sym("X", nx, nz)
    patterns: dict = {}
    # The Jacobi test's boundary conditions b(s) (`analysis.stability`): the end condition
    # of every non-tip tube that has one, then the tip conditions.
    end_tubes = [i for i in range(n - 1) if model.tube_end(xs, i) is not None]
    end_rows = {i: ca.jacobian(model.tube_end(xs, i), xs) for i in end_tubes}
    nb = len(end_tubes) + prob.tip(xs).numel()
    m = seed_count(n)

    def looped(step, ny, name, nodes_rows=0):
        """(y, qh, bits of the step count) -> y, or (y, node columns), for a step
        (y, qh) -> y, or (y, column): blocks of 2**j steps, by doubling, each run or not."""
        y = ca.MX.sym("y", ny)
        qh = ca.MX.sym("qh", step.size1_in(1))
        block, conds = step, []
        for j in range(bits):
            if j:  # two blocks of 2**(j-1) steps
                outs = block.call([y, qh])
                outs2 = block.call([outs[0], qh])
                cols = [ca.horzcat(outs[1], outs2[1])] if nodes_rows else []
                block = ca.Function(f"{name}_{2 ** j}", [y, qh], [outs2[0]] + cols)
            skip = [y, ca.DM.zeros(nodes_rows, 2 ** j)] if nodes_rows else [y]
            conds.append(ca.Function.conditional(
                f"{name}_c{2 ** j}", [ca.Function(f"{name}_skip{2 ** j}", [y, qh], skip)], block))
        on = ca.MX.sym("on", bits)
        yk, cols = y, []
        for j, cond in enumerate(conds):
            outs = cond.call([on[j], yk, qh])
            yk = outs[0]
            cols += outs[1:]
        return ca.Function(name, [y, qh, on], [yk] + ([ca.horzcat(*cols)] if cols else []))

    def pattern(sp):
        """Looped segment functions for one set of tubes present."""
        present = tuple(s is not None for s in sp)
        if present in patterns:
            return patterns[present]
        i = len(patterns)
        spv = [ca.SX.sym(f"sp{j}", 4) if s is not None else None for j, s in enumerate(sp)]
        al = ca.SX.sym("alpha", n)
        ld = ca.SX.sym("load", N_LOAD)
        q = ca.vertcat(*[v for v in spv if v is not None], al, ld)
        sp_sym = [None if v is None else tuple(v[j] for j in range(4)) for v in spv]
        f = model.rhs(xs, sp_sym, al, load_dict(ld))  # as graph.build_graph's rhs_k
        rhs = ca.Function(f"{prefix}_rhs{i}", [xs, q], [f], {"cse": True})
        rhs_j = ca.Function(f"{prefix}_rhsj{i}", [xs, Xs, q], [f, ca.jtimes(f, xs, Xs)],
                            {"cse": True})
        # Node outputs as graph.build_graph's `nodes`: curvature, twist, torsion u_z.
        th, tau = model.twist(xs, al)
        uz = ca.vertcat(*[0 if s is None else tau[j] / s[1] for j, s in enumerate(sp_sym)])
        out = ca.Function(f"{prefix}_out{i}", [xs, q],
                          [ca.densify(ca.vertcat(model.curvature(xs, sp_sym, al), th, uz))],
                          {"cse": True})
        nq = q.numel()
        qh = ca.MX.sym("qh", nq + 1)
        qm, h = qh[:nq], qh[nq]
        y = ca.MX.sym("y", nx)
        step = ca.Function(f"{prefix}_step{i}", [y, qh], [rk4(lambda v: rhs(v, qm), y, h)])
        yj = ca.MX.sym("yj", nx * (1 + nz))

        def augmented(v):  # the variational equations: d/dz of x' = f(x)
            fv, fj = rhs_j(v[:nx], ca.reshape(v[nx:], nx, nz), qm)
            return ca.vertcat(fv, ca.vec(fj))
        step_j = ca.Function(f"{prefix}_stepj{i}", [yj, qh], [rk4(augmented, yj, h)])
        ys = ca.MX.sym("ys", nx + 1)  # [x; s]
        x1 = rk4(lambda v: rhs(v, qm), ys[:nx], h)
        s1 = ys[nx] + h
        step_n = ca.Function(f"{prefix}_stepn{i}", [ys, qh],
                             [ca.vertcat(x1, s1), ca.vertcat(s1, x1, out(x1, qm))])
        # db/dx with the rows of the tubes present (those of ended tubes are zero here; their
        # condition at their end is `jacobi`'s second output).
        b_x = ca.Function(f"{prefix}_bx{i}", [xs, q], [ca.densify(ca.vertcat(
            *[end_rows[t] if present[t] else ca.SX(1, nx) for t in end_tubes],
            ca.jacobian(model.tip(xs, al, load_dict(ld)), xs)))], {"cse": True})
        yb = ca.MX.sym("yb", nx * (1 + nz) + 1)  # [x; vec(dx/dz); s]
        yb1 = rk4(augmented, yb[:-1], h)
        X1 = ca.reshape(yb1[nx:], nx, nz)
        step_b = ca.Function(f"{prefix}_stepb{i}", [yb, qh], [
            ca.vertcat(yb1, yb[-1] + h),
            ca.vertcat(yb[-1] + h, ca.vec(ca.mtimes(b_x(yb1[:nx], qm), X1)))])
        # Sensitivities in z and in m directions S of par (`tip_rates`), by RK4 on the
        # variational equations: state [x; vec([dx/dz, dx/dp])], segment input
        # [q; h; vec(d[q; h]/dp)]. The step h moves with p (beta moves the segment ends): the
        # segment is integrated in s / h, x' = h f(x) with a unit step (the same RK4), whose
        # variational equation has the term f dh/dp (also where h = 0).
        Xa, Qp = ca.SX.sym("Xa", nx, nz + m), ca.SX.sym("Qp", nq, m)
        dh, hs = ca.SX.sym("dh", 1, m), ca.SX.sym("h")
        fxa = ca.jtimes(f, xs, Xa)
        rhs_s = ca.Function(f"{prefix}_rhss{i}", [xs, Xa, q, Qp, dh, hs], [hs * f, ca.horzcat(
            hs * fxa[:, :nz], hs * (fxa[:, nz:] + ca.jtimes(f, q, Qp)) + ca.mtimes(f, dh))],
            {"cse": True})
        ya = ca.MX.sym("ya", nx * (1 + nz + m))
        qa = ca.MX.sym("qa", (nq + 1) * (1 + m))
        dq = ca.reshape(qa[nq + 1:], nq + 1, m)

        def augmented_s(v):
            fv, fa = rhs_s(v[:nx], ca.reshape(v[nx:], nx, nz + m), qa[:nq], dq[:nq, :],
                           dq[nq, :], qa[nq])
            return ca.vertcat(fv, ca.vec(fa))
        step_s = ca.Function(f"{prefix}_steps{i}", [ya, qa], [rk4(augmented_s, ya, 1.0)])
        patterns[present] = {
            "segs": looped(step_s, nx * (1 + nz + m), f"{prefix}_segs{i}"),
            "seg": looped(step, nx, f"{prefix}_seg{i}"),
            "segj": looped(step_j, nx * (1 + nz), f"{prefix}_segj{i}"),
            "segn": looped(step_n, nx + 1, f"{prefix}_segn{i}", nodes_rows=nn),
            "segb": looped(step_b, nx * (1 + nz) + 1, f"{prefix}_segb{i}",
                           nodes_rows=1 + nb * nz),
            "b_x": b_x, "out": out, "present": [1 if p else 0 for p in present]}
        return patterns[present]

    # Per segment: [section parameters of the tubes present, alpha, loads, step h].
    steps_sx = ca.SX.sym("steps", nseg)
    seg_q = [ca.vertcat(*[ca.vertcat(*s) for s in sp if s is not None], alpha_sx,
                        load_sx[:N_LOAD], length / steps_sx[k])
             for k, (length, sp) in enumerate(zip(prob.lengths, seg_sp))]
    segpar = ca.Function(f"{prefix}_segpar", [par_sx, steps_sx], seg_q, {"cse": True})
    x0 = prob.x0(z_sx)
    init = ca.Function(f"{prefix}_x0", [z_sx, par_sx],
                       [ca.densify(x0), ca.densify(ca.jacobian(x0, z_sx))])
    afters = []
    for k in range(nseg):
        xa, conds = prob.after[k](xs)
        c = ca.vertcat(*conds) if conds else ca.SX(0, 1)
        afters.append(ca.Function(f"{prefix}_after{k}", [xs, par_sx],
                                  [xa, c, ca.jacobian(xa, xs), ca.jacobian(c, xs)]))
    tip_c = prob.tip(xs)
    tipf = ca.Function(f"{prefix}_tipc", [xs, par_sx], [tip_c, ca.jacobian(tip_c, xs)])
    p_tip, R_tip = tip_pose(model, xs, alpha_sx)
    pose = ca.Function(f"{prefix}_pose", [xs, par_sx], [ca.vertcat(p_tip, ca.vec(R_tip))])

    w = ca.MX.sym("w", nz)
    par = ca.MX.sym("par", pl.size)
    steps = ca.MX.sym("steps", nseg)
    qs = segpar.call([par, steps])  # a list, also for one segment
    # The bits of each segment's step count (which blocks of 2**j steps run).
    on = [ca.vertcat(*[ca.fmod(ca.floor(steps[k] / 2 ** j), 2) for j in range(bits)])
          for k in range(nseg)]
    x, X = init(w, par)
    xr = xn = x
    sn = ca.MX(0)
    g, G, gr, cols = [], [], [], []
    p0 = pattern(seg_sp[0])
    cols.append(ca.vertcat(0, x, p0["out"](x, qs[0][:-1])))
    # The Jacobi test's pass: the state and dx/dz, b's Jacobian J(s) = db/dz at every node.
    xb, Xb, sb = x, X, ca.MX(0)
    cols_b = [ca.vertcat(0, ca.vec(ca.mtimes(p0["b_x"](x, qs[0][:-1]), X)))]
    fixed = {}
    for k, sp in enumerate(seg_sp):
        pat = pattern(sp)
        yj = pat["segj"](ca.vertcat(x, ca.vec(X)), qs[k], on[k])
        x, X = yj[:nx], ca.reshape(yj[nx:], nx, nz)
        xa, c, Ja, Jc = afters[k](x, par)
        g.append(c)
        G.append(ca.mtimes(Jc, X))
        x, X = xa, ca.mtimes(Ja, X)
        xr = pat["seg"](xr, qs[k], on[k])
        xr, cr = afters[k](xr, par)[:2]
        gr.append(cr)
        yn, c_k = pat["segn"](ca.vertcat(xn, sn), qs[k], on[k])
        cols.append(c_k)
        xn, sn = afters[k](yn[:nx], par)[0], yn[nx]
        yb, c_b = pat["segb"](ca.vertcat(xb, ca.vec(Xb), sb), qs[k], on[k])
        cols_b.append(c_b)
        xb, Xb, sb = yb[:nx], ca.reshape(yb[nx:-1], nx, nz), yb[-1]
        for t in end_tubes:  # a tube ending here: its condition's rows stay as they are now
            if layout.tube_end_segment(t) == k:
                fixed[t] = ca.mtimes(ca.Function(f"{prefix}_end{t}", [xs], [end_rows[t]])(xb),
                                     Xb)
        xa_b, _, Ja_b, _ = afters[k](xb, par)
        xb, Xb = xa_b, ca.mtimes(Ja_b, Xb)
    t, Jt = tipf(x, par)
    g.append(t)
    G.append(ca.mtimes(Jt, X))
    gr.append(tipf(xr, par)[0])
    names = ["w", "par", "steps"]
    fns = {
        "residual": ca.Function(f"{prefix}_residual", [w, par, steps],
                                [ca.densify(ca.vertcat(*gr))], names, ["g"]),
        "residual_jacobian": ca.Function(
            f"{prefix}_residual_jacobian", [w, par, steps],
            [ca.densify(ca.vertcat(*g)), ca.densify(ca.vertcat(*G))], names, ["g", "jac_g_w"]),
        # per node slot [s; vec(J(s))], J with zero rows for the tubes that have ended, and
        # those rows (each tube's condition at its end, end_tubes order)
        "jacobi": ca.Function(f"{prefix}_jacobi", [w, par, steps],
                              [ca.densify(ca.horzcat(*cols_b)),
                               ca.densify(ca.vertcat(*[fixed[t] for t in end_tubes])
                                          if end_tubes else ca.MX(0, nz))],
                              names, ["nodes", "ended"]),
        "nodes": ca.Function(f"{prefix}_nodes", [w, par, steps],
                             [ca.densify(ca.horzcat(*cols))], names, ["nodes"]),
    }
    # For the IPOPT problems (`nlp`): g and the tip [p(L); R_tip column-major], and the
    # margins of the event order (>= 0 while q keeps this family's layout).
    fns["residual_tip"] = ca.Function(f"{prefix}_residual_tip", [w, par, steps],
                                      [ca.densify(ca.vertcat(*gr)),
                                       ca.densify(pose(xr, par))], names, ["g", "tip"])
    fns["order"] = ca.Function(f"{prefix}_order", [par_sx], [ca.densify(graph.order(par_sx))],
                               ["par"], ["margin"])
    fns["tip_rates"] = _tip_rates(prefix, pattern, prob, model, pl, seg_sp, seg_q, par_sx,
                                  steps_sx, z_sx, xs, segpar, on, w, par, steps, m)
    zg = ca.MX.sym("z", nz)
    fns["guess"] = ca.Function(f"{prefix}_guess", [zg, par], [ca.densify(graph.guess(zg, par))],
                               ["z", "par"], ["w"])
    meta = {"family": repr((layout, model.name, bits)), "model": model.name, "bits": bits,
            "nx": nx, "nz": nz, "n": n,
            "presence": [[1 if s is not None else 0 for s in sp] for sp in seg_sp],
            "tube_end_segments": [layout.tube_end_segment(i) for i in range(n)],
            "jacobi_tubes": end_tubes, "jacobi_rows": nb,
            "casadi": ca.__version__}
    return fns, meta


def seed_count(n: int) -> int:
    """Parameter directions of one `tip_rates` call: a robot's Jacobian and compliance
    columns (alpha, beta, tip force, tip moment)."""
    return 2 * n + 6


def _tip_rates(prefix, pattern, prob, model, pl, seg_sp, seg_q, par_sx, steps_sx, z_sx, xs,
               segpar, on, w, par, steps, m):
    """``tip_rates(w, par, steps, S) -> (g_w, g_S, y_w, y_S)``: the Jacobians of the residual
    g and of the outputs y = [p(L); vec R_tip (column-major)] in ``w`` and in the
    ``m`` directions ``S`` (npar x m) of ``par``, by forward sensitivities of the looped
    recursion (what the implicit-function-theorem derivatives need, `analysis.sensitivity`)."""
    nx, nz = prob.nx, prob.nz
    x0 = prob.x0(z_sx)
    init = ca.Function(f"{prefix}_x0s", [z_sx, par_sx], [
        ca.densify(x0), ca.densify(ca.jacobian(x0, z_sx)), ca.densify(ca.jacobian(x0, par_sx))])
    seg_dq = ca.Function(f"{prefix}_segpard", [par_sx, steps_sx],
                         [ca.densify(ca.jacobian(qk, par_sx)) for qk in seg_q], {"cse": True})
    afters = []
    for k in range(len(seg_sp)):
        xa, conds = prob.after[k](xs)
        c = ca.vertcat(*conds) if conds else ca.SX(0, 1)
        afters.append(ca.Function(f"{prefix}_afters{k}", [xs, par_sx], [
            xa, ca.jacobian(xa, xs), ca.jacobian(xa, par_sx), ca.jacobian(c, xs),
            ca.jacobian(c, par_sx)]))
    tip_c = prob.tip(xs)
    alpha = pl.split(par_sx)[0]
    p_tip, R_tip = tip_pose(model, xs, alpha)
    y = ca.vertcat(p_tip, ca.vec(R_tip))
    ends = ca.Function(f"{prefix}_tips", [xs, par_sx], [
        ca.jacobian(tip_c, xs), ca.jacobian(tip_c, par_sx), ca.jacobian(y, xs),
        ca.jacobian(y, par_sx)])
    S = ca.MX.sym("S", pl.size, m)
    qs, dqs = segpar.call([par, steps]), seg_dq.call([par, steps])
    x, X, Xp = init(w, par)
    Xp = ca.mtimes(Xp, S)
    gz, gp = [], []
    for k, sp in enumerate(seg_sp):
        ya = pattern(sp)["segs"](ca.vertcat(x, ca.vec(ca.horzcat(X, Xp))),
                                 ca.vertcat(qs[k], ca.vec(ca.mtimes(dqs[k], S))), on[k])
        x, XA = ya[:nx], ca.reshape(ya[nx:], nx, nz + m)
        X, Xp = XA[:, :nz], XA[:, nz:]
        xa, Ja, Ja_p, Jc, Jc_p = afters[k](x, par)
        gz.append(ca.mtimes(Jc, X))
        gp.append(ca.mtimes(Jc, Xp) + ca.mtimes(Jc_p, S))
        x, X, Xp = xa, ca.mtimes(Ja, X), ca.mtimes(Ja, Xp) + ca.mtimes(Ja_p, S)
    Jt, Jt_p, Jy, Jy_p = ends(x, par)
    gz.append(ca.mtimes(Jt, X))
    gp.append(ca.mtimes(Jt, Xp) + ca.mtimes(Jt_p, S))
    return ca.Function(f"{prefix}_tip_rates", [w, par, steps, S], [
        ca.densify(ca.vertcat(*gz)), ca.densify(ca.vertcat(*gp)), ca.densify(ca.mtimes(Jy, X)),
        ca.densify(ca.mtimes(Jy, Xp) + ca.mtimes(Jy_p, S))],
        ["w", "par", "steps", "S"], ["g_w", "g_S", "y_w", "y_S"])
