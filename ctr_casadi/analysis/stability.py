"""Elastic stability of an equilibrium: the Jacobi (conjugate-point) test on the BVP.

Shoot from the base with the base unknowns ``z`` and evaluate, at every arc length ``s``,
the boundary conditions the robot would have if it ended there: ``b(s) = [tau_i at the
distal end of each non-tip tube (at s while the tube is still present), tip conditions
(n, m and, for the single-tube model, the unloaded moment) at s]``. ``J(s) = db(s)/dz``
is the Jacobian of the shooting map from the base; ``J(0)`` is non-singular. A
*conjugate point* is an ``s`` in ``(0, L]`` where ``det J(s) = 0``; an equilibrium is
stable when there is none (Gilbert, Hendrick & Webster 2016; Ha, Park & Dupont 2016).
The test holds with external loads (dead loads in the base frame and tip-frame follower
loads enter through ``b``) and includes the transmission behind the base, since
``theta_i(0)`` depends on ``z``.

At a conjugate point ``M(s) = J(s) J(0)^-1`` (``M(0) = I``; its eigenvalues do not depend
on the units of ``z`` or ``b``) has a zero eigenvalue, which turns negative past it. The
reported ``margin`` is the smallest eigenvalue modulus of ``M(s)`` over ``s in (0, L]``,
signed negative where that eigenvalue is a negative real: positive for a stable equilibrium, it passes through zero when a conjugate point enters
at the tip (the stability boundary) and is negative beyond. Counting eigenvalues rather
than the sign of ``det J`` also catches double conjugate points (a straight column buckles
in two planes at once, where ``det J = cos^2`` never changes sign).

Worked example (two equal, fully curved tubes, ``beta = 0``, MODEL.md): the relative twist
obeys ``psi'' = c sin psi``; its Jacobi field ``h'' = c cos(psi) h``, ``h(0) = 0``. The free
end makes ``h'(s) = 0`` the conjugate-point condition. For the untwisted solution
``psi = pi``: ``h = sin(sqrt(c) s)``, so ``h' = 0`` at ``sqrt(c) s = pi / 2``: the robot is
unstable at relative base rotation pi exactly when ``L sqrt(c) > pi / 2``. With transmission
length ``beta_bar`` behind the base, ``h(0) = beta_bar h'(0)`` moves the boundary to
``sqrt(c) beta_bar tan(sqrt(c) L) = 1``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..description.errors import ConvergenceError
from ..discretisation.strategies import Shooting, make_method
from ..solvers.result import Solution, equilibrium_problem
from ..solvers.solve import graph_for


@dataclass(frozen=True)
class Stability:
    stable: bool
    margin: float
    """Smallest (signed) eigenvalue of J(s) J(0)^-1 over s in (0, L] (module docstring)."""
    conjugate_point: float | None
    """Arc length of the first conjugate point (m), None if stable."""
    method: str = "jacobi-conjugate-point"

    def to_dict(self) -> dict:
        return asdict(self)


def stability(sol: Solution) -> Stability:
    """Jacobi conjugate-point test of the equilibrium ``sol`` (any model and method; of the
    robot and loads it carries)."""
    robot, loads = equilibrium_problem(sol, "stability()")
    method = make_method(sol.graph_key[2])
    # The test shoots from the base: use single shooting on the same layout.
    shooting = method if isinstance(method, Shooting) else Shooting()
    shooting = Shooting(max_step=shooting.max_step, substeps=shooting.substeps, condensed=True)
    graph = graph_for(robot, sol.beta, loads, sol.model, shooting, previous=sol.graph_key)
    par = graph.par.pack(sol.alpha, sol.beta, robot.params(), loads.vector())
    s, J = graph.numeric.jacobi(sol.w[:graph.nz], par)
    try:
        if not np.all(np.isfinite(J)):
            raise np.linalg.LinAlgError("J(s) overflows")
        M = J @ np.linalg.inv(J[0])  # M(0) = I; invariant to the units of z and of b
        lowest = _lowest_real_eigenvalues(M)
    except np.linalg.LinAlgError as exc:  # no answer, rather than a guess either way
        raise ConvergenceError(
            f"the stability test has no answer ({exc}): the Jacobi field along the robot is "
            "not finite or singular (curvatures, stiffnesses or loads far beyond a real "
            "robot's? a value in mm for m?)") from None
    inside = s > 0
    margin = float(np.min(lowest[inside]))
    stable = margin > 0
    conj = None
    if not stable:
        k = int(np.argmax((lowest <= 0) & inside))
        conj = float(s[k])
        if k > 0 and lowest[k - 1] > 0:  # interpolate the crossing
            conj = float(s[k - 1] + (s[k] - s[k - 1]) * lowest[k - 1] / (lowest[k - 1] - lowest[k]))
    return Stability(bool(stable), margin, conj)


def _lowest_real_eigenvalues(M: np.ndarray) -> np.ndarray:
    """Per matrix of the stack M (N, k, k), the smallest eigenvalue modulus, negative when
    that eigenvalue is a negative real. (A complex pair cannot reach zero without first
    meeting on the real axis.)"""
    ev = np.linalg.eigvals(M)
    is_real = np.abs(ev.imag) <= 1e-9 * np.maximum(1.0, np.abs(ev))
    signed = np.where(is_real & (ev.real < 0), -np.abs(ev), np.abs(ev))
    return signed.min(axis=1)


__all__ = ["Stability", "stability"]
