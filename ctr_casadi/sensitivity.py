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

from ._casadi import ca
from .cache import FunctionCache
from .graph import Graph
from .loads import Loads
from .result import Solution
from .robot import Robot
from .solve import graph_for, linear_solve

_SENS = FunctionCache()


def _sensitivity_function(graph: Graph) -> ca.Function:
    """(w, par) -> the Jacobians of the residual g and of the outputs
    y = [p(L); vec R(L) (column-major); theta_n(L), the innermost tube's twist at the tip]."""
    if graph.key not in _SENS:
        w = ca.SX.sym("w", graph.nw)
        par = ca.SX.sym("par", graph.par.size)
        g = graph.residual(w, par)
        p, R = graph.tip(w, par)
        theta = graph.nodes(w, par)[3]
        y = ca.vertcat(p, ca.reshape(R, 9, 1), theta[graph.par.n - 1, theta.shape[1] - 1])
        _SENS[graph.key] = ca.Function(
            "tip_sensitivity", [w, par],
            [ca.jacobian(g, w), ca.jacobian(g, par), ca.jacobian(y, w), ca.jacobian(y, par)],
            ["w", "par"], ["g_w", "g_par", "y_w", "y_par"])
    return _SENS[graph.key]


@dataclass(frozen=True)
class TipSensitivity:
    """d(tip)/d(par) at a solution, in the robot's base frame."""

    position: np.ndarray
    """(3, npar) d p(L) / d par."""
    rotation: np.ndarray
    """(3, npar) small-rotation (base-frame axis-angle) of R(L) per unit par."""
    graph: Graph

    def columns(self, start: int, stop: int) -> np.ndarray:
        """(6, stop - start) rows [position; rotation] for parameters start..stop."""
        return np.vstack([self.position[:, start:stop], self.rotation[:, start:stop]])


def tip_sensitivity(robot: Robot, sol: Solution, loads: Loads | None = None) -> TipSensitivity:
    """IFT sensitivities of the tip pose of ``sol`` (solved for ``robot`` under ``loads``)."""
    loads = Loads() if loads is None else loads
    graph = graph_for(robot, sol.beta, loads, sol.model, sol.graph_key[2],
                      previous=sol.graph_key)  # differentiate the graph that solved it
    par = graph.par.pack(sol.alpha, sol.beta, robot.params(), loads.vector())
    dy = implicit_derivative(_sensitivity_function(graph)(w=sol.w, par=par))
    rot = rotation_rates(dy[3:12].reshape(3, 3, -1, order="F"), sol.R[-1])  # R column-major
    return TipSensitivity(dy[:3], rot, graph)


def implicit_derivative(out: dict) -> np.ndarray:
    """d y / d par at a solution, by the implicit function theorem on g(w, par) = 0:
    ``y_par - y_w g_w^-1 g_par``, from a Function's outputs ``g_w, g_par, y_w, y_par``."""
    g_w, g_par = out["g_w"], np.asarray(out["g_par"].full())
    dw = -np.column_stack([linear_solve(g_w, g_par[:, j]) for j in range(g_par.shape[1])]) \
        if g_w.size1() > 300 else -np.linalg.solve(g_w.full(), g_par)
    return np.asarray(out["y_par"].full()) + np.asarray(out["y_w"].full()) @ dw


def rotation_rates(dR: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(3, k): the small rotations d phi_j of the frame ``R`` with ``dR_j = hat(d phi_j) R``
    (``dR``: (3, 3, k) derivatives of R)."""
    W = np.einsum("ijk,lj->ilk", dR, R)  # dR_j R^T = hat(d phi_j)
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def jacobian_and_compliance(robot: Robot, sol: Solution, loads: Loads | None = None) -> dict:
    """The kinematic Jacobian d tip / d q (6 x 2n: rows position then rotation, columns
    alpha_1..n then beta_1..n) and the tip compliance d tip pose / d tip wrench (6 x 6:
    columns base-frame tip force then tip moment), both in the output frame."""
    sens = tip_sensitivity(robot, sol, loads)
    n = robot.n
    k = 2 * n + len(robot.params())
    Rb = np.asarray(robot.base.rotation)
    to_out = np.kron(np.eye(2), Rb)
    jac = to_out @ sens.columns(0, 2 * n)
    comp = to_out @ sens.columns(k, k + 6) @ np.kron(np.eye(2), Rb.T)
    return {"jacobian": jac, "compliance": comp}


__all__ = ["TipSensitivity", "tip_sensitivity", "jacobian_and_compliance"]
