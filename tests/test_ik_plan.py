"""IK and planning round trips: FK (our default solver and the independent scipy one) of the
returned actuation hits the target; limits and force bounds hold."""

import numpy as np
import pytest

from ctr_casadi import Loads, load_robot
from ctr_casadi import solve
from ctr_casadi.analysis.path import solve_stable
from ctr_casadi.cli.main import main
from ctr_casadi.tasks.ik import inverse_kinematics
from ctr_casadi.tasks.plan import plan
from reference import reference_kwargs, solve_reference, to_reference

ROBOT = load_robot("three_tube")
LOADS = Loads(tip_force=(0.1, 0.0, -0.05), distributed_force=(0.0, -0.3, 0.0))


def _check_limits(robot, beta):
    assert np.all(beta <= 1e-12)
    ends = beta + robot.lengths
    assert np.all(ends > 0)
    assert np.all(np.diff(ends) >= -1e-9)


@pytest.mark.parametrize("seed", [1, 2])
def test_ik_of_fk_of_random_q_converges_and_round_trips(seed):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(-np.pi, np.pi, 3)
    beta = np.array([-0.04, -0.1, -0.13]) + rng.uniform(-0.01, 0.01, 3)
    # the equilibrium the robot reaches at q (for seed 2 a cold solve finds an unstable one)
    target = solve_stable(ROBOT, alpha, beta, LOADS).solution.tip_position
    res = inverse_kinematics(ROBOT, target, loads=LOADS, q0=(np.zeros(3), beta - 0.01))
    assert res.converged, res.message
    _check_limits(ROBOT, res.beta)
    ref = _reference(res.alpha, res.beta)
    assert ref["converged"]
    assert np.linalg.norm(ref["p_tip"] - target) < 1e-5


def _reference(alpha, beta, steps: int = 8):
    """The independent scipy solution at q = (alpha, beta): from its straight-robot guess,
    or, where that guess does not lead to the branch (large relative rotations), by
    continuation in alpha from the aligned robot, each step started from the last."""
    ref = solve_reference(to_reference(ROBOT), alpha, beta, model="multi", guess=None,
                          **reference_kwargs(LOADS))
    z = None
    for t in np.linspace(0.0, 1.0, steps + 1)[1:] if not ref["converged"] else ():
        ref = solve_reference(to_reference(ROBOT), t * np.asarray(alpha), beta, model="multi",
                              guess=z, **reference_kwargs(LOADS))
        if not ref["converged"]:
            break
        z = ref["z"]
    return ref


def test_ik_with_direction_and_user_bounds():
    alpha, beta = np.array([0.3, 1.2, -2.0]), np.array([-0.04, -0.1, -0.13])
    # the equilibrium the robot reaches at q (a cold solve finds an unstable one there,
    # which IK does not answer with)
    sol = solve_stable(ROBOT, alpha, beta, LOADS).solution
    lo = np.array([-0.05, -0.12, -0.14])
    res = inverse_kinematics(ROBOT, sol.tip_position, direction=sol.tip_tangent, loads=LOADS,
                             q0=(alpha + 0.1, beta - 0.005), beta_min=lo)
    assert res.converged, res.message
    assert res.error < 1e-5 and res.direction_error_deg < 1e-3
    assert np.all(res.beta >= lo - 1e-9)
    _check_limits(ROBOT, res.beta)


def test_unreachable_target_reports_closest_point_and_exits_nonzero(terminal):
    res = inverse_kinematics(ROBOT, [0.4, 0.0, 0.1], loads=LOADS, starts=2)
    assert not res.converged and res.error > 0.05
    assert np.linalg.norm(res.tip_position - res.target) == pytest.approx(res.error)
    terminal.readouterr()
    code = main(["ik", "three_tube", "--target=0.4,0,0.1", "--json"])
    out = terminal.readouterr()
    assert code not in (0, 2)
    assert '"converged": false' in out.out and "Traceback" not in out.err
    assert "ik: NLP solves" in out.err  # its progress, at a terminal


