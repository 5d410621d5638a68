"""Forward-solve benchmarks of ctr_casadi against a scipy shooting baseline, in one run.

    python scripts/bench_fk.py            # full run, ~10 minutes; results/bench/fk.{json,md,png}
    python scripts/bench_fk.py --quick    # a smoke run of under a minute

Measures (all on this machine, in this run):

- forward solves per second, warm (from the previous row's solution along a smooth path)
  and cold (no guess), for 2, 3, 4 and 6 tubes, unloaded and loaded, compiled and on the
  CasADi VM, versus the scipy baseline (``solve_ivp`` DOP853, rtol 1e-8, atol 1e-10, per
  segment, + ``scipy.optimize.root``: the test suite's independent solver,
  tests/reference.py, which imports nothing from ctr_casadi) on the same rows, with every
  tip's error against a high-accuracy solution (equal accuracy);
- cost growth with the number of tubes and with the number of discretisation nodes;
- accuracy per cost: tip error and solve time of ``Shooting(max_step)`` (RK4) and
  ``Collocation(max_interval, degree)``, the measured convergence orders, on 2- and 3-tube
  robots of 0.1-0.4 m under loads up to 0.5 N, against scipy at rtol 1e-11;
- the headline: a 200-row ``ctr solve --batch`` of a loaded 3-tube robot as a whole
  process (start-up and compilation included), cold cache then warm cache, against the
  scipy baseline per solve on the same rows; its tips against a high-accuracy solution;
- peak memory (max RSS of the batch processes; tracemalloc of in-process solves).

Timings are the best of a few repeats (the machine may be shared); the load average is
recorded. The compiled libraries go to a fresh temporary cache, so "cold" is cold.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: --quick: the user's compile cache (what a second run reuses); else a fresh one, so that
#: every compilation is measured.
QUICK = "--quick" in sys.argv[1:]
TMP_CACHE = Path(tempfile.mkdtemp(prefix="ctr_bench_cache_"))
if not QUICK:
    os.environ["CTR_CASADI_CACHE"] = str(TMP_CACHE)

from ctr_casadi import (Collocation, Loads, RobotWarning, Shooting, load_robot,  # noqa: E402
                        parse_robot, solve, solve_tip, solve_tips)
from ctr_casadi.backend import compiled, nlp  # noqa: E402
from ctr_casadi.io.benchmark import (CTR, best_of, load_test_oracle, machine,  # noqa: E402
                                     machine_text, run_process,
                                     wait_for_background_compiles, write_results)
from ctr_casadi.solvers.rows import cores  # noqa: E402
from ctr_casadi.solvers.solve import graph_for  # noqa: E402

warnings.simplefilter("ignore", RobotWarning)
warnings.simplefilter("ignore", FutureWarning)

LOADED = Loads(tip_force=(0.3, -0.2, 0.1), distributed_force=(0.0, 0.0, -0.5))
UNLOADED = Loads()
HEADLINE_FORCE = (0.2, -0.1, 0.05)


# ----------------------------------------------------------------------------- robots

def tube_toml(name, length, curved, kappa, od, idia):
    return (f'[[tube]]\nname = "{name}"\nlength = {length}\ncurved_length = {curved}\n'
            f"curvature = {kappa}\nouter_diameter = {od}\ninner_diameter = {idia}\n"
            "youngs_modulus = 50e9\npoisson_ratio = 0.3\n")


def make_robot(n: int):
    """A NiTi robot of n tubes: the shipped ones for 2 and 3, generated ones otherwise."""
    if n == 2:
        return load_robot("two_tube")
    if n == 3:
        return load_robot("three_tube")
    text = f'name = "bench_{n}"\n'
    for i in range(n):  # outermost first: shorter, stiffer, less curved
        od = 0.6e-3 + 0.45e-3 * (n - 1 - i)
        text += tube_toml(f"t{i + 1}", round(0.12 + 0.04 * i, 4), round(0.04 + 0.01 * i, 4),
                          4.0 + 2.0 * i, round(od, 6), round(od - 0.3e-3, 6))
    return parse_robot(text)


def path_rows(robot, count: int, seed: int = 0):
    """A smooth path of actuations (rows of a trajectory): rotations sweep, translations
    breathe, every tube telescoping and in front of the base."""
    rng = np.random.default_rng(seed)
    n = robot.n
    t = np.linspace(0.0, 1.0, count)
    phase = rng.uniform(0, 2 * np.pi, n)
    alpha = np.array([0.5 * i + 1.0 * np.sin(2 * np.pi * t + phase[i]) for i in range(n)]).T
    return [(a, _beta_at(robot, 0.55 + 0.25 * np.sin(2 * np.pi * tk + phase[0])))
            for a, tk in zip(alpha, t)]


def random_rows(robot, count: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-np.pi, np.pi, robot.n), _beta_at(robot, rng.uniform(0.15, 0.95)))
            for _ in range(count)]


def _beta_at(robot, fraction: float):
    """beta placing the distal ends at ``fraction`` of their range (telescoping)."""
    L = robot.lengths
    lo = np.maximum(0.3 * L, 0.02)
    ends = lo + fraction * (L - lo)
    ends = np.maximum.accumulate(ends)
    return np.minimum(ends - L, 0.0)


# ----------------------------------------------------------------------------- baseline

#: The scipy baseline: the test suite's independent solver (`tests/reference.py`: single
#: shooting with solve_ivp DOP853 per smooth segment and scipy.optimize.root on the base
#: unknowns [tau(0) (n), mb_x(0), mb_y(0), n(0)]), as a user would run it for tips: rtol
#: 1e-8, no shape. ACCURATE: its defaults (rtol 1e-11), the accuracy section's reference.
ORACLE = load_test_oracle(ROOT)
LEAN = dict(rtol=1e-8, atol=1e-10, tol=1e-7, root_options={"xtol": 1e-12}, shape=False)
ACCURATE = dict(shape=False)


def scipy_solve(robot, loads, a, b, z=None, options=LEAN):
    """(tip position, base unknowns z, converged) by the scipy baseline, from ``z``."""
    r = ORACLE.solve_reference(ORACLE.to_reference(robot), a, b, guess=z, **options,
                               **ORACLE.reference_kwargs(loads))
    return r["p_tip"], r["z"], r["converged"]


# ----------------------------------------------------------------------------- helpers

def run_path(robot, rows, loads, method=None, warm=True):
    sols, prev = [], None
    for a, b in rows:
        s = solve(robot, a, b, loads, method=method or "shooting", guess=prev if warm else None,
                  raise_on_failure=False)
        sols.append(s)
        prev = s if s.converged else prev
    return sols


def run_tip_path(robot, rows, loads):
    """`solve_tip` along the rows, each warm-started from the last (what a batch does)."""
    sols, prev = [], None
    for a, b in rows:
        s = solve_tip(robot, a, b, loads, guess=prev, raise_on_failure=False)
        sols.append(s)
        prev = s if s.converged else prev
    return sols


def compile_for(robot, rows, loads, method=None):
    """Compile (and wait for) the families these rows use; returns the seconds spent."""
    t = time.perf_counter()
    seen = set()
    for a, b in rows:
        g = graph_for(robot, np.asarray(b), loads, "multi", method or "shooting")
        fam = getattr(g.numeric, "family", None)
        if fam is not None and id(fam) not in seen:
            seen.add(id(fam))
            compiled.compile_graph(g, wait=True)
    return time.perf_counter() - t, len(seen)


def fine_tips(robot, rows, loads):
    """High-accuracy tips along the (smooth) rows: RK4 with a step 8x smaller than the
    default (error ~4000x smaller, ~1e-10 m), warm-started row to row."""
    fine = Shooting(max_step=1e-3)
    compile_for(robot, rows, loads, fine)
    return np.array([s.tip_position for s in run_path(robot, rows, loads, fine)])


# ----------------------------------------------------------------------------- sections

def bench_throughput(tubes, n_rows, n_scipy, repeats):
    out = []
    for n in tubes:
        robot = make_robot(n)
        rows = path_rows(robot, n_rows)
        for label, loads in (("unloaded", UNLOADED), ("loaded", LOADED)):
            rec = {"tubes": n, "loads": label, "rows": n_rows}
            os.environ["CTR_CASADI_COMPILE"] = "never"
            compiled.reset()
            run_path(robot, rows[:2], loads)  # make the families (VM)
            t_vm, _ = best_of(lambda: run_path(robot, rows, loads), 1)
            rec["vm_warm_s"] = t_vm / n_rows
            rec["build_s"], rec["families"] = compile_for(robot, rows, loads)
            t_w, sols = best_of(lambda: run_path(robot, rows, loads), repeats)
            t_c, sols_c = best_of(lambda: run_path(robot, rows, loads, warm=False), repeats)
            rec["casadi_warm_s"], rec["casadi_cold_s"] = t_w / n_rows, t_c / n_rows
            t_t, tips_t = best_of(lambda: run_tip_path(robot, rows, loads), repeats)
            rec["casadi_tip_warm_s"] = t_t / n_rows
            rec["tip_vs_full_max"] = float(np.max(np.linalg.norm(
                np.array([s.tip_position for s in tips_t])
                - np.array([s.tip_position for s in sols]), axis=1)))
            rec["casadi_converged"] = int(sum(s.converged for s in sols))
            rec["fallbacks_warm"] = int(sum(s.solver.method != "shooting/newton" for s in sols))
            rec["fallbacks_cold"] = int(sum(s.solver.method != "shooting/newton"
                                            for s in sols_c))
            rec["newton_iterations_warm"] = float(np.mean([s.solver.iterations for s in sols]))
            rec["newton_iterations_cold"] = float(np.mean([s.solver.iterations for s in sols_c]))
            g = graph_for(robot, rows[0][1], loads, "multi", "shooting")
            rec["rk4_steps"] = int(sum(g.intervals) * g.method.substeps)
            rec["backend"] = g.numeric.backend
            par = g.par.pack(rows[0][0], rows[0][1], robot.params(), loads.vector())
            w = sols[0].w
            for name in ("residual", "residual_jacobian", "nodes"):
                f = getattr(g.numeric, name)
                t, _ = best_of(lambda: [f(w, par) for _ in range(50)], repeats)
                rec[f"{name}_us"] = t / 50 * 1e6
            ref = fine_tips(robot, rows, loads)
            tips = np.array([s.tip_position for s in sols])
            rec["casadi_tip_error_max"] = float(np.max(np.linalg.norm(tips - ref, axis=1)))
            sub = rows[:n_scipy]
            rec["scipy_rows"] = len(sub)
            t0 = time.perf_counter()
            cold = [scipy_solve(robot, loads, a, b) for a, b in sub]
            rec["scipy_cold_s"] = (time.perf_counter() - t0) / len(sub)
            t0, z = time.perf_counter(), None
            for a, b in sub:
                _, z_new, ok = scipy_solve(robot, loads, a, b, z)
                z = z_new if ok else z
            rec["scipy_warm_s"] = (time.perf_counter() - t0) / len(sub)
            rec["scipy_converged"] = int(sum(c[2] for c in cold))
            e = np.linalg.norm(np.array([c[0] for c in cold]) - ref[:len(sub)], axis=1)
            ok = np.array([c[2] for c in cold])
            rec["scipy_tip_error_max"] = float(np.max(e[ok & (e < 1e-4)], initial=0.0))
            rec["scipy_other_branch_or_failed"] = int(np.sum(~ok | (e >= 1e-4)))
            rec["ratio_warm"] = rec["scipy_warm_s"] / rec["casadi_warm_s"]
            rec["ratio_tip_warm"] = rec["scipy_warm_s"] / rec["casadi_tip_warm_s"]
            rec["ratio_cold"] = rec["scipy_cold_s"] / rec["casadi_cold_s"]
            print(f"  {n} tubes {label:8s}: casadi {1 / rec['casadi_tip_warm_s']:7.0f}/s tip warm, "
                  f"{1 / rec['casadi_warm_s']:7.0f}/s warm "
                  f"{1 / rec['casadi_cold_s']:6.0f}/s cold (VM {1 / rec['vm_warm_s']:5.0f}/s); "
                  f"scipy {1 / rec['scipy_cold_s']:5.1f}/s cold {1 / rec['scipy_warm_s']:5.1f}/s "
                  f"warm; ratio {rec['ratio_warm']:.0f}x warm {rec['ratio_cold']:.0f}x cold; "
                  f"errors {rec['casadi_tip_error_max']:.1e} / {rec['scipy_tip_error_max']:.1e} m",
                  flush=True)
            out.append(rec)
    os.environ["CTR_CASADI_COMPILE"] = "auto"
    return out


def bench_independent(tubes, n_rows, repeats):
    """Unrelated rows (random q, loaded), in-process, every family and the forward IPOPT
    problem compiled: `solve_tip` cold per row, `solve_tip` warm-started from the previous
    row (what ``ctr solve --batch`` does), and `solve_tips` (the rows of a family solved
    together, the Newton kernel mapped over them: ``Function.map`` on 1 thread and on every
    core)."""
    out = []
    for n in tubes:
        robot = make_robot(n)
        rows = random_rows(robot, n_rows, seed=11)
        A, B = np.array([a for a, _ in rows]), np.array([b for _, b in rows])
        compiled.reset()
        compile_for(robot, rows, LOADED)
        os.environ["CTR_CASADI_COMPILE"] = "never"
        cold = [solve_tip(robot, a, b, LOADED, raise_on_failure=False) for a, b in rows]
        nlp.compile_all()  # the forward IPOPT fallback some cold rows take
        rec = {"tubes": n, "rows": n_rows, "threads": cores()}
        t_c, cold = best_of(lambda: [solve_tip(robot, a, b, LOADED, raise_on_failure=False)
                                     for a, b in rows], repeats)
        t_w, _ = best_of(lambda: run_tip_path(robot, rows, LOADED), repeats)
        t_1, one = best_of(lambda: solve_tips(robot, A, B, LOADED, threads=1), repeats)
        t_m, mapped = best_of(lambda: solve_tips(robot, A, B, LOADED), repeats)
        os.environ["CTR_CASADI_COMPILE"] = "auto"
        rec.update(cold_s=t_c / n_rows, warm_previous_s=t_w / n_rows,
                   mapped_1_thread_s=t_1 / n_rows, mapped_s=t_m / n_rows)
        both = [(c, m) for c, m in zip(cold, mapped) if c.converged and m.converged]
        rec["converged_cold"] = int(sum(c.converged for c in cold))
        rec["converged_mapped"] = int(sum(m.converged for m in mapped))
        rec["max_difference_to_cold_m"] = float(max(
            np.linalg.norm(c.tip_position - m.tip_position) for c, m in both))
        rec["one_thread_equals_mapped"] = bool(all(
            np.linalg.norm(a.tip_position - b.tip_position) < 1e-12 for a, b in zip(one, mapped)))
        rec["fallback_rows"] = int(sum("mapped" not in m.solver.method for m in mapped))
        rec["speedup_vs_cold"] = t_c / t_m
        rec["speedup_threads"] = t_1 / t_m
        rec["speedup_vs_warm_previous"] = t_w / t_m
        print(f"  {n} tubes: cold {1e3 * rec['cold_s']:.2f} ms/row, warm from previous "
              f"{1e3 * rec['warm_previous_s']:.2f}, mapped 1 thread "
              f"{1e3 * rec['mapped_1_thread_s']:.2f}, mapped {rec['threads']} threads "
              f"{1e3 * rec['mapped_s']:.2f}; same tips as cold within "
              f"{rec['max_difference_to_cold_m']:.1e} m", flush=True)
        out.append(rec)
    return out


def bench_nodes(repeats):
    """Cost against the number of RK4 steps (three_tube, loaded, warm path)."""
    robot = make_robot(3)
    rows = path_rows(robot, 30)
    out = []
    for h in (1.6e-2, 8e-3, 5e-3, 4e-3, 2e-3, 1e-3):
        m = Shooting(max_step=h)
        compile_for(robot, rows, LOADED, m)
        run_path(robot, rows[:2], LOADED, m)
        t, sols = best_of(lambda: run_path(robot, rows, LOADED, m), repeats)
        g = graph_for(robot, rows[0][1], LOADED, "multi", m)
        par = g.par.pack(rows[0][0], rows[0][1], robot.params(), LOADED.vector())
        tj, _ = best_of(lambda: [g.numeric.residual_jacobian(sols[0].w, par)
                                 for _ in range(50)], repeats)
        tr, _ = best_of(lambda: [g.numeric.residual(sols[0].w, par) for _ in range(50)], repeats)
        rec = {"max_step": h, "rk4_steps": int(sum(g.intervals) * m.substeps),
               "solve_s": t / len(rows), "residual_us": tr / 50 * 1e6,
               "jacobian_us": tj / 50 * 1e6}
        print(f"  max_step {h:.0e}: {rec['rk4_steps']:4d} steps, residual {rec['residual_us']:6.1f}"
              f" us, Jacobian {rec['jacobian_us']:7.1f} us, warm solve "
              f"{1e3 * rec['solve_s']:.2f} ms", flush=True)
        out.append(rec)
    return out


def accuracy_robots():
    """2- and 3-tube robots of 0.1-0.4 m."""
    short = parse_robot('name = "short_pair"\n' + tube_toml("outer", 0.07, 0.04, 12.0, 1.8e-3, 1.4e-3)
                        + tube_toml("inner", 0.10, 0.06, 20.0, 1.2e-3, 0.9e-3))
    long3 = parse_robot('name = "long_triple"\n'
                        + tube_toml("outer", 0.20, 0.06, 4.0, 2.4e-3, 2.0e-3)
                        + tube_toml("middle", 0.30, 0.10, 8.0, 1.8e-3, 1.4e-3)
                        + tube_toml("inner", 0.40, 0.12, 12.0, 1.2e-3, 0.8e-3))
    return [short, load_robot("two_tube"), load_robot("three_tube"), long3]


ACCURACY_LOADS = {
    "unloaded": Loads(),
    "tip 0.5 N": Loads(tip_force=(0.5, 0.0, 0.0)),
    "tip 0.5 N + moment + 1 N/m": Loads(tip_force=(0.0, -0.35, 0.35), tip_moment=(0.01, 0, 0.005),
                                        distributed_force=(0.0, 1.0, 0.0)),
}


def bench_accuracy(n_q, with_collocation):
    """Tip errors against scipy at rtol 1e-11 over robots x loads x q; cost per solve."""
    halving = (3.2e-2, 1.6e-2, 8e-3, 4e-3, 2e-3)  # for the measured order
    steps = tuple(sorted(set(halving) | {Shooting().max_step}, reverse=True))  # + the default
    colloc = [(d, h) for d in (2, 3, 4) for h in (0.12, 0.06, 0.03)] if with_collocation else []
    cases = []
    for robot in accuracy_robots():
        for label, loads in ACCURACY_LOADS.items():
            for a, b in random_rows(robot, n_q, seed=7)[:n_q]:
                p, _, ok = scipy_solve(robot, loads, a, b, options=ACCURATE)
                if ok:
                    cases.append((robot, label, loads, a, b, p))
    print(f"  {len(cases)} reference solutions", flush=True)
    out = {"cases": len(cases), "shooting": [], "collocation": []}
    for h in steps:
        m = Shooting(max_step=h)
        errs, times, fails = [], [], 0
        for robot, label, loads, a, b, p in cases:
            compile_for(robot, [(a, b)], loads, m)
            s = solve(robot, a, b, loads, method=m, raise_on_failure=False)
            t, s2 = best_of(lambda: solve(robot, a + 0.01, b, loads, method=m, guess=s,
                                          raise_on_failure=False), 3)  # a nearby q
            if not s.converged:
                fails += 1
                continue
            errs.append(float(np.linalg.norm(s.tip_position - p)))
            times.append(t)
        rec = {"max_step": h, "max_error": max(errs), "median_error": float(np.median(errs)),
               "warm_solve_s": float(np.median(times)), "failures": fails,
               "per_robot": {}}
        for robot, label, *_ in cases:
            rec["per_robot"].setdefault(robot.name, [])
        for (robot, label, *_), e in zip(cases, errs):
            rec["per_robot"][robot.name].append(e)
        rec["per_robot"] = {k: max(v) for k, v in rec["per_robot"].items() if v}
        out["shooting"].append(rec)
        print(f"  Shooting(max_step={h:.0e}): max error {rec['max_error']:.2e} m, median "
              f"{rec['median_error']:.1e}, warm solve {1e3 * rec['warm_solve_s']:.2f} ms",
              flush=True)
    e = [r["max_error"] for r in out["shooting"] if r["max_step"] in halving]
    out["shooting_orders"] = [float(np.log2(e[i] / e[i + 1])) for i in range(len(e) - 1)]
    subset = cases[::max(1, len(cases) // 12)]
    for d, h in colloc:
        m = Collocation(max_interval=h, degree=d)
        errs, times = [], []
        for robot, label, loads, a, b, p in subset:
            s = solve(robot, a, b, loads, method=m, raise_on_failure=False)
            if not s.converged:
                continue
            t, _ = best_of(lambda: solve(robot, a + 0.01, b, loads, method=m, guess=s,
                                         raise_on_failure=False), 2)  # a nearby q
            errs.append(float(np.linalg.norm(s.tip_position - p)))
            times.append(t)
        if errs:
            out["collocation"].append({"degree": d, "max_interval": h, "max_error": max(errs),
                                       "median_error": float(np.median(errs)),
                                       "warm_solve_s": float(np.median(times)),
                                       "cases": len(errs)})
            print(f"  Collocation(degree={d}, max_interval={h}): max error {max(errs):.2e} m, "
                  f"warm solve {1e3 * np.median(times):.1f} ms", flush=True)
    orders = {}
    for d in sorted({c["degree"] for c in out["collocation"]}):
        e = [c["max_error"] for c in out["collocation"] if c["degree"] == d]
        orders[str(d)] = [float(np.log2(e[i] / e[i + 1])) for i in range(len(e) - 1)]
    out["collocation_orders"] = orders
    return out


def _fsync_cost(workdir: Path, rows: int) -> float:
    """Seconds per appended, flushed and fsync'ed line (what `ctr solve --batch` does per row)."""
    path = workdir / "fsync_probe.csv"
    with path.open("a") as fh:
        t = time.perf_counter()
        for _ in range(rows):
            fh.write("0.1,0.2,0.3,True,3,\n")
            fh.flush()
            os.fsync(fh.fileno())
        seconds = (time.perf_counter() - t) / rows
    path.unlink()
    return seconds


