"""Grid sweeps over design parameters (`ctr sweep`).

Each grid point is a robot (the design parameters of `design.design_variables`, e.g.
``t1.curvature``, set to the point's values) evaluated for

- **workspace**: a fixed, seeded sample of actuations (the same for every point:
  ``samples_beta`` telescoping ``beta`` vectors times ``samples_alpha`` rotations) is
  solved cold; the tips of the converged, Jacobi-stable equilibria are the sampled
  reachable workspace. Reported: their fraction, the volume of their convex hull
  (m^3), the largest distance from the insertion axis and the z range;
- **snap-freedom** at the nominal ``beta``: every tube but the outermost is rotated
  relative to the others, up from 0 until the relative tip twist has covered a full turn
  (every relative orientation of the tips; the transmission winds up first, so this can
  take more than one base turn) or ``max_turns`` base turns, then back down to 0, each
  solve warm-started from the previous one (the path a robot follows). A step *snaps*
  when the followed branch folds (no equilibrium near the last one), turns unstable
  (Jacobi test, `stability.stability`) or the tip jumps: the relative tip twist by more
  than ``0.5 rad + 4 |da|`` (``da`` the base rotation of the step), or the tip position by
  more than ``max(5 % of L, 10 x`` its median step``)``. A coarse step that fails one of
  these is re-done in four sub-steps and counts as a snap only if a sub-step fails too.
  Reported: ``snap_free`` (empty when no snap was met but the sweep stopped at
  ``max_turns`` before the tips met every relative orientation: not shown either way),
  the base rotations of the first snap up and down, the
  smallest stability margin met on the sweeps, the base rotation swept and the relative
  tip twist it covered (less than 360 deg: the sweep stopped at ``max_turns`` before
  seeing every tip orientation);
- **tip stiffness** at the nominal configuration (``alpha = 0``, nominal ``beta``): the
  eigenvalues of the inverse of the 3 x 3 positional tip compliance
  (`sensitivity.jacobian_and_compliance`, by the implicit function theorem), N/m.

The nominal ``beta`` defaults to every tube's distal end at the outermost tube's full
extension (plus 1 mm per tube to keep the ends apart): the largest overlap of the curved
sections, where a pair snaps first.

Points run in parallel (`grid_runner`): locally on a
`concurrent.futures.ProcessPoolExecutor` (2 workers by default, ``workers=1`` runs in this
process) or, with ``scheduler=ADDRESS``, on an existing Dask distributed cluster (``pip
install ctr_casadi[sweep]``). The sweep's files (``sweep.csv`` written as points finish,
resumable, and ``sweep.png``): `io.sweep_files.sweep`.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import product

import numpy as np

from ..analysis.path import follow_path, relative_tip_twist, smooth
from ..analysis.sensitivity import jacobian_and_compliance
from ..analysis.stability import stability
from ..description.checks import instance, integer, real
from ..description.errors import ConvergenceError, CTRError, InputError
from ..description.loads import Loads, check_actuation
from ..description.robot import Robot, RobotWarning
from ..model.mechanics import check_model
from ..solvers.solve import solve
from .design import MIN_SECTION, DesignVariable, design_robot, design_variables, max_strain
from .ik import feasible_beta, joint_bounds, telescoped

METRICS = ("reachable_fraction", "workspace_volume_m3", "reach_radius_m", "z_min_m", "z_max_m",
           "snap_free", "snap_up_deg", "snap_down_deg", "min_margin", "swept_deg",
           "tip_twist_covered_deg", "stiffness_min_N_per_m",
           "stiffness_max_N_per_m", "max_strain")


#: The most points a sweep's grid may have (each takes seconds: 10,000 take hours).
MAX_POINTS = 100_000


#: The fewest snap-sweep steps per base turn (30 deg each): the tip-twist jump a step may
#: make, 0.5 rad + 4 |da|, stays below half a turn, and a snap cannot be rotated past unseen.
MIN_SNAP_STEPS = 12


@dataclass(frozen=True)
class SweepOptions:
    beta: tuple[float, ...]
    loads: Loads = field(default_factory=Loads)
    samples_alpha: int = 12
    samples_beta: int = 4
    seed: int = 0
    snap_steps: int = 36
    max_turns: float = 3.0
    model: str = "multi"


def parse_axis(robot: Robot, text: str) -> tuple[DesignVariable, np.ndarray]:
    """``NAME=START:STOP:COUNT`` (``COUNT`` evenly spaced values) or ``NAME=V1,V2,..`` with
    ``NAME`` a single design parameter such as ``t1.curvature`` or ``inner.curved_length``."""
    name, eq, values = str(text).partition("=")
    if not eq or not values.strip():
        raise InputError("vary", f"'{text}' needs NAME=START:STOP:COUNT or NAME=V1,V2,.. "
                                   "(e.g. t1.curvature=2:20:10)")
    if "." not in name:
        raise InputError("vary", f"'{name}': name one tube's parameter, e.g. t1.{name}")
    variables = design_variables(robot, [name.strip()], strain_limit=None)
    var = variables[0]
    try:
        if ":" in values:
            start, stop, count = values.split(":")
            start, stop, count_i = float(start), float(stop), int(count)
            if count_i < 1 or str(count_i) != count.strip():
                raise ValueError
        else:
            grid = np.array([float(v) for v in values.split(",")])
    except ValueError:
        raise InputError("vary", f"'{text}': values must be START:STOP:COUNT (COUNT an "
                                   "integer >= 1) or comma-separated numbers") from None
    if ":" in values:
        if count_i > MAX_POINTS:
            raise InputError("vary", f"'{text}': at most {MAX_POINTS} values (each point "
                                       "takes seconds)")
        grid = np.linspace(start, stop, count_i) if math.isfinite(start + stop) else [math.inf]
    if not np.all(np.isfinite(grid)):
        raise InputError("vary", f"'{text}': values must be finite")
    if np.any(grid < var.lower - 1e-12) or np.any(grid > var.upper + 1e-12):
        raise InputError("vary", f"'{text}': {var.name} must lie in [{var.lower:g}, "
                                   f"{var.upper:g}]" + (" (m; at least "
                                                        f"{MIN_SECTION} m straight and curved)"
                                                        if var.kind == "curved_length" else ""))
    return var, grid


def nominal_beta(robot: Robot) -> np.ndarray:
    """Every distal end at the outermost tube's full extension (+1 mm per tube)."""
    lo, hi = joint_bounds(robot)
    ends = np.array([robot.lengths[0] + 1e-3 * i for i in range(robot.n)])
    ends = np.minimum(ends, robot.lengths)
    beta = np.clip(ends - robot.lengths, lo, hi)
    return telescoped(robot, beta, lo, hi)


