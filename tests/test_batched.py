"""Many rows solved together (ctr_casadi/solvers/rows.py): independent rows (``Function.map``)
get what a cold `solve_tip` of each gets, on the VM and compiled, on one thread or several;
the CLI's ``--independent`` batch; a path (``path=True``, the kernel folded over the rows)
gets what a loop of warm-started `solve_tip` calls gets. No timing here (that is
scripts/bench_fk.py and scripts/bench_peers.py)."""

import subprocess

import numpy as np
import pytest

from ctr_casadi import InputError, Loads, Shooting, load_robot, solve_tip, solve_tips
from ctr_casadi.backend import compiled
from ctr_casadi.solvers import rows as batched
from ctr_casadi.solvers.solve import graph_for

from conftest import CTR, spy

ROBOT = load_robot("two_tube")
COARSE = Shooting(max_step=1e-2)
LOADS = Loads(tip_force=(1.0, -1.0, 0.5))  # heavy enough that some rows need continuation
_rng = np.random.default_rng(3)
ALPHA = _rng.uniform(-np.pi, np.pi, (40, 2))
BETA = np.c_[_rng.uniform(-0.12, -0.06, 40), _rng.uniform(-0.07, -0.03, 40)]


@pytest.fixture(autouse=True)
def cache(private_cache):
    return private_cache


@pytest.fixture
def mapped_calls(monkeypatch):
    """(family, name, columns, threads) of every mapped call."""
    return spy(monkeypatch, batched, "_mapped")


def _cold(alpha, beta, loads=LOADS):
    return [solve_tip(ROBOT, a, b, loads, method=COARSE, raise_on_failure=False)
            for a, b in zip(alpha, beta)]


def _assert_same(got, want):
    assert [s.converged for s in got] == [s.converged for s in want]
    for g, w in zip(got, want):
        if w.converged:  # the same iteration from the same start: rounding apart
            assert np.linalg.norm(g.tip_position - w.tip_position) < 1e-10
            assert np.allclose(g.tip_rotation, w.tip_rotation, rtol=0, atol=1e-9)
            assert g.solver.residual <= 1e-10 and g.graph_key == w.graph_key


@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_mapped_rows_are_cold_solves(threads, mapped_calls):
    """Three families (24, 9 and 7 rows: mapped, mapped, one by one); cold Newton,
    continuation and the IPOPT fallback all occur among the rows."""
    for b in BETA:
        assert compiled.compile_graph(graph_for(ROBOT, b, LOADS, "multi", COARSE))
    want = _cold(ALPHA, BETA)
    how = {s.solver.method.split("/")[1] for s in want}
    assert {"newton", "newton+continuation", "ipopt"} <= how  # every branch is exercised
    got = solve_tips(ROBOT, ALPHA, BETA, LOADS, method=COARSE, threads=threads)
    _assert_same(got, want)
    methods = {s.solver.method for s in got}
    assert {"shooting/newton (mapped)", "shooting/newton+continuation"} <= methods
    if threads > 1:
        assert mapped_calls and all(name == "newton" and nthreads == threads
                                    and columns >= batched.MIN_MAPPED
                                    for _, name, columns, nthreads in mapped_calls)
    else:
        assert not mapped_calls  # one thread: row by row through the library


def test_on_the_vm_rows_are_cold_solves(mapped_calls):
    got = solve_tips(ROBOT, ALPHA[:12], BETA[:12], LOADS, method=COARSE)
    _assert_same(got, _cold(ALPHA[:12], BETA[:12]))
    assert not mapped_calls  # no library yet: the VM, row by row


def test_warm_start_from_a_mapped_solution():
    """A mapped row's unknowns and inverse matrix warm-start the next solve."""
    got = solve_tips(ROBOT, ALPHA[:6], BETA[:6], LOADS, method=COARSE)
    k = next(k for k, s in enumerate(got) if s.newton_matrix is not None)
    nxt = solve_tip(ROBOT, ALPHA[k] + 0.01, BETA[k], LOADS, method=COARSE, guess=got[k])
    assert nxt.converged and nxt.solver.method == "shooting/quasi-newton"


def test_per_row_loads_and_bad_rows():
    loads = [Loads(tip_force=(0.1 * k, 0, 0)) for k in range(3)]
    got = solve_tips(ROBOT, ALPHA[:3], BETA[:3], loads, method=COARSE)
    for s, a, b, ld in zip(got, ALPHA[:3], BETA[:3], loads):
        assert np.linalg.norm(s.tip_position - _cold([a], [b], ld)[0].tip_position) < 1e-10
    bad = BETA[:3].copy()
    bad[2, 0] = 0.01
    with pytest.raises(InputError, match=r"row 3: beta\[1\]"):
        solve_tips(ROBOT, ALPHA[:3], bad, method=COARSE)
    with pytest.raises(InputError, match="loads"):
        solve_tips(ROBOT, ALPHA[:3], BETA[:3], loads[:2], method=COARSE)
    with pytest.raises(InputError, match="alpha/beta"):
        solve_tips(ROBOT, ALPHA[:3], BETA[:2], method=COARSE)


