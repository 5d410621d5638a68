"""The `ctr` command line.

Exit codes: 0 success; 1 a solve did not converge (or, in a batch, some rows
failed: every row is still written); 2 bad input (the message names the field);
3 an internal error (set CTR_DEBUG=1 for the traceback); 130 interrupted (Ctrl-C); 141 the
reader of stdout went away (`ctr ... | head`: quietly, as a process SIGPIPE ends).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import warnings
from pathlib import Path

import numpy as np

from .. import __version__
from ..description.errors import ConvergenceError, InputError
from ..description.loads import Loads, PointForce
from ..description.robot_file import shipped_robots
from ..discretisation.strategies import METHODS
from ..model.mechanics import MODELS
from ..io.paths import check_output_path
from ..io.reports import json_text

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_INPUT, EXIT_INTERNAL = 0, 1, 2, 3
EXIT_BROKEN_PIPE = 128 + 13  # (SIGPIPE: what the shell reports for `yes | head`'s yes)


class Parser(argparse.ArgumentParser):
    """argparse with errors that name the option and exit with code 2 (no traceback); it
    knows the option of each argument, to name it in the library's errors (`option_for`)."""

    #: Library parameters whose option has another name.
    ALIASES = {"groups": "--fit", "train": "--data", "fmt": "--format",
               "snap_free_beta": "--snap-free-at", "loads.tip_frame": "--tip-frame",
               "samples_alpha": "--samples", "out_dir": "--out",
               "tolerance": "--encoder-tolerance", "shooting.max_step": "--max-step"}

    def __init__(self, *args, **kwargs):
        self.options: dict[str, str] = {}  # argument (dest) -> its long option
        super().__init__(*args, **kwargs)

    def add_argument(self, *names, **kwargs):
        action = super().add_argument(*names, **kwargs)
        longs = [s for s in action.option_strings if s.startswith("--")]
        if longs:
            self.options[action.dest] = longs[0]
        return action

    def option_for(self, field: str) -> str:
        """The ``field`` of a library error (Python parameter names, e.g. ``strain_limit``
        or ``beta_min/beta_max``) as this command's options; other fields (a file and
        line, say) as they are."""
        parts = field.split("/")
        names = [self.ALIASES.get(part, self.options.get(part)) for part in parts]
        return field if None in names else "/".join(names)

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_INPUT, f"error: {message}\n")


def floats(text: str | None, option: str, size: int | None = None) -> np.ndarray | None:
    """Parse 'A,B,C' for ``option``; InputError naming the option otherwise."""
    if text is None:
        return None
    try:
        values = np.array([float(v) for v in text.split(",")], dtype=float)
    except ValueError:
        raise InputError(option, f"must be comma-separated numbers, got '{text}' "
                                 f"(write negative values as {option}=-0.01,-0.02)") from None
    if not np.all(np.isfinite(values)):
        raise InputError(option, f"must be finite numbers, got '{text}'")
    if size is not None and values.size != size:
        raise InputError(option, f"needs {size} comma-separated values, got {values.size}")
    return values


def add_robot_argument(p: argparse.ArgumentParser):
    p.add_argument("robot", metavar="ROBOT",
                   help="robot file (.toml) or a shipped robot's name "
                        f"({', '.join(shipped_robots())})")


def add_model_options(p: argparse.ArgumentParser, method: bool = True):
    """--model (and --method) with their allowed values; --json."""
    p.add_argument("--model", default="multi", choices=list(MODELS),
                   help="mechanics: multi (the paper's multi-tube model, default), single "
                        "(single-tube approximation: no torsion), rigid (torsionally rigid "
                        "tubes)")
    if method:
        p.add_argument("--method", default="shooting", choices=list(METHODS),
                       help="discretisation of the boundary value problem: shooting (single "
                            "shooting, default) or collocation (orthogonal collocation)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")


def add_load_options(p: argparse.ArgumentParser):
    p.add_argument("--tip-force", metavar="FX,FY,FZ", help="tip force, N (base frame)")
    p.add_argument("--tip-moment", metavar="MX,MY,MZ", help="tip moment, N m (base frame)")
    p.add_argument("--tip-frame", action="store_true",
                   help="read --tip-force/--tip-moment in the tip frame (the innermost tube's "
                        "material frame R(L) Rz(theta_n(L)), which turns with it)")
    p.add_argument("--distributed-force", metavar="FX,FY,FZ", help="force per length, N/m")
    p.add_argument("--distributed-moment", metavar="MX,MY,MZ", help="moment per length, N m/m")
    p.add_argument("--point-force", metavar="S,FX,FY,FZ", action="append", default=[],
                   help="force at arc length S: S in m, FX,FY,FZ in N (base frame); repeatable")


