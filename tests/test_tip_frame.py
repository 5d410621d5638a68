"""The tip pose a solver reports (MODEL.md): the innermost tube's material frame
R(L) Rz(theta_n(L)), and the Jacobian and compliance in its small rotation vector."""

import json

import numpy as np
import pytest

from ctr_casadi import Loads, load_robot, solve, solve_tip
from ctr_casadi.analysis.sensitivity import jacobian_and_compliance
from conftest import straight_tube


def rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


@pytest.mark.parametrize("model", ["multi", "single", "rigid"])
@pytest.mark.parametrize("method", ["shooting", "collocation"])
def test_straight_tube_roll(model, method):
    """One straight tube rotated by alpha: the tip frame is Rz(alpha), the Bishop frame I."""
    robot = straight_tube()
    sol = solve(robot, [0.5], [0.0], model=model, method=method)
    np.testing.assert_allclose(sol.tip_rotation, rz(0.5), atol=1e-12)
    np.testing.assert_allclose(sol.bishop_rotation, np.eye(3), atol=1e-12)
    tip = solve_tip(robot, [0.5], [0.0], model=model, method=method)
    np.testing.assert_allclose(tip.tip_rotation, rz(0.5), atol=1e-12)


@pytest.mark.parametrize("beta", [0.0, -0.05])
def test_straight_tube_twisted_by_a_tip_moment(beta):
    """A torque M_z twists the whole tube (behind the base too) by M_z L / kz: the tip frame
    is Rz(alpha + M_z L / kz) and the solve's Jacobian d phi_z / d alpha is 1."""
    robot = straight_tube(length=0.2, kxy=0.02, kz=0.015)
    mz = 0.003
    sol = solve(robot, [0.4], [beta], Loads(tip_moment=(0.0, 0.0, mz)))
    np.testing.assert_allclose(sol.tip_rotation, rz(0.4 + mz * 0.2 / 0.015), atol=1e-9)
    np.testing.assert_allclose(sol.bishop_rotation, np.eye(3), atol=1e-9)
    out = jacobian_and_compliance(sol)
    np.testing.assert_allclose(out["jacobian"][3:, 0], [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(out["compliance"][5, 5], 0.2 / 0.015, rtol=1e-9)


THREE = load_robot("three_tube")
Q = (np.array([0.2, 1.0, 2.0]), np.array([-0.04, -0.1, -0.13]))


@pytest.mark.parametrize("loads", [
    Loads(),
    Loads(tip_force=(0.1, -0.05, 0.02)),
    Loads(tip_force=(0.0, 0.3, 0.0), distributed_force=(0.0, 0.0, -0.5)),
], ids=["unloaded", "tip_force", "tip_and_distributed_force"])
def test_compliance_is_symmetric_at_dead_force_equilibria(loads):
    """Maxwell-Betti: with no applied moment, d(p, phi)/d(F, M) is symmetric when phi is the
    tip frame's rotation (the Bishop frame's was not: relative asymmetry 0.95)."""
    for sol in (solve(THREE, *Q, loads), solve_tip(THREE, *Q, loads)):
        C = jacobian_and_compliance(sol)["compliance"]
        assert np.abs(C - C.T).max() < 1e-6 * np.abs(C).max()


def test_cli_json_reports_the_material_tip_frame(capsys):
    from ctr_casadi.cli.main import main
    assert main(["solve", "three_tube", "--alpha=0.2,1,2", "--beta=-0.04,-0.1,-0.13",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    tip = report["tip"]
    twist = report["tubes"][-1]["twist_tip"]
    R, B = np.array(tip["rotation"]), np.array(tip["bishop_rotation"])
    np.testing.assert_allclose(R, B @ rz(twist), atol=1e-12)
    assert np.abs(R - B).max() > 0.1  # the innermost tube turned: the frames differ
    np.testing.assert_allclose(R[:, 2], tip["tangent"], atol=1e-12)
