"""IK, planning and design benchmarks: time per target and per waypoint, in one run.

    python scripts/bench_ik.py            # results/bench/ik.{json,md,png}, ~10 minutes
    python scripts/bench_ik.py --quick

- IK (`ctr_casadi.tasks.ik.inverse_kinematics`) of the loaded ``three_tube`` robot to reachable
  targets (tips of random actuations solved by the forward model), time per target: the
  first target (it builds the IPOPT problem) and the following ones, on an empty cache
  (the problem on the CasADi VM until its background compilation lands) and again with
  every IK problem compiled (`ctr_casadi.backend.nlp`);
- planning (`ctr_casadi.tasks.plan.plan`) of a press-and-slide along a plane, time per waypoint,
  on the VM and again with its joint problem compiled (a build of a few minutes);
- design (`ctr_casadi.tasks.design.design`) of the two_tube pair's curvatures for 1, 2 and 4
  targets, time per target, on the VM and again with its problems compiled.

The forward model's compiled libraries go to a fresh temporary cache (as scripts/bench_fk.py).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TMP_CACHE = Path(tempfile.mkdtemp(prefix="ctr_bench_cache_"))
os.environ["CTR_CASADI_CACHE"] = str(TMP_CACHE)

from ctr_casadi import Loads, RobotWarning, load_robot, solve  # noqa: E402
from ctr_casadi.backend import compile_jobs, nlp  # noqa: E402
from ctr_casadi.backend import compiled  # noqa: E402
from ctr_casadi.backend.progress import progress  # noqa: E402
from ctr_casadi.io.benchmark import machine, machine_text, write_results  # noqa: E402
from ctr_casadi.tasks.design import design, design_robot, design_variables  # noqa: E402
from ctr_casadi.tasks.ik import inverse_kinematics  # noqa: E402
from ctr_casadi.tasks.plan import plan  # noqa: E402

warnings.simplefilter("ignore", RobotWarning)
warnings.simplefilter("ignore", FutureWarning)
LOADS = Loads(tip_force=(0.05, -0.03, 0.0))


def targets(robot, count, seed=3):
    """Reachable targets: forward-solved tips of random actuations near the middle."""
    rng = np.random.default_rng(seed)
    out = []
    L = robot.lengths
    while len(out) < count:
        alpha = rng.uniform(-1.0, 1.0, robot.n)
        ends = np.maximum.accumulate((0.5 + 0.3 * rng.uniform(size=robot.n)) * L)
        beta = np.minimum(ends - L, 0.0)
        s = solve(robot, alpha, beta, LOADS, raise_on_failure=False)
        if s.converged:
            out.append((s.tip_position, alpha, beta))
    return out


def _ik_pass(robot, tips, label):
    recs = []
    for k, (tip, alpha, beta) in enumerate(progress(tips, desc=f"IK targets ({label})", unit="target")):
        t = time.perf_counter()
        res = inverse_kinematics(robot, tip, loads=LOADS)
        dt = time.perf_counter() - t
        recs.append({"target": tip.tolist(), "seconds": dt, "converged": bool(res.converged),
                     "error_m": float(res.error), "starts": int(res.starts)})
        print(f"  IK ({label}) target {k + 1}: {dt:.2f} s, converged {res.converged}, error "
              f"{res.error:.1e} m, {res.starts} start(s)", flush=True)
    rest = [r["seconds"] for r in recs[1:]] or [recs[0]["seconds"]]
    return {"targets": recs, "first_s": recs[0]["seconds"],
            "median_rest_s": float(np.median(rest)),
            "mean_all_s": float(np.mean([r["seconds"] for r in recs])),
            "converged": int(sum(r["converged"] for r in recs))}


def bench_ik(count):
    """IK on an empty cache (the IPOPT problem on the CasADi VM; it starts compiling in the
    background once hot), then the same targets with every IK problem compiled."""
    robot = load_robot("three_tube")
    tips = targets(robot, count)
    out = {"robot": "three_tube", "tip_force": LOADS.tip_force,
           "vm": _ik_pass(robot, tips, "VM, empty cache")}
    compiled.wait_for_compilations()
    out["problems_compiled"] = nlp.compile_all()
    out["compiled"] = _ik_pass(robot, tips, "compiled")
    out["builds"] = [e for e in compile_jobs.BUILD_LOG if e["what"].startswith("the ik problem")]
    return out


def bench_plan(waypoints_count):
    """A press-and-slide plan on the VM (its joint problem starts compiling in the background
    once hot), then the same plan with the problem compiled (what a later run loads)."""
    robot = load_robot("three_tube")
    normal = np.array([0.0, 0.0, -1.0])
    xs = np.linspace(0.035, 0.055, waypoints_count)
    waypoints = np.column_stack([xs, np.full(waypoints_count, -0.03),
                                 np.full(waypoints_count, 0.17)])
    out = {"robot": "three_tube", "waypoints": waypoints_count}
    for label in ("vm", "compiled"):
        if label == "compiled":
            compiled.wait_for_compilations()
            out["problems_compiled"] = nlp.compile_all()
            out["builds"] = [e for e in compile_jobs.BUILD_LOG
                             if e["what"].startswith("the plan problem")]
        t = time.perf_counter()
        res = plan(robot, waypoints, normal, 0.02, 0.15)
        dt = time.perf_counter() - t
        print(f"  plan ({label}), {waypoints_count} waypoints: {dt:.2f} s "
              f"({dt / waypoints_count:.2f} s per waypoint), converged {res.converged}, max "
              f"error {np.max(res.errors):.1e} m {res.message}", flush=True)
        out[label] = {"seconds": dt, "per_waypoint_s": dt / waypoints_count,
                      "converged": bool(res.converged),
                      "max_error_m": float(np.max(res.errors)), "message": res.message}
    return out


def bench_design(counts):
    """Design of the two_tube pair's curvatures (one NLP with one actuation per target and
    the stability constraints; `ctr design`) for targets reached by a known pair: time per
    target as the number of targets grows, on an empty cache (the problems on the VM until
    their background compilations land) and again with every problem compiled."""
    robot = load_robot("two_tube")
    truth = design_robot(robot, design_variables(robot, ["curvature"]), (2.5, 9.0))
    qs = [([0.0, 0.0], [-0.03, -0.10]), ([0.0, 1.2], [-0.05, -0.12]),
          ([2.0, 2.6], [-0.02, -0.09]), ([-1.5, -2.3], [-0.06, -0.11])]
    tips = [solve(truth, a, b).tip_position for a, b in qs]
    out = {"robot": "two_tube", "vary": "curvature"}
    for label in ("vm", "compiled"):
        if label == "compiled":
            before = len(compile_jobs.BUILD_LOG)
            nlp.compile_all()
            out["builds"] = [b for b in compile_jobs.BUILD_LOG[before:]
                             if b["what"].startswith("the design problem")]
        recs = []
        for count in progress(counts, desc=f"designs ({label})", unit="design"):
            t = time.perf_counter()
            res = design(robot, tips[:count], ["curvature"])
            dt = time.perf_counter() - t
            recs.append({"targets": count, "seconds": dt, "per_target_s": dt / count,
                         "converged": bool(res.converged),
                         "curvatures": [float(v) for v in res.values]})
            print(f"  design, {count} target(s), {label}: {dt:.1f} s ({dt / count:.1f} s per "
                  f"target), converged {res.converged}", flush=True)
        out[label] = recs
    return out


def write_markdown(res, path: Path):
    ik, pl = res["ik"], res["plan"]
    L = ["# IK and planning benchmarks (`scripts/bench_ik.py`)\n",
         machine_text(res["machine"]) + f" Run took {res['seconds']:.0f} s; max RSS "
         f"{res['max_rss_kb'] / 1024:.0f} MB.\n",
         "| task | count | first (s) | then, median (s) | mean (s) | converged |",
         "|---|---:|---:|---:|---:|---:|"]
    for label, run in (("on the VM, empty cache", ik["vm"]), ("compiled", ik["compiled"])):
        L.append(f"| IK per target (three_tube, tip force {ik['tip_force']} N), {label} | "
                 f"{len(run['targets'])} | {run['first_s']:.2f} | {run['median_rest_s']:.2f} | "
                 f"{run['mean_all_s']:.2f} | {run['converged']}/{len(run['targets'])} |")
    for label, key in (("on the VM, empty cache", "vm"), ("compiled", "compiled")):
        L.append(f"| plan per waypoint (three_tube, press-and-slide), {label} | "
                 f"{pl['waypoints']} | - | - | {pl[key]['per_waypoint_s']:.2f} | "
                 f"{pl[key]['converged']} |")
    des = res.get("design", {})
    for label, key in (("on the VM, empty cache", "vm"), ("compiled", "compiled")):
        for r in des.get(key, []):
            L.append(f"| design per target (two_tube curvatures, {r['targets']} target(s), one "
                     f"NLP), {label} | {r['targets']} | - | - | {r['per_target_s']:.2f} | "
                     f"{r['converged']} |")
    L += ["",
         "The IK problem is built on the forward model's looped family functions, with the "
         "RK4 step counts a parameter: one problem per family (event order, model) and "
         "variant serves every resolution. On an empty cache it runs on the CasADi VM and, "
         "once it has run 0.3 s there, compiles in the background (build: "
         + (", ".join(f"{b['seconds']:.0f} s" for b in ik["builds"]) or "none") +
         "; `ctr_casadi.backend.nlp`); the compiled rows are the same targets again with every IK "
         "problem of the run compiled (what a later run loads from the cache). Planning runs "
         "sequential IK per waypoint (compiled when hot), then one joint IPOPT problem "
         "(exact Hessian) on the waypoints' family functions, one problem per sequence of "
         "families, compiled the same way (build: "
         + (", ".join(f"{b['seconds']:.0f} s" for b in pl.get("builds", [])) or "none") +
         "). A design solves one NLP over the curvatures and one actuation per target, "
         "with the stability proxies on the families' node states (`ctr_casadi.tasks.design_block`), one "
         "problem per sequence of families, compiled the same way (build: "
         + (", ".join(f"{b['seconds']:.0f} s" for b in des.get("builds", [])) or "none") +
         "), then re-checks every configuration by the forward model and the Jacobi test; "
         "its time includes the inverse-kinematics starts. IPOPT problems compile with "
         "gcc -O3 when their C is small (IK), -O1 when it is large (plan, design; "
         "`ctr_casadi.backend.settings.cflags`), the families with -O3.\n"]
    path.write_text("\n".join(L) + "\n")


def write_figure(res, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    for k, (label, run) in enumerate((("IK per target, VM (empty cache)", res["ik"]["vm"]),
                                      ("IK per target, compiled", res["ik"]["compiled"]))):
        ts = [r["seconds"] for r in run["targets"]]
        ax.bar(np.arange(1, len(ts) + 1) + 0.4 * k - 0.2, ts, width=0.4, label=label)
    ax.axhline(res["plan"]["vm"]["per_waypoint_s"], color="C1", label="plan per waypoint, VM")
    ax.axhline(res["plan"]["compiled"]["per_waypoint_s"], color="C2",
               label="plan per waypoint, compiled")
    ax.set(xlabel="target", ylabel="seconds", title="IK and planning (three_tube, loaded)",
           yscale="log")
    ax.legend()
    for label, key in (("VM (empty cache)", "vm"), ("compiled", "compiled")):
        runs = res.get("design", {}).get(key, [])
        ax2.plot([r["targets"] for r in runs], [r["per_target_s"] for r in runs], "o-",
                 label=label)
    ax2.set(xlabel="targets in one design NLP", ylabel="seconds per target",
            title="design (two_tube curvatures)", yscale="log")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(ROOT / "runs" / "bench_ik"),
                   help="output folder (default runs/bench_ik, ignored by git; --out results/bench regenerates the committed results)")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--targets", type=int, default=8)
    p.add_argument("--waypoints", type=int, default=4)
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {"machine": machine()}
    try:
        print("IK", flush=True)
        res["ik"] = bench_ik(3 if args.quick else args.targets)
        print("plan", flush=True)
        res["plan"] = bench_plan(3 if args.quick else args.waypoints)
        print("design", flush=True)
        res["design"] = bench_design((1, 2) if args.quick else (1, 2, 4))
    finally:
        compiled.wait_for_compilations()
        shutil.rmtree(TMP_CACHE, ignore_errors=True)
    res["seconds"] = time.perf_counter() - t0
    res["max_rss_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    write_results(out, "ik", res, write_markdown, write_figure, res["seconds"])


if __name__ == "__main__":
    main()
