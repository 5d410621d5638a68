"""A standalone executable of a robot's path solve: C code of the family's Newton kernel
(`backend.newton_kernels`) and a small C driver, built with the system C compiler.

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

#: The C name of the row function the driver calls.
ROW_FUNCTION = "ctr_path_row"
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
        (tmp / "driver.c").write_text(_driver(robot.n, fn.size1_in(0)))
        exe = tmp / "path_solver"
        cmd = [cc, *cflags(), *shared, str(tmp / f"{ROW_FUNCTION}.c"), str(tmp / "driver.c"),
               "-o", str(exe), "-lm"]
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


def _driver(n: int, nz: int) -> str:
    """The C driver (module docstring): reads the rows, calls `ROW_FUNCTION` per row, writes
    the results as it goes."""
    return _DRIVER.replace("@N@", str(n)).replace("@NZ@", str(nz)) \
        .replace("@FN@", ROW_FUNCTION)


_DRIVER = r"""
#include <ctype.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define N @N@
#define NZ @NZ@
typedef long long int casadi_int;
int @FN@(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int @FN@_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
int @FN@_checkout(void);
void @FN@_release(int mem);
void @FN@_incref(void);

/* A path being solved: the last converged row's unknowns and inverse Newton matrix, and the
   row function's work arrays. */
typedef struct {
  double w[NZ], inv[NZ * NZ], has;
  int started, mem;
  const double** arg;
  double** res;
  casadi_int* iw;
  double* work;
} path_state;

static int path_open(path_state* s) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  @FN@_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  s->arg = malloc(sizeof(double*) * (sz_arg > 6 ? sz_arg : 6));
  s->res = malloc(sizeof(double*) * (sz_res > 8 ? sz_res : 8));
  s->iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  s->work = malloc(sizeof(double) * (sz_w > 0 ? sz_w : 1));
  if (!s->arg || !s->res || !s->iw || !s->work) {
    free(s->arg); free(s->res); free(s->iw); free(s->work);
    return 0;
  }
  @FN@_incref();
  s->mem = @FN@_checkout();
  s->has = 0;
  s->started = 0;
  return 1;
}

static void path_close(path_state* s) {
  @FN@_release(s->mem);
  free(s->arg); free(s->res); free(s->iw); free(s->work);
}

/* One row (q: alpha, beta; force: the tip force added to the built-in loads), warm-started
   from the last converged row, cold where that fails (or on the first): 1 if it converged,
   with p, t (tip position and tangent, output frame), its (iterations) and resid. */
static int path_row(path_state* s, const double* q, const double* force, double* p,
                    double* t, double* its, double* resid) {
  double w_out[NZ], inv_out[NZ * NZ], has_out, cold, ok = 0;
  for (int attempt = s->started ? 0 : 1; attempt < 2; attempt++) {
    cold = attempt;
    s->arg[0] = s->w; s->arg[1] = s->inv; s->arg[2] = &s->has; s->arg[3] = &cold;
    s->arg[4] = q; s->arg[5] = force;
    s->res[0] = w_out; s->res[1] = inv_out; s->res[2] = &has_out; s->res[3] = p;
    s->res[4] = t; s->res[5] = &ok; s->res[6] = its; s->res[7] = resid;
    @FN@(s->arg, s->res, s->iw, s->work, s->mem);
    if (ok > 0) break;
  }
  if (ok > 0) {
    memcpy(s->w, w_out, sizeof s->w);
    memcpy(s->inv, inv_out, sizeof s->inv);
    s->has = has_out;
    s->started = 1;
  }
  return ok > 0;
}

/* The library's entry (`PathSolver`): ``rows`` rows in order, q (rows x 2N) and force
   (rows x 3, or NULL: none), row-major; returns how many did not converge (-1: no memory). */
int ctr_path_rows(int rows, const double* q, const double* force, double* p, double* t,
                  double* ok, double* its, double* resid) {
  path_state s;
  static const double none[3] = {0, 0, 0};
  if (!path_open(&s)) return -1;
  int failed = 0;
  for (int k = 0; k < rows; k++) {
    ok[k] = path_row(&s, q + 2 * N * k, force ? force + 3 * k : none, p + 3 * k, t + 3 * k,
                     its + k, resid + k);
    failed += ok[k] == 0;
  }
  path_close(&s);
  return failed;
}

