"""Issue 7: bad input gives exit code 2 and a message naming the field (no traceback); failed
solves say so (exit 1, ``converged: false``, nothing result-like written); batches write every
row in order, mark bad rows and resume without recomputing finished rows.

Every CLI case runs ``ctr_casadi.cli.main.main`` in-process (`run_cli`); one runs ``python -m
ctr_casadi.cli.main`` in a subprocess for the real exit code."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tomllib
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

import ctr_casadi.cli.solve
from ctr_casadi import (ConvergenceError, InputError, Loads, PointForce, Robot, Section, Tube,
                        load_robot, parse_robot, robot_to_toml)
from ctr_casadi import Status, solve
from ctr_casadi.tasks.design import design
from ctr_casadi.tasks.ik import inverse_kinematics
from ctr_casadi.tasks.plan import plan
from conftest import CTR
from robot_text import Raw, TWO_TUBE, counting_solve, robot_toml, run_cli, two_tube

Q = ["--alpha=0,0", "--beta=-0.1,-0.1"]


def write(tmp_path, text, name="robot.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def assert_input_error(code, out, err, *fields):
    assert code == 2, (code, out, err)
    assert "Traceback" not in out + err
    for field in fields:
        assert field in err, (field, err)


# --- robot files -------------------------------------------------------------------------

BAD_FILES = {
    # id: (changes to TWO_TUBE, fields the message must name)
    "missing field": ({"2.youngs_modulus": None}, ["tube[2]", "youngs_modulus", "missing"]),
    "missing length": ({"1.length": None}, ["tube[1]", "length", "missing"]),
    "missing poisson": ({"1.poisson_ratio": None}, ["tube[1]", "poisson_ratio"]),
    "non-numeric": ({"2.length": "abc"}, ["tube[2]", "length", "must be a number"]),
    "non-numeric diameter": ({"1.outer_diameter": "2mm"}, ["tube[1]", "outer_diameter"]),
    "boolean": ({"2.youngs_modulus": True}, ["tube[2]", "youngs_modulus"]),
    "list for number": ({"1.curved_length": [0.1]}, ["tube[1]", "curved_length"]),
    "nan": ({"2.length": float("nan")}, ["tube[2]", "length", "finite"]),
    "inf": ({"1.youngs_modulus": float("inf")}, ["tube[1]", "youngs_modulus", "finite"]),
    "-inf curvature": ({"2.curvature": float("-inf")}, ["tube[2]", "curvature", "finite"]),
    "nan in curvature vector": ({"2.curvature": [float("nan"), 0.0]}, ["tube[2]", "curvature"]),
    "curvature of 3": ({"2.curvature": [1.0, 2.0, 3.0]}, ["tube[2]", "curvature", "2"]),
    "nan diameter": ({"2.inner_diameter": float("nan")}, ["tube[2]", "inner_diameter"]),
    "id = od": ({"2.inner_diameter": 1.4e-3}, ["tube[2]", "inner_diameter", "outer_diameter"]),
    "id > od": ({"1.inner_diameter": 2.5e-3}, ["tube[1]", "inner_diameter", "outer_diameter"]),
    "no nesting": ({"2.outer_diameter": 1.7e-3}, ["tube[2]", "outer_diameter", "tube[1]",
                                                  "inner_diameter"]),
    "touching": ({"2.outer_diameter": 1.6e-3}, ["tube[2]", "outer_diameter", "tube[1]"]),
    "zero length": ({"2.length": 0.0}, ["tube[2]", "length", "> 0"]),
    "negative length": ({"1.length": -0.2}, ["tube[1]", "length", "> 0"]),
    "negative curved_length": ({"1.curved_length": -0.01}, ["tube[1]", "curved_length"]),
    "curved > length": ({"2.curved_length": 0.5}, ["tube[2]", "curved_length", "length"]),
    "negative modulus": ({"1.youngs_modulus": -5e9}, ["tube[1]", "youngs_modulus"]),
    "poisson out of range": ({"2.poisson_ratio": 0.7}, ["tube[2]", "poisson_ratio"]),
    "unknown tube key": ({"2.curvatur": 12.0}, ["tube[2]", "curvatur", "unknown"]),
    "string name ok but bad od": ({"1.outer_diameter": 0.0}, ["tube[1]", "outer_diameter"]),
    "poisson and shear modulus": ({"2.shear_modulus": 20e9},
                                  ["tube[2]", "shear_modulus and poisson_ratio", "one of"]),
    "stiffness and modulus": ({"1.bending_stiffness": 0.01},
                              ["tube[1]", "bending_stiffness and youngs_modulus", "one of"]),
    "duplicate tube names": ({"2.name": "outer"}, ["tube[2].name", "'outer'", "unique"]),
    # a name must address the tube in design, sweep and calibration parameters (t1.curvature)
    "another tube's place as a name": ({"2.name": "t1"}, ["tube[2].name", "'t1'", "rename"]),
    "a dot in a name": ({"2.name": "a.b"}, ["tube[2].name", "without '.'"]),
    "an empty name": ({"2.name": ""}, ["tube[2].name", "non-empty"]),
    "a number as name": ({"2.name": 5}, ["tube[2].name", "text in quotes"]),
    "a length in mm": ({"2.length": 300.0, "2.curved_length": 120.0},
                       ["tube[2]", "length", "at most 10 m"]),
    "a diameter beyond floats": ({"2.outer_diameter": 1.2e77},  # (its 4th power overflows)
                                 ["tube[2]", "outer_diameter", "too large"]),
    "an integer beyond floats": ({"2.youngs_modulus": int("9" * 400)},
                                 ["tube[2]", "youngs_modulus", "finite"]),
    "a diameter below floats": ({"2.outer_diameter": 1e-90, "2.inner_diameter": 0.0},
                                ["tube[2]", "outer_diameter", "too small"]),  # (I = 0)
    "a modulus whose stiffness underflows": ({"2.youngs_modulus": 1e-320},
                                             ["tube[2]", "bending_stiffness", "> 0"]),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_robot_file(case, tmp_path, capsys):
    changes, fields = BAD_FILES[case]
    path = write(tmp_path, robot_toml(two_tube(**changes)))
    assert_input_error(*run_cli(["solve", path, *Q], capsys), *fields)


def test_the_robot_name_is_text(tmp_path, capsys):
    path = write(tmp_path, robot_toml(TWO_TUBE, top={"name": 7}))
    assert_input_error(*run_cli(["solve", path, *Q], capsys), "name", "text in quotes")


def test_unknown_top_level_key(tmp_path, capsys):
    path = write(tmp_path, robot_toml(TWO_TUBE, top={"nmae": "typo"}))
    assert_input_error(*run_cli(["solve", path, *Q], capsys), "nmae", "unknown")


def test_unknown_section_key(tmp_path, capsys):
    tubes = [dict(name="t", bending_stiffness=0.01, poisson_ratio=0.3,
                  section=[dict(length=0.1, curvature=[0.0, 0.0]),
                           dict(length=0.05, curvature=[5.0, 0.0], curved_length=0.05)])]
    path = write(tmp_path, robot_toml(tubes))
    assert_input_error(*run_cli(["solve", path, "--alpha=0", "--beta=0"], capsys),
                       "tube[1]", "section[2]", "curved_length", "unknown")


def test_bad_section_length(tmp_path, capsys):
    tubes = [dict(name="t", bending_stiffness=0.01, poisson_ratio=0.3,
                  section=[dict(length=0.1, curvature=[0.0, 0.0]),
                           dict(length=-0.05, curvature=[5.0, 0.0])])]
    path = write(tmp_path, robot_toml(tubes))
    assert_input_error(*run_cli(["solve", path, "--alpha=0", "--beta=0"], capsys),
                       "tube[1]", "section[2]", "length")


def test_no_tubes(tmp_path, capsys):
    path = write(tmp_path, 'name = "empty"\n')
    assert_input_error(*run_cli(["solve", path, "--alpha=0", "--beta=0"], capsys), "tube")


def test_tube_not_a_table(tmp_path, capsys):
    path = write(tmp_path, "tube = [1, 2]\n")
    assert_input_error(*run_cli(["solve", path, "--alpha=0", "--beta=0"], capsys), "tube[1]")


def test_malformed_toml_names_the_line(tmp_path, capsys):
    text = robot_toml(two_tube(**{"2.length": Raw("0.30 0.2")}))
    line = text.splitlines().index("length = 0.30 0.2") + 1
    with pytest.raises(tomllib.TOMLDecodeError, match=f"line {line}"):
        tomllib.loads(text)  # the standard library's message carries the line
    code, out, err = run_cli(["solve", write(tmp_path, text), *Q], capsys)
    assert_input_error(code, out, err, "TOML", f"line {line}")


def test_malformed_toml_unclosed_table(tmp_path, capsys):
    text = robot_toml(TWO_TUBE).replace("[[tube]]", "[[tube]", 1)
    code, out, err = run_cli(["solve", write(tmp_path, text), *Q], capsys)
    assert_input_error(code, out, err, "TOML", "line 2")


def test_robot_file_not_utf8(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes(robot_toml(TWO_TUBE).replace('"outer"', '"\xe4u\xdfer"').encode("latin-1"))
    assert_input_error(*run_cli(["solve", path, *Q], capsys), str(path))


@pytest.mark.parametrize("name", ["no_such_robot.toml", "no_such_robot"])
def test_missing_robot_file(name, tmp_path, capsys):
    path = tmp_path / name
    assert_input_error(*run_cli(["solve", path, *Q], capsys), "ROBOT", name)


def test_robot_file_is_a_directory(tmp_path, capsys):
    d = tmp_path / "dir.toml"
    d.mkdir()
    assert_input_error(*run_cli(["solve", d, *Q], capsys), "ROBOT")


def test_parse_robot_api_raises_input_error():
    with pytest.raises(InputError) as info:
        parse_robot(robot_toml(two_tube(**{"2.inner_diameter": 2e-3})))
    assert info.value.field.startswith("tube[2]") and info.value.field.endswith("inner_diameter")


# --- the command line ---------------------------------------------------------------------

BAD_ARGS = {
    "unknown option": (["--bogus"], ["--bogus"]),
    "unknown option value": (["--tip-forces=1,0,0"], ["--tip-forces"]),
    "bad model": (["--model", "elastic"], ["--model", "elastic"]),
    "nan tip force": (["--tip-force=nan,0,0"], ["--tip-force", "finite"]),
    "inf tip moment": (["--tip-moment=0,inf,0"], ["--tip-moment", "finite"]),
    "nan distributed force": (["--distributed-force=0,0,nan"], ["--distributed-force"]),
    "non-numeric force": (["--tip-force=1N,0,0"], ["--tip-force"]),
    "2 force components": (["--tip-force=1,0"], ["--tip-force", "3"]),
    "nan point force": (["--point-force=0.1,nan,0,0"], ["--point-force"]),
    "nan point position": (["--point-force=nan,1,0,0"], ["--point-force"]),
    "point force beyond tip": (["--point-force=0.5,1,0,0"], ["--point-force", "S = 0.5 m is outside every actuation"]),
    "point force behind base": (["--point-force=-0.05,1,0,0"], ["--point-force", "0 < S < 0.3 m"]),
    # inside the longest tube but beyond this actuation's tip (L = 0.2 m at Q)
    "point force beyond this tip": (["--point-force=0.25,1,0,0"],
                                    ["point_force[1].s", "0 < s < L = 0.2 m"]),
}


@pytest.mark.parametrize("case", list(BAD_ARGS))
def test_bad_cli_option(case, capsys):
    extra, fields = BAD_ARGS[case]
    assert_input_error(*run_cli(["solve", "two_tube", *Q, *extra], capsys), *fields)


BAD_Q = {
    "3 alphas for 2 tubes": (["--alpha=0,0,0", "--beta=-0.1,-0.1"], ["alpha", "2", "3"]),
    "1 beta for 2 tubes": (["--alpha=0,0", "--beta=-0.1"], ["beta", "2", "1"]),
    "non-numeric alpha": (["--alpha=0,x", "--beta=-0.1,-0.1"], ["--alpha"]),
    "nan beta": (["--alpha=0,0", "--beta=nan,-0.1"], ["--beta", "finite"]),
    "empty alpha": (["--alpha=", "--beta=-0.1,-0.1"], ["--alpha"]),
    "beta > 0": (["--alpha=0,0", "--beta=0.01,-0.1"], ["beta[1]", "<= 0"]),
    "beta_2 > 0": (["--alpha=0,0", "--beta=-0.1,0.02"], ["beta[2]", "<= 0"]),
    "no telescoping": (["--alpha=0,0", "--beta=-0.05,-0.2"], ["beta[2]", "telescope"]),
    "tube 2 behind base": (["--alpha=0,0", "--beta=-0.1,-0.3"], ["beta[2]", "behind the base"]),
    "tube 1 behind base": (["--alpha=0,0", "--beta=-0.25,-0.1"], ["beta[1]", "behind the base"]),
    "missing beta": (["--alpha=0,0"], ["--beta"]),
    # (1e20 rad is not an angle to a turn: its twist was 5.7e21 deg, its tip another's)
    "alpha beyond an angle's precision": (["--alpha=1e20,1", "--beta=-0.05,-0.1"],
                                          ["alpha[1]", "at most 100000 rad", "1e+20"]),
}


@pytest.mark.parametrize("case", list(BAD_Q))
def test_bad_actuation(case, capsys):
    args, fields = BAD_Q[case]
    assert_input_error(*run_cli(["solve", "two_tube", *args], capsys), *fields)


def test_bad_actuation_api():
    robot = load_robot("two_tube")
    with pytest.raises(InputError, match=r"beta\[2\]"):
        solve(robot, [0, 0], [-0.05, -0.2])
    with pytest.raises(InputError, match="alpha"):
        solve(robot, [0, 0, 0], [-0.1, -0.1])
    with pytest.raises(InputError, match="tip_force"):
        Loads(tip_force=(float("nan"), 0, 0))
    with pytest.raises(InputError, match="alpha"):  # a boolean is not an angle (numpy: 1)
        solve(robot, [0, True], [-0.1, -0.1])
    with pytest.raises(InputError, match="tip_force"):
        Loads(tip_force=(0.5, False, 0))


@pytest.mark.parametrize("make, field", [
    (lambda: Loads(tip_force=(float("nan"), 0, 0)), "tip_force"),
    (lambda: Loads(distributed_moment=(0, 0)), "distributed_moment"),
    (lambda: Loads(tip_moment="abc"), "tip_moment"),
    (lambda: Loads(point_forces=[5]), "point_forces[1]"),
    (lambda: PointForce("a", (1, 0, 0)), "point_force.s"),
    (lambda: PointForce(float("inf"), (1, 0, 0)), "point_force.s"),
    (lambda: PointForce(0.1, (1, float("nan"), 0)), "point_force.force"),
    (lambda: Robot(tubes=(Tube("t", (Section("long", (0.0, 0.0), 0.01, 0.01),)),)),
     "section[1].length"),
    (lambda: Robot(tubes=(Tube("t", (Section(0.1, (0.0, 0.0, 1.0), 0.01, 0.01),)),)),
     "section[1].curvature"),
    (lambda: Robot(tubes=(Tube("t", (Section(0.1, (0.0, 0.0), float("nan"), 0.01),)),)),
     "section[1].bending_stiffness"),
    (lambda: Robot(tubes=(Tube("t", (Section(0.1, (0.0, 0.0), 0.01, 0.01),), 1e-3, 2e-3),)),
     "tube[1] ('t').inner_diameter"),
    (lambda: Robot(tubes=()), "tube"),
])
def test_bad_api_values(make, field):
    with pytest.raises(InputError) as info:
        make()
    assert info.value.field.endswith(field) or info.value.field == field, info.value


def test_batch_option_errors(tmp_path, capsys):
    assert_input_error(*run_cli(["solve", "two_tube", "--batch", tmp_path / "in.csv"], capsys),
                       "--out")
    assert_input_error(*run_cli(["solve", "two_tube", "--batch", tmp_path / "in.csv", "--out",
                                 tmp_path / "out.csv"], capsys), "--batch", "in.csv")
    (tmp_path / "cols.csv").write_text("alpha_1,beta_1\n0,0\n")
    assert_input_error(*run_cli(["solve", "two_tube", "--batch", tmp_path / "cols.csv", "--out",
                                 tmp_path / "out.csv"], capsys), "alpha_2", "beta_2")
    assert_input_error(*run_cli(["solve", "two_tube", *Q, "--no-stability"], capsys),
                       "--no-stability", "only with --batch")


def test_strain_beyond_limit_warns_and_solves(tmp_path, capsys):
    # 120 /m x 1.4 mm / 2 = 8.4 % > 8 %: a warning naming the tube and the strain; still solves
    path = write(tmp_path, robot_toml(two_tube(**{"2.curvature": 120.0})))
    code, out, err = run_cli(["solve", path, *Q], capsys)
    assert code == 0, err
    assert "warning" in err.lower() and "tube[2]" in err and "0.084" in err, err
    assert "tip position" in out and "Traceback" not in err
    code, _, err = run_cli(["solve", path, *Q], capsys)  # again: printed every time
    assert code == 0 and "0.084" in err


def test_torsion_stiffer_than_bending_warns_and_solves(tmp_path, capsys):
    """Issue 18: a file's torsional stiffness whose ratio to the bending stiffness no NiTi
    tube has (a Poisson ratio below 0: what an unbounded fit once wrote) is named, once."""
    tubes = two_tube(**{"2.poisson_ratio": None, "2.torsional_stiffness": 1.2 * 50e9 * 3.1416
                        * (1.4e-3 ** 4 - 1.0e-3 ** 4) / 64})
    path = write(tmp_path, robot_toml(tubes))
    code, out, err = run_cli(["solve", path, *Q], capsys)
    assert code == 0 and "tip position" in out
    assert err.count("warning") == 1 and "tube[2] ('inner').section[1] and 1 other" in err
    assert "Poisson ratio of -0.167" in err and "--fit transmission" in err, err


def test_subprocess_exit_code_and_no_traceback(tmp_path):
    path = write(tmp_path, robot_toml(two_tube(**{"2.outer_diameter": 1.7e-3})))
    proc = subprocess.run([*CTR, "solve", str(path), *Q],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert "tube[2]" in proc.stderr and "outer_diameter" in proc.stderr
    assert proc.stdout == ""
    proc = subprocess.run([*CTR, "solve", "two_tube", *Q,
                           "--bogus"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--bogus" in proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr


# --- failed solves ------------------------------------------------------------------------

#: A 0.1 m NiTi wire (EI ~ 1.4e-3 N m^2) under a 1 MN lateral tip force (F L^2 / EI ~ 7e6):
#: no equilibrium is anywhere near the straight start, and Newton, IPOPT and load
#: continuation (8 steps) all fail. A real failure, not a mock.
WIRE = [dict(name="wire", length=0.1, curved_length=0.0, outer_diameter=1.0e-3,
             inner_diameter=0.8e-3, youngs_modulus=50e9, poisson_ratio=0.3)]
HUGE = (1e6, 0.0, 0.0)


def test_failed_solve_cli(tmp_path, capsys):
    path = write(tmp_path, robot_toml(WIRE))
    plot = tmp_path / "shape.png"
    code, out, err = run_cli(["solve", path, "--alpha=0", "--beta=0", "--tip-force=1e6,0,0",
                              "--json", "--plot", plot], capsys)
    assert code == 1, err
    assert "Traceback" not in out + err
    report = json.loads(out)
    assert report["converged"] is False and report["status"] == "not converged"
    assert "residual" in report["error"] and "try" in report["error"]
    assert report["solver"]["iterations"] > 0 and report["solver"]["residual"] > 1e-10
    assert "tip" not in report  # nothing that looks like a result
    assert "not converged" in err
    assert not plot.exists()


def test_failed_solve_api(tmp_path):
    robot = parse_robot(robot_toml(WIRE))
    sol = solve(robot, [0.0], [0.0], Loads(tip_force=HUGE), raise_on_failure=False)
    assert sol.converged is False and sol.status is Status.NOT_CONVERGED
    assert sol.solver.residual > 1e-10 and "residual" in sol.solver.message
    assert solve(robot, [0.0], [0.0]).status is Status.CONVERGED
    # the raising form (the default) carries the same last iterate
    with pytest.raises(ConvergenceError) as info:
        solve(robot, [0.0], [0.0], Loads(tip_force=HUGE))
    assert info.value.solution is not None and info.value.solution.converged is False
    assert "residual" in str(info.value)


def test_failed_solve_text_output(tmp_path, capsys):
    """Without --json: nothing on stdout that looks like a tip position, no plot."""
    path = write(tmp_path, robot_toml(WIRE))
    code, out, err = run_cli(["solve", path, "--alpha=0", "--beta=0", "--tip-force=1e6,0,0",
                              "--plot", tmp_path / "p.png"], capsys)
    assert code == 1 and "not converged" in err and "Traceback" not in out + err
    assert "tip position" not in out
    assert not (tmp_path / "p.png").exists()


#: `--stable` on two_tube under a 1000 N lateral tip force: the path from the aligned,
#: unloaded robot finds no equilibrium past its first step (t = 1/24 of the load) and none
#: stable to snap to: it never reaches the requested q. (Under 20 N it reaches it, stable,
#: as collocation finds too: its steps are refined in their loads.)
STABLE_ENDS = ["solve", "two_tube", "--alpha=0,2", "--beta=0,0", "--tip-force=1000,0,0",
               "--stable"]


def test_stable_path_that_ends_before_q_is_not_converged_json(tmp_path, capsys):
    """Issue 16: `--stable` never answers another actuation: exit 1, the snaps on the way,
    no tip (nor the statistics of a solve at another q), no figure."""
    plot = tmp_path / "p.png"
    code, out, err = run_cli([*STABLE_ENDS, "--json", "--plot", plot], capsys)
    assert code == 1, err
    report = json.loads(out)
    assert set(report) == {"converged", "status", "model", "error", "snaps"}
    assert report["status"] == "not converged"
    assert report["converged"] is False and "ended at t = 0.042" in report["error"]
    last = report["snaps"][-1]
    assert last["t"] == pytest.approx(1 / 24) and last["alpha"] == pytest.approx([0, 2 / 24])
    assert "no stable" in last["message"]
    assert "snap on the way at t = 0.042, alpha = 0.00, 4.77 deg: no stable" in err
    assert "not converged" in err and "Traceback" not in err
    assert not plot.exists()


def test_stable_path_that_ends_before_q_is_not_converged_text(capsys):
    code, out, err = run_cli(STABLE_ENDS, capsys)
    assert code == 1 and out == "", out  # no tip position, no stability line
    assert "snap on the way at t = 0.042" in err and "not converged" in err


def test_stable_path_that_reaches_q_unstable_is_not_converged(monkeypatch, capsys):
    """A path that reaches q on an unstable equilibrium (nothing stable to snap to there):
    no answer either (exit 1, no tip), not the unstable equilibrium printed as a result."""
    import ctr_casadi.analysis.path as path_module
    from ctr_casadi.analysis.path import StablePath
    from ctr_casadi.analysis.stability import Stability
    sol = solve(load_robot("two_tube"), [0.0, 2.0], [0.0, 0.0])
    snap = {"t": 1.0, "alpha": [0.0, 2.0], "tip_jump": None, "message": "no stable equilibrium"}
    monkeypatch.setattr(path_module, "solve_stable", lambda *a, **k: StablePath(
        sol, Stability(False, -0.1, 0.12), (snap,), True))
    code, out, err = run_cli([*STABLE_ENDS, "--json"], capsys)
    assert code == 1, err
    report = json.loads(out)
    assert report["converged"] is False and "unstable" in report["error"]
    assert report["snaps"] == [snap] and "tip" not in report
    code, out, err = run_cli(STABLE_ENDS, capsys)
    assert code == 1 and out == "" and "snap on the way at t = 1.000" in err


def test_stable_path_that_reaches_q_answers(capsys):
    """Where the path reaches q (5 N), `--stable` answers there (exit 0): tip, stability and
    the (no) snaps on the way."""
    code, out, err = run_cli([*STABLE_ENDS[:4], "--tip-force=5,0,0", "--stable", "--json"],
                             capsys)
    assert code == 0, err
    report = json.loads(out)
    assert report["converged"] is True and report["snaps"] == []
    assert report["stability"]["stable"] is True and len(report["tip"]["position"]) == 3


def test_a_stability_test_with_no_answer_is_not_converged(tmp_path, capsys):
    """A curvature in 1/mm (12000 /m) solves, but the Jacobi field of its stability test
    overflows: no answer (exit 1, JSON with converged false), not an internal error."""
    path = write(tmp_path, robot_toml(two_tube(**{"2.curvature": 12000.0})))
    code, out, err = run_cli(["solve", path, "--alpha=0,0", "--beta=0,0", "--json"], capsys)
    assert code == 1, err
    assert json.loads(out) == {"converged": False, "error": json.loads(out)["error"]}
    assert "the stability test has no answer" in json.loads(out)["error"]
    assert "not converged: the stability test" in err and "internal error" not in err


# --- batches ------------------------------------------------------------------------------

BATCH = [  # alpha_1, alpha_2, beta_1, beta_2
    ("0", "0", "-0.1", "-0.1"),
    ("0.5", "1.0", "-0.1", "-0.15"),
    ("0.2", "abc", "-0.1", "-0.1"),     # non-numeric cell
    ("1.0", "2.0", "-0.05", "-0.1"),
    ("0", "0", "0.05", "-0.1"),         # beta_1 > 0
    ("0", "1", "-0.12", "-0.12"),
]


def write_batch(tmp_path, rows=BATCH, name="in.csv"):
    path = tmp_path / name
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["alpha_1", "alpha_2", "beta_1", "beta_2"])
        w.writerows(rows)
    return path


def read_out(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def check_batch_rows(rows):
    assert [r["alpha_2"] for r in rows] == [r[1] for r in BATCH]  # every row, in order
    assert [r["converged"] for r in rows] == ["True", "True", "False", "True", "False", "True"]
    assert "alpha_2" in rows[2]["error"] and "abc" in rows[2]["error"]
    assert "beta[1]" in rows[4]["error"]
    for r in rows:
        assert (r["x"] != "") == (r["converged"] == "True")
        assert (r["error"] == "") == (r["converged"] == "True")


def same_rows(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if k in ("x", "y", "z") and ra[k]:
                assert float(ra[k]) == pytest.approx(float(rb[k]), abs=1e-9), k
            elif k != "iterations":  # a warm start changes the count, not the result
                assert ra[k] == rb[k], k


def test_batch_bad_rows_are_marked_and_the_rest_solved(tmp_path, capsys):
    src, out = write_batch(tmp_path), tmp_path / "out.csv"
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 1, err  # some rows failed; every row is written
    assert "Traceback" not in err and "2 failed" in err
    rows = read_out(out)
    check_batch_rows(rows)
    sol = solve(load_robot("two_tube"), [1.0, 2.0], [-0.05, -0.1])
    assert float(rows[3]["x"]) == pytest.approx(sol.tip_position[0], abs=1e-9)


def test_batch_all_good_exits_0(tmp_path, capsys):
    src, out = write_batch(tmp_path, rows=[BATCH[0], BATCH[1]]), tmp_path / "out.csv"
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 0, err
    assert [r["converged"] for r in read_out(out)] == ["True", "True"]


def test_batch_row_internal_error_is_marked(tmp_path, capsys):
    src, out = write_batch(tmp_path), tmp_path / "out.csv"
    real = ctr_casadi.cli.solve.solve_tip

    def flaky(robot, alpha, *a, **k):
        if alpha == [0.5, 1.0]:
            raise ZeroDivisionError("boom\nsecond line of a long message")
        return real(robot, alpha, *a, **k)
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", flaky):
        code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 1 and "Traceback" not in err
    rows = read_out(out)
    assert len(rows) == len(BATCH)
    assert rows[1]["converged"] == "False"
    assert rows[1]["error"] == "internal error: ZeroDivisionError: boom second line of a long message"
    assert rows[3]["converged"] == "True"
    assert len(out.read_text().splitlines()) == len(BATCH) + 1  # one line per row
    spy, calls = counting_solve()
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, _ = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"],
                             capsys)
    assert calls == [] and code == 1


def test_batch_row_with_extra_cells(tmp_path, capsys):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text("alpha_1,alpha_2,beta_1,beta_2\n0,0,-0.1,-0.1\n0,0,5,-0,1,-0.1\n0,1,-0.1,-0.1\n")
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 1 and "Traceback" not in err
    rows = read_out(out)
    assert [r["converged"] for r in rows] == ["True", "False", "True"]
    assert "more cell" in rows[1]["error"]


def test_resume_refuses_a_damaged_file(tmp_path, capsys):
    src, out = write_batch(tmp_path), tmp_path / "out.csv"
    run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    lines = out.read_text().splitlines(keepends=True)
    out.write_text("".join(lines[:2] + ["garbage\n"] + lines[3:]))
    code, o, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"], capsys)
    assert_input_error(code, o, err, "--resume", "line 3")


@pytest.mark.parametrize("torn", [False, True])
def test_batch_resume(tmp_path, capsys, torn):
    src = write_batch(tmp_path)
    clean, out = tmp_path / "clean.csv", tmp_path / "out.csv"
    run_cli(["solve", "two_tube", "--batch", src, "--out", clean], capsys)

    spy, calls = counting_solve(fail_at=3)  # Ctrl-C during row 4 (row 3 fails before solving)
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 130 and "resume" in err and "Traceback" not in err
    assert len(read_out(out)) == 3  # the finished rows are on disk
    if torn:  # a crash in the middle of writing row 4
        with out.open("a") as fh:
            fh.write("1.0,2.0,-0.05,-0.1,0.0123")

    spy, calls = counting_solve()
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"],
                               capsys)
    assert code == 1, err  # rows 3 and 5 failed
    assert len(calls) == 3  # rows 4, 5, 6 only
    rows = read_out(out)
    check_batch_rows(rows)
    same_rows(rows, read_out(clean))

    spy, calls = counting_solve()  # resuming a finished batch recomputes nothing
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"],
                               capsys)
    assert calls == [] and code == 1  # its rows 3 and 5 still failed
    same_rows(read_out(out), read_out(clean))


def test_resume_refuses_another_batch(tmp_path, capsys):
    src, out = write_batch(tmp_path), tmp_path / "out.csv"
    run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    other = write_batch(tmp_path, rows=[("9", "9", "-0.1", "-0.1")] + BATCH[1:], name="other.csv")
    code, out_, err = run_cli(["solve", "two_tube", "--batch", other, "--out", out, "--resume"],
                              capsys)
    assert_input_error(code, out_, err, "--resume")
    (tmp_path / "junk.csv").write_text("a,b\n1,2\n")
    code, out_, err = run_cli(["solve", "two_tube", "--batch", src, "--out",
                               tmp_path / "junk.csv", "--resume"], capsys)
    assert_input_error(code, out_, err, "--resume", "header")


def test_a_reader_that_closes_stdout_is_not_an_internal_error(monkeypatch, capsys):
    """`ctr ... | head`: the output pipe closes early; the run ends quietly (exit 141, as a
    process SIGPIPE ends), not as an internal error."""
    import os
    from ctr_casadi.cli.main import main
    read, write_end = os.pipe()
    os.close(read)
    with os.fdopen(write_end, "w", buffering=1) as closed:
        monkeypatch.setattr(sys, "stdout", closed)
        code = main(["solve", "three_tube", "--alpha=0,1,2", "--beta=-0.04,-0.1,-0.13", "--json"])
        monkeypatch.undo()
    assert code == 141
    assert "internal error" not in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["solve", "two_tube", "--alpha=0,0", "--beta=0,0", "--json"],
                                  ["solve", "--help"]])
def test_a_closed_stdout_pipe_ends_the_console_script_quietly(argv):
    """`ctr ... | head` with the reader gone before `ctr` writes: stdout to a pipe is
    buffered, so the broken pipe shows when the entry flushes at exit; it exits 141 with
    nothing on stderr, not with a BrokenPipeError traceback (exit 120)."""
    proc = subprocess.Popen([*CTR, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader has gone
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err and "error" not in err, err


@pytest.mark.parametrize("call, field", [
    (lambda r: design(r, [[0.0, 0.0, 0.2]], strain_limit=-1.0), "strain_limit"),
    (lambda r: inverse_kinematics(r, [0.0, float("nan"), 0.2]), "target"),
    (lambda r: plan(r, [[0.0, 0.0, 0.2]], [0.0, 0.0, 1.0], 1.0, 0.5), "force_min/force_max"),
])
def test_library_errors_name_python_parameters(call, field):
    """The library names its own parameters; the CLI translates them into options."""
    with pytest.raises(InputError) as info:
        call(load_robot("two_tube"))
    assert info.value.field == field


@pytest.mark.parametrize("argv, option", [
    (["plan", "two_tube", "--waypoints", "missing.csv", "--normal=0,0,1", "--force-min=0",
      "--force-max=1"], "--waypoints"),
    (["plan", "two_tube", "--waypoints", "WP", "--normal=0,0,1", "--force-min=2",
      "--force-max=1"], "--force-min/--force-max"),
    (["design", "two_tube", "--targets", "missing.csv", "--vary", "curvature"], "--targets"),
    (["ik", "two_tube", "--target=0,0.01,nan"], "--target"),
])
def test_cli_names_the_option_of_a_library_error(argv, option, tmp_path, capsys):
    argv = [str(tmp_path / "wp.csv") if a == "WP" else a for a in argv]
    (tmp_path / "wp.csv").write_text("x,y,z\n0,0,0.2\n")
    code, _, err = run_cli(argv, capsys)
    assert code == 2 and err.startswith(f"error: {option}: "), err


def test_section_stiffness_replaces_the_tubes_and_names_round_trip():
    """A section's own stiffness replaces the tube's (no conflict across the levels), and
    names with quotes and backslashes are written so that they read back."""
    tubes = two_tube(**{"2.name": 'in"ner\\'})
    inner = {k: v for k, v in tubes[1].items() if k not in ("length", "curved_length",
                                                            "curvature")}
    inner["section"] = [dict(length=0.18, curvature=0.0),
                        dict(length=0.12, curvature=12.0, shear_modulus=20e9)]
    robot = parse_robot(robot_toml([tubes[0], inner]))
    second_moment = np.pi * (1.4e-3 ** 4 - 1.0e-3 ** 4) / 64
    assert robot.tubes[1].sections[1].torsional_stiffness == pytest.approx(
        20e9 * 2 * second_moment)
    assert robot.tubes[1].sections[0].torsional_stiffness == pytest.approx(
        50e9 * second_moment / 1.3)
    back = parse_robot(robot_to_toml(robot))
    assert [t.name for t in back.tubes] == ["outer", 'in"ner\\']


@pytest.mark.parametrize("argv, message", [
    (["--plot", "tip.xyz"], "--plot: 'tip.xyz': a figure is saved as one of .png"),
    (["--plot", "DIR"], "--plot: 'DIR': a figure is saved"),
    (["--plot", "DIR/sub/tip.png/"], None),
])
def test_output_paths_are_checked_before_solving(argv, message, tmp_path, capsys):
    """A figure in an unknown format or a directory as --out is refused (exit 2, the option
    named) before any solve, never an internal error after it."""
    argv = [a.replace("DIR", str(tmp_path)) for a in argv]
    code, _, err = run_cli(["solve", "two_tube", "--alpha=0,1", "--beta=-0.05,-0.1", *argv],
                           capsys)
    if message is None:  # a missing directory is made: the figure is written
        assert code == 0 and (tmp_path / "sub" / "tip.png").is_file(), err
    else:
        assert code == 2 and message.replace("DIR", str(tmp_path)) in err, err
    rows = tmp_path / "rows.csv"
    rows.write_text("alpha_1,alpha_2,beta_1,beta_2\n0,1,-0.05,-0.1\n")
    code, _, err = run_cli(["solve", "two_tube", "--batch", rows, "--out", tmp_path], capsys)
    assert code == 2 and f"--out: '{tmp_path}' is a directory" in err, err


@pytest.mark.parametrize("option, path, message", [
    ("--shape", "/dev/null", "'/dev/null' is not a regular file"),  # never renamed over
    ("--shape", "/proc/ctr_shape.csv", "cannot write in the directory '/proc'"),
    ("--plot", "/proc/ctr_tip.png", "cannot write in the directory '/proc'"),
])
def test_outputs_a_file_cannot_replace_are_refused_before_solving(option, path, message,
                                                                   capsys):
    """Outputs are written beside the file and renamed over it: a device or a pseudo file
    system is refused up front (exit 2), and /dev/null stays a device."""
    if not Path("/proc").is_dir():
        pytest.skip("no /proc here")
    code, out, err = run_cli(["solve", "two_tube", "--alpha=0,1", "--beta=-0.05,-0.1",
                              option, path], capsys)
    assert code == 2 and f"error: {option}: " in err and message in err, err
    assert out == "" and Path("/dev/null").is_char_device()


def test_a_sweep_folder_that_is_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "taken").write_text("x")
    code, _, err = run_cli(["sweep", "two_tube", "--vary", "t1.curvature=2:4:2", "--out",
                            tmp_path / "taken"], capsys)
    assert code == 2 and "error: --out: " in err and "is a file, not a directory" in err, err
    assert (tmp_path / "taken").read_text() == "x"


def test_json_has_no_infinity(capsys):
    """JSON has no Infinity or NaN: a value that is not finite is written as null."""
    from ctr_casadi.cli.main import print_json
    print_json({"residual": float("inf"), "tip": np.array([1.0, np.nan]), "n": np.int64(3)})
    assert json.loads(capsys.readouterr().out) == {"residual": None, "tip": [1.0, None],
                                                   "n": 3}


def test_tables_of_rows_mark_what_is_missing(tmp_path):
    """The studies' tables: a markdown cell is '-' where a value is None or not finite; the
    CSV of the same rows leaves it empty and keeps the numbers to 12 digits."""
    from ctr_casadi.io.batch_files import write_table
    from ctr_casadi.io.reports import markdown_table
    rows = [{"name": "a", "x": 1 / 3, "ok": True}, {"name": "b", "x": float("nan"), "ok": None}]
    text = markdown_table(rows, [("name", "name", ""), ("x", "x (m)", ".3f"), ("ok", "ok", "")])
    assert text.split("\n") == ["| name | x (m) | ok |", "|---|---|---|",
                                "| a | 0.333 | True |", "| b | - | - |"]
    write_table(tmp_path / "t.csv", rows)
    assert (tmp_path / "t.csv").read_text() == "name,x,ok\na,0.333333333333,True\nb,,\n"


def test_version(capsys):
    import ctr_casadi
    code, out, _ = run_cli(["--version"], capsys)
    assert code == 0 and out.strip() == f"ctr_casadi {ctr_casadi.__version__}"


def test_the_ctr_console_script_is_the_cli_entry():
    """The installed `ctr` command (pyproject's console script) is `cli.main.entry`."""
    from importlib.metadata import entry_points
    from ctr_casadi.cli.main import entry
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "ctr"]
    assert script.load() is entry


