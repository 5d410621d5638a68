"""Issue 18: validation and calibration on anyone's measured rows.

- Actuations that break ``beta <= 0`` or telescoping by encoder-level amounts are projected
  and flagged; beyond the tolerance a row is reported invalid and the run goes on.
- A fit whose offsets would make a training row infeasible stays feasible, and is written.
- ``ctr validate --out rows.csv`` writes every row; the JSON names the worst rows.
- ``--every K`` on a bistable path gives the equilibria of the dense data.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from ctr_casadi import Robot, Section, Status, Tube, load_robot, robot_to_toml, solve
from ctr_casadi.calibration.validation import validate
from ctr_casadi.calibration.datasets import Dataset, write_csv
from ctr_casadi.cli.main import main
from ctr_casadi.description.loads import ENCODER_TOLERANCE, project_actuation

KXY = 0.02


def pair(inner_straight=0.14) -> Robot:
    """Outer 0.12 m (0.08 curved), inner 0.20 m (0.06 curved) with the default straight part."""
    return Robot(name="pair", tubes=(
        Tube("outer", (Section(0.04, (0.0, 0.0), KXY, KXY / 1.3),
                       Section(0.08, (0.0, 8.0), KXY, KXY / 1.3))),
        Tube("inner", (Section(inner_straight, (0.0, 0.0), KXY / 2, KXY / 2.6),
                       Section(0.06, (0.0, 14.0), KXY / 2, KXY / 2.6)))))


def rows_file(tmp_path, robot, alpha, beta, truth=None) -> tuple:
    """The robot file and a csv of rows whose tips ``truth`` (default: ``robot``) reaches at
    each row's actuation, moved onto the feasible set however far (a real robot is never
    inside out: it sits at the limit its encoders miss)."""
    truth = robot if truth is None else truth
    tips = []
    for a, b in zip(alpha, beta):
        a, b, _ = project_actuation(truth, a, b, tolerance=np.inf)
        tips.append(solve(truth, a, b).tip_position)
    data = Dataset(alpha=np.array(alpha, float), beta=np.array(beta, float),
                   tip=np.array(tips), tangent=None, rows=np.arange(len(alpha)),
                   lines=np.arange(2, len(alpha) + 2), source="rows")
    path = tmp_path / "rows.csv"
    write_csv(data, path)
    robot_path = tmp_path / "robot.toml"
    robot_path.write_text(robot_to_toml(robot))
    return robot_path, path


def test_encoder_level_violations_are_projected_flagged_and_the_rest_validated(tmp_path, capsys):
    robot = pair()
    alpha = [[0.0, 0.3 * k] for k in range(8)]
    end = 0.12  # the outer tube's end at beta_1 = 0; the inner one ends at beta_2 + 0.2
    beta = [[0.0, end + 0.02 - 0.2]] * 8
    beta[2] = [0.0, end - 1e-4 - 0.2]  # the inner tube 0.1 mm inside the outer one
    beta[4] = [0.0, end - 3e-4 - 0.2]  # 0.3 mm inside
    beta[5] = [2e-4, end + 0.02 - 0.2]  # the outer tube 0.2 mm in front of the base
    beta[6] = [0.0, end - 3e-3 - 0.2]  # 3 mm inside: not an encoder error
    robot_path, data = rows_file(tmp_path, robot, alpha, beta)
    out = tmp_path / "per_row.csv"
    code = main(["validate", str(robot_path), "--data", str(data), "--out", str(out), "--json"])
    shown = capsys.readouterr()
    report = json.loads(shown.out)
    assert code == 1  # one row could not be used: said, the others validated
    assert "1 invalid actuation(s): line 8: beta[2]:" in shown.err
    assert (report["rows"], report["projected"], report["invalid"], report["failed"]) == (8, 3, 1, 1)
    assert report["converged"] is False and "1 invalid actuation(s): line 8" in report["error"]
    # The projected rows are where the robot was: its tips, to the solver's accuracy.
    assert report["tip_error"]["max"] < 1e-9
    assert [w["line"] for w in report["worst"]] and all(
        w["line"] != 8 for w in report["worst"])  # (the invalid row has no error)
    table = list(csv.DictReader(out.open()))
    assert [r["line"] for r in table] == [str(k) for k in range(2, 10)]
    flags = [r["flagged"] for r in table]
    assert flags[2] == "projected by 0.0001 m" and flags[4] == "projected by 0.0003 m"
    assert flags[5] == "projected by 0.0002 m"
    assert flags[6].startswith("invalid: line 8: beta[2]:") and "0.003 m inside" in flags[6]
    assert [r["converged"] for r in table] == ["True"] * 6 + ["False", "True"]
    assert all(r["stable"] == "True" for k, r in enumerate(table) if k != 6)
    assert float(table[0]["measured_z"]) == pytest.approx(float(table[0]["z"]), abs=1e-9)


def test_a_one_nanometre_violation_prints_different_numbers():
    robot = pair()
    with pytest.raises(Exception) as info:
        project_actuation(robot, [0, 0], [0.0, 0.12 - 1e-9 - 0.2], tolerance=0.0)
    message = str(info.value)
    assert "1e-09 m inside" in message
    ends = [w for w in message.split() if w.startswith("0.1")]
    assert len(set(ends)) == 2, message


def test_a_fit_whose_offsets_reach_a_telescoping_limit_is_written(tmp_path, capsys):
    """The real inner tube is 2 mm shorter than its file says; one training row (not among
    the fitted ones) has it 0.2 mm in front of the outer tube by its encoders, so the truth
    sits at the limit there. An unconstrained fit of the offsets (-2 mm) would put that row
    1.8 mm inside out, beyond the encoder tolerance; the fit stops at the limit instead,
    and is written."""
    nominal, truth = pair(), pair(inner_straight=0.138)
    t = np.linspace(0, 1, 24)
    alpha = np.c_[0.5 * np.sin(2 * np.pi * t), 2.0 * np.sin(3 * np.pi * t)]
    beta = np.c_[np.zeros(24), np.linspace(-0.075, -0.045, 24)]
    beta[1, 1] = 0.12 + 2e-4 - 0.2  # 0.2 mm in front by the encoders
    robot_path, data = rows_file(tmp_path, nominal, alpha, beta, truth)
    out = tmp_path / "calibrated.toml"
    code = main(["calibrate", str(robot_path), "--data", str(data), "--fit", "offsets",
                 "--fit-every", "4", "--train-fraction", "1", "--out", str(out), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and out.is_file()
    calibrated = load_robot(out)
    for a, b in zip(alpha, beta):  # every training row is one the calibrated robot can take
        project_actuation(calibrated, a, b)
    limit = 0.2 - (2e-4 + ENCODER_TOLERANCE)  # the shortest inner tube the tight row allows
    inner = calibrated.tube_lengths[1]
    assert limit - 1e-7 <= inner < 0.2 - 1e-4  # moved toward the truth, up to the limit
    assert inner == pytest.approx(limit, abs=5e-5)  # the limit holds it
    assert report["unused_rows"] == []
    assert any("line 3" in n and "were refused" in n for n in report["notes"])  # (said)
    history = report["history"]
    assert history[-1]["tip_mean"] < history[0]["tip_mean"]


def test_sparse_rows_follow_the_path_to_the_branch_of_the_dense_rows():
    """A snapping pair rotated a full turn and back: every 10th row validated alone (each
    warm-started from the last kept one) lands on the other branch somewhere; following the
    recorded actuations between them gives the dense rows' equilibria."""
    robot = load_robot("two_tube")
    a2 = np.r_[np.linspace(0, 2 * np.pi, 61), np.linspace(2 * np.pi, 0, 61)[1:]]
    alpha = np.c_[np.zeros_like(a2), a2]
    beta = np.tile([0.0, -0.1], (len(a2), 1))
    data = Dataset(alpha=alpha, beta=beta, tip=np.zeros((len(a2), 3)), tangent=None,
                   rows=np.arange(len(a2)), lines=np.arange(2, len(a2) + 2), source="turn")
    dense = validate(robot, data, progress=False)
    assert dense.converged.all()
    sparse = data.every(10)
    followed = validate(robot, sparse, progress=False)
    jumped = validate(robot, sparse, progress=False, follow=False)
    want = dense.predicted[::10]
    assert np.max(np.linalg.norm(followed.predicted - want, axis=1)) < 1e-9
    assert np.max(np.linalg.norm(jumped.predicted - want, axis=1)) > 1e-3  # (the branch)


