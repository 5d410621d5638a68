"""Plan a press-and-slide along tissue with the shipped three_tube robot.

The tissue is the plane z = Z0 in front of the robot; it pushes on the tip along
n = (0, 0, -1) with a force between FMIN and FMAX while the tip slides along a line on
it. Writes results/plan/: plan.png (robot at each waypoint with its force), README.md
and plan.csv (actuation and force per waypoint, FK check and stability of each).
"""

import argparse
from pathlib import Path

import numpy as np

from ctr_casadi import load_robot
from ctr_casadi.io.batch_files import write_table
from ctr_casadi.io.reports import markdown_table
from ctr_casadi.io.robot_figures import plot_plan
from ctr_casadi.tasks.plan import plan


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
    rows = [{"k": k + 1, **dict(zip("xyz", wp)),
             **{f"alpha_{i + 1}": v for i, v in enumerate(a)},
             **{f"beta_{i + 1}": v for i, v in enumerate(b)}, "force_N": f, "fk_error_m": e,
             "stable": st is not None and st.stable}
            for k, (wp, a, b, f, e, st) in enumerate(zip(res.waypoints, res.alpha, res.beta,
                                                         res.forces, res.errors, res.stability))]
    write_table(out / "plan.csv", rows)
    shown = [{"k": r["k"], "xyz": ", ".join(f"{1e3 * r[c]:.1f}" for c in "xyz"),
              "alpha": ", ".join(f"{r[f'alpha_{i}']:.3f}" for i in range(1, n + 1)),
              "beta": ", ".join(f"{1e3 * r[f'beta_{i}']:.2f}" for i in range(1, n + 1)),
              "force": r["force_N"], "error": r["fk_error_m"], "stable": r["stable"]}
             for r in rows]
    table = markdown_table(shown, [("k", "k", "d"), ("xyz", "x, y, z (mm)", ""),
                                   ("alpha", "alpha (rad)", ""), ("beta", "beta (mm)", ""),
                                   ("force", "force (N)", ".4f"), ("error", "FK error (m)", ".1e"),
                                   ("stable", "stable", "")])
    (out / "README.md").write_text(
        f"# Press-and-slide plan ({args.robot}, tissue plane z = {args.z0} m, normal (0, 0, -1))"
        f"\n\nConverged: {res.converged}{'; ' + res.message if res.message else ''}. Force "
        f"bounds [{args.fmin}, {args.fmax}] N. Solve time {res.seconds:.1f} s. Each row's FK "
        "error is the distance from the waypoint of the tip re-solved by the forward model "
        "with that actuation and force; `stable`, its Jacobi test.\n\n![plan](plan.png)\n\n"
        f"{table}\n")
    print(f"converged={res.converged}; wrote {out}/README.md, plan.csv, plan.png")
    return 0 if res.converged else 1


if __name__ == "__main__":
    raise SystemExit(main())