int ctr_path_tubes(void) { return N; }

static char* trim(char* s) {
  while (isspace((unsigned char)*s)) s++;
  char* e = s + strlen(s);
  while (e > s && isspace((unsigned char)e[-1])) *--e = 0;
  return s;
}

/* Split a CSV line in place (no quoting: the rows are numbers). */
static int split(char* line, char** fields, int most) {
  int k = 0;
  char* s = line;
  while (k < most) {
    char* c = strchr(s, ',');
    if (c) *c = 0;
    fields[k++] = trim(s);
    if (!c) break;
    s = c + 1;
  }
  return k;
}

int main(int argc, char** argv) {
  if (argc != 3) {
    fprintf(stderr, "usage: %s ROWS.csv OUT.csv\n", argv[0]);
    return 2;
  }
  FILE* in = fopen(argv[1], "r");
  if (!in) { fprintf(stderr, "error: cannot read %s\n", argv[1]); return 2; }
  static char line[1 << 16], header[1 << 16], names_buf[1 << 16], copy[1 << 16];
  char* names[512];
  char* fields[512];
  if (!fgets(line, sizeof line, in)) {
    fprintf(stderr, "error: %s is empty (need a header: alpha_1..alpha_%d,beta_1..beta_%d)\n",
            argv[1], N, N);
    return 2;
  }
  line[strcspn(line, "\r\n")] = 0;
  strcpy(header, line);
  strcpy(names_buf, line);
  int ncol = split(names_buf, names, 512);
  int col[2 * N + 3];
  char want[32];
  for (int i = 0; i < 2 * N + 3; i++) {
    if (i < N) snprintf(want, sizeof want, "alpha_%d", i + 1);
    else if (i < 2 * N) snprintf(want, sizeof want, "beta_%d", i - N + 1);
    else snprintf(want, sizeof want, "tip_force_%c", "xyz"[i - 2 * N]);
    col[i] = -1;
    for (int k = 0; k < ncol; k++) if (!strcmp(names[k], want)) col[i] = k;
    if (col[i] < 0 && i < 2 * N) {
      fprintf(stderr, "error: %s lacks the column %s\n", argv[1], want);
      return 2;
    }
  }
  FILE* out = fopen(argv[2], "w");
  if (!out) { fprintf(stderr, "error: cannot write %s\n", argv[2]); return 2; }
  fprintf(out, "%s,x,y,z,tx,ty,tz,converged,iterations,residual\n", header);
  path_state s;
  if (!path_open(&s)) { fprintf(stderr, "error: out of memory\n"); return 2; }
  double q[2 * N], force[3], p[3], t[3], its, resid;
  int failed = 0, row = 0;
  while (fgets(line, sizeof line, in)) {
    line[strcspn(line, "\r\n")] = 0;
    strcpy(copy, line);
    if (!*trim(copy)) continue;
    row++;
    int nf = split(copy, fields, 512);
    for (int i = 0; i < 2 * N + 3; i++) {
      double* dst = i < 2 * N ? &q[i] : &force[i - 2 * N];
      *dst = 0;
      if (col[i] < 0) continue;
      char* end = NULL;
      const char* f = col[i] < nf ? fields[col[i]] : "";
      *dst = strtod(f, &end);
      if (end == f || *end || !isfinite(*dst)) {
        fprintf(stderr, "error: row %d: column %s is not a number: '%s'\n", row,
                names[col[i]], f);
        fclose(out);
        return 2;
      }
    }
    if (path_row(&s, q, force, p, t, &its, &resid)) {
      fprintf(out, "%s,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,True,%d,%.3g\n", line, p[0], p[1],
              p[2], t[0], t[1], t[2], (int)its, resid);
    } else {
      failed++;
      fprintf(out, "%s,,,,,,,False,%d,%.3g\n", line, (int)its, resid);
    }
  }
  path_close(&s);
  fclose(out);
  fprintf(stderr, "%d rows: %d converged, %d failed; wrote %s\n", row, row - failed, failed,
          argv[2]);
  return failed ? 1 : 0;
}
"""


__all__ = ["PathSolver", "PathTips", "build_path_executable", "path_row_function"]
