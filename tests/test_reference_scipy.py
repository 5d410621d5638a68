"""Checks of the numpy/scipy reference (tests/reference.py) against closed forms,
so that it can be trusted as an oracle for the CasADi implementation (MODEL.md,
"Checks any implementation must pass")."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from reference import pendulum_psi0, solve_reference

EI, L = 0.05, 0.2  # N m^2, m


def straight(length=L, kxy=EI, kz=EI / 1.3):
    return [dict(length=length, ux=0.0, uy=0.0, kxy=kxy, kz=kz)]


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_small_tip_force_linear_beam():
    a = 1e-4
    F = a * EI / L ** 2
    r = solve_reference([straight()], [0.0], [0.0], tip_force=(F, 0, 0))
    assert r["converged"]
    assert r["p_tip"][0] == pytest.approx(F * L ** 3 / (3 * EI), rel=1e-3)
    assert abs(r["p_tip"][1]) < 1e-15


def test_bisshopp_drucker_large_deflection():
    F = 1.0 * EI / L ** 2  # a = F L^2 / EI = 1
    for model in ("multi", "rigid", "single"):
        r = solve_reference([straight()], [0.0], [0.0], model=model, tip_force=(F, 0, 0))
        assert r["converged"], model
        np.testing.assert_allclose(r["p_tip"] / L, [0.30172, 0.0, 0.94357], rtol=2e-5, atol=2e-5 * 0.3)


def test_tip_moment_circular_arc_and_sign_convention():
    k = 8.0
    M = k * EI
    r = solve_reference([straight()], [0.0], [0.0], tip_moment=(M, 0, 0))
    assert r["converged"]
    arc = np.array([0.0, -(1 - np.cos(k * L)) / k, np.sin(k * L) / k])
    np.testing.assert_allclose(r["p_tip"], arc, atol=1e-12)
    # base moment equals the tip moment (no force), and body curvature u_x = +M/EI:
    # the tip frame is Rx(k L)
    np.testing.assert_allclose(r["z"][1:3], [M, 0.0], atol=1e-12)
    c, s = np.cos(k * L), np.sin(k * L)
    np.testing.assert_allclose(r["R_tip"], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-12)


@pytest.mark.parametrize("alpha", [0.0, 0.7, -2.0])
def test_unloaded_precurved_tube_bends_toward_minus_y(alpha):
    kappa, Lc = 12.0, 0.15
    tube = [dict(length=Lc, ux=kappa, uy=0.0, kxy=EI, kz=EI / 1.3)]
    r = solve_reference([tube], [alpha], [0.0])
    assert r["converged"]
    p0 = np.array([0.0, -(1 - np.cos(kappa * Lc)) / kappa, np.sin(kappa * Lc) / kappa])
    np.testing.assert_allclose(r["p_tip"], Rz(alpha) @ p0, atol=1e-12)
    np.testing.assert_allclose(r["theta_tip"], [alpha], atol=1e-12)


def test_distributed_axial_moment_twists_outer_tube():
    """l = (0, 0, lz) on a straight tube: tau(s) = lz (L - s), so theta(L) = lz L^2 / (2 kz)
    (checks that (R^T l)_z is taken off tau' and that sum tau = mb_z)."""
    lz, kz = 0.02, EI / 1.3
    r = solve_reference([straight(kz=kz)], [0.1], [0.0], dist_moment=(0.0, 0.0, lz))
    assert r["converged"]
    assert r["theta_tip"][0] == pytest.approx(0.1 + lz * L ** 2 / (2 * kz), rel=1e-10)
    np.testing.assert_allclose(r["z"][0], lz * L, rtol=1e-10)  # tau(0) = m_z(0)
    np.testing.assert_allclose(r["p_tip"], [0, 0, L], atol=1e-14)


def _backward_pendulum(psi_L, Ls, c):
    sol = solve_ivp(lambda s, y: [y[1], c * np.sin(y[0])], (Ls, 0.0), [psi_L, 0.0],
                    method="DOP853", rtol=1e-12, atol=1e-14)
    return sol.y[0, -1]


def test_pendulum_closed_form_matches_numerical_integration():
    c = 130.0
    for lsc in (0.3, 1.2, 2.0, 3.0):  # also beyond the snapping limit pi/2
        Ls = lsc / np.sqrt(c)
        for psi_L in np.linspace(-6.0, 12.0, 25):
            assert pendulum_psi0(psi_L, Ls, c) == pytest.approx(_backward_pendulum(psi_L, Ls, c), abs=1e-8)


def test_two_tube_pendulum():
    kappa, kxy = 10.0, EI
    kz = kxy / 1.3
    c = kappa * kappa * kxy * kxy * (1 / kz + 1 / kz) / (kxy + kxy)  # MODEL.md
    Ls = 1.2 / np.sqrt(c)
    tube = [dict(length=Ls, ux=kappa, uy=0.0, kxy=kxy, kz=kz)]
    for psi0_deg in (30.0, 90.0, 150.0, 175.0, -100.0):
        psi0 = np.radians(psi0_deg)
        lo, hi = np.pi * np.floor(psi0 / np.pi), np.pi * np.ceil(psi0 / np.pi)
        psi_L = brentq(lambda x: pendulum_psi0(x, Ls, c) - psi0, lo, hi, xtol=1e-14)
        r = solve_reference([tube, tube], [0.0, psi0], [0.0, 0.0])
        assert r["converged"]
        got = r["theta_tip"][1] - r["theta_tip"][0]
        assert np.degrees(got) == pytest.approx(np.degrees(psi_L), abs=2e-3), psi0_deg


def test_lean_solve_of_the_benchmark_baseline_meets_the_closed_form():
    """The options bench_fk times the reference with (rtol 1e-8, no shape) still give the
    closed-form twist of the two-tube pendulum, and a loaded tip within 1e-6 m of the
    accurate solve; without the shape only the base is sampled."""
    lean = dict(rtol=1e-8, atol=1e-10, tol=1e-7, root_options={"xtol": 1e-12}, shape=False)
    kappa, kxy = 10.0, EI
    kz = kxy / 1.3
    c = kappa * kappa * kxy * kxy * (2 / kz) / (2 * kxy)
    Ls = 1.2 / np.sqrt(c)
    tube = [dict(length=Ls, ux=kappa, uy=0.0, kxy=kxy, kz=kz)]
    psi0 = np.radians(150.0)
    psi_L = brentq(lambda x: pendulum_psi0(x, Ls, c) - psi0, np.pi / 2, np.pi, xtol=1e-14)
    r = solve_reference([tube, tube], [0.0, psi0], [0.0, 0.0], **lean)
    assert r["converged"] and len(r["s"]) == 1
    assert np.degrees(r["theta_tip"][1] - r["theta_tip"][0]) == pytest.approx(
        np.degrees(psi_L), abs=2e-3)
    load = dict(tip_force=(0.3, -0.2, 0.1), dist_force=(0, 0, -0.5))
    accurate = solve_reference([tube, tube], [0.0, 1.0], [0.0, 0.0], **load)
    r = solve_reference([tube, tube], [0.0, 1.0], [0.0, 0.0], **load, **lean)
    assert accurate["converged"] and r["converged"]
    assert np.linalg.norm(r["p_tip"] - accurate["p_tip"]) < 1e-6


def test_pendulum_with_transmission_beta_sign():
    """beta < 0: theta_i(0) = alpha_i - beta_i u_iz(0) (MODEL.md).  Two identical fully
    curved tubes retracted by b: on [0, L] psi still obeys the pendulum with psi'(L) = 0,
    and psi(0) = (alpha_2 - alpha_1) + b psi'(0)."""
    kappa, kxy = 10.0, EI
    kz = kxy / 1.3
    c = kappa ** 2 * kxy ** 2 * (2 / kz) / (2 * kxy)
    Ls, b = 0.8 / np.sqrt(c), 0.03
    tube = [dict(length=Ls + b, ux=kappa, uy=0.0, kxy=kxy, kz=kz)]
    for psi_L in (2.0, -1.0):
        sol = solve_ivp(lambda s, y: [y[1], c * np.sin(y[0])], (Ls, 0.0), [psi_L, 0.0],
                        method="DOP853", rtol=1e-12, atol=1e-14)
        psi0, dpsi0 = sol.y[:, -1]
        r = solve_reference([tube, tube], [0.0, psi0 - b * dpsi0], [-b, -b])
        assert r["converged"]
        assert r["theta_tip"][1] - r["theta_tip"][0] == pytest.approx(psi_L, abs=1e-7)
        assert r["theta_base"][1] - r["theta_base"][0] == pytest.approx(psi0, abs=1e-7)
        # a converged z is a good guess: re-solving from it converges immediately
        r2 = solve_reference([tube, tube], [0.0, psi0 - b * dpsi0], [-b, -b], guess=r["z"])
        assert r2["converged"] and np.allclose(r2["p_tip"], r["p_tip"], atol=1e-12)


def three_tubes(kz_factor=1 / 1.3, alphas_equal=False):
    """Outer, middle, inner tube; straight + curved sections with stiffness jumps."""
    def tube(Ls, Lc, kappa, kxy, soft=1.0):
        return [dict(length=Ls, ux=0.0, uy=0.0, kxy=kxy, kz=kxy * kz_factor),
                dict(length=Lc, ux=kappa, uy=0.0, kxy=soft * kxy, kz=soft * kxy * kz_factor)]
    tubes = [tube(0.20, 0.04, 6.0, 0.08), tube(0.25, 0.06, 9.0, 0.03, 0.7), tube(0.30, 0.08, 14.0, 0.01)]
    beta = [-0.12, -0.14, -0.16]
    return tubes, beta


def test_rigid_equals_multi_for_huge_torsional_stiffness():
    tubes, beta = three_tubes(kz_factor=1e6)
    # moderate relative twists: with a relative twist near pi and these long
    # transmissions the torsionally compliant robot is close to snapping under load
    alpha = [0.3, -0.4, 0.5]
    loads = dict(tip_force=(0.2, -0.1, 0.05), dist_force=(0.0, -0.3, 0.0))
    rm = solve_reference(tubes, alpha, beta, model="multi", **loads)
    rr = solve_reference(tubes, alpha, beta, model="rigid", **loads)
    assert rm["converged"] and rr["converged"]
    np.testing.assert_allclose(rm["p_tip"], rr["p_tip"], atol=1e-6)
    # and with ordinary kz the models do differ (the check is not vacuous)
    tubes2, _ = three_tubes()
    rm2 = solve_reference(tubes2, alpha, beta, model="multi", **loads)
    assert rm2["converged"]
    assert np.linalg.norm(rm2["p_tip"] - rr["p_tip"]) > 1e-4


def test_multi_equals_single_in_plane():
    tubes, beta = three_tubes()
    alpha = [0.0, 0.0, 0.0]
    loads = dict(tip_force=(0.0, 0.3, -0.2), dist_force=(0.0, -0.5, 0.0),
                 point_forces=[(0.05, (0.0, 0.1, 0.05))], tip_moment=(0.004, 0.0, 0.0))
    rm = solve_reference(tubes, alpha, beta, model="multi", **loads)
    rs = solve_reference(tubes, alpha, beta, model="single", **loads)
    assert rm["converged"] and rs["converged"]
    np.testing.assert_allclose(rm["p_tip"], rs["p_tip"], atol=1e-8)
    np.testing.assert_allclose(rm["R_tip"], rs["R_tip"], atol=1e-8)
    assert abs(rm["p_tip"][0]) < 1e-12  # stays in the y-z plane
    np.testing.assert_allclose(rm["theta_tip"], alpha, atol=1e-12)
