"""The typed result of a forward solve."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ..description.errors import InputError
from ..description.loads import Loads
from ..description.measurement import rz
from ..description.robot import Robot


class Status(str, Enum):
    """How a forward solve ended (`SolverStats.status`)."""

    CONVERGED = "converged"
    """An equilibrium, to the solver's tolerance."""
    SNAPPED = "snapped"
    """An equilibrium, found by the last fallback: the path from the aligned, unloaded robot,
    which snapped where its branch folded (the method string says where). The robot
    reaches it that way; a path without snaps may reach another branch."""
    NOT_CONVERGED = "not converged"
    """No equilibrium found: `SolverStats.message` says what to try."""


@dataclass(frozen=True)
class SolverStats:
    method: str
    """Discretisation and root-finder, e.g. 'shooting/newton'."""
    iterations: int
    residual: float
    """Max-norm of the discretised BVP residual at the returned iterate."""
    seconds: float
    message: str = ""
    """Empty when converged; else what was tried and what to try next."""
    status: Status = Status.CONVERGED

    def __post_init__(self):
        object.__setattr__(self, "status", Status(self.status))  # (from a saved state: text)


class _Result:
    """What `Solution` and `TipSolution` share: the tip tangent and the problem solved."""

    @property
    def status(self) -> Status:
        """How the solve ended (``converged`` is ``status is not NOT_CONVERGED``)."""
        return self.solver.status

    @property
    def tip_tangent(self) -> np.ndarray:
        """Unit tip tangent (third column of the tip frame, normalised against integrator
        drift)."""
        t = self.tip_rotation[:, 2]
        return t / np.linalg.norm(t)

    def problem(self) -> tuple[Robot, Loads]:
        """The robot and loads this result was solved for (an analysis needs nothing else)."""
        if self.robot is None or self.w is None or self.graph_key is None:
            raise InputError("sol", "needs a result of solve or solve_tip (it carries the "
                                    "robot, loads and unknowns it was solved for)")
        return self.robot, Loads() if self.loads is None else self.loads


def equilibrium_problem(sol, what: str) -> tuple[Robot, Loads]:
    """The robot and loads of ``sol``, a converged result of solve or solve_tip; else an
    `InputError` naming ``sol`` (``what``: the analysis that needs an equilibrium)."""
    if not isinstance(sol, _Result):
        raise InputError("sol", f"{what} needs a result of solve or solve_tip, got "
                                f"{type(sol).__name__}")
    if not sol.converged:
        raise InputError("sol", f"{what} needs an equilibrium, and this solve did not converge "
                                "(its status says why): solve again from another guess, with "
                                "solve_stable or with the loads in smaller steps")
    return sol.problem()


