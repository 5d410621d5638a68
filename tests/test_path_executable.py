"""The standalone path executable (`ctr compile-path`): its rows are the equilibria of
`solve_tip` (to the solver's tolerance), rows it cannot solve are marked and the rest go
on, and bad input is refused with a message naming the column or row (exit 2). The same
code as a library in process (`PathSolver`): the same rows, marked the same way, bad arrays
refused naming them."""

import csv
import subprocess

import numpy as np
import pytest

from ctr_casadi import InputError, Loads, load_robot, solve_tip
from ctr_casadi.backend.settings import compiler
from ctr_casadi.cli.main import main
from ctr_casadi.tasks.path_executable import PathSolver

pytestmark = pytest.mark.skipif(compiler() is None, reason="needs a C compiler")

ROBOT = load_robot("three_tube")
BETA = np.array([-0.055, -0.113, -0.171])  # (no two transition points near each other)
BASE_LOAD = Loads(tip_moment=(0.0, 0.002, 0.0))
HEADER = "alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3,tip_force_x,tip_force_y,tip_force_z\n"


def _compile_path(tmp_path_factory, name):
    """`ctr compile-path` of three_tube at `BETA` under `BASE_LOAD`, to a file ``name``."""
    path = tmp_path_factory.mktemp("compiled") / name
    code = main(["compile-path", "three_tube", f"--beta={','.join(map(str, BETA))}",
                 "--tip-moment=0,0.002,0", "--out", str(path)])
    assert code == 0 and path.is_file()
    return path


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    return _compile_path(tmp_path_factory, "path_solver")


def _rows(count=12):
    """A smooth path in one event order, with a tip force that grows along it."""
    t = np.linspace(0.0, 1.0, count)
    return np.column_stack([0.3 * t, 1.0 + 2 * t, 2.0 - 1.5 * t, BETA[0] + 0.002 * t,
                            BETA[1] + 0.003 * t, BETA[2] + 0.004 * t, 0.1 * t,
                            -0.05 * t, np.zeros_like(t)])


def _run(exe, tmp_path, text):
    rows, out = tmp_path / "rows.csv", tmp_path / "out.csv"
    rows.write_text(text)
    res = subprocess.run([str(exe), str(rows), str(out)], capture_output=True, text=True)
    got = list(csv.DictReader(out.open())) if out.is_file() else []
    return res, got


def _expected(row):
    loads = Loads(tip_force=tuple(row[6:9]), tip_moment=BASE_LOAD.tip_moment)
    return solve_tip(ROBOT, row[:3], row[3:6], loads)


def test_rows_are_the_equilibria_of_solve_tip(exe, tmp_path):
    rows = _rows()
    res, got = _run(exe, tmp_path, HEADER + "".join(",".join(repr(float(v)) for v in r) + "\n"
                                                     for r in rows))
    assert res.returncode == 0, res.stderr
    assert len(got) == len(rows)
    for row, out in zip(rows, got):
        assert out["converged"] == "True"
        ref = _expected(row)
        tip = np.array([float(out[c]) for c in "xyz"])
        tangent = np.array([float(out[c]) for c in ("tx", "ty", "tz")])
        assert np.linalg.norm(tip - ref.tip_position) < 1e-9
        assert np.linalg.norm(tangent - ref.tip_rotation[:, 2]) < 1e-8
        assert float(out["residual"]) <= 1e-10
        assert [float(out[c]) for c in ("alpha_1", "beta_3")] == [row[0], row[5]]


def test_a_row_it_cannot_solve_is_marked_and_the_rest_go_on(exe, tmp_path):
    rows = _rows(6)
    other_order = rows[2].copy()
    other_order[3:6] = [-0.02, -0.113, -0.171]  # the outer tube further out: another order
    infeasible = rows[3].copy()
    infeasible[3] = 0.01  # beta > 0
    text = HEADER + "".join(",".join(repr(float(v)) for v in r) + "\n"
                            for r in (rows[0], rows[1], other_order, infeasible, rows[4]))
    res, got = _run(exe, tmp_path, text)
    assert res.returncode == 1
    assert "5 rows: 3 converged, 2 failed" in res.stderr
    assert [r["converged"] for r in got] == ["True", "True", "False", "False", "True"]
    assert got[2]["x"] == "" and got[3]["x"] == ""
    ref = _expected(rows[4])
    assert np.linalg.norm(np.array([float(got[4][c]) for c in "xyz"]) - ref.tip_position) < 1e-9


