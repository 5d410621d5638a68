"""Design of tube pre-curvature (and curved length) so that a robot reaches a set of
targets, stably, within its material's strain limit.

**The NLP.** One IPOPT problem over the design parameters ``d`` and, per target ``k``,
the BVP unknowns ``w_k`` (single shooting: the base unknowns) and the actuation
``q_k = (alpha_k, beta_k)``. The robot's parameter vector is an affine function of ``d``
(``Robot.params()`` with the design entries replaced), so every target's graph
(`solve.graph_for`) is evaluated with the same symbolic robot. Constraints, per target:
the BVP residual ``g(w_k; q_k, d) = 0`` (the forward model, exactly), the tip at the
target, the joint limits (``-L_i < beta_i <= 0`` as bounds, telescoping distal ends), the
graph's event order (``graph.order >= 0``: the transition points keep the order the graph
was built for) and the stability proxy below. On the design: the strain limit
``curvature * outer_diameter / 2 <= EPS`` (a bound; default `robot.NITI_STRAIN_LIMIT`),
``curvature >= 0`` (the magnitude; the direction ``(ux, uy) / |u|`` of the curved section
is kept) and, for ``curved_length``, at least `MIN_SECTION` of straight and of curved
tube (the tube length is kept: the boundary between the straight and the curved section
moves).

Design parameters, named as in `parameters` (``t1.curvature``, ``inner.curved_length``,
``middle.2.uy``; written with the tube's name): ``curvature`` is the magnitude of the
precurvature of a section, by default the tube's *curved section*, its last (distal) one;
``curved_length`` is that section's length, taken from (or given to) the straight section
just proximal to it, which must exist (a fully curved tube has none: give it a straight
part in the robot file); ``ux`` and ``uy`` are the precurvature's components (the direction
free, so no strain limit and no snap check).

**Objective.** ``objective="closest"`` (default): the design closest to the initial one,
``sum_j ((d_j - d0_j) / scale_j)^2`` (curvature scaled by its initial value, curved
length by the tube length), so a design that already works is returned unchanged.
``objective="strain"``: the least bending strain, ``sum (curvature_j / kmax_j)^2``
(``kmax`` the strain-limited curvature). Both add ``1e-4 * sum_k |alpha_k - alpha0_k|^2 +
|(beta_k - beta0_k) / L|^2`` (the distance to the initial inverse-kinematics answers) to
pick one actuation among the redundant ones.

**Stability as a constraint.** An equilibrium is stable when its shooting Jacobian has no
conjugate point on ``(0, L]`` (`stability`): with ``J(s)`` the Jacobian of the boundary
conditions evaluated at ``s`` with respect to the base unknowns, ``M(s) = J(s) J(0)^-1``
(``M(0) = I``) must not become singular. The test itself (an eigenvalue minimum over
``s``) is not smooth; the NLP uses a smooth proxy built symbolically from the same graph:
``r_j = det J(s_j) / det J(0)`` at the shooting nodes ``s_j`` (every RK4 step, up to
`proxy.PROXY_NODES` of them spread over ``(0, L]``), computed by AD of the node states
and an exact (memoised Laplace) determinant, combined by a soft minimum
``sigma = -log(sum_j exp(-rho r_j)) / rho`` (``rho =`` `proxy.SOFTMIN_RHO`).
``sigma <= min_j r_j``, so ``sigma >= delta_k`` forces ``det M(s_j) >= delta_k > 0`` at
every node: no sign change of ``det M``, i.e. no simple conjugate point. The proxy cannot
see an *even* number of conjugate points between two nodes or a double one (``det M``
touching zero without changing sign, e.g. a straight column buckling in two planes), so it
is not trusted: after every NLP solve each configuration is re-solved by the forward model
(warm-started from the NLP's unknowns, the same equilibrium) and classified by the full
Jacobi test (`stability.stability`). If one is unstable, its ``delta_k`` is raised
(``2 delta + 0.05``, up to 0.9) and the NLP re-solved from where it stopped, up to
``rounds`` times. The design
is reported ``converged`` only when every re-solved configuration is stable by the full
test and reaches its target within `DESIGN_TOLERANCE` (and the design is within its bounds);
if IPOPT stopped short of its optimality tolerance at such a point, ``message`` says so. (The two-tube
closed form ``L sqrt(c) < pi / 2`` is the special case: for two equal fully curved tubes at
relative rotation pi, ``det M(s) = cos(sqrt(c) s)``.)

**Snap-freedom** (``snap_free_beta``, `ctr design --snap-free-at`): stability at the
targets does not stop a robot from snapping while it rotates between them. For an unloaded
robot at a given ``beta``, the equilibrium with tube ``k`` counter-rotated against the
others (curvatures opposed, ``alpha_k = pi`` for equal directions) is known exactly for
every design: no torsion, no internal force or moment (``w = 0``). It is the configuration
of a pair that loses stability first (two-tube closed form: unstable at relative rotation
pi once ``L sqrt(c) > pi / 2``, ``c = kappa_1 kappa_2 (1 + nu)``; the pitchfork where the
rotation starts to fold), so requiring its proxy ``sigma >= 0.25`` (`SNAP_PROXY`, well
inside the stable region: near the boundary the twist follows the base steeply) keeps a
pair snap-free at that ``beta``. It adds no variables, only a constraint on the design, and
is re-checked by the Jacobi test like the targets. It joins the NLP after a first round on
the targets alone, from that round's answer (a homotopy: with it from the start, the NLP
can end infeasible from the initial design's inverse-kinematics answers). For more tubes it
is a necessary condition; `ctr sweep` checks the whole rotation range.

The re-solve also catches a change of discretisation: graphs are rebuilt for the new
section lengths when their resolution no longer fits, and the NLP is re-solved on them.

Cost: the proxy needs second derivatives of the shooting map (its gradient is the
derivative of a Jacobian). Each configuration's block of residual, tip, order margins and
proxy (`proxy.block_function`) is built on its family's looped functions, with the RK4
step counts and the node selection as inputs, once per family, with its Jacobian handed to
CasADi as a ``custom_jacobian``; IPOPT runs with a limited-memory Hessian. The joint
problem is built once per sequence of families (everything but the variables a parameter)
and compiled when hot like the other IPOPT problems (`nlp`: about a minute of gcc -O1 for
two targets of the two-tube robot, where the unrolled graphs made 177 MB of C). A two-tube
design over two targets takes about 5 s on the VM and 1 s compiled, inverse-kinematics
starts included (results/bench/ik.md).

Limits: the event order of each target's graph is kept (a design that needs, e.g., a
curved section to cross the base plane in one target's configuration is not found);
stability is required at the target configurations (and, with ``snap_free_beta``, at the
counter-rotated one), not along the whole path between them (`ctr sweep` checks snapping
over the actuation range); the design guarantees a stable equilibrium at each returned
``q`` reaching its target, while other equilibria may coexist there (which one the robot
takes depends on the path it comes along).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ..analysis.path import solve_stable
from ..analysis.stability import Stability, stability
from ..backend.nlp import IpoptOptions, nlp_problem
from ..backend.progress import progress as show_progress
from ..description.errors import ConvergenceError, InputError, as_field
from ..description.checks import flag, instance, integer, points3, real
from ..description.loads import Loads, check_actuation
from ..description.parameters import param_index, parameter_name, parse_name
from ..description.robot import NITI_STRAIN_LIMIT, SECTION_PARAMS, Robot
from ..discretisation.strategies import Shooting
from ..model.graph import Graph
from ..model.lazy_casadi import ca
from ..solvers.result import Solution
from ..solvers.solve import graph_for, solve
from . import design_block as proxy
from .design_block import block_function, selection, stability_proxy
from .ik import Constraints, feasible_beta, inverse_kinematics, joint_bounds

#: Tip error (m) of every re-solved configuration for a design to count as converged.
DESIGN_TOLERANCE = 1e-6
#: Shortest straight or curved section a ``curved_length`` design may make (m).
MIN_SECTION = 1e-3
#: Initial lower bound delta on the stability proxy.
PROXY_START = 0.02
#: Its bound for the counter-rotated snap checks: well inside the stability region, since
#: near the boundary the twist follows the base rotation steeply (a near-snap).
SNAP_PROXY = 0.25
KINDS = ("curvature", "curved_length", "ux", "uy")
#: The unit of each kind's values.
UNITS = {"curvature": "1/m", "curved_length": "m", "ux": "1/m", "uy": "1/m"}
OBJECTIVES = ("closest", "strain")


@dataclass(frozen=True)
class DesignVariable:
    """One design parameter, named as in `parameters` (``outer.curvature``,
    ``middle.2.uy``): it sets the entries ``indices`` of `Robot.params` to
    ``offset + column * value``."""

    name: str
    kind: str
    """One of `KINDS`."""
    tube: int
    """0-based."""
    indices: tuple[int, ...]
    offset: tuple[float, ...]
    column: tuple[float, ...]
    lower: float
    upper: float
    initial: float

    @property
    def label(self) -> str:
        """The name with its unit, for axes: 'outer.curvature (1/m)'."""
        return f"{self.name} ({UNITS[self.kind]})"

    @property
    def scale(self) -> float:
        if self.kind == "curved_length":
            return max(self.upper + MIN_SECTION, 1e-3)
        if self.initial != 0:
            return abs(self.initial)
        return self.upper if math.isfinite(self.upper) else 10.0


def design_variables(robot: Robot, specs, *, strain_limit: float | None = NITI_STRAIN_LIMIT,
                     option: str = "vary") -> list[DesignVariable]:
    """Design variables from ``specs``: a quantity of `KINDS` for every tube (``curvature``)
    or a name of `parameters` (``t1.curvature``, ``inner.curved_length``, ``middle.2.uy``;
    without a section, the tube's last one). ``curvature`` is a precurvature's magnitude
    (its direction held), bounded by ``strain_limit``; ``ux``/``uy`` need
    ``strain_limit=None`` (a bound on one component is not the strain limit)."""
    if isinstance(specs, str):
        specs = [specs]
    if specs is not None and not isinstance(specs, (list, tuple)):
        raise InputError(option, f"must be a list of parameter names, got {specs!r}")
    specs = [str(spec).strip() for spec in (specs or [])]
    if not specs:
        raise InputError(option, f"give at least one of {', '.join(KINDS)} "
                                 "(or a tube's, e.g. t1.curvature)")
    if strain_limit is not None:
        real(strain_limit, "strain_limit", 0, above=True)
    wanted: dict[tuple, str] = {}
    for spec in specs:
        names = [parse_name(robot, f"t{i + 1}.{spec}", KINDS, option) for i in range(robot.n)] \
            if spec in KINDS else [parse_name(robot, spec, KINDS, option)]
        for p in names:
            last = len(robot.tubes[p.tube].sections) - 1
            key = (KINDS.index(p.quantity), p.tube, last if p.section is None else p.section)
            wanted.setdefault(key, parameter_name(robot, p.tube, p.quantity, p.section))
    out = [_variable(robot, name, KINDS[k], i, j, strain_limit, option)
           for (k, i, j), name in sorted(wanted.items())]
    setter: dict[int, str] = {}
    for v in out:
        for k in v.indices:
            if setter.setdefault(k, v.name) != v.name:
                raise InputError(option, f"{setter[k]} and {v.name} set the same parameter; "
                                         "give one of them")
    return out


def _variable(robot, name, kind, i, j, strain_limit, option) -> DesignVariable:
    """The variable ``name``: ``kind`` of section ``j`` of tube ``i``."""
    tube = robot.tubes[i]
    where = f"{name} (tube[{i + 1}] '{tube.name}')"
    sec = tube.sections[j]
    u = np.asarray(sec.curvature, dtype=float)
    if kind == "curved_length":
        if j == 0 or np.any(tube.sections[j - 1].curvature):
            raise InputError(option, f"{where}: curved_length needs a straight section just "
                                     "proximal to the curved (last) one; this tube has none "
                                     "(give it curved_length < length in the robot file)")
        total = tube.sections[j - 1].length + sec.length
        if total < 2 * MIN_SECTION:
            raise InputError(option, f"{where}: its straight + curved sections are shorter "
                                     f"than {2 * MIN_SECTION} m")
        return DesignVariable(name, kind, i, (param_index(robot, i, j, "length"),
                                              param_index(robot, i, j - 1, "length")),
                              (0.0, total), (1.0, -1.0), MIN_SECTION, total - MIN_SECTION,
                              sec.length)
    if kind in ("ux", "uy"):
        if strain_limit is not None:
            raise InputError("strain_limit", f"{where}: a bound on one component of a "
                                               "precurvature is not the strain limit on its "
                                               f"magnitude; vary {tube.name}.{j + 1}.curvature "
                                               "or pass strain_limit=None (--strain-limit=none)")
        return DesignVariable(name, kind, i, (param_index(robot, i, j, kind),), (0.0,), (1.0,),
                              -math.inf, math.inf, float(u[("ux", "uy").index(kind)]))
    kmax = math.inf
    if strain_limit is not None:
        if tube.outer_diameter is None:
            raise InputError("strain_limit", f"{where}: the tube has no outer_diameter: the "
                                               "strain limit curvature * outer_diameter / 2 <= "
                                               f"{strain_limit:g} needs it; add outer_diameter "
                                               "to the robot file or pass --strain-limit=none")
        kmax = 2 * strain_limit / tube.outer_diameter
    if not np.any(u) and len(tube.sections) > 1:
        raise InputError(option, f"{where}: the section is straight, so it has no curvature "
                                 "direction to hold; vary its ux and uy")
    mag = float(np.hypot(*u))
    direction = tuple(float(x) for x in u / mag) if mag > 0 else (1.0, 0.0)
    return DesignVariable(name, kind, i, (param_index(robot, i, j, "ux"),
                                          param_index(robot, i, j, "uy")),
                          (0.0, 0.0), direction, 0.0, kmax, mag)


def param_map(robot: Robot, variables) -> tuple[np.ndarray, np.ndarray]:
    """``(c, A)`` with ``robot params = c + A d`` for design values ``d``."""
    c = robot.params().copy()
    A = np.zeros((c.size, len(variables)))
    for j, v in enumerate(variables):
        c[list(v.indices)] = v.offset
        A[list(v.indices), j] = v.column
    return c, A


def max_strain(tube) -> float:
    """A tube's largest bending strain ``|u| * outer_diameter / 2`` over its sections (it
    needs the outer diameter)."""
    return max(float(np.hypot(*s.curvature)) for s in tube.sections) * tube.outer_diameter / 2


def design_robot(robot: Robot, variables, values) -> Robot:
    """A copy of ``robot`` with the design ``values`` (one per variable) applied."""
    c, A = param_map(robot, variables)
    return robot.with_params(c + A @ np.asarray(values, dtype=float))


# ---------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class Configuration:
    target: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    tip_position: np.ndarray
    """Tip re-solved by the forward model with the designed robot (output frame)."""
    error: float
    stability: Stability
    proxy: float
    """The soft-minimum determinant ratio sigma at the NLP's answer."""
    solution: Solution

    def to_dict(self) -> dict:
        return {"target": self.target.tolist(), "alpha": self.alpha.tolist(),
                "beta": self.beta.tolist(), "tip": {"position": self.tip_position.tolist()},
                "error": self.error, "stability": self.stability.to_dict(),
                "stability_proxy": self.proxy}


