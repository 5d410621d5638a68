"""The three models against each other and against closed forms (issue 3, item 5), through
the public API only: multi == single in-plane and unloaded, rigid == multi in the limit of
torsionally rigid tubes, single-tube cantilever == F L^3 / (3 EI); plus the documented
properties of the `lock_pair` robot used by scripts/reproduce_paper.py."""

import numpy as np
import pytest

from ctr_casadi import Loads, PointForce, Robot, Section, Tube, load_robot
from ctr_casadi import solve

TIP_ATOL = 1e-9  # m


def _tube(name, straight, curved, kappa, kxy, kz):
    secs = [Section(straight, (0.0, 0.0), kxy, kz)] if straight > 0 else []
    secs.append(Section(curved, (kappa, 0.0), kxy, kz))
    return Tube(name, tuple(secs))


def telescoping_pair(kz_scale=1.0):
    """Two sectioned tubes of different lengths, stiffnesses and curvatures."""
    return Robot(tubes=(
        _tube("outer", 0.10, 0.10, 6.0, 0.030, 0.030 / 1.3 * kz_scale),
        _tube("inner", 0.18, 0.12, 9.0, 0.012, 0.012 / 1.3 * kz_scale),
    ))


BETA = [-0.02, -0.06]  # distal ends at 0.18 m and 0.24 m: telescoping, tube 2 is the tip


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def in_plane_loads(a):
    """Loads in the bending plane of a robot whose tubes all have alpha = a: that plane is
    spanned by Rz(a) e_y and e_z (MODEL.md: at alpha = 0 a tube with (kappa, 0) bends toward
    -y), and moments about its normal Rz(a) e_x (base frame; tip-frame loads in the tip
    frame)."""
    ey, ex = rz(a) @ [0, 1, 0], rz(a) @ [1, 0, 0]
    f = lambda *c: tuple(float(v) for v in c)  # noqa: E731
    return {
        "tip_force": Loads(tip_force=f(*(0.4 * ey + 0.2 * np.array([0, 0, 1])))),
        "tip_force_against_curvature": Loads(tip_force=f(*(-0.6 * ey))),
        "tip_moment": Loads(tip_moment=f(*(0.01 * ex))),
        "distributed_force": Loads(distributed_force=f(*(1.5 * ey - 0.5 * np.array([0, 0, 1])))),
        "point_force": Loads(point_forces=(PointForce(0.1, f(*(-0.5 * ey))),)),
        # in the tip frame R(L) Rz(a) (MODEL.md), whose y axis is Rz(a) e_y in plane
        "tip_frame_force": Loads(tip_force=(0.0, 0.3, -0.1), tip_frame=True),
        "combined": Loads(tip_force=f(*(0.2 * ey)), tip_moment=f(*(-0.004 * ex)),
                          distributed_force=f(*(-0.8 * ey))),
    }


CASES = list(in_plane_loads(0.0))


@pytest.mark.parametrize("a", [0.0, 0.7])
@pytest.mark.parametrize("case", CASES)
def test_multi_and_single_agree_in_plane(case, a):
    robot = telescoping_pair()
    loads = in_plane_loads(a)[case]
    multi = solve(robot, [a, a], BETA, loads, model="multi")
    single = solve(robot, [a, a], BETA, loads, model="single")
    assert multi.converged and single.converged
    np.testing.assert_allclose(multi.tip_position, single.tip_position, rtol=0, atol=TIP_ATOL)
    np.testing.assert_allclose(multi.tip_rotation, single.tip_rotation, rtol=0, atol=1e-8)
    # the case really is loaded and in-plane: the tip moved, the tubes did not twist
    unloaded = solve(robot, [a, a], BETA, model="multi")
    assert np.linalg.norm(multi.tip_position - unloaded.tip_position) > 1e-3
    np.testing.assert_allclose(multi.twist_tip, [a, a], atol=1e-9)
    normal = rz(a) @ [1, 0, 0]
    assert abs(multi.tip_position @ normal) < 1e-12


def test_multi_and_single_differ_out_of_plane():
    """The control case: the comparison above can fail. Out of the bending plane the load
    twists the tubes, which the single-tube model neglects."""
    robot = telescoping_pair()
    loads = Loads(tip_force=(0.4, 0.0, 0.0))
    multi = solve(robot, [0.0, 0.0], BETA, loads, model="multi")
    single = solve(robot, [0.0, 0.0], BETA, loads, model="single")
    assert np.linalg.norm(multi.tip_position - single.tip_position) > 1e-4
    loads = Loads(tip_force=(0.0, 0.4, 0.0))
    multi = solve(robot, [0.0, 1.2], BETA, loads, model="multi")
    single = solve(robot, [0.0, 1.2], BETA, loads, model="single")
    assert np.linalg.norm(multi.tip_position - single.tip_position) > 1e-4


@pytest.mark.parametrize("alpha", [[0.3, 2.1], [-1.0, 1.7], [2.9, -0.4], [0.0, 2.5]])
def test_multi_and_single_agree_without_load(alpha):
    robot = telescoping_pair()
    multi = solve(robot, alpha, BETA, model="multi")
    single = solve(robot, alpha, BETA, model="single")
    np.testing.assert_allclose(multi.tip_position, single.tip_position, rtol=0, atol=TIP_ATOL)
    np.testing.assert_allclose(multi.tip_rotation, single.tip_rotation, rtol=0, atol=1e-8)
    np.testing.assert_allclose(multi.twist_tip, single.twist_tip, rtol=0, atol=1e-9)
    # the case is non-trivial: the tubes twist (theta_i(L) != alpha_i)
    assert np.max(np.abs(multi.twist_tip - np.asarray(alpha))) > 1e-3