def add_beta_bounds(p: argparse.ArgumentParser):
    p.add_argument("--beta-min", metavar="B1,..,Bn", help="lower bounds on beta, m")
    p.add_argument("--beta-max", metavar="B1,..,Bn", help="upper bounds on beta, m")


def beta_bounds(args, robot) -> dict:
    """``beta_min`` and ``beta_max`` of `add_beta_bounds`' options (None where not given)."""
    return dict(beta_min=floats(args.beta_min, "--beta-min", robot.n),
                beta_max=floats(args.beta_max, "--beta-max", robot.n))


def batch_mode(args, single: tuple[str, ...], why: str,
               batch_only: tuple[str, ...] = ("out", "resume")) -> bool:
    """Whether ``args`` ask for a batch (--batch, which needs --out and refuses the options of
    a single run, ``single``, ``why``); else the options of a batch, ``batch_only``, are refused."""
    if not args.batch:
        refuse_options(args, batch_only, "without --batch")
    elif not args.out:
        raise InputError("--out", "a batch needs --out OUT.csv")
    else:
        refuse_options(args, single, f"with --batch ({why})")
    return bool(args.batch)


def loads_from_args(args, robot=None) -> Loads:
    """The loads of the load options; with ``robot``, a point force no actuation of it can
    reach (``s`` beyond its longest tube) is refused here, not row by row."""
    if args.tip_frame and args.tip_force is None and args.tip_moment is None and \
            not getattr(args, "batch", None):
        raise InputError("--tip-frame", "does nothing without --tip-force or --tip-moment (or "
                                        "a batch's tip load columns): give one, or drop it")

    def vec(name):  # (an option not given: zero)
        value = floats(getattr(args, name), "--" + name.replace("_", "-"), 3)
        return (0.0, 0.0, 0.0) if value is None else tuple(value)
    points = []
    for text in args.point_force:
        v = floats(text, "--point-force", 4)
        if robot is not None and not 0 < v[0] < max(robot.lengths):
            raise InputError("--point-force", f"S = {v[0]:g} m is outside every actuation of "
                                              f"the robot (0 < S < {max(robot.lengths):g} m, its "
                                              "longest tube); the format is S,FX,FY,FZ")
        points.append(PointForce(float(v[0]), tuple(v[1:])))
    return Loads(tip_force=vec("tip_force"), tip_moment=vec("tip_moment"),
                 distributed_force=vec("distributed_force"),
                 distributed_moment=vec("distributed_moment"),
                 point_forces=tuple(points), tip_frame=args.tip_frame)


#: The options that name input files (an output must not overwrite one).
INPUT_FILES = ("batch", "targets", "waypoints", "data")


def check_outputs(args, *dests: str):
    """The output files among ``dests`` (``plot``: a figure) checked before any work: each
    writable, and none of them an input file (the robot's among them) or another output."""
    taken = {Path(v).resolve(): f"the input file of --{d}" for d in INPUT_FILES
             if (v := getattr(args, d, None))}
    if Path(args.robot).is_file():
        taken[Path(args.robot).resolve()] = "the robot file (ROBOT)"
    for dest in dests:
        value = getattr(args, dest, None)
        if value:
            path = check_output_path(value, f"--{dest}", figure=dest == "plot").resolve()
            if path in taken:
                raise InputError(f"--{dest}", f"'{value}' is {taken[path]}: name another file")
            taken[path] = f"the output of --{dest}"


def refuse_empty(args, command: Parser):
    """An error naming the first argument given as an empty text (``--out ''``, a shell
    variable that was not set): taken for one not given, it would be ignored."""
    for dest, value in vars(args).items():
        if value == "" or (isinstance(value, list) and "" in value):
            raise InputError(command.options.get(dest, dest.upper()),
                             "is empty: give a value, or drop the option")


def refuse_options(args, dests, when: str):
    """An error naming the first option among ``dests`` that was given though it does
    nothing ``when`` (a silently ignored option hides a mistake)."""
    for dest in dests:
        if getattr(args, dest, None) not in (None, False):
            raise InputError(dest, f"does nothing {when}; drop it")


