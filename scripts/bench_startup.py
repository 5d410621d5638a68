"""Start-up benchmark: what a short `ctr` process costs, against the interpreter itself.

Measured in one run, each as the best of ``--repeats`` whole processes with a warm disk cache
(every family this work needs compiled beforehand, in a private cache directory):

- ``python -c "import numpy"``: the floor of any numpy program;
- a one-shot ``ctr solve three_tube ...`` under a tip force, which prints the tip pose and
  the stability report (the Jacobi test);
- the same with ``--json --jacobian`` (kinematic Jacobian and tip compliance);
- a 200-row ``ctr solve --batch`` along a path, with and without ``--jacobian``;
- the longer commands, warm: the snap map ``ctr snap two_tube --beta=-0.05,-0.1``, IK of
  reachable targets (``ctr ik --batch``: time per target, from the whole process and the
  median of the rows' own times), a 5-waypoint press-and-slide ``ctr plan`` and a 4-target
  ``ctr design`` (``--commands`` off skips them: their IPOPT problems take minutes to
  compile on a cold cache).

Writes results/bench/startup.md, startup.json and startup.png. About a minute, plus the
compilations of a cold cache (10-30 minutes with the commands' IPOPT problems).
"""

import argparse
import csv
import os
import shutil
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ctr_casadi import load_robot  # noqa: E402
from ctr_casadi.io.benchmark import (CTR, machine, machine_text, run_process,  # noqa: E402
                                     wait_for_background_compiles, write_results)

ROOT = Path(__file__).resolve().parents[1]
SOLVE = ["solve", "three_tube", "--alpha=0,1,2", "--beta=-0.05,-0.1,-0.15",
         "--tip-force=0.1,0,0"]


def path_rows(count: int) -> str:
    """A smooth insertion-and-rotation path of ``three_tube`` as batch CSV text."""
    t = np.linspace(0.0, 1.0, count)
    lines = ["alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3"]
    for v in t:
        lines.append(f"{0.2 * v:.9f},{1.0 + 2 * v:.9f},{2.0 - v:.9f},{-0.06 + 0.02 * v:.9f},"
                     f"{-0.11 + 0.03 * v:.9f},{-0.16 + 0.04 * v:.9f}")
    return "\n".join(lines) + "\n"


#: The longer commands' targets (issue 20): warm snap map, IK per target (median), plan.
COMMAND_TARGETS = {"snap": 1.5, "ik_per_target": 0.3, "plan": 2.0}
IK_LOADS = ["--tip-force=0.05,-0.03,0"]


def ik_actuations(count: int, seed: int = 3) -> str:
    """Random telescoping actuations of ``three_tube``, as batch CSV text (their
    forward-solved tips are the IK targets: reachable): the distal ends drawn at 50-80 % of
    the tube lengths."""
    rng = np.random.default_rng(seed)
    lengths = load_robot("three_tube").lengths
    lines = ["alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3"]
    for _ in range(count):
        alpha = rng.uniform(-1.0, 1.0, 3)
        ends = np.maximum.accumulate((0.5 + 0.3 * rng.uniform(size=3)) * lengths)
        beta = np.minimum(ends - lengths, 0.0)
        lines.append(",".join(f"{v:.9f}" for v in (*alpha, *beta)))
    return "\n".join(lines) + "\n"


def ik_targets(ctr, env, workdir: Path, count: int) -> Path:
    """A targets file of ``count`` reachable tips: ``ctr solve --batch`` of `ik_actuations`
    under the IK runs' load, the converged rows' tips."""
    rows, tips = workdir / "ik_actuations.csv", workdir / "ik_tips.csv"
    rows.write_text(ik_actuations(count))
    run_process(ctr + ["solve", "three_tube", "--batch", str(rows), "--out", str(tips),
                       "--no-stability", *IK_LOADS], env, workdir)
    with tips.open() as fh:
        got = [r for r in csv.DictReader(fh) if r["converged"] == "True"]
    out = workdir / "ik_targets.csv"
    out.write_text("x,y,z\n" + "".join(f"{r['x']},{r['y']},{r['z']}\n" for r in got))
    return out


def command_runs(ctr, workdir: Path, targets: Path) -> dict:
    """The longer commands (module docstring), by label."""
    waypoints, design_targets = workdir / "waypoints.csv", workdir / "design_targets.csv"
    xs = np.linspace(0.035, 0.055, 5)  # as scripts/plan_demo.py
    waypoints.write_text("x,y,z\n" + "".join(f"{x:.6f},-0.03,0.17\n" for x in xs))
    design_targets.write_text("x,y,z\n" + "".join(",".join(f"{v:.9f}" for v in tip) + "\n"
                                                   for tip in design_tips()))
    return {
        "snap": ctr + ["snap", "two_tube", "--beta=-0.05,-0.1"],
        "ik": ctr + ["ik", "three_tube", "--batch", str(targets), "--out",
                     str(workdir / "ik_out.csv"), *IK_LOADS],
        "plan": ctr + ["plan", "three_tube", "--waypoints", str(waypoints),
                       "--normal=0,0,-1", "--force-min=0.02", "--force-max=0.15"],
        "design": ctr + ["design", "two_tube", "--targets", str(design_targets), "--vary",
                         "curvature"],
    }


