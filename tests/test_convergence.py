"""Measured convergence order as the discretisation is refined (against a reference
solution by the independent scipy solver)."""

import numpy as np
import pytest

from ctr_casadi import Collocation, Loads, Robot, Section, Shooting, Tube
from ctr_casadi import solve
from reference import reference_kwargs, solve_reference, to_reference

L = 0.192  # so that the step counts below are exact (no rounding of interval counts)
ROBOT = Robot(tubes=(Tube("t", (Section(L, (15.0, 4.0), 0.02, 0.02 / 1.3),)),))
LOADS = Loads(tip_force=(0.3, 0.1, -0.1))


@pytest.fixture(scope="module")
def reference():
    ref = solve_reference(to_reference(ROBOT), [0.0], [0.0], **reference_kwargs(LOADS))
    assert ref["converged"]
    return ref["p_tip"]


@pytest.mark.parametrize("family, sizes, order", [
    (lambda h: Shooting(max_step=h, substeps=2), [0.016, 0.008, 0.004], 4),
    (lambda h: Collocation(max_interval=h, degree=2), [0.048, 0.024, 0.012], 4),
    (lambda h: Collocation(max_interval=h, degree=2, scheme="radau"), [0.048, 0.024, 0.012], 3),
], ids=["rk4-shooting", "legendre-2", "radau-2"])
def test_convergence_order(reference, family, sizes, order):
    errors = [np.linalg.norm(solve(ROBOT, [0.0], [0.0], LOADS, method=family(h)).tip_position
                             - reference) for h in sizes]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(rates - order) < 0.35), (errors, rates)
