"""Physics against closed-form answers (MODEL.md "Checks"), for every discretisation."""

import numpy as np
import pytest
from scipy.optimize import brentq

from ctr_casadi import Collocation, Loads, Shooting
from ctr_casadi import solve
from conftest import curved_tubes, straight_tube
from reference import pendulum_psi0

METHODS = [Shooting(), Shooting(condensed=False), Collocation(), Collocation(scheme="radau")]
IDS = ["single-shooting", "multiple-shooting", "collocation-legendre", "collocation-radau"]


@pytest.mark.parametrize("method", METHODS, ids=IDS)
def test_small_tip_force_matches_linear_beam(method):
    L, EI = 0.2, 0.02
    F = 1e-4 * EI / L ** 2
    sol = solve(straight_tube(L, EI), [0], [0], Loads(tip_force=(F, 0, 0)), method=method)
    assert sol.tip_position[0] == pytest.approx(F * L ** 3 / (3 * EI), rel=1e-3)
    assert abs(sol.tip_position[1]) < 1e-12


@pytest.mark.parametrize("method", METHODS, ids=IDS)
def test_bisshopp_drucker_large_deflection(method):
    L, EI = 0.25, 0.03
    sol = solve(straight_tube(L, EI), [0], [0], Loads(tip_force=(EI / L ** 2, 0, 0)),
                method=method)
    assert sol.tip_position[0] / L == pytest.approx(0.30172, rel=2e-5)
    assert sol.tip_position[2] / L == pytest.approx(0.94357, rel=2e-5)


@pytest.mark.parametrize("model", ["multi", "single", "rigid"])
def test_tip_moment_gives_circular_arc(model):
    L, EI, M = 0.2, 0.02, 0.002
    k = M / EI
    sol = solve(straight_tube(L, EI), [0], [0], Loads(tip_moment=(M, 0, 0)), model=model)
    expected = [0, -(1 - np.cos(k * L)) / k, np.sin(k * L) / k]
    np.testing.assert_allclose(sol.tip_position, expected, atol=1e-9)
    np.testing.assert_allclose(sol.u[:, 0], k, rtol=1e-9)


def test_unloaded_curved_tube_bends_toward_minus_y_and_rotates_with_alpha():
    k, L = 12.0, 0.15
    robot = curved_tubes([(L, L, (k, 0), 0.02, 0.02 / 1.3)])
    expected = np.array([0, -(1 - np.cos(k * L)) / k, np.sin(k * L) / k])
    # The default step (within its 1e-6 m budget), and a fine one to 1e-9 m.
    for method, tol in ((Shooting(), 1e-7), (Shooting(max_step=2e-3), 1e-9)):
        np.testing.assert_allclose(solve(robot, [0], [0], method=method).tip_position, expected,
                                   rtol=0, atol=tol)
        a = 0.7
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        np.testing.assert_allclose(solve(robot, [a], [0], method=method).tip_position,
                                   rz @ expected, rtol=0, atol=tol)


def _pendulum_robot(L_sqrt_c, kappa=10.0, kxy=0.02, nu=0.3):
    c = kappa ** 2 * (1 + nu)  # equal tubes, MODEL.md
    L = L_sqrt_c / np.sqrt(c)
    return curved_tubes([(L, L, (kappa, 0), kxy, kxy / (1 + nu))] * 2), L, c


@pytest.mark.parametrize("method", [Shooting(), Collocation()], ids=["shooting", "collocation"])
def test_two_tube_twist_solves_the_pendulum_bvp(method):
    robot, L, c = _pendulum_robot(1.2)
    guess = None
    for psi0 in np.radians([20.0, 60.0, 100.0, 140.0, 175.0]):
        sol = solve(robot, [0, psi0], [0, 0], method=method, guess=guess)
        guess = sol
        psi_tip = sol.twist_tip[1] - sol.twist_tip[0]
        expected = brentq(lambda a: pendulum_psi0(a, L, c) - psi0, 1e-9, np.pi)
        assert np.degrees(abs(psi_tip - expected)) < 2e-3
        assert sol.twist_base[1] - sol.twist_base[0] == pytest.approx(psi0, abs=1e-12)


def test_torsionally_rigid_limit_is_stiffness_weighted_precurvature():
    k1, k2, e1, e2 = 6.0, 14.0, 0.03, 0.01
    L = 0.12
    robot = curved_tubes([(L, L, (k1, 0), e1, 1e6 * e1), (L, L, (k2, 0), e2, 1e6 * e2)])
    a2 = 1.1
    sol = solve(robot, [0, a2], [0, 0])
    expected = (e1 * np.array([k1, 0]) + e2 * k2 * np.array([np.cos(a2), np.sin(a2)])) / (e1 + e2)
    np.testing.assert_allclose(sol.u[1:-1, :2], np.tile(expected, (len(sol.s) - 2, 1)), atol=1e-5)
    rigid = solve(robot, [0, a2], [0, 0], model="rigid")
    np.testing.assert_allclose(rigid.tip_position, sol.tip_position, atol=1e-6)


def _elastica_tip(a: float) -> tuple[float, float]:
    """Tip (x, z) / L of a straight cantilever along z under a dead tip force along x,
    a = F L^2 / EI (Bisshopp and Drucker 1945): with theta_L the tip's angle from z,
    m = (1 + sin theta_L) / 2 and sin phi = 1 / sqrt(2 m), sqrt(a) = K(m) - F(phi | m),
    x / L = 1 - 2 (E(m) - E(phi | m)) / sqrt(a) and z / L = sqrt(2 sin theta_L / a)."""
    from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc

    def parts(theta):
        m = (1 + np.sin(theta)) / 2
        return m, np.arcsin(1 / np.sqrt(2 * m))
    theta = brentq(lambda t: ellipk(parts(t)[0]) - ellipkinc(parts(t)[1], parts(t)[0])
                   - np.sqrt(a), 1e-12, np.pi / 2 - 1e-15, xtol=1e-15)
    m, phi = parts(theta)
    return 1 - 2 * (ellipe(m) - ellipeinc(phi, m)) / np.sqrt(a), np.sqrt(2 * np.sin(theta) / a)


def test_the_stable_path_reaches_the_elastica_of_a_heavily_loaded_cantilever():
    """F L^2 / EI = 100: the path from the unloaded tube follows the one stable branch to
    the closed-form elastica. A load step it could not take was re-done in sub-steps of the
    rotations only, at the full step's load: it reported 'no stable equilibrium found after
    the fold', of a branch that has none."""
    from ctr_casadi.analysis.path import solve_stable
    assert np.allclose(_elastica_tip(1.0), (0.30172, 0.94357), atol=1e-5)  # the oracle
    L, EI, a = 0.3, 2.5e-4, 100.0
    path = solve_stable(straight_tube(L, EI), [0], [0], Loads(tip_force=(a * EI / L ** 2, 0, 0)))
    assert path.reached and not path.snaps
    x, z = _elastica_tip(a)
    assert np.allclose(path.solution.tip_position / L, (x, 0, z), atol=2e-6)