def test_without_force_columns_the_built_in_loads_apply(exe, tmp_path):
    row = _rows(3)[1]
    res, got = _run(exe, tmp_path, "beta_1,beta_2,beta_3,alpha_1,alpha_2,alpha_3\n"
                    + ",".join(repr(float(v)) for v in (*row[3:6], *row[:3])) + "\n")
    assert res.returncode == 0, res.stderr
    ref = solve_tip(ROBOT, row[:3], row[3:6], BASE_LOAD)
    assert np.linalg.norm(np.array([float(got[0][c]) for c in "xyz"]) - ref.tip_position) < 1e-9


def test_the_tip_columns_of_an_ik_batch_are_carried_along(exe, tmp_path):
    row = _rows(3)[1]
    res, got = _run(exe, tmp_path, HEADER.rstrip("\n") + ",tip_x,tip_y,tip_z\n"
                    + ",".join(repr(float(v)) for v in row) + ",1,2,3\n")
    assert res.returncode == 0, res.stderr
    tip = np.array([float(got[0][c]) for c in "xyz"])
    assert np.linalg.norm(tip - _expected(row).tip_position) < 1e-9


@pytest.mark.parametrize("text, message", [
    ("alpha_1,alpha_2,beta_1,beta_2,beta_3\n0,0,-0.05,-0.1,-0.15\n", "lacks the column alpha_3"),
    (HEADER + "0,1,2,-0.055,-0.113,-0.171,0,0,0\n0,1,x,-0.055,-0.113,-0.171,0,0,0\n",
     "row 2: column alpha_3 is not a finite number: 'x'"),
    ("", "is empty"),
    (HEADER, "has a header but no rows"),
    ("alpha_1,alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3\n", "names the column alpha_1 twice"),
    (HEADER.rstrip("\n") + ",tip_forc_x\n0,1,2,-0.055,-0.113,-0.171,0,0,0,1\n",
     "has a column tip_forc_x that this executable does not read"),
    (HEADER.rstrip("\n") + ",alpha_4\n0,1,2,-0.055,-0.113,-0.171,0,0,0,1\n", "column alpha_4"),
    (HEADER + "0,1,2,-0.055,-0.113,-0.171,0,0,0,7\n", "row 1 has 10 cells but the header 9"),
])
def test_bad_input_exits_2_naming_the_column_or_row(exe, tmp_path, text, message):
    res, got = _run(exe, tmp_path, text)
    assert res.returncode == 2
    assert message in res.stderr


def test_a_bad_row_is_written_unsolved_and_the_rows_after_it_are_solved(exe, tmp_path):
    """As `ctr solve --batch`: a cell that is not a number (or a row of too many cells)
    marks its row, the batch goes on (warm from the last converged row), exit 2."""
    rows = _rows(8)
    cells = [",".join(repr(float(v)) for v in r) for r in rows]
    cells[1] = cells[1].replace(cells[1].split(",")[2], "x", 1)
    cells[2] += ",7"
    res, got = _run(exe, tmp_path, HEADER + "\n".join(cells) + "\n")
    assert res.returncode == 2, res.stderr
    assert "row 2: column alpha_3 is not a finite number: 'x'" in res.stderr
    assert "row 3 has 10 cells but the header 9" in res.stderr
    assert [r["converged"] for r in got] == ["True", "False", "False"] + ["True"] * 5
    assert got[1]["x"] == got[2]["x"] == "" and got[1]["alpha_3"] == "x"
    for row, out in zip(rows[3:], got[3:]):
        tip = np.array([float(out[c]) for c in "xyz"])
        assert np.linalg.norm(tip - _expected(row).tip_position) < 1e-9