def test_plan_five_waypoints_lands_with_bounded_forces_along_the_normal(tmp_path, terminal):
    normal = np.array([0.0, 0.3, -1.0]) / np.linalg.norm([0.0, 0.3, -1.0])
    waypoints = [solve(ROBOT, [0, 1.0, 2.0 + 0.1 * k], [-0.05, -0.1, -0.14],
                       Loads(tip_force=tuple(0.05 * normal))).tip_position for k in range(5)]
    res = plan(ROBOT, np.array(waypoints), normal, 0.02, 0.1)
    assert res.converged, res.message
    shown = terminal.readouterr().err  # its progress, at a terminal
    assert all(stage in shown for stage in ("sequential IK", "joint NLP", "check and stability"))
    assert np.all(res.forces >= 0.02 - 1e-9) and np.all(res.forces <= 0.1 + 1e-9)
    for k, (a, b, f) in enumerate(zip(res.alpha, res.beta, res.tip_forces)):
        _check_limits(ROBOT, b)
        assert np.linalg.norm(np.cross(f, normal)) < 1e-12 and f @ normal > 0
        ref = solve_reference(to_reference(ROBOT), a, b, model="multi", tip_force=tuple(f))
        assert ref["converged"]
        assert np.linalg.norm(ref["p_tip"] - waypoints[k]) < 1e-5


def test_unreachable_waypoint_is_not_converged_exit_1_with_no_plan(tmp_path, capsys):
    """Issue 16: a waypoint the sequential IK does not reach ends the plan as not converged
    (exit 1, as IK's unreachable target), not as bad input (exit 2); its JSON says why and
    holds no actuations, and no figure is drawn."""
    import json
    wp, figure = tmp_path / "wp.csv", tmp_path / "plan.png"
    wp.write_text("x,y,z\n0,0,1.0\n")  # beyond the 0.3 m robot
    code = main(["plan", "two_tube", "--waypoints", str(wp), "--normal=0,0,1", "--force-min=0",
                 "--force-max=0.1", "--json", "--plot", str(figure)])
    out = capsys.readouterr()
    assert code == 1, out.err
    report = json.loads(out.out)
    assert report["converged"] is False and set(report) == {"converged", "error"}
    assert "waypoint 1 is not reachable" in report["error"]
    assert "not converged: waypoint 1" in out.err and "Traceback" not in out.err
    assert not figure.exists()


def _fake_plan(missed: bool):
    """`plan` that raises (no IK answer) or, with ``missed``, returns a plan that misses its
    second waypoint (the CLI's presentation only)."""
    from ctr_casadi import ConvergenceError
    from ctr_casadi.tasks.plan import PlanResult

    def fake(robot, waypoints, *args, **kwargs):
        if not missed:
            raise ConvergenceError("waypoint 2 is not reachable with a tip force of 0.05 N")
        k = len(waypoints)
        return PlanResult(False, np.zeros((k, 2)), np.zeros((k, 2)), np.zeros(k),
                          np.zeros((k, 3)), np.asarray(waypoints), np.asarray(waypoints),
                          np.array([0.0, 0.004]), (None,) * k, (None,) * k, 0.1,
                          "joint NLP did not converge; waypoints missed by up to 0.004 m")
    return fake


@pytest.mark.parametrize("missed", [False, True])
@pytest.mark.parametrize("as_json", [False, True])
def test_a_failed_plan_prints_no_table_of_actuations(missed, as_json, tmp_path, capsys,
                                                     monkeypatch):
    """Exit 1 with converged false and the message; the text output puts nothing on stdout
    (no waypoint table that could be taken for the plan), how far each waypoint is missed
    goes to stderr."""
    import json
    import ctr_casadi.tasks.plan
    monkeypatch.setattr(ctr_casadi.tasks.plan, "plan", _fake_plan(missed))
    wp = tmp_path / "wp.csv"
    wp.write_text("x,y,z\n0,-0.05,0.2\n0,-0.06,0.2\n")
    code = main(["plan", "two_tube", "--waypoints", str(wp), "--normal=0,0,1", "--force-min=0",
                 "--force-max=0.1"] + ["--json"] * as_json)
    out = capsys.readouterr()
    assert code == 1
    assert "not converged: " in out.err and "Traceback" not in out.err
    assert ("missed by 4 mm" in out.err) == missed
    if not as_json:
        assert out.out == ""
        return
    report = json.loads(out.out)
    assert report["converged"] is False
    assert set(report) == {"converged", "error"} | ({"waypoints"} if missed else set())
    assert report["error"].startswith("joint NLP" if missed else "waypoint 2")
    if missed:
        assert [set(w) for w in report["waypoints"]] == [{"target", "missed_by"}] * 2
        assert [w["missed_by"] for w in report["waypoints"]] == [0.0, 0.004]