def _options():
    import argparse
    from ctr_casadi.cli.main import build_parser
    parser = build_parser()
    return [(name, action) for name, command in parser.commands.choices.items()
            for action in command._actions if not isinstance(action, argparse._HelpAction)]


@pytest.mark.parametrize("name,action", _options(),
                         ids=lambda v: getattr(v, "dest", v))
def test_every_option_says_what_it_takes(name, action):
    """Every argument of every command has help; a choice lists its allowed values, an
    option that takes numbers names its unit (or says it is a count, a 1-based index or a
    unit vector)."""
    text = action.help or ""
    assert len(text) > 10, f"ctr {name} {action.option_strings or action.dest}: no help"
    for choice in action.choices or ():
        assert choice in text, f"ctr {name} {action.option_strings}: {choice} not in its help"
    numeric = action.type is float or (action.metavar or "").count(",") >= 1
    if numeric and action.nargs != 0:
        units = (" m", "rad", " N", "1/m", "1-based", "unit vector", "base turns", "rotations")
        assert any(u in text for u in units), f"ctr {name} {action.option_strings}: unit?"


@pytest.mark.parametrize("option, value, expected", [
    ("--every", "0", "an integer >= 1"), ("--every", "x", "an integer >= 1"),
    ("--fit-every", "2.5", "an integer >= 1"), ("--max-iter", "0", "an integer >= 1"),
    ("--encoder-tolerance", "-1e-3", "a finite number >= 0"),
    ("--tangent-weight", "inf", "a finite number >= 0"),
    ("--loss-scale", "nan", "a finite number > 0"), ("--loss-scale", "0", "a finite number > 0"),
    ("--train-fraction", "1.5", "a number in (0, 1]"),
    ("--train-fraction", "0", "a number in (0, 1]")])