def test_a_directory_or_the_input_as_output_exits_2(exe, tmp_path):
    res = subprocess.run([str(exe), str(tmp_path), str(tmp_path / "out.csv")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "is a directory" in res.stderr
    rows = tmp_path / "rows.csv"
    rows.write_text(HEADER + "0,1,2,-0.055,-0.113,-0.171,0,0,0\n")
    res = subprocess.run([str(exe), str(rows), str(rows)], capture_output=True, text=True)
    assert res.returncode == 2 and "is the input file" in res.stderr
    assert rows.read_text() == HEADER + "0,1,2,-0.055,-0.113,-0.171,0,0,0\n"


def test_usage_without_two_files_exits_2(exe):
    res = subprocess.run([str(exe)], capture_output=True, text=True)
    assert res.returncode == 2 and "usage:" in res.stderr


@pytest.mark.parametrize("argv, message", [
    (["--beta=0.1,-0.1,-0.2"], "beta[1]: must be <= 0"),
    (["--beta=-0.05,-0.1"], "--beta: needs 3 comma-separated values"),
    (["--beta=-0.05,-0.1,-0.15", "--max-step=-1"], "--max-step: must be a number > 0"),
    (["--beta=-0.05,-0.1,-0.15", "--max-step=1e-7"], "--max-step: must be a number >= 0.0001"),
    (["--beta=-0.05,-0.1,-0.15", "--tip-force=0.1,0,0", "--tip-frame"], "--tip-frame"),
    (["--beta=-0.05,-0.1,-0.15", "--out", "."], "--out: '.' is a directory"),
])
def test_compile_path_refuses_bad_options_naming_them(tmp_path, capsys, argv, message):
    code = main(["compile-path", "three_tube", "--out", str(tmp_path / "exe"), *argv])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "exe").exists()


# ----------------------------------------------------------------- the path library, in process

@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return PathSolver(_compile_path(tmp_path_factory, "path.so"))


def test_library_rows_are_the_equilibria_of_solve_tip_and_the_executables(library, exe,
                                                                           tmp_path):
    rows = _rows()
    got = library.solve(rows[:, :3], rows[:, 3:6], rows[:, 6:9])
    assert got.converged.all() and got.tip_position.shape == (len(rows), 3)
    assert np.all(got.residual <= 1e-10) and np.all(got.iterations >= 0)
    _, by_exe = _run(exe, tmp_path, HEADER + "".join(",".join(repr(float(v)) for v in r)
                                                     + "\n" for r in rows))
    for k, row in enumerate(rows):
        ref = _expected(row)
        assert np.linalg.norm(got.tip_position[k] - ref.tip_position) < 1e-9
        assert np.linalg.norm(got.tip_tangent[k] - ref.tip_rotation[:, 2]) < 1e-8
        assert got.tip_position[k] == pytest.approx([float(by_exe[k][c]) for c in "xyz"],
                                                    abs=1e-11)


def test_library_marks_the_rows_it_cannot_solve_and_goes_on(library):
    rows = _rows(5)
    rows[2, 3] = -0.02  # the outer tube further out: another event order
    rows[3, 3] = 0.01  # beta > 0: not feasible
    got = library.solve(rows[:, :3], rows[:, 3:6])  # (no tip force: the built-in loads)
    assert got.converged.tolist() == [True, True, False, False, True]
    assert np.isnan(got.tip_position[2:4]).all() and np.isnan(got.tip_tangent[2:4]).all()
    ref = solve_tip(ROBOT, rows[4, :3], rows[4, 3:6], BASE_LOAD)
    assert np.linalg.norm(got.tip_position[4] - ref.tip_position) < 1e-9


@pytest.mark.parametrize("args, field", [
    ((np.zeros((2, 3)), np.zeros((3, 3))), "beta"),
    ((np.zeros((2, 2)), np.zeros((2, 3))), "alpha"),
    ((np.zeros((2, 3)), np.full((2, 3), np.nan)), "beta"),
    ((np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 2))), "tip_force"),
])
def test_library_refuses_bad_arrays_naming_them(library, args, field):
    with pytest.raises(InputError) as err:
        library.solve(*args)
    assert err.value.field == field


def test_a_missing_or_foreign_library_is_refused_naming_it(tmp_path):
    with pytest.raises(InputError, match="no path library") as err:
        PathSolver(tmp_path / "none.so")
    assert err.value.field == "library"
    foreign = tmp_path / "foreign.so"
    foreign.write_text("not a library")
    with pytest.raises(InputError, match="is not a path library"):
        PathSolver(foreign)
