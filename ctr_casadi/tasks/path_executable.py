"""A standalone executable of a robot's path solve: C code of the family's Newton kernel
(`backend.newton_kernels`) and a small C driver (`path_driver.c`), built with the system C
compiler.

``build_path_executable(robot, beta, out)`` writes ``out``, a program for the robot as
given (its parameters, base pose and loads are constants in it) and for the event order of
the transition points at ``beta``::

    out ROWS.csv OUT.csv

``ROWS.csv`` has columns ``alpha_1..alpha_n, beta_1..beta_n`` (rad, m) and, optionally,
``tip_force_x, tip_force_y, tip_force_z`` (N, base frame; added to the built-in loads).
Each row is solved by the Newton kernel, warm-started from the last converged row (its
unknowns and inverse Newton matrix, as `solve_tip` from a guess) and, where that fails,
from the cold start: the same equilibria as `solve_tip` (to the solver's tolerance), with
the RK4 step counts of each row's own segment lengths (`Shooting.resolution`). ``OUT.csv``
gets the input columns and ``x, y, z`` (tip position), ``tx, ty, tz`` (tip tangent), both
in the output frame, ``converged``, ``iterations`` and ``residual``; each row is written as it
is solved. A row whose transition points leave the event order, whose actuation is not
feasible (``beta <= 0``, every tube in front of the base) or whose segments need more RK4
steps than the family holds is not solved (``converged`` false): ``ctr solve --batch``
solves every row (any order, with the continuation and IPOPT fallbacks). Exit code 0 when
every row converged, 1 when some did not, 2 on bad input (the message names the column
or row).

No Python, numpy or CasADi runs in the program: a 200-row path takes milliseconds as a
whole process (`scripts/bench_peers.py`).

In a Python process: ``build_path_executable(robot, beta, "path.so")`` writes the same code
as a shared library, and ``PathSolver("path.so").solve(alpha, beta, tip_force)`` runs the
program's loop over every row in one C call (the rows as arrays in and out, a `PathTips`):
Python only hands over the arrays.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..backend.compiled import get_graph
from ..backend.newton_kernels import NEWTON_PASSES
from ..backend.settings import cflags, compiler
from ..description.errors import InputError
from ..description.loads import Loads, check_actuation
from ..description.robot import Robot
from ..discretisation.strategies import Shooting, make_method
from ..model.lazy_casadi import ca
from ..solvers.solve import TOLERANCE, graph_for

#: The C name of the row function the driver calls, and the driver (C; built with
#: ``-DN=<tubes> -DNZ=<unknowns>``).
ROW_FUNCTION = "ctr_path_row"
DRIVER = Path(__file__).with_name("path_driver.c")
#: The name ending of a path library (a shared library of the same code, `PathSolver`).
SHARED = ".so"
#: The executable runs the family of this many times the RK4 steps of the segments at the
#: ``beta`` it is built for (`compiled.CAPACITIES`): the rows' segments may be longer.
HEADROOM = 4


def path_row_function(robot: Robot, beta, loads: Loads | None = None, method=None,
                      model: str = "multi"):
    """The Function the driver calls per row (``model``: the mechanics, as `solve`),
    ``(w0, inv0, has_inv0, cold, q, force) -> (w, inv, has_inv, p, t, ok, iterations,
    residual)`` for the family of ``robot``'s event order at ``beta`` (module docstring);
    ``cold`` starts from the cold start instead of ``w, inv``."""
    loads = Loads() if loads is None else loads
    if loads.tip_frame:
        raise InputError("loads.tip_frame", "the path executable takes base-frame loads only")
    method = make_method(Shooting() if method is None else method)
    if not (isinstance(method, Shooting) and method.condensed):
        raise InputError("method", "the path executable runs condensed shooting "
                                   "(Shooting(condensed=True)) only")
    _, beta0 = check_actuation(robot, np.zeros(robot.n), beta)
    graph = graph_for(robot, beta0, loads, model, method)
    # The family that holds HEADROOM times the steps at ``beta``: the rows' segments vary.
    num = get_graph(graph.layout, model, method,
                    tuple(HEADROOM * k for k in graph.intervals)).numeric
    family = num.family
    bits = family.family[2]
    n, nz = robot.n, graph.nz
    w, inv = ca.MX.sym("w", nz), ca.MX.sym("inv", nz, nz)
    has, cold = ca.MX.sym("has_inv"), ca.MX.sym("cold")
    q, force = ca.MX.sym("q", 2 * n), ca.MX.sym("force", 3)
    vec = loads.vector()
    par = ca.vertcat(q, ca.DM(robot.params()), ca.DM(vec[:3]) + force, ca.DM(vec[3:]))
    margins = family.symbolic("order")(par)
    segments = margins[:num.steps.size]
    steps = method.substeps * method.symbolic_resolution(segments)
    lengths = ca.DM(robot.tube_lengths)
    feasible = ca.mmin(margins) >= -1e-12  # (a tie, to rounding, is in either order)
    feasible = feasible * (ca.mmax(q[n:]) <= 0) * (ca.mmin(q[n:] + lengths) > 0) * \
        (ca.mmax(steps) < 2 ** bits)
    w0 = ca.if_else(cold, family.symbolic("guess")(ca.DM.zeros(nz), par), w)
    out = family.symbolic("newton")(w0, inv, has * (1 - cold), par, steps, TOLERANCE,
                                    NEWTON_PASSES * feasible)
    w_new, g, its, tip, inv_new, has_new = out[:6]
    gmax = ca.if_else(ca.norm_2(g) < ca.inf, ca.mmax(ca.fabs(g)), ca.inf)
    ok = feasible * (gmax <= TOLERANCE)
    rot = np.asarray(robot.base.rotation, dtype=float)
    pos = np.asarray(robot.base.position, dtype=float)
    R = ca.reshape(tip[3:12], 3, 3)
    p_out = ca.mtimes(ca.DM(rot), tip[:3]) + ca.DM(pos)
    t_out = ca.mtimes(ca.DM(rot), R[:, 2])
    fn = ca.Function(ROW_FUNCTION, [w, inv, has, cold, q, force],
                     [w_new, inv_new, has_new, p_out, t_out, ok, its, gmax],
                     ["w0", "inv0", "has_inv0", "cold", "q", "force"],
                     ["w", "inv", "has_inv", "p", "t", "ok", "iterations", "residual"])
    return fn


def build_path_executable(robot: Robot, beta, out, *, loads: Loads | None = None,
                          method=None, model: str = "multi") -> Path:
    """Write the path executable of ``robot`` for the event order at ``beta`` to ``out``
    (module docstring) and return its path; an ``out`` ending in `SHARED` (``.so``) is
    the same code as a shared library, for `PathSolver`. Needs a C compiler
    (``CTR_CASADI_CC``)."""
    cc = compiler()
    if cc is None:
        raise InputError("compiler", "no C compiler found: install gcc or set CTR_CASADI_CC")
    fn = path_row_function(robot, beta, loads, method, model)
    out = Path(out)
    shared = ["-shared", "-fPIC"] if out.suffix == SHARED else []
    with tempfile.TemporaryDirectory(prefix="ctr_path_exe_") as tmp:
        tmp = Path(tmp)
        cg = ca.CodeGenerator(f"{ROW_FUNCTION}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(str(tmp) + "/")
        exe = tmp / "path_solver"
        cmd = [cc, *cflags(), *shared, f"-DN={robot.n}", f"-DNZ={fn.size1_in(0)}",
               str(tmp / f"{ROW_FUNCTION}.c"), str(DRIVER), "-o", str(exe), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"the C compiler failed ({' '.join(cmd)}): {res.stderr[-2000:]}")
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(exe, out)
    return out


@dataclass(frozen=True)
class PathTips:
    """The rows of a path solved by `PathSolver.solve`, one row each (output frame)."""

    tip_position: np.ndarray
    """(N, 3) tip positions (m); NaN where the row did not converge."""
    tip_tangent: np.ndarray
    """(N, 3) unit tip tangents; NaN where the row did not converge."""
    converged: np.ndarray
    """(N,) whether the row converged (False also for a row not in the library's event
    order, not feasible or beyond its step capacity: `solve_tips` solves any row)."""
    iterations: np.ndarray
    """(N,) Newton iterations of the row's last attempt."""
    residual: np.ndarray
    """(N,) max |g| of the row's last attempt."""


