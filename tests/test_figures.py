"""Issue 19: the figures say what they show: the solve figure's legend lists every load, the
plan figure shows the surface, its normal and the force at each waypoint in a close-up, the
sweep figure's axes carry units, the snap map dashes its unstable branch."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from ctr_casadi import Loads, PointForce, load_robot, solve
from ctr_casadi.io.robot_figures import plot_plan, plot_robot, plot_sweep
from ctr_casadi.tasks.design import design_variables
from ctr_casadi.tasks.plan import PlanResult

ROBOT = load_robot("two_tube")


@pytest.fixture
def saved(monkeypatch):
    """The figures saved while the test runs."""
    figures = []
    real = Figure.savefig

    def recording(self, *args, **kwargs):
        figures.append(self)
        return real(self, *args, **kwargs)
    monkeypatch.setattr(Figure, "savefig", recording)
    return figures


def legend(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_the_solve_figure_has_every_load_in_its_legend(tmp_path, saved):
    loads = Loads(tip_force=(0.05, 0, 0), tip_moment=(0, 0, 1e-3),
                  distributed_force=(0, 0, -0.2), point_forces=(PointForce(0.1, (0, 0.05, 0)),))
    sol = solve(ROBOT, [0, 1], [-0.05, -0.1], loads)
    plot_robot(sol, tmp_path / "solve.png", loads)
    (fig,) = saved
    entries = legend(fig.axes[0])
    for expected in ("tip force 0.05 N", "tip moment 0.001 N m", "distributed force 0.2 N/m",
                     "point force 0.05 N at s = 100 mm"):
        assert any(e.startswith(expected) for e in entries), (expected, entries)
    assert (tmp_path / "solve.png").stat().st_size > 0


def test_the_plan_figure_shows_surface_normal_and_forces_in_a_close_up(tmp_path, saved):
    normal = np.array([0.0, 0.0, -1.0])
    forces = np.array([0.02, 0.05, 0.08])
    sols = tuple(solve(ROBOT, [0, 0.2 * k], [-0.05, -0.1], Loads(tip_force=tuple(f * normal)))
                 for k, f in enumerate(forces))
    tips = np.array([s.tip_position for s in sols])
    result = PlanResult(True, np.zeros((3, 2)), np.zeros((3, 2)), forces,
                        forces[:, None] * normal, tips, tips, np.zeros(3), sols, (None,) * 3,
                        1.0, normal=normal)
    plot_plan(result, tmp_path / "plan.png")
    (fig,) = saved
    full, close = [a for a in fig.axes if a.name == "3d"]
    for ax in (full, close):
        assert {"surface", "surface normal", "contact force on the robot",
                "waypoints"} <= set(legend(ax))
    labels = [t.get_text() for t in close.texts]
    assert labels == [f"{k + 1}: {f:.3g} N" for k, f in enumerate(forces)]
    # the close-up is around the waypoints, the full view holds the base too
    span = np.ptp(tips, axis=0).max()
    assert np.ptp(close.get_xlim3d()) < 4 * max(span, 0.005) < np.ptp(full.get_zlim3d())


def test_the_sweep_figure_axes_carry_units(tmp_path, saved):
    (kappa,) = design_variables(ROBOT, ["t1.curvature"])
    rows = [{"index": k, kappa.name: c, "snap_free": True, "workspace_volume_m3": 1e-6,
             "min_margin": 0.5, "stiffness_min_N_per_m": 10.0, "reachable_fraction": 1.0}
            for k, c in enumerate((4.0, 6.0))]
    plot_sweep(rows, [(kappa, np.array([4.0, 6.0]))], tmp_path / "sweep.png")
    (fig,) = saved
    assert all(ax.get_xlabel() == "outer.curvature (1/m)" for ax in fig.axes)


def test_the_snap_map_figure_dashes_the_unstable_branch_and_marks_the_snaps(tmp_path, saved):
    from ctr_casadi.analysis.snap import SnapMap
    from ctr_casadi.io.robot_figures import plot_snap_map
    a = np.radians(np.linspace(0, 360, 7))
    stable = np.array([True, True, False, False, True, True, True])
    snap = SnapMap(1, a, a, stable, (a, a), (a[::-1], a[::-1]), (float(a[3]),),
                   (float(a[2]),), (float(a[2]), float(a[3])))
    plot_snap_map(snap, tmp_path / "snap.png")
    (fig,) = saved
    (ax,) = fig.axes
    assert {"equilibria, stable", "equilibria, unstable", "sweep up (warm-started)",
            "sweep down"} <= set(legend(ax))
    dashed = next(line for line in ax.get_lines() if line.get_label() == "equilibria, unstable")
    assert dashed.get_linestyle() == "--"
    # the unstable branch is drawn only where the curve is unstable
    assert np.isnan(dashed.get_ydata()[stable]).all() and \
        np.isfinite(dashed.get_ydata()[~stable]).all()
    assert ax.get_title() == "snaps at 180, 120 deg"
    assert "tube 2" in ax.get_xlabel()
