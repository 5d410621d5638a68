"""Families: the numerics a graph is evaluated with, looped, compiled to C, cached on disk;
and `get_graph`, the graph of a key with its numerics.

`solve` evaluates a graph through its `Graph.numeric` (``residual``, ``residual_jacobian``,
``guess``, ``nodes``, ``tip``: numpy in, numpy out) via CasADi function buffers (compiled
libraries: through ctypes, without importing casadi), about 1 us
of overhead per call instead of ~80 us for a plain ``Function`` call.

**Families.** For the default condensed shooting (`Shooting(condensed=True)`) the numerics
do not come from the graph's unrolled SX functions but from one *looped* form
(`discretisation.looped_shooting`) per *family* = (event order, model, capacity), the RK4
step counts per segment a runtime *input*. Every resolution and every robot of the same structure and
event order shares one family, so a batch whose rows change the segment lengths (and hence
the step counts: 140 graph keys, but 4 families, in 200 random rows of ``three_tube``)
builds and compiles a handful of functions instead of one per key. A family also holds the
root-finding loops of `newton_kernels`, compiled with it, and parts compiled on their own
(`Family.part`, `PARTS`: the analyses, i.e. the Jacobi test's J(s) and the forward
sensitivities of the IFT derivatives; the snap map's arclength corrector). The unrolled SX
graph itself is far too large for a C compiler (~17 MB of C, minutes of gcc). Other
discretisations run the graph's own functions on the VM.

**The disk cache** (`disk_cache`; ``$CTR_CASADI_CACHE``, default ``~/.cache/ctr_casadi``; ``off``
disables it) holds per family ``<family>.json`` (metadata), ``<family>.casadi`` (the
serialized VM functions, written when the family is first made) and, once compiled,
``<family>_<compiler>.so`` (the functions as C from CasADi's ``CodeGenerator``, built with
the system C compiler). The family name hashes the family, the CasADi installation
and the source of the modules that build graphs; the library name adds the compiler, its
flags and the platform. A process that finds them builds no SX graph: it loads the library
(milliseconds) or the serialized functions (tens of ms), and a graph's unrolled SX
functions (used where a family has no looped form, e.g. the snap map's tip twist) are built
on first use. A new family is made from a graph of its event order with one interval per
segment (~0.1 s).
Files appear atomically (written aside, then renamed), so concurrent processes are safe.
Nothing is loaded from a directory others can write, nor a file that is not as it was
written (its digest: `disk_cache.verified`); such a file is deleted and rebuilt.
The cache keeps at most ``CTR_CASADI_CACHE_MB`` (default 1000) MB: `prune_cache` removes the
least recently used families when a new one is written.

When to compile (`settings.BackendSettings.compile`, ``CTR_CASADI_COMPILE``):

- ``auto`` (default): once a family has spent ``CTR_CASADI_COMPILE_AFTER`` seconds
  (default 0.3) on the VM, compile it in the background; the process keeps solving on the
  VM and switches when the library is ready (~10 s of gcc -O3 for three tubes; its
  analysis part, once hot, about a minute: -O1 would halve that and double its run time;
  the snap map's corrector about half a minute).
  A compilation still running at exit finishes and lands in the cache for the next
  process. One-off solves never wait for a compiler.
- ``always``: compile a family as soon as it is made or loaded, and wait.
- ``never``: the VM only (no compiler is run and no library loaded).

``CTR_CASADI_CC`` names the C compiler (default ``$CC``, else ``gcc`` or ``cc`` on the
PATH); when it is not an executable, everything runs on the CasADi VM.
``CTR_CASADI_CFLAGS`` (default ``-O3``: ~10% faster kernels than -O2, the same arithmetic
without -ffast-math or -march); ``CTR_CASADI_NLP_CFLAGS`` for the IPOPT problems (default:
-O3 for small ones, -O1 for large ones, `cflags`). The build cost is reported once per compilation
(one line on stderr) and kept in `BUILD_LOG`.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from dataclasses import fields, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from ..description.measurement import rz
from ..discretisation.looped_shooting import looped_functions, seed_count
from ..discretisation.strategies import Shooting, rk4
from ..model import graph as symbolic
from ..model.graph import N_LOAD, Graph, ParLayout, load_dict
from ..model.lazy_casadi import ca
from ..model.mechanics import make_model
from . import newton_kernels as kernels
from .compile_jobs import LOCK, Compilable, start_library_compile, wait_for_jobs
from .disk_cache import (cache_ok, casadi_identity, digest, entry_paths, library_hash,
                         library_path, prune, read_verified, source_fingerprint, verified,
                         warn_cache, write_atomic)
from .evaluators import FunctionEvaluator, Library
from .function_cache import clear_all, memoised
from .settings import NLP_PREFIX, cache_dir, compiler, mode, say

#: A family of capacity ``b`` (bits) runs up to 2**b - 1 RK4 steps per segment, as blocks
#: of 1, 2, 4, ... steps, each on or off (the bits of the step count).
CAPACITIES = (5, 7, 10)
_FAMILIES: dict = {}
#: The parts of a family with a library of their own (`Family.part`), each compiled when it is
#: first hot: its name's suffix -> its functions (and what the compiler's line calls it). The
#: analyses (the Jacobi test's J(s), the forward sensitivities) and the snap map's arclength
#: corrector: a family compiles as fast as without them, and a user who never draws a snap
#: map never compiles its corrector.
PARTS = {"_analysis": ("jacobi", "tip_rates"), "_snap": ("corrector",)}
PART_TEXT = {"": "", "_analysis": "the analyses of ", "_snap": "the snap-map corrector of "}
_IN_PARTS = {f: suffix for suffix, names in PARTS.items() for f in names}


def family_of(layout, model_name: str, method, intervals) -> tuple | None:
    """The family ``(layout, model, capacity)`` of a graph key, or None when the key has no
    looped form (not condensed shooting, or more steps per segment than the capacity)."""
    if not (isinstance(method, Shooting) and method.condensed):
        return None
    steps = max(intervals) * method.substeps
    for bits in CAPACITIES:
        if steps < 2 ** bits:
            return (layout, model_name, bits)
    return None


def family_hash(family: tuple) -> str:
    """The name of a family (its functions, metadata and serialized VM form in the cache)."""
    text = json.dumps({"family": repr(family), "casadi": casadi_identity(),
                       "source": source_fingerprint()}, sort_keys=True)
    return "ctr_" + digest(text)[:24]


class Family(Compilable):
    """The looped numerics of one family, on the VM or compiled; shared by its graph keys.

    Its library holds the functions of the solves; the other functions are in parts of
    their own (`PARTS`, `part`), compiled when hot."""

    def __init__(self, family: tuple, name: str, functions: dict | None, meta: dict, *,
                 suffix: str = ""):
        self.family, self.name, self.meta = family, name, meta
        #: The compiled library in use (`_open`), None on the VM.
        self.path: Path | None = None
        #: The part this is (a key of `PARTS`), "" for a family's own library.
        self.suffix = suffix
        #: The functions of this library (key: C name).
        self.names = _functions_of(meta, suffix)
        # ``functions``: CasADi Functions on the VM (kept to generate C from); None for a
        # family that opens its compiled `Library` at once (`_from_library`).
        self._vm_functions = functions
        self._fn = None if functions is None else \
            {k: FunctionEvaluator(f) for k, f in functions.items() if k in self.names}
        self._parts: dict = {}

    def call(self, name: str, *args):
        if name not in self.names:
            return self.part(_IN_PARTS[name]).call(name, *args)
        if self.backend == "compiled":
            return self._fn[name](*args)
        t = time.perf_counter()
        out = self._fn[name](*args)
        self._ran_on_vm(time.perf_counter() - t)
        return out

    def part(self, suffix: str) -> Family:
        """The family's functions of ``PARTS[suffix]`` as a part with a library of its own:
        compiled when its library is in the cache, else on the VM."""
        with LOCK:
            if suffix not in self._parts:
                name = f"{self.name}{suffix}"
                part = _from_library(self.family, name, self.meta, suffix)
                if part is None:  # (none, or a damaged one: the VM, and rebuilt)
                    part = Family(self.family, name, {k: self.symbolic(k) for k in PARTS[suffix]},
                                  self.meta, suffix=suffix)
                    if mode() == "always":
                        part.compile(wait=True)
                self._parts[suffix] = part
            return self._parts[suffix]

    def _use(self, job) -> bool:
        return self._open(job.so)

    def _open(self, so: Path) -> bool:
        """Switch to the compiled library ``so``; False when it is missing or damaged."""
        try:
            self._fn = Library(so, self.names)
        except Exception:  # noqa: BLE001 - a damaged library: compile a new one
            return False
        self.backend, self.path = "compiled", so
        return True

    def _start(self, wait: bool):
        """Start compiling this library (`compile_jobs.start_library_compile`)."""
        so = library_path(self.name)
        if so is None:
            return None
        meta_path = entry_paths(self.name)["meta"]
        if not self.suffix and not meta_path.is_file():  # the cache was cleared meanwhile
            try:
                write_atomic(meta_path, json.dumps(self.meta, indent=1))
            except OSError as exc:
                warn_cache(exc)
                return None
        meta = self.meta
        what = (f"{meta['model']} model, {meta['n']} tubes, {len(meta['presence'])} segments "
                f"({PART_TEXT[self.suffix]}family {self.name})")
        return start_library_compile(so, [self._vm_functions[k] for k in sorted(self.names)],
                                     what, wait, dict(self.names))

    def symbolic(self, name: str) -> ca.Function:
        """A family function on the VM (differentiable), also for a compiled family."""
        with LOCK:
            if self._vm_functions is None:
                self._vm_functions = _read_vm_functions(self.name, self.meta)
            return self._vm_functions[name]

    def _load(self) -> bool:
        """Use this compiler's library of the family if it is in the cache already (another
        process may have compiled it)."""
        so = library_path(self.name)
        return so is not None and self._open(so)


class Numeric:
    """The numeric functions `solve` evaluates for one graph key: its family's functions
    with this key's step counts."""

    def __init__(self, family: Family, intervals, substeps: int):
        self.family = family
        meta = family.meta
        self.nx, self.n = meta["nx"], meta["n"]
        steps = [c * substeps for c in intervals]
        self.steps = np.array(steps, dtype=float)
        index, present = [0], [meta["presence"][0]]
        col = 1
        for k, st in enumerate(steps):
            for bit in range(family.family[2]):  # the blocks of 2**bit steps, those that run
                if st >> bit & 1:
                    index += list(range(col, col + 2 ** bit))
                col += 2 ** bit
            present += [meta["presence"][k]] * st
        self.node_index = np.array(index)
        self.present = np.array(present, dtype=float).T
        last = np.cumsum(steps)
        self.tube_end_nodes = tuple(int(last[k]) for k in meta["tube_end_segments"])

    @property
    def backend(self) -> str:
        return self.family.backend

    def residual(self, w, par):
        return self.family.call("residual", w, par, self.steps)[0]

    def residual_jacobian(self, w, par):
        return tuple(self.family.call("residual_jacobian", w, par, self.steps))

    def guess(self, z, par):
        return self.family.call("guess", z, par)[0]

    def newton(self, w0, inverse, par, tol, passes=kernels.NEWTON_PASSES
               ) -> kernels.NewtonResult:
        """The family's compiled Newton kernel (`newton_kernels`) from ``w0`` and an
        optional inverse Newton matrix."""
        return kernels.run(lambda *a: self.family.call("newton", *a), w0, inverse, par,
                           self.steps, tol, passes)

    def nodes(self, w, par) -> dict:
        m = self.family.call("nodes", w, par, self.steps)[0][:, self.node_index]
        nx, n = self.nx, self.n
        return {"s": m[:1], "x": m[1:1 + nx], "u": m[1 + nx:4 + nx],
                "theta": m[4 + nx:4 + nx + n], "u_z": m[4 + nx + n:4 + nx + 2 * n],
                "present": self.present}

    def jacobi(self, z, par):
        """The Jacobi test's matrices along the shooting nodes (`analysis.stability`): arc
        lengths ``s`` (N,) and ``J(s) = db(s)/dz`` (N, rows of b, nz), the rows of a tube
        that has ended frozen at its end."""
        cols, ended = self.family.call("jacobi", z, par, self.steps)
        cols = cols[:, self.node_index]
        nb, nz = self.family.meta["jacobi_rows"], len(z)
        # column-major vec(J) per node -> (N, nb, nz)
        J = cols[1:].T.reshape(-1, nz, nb).transpose(0, 2, 1).copy()
        for r, tube in enumerate(self.family.meta["jacobi_tubes"]):
            J[self.tube_end_nodes[tube] + 1:, r] = ended[r]
        return cols[0].copy(), J

    def sensitivity(self, w, par, columns=None) -> dict:
        """Jacobians of the residual g and of the outputs y = [p(L); vec R_tip (column-major)]
        at ``(w, par)``: ``g_w, g_par, y_w, y_par``, the last two for the
        parameters ``columns`` (indices into par; default all), from the family's forward
        sensitivities (``tip_rates``, `seed_count` directions a call)."""
        columns = np.arange(len(par)) if columns is None else np.asarray(columns)
        m = seed_count(self.n)
        parts = []
        for start in range(0, max(len(columns), 1), m):
            chunk = columns[start:start + m]
            seeds = np.zeros((len(par), m))
            seeds[chunk, np.arange(len(chunk))] = 1.0
            g_w, g_s, y_w, y_s = self.family.call("tip_rates", w, par, self.steps,
                                                  seeds.ravel(order="F"))
            parts.append((g_s[:, :len(chunk)], y_s[:, :len(chunk)]))
        return {"g_w": g_w, "g_par": np.hstack([g for g, _ in parts]), "y_w": y_w,
                "y_par": np.hstack([y for _, y in parts])}

    def tip(self, w, par):
        """Tip position and frame R_tip (as `Graph.tip`, `mechanics.tip_pose`) from the
        last node."""
        nodes = self.nodes(w, par)
        x = nodes["x"][:, -1]
        off = self.nx - 18  # p, R (column-major), n, m close every model's state
        R = x[off + 3:off + 12].reshape(3, 3).T
        return x[off:off + 3].copy(), R @ rz(nodes["theta"][self.n - 1, -1])

    def compile(self, wait: bool = True) -> bool:
        return self.family.compile(wait)

    #: The IPOPT problems of a family are built on MX (its looped functions).
    looped = True

    @property
    def nlp_key(self) -> str:
        """What an IPOPT problem built on `symbolic_tip` depends on (with its step counts
        as a parameter): the family, whatever the resolution."""
        return self.family.name

    def symbolic_tip(self, w, par, steps):
        """``(g, p(L), R_tip)`` (the tip frame, `mechanics.tip_pose`) as expressions of the family's looped functions, the RK4 step
        counts per segment ``steps`` a symbol (pass `steps` when solving): an IPOPT problem
        built on them serves every resolution of the family (and is compiled once, `nlp`)."""
        g, tip = self.family.symbolic("residual_tip")(w, par, steps)
        return g, tip[:3], ca.reshape(tip[3:12], 3, 3)

    def symbolic_order(self, par):
        """Margins of the event order (all >= 0 while ``q`` keeps this layout)."""
        return self.family.symbolic("order")(par)

    def corrector(self, y0, inverse, p, k: int, tol: float, passes: int
                  ) -> kernels.NewtonResult:
        """The arclength corrector of the family (`newton_kernels.arclength_kernel` on the
        tip twist of tube ``k`` relative to tube 1) from ``y0 = [w; a]`` and an optional
        inverse matrix (of the previous point's), ``p = [par0; t; target; dpar]`` (the
        twist's selection appended here)."""
        cols = self.node_index[list(self.tube_end_nodes)]
        cp = _twist_selection(self.n, self.family.meta["node_columns"], k, int(cols[k]),
                             int(cols[0]))
        return kernels.run(lambda *a: self.family.call("corrector", *a), y0, inverse,
                           np.r_[p, cp], self.steps, tol, passes)