@dataclass(frozen=True)
class DesignResult:
    converged: bool
    robot: Robot
    """The designed robot (diameters and names kept)."""
    initial_robot: Robot
    variables: tuple[DesignVariable, ...]
    values: np.ndarray
    configurations: tuple[Configuration, ...]
    objective: str
    strain_limit: float | None
    rounds: int
    seconds: float
    status: str
    message: str = ""
    snap_checks: tuple = ()
    """With ``snap_free_beta``: per inner tube, the counter-rotated equilibrium's check."""

    def tubes(self) -> list[dict]:
        out = []
        for tube in self.robot.tubes:
            u = np.asarray(tube.sections[-1].curvature, dtype=float)
            kappa = float(np.hypot(*u))
            d = {"name": tube.name, "curvature": kappa, "curvature_vector": u.tolist(),
                 "curved_length": tube.curved_length, "length": tube.length}
            if tube.outer_diameter is not None:
                d["strain"] = max_strain(tube)
            out.append(d)
        return out

    def to_dict(self) -> dict:
        return {"converged": self.converged, "objective": self.objective,
                "strain_limit": self.strain_limit,
                "design": {v.name: float(x) for v, x in zip(self.variables, self.values)},
                "initial_design": {v.name: v.initial for v in self.variables},
                "tubes": self.tubes(),
                "configurations": [c.to_dict() for c in self.configurations],
                "stability": [c.stability.to_dict() for c in self.configurations],
                "snap_checks": list(self.snap_checks),
                "rounds": self.rounds, "status": self.status, "seconds": self.seconds,
                "message": self.message}


