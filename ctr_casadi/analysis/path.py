"""Following the equilibrium along an actuation path, as a robot would.

Each step is solved warm-started from the last equilibrium reached. A step is *accepted*
when its solve converges, (with ``check_stability``) to a Jacobi-stable equilibrium, and
(with ``accept``) to one the caller finds smooth. A step that is not is re-done in
``refine`` sub-steps (a coarse step can fail where the path is merely steep); if that fails
too the robot *snaps*: where the branch has folded or turned unstable, the stable
equilibrium it goes to is found from other starts (`snap_target`). One follower serves
`stability.solve_stable`, the snap map's sweeps (`snap`) and the design sweeps (`sweep`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backend.progress import progress as show_progress
from ..description.checks import flag, function, instance, integer, real_array
from ..description.errors import InputError
from ..description.loads import Loads, check_actuation
from ..description.robot import Robot
from ..solvers.result import Solution
from ..solvers.solve import snap_starts, solve
from .stability import Stability, stability


@dataclass(frozen=True)
class PathStep:
    """One step of `follow_path`."""

    index: int
    """The row of the path."""
    solution: Solution
    """The step's equilibrium (``converged=False`` where none was found)."""
    stability: Stability | None
    """Its stability, where it was tested."""
    snapped: bool
    """The step was not accepted: the robot left its branch here."""


def snap_target(robot, alpha, beta, loads, model, method, previous):
    """A stable equilibrium at q from starts other than the lost branch:
    ``(solution, stability)``, or None. The starts are those of the forward solve's snapping
    path (`solve.snap_starts`: a cold start, and the equilibria with the inner tubes turned
    by each of `SNAP_TURNS`), here full solves (with their fallbacks) and the first stable
    one taken."""
    def solve_at(a, start):
        sol = solve(robot, a, beta, loads, model=model, method=method, guess=start,
                    raise_on_failure=False)
        return sol if sol.converged else None
    for cand in snap_starts(alpha, previous, solve_at):
        st = stability(cand)
        if st.stable:
            return cand, st
    return None


def relative_tip_twist(sol, k: int) -> float:
    """The tip twist of tube ``k`` relative to the outer tube's, ``theta_k(d_k) -
    theta_1(d_1)`` (rad), of the solution ``sol``."""
    return float(sol.twist_tip[k] - sol.twist_tip[0])


def smooth(new, st, old, da) -> bool:
    """A step of a path is smooth (the robot stayed on its branch) when every tube's tip
    twist relative to the outer tube's moved by at most ``0.5 rad + 4 max |da|``: a snap
    turns a tube by about a half turn or more."""
    if old is None:
        return True
    rel_new = new.twist_tip[1:] - new.twist_tip[0]
    rel_old = old.twist_tip[1:] - old.twist_tip[0]
    return bool(np.all(np.abs(rel_new - rel_old) <= 0.5 + 4 * np.max(np.abs(da), initial=0)))


