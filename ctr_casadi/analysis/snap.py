"""Snap maps: tip twist against base twist over a full turn, with its unstable branches.

Tube ``k`` is rotated by ``a`` relative to the others (``alpha_k = alpha0_k + a``). Two
curves are computed on the forward model's graph:

- the *equilibrium curve*, by pseudo-arclength continuation in the plane of (base
  twist ``a``, tip relative twist ``theta_k(d_k) - theta_1(d_1)``): each step predicts along
  the secant and corrects with Newton on ``[g(w, a); t . (point - predicted) = 0]``, so the
  curve is followed through its folds and its unstable middle branch; every point is
  classified by the Jacobi test (`stability.stability`);
- the *sweeps* a robot makes: ``a`` stepped up from 0 to 2 pi and back, each solve
  warm-started from the last, so the robot follows a stable branch until it folds and
  then snaps. The folds of the equilibrium curve (local extrema of ``a``) are the snap
  angles; the hysteresis is the gap between the up and down snaps. A sweep step is a snap
  where its tip twist jumps far beyond a usual step, or beyond twice a usual step across
  a fold where the curve turns back against the sweep (a maximum of ``a`` sweeping up, a
  minimum sweeping down): small snaps, of a few tens of degrees, are found there.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..backend.newton_kernels import CORRECTOR_PASSES
from ..backend.progress import progress as show_progress
from ..description.checks import instance, integer, real
from ..description.errors import InputError
from ..description.loads import Loads, check_actuation
from ..description.robot import Robot
from ..solvers.solve import TOLERANCE, graph_for, solve
from .path import follow_path, relative_tip_twist
from .stability import stability


@dataclass(frozen=True)
class SnapMap:
    tube: int
    base_twist: np.ndarray
    """(N,) equilibrium curve: rotation of tube k (rad, relative to its start)."""
    tip_twist: np.ndarray
    """(N,) relative tip twist theta_k(d_k) - theta_1(d_1) on the curve (rad)."""
    stable: np.ndarray
    """(N,) Jacobi-stable points of the curve."""
    sweep_up: tuple[np.ndarray, np.ndarray]
    sweep_down: tuple[np.ndarray, np.ndarray]
    snaps_up: tuple[float, ...]
    """Base twists where the upward sweep jumps (rad)."""
    snaps_down: tuple[float, ...]
    folds: tuple[float, ...]
    """Base twists of the folds of the equilibrium curve (rad)."""
    start: float = 0.0
    """The relative base rotation alpha_k - alpha_1 at the start (rad): a torsionally rigid
    robot's relative tip twist is ``start + base_twist``."""

    @property
    def lag(self) -> np.ndarray:
        """(N,) how far the relative tip twist lags the rigid one on the curve (rad)."""
        return self.tip_twist - (self.start + self.base_twist)

    @property
    def hysteresis(self) -> bool:
        return bool(self.snaps_up or self.snaps_down)

    def to_dict(self) -> dict:
        return {"tube": self.tube + 1, "snap_free": not self.hysteresis,
                "start_deg": float(np.degrees(self.start)),
                "snaps_up_deg": np.degrees(self.snaps_up).tolist(),
                "snaps_down_deg": np.degrees(self.snaps_down).tolist(),
                "folds_deg": np.degrees(self.folds).tolist(),
                "unstable_points": int(np.count_nonzero(~self.stable)),
                "curve_points": int(self.stable.size)}