# ---------------------------------------------------------------------------------------
# The NLP


@dataclass
class _Config:
    graph: Graph
    w: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    like: Solution  # a solution whose fields a warm start can borrow
    snap_tube: int | None = None  # a snap check (tube k rotated by pi), not a target


def _objective_terms(variables, objective) -> np.ndarray:
    """(weight, centre, scale) per variable: the objective is
    ``sum_j weight_j ((d_j - centre_j) / scale_j)^2`` (module docstring)."""
    rows = []
    for v in variables:
        if objective == "strain" and v.kind == "curvature":
            rows.append((1.0, 0.0, v.upper if math.isfinite(v.upper) else v.scale))
        else:
            rows.append((1.0 if objective == "closest" else 1e-4, v.initial, v.scale))
    return np.array(rows, dtype=float).reshape(-1, 3)


def _design_nlp(configs, nd: int, ipopt: IpoptOptions | None = None):
    """The joint design problem of ``configs`` (their graphs and snap flags) over ``nd``
    design values: built once per sequence of (numerics, snap flag), on the families'
    looped functions when every configuration has one (compiled when hot, `nlp`), and
    re-called with everything else as parameters. Returns (solver, lbg, ubg, rows of the
    stability proxies in g).

    Variables ``x = [d / scale, (w_k, alpha_k, beta_k) per target]``; parameters ``p =
    [scale, c, A (column-major), loads, tube lengths, L, objective (weight, centre, scale
    per variable), then per configuration: its RK4 steps, node selection (`proxy`) and the
    target with the initial IK answer (a target) or the fixed actuation (a snap check)]``,
    the robot's parameters being ``c + A d`` (`param_map`)."""
    graphs = [c.graph for c in configs]
    K = len(configs)
    solver, lbg, ubg, extras = nlp_problem("design", lambda: _design_problem(configs, nd), {
        "max_iter": 500, "tol": 1e-8, "constr_viol_tol": 1e-11, "acceptable_tol": 1e-5,
        "acceptable_constr_viol_tol": 1e-8, "acceptable_iter": 4,
        "hessian_approximation": "limited-memory", "honor_original_bounds": "yes"},
        key=(f"{K} configuration{'s' * (K != 1)}, {nd} design value{'s' * (nd != 1)}",
             tuple((g.numeric.nlp_key, c.snap_tube) for g, c in zip(graphs, configs))),
        looped=all(gr.numeric.looped for gr in graphs), source=(__file__, proxy.__file__),
        ipopt=ipopt)
    return solver, lbg, ubg, np.array(extras["proxy_rows"], dtype=int)


