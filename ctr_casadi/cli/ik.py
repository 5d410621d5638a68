"""`ctr ik` and `ctr plan`: inverse kinematics and force-constrained planning."""

from __future__ import annotations

import sys

import numpy as np

from ..description.errors import InputError
from ..description.robot_file import load_robot
from ..description.loads import q_columns
from ..io.batch_files import WarmStart, number, read_points, read_rows, run_batch, tips_agree
from ..io.batch_record import batch_binding
from ..tasks.ik import check_q, inverse_kinematics
from .main import (EXIT_NOT_CONVERGED, EXIT_OK, add_beta_bounds, add_load_options,
                   add_model_options, add_robot_argument, batch_mode,
                   beta_bounds, check_columns, check_outputs, floats, loads_from_args,
                   print_json)


def register(sub):
    p = sub.add_parser("ik", help="inverse kinematics under load",
                       description="Find q = (alpha, beta) that puts the tip at a target under "
                                   "the given loads. Among redundant solutions: the one closest to "
                                   "q0 from the start that reaches the target (README: IK).")
    add_robot_argument(p)
    p.add_argument("--target", metavar="X,Y,Z",
                   help="tip target, m (output frame: the robot file's [base] applied)")
    p.add_argument("--direction", metavar="DX,DY,DZ", help="tip tangent target (unit vector, output frame)")
    _common(p)
    p.add_argument("--batch", metavar="TARGETS.csv", help="targets file: columns x,y,z (m; optional dx,dy,dz); needs --out")
    p.add_argument("--out", metavar="OUT.csv",
                   help="batch output: one row per target (alpha, beta, tip, error, stability, NLP starts and seconds)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted batch")
    p.set_defaults(run=run_ik)

    p = sub.add_parser("plan", help="tip-force constrained planning along surface waypoints",
                       description="At every waypoint the tip touches the surface, which pushes "
                                   "along NORMAL with a force in [FMIN, FMAX] N (a decision "
                                   "variable); one NLP keeps consecutive actuations close.")
    add_robot_argument(p)
    p.add_argument("--waypoints", metavar="WP.csv", required=True, help="columns x,y,z (m, output frame)")
    p.add_argument("--normal", metavar="NX,NY,NZ", required=True,
                   help="surface normal (unit vector, output frame, as the waypoints), from the "
                        "surface toward the robot")
    p.add_argument("--force-min", type=float, required=True, metavar="FMIN",
                   help="least contact force the surface exerts at each waypoint, N (>= 0)")
    p.add_argument("--force-max", type=float, required=True, metavar="FMAX",
                   help="largest contact force at each waypoint, N (>= FMIN)")
    _common(p)
    p.add_argument("--plot", metavar="FILE.png", help="the robot at each waypoint with its force")
    p.set_defaults(run=run_plan)


def _common(p):
    add_load_options(p)
    p.add_argument("--q0", metavar="A1,..,An,B1,..,Bn", help="start / reference actuation: rotations, rad, then translations, m")
    add_beta_bounds(p)
    add_model_options(p)


def _options(robot, args):
    q0 = floats(args.q0, "--q0", 2 * robot.n)
    if q0 is not None:  # (before the batch: its rows would each fail on it)
        q0 = check_q(robot, (q0[:robot.n], q0[robot.n:]), "q0")
    return dict(q0=q0, **beta_bounds(args, robot), model=args.model, method=args.method)


