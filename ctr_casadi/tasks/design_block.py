"""The design NLP's per-configuration block and its stability proxy, on the numerics the
forward solve uses (`design` has the maths).

A configuration's block is ``(w, par, steps, sel) -> [residual; middle; event-order margins;
sigma]``: the BVP residual and the tip (or the relative twist of a snap check) come from
`Numeric.symbolic_tip` / `symbolic_order`, and the stability proxy ``sigma`` from the node
states of the same numerics. For a family (`compiled.Numeric`) those are its *looped*
functions, with the RK4 step counts ``steps`` and the node selection ``sel`` inputs: which
columns of the family's node matrix run for this resolution (`Numeric.node_index`) is a
parameter, so one block (and one design NLP over it) serves every resolution of the family,
and it can be compiled (`nlp`). For a graph without a family (`GraphNumeric`) they are the
graph's own functions, and ``steps`` is empty.

``sel`` packs three selections of node columns (`selection`): ``mask`` (the nodes
``s_j`` at which ``det J(s_j) / det J(0)`` enters the soft minimum, up to `PROXY_NODES` of
the running ones spread evenly), ``ends`` (one column per tube: its distal-end node) and
``after`` (per non-tip tube, the columns at or beyond its end, where its free-end condition
is frozen at the end node).
"""

from __future__ import annotations

import itertools

import numpy as np

from ..backend.function_cache import FunctionCache
from ..description.errors import InputError
from ..model.graph import Graph, load_dict
from ..model.lazy_casadi import ca

#: Sharpness of the soft minimum of the determinant ratios (its bias is <= log(N) / rho).
SOFTMIN_RHO = 100.0
#: Shooting nodes used by the stability proxy (spread evenly over the robot).
PROXY_NODES = 64
_DET = FunctionCache()
_BLOCK = FunctionCache()


def _det_laplace(A) -> ca.SX:
    """Exact determinant of a small square SX matrix by Laplace expansion along the rows,
    memoised over column subsets (n 2^n products instead of n!)."""
    n = A.shape[0]
    memo = {(): ca.SX(1)}
    for k in range(1, n + 1):
        for cols in itertools.combinations(range(n), k):
            total = ca.SX(0)
            for idx, j in enumerate(cols):
                term = A[k - 1, j] * memo[cols[:idx] + cols[idx + 1:]]
                total = total + term if (k - 1 + idx) % 2 == 0 else total - term
            memo[cols] = total
    return memo[tuple(range(n))]


def _det_function(n: int) -> ca.Function:
    """det of an n x n matrix as a Function (built once per size)."""
    if n not in _DET:
        A = ca.SX.sym("A", n, n)
        _DET[n] = ca.Function(f"det{n}", [A], [_det_laplace(A)])
    return _DET[n]


def _columns(graph: Graph) -> tuple[int, np.ndarray]:
    """(columns of the node matrix, column of each running node)."""
    num = graph.numeric
    if num.looped:
        return num.family.symbolic("nodes").size2_out(0), num.node_index
    count = graph.nodes.size2_out(0)
    return count, np.arange(count)


def selection(graph: Graph, max_nodes: int = PROXY_NODES) -> np.ndarray:
    """``sel`` of ``graph`` (module docstring): ``[mask, ends (n), after (n - 1)]``, each a
    column of the node matrix's width, stacked."""
    ncols, index = _columns(graph)
    n = graph.layout.n
    count = len(index)
    pick = sorted(set(np.linspace(0, count - 1, min(count, max_nodes + 1)).round().astype(int)))
    sel = np.zeros((ncols, 2 * n))
    sel[index[pick[1:]], 0] = 1.0  # pick[0] is s = 0: the reference det J(0)
    for i, e in enumerate(graph.tube_end_nodes):
        sel[index[e], 1 + i] = 1.0
        if i < n - 1:
            sel[index[e:], 1 + n + i] = 1.0
    return sel.ravel(order="F")


def _node_states(graph: Graph, w, par, steps):
    """(s, X, theta): arc length, states and tube twists at every column of the node matrix."""
    num = graph.numeric
    if num.looped:
        nx, n = num.nx, num.n
        M = num.family.symbolic("nodes")(w, par, steps)
        return M[0, :], M[1:1 + nx, :], M[4 + nx:4 + nx + n, :]
    out = graph.nodes(w=w, par=par)
    return out["s"], out["x"], out["theta"]


