"""`ctr design` and `ctr sweep`: pre-curvature design and design-parameter sweeps."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..description.errors import InputError
from ..description.robot import NITI_STRAIN_LIMIT
from ..description.robot_file import load_robot, robot_to_toml
from ..io.batch_files import read_points
from .main import (EXIT_NOT_CONVERGED, EXIT_OK, add_beta_bounds, add_load_options,
                   add_robot_argument, beta_bounds, check_outputs, floats, loads_from_args,
                   print_json)


def register(sub):
    p = sub.add_parser(
        "design", help="choose tube pre-curvatures so that targets are reachable, stably",
        description="One NLP over the design parameters and one actuation per target: the tip "
                    "at every target, joint limits, the strain limit curvature * OD / 2 <= EPS "
                    "and elastic stability (Jacobi test) at every target configuration. "
                    "Objective: the design closest to the initial one (or --objective strain: "
                    "the least bending strain).")
    add_robot_argument(p)
    p.add_argument("--targets", metavar="T.csv", required=True, help="targets file: columns x,y,z (m, output frame)")
    p.add_argument("--vary", action="append", default=[], metavar="PARAM",
                   help="curvature or curved_length (every tube), or a name: TUBE.curvature, "
                        "TUBE.curved_length, TUBE.SECTION.curvature, TUBE.SECTION.ux / uy (with "
                        "--strain-limit=none) (TUBE = t1.. or a tube name); repeatable")
    p.add_argument("--strain-limit", metavar="EPS", default=None,
                   help=f"bending strain limit (default {NITI_STRAIN_LIMIT}, NiTi); 'none' to "
                        "design without it")
    p.add_argument("--objective", default="closest", choices=["closest", "strain"],
                   help="closest: the design nearest the initial one (default); strain: the "
                        "least bending strain")
    add_beta_bounds(p)
    p.add_argument("--snap-free-at", metavar="B1,..,Bn",
                   help="also require the counter-rotated equilibrium (alpha_k = pi) at this "
                        "beta, m, to be stable: a pair then rotates a full turn without snapping")
    add_load_options(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    p.add_argument("--out", metavar="NEW_ROBOT.toml", help="write the designed robot file")
    p.set_defaults(run=run_design)

    p = sub.add_parser(
        "sweep", help="grid over design parameters: workspace, snapping, tip stiffness",
        description="Evaluate every point of a grid over design parameters for its sampled "
                    "workspace, snap-freedom over relative-rotation sweeps and tip stiffness; "
                    "writes DIR/sweep.csv (incrementally) and DIR/sweep.png. Points run in "
                    "parallel (--workers) or on a Dask cluster (--scheduler).")
    add_robot_argument(p)
    p.add_argument("--vary", action="append", default=[], metavar="NAME=START:STOP:COUNT",
                   help="e.g. t1.curvature=2:20:10 (1/m), inner.curved_length=0.05,0.08 (m) "
                        "or middle.2.uy=-5:5:3 (1/m); repeatable")
    p.add_argument("--beta", metavar="B1,..,Bn",
                   help="nominal beta, m, for the snap sweeps and stiffness (default: every distal "
                        "end at the outer tube's full extension)")
    p.add_argument("--samples", type=int, default=12, metavar="N",
                   help="sampled rotations per sampled beta for the workspace (default 12)")
    p.add_argument("--samples-beta", type=int, default=4, metavar="N",
                   help="sampled beta vectors for the workspace (default 4)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the workspace samples (default 0)")
    p.add_argument("--snap-steps", type=int, default=36, metavar="N",
                   help="rotation steps per base turn in the snap sweeps (default 36, at "
                        "least 12: a coarser step can rotate past a snap unseen)")
    p.add_argument("--max-turns", type=float, default=3.0, metavar="T",
                   help="longest snap sweep, in base turns (default 3)")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the points on an existing Dask cluster (tcp://host:port)")
    add_load_options(p)
    p.add_argument("--out", metavar="DIR", default="sweep", help="output folder (default ./sweep)")
    p.add_argument("--resume", action="store_true", help="keep the finished points of DIR/sweep.csv")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(run=run_sweep)


def _strain_limit(text):
    if text is None:
        return NITI_STRAIN_LIMIT
    if str(text).strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:  # (refused below, as a number out of range is)
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise InputError("--strain-limit", f"must be a number > 0 or 'none', got '{text}'")
    return value


def run_design(args) -> int:
    check_outputs(args, "out")
    from ..tasks.design import design
    robot = load_robot(args.robot)
    loads = loads_from_args(args)
    targets = np.array(read_points(args.targets, "--targets"))
    if not args.vary:
        raise InputError("--vary", "give at least one: --vary curvature [--vary curved_length]")
    if args.out and Path(args.out).suffix != ".toml":
        raise InputError("--out", f"the designed robot is a .toml file, got '{args.out}'")
    res = design(robot, targets, args.vary, loads=loads,
                 strain_limit=_strain_limit(args.strain_limit), objective=args.objective,
                 **beta_bounds(args, robot),
                 snap_free_beta=floats(args.snap_free_at, "--snap-free-at", robot.n))
    if res.converged and args.out:
        Path(args.out).write_text(robot_to_toml(res.robot))
    if args.json:  # (a failed design: why, not a design that looks like one)
        print_json(res.to_dict() if res.converged else {"converged": False,
                                                        "error": res.message})
    elif res.converged:  # (a failed design prints only why, on stderr)
        print(f"design converged after {res.rounds} round(s), {res.seconds:.1f} s "
              f"(objective: {res.objective})")
        for t in res.tubes():
            strain = f", strain {100 * t['strain']:.2f} %" if "strain" in t else ""
            print(f"  {t['name']}: curvature {t['curvature']:.6g} 1/m, curved length "
                  f"{1e3 * t['curved_length']:.4f} mm{strain}")
        for k, c in enumerate(res.configurations, start=1):
            st = c.stability
            print(f"  target {k}: error {1e3 * c.error:.2e} mm, "
                  f"{'stable' if st.stable else 'UNSTABLE'} (margin {st.margin:.3g}), alpha "
                  + " ".join(f"{np.degrees(v):.3f}" for v in c.alpha) + " deg, beta "
                  + " ".join(f"{1e3 * v:.3f}" for v in c.beta) + " mm")
        for chk in res.snap_checks:
            print(f"  tube {chk['tube']} counter-rotated at beta "
                  + " ".join(f"{1e3 * v:.3f}" for v in chk["beta"])
                  + f" mm: stable, margin {chk['stability']['margin']:.3g}")
        if args.out:
            print(f"wrote {args.out}")
    if not res.converged:
        print(f"not converged: {res.message}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK


def run_sweep(args) -> int:
    from ..io.sweep_files import sweep
    robot = load_robot(args.robot)
    loads = loads_from_args(args)
    if not args.vary:
        raise InputError("--vary", "give at least one NAME=START:STOP:COUNT, e.g. "
                                   "--vary t1.curvature=2:20:10")
    beta = floats(args.beta, "--beta", robot.n)
    res = sweep(robot, args.vary, args.out, beta=beta, loads=loads, workers=args.workers,
                scheduler=args.scheduler, resume=args.resume, samples_alpha=args.samples,
                samples_beta=args.samples_beta, seed=args.seed, snap_steps=args.snap_steps,
                max_turns=args.max_turns)
    if args.json:
        print_json(res.rows)
    else:
        free = sum(1 for r in res.rows if str(r.get("snap_free")) == "True")
        unseen = sum(1 for r in res.rows if r.get("ok") in (True, "True")
                     and str(r.get("snap_free")) not in ("True", "False"))
        free = f"{free} snap-free" + (f" ({unseen} more not shown either way: the sweeps "
                                       "stopped at --max-turns)" if unseen else "")
        print(f"{len(res.rows)} points ({res.skipped} kept from before), {free}, "
              f"{res.failed} failed, {res.seconds:.1f} s; wrote {res.csv_path}"
              + (f" and {res.figure}" if res.figure else ""))
    return EXIT_OK if res.failed == 0 else EXIT_NOT_CONVERGED
