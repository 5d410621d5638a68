"""AD/IFT derivatives against central finite differences of full solves."""

import numpy as np
import pytest

from ctr_casadi import Loads, load_robot, solve
from ctr_casadi.sensitivity import jacobian_and_compliance

ROBOT = load_robot("three_tube")
# No two transition points coincide at Q (at a tie the map q -> tip has a kink).
Q = (np.array([0.2, 1.0, 2.0]), np.array([-0.04, -0.1, -0.13]))
LOADS = Loads(tip_force=(0.1, -0.05, 0.02), tip_moment=(0.002, 0.0, 0.001))


def _tip(alpha, beta, loads, guess):
    return solve(ROBOT, alpha, beta, loads, guess=guess).tip_position


@pytest.mark.parametrize("method", ["shooting", "collocation"])
def test_kinematic_jacobian_matches_finite_differences(method):
    sol = solve(ROBOT, *Q, LOADS, method=method)
    jac = jacobian_and_compliance(ROBOT, sol, LOADS)["jacobian"]
    assert jac.shape == (6, 6)
    h = 1e-6
    q = np.concatenate(Q)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        plus = solve(ROBOT, *np.split(q + dq, 2), LOADS, method=method, guess=sol).tip_position
        minus = solve(ROBOT, *np.split(q - dq, 2), LOADS, method=method, guess=sol).tip_position
        np.testing.assert_allclose(jac[:3, j], (plus - minus) / (2 * h), atol=1e-5, rtol=1e-5)


def test_compliance_matches_finite_differences_and_is_symmetric():
    sol = solve(ROBOT, *Q, LOADS)
    comp = jacobian_and_compliance(ROBOT, sol, LOADS)["compliance"]
    h = 1e-5
    for j in range(6):
        wrench = np.r_[LOADS.tip_force, LOADS.tip_moment]
        sols = []
        for sign in (1, -1):
            w = wrench.copy()
            w[j] += sign * h
            sols.append(solve(ROBOT, *Q, Loads(tip_force=tuple(w[:3]), tip_moment=tuple(w[3:])),
                              guess=sol))
        dp = (sols[0].tip_position - sols[1].tip_position) / (2 * h)
        np.testing.assert_allclose(comp[:3, j], dp, rtol=1e-4, atol=1e-8)
        dR = (sols[0].tip_rotation - sols[1].tip_rotation) / (2 * h)
        W = dR @ sol.tip_rotation.T
        dphi = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
        np.testing.assert_allclose(comp[3:, j], dphi, rtol=1e-4, atol=1e-6)


def test_cli_jacobian_json_matches_api(capsys):
    from ctr_casadi.cli import main
    import json
    code = main(["solve", "three_tube", "--alpha=0.2,1,2", "--beta=-0.04,-0.1,-0.13",
                 "--tip-force=0.1,-0.05,0.02", "--tip-moment=0.002,0,0.001", "--json",
                 "--jacobian"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    sol = solve(ROBOT, *Q, LOADS)
    expected = jacobian_and_compliance(ROBOT, sol, LOADS)
    np.testing.assert_allclose(report["jacobian"], expected["jacobian"], atol=1e-10)
    np.testing.assert_allclose(report["compliance"], expected["compliance"], atol=1e-12)