def run_ik(args) -> int:
    check_outputs(args, "out")
    robot = load_robot(args.robot)
    loads = loads_from_args(args, robot)
    options = _options(robot, args)
    if batch_mode(args, ("target", "direction", "json"),
                  "its rows give the targets, columns x,y,z and dx,dy,dz"):
        return _ik_batch(robot, loads, options, args)
    if args.target is None:
        raise InputError("--target", "give --target=X,Y,Z or --batch TARGETS.csv --out OUT.csv")
    res = inverse_kinematics(robot, floats(args.target, "--target", 3),
                             direction=floats(args.direction, "--direction", 3), loads=loads,
                             **options)
    if args.json:
        print_json(res.to_dict())
    else:
        state = "reached" if res.converged else "NOT reached"
        stab = res.stability
        print(f"target {state}: error {1e3 * res.error:.3g} mm after {res.starts} start(s), "
              f"{res.seconds:.2f} s")
        print("alpha " + " ".join(f"{np.degrees(v):.4f}" for v in res.alpha) + " deg")
        print("beta  " + " ".join(f"{1e3 * v:.4f}" for v in res.beta) + " mm")
        print("tip   " + " ".join(f"{1e3 * v:.4f}" for v in res.tip_position) + " mm")
        print(f"stability: {'stable' if stab.stable else 'UNSTABLE'} (margin {stab.margin:.4g}; "
              "the equilibrium `ctr solve --stable` reaches at this q)")
    if not res.converged:
        print(f"not converged: {res.message}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK


def _ik_batch(robot, loads, options, args) -> int:
    header, rows = read_rows(args.batch)
    missing = [c for c in ("x", "y", "z") if c not in header]
    if missing:
        raise InputError("--batch", f"'{args.batch}' lacks columns {', '.join(missing)}")
    q_cols = q_columns(robot.n)
    outputs = q_cols + ["tip_x", "tip_y", "tip_z", "error_m", "stable", "margin", "converged",
                        "starts", "seconds", "error"]
    directions = ("dx", "dy", "dz")
    check_columns(header, ["x", "y", "z", *directions, *outputs], "--batch", args.batch)
    given = [c for c in directions if c in header]
    if given and len(given) < 3:
        raise InputError("--batch", f"'{args.batch}' has {', '.join(given)} but not all of "
                                    "dx, dy, dz (the tip direction): give all three or none")

    def evaluate(row, previous):
        target = [number(row, c) for c in ("x", "y", "z")]
        direction = None
        cells = [str(row.get(c) or "").strip() for c in directions]
        if any(cells) and not all(cells):
            raise InputError("dx/dy/dz", "give all three cells of the tip direction, or none")
        if all(cells):
            direction = [number(row, c) for c in directions]
        res = inverse_kinematics(robot, target, direction=direction, loads=loads,
                                 warm=previous, **options)  # previous: the last row's answer
        out = {**dict(zip(q_cols, (f"{v:.12g}" for v in np.r_[res.alpha, res.beta]))),
               **dict(zip(("tip_x", "tip_y", "tip_z"), (f"{v:.12g}" for v in res.tip_position))),
               "error_m": f"{res.error:.3g}", "stable": res.stability.stable,
               "margin": f"{res.stability.margin:.6g}", "converged": res.converged,
               "starts": res.starts, "seconds": f"{res.seconds:.4g}", "error": res.message}
        return out, (res.alpha, res.beta) if res.converged else previous

    binding = batch_binding("ik", robot, loads, **{
        k: v if v is None or isinstance(v, str) else np.concatenate(v, axis=None).tolist()
        for k, v in options.items()})
    n = robot.n  # (a resumed batch warm-starts from the last kept answer, as it had)
    warm = WarmStart(dump=lambda q: None if q is None else np.r_[q[0], q[1]].tolist(),
                     load=lambda data: None if data is None else
                     (np.array(data[:n], dtype=float), np.array(data[n:], dtype=float)),
                     agrees=tips_agree(("tip_x", "tip_y", "tip_z")))
    counts = run_batch(rows, args.out, header, outputs, evaluate, binding=binding,
                       resume=args.resume, warm=warm, desc="ik")
    print(f"{counts['converged']} reached, {counts['failed']} failed, {counts['skipped']} "
          f"already done; wrote {args.out}", file=sys.stderr)
    return EXIT_OK if counts["failed"] == 0 else EXIT_NOT_CONVERGED


def run_plan(args) -> int:
    check_outputs(args, "plot", "out")
    from ..tasks.plan import plan
    robot = load_robot(args.robot)
    loads = loads_from_args(args)
    waypoints = np.array(read_points(args.waypoints, "--waypoints"))
    opts = _options(robot, args)
    # (a waypoint the sequential IK does not reach: ConvergenceError, reported by main)
    res = plan(robot, waypoints, floats(args.normal, "--normal", 3), args.force_min,
               args.force_max, loads=loads, **opts)
    if not res.converged:
        return _plan_failed(args, res)
    if args.plot:
        from ..io.robot_figures import plot_plan
        plot_plan(res, args.plot, loads)
    if args.json:
        print_json(res.to_dict())
    else:
        for k, (a, b, f, e, st) in enumerate(zip(res.alpha, res.beta, res.forces, res.errors,
                                                 res.stability), 1):
            state = "" if st is None or st.stable else ", UNSTABLE"
            print(f"waypoint {k}: force {f:.4f} N, error {1e3 * e:.2e} mm, alpha "
                  + " ".join(f"{np.degrees(v):.3f}" for v in a) + " deg, beta "
                  + " ".join(f"{1e3 * v:.3f}" for v in b) + f" mm{state}")
    if res.message:  # (e.g. the sequential IK plan returned instead of the joint one)
        print(f"note: {res.message}", file=sys.stderr)
    return EXIT_OK


def _plan_failed(args, res) -> int:
    """A plan that misses waypoints: why, and by how much each is missed; never actuations
    that could be taken for the plan (``--json``: ``converged: false``, ``error``, each
    waypoint's target and miss distance)."""
    if args.json:
        print_json({"converged": False, "error": res.message, "waypoints": [
            {"target": wp.tolist(), "missed_by": float(e)}
            for wp, e in zip(res.waypoints, res.errors)]})
    for k, e in enumerate(res.errors, 1):
        print(f"waypoint {k}: missed by {1e3 * e:.3g} mm", file=sys.stderr)
    print(f"not converged: {res.message}", file=sys.stderr)
    return EXIT_NOT_CONVERGED