def bench_headline(rows_kind: str, n_rows: int, n_scipy: int, workdir: Path):
    # Byte-compile the package as a regular install does (an editable install writes no
    # .pyc, and PYTHONDONTWRITEBYTECODE may be set): the batch processes then read them.
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "ctr_casadi")],
                   check=True)
    robot = make_robot(3)
    rows = (random_rows if rows_kind == "random" else path_rows)(robot, n_rows)
    csv_in = workdir / f"batch_{rows_kind}.csv"
    with csv_in.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"alpha_{i}" for i in (1, 2, 3)] + [f"beta_{i}" for i in (1, 2, 3)])
        for a, b in rows:
            w.writerow([f"{v:.9f}" for v in (*a, *b)])
    cache = workdir / f"cache_{rows_kind}"
    shutil.rmtree(cache, ignore_errors=True)
    env = {**os.environ, "CTR_CASADI_CACHE": str(cache), "CTR_CASADI_COMPILE": "auto"}
    force = ",".join(str(v) for v in HEADLINE_FORCE)
    argv = [sys.executable, *CTR, "solve", "three_tube", "--batch", str(csv_in),
            "--out", str(workdir / f"out_{rows_kind}.csv"), f"--tip-force={force}"]
    runs = {}
    for label in ("cold", "warm", "warm2"):
        if label == "warm":  # finish what the cold run left: every family and its
            wait_for_background_compiles(cache)  # analyses compiled (the stability columns)
            os.environ["CTR_CASADI_CACHE"] = str(cache)
            runs["compiled_after_cold"] = compiled.compile_cache(wait=True, parts=("_analysis",))
            os.environ["CTR_CASADI_CACHE"] = str(TMP_CACHE)
        wall, rc, err, rss = run_process(argv, env, workdir)
        runs[label] = {"seconds": wall, "exit": rc, "per_solve_s": wall / n_rows,
                       "stderr": err.strip().splitlines()[-3:], "max_rss_kb": rss,
                       "compiled_in_run": sum("compiled" in ln for ln in err.splitlines())}
        print(f"  batch ({rows_kind}, {label}): {wall:.2f} s whole process, exit {rc}", flush=True)
    # The same rows as independent ones (`--independent`: cold, mapped over the rows).
    wait_for_background_compiles(cache)
    wall, rc, err, rss = run_process(
        argv[:-2] + [str(workdir / f"out_{rows_kind}_independent.csv"), argv[-1],
                     "--independent"], env, workdir)
    runs["warm_independent"] = {"seconds": wall, "exit": rc, "per_solve_s": wall / n_rows,
                                "stderr": err.strip().splitlines()[-3:], "max_rss_kb": rss}
    print(f"  batch ({rows_kind}, warm, --independent): {wall:.2f} s", flush=True)
    # The same warm batch writing to tmpfs: what the per-row fsync of the batch costs.
    shm = Path("/dev/shm")
    if shm.is_dir() and os.access(shm, os.W_OK):
        tmp_out = Path(tempfile.mkdtemp(prefix="ctr_bench_", dir=shm))
        wall, rc, err, rss = run_process(argv[:-3] + ["--out", str(tmp_out / "out.csv"),
                                                       argv[-1]], env, workdir)
        shutil.rmtree(tmp_out, ignore_errors=True)
        runs["warm_out_on_tmpfs"] = {"seconds": wall, "exit": rc, "per_solve_s": wall / n_rows}
        print(f"  batch ({rows_kind}, warm, --out on tmpfs): {wall:.2f} s", flush=True)
    runs["fsync_per_row_s"] = _fsync_cost(workdir, n_rows)
    # The interpreter and imports alone (what no solver can go below).
    t, _ = best_of(lambda: subprocess.run([sys.executable, "-c", "import ctr_casadi.cli.main"],
                                          env=env, check=True), 3)
    runs["python_startup_and_imports_s"] = t
    # Results against a high-accuracy solution.
    with (workdir / f"out_{rows_kind}.csv").open() as fh:
        got = list(csv.DictReader(fh))
    tips = np.array([[float(r[c]) if r[c] else np.nan for c in "xyz"] for r in got])
    loads = Loads(tip_force=HEADLINE_FORCE)
    os.environ["CTR_CASADI_CACHE"] = str(cache)
    compiled.reset()
    # High-accuracy tips of the same equilibria (random rows can have several): the batch
    # re-run in this process (the same algorithm: the same equilibria), each row refined by
    # RK4 with a step 8x smaller than the default, started from it.
    sols = run_tip_path(robot, rows, loads)
    rerun = float(np.nanmax(np.linalg.norm(tips - [s.tip_position for s in sols], axis=1)))
    fine = Shooting(max_step=1e-3)
    compile_for(robot, rows, loads, fine)
    refined = [solve(robot, a, b, loads, method=fine, guess=s, raise_on_failure=False)
               for (a, b), s in zip(rows, sols)]
    ref = np.array([r.tip_position if r.converged else np.full(3, np.nan) for r in refined])
    err = np.linalg.norm(tips - ref, axis=1)
    # The scipy baseline on the same rows, in this process.
    sub = rows[:n_scipy]
    t0 = time.perf_counter()
    res = [scipy_solve(robot, loads, a, b) for a, b in sub]
    scipy_cold = (time.perf_counter() - t0) / len(sub)
    t0, z = time.perf_counter(), None
    for a, b in sub[:max(10, n_scipy // 4)]:
        _, z_new, ok = scipy_solve(robot, loads, a, b, z)
        z = z_new if ok else z
    scipy_warm = (time.perf_counter() - t0) / max(10, n_scipy // 4)
    scipy_err = np.linalg.norm(np.array([r[0] for r in res]) - ref[:len(sub)], axis=1)
    same = np.array([r[2] for r in res]) & (scipy_err < 1e-4)
    out = {"rows": n_rows, "kind": rows_kind, "tip_force": HEADLINE_FORCE, "runs": runs,
           "families": len(list(cache.glob("*.json"))),
           "scipy_rows": len(sub), "scipy_cold_per_solve_s": scipy_cold,
           "scipy_warm_per_solve_s": scipy_warm, "scipy_converged": int(sum(r[2] for r in res)),
           "tip_error_max": float(np.nanmax(err)), "tip_error_median": float(np.nanmedian(err)),
           "rerun_in_process_max_difference": rerun,
           "not_refined": int(sum(not r.converged for r in refined)),
           "rows_converged": int(sum(r["converged"] == "True" for r in got)),
           "scipy_tip_error_max": float(np.max(scipy_err[same], initial=0.0)),
           "scipy_other_branch_or_failed": int(np.sum(~same))}
    for label in ("cold", "warm", "warm2", "warm_independent"):
        out[f"ratio_{label}"] = scipy_cold / runs[label]["per_solve_s"]
    print(f"  scipy {scipy_cold:.3f} s/solve cold, {scipy_warm:.3f} warm; ratio (scipy cold per "
          f"solve / ctr per solve, whole process): cold {out['ratio_cold']:.1f}x, warm "
          f"{out['ratio_warm']:.1f}x; tip error max {out['tip_error_max']:.2e} m", flush=True)
    os.environ["CTR_CASADI_CACHE"] = str(TMP_CACHE)
    compiled.reset()
    return out


def bench_memory():
    robot = make_robot(3)
    rows = path_rows(robot, 100)
    compile_for(robot, rows, LOADED)
    run_path(robot, rows[:3], LOADED)
    tracemalloc.start()
    run_path(robot, rows, LOADED)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"tracemalloc_peak_kb_100_warm_solves": peak / 1024,
            "process_max_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}


# ----------------------------------------------------------------------------- reports

def write_markdown(res, path: Path):
    L = ["# Forward-solve benchmarks (`scripts/bench_fk.py`)\n",
         machine_text(res["machine"], res["load_average_end"])
         + f" Run took {res['seconds']:.0f} s. The scipy baseline is the test suite's "
         "independent solver (`tests/reference.py`: DOP853 per smooth segment and "
         "`scipy.optimize.root`) at rtol 1e-8, tips only.\n"]
    if "headline" in res:
        L.append("## Headline: 200-row `ctr solve --batch`, loaded 3-tube robot, whole process\n")
        L.append("*ratio*: scipy per solve (cold, no initial guess; the baseline's own figure) "
                 "over `ctr solve --batch` per solve, the whole process (interpreter start-up, "
                 "imports, robot file, graph loading or making, compilation where it happens, "
                 "every row's solve and write) divided by the rows; *vs warm scipy*: against "
                 "scipy warm-started from the previous row. *cold cache*: an empty cache (the "
                 "families are made and run on the CasADi VM; the process compiles them in the "
                 "background for the next run); *warm cache*: the compiled families on disk; "
                 "`--independent`: every row cold, the rows of a family solved together "
                 "(below). "
                 "Target of issue 6: 300x.\n")
        L.append("| rows | run | whole process (s) | per solve (ms) | scipy per solve (ms) | ratio "
                 "| vs warm scipy |")
        L.append("|---|---|---:|---:|---:|---:|---:|")
        for h in res["headline"]:
            for label in ("cold", "warm", "warm2", "warm_independent"):
                r = h["runs"][label]
                run = "warm cache, `--independent`" if label == "warm_independent" else \
                    f"{label} cache"
                L.append(f"| {h['kind']} | {run} | {r['seconds']:.2f} | "
                         f"{1e3 * r['per_solve_s']:.2f} | {1e3 * h['scipy_cold_per_solve_s']:.0f} | "
                         f"{h[f'ratio_{label}']:.0f}x | "
                         f"{h['scipy_warm_per_solve_s'] / r['per_solve_s']:.0f}x |")
        L.append("")
        for h in res["headline"]:
            L.append(f"- {h['kind']} rows: {h['rows_converged']}/{h['rows']} converged, "
                     f"{h['families']} families; tips within {h['tip_error_max']:.1e} m of the "
                     f"high-accuracy solution of the same equilibrium (RK4 at 1e-3 m started "
                     f"from each row, {h['not_refined']} rows where that did not converge; "
                     f"median {h['tip_error_median']:.1e}); scipy "
                     f"baseline {h['scipy_converged']}/{h['scipy_rows']} converged "
                     f"({h['scipy_other_branch_or_failed']} failed or on another equilibrium), "
                     f"tips within {h['scipy_tip_error_max']:.1e} m; scipy warm-started "
                     f"{1e3 * h['scipy_warm_per_solve_s']:.0f} ms/solve; Python start-up and "
                     f"imports alone {h['runs']['python_startup_and_imports_s']:.2f} s; "
                     f"fsync per output row {1e3 * h['runs']['fsync_per_row_s']:.2f} ms"
                     + (f" (warm batch with --out on tmpfs: "
                        f"{h['runs']['warm_out_on_tmpfs']['seconds']:.2f} s)"
                        if "warm_out_on_tmpfs" in h["runs"] else "")
                     + f"; peak RSS {(h['runs']['cold']['max_rss_kb'] or 0) / 1024:.0f} MB "
                     "(cold run, including the compiler).")
        for h in res["headline"]:
            start = h["runs"]["python_startup_and_imports_s"]
            best = min(h["runs"][k]["seconds"] for k in ("warm", "warm2"))
            L.append(f"- {h['kind']} rows, the bound: start-up and imports alone are "
                     f"{start:.2f} s, {1e3 * start / h['rows']:.2f} ms per row, so no {h['rows']}-row "
                     f"process can beat this scipy baseline by more than "
                     f"{h['scipy_cold_per_solve_s'] * h['rows'] / start:.0f}x here; the rows "
                     f"themselves took {best - start:.2f} s "
                     f"({1e3 * (best - start) / h['rows']:.2f} ms per row, family loading included).")
        L.append("")
    L.append("## Forward solves per second (in-process, compiled cache; smooth path rows)\n")
    L.append("*tip warm*: `solve_tip` (the tip only; what `ctr solve --batch` runs: one call of "
             "the compiled quasi-Newton kernel per row), each row starting from the previous "
             "row's solution; *warm*: `solve` (the whole shape) likewise; *cold*: `solve` with no "
             "initial guess (the solver's own start; its fallbacks, cold-start retry, load "
             "continuation and IPOPT, included). Ratios: scipy warm-started against ctr warm, "
             "scipy cold against ctr cold. scipy runs on the first rows. Errors: max tip "
             "distance from RK4 with an 8x smaller step (scipy: over rows where it found the "
             "same equilibrium).\n")
    L.append("| tubes | loads | RK4 steps | ctr tip warm /s | ctr warm /s | ctr cold /s | VM warm /s "
             "| scipy cold /s | scipy warm /s | ratio tip warm | ratio warm | ratio cold "
             "| fallbacks warm/cold | ctr tip err (m) | scipy tip err (m) | scipy other/failed "
             "| build (s) |")
    L.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in res["throughput"]:
        L.append(f"| {r['tubes']} | {r['loads']} | {r['rk4_steps']} | "
                 f"{1 / r['casadi_tip_warm_s']:.0f} | {1 / r['casadi_warm_s']:.0f} | "
                 f"{1 / r['casadi_cold_s']:.0f} | {1 / r['vm_warm_s']:.0f} | "
                 f"{1 / r['scipy_cold_s']:.2f} | {1 / r['scipy_warm_s']:.2f} | "
                 f"{r['ratio_tip_warm']:.0f}x | {r['ratio_warm']:.0f}x | {r['ratio_cold']:.0f}x | "
                 f"{r['fallbacks_warm']}/{r['fallbacks_cold']} of {r['rows']} | "
                 f"{r['casadi_tip_error_max']:.1e} | {r['scipy_tip_error_max']:.1e} | "
                 f"{r['scipy_other_branch_or_failed']}/{r['scipy_rows']} | {r['build_s']:.1f} |")
    L.append("\nPer call (compiled): " + "; ".join(
        f"{r['tubes']} tubes {r['loads']}: residual {r['residual_us']:.0f} us, Jacobian "
        f"{r['residual_jacobian_us']:.0f} us, nodes {r['nodes_us']:.0f} us"
        for r in res["throughput"] if r["loads"] == "loaded") + ".\n")
    if "independent" in res:
        L.append("## Unrelated rows: the model mapped over the rows (`solve_tips`, "
                 "`ctr solve --batch --independent`)\n")
        L.append("Random q, loaded, in-process, every family and the forward IPOPT problem "
                 "compiled. *cold*: `solve_tip` per row with no guess; *warm from previous*: "
                 "`solve_tip` from the previous row's solution (the default batch); *mapped*: "
                 "`solve_tips`, the rows of each family solved together by one call of the "
                 "family's compiled Newton kernel mapped over them (`Function.map`, on one "
                 "thread or on every core), which follows each row's cold `solve_tip` step for "
                 "step (*same tips*); the rows it leaves go on to continuation (mapped too) "
                 "and IPOPT (one by one).\n")
        L.append("| tubes | rows | cold (ms/row) | warm from previous | mapped, 1 thread | "
                 "mapped, threads | threads | vs cold | vs 1 thread | vs warm from previous "
                 "| same tips as cold (m) | rows by the sequential fallback |")
        L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for r in res["independent"]:
            L.append(f"| {r['tubes']} | {r['rows']} | {1e3 * r['cold_s']:.2f} | "
                     f"{1e3 * r['warm_previous_s']:.2f} | {1e3 * r['mapped_1_thread_s']:.2f} | "
                     f"{1e3 * r['mapped_s']:.2f} | {r['threads']} | {r['speedup_vs_cold']:.2f}x | "
                     f"{r['speedup_threads']:.2f}x | {r['speedup_vs_warm_previous']:.2f}x | "
                     f"{r['max_difference_to_cold_m']:.0e} | {r['fallback_rows']} |")
        L.append("")
    if "nodes" in res:
        L.append("## Cost against discretisation nodes (3 tubes, loaded, warm)\n")
        L.append("| max_step (m) | RK4 steps | residual (us) | Jacobian (us) | warm solve (ms) |")
        L.append("|---:|---:|---:|---:|---:|")
        for r in res["nodes"]:
            L.append(f"| {r['max_step']:.0e} | {r['rk4_steps']} | {r['residual_us']:.0f} | "
                     f"{r['jacobian_us']:.0f} | {1e3 * r['solve_s']:.2f} |")
    if "accuracy" in res:
        a = res["accuracy"]
        L.append(f"\n## Accuracy per cost ({a['cases']} cases: 4 robots of 0.1-0.4 m x 3 loads "
                 "x random q, against scipy DOP853 rtol 1e-11)\n")
        L.append("| method | max tip error (m) | median (m) | solve from a nearby q (ms) |")
        L.append("|---|---:|---:|---:|")
        for r in a["shooting"]:
            default = " (the default)" if r["max_step"] == Shooting().max_step else ""
            L.append(f"| Shooting(max_step={r['max_step']:.0e}){default} | {r['max_error']:.1e} | "
                     f"{r['median_error']:.1e} | {1e3 * r['warm_solve_s']:.2f} |")
        for r in a["collocation"]:
            L.append(f"| Collocation(max_interval={r['max_interval']}, degree={r['degree']}) | "
                     f"{r['max_error']:.1e} | {r['median_error']:.1e} | "
                     f"{1e3 * r['warm_solve_s']:.1f} |")
        L.append("\nMeasured orders (max error, halving the step): shooting "
                 + ", ".join(f"{o:.2f}" for o in a["shooting_orders"]) + "; collocation "
                 + "; ".join(f"degree {d}: " + ", ".join(f"{o:.2f}" for o in v)
                             for d, v in a["collocation_orders"].items()) + ".\n")
    if "memory" in res:
        mem = res["memory"]
        L.append(f"## Memory\n\ntracemalloc peak over 100 warm solves: "
                 f"{mem['tracemalloc_peak_kb_100_warm_solves']:.0f} KB; benchmark process max "
                 f"RSS {mem['process_max_rss_kb'] / 1024:.0f} MB.\n")
    path.write_text("\n".join(L) + "\n")


def write_figure(res, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    tp = res["throughput"]
    for label, marker in (("loaded", "o"), ("unloaded", "s")):
        rs = [r for r in tp if r["loads"] == label]
        n = [r["tubes"] for r in rs]
        ax[0, 0].semilogy(n, [1 / r["casadi_warm_s"] for r in rs], marker + "-",
                          label=f"ctr warm ({label})")
        ax[0, 0].semilogy(n, [1 / r["casadi_cold_s"] for r in rs], marker + "--",
                          label=f"ctr cold ({label})")
        ax[0, 0].semilogy(n, [1 / r["scipy_cold_s"] for r in rs], marker + ":",
                          label=f"scipy cold ({label})")
    ax[0, 0].set(xlabel="tubes", ylabel="forward solves per second", title="Throughput")
    ax[0, 0].legend(fontsize=7)
    if "nodes" in res:
        nd = res["nodes"]
        ax[0, 1].loglog([r["rk4_steps"] for r in nd], [r["jacobian_us"] for r in nd], "o-",
                        label="Jacobian")
        ax[0, 1].loglog([r["rk4_steps"] for r in nd], [r["residual_us"] for r in nd], "s-",
                        label="residual")
        ax[0, 1].loglog([r["rk4_steps"] for r in nd], [1e6 * r["solve_s"] for r in nd], "^-",
                        label="warm solve")
        ax[0, 1].set(xlabel="RK4 steps", ylabel="us", title="Cost against nodes (3 tubes)")
        ax[0, 1].legend(fontsize=8)
    if "accuracy" in res:
        a = res["accuracy"]
        ax[1, 0].loglog([1e6 * r["warm_solve_s"] for r in a["shooting"]],
                        [r["max_error"] for r in a["shooting"]], "o-", label="Shooting (RK4)")
        for d in sorted({c["degree"] for c in a["collocation"]}):
            cs = [c for c in a["collocation"] if c["degree"] == d]
            ax[1, 0].loglog([1e6 * c["warm_solve_s"] for c in cs], [c["max_error"] for c in cs],
                            "s--", label=f"Collocation degree {d}")
        ax[1, 0].axhline(1e-6, color="k", lw=0.8)
        ax[1, 0].set(xlabel="warm solve (us)", ylabel="max tip error (m)",
                     title="Accuracy per cost")
        ax[1, 0].legend(fontsize=8)
    if "headline" in res:
        labels, vals = [], []
        for h in res["headline"]:
            for k in ("cold", "warm"):
                labels.append(f"{h['kind']}\n{k}")
                vals.append(h["runs"][k]["seconds"])
            labels.append(f"{h['kind']}\nscipy")
            vals.append(h["scipy_cold_per_solve_s"] * h["rows"])
        ax[1, 1].bar(range(len(vals)), vals)
        ax[1, 1].set_xticks(range(len(vals)), labels, fontsize=7)
        ax[1, 1].set_yscale("log")
        ax[1, 1].set(ylabel="seconds for 200 rows", title="ctr solve --batch, whole process")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(ROOT / "runs" / "bench_fk"),
                   help="output folder (default runs/bench_fk, ignored by git; --out results/bench regenerates the committed results)")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run of under a minute (after its first run, which compiles "
                        "into the user's cache): throughput of 2 tubes only")
    p.add_argument("--tubes", default=None, help="tube counts (default 2,3,4,6; --quick: 2)")
    p.add_argument("--rows", type=int, default=200, help="rows of the headline batch")
    p.add_argument("--skip-accuracy", action="store_true")
    p.add_argument("--skip-headline", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {"machine": machine()}
    q = args.quick
    tubes = [int(v) for v in (args.tubes or ("2" if q else "2,3,4,6")).split(",")]
    work = Path(tempfile.mkdtemp(prefix="ctr_bench_"))
    try:
        if not (args.skip_headline or q):
            print("headline batch", flush=True)
            res["headline"] = [bench_headline(kind, args.rows, args.rows, work)
                               for kind in ("random", "path")]
        print("throughput", flush=True)
        res["throughput"] = bench_throughput(tubes, 20 if q else 60, 3 if q else 10,
                                             1 if q else 3)
        if not q:
            print("independent rows", flush=True)
            # (not 6 tubes: compiling their IPOPT fallback problems takes minutes each)
            res["independent"] = bench_independent([n for n in tubes if n <= 4], 200, 3)
            print("cost against nodes", flush=True)
            res["nodes"] = bench_nodes(3)
        if not (args.skip_accuracy or q):
            print("accuracy", flush=True)
            res["accuracy"] = bench_accuracy(3, with_collocation=True)
        if not q:
            res["memory"] = bench_memory()
    finally:
        shutil.rmtree(work, ignore_errors=True)
        compiled.wait_for_compilations()
        shutil.rmtree(TMP_CACHE, ignore_errors=True)
    res["load_average_end"] = os.getloadavg()
    res["seconds"] = time.perf_counter() - t0
    write_results(out, "fk", res, write_markdown, write_figure, res["seconds"])


if __name__ == "__main__":
    main()
