"""ctr_casadi against the fastest open peer, side by side in one run: the C++ solver of
TIMClab-CAMI/Modeling-and-Control-of-Concentric-Tube-Continuum-Robots.

    python scripts/bench_peers.py TIMCLAB_TREE [--reps 3] [--out results/bench]

TIMCLAB_TREE is the peer's source tree (``git archive HEAD`` of its public repository, commit
dd452c4; not vendored here). The script builds the peer's unmodified library sources with
the driver in ``scripts/peers/timclab/`` (one executable per number of RK4 steps per segment,
the compile-time constant ``CTR_CONST::nIntPoints``), then, on the same robot
(``robot.toml`` = ``timclab_params.csv``) and the same 200-row loaded path, each row
warm-started from the previous one:

1. the reference tips (ctr_casadi, RK4 at 2.5e-4 m, checked at 5e-4 m);
2. in-process time per warm tip solve of both (ours: a `solve_tip` loop, the folded
   `solve_tips(path=True)` and the path library of ``ctr compile-path`` in one C call),
   their settings interleaved, ``--reps`` repetitions; the ratio peer / ours interpolated
   log-log at matched max tip error (1 um, 0.1 um, 10 um);
3. the Jacobian: its cost over a solve, and the peer's finite-difference error against
   ctr_casadi's exact (IFT) Jacobian;
4. whole processes: ``ctr solve --batch`` (warm cache; tips, tangents and the stability test
   per row) and ctr_casadi's path executable (``ctr compile-path``: the Newton kernel in C,
   no Python at run time; one per setting of 2.) against the peer's executable on the same
   file, interpolated to our batch's accuracy and to matched errors.

The path's insertions sit on the peer's 10-um grid (it floors every segment length to a
multiple of 1e-5 m; ``path_rows``). Writes peers.json, peers.md and peers.png to ``--out``
(default runs/bench_peers, ignored by git). About 10 minutes, builds included.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ctr_casadi import (Loads, RobotWarning, Shooting, configure, load_robot,  # noqa: E402
                        solve_tip, solve_tips)
from ctr_casadi.analysis.sensitivity import jacobian_and_compliance  # noqa: E402
from ctr_casadi.io.benchmark import (CTR, machine, machine_text, run_process,  # noqa: E402
                                     wait_for_background_compiles, write_results)
from ctr_casadi.tasks.path_executable import PathSolver, build_path_executable  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PEER = Path(__file__).resolve().parent / "peers" / "timclab"
ROBOT, PARAMS, DRIVER = PEER / "robot.toml", PEER / "timclab_params.csv", PEER / "timclab_driver.cpp"
#: ctr_casadi settings: (label, RK4 steps of at most max_step, substeps per interval)
OURS = [("1 step/seg", Shooting(max_step=0.06, substeps=1)), ("h=0.03", Shooting(max_step=0.03)),
        ("h=0.0125", Shooting(max_step=0.0125)), ("h=0.005 (default)", Shooting())]
#: How our rows are solved: a loop of warm-started `solve_tip` calls, `solve_tips` with
#: ``path=True`` (the same equilibria; the Newton kernel folded over the rows), or the path
#: library of `ctr compile-path` in this process (`PathSolver`: every row in one C call).
MODES = ("loop", "fold", "compiled")
LIBRARIES: dict = {}  # Shooting -> its PathSolver (built once, on the path's event order)
#: the peer's nIntPoints (RK4 steps per segment = nIntPoints - 1)
PEER_POINTS = (2, 3, 4, 6, 11)
REFERENCE, CHECK = Shooting(max_step=2.5e-4), Shooting(max_step=5e-4)
TARGETS = (1e-6, 1e-7, 1e-5)
NUMPY = "python -c 'import numpy'"
LIBRARY = ("CtrModel", "ComputeIvpJacobianMatrices", "segmenting", "solveIVP", "bcError",
           "odeCtr", "odeIntCtrRK4", "loadParameters")


def build(tree: Path, out: Path, points: int) -> Path:
    """The peer's library (nIntPoints set on a copy of its src/) + the driver, -O3."""
    exe = out / f"timclab_np{points}"
    if exe.exists() and exe.stat().st_mtime > DRIVER.stat().st_mtime:
        return exe
    src = out / f"src_np{points}"
    shutil.rmtree(src, ignore_errors=True)
    shutil.copytree(tree / "src", src)
    header = src / "ctrConstants.h"
    text = header.read_text()
    old = "constexpr int nIntPoints = 2; "
    if old not in text:
        raise SystemExit(f"{header}: no '{old}' (not the peer at commit dd452c4?)")
    header.write_text(text.replace(old, f"constexpr int nIntPoints = {points}; "))
    cmd = [os.environ.get("CXX", "g++"), "-O3", "-march=native", "-std=c++17", "-DEIGEN_NO_DEBUG",
           "-fopenmp", "-isystem", str(tree / "Library" / "eigen-3.4.0"), f"-I{src}",
           *(str(src / f"{f}.cpp") for f in LIBRARY), str(DRIVER), "-o", str(exe)]
    print(f"  building {exe.name}", flush=True)
    subprocess.run(cmd, check=True)
    return exe