def _design_problem(configs, nd: int):
    """`_design_nlp`'s problem: ``(nlp, {"lbg", "ubg", "proxy_rows"})``."""
    graphs = [c.graph for c in configs]
    pl = graphs[0].par
    n, nr = pl.n, len(SECTION_PARAMS) * pl.n_sections  # tubes, robot parameters
    nload = pl.size - 2 * n - nr
    sym = ca.MX.sym
    d_scaled, scale = sym("d", nd), sym("scale", nd)
    c, A = sym("c", nr), sym("A", nr * nd)
    load_p, lengths, length = sym("loads", nload), sym("tube_lengths", n), sym("length")
    terms = sym("objective", nd * 3)
    d = d_scaled * scale
    P = c + ca.mtimes(ca.reshape(A, nr, nd), d)
    weight, centre, spread = terms[:nd], terms[nd:2 * nd], terms[2 * nd:]
    obj = ca.sum1(weight * ((d - centre) / spread) ** 2)
    x, constraints, proxy_rows = [d_scaled], Constraints(), []
    params = [scale, c, A, load_p, lengths, length, terms]
    for k, (cfg, graph) in enumerate(zip(configs, graphs)):
        num, nw = graph.numeric, graph.nw
        fn, n_order = block_function(graph, cfg.snap_tube)
        steps, sel = sym(f"steps{k}", num.steps.size), sym(f"sel{k}", fn.numel_in(3))
        params += [steps, sel]
        if cfg.snap_tube is not None:
            # A snap check: the counter-rotated equilibrium of an unloaded robot is w = 0 (no
            # torsion, no internal force or moment) for every design: only the event order and
            # the stability proxy constrain the design.
            q = sym(f"q{k}", 2 * n)
            params.append(q)
            y = fn(ca.DM.zeros(nw), ca.vertcat(q, P, load_p), steps, sel)
            constraints.add(y[nw + 1:nw + 1 + n_order], 0, np.inf)
            proxy_rows += constraints.add(y[nw + 1 + n_order], 0, np.inf)
            continue
        target, ref = sym(f"target{k}", 3), sym(f"q_ref{k}", 2 * n)
        params += [target, ref]
        w, a, b = sym(f"w{k}", nw), sym(f"alpha{k}", n), sym(f"beta{k}", n)
        y = fn(w, ca.vertcat(a, b, P, load_p), steps, sel)
        ends = b + lengths
        constraints.add(y[:nw])
        constraints.add(y[nw:nw + 3] - target)
        constraints.add(y[nw + 3:nw + 3 + n_order], 0, np.inf)
        proxy_rows += constraints.add(y[nw + 3 + n_order], 0, np.inf)
        if n > 1:
            constraints.add(ends[1:] - ends[:-1], 0, np.inf)
        x += [w, a, b]
        obj = obj + 1e-4 * (ca.sumsqr(a - ref[:n]) + ca.sumsqr((b - ref[n:]) / length))
    nlp, bounds = constraints.problem(ca.vertcat(*x), obj, ca.vertcat(*params))
    return nlp, {**bounds, "proxy_rows": proxy_rows}