def test_calibration_numbers_out_of_range_name_the_option(option, value, expected, tmp_path,
                                                          capsys):
    """Refused before any work (the data file is not even read): exit 2, the option, the
    range and the value."""
    code, out, err = run_cli(["calibrate", "two_tube", "--data", tmp_path / "none.csv", "--fit",
                              "base", "--out", tmp_path / "out.toml", f"{option}={value}"],
                           capsys)
    assert_input_error(code, out, err, option, f"must be {expected}, got '{value}'")
    assert not (tmp_path / "out.toml").exists()


def test_a_tracker_file_read_as_csv_suggests_its_format(monkeypatch, capsys):
    """The message keeps the file's path as given (not read as option names) and says
    which --format reads it."""
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    code, _, err = run_cli(["validate", "ha_dupont", "--data",
                            "data/ha_dupont/measured_train.txt", "--rows", "0:3"], capsys)
    assert code == 2
    assert err.startswith("error: data/ha_dupont/measured_train.txt line 1:")
    assert "--format ha-dupont" in err


ROWS = "alpha_1,alpha_2,beta_1,beta_2\n0,1,-0.05,-0.1\n"


@pytest.mark.parametrize("header, cells, extra, message", [
    # a misspelt load column would be ignored: the rows solved unloaded
    ("tip_forc_x", "0.1", [], "column 'tip_forc_x' that this command does not read"),
    ("distributed_moment_x", "0.1", [], "column 'distributed_moment_x'"),
    # a third tube's columns for a two-tube robot
    ("alpha_3,beta_3", "0,-0.1", [], "column 'alpha_3'"),
    # the same load as an option and as columns: which one is meant?
    ("tip_force_x", "0.1", ["--tip-force=0.2,0,0"], "--tip-force: "),
    ("", "", ["--plot", "tip.png"], "--plot: does nothing with --batch"),
    ("", "", ["--alpha=0,1"], "--alpha: does nothing with --batch"),
])
def test_batch_columns_and_options_that_would_be_ignored_are_refused(tmp_path, capsys, header,
                                                                     cells, extra, message):
    rows = tmp_path / "rows.csv"
    first, second = ROWS.splitlines()
    rows.write_text(f"{first},{header}\n{second},{cells}\n" if header else ROWS)
    out = tmp_path / "out.csv"
    code, _, err = run_cli(["solve", "two_tube", "--batch", rows, "--out", out, *extra], capsys)
    assert code == 2 and message in err, err
    assert not out.exists()