def path_rows(count: int = 200) -> list[list[float]]:
    """``count`` smooth, periodic actuations with a 0-0.5 N tip force (alpha_1..3,
    beta_1..3 outermost first, F). The insertions lie on a 10-um grid plus 2-5e-11 m per
    tube, so that the peer's flooring of segment lengths loses at most 1e-11 m each; the
    transition points keep one order on the whole path."""
    length = {"out": 0.199, "mid": 0.3305, "in": 0.463}
    offset = {"out": 2e-11, "mid": 4e-11, "in": 5e-11}
    rows = []
    for k in range(count):
        t = k / count
        d_out = 0.043 + 0.005 * np.sin(2 * np.pi * t)
        d_mid = d_out + 0.030 + 0.004 * np.sin(4 * np.pi * t + 1.0)
        d_in = d_mid + 0.030 + 0.004 * np.sin(4 * np.pi * t + 2.0)
        beta = [round((d - length[n]) / 1e-5) * 1e-5 + offset[n]
                for n, d in (("out", d_out), ("mid", d_mid), ("in", d_in))]
        alpha = [0.6 * np.sin(2 * np.pi * t + 0.3), 1.0 + 0.8 * np.sin(2 * np.pi * t + 1.5),
                 -0.5 + 1.2 * np.sin(2 * np.pi * t + 2.7)]
        direction = np.array([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t), -0.3])
        force = 0.25 * (1 - np.cos(4 * np.pi * t)) * direction / np.linalg.norm(direction)
        rows.append([*alpha, *beta, *force])
    return rows


def write_path(rows, path: Path):
    header = "alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3,tip_force_x,tip_force_y,tip_force_z"
    path.write_text(header + "\n" + "".join(",".join(repr(float(v)) for v in r) + "\n" for r in rows))


def ours(robot, q, method, guess, mode="loop"):
    """One warm pass over the rows ``q = (alpha, beta, loads)`` (`MODES`): (seconds, tips,
    last solution)."""
    if mode == "compiled":
        if method not in LIBRARIES:
            LIBRARIES[method] = PathSolver(build_path_executable(
                robot, q[1][0], Path(tempfile.mkdtemp()) / "path.so", method=method))
        forces = np.array([lo.tip_force for lo in q[2]])
        t = time.perf_counter()
        out = LIBRARIES[method].solve(q[0], q[1], forces)
        dt = time.perf_counter() - t
        assert out.converged.all()
        return dt, out.tip_position, guess
    t = time.perf_counter()
    if mode == "fold":
        sols = solve_tips(robot, *q, method=method, path=True, guess=guess)
    else:
        sols = []
        for a, b, lo in zip(*q):
            guess = solve_tip(robot, a, b, lo, method=method, guess=guess)
            sols.append(guess)
    dt = time.perf_counter() - t
    assert all(s.converged for s in sols)
    return dt, np.array([s.tip_position for s in sols]), sols[-1]