def _samples(robot: Robot, opts: SweepOptions):
    rng = np.random.default_rng(opts.seed)
    lo, hi = joint_bounds(robot)
    betas = [feasible_beta(robot, lo, hi, rng.uniform(0.15, 1.0, robot.n))
             for _ in range(opts.samples_beta)]
    alphas = [rng.uniform(-np.pi, np.pi, robot.n) for _ in range(opts.samples_alpha)]
    return betas, alphas


def _workspace(robot, opts):
    betas, alphas = _samples(robot, opts)
    tips, total = [], 0
    for beta in betas:
        for alpha in alphas:
            total += 1
            sol = solve(robot, alpha, beta, opts.loads, model=opts.model, raise_on_failure=False)
            if sol.converged and stability(sol).stable:
                tips.append(sol.tip_position)
    tips = np.array(tips).reshape(-1, 3)
    volume = 0.0
    if len(tips) >= 4:
        from scipy.spatial import ConvexHull, QhullError
        try:
            volume = float(ConvexHull(tips).volume)
        except (QhullError, ValueError):
            volume = 0.0
    axis = np.asarray(robot.base.rotation)[:, 2]
    rel = tips - np.asarray(robot.base.position)
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=1) if len(tips) else np.zeros(0)
    return {"reachable_fraction": len(tips) / max(total, 1), "workspace_volume_m3": volume,
            "reach_radius_m": float(radial.max()) if len(tips) else 0.0,
            "z_min_m": float(along.min()) if len(tips) else float("nan"),
            "z_max_m": float(along.max()) if len(tips) else float("nan")}


