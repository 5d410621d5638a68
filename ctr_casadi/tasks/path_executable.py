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
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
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
    (module docstring) and return its path. Needs a C compiler (``CTR_CASADI_CC``)."""
    cc = compiler()
    if cc is None:
        raise InputError("compiler", "no C compiler found: install gcc or set CTR_CASADI_CC")
    fn = path_row_function(robot, beta, loads, method, model)
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="ctr_path_exe_") as tmp:
        tmp = Path(tmp)
        cg = ca.CodeGenerator(f"{ROW_FUNCTION}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(str(tmp) + "/")
        (tmp / "driver.c").write_text(_driver(robot.n, fn.size1_in(0)))
        exe = tmp / "path_solver"
        cmd = [cc, *cflags(), str(tmp / f"{ROW_FUNCTION}.c"), str(tmp / "driver.c"), "-o",
               str(exe), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"the C compiler failed ({' '.join(cmd)}): {res.stderr[-2000:]}")
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(exe, out)
    return out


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
  static char line[1 << 16], header[1 << 16], names_buf[1 << 16];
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
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  @FN@_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const double** arg = malloc(sizeof(double*) * (sz_arg > 6 ? sz_arg : 6));
  double** res = malloc(sizeof(double*) * (sz_res > 8 ? sz_res : 8));
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  double* work = malloc(sizeof(double) * (sz_w > 0 ? sz_w : 1));
  @FN@_incref();
  int mem = @FN@_checkout();
  static double w[NZ], inv[NZ * NZ], w_out[NZ], inv_out[NZ * NZ];
  double has = 0, has_out, cold, q[2 * N], force[3], p[3], t[3], ok, its, resid;
  int started = 0, failed = 0, row = 0;
  while (fgets(line, sizeof line, in)) {
    line[strcspn(line, "\r\n")] = 0;
    char copy[1 << 16];
    strcpy(copy, line);
    if (!*trim(copy)) continue;
    row++;
    int nf = split(copy, fields, 512);
    for (int i = 0; i < 2 * N + 3; i++) {
      double* dst = i < 2 * N ? &q[i] : &force[i - 2 * N];
      *dst = 0;
      if (col[i] < 0) continue;
      char* end = NULL;
      const char* s = col[i] < nf ? fields[col[i]] : "";
      *dst = strtod(s, &end);
      if (end == s || *end || !isfinite(*dst)) {
        fprintf(stderr, "error: row %d: column %s is not a number: '%s'\n", row,
                names[col[i]], s);
        fclose(out);
        return 2;
      }
    }
    for (int attempt = started ? 0 : 1; attempt < 2; attempt++) {
      cold = attempt;
      arg[0] = w; arg[1] = inv; arg[2] = &has; arg[3] = &cold; arg[4] = q; arg[5] = force;
      res[0] = w_out; res[1] = inv_out; res[2] = &has_out; res[3] = p; res[4] = t;
      res[5] = &ok; res[6] = &its; res[7] = &resid;
      @FN@(arg, res, iw, work, mem);
      if (ok > 0) break;
    }
    if (ok > 0) {
      memcpy(w, w_out, sizeof w);
      memcpy(inv, inv_out, sizeof inv);
      has = has_out;
      started = 1;
      fprintf(out, "%s,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,True,%d,%.3g\n", line, p[0], p[1],
              p[2], t[0], t[1], t[2], (int)its, resid);
    } else {
      failed++;
      fprintf(out, "%s,,,,,,,False,%d,%.3g\n", line, (int)its, resid);
    }
  }
  @FN@_release(mem);
  fclose(out);
  fprintf(stderr, "%d rows: %d converged, %d failed; wrote %s\n", row, row - failed, failed,
          argv[2]);
  return failed ? 1 : 0;
}
"""


__all__ = ["build_path_executable", "path_row_function"]