class PathSolver:
    """A path library (`build_path_executable` with an ``.so`` name) loaded in this
    process: `solve` runs the executable's loop over every row in one C call (numpy and
    ctypes only; no CasADi), each row warm-started from the last converged one, the
    first cold."""

    def __init__(self, library):
        path = Path(library)
        if not path.is_file():
            raise InputError("library", f"no path library at '{path}': build one with "
                                        f"build_path_executable(..., out='NAME{SHARED}') or "
                                        f"'ctr compile-path ... --out NAME{SHARED}'")
        try:
            lib = ctypes.CDLL(str(path.resolve()))
            self._rows, self.n = lib.ctr_path_rows, int(lib.ctr_path_tubes())
        except (OSError, AttributeError) as exc:
            raise InputError("library", f"'{path}' is not a path library ({exc}): build it "
                                        f"with an out name ending in {SHARED}") from None
        self._rows.restype = ctypes.c_int
        self._rows.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 7
        self.path = path

    def solve(self, alpha, beta, tip_force=None) -> PathTips:
        """Tip poses of the rows ``alpha[k], beta[k]`` ((N, n) each, rad and m) in order;
        ``tip_force``: (N, 3) tip forces (N, base frame) added to the built-in loads, or
        None."""
        alpha = np.atleast_2d(np.asarray(alpha, dtype=float))
        beta = np.atleast_2d(np.asarray(beta, dtype=float))
        force = None if tip_force is None else \
            np.ascontiguousarray(np.asarray(tip_force, dtype=float))
        rows = len(alpha)
        for name, value, width in (("alpha", alpha, self.n), ("beta", beta, self.n)) + (
                () if force is None else (("tip_force", force, 3),)):
            if value.shape != (rows, width):
                raise InputError(name, f"needs {rows} rows of {width} values, got shape "
                                       f"{value.shape}")
            if not np.all(np.isfinite(value)):
                raise InputError(name, "must be finite numbers")
        q = np.ascontiguousarray(np.hstack([alpha, beta]))
        p, t = np.empty((rows, 3)), np.empty((rows, 3))
        ok, its, resid = np.empty(rows), np.empty(rows), np.empty(rows)
        if self._rows(rows, *(None if a is None else a.ctypes.data
                              for a in (q, force, p, t, ok, its, resid))) < 0:
            raise MemoryError("the path library could not allocate its work arrays")
        done = ok > 0
        p[~done] = t[~done] = np.nan
        return PathTips(p, t, done, its.astype(int), resid)


__all__ = ["PathSolver", "PathTips", "build_path_executable", "path_row_function"]