def check_columns(header, known, option: str, path):
    """Refuse a column that looks like one the command reads but is not (a misspelt load, a
    tube the robot does not have): it would be ignored and the rows solved without it. The
    tip position an `ik` batch writes (``tip_x``, ..) is no load: it is carried along."""
    known = set(known)
    for name in header:
        if (name not in known and re.match(r"(alpha|beta)_\d+$|(tip|distributed|point)_", name)
                and not re.fullmatch(r"tip_[xyz]", name)):
            raise InputError(option, f"'{path}' has a column '{name}' that this command does "
                                     f"not read (it reads {', '.join(sorted(known))}): rename or "
                                     "remove it")


def print_json(obj):
    """``obj`` as JSON on stdout (`reports.json_text`: numpy values as numbers, a value that is
    not finite as null)."""
    print(json_text(obj))


#: Each command's module (its `register` adds the subparser).
COMMANDS = {"solve": "solve", "ik": "ik", "plan": "ik", "snap": "snap",
            "validate": "validate", "calibrate": "validate", "design": "design",
            "sweep": "design", "compile-path": "compile_path"}


def build_parser(command: str | None = None) -> Parser:
    """The parser; for a known ``command`` only its module is imported (a short batch
    should not pay for importing every command)."""
    from importlib import import_module
    parser = Parser(prog="ctr", description="Concentric tube robot mechanics (ctr_casadi).")
    parser.add_argument("--version", action="version", version=f"ctr_casadi {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    parser.commands = sub
    names = [COMMANDS[command]] if command in COMMANDS else dict.fromkeys(COMMANDS.values())
    for name in names:
        import_module(f".{name}", __package__).register(sub)
    return parser


def main(argv=None) -> int:
    saved = warnings.showwarning
    warnings.showwarning = lambda msg, cat, *a, **k: print(f"warning: {msg}", file=sys.stderr)
    try:
        return _run(argv)
    finally:
        warnings.showwarning = saved


def _run(argv) -> int:
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        parser = build_parser(argv[0] if argv else None)
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage errors exit 2, --help exits 0
        return int(exc.code or 0)
    command = parser.commands.choices[args.command]
    try:
        refuse_empty(args, command)
        return int(args.run(args) or EXIT_OK)
    except InputError as exc:
        print(f"error: {command.option_for(exc.field)}: {exc.message}", file=sys.stderr)
        return EXIT_INPUT
    except ConvergenceError as exc:  # no answer: why (also as the JSON asked for), no result
        if getattr(args, "json", False):
            print_json({"converged": False, "error": str(exc)})
        print(f"not converged: {exc}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    except KeyboardInterrupt:
        rows = getattr(args, "batch", None) or args.command == "sweep"
        print("interrupted" + (": finished rows are on disk (use --resume)" if rows else ""),
              file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout has gone (e.g. `| head`): no traceback
        _stdout_to_devnull()
        return EXIT_BROKEN_PIPE
    except Exception as exc:  # an internal error, not the user's: short message, no traceback
        if os.environ.get("CTR_DEBUG"):
            raise
        print(f"internal error: {type(exc).__name__}: {exc} (set CTR_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


def entry():
    """The `ctr` console script: `main`, then the compiled numerics of what ran on the VM
    are built in the background for the next run (`compiled.compile_in_background`)."""
    code = main()
    from ..backend import compiled
    try:
        compiled.compile_in_background()
    except InputError as exc:  # (bad settings: the command has said so, unless it never read them)
        if code == EXIT_OK:
            print(f"error: {exc.field}: {exc.message}", file=sys.stderr)
            code = EXIT_INPUT
    # Everything is written and closed: skip the interpreter's teardown (~30 ms of
    # freeing CasADi and numpy objects, a tenth of a short batch's run).
    try:  # (stdout to a pipe is buffered: a reader that has gone shows here, `| head`)
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_to_devnull()
        code = EXIT_BROKEN_PIPE
    try:
        sys.stderr.flush()
    except OSError:  # (stderr closed too: nothing left to tell)
        pass
    os._exit(code)


def _stdout_to_devnull():
    """Point stdout at /dev/null (what is still buffered for the reader that went away is
    dropped), so that no later write or flush fails."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # (not a file: nothing to redirect)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)
