"""`ctr snap`: the snap map of rotating one tube a full turn."""

from __future__ import annotations

import numpy as np

from ..description.errors import InputError
from ..description.robot_file import load_robot
from .main import EXIT_OK, add_load_options, add_model_options, add_robot_argument, check_outputs, floats, loads_from_args, print_json


def register(sub):
    p = sub.add_parser("snap", help="snap map: tip twist vs base twist over a full turn",
                       description="Rotate one tube (default: the innermost) a full turn "
                                   "relative to the others, up and down, and report where the "
                                   "robot snaps (hysteresis) and the unstable branches.")
    add_robot_argument(p)
    p.add_argument("--beta", metavar="B1,..,Bn", required=True, help="tube translations, m (<= 0)")
    p.add_argument("--alpha", metavar="A1,..,An", help="rotations at the start, rad (default 0)")
    p.add_argument("--tube", type=int, metavar="K", help="tube to rotate, 1-based (default: the innermost)")
    add_load_options(p)
    add_model_options(p, method=False)
    p.add_argument("--plot", metavar="FILE.png", help="tip twist vs base twist (paper Fig. 7 "
                                                      "style), unstable branches dashed")
    p.set_defaults(run=run)


def run(args) -> int:
    check_outputs(args, "plot")
    from ..analysis.snap import snap_map
    robot = load_robot(args.robot)
    tube = None
    if args.tube is not None and robot.n >= 2:  # (a one-tube robot: the library says why not)
        if not 2 <= args.tube <= robot.n:
            raise InputError("--tube", f"must be 2..{robot.n} (tube 1 is the reference)")
        tube = args.tube - 1
    snap = snap_map(robot, floats(args.beta, "--beta", robot.n),
                    alpha=floats(args.alpha, "--alpha", robot.n), tube=tube,
                    loads=loads_from_args(args), model=args.model)
    if args.plot:
        from ..io.robot_figures import plot_snap_map
        plot_snap_map(snap, args.plot)
    if args.json:
        print_json(snap.to_dict())
    else:
        d = snap.to_dict()
        print("snap-free" if d["snap_free"] else "snaps: " + ", ".join(
            f"sweeping {way} at {', '.join(f'{v:.1f}' for v in d[f'snaps_{way}_deg'])} deg"
            for way in ("up", "down") if d[f"snaps_{way}_deg"]))
        if d["folds_deg"]:
            print("folds of the equilibrium curve at "
                  + ", ".join(f"{v:.1f}" for v in d["folds_deg"]) + " deg")
        print(f"{d['unstable_points']} of {d['curve_points']} equilibria on the curve unstable; "
              f"max tip twist lag {np.degrees(np.max(np.abs(snap.lag))):.1f} deg")
    return EXIT_OK