@pytest.mark.parametrize("argv, message", [
    (["--out", "o.csv"], "--out: does nothing without --batch"),
    (["--independent"], "--independent: does nothing without --batch"),
    (["--with-shape"], "--with-shape: does nothing without --json"),
])
def test_single_solve_refuses_batch_options(argv, message, capsys):
    code, out, err = run_cli(["solve", "two_tube", *Q, *argv], capsys)
    assert code == 2 and message in err and out == "", err


def test_an_output_never_overwrites_its_input(tmp_path, capsys):
    rows = tmp_path / "rows.csv"
    rows.write_text(ROWS)
    code, _, err = run_cli(["solve", "two_tube", "--batch", rows, "--out", rows], capsys)
    assert code == 2 and f"--out: '{rows}' is the input file of --batch" in err, err
    assert rows.read_text() == ROWS


@pytest.mark.parametrize("columns, cells, extra, message", [
    ("x,y,z", "0.01,0,0.2", ["--q0=0,0,0.05,0"], "--q0: beta[1]: must be <= 0"),
    ("x,y,z,dx", "0.01,0,0.2,1", [], "has dx but not all of dx, dy, dz"),
    ("x,y,z", "0.01,0,0.2", ["--target=0,0,0.2"], "--target: does nothing with --batch"),
])
def test_ik_batch_options_are_checked_before_any_row(tmp_path, capsys, columns, cells, extra,
                                                     message):
    targets = tmp_path / "targets.csv"
    targets.write_text(f"{columns}\n{cells}\n")
    out = tmp_path / "out.csv"
    code, _, err = run_cli(["ik", "two_tube", "--batch", targets, "--out", out, *extra], capsys)
    assert code == 2 and message in err, err
    assert not out.exists()


