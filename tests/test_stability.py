"""Stability (Jacobi conjugate-point test) against closed forms."""

import numpy as np
import pytest

from ctr_casadi import Loads, PointForce, Robot, Section, Tube, load_robot
from ctr_casadi.backend.compiled import GraphNumeric, Numeric
from ctr_casadi.solvers.solve import graph_for
from ctr_casadi import solve
from ctr_casadi.cli.main import main
from ctr_casadi.analysis.path import solve_stable
from ctr_casadi.analysis.stability import stability
from conftest import straight_tube

KAPPA, KXY, NU = 10.0, 0.02, 0.3
C = KAPPA ** 2 * (1 + NU)  # equal tubes: c = kappa1 kappa2 (1 + nu) (MODEL.md)


def _pair(L, transmission=0.0):
    secs = ((Section(transmission, (0.0, 0.0), KXY, KXY / (1 + NU)),) if transmission else ()) \
        + (Section(L, (KAPPA, 0.0), KXY, KXY / (1 + NU)),)
    return Robot(tubes=(Tube("outer", secs), Tube("inner", secs)))


def _untwisted(robot, beta=(0.0, 0.0)):
    sol = solve(robot, [0, np.pi], list(beta))
    assert abs(sol.twist_tip[1] - sol.twist_tip[0] - np.pi) < 1e-9
    return sol


@pytest.mark.parametrize("L_sqrt_c", [0.8, 1.2, 1.5, 1.65, 2.0])
def test_margin_of_untwisted_pair_is_the_jacobi_field_slope(L_sqrt_c):
    """psi = pi: h = sin(sqrt(c) s), so the margin is h'(L) = cos(L sqrt(c))."""
    robot = _pair(L_sqrt_c / np.sqrt(C))
    st = stability(_untwisted(robot))
    assert st.margin == pytest.approx(np.cos(L_sqrt_c), abs=1e-6)
    assert st.stable == (L_sqrt_c < np.pi / 2)
    if not st.stable:
        assert st.conjugate_point == pytest.approx(np.pi / 2 / np.sqrt(C), rel=1e-3)


def test_boundary_with_transmission_length():
    """sqrt(c) beta_bar tan(sqrt(c) L) = 1 at the boundary."""
    beta_bar = 0.03
    L_star = np.arctan(1 / (np.sqrt(C) * beta_bar)) / np.sqrt(C)
    margins = []
    for L in (0.97 * L_star, 1.03 * L_star):
        robot = _pair(L, transmission=beta_bar)
        margins.append(stability(_untwisted(robot, (-beta_bar, -beta_bar))).margin)
    assert margins[0] > 0 > margins[1]


def test_done_criterion_two_tube_at_relative_rotation_pi():
    robot = _pair(2.0 / np.sqrt(C))
    assert not stability(_untwisted(robot)).stable  # tip twist pi: unstable
    sol = None
    for a in np.linspace(0, np.pi, 17):  # follow the stable branch: it twists
        sol = solve(robot, [0, a], [0, 0], guess=sol)
    assert abs(sol.twist_tip[1] - sol.twist_tip[0] - np.pi) > 0.5
    assert stability(sol).stable
    robot = _pair(1.0 / np.sqrt(C))  # L sqrt(c) = 1: every answer is stable
    for a in np.linspace(0, 2 * np.pi, 9):
        assert stability(solve(robot, [0, a], [0, 0])).stable


@pytest.mark.parametrize("fraction", [0.9, 1.1])
def test_straight_tube_buckles_at_the_euler_load(fraction):
    L, EI = 0.2, 0.02
    P = fraction * np.pi ** 2 * EI / (4 * L ** 2)
    robot = straight_tube(L, EI)
    sol = solve(robot, [0], [0], Loads(tip_force=(0, 0, -P)))
    st = stability(sol)
    assert st.stable == (fraction < 1)
    assert st.margin == pytest.approx(np.cos(np.sqrt(P / EI) * L), abs=1e-5)


def test_stable_continuation_avoids_the_unstable_branch(capsys):
    robot = _pair(2.0 / np.sqrt(C))
    path = solve_stable(robot, [0, np.pi], [0, 0])
    assert path.stability.stable
    assert abs(path.solution.twist_tip[1] - path.solution.twist_tip[0] - np.pi) > 0.5


def test_stable_path_reports_the_snap_it_goes_through():
    """A pair beyond the critical length rotated past pi relative snaps once: `solve_stable`
    says where (after relative rotation pi, with a tip jump) and lands where a path in 3
    degree steps lands (a coarse step that hops onto the other branch is a snap too)."""
    robot = _pair(2.0 / np.sqrt(C))
    end = np.pi + 1.2
    path = solve_stable(robot, [0, end], [0, 0])
    assert len(path.snaps) == 1 and path.complete and path.stability.stable
    snap = path.snaps[0]
    assert snap["alpha"][1] > np.pi and snap["tip_jump"] > 1e-3
    sol = None
    for a in np.linspace(0, end, int(np.degrees(end) / 3) + 1):
        sol = solve(robot, [0, a], [0, 0], guess=sol)
        if not stability(sol).stable:  # past the fold: the robot goes to the other branch
            sol = solve_stable(robot, [0, a], [0, 0]).solution
    np.testing.assert_allclose(path.solution.tip_position, sol.tip_position, atol=1e-6)


