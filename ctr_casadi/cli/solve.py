"""`ctr solve`: one forward solve, or a batch of them."""

from __future__ import annotations

import sys
import warnings
from dataclasses import replace

import numpy as np

from ..analysis.sensitivity import jacobian_and_compliance
from ..analysis.stability import stability
from ..description.errors import InputError
from ..description.loads import Loads, q_columns
from ..description.robot import RobotWarning
from ..description.robot_file import load_robot
from ..io.batch_files import WarmStart, number, read_rows, run_batch, tips_agree, write_table
from ..io.batch_record import batch_binding
from ..solvers.rows import solve_tips
from ..solvers.solve import solve, solve_tip
from ..solvers.warm_state import tip_from_state, tip_state
from .main import (EXIT_NOT_CONVERGED, EXIT_OK, add_load_options, add_model_options,
                   add_robot_argument, batch_mode, check_columns, check_outputs,
                   floats, loads_from_args, print_json, refuse_options)

#: The loads a batch row may give, as columns NAME_x, NAME_y, NAME_z.
LOAD_COLUMNS = ("tip_force", "tip_moment", "distributed_force")
#: The components of a tip wrench (the compliance's columns).
WRENCH = ["f_x", "f_y", "f_z", "m_x", "m_y", "m_z"]


def register(sub):
    p = sub.add_parser("solve", help="forward solve: shape, tip pose and twist under loads",
                       description="Solve the robot's equilibrium at q = (alpha, beta) under loads. "
                                   "Write negative values with '=': --beta=-0.02,-0.05.")
    add_robot_argument(p)
    p.add_argument("--alpha", metavar="A1,..,An", help="tube rotations, rad (outermost first)")
    p.add_argument("--beta", metavar="B1,..,Bn", help="tube translations, m (<= 0)")
    add_load_options(p)
    add_model_options(p)
    p.add_argument("--plot", metavar="FILE.png", help="draw the robot in 3D")
    p.add_argument("--shape", metavar="FILE.csv",
                   help="write the shape sample by sample: s, p_x..p_z, t_x..t_z (tangent), "
                        "theta_<tube> (twist, rad), n_x..n_z (N), m_x..m_z (N m); output frame")
    p.add_argument("--with-shape", action="store_true",
                   help="with --json: add the same columns as 'shape'")
    p.add_argument("--jacobian", action="store_true",
                   help="add the kinematic Jacobian d tip / d q and the tip compliance "
                        "d tip pose / d tip wrench (IFT on the graph) to the output (text: "
                        "mm and deg; JSON: SI); with "
                        "--batch, as columns (d<x|y|z|rx|ry|rz>_d<alpha_i|beta_i|fx|..|mz>, "
                        "output frame, rotations as small-rotation vectors)")
    p.add_argument("--rotation", action="store_true",
                   help="with --batch: add the tip frame as columns r11..r33 (row-major, output "
                        "frame; the innermost tube's material frame)")
    p.add_argument("--no-stability", action="store_true",
                   help="with --batch: skip the Jacobi test of each row (columns 'stable' and "
                        "'margin' left empty): a batch about 3x faster, for paths whose "
                        "equilibria are known to be stable")
    p.add_argument("--stable", action="store_true",
                   help="follow the actuation path from the aligned, unloaded robot and return "
                        "the stable equilibrium reached (reports snaps on the way)")
    p.add_argument("--batch", metavar="IN.csv", help="solve every row of IN.csv")
    p.add_argument("--out", metavar="OUT.csv", help="batch output (required with --batch)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted batch")
    p.add_argument("--independent", action="store_true",
                   help="batch rows are unrelated (e.g. workspace samples): solve each from a "
                        "cold start, many at once (the model mapped over the rows on every "
                        "core); the default follows the rows in order, each warm-started "
                        "from the previous one (a path: faster there, and it keeps the "
                        "physical history where the robot can snap)")
    p.set_defaults(run=run)