def test_ik_batch_writes_every_row_and_marks_the_bad_one(tmp_path, capsys):
    import csv
    targets = [solve(ROBOT, [0, 1.0, 2.0 + 0.05 * k], [-0.05, -0.1, -0.14]).tip_position
               for k in range(2)]
    src = tmp_path / "targets.csv"
    src.write_text("x,y,z\n" + "\n".join(",".join(map(str, t)) for t in targets[:1])
                   + "\nnot-a-number,0,0.1\n" + ",".join(map(str, targets[1])) + "\n")
    out = tmp_path / "out.csv"
    code = main(["ik", "three_tube", "--batch", str(src), "--out", str(out)])
    rows = list(csv.DictReader(out.open()))
    assert code == 1 and len(rows) == 3
    assert [r["converged"] for r in rows] == ["True", "False", "True"]
    assert "x" in rows[1]["error"]
    for r, t in zip((rows[0], rows[2]), targets):
        q = [float(r[f"{p}_{i}"]) for p in ("alpha", "beta") for i in (1, 2, 3)]
        tip = solve(ROBOT, q[:3], q[3:]).tip_position
        assert np.linalg.norm(tip - t) < 1e-5
    # the output is a batch `ctr solve` reads (its tip_x.. carried along): its tips are
    # the IK's, and the row IK could not answer is marked there too
    again = tmp_path / "again.csv"
    assert main(["solve", "three_tube", "--batch", str(out), "--out", str(again)]) == 1
    solved = list(csv.DictReader(again.open()))
    assert [r["converged"] for r in solved] == ["True", "False", "True"]
    for r in (solved[0], solved[2]):
        assert max(abs(float(r[c]) - float(r[f"tip_{c}"])) for c in "xyz") < 1e-9


def _random_robot_and_stable_target(seed):
    """A random loaded two-tube robot and the tip of one of its stable configurations (the
    one the path from the aligned, unloaded robot reaches), with that actuation."""
    from conftest import curved_tubes
    rng = np.random.default_rng(seed)
    k1 = rng.uniform(0.02, 0.05)
    robot = curved_tubes([(0.2, rng.uniform(0.05, 0.12), (rng.uniform(5, 12), 0.0), k1, k1 / 1.3),
                          (0.3, rng.uniform(0.08, 0.15), (rng.uniform(8, 16), 0.0),
                           0.6 * k1, 0.6 * k1 / 1.3)])
    loads = Loads(tip_force=tuple(rng.uniform(-0.1, 0.1, 3)))
    while True:
        alpha = rng.uniform(-np.pi, np.pi, 2)
        ends = np.sort(rng.uniform(0.3, 0.9, 2)) * robot.lengths
        ends[1] = max(ends[1], ends[0] + 1e-3)
        beta = np.minimum(ends - robot.lengths, 0.0)
        path = solve_stable(robot, alpha, beta, loads)
        if path.complete and path.stability.stable:
            return robot, loads, path.solution.tip_position


@pytest.mark.parametrize("seed", [11, 12, 13, 14])
def test_ik_answer_is_the_stable_equilibrium_the_robot_reaches(seed):
    """Every IK answer to a reachable loaded target is stable and reproduced by the path
    from the aligned, unloaded robot (`ctr solve --stable`), with angles near q0."""
    robot, loads, target = _random_robot_and_stable_target(seed)
    res = inverse_kinematics(robot, target, loads=loads)
    assert res.converged, res.message
    assert res.stability.stable
    again = solve_stable(robot, res.alpha, res.beta, loads)
    assert again.complete and again.stability.stable
    assert np.linalg.norm(again.solution.tip_position - target) < 1e-5
    assert np.all(np.abs(res.alpha) <= np.pi + 1e-12)  # wrapped to the nearest of q0 = 0


def test_ik_json_states_stability_and_the_closest_point_is_the_same_in_a_batch(tmp_path,
                                                                               capsys):
    import csv
    import json
    far = [0.3, 0.0, 0.1]
    assert main(["ik", "two_tube", f"--target={','.join(map(str, far))}", "--json"]) == 1
    alone = json.loads(capsys.readouterr().out)
    assert alone["converged"] is False and alone["stability"]["stable"] in (True, False)
    near = solve(load_robot("two_tube"), [0.0, 2.0], [-0.05, -0.1]).tip_position
    src = tmp_path / "targets.csv"
    src.write_text("x,y,z\n" + ",".join(map(str, near)) + "\n" + ",".join(map(str, far)) + "\n")
    out = tmp_path / "out.csv"
    assert main(["ik", "two_tube", "--batch", str(src), "--out", str(out)]) == 1
    rows = list(csv.DictReader(out.open()))
    assert [r["converged"] for r in rows] == ["True", "False"]
    assert rows[0]["stable"] == "True" and float(rows[0]["margin"]) > 0
    assert all(int(r["starts"]) >= 1 and float(r["seconds"]) > 0 for r in rows)
    tip = [float(rows[1][c]) for c in ("tip_x", "tip_y", "tip_z")]
    np.testing.assert_allclose(tip, alone["tip"]["position"], atol=1e-9)