def snap_map(robot: Robot, beta, *, alpha=None, tube: int | None = None,
             loads: Loads | None = None, model: str = "multi", step: float = 0.06,
             sweep_steps: int = 72, max_points: int = 600) -> SnapMap:
    """The snap map of rotating tube ``tube`` (0-based; default the innermost) a full turn."""
    instance(robot, Robot, "robot")
    loads = instance(Loads() if loads is None else loads, Loads, "loads")
    if robot.n < 2:
        raise InputError("robot", f"'{robot.name}' has one tube: a snap map rotates one tube "
                                  "against the others")
    integer(sweep_steps, "sweep_steps")
    integer(max_points, "max_points", 10)
    real(step, "step", 0, 1, above=True, unit="(arclength)")
    # (0-based; tube 0, the outermost, is the reference)
    k = robot.n - 1 if tube is None else integer(tube, "tube", 1, robot.n - 1)
    alpha0, beta = check_actuation(robot, np.zeros(robot.n) if alpha is None else alpha, beta)
    e_k = np.eye(robot.n)[k]
    # The start, first: without an equilibrium there (ConvergenceError), every step of the
    # sweeps would go through every fallback of the forward solve, for minutes.
    sol0 = solve(robot, alpha0, beta, loads, model=model)

    # The sweeps a robot would make (stable branches, snaps where they fold).
    angles = np.linspace(0, 2 * np.pi, sweep_steps + 1)
    sweeps = []
    # (one bar: the two sweeps' steps, then the curve's degrees of base rotation)
    bar = show_progress(total=2 * angles.size + 360, desc="snap map", unit="step")
    for path, name in ((angles, "sweep up"), (angles[::-1], "sweep down")):
        bar.set_postfix_str(name)
        twists = []  # where a step does not converge, the robot snaps
        for point in follow_path(robot, alpha0 + path[:, None] * e_k, beta, loads,
                                 model=model, check_stability=False):
            sol = point.solution
            twists.append(relative_tip_twist(sol, k) if sol.converged else np.nan)
            bar.update()
        sweeps.append((path.copy(), np.array(twists)))
    bar.set_postfix_str("equilibrium curve")
    shown = 0  # degrees of the curve on the bar

    # The equilibrium curve by pseudo-arclength continuation in (a, tip twist).
    graph = graph_for(robot, beta, loads, model, "shooting", previous=sol0.graph_key)
    par0 = graph.par.pack(alpha0, beta, robot.params(), loads.vector())
    dpar = np.zeros_like(par0)
    dpar[k] = 1.0  # (alpha_k is par[k])
    second = solve(robot, alpha0 + 1e-3 * e_k, beta, loads, model=model, guess=sol0)
    pts = [(sol0.w, 0.0), (second.w, 1e-3)]
    curve = [np.array([a, relative_tip_twist(s, k)]) for a, s in ((0.0, sol0), (1e-3, second))]
    inverse = None
    while len(pts) < max_points and curve[-1][0] < 2 * np.pi:
        (w1, a1), (w0, a0) = pts[-1], pts[-2]
        d = curve[-1] - curve[-2]
        t = d / np.linalg.norm(d)
        h = step
        for _ in range(8):  # predict along the secant, correct; halve the step if need be
            frac = h / np.linalg.norm(d)
            start = np.r_[w1 + frac * (w1 - w0), a1 + frac * (a1 - a0)]
            p = np.r_[par0, t, curve[-1] + h * t, dpar]
            out = graph.numeric.corrector(start, inverse, p, k, TOLERANCE, CORRECTOR_PASSES)
            if out.residual <= TOLERANCE:  # (its matrix starts the next point's Broyden steps)
                inverse = out.inverse
                break
            h /= 2
        else:
            break
        w, a = out.w[:-1], float(out.w[-1])
        pts.append((w, a))
        curve.append(np.array([a, float(out.tip[0])]))
        degrees = min(int(np.degrees(a)), 360)
        bar.update(max(0, degrees - shown))
        shown = max(shown, degrees)
    bar.close()
    curve = np.array(curve)
    stable = []
    for w, a in pts:
        sol = _as_solution(robot, alpha0 + a * e_k, beta, loads, model, w, sol0)
        stable.append(sol is not None and stability(sol).stable)
    a_curve = curve[:, 0]
    turns = [i for i in range(1, len(a_curve) - 1)
             if (a_curve[i] - a_curve[i - 1]) * (a_curve[i + 1] - a_curve[i]) < 0]
    up_folds = [a_curve[i] for i in turns if a_curve[i] > a_curve[i - 1]]  # (maxima of a)
    down_folds = [a_curve[i] for i in turns if a_curve[i] < a_curve[i - 1]]
    return SnapMap(k, a_curve, curve[:, 1], np.array(stable, dtype=bool), sweeps[0], sweeps[1],
                   _jumps(*sweeps[0], up_folds), _jumps(*sweeps[1], down_folds),
                   tuple(float(a_curve[i]) for i in turns), float(alpha0[k] - alpha0[0]))


def _as_solution(robot, alpha, beta, loads, model, w, like):
    """The converged equilibrium with unknowns ``w`` as a Solution (a zero-step solve)."""
    sol = solve(robot, alpha, beta, loads, model=model, guess=replace(like, w=w),
                raise_on_failure=False)
    return sol if sol.converged else None


def _jumps(angles, twists, folds):
    """Base twists where a sweep's tip twist jumps: by much more than a usual step, or by
    more than twice one across one of ``folds`` (where the sweep's branch ends)."""
    ok = np.isfinite(twists)
    a, t = angles[ok], twists[ok]
    d = np.abs(np.diff(t))
    typical = np.median(d) if d.size else 0.0

    def across_fold(i):
        lo, hi = sorted((a[i], a[i + 1]))
        return any(lo <= f <= hi for f in folds)
    return tuple(float(a[i + 1]) for i in range(d.size)
                 if d[i] > max(10 * typical, 0.5) or (d[i] > 2 * typical and across_fold(i)))