def rotation_sweep(robot, beta, opts, k, path, sol, stop_twist=None):
    """Warm-started solves along base rotations ``path`` of tube ``k`` (`follow_path`);
    returns the angles reached, the snap step indices, the margins, the relative tip twists
    and the last solution. With ``stop_twist``, stops once the relative tip twist has moved
    by it.

    A step is accepted when its solve converges to a Jacobi-stable equilibrium that is
    `path.smooth` (relative tip twists moved by at most ``0.5 rad + 4 |da|``); one that is
    not is re-done in four
    sub-steps (a coarse step can fail where the path is merely steep) and is a *snap* only
    if a sub-step is not smooth either."""
    e_k = np.eye(robot.n)[k]
    snapped, margins, twist, tip, angles = [], [], [], [], []

    def record(new, st):
        if st is not None:
            margins.append(st.margin)

    for step in follow_path(robot, np.asarray(path)[:, None] * e_k, beta, opts.loads,
                            model=opts.model, guess=sol, accept=smooth, refine=4,
                            judge_first=False, on_attempt=record):
        if step.snapped:
            snapped.append(step.index)
        if step.solution.converged:
            sol = step.solution
        if sol is None:
            continue
        angles.append(path[step.index])
        twist.append(relative_tip_twist(sol, k))
        tip.append(sol.tip_position)
        if stop_twist is not None and abs(twist[-1] - twist[0]) >= stop_twist:
            break
    tip = np.array(tip).reshape(-1, 3)
    length = float(np.max(beta + robot.lengths))
    step_tip = np.linalg.norm(np.diff(tip, axis=0), axis=1)
    if step_tip.size:  # a jump of the tip position far beyond its usual step
        jumps = step_tip > max(10 * float(np.median(step_tip)), 0.05 * length)
        snapped = sorted(set(snapped) | {int(i) + 1 for i in np.nonzero(jumps)[0]})
    return np.array(angles), snapped, margins, np.array(twist), sol


def snap_sweeps(robot, beta, opts):
    """Warm-started relative-rotation sweeps of every inner tube, up then back down. The up
    sweep goes on until the relative tip twist has covered a full turn (every relative
    orientation of the tips) or ``max_turns`` base turns."""
    step = 2 * np.pi / opts.snap_steps
    first_up, first_down, margins = None, None, []
    swept, covered = [], []
    for k in range(1, robot.n):
        up = np.arange(0, 2 * np.pi * opts.max_turns + step / 2, step)
        a_up, snaps_up, m_up, tw_up, last = rotation_sweep(robot, beta, opts, k, up, None,
                                                           stop_twist=2 * np.pi)
        if not a_up.size:  # (no equilibrium to start from: nothing to sweep)
            raise ConvergenceError(f"no equilibrium at the nominal beta with tube {k + 1} "
                                   "unturned under these loads: no snap sweep")
        down = a_up[::-1]
        a_dn, snaps_dn, m_dn, _, _ = rotation_sweep(robot, beta, opts, k, down, last)
        margins += m_up + m_dn
        swept.append(float(a_up[-1]) if a_up.size else 0.0)
        covered.append(float(np.ptp(tw_up)) if tw_up.size else 0.0)
        if snaps_up and first_up is None:
            first_up = float(np.degrees(a_up[min(snaps_up)]))
        if snaps_dn and first_down is None:
            first_down = float(np.degrees(a_dn[min(snaps_dn)]))
    if first_up is not None or first_down is not None:
        free = False
    else:  # no snap met: free if every relative tip orientation was, else not shown
        free = True if all(c >= 2 * np.pi for c in covered) else None
    return {"snap_free": free, "snap_up_deg": np.nan if first_up is None else first_up,
            "snap_down_deg": np.nan if first_down is None else first_down,
            "min_margin": float(np.min(margins)) if margins else np.nan,
            "swept_deg": float(np.degrees(min(swept))) if swept else np.nan,
            "tip_twist_covered_deg": float(np.degrees(min(covered))) if covered else np.nan}


