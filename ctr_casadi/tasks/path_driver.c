/* The driver of a path executable or library (ctr_casadi.tasks.path_executable): reads
   the rows, calls the row function ctr_path_row (CasADi's C code of the family's Newton
   kernel) per row and writes the results as it goes. Built with -DN=<tubes> and
   -DNZ=<unknowns>. */
#include <ctype.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#if !defined(N) || !defined(NZ)
#error "compile with -DN=<tubes> -DNZ=<unknowns of the row function>"
#endif
typedef long long int casadi_int;
int ctr_path_row(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int ctr_path_row_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
int ctr_path_row_checkout(void);
void ctr_path_row_release(int mem);
void ctr_path_row_incref(void);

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
  ctr_path_row_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  s->arg = malloc(sizeof(double*) * (sz_arg > 6 ? sz_arg : 6));
  s->res = malloc(sizeof(double*) * (sz_res > 8 ? sz_res : 8));
  s->iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  s->work = malloc(sizeof(double) * (sz_w > 0 ? sz_w : 1));
  if (!s->arg || !s->res || !s->iw || !s->work) {
    free(s->arg); free(s->res); free(s->iw); free(s->work);
    return 0;
  }
  ctr_path_row_incref();
  s->mem = ctr_path_row_checkout();
  s->has = 0;
  s->started = 0;
  return 1;
}

static void path_close(path_state* s) {
  ctr_path_row_release(s->mem);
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
    ctr_path_row(s->arg, s->res, s->iw, s->work, s->mem);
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
  struct stat st_in, st_out;
  if (stat(argv[1], &st_in) == 0 && S_ISDIR(st_in.st_mode)) {
    fprintf(stderr, "error: %s is a directory: name the rows' CSV file\n", argv[1]);
    return 2;
  }
  if (stat(argv[2], &st_out) == 0 && st_out.st_dev == st_in.st_dev &&
      st_out.st_ino == st_in.st_ino) {
    fprintf(stderr, "error: %s is the input file: name another output\n", argv[2]);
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
  for (int k = 0; k < ncol; k++) {
    for (int j = 0; j < k; j++)
      if (!strcmp(names[j], names[k])) {
        fprintf(stderr, "error: %s names the column %s twice (columns %d and %d)\n", argv[1],
                names[k], j + 1, k + 1);
        return 2;
      }
  }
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
  /* A column that looks like one it reads but is not (a misspelt load, a tube this robot
     lacks) would be ignored: refused. The tip position an ik batch writes (tip_x, ..) is
     no load. */
  for (int k = 0; k < ncol; k++) {
    int known = 0;
    for (int i = 0; i < 2 * N + 3; i++) known |= col[i] == k;
    known |= strlen(names[k]) == 5 && !strncmp(names[k], "tip_", 4) && strchr("xyz", names[k][4]);
    if (!known && (!strncmp(names[k], "alpha_", 6) || !strncmp(names[k], "beta_", 5) ||
                   !strncmp(names[k], "tip_", 4) || !strncmp(names[k], "distributed_", 12) ||
                   !strncmp(names[k], "point_", 6))) {
      fprintf(stderr, "error: %s has a column %s that this executable does not read (it reads "
              "alpha_1..%d, beta_1..%d, tip_force_x..z): rename or remove it\n", argv[1],
              names[k], N, N);
      return 2;
    }
  }
  FILE* out = fopen(argv[2], "w");
  if (!out) { fprintf(stderr, "error: cannot write %s\n", argv[2]); return 2; }
  fprintf(out, "%s,x,y,z,tx,ty,tz,converged,iterations,residual\n", header);
  path_state s;
  if (!path_open(&s)) { fprintf(stderr, "error: out of memory\n"); return 2; }
  double q[2 * N], force[3], p[3], t[3], its, resid;
  int failed = 0, bad = 0, row = 0;
  while (fgets(line, sizeof line, in)) {
    line[strcspn(line, "\r\n")] = 0;
    strcpy(copy, line);
    if (!*trim(copy)) continue;
    row++;
    int nf = split(copy, fields, 512), ok = nf <= ncol;
    if (!ok)
      fprintf(stderr, "error: row %d has %d cells but the header %d (a decimal comma?); "
              "written unsolved\n", row, nf, ncol);
    for (int i = 0; ok && i < 2 * N + 3; i++) {
      double* dst = i < 2 * N ? &q[i] : &force[i - 2 * N];
      *dst = 0;
      if (col[i] < 0) continue;
      char* end = NULL;
      const char* f = col[i] < nf ? fields[col[i]] : "";
      *dst = strtod(f, &end);
      if (end == f || *end || !isfinite(*dst)) {
        fprintf(stderr, "error: row %d: column %s is not a finite number: '%s'; written "
                "unsolved\n", row, names[col[i]], f);
        ok = 0;
      }
    }
    if (!ok) {  /* marked (its cells under the header's), the rows after it solved */
      bad++;
      for (int i = 0; i < ncol; i++)
        fprintf(out, "%s%s", i ? "," : "", i < nf ? fields[i] : "");
      fprintf(out, ",,,,,,,False,0,\n");
    } else if (path_row(&s, q, force, p, t, &its, &resid)) {
      fprintf(out, "%s,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,True,%d,%.3g\n", line, p[0], p[1],
              p[2], t[0], t[1], t[2], (int)its, resid);
    } else {
      failed++;
      fprintf(out, "%s,,,,,,,False,%d,%.3g\n", line, (int)its, resid);
    }
  }
  path_close(&s);
  fclose(out);
  if (!row) {
    fprintf(stderr, "error: %s has a header but no rows\n", argv[1]);
    return 2;
  }
  fprintf(stderr, "%d rows: %d converged, %d failed, %d bad input; wrote %s\n", row,
          row - failed - bad, failed, bad, argv[2]);
  return bad ? 2 : failed ? 1 : 0;
}
