"""`solve_tip` (the tip only, the batch fast path) against `solve`, and the warm-started
Newton (Broyden updates from a previous solution's matrix) against cold solves."""

import numpy as np
import pytest

from ctr_casadi import Base, Collocation, Loads, Shooting, TipSolution, load_robot, solve_tip
from ctr_casadi import solve
from ctr_casadi.solvers.solve import TOLERANCE

ROBOT = load_robot("three_tube")
LOADS = Loads(tip_force=(0.2, -0.1, 0.05), distributed_force=(0.0, 0.0, -0.3))


def _path(count=12):
    t = np.linspace(0, 1, count)
    alpha = np.column_stack([0.3 + 0.8 * t, 1.0 - 0.5 * t, 2.0 + 0.6 * np.sin(3 * t)])
    beta = np.column_stack([-0.10 + 0.02 * t, -0.06 + 0.015 * t, -0.03 + 0.01 * t])
    return list(zip(alpha, beta))


@pytest.mark.parametrize("model", ["multi", "single", "rigid"])
def test_tip_path_equals_full_solves(model):
    """Warm-started tip solves along a path (the compiled kernel) land on the equilibria of
    cold full solves: same tips to the solver tolerance, far below discretisation error."""
    prev, kernel = None, 0
    for alpha, beta in _path():
        tip = solve_tip(ROBOT, alpha, beta, LOADS, model=model, guess=prev)
        kernel += tip.solver.method.endswith("quasi-newton")
        full = solve(ROBOT, alpha, beta, LOADS, model=model)
        assert isinstance(tip, TipSolution) and tip.converged and full.converged
        assert tip.solver.residual <= TOLERANCE
        assert np.linalg.norm(tip.tip_position - full.tip_position) < 1e-9
        assert np.allclose(tip.tip_rotation, full.tip_rotation, atol=1e-8)
        assert np.allclose(tip.tip_tangent, full.tip_tangent, atol=1e-8)
        prev = tip
    assert kernel >= len(_path()) // 2  # the kernel did the warm solves of each event order


def test_tip_applies_the_base_pose():
    c, s = np.cos(0.4), np.sin(0.4)
    robot = ROBOT.__class__(tubes=ROBOT.tubes, name="moved", base=Base(
        position=(0.01, -0.02, 0.3), rotation=((c, -s, 0), (s, c, 0), (0, 0, 1))))
    alpha, beta = _path()[3]
    tip, full = solve_tip(robot, alpha, beta, LOADS), solve(robot, alpha, beta, LOADS)
    assert np.allclose(tip.tip_position, full.tip_position, atol=1e-12)
    assert np.allclose(tip.tip_rotation, full.tip_rotation, atol=1e-12)
    assert not np.allclose(tip.tip_position, solve(ROBOT, alpha, beta, LOADS).tip_position)


@pytest.mark.parametrize("method", [Collocation(max_interval=0.06), Shooting(condensed=False)])
def test_tip_without_a_kernel(method):
    """Graphs without a looped family (collocation, multiple shooting) take solve's path."""
    (a0, b0), (a1, b1) = _path()[:2]
    first = solve_tip(ROBOT, a0, b0, LOADS, method=method)
    tip = solve_tip(ROBOT, a1, b1, LOADS, method=method, guess=first)
    full = solve(ROBOT, a1, b1, LOADS, method=method)
    assert tip.converged and "quasi-newton" not in tip.solver.method
    assert np.linalg.norm(tip.tip_position - full.tip_position) < 1e-9


def test_a_far_guess_still_finds_the_equilibrium():
    """A guess from an unrelated q: the kernel refuses its steps, the fallbacks solve it."""
    (a0, b0), (a1, b1) = _path()[0], (np.array([-2.5, 0.7, -1.0]), np.array([-0.05, -0.04, -0.0]))
    guess = solve_tip(ROBOT, a0, b0, LOADS)
    tip = solve_tip(ROBOT, a1, b1, LOADS, guess=guess)
    full = solve(ROBOT, a1, b1, LOADS)
    assert tip.converged and np.linalg.norm(tip.tip_position - full.tip_position) < 1e-9


