"""Issue 16, batch integrity: an output is bound to what produced it (``--resume`` refuses
another robot, loads, model or method), a resumed batch writes the rows of an
uninterrupted one (also across a snap), one batch at a time writes an output, and output
columns hold this run's values only.

The CLI runs in-process (`run_cli`); the warm-start tests use the VM only (no compilation
halfway through a test: every run evaluates the same arithmetic)."""

from __future__ import annotations

import csv
import fcntl
import json
import shutil
from unittest import mock

import numpy as np
import pytest

import ctr_casadi.cli.solve
from ctr_casadi import parse_robot, solve_tip
from ctr_casadi.io.batch_record import lock_path, record_path
from robot_text import counting_solve, robot_toml, run_cli, two_tube

HEADER = ["alpha_1", "alpha_2", "beta_1", "beta_2"]
ROWS = [("0", "0", "-0.1", "-0.1"), ("0.5", "1.0", "-0.1", "-0.15"),
        ("1.0", "2.0", "-0.05", "-0.1")]

#: Two equal tubes curved in one plane with L sqrt(c) = 2 > pi/2 (test_stability's pair):
#: turning the inner tube a whole turn, the robot follows its twisted branch past
#: alpha_2 = pi and snaps between rows 22 and 23 of `SWEEP`.
KAPPA, KXY, NU = 10.0, 0.02, 0.3
SNAPPY = [dict(name=name, bending_stiffness=KXY, poisson_ratio=NU,
               section=[dict(length=float(2.0 / np.sqrt(KAPPA ** 2 * (1 + NU))),
                             curvature=[KAPPA, 0.0])]) for name in ("outer", "inner")]
SWEEP = [("0", repr(float(a)), "0", "0") for a in np.linspace(0, 2 * np.pi, 41)]
BEFORE_SNAP = 21  # rows finished when a batch is cut: the next row is still on the twisted branch


def write_csv(path, rows, header=HEADER):
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def read_out(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def assert_input_error(code, err, *fields):
    assert code == 2, (code, err)
    assert "Traceback" not in err
    for field in fields:
        assert field in err, (field, err)


def assert_same_rows(got, want, tol=1e-9):
    assert len(got) == len(want)
    for k, (g, w) in enumerate(zip(got, want), start=1):
        assert g.keys() == w.keys()
        assert (g["converged"], g["error"]) == (w["converged"], w["error"]), k
        if w["converged"] == "True":
            d = max(abs(float(g[c]) - float(w[c])) for c in "xyz")
            assert d <= tol, f"row {k}: tip {1e3 * d:.4g} mm from the uninterrupted run's"


@pytest.fixture
def vm_only(monkeypatch):
    monkeypatch.setenv("CTR_CASADI_COMPILE", "never")


@pytest.fixture
def batch(tmp_path, capsys):
    """A finished three-row batch of two_tube: (input, output, its text)."""
    src, out = write_csv(tmp_path / "in.csv", ROWS), tmp_path / "out.csv"
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 0, err
    return src, out, out.read_text()


# --- 1. an output is bound to what produced it ---------------------------------------------

@pytest.mark.parametrize("extra, differs", [
    (["--tip-force=0.1,0,0"], "loads.tip_force [0.0, 0.0, 0.0] then, [0.1, 0.0, 0.0] now"),
    (["--tip-frame"], "loads.tip_frame false then, true now"),
    (["--model", "single"], 'model "multi" then, "single" now'),
    (["--method", "collocation"], 'method "shooting" then, "collocation" now'),
    (["--independent"], "independent false then, true now"),
    (["--no-stability"], "stability true then, false now"),
])
def test_resume_refuses_other_options(batch, extra, differs, capsys):
    src, out, text = batch
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume", *extra],
                           capsys)
    assert_input_error(code, err, "--resume", differs, "another --out", "options that wrote it")
    assert out.read_text() == text  # nothing mixed in


def test_no_stability_leaves_the_stability_columns_empty_and_the_rest_alone(batch, tmp_path,
                                                                            capsys):
    """--no-stability skips the Jacobi test of each row: 'stable' and 'margin' are empty,
    every other cell is the full batch's."""
    src, out, _ = batch
    fast = tmp_path / "fast.csv"
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", fast,
                            "--no-stability"], capsys)
    assert code == 0, err
    full, quick = read_out(out), read_out(fast)
    assert len(full) == len(quick) == len(ROWS)
    for f, q in zip(full, quick):
        assert f["stable"] in ("True", "False") and f["margin"]
        assert q["stable"] == q["margin"] == ""
        assert {k: v for k, v in q.items() if k not in ("stable", "margin")} == \
            {k: v for k, v in f.items() if k not in ("stable", "margin")}


