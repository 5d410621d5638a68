"""Default solves against the independent scipy reference (DOP853 at rtol 1e-11):
1e-6 m in tip position and 1e-5 in tip tangent, for 2- and 3-tube robots of 0.1-0.4 m
under tip forces up to 0.5 N, tip moments ~0.01 N m and distributed forces ~1 N/m."""

import numpy as np
import pytest

from ctr_casadi import Loads, PointForce, Robot, Section, Tube
from ctr_casadi import solve
from reference import reference_kwargs, solve_reference, to_reference


def _tube(name, length, curved, curvature, od, idia, E=55e9, nu=0.33, straight_kxy=None):
    I = np.pi * (od ** 4 - idia ** 4) / 64
    kxy = E * I
    secs = [Section(length - curved, (0.0, 0.0), straight_kxy or kxy, (straight_kxy or kxy) / (1 + nu)),
            Section(curved, curvature, kxy, kxy / (1 + nu))]
    return Tube(name, tuple(secs), od, idia)


TWO = Robot(tubes=(_tube("outer", 0.18, 0.08, (7.0, 0.0), 2.0e-3, 1.6e-3),
                   _tube("inner", 0.26, 0.10, (11.0, 2.0), 1.4e-3, 1.0e-3)))
THREE = Robot(tubes=(_tube("outer", 0.16, 0.05, (5.0, 0.0), 2.4e-3, 2.0e-3),
                     _tube("middle", 0.27, 0.09, (9.0, 0.0), 1.8e-3, 1.4e-3, straight_kxy=0.03),
                     _tube("inner", 0.42, 0.12, (14.0, 0.0), 1.2e-3, 0.8e-3)))

CASES = [
    # robot, alpha, beta, loads
    (TWO, [0.0, 0.8], [-0.03, -0.06], Loads(tip_force=(0.4, -0.2, 0.1))),
    (TWO, [0.3, -1.2], [0.0, -0.02], Loads(tip_moment=(0.01, -0.004, 0.002),
                                            distributed_force=(0.0, -1.0, 0.0))),
    (THREE, [0.0, 1.0, 2.0], [-0.05, -0.1, -0.15], Loads(tip_force=(0.3, -0.2, 0.1),
                                                       tip_moment=(0.005, 0.0, 0.002),
                                                       distributed_force=(0.0, -1.0, 0.0))),
    (THREE, [0.2, -0.6, 0.9], [-0.01, -0.08, -0.12],
     Loads(tip_force=(-0.5, 0.0, -0.1), point_forces=(PointForce(0.1, (0.0, 0.2, 0.0)),),
           distributed_force=(0.5, 0.0, 0.0))),
]


def _by_continuation(robot, alpha, beta, loads, model, method="shooting", steps=5):
    """Both solvers follow the same branch: loads ramped from zero, each step warm-started
    (large loads make some of these robots multistable)."""
    sol = ref = None
    for t in np.linspace(0, 1, steps + 1):
        ramp = loads.scaled(t)
        ref = solve_reference(to_reference(robot), alpha, beta, model=model,
                              guess=None if ref is None else ref["z"], **reference_kwargs(ramp))
        assert ref["converged"]
        sol = solve(robot, alpha, beta, ramp, model=model, method=method, guess=sol)
    return sol, ref


def _tip_errors(sol, ref):
    return (np.linalg.norm(sol.tip_position - ref["p_tip"]),
            np.linalg.norm(sol.tip_tangent - ref["R_tip"][:, 2]))


@pytest.mark.parametrize("method", ["shooting", "collocation"])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_multi_tube_matches_reference(case, method):
    robot, alpha, beta, loads = CASES[case]
    sol, ref = _by_continuation(robot, alpha, beta, loads, "multi", method)
    dp, dt = _tip_errors(sol, ref)
    assert dp < 1e-6 and dt < 1e-5
    np.testing.assert_allclose(sol.twist_tip, ref["theta_tip"], atol=1e-5)
    np.testing.assert_allclose(sol.twist_base, ref["theta_base"], atol=1e-5)


@pytest.mark.parametrize("model", ["single", "rigid"])
@pytest.mark.parametrize("case", [0, 2, 3])
def test_other_models_match_reference(case, model):
    robot, alpha, beta, loads = CASES[case]
    sol, ref = _by_continuation(robot, alpha, beta, loads, model)
    dp, dt = _tip_errors(sol, ref)
    assert dp < 1e-6 and dt < 1e-5


def test_tip_frame_loads_equal_rotated_base_frame_loads():
    robot, alpha, beta, _ = CASES[0]
    body = np.array([0.0, 0.3, 0.1])
    sol = solve(robot, alpha, beta, Loads(tip_force=tuple(body), tip_frame=True))
    world = sol.tip_rotation @ body
    again = solve(robot, alpha, beta, Loads(tip_force=tuple(world)))
    np.testing.assert_allclose(again.tip_position, sol.tip_position, atol=1e-9)


def test_shooting_and_collocation_agree():
    robot, alpha, beta, loads = CASES[2]
    a = solve(robot, alpha, beta, loads, method="shooting")
    b = solve(robot, alpha, beta, loads, method="collocation", guess=None)
    assert np.linalg.norm(a.tip_position - b.tip_position) < 2e-7
    np.testing.assert_allclose(a.twist_tip, b.twist_tip, atol=1e-6)