def _build(robot, variables, configs, targets_b, loads, objective, lo, hi, length, ipopt):
    """The design NLP of ``configs`` (`_design_nlp`) with its bounds and parameter values
    (x = [d, (w, a, b) per target])."""
    solver, lbg, ubg, proxy_rows = _design_nlp(configs, len(variables), ipopt)
    c, A = param_map(robot, variables)
    scale = np.array([v.scale for v in variables])
    p = [scale, c, A.ravel(order="F"), loads.vector(), robot.lengths, [length],
         _objective_terms(variables, objective).ravel(order="F")]
    lbx = [np.array([v.lower for v in variables]) / scale]
    ubx = [np.array([v.upper / v.scale if math.isfinite(v.upper) else np.inf
                     for v in variables])]
    for k, cfg in enumerate(configs):
        p += [cfg.graph.numeric.steps, selection(cfg.graph)]
        if cfg.snap_tube is not None:
            p.append(np.r_[cfg.alpha, cfg.beta])
            continue
        p += [targets_b[k], cfg.alpha, cfg.beta]
        nw = cfg.graph.nw
        lbx += [np.full(nw + robot.n, -np.inf), lo]
        ubx += [np.full(nw + robot.n, np.inf), hi]
    return solver, np.concatenate(lbx), np.concatenate(ubx), lbg, ubg, proxy_rows, \
        np.concatenate([np.ravel(v) for v in p]).astype(float)