def _stiffness(robot, beta, opts):
    sol = solve(robot, np.zeros(robot.n), beta, opts.loads, model=opts.model)
    C = jacobian_and_compliance(sol)["compliance"][:3, :3]
    ev = np.linalg.eigvalsh(0.5 * (C + C.T))
    stiff = 1 / ev[ev > 0]
    return {"stiffness_min_N_per_m": float(stiff.min()), "stiffness_max_N_per_m": float(stiff.max())}


def evaluate_point(task) -> dict:
    """One grid point: ``task = (index, robot, variables, values, options)``; a row dict."""
    index, robot, variables, values, opts = task
    t0 = time.perf_counter()
    row = {"index": index, **{v.name: float(x) for v, x in zip(variables, values)}}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RobotWarning)
            point = design_robot(robot, variables, values)
            beta = np.asarray(opts.beta, dtype=float)
            check_actuation(point, np.zeros(point.n), beta)
            strains = [max_strain(t) for t in point.tubes if t.outer_diameter is not None]
            row["max_strain"] = max(strains) if strains else np.nan
            # (the stiffness first: its solve at the nominal q fails the point, and where
            # it finds no equilibrium the workspace's samples would spend minutes failing)
            row.update(_stiffness(point, beta, opts))
            row.update(_workspace(point, opts))
            row.update(snap_sweeps(point, beta, opts))
        row["ok"], row["error"] = True, ""
    except CTRError as exc:
        row["ok"], row["error"] = False, str(exc)
    except Exception as exc:  # keep the sweep going; say what happened
        if os.environ.get("CTR_DEBUG"):
            raise
        row["ok"], row["error"] = False, f"internal error: {type(exc).__name__}: {exc}"
    row["seconds"] = time.perf_counter() - t0
    return row


@dataclass(frozen=True)
class Grid:
    """A checked grid: the varied parameters with their values, every point (in grid
    order: the last parameter fastest) and the options each point is evaluated with."""

    axes: tuple
    """(`DesignVariable`, values) per varied parameter."""
    points: tuple
    """The grid points, one array of values (one per varied parameter) each."""
    options: SweepOptions

    @property
    def variables(self) -> list[DesignVariable]:
        return [v for v, _ in self.axes]

    @property
    def columns(self) -> list[str]:
        """The columns of a row of `evaluate_point`, in the order a table shows them."""
        return (["index"] + [v.name for v in self.variables] + ["ok"] + list(METRICS)
                + ["seconds", "error"])