def test_targets_draw_their_starts_from_one_set_of_random_samples(monkeypatch):
    """The random samples IK picks its starts from are solved once per robot, loads and
    bounds: a second target solves none; each gets the samples nearest to it."""
    from ctr_casadi import solve_tip
    from ctr_casadi.tasks import ik
    from conftest import spy
    ik._sample_tips.cache_clear()
    calls = spy(monkeypatch, ik, "solve_tips")
    lo, hi = ik.joint_bounds(ROBOT)
    targets = [np.array([0.02, -0.01, 0.2]), np.array([-0.03, 0.04, 0.17])]
    picked = [ik._nearest_samples(ROBOT, targets[0], LOADS, "multi", "shooting", lo, hi, 0, 3)]
    first = len(calls)  # (Newton from cold starts, then the fallbacks of the rows it left)
    assert 1 <= first <= 2
    picked.append(ik._nearest_samples(ROBOT, targets[1], LOADS, "multi", "shooting", lo, hi, 0,
                                      3))
    assert len(calls) == first
    alphas, betas, tips = ik._sample_tips(ROBOT, LOADS, "multi", "shooting", tuple(lo),
                                          tuple(hi), 0)
    for target, (starts, distances) in zip(targets, picked):
        assert len(starts) == 3
        dist = np.linalg.norm(tips - target, axis=1)
        chosen = [int(np.flatnonzero((alphas == a).all(axis=1))[0]) for a, _ in starts]
        np.testing.assert_allclose(distances, dist[chosen], rtol=1e-12)
        others = np.delete(dist, chosen)
        assert max(dist[chosen]) <= np.nanmin(others)
        for k in chosen:  # the stored tips are the forward model's
            tip = solve_tip(ROBOT, alphas[k], betas[k], LOADS).tip_position
            assert np.linalg.norm(tip - tips[k]) < 1e-9


def test_under_a_load_no_equilibrium_bears_the_samples_skip_the_fallbacks(monkeypatch):
    """1e6 N: q_ref's solve finds no equilibrium and Newton none from any sample's cold
    start; the forward solve's fallbacks (seconds a row: IPOPT's 300 iterations, the
    snapping path) are not spent on the 64 samples. Where a sample converges, the others
    take them (the tips are those of a full solve)."""
    from ctr_casadi.solvers import rows
    from ctr_casadi.tasks import ik
    from conftest import spy
    lo, hi = (tuple(b) for b in ik.joint_bounds(ROBOT))
    fallbacks = spy(monkeypatch, rows, "solve_fallbacks")
    huge = Loads(tip_force=(1e6, 0, 0))
    *_, tips = ik._sample_tips(ROBOT, huge, "multi", "shooting", lo, hi, 0, False)
    assert np.isnan(tips).all() and fallbacks == []
    *_, tips = ik._sample_tips(ROBOT, LOADS, "multi", "shooting", lo, hi, 1, False)
    *_, full = ik._sample_tips(ROBOT, LOADS, "multi", "shooting", lo, hi, 1, True)
    np.testing.assert_array_equal(tips, full)


def test_ik_under_a_load_no_equilibrium_bears_says_so_before_any_nlp(monkeypatch):
    """No equilibrium at q0 nor at any sample (1e6 N): each NLP start would spend seconds
    failing the same (the CLI took over ten minutes to say 'not reached')."""
    from ctr_casadi import ConvergenceError
    from ctr_casadi.tasks import ik
    from conftest import spy
    nlps = spy(monkeypatch, ik, "_solve_from")
    with pytest.raises(ConvergenceError, match="no equilibrium found under these loads at "
                                               "q0, nor by Newton from a cold start at any "
                                               "of 64 sampled actuations"):
        inverse_kinematics(ROBOT, [0.02, 0.01, 0.13], loads=Loads(tip_force=(1e6, 0, 0)))
    assert nlps == []


