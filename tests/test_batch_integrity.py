"""Issue 16, batch integrity: an output is bound to what produced it (``--resume`` refuses
another robot, loads, model or method), one batch at a time writes an output, output
columns hold this run's values only, and an input column named twice is refused.

The CLI runs in-process (`run_cli`)."""

from __future__ import annotations

import csv
import fcntl
import json
from unittest import mock

import pytest

import ctr_casadi.cli.solve
from ctr_casadi.io.batch_record import lock_path, record_path
from robot_text import robot_toml, run_cli, two_tube

HEADER = ["alpha_1", "alpha_2", "beta_1", "beta_2"]
ROWS = [("0", "0", "-0.1", "-0.1"), ("0.5", "1.0", "-0.1", "-0.15"), ("1.0", "2.0", "-0.05", "-0.1")]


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
])
def test_resume_refuses_other_options(batch, extra, differs, capsys):
    src, out, text = batch
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out, "--resume", *extra],
                           capsys)
    assert_input_error(code, err, "--resume", differs, "another --out", "options that wrote it")
    assert out.read_text() == text  # nothing mixed in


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
    assert list(rows[0]) == header + ["iterations"]  # the input's order, then what it lacks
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