def _pack(values, configs, variables):
    return np.concatenate([np.asarray(values, float) / [v.scale for v in variables]]
                          + [np.r_[c.w, c.alpha, c.beta] for c in configs if c.snap_tube is None])


def _unpack(x, configs, n, variables):
    nd = len(variables)
    values = x[:nd] * np.array([v.scale for v in variables])
    out, off = [], nd
    for c in configs:
        nw = c.graph.nw
        if c.snap_tube is not None:
            out.append((np.zeros(nw), c.alpha, c.beta))
            continue
        out.append((x[off:off + nw], x[off + nw:off + nw + n], x[off + nw + n:off + nw + 2 * n]))
        off += nw + 2 * n
    return values, out


def design(robot: Robot, targets, vary=("curvature",), *, loads: Loads | None = None,
           strain_limit: float | None = NITI_STRAIN_LIMIT, objective: str = "closest",
           beta_min=None, beta_max=None, snap_free_beta=None, model: str = "multi",
           rounds: int = 6, tolerance: float = DESIGN_TOLERANCE,
           require_stability: bool = True,
           ipopt: IpoptOptions | None = None) -> DesignResult:
    """Design parameters (``vary``: see `design_variables`) and one actuation per target
    (output frame, m) so that the robot reaches every target stably; module docstring.

    ``snap_free_beta``: also require stability of the *counter-rotated* equilibrium at
    this ``beta``: for every inner tube ``k``, ``alpha_k = pi`` (the others 0) with the
    relative twist of the tube ends pinned to pi (the untwisted, symmetric equilibrium of
    an unloaded pair). For a pair that is the worst case of a relative rotation: where it
    is stable the rotation has no fold, so the robot rotates through a full turn without
    snapping (MODEL.md; the closed form ``L sqrt(c) < pi / 2``). Checked like the targets
    (re-solved and classified by the Jacobi test); for robots under load or with more
    tubes it is a necessary condition only (`ctr sweep` checks the whole range).
    ``require_stability=False`` drops the stability constraints (for comparison: the
    stability of every configuration is still reported, and ``converged`` then only means
    the targets are reached). ``ipopt``: options of the design problem (`IpoptOptions`)."""
    t0 = time.perf_counter()
    instance(robot, Robot, "robot")
    loads = Loads() if loads is None else loads
    flag(require_stability, "require_stability")
    if objective not in OBJECTIVES:
        raise InputError("objective", f"unknown objective '{objective}'; allowed: "
                                        f"{', '.join(OBJECTIVES)}")
    integer(rounds, "rounds")
    real(tolerance, "tolerance", 0, 1e-2, above=True, unit="m")
    instance(loads, Loads, "loads")
    targets = points3(targets, "targets")
    variables = design_variables(robot, vary, strain_limit=strain_limit)
    method = Shooting()
    lo, hi = joint_bounds(robot, beta_min, beta_max)
    Rb, pb = np.asarray(robot.base.rotation), np.asarray(robot.base.position)
    targets_b = (targets - pb) @ Rb
    n, K = robot.n, len(targets)
    length = float(robot.lengths[-1])
    if snap_free_beta is not None:
        if n < 2:
            raise InputError("snap_free_beta", "needs at least two tubes")
        if not loads.is_zero:
            raise InputError("snap_free_beta", "the snap check is for the unloaded robot (its "
                                               "counter-rotated equilibrium is then exact); "
                                               "drop the loads or check snapping with ctr sweep")
        if any(v.kind in ("ux", "uy") for v in variables):
            raise InputError("snap_free_beta", "the snap check needs the curvature directions "
                                               "held; vary curvature, not ux or uy")
        with as_field("snap_free_beta"):
            snap_free_beta = check_actuation(robot, np.zeros(n), snap_free_beta)[1]

    # Starts: the initial design (clipped into its bounds) and per-target IK answers.
    values = np.clip([v.initial for v in variables], [v.lower for v in variables],
                     [v.upper for v in variables])
    current = design_robot(robot, variables, values)
    configs, q_prev = [], None
    bar = show_progress(total=len(targets) + rounds, desc="design", unit="step")
    bar.set_postfix_str("starts (IK per target)")
    for target in targets:
        bar.update()
        # A start: inverse kinematics on the initial robot (a stable equilibrium the robot
        # reaches; the closest point if out of reach, which the design NLP takes on), or where
        # it finds no equilibrium at all, the aligned robot at a feasible beta.
        try:
            res = inverse_kinematics(current, target, loads=loads, q0=q_prev, model=model,
                                     method=method, beta_min=beta_min, beta_max=beta_max,
                                     starts=2)
        except ConvergenceError:
            beta = feasible_beta(current, lo, hi, 0.5)
            sol = solve(current, np.zeros(n), beta, loads, model=model, method=method)
            alpha = np.zeros(n)
        else:
            sol, alpha, beta = res.solution, res.alpha, res.beta
            if res.converged:
                q_prev = (alpha, beta)
        configs.append(_config(current, sol, alpha, beta, loads, model, method))
    if snap_free_beta is not None:
        for k in range(1, n):
            alpha = _counter_rotated(current, k)
            sol = solve(current, alpha, snap_free_beta, loads, model=model, method=method)
            twist = sol.twist_tip[k] - sol.twist_tip[0] - (alpha[k] - alpha[0])
            if np.max(np.abs(sol.w)) > 1e-9 or abs(twist) > 1e-9:
                raise InputError("snap_free_beta", "the counter-rotated equilibrium is not the "
                                                   "untwisted one: each tube's curvature must "
                                                   "have one direction")
            configs.append(_config(current, sol, alpha, snap_free_beta, loads, model, method,
                                   snap_tube=k))
    refs = [(c.alpha.copy(), c.beta.copy()) for c in configs]

    deltas = np.array([PROXY_START if c.snap_tube is None else SNAP_PROXY for c in configs])
    if not require_stability:
        deltas[:] = -np.inf
    # The snap checks join after a first round on the targets alone, from its answer (with
    # them from the start the NLP can end infeasible from the initial design's IK answers).
    snap_rows = [k for k, c in enumerate(configs) if c.snap_tube is not None]
    staged = bool(snap_rows) and require_stability
    if staged:
        deltas[snap_rows] = -np.inf
    built, keys = None, None
    status, message, evaluated = "", "", []
    ok = False
    for rnd in range(1, rounds + 1):
        bar.set_postfix_str(f"round {rnd}: NLP, then re-solve and Jacobi test")
        new_keys = tuple(c.graph.key for c in configs)
        if new_keys != keys:
            ref_cfgs = [replace(c, alpha=a, beta=b) for c, (a, b) in zip(configs, refs)]
            built = _build(robot, variables, ref_cfgs, targets_b, loads, objective, lo, hi,
                           length, ipopt)
            keys = new_keys
        solver, lbx, ubx, lbg, ubg, proxy_rows, p = built
        lbg = lbg.copy()
        lbg[proxy_rows] = deltas
        x0 = np.clip(_pack(values, configs, variables), lbx, ubx)
        out = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        status = str(stats.get("return_status", ""))
        ipopt_ok = bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
        x = np.asarray(out["x"]).ravel()
        values, per = _unpack(x, configs, n, variables)
        # The model is 2 pi-periodic in every alpha_i: report rotations in (-pi, pi].
        per = [(w, a if c.snap_tube is not None else np.mod(a + np.pi, 2 * np.pi) - np.pi, b)
               for c, (w, a, b) in zip(configs, per)]
        values = np.clip(values, [v.lower for v in variables], [v.upper for v in variables])
        sigma = np.asarray(out["g"]).ravel()[proxy_rows]
        current = design_robot(robot, variables, values)
        evaluated, unstable = [], []
        for k, (cfg, (w, a, b)) in enumerate(zip(configs, per)):
            if cfg.snap_tube is None:  # IPOPT's bounds hold to ~1e-11: make them exact
                b = np.clip(b, lo, hi)
                ends = np.maximum.accumulate(b + robot.lengths)
                b = np.minimum(ends - robot.lengths, hi)
            guess = replace(cfg.like, w=w, graph_key=cfg.graph.key, alpha=a, beta=b)
            try:
                sol = solve(current, a, b, loads, model=model, method=method, guess=guess,
                            raise_on_failure=False)
            except InputError as exc:  # e.g. an actuation outside the limits
                sol, message = None, str(exc)
            if sol is None or not sol.converged:
                evaluated.append(None)
                continue
            st = stability(sol)
            if cfg.snap_tube is None:
                err = float(np.linalg.norm(sol.tip_position - targets[k]))
            else:  # "error" of a snap check: the twist off the base's counter-rotation
                err = abs(float(sol.twist_tip[cfg.snap_tube] - sol.twist_tip[0])
                          - float(a[cfg.snap_tube] - a[0]))
            evaluated.append(Configuration(targets[k] if k < K else np.full(3, np.nan), a, b,
                                           sol.tip_position, err, st, float(sigma[k]), sol))
            if not st.stable and require_stability:
                unstable.append(k)
            # Continue from the re-solved equilibrium, on the graph the forward model uses for
            # the new design (the NLP is rebuilt when any graph changed).
            configs[k] = _config(current, sol, a, b, loads, model, method, cfg.snap_tube)
        bar.update()
        complete = all(e is not None for e in evaluated)
        pending = []  # snap checks unstable after the round on the targets alone
        if staged and ipopt_ok and complete:
            staged = False
            pending = [k for k in unstable if k in snap_rows]
            deltas[snap_rows] = SNAP_PROXY
            unstable = [k for k in unstable if k not in pending]
        if complete and not unstable and not pending and \
                all(e.error <= tolerance for e in evaluated):
            ok = True
            message = "" if ipopt_ok else (
                f"IPOPT stopped ({status}) at a design that meets every constraint (re-solved "
                "and checked); it may not be the optimum of the objective")
            break
        if not ipopt_ok:
            message = f"the design NLP did not converge (IPOPT: {status}): the targets may be " \
                      "out of reach of any design within the bounds, strain limit and " \
                      "stability requirement"
            break
        if not complete:
            message = "a designed configuration could not be re-solved by the forward model"
            continue
        for k in unstable:
            deltas[k] = min(2 * deltas[k] + 0.05, 0.9)
        names = [f"target {k + 1}" if k < K else f"snap check of tube {configs[k].snap_tube + 1}"
                 for k in unstable + pending]
        message = (f"{', '.join(names)} unstable by the Jacobi test after {rnd} round(s)"
                   if names else "tips off target after re-solving: rebuilt the "
                                    "discretisation")
    bar.close()
    # (``ok`` only where the last round re-solved every configuration: ``complete``)
    done = [e for e in evaluated if e is not None]
    if ok and require_stability:  # as IK's answers: the equilibrium the robot goes to
        astray = [k + 1 for k, e in enumerate(done[:K]) if not _reached_by_path(
            current, e, loads, model, method, tolerance)]
        if astray:
            ok = False
            message = (f"target(s) {', '.join(map(str, astray))}: the designed actuation is "
                       "a stable equilibrium the robot does not go to (the path from the "
                       "aligned, unloaded robot, `ctr solve --stable`, ends elsewhere); try "
                       "other starts (--vary, bounds) or ctr ik on the design")
    snap_checks = tuple({"tube": configs[K + j].snap_tube + 1, "beta": e.beta.tolist(),
                         "alpha": e.alpha.tolist(), "twist_error": e.error,
                         "stability": e.stability.to_dict()}
                        for j, e in enumerate(done[K:])) if complete else ()
    return DesignResult(ok, current, robot, tuple(variables), np.asarray(values, float),
                        tuple(done[:K]) if complete else tuple(done), objective, strain_limit,
                        rnd, time.perf_counter() - t0, status, message, snap_checks)