def design_tips():
    """Tips the two_tube pair reaches with curvatures (2.5, 9.0) /m, the design targets of
    scripts/bench_ik.py (solved here, in this process's own cache)."""
    from ctr_casadi import solve
    from ctr_casadi.tasks.design import design_robot, design_variables
    robot = load_robot("two_tube")
    truth = design_robot(robot, design_variables(robot, ["curvature"]), (2.5, 9.0))
    qs = [([0.0, 0.0], [-0.03, -0.10]), ([0.0, 1.2], [-0.05, -0.12]),
          ([2.0, 2.6], [-0.02, -0.09]), ([-1.5, -2.3], [-0.06, -0.11])]
    return [solve(truth, a, b).tip_position for a, b in qs]


def ik_row_seconds(workdir: Path) -> list[float]:
    """The per-target times ``ctr ik --batch`` wrote (its ``seconds`` column)."""
    with (workdir / "ik_out.csv").open() as fh:
        return [float(r["seconds"]) for r in csv.DictReader(fh) if r.get("seconds")]


def timed(label, argv, env, workdir, repeats, results):
    best, rc, err = np.inf, None, ""
    for _ in range(repeats):
        wall, rc, err, _ = run_process(argv, env, workdir)
        best = min(best, wall)
    results[label] = {"seconds": best, "exit": rc, "stderr": err.strip().splitlines()[-2:]}
    print(f"  {label}: {best * 1e3:.0f} ms (exit {rc})", flush=True)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="processes per measurement")
    ap.add_argument("--rows", type=int, default=200, help="rows of the batch")
    ap.add_argument("--commands", action=argparse.BooleanOptionalAction, default=True,
                    help="also time snap, ik, plan and design (default on)")
    ap.add_argument("--targets", type=int, default=12, help="IK targets (--commands)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="disk cache to use and keep (default: a fresh one, removed after)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_startup",
                    help="output folder (default runs/bench_startup, ignored by git; --out results/bench regenerates the committed results)")
    args = ap.parse_args(argv)
    workdir = Path(tempfile.mkdtemp(prefix="ctr_bench_startup_"))
    cache = args.cache or workdir / "cache"
    env = {**os.environ, "CTR_CASADI_CACHE": str(cache), "CTR_CASADI_COMPILE": "always"}
    ctr = [sys.executable, *CTR]
    batch = workdir / "path.csv"
    batch.write_text(path_rows(args.rows))
    batch_argv = ctr + ["solve", "three_tube", "--batch", str(batch), "--out",
                        str(workdir / "out.csv"), "--tip-force=0.1,0,0"]
    runs = {"solve": ctr + SOLVE, "solve_jacobian": ctr + SOLVE + ["--json", "--jacobian"],
            "batch": batch_argv, "batch_jacobian": batch_argv + ["--jacobian"]}
    commands = command_runs(ctr, workdir, ik_targets(ctr, env, workdir, args.targets)) \
        if args.commands else {}
    print("warming the cache (compiling what the runs need once)", flush=True)
    for cmd in [*runs.values(), *commands.values()]:
        run_process(cmd, env, workdir)
    wait_for_background_compiles(cache, timeout=3600)
    env["CTR_CASADI_COMPILE"] = "auto"
    results = {}
    print("measuring (best of %d processes each):" % args.repeats, flush=True)
    where = machine()
    floor = timed("python -c 'import numpy'", [sys.executable, "-c", "import numpy"], env,
                  workdir, args.repeats, results)
    for label, cmd in runs.items():
        timed(label, cmd, env, workdir, args.repeats, results)
    for label, cmd in commands.items():
        timed(label, cmd, env, workdir, max(1, min(args.repeats, 3)), results)
        if label == "ik":
            rows = ik_row_seconds(workdir)
            results["ik"].update(targets=len(rows), row_seconds=rows,
                                 median_row_s=float(np.median(rows)),
                                 per_target_s=results["ik"]["seconds"] / max(len(rows), 1))
    shutil.rmtree(workdir, ignore_errors=True)
    solve_ratio = results["solve"]["seconds"] / floor
    jac = results["batch_jacobian"]["seconds"]
    summary = {"machine": where, "import_numpy_s": floor, "solve_s": results["solve"]["seconds"],
               "solve_over_import_numpy": solve_ratio,
               "solve_jacobian_s": results["solve_jacobian"]["seconds"],
               "batch_s": results["batch"]["seconds"], "batch_rows": args.rows,
               "batch_jacobian_s": jac,
               "batch_jacobian_over_batch": jac / results["batch"]["seconds"],
               "targets": {"solve_over_import_numpy": 3.0, "batch_jacobian_over_batch": 2.0,
                           **COMMAND_TARGETS},
               "commands": {k: results[k] for k in commands}, "runs": results}
    write_results(args.out, "startup", summary, write_markdown, write_figure)
    return 0