def test_resume_refuses_another_robot(tmp_path, capsys):
    src, out = write_csv(tmp_path / "in.csv", ROWS), tmp_path / "out.csv"
    robot = tmp_path / "robot.toml"
    robot.write_text(robot_toml(two_tube()))
    assert run_cli(["solve", robot, "--batch", src, "--out", out], capsys)[0] == 0
    text = out.read_text()
    robot.write_text(robot_toml(two_tube(**{"2.curvature": 13.0})))  # the same file, edited
    code, _, err = run_cli(["solve", robot, "--batch", src, "--out", out, "--resume"], capsys)
    assert_input_error(code, err, "--resume", "robot_content sha256:", "another --out")
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"],
                           capsys)  # the shipped robot of the same content, another name
    assert_input_error(code, err, "--resume", 'robot "robot" then, "two_tube" now')
    assert out.read_text() == text


def test_resume_needs_the_record(batch, capsys):
    src, out, text = batch
    record = json.loads(record_path(out).read_text())
    assert record["binding"]["command"] == "solve" and record["binding"]["model"] == "multi"
    record_path(out).unlink()
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"], capsys)
    assert_input_error(code, err, "--resume", "no record", "another --out")
    record_path(out).write_text("{not json")
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"], capsys)
    assert_input_error(code, err, "--resume", "cannot read")
    assert out.read_text() == text
    # a fresh run (no --resume) starts afresh and records itself
    assert run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)[0] == 0
    assert json.loads(record_path(out).read_text())["binding"] == record["binding"]


# --- 2. a resumed batch writes the rows of an uninterrupted one ----------------------------

@pytest.fixture
def sweep(tmp_path, capsys, vm_only):
    """The uninterrupted sweep through a snap: (robot file, input, its output rows)."""
    robot = tmp_path / "pair.toml"
    robot.write_text(robot_toml(SNAPPY))
    src, clean = write_csv(tmp_path / "sweep.csv", SWEEP), tmp_path / "clean.csv"
    code, _, err = run_cli(["solve", robot, "--batch", src, "--out", clean], capsys)
    assert code == 0, err
    rows = read_out(clean)
    x = [float(r["x"]) for r in rows]
    assert x[BEFORE_SNAP] > 0.04 and x[BEFORE_SNAP + 1] < -0.04  # the snap: x jumps ~ 0.12 m
    # from a cold start, the row after the cut lands on the other branch
    cold = solve_tip(parse_robot(robot.read_text()), [0, float(SWEEP[BEFORE_SNAP][1])], [0, 0])
    assert np.linalg.norm(cold.tip_position - [float(rows[BEFORE_SNAP][c]) for c in "xyz"]) > 0.01
    return robot, src, clean


@pytest.mark.parametrize("torn", [False, True])
def test_killed_batch_resumes_on_its_branch(sweep, tmp_path, capsys, torn):
    """A batch killed after `BEFORE_SNAP` rows (what a SIGKILL leaves: the flushed rows, a torn
    last line, no saved state): the resume replays the finished rows and writes the rows of
    the uninterrupted run, not those of the branch a cold start finds."""
    robot, src, clean = sweep
    out = tmp_path / "out.csv"
    lines = clean.read_text().splitlines(keepends=True)
    cut = 1 + BEFORE_SNAP  # the header and the finished rows
    out.write_text("".join(lines[:cut]) + (lines[cut][:20] if torn else ""))
    shutil.copy(record_path(clean), record_path(out))
    spy, calls = counting_solve()
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", robot, "--batch", src, "--out", out, "--resume"], capsys)
    assert code == 0, err
    assert_same_rows(read_out(out), read_out(clean))
    assert len(calls) == len(SWEEP)  # the finished rows replayed (not written), then the rest


def test_interrupted_batch_resumes_from_its_saved_state(sweep, tmp_path, capsys):
    """Ctrl-C during the row after `BEFORE_SNAP`: the warm start is saved with the output's
    record, and the resume continues from it without solving a finished row again."""
    robot, src, clean = sweep
    out = tmp_path / "out.csv"
    spy, calls = counting_solve(fail_at=BEFORE_SNAP + 1)
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", robot, "--batch", src, "--out", out], capsys)
    assert code == 130 and "--resume" in err
    assert len(read_out(out)) == BEFORE_SNAP
    saved = json.loads(record_path(out).read_text())["interrupted"]
    assert saved["rows"] == BEFORE_SNAP and saved["state"]["w"]
    spy, calls = counting_solve()
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", robot, "--batch", src, "--out", out, "--resume"], capsys)
    assert code == 0, err
    assert_same_rows(read_out(out), read_out(clean), tol=0.0)  # the same arithmetic: to the bit
    assert len(calls) == len(SWEEP) - BEFORE_SNAP  # no finished row solved again
    assert "interrupted" not in json.loads(record_path(out).read_text())