def test_a_closest_point_near_the_target_is_polished_by_the_exact_nlp(monkeypatch):
    """A reachable target (the tip of a random actuation) that no start's NLP reaches: the
    closest-point search stops about 1e-6 m short (its objective is flat there); the exact
    NLP restarted from that point reaches it, and FK of the answer hits the target."""
    from ctr_casadi.tasks import ik
    from conftest import spy
    loads = Loads(tip_force=(0.05, -0.03, 0.0))
    # (target 7 of scripts/bench_ik.py)
    alpha = np.array([-0.4036738186851505, 0.48351336013866075, 0.44432961628423495])
    beta = np.array([-0.06515780589440379, -0.06275848442942658, -0.10594651785830947])
    target = solve_stable(ROBOT, alpha, beta, loads).solution.tip_position
    calls = spy(monkeypatch, ik, "_solve_from")
    res = inverse_kinematics(ROBOT, target, loads=loads)
    assert res.converged and res.error < 1e-8, res.message
    reach = [c[10] for c in calls]
    assert True in reach and reach[-1] is False  # polished after the closest-point search
    sol = solve_stable(ROBOT, res.alpha, res.beta, loads).solution
    assert np.linalg.norm(sol.tip_position - target) < 1e-8


def test_a_joint_plan_the_robot_does_not_reach_stably_gives_the_sequential_ik_plan(tmp_path,
                                                                                    capsys):
    """Four waypoints of the press-and-slide line: the joint NLP (no stability constraint)
    slides waypoints 2-4 onto an unstable branch, which the robot would leave (the forward
    re-solve snaps 5 cm away); the plan returned is the sequential IK one, every waypoint
    reached by a stable equilibrium at the mid force, and says so."""
    xs = np.linspace(0.035, 0.055, 4)
    waypoints = np.column_stack([xs, np.full(4, -0.03), np.full(4, 0.17)])
    res = plan(ROBOT, waypoints, [0.0, 0.0, -1.0], 0.02, 0.15)
    assert res.converged and "returned the sequential IK plan" in res.message
    assert np.allclose(res.forces, 0.085) and all(st.stable for st in res.stability)
    for a, b, f, wp in zip(res.alpha, res.beta, res.tip_forces, waypoints):
        _check_limits(ROBOT, b)
        ref = solve_reference(to_reference(ROBOT), a, b, model="multi", tip_force=tuple(f))
        assert ref["converged"] and np.linalg.norm(ref["p_tip"] - wp) < 1e-5
    path = tmp_path / "waypoints.csv"
    path.write_text("x,y,z\n" + "".join(",".join(map(repr, map(float, wp))) + "\n"
                                         for wp in waypoints))
    capsys.readouterr()
    code = main(["plan", "three_tube", "--waypoints", str(path), "--normal=0,0,-1",
                 "--force-min=0.02", "--force-max=0.15"])
    shown = capsys.readouterr()
    assert code == 0 and "returned the sequential IK plan" in shown.err  # (the CLI says so)
    assert shown.out.count("waypoint ") == 4


def test_a_direction_a_two_tube_robot_cannot_have_is_explained_without_casadi_noise(capsys):
    """Position and direction are 5 conditions, two tubes 4 actuators: the target's position
    is reachable (a forward tip) but not with a tangent across the robot's own. The result
    says why; CasADi's per-call 'NLP is overconstrained' warnings are not passed on."""
    two = load_robot("two_tube")
    sol = solve(two, [0.3, 1.0], [-0.05, -0.1])
    across = np.cross(sol.tip_rotation[:, 2], [1.0, 0.0, 0.0])
    res = inverse_kinematics(two, sol.tip_position, direction=across, starts=1)
    assert not res.converged and res.direction_error_deg > 1.0
    assert "5 conditions and this robot has 4 actuators" in res.message
    assert "overconstrained" not in capsys.readouterr().err