def peer(exe: Path, path: Path, work: Path, jacobian=False):
    """One timed in-process pass of the peer's executable (one untimed pass first)."""
    out = work / f"{exe.name}{'_J' if jacobian else ''}.csv"
    cmd = [str(exe), str(PARAMS), str(path), str(out), "--warmup", "1", "--passes", "1", "--quiet"]
    res = subprocess.run(cmd + (["--jacobian"] if jacobian else []), capture_output=True,
                         text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if res.returncode not in (0, 1):
        raise RuntimeError(res.stderr)
    data = list(csv.DictReader(out.open()))
    tips = np.array([[float(r[c]) for c in "xyz"] for r in data])
    J = np.array([[float(r[f"J{d}{c}"]) for d in range(3) for c in range(6)] for r in data]
                 ).reshape(-1, 3, 6) if jacobian else None
    return json.loads(res.stdout.strip().splitlines()[-1])["pass_seconds"][0], tips, J


def error(tips, ref) -> float:
    return float(np.linalg.norm(tips - ref, axis=1).max())


def at_error(points, target):
    """Time at max error ``target``, log-log between the measured (error, time) points;
    the coarsest point's time when ``target`` is coarser than every point; None when finer."""
    pts = sorted(points)
    if target >= pts[-1][0]:
        return pts[-1][1]
    for (e0, t0), (e1, t1) in zip(pts, pts[1:]):
        if e0 <= target <= e1:
            w = np.log(target / e0) / np.log(e1 / e0)
            return float(np.exp(np.log(t0) + w * np.log(t1 / t0)))
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tree", type=Path, help="the peer's source tree (git archive of its repository)")
    ap.add_argument("--build", type=Path, default=ROOT / "runs" / "bench_peers" / "build",
                    help="where the peer's executables are built (reused when newer than the driver)")
    ap.add_argument("--reps", type=int, default=3, help="interleaved repetitions of the timings")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_peers",
                    help="output folder (--out results/bench regenerates the committed results)")
    args = ap.parse_args(argv)
    if not (args.tree / "src" / "ctrConstants.h").exists():
        ap.error(f"tree: {args.tree} is not the peer's source tree (no src/ctrConstants.h)")
    args.build.mkdir(parents=True, exist_ok=True)
    print("building the peer:", ", ".join(f"{n - 1} step/seg" for n in PEER_POINTS), flush=True)
    with ThreadPoolExecutor(2) as pool:
        exes = dict(zip(PEER_POINTS, pool.map(lambda n: build(args.tree, args.build, n), PEER_POINTS)))
    work = Path(tempfile.mkdtemp(prefix="ctr_bench_peers_"))
    cache = work / "cache"
    os.environ["CTR_CASADI_CACHE"] = str(cache)
    configure(compile="always")  # compile the families before they are timed
    warnings.simplefilter("ignore", RobotWarning)
    robot, rows = load_robot(ROBOT), path_rows()
    path = work / "path.csv"
    write_path(rows, path)
    q = (np.array([r[:3] for r in rows]), np.array([r[3:6] for r in rows]),
         [Loads(tip_force=tuple(r[6:])) for r in rows])
    res = {"machine": machine()}

    _, ref, last = ours(robot, q, REFERENCE, None)
    _, ref, last = ours(robot, q, REFERENCE, last)
    res["reference_vs_5e-4"] = error(ours(robot, q, CHECK, last)[1], ref)
    print(f"reference against max_step 5e-4: {res['reference_vs_5e-4']:.1e} m", flush=True)

    state, times, err, settings = {}, {}, {}, []
    for name, method in OURS:  # compile, then one warm pass for the accuracy
        for mode in MODES:
            label = f"ctr {mode} {name}"
            _, tips, state[label] = ours(robot, q, method, ours(robot, q, method, None)[2], mode)
            err[label] = error(tips, ref)
            settings.append((label, (method, mode)))
    settings += [(f"TIMClab {n - 1} step/seg", n) for n in PEER_POINTS]
    for rep in range(args.reps):
        for label, what in (settings if rep % 2 == 0 else settings[::-1]):
            if label.startswith("ctr"):
                method, mode = what
                _, _, state[label] = ours(robot, q, method, state[label], mode)  # untimed pass
                dt, _, state[label] = ours(robot, q, method, state[label], mode)
            else:
                dt, tips, _ = peer(exes[what], path, work)
                err[label] = error(tips, ref)
            times.setdefault(label, []).append(1e3 * dt / len(rows))
        print(f"repetition {rep + 1} of {args.reps}", flush=True)
    table = [{"setting": label, "max_error_m": err[label], "ms_per_solve": float(np.median(times[label])),
              "ms_all": times[label]} for label, _ in settings]
    res["in_process"] = table
    res["matched"] = {}
    for target in TARGETS:
        def curve(prefix):
            return [(t["max_error_m"], t["ms_per_solve"]) for t in table if t["setting"].startswith(prefix)]
        p = at_error(curve("TIM"), target)
        entry = res["matched"][f"{target:g}"] = {"peer_ms": p}
        for mode in MODES:
            c = at_error(curve(f"ctr {mode}"), target)
            entry.update({f"ours_{mode}_ms": c, f"ratio_{mode}": p / c if c and p else None})

    res["jacobian"] = jacobian(robot, q, path, work, exes, args.reps)
    res["process"] = processes(robot, rows, path, work, cache, exes, ref, args.reps)
    res["load_end"] = os.getloadavg()
    shutil.rmtree(work, ignore_errors=True)
    write_results(args.out, "peers", res, write_markdown, write_figure)
    return 0


