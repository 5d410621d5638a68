"""AD/IFT derivatives against central finite differences of full solves."""

import numpy as np
import pytest

from ctr_casadi import Loads, load_robot, solve, solve_tip
from ctr_casadi.analysis.sensitivity import jacobian_and_compliance
from ctr_casadi.backend.compiled import GraphNumeric, Numeric
from ctr_casadi.solvers.solve import graph_for
from conftest import curved_tubes

ROBOT = load_robot("three_tube")
# No two transition points coincide at Q (at a tie the map q -> tip has a kink).
Q = (np.array([0.2, 1.0, 2.0]), np.array([-0.04, -0.1, -0.13]))
LOADS = Loads(tip_force=(0.1, -0.05, 0.02), tip_moment=(0.002, 0.0, 0.001))


def _tip(alpha, beta, loads, guess):
    return solve(ROBOT, alpha, beta, loads, guess=guess).tip_position


@pytest.mark.parametrize("method", ["shooting", "collocation"])
def test_kinematic_jacobian_matches_finite_differences(method):
    sol = solve(ROBOT, *Q, LOADS, method=method)
    jac = jacobian_and_compliance(sol)["jacobian"]
    assert jac.shape == (6, 6)
    h = 1e-5  # (at 1e-6 the solves' tolerance shows in the rotation rows)
    q = np.concatenate(Q)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        plus = solve(ROBOT, *np.split(q + dq, 2), LOADS, method=method, guess=sol)
        minus = solve(ROBOT, *np.split(q - dq, 2), LOADS, method=method, guess=sol)
        np.testing.assert_allclose(jac[:3, j], (plus.tip_position - minus.tip_position) / (2 * h),
                                   atol=1e-5, rtol=1e-5)
        np.testing.assert_allclose(jac[3:, j], _small_rotation(plus, minus, sol, h),
                                   atol=1e-5, rtol=1e-5)


def _small_rotation(plus, minus, sol, h):
    """Central difference of the tip frame as a base-frame rotation vector."""
    W = (plus.tip_rotation - minus.tip_rotation) / (2 * h) @ sol.tip_rotation.T
    return np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2


def test_compliance_matches_finite_differences():
    sol = solve(ROBOT, *Q, LOADS)
    comp = jacobian_and_compliance(sol)["compliance"]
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
        np.testing.assert_allclose(comp[3:, j], _small_rotation(*sols, sol, h), rtol=1e-4,
                                   atol=1e-6)


def test_cli_jacobian_json_matches_api(capsys):
    from ctr_casadi.cli.main import main
    import json
    code = main(["solve", "three_tube", "--alpha=0.2,1,2", "--beta=-0.04,-0.1,-0.13",
                 "--tip-force=0.1,-0.05,0.02", "--tip-moment=0.002,0,0.001", "--json",
                 "--jacobian"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    sol = solve(ROBOT, *Q, LOADS)
    expected = jacobian_and_compliance(sol)
    np.testing.assert_allclose(report["jacobian"], expected["jacobian"], atol=1e-10)
    np.testing.assert_allclose(report["compliance"], expected["compliance"], atol=1e-12)


TIED = curved_tubes([(0.1, 0.1, (10.0, 0.0), 0.02, 0.02 / 1.3)] * 2)  # both ends at s = L


@pytest.mark.parametrize("robot, q, loads", [
    (ROBOT, Q, LOADS),
    (TIED, ([0.0, 2.0], [0.0, 0.0]), Loads(tip_force=(0.05, 0.0, 0.0)))],
    ids=["three_tube", "tied_ends"])
def test_family_sensitivity_equals_the_unrolled_graphs(robot, q, loads):
    """The Jacobians the IFT takes (of g and of the tip outputs, in w and par) from the
    family's forward sensitivities equal those of the graph's own SX functions by AD, also
    across a zero-length segment (tied tube ends)."""
    sol = solve(robot, *q, loads)
    graph = graph_for(robot, sol.beta, loads, "multi", "shooting", previous=sol.graph_key)
    assert isinstance(graph.numeric, Numeric)
    par = graph.par.pack(sol.alpha, sol.beta, robot.params(), loads.vector())
    got = graph.numeric.sensitivity(sol.w, par)
    want = GraphNumeric(graph).sensitivity(sol.w, par)
    for key in ("g_w", "g_par", "y_w", "y_par"):
        ref = np.asarray(want[key], dtype=float)
        np.testing.assert_allclose(got[key], ref, atol=1e-9 * np.abs(ref).max(), err_msg=key)


def test_tip_solution_and_batch_columns_carry_the_same_jacobian(tmp_path):
    """The tip solve's Jacobian and compliance equal the shape solve's, and a batch with
    --jacobian writes them row by row (output frame, row-major)."""
    from ctr_casadi.cli.main import main
    from ctr_casadi.cli.solve import jacobian_columns
    rows = [(Q[0] + 0.05 * k, Q[1]) for k in range(3)]
    inp = tmp_path / "in.csv"
    inp.write_text("alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3\n" + "".join(
        ",".join(f"{v:.12g}" for v in np.concatenate(q)) + "\n" for q in rows))
    out = tmp_path / "out.csv"
    assert main(["solve", "three_tube", "--batch", str(inp), "--out", str(out), "--jacobian",
                 "--tip-force=0.1,-0.05,0.02", "--tip-moment=0.002,0,0.001"]) == 0
    lines = out.read_text().splitlines()
    header = lines[0].split(",")
    for line, q in zip(lines[1:], rows):
        cells = dict(zip(header, line.split(",")))
        expected = jacobian_and_compliance(solve(ROBOT, *q, LOADS))
        tip = jacobian_and_compliance(solve_tip(ROBOT, *q, LOADS))
        for key in ("jacobian", "compliance"):
            np.testing.assert_allclose(tip[key], expected[key], rtol=1e-7,
                                       atol=1e-9 * np.abs(expected[key]).max())
        values = np.array([float(cells[c]) for c in jacobian_columns(ROBOT.n)])
        np.testing.assert_allclose(values, np.concatenate([expected["jacobian"].ravel(),
                                                           expected["compliance"].ravel()]),
                                   rtol=1e-7, atol=1e-9 * np.abs(values).max())
