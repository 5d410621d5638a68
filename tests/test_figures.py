"""Issue 19: the figures say what they show: the solve figure's legend lists every load, the
plan figure shows the surface, its normal and the force at each waypoint in a close-up, the
sweep figure's axes carry units, the snap map dashes its unstable branch."""

from __future__ import annotations

from dataclasses import replace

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
    rows = [{"index": k, kappa.name: c, "ok": True, "snap_free": True,
             "workspace_volume_m3": 1e-6,
             "min_margin": 0.5, "stiffness_min_N_per_m": 10.0, "reachable_fraction": 1.0}
            for k, c in enumerate((4.0, 6.0))]
    plot_sweep(rows, [(kappa, np.array([4.0, 6.0]))], tmp_path / "sweep.png")
    (fig,) = saved
    assert all(ax.get_xlabel() == "outer.curvature (1/m)" for ax in fig.axes)
    failed = [{**r, "ok": False} for r in rows]  # (no finished point: no figure)
    assert plot_sweep(failed, [(kappa, np.array([4.0, 6.0]))], tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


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
    rigid = next(line for line in ax.get_lines() if line.get_label() == "torsionally rigid")
    assert list(rigid.get_ydata()) == [0, 360]
    plot_snap_map(replace(snap, start=1.0), tmp_path / "started.png")  # from alpha_2 = 1 rad
    rigid = next(line for line in saved[-1].axes[0].get_lines()
                 if line.get_label() == "torsionally rigid")
    assert np.allclose(rigid.get_ydata(), np.degrees(1.0) + np.array([0, 360]))


def test_3d_figures_are_drawn_to_scale_in_mm(tmp_path, saved):
    """Equal ranges in a cubic box (matplotlib's default box is 4:4:3, which squashed z by a
    quarter), ticks and labels in mm, and the load arrows inside the box."""
    loads = Loads(tip_force=(0, 0, -0.5))
    sol = solve(ROBOT, [0, 1], [-0.05, -0.1], loads)
    plot_robot(sol, tmp_path / "solve.png", loads)
    (fig,) = saved
    ax = fig.axes[0]
    box = np.asarray(ax.get_box_aspect())
    assert np.allclose(box / box[0], 1)
    ranges = [np.ptp(get()) for get in (ax.get_xlim3d, ax.get_ylim3d, ax.get_zlim3d)]
    assert np.allclose(ranges, ranges[0])
    assert [a.get_label_text() for a in (ax.xaxis, ax.yaxis, ax.zaxis)] == \
        ["x (mm)", "y (mm)", "z (mm)"]
    assert ax.zaxis.get_major_formatter()(0.12, 0) == "120"
    arrow_tail = sol.tip_position + 0.25 * float(sol.tube_ends.max()) * np.array([0, 0, 1])
    low, high = ax.get_zlim3d()
    assert low <= arrow_tail[2] <= high


def test_the_solve_figure_of_an_unstable_equilibrium_says_so(tmp_path, saved):
    from ctr_casadi.analysis.stability import stability
    loads = Loads(tip_force=(0, 0, -50))  # buckles the straight pair
    sol = solve(ROBOT, [0, 0], [-0.05, -0.1], loads)
    st = stability(sol)
    assert not st.stable
    plot_robot(sol, tmp_path / "buckled.png", loads, stability=st)
    (fig,) = saved
    assert "UNSTABLE" in fig.axes[0].get_title()


def test_figures_refuse_what_they_cannot_draw_before_writing(tmp_path):
    from ctr_casadi import InputError
    failed = solve(ROBOT, [0, 1], [-0.05, -0.1], Loads(tip_force=(1e6, 0, 0)),
                   raise_on_failure=False)
    with pytest.raises(InputError, match="did not converge") as err:
        plot_robot(failed, tmp_path / "failed.png")
    assert err.value.field == "sol" and not (tmp_path / "failed.png").exists()
    sol = solve(ROBOT, [0, 1], [-0.05, -0.1])
    for name in ("noext", "f.xyz"):  # (matplotlib wrote noext.png and returned 'noext')
        with pytest.raises(InputError, match="a figure is saved as one of") as err:
            plot_robot(sol, tmp_path / "made" / name)
        assert err.value.field == "path" and not (tmp_path / "made").exists()


def test_a_validation_figure_draws_only_the_rows_it_validated(tmp_path, saved):
    from ctr_casadi.cli.main import main
    rows = [(0, 0.3 * k, -0.05, -0.1) for k in range(4)]
    tips = [solve(ROBOT, r[:2], r[2:]).tip_position for r in rows]
    text = "alpha_1,alpha_2,beta_1,beta_2,x,y,z\n" + "".join(
        ",".join(map(str, (*r, *t))) + "\n" for r, t in zip(rows, tips))
    data = tmp_path / "d.csv"
    data.write_text(text + "0,0.5,0.03,-0.1,0,0,0.2\n")  # (beta_1 > 0: not used)
    figure = tmp_path / "v.png"
    assert main(["validate", "two_tube", "--data", str(data), "--plot", str(figure)]) == 1
    (fig,) = saved
    assert "4 of 5 configurations" in fig._suptitle.get_text()
    measured = [line for ax in fig.axes for line in ax.get_lines()
                if line.get_label() == "measured"]
    assert measured and all(len(line.get_xdata()) == 4 for line in measured)
    assert max(np.max(np.abs(line.get_ydata())) for line in measured) < 190  # (not 200 mm)
    # with no row it could use, no figure at all
    data.write_text("alpha_1,alpha_2,beta_1,beta_2,x,y,z\n0,0.5,0.03,-0.1,0,0,0.2\n")
    figure.unlink()
    assert main(["validate", "two_tube", "--data", str(data), "--plot", str(figure)]) == 1
    assert not figure.exists()


def test_calibrate_refuses_a_figure_of_held_out_rows_it_has_none_of(tmp_path, capsys,
                                                                   monkeypatch):
    from pathlib import Path
    from ctr_casadi.cli.main import main
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    code = main(["calibrate", "ha_dupont", "--data", "data/ha_dupont/measured_train.txt",
                 "--fit", "base", "--train-fraction", "1", "--out", str(tmp_path / "c.toml"),
                 "--plot", str(tmp_path / "c.png")])
    assert code == 2 and "error: --plot:" in capsys.readouterr().err
    assert not (tmp_path / "c.toml").exists()


def test_error_distributions_bin_every_error(tmp_path, saved):
    from ctr_casadi.io.validation_figures import plot_error_distributions
    errors = np.r_[np.full(50, 0.002), np.full(50, 0.03)]  # m: half of them beyond 16 mm
    plot_error_distributions({"model": errors}, tmp_path / "e.png")
    (fig,) = saved
    (step,) = fig.axes[1].patches  # (histtype="step": one outline of every bin)
    xy = step.get_xy()
    assert xy[xy[:, 0] >= 29, 1].max() == 50  # the 30 mm errors are in a bin
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["model (mean 16.00 mm)"]