def test_a_spreadsheets_byte_order_mark_is_read(tmp_path, capsys):
    """Excel writes UTF-8 CSV with a byte-order mark: the first column is still alpha_1."""
    rows = tmp_path / "rows.csv"
    rows.write_bytes(b"\xef\xbb\xbf" + ROWS.encode())
    code, _, err = run_cli(["solve", "two_tube", "--batch", rows, "--out", tmp_path / "o.csv"],
                           capsys)
    assert code == 0, err
    with open(tmp_path / "o.csv", newline="") as fh:
        (row,) = csv.DictReader(fh)
    assert row["alpha_1"] == "0" and row["converged"] == "True"


def test_a_robot_file_with_a_byte_order_mark_is_read(tmp_path, capsys):
    tips = []
    for name, bom in (("plain.toml", b""), ("bom.toml", b"\xef\xbb\xbf")):
        path = tmp_path / name
        path.write_bytes(bom + robot_toml(TWO_TUBE).encode())
        code, out, err = run_cli(["solve", path, *Q], capsys)
        assert code == 0, err
        tips.append([line for line in out.splitlines() if line.startswith("tip position")])
    assert tips[0] == tips[1] and len(tips[0]) == 1


@pytest.mark.parametrize("argv, option", [
    (["solve", "FILE"], "ROBOT"),
    (["solve", "two_tube", "--batch", "FILE", "--out", "o.csv"], "--batch"),
    (["validate", "two_tube", "--data", "FILE"], "--data"),
    (["design", "two_tube", "--targets", "FILE", "--vary", "curvature"], "--targets"),
])
def test_every_input_file_that_is_not_utf8_is_named(tmp_path, capsys, argv, option):
    path = tmp_path / "latin1.txt"
    path.write_bytes("alpha_1,\xe4\n".encode("latin-1"))
    argv = [str(path) if a == "FILE" else a for a in argv]
    code, out, err = run_cli(argv + (Q if argv[1] == str(path) else []), capsys)
    assert_input_error(code, out, err, f"{option}: '{path}' is not UTF-8 text")