def sweep_grid(robot: Robot, axes, *, beta=None, loads: Loads | None = None,
               samples_alpha: int = 12, samples_beta: int = 4, seed: int = 0,
               snap_steps: int = 36, max_turns: float = 3.0, model: str = "multi") -> Grid:
    """The grid of ``axes`` (`parse_axis` answers or ``"NAME=..."`` strings), checked, with
    the options of `SweepOptions` (``beta`` defaults to `nominal_beta`)."""
    loads = instance(Loads() if loads is None else loads, Loads, "loads")
    check_model(model)
    if isinstance(axes, str) or not isinstance(axes, (list, tuple)):
        raise InputError("vary", f"must be a list of NAME=START:STOP:COUNT texts (or parse_axis "
                                 f"answers), got {axes!r}")
    axes = [parse_axis(robot, a) if isinstance(a, str) else a for a in axes]
    if not all(isinstance(a, tuple) and len(a) == 2 and isinstance(a[0], DesignVariable)
               for a in axes):
        raise InputError("vary", "each axis is a NAME=START:STOP:COUNT text or a parse_axis "
                                 "answer (DesignVariable, values)")
    if not axes:
        raise InputError("vary", "give at least one NAME=START:STOP:COUNT, e.g. "
                                   "t1.curvature=2:20:10")
    names = [v.name for v, _ in axes]
    if len(set(names)) != len(names):
        raise InputError("vary", f"a parameter is given twice: {', '.join(names)}")
    counts = {name: integer(value, name, least) for name, value, least in (
        ("samples_alpha", samples_alpha, 1), ("samples_beta", samples_beta, 1),
        ("snap_steps", snap_steps, MIN_SNAP_STEPS))}
    size = int(np.prod([len(vals) for _, vals in axes], dtype=float))
    if size > MAX_POINTS:
        raise InputError("vary", f"the grid has {size:g} points; at most {MAX_POINTS} (each "
                                   "takes seconds): use fewer values")
    beta = check_actuation(robot, np.zeros(robot.n),
                           nominal_beta(robot) if beta is None else beta)[1]
    points = tuple(np.array(p, dtype=float) for p in product(*[vals for _, vals in axes]))
    opts = SweepOptions(beta=tuple(beta.tolist()), loads=loads, seed=integer(seed, "seed", 0),
                        max_turns=real(max_turns, "max_turns", 0, above=True), model=model,
                        **counts)
    return Grid(tuple(axes), points, opts)


@contextmanager
def grid_runner(*, workers: int = 2, scheduler=None):
    """Where a grid's points run, checked (and a cluster connected) before any work: on
    ``workers`` local processes (1: in this process) or, with ``scheduler`` (an address or a
    ``distributed.Client``), on a Dask cluster. Yields ``run(tasks)``, the rows of
    `evaluate_point` in the order they finish; a client made from an address is closed on
    exit."""
    if not isinstance(scheduler, (str, type(None))) and not hasattr(scheduler, "map"):
        raise InputError("scheduler", "must be an address such as tcp://127.0.0.1:8786")
    integer(workers, "workers")
    if scheduler is None:
        yield lambda tasks: _run_local(tasks, workers)
        return
    client = _client(scheduler)
    try:
        yield lambda tasks: _run_dask(tasks, client)
    finally:
        if isinstance(scheduler, str):
            client.close()


def evaluate_grid(robot: Robot, grid: Grid, *, run, skip=()):
    """The rows (`evaluate_point`) of the grid's points but those in ``skip`` (indices), in
    the order they finish, run by ``run`` (`grid_runner`)."""
    skip = set(skip)
    return run([(k, robot, grid.variables, p, grid.options) for k, p in enumerate(grid.points)
                if k not in skip])


def _run_local(tasks, workers):
    if workers <= 1:
        for t in tasks:
            yield evaluate_point(t)
        return
    import multiprocessing
    with ProcessPoolExecutor(max_workers=workers,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(evaluate_point, t) for t in tasks]
        for f in as_completed(futures):
            yield f.result()


def _client(scheduler):
    """A Dask client of ``scheduler`` (an address, or a client as it is)."""
    if not isinstance(scheduler, str):
        return scheduler
    try:
        from distributed import Client
    except ImportError:
        raise InputError("scheduler", "needs dask distributed: pip install "
                                        "'ctr_casadi[sweep]' (or dask[distributed])") from None
    try:
        return Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError("scheduler", f"cannot connect to the Dask scheduler at "
                                        f"'{scheduler}': {exc}") from None


def _run_dask(tasks, client):
    from distributed import as_completed as dask_completed
    for f in dask_completed(client.map(evaluate_point, tasks, pure=False)):
        yield f.result()


__all__ = ["MAX_POINTS", "METRICS", "Grid", "SweepOptions", "evaluate_grid", "evaluate_point", "grid_runner", "nominal_beta",
           "parse_axis", "rotation_sweep", "snap_sweeps", "sweep_grid"]