@dataclass(frozen=True, eq=False)
class Solution(_Result):
    """A solved (or, with ``converged=False``, attempted) equilibrium. Arrays are numpy;
    positions in the robot's base frame unless noted."""

    model: str
    converged: bool
    alpha: np.ndarray
    beta: np.ndarray
    s: np.ndarray
    """(N,) arc length of the samples, m."""
    p: np.ndarray
    """(N, 3) centreline positions."""
    R: np.ndarray
    """(N, 3, 3) Bishop frames R(s) (columns: frame axes in base coordinates; they do not
    turn with the tubes: the tip frame is `tip_rotation`)."""
    n: np.ndarray
    """(N, 3) internal force, base frame."""
    m: np.ndarray
    """(N, 3) internal moment, base frame."""
    u: np.ndarray
    """(N, 3) curvature of the robot frame (u_z = 0 for the Bishop frame)."""
    theta: np.ndarray
    """(N, n) twist angle of each tube; NaN where the tube has ended."""
    u_z: np.ndarray
    """(N, n) torsion of each tube (1/m); NaN where the tube has ended."""
    tube_ends: np.ndarray
    """(n,) distal ends d_i = beta_i + L_i."""
    twist_base: np.ndarray
    """(n,) theta_i(0)."""
    twist_tip: np.ndarray
    """(n,) theta_i at the tube's distal end."""
    solver: SolverStats
    tube_names: tuple[str, ...]
    base_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    base_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    w: np.ndarray | None = None
    """The discretised unknowns (for warm starts)."""
    graph_key: object = None
    newton_matrix: np.ndarray | None = field(default=None, repr=False)
    """The last Newton iteration matrix, an approximation of (dg/dw)^-1 near ``w`` (dense
    systems only): a warm start from this solution begins with it instead of a Jacobian."""
    robot: Robot | None = field(default=None, repr=False)
    """The robot solved: with ``loads`` and ``graph_key``, the problem this solution
    answers, so that its analyses (stability, sensitivity) need nothing else."""
    loads: Loads | None = field(default=None, repr=False)
    """The external loads it was solved under."""

    @property
    def tip_position(self) -> np.ndarray:
        """Tip position in the output (measurement) frame: base pose applied."""
        return self.base_rotation @ self.p[-1] + self.base_position

    @property
    def tip_rotation(self) -> np.ndarray:
        """The tip frame in the output frame: the innermost tube's material frame
        ``R(L) Rz(theta_n(L))`` (MODEL.md "The tip pose a solver reports"), which turns with
        that tube; a tool on the tip turns with it."""
        return self.base_rotation @ self.R_tip

    @property
    def R_tip(self) -> np.ndarray:
        """The tip frame ``R(L) Rz(theta_n(L))`` in the robot's base frame (as ``R``)."""
        return self.R[-1] @ rz(float(self.twist_tip[-1]))

    @property
    def bishop_rotation(self) -> np.ndarray:
        """The Bishop frame R(L) at the tip in the output frame (not the tip rotation)."""
        return self.base_rotation @ self.R[-1]

    @property
    def positions(self) -> np.ndarray:
        """Centreline in the output frame."""
        return self.p @ self.base_rotation.T + self.base_position

    def shape(self) -> dict[str, np.ndarray]:
        """The shape sample by sample, output frame, SI (m, rad, N, N m): arc length ``s``,
        centreline ``p_x..p_z``, tangent ``t_x..t_z``, each tube's twist ``theta_<name>``
        (NaN where it has ended), internal force ``n_x..n_z`` and moment ``m_x..m_z``."""
        Rb = self.base_rotation
        out = {"s": self.s}
        for prefix, values in (("p", self.positions), ("t", self.R[:, :, 2] @ Rb.T),
                               ("n", self.n @ Rb.T), ("m", self.m @ Rb.T)):
            out.update({f"{prefix}_{c}": values[:, k] for k, c in enumerate("xyz")})
            if prefix == "t":
                out.update({f"theta_{name}": self.theta[:, i]
                            for i, name in enumerate(self.tube_names)})
        return out

    def to_dict(self) -> dict:
        """JSON-ready summary (MODEL.md units: m, rad, N)."""
        return {
            "converged": bool(self.converged),
            "status": self.status.value,
            "model": self.model,
            "alpha": self.alpha.tolist(),
            "beta": self.beta.tolist(),
            "tip": {"position": self.tip_position.tolist(),
                    "rotation": self.tip_rotation.tolist(),
                    "tangent": self.tip_tangent.tolist(),
                    "bishop_rotation": self.bishop_rotation.tolist()},
            "length": float(self.tube_ends.max()),
            "tubes": [{"name": name, "twist_base": float(tb), "twist_tip": float(tt),
                       "distal_end": float(d)}
                      for name, tb, tt, d in zip(self.tube_names, self.twist_base,
                                                 self.twist_tip, self.tube_ends)],
            "solver": {"method": self.solver.method, "iterations": self.solver.iterations,
                       "residual": self.solver.residual, "seconds": self.solver.seconds,
                       "message": self.solver.message},
        }


@dataclass(frozen=True, eq=False)
class TipSolution(_Result):
    """The tip pose of a solved (or, with ``converged=False``, attempted) equilibrium,
    without the shape: what `solve_tip` returns for batches and loops over many ``q``.
    The equilibrium and its tolerance are those of `solve`; positions in the output
    (measurement) frame, the robot's base pose applied."""

    model: str
    converged: bool
    alpha: np.ndarray
    beta: np.ndarray
    tip_position: np.ndarray
    """(3,) tip position, m."""
    tip_rotation: np.ndarray
    """(3, 3) tip frame, the innermost tube's material frame (as `Solution.tip_rotation`)."""
    solver: SolverStats
    w: np.ndarray | None = None
    """The discretised unknowns (for warm starts)."""
    graph_key: object = None
    newton_matrix: np.ndarray | None = field(default=None, repr=False)
    """As `Solution.newton_matrix`."""
    robot: Robot | None = field(default=None, repr=False)
    """As `Solution.robot`."""
    loads: Loads | None = field(default=None, repr=False)
    """As `Solution.loads`."""
