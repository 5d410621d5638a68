"""`ctr validate` (model against measured tips) and `ctr calibrate` (fit the robot to them)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .. import __version__
from ..calibration.fit import LOSSES, calibrate, format_parameters
from ..calibration.parametrisation import FIT_GROUPS, parse_fit
from ..calibration.validation import validate
from ..calibration.datasets import FORMATS, Dataset, load_dataset
from ..description.errors import InputError
from ..description.loads import ENCODER_TOLERANCE
from ..io.batch_files import write_table
from ..description.robot_file import (MeasurementModel, load_measurement_model, load_robot,
                                      robot_to_toml)
from .main import EXIT_NOT_CONVERGED, EXIT_OK, add_model_options, add_robot_argument, check_outputs, print_json


def _data_options(p):
    add_robot_argument(p)
    p.add_argument("--data", metavar="FILE", required=True, help="measured configurations")
    p.add_argument("--format", default="csv", choices=FORMATS,
                   help="ha-dupont: the Ha & Dupont tracker file (mm, its column map); csv: "
                        "header alpha_1..n, beta_1..n, x, y, z [, tx, ty, tz] [, time] in SI "
                        "(default)")
    p.add_argument("--rows", metavar="A:B", help="only data rows A..B-1 (0-based, time order)")
    p.add_argument("--every", metavar="K", type=_positive_int, default=1,
                   help="only every K-th row (after --rows), for speed; the solves follow the "
                        "recorded actuations between them (the branch of the dense rows)")
    p.add_argument("--encoder-tolerance", metavar="M", type=_nonnegative,
                   default=ENCODER_TOLERANCE,
                   help="rows that break beta <= 0 or telescoping by at most this much (m, "
                        f"default {ENCODER_TOLERANCE:g}) are projected and flagged; beyond it "
                        "a row is invalid, reported, and not used")
    add_model_options(p)
    p.add_argument("--no-actuation", action="store_true",
                   help="ignore ROBOT's [actuation] table: the commanded rotations and "
                        "translations are the tubes' own")
    p.add_argument("--no-sensor", action="store_true",
                   help="ignore ROBOT's [sensor] table: compare the tube tip itself")
    p.add_argument("--no-loads", action="store_true",
                   help="ignore ROBOT's [loads] table: solve unloaded")


def register(sub):
    p = sub.add_parser(
        "validate", help="compare the model's tips with measured ones",
        description="Solve every configuration of FILE in time order (each warm-started from "
                    "the previous one) and report the tip position error (mm in the text, m in "
                    "JSON under tip_error) and the tip tangent error (deg).")
    _data_options(p)
    p.add_argument("--plot", metavar="FILE.png", help="figure: error distribution, "
                                                      "measured vs predicted tips")
    p.add_argument("--out", metavar="ROWS.csv",
                   help="per row: row, line, predicted x,y,z and measured_x..z (m), tip_error "
                        "(m), converged, stable, flagged (projected or invalid actuation)")
    p.set_defaults(run=run_validate)

    p = sub.add_parser(
        "calibrate", help="fit robot parameters to measured tips (scipy least_squares, AD Jacobian)",
        description="Nonlinear least squares over the training part of FILE (a contiguous time "
                    "split: the first --train-fraction of the rows; the rest is held out) with "
                    "AD sensitivities of the forward solutions. Writes the calibrated robot.")
    _data_options(p)
    p.add_argument("--fit", metavar="PARAMS", required=True,
                   help=f"comma-separated groups: {', '.join(FIT_GROUPS)}")
    p.add_argument("--out", metavar="CALIBRATED.toml", required=True,
                   help="the calibrated robot file to write")
    p.add_argument("--name", help="robot name in the written file (default: the file's stem)")
    p.add_argument("--train-fraction", type=_fraction, default=0.7,
                   help="first fraction of the rows used for training (default 0.7; 1: all "
                        "rows, nothing held out)")
    p.add_argument("--fit-every", metavar="K", type=_positive_int, default=1,
                   help="fit on every K-th training row only (errors use every training row)")
    p.add_argument("--tangent-weight", metavar="M_PER_RAD", type=_nonnegative, default=0.0,
                   help="weight (m per rad) of the tip tangents in the fit (default 0: "
                        "positions only)")
    p.add_argument("--loss", default="l2", choices=LOSSES,
                   help="l2 (least squares, default) or soft-l1 (about the sum of the tip "
                        "errors: robust to rows no quasistatic model reproduces)")
    p.add_argument("--loss-scale", metavar="M", type=_positive,
                   help="soft-l1: error (m) where the loss turns linear (default 0.001)")
    p.add_argument("--max-iter", type=_positive_int, default=30, metavar="N",
                   help="most iterations of the fit (default 30)")
    p.add_argument("--plot", metavar="FILE.png", help="figure of the held-out validation")
    p.set_defaults(run=run_calibrate)


def _checked(convert, ok, what: str):
    """An argparse type: ``convert(text)`` where ``ok`` accepts it; else the error
    'must be WHAT' (argparse names the option)."""
    def parse(text):
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got '{text}'")
        return value
    return parse


_positive_int = _checked(int, lambda v: v >= 1, "an integer >= 1")
_positive = _checked(float, lambda v: 0 < v < math.inf, "a finite number > 0")
_fraction = _checked(float, lambda v: 0 < v <= 1, "a number in (0, 1]")
_nonnegative = _checked(float, lambda v: 0 <= v < math.inf, "a finite number >= 0")


def _rows(text: str | None) -> slice:
    if text is None:
        return slice(None)
    try:
        a, b = (int(v) if v.strip() else None for v in text.split(":"))
        if (a is not None and a < 0) or (b is not None and b < 0):
            raise ValueError
        return slice(a, b)
    except ValueError:
        raise InputError("--rows", f"must be A:B (0-based data rows, B excluded, both >= 0), "
                                   f"got '{text}'") from None


def _load(args) -> Dataset:
    data = load_dataset(args.data, args.format, option="--data")
    data = data.subset(_rows(args.rows))
    if len(data) == 0:
        raise InputError("--rows", f"selects no rows of '{args.data}' ({args.rows})")
    return data.every(args.every)


def _mm(stats: dict) -> str:
    return (f"mean {1e3 * stats['mean']:.3f} mm, median {1e3 * stats['median']:.3f} mm, "
            f"RMS {1e3 * stats['rms']:.3f} mm, max {1e3 * stats['max']:.3f} mm")


def _deg(stats: dict | None) -> str:
    if stats is None:
        return "(no tangents in the data)"
    return (f"mean {stats['mean']:.3f} deg, median {stats['median']:.3f} deg, "
            f"RMS {stats['rms']:.3f} deg, max {stats['max']:.3f} deg")


def _print_validation(label: str, summary: dict):
    print(f"{label}: {summary['rows']} configurations ({summary['failed']} failed)")
    print(f"  tip position error  {_mm(summary['tip_error'])}")
    print(f"  tip tangent error   {_deg(summary['tangent_error_deg'])}")


def _measurement(args) -> tuple[MeasurementModel, str | None]:
    """ROBOT's optional tables (less those switched off), and where its play came from
    (its [actuation] table, or None)."""
    m = load_measurement_model(args.robot)
    backlash = None if args.no_actuation else m.backlash
    return MeasurementModel(backlash, None if args.no_sensor else m.sensor,
                            None if args.no_loads else m.loads), \
        None if backlash is None else "[actuation] table"


def _describe(m: MeasurementModel, source) -> list[str]:
    out = []
    bl = m.backlash
    if bl is not None and any(bl.alpha):
        out.append(f"rotational backlash (from {source}): "
                   + ", ".join(f"{math.degrees(v):.2f}" for v in bl.alpha) + " deg")
    if bl is not None and any(bl.beta):
        out.append(f"translational play (from {source}): "
                   + ", ".join(f"{1e3 * v:.3f}" for v in bl.beta) + " mm")
    if bl is not None and bl.delay:
        out.append(f"delay of the measurement behind the commands (from {source}): "
                   f"{1e3 * bl.delay:.1f} ms")
    if m.sensor is not None:
        out.append("sensor offset (x, y, along the tangent): "
                   + ", ".join(f"{1e3 * v:.3f}" for v in m.sensor.offset) + " mm")
    if m.loads is not None:
        out.append("distributed force (base frame): "
                   + ", ".join(f"{v:.4g}" for v in m.loads.distributed_force) + " N/m")
    return out


def run_validate(args) -> int:
    check_outputs(args, "plot", "out")
    robot = load_robot(args.robot)
    meas, backlash_source = _measurement(args)
    data = _load(args)
    result = validate(robot, data, backlash=meas.backlash, sensor=meas.sensor, loads=meas.loads,
                      model=args.model, method=args.method, tolerance=args.encoder_tolerance)
    summary = result.summary()
    summary["model"] = args.model
    summary["actuation_source"] = backlash_source
    if args.plot and result.converged.any():  # (a figure of the rows validated)
        from ..io.validation_figures import plot_validation
        plot_validation(result, args.plot)
    if args.out:
        write_table(args.out, result.table())
    summary["converged"] = not summary["failed"]
    if summary["failed"]:  # (said with the JSON too: the errors are over the other rows)
        invalid = [why for why in result.invalid if why]
        unsolved = [line for line, ok, why in zip(data.lines, result.converged, result.invalid)
                    if not ok and not why]
        summary["error"] = (
            f"{summary['failed']} configurations could not be used (the errors are over the "
            "others)" + (f"; no equilibrium found at lines {', '.join(map(str, unsolved[:10]))}"
                         if unsolved else "")
            + (f"; {len(invalid)} invalid actuation(s): {invalid[0]}"
               + (" ..." if len(invalid) > 1 else "") if invalid else ""))
    if args.json:
        print_json(summary)
    else:
        _print_validation(f"{robot.name} on {data.source}", summary)
        if summary["projected"] or summary["invalid"]:
            print(f"  {summary['projected']} row(s) with encoder-level violations of the "
                  f"actuation limits projected, {summary['invalid']} invalid (beyond "
                  f"{1e3 * args.encoder_tolerance:g} mm; not used)")
        print("  worst rows: " + ", ".join(f"line {w['line']} {1e3 * w['tip_error']:.2f} mm"
                                           for w in summary["worst"][:3]))
        for line in _describe(meas, backlash_source):
            print("  " + line)
        print(f"  {summary['seconds']:.1f} s")
    if summary["failed"]:
        print(f"not converged: {summary['error']}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK


def run_calibrate(args) -> int:
    check_outputs(args, "plot", "out")
    if args.plot and args.train_fraction >= 1:
        raise InputError("--plot", "draws the held-out rows, and --train-fraction 1 holds none "
                                   "out: give a --train-fraction below 1, or drop --plot")
    parse_fit(args.fit)  # a bad --fit fails before any work
    if args.loss_scale is not None and args.loss == "l2":
        raise InputError("--loss-scale", "acts only with --loss soft-l1 (l2 has no scale): "
                                         "drop it, or add --loss soft-l1")
    args.loss_scale = 1e-3 if args.loss_scale is None else args.loss_scale
    robot = load_robot(args.robot)
    meas, _ = _measurement(args)
    out = Path(args.out)
    if out.suffix != ".toml":
        raise InputError("--out", f"must be a .toml robot file, got '{args.out}'")
    data = _load(args)
    if args.train_fraction < 1:
        if len(data) < 2:
            raise InputError("--data", "needs at least 2 configurations (a training and a "
                                       "held-out part)")
        train, test = data.split(args.train_fraction)
        held = f"rows {test.rows[0]}-{test.rows[-1]} held out ({len(test)} rows)"
    else:
        train, test = data, None
        held = "nothing held out"
    split = (f"contiguous time split of {len(data)} rows: data rows {train.rows[0]}-"
             f"{train.rows[-1]} train (fitted on every {args.fit_every}: "
             f"{len(train.every(args.fit_every))} rows), {held}")
    name = args.name or out.stem
    # (the reported training error is over every training row, not only the fitted ones)
    result = calibrate(robot, train, args.fit, test=test, model=args.model,
                       method=args.method, tangent_weight=args.tangent_weight, loss=args.loss,
                       loss_scale=args.loss_scale, backlash=meas.backlash, sensor=meas.sensor,
                       loads=meas.loads, max_iter=args.max_iter, fit_every=args.fit_every,
                       tolerance=args.encoder_tolerance, name=name, split=split)
    measurement = MeasurementModel(result.backlash, result.sensor, result.loads)
    out.write_text(_header(args, robot, result) + robot_to_toml(result.robot, measurement)
                   + "\n")
    if args.plot and result.test.converged.any():  # (a figure of the rows validated)
        from ..io.validation_figures import plot_validation
        plot_validation(result.test, args.plot, title=f"{name}: held-out rows")
    if args.json:
        report = result.to_dict()
        report["out"] = str(out)
        print_json(report)
    else:
        print(f"calibrated {robot.name} -> {out} ({result.seconds:.0f} s, "
              f"{len(result.history) - 1} iterations, loss {result.loss})")
        for line in _describe(measurement, "the fit"):
            print(line)
        print(f"split: {split}")
        print("fitted values +- standard errors (Gauss-Newton covariance):")
        print("\n".join(format_parameters(result.parameters)))
        for note in result.notes:
            print(f"  note: {note}")
        _print_unused(result.unused)
        _print_validation("train", result.train.summary())
        if result.test is not None:
            _print_validation("held-out", result.test.summary())
    return EXIT_OK


def _print_unused(unused):
    if unused:
        print(f"  {len(unused)} training row(s) left out of the fit: "
              + "; ".join(f"line {u['line']} ({u['why']})" for u in unused[:5])
              + ("; ..." if len(unused) > 5 else ""))


def _command(args) -> str:
    """The ctr calibrate command line that reproduces ``args`` (non-default options only)."""
    parts = ["ctr calibrate", str(args.robot), "--data", str(args.data), "--format", args.format,
             "--fit", args.fit, "--out", str(args.out)]
    defaults = {"rows": None, "every": 1, "model": "multi", "method": "shooting",
                "train_fraction": 0.7, "fit_every": 1, "tangent_weight": 0.0, "loss": "l2",
                "loss_scale": 1e-3, "max_iter": 30, "name": None,
                "encoder_tolerance": ENCODER_TOLERANCE}
    for flag in ("no_sensor", "no_loads"):
        if getattr(args, flag):
            parts.append(f"--{flag.replace('_', '-')}")
    for key, default in defaults.items():
        value = getattr(args, key)
        if value != default:
            parts += [f"--{key.replace('_', '-')}", str(value)]
    if args.no_actuation:
        parts.append("--no-actuation")
    return " ".join(parts)


def _header(args, robot, result) -> str:
    lines = [
        f"# Calibrated by `ctr calibrate` (ctr_casadi {__version__}) from the robot "
        f"'{robot.name}':",
        f"#   {_command(args)}",
        f"# data: {Path(args.data).name} (--format {args.format}); {result.split}",
        f"# fitted: {', '.join(result.groups)}; loss {result.loss}"
        + (f" (scale {args.loss_scale:g} m)" if result.loss != "l2" else "")
        + f"; tangent weight {args.tangent_weight:g} m/rad; model {args.model}, "
          f"method {args.method}",
        "# Actuator offsets are folded into the tubes: an alpha offset as a rotation of the",
        "# tube's precurvature vectors, a beta offset as a change of its proximal section's",
        "# length.",
    ]
    for label, val in (("train", result.train), ("held-out", result.test)):
        if val is not None:
            s = val.summary()
            lines.append(f"# {label} tip error: {_mm(s['tip_error'])}")
    if result.backlash is not None:
        if any(result.backlash.alpha) or "backlash" in result.groups:
            lines += ["# rotational backlash (play half-width per tube): "
                      + ", ".join(f"{math.degrees(v):.3f}" for v in result.backlash.alpha)
                      + " deg"]
        if result.backlash.delay:
            lines += [f"# delay of the measured tips behind the commands: "
                      f"{1e3 * result.backlash.delay:.1f} ms"]
        if any(result.backlash.beta):
            lines += ["# translational play (half-width per tube): "
                      + ", ".join(f"{1e3 * v:.3f}" for v in result.backlash.beta) + " mm"]
    if result.sensor is not None:
        lines += ["# sensor offset (innermost tube's frame; x, y, along the tangent): "
                  + ", ".join(f"{1e3 * v:.3f}" for v in result.sensor.offset) + " mm"]
    if result.loads is not None:
        lines += ["# distributed force (base frame): "
                  + ", ".join(f"{v:.4g}" for v in result.loads.distributed_force) + " N/m"]
    tables = [(t, f) for t, f, v in (("[actuation]", "--no-actuation", result.backlash),
                                      ("[sensor]", "--no-sensor", result.sensor),
                                      ("[loads]", "--no-loads", result.loads)) if v is not None]
    if tables:
        lines += [f"# (the {', '.join(t for t, _ in tables)} table{'s' * (len(tables) > 1)} "
                  f"below: ctr validate applies {'them' if len(tables) > 1 else 'it'}; "
                  f"{', '.join(f for _, f in tables)} switch{'es' * (len(tables) == 1)} "
                  f"{'them' if len(tables) > 1 else 'it'} off)"]
    lines.append("# fitted values +- standard errors (display units):")
    lines += ["#" + line[1:] for line in format_parameters(result.parameters)]
    lines += [f"# note: {n}" for n in result.notes]
    lines += [f"# left out of the fit: line {u['line']} ({u['why']})" for u in result.unused]
    # (a line break in a path or name given would end the comment: the file would not read)
    return "".join(line.replace("\r", "\\r").replace("\n", "\\n") + "\n" for line in lines)


__all__ = ["register"]