@pytest.mark.parametrize("argv, message", [
    (["solve", "two_tube", "--batch", "DIR", "--out", "DIR/o.csv"], "--batch: 'DIR' is a directory"),
    (["validate", "two_tube", "--data", "DIR"], "--data: 'DIR' is a directory"),
    (["solve", "two_tube", "--batch", "HEADER", "--out", "DIR/o.csv"], "has a header but no rows"),
    (["validate", "two_tube", "--data", "DATA", "--rows=-2:-1"], "--rows: must be A:B"),
    (["snap", "ONE", "--beta=-0.05"], "has one tube: a snap map rotates one tube"),
    (["snap", "ONE", "--beta=-0.05", "--tube", "1"], "has one tube"),
])
def test_input_files_and_ranges_that_cannot_be_meant(argv, message, tmp_path, capsys):
    (tmp_path / "header.csv").write_text(ROWS.splitlines()[0] + "\n")
    (tmp_path / "data.csv").write_text("alpha_1,alpha_2,beta_1,beta_2,x,y,z\n"
                                       "0,0,-0.05,-0.1,0,0,0.2\n0,1,-0.05,-0.1,0,0,0.2\n")
    (tmp_path / "one.toml").write_text(robot_toml(TWO_TUBE[:1]))
    names = {"DIR": tmp_path, "HEADER": tmp_path / "header.csv", "DATA": tmp_path / "data.csv",
             "ONE": tmp_path / "one.toml"}
    argv = [str(names.get(a, a)) if a in names else a.replace("DIR", str(tmp_path))
            for a in argv]
    code, out, err = run_cli(argv, capsys)
    assert code == 2 and message.replace("DIR", str(tmp_path)) in err, err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("command, option, extra", [
    ("plan", "--waypoints", ["--normal=0,0,1", "--force-min", "0", "--force-max", "0.1"]),
    ("design", "--targets", ["--vary", "curvature"]),
])
def test_a_bad_point_in_a_points_file_names_the_file_row_and_column(tmp_path, capsys, command,
                                                                    option, extra):
    points = tmp_path / "p.csv"
    points.write_text("x,y,z\n0.01,0,0.2\n0.01,0,nan\n")
    code, _, err = run_cli([command, "two_tube", option, points, *extra], capsys)
    assert code == 2, err
    assert f"error: {option}: '{points}' row 2, column z: must be finite" in err, err


def test_a_loss_scale_without_the_loss_it_scales_is_refused(tmp_path, capsys):
    code, _, err = run_cli(["calibrate", "two_tube", "--data", tmp_path / "none.csv", "--fit",
                            "base", "--out", tmp_path / "out.toml", "--loss-scale=0.002"], capsys)
    assert code == 2 and "error: --loss-scale: acts only with --loss soft-l1" in err, err
    assert not (tmp_path / "out.toml").exists()