def write_markdown(s, path: Path):
    def ms(v):
        return f"{v * 1e3:.0f} ms"
    lines = [
        "# Start-up: whole `ctr` processes against the interpreter", "",
        "Written by `python scripts/bench_startup.py` (best of several processes each, warm "
        "private disk cache: every family compiled).", "", machine_text(s["machine"]), "",
        "| process | time | target |", "|---|---|---|",
        f"| `python -c \"import numpy\"` | {ms(s['import_numpy_s'])} | |",
        f"| `ctr {' '.join(SOLVE)}` (tip pose and stability) | {ms(s['solve_s'])} "
        f"({s['solve_over_import_numpy']:.1f}x import numpy) | at most 3x import numpy |",
        f"| the same with `--json --jacobian` | {ms(s['solve_jacobian_s'])} | |",
        f"| `ctr solve --batch` ({s['batch_rows']} path rows) | {ms(s['batch_s'])} | |",
        f"| the same batch with `--jacobian` | {ms(s['batch_jacobian_s'])} "
        f"({s['batch_jacobian_over_batch']:.2f}x the batch) | at most 2x the batch |", ""]
    c = s.get("commands", {})
    if c:
        t = s["targets"]
        ik = c["ik"]
        lines += [
            "The longer commands, warm (every IPOPT problem compiled; best of up to 3 "
            "processes):", "",
            "| command | whole process | target |", "|---|---|---|",
            f"| `ctr snap two_tube --beta=-0.05,-0.1` (snap map) | {c['snap']['seconds']:.2f} s "
            f"| under {t['snap']} s |",
            f"| `ctr ik three_tube --batch` ({ik['targets']} reachable targets, tip force) | "
            f"{ik['seconds']:.2f} s: {ik['per_target_s']:.2f} s per target, median row "
            f"{ik['median_row_s']:.2f} s | under {t['ik_per_target']} s per target (median) |",
            f"| `ctr plan three_tube` (5 waypoints, press-and-slide) | {c['plan']['seconds']:.2f} s "
            f"| under {t['plan']} s |",
            f"| `ctr design two_tube` (4 targets, curvatures) | {c['design']['seconds']:.2f} s | |",
            ""]
    path.write_text("\n".join(lines))


def write_figure(s, path: Path):
    labels = ["import numpy", "ctr solve\n(+ stability)", "ctr solve\n--jacobian",
              f"batch\n{s['batch_rows']} rows", "batch\n--jacobian"]
    values = [s["import_numpy_s"], s["solve_s"], s["solve_jacobian_s"], s["batch_s"],
              s["batch_jacobian_s"]]
    c = s.get("commands", {})
    fig, axes = plt.subplots(1, 2 if c else 1, figsize=(12 if c else 7, 3.6), squeeze=False)
    ax = axes[0, 0]
    x = np.arange(len(values))
    ax.bar(x, [1e3 * v for v in values], color="#4477aa")
    for xi, v in zip(x, values):
        ax.text(xi, 1e3 * v, f"{1e3 * v:.0f}", ha="center", va="bottom", fontsize=8)
    ax.axhline(3e3 * s["import_numpy_s"], color="#cc6677", ls="--", lw=1,
               label="3x import numpy (one-shot solve target)")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("whole process, ms (best of runs)")
    ax.set_title("Start-up of short ctr processes (warm cache)")
    ax.legend(fontsize=8)
    if c:
        ax = axes[0, 1]
        t = s["targets"]
        rows = [("snap map", c["snap"]["seconds"], t["snap"]),
                ("ik, per target\n(median row)", c["ik"]["median_row_s"], t["ik_per_target"]),
                ("ik, per target\n(whole batch)", c["ik"]["per_target_s"], t["ik_per_target"]),
                ("plan, 5\nwaypoints", c["plan"]["seconds"], t["plan"]),
                ("design, 4\ntargets", c["design"]["seconds"], None)]
        x = np.arange(len(rows))
        ax.bar(x, [r[1] for r in rows], color="#228833")
        for xi, (_, v, goal) in zip(x, rows):
            ax.text(xi, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
            if goal is not None:
                ax.plot([xi - 0.4, xi + 0.4], [goal, goal], color="#cc6677", ls="--", lw=1)
        ax.plot([], [], color="#cc6677", ls="--", lw=1, label="target")
        ax.set_xticks(x, [r[0] for r in rows], fontsize=8)
        ax.set_ylabel("seconds (warm cache)")
        ax.set_title("Longer commands")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
