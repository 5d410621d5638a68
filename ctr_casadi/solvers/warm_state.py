"""A warm start that outlives its process: what `solve_tip` takes from a ``guess`` (the
unknowns, the graph, the inverse Newton matrix), as JSON-able data and back.

A solve warm-started from the restored solution is the solve warm-started from the
original, to the bit (JSON floats round-trip exactly): a batch interrupted between two
rows continues as if it had not been (`io.batch_files.run_batch`)."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..backend.compiled import get_graph
from ..description.errors import InputError
from ..description.loads import Loads, PointForce, check_actuation
from ..description.robot import Robot
from ..discretisation.strategies import make_method
from ..model.layout import layout_and_segments
from .result import SolverStats, TipSolution


def tip_state(sol: TipSolution) -> dict:
    """What a warm start from ``sol`` uses, and its tip, as JSON-able data."""
    if sol.w is None or sol.graph_key is None:
        raise InputError("sol", "needs a result of solve_tip (it carries its unknowns)")
    matrix = sol.newton_matrix
    return {"alpha": sol.alpha.tolist(), "beta": sol.beta.tolist(),
            "loads": asdict(sol.loads if sol.loads is not None else Loads()),
            "intervals": [int(i) for i in sol.graph_key[3]], "w": sol.w.tolist(),
            "newton_matrix": None if matrix is None else matrix.tolist(),
            "tip_position": sol.tip_position.tolist(), "tip_rotation": sol.tip_rotation.tolist(),
            "solver": asdict(sol.solver), "converged": bool(sol.converged)}


def tip_from_state(robot: Robot, data: dict, *, model: str = "multi", method="shooting"
                   ) -> TipSolution:
    """The `TipSolution` of `tip_state` data, for ``robot`` solved with ``model`` and
    ``method``; `InputError` when the data does not fit them."""
    alpha, beta = check_actuation(robot, data["alpha"], data["beta"])
    ld = dict(data["loads"])
    ld["point_forces"] = tuple(PointForce(p["s"], p["force"]) for p in ld["point_forces"])
    loads = Loads(**ld)
    layout, _ = layout_and_segments(robot.structure, beta, robot.section_lengths,
                                    [p.s for p in loads.point_forces])
    graph = get_graph(layout, model, make_method(method), tuple(int(i) for i in data["intervals"]))
    w = np.array(data["w"], dtype=float)
    matrix = None if data["newton_matrix"] is None else np.array(data["newton_matrix"], float)
    if w.shape != (graph.nw,) or (matrix is not None and matrix.shape != (w.size, w.size)):
        raise InputError("state", f"unknowns of shape {w.shape} do not fit the graph "
                                  f"({graph.nw} unknowns)")
    return TipSolution(model=graph.model.name, converged=bool(data["converged"]), alpha=alpha,
                       beta=beta, tip_position=np.array(data["tip_position"], dtype=float),
                       tip_rotation=np.array(data["tip_rotation"], dtype=float),
                       solver=SolverStats(**data["solver"]), w=w, graph_key=graph.key,
                       newton_matrix=matrix, robot=robot, loads=loads)


__all__ = ["tip_from_state", "tip_state"]