def _loop(alpha, beta, loads=LOADS, guess=None):
    """`solve_tip` along the rows, each from the last converged row's solution."""
    out = []
    for a, b in zip(alpha, beta):
        sol = solve_tip(ROBOT, a, b, loads, method=COARSE, guess=guess, raise_on_failure=False)
        out.append(sol)
        guess = sol if sol.converged else guess
    return out


def test_a_path_folded_is_the_loop_of_warm_solves(monkeypatch):
    """A smooth path of 90 rows whose insertion crosses transition points (three families):
    folded calls of powers of two rows (and single rows), every row the warm-started loop's
    to the last digit, with its method and iterations."""
    calls = spy(monkeypatch, batched, "_folded")
    t = np.linspace(0, 1, 90)
    alpha = np.c_[0.3 * t, 1.5 + 2 * np.sin(3 * t)]
    beta = np.c_[-0.1 + 0.04 * t, -0.09 + 0.05 * t]
    for b in beta:
        assert compiled.compile_graph(graph_for(ROBOT, b, LOADS, "multi", COARSE))
    want = _loop(alpha, beta)
    assert len({s.graph_key[0] for s in want}) == 3  # the layout changes on the way
    got = solve_tips(ROBOT, alpha, beta, LOADS, method=COARSE, path=True)
    _assert_same(got, want)
    for g, w in zip(got, want):
        assert np.array_equal(g.tip_position, w.tip_position) and np.array_equal(g.w, w.w)
        assert (g.solver.method, g.solver.iterations) == (w.solver.method, w.solver.iterations)
    sizes = [args[1] for args in calls]
    assert sizes and all(m & (m - 1) == 0 and 1 < m <= batched.FOLD_ROWS for m in sizes)
    assert sum(sizes) > 80  # (the few rows left over go one by one)


def test_a_path_through_rows_that_fail_the_fold():
    """Unrelated rows as a path: most warm starts fail, and those rows take solve_tip's
    cold start and fallbacks; the fold goes on after each. Every row is the loop's."""
    for b in BETA:
        assert compiled.compile_graph(graph_for(ROBOT, b, LOADS, "multi", COARSE))
    want = _loop(ALPHA, BETA)
    assert {"newton (cold start)", "newton+continuation"} <= \
        {s.solver.method.split("/")[1] for s in want}
    guess = solve_tip(ROBOT, ALPHA[0], BETA[0], LOADS, method=COARSE)
    _assert_same(solve_tips(ROBOT, ALPHA, BETA, LOADS, method=COARSE, path=True), want)
    _assert_same(solve_tips(ROBOT, ALPHA[1:], BETA[1:], LOADS, method=COARSE, path=True,
                            guess=guess), _loop(ALPHA[1:], BETA[1:], guess=guess))
    with pytest.raises(InputError, match="guess: .*path=True"):
        solve_tips(ROBOT, ALPHA, BETA, LOADS, method=COARSE, guess=guess)


def test_cli_independent_batch(tmp_path):
    """``ctr solve --batch --independent``: each row as a cold solve_tip, a bad row marked
    with its message, the others kept."""
    rows = tmp_path / "in.csv"
    lines = [f"{a[0]},{a[1]},{b[0]},{b[1]}" for a, b in zip(ALPHA[:10], BETA[:10])]
    lines.insert(4, "0.1,0.2,0.05,-0.05")  # beta_1 > 0
    rows.write_text("alpha_1,alpha_2,beta_1,beta_2\n" + "\n".join(lines) + "\n")
    out = tmp_path / "out.csv"
    run = subprocess.run([*CTR, "solve", "two_tube",
                          "--batch", str(rows), "--out", str(out), "--independent",
                          "--tip-force=1,-1,0.5"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr  # one failed row
    assert "11 rows: 10 converged, 1 failed" in run.stderr
    text = out.read_text().splitlines()
    assert "beta[1]: must be <= 0" in text[5]
    got = np.array([[float(v) for v in ln.split(",")[4:7]] for k, ln in enumerate(text[1:])
                    if k != 4])
    want = [solve_tip(ROBOT, a, b, LOADS, raise_on_failure=False).tip_position
            for a, b in zip(ALPHA[:10], BETA[:10])]
    assert np.allclose(got, want, rtol=0, atol=1e-10)