def test_cli_reports_stability(capsys):
    import json
    assert main(["solve", "three_tube", "--alpha=0,1,2", "--beta=-0.04,-0.1,-0.13", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["stability"]["stable"] is True
    assert report["stability"]["method"] == "jacobi-conjugate-point"


def test_snap_map_has_hysteresis_exactly_beyond_the_critical_length(terminal):
    from ctr_casadi.analysis.snap import snap_map
    snappy = snap_map(_pair(2.0 / np.sqrt(C)), [0, 0], step=0.12, sweep_steps=36)
    shown = terminal.readouterr().err  # the map's progress, stage by stage
    assert all("snap map" in shown and stage in shown
               for stage in ("sweep up", "sweep down", "equilibrium curve"))
    assert snappy.hysteresis and len(snappy.folds) == 2
    assert snappy.snaps_up[0] > np.pi > snappy.snaps_down[0]  # up snaps late, down early
    assert (~snappy.stable).any() and snappy.stable[0]
    unstable_tip = snappy.tip_twist[~snappy.stable]
    assert unstable_tip.min() < np.pi < unstable_tip.max()  # the middle branch is unstable
    calm = snap_map(_pair(1.2 / np.sqrt(C)), [0, 0], step=0.12, sweep_steps=36)
    assert not calm.hysteresis and not calm.folds and calm.stable.all()


@pytest.mark.parametrize("sweep_steps", [36, 72])
def test_each_fold_of_a_snap_map_is_a_snap_of_its_sweep_small_ones_too(sweep_steps):
    """Sweeping up, the robot leaves its branch at each fold where the curve turns back
    (a maximum of the base twist), sweeping down at each minimum: one snap a sweep step past
    each. This S-curve's upward snap is a jump of about 35 deg, under the 10-usual-steps
    rule alone (which missed it: 'snaps_up: []')."""
    from ctr_casadi.analysis.snap import snap_map
    m = snap_map(load_robot("three_tube"), [-0.05, -0.1, -0.15], alpha=[0, 1, 2], tube=1,
                 step=0.12, sweep_steps=sweep_steps)
    a = m.base_twist
    turns = [i for i in range(1, a.size - 1) if (a[i] - a[i - 1]) * (a[i + 1] - a[i]) < 0]
    up = [a[i] for i in turns if a[i] > a[i - 1]]
    down = [a[i] for i in turns if a[i] < a[i - 1]]
    assert len(up) == len(down) == 1 and down[0] < up[0]  # (the S: hysteresis between)
    h = 2 * np.pi / sweep_steps
    assert len(m.snaps_up) == 1 and up[0] < m.snaps_up[0] <= up[0] + h
    assert len(m.snaps_down) == 1 and down[0] - h <= m.snaps_down[0] < down[0]
    assert m.start == 1.0  # alpha_2 - alpha_1 at the start
    assert abs(m.lag[0] - (m.tip_twist[0] - 1.0)) < 1e-12


def test_a_snap_map_without_an_equilibrium_at_its_start_stops_there(monkeypatch):
    """Under a load no equilibrium bears (`ctr snap --tip-force=1000,0,0`), every step of
    the sweeps went through every fallback of the forward solve (minutes) before the
    start's failure was found. The start is solved first (here: a solve that finds none)."""
    from ctr_casadi import ConvergenceError
    from ctr_casadi.analysis import path, snap

    def none_found(*args, **kwargs):
        raise ConvergenceError("no equilibrium found")
    steps = []
    monkeypatch.setattr(snap, "solve", none_found)
    monkeypatch.setattr(path, "solve", lambda *a, **k: steps.append(a) or solve(*a, **k))
    with pytest.raises(ConvergenceError, match="no equilibrium"):
        snap.snap_map(load_robot("two_tube"), [0, 0], loads=Loads(tip_force=(1e3, 0, 0)))
    assert steps == []


@pytest.mark.parametrize("loads", [Loads(tip_force=(0.1, 0.0, -0.05)),
                                   Loads(point_forces=(PointForce(0.1, (0.05, 0.0, 0.0)),))])
def test_family_jacobi_matrices_equal_the_unrolled_graphs(loads):
    """J(s) from the family's looped variational equations (what `stability` uses) equals the
    Jacobi test shot on the graph's own segment functions, node for node."""
    robot = load_robot("three_tube")
    sol = solve(robot, [0, 1, 2], [-0.05, -0.1, -0.15], loads)
    graph = graph_for(robot, sol.beta, loads, "multi", "shooting", previous=sol.graph_key)
    par = graph.par.pack(sol.alpha, sol.beta, robot.params(), loads.vector())
    assert isinstance(graph.numeric, Numeric)
    s, J = graph.numeric.jacobi(sol.w, par)
    s_ref, J_ref = GraphNumeric(graph).jacobi(sol.w, par)
    np.testing.assert_allclose(s, s_ref, atol=1e-14)
    np.testing.assert_allclose(J, J_ref, atol=1e-10 * np.abs(J_ref).max())
