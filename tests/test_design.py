"""Pre-curvature design (`ctr design`) and design sweeps (`ctr sweep`).

The design is checked by an independent forward solver (ctr_casadi/reference.py): the
designed robot, re-solved with its new curvatures at the returned actuations, reaches
every target within 1e-5 m; the strain limit, the joint limits and stability hold."""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from ctr_casadi import InputError, Loads, Robot, Section, Tube, load_robot
from ctr_casadi import solve
from ctr_casadi.cli.main import main
from ctr_casadi.backend.compiled import GraphNumeric
from ctr_casadi.tasks.design import design, design_robot, design_variables, param_map, stability_proxy
from ctr_casadi.tasks.design_block import block_function, selection
from ctr_casadi.description.robot import NITI_STRAIN_LIMIT
from ctr_casadi.solvers.solve import graph_for
from ctr_casadi.analysis.stability import stability
from ctr_casadi.io.sweep_files import sweep
from ctr_casadi.tasks.sweep import nominal_beta, parse_axis
from reference import solve_reference, to_reference

TWO = load_robot("two_tube")  # curvatures 8 and 12 1/m


def _targets():
    """Tips of a more curved pair (14, 22 1/m): the second is out of reach of two_tube as
    shipped (its IK misses it by ~1 cm), so the design has to change the curvatures."""
    truth = design_robot(TWO, design_variables(TWO, ["curvature"]), [14.0, 22.0])
    qs = [([0.0, 0.0], [-0.02, -0.08]), ([0.5, 0.8], [-0.06, -0.11]), ([1.0, 1.6], [-0.03, -0.12])]
    return np.array([solve(truth, a, b).tip_position for a, b in qs])


def test_stability_proxy_is_the_jacobi_determinant_of_the_two_tube_closed_form():
    """Equal fully curved tubes at relative rotation pi: det M(s) = cos(sqrt(c) s)."""
    kappa, kxy, nu = 10.0, 0.02, 0.3
    c = kappa ** 2 * (1 + nu)
    sec = (Section(2.0 / np.sqrt(c), (kappa, 0.0), kxy, kxy / (1 + nu)),)
    robot = Robot(tubes=(Tube("outer", sec), Tube("inner", sec)))
    sol = solve(robot, [0, np.pi], [0, 0])
    graph = graph_for(robot, sol.beta, Loads(), "multi", "shooting", previous=sol.graph_key)
    par = graph.par.pack(sol.alpha, sol.beta, robot.params(), Loads().vector())
    sigma, ratio, s = (np.asarray(v).ravel() for v in stability_proxy(graph)(sol.w, par))
    assert np.max(np.abs(ratio - np.cos(np.sqrt(c) * s))) < 1e-6
    assert sigma[0] <= ratio.min() and sigma[0] < 0 and not stability(sol).stable