def test_warm_full_solves_equal_cold_ones(monkeypatch):
    """solve(guess=...) starts from the guess's inverse Newton matrix (Broyden updates, no
    new Jacobian while |g| halves per step) and reaches the cold solve's equilibrium."""
    from ctr_casadi.backend import compiled
    jacobians = []  # the Newton steps (fresh Jacobians) of every kernel call
    real = compiled.Numeric.newton

    def counted(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        jacobians.extend([1] * out.jacobians)
        return out
    monkeypatch.setattr(compiled.Numeric, "newton", counted)
    path = _path()
    colds = [solve(ROBOT, alpha, beta, LOADS) for alpha, beta in path]
    cold_jacobians = len(jacobians)
    jacobians.clear()
    prev, keys = None, set()
    for (alpha, beta), cold in zip(path, colds):
        warm = solve(ROBOT, alpha, beta, LOADS, guess=prev)
        assert warm.converged and np.linalg.norm(warm.tip_position - cold.tip_position) < 1e-9
        assert np.allclose(warm.twist_tip, cold.twist_tip, rtol=0, atol=1e-8)
        assert warm.newton_matrix is not None and warm.newton_matrix.shape == (warm.w.size,) * 2
        keys.add(warm.graph_key[:3])
        prev = warm
    assert cold_jacobians >= 2 * len(path)  # Newton from the straight robot
    assert len(jacobians) <= 2 * len(keys)  # about one per new event order


def test_tip_rejects_bad_input():
    from ctr_casadi import InputError
    with pytest.raises(InputError, match="beta"):
        solve_tip(ROBOT, [0, 0, 0], [0.01, 0, 0])
    with pytest.raises(InputError, match="guess"):
        solve_tip(ROBOT, [0, 0, 0], [-0.1, -0.05, 0], guess="previous")


def test_a_coarse_solution_warm_starts_a_fine_one():
    """Base unknowns carry over between discretisations: refining a solution stays on its
    equilibrium. The shipped pair is bistable at alpha_2 = 4 rad (fully overlapped):
    sweeping up from 0 and down from 2 pi land 5 cm apart; each refines to itself."""
    from ctr_casadi.tasks.sweep import nominal_beta
    robot = load_robot("two_tube")
    beta = nominal_beta(robot)
    branches = []
    for sweep in (np.linspace(0, 4.0, 21), np.linspace(2 * np.pi, 4.0, 21)):
        sol = None
        for a in sweep:
            sol = solve(robot, [0, a], beta, guess=sol)
        branches.append(sol)
    up, down = branches
    assert np.linalg.norm(up.tip_position - down.tip_position) > 0.01  # two equilibria
    for coarse in branches:
        fine = solve(robot, [0, 4.0], beta, method=Shooting(max_step=2e-3), guess=coarse)
        assert np.linalg.norm(fine.tip_position - coarse.tip_position) < 1e-6


def test_continuation_turns_the_short_way():
    """Past the fold of the up-sweep (alpha_2 = 4.36 rad the robot has snapped), Newton from
    the last solution fails; continuation from the aligned robot turning the short way
    (-1.92 rad, no fold on the way) finds the equilibrium the down-sweep reaches."""
    from ctr_casadi.tasks.sweep import nominal_beta
    robot = load_robot("two_tube")
    beta = nominal_beta(robot)
    down = None
    for a in np.linspace(2 * np.pi, 4.4, 20):
        down = solve(robot, [0, a], beta, guess=down)
    up = None
    for a in np.linspace(0, 4.3, 22):
        up = solve(robot, [0, a], beta, guess=up)
    for guess in (up, None):
        sol = solve(robot, [0, 4.4], beta, guess=guess)
        assert sol.converged and sol.solver.method.endswith("continuation")
        assert np.linalg.norm(sol.tip_position - down.tip_position) < 1e-7