def test_a_damaged_saved_state_is_replayed(sweep, tmp_path, capsys):
    robot, src, clean = sweep
    out = tmp_path / "out.csv"
    spy, _ = counting_solve(fail_at=BEFORE_SNAP + 1)
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        assert run_cli(["solve", robot, "--batch", src, "--out", out], capsys)[0] == 130
    record = json.loads(record_path(out).read_text())
    record["interrupted"]["state"]["w"] = [0.0]  # does not fit the graph
    record_path(out).write_text(json.dumps(record))
    spy, calls = counting_solve()
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", spy):
        code, _, err = run_cli(["solve", robot, "--batch", src, "--out", out, "--resume"], capsys)
    assert code == 0, err
    assert_same_rows(read_out(out), read_out(clean))
    assert len(calls) == len(SWEEP)


def test_resume_refuses_rows_its_replay_does_not_reproduce(sweep, tmp_path, capsys):
    """A finished row on file that the replay does not reproduce (here moved by 1 mm): the
    warm start cannot be restored, so the resume refuses instead of guessing a branch."""
    robot, src, clean = sweep
    out = tmp_path / "out.csv"
    rows = read_out(clean)[:BEFORE_SNAP]
    rows[5]["x"] = repr(float(rows[5]["x"]) + 1e-3)
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    shutil.copy(record_path(clean), record_path(out))
    text = out.read_text()
    code, _, err = run_cli(["solve", robot, "--batch", src, "--out", out, "--resume"], capsys)
    assert_input_error(code, err, "--resume", "replaying row 6", "1 mm from the one on file")
    assert out.read_text() == text


# --- 3. one batch at a time writes an output -----------------------------------------------

def test_a_second_writer_is_refused(tmp_path, capsys):
    src, out = write_csv(tmp_path / "in.csv", ROWS), tmp_path / "out.csv"
    out.write_text("someone else's rows\n")
    with open(lock_path(out), "a") as held:  # another batch writing out.csv
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        for resume in ([], ["--resume"]):
            code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, *resume],
                                   capsys)
            assert_input_error(code, err, "--out", "another ctr batch is writing", str(out))
        assert out.read_text() == "someone else's rows\n"
    assert run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)[0] == 0


def test_the_writer_holds_the_lock_while_it_writes(tmp_path, capsys):
    src, out = write_csv(tmp_path / "in.csv", ROWS), tmp_path / "out.csv"
    real = ctr_casadi.cli.solve.solve_tip
    refused = []

    def solve_and_try_the_lock(*args, **kwargs):  # a second writer, while a row is solved
        with open(lock_path(tmp_path / "." / "out.csv"), "a") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                refused.append(True)
        return real(*args, **kwargs)
    with mock.patch.object(ctr_casadi.cli.solve, "solve_tip", solve_and_try_the_lock):
        assert run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)[0] == 0
    assert refused == [True] * len(ROWS)


# --- 4. output columns hold this run's values only -----------------------------------------

def test_output_columns_of_the_input_are_replaced(tmp_path, capsys):
    """An input that already has output columns (a previous output as input, say): every
    output cell is this run's; a failed row's tip is empty, not the stale one."""
    header = HEADER[:2] + ["x", "converged"] + HEADER[2:] + ["y", "z", "error", "note"]
    stale = [("0", "0", "1", "True", "-0.1", "-0.1", "2", "3", "", "a"),
             ("0", "0", "1", "True", "0.05", "-0.1", "2", "3", "", "b")]  # beta_1 > 0: fails
    src, out = write_csv(tmp_path / "in.csv", stale, header), tmp_path / "out.csv"
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out], capsys)
    assert code == 1, err
    rows = read_out(out)
    assert list(rows[0]) == header + ["tx", "ty", "tz", "stable", "margin", "iterations"]
    # (the input's order, then what it lacks)
    assert [r["note"] for r in rows] == ["a", "b"]
    good, bad = rows
    assert good["converged"] == "True" and abs(float(good["z"]) - 3) > 1 and good["y"] != "2"
    assert bad["converged"] == "False" and "beta[1]" in bad["error"]
    assert bad["x"] == bad["y"] == bad["z"] == ""
    # and such an output resumes (its stale input cells are not compared with fresh ones)
    out.write_text("".join(out.read_text().splitlines(keepends=True)[:2]))
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume"], capsys)
    assert code == 1 and "1 kept" in err, err
    assert read_out(out) == rows


@pytest.mark.parametrize("header, column", [
    (["alpha_1", "alpha_2", "beta_1", "beta_2", "alpha_2"], "alpha_2"),
    (["alpha_1", "alpha_2", "beta_1", " beta_1 ", "beta_2"], "beta_1"),
])
def test_a_duplicated_input_column_is_refused(tmp_path, capsys, header, column):
    src = write_csv(tmp_path / "in.csv", [("0",) * len(header)], header)
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", tmp_path / "o.csv"],
                           capsys)
    assert_input_error(code, err, "--batch", f"column '{column}' twice", "line 1", "in.csv")
    assert not (tmp_path / "o.csv").exists()