def test_an_unloaded_robot_next_to_a_snap_is_solved_and_says_where_it_snapped():
    """Found by a random search: at this q of an unloaded, snapping three-tube robot, Newton
    (cold), the load continuation and IPOPT all fail (a fold lies on the way from the
    aligned robot). The last fallback follows that path with shorter steps and snaps where
    it folds: the equilibrium the independent path follower of `--stable` reaches."""
    from ctr_casadi.analysis.path import solve_stable
    from ctr_casadi.analysis.stability import stability
    kxy, length = (0.02, 0.012, 0.006), (0.15, 0.22, 0.30)
    kappa = (9.460377372205215, 12.388957519721163, 13.493758350432984)
    curved = (0.05303132743866358, 0.05446841791780101, 0.07892152181380818)
    robot = Robot(tubes=tuple(
        Tube(f"t{i + 1}", (Section(length[i] - curved[i], (0.0, 0.0), kxy[i], kxy[i] / 1.3),
                           Section(curved[i], (0.0, kappa[i]), kxy[i], kxy[i] / 1.3)))
        for i in range(3)))
    alpha = [-0.08899590754727571, 2.8943166182826348, -2.236936232615162]
    beta = [-0.02, -0.09, -0.17]
    sol = solve(robot, alpha, beta)
    assert sol.converged and sol.solver.residual < 1e-9
    assert "continuation from the aligned robot (snapped at t = " in sol.solver.method
    assert sol.status is Status.SNAPPED and sol.to_dict()["status"] == "snapped"
    assert stability(sol).stable
    path = solve_stable(robot, alpha, beta)
    assert path.complete and path.snaps  # (it snaps on the way too)
    assert np.linalg.norm(path.solution.tip_position - sol.tip_position) < 1e-9