def jacobian(robot, q, path, work, exes, reps):
    """Cost of the Jacobian over a solve, ours (exact, IFT) and the peer's (finite
    differences), and the peer's position rows against ours (at our default resolution,
    whose tips are within a few nm: far below a finite difference's error)."""
    rows = len(q[0])
    sol = state = ours(robot, q, Shooting(), None)[2]
    jacobian_and_compliance(sol)  # (compiles the analysis part first)
    solve_ms, both_ms = [], []
    for _ in range(reps):
        dt, _, state = ours(robot, q, Shooting(), state)
        solve_ms.append(1e3 * dt / rows)
        exact = []
        t = time.perf_counter()
        for a, b, lo in zip(*q):
            sol = solve_tip(robot, a, b, lo, guess=sol)
            exact.append(jacobian_and_compliance(sol)["jacobian"][:3])
        both_ms.append(1e3 * (time.perf_counter() - t) / rows)
    exact = np.array(exact)
    scale = np.abs(exact).max(axis=(1, 2))
    out = {}
    out["ctr loop h=0.005 (default)"] = {"solve_ms": float(np.median(solve_ms)),
                                    "solve_and_jacobian_ms": float(np.median(both_ms))}
    for n in (2, 6):
        solve_ms = [1e3 * peer(exes[n], path, work)[0] / rows for _ in range(reps)]
        runs = [peer(exes[n], path, work, jacobian=True) for _ in range(reps)]
        rel = np.abs(runs[-1][2] - exact).max(axis=(1, 2)) / scale
        out[f"TIMClab {n - 1} step/seg"] = {
            "solve_ms": float(np.median(solve_ms)),
            "solve_and_jacobian_ms": float(np.median([1e3 * r[0] / rows for r in runs])),
            "jacobian_relative_error_max": float(rel.max()),
            "jacobian_relative_error_median": float(np.median(rel))}
    return out


def processes(robot, rows, path, work, cache, exes, ref, reps):
    """Whole processes on the same 200-row file: the best of ``reps`` each."""
    env = {k: v for k, v in os.environ.items() if k != "CTR_CASADI_COMPILE"}
    env.update(CTR_CASADI_CACHE=str(cache), OMP_NUM_THREADS="1")
    out_csv = work / "ours.csv"
    ctr = [sys.executable, *CTR, "solve", str(ROBOT), "--batch", str(path), "--out", str(out_csv)]
    for _ in range(2):  # warm the cache as a user's second run would
        run_process(ctr, env, work)
        wait_for_background_compiles(cache)
    runs = {"ctr solve --batch": ctr, "ctr solve --batch --no-stability": ctr + ["--no-stability"],
            NUMPY: [sys.executable, "-c", "import numpy"]}
    compiled = {}  # our path executables, one per setting
    no_rows = work / "no_rows.csv"  # (the header only: start-up and I/O, no row)
    no_rows.write_text(path.read_text().splitlines()[0] + "\n")
    for name, method in OURS:
        exe = build_path_executable(robot, rows[0][3:6], work / f"path_{len(compiled)}",
                                    method=method)
        compiled[name] = work / f"e{len(compiled)}.csv"
        runs[f"ctr path executable {name}"] = [str(exe), str(path), str(compiled[name])]
        runs[f"ctr path executable {name}, no rows"] = [str(exe), str(no_rows),
                                                        str(work / "e_none.csv")]
    for n, exe in exes.items():
        runs[f"TIMClab {n - 1} step/seg"] = [str(exe), str(PARAMS), str(path), str(work / f"p{n}.csv"),
                                             "--warmup", "0", "--passes", "1"]
    best = {label: min(run_process(cmd, env, work)[0] for _ in range(reps)) for label, cmd in runs.items()}

    def tips_of(csv_path):
        return np.array([[float(r[c]) for c in "xyz"] for r in csv.DictReader(csv_path.open())])
    errors = {n: error(tips_of(work / f"p{n}.csv"), ref) for n in exes}
    exe_errors = {name: error(tips_of(f), ref) for name, f in compiled.items()}
    ours_err = error(tips_of(out_csv), ref)
    curve = [(errors[n], best[f"TIMClab {n - 1} step/seg"]) for n in exes]
    exe_curve = [(exe_errors[name], best[f"ctr path executable {name}"]) for name in compiled]
    # The executable's cost per row: its time beyond that of the same process without rows.
    row_ms = {name: 1e3 * (best[f"ctr path executable {name}"]
                           - best[f"ctr path executable {name}, no rows"]) / len(rows)
              for name in compiled}
    row_curve = [(exe_errors[name], row_ms[name]) for name in compiled]
    matched = {}
    for label, target in (("our accuracy", ours_err), ("1 um", 1e-6), ("0.1 um", 1e-7)):
        p, e = at_error(curve, target), at_error(exe_curve, target)
        matched[label] = {"peer_s": p, "executable_s": e,
                          "ratio": p and p / best["ctr solve --batch"],
                          "ratio --no-stability": p and p / best["ctr solve --batch --no-stability"],
                          "ratio executable": p and e and p / e,
                          "executable_row_ms": at_error(row_curve, target)}
    return {"seconds": best, "ours_max_error_m": ours_err,
            "executable_max_error_m": exe_errors, "executable_row_ms": row_ms,
            "peer_max_error_m": {f"{n - 1} step/seg": e for n, e in errors.items()}, "matched": matched}