#: Most unknowns of a graph without a family whose Newton kernel is dense (Broyden steps on
#: an inverse matrix); beyond, a sparse LU a step. The kernel on the VM copies its state,
#: the inverse matrix with it, through every pass: warm solves of three_tube with 150-300
#: unknowns (collocation, multiple shooting) took up to 1.6x longer dense than sparse.
DENSE_UNKNOWNS = 100


class GraphNumeric:
    """A graph's own Functions through function buffers (keys without a family); the
    functions of its kernels and analyses are built on first use."""

    backend = "vm"

    def __init__(self, graph: Graph):
        self._graph = graph
        self._fn = {name: FunctionEvaluator(getattr(graph, name))
                    for name in ("residual", "guess", "nodes", "tip")}
        self.dense = graph.nw <= DENSE_UNKNOWNS
        self._node_count = graph.nodes.size2_out(graph.nodes.index_out("theta"))

    def residual(self, w, par):
        return self._fn["residual"](w, par)[0]

    def residual_jacobian(self, w, par):
        return tuple(self._graph.residual_jacobian(w, par))

    def newton(self, w0, inverse, par, tol, passes=kernels.NEWTON_PASSES
               ) -> kernels.NewtonResult:
        """The Newton kernel (`newton_kernels`) on the graph's own Functions, on the VM:
        dense (with its inverse matrix) up to `DENSE_UNKNOWNS` unknowns, sparse LU beyond."""
        return kernels.run(self._newton, w0, inverse, par, self.steps, tol, passes,
                           dense=self.dense)

    @cached_property
    def _newton(self) -> FunctionEvaluator:
        g = self._graph
        w, p, steps = ca.MX.sym("w", g.nw), ca.MX.sym("par", g.par.size), ca.MX.sym("s", 0)
        p_tip, r_tip = g.tip(w, p)
        res_tip = ca.Function("res_tip", [w, p, steps],
                              [g.residual(w, p), ca.vertcat(p_tip, ca.vec(r_tip))])
        res_jac = ca.Function("res_jac", [w, p, steps], list(g.residual_jacobian(w, p)))
        self._lu = None if self.dense else \
            kernels.sparse_lu("graph_lu", res_jac.sparsity_out(1))
        return FunctionEvaluator(kernels.newton_kernel(
            res_tip, res_jac, "graph", sparse_solve=self._lu))

    def guess(self, z, par):
        return self._fn["guess"](z, par)[0]

    def nodes(self, w, par) -> dict:
        return dict(zip(self._fn["nodes"].names, self._fn["nodes"](w, par)))

    def tip(self, w, par):
        return tuple(self._fn["tip"](w, par))

    def compile(self, wait: bool = True) -> bool:
        return False

    looped = False
    steps = np.zeros(0)  # no step-count parameter: the graph's own (unrolled) functions

    @property
    def nlp_key(self):
        return self._graph.key

    def symbolic_tip(self, w, par, steps):
        return (self._graph.residual(w, par), *self._graph.tip(w, par))

    def symbolic_order(self, par):
        return self._graph.order(par)

    def corrector(self, y0, inverse, p, k: int, tol: float, passes: int
                  ) -> kernels.NewtonResult:
        """As `Numeric.corrector`, on the graph's own Functions (VM)."""
        g = self._graph
        ends = g.tube_end_nodes
        cp = _twist_selection(g.par.n, self._node_count, k, ends[k], ends[0])
        return kernels.run(self._corrector, y0, inverse, np.r_[p, cp], self.steps, tol, passes)

    @cached_property
    def _corrector(self) -> FunctionEvaluator:
        g = self._graph
        w, par, steps = ca.MX.sym("w", g.nw), ca.MX.sym("par", g.par.size), ca.MX.sym("s", 0)
        res = ca.Function("res", [w, par, steps], [g.residual(w, par)])
        theta = lambda ww, pp, ss: g.nodes(w=ww, par=pp)["theta"]  # noqa: E731
        return FunctionEvaluator(kernels.arclength_kernel(res, _twist_coordinate(
            theta, w.sparsity(), par.sparsity(), steps.sparsity(), g.par.n, self._node_count,
            "graph"), "graph"))

    def jacobi(self, z, par):
        """As `Numeric.jacobi`, shooting the graph's own segment functions from the base:
        arc lengths s_j and J(s_j) = db(s_j)/dz along the single-shooting nodes (as the
        family's ``jacobi``, `looped_shooting`)."""
        graph = self._graph
        steps, init, tip_jac, tube_rows = self._jacobi_functions
        layout, method = graph.layout, graph.method
        x, phi = (np.asarray(v.full()) for v in init(z, par))
        x = x.ravel()
        lengths = np.asarray(graph.segment_lengths(par)).ravel()
        ends = {layout.tube_end_segment(i): i for i in range(layout.n - 1)}
        fixed = {}  # rows of tubes that have ended: their condition at their end
        s_all, J_all = [0.0], []
        s = 0.0

        def rows(xx, ph):
            parts = []
            for i in range(layout.n - 1):
                if tube_rows[i] is None:
                    continue
                parts.append(fixed[i] if i in fixed else np.asarray(tube_rows[i](xx).full()) @ ph)
            parts.append(np.asarray(tip_jac(xx, par).full()) @ ph)
            return np.vstack(parts)

        J_all.append(rows(x, phi))
        for k, (step, count) in enumerate(zip(steps, graph.intervals)):
            m = count * method.substeps
            h = lengths[k] / m
            for _ in range(m):
                nxt, A = step(x, par, h)
                x, phi = np.asarray(nxt).ravel(), np.asarray(A.full()) @ phi
                s += h
                s_all.append(s)
                J_all.append(rows(x, phi))
            if k in ends and tube_rows[ends[k]] is not None:
                fixed[ends[k]] = np.asarray(tube_rows[ends[k]](x).full()) @ phi
            ev = layout.events[k]
            if ev.kind == "point":  # the jump in n is constant in z: only the state moves
                f = graph.par.split(par)[3][N_LOAD + 4 * ev.index + 1:N_LOAD + 4 * ev.index + 4]
                x = x.copy()
                x[graph.model.nx - 6:graph.model.nx - 3] -= np.asarray(f).ravel()
        return np.array(s_all), np.array(J_all)

    @cached_property
    def _jacobi_functions(self):
        """Per segment, one RK4 step and its state Jacobian; the base map and its
        z-Jacobian; per node kind, the Jacobian of the boundary conditions b with respect to
        the state (`jacobi`)."""
        graph = self._graph
        model, n = graph.model, graph.layout.n
        x = ca.SX.sym("x", model.nx)
        z = ca.SX.sym("z", graph.nz)
        h = ca.SX.sym("h")
        par = ca.SX.sym("par", graph.par.size)
        steps = []
        for f in graph.rhs:
            nxt = rk4(lambda xx, f=f: f(xx, par), x, h)
            steps.append(ca.Function("step", [x, par, h], [nxt, ca.jacobian(nxt, x)]))
        x0 = graph.initial(z, par)
        init = ca.Function("init", [z, par], [x0, ca.jacobian(x0, z)])
        alpha, _, _, loads = graph.par.split(par)
        tip = model.tip(x, alpha, load_dict(loads))
        tip_jac = ca.Function("tip_jac", [x, par], [ca.jacobian(tip, x)])
        tube_rows = []
        for i in range(n - 1):
            c = model.tube_end(x, i)
            tube_rows.append(None if c is None else
                             ca.Function("end_jac", [x], [ca.jacobian(c, x)]))
        return steps, init, tip_jac, tube_rows

    def sensitivity(self, w, par, columns=None) -> dict:
        """As `Numeric.sensitivity` (CasADi matrices: sparse for large systems)."""
        out = self._sensitivity_function(w=w, par=par)
        if columns is not None:
            for key in ("g_par", "y_par"):
                out[key] = out[key][:, list(columns)]
        return out

    @cached_property
    def _sensitivity_function(self) -> ca.Function:
        """(w, par) -> the Jacobians of the residual g and of the outputs y (as
        `Numeric.sensitivity`) on the graph's own functions."""
        graph = self._graph
        w = ca.SX.sym("w", graph.nw)
        par = ca.SX.sym("par", graph.par.size)
        g = graph.residual(w, par)
        p, R = graph.tip(w, par)
        y = ca.vertcat(p, ca.reshape(R, 9, 1))
        return ca.Function(
            "tip_sensitivity", [w, par],
            [ca.jacobian(g, w), ca.jacobian(g, par), ca.jacobian(y, w), ca.jacobian(y, par)],
            ["w", "par"], ["g_w", "g_par", "y_w", "y_par"])