def test_bounds_hold_an_unphysical_poisson_ratio_and_the_transmission_carries_it():
    """The truth's tubes are held stiffly behind the base (the parts behind it in every
    row, ten times as stiff): they twist less than the nominal model says. Fitting the
    Poisson ratio alone, the fit would make torsion stiffer than bending; the physical
    bound (nu >= 0) holds it there and says so. With the transmission group the fit finds
    the stiffening and the true Poisson ratio, and every stiffness of the calibrated robot
    stays physical."""
    from test_calibration import FAST, synthetic, trajectory
    from ctr_casadi.calibration.fit import calibrate
    from ctr_casadi.calibration.parametrisation import split_at_base
    alpha, beta = trajectory(18)
    beta[:, 0] = -0.03
    beta[:, 1] = np.linspace(-0.10, -0.07, 18)
    data = Dataset(alpha=alpha, beta=beta, tip=np.zeros((18, 3)), tangent=None,
                   rows=np.arange(18), lines=np.arange(2, 20), source="s")
    nominal = pair()
    cut = split_at_base(nominal, data)  # (first sections: 30 mm of the outer, 70 of the inner)
    assert [t.sections[0].length for t in cut.tubes] == pytest.approx([0.03, 0.07])
    truth = Robot(name="truth", tubes=tuple(
        Tube(t.name, (Section(t.sections[0].length, (0.0, 0.0), 10 * t.sections[0].bending_stiffness,
                              10 * t.sections[0].torsional_stiffness),) + t.sections[1:])
        for t in cut.tubes))
    data = synthetic(truth, alpha, beta, 0.0, np.random.default_rng(0))
    alone = calibrate(nominal, data, "poisson", method=FAST, progress=False)
    (nu,) = alone.parameters
    assert nu["active_bound"] == "lower" and nu["value"] == 0.0
    both = calibrate(nominal, data, "poisson,transmission", method=FAST, progress=False)
    fitted = {p["name"]: p for p in both.parameters}
    for tube in ("outer", "inner"):
        assert fitted[f"{tube}.transmission_stiffening"]["value"] == pytest.approx(10, rel=1e-4)
    assert fitted["poisson_ratio"]["value"] == pytest.approx(0.3, abs=1e-4)
    assert all(p["active_bound"] is None for p in both.parameters)
    assert both.train.summary()["tip_error"]["max"] < 1e-8
    assert alone.train.summary()["tip_error"]["max"] > 1e-3
    for tube in both.robot.tubes:
        for sec in tube.sections:
            assert 1 / 1.5 <= sec.torsional_stiffness / sec.bending_stiffness <= 1


@pytest.mark.parametrize("seed", range(3))
def test_projection_lands_on_a_feasible_actuation_within_the_tolerance(seed):
    """Random actuations around the feasible set of random tube lengths: a feasible one is
    kept as it is; one within the tolerance of it is moved onto it by at most the
    tolerance; one farther is refused with the error of `check_actuation`."""
    from ctr_casadi import InputError
    from ctr_casadi.description.loads import check_actuation
    rng = np.random.default_rng(seed)
    seen = set()
    for _ in range(200):
        n = int(rng.integers(2, 4))
        lengths = np.sort(rng.uniform(0.1, 0.3, n))
        robot = Robot(tubes=tuple(Tube(f"t{i + 1}", (Section(float(L), (0.0, 0.0), KXY, KXY / 1.3),))
                                  for i, L in enumerate(lengths)))
        ends = np.sort(rng.uniform(0.02, lengths.min(), n))
        ties = rng.random(n) < 0.5  # distal ends together, or a tube at beta = 0
        ends[1:][ties[1:]] = ends[:-1][ties[1:]]
        beta = np.minimum(ends - lengths, 0)
        beta[rng.random(n) < 0.3] = 0.0
        for i in range(1, n):  # telescoping (where beta <= 0 allows it)
            beta[i] = min(0.0, max(beta[i], beta[i - 1] + lengths[i - 1] - lengths[i]))
        beta = beta + rng.normal(0, 3e-4, n)  # then off it by encoder-level amounts
        try:
            check_actuation(robot, np.zeros(n), beta)
            feasible = True
        except InputError:
            feasible = False
        try:
            _, moved_to, moved = project_actuation(robot, np.zeros(n), beta)
        except InputError:
            assert not feasible
            seen.add("refused")
            continue
        check_actuation(robot, np.zeros(n), moved_to)  # (raises if not feasible)
        assert moved <= ENCODER_TOLERANCE
        assert moved == pytest.approx(np.max(np.abs(moved_to - beta)), abs=1e-15)
        if feasible:
            assert moved == 0 and np.array_equal(moved_to, beta)
        seen.add("kept" if feasible else "projected")
    assert seen == {"kept", "projected", "refused"}  # (every case met)