def _api_cases():
    """Bad arguments of the Python API, each refused before any work (found by fuzzing):
    (call, the field its InputError names)."""
    from dataclasses import replace

    from ctr_casadi import Base, Collocation, IpoptOptions, Shooting, configure, solve_tips
    from ctr_casadi.analysis.path import solve_stable
    from ctr_casadi.analysis.sensitivity import jacobian_and_compliance
    from ctr_casadi.analysis.snap import snap_map
    from ctr_casadi.analysis.stability import stability
    from ctr_casadi.calibration.fit import calibrate
    from ctr_casadi.calibration.validation import validate
    from ctr_casadi.io.sweep_files import sweep
    from ctr_casadi.tasks.sweep import sweep_grid
    from ctr_casadi.analysis.path import follow_path
    from ctr_casadi.calibration.datasets import load_dataset, read_csv
    r = load_robot("two_tube")
    a, b, t = [0.0, 1.0], [-0.05, -0.1], [0.02, 0.0, 0.2]
    failed = replace(solve(r, a, b), converged=False)
    data = read_csv("alpha_1,alpha_2,beta_1,beta_2,x,y,z\n0,1,-0.05,-0.1,0,0,0.2\n")
    return [
        (lambda: Base(position="abc"), "base.position"),
        (lambda: Base(position=(np.nan, 0, 0)), "base.position"),  # was a NaN tip, converged
        (lambda: Base(rotation=2 * np.eye(3)), "base.rotation"),  # was a scaled tip
        (lambda: replace(r, base="x"), "base"),
        (lambda: r.with_params(np.ones(r.params().size + 5)), "values"),  # was truncated
        (lambda: Loads(tip_frame="False"), "tip_frame"),  # was read as True
        (lambda: Loads(tip_force="123"), "tip_force"),  # was (1, 2, 3)
        (lambda: solve(r, [1 + 1j, 0], b), "alpha"),  # the imaginary part was dropped
        (lambda: solve(r, [True, False], b), "alpha"),
        (lambda: solve("two_tube", a, b), "robot"),
        (lambda: solve(r, a, b, method=["shooting"]), "method"),
        (lambda: solve(r, a, b, model=["multi"]), "model"),
        (lambda: Shooting(max_step=1e-5), "shooting.max_step"),  # hung
        (lambda: Shooting(condensed="no"), "shooting.condensed"),
        (lambda: Collocation(degree=500), "collocation.degree"),
        (lambda: stability(failed), "sol"),  # was a margin of a non-equilibrium
        (lambda: jacobian_and_compliance(failed), "sol"),
        (lambda: jacobian_and_compliance("x"), "sol"),
        (lambda: solve_stable(r, a, b, steps=0), "steps"),  # was an answer at alpha = 0
        (lambda: inverse_kinematics(r, t, loads="x"), "loads"),  # was 'no valid actuation'
        (lambda: inverse_kinematics(r, t, model="mult"), "model"),
        (lambda: inverse_kinematics(r, t, tolerance=1e9), "tolerance"),  # was converged
        (lambda: inverse_kinematics(r, t, starts=0), "starts"),
        (lambda: inverse_kinematics(r, t, q0=([0, 0, 0], b)), "q0"),
        (lambda: inverse_kinematics(r, t, ipopt={"max_iter": 5}), "ipopt"),
        (lambda: IpoptOptions(print_level=True), "ipopt.print_level"),
        (lambda: snap_map(r, b, sweep_steps=0), "sweep_steps"),  # was a ZeroDivisionError
        (lambda: design(r, [t], rounds=0), "rounds"),  # was an UnboundLocalError
        (lambda: plan(r, [t], [0, 0, 1], "a", 1.0), "force_min/force_max"),
        (lambda: configure(cache=5), "cache"),  # was used as a file descriptor
        (lambda: configure(cflags="-O3"), "cflags"),
        (lambda: sweep_grid(r, "t1.curvature=2:8:2"), "vary"),  # was read letter by letter
        (lambda: sweep_grid(r, ["t1.curvature=2:8:2"], model="mult"), "model"),
        (lambda: load_robot(None), "ROBOT"),
        (lambda: parse_robot(None), "text"),
        (lambda: solve_tips(r, [[0, 1], [0]], [b, b]), "alpha"),  # ragged rows
        (lambda: solve_tips(r, [a], [b], threads="x"), "threads"),
        (lambda: solve_tips(r, [a], [b], loads=5), "loads"),
        (lambda: validate(r, "data.csv"), "data"),
        (lambda: calibrate(r, "data.csv", "base"), "train"),
        (lambda: calibrate(r, "data.csv", ["base", 3]), "groups"),
        (lambda: design(r, [t], snap_free_beta=[0.1, 0.0]), "snap_free_beta"),  # was beta[1]
        (lambda: sweep(r, ["t1.curvature=2:8:2"], None), "out_dir"),
        (lambda: PointForce("0.1", (1, 0, 0)), "point_force.s"),  # text was read as a number
        # found by exploring the API: each was a TypeError, ValueError, AttributeError or
        # IndexError of numpy, CasADi or Python, or (booleans, a set) silently taken
        (lambda: inverse_kinematics(r, t, beta_min="abc"), "beta_min"),
        (lambda: inverse_kinematics(r, t, beta_max=[-0.1, -0.1, -0.1]), "beta_max"),
        (lambda: inverse_kinematics(r, t, beta_min=np.nan), "beta_min"),  # was 'beta'
        (lambda: plan(r, [t], [0, 0, 1], 0.0, 1.0, beta_min=1j), "beta_min"),
        (lambda: design(r, [t], beta_max="x"), "beta_max"),
        (lambda: inverse_kinematics(r, t, seed=-1), "seed"),
        (lambda: inverse_kinematics(r, t, warm="x"), "warm"),
        (lambda: inverse_kinematics(r, t, warm=([0, 1], [0.1, 0.0])), "warm"),  # was 'beta[1]'
        (lambda: inverse_kinematics(r, t, raise_on_failure="no"), "raise_on_failure"),
        (lambda: solve(r, a, b, raise_on_failure="no"), "raise_on_failure"),
        (lambda: solve(r, a, b, raise_on_failure=None), "raise_on_failure"),
        (lambda: list(follow_path(None, [a], b, Loads())), "robot"),
        (lambda: list(follow_path(r, [a], b, None)), "loads"),
        (lambda: list(follow_path(r, [a, a], b, (Loads(),))), "loads"),  # was an IndexError
        (lambda: list(follow_path(r, [a], b, Loads(), accept=1)), "accept"),
        (lambda: list(follow_path(r, [a], b, Loads(), refine=-1)), "refine"),
        (lambda: list(follow_path(r, [a], b, Loads(), check_stability="no")), "check_stability"),
        (lambda: solve_stable(None, a, b), "robot"),
        (lambda: design(None, [t]), "robot"),
        (lambda: design(r, [t], strain_limit="0.05"), "strain_limit"),
        (lambda: design(r, [t], strain_limit=True), "strain_limit"),  # was a limit of 100 %
        (lambda: design(r, [t], vary=5), "vary"),
        (lambda: Loads(tip_force={3, 1, 2}), "tip_force"),  # was reordered (1, 2, 3)
        (lambda: solve_tips(r, np.zeros((0, 2)), np.zeros((0, 2)), model="bogus"), "model"),
        (lambda: solve_tips(r, np.zeros((0, 2)), np.zeros((0, 2)), method="bogus"), "method"),
        (lambda: load_dataset(None), "path"),
        (lambda: validate(r, data, first_guess="x"), "first_guess"),
        (lambda: validate(r, data, progress="no"), "progress"),
        (lambda: data.subset([100]), "index"),
        (lambda: calibrate(r, data, "base", log=1), "log"),
        (lambda: robot_to_toml(None), "robot"),
    ]


def test_bad_python_arguments_are_input_errors_naming_the_parameter():
    from ctr_casadi import configure
    try:
        for call, field in _api_cases():
            with pytest.raises(InputError) as info:
                call()
            assert info.value.field == field, (field, info.value)
    finally:
        configure()


def test_an_encoder_tolerance_beyond_a_centimetre_is_refused(tmp_path, capsys):
    """The projection is for encoder-level errors: a tolerance of 5 cm would move rows onto
    actuations they were not measured at."""
    data = tmp_path / "data.csv"
    data.write_text("alpha_1,alpha_2,beta_1,beta_2,x,y,z\n0,0,-0.05,-0.1,0,0,0.2\n"
                    "0,1,-0.05,-0.1,0,0,0.2\n")
    code, out, err = run_cli(["validate", "two_tube", "--data", data,
                              "--encoder-tolerance", "0.05"], capsys)
    assert code == 2 and "error: --encoder-tolerance: must be a number >= 0 and <= 0.01 m" in err