def follow_path(robot, alphas, beta, loads: Loads | list, *, model: str = "multi",
                method="shooting", guess: Solution | None = None, check_stability: bool = True,
                accept=None, refine: int = 0, judge_first: bool = True, on_attempt=None):
    """Follow the equilibrium through the rotations ``alphas`` (rows) at ``beta`` under
    ``loads`` (one `Loads`, or one per row), from ``guess``; yields a `PathStep` per row.

    ``accept(new, stability, previous, dalpha)``: whether a converged (and, with
    ``check_stability``, stable) step is smooth; ``judge_first=False`` takes the first row
    as it is solved (the start of a sweep); ``on_attempt(solution, stability)`` sees every
    solve, sub-steps included (its stability None where it did not converge)."""
    instance(robot, Robot, "robot")
    if not isinstance(loads, (list, tuple)):
        instance(loads, Loads, "loads")
    if guess is not None:
        instance(guess, Solution, "guess")
    flag(check_stability, "check_stability")
    flag(judge_first, "judge_first")
    integer(refine, "refine", 0)
    function(accept, "accept")
    function(on_attempt, "on_attempt")
    alphas = real_array(alphas, finite=False)
    alphas = None if alphas is None else np.atleast_2d(alphas)
    if alphas is None or alphas.ndim != 2 or alphas.shape[1] != robot.n or not len(alphas):
        raise InputError("alphas", f"must be rows of {robot.n} rotations (rad), one per step")
    if isinstance(loads, (list, tuple)) and (len(loads) != len(alphas) or not all(
            isinstance(lo, Loads) for lo in loads)):
        raise InputError("loads", f"one Loads, or one per row: {len(alphas)} rows, "
                                  f"{len(loads)} loads")
    sol, prev_a, prev_lo = guess, None, None

    def attempt(a, lo, start):
        new = solve(robot, a, beta, lo, model=model, method=method, guess=start,
                    raise_on_failure=False)
        st = stability(new) if new.converged and check_stability else None
        if on_attempt is not None:
            on_attempt(new, st)
        return new, st

    def accepted(new, st, old, da):
        return new.converged and (not check_stability or st.stable) and (
            accept is None or accept(new, st, old, da))

    for j, a in enumerate(alphas):
        lo = loads if isinstance(loads, Loads) else loads[j]
        new, st = attempt(a, lo, sol)
        da = np.zeros_like(a) if prev_a is None else a - prev_a
        snapped = False
        if (judge_first or j > 0) and not accepted(new, st, sol, da):
            refined = False
            if refine and sol is not None and prev_a is not None:
                cur, refined = sol, True  # (the rotations and the loads in sub-steps)
                for f in np.arange(1, refine + 1) / refine:
                    cand, st = attempt(prev_a + f * da, prev_lo.toward(lo, f), cur)
                    if not accepted(cand, st, cur, da / refine):
                        refined = False
                        break
                    cur = cand
                if refined:
                    new = cur
            if not refined:  # folded, unstable or jumped: where does the robot snap to?
                snapped = True
                if not (new.converged and (not check_stability or
                                           (st is not None and st.stable))):
                    found = snap_target(robot, a, beta, lo, model, method, sol)
                    if found is not None:
                        new, st = found
        if new.converged:
            sol = new
        prev_a, prev_lo = a, lo
        yield PathStep(j, new, st, snapped)


@dataclass(frozen=True)
class StablePath:
    """The result of following the actuation path to a stable equilibrium."""

    solution: Solution
    stability: Stability
    snaps: tuple[dict, ...]
    """Where the followed branch lost stability or folded: ``t`` along the path, the
    actuation there and the tip jump (m) to the branch the robot snapped to."""
    complete: bool = True
    """The path reached the requested actuation and loads (``solution`` is there); False
    where it ended before, with no stable equilibrium to snap to (``solution`` is then the
    last equilibrium on the way, not an answer at the requested q)."""

    @property
    def reached(self) -> bool:
        """The robot goes to ``solution``: the path is complete and ends stable."""
        return self.complete and self.stability.stable

    def to_dict(self) -> dict:
        return {"snaps": list(self.snaps), "complete": self.complete}


def solve_stable(robot, alpha, beta, loads: Loads | None = None, *, model: str = "multi",
                 method="shooting", steps: int = 24) -> StablePath:
    """Follow the path from the unloaded robot with aligned tubes (alpha_i = alpha_1, a
    unique stable equilibrium) to ``(alpha, beta, loads)`` (`follow_path`, ``steps``
    steps, each `smooth` or re-done in 4 sub-steps). Where the branch folds, turns unstable
    or jumps, the robot snaps: the stable equilibrium found from other starts is followed
    on."""
    instance(robot, Robot, "robot")
    loads = instance(Loads() if loads is None else loads, Loads, "loads")
    integer(steps, "steps")
    alpha, beta = check_actuation(robot, alpha, beta)
    aligned = np.full_like(alpha, alpha[0])
    ts = np.linspace(0, 1, steps + 1)
    path = [aligned + t * (alpha - aligned) for t in ts]
    snaps, sol, st = [], None, None
    for step in show_progress(follow_path(robot, path, beta, [loads.scaled(t) for t in ts],
                                          model=model, method=method, accept=smooth, refine=4),
                              total=steps + 1, desc="stable path", unit="step"):
        where = {"t": float(ts[step.index]), "alpha": path[step.index].tolist()}
        if step.snapped:
            if step.stability is None or not step.stability.stable:  # nowhere to snap to
                last = step.solution if step.solution.converged else sol
                complete = step.index == steps and step.solution.converged
                return StablePath(last, step.stability or stability(sol), tuple(snaps + [
                    {**where, "tip_jump": None,
                     "message": "no stable equilibrium found after the fold"}]), complete)
            jump = None if sol is None else float(np.linalg.norm(step.solution.tip_position
                                                                 - sol.tip_position))
            snaps.append({**where, "tip_jump": jump})
        sol, st = step.solution, step.stability
    return StablePath(sol, st, tuple(snaps))


__all__ = ["PathStep", "StablePath", "follow_path", "relative_tip_twist", "smooth",
           "snap_target", "solve_stable"]