def run(args) -> int:
    check_outputs(args, "plot", "out", "shape")
    with warnings.catch_warnings():
        warnings.simplefilter("always", RobotWarning)  # every run, not once per process
        robot = load_robot(args.robot)
    loads = loads_from_args(args, robot)
    if not args.json:
        refuse_options(args, ("with_shape",), "without --json")
    if args.no_stability and not args.batch:
        raise InputError("--no-stability", "only with --batch: a single solve always reports "
                                           "its stability (it costs about a millisecond)")
    if batch_mode(args, ("alpha", "beta", "plot", "shape", "stable", "json"),
                  "its rows give alpha and beta; it writes OUT.csv",
                  ("out", "resume", "independent", "rotation")):
        return _batch(robot, loads, args)
    if args.alpha is None or args.beta is None:
        raise InputError("--alpha/--beta", f"give --alpha and --beta ({robot.n} values each), "
                                           "or --batch IN.csv --out OUT.csv")
    alpha = floats(args.alpha, "--alpha")
    beta = floats(args.beta, "--beta")
    path = None
    if args.stable:
        from ..analysis.path import solve_stable
        path = solve_stable(robot, alpha, beta, loads, model=args.model, method=args.method)
        sol = path.solution
    else:
        sol = solve(robot, alpha, beta, loads, model=args.model, method=args.method,
                    raise_on_failure=False)
    failure = None if sol is None or sol.converged else sol.solver.message
    if path is not None and not path.complete:
        failure = (f"the path from the aligned, unloaded robot ended at t = "
                   f"{path.snaps[-1]['t']:.3f} (a fold with no stable equilibrium to snap "
                   "to): no equilibrium reached at the requested q and loads")
    elif path is not None and not (path.stability and path.stability.stable):
        failure = ("the path from the aligned, unloaded robot reached the requested q and "
                   "loads on an unstable equilibrium, with no stable one to snap to")
    if failure:
        # No answer: why, and (--stable) the snaps on the way; nothing that looks like a
        # result (no tip; the solver statistics are those of the requested solve only)
        report = {"converged": False, "status": "not converged", "model": args.model,
                  "error": failure}
        if path is None:
            report["solver"] = sol.to_dict()["solver"]
        else:
            report["snaps"] = list(path.snaps)
        if args.json:
            print_json(report)
        for snap in path.snaps if path is not None else ():
            print(_snap_text(snap), file=sys.stderr)
        print(f"not converged: {failure}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    stab = path.stability if path else stability(sol)
    if args.plot:
        from ..io.robot_figures import plot_robot
        plot_robot(sol, args.plot, loads, stability=stab)
    if args.shape:
        write_table(args.shape, sol.shape())
    if args.json:
        report = sol.to_dict()
        report["stability"] = stab.to_dict()
        if args.with_shape:
            report["shape"] = {k: v.tolist() for k, v in sol.shape().items()}
        if path is not None:
            report["snaps"] = list(path.snaps)
        if args.jacobian:
            report.update(jacobian_and_compliance(sol))
            report["jacobian_layout"] = {
                "rows": ["x", "y", "z", "rot_x", "rot_y", "rot_z"],
                "jacobian_columns": q_columns(robot.n), "compliance_columns": WRENCH}
        print_json(report)
    else:
        _print_text(sol)
        print(f"stability: {'stable' if stab.stable else 'UNSTABLE'} (margin {stab.margin:.4g}"
              + ("" if stab.stable else f", conjugate point at s = {stab.conjugate_point:.4g} m")
              + ")" + ("" if stab.stable else "; try --stable"))
        if path is not None:
            print("path from the aligned, unloaded robot to q: "
                  + (f"{len(path.snaps)} snap(s)" if path.snaps else "no snap on the way"))
            for snap in path.snaps:
                print("  " + _snap_text(snap))
        if args.jacobian:
            _print_matrices(sol)
    return EXIT_OK


def _print_matrices(sol):
    """The Jacobian and the compliance as text, in the units of the text output (mm, deg)."""
    d = jacobian_and_compliance(sol)
    n = len(sol.alpha)
    rows = ["x mm", "y mm", "z mm", "rx deg", "ry deg", "rz deg"]
    scale = np.r_[1e3, 1e3, 1e3, np.degrees(1), np.degrees(1), np.degrees(1)]
    heads = ([f"alpha_{i} (/deg)" for i in range(1, n + 1)]
             + [f"beta_{i} (/mm)" for i in range(1, n + 1)])
    per_q = np.r_[np.full(n, np.radians(1)), np.full(n, 1e-3)]  # per degree, per mm
    for title, M, cols in (("kinematic Jacobian d tip / d q", d["jacobian"] * per_q, heads),
                           ("tip compliance d tip / d wrench (per N, per N m)", d["compliance"],
                            WRENCH)):
        print(title + ":")
        print(" " * 8 + "".join(f"{c:>17}" for c in cols))
        for name, k, row in zip(rows, scale, M):
            print(f"{name:>8}" + "".join(f"{k * v:17.6g}" for v in row))


def _snap_text(snap: dict) -> str:
    """One snap of a `StablePath` as a line of text (angles in degrees, the jump in mm)."""
    alpha = ", ".join(f"{np.degrees(a):.2f}" for a in snap["alpha"])
    jump = snap.get("tip_jump")
    return (f"snap on the way at t = {snap['t']:.3f}, alpha = {alpha} deg"
            + ("" if jump is None else f", tip jump {1e3 * jump:.3g} mm")
            + (f": {snap['message']}" if snap.get("message") else ""))


def _print_text(sol):
    tip = 1e3 * sol.tip_position
    print(f"{sol.model} model, converged in {sol.solver.iterations} iterations "
          f"({sol.solver.method}, {1e3 * sol.solver.seconds:.1f} ms)")
    print(f"tip position  {tip[0]:.4f} {tip[1]:.4f} {tip[2]:.4f} mm")
    print("tip tangent   " + " ".join(f"{v:.6f}" for v in sol.tip_tangent))
    for name, tb, tt in zip(sol.tube_names, sol.twist_base, sol.twist_tip):
        print(f"tube {name:>10}: twist at base {np.degrees(tb):9.3f} deg, "
              f"at its end {np.degrees(tt):9.3f} deg")


def _row_loads(row: dict, default: Loads) -> Loads:
    """``default`` with the loads of ``row``'s load columns (`LOAD_COLUMNS`)."""
    return replace(default, **{
        name: tuple(number(row, f"{name}_{c}", default=b) if f"{name}_{c}" in row else b
                    for c, b in zip("xyz", getattr(default, name)))
        for name in LOAD_COLUMNS})


class _Chunks:
    """`run_batch`'s ``evaluate`` for independent rows: on the first row of a chunk, solves
    the next `SIZE` rows at once (`solve_tips`); then hands out their results in order (a
    row that does not parse fails on its own, with its message; if the solver refuses a
    row, every row of the chunk is solved alone, cold, `solve_one`)."""

    SIZE = 64

    def __init__(self, rows, parse, output, solve_many, solve_one):
        self._index = {id(row): k for k, row in enumerate(rows)}
        self._rows, self._parse, self._output = rows, parse, output
        self._solve_many, self._solve_one = solve_many, solve_one
        self._done: dict = {}

    def __call__(self, row, state):
        k = self._index[id(row)]
        if k not in self._done:
            self._done.clear()
            good, qs = [], []
            for j in range(k, min(k + self.SIZE, len(self._rows))):
                try:
                    qs.append(self._parse(self._rows[j]))
                    good.append(j)
                except InputError as exc:
                    self._done[j] = exc
            try:
                sols = self._solve_many(qs) if qs else []
            except InputError:  # a row the solver refuses: each row alone, with its message
                sols = [None] * len(qs)
            self._done.update(zip(good, sols))
        sol = self._done[k]
        if isinstance(sol, InputError):
            raise sol
        if sol is None:
            sol = self._solve_one(self._parse(row))
        return self._output(row, sol), None


POSE_ROWS = ("x", "y", "z", "rx", "ry", "rz")
TANGENT_COLUMNS = ("tx", "ty", "tz")
ROTATION_COLUMNS = tuple(f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))