@pytest.mark.parametrize("argv, option", [
    (["solve", "two_tube", *Q, "--plot", ""], "--plot"),
    (["solve", "two_tube", "--batch", "", "--out", "o.csv"], "--batch"),
    (["solve", "", *Q], "ROBOT"),
    (["compile-path", "two_tube", "--beta=-0.05,-0.1", "--out", ""], "--out"),
    (["solve", "two_tube", *Q, "--point-force", "0.1,0,0,1", "--point-force", ""],
     "--point-force"),
])
def test_an_empty_argument_is_named_not_taken_for_one_not_given(tmp_path, capsys, argv, option,
                                                                monkeypatch):
    """`--plot ''` (an unset shell variable) once ran the solve and drew nothing; `--out ''`
    made compile-path write ./path_solver while it said it wrote '.'."""
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(argv, capsys)
    assert_input_error(code, out, err, f"error: {option}: is empty")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, message", [
    (["solve", "ROBOT", *Q, "--shape", "ROBOT"], "--shape: 'ROBOT' is the robot file"),
    (["solve", "ROBOT", "--batch", "IN", "--out", "ROBOT"], "--out: 'ROBOT' is the robot file"),
    (["calibrate", "ROBOT", "--data", "DATA", "--fit", "base", "--out", "ROBOT"],
     "--out: 'ROBOT' is the robot file"),
    (["solve", "two_tube", *Q, "--shape", "same.png", "--plot", "same.png"],
     "--shape: 'same.png' is the output of --plot"),
    (["validate", "two_tube", "--data", "DATA", "--out", "same.png", "--plot", "same.png"],
     "--out: 'same.png' is the output of --plot"),
])
def test_an_output_is_neither_the_robot_file_nor_another_output(tmp_path, capsys, monkeypatch,
                                                                argv, message):
    """`--out mine.toml` once overwrote the robot file it had read with a CSV, and
    `--shape same.png --plot same.png` lost the figure."""
    monkeypatch.chdir(tmp_path)
    robot = write(tmp_path, robot_toml(TWO_TUBE), "mine.toml")
    (tmp_path / "in.csv").write_text(ROWS)
    (tmp_path / "data.csv").write_text("alpha_1,alpha_2,beta_1,beta_2,x,y,z\n"
                                       "0,0,-0.05,-0.1,0,0,0.2\n")
    names = {"ROBOT": "mine.toml", "IN": "in.csv", "DATA": "data.csv"}
    before = robot.read_text()
    code, out, err = run_cli([names.get(a, a) for a in argv], capsys)
    assert_input_error(code, out, err, message.replace("ROBOT", "mine.toml"))
    assert robot.read_text() == before and not (tmp_path / "same.png").exists()


@pytest.mark.parametrize("command", ["solve", "ik"])
def test_json_with_a_batch_is_refused(tmp_path, capsys, command):
    """A batch writes OUT.csv and printed nothing on stdout for --json to parse."""
    rows = tmp_path / "rows.csv"
    rows.write_text(ROWS if command == "solve" else "x,y,z\n0.01,0,0.2\n")
    code, out, err = run_cli([command, "two_tube", "--batch", rows, "--out", tmp_path / "o.csv",
                              "--json"], capsys)
    assert_input_error(code, out, err, "--json: does nothing with --batch")
    assert not (tmp_path / "o.csv").exists()


def test_an_interrupted_single_solve_does_not_speak_of_rows(capsys, monkeypatch):
    """Ctrl-C ends a command with 130; only a batch or a sweep has rows on disk to resume."""
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(ctr_casadi.cli.solve, "solve", interrupted)
    code, out, err = run_cli(["solve", "two_tube", *Q], capsys)
    assert code == 130 and err.strip() == "interrupted" and out == "", err


def test_a_fit_group_without_parameters_says_why(tmp_path, capsys):
    """`--fit gradient` on tubes whose curved run is one section said 'nothing to fit'."""
    data = tmp_path / "data.csv"
    data.write_text("alpha_1,alpha_2,beta_1,beta_2,x,y,z\n0,0,-0.05,-0.1,0,0,0.2\n"
                    "0,1,-0.05,-0.1,0,0,0.2\n")
    code, out, err = run_cli(["calibrate", "two_tube", "--data", data, "--fit", "gradient",
                              "--out", tmp_path / "fit.toml"], capsys)
    assert_input_error(code, out, err, "--fit: nothing to fit in gradient on 'two_tube'",
                       "curvature gradient of outer not fitted", "(groups: base,")
    assert not (tmp_path / "fit.toml").exists()


@pytest.mark.parametrize("bound", ["inf", "nan"])
def test_a_sweep_axis_that_is_not_finite_is_refused_without_numpy_warnings(tmp_path, capsys,
                                                                          bound):
    code, out, err = run_cli(["sweep", "two_tube", "--vary", f"t1.curvature={bound}:8:2",
                              "--out", tmp_path / "s"], capsys)
    assert_input_error(code, out, err, "--vary", "values must be finite")
    assert "warning" not in err


def test_tip_frame_without_a_tip_load_is_refused(capsys):
    code, out, err = run_cli(["solve", "two_tube", *Q, "--tip-frame"], capsys)
    assert_input_error(code, out, err, "--tip-frame: does nothing without --tip-force")
    code, out, err = run_cli(["solve", "two_tube", *Q, "--tip-frame", "--tip-moment=0,0.001,0"],
                             capsys)
    assert code == 0, err


def test_a_description_holds_its_numbers_not_the_arrays_it_was_given():
    """Robot descriptions are immutable: an array given to a Base was kept by reference
    (changing it after moved `solve`'s tip but not `solve_tip`'s, a result's base rotation
    was the robot's, the robot was unhashable), and numpy numbers were written to a robot
    file as `np.float64(...)`, which does not read back."""
    from ctr_casadi import Base, solve_tip
    two = load_robot("two_tube")
    q = ([0.0, 1.0], [-0.05, -0.1])
    c, s_ = np.cos(0.3), np.sin(0.3)
    turned = [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]
    pos, rot = np.array([0.0, 0.0, 0.1]), np.array(turned)
    robot = Robot(two.tubes, base=Base(position=pos, rotation=rot))
    before = solve(robot, *q).tip_position
    pos[2], rot[0, 0] = 0.5, 5.0
    sol = solve(robot, *q)
    assert np.array_equal(sol.tip_position, before)
    assert np.allclose(solve_tip(robot, *q).tip_position, before, atol=1e-9)
    sol.base_rotation[0, 0] = 7.0  # a result's arrays are its own
    assert robot.base.rotation[0][0] == c
    same = Robot(two.tubes, base=Base(position=(0, 0, 0.1), rotation=turned))
    assert robot == same and hash(robot) == hash(same)
    outer, first = two.tubes[0], two.tubes[0].sections[0]
    length = np.array(first.length)  # a 0-d array, changed after
    sections = (Section(length, np.array(first.curvature), np.float64(first.bending_stiffness),
                        np.float32(first.torsional_stiffness)), *outer.sections[1:])
    numpy_robot = Robot((Tube(outer.name, sections,
                              outer_diameter=np.float64(outer.outer_diameter),
                              inner_diameter=np.float64(outer.inner_diameter)), two.tubes[1]),
                        base=robot.base)
    length[()] = 0.15  # (held as the float it was)
    assert numpy_robot.tubes[0].length == pytest.approx(outer.length)
    assert parse_robot(robot_to_toml(numpy_robot), name=numpy_robot.name) == numpy_robot


def test_a_guess_of_a_robot_with_another_tube_count_is_refused():
    """It was a ValueError of CasADi ('input 0 has 7 values, needs 8'), or, the other way
    round, its base unknowns were cut to fit."""
    from ctr_casadi import solve_tip, solve_tips
    two, three = load_robot("two_tube"), load_robot("three_tube")
    q3 = ([0.0, 1.0, 2.0], [-0.05, -0.1, -0.15])
    for guess, robot, q in ((solve(two, [0, 1], [-0.05, -0.1]), three, q3),
                            (solve_tip(three, *q3), two, ([0, 1], [-0.05, -0.1]))):
        for call in (lambda: solve(robot, *q, guess=guess),
                     lambda: solve_tip(robot, *q, guess=guess),
                     lambda: solve(robot, *q, guess=guess, method="collocation"),
                     lambda: solve_tips(robot, [q[0]], [q[1]], path=True, guess=guess)):
            with pytest.raises(InputError, match=f"a robot of {guess.alpha.size} tubes") as err:
                call()
            assert err.value.field.endswith("guess")
