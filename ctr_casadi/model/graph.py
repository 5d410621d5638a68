"""The symbolic model built once into named `casadi.Function`s.

A `Graph` is keyed by (layout, model, discretisation): the layout fixes the order of
the transition points, while ``alpha``, ``beta``, every section parameter and every
load enter as the symbolic parameter vector ``par``::

    par = [alpha (n), beta (n), robot params (5 per section), loads (18 + 4 per point force)]

so one graph serves forward solves, Jacobians, IK, planning, design and calibration
for every robot of the same structure. Graphs are symbolic only: their numeric
evaluation (compiled or on the VM) and the cache per key live in `backend.compiled`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..description.robot import SECTION_PARAMS
from .layout import Layout, event_position
from .lazy_casadi import ca
from .mechanics import make_model, tip_pose
from .problem import Problem

N_LOAD = 18


@dataclass(frozen=True)
class ParLayout:
    """Index map of the parameter vector ``par``."""

    n: int
    n_sections: int
    n_point: int

    @property
    def size(self):
        return 2 * self.n + len(SECTION_PARAMS) * self.n_sections + N_LOAD + 4 * self.n_point

    def split(self, par):
        n, S = self.n, self.n_sections
        alpha, beta = par[:n], par[n:2 * n]
        k = 2 * n + len(SECTION_PARAMS) * S
        robot, loads = par[2 * n:k], par[k:]
        return alpha, beta, robot, loads

    def pack(self, alpha, beta, robot_params, load_vector):
        return np.concatenate((alpha, beta, robot_params, load_vector), dtype=float)


@dataclass(frozen=True)
class Graph:
    """Named CasADi Functions of one (layout, model, discretisation)."""

    layout: Layout
    model: object
    method: object
    par: ParLayout
    nw: int
    nz: int
    residual: ca.Function  # (w, par) -> g
    residual_jacobian: ca.Function  # (w, par) -> (g, dg/dw)
    guess: ca.Function  # (z, par) -> w
    nodes: ca.Function  # (w, par) -> (s, X, u, uz, present)
    tip: ca.Function  # (w, par) -> (p(L), R_tip: the tip frame, `mechanics.tip_pose`)
    order: ca.Function  # (par) -> margins >= 0 while q keeps this layout's event order
    tube_end_nodes: tuple[int, ...]  # per tube, the node at its distal end
    intervals: tuple[int, ...]
    rhs: tuple[ca.Function, ...]  # per segment, (x, par) -> dx/ds
    initial: ca.Function  # (z, par) -> x(0)
    segment_lengths: ca.Function  # (par) -> arc length of each segment
    source: dict | None = field(default=None, compare=False, repr=False)
    """The SX ingredients (par, z, problem, segments, transcription), for `compiled`."""
    numeric: object = field(default=None, compare=False, repr=False)
    """`compiled.Numeric`: the fast numpy evaluation `solve` uses (compiled C or the VM)."""

    @property
    def key(self):
        return (self.layout, self.model.name, self.method, self.intervals)


def load_dict(load):
    d = {"F": load[0:3], "M": load[3:6], "Fb": load[6:9], "Mb": load[9:12],
         "f": load[12:15], "l": load[15:18]}
    return d


def build_graph(layout: Layout, model_name: str, method, intervals: tuple[int, ...]) -> Graph:
    """The SX graph of ``model_name`` on ``layout`` discretised by ``method`` (uncached)."""
    n = layout.n
    model = make_model(model_name, n)
    pl = ParLayout(n, sum(layout.structure), layout.n_point)
    par = ca.SX.sym("par", pl.size)
    alpha, beta, rp, load = pl.split(par)
    loads = load_dict(load)
    point_s = [load[N_LOAD + 4 * k] for k in range(layout.n_point)]
    point_f = [load[N_LOAD + 4 * k + 1:N_LOAD + 4 * k + 4] for k in range(layout.n_point)]

    # Section parameters per tube: (length, ux, uy, kxy, kz).
    secs, k = [], 0
    for count in layout.structure:
        secs.append([rp[len(SECTION_PARAMS) * (k + j):len(SECTION_PARAMS) * (k + j + 1)]
                     for j in range(count)])
        k += count
    sec_len = [[s[0] for s in tube] for tube in secs]

    # Transmission compliance behind the base: int_{beta_i}^0 ds / kz_i(s) (eq. 19).
    transmission = []
    for i, b in enumerate(layout.base_sections):
        start = beta[i] + sum(sec_len[i][:b])
        comp = sum(secs[i][j][0] / secs[i][j][4] for j in range(b)) - start / secs[i][b][4]
        transmission.append(comp)

    # Segments between consecutive events (lengths are expressions of beta etc.).
    positions = [event_position(e, beta, sec_len, point_s) for e in layout.events]
    lengths = [positions[0]] + [positions[k] - positions[k - 1] for k in range(1, len(positions))]
    active = layout.active_sections()
    seg_sp = [[None if j is None else (secs[i][j][3], secs[i][j][4], secs[i][j][1], secs[i][j][2])
               for i, j in enumerate(act)] for act in active]

    x = ca.SX.sym("x", model.nx)
    rhs_fns = [ca.Function(f"rhs_{k}", [x, par], [model.rhs(x, sp, alpha, loads)])
               for k, sp in enumerate(seg_sp)]
    tube_ends = {layout.tube_end_segment(i): [] for i in range(n - 1)}
    for i in range(n - 1):
        tube_ends[layout.tube_end_segment(i)].append(i)

    def after(k):
        def apply(xk):
            conditions = []
            for i in tube_ends.get(k, []):
                c = model.tube_end(xk, i)
                if c is not None:
                    conditions.append(c)
            ev = layout.events[k]
            if ev.kind == "point":  # n(s_k^+) = n(s_k^-) - P  (MODEL.md)
                off = model.nx - 6
                xk = ca.vertcat(xk[:off], xk[off:off + 3] - point_f[ev.index], xk[off + 3:])
            return xk, conditions
        return apply

    prob = Problem(
        nx=model.nx, nz=model.nz, lengths=lengths, intervals=intervals,
        rhs=[(lambda xx, fn=fn: fn(xx, par)) for fn in rhs_fns],
        x0=lambda zz: model.initial(zz, alpha, transmission),
        after=[after(k) for k in range(len(lengths))],
        tip=lambda xx: model.tip(xx, alpha, loads))
    z = ca.SX.sym("z", model.nz)
    tr = method.transcribe(prob, z)
    w, g = tr.w, tr.g
    assert w.numel() == g.numel(), (w.numel(), g.numel())

    tag = f"{model_name}_{method.name}"
    residual = ca.Function(f"residual_{tag}", [w, par], [g], ["w", "par"], ["g"])
    residual_jacobian = ca.Function(f"residual_jacobian_{tag}", [w, par],
                                    [g, ca.jacobian(g, w)], ["w", "par"], ["g", "jac_g_w"])
    guess = ca.Function(f"guess_{tag}", [z, par], [tr.w_guess], ["z", "par"], ["w"])
    curv, uz, present = [], [], []
    for xk, kseg in zip(tr.node_x, tr.node_segment):
        sp = seg_sp[kseg]
        curv.append(model.curvature(xk, sp, alpha))
        _, tau = model.twist(xk, alpha)
        uz.append(ca.vertcat(*[0 if s is None else tau[i] / s[1] for i, s in enumerate(sp)]))
        present.append(ca.DM([0 if s is None else 1 for s in sp]))
    theta = [model.twist(xk, alpha)[0] for xk in tr.node_x]
    nodes = ca.Function(
        f"nodes_{tag}", [w, par],
        [ca.horzcat(*tr.node_s), ca.horzcat(*tr.node_x), ca.horzcat(*curv), ca.horzcat(*theta),
         ca.horzcat(*uz), ca.horzcat(*present)],
        ["w", "par"], ["s", "x", "u", "theta", "u_z", "present"])
    p_tip, R_tip = tip_pose(model, tr.node_x[-1], alpha)
    tip = ca.Function(f"tip_{tag}", [w, par], [p_tip, R_tip], ["w", "par"], ["p", "R"])
    # The layout holds while every segment length is >= 0 and events behind the base stay there.
    behind = []
    for i, b in enumerate(layout.base_sections):
        for j in range(b):
            behind.append(-(beta[i] + sum(sec_len[i][:j + 1])))
    order = ca.Function(f"order_{tag}", [par], [ca.vertcat(*lengths, *behind)], ["par"], ["margin"])
    # The node at each tube's distal end: the last node of its end segment.
    last_node = {}
    for idx, kseg in enumerate(tr.node_segment):
        last_node[kseg] = idx
    ends = tuple(last_node[layout.tube_end_segment(i)] for i in range(n))
    return Graph(layout, model, method, pl, w.numel(), model.nz, residual, residual_jacobian,
                 guess, nodes, tip, order, ends, intervals, tuple(rhs_fns),
                 ca.Function(f"initial_{tag}", [z, par], [model.initial(z, alpha, transmission)],
                             ["z", "par"], ["x0"]),
                 ca.Function(f"segment_lengths_{tag}", [par], [ca.vertcat(*lengths)], ["par"],
                             ["lengths"]),
                 source={"par": par, "z": z, "problem": prob, "segments": seg_sp,
                         "transcription": tr})
