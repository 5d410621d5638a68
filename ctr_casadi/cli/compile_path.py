"""`ctr compile-path`: a standalone executable that solves a robot's path rows."""

from __future__ import annotations

import sys

from ..description.errors import InputError
from ..description.robot_file import load_robot
from ..model.mechanics import MODELS
from .main import (EXIT_OK, add_load_options, add_robot_argument, check_outputs, floats,
                   loads_from_args)


def register(sub):
    p = sub.add_parser(
        "compile-path", help="build a standalone executable that solves path rows (C, no "
                             "Python at run time)",
        description="Write a program that solves rows of actuations (alpha_1..n, beta_1..n; "
                    "optional tip_force_x,y,z) of this robot, each from the last, by the "
                    "compiled Newton kernel: 'EXE ROWS.csv OUT.csv' writes the tip position and "
                    "tangent per row. It serves the event order of the transition points at "
                    "--beta; rows in another order are marked not converged (ctr solve "
                    "--batch solves any). Exit codes of the program: 0 every row converged, 1 "
                    "some did not, 2 bad input.")
    add_robot_argument(p)
    p.add_argument("--beta", metavar="B1,..,Bn", required=True,
                   help="tube translations, m (<= 0): the event order the program serves")
    p.add_argument("--max-step", type=float, metavar="H",
                   help="longest RK4 step, m (default: the forward solve's, 0.005)")
    p.add_argument("--model", default="multi", choices=list(MODELS),
                   help="mechanics: multi (the multi-tube model, default), single (single-tube "
                        "approximation) or rigid (torsionally rigid tubes)")
    add_load_options(p)
    p.add_argument("--out", metavar="EXE", required=True,
                   help="the program to write; a name ending in .so writes the same code as a "
                        "shared library, for ctr_casadi.tasks.path_executable.PathSolver (all "
                        "rows in one C call from Python)")
    p.set_defaults(run=run)


def run(args) -> int:
    check_outputs(args, "out")
    from ..discretisation.strategies import Shooting
    from ..tasks.path_executable import SHARED, build_path_executable
    robot = load_robot(args.robot)
    if args.max_step is not None and not args.max_step > 0:
        raise InputError("--max-step", f"must be a number > 0 (m), got {args.max_step}")
    method = Shooting() if args.max_step is None else Shooting(max_step=args.max_step)
    exe = build_path_executable(robot, floats(args.beta, "--beta", robot.n), args.out,
                                loads=loads_from_args(args), method=method, model=args.model)
    if exe.suffix == SHARED:
        print(f"wrote {exe}: load it with PathSolver('{exe}') "
              "(ctr_casadi.tasks.path_executable)", file=sys.stderr)
    else:
        print(f"wrote {exe}: run '{exe} ROWS.csv OUT.csv'", file=sys.stderr)
    return EXIT_OK