@pytest.mark.parametrize("saved", [True, False])
def test_a_resumed_ik_batch_warm_starts_from_the_last_kept_answer(tmp_path, capsys, saved):
    """As an uninterrupted batch: each row starts from the previous row's answer (among
    redundant ones, the nearest), also the first row after a resume, from the state saved
    at the interruption or from replaying the kept rows. It restarted cold, and a resumed
    batch of a circle of targets took another branch."""
    import csv
    import json
    from unittest import mock

    import ctr_casadi.cli.ik
    from ctr_casadi.io.batch_record import record_path
    targets = [solve(ROBOT, [0, 1.0, 2.0 + 0.05 * k], [-0.05, -0.1, -0.14]).tip_position
               for k in range(3)]
    src = tmp_path / "targets.csv"
    src.write_text("x,y,z\n" + "".join(",".join(map(str, t)) + "\n" for t in targets))
    out = tmp_path / "out.csv"
    real_ik, warms = ctr_casadi.cli.ik.inverse_kinematics, []

    def spy(*args, **kwargs):
        warms.append(kwargs.get("warm"))
        if len(warms) == 3 and stop:
            raise KeyboardInterrupt
        return real_ik(*args, **kwargs)
    stop = True
    with mock.patch.object(ctr_casadi.cli.ik, "inverse_kinematics", spy):
        assert main(["ik", "three_tube", "--batch", str(src), "--out", str(out)]) == 130
        kept = list(csv.DictReader(out.open()))
        assert len(kept) == 2
        if not saved:  # (as after a kill: the rows are replayed)
            record = json.loads(record_path(out).read_text())
            record.pop("interrupted")
            record_path(out).write_text(json.dumps(record))
        stop, warms[:] = False, []
        assert main(["ik", "three_tube", "--batch", str(src), "--out", str(out),
                     "--resume"]) == 0, capsys.readouterr().err
    last = [float(kept[1][f"{p}_{i}"]) for p in ("alpha", "beta") for i in (1, 2, 3)]
    assert warms[-1] is not None and np.allclose(np.r_[warms[-1][0], warms[-1][1]], last,
                                                 atol=1e-9)
    assert len(list(csv.DictReader(out.open()))) == 3


def test_a_plan_on_a_turned_base_reports_the_force_its_solve_takes(capsys, tmp_path):
    """The normal and the waypoints are in the output frame, the loads of `solve` in the base
    frame: on a turned base the reported contact force (output frame) is not what `ctr solve
    --tip-force` takes; `solve_tip_force` is (the base-frame load of the waypoint's solve,
    the robot's own tip force included), and it reproduces the tip."""
    import json

    from ctr_casadi import Base, Robot, robot_to_toml
    c, s = np.cos(0.35), np.sin(0.35)
    turned = Robot(load_robot("two_tube").tubes, name="turned",
                   base=Base(rotation=((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))))
    normal = np.array([0.0, 1.0, 0.0])
    extra = (0.0, 0.0, -0.01)
    waypoints = [solve(turned, [0, 1.0 + 0.1 * k], [-0.05, -0.1],
                       Loads(tip_force=extra)).tip_position for k in range(2)]
    (tmp_path / "turned.toml").write_text(robot_to_toml(turned))
    (tmp_path / "w.csv").write_text("x,y,z\n" + "".join(",".join(map(str, w)) + "\n"
                                                        for w in waypoints))
    code = main(["plan", str(tmp_path / "turned.toml"), "--waypoints", str(tmp_path / "w.csv"),
                 "--normal=0,1,0", "--force-min=0.01", "--force-max=0.05",
                 "--tip-force=0,0,-0.01", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0, report["message"]
    for wp, target in zip(report["waypoints"], waypoints):
        assert np.cross(wp["tip_force"], normal) == pytest.approx(np.zeros(3), abs=1e-12)
        base_frame = np.asarray(turned.base.rotation).T @ wp["tip_force"] + extra
        assert wp["solve_tip_force"] == pytest.approx(base_frame, abs=1e-12)
        tip = solve(turned, wp["alpha"], wp["beta"],
                    Loads(tip_force=tuple(wp["solve_tip_force"]))).tip_position
        assert np.linalg.norm(tip - target) < 1e-6


def test_ik_under_a_point_force_beyond_some_samples_tips_draws_its_starts_from_the_others():
    """A point force at s = 0.25 m lies beyond the tip of a two-tube robot pulled back: IK's
    random start samples that pull it back were an input error of the whole IK ('row 48:
    point_force[1].s'), though the target is reached with the force inside the robot."""
    from ctr_casadi import PointForce
    two = load_robot("two_tube")
    loads = Loads(point_forces=(PointForce(0.25, (0.01, 0.0, 0.0)),))
    q = ([0.0, 1.0], [-0.05, -0.03])
    target = solve(two, *q, loads).tip_position
    res = inverse_kinematics(two, target, loads=loads, starts=4)
    assert res.converged, res.message
    assert np.linalg.norm(solve(two, res.alpha, res.beta, loads).tip_position - target) < 1e-6