class _Builder:
    """Builds the SX graph of a key once, on demand."""

    def __init__(self, build, args):
        self._build, self._args, self._graph = build, args, None
        self._lock = threading.Lock()

    def graph(self) -> Graph:
        with self._lock:
            if self._graph is None:
                self._graph = self._build(*self._args)
            return self._graph


class LazyFunction:
    """Stands in for one of a graph's `casadi.Function`s (or a tuple of them) until it is
    needed: the SX graph is built on first use (a call, an index, an iteration, any
    attribute)."""

    def __init__(self, builder: _Builder, name: str):
        self._builder, self._name = builder, name

    def function(self):
        return getattr(self._builder.graph(), self._name)

    def __call__(self, *args, **kwargs):
        return self.function()(*args, **kwargs)

    def __getattr__(self, attr):
        if attr.startswith("_"):
            raise AttributeError(attr)
        return getattr(self.function(), attr)

    def __iter__(self):
        return iter(self.function())

    def __len__(self):
        return len(self.function())

    def __getitem__(self, item):
        return self.function()[item]

    def __repr__(self):
        return f"LazyFunction({self._name!r})"


# --------------------------------------------------------------------------- get_graph

@memoised(maxsize=64)
def get_graph(layout, model_name: str, method, intervals: tuple[int, ...]) -> Graph:
    """The graph of ``model_name`` on ``layout`` discretised by ``method`` with ``intervals``
    per segment (`model.graph.build_graph`), built once per key, with its `Graph.numeric`
    (compiled from the disk cache when they exist, then the SX functions are built on first
    use).

    The graph's own (unrolled SX) Functions are `LazyFunction`s, built on first use (IK,
    planning, IPOPT, sensitivities); the Newton loop runs on the family. A family comes from
    this process, from the disk cache (compiled, or serialized for the VM), or is made
    from a graph of the same event order with one interval per segment (cheap to build:
    the family does not depend on the resolution) and saved to the disk cache."""
    intervals = tuple(intervals)
    build = symbolic.build_graph
    fam = family_of(layout, model_name, method, intervals)
    if fam is None:
        graph = build(layout, model_name, method, intervals)
        return replace(graph, numeric=GraphNumeric(graph))
    with LOCK:
        family = _FAMILIES.get(fam) or _load_family(fam)
        if family is None:
            family = _new_family(fam, build(layout, model_name, method, (1,) * len(intervals)))
        _FAMILIES[fam] = family
    num = Numeric(family, intervals, method.substeps)
    n = layout.n
    model = make_model(model_name, n)
    values = {"layout": layout, "model": model, "method": method,
              "par": ParLayout(n, sum(layout.structure), layout.n_point), "nw": model.nz,
              "nz": model.nz, "tube_end_nodes": num.tube_end_nodes, "intervals": intervals,
              "source": None, "numeric": num}
    builder = _Builder(build, (layout, model_name, method, intervals))
    for f in fields(Graph):
        if f.name not in values:
            values[f.name] = LazyFunction(builder, f.name)
    graph = Graph(**values)
    if mode() == "always" and family.backend == "vm":
        family.compile(wait=True)
    return graph