def test_design_block_on_the_family_equals_the_one_on_the_unrolled_graph():
    """The design block (residual, tip or snap twist, order margins, stability proxy) and
    its Jacobian, on the family's looped functions with the node selection a parameter,
    against the same built on the graph's own unrolled functions: three tubes, where the
    free-end conditions of two tubes freeze at their ends."""
    robot = load_robot("three_tube")
    alpha, beta = np.array([0.0, 2.5, -1.0]), np.array([0.0, -0.05, -0.09])
    sol = solve(robot, alpha, beta)
    looped = graph_for(robot, beta, Loads(), "multi", "shooting", previous=sol.graph_key)
    unrolled = replace(looped, numeric=GraphNumeric(looped))
    assert looped.numeric.looped and not unrolled.numeric.looped
    par = looped.par.pack(alpha, beta, robot.params(), Loads().vector())
    for twist in (None, 2):
        outs = []
        for graph in (looped, unrolled):
            fn, n_order = block_function(graph, twist)
            args = (sol.w, par, graph.numeric.steps, selection(graph))
            y = fn(*args)
            outs.append((np.asarray(y).ravel(), n_order,
                         [np.asarray(j) for j in fn.jacobian()(*args, y)[:2]]))
        (y1, n1, J1), (y2, n2, J2) = outs
        assert n1 == n2 and y1.size == looped.nw + (3 if twist is None else 1) + n1 + 1
        np.testing.assert_allclose(y1, y2, rtol=0, atol=1e-12)
        assert abs(y1[-1] - float(stability_proxy(unrolled)(sol.w, par)[0])) < 1e-12
        for a, b in zip(J1, J2):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * max(1.0, np.abs(b).max()))
    # The proxy's picks: up to 64 running nodes besides s = 0.
    assert 0 < selection(looped)[:len(selection(looped)) // 6].sum() <= 64


def test_curved_length_variable_moves_the_boundary_and_keeps_the_tube_length():
    variables = design_variables(TWO, ["t2.curved_length", "curvature"])
    assert [v.name for v in variables] == ["outer.curvature", "inner.curvature", "inner.curved_length"]
    c, A = param_map(TWO, variables)
    new = TWO.with_params(c + A @ np.array([8.0, 20.0, 0.05]))
    assert new.tubes[1].curved_length == pytest.approx(0.05)
    assert new.tubes[1].length == pytest.approx(TWO.tubes[1].length)
    assert new.tubes[1].sections[-1].curvature == pytest.approx((20.0, 0.0))
    assert new.tubes[0].sections[-1].curvature == pytest.approx((8.0, 0.0))
    # The strain limit bounds the curvature: kappa * OD / 2 <= EPS.
    assert variables[1].upper == pytest.approx(2 * NITI_STRAIN_LIMIT / 1.4e-3)


def test_section_components_by_name_set_that_entry_alone():
    (ux,) = design_variables(TWO, ["t2.2.ux"], strain_limit=None)
    assert ux.name == "inner.2.ux" and ux.initial == TWO.tubes[1].sections[1].curvature[0]
    new = design_robot(TWO, [ux], [3.0])
    changed = np.flatnonzero(new.params() != TWO.params())
    assert new.tubes[1].sections[1].curvature == (3.0, TWO.tubes[1].sections[1].curvature[1])
    assert changed.tolist() == list(ux.indices)
    # The same name with the tube's name or its place, with or without the (last) section.
    names = ["inner.curvature", "t2.curvature", "inner.2.curvature", "t2.2.curvature"]
    assert {design_variables(TWO, [n])[0].indices for n in names} == \
        {design_variables(TWO, ["inner.curvature"])[0].indices}


def test_a_sweep_axis_takes_any_name_a_design_takes():
    var, grid = parse_axis(TWO, "inner.2.ux=-2:2:3")
    assert var.name == "inner.2.ux" and grid.tolist() == [-2.0, 0.0, 2.0]
    assert design_robot(TWO, [var], [2.0]).tubes[1].sections[1].curvature[0] == 2.0
    var, grid = parse_axis(TWO, "t1.curvature=4,8")  # the tube's place: written by its name
    assert var.name == "outer.curvature" and grid.tolist() == [4.0, 8.0]
    with pytest.raises(InputError, match="sections 1..2"):
        parse_axis(TWO, "inner.5.ux=1,2")


def test_designed_robot_reaches_every_target_by_an_independent_solver(tmp_path, terminal):
    capsys = terminal
    targets = _targets()
    path = tmp_path / "T.csv"
    path.write_text("x,y,z\n" + "".join(",".join(f"{v:.12g}" for v in t) + "\n" for t in targets))
    out = tmp_path / "designed.toml"
    code = main(["design", "two_tube", "--targets", str(path), "--vary", "curvature", "--json",
                 "--out", str(out)])
    shown = capsys.readouterr()
    res = json.loads(shown.out)
    assert code == 0 and res["converged"], res["message"]
    assert "design" in shown.err and "round 1: NLP" in shown.err  # its progress
    designed = load_robot(out)  # the written robot file: diameters kept, new curvatures
    kappas = [t["curvature"] for t in res["tubes"]]
    assert kappas[1] > 12.5  # the shipped 12 1/m cannot reach target 2
    for tube, orig, k in zip(designed.tubes, TWO.tubes, kappas):
        assert tube.outer_diameter == orig.outer_diameter
        assert np.hypot(*tube.sections[-1].curvature) == pytest.approx(k, rel=1e-12)
        assert k * tube.outer_diameter / 2 <= NITI_STRAIN_LIMIT + 1e-12
    assert len(res["configurations"]) == len(targets) == len(res["stability"])
    for target, cfg in zip(targets, res["configurations"]):
        alpha, beta = np.array(cfg["alpha"]), np.array(cfg["beta"])
        assert np.all(beta <= 1e-12) and np.all(beta + designed.lengths > 0)
        assert np.all(np.diff(beta + designed.lengths) >= -1e-9)  # telescoping
        ref = solve_reference(to_reference(designed), alpha, beta)
        assert ref["converged"]
        assert np.linalg.norm(ref["p_tip"] - target) < 1e-5
        assert np.linalg.norm(np.array(cfg["tip"]["position"]) - target) < 1e-5
        assert cfg["stability"]["stable"] and cfg["stability"]["margin"] > 0
        again = solve(designed, alpha, beta)  # a cold forward solve finds the same equilibrium
        assert np.linalg.norm(again.tip_position - target) < 1e-5
        assert stability(again).stable


def test_unreachable_target_is_not_converged_exit_1_and_writes_no_robot(tmp_path, capsys):
    path = tmp_path / "T.csv"
    path.write_text("x,y,z\n0,0,0.45\n")  # beyond the robot's 0.3 m
    out = tmp_path / "designed.toml"
    code = main(["design", "two_tube", "--targets", str(path), "--vary", "curvature", "--json",
                 "--out", str(out)])
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert code == 1 and report == {"converged": False, "error": report["error"]}  # why, only
    assert report["error"] and not out.exists() and "Traceback" not in captured.err


@pytest.mark.parametrize("args, option", [
    ([], "--vary"),
    (["--vary", "stiffness"], "--vary"),
    (["--vary", "t9.curvature"], "--vary"),
    (["--vary", "inner.3.curvature"], "--vary"),  # two_tube's inner has sections 1..2
    (["--vary", "inner.1.curved_length"], "--vary"),  # a tube's quantity, not a section's
    (["--vary", "outer.curvature", "--vary", "t1.2.ux", "--strain-limit=none"],
     "--vary: outer.curvature and outer.2.ux set the same parameter"),
    (["--vary", "inner.2.ux"], "--strain-limit"),  # a component is not bounded by the strain
    (["--vary", "curvature", "--strain-limit=-0.1"], "--strain-limit"),
    (["--vary", "curvature", "--objective", "fastest"], None),  # argparse choices
])
def test_design_input_errors_name_the_option(tmp_path, capsys, args, option):
    path = tmp_path / "T.csv"
    path.write_text("x,y,z\n0.01,-0.05,0.2\n")
    code = main(["design", "two_tube", "--targets", str(path)] + args)
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    if option:
        assert f"error: {option}" in err


def test_design_input_errors_targets_and_missing_diameter(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n0,0\n")
    assert main(["design", "two_tube", "--targets", str(bad), "--vary", "curvature"]) == 2
    assert "error: --targets" in capsys.readouterr().err
    good = tmp_path / "T.csv"
    good.write_text("x,y,z\n0.01,-0.05,0.2\n")
    # ha_dupont gives bending stiffness directly: no outer diameter for the strain limit.
    assert main(["design", "ha_dupont", "--targets", str(good), "--vary", "curvature"]) == 2
    err = capsys.readouterr().err
    assert "error: --strain-limit" in err and "outer_diameter" in err and "none" in err
    # A fully curved tube has no straight section to trade for curved length.
    assert main(["design", "ha_dupont", "--targets", str(good), "--vary",
                 "t1.curved_length", "--strain-limit=none"]) == 2
    assert "straight section" in capsys.readouterr().err


SMALL = dict(samples_alpha=2, samples_beta=2, snap_steps=12, max_turns=1)
ONE_TUBE = ('[[tube]]\nname = "t"\nlength = 0.2\ncurved_length = 0.1\ncurvature = 5.0\n'
            'outer_diameter = 2.0e-3\ninner_diameter = 1.6e-3\nyoungs_modulus = 50e9\n'
            'poisson_ratio = 0.3\n')


def test_sweep_runs_on_a_local_dask_cluster_and_writes_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        res = sweep(TWO, ["t1.curvature=6:10:2"], tmp_path,
                    scheduler=cluster.scheduler_address, **SMALL)
    with open(tmp_path / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["index"] for r in rows] == ["0", "1"]
    assert [float(r["outer.curvature"]) for r in rows] == [6.0, 10.0]
    assert all(r["ok"] == "True" and r["error"] == "" for r in rows)
    for r in rows:
        assert 0 <= float(r["reachable_fraction"]) <= 1
        assert float(r["stiffness_min_N_per_m"]) > 0
        assert r["snap_free"] in ("True", "False")
    assert (tmp_path / "sweep.png").stat().st_size > 0 and res.failed == 0
    # --resume keeps the finished points: nothing left to evaluate.
    again = sweep(TWO, ["t1.curvature=6:10:2"], tmp_path, resume=True, workers=1, **SMALL)
    assert again.skipped == 2 and len(again.rows) == 2


def test_sweep_cli_on_local_worker_processes(tmp_path, capsys):
    robot = tmp_path / "one.toml"  # one tube: cheap points, but real worker processes
    robot.write_text(ONE_TUBE)
    code = main(["sweep", str(robot), "--vary", "t1.curvature=2:6:2", "--samples", "2",
                 "--samples-beta", "2", "--workers", "2", "--out", str(tmp_path / "out")])
    assert code == 0, capsys.readouterr().err
    with open(tmp_path / "out" / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and all(r["ok"] == "True" for r in rows)
    # more curvature, more lateral reach
    assert float(rows[1]["reach_radius_m"]) > float(rows[0]["reach_radius_m"])
    assert main(["sweep", str(robot), "--vary", "t1.curvature=2:6"]) == 2
    assert "error: --vary" in capsys.readouterr().err


def test_a_sweep_resumed_after_a_crash_evaluates_the_torn_row_again(tmp_path):
    """A crash can tear the last row of sweep.csv: resuming keeps the whole rows, evaluates
    the torn point again and leaves a whole file in grid order."""
    one = tmp_path / "one.toml"
    one.write_text(ONE_TUBE)
    robot = load_robot(one)
    first = sweep(robot, ["t1.curvature=2:6:3"], tmp_path, workers=1, figures=False, **SMALL)
    path = tmp_path / "sweep.csv"
    lines = path.read_text().splitlines(keepends=True)
    assert len(lines) == 4 and first.failed == 0
    path.write_text("".join(lines[:3]) + lines[3][:len(lines[3]) // 2])  # torn
    again = sweep(robot, ["t1.curvature=2:6:3"], tmp_path, resume=True, workers=1,
                  figures=False, **SMALL)
    assert again.skipped == 2 and again.failed == 0
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["index"] for r in rows] == ["0", "1", "2"]
    assert [float(r["t.curvature"]) for r in rows] == [2.0, 4.0, 6.0]
    # the evaluation is deterministic: the re-evaluated point is the one torn
    assert float(rows[2]["reach_radius_m"]) == pytest.approx(
        float(first.rows[2]["reach_radius_m"]), rel=1e-9)
    # a resume of another grid is refused, naming the option
    with pytest.raises(InputError, match="another sweep") as err:
        sweep(robot, ["t1.curvature=2:8:3"], tmp_path, resume=True, workers=1, **SMALL)
    assert err.value.field == "resume"
    # so is a file that is not a table: binary, or not UTF-8
    for damaged, message in ((b"index,\0\n", "not written by this sweep"),
                             ("index,\xe4\n".encode("latin-1"), "not UTF-8 text")):
        path.write_bytes(damaged)
        with pytest.raises(InputError, match=message) as err:
            sweep(robot, ["t1.curvature=2:6:3"], tmp_path, resume=True, workers=1, **SMALL)
        assert err.value.field == "resume" and path.read_bytes() == damaged


def test_a_sweep_point_without_an_equilibrium_fails_before_its_samples(tmp_path, monkeypatch):
    """1e6 N: the nominal solve (the stiffness's) finds none, and fails the point at once;
    the workspace samples were solved first, minutes a point, to the same end."""
    from ctr_casadi.tasks import sweep as sweep_module
    from conftest import spy
    samples = spy(monkeypatch, sweep_module, "_workspace")
    res = sweep(TWO, ["t1.curvature=6:10:2"], tmp_path, loads=Loads(tip_force=(1e6, 0, 0)),
                workers=1, **SMALL)
    assert res.failed == 2 and samples == []
    assert all("no equilibrium found" in r["error"] for r in res.rows)
    assert res.figure is None and not (tmp_path / "sweep.png").exists()


@pytest.mark.parametrize("option, value, message", [
    ("--samples", "0", "integer >= 1"), ("--samples-beta", "0", "integer >= 1"),
    ("--snap-steps", "8", "integer >= 12"), ("--max-turns", "0", "> 0"),
    ("--workers", "0", "integer >= 1"), ("--seed", "-1", "integer >= 0"),
    ("--scheduler", "no-port", "cannot connect"),
    # a grid too large to run is refused before it is made (not an out-of-memory kill)
    ("--vary", "t1.curvature=2:6:1000000000", "at most 100000 values"),
    ("--vary", "t1.curvature=2:6:1000", "the grid has 1e+06 points")])
def test_sweep_option_errors_name_the_option(tmp_path, capsys, option, value, message):
    out = tmp_path / "out"
    assert main(["sweep", "two_tube", "--vary", "t2.curvature=6:10:1000", option, value,
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"error: {option}:" in err and message in err, err
    assert not out.exists()  # (refused before --out is made)


def test_snap_free_design_makes_the_counter_rotated_pair_stable():
    """--snap-free-at: the shipped pair is unstable counter-rotated at full overlap (it
    snaps); the design lowers kappa_1 kappa_2 until that equilibrium is stable."""
    beta = nominal_beta(TWO)
    assert not stability(solve(TWO, [0, np.pi], beta)).stable
    res = design(TWO, _targets()[:1], ["curvature"], snap_free_beta=beta)
    assert res.converged, res.message
    assert res.snap_checks and all(c["stability"]["stable"] for c in res.snap_checks)
    counter = solve(res.robot, [0, np.pi], beta)
    assert abs(counter.twist_tip[1] - counter.twist_tip[0] - np.pi) < 1e-9
    assert stability(counter).margin > 0
    assert np.prod(res.values) < 8 * 12
    cfg = res.configurations[0]
    assert cfg.error < 1e-6 and cfg.stability.stable


def test_a_sweep_resumed_with_another_robot_or_options_is_refused(tmp_path):
    """The rows kept by a resume must be this sweep's: those of another robot or sample
    count were once kept (only a changed grid was refused) and drawn as its heat map."""
    one = tmp_path / "one.toml"
    one.write_text(ONE_TUBE)
    robot = load_robot(one)
    sweep(robot, ["t1.curvature=2:6:2"], tmp_path, workers=1, figures=False, **SMALL)
    before = (tmp_path / "sweep.csv").read_text()
    longer = tmp_path / "longer.toml"
    longer.write_text(ONE_TUBE.replace("\nlength = 0.2\n", "\nlength = 0.25\n"))
    for other, options, differs in ((load_robot(longer), SMALL, "robot_content"),
                                    (robot, {**SMALL, "samples_alpha": 3}, "samples_alpha")):
        with pytest.raises(InputError, match=differs) as err:
            sweep(other, ["t1.curvature=2:6:2"], tmp_path, resume=True, workers=1,
                  figures=False, **options)
        assert err.value.field == "--resume"
        assert (tmp_path / "sweep.csv").read_text() == before
    again = sweep(robot, ["t1.curvature=2:6:2"], tmp_path, resume=True, workers=1,
                  figures=False, **SMALL)
    assert again.skipped == 2


def test_a_sweep_stopped_before_every_tip_orientation_does_not_call_a_point_snap_free(tmp_path):
    """`--max-turns 0.01` swept nothing, and every point was 'snap-free'. A point whose
    sweep did not cover a full relative tip turn is neither (an empty cell); one tube has
    no relative turn to cover and cannot snap."""
    short = {**SMALL, "max_turns": 0.05}
    res = sweep(load_robot("two_tube"), ["t1.curvature=5"], tmp_path / "two", workers=1,
                figures=False, **short)
    (row,) = res.rows
    assert row["ok"] and row["tip_twist_covered_deg"] < 360 and row["snap_free"] is None
    one = tmp_path / "one.toml"
    one.write_text(ONE_TUBE)
    (row,) = sweep(load_robot(one), ["t1.curvature=5"], tmp_path / "one", workers=1,
                   figures=False, **short).rows
    assert row["ok"] and row["snap_free"] is True


def test_a_sweep_point_without_an_equilibrium_says_so(tmp_path, monkeypatch):
    """A point whose snap sweep finds no equilibrium at its start is a failed row saying
    that (it said 'alphas: must be rows of 2 rotations', of a sweep back down from
    nowhere)."""
    from ctr_casadi.tasks import sweep as sweeps
    monkeypatch.setattr(sweeps, "rotation_sweep",
                        lambda *a, **k: (np.zeros(0), [], [], np.zeros(0), None))
    (row,) = sweep(load_robot("two_tube"), ["t1.curvature=5"], tmp_path, workers=1,
                   figures=False, **SMALL).rows
    assert row["ok"] is False and "no equilibrium at the nominal beta" in row["error"]


def test_a_design_whose_actuation_the_robot_does_not_go_to_is_not_converged(monkeypatch):
    """A designed configuration can be a stable equilibrium on another branch than the one
    the robot goes to from the aligned, unloaded state (`ctr solve --stable` ended 15 mm
    from a target 'reached'). The design checks that path, as IK does for its answers."""
    from types import SimpleNamespace

    from ctr_casadi.tasks import design as designs
    real = designs.solve_stable
    first = design(TWO, _targets()[:1], ["curvature"])
    assert first.converged, first.message  # (the path goes there)

    def elsewhere(*args, **kwargs):  # the path ends 1 cm from where it went
        path = real(*args, **kwargs)
        moved = SimpleNamespace(tip_position=path.solution.tip_position + [0.01, 0, 0])
        return replace(path, solution=moved)
    monkeypatch.setattr(designs, "solve_stable", elsewhere)
    res = design(TWO, _targets()[:1], ["curvature"])
    assert not res.converged and "target(s) 1" in res.message and "--stable" in res.message