@pytest.mark.parametrize("loads", [Loads(), Loads(tip_force=(0.3, -0.2, 0.1)),
                                   Loads(tip_moment=(0.002, 0.003, 0.001),
                                         distributed_force=(0.5, 0.0, 0.0))],
                         ids=["unloaded", "tip_force", "moment_and_distributed"])
def test_rigid_equals_multi_for_very_stiff_torsion(loads):
    alpha = [0.4, 1.9]
    stiff = solve(telescoping_pair(kz_scale=1e6), alpha, BETA, loads, model="multi")
    rigid = solve(telescoping_pair(), alpha, BETA, loads, model="rigid")
    np.testing.assert_allclose(stiff.tip_position, rigid.tip_position, rtol=0, atol=1e-7)
    np.testing.assert_allclose(stiff.twist_tip, alpha, atol=1e-5)  # O(1/kz)
    np.testing.assert_allclose(rigid.twist_tip, alpha, atol=0)
    # the rigid model ignores kz entirely ...
    rigid_stiff = solve(telescoping_pair(kz_scale=1e6), alpha, BETA, loads, model="rigid")
    np.testing.assert_allclose(rigid_stiff.tip_position, rigid.tip_position, atol=1e-12)
    # ... and the limit is non-trivial: with the real kz the tubes twist and the tip moves
    compliant = solve(telescoping_pair(), alpha, BETA, loads, model="multi")
    assert np.linalg.norm(compliant.tip_position - rigid.tip_position) > 1e-4


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, -1, 0), (0.6, 0.8, 0)])
def test_single_tube_cantilever_matches_linear_beam(direction):
    L, EI = 0.2, 0.02
    F = 1e-4 * EI / L ** 2  # a = F L^2 / EI = 1e-4: the linear regime
    robot = Robot(tubes=(Tube("t", (Section(L, (0.0, 0.0), EI, EI / 1.3),)),))
    d = np.asarray(direction, dtype=float)
    sol = solve(robot, [0.0], [0.0], Loads(tip_force=tuple(F * d)), model="single")
    expected = F * L ** 3 / (3 * EI)
    np.testing.assert_allclose(sol.tip_position[:2], expected * d[:2], rtol=1e-6, atol=1e-15)
    assert sol.tip_position[2] == pytest.approx(L, abs=1e-9)


def test_single_tube_cantilever_of_a_straight_pair_uses_the_summed_stiffness():
    """Two straight tubes, the inner one slightly longer (1 mm): F L^3 / (3 (EI_1 + EI_2))
    up to the short last millimetre, which is accounted for in closed form."""
    L, ell, k1, k2 = 0.15, 0.001, 0.03, 0.01
    F = 1e-4 * (k1 + k2) / L ** 2
    robot = Robot(tubes=(Tube("o", (Section(L, (0.0, 0.0), k1, k1 / 1.3),)),
                         Tube("i", (Section(L + ell, (0.0, 0.0), k2, k2 / 1.3),))))
    sol = solve(robot, [0.0, 0.0], [0.0, 0.0], Loads(tip_force=(F, 0.0, 0.0)), model="single")
    # linear beam, stiffness K on [0, L] and k2 on [L, L + ell], tip force F at L + ell
    K, T = k1 + k2, L + ell
    slope_L = F * (T * L - L ** 2 / 2) / K
    defl_L = F * (T * L ** 2 / 2 - L ** 3 / 6) / K
    tail = slope_L * ell + F * ell ** 3 / (3 * k2)
    assert sol.tip_position[0] == pytest.approx(defl_L + tail, rel=1e-5)
    assert sol.tip_position[0] == pytest.approx(F * L ** 3 / (3 * K), rel=0.03)


def test_lock_pair_is_a_balanced_pair_of_combined_curvature_1_over_241_mm():
    robot = load_robot("lock_pair")
    beta = [0.0, -0.018]
    ends = np.asarray(beta) + robot.lengths
    np.testing.assert_allclose(ends, [0.118, 0.118], atol=1e-12)
    aligned = solve(robot, [0.0, 0.0], beta)
    curved = aligned.s > 0.0185
    np.testing.assert_allclose(np.linalg.norm(aligned.u[curved], axis=1), 1 / 0.241, rtol=1e-9)
    assert np.all(np.abs(aligned.u[aligned.s < 0.0175]) < 1e-12)  # 18 mm straight section
    assert aligned.tip_position[1] > 0.01  # curves toward +y (up in the paper's Fig. 5)
    opposed = solve(robot, [-np.pi / 2, np.pi / 2], beta)
    assert np.max(np.abs(opposed.u)) < 1e-9
    np.testing.assert_allclose(opposed.tip_position, [0, 0, 0.118], atol=1e-9)


def test_lock_pair_inner_motor_twist_goes_through_the_18_mm_transmission():
    """theta_2(0) = alpha_2 - beta_2 u_2z(0) with beta_2 = -0.018 (paper eq. 27)."""
    robot = load_robot("lock_pair")
    sol = solve(robot, [-1.0, 1.0], [0.0, -0.018])
    theta0 = sol.twist_base
    assert theta0[0] == pytest.approx(-1.0, abs=1e-12)  # outer motor at s = 0
    assert theta0[1] == pytest.approx(1.0 + 0.018 * sol.u_z[0, 1], abs=1e-12)
    assert abs(sol.u_z[0, 1]) > 0.1  # the inner tube is twisted at the base