def _new_family(fam: tuple, graph: Graph) -> Family:
    """A family made from a freshly built graph: on the VM, saved to the disk cache."""
    name = family_hash(fam)
    functions, meta = family_functions(graph, name, fam[2])
    meta["functions"] = {k: f.name() for k, f in functions.items()}
    if mode() == "always" and compiler() is None:
        say("no C compiler found (CTR_CASADI_CC, CC, gcc, cc): using the CasADi VM", once="cc")
    if cache_ok():
        try:
            paths = entry_paths(name)
            ser = ca.StringSerializer()
            for key in sorted(functions):
                ser.pack(functions[key])
            write_atomic(paths["vm"], ser.encode())
            write_atomic(paths["meta"], json.dumps(meta, indent=1))
        except OSError as exc:
            warn_cache(exc)
    family = Family(fam, name, functions, meta)
    _FAMILIES[fam] = family  # in use: never pruned by this process
    prune_cache()
    return family


def _functions_of(meta: dict, suffix: str = "") -> dict:
    """The functions (key: C name) of a family's own library (``suffix`` "") or of its part
    ``suffix`` (`PARTS`)."""
    return {k: v for k, v in meta["functions"].items() if _IN_PARTS.get(k, "") == suffix}


def _read_vm_functions(name: str, meta: dict) -> dict:
    """A family's VM functions from its serialized entry in the disk cache (verified)."""
    de = ca.StringDeserializer(read_verified(entry_paths(name)["vm"]).decode())
    return {key: de.unpack() for key in sorted(meta["functions"])}