def jacobian_columns(n: int) -> list[str]:
    """Batch columns of the Jacobian (6 x 2n, row-major) and the compliance (6 x 6)."""
    wrench = [c.replace("_", "") for c in WRENCH]  # (fx, .., mz)
    return [f"d{r}_d{c}" for columns in (q_columns(n), wrench) for r in POSE_ROWS
            for c in columns]


def _batch(robot, loads, args) -> int:
    header, rows = read_rows(args.batch)
    needed = q_columns(robot.n)
    missing = [c for c in needed if c not in header]
    if missing:
        raise InputError("--batch", f"'{args.batch}' lacks columns {', '.join(missing)} "
                                    f"(needs {', '.join(needed)})")
    jac_columns = jacobian_columns(robot.n) if args.jacobian else []
    rot_columns = ROTATION_COLUMNS if args.rotation else []
    outputs = ["x", "y", "z", *TANGENT_COLUMNS, *rot_columns, "stable", "margin", "converged",
               "iterations", "error", *jac_columns]

    alpha_columns, beta_columns = needed[:robot.n], needed[robot.n:]
    load_columns = [f"{name}_{c}" for name in LOAD_COLUMNS for c in "xyz"]
    check_columns(header, needed + load_columns, "--batch", args.batch)
    for name in LOAD_COLUMNS:
        if any(f"{name}_{c}" in header for c in "xyz") and any(getattr(loads, name)):
            raise InputError(f"--{name.replace('_', '-')}", f"'{args.batch}' has {name} "
                                                            "columns too: give the load one way")
    row_loads = any(key in load_columns for key in header)

    def parse(row):
        if row.get(None):
            raise InputError("row", f"has {len(row[None])} more cell(s) than the header of "
                                    f"'{args.batch}' (a decimal comma?); one value per column")
        alpha = [number(row, c) for c in alpha_columns]
        beta = [number(row, c) for c in beta_columns]
        return alpha, beta, _row_loads(row, loads) if row_loads else loads

    def output(row, sol):
        out = {"converged": sol.converged, "iterations": sol.solver.iterations,
               "error": "" if sol.converged else sol.solver.message}
        if sol.converged:
            out.update(zip("xyz", (f"{v:.12g}" for v in sol.tip_position)))
            out.update(zip(TANGENT_COLUMNS, (f"{v:.12g}" for v in sol.tip_tangent)))
            out.update(zip(rot_columns, (f"{v:.12g}" for v in sol.tip_rotation.ravel())))
            if not args.no_stability:
                stab = stability(sol)
                out.update(stable=stab.stable, margin=f"{stab.margin:.6g}")
            if jac_columns:
                d = jacobian_and_compliance(sol)
                values = np.concatenate([d["jacobian"].ravel(), d["compliance"].ravel()])
                out.update(zip(jac_columns, (f"{v:.12g}" for v in values)))
        return out

    def warm(row, previous):
        sol = solve_tip(robot, *parse(row), model=args.model, method=args.method,
                        guess=previous, raise_on_failure=False)
        return output(row, sol), sol if sol.converged else previous

    evaluate = warm if not args.independent else _Chunks(
        rows, parse, output,
        lambda qs: solve_tips(robot, [q[0] for q in qs], [q[1] for q in qs],
                              [q[2] for q in qs], model=args.model, method=args.method),
        lambda q: solve_tip(robot, *q, model=args.model, method=args.method,
                            raise_on_failure=False))
    binding = batch_binding("solve", robot, loads, model=args.model, method=args.method,
                            independent=bool(args.independent), jacobian=bool(args.jacobian),
                            rotation=bool(args.rotation), stability=not args.no_stability)
    warm_start = None if args.independent else WarmStart(
        dump=lambda sol: None if sol is None else tip_state(sol),
        load=lambda data: None if data is None else tip_from_state(
            robot, data, model=args.model, method=args.method),
        agrees=tips_agree("xyz"))
    counts = run_batch(rows, args.out, header, outputs, evaluate, binding=binding,
                       resume=args.resume, warm=warm_start, desc="solve")
    kept = f" ({counts['skipped']} kept from the previous run)" if counts["skipped"] else ""
    unstable = counts["unstable"]
    warn = f"; {unstable} UNSTABLE (column 'stable'; try --stable)" if unstable else ""
    print(f"{counts['rows']} rows: {counts['converged']} converged{warn}, {counts['failed']} "
          f"failed{kept}; wrote {args.out}", file=sys.stderr)
    return EXIT_OK if counts["failed"] == 0 else EXIT_NOT_CONVERGED
