"""Plan a press-and-slide along tissue with the shipped three_tube robot.

The tissue is the plane z = Z0 in front of the robot; it pushes on the tip along
n = (0, 0, -1) with a force between FMIN and FMAX while the tip slides along a line on
it. Writes results/plan/: plan.png (robot at each waypoint with its force), plan.md and
plan.csv (actuation and force per waypoint, FK check of each).
"""

import argparse
import csv
from pathlib import Path

import numpy as np

from ctr_casadi import load_robot
from ctr_casadi.tasks.plan import plan
from ctr_casadi.io.robot_figures import plot_plan


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robot", default="three_tube")
    ap.add_argument("--z0", type=float, default=0.17, help="tissue plane height, m")
    ap.add_argument("--fmin", type=float, default=0.02)
    ap.add_argument("--fmax", type=float, default=0.15)
    ap.add_argument("--out", default="runs/plan_demo",
                    help="output folder (default runs/plan_demo, ignored by git; --out results/plan regenerates the committed results)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot(args.robot)
    normal = np.array([0.0, 0.0, -1.0])
    xs = np.linspace(0.035, 0.055, 5)
    waypoints = np.column_stack([xs, np.full(5, -0.03), np.full(5, args.z0)])
    res = plan(robot, waypoints, normal, args.fmin, args.fmax)
    plot_plan(res, out / "plan.png")
    n = robot.n
    header = (["k", "x", "y", "z"] + [f"alpha_{i}" for i in range(1, n + 1)]
              + [f"beta_{i}" for i in range(1, n + 1)] + ["force_N", "fk_error_m"])
    rows = [[k + 1, *wp, *a, *b, f, e] for k, (wp, a, b, f, e) in
            enumerate(zip(res.waypoints, res.alpha, res.beta, res.forces, res.errors))]
    with open(out / "plan.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([header] + rows)
    lines = [f"# Press-and-slide plan ({args.robot}, tissue plane z = {args.z0} m, normal (0, 0, -1))",
             "", f"Converged: {res.converged}. Force bounds [{args.fmin}, {args.fmax}] N. "
             f"Solve time {res.seconds:.1f} s. Each row's `fk_error_m` is the distance from the "
             "waypoint of the tip re-solved by the forward model with that actuation and force.",
             "", "![plan](plan.png)", "",
             "| k | x, y, z (mm) | alpha (rad) | beta (mm) | force (N) | FK error (m) |",
             "|---|---|---|---|---|---|"]
    for k, (wp, a, b, f, e) in enumerate(zip(res.waypoints, res.alpha, res.beta, res.forces,
                                              res.errors), 1):
        lines.append(f"| {k} | {', '.join(f'{1e3 * v:.1f}' for v in wp)} | "
                     f"{', '.join(f'{v:.3f}' for v in a)} | {', '.join(f'{1e3 * v:.2f}' for v in b)} "
                     f"| {f:.4f} | {e:.1e} |")
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print(f"converged={res.converged}; wrote {out}/README.md, plan.csv, plan.png")
    return 0 if res.converged else 1


if __name__ == "__main__":
    raise SystemExit(main())
