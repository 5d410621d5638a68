"""Derivatives of a solution from the graph, by the implicit function theorem.

At a solution ``g(w, par) = 0`` the discretised unknowns move with the parameters as
``dw/dpar = -(dg/dw)^-1 dg/dpar`` (CasADi AD for both Jacobians, no finite
differences), so any output ``y(w, par)`` has ``dy/dpar = y_par + y_w dw/dpar``. The
parameter vector holds ``alpha, beta``, every section parameter and every load
(`graph.ParLayout`), so the same function gives the kinematic Jacobian, the tip
compliance and the sensitivities a calibration needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backend.compiled import get_graph
from ..backend.newton_kernels import superlu_solve
from ..model.graph import Graph
from ..solvers.result import Solution, TipSolution, equilibrium_problem


@dataclass(frozen=True)
class TipSensitivity:
    """d(tip)/d(par) at a solution, in the robot's base frame, for some parameters of the
    graph's parameter vector (``parameters``: their indices; `graph.ParLayout`)."""

    position: np.ndarray
    """(3, k) d p(L) / d par."""
    rotation: np.ndarray
    """(3, k) small rotation ``dphi`` of the tip frame R_tip per unit par (base frame,
    ``hat(dphi) = dR_tip R_tip^T``; MODEL.md "The tip pose a solver reports")."""
    graph: Graph
    parameters: np.ndarray
    """(k,) the indices into par of the columns."""


def tip_sensitivity(sol: Solution | TipSolution, parameters=None) -> TipSensitivity:
    """IFT sensitivities of the tip pose of ``sol`` (a `solve` or `solve_tip` result; of the
    robot and loads it carries) with respect to ``parameters`` (sorted indices into the
    graph's parameter vector; default: all)."""
    robot, loads = equilibrium_problem(sol, "tip_sensitivity()")
    graph = get_graph(*sol.graph_key)  # differentiate the graph that solved it
    par = graph.par.pack(sol.alpha, sol.beta, robot.params(), loads.vector())
    parameters = np.arange(len(par)) if parameters is None else np.asarray(parameters)
    dy = implicit_derivative(graph.numeric.sensitivity(sol.w, par, parameters))
    R_tip = np.asarray(robot.base.rotation).T @ sol.tip_rotation  # in the robot's frame
    rot = rotation_rates(dy[3:12].reshape(3, 3, -1, order="F"), R_tip)  # R column-major
    return TipSensitivity(dy[:3], rot, graph, parameters)


def implicit_derivative(out: dict) -> np.ndarray:
    """d y / d par at a solution, by the implicit function theorem on g(w, par) = 0:
    ``y_par - y_w g_w^-1 g_par``, from the Jacobians ``g_w, g_par, y_w, y_par`` of a graph's
    numerics (`sensitivity`: numpy arrays, or CasADi matrices, sparse for large systems)."""
    g_w = out["g_w"]
    g_par, y_w, y_par = (_dense(out[k]) for k in ("g_par", "y_w", "y_par"))
    if isinstance(g_w, np.ndarray) or g_w.size1() <= 300:
        dw = -np.linalg.solve(_dense(g_w), g_par)
    else:
        dw = -superlu_solve(g_w, g_par)
    return y_par + y_w @ dw


def _dense(m) -> np.ndarray:
    return np.asarray(m, dtype=float)


def rotation_rates(dR: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(3, k): the small rotations d phi_j of the frame ``R`` with ``dR_j = hat(d phi_j) R``
    (``dR``: (3, 3, k) derivatives of R)."""
    W = np.einsum("ijk,lj->ilk", dR, R)  # dR_j R^T = hat(d phi_j)
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def jacobian_and_compliance(sol: Solution | TipSolution) -> dict:
    """The kinematic Jacobian d tip / d q (6 x 2n: rows position then the small rotation of
    the tip frame, columns alpha_1..n then beta_1..n) and the tip compliance d tip pose /
    d tip wrench (6 x 6: columns base-frame tip force then tip moment), both in the output
    frame. The rotation is work-conjugate to the moment: at an equilibrium under dead
    forces the compliance is symmetric (Maxwell-Betti). Where two transition points
    coincide (a tube's end at another's curved start: the tip is not differentiable in
    beta there), the beta columns are the one-sided derivatives of the event order the
    solve was discretised in."""
    robot, _ = equilibrium_problem(sol, "jacobian_and_compliance()")
    n = robot.n
    k = 2 * n + len(robot.params())  # the tip force and moment come first among the loads
    sens = tip_sensitivity(sol, np.r_[np.arange(2 * n), np.arange(k, k + 6)])
    to_out = np.zeros((6, 6))  # both rows' blocks to the output frame
    to_out[:3, :3] = to_out[3:, 3:] = robot.base.rotation
    rows = to_out @ np.vstack([sens.position, sens.rotation])
    return {"jacobian": rows[:, :2 * n], "compliance": rows[:, 2 * n:] @ to_out.T}


__all__ = ["TipSensitivity", "tip_sensitivity", "jacobian_and_compliance"]