def _proxy_terms(graph: Graph, w, par, steps, sel, rho: float):
    """(sigma, ratio at every column, s at every column) as MX expressions."""
    if graph.nw != graph.nz:
        raise InputError("method", "the design's stability proxy needs single shooting "
                                   "(Shooting(condensed=True), the default)")
    n, model = graph.layout.n, graph.model
    s, X, _ = _node_states(graph, w, par, steps)
    nx, ncols = X.shape
    S = ca.reshape(sel, ncols, 2 * n)
    mask, ends, after = S[:, 0], S[:, 1:1 + n], S[:, 1 + n:]
    # b(s_j): the free-end conditions of the non-tip tubes (frozen once a tube has ended)
    # and the tip conditions, at every column.
    xs, xe, ps = ca.SX.sym("x", nx), ca.SX.sym("x_end", nx * max(n - 1, 1)), \
        ca.SX.sym("par", graph.par.size)
    parts = [c for i in range(n - 1)
             if (c := model.tube_end(xe[i * nx:(i + 1) * nx], i)) is not None]
    alpha, _, _, loads = graph.par.split(ps)
    parts.append(model.tip(xs, alpha, load_dict(loads)))
    bc = ca.Function("boundary_conditions", [xs, xe, ps], [ca.vertcat(*parts)])
    frozen = []
    for i in range(n - 1):
        a = ca.repmat(after[:, i].T, nx, 1)
        frozen.append(X * (1 - a) + ca.repmat(ca.mtimes(X, ends[:, i]), 1, ncols) * a)
    XE = ca.vertcat(*frozen) if frozen else ca.MX.zeros(nx, ncols)  # a column per node
    B = bc.map(ncols)(X, XE, ca.repmat(par, 1, ncols))
    nb = B.shape[0]
    J = ca.jacobian(ca.vec(B), w)
    dets = _det_function(nb).map(ncols)(
        ca.horzcat(*[J[j * nb:(j + 1) * nb, :] for j in range(ncols)])).T
    ratio = dets / dets[0]
    sigma = -ca.log(ca.sum1(mask * ca.exp(-rho * ratio))) / rho
    return sigma, ratio, s.T


def stability_proxy(graph: Graph, rho: float = SOFTMIN_RHO,
                    max_nodes: int = PROXY_NODES) -> ca.Function:
    """``(w, par) -> (sigma, r, s)``: soft minimum ``sigma`` of the determinant ratios
    ``r_j = det J(s_j) / det J(0)`` at the selected nodes ``s_j`` (`design`). Needs a
    single-shooting graph (``w`` = the base unknowns)."""
    w, par = ca.MX.sym("w", graph.nw), ca.MX.sym("par", graph.par.size)
    steps = ca.DM(graph.numeric.steps)
    sel = selection(graph, max_nodes)
    sigma, ratio, s = _proxy_terms(graph, w, par, steps, ca.DM(sel), rho)
    picked = np.flatnonzero(sel[:len(sel) // (2 * graph.layout.n)])
    return ca.Function("stability_proxy", [w, par], [sigma, ratio[picked], s[picked]],
                       ["w", "par"], ["sigma", "ratio", "s"])


def block_function(graph: Graph, twist_tube: int | None = None):
    """``(w, par, steps, sel) -> [residual; middle; event-order margins; sigma]`` of one
    configuration on ``graph``'s numerics, ``middle`` the tip position (a target) or, with
    ``twist_tube = k``, the relative twist ``theta_k(d_k) - theta_1(d_1)`` of the tube ends
    (a snap check). Its Jacobian is built once (``custom_jacobian``: the proxy's row by
    one reverse sweep) and shared by every design NLP on the same numerics. Returns the
    function and the number of order margins."""
    num = graph.numeric
    key = (num.nlp_key, twist_tube)
    if key in _BLOCK:
        return _BLOCK[key]
    n = graph.layout.n
    ncols, _ = _columns(graph)
    w, par = ca.MX.sym("w", graph.nw), ca.MX.sym("par", graph.par.size)
    steps, sel = ca.MX.sym("steps", num.steps.size), ca.MX.sym("sel", ncols * 2 * n)
    residual, tip, _ = num.symbolic_tip(w, par, steps)
    if twist_tube is None:
        middle = tip
    else:
        _, _, theta = _node_states(graph, w, par, steps)
        ends = ca.reshape(sel, ncols, 2 * n)[:, 1:1 + n]
        at_end = ca.mtimes(theta, ends)  # (n, n): tube i's twist at tube j's end
        middle = at_end[twist_tube, twist_tube] - at_end[0, 0]
    first = ca.vertcat(residual, middle, num.symbolic_order(par))
    sigma = _proxy_terms(graph, w, par, steps, sel, SOFTMIN_RHO)[0]
    y = ca.vertcat(first, sigma)
    grad_w, grad_par = ca.gradient(sigma, w), ca.gradient(sigma, par)  # one reverse sweep
    names = ["w", "par", "steps", "sel"]
    jac = ca.Function("jac_design_block", [w, par, steps, sel, ca.MX.sym("out_y", y.shape)],
                      [ca.vertcat(ca.jacobian(first, w), grad_w.T),
                       ca.vertcat(ca.jacobian(first, par), grad_par.T),
                       ca.MX(y.numel(), steps.numel()), ca.MX(y.numel(), sel.numel())],
                      names + ["out_y"], [f"jac_y_{k}" for k in names])
    fn = ca.Function("design_block", [w, par, steps, sel], [y], names, ["y"],
                     {"custom_jacobian": jac, "jac_penalty": 0, "never_inline": True})
    _BLOCK[key] = (fn, first.numel() - middle.numel() - graph.nw)
    return _BLOCK[key]