def _from_library(fam: tuple, name: str, meta: dict, suffix: str = "") -> Family | None:
    """The family ``name`` (or its part ``suffix``, `PARTS`) compiled, from its library in
    the disk cache (`_library_path`); None when there is none (or ``never`` compile) or it
    does not load (a damaged library)."""
    so = None if not cache_ok() or mode() == "never" else _library_path(name)
    family = Family(fam, name, None, meta, suffix=suffix)
    return family if so is not None and family._open(so) else None


def _library_path(name: str) -> Path | None:
    """Where the compiled library of ``name`` (a family or one of its `PARTS`) is: this
    compiler's; with no compiler now, the newest any compiler made (it still works)."""
    if compiler() is not None:
        return library_path(name)
    found = sorted((p for p in cache_dir().glob(f"{name}_*.so")
                    if not p.name.startswith(tuple(f"{name}{suffix}" for suffix in PARTS))),
                   key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


def _load_family(fam: tuple) -> Family | None:
    """The family from the disk cache: its compiled library when there is one for this
    compiler, else its serialized VM functions; None when neither is there."""
    if not cache_ok():
        return None
    name = family_hash(fam)
    paths = entry_paths(name)
    try:
        data = paths["meta"].read_bytes()
        if not verified(paths["meta"], data):
            return None
        meta = json.loads(data)
        if meta.get("family") != repr(fam):
            return None
        os.utime(paths["meta"])  # last use, for prune_cache
    except (OSError, ValueError):
        return None
    family = _from_library(fam, name, meta)
    if family is not None:
        return family
    try:  # (no library, or a damaged one: the VM form)
        return Family(fam, name, _read_vm_functions(name, meta), meta)
    except Exception:  # noqa: BLE001 - a damaged or foreign entry: rebuild it
        return None


def reset():
    """Forget the families of this process and empty every in-process cache
    (`function_cache.clear_all`: graphs, IPOPT problems, sensitivity and stability
    functions, mapped kernels); the disk cache stays."""
    with LOCK:
        _FAMILIES.clear()
    clear_all()


def compile_cache(wait: bool = True, names=None, *, parts: tuple[str, ...] = ()) -> int:
    """Compile every family in the disk cache (and its `PARTS` of the suffixes ``parts``),
    or those of ``names``, that has no library for this compiler yet, one after the other
    (e.g. after a run that made them; ``wait=False`` starts only the first); a part of a
    family (`Family.part`) when ``names`` has ``<family><suffix>``. Returns the number of
    compilations started."""
    cc = compiler()
    if cc is None or not cache_ok():
        return 0
    started = 0
    for meta_path in sorted(cache_dir().glob("ctr_*.json")):
        name = meta_path.stem
        wanted = [suffix for suffix in ("", *PARTS)
                  if (name + suffix in names if names is not None else suffix in ("", *parts))
                  and not (cache_dir() / f"{library_hash(name + suffix, cc)}.so").is_file()]
        if name.startswith(NLP_PREFIX) or not wanted:
            continue
        try:
            meta = json.loads(read_verified(meta_path))
            family = Family((None, meta["model"], meta["bits"]), name,
                            _read_vm_functions(name, meta), meta)
        except Exception:  # noqa: BLE001 - not a family of this version: leave it
            continue
        for suffix in wanted:
            job = (family.part(suffix) if suffix else family)._start(wait)
            if job is not None:
                started += 1
                if not wait:
                    return started
                job.ok()
    return started


def compile_in_background() -> int:
    """Start one detached process that compiles, one after the other, the families (and
    their parts) this process ran on the CasADi VM without compiling them (``auto``
    mode), so that the next
    process finds them compiled: a short run never reaches `compile_after` seconds of VM
    time. The `ctr` command calls it when it exits. Returns the number of families."""
    if mode() != "auto" or compiler() is None or not cache_ok():
        return 0
    parts = [*_FAMILIES.values(), *(p for f in _FAMILIES.values() for p in f._parts.values())]
    names = [f.name for f in parts if f.backend == "vm" and f._job is None
             and not f.compile_failed and f._vm_seconds > 0]
    if names:
        import subprocess
        # -I: isolated mode, so nothing from the current directory or the environment is
        # imported in place of the package (a `shlex.py` beside the user's files, say); the
        # package is this one (not whichever is installed), from the directory holding it;
        # the working directory is the cache's
        root = str(Path(__file__).resolve().parents[2])
        code = (f"import sys; {root!r} in sys.path or sys.path.insert(0, {root!r}); "
                f"from {__package__}.compiled import compile_cache; "
                "compile_cache(wait=True, names=set(sys.argv[1:]))")
        try:
            subprocess.Popen([sys.executable, "-I", "-c", code, *names], start_new_session=True,
                             cwd=cache_dir(), stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except OSError:  # (the cache directory is gone)
            return 0
    return len(names)


def compile_graph(graph: Graph, wait: bool = True) -> bool:
    """Compile ``graph``'s family now, whatever ``CTR_CASADI_COMPILE`` says. True when the
    compiled functions are in use (``wait=False``: or being compiled)."""
    num = graph.numeric
    return bool(num is not None and num.compile(wait))


def prune_cache(limit: int | None = None) -> int:
    """Remove the least recently used cache entries until the cache holds at most ``limit``
    bytes (default `settings.cache_limit`), never a family in use by this process
    (`disk_cache.prune`). Returns the entries removed."""
    return prune(limit, {f.name for f in _FAMILIES.values()})


def wait_for_compilations(timeout: float | None = None):
    """Wait for the background compilations started by this process, and use them."""
    wait_for_jobs(timeout)
    for family in list(_FAMILIES.values()):
        family.poll()


def family_functions(graph: Graph, prefix: str, bits: int) -> tuple[dict, dict]:
    """A family's functions (`looped_shooting.looped_functions`) with its root-finding loops
    (`newton_kernels`: ``newton``), and their metadata."""
    fns, meta = looped_functions(graph, prefix, bits)
    fns["newton"] = kernels.newton_kernel(fns["residual_tip"], fns["residual_jacobian"], prefix)
    nodes, nx, n = fns["nodes"], meta["nx"], meta["n"]
    fns["corrector"] = kernels.arclength_kernel(fns["residual_tip"], _twist_coordinate(
        lambda w, par, steps: nodes(w, par, steps)[4 + nx:4 + nx + n, :], nodes.sparsity_in(0),
        nodes.sparsity_in(1), nodes.sparsity_in(2), n, nodes.size2_out(0), prefix), prefix)
    meta["node_columns"] = nodes.size2_out(0)
    return fns, meta


def _twist_coordinate(theta, w_sp, par_sp, steps_sp, n: int, nodes: int, prefix: str):
    """``c(w, par, steps, cp)``: the tip twist of a tube relative to tube 1 from the twist
    angles ``theta(w, par, steps)`` (n, nodes), selected by ``cp = [e_k (n); one-hot of tube
    k's end node; one-hot of tube 1's]`` (`_twist_selection`)."""
    w, par, steps = ca.MX.sym("w", w_sp), ca.MX.sym("par", par_sp), ca.MX.sym("steps", steps_sp)
    cp = ca.MX.sym("cp", n + 2 * nodes)
    th = theta(w, par, steps)
    c = ca.mtimes(ca.mtimes(cp[:n].T, th), cp[n:n + nodes]) - \
        ca.mtimes(th[0, :], cp[n + nodes:])
    return ca.Function(f"{prefix}_twist", [w, par, steps, cp], [c])


def _twist_selection(n: int, nodes: int, k: int, end_k: int, end_1: int) -> np.ndarray:
    """The ``cp`` of `_twist_coordinate` for tube ``k``, whose end is node column ``end_k``."""
    cp = np.zeros(n + 2 * nodes)
    cp[k] = 1.0
    cp[n + end_k] = 1.0
    cp[n + nodes + end_1] = 1.0
    return cp