def write_markdown(res, path: Path):
    lines = ["# ctr_casadi against TIMClab-CAMI's C++ solver, side by side", "",
             "Written by `python scripts/bench_peers.py TIMCLAB_TREE --out results/bench` (one run, "
             "this machine). Same robot, same 200-row loaded path, each row warm-started from the "
             "last; the peer on 1 thread (its best on 2 shared cores). Error: max tip distance from "
             f"the reference (RK4 at 2.5e-4 m, {res['reference_vs_5e-4']:.1e} m from 5e-4 m).", "",
             machine_text(res["machine"], res["load_end"]), "",
             "## In-process, per warm tip solve", "", "| setting | max error (m) | ms per solve |",
             "|---|---:|---:|"]
    lines += [f"| {t['setting']} | {t['max_error_m']:.2e} | {t['ms_per_solve']:.4f} |" for t in res["in_process"]]
    lines += ["", "| matched max error | peer (ms) | ours, loop (ms) | peer / loop | ours, fold (ms) | "
              "peer / fold | ours, compiled (ms) | peer / compiled | target |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---|"]

    def cell(v, digits):
        return "n/a" if v is None else f"{v:.{digits}f}"
    for target, m in res["matched"].items():
        goal = "peer / ours >= 5" if target == "1e-06" else ""
        lines.append(f"| {target} m | {cell(m['peer_ms'], 4)} | {cell(m['ours_loop_ms'], 4)} | "
                     f"{cell(m['ratio_loop'], 2)} | {cell(m['ours_fold_ms'], 4)} | {cell(m['ratio_fold'], 2)} "
                     f"| {cell(m['ours_compiled_ms'], 4)} | {cell(m['ratio_compiled'], 2)} | {goal} |")
    lines += ["", "loop: a `solve_tip` call per row, each from the last; fold: `solve_tips(..., path=True)`, "
              "the same equilibria with the Newton kernel folded over the rows; compiled: the path "
              "library of `ctr compile-path ... --out NAME.so` loaded in the process "
              "(`PathSolver.solve`: the rows as arrays, every row in one C call, each from the last "
              "converged one; one event order, no stability column). At 1e-05 m both solvers "
              "are at their coarsest setting (already ~5e-6 m).", "",
              "## Jacobian", "", "| solver | solve (ms) | solve + Jacobian (ms) | ratio | Jacobian error |",
              "|---|---:|---:|---:|---|"]
    for label, j in res["jacobian"].items():
        e = (f"{j['jacobian_relative_error_max']:.1e} max, {j['jacobian_relative_error_median']:.1e} median "
             "(finite differences)" if "jacobian_relative_error_max" in j else "exact (IFT)")
        lines.append(f"| {label} | {j['solve_ms']:.4f} | {j['solve_and_jacobian_ms']:.4f} | "
                     f"{j['solve_and_jacobian_ms'] / j['solve_ms']:.2f} | {e} |")
    p = res["process"]
    lines += ["", "## Whole process, 200 rows (best of the repetitions)", "", "| process | seconds | max error (m) |",
              "|---|---:|---:|",
              f"| `ctr solve --batch` (warm cache; tip, tangent, stability per row) | "
              f"{p['seconds']['ctr solve --batch']:.3f} | {p['ours_max_error_m']:.1e} |",
              f"| the same with `--no-stability` (tip and tangent per row) | "
              f"{p['seconds']['ctr solve --batch --no-stability']:.3f} | {p['ours_max_error_m']:.1e} |",
              f"| `{NUMPY}` | {p['seconds'][NUMPY]:.3f} | |"]
    lines += [f"| ctr path executable {k} (`ctr compile-path`) | "
              f"{p['seconds']['ctr path executable ' + k]:.3f} | {e:.1e} |"
              for k, e in p["executable_max_error_m"].items()]
    lines += [f"| TIMClab {k} | {p['seconds']['TIMClab ' + k]:.3f} | {e:.1e} |" for k, e in p["peer_max_error_m"].items()]
    lines += ["", "| interpolated to | peer (s) | peer / `ctr solve --batch` | peer / the same "
              "`--no-stability` | ours, path executable (s) | peer / path executable | target |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for label, m in p["matched"].items():
        goal = ">= 1" if label == "1 um" else ""
        lines.append(f"| {label} | {cell(m['peer_s'], 3)} | {cell(m['ratio'], 2)} | "
                     f"{cell(m['ratio --no-stability'], 2)} | {cell(m.get('executable_s'), 3)} | "
                     f"{cell(m.get('ratio executable'), 2)} | {goal} |")
    lines += ["", "Per row, the path executable's loop (its time beyond the same process on the header "
              "alone) against the peer's in-process time per warm solve:", "",
              "| matched max error | peer in-process (ms) | path executable per row (ms) | peer / ours "
              "| target |", "|---|---:|---:|---:|---|"]
    for target, m in res["matched"].items():
        row = next((v.get("executable_row_ms") for k, v in p["matched"].items()
                    if k == {"1e-06": "1 um", "1e-07": "0.1 um"}.get(target)), None)
        goal = "peer / ours >= 5" if target == "1e-06" else ""
        if row is not None:
            lines.append(f"| {target} m | {cell(m['peer_ms'], 4)} | {cell(row, 4)} | "
                         f"{cell(m['peer_ms'] / row if m['peer_ms'] and row else None, 2)} | {goal} |")
    lines += ["", "The path executable (`ctr compile-path ROBOT --beta ... --out EXE`, then `EXE ROWS.csv "
              "OUT.csv`) is the family's Newton kernel and a C driver: each row warm-started from the "
              "last, tip and tangent per row, no stability column, one event order (this path keeps "
              "one)."]
    path.write_text("\n".join(lines) + "\n")


def write_figure(res, path: Path):
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for prefix, color, name in (("ctr loop", "#4477aa", "ctr_casadi, solve_tip loop"),
                                ("ctr fold", "#228833", "ctr_casadi, path fold"),
                                ("ctr compiled", "#ccbb44", "ctr_casadi, path library (one C call)"),
                                ("TIM", "#cc6677", "TIMClab")):
        pts = sorted((t["max_error_m"], t["ms_per_solve"]) for t in res["in_process"] if t["setting"].startswith(prefix))
        a.loglog(*zip(*pts), "o-", color=color, label=name)
    a.set_xlabel("max tip error over the path (m)")
    a.set_ylabel("ms per warm tip solve (in-process)")
    a.set_title("Accuracy per cost")
    a.legend()
    a.grid(True, which="both", alpha=0.3)
    p = res["process"]
    labels = ["ctr solve\n--batch", "--no-\nstability", "import\nnumpy"] + \
        [f"ctr exe\n{k}" for k in p["executable_max_error_m"]] + \
        [f"TIMClab\n{k}" for k in p["peer_max_error_m"]]
    values = [v for label, v in p["seconds"].items() if not label.endswith("no rows")]
    k = len(p["executable_max_error_m"])
    b.bar(range(len(values)), values, color=["#4477aa", "#4477aa", "#999999"] + ["#228833"] * k
          + ["#cc6677"] * (len(values) - 3 - k))
    b.set_yscale("log")
    b.set_xticks(range(len(values)), labels, fontsize=7, rotation=30, ha="right")
    b.set_ylabel("whole process, 200 rows (s)")
    b.set_title("Whole process (warm)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