def _reached_by_path(robot, cfg: Configuration, loads, model, method, tolerance) -> bool:
    """Whether the path from the aligned, unloaded robot (`path.solve_stable`) to the
    configuration's actuation ends at its tip (the equilibrium the robot goes to)."""
    path = solve_stable(robot, cfg.alpha, cfg.beta, loads, model=model, method=method)
    return path.reached and \
        float(np.linalg.norm(path.solution.tip_position - cfg.tip_position)) <= tolerance


def _counter_rotated(robot: Robot, k: int) -> np.ndarray:
    """alpha with tube k's curvature opposite to the others' (which are aligned)."""
    phi = [math.atan2(*reversed(next((s.curvature for s in reversed(t.sections)
                                      if any(s.curvature)), (1.0, 0.0)))) for t in robot.tubes]
    alpha = np.array([phi[0] - p for p in phi])
    alpha[k] += np.pi
    return alpha


def _config(robot, sol, alpha, beta, loads, model, method, snap_tube=None) -> _Config:
    """A configuration of the NLP from a forward solution (on its graph for ``robot``)."""
    graph = graph_for(robot, beta, loads, model, method, previous=sol.graph_key)
    w = sol.w if sol.graph_key == graph.key else np.asarray(graph.guess(
        sol.w[:graph.nz], graph.par.pack(alpha, beta, robot.params(), loads.vector()))).ravel()
    return _Config(graph, np.asarray(w, float), np.asarray(alpha, float),
                   np.asarray(beta, float), sol, snap_tube)


__all__ = ["DESIGN_TOLERANCE", "Configuration", "DesignResult", "DesignVariable", "design",
           "design_robot", "design_variables", "max_strain", "param_map", "stability_proxy"]
