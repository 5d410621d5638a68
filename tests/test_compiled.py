"""The compiled path (ctr_casadi/compiled.py): same numbers as the VM, disk cache reuse,
fallback without a C compiler. No timing here (that is scripts/bench_fk.py)."""

import json
import os
import subprocess
import sys
import textwrap
import time

import casadi as ca
import numpy as np
import pytest

from ctr_casadi import Loads, PointForce, Shooting, load_robot, solve_tip
from ctr_casadi import solve
from ctr_casadi.backend import compile_jobs, compiled, disk_cache, settings
from ctr_casadi.model import graph as graph_module
from ctr_casadi.solvers.solve import graph_for

from conftest import CTR, spy

ROBOT = load_robot("two_tube")
ALPHA, BETA = np.array([0.3, 2.0]), np.array([-0.08, -0.05])
LOADS = Loads(tip_force=(0.2, -0.1, 0.05), distributed_force=(0.0, 0.3, -0.2),
              distributed_moment=(0.01, 0.0, 0.02), point_forces=(PointForce(0.1, (0, 0.1, 0)),))
COARSE = Shooting(max_step=1e-2)  # few steps; compile time does not depend on them anyway


@pytest.fixture(autouse=True)
def cache(private_cache):
    return private_cache


@pytest.fixture
def compiler_calls(monkeypatch):
    return spy(monkeypatch, compile_jobs, "run_compiler")


def _graph(model="multi", loads=LOADS, method=COARSE):
    sol = solve(ROBOT, ALPHA, BETA, loads, model=model, method=method)
    g = graph_for(ROBOT, BETA, loads, model, method, previous=sol.graph_key)
    par = g.par.pack(ALPHA, BETA, ROBOT.params(), loads.vector())
    return g, par, sol


def _outputs(g, par, w):
    """Every numeric output solve() uses, from g.numeric, as a flat dict of arrays."""
    num = g.numeric
    res = num.residual(w, par)
    rg, jac = num.residual_jacobian(w, par)
    out = {"residual": res, "rj_g": rg, "jac": jac, "guess": num.guess(w, par)}
    out.update({f"nodes_{k}": v for k, v in num.nodes(w, par).items()})
    p, R = num.tip(w, par)
    out.update(tip_p=p, tip_R=R)
    return out


def _reference(g, par, w):
    """The same outputs from the graph's own (unrolled SX) Functions on the VM."""
    sx = graph_module.build_graph(g.layout, g.model.name, g.method, g.intervals)
    dm = lambda v: np.array(v)  # noqa: E731
    rg, jac = sx.residual_jacobian(w, par)
    out = {"residual": dm(sx.residual(w, par)).ravel(), "rj_g": dm(rg).ravel(),
           "jac": dm(jac), "guess": dm(sx.guess(w, par)).ravel()}
    out.update({f"nodes_{k}": dm(v) for k, v in sx.nodes(w=w, par=par).items()})
    p, R = sx.tip(w, par)
    out.update(tip_p=dm(p).ravel(), tip_R=dm(R))
    return out


def _assert_same(a, b, tol=1e-12):
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.shape == y.shape, (k, x.shape, y.shape)
        assert np.all(np.abs(x - y) <= tol * (1 + np.abs(y))), (k, np.max(np.abs(x - y)))


@pytest.mark.parametrize("model", ["multi", "single", "rigid"])
def test_compiled_equals_vm(model, compiler_calls):
    g, par, sol = _graph(model)
    w = sol.w + 1e-3 * np.arange(1, sol.w.size + 1)  # away from the solution too
    ref = _reference(g, par, w)
    assert g.numeric.backend == "vm"
    _assert_same(_outputs(g, par, w), ref)  # the looped form on the VM
    assert compiled.compile_graph(g) and g.numeric.backend == "compiled"
    assert len(compiler_calls) == 1
    _assert_same(_outputs(g, par, w), ref)  # ... and compiled
    again = solve(ROBOT, ALPHA, BETA, LOADS, model=model, method=COARSE)
    assert again.converged
    assert np.allclose(again.tip_position, sol.tip_position, rtol=0, atol=1e-12)
    assert compile_jobs.BUILD_LOG[-1]["seconds"] > 0  # the build cost is reported


def test_family_serves_every_resolution():
    """One family (one library) for every step count and every robot of the structure."""
    g1, par, sol = _graph()
    g2 = graph_for(ROBOT, BETA, LOADS, "multi", Shooting(max_step=5e-3))
    assert g1.intervals != g2.intervals and g1.numeric.family is g2.numeric.family
    w = sol.w + 1e-3
    _assert_same(_outputs(g2, par, w), _reference(g2, par, w))


def test_disk_cache_is_reused_without_compiling(cache, compiler_calls, monkeypatch):
    g, par, sol = _graph()
    assert compiled.compile_graph(g)
    assert len(compiler_calls) == 1
    libraries = list(cache.glob("*.so"))
    assert len(libraries) == 1 and not list(cache.glob("tmp-*"))  # no leftovers
    compiled.reset()  # as a new process: nothing in memory
    builds = []
    real_build = graph_module.build_graph
    monkeypatch.setattr(graph_module, "build_graph", lambda *a: builds.append(a) or real_build(*a))
    monkeypatch.setenv("CTR_CASADI_COMPILE", "auto")
    again = solve(ROBOT, ALPHA, BETA, LOADS, method=COARSE)
    g2 = graph_for(ROBOT, BETA, LOADS, "multi", COARSE, previous=again.graph_key)
    assert g2.numeric.backend == "compiled" and g2.numeric.family.path == libraries[0]
    assert len(compiler_calls) == 1  # still the one call
    assert builds == []  # no SX graph built either
    assert np.allclose(again.tip_position, sol.tip_position, rtol=0, atol=1e-12)
    # The graph's symbolic functions are built on demand (IK, IPOPT, sensitivities).
    w = ca.SX.sym("w", g2.nw)
    assert g2.residual(w, par).shape == (g2.nw, 1) and len(builds) == 1
    assert len(list(g2.rhs)) == len(g2.intervals)


def test_disk_cache_is_reused_by_another_process(cache):
    g, _, sol = _graph()
    assert compiled.compile_graph(g)
    script = textwrap.dedent(f"""
        import json, numpy as np
        from ctr_casadi import Loads, PointForce, Shooting, load_robot
        from ctr_casadi.backend import compile_jobs
        from ctr_casadi import solve
        from ctr_casadi.solvers.solve import graph_for
        def no_compiler(*a, **k):
            raise AssertionError("the compiler was called")
        compile_jobs.run_compiler = no_compiler
        robot = load_robot("two_tube")
        loads = Loads(tip_force=(0.2, -0.1, 0.05), distributed_force=(0.0, 0.3, -0.2),
                      distributed_moment=(0.01, 0.0, 0.02),
                      point_forces=(PointForce(0.1, (0, 0.1, 0)),))
        beta = {BETA.tolist()}
        sol = solve(robot, {ALPHA.tolist()}, beta, loads, method=Shooting(max_step=1e-2))
        g = graph_for(robot, np.array(beta), loads, "multi", Shooting(max_step=1e-2),
                      previous=sol.graph_key)
        print(json.dumps({{"backend": g.numeric.backend, "tip": sol.tip_position.tolist()}}))
    """)
    env = {**os.environ, "CTR_CASADI_COMPILE": "always"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["backend"] == "compiled"
    assert np.allclose(got["tip"], sol.tip_position, rtol=0, atol=1e-12)


def test_background_compilation_when_hot(monkeypatch, compiler_calls):
    monkeypatch.setenv("CTR_CASADI_COMPILE", "auto")
    monkeypatch.setenv("CTR_CASADI_COMPILE_AFTER", "0")
    g, par, sol = _graph()  # the first VM evaluation starts the compiler, without waiting
    assert len(compiler_calls) == 1
    compiled.wait_for_compilations()
    assert g.numeric.backend == "compiled"
    assert solve(ROBOT, ALPHA, BETA, LOADS, method=COARSE, guess=sol).converged


@pytest.mark.parametrize("cc", ["/nonexistent/bin/cc", "false"])
def test_without_a_working_compiler_the_vm_is_used(cc, monkeypatch, capsys, cache):
    """A compiler that is missing, or one that fails: solves run on the CasADi VM."""
    monkeypatch.setenv("CTR_CASADI_CC", cc)
    monkeypatch.setenv("CTR_CASADI_COMPILE", "always")
    g, par, sol = _graph()
    assert sol.converged and g.numeric.backend == "vm"
    assert not list(cache.glob("*.so"))
    err = capsys.readouterr().err
    assert ("no C compiler" in err) if cc.startswith("/") else ("failed" in err)
    ref = solve(ROBOT, ALPHA, BETA, LOADS, method=COARSE)
    assert np.allclose(ref.tip_position, sol.tip_position, rtol=0, atol=1e-12)
    w = sol.w + 1e-3
    _assert_same(_outputs(g, par, w), _reference(g, par, w))


def test_cli_batch_uses_the_cache(tmp_path, cache, monkeypatch):
    """``ctr solve --batch`` in a new process with the library on disk: no compiler run."""
    g, _, _ = _graph(loads=Loads(tip_force=(0.2, -0.1, 0.05)), method=Shooting())  # the CLI's
    assert compiled.compile_graph(g)
    rows = tmp_path / "in.csv"
    rows.write_text("alpha_1,alpha_2,beta_1,beta_2\n" + "".join(
        f"{0.3 + 0.01 * k},{2.0 - 0.01 * k},-0.08,-0.05\n" for k in range(5)))
    env = {**os.environ, "CTR_CASADI_CC": "/nonexistent/cc", "CTR_CASADI_COMPILE": "auto"}
    before = {p.name for p in cache.iterdir()}
    out = subprocess.run([*CTR, "solve", "two_tube",
                          "--batch", str(rows), "--out", str(tmp_path / "out.csv"),
                          "--tip-force=0.2,-0.1,0.05"], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert {p.name for p in cache.iterdir()} == before  # nothing new was built or compiled
    meta = [json.loads(p.read_text()) for p in cache.glob("*.json")]
    assert len(meta) == 1 and meta[0]["functions"]


def test_warm_batch_does_not_import_casadi(tmp_path, cache):
    """With the family and its analyses compiled, a batch loads the libraries with ctypes:
    casadi (~15 ms of start-up) is never imported, and the tips are those of this process's
    solves."""
    loads = Loads(tip_force=(0.2, -0.1, 0.05))
    g, _, _ = _graph(loads=loads, method=Shooting())
    assert compiled.compile_graph(g)
    assert g.numeric.family.part("_analysis").compile(wait=True)  # the rows' stability columns
    q = [([0.3 + 0.01 * k, 2.0 - 0.01 * k], [-0.08, -0.05]) for k in range(5)]
    rows = tmp_path / "in.csv"
    rows.write_text("alpha_1,alpha_2,beta_1,beta_2\n" + "".join(
        f"{a[0]},{a[1]},{b[0]},{b[1]}\n" for a, b in q))
    out_csv = tmp_path / "out.csv"
    script = textwrap.dedent(f"""
        import json, sys
        from ctr_casadi.cli import main as cli
        code = cli.main(["solve", "two_tube", "--batch", {str(rows)!r}, "--out",
                         {str(out_csv)!r}, "--tip-force=0.2,-0.1,0.05"])
        print(json.dumps({{"code": code, "casadi": "casadi" in sys.modules}}))
    """)
    env = {**os.environ, "CTR_CASADI_CC": "/nonexistent/cc", "CTR_CASADI_COMPILE": "auto"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == {"code": 0, "casadi": False}
    got = np.loadtxt(out_csv, delimiter=",", skiprows=1, usecols=(4, 5, 6))
    prev, want = None, []
    for a, b in q:
        prev = solve_tip(ROBOT, a, b, loads, guess=prev)
        want.append(prev.tip_position)
    assert np.allclose(got, want, rtol=0, atol=1e-12)


def test_compile_cache_compiles_what_a_run_left(cache, compiler_calls, monkeypatch):
    g, par, sol = _graph()  # CTR_CASADI_COMPILE=never: made and saved, not compiled
    assert g.numeric.backend == "vm" and not list(cache.glob("*.so"))
    assert compiled.compile_cache() == 1 and len(compiler_calls) == 1
    assert compiled.compile_cache() == 0  # nothing left to do
    assert compiled.compile_cache(parts=("_analysis",)) == 1  # the analyses too, when asked
    assert [p.name for p in cache.glob("*_analysis_*.so")] and len(compiler_calls) == 2
    compiled.reset()
    monkeypatch.setenv("CTR_CASADI_COMPILE", "auto")
    g2, _, again = _graph()
    assert g2.numeric.backend == "compiled"
    assert np.allclose(again.tip_position, sol.tip_position, rtol=0, atol=1e-12)


def test_prune_cache_removes_the_least_recently_used(cache, monkeypatch):
    _graph()  # one family of two_tube (with a point force) ...
    _graph(loads=Loads(tip_force=(0.2, 0, 0)))  # ... and one without
    names = {p.name[:28] for p in cache.glob("ctr_*.json")}
    assert len(names) == 2
    oldest = sorted(cache.glob("ctr_*.json"), key=lambda p: p.stat().st_mtime)[0]
    os.utime(oldest, (1, 1))  # as if last used long ago
    newer = [p for p in cache.glob("ctr_*") if not p.name.startswith(oldest.name[:28])]
    compiled.reset()  # no family in use
    assert compiled.prune_cache(limit=sum(p.stat().st_size for p in newer)) == 1
    assert {p.name for p in cache.glob("ctr_*")} == {p.name for p in newer}
    assert compiled.prune_cache(limit=1) == 1 and not list(cache.glob("ctr_*"))
    _graph()
    assert compiled.prune_cache() == 0  # under the default limit: nothing goes


def _kernel_matches_newton(g, par, sol, start):
    """The Newton kernel from ``start`` with the solution's inverse Newton matrix converges
    by Broyden steps alone (no new Jacobian) to the cold Newton solution, and its tip is
    the graph's tip there."""
    out = g.numeric.newton(start, sol.newton_matrix, par, 1e-10)
    assert out.residual <= 1e-10 and 1 <= out.iterations <= 6 and out.jacobians == 0
    assert np.max(np.abs(g.numeric.residual(out.w, par))) == pytest.approx(out.residual,
                                                                           abs=1e-15)
    assert np.allclose(out.w, sol.w, rtol=0, atol=1e-8)
    p_ref, R_ref = g.numeric.tip(out.w, par)
    assert np.allclose(out.tip[:3], p_ref, rtol=0, atol=1e-14)
    assert np.allclose(out.tip[3:].reshape(3, 3).T, R_ref, atol=1e-13)
    assert out.inverse.shape == sol.newton_matrix.shape


def test_newton_kernel_on_the_vm_and_compiled(compiler_calls):
    g, par, sol = _graph()
    start = sol.w * (1 + 1e-3)  # a nearby start, as a warm start from the previous row
    assert g.numeric.backend == "vm"
    _kernel_matches_newton(g, par, sol, start)
    assert compiled.compile_graph(g) and g.numeric.backend == "compiled"
    _kernel_matches_newton(g, par, sol, start)
    # Far away, the matrix's steps do not halve |g|: Newton steps take over.
    far = g.numeric.newton(start + 5.0, sol.newton_matrix, par, 1e-10)
    assert far.jacobians >= 1 and np.all(np.isfinite(far.w))
    # The passes asked for bound the iteration: one pass from a cold start is not enough.
    cold = sol.w * (1 + 0.2)
    one = g.numeric.newton(cold, None, par, 1e-10, passes=1)
    assert one.iterations == 1 and one.residual > 1e-10 and one.jacobians == 1
    full = g.numeric.newton(cold, None, par, 1e-10)
    assert full.residual <= 1e-10 and full.iterations > 1


def test_exiting_cli_compiles_what_ran_on_the_vm(tmp_path, cache, monkeypatch):
    """A short `ctr` run never reaches CTR_CASADI_COMPILE_AFTER seconds on the VM; at exit it
    starts one detached process compiling its families, which the next run loads."""
    monkeypatch.setenv("CTR_CASADI_COMPILE", "auto")
    rows = tmp_path / "in.csv"
    rows.write_text("alpha_1,alpha_2,beta_1,beta_2\n0.3,2.0,-0.08,-0.05\n0.31,1.99,-0.08,-0.05\n")
    argv = [*CTR, "solve", "two_tube", "--batch", str(rows),
            "--out", str(tmp_path / "out.csv")]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert len(list(cache.glob("*.json"))) == 1
    deadline = time.time() + 240
    while not list(cache.glob("*.so")) and time.time() < deadline:
        time.sleep(0.5)
    assert len(list(cache.glob("*.so"))) == 1
    while list(cache.glob("tmp-*")) and time.time() < deadline:  # the compiler cleans up
        time.sleep(0.2)
    out = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "compiled" not in out.stderr
    # compiled now: nothing more to compile at exit
    compiled.reset()
    g, _, _ = _graph(loads=Loads(), method=Shooting())
    assert g.numeric.backend == "compiled"


def test_exiting_cli_compiles_the_analysis_part_it_ran_on_the_vm(cache, monkeypatch):
    """A one-shot `ctr solve` prints its stability, which runs the family's analysis part
    (the Jacobi test's J(s)) on the VM; at exit that part is compiled with the family, and
    the next run's stability comes from the compiled part: the same report."""
    monkeypatch.setenv("CTR_CASADI_COMPILE", "auto")
    argv = [*CTR, "solve", "two_tube", "--alpha=0.3,2.0", "--beta=-0.08,-0.05", "--json"]
    first = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    deadline = time.time() + 300
    while len(list(cache.glob("*.so"))) < 2 and time.time() < deadline:
        time.sleep(0.5)
    libraries = sorted(p.name for p in cache.glob("*.so"))
    assert len(libraries) == 2 and sum("_analysis_" in name for name in libraries) == 1
    while list(cache.glob("tmp-*")) and time.time() < deadline:  # the compiler cleans up
        time.sleep(0.2)
    again = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "compiled" not in again.stderr
    before, after = (json.loads(out.stdout)["stability"] for out in (first, again))
    assert after["stable"] == before["stable"]
    assert after["margin"] == pytest.approx(before["margin"], abs=1e-12)


def test_compile_cache_leaves_metadata_of_another_version(cache, compiler_calls):
    """A family file another version left (no 'model' in its metadata) is skipped."""
    cache.mkdir(parents=True, exist_ok=True)
    (cache / "ctr_0123456789abcdef01234567.json").write_text(json.dumps({"functions": {}}))
    (cache / "ctr_0123456789abcdef01234567.casadi").write_text(ca.StringSerializer().encode())
    assert compiled.compile_cache() == 0 and not compiler_calls


def test_ipopt_problems_compile_with_o3_when_small_and_o1_when_large(monkeypatch):
    """The default flags of an IPOPT problem follow the size of its C (gcc -O3 takes many
    times longer on the large ones); the rule, not the size, names the library; the
    environment overrides it; the families keep their own flags."""
    monkeypatch.delenv("CTR_CASADI_NLP_CFLAGS", raising=False)
    monkeypatch.delenv("CTR_CASADI_CFLAGS", raising=False)
    assert settings.cflags(True, settings.NLP_O3_BYTES - 1) == ["-O3"]
    assert settings.cflags(True, settings.NLP_O3_BYTES) == ["-O1"]
    rule = settings.cflags(True)
    assert rule != settings.cflags() == ["-O3"]
    name = settings.NLP_PREFIX + "0" * 20
    default = disk_cache.library_hash(name, "/usr/bin/gcc")
    monkeypatch.setenv("CTR_CASADI_NLP_CFLAGS", "-O2 -g")
    assert settings.cflags(True, 10) == settings.cflags(True) == ["-O2", "-g"]
    assert disk_cache.library_hash(name, "/usr/bin/gcc") != default
    assert settings.cflags() == ["-O3"]


def test_a_first_run_says_once_that_it_compiles(tmp_path):
    """A run that compiles says so in one line (what, about how long, that later runs reuse
    it); the next run, which loads the libraries, says nothing of compiling."""
    env = {**os.environ, "CTR_CASADI_CACHE": str(tmp_path / "cache"), "CTR_CASADI_CFLAGS": "-O0",
           "CTR_CASADI_COMPILE": "always"}
    env.pop("CTR_CASADI_CC", None)
    argv = [*CTR, "solve", "two_tube", "--alpha=0,1", "--beta=-0.01,-0.02"]
    first = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    notices = [line for line in first.stderr.splitlines() if "later runs reuse it" in line]
    assert notices and all(line.startswith("ctr_casadi: compiling ") for line in notices)
    again = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "compiling" not in again.stderr, again.stderr


def test_snap_map_compiled_equals_the_vm():
    """The snap map's arclength corrector is compiled in a part of its own (and the Jacobi
    test in the analyses'): the same curve, folds and stability as on the VM."""
    from ctr_casadi.analysis.snap import snap_map
    robot, beta = load_robot("two_tube"), [-0.05, -0.1]
    vm = snap_map(robot, beta, step=0.12, sweep_steps=36)
    g = graph_for(robot, np.asarray(beta), Loads(), "multi", "shooting")
    family = g.numeric.family
    assert compiled.compile_graph(g) and all(family.part(suffix).compile(wait=True)
                                             for suffix in ("_analysis", "_snap"))
    assert family.part("_snap").backend == family.part("_analysis").backend == "compiled"
    cc = snap_map(robot, beta, step=0.12, sweep_steps=36)
    assert vm.folds and np.allclose(cc.folds, vm.folds, rtol=0, atol=1e-9)
    assert np.allclose(cc.tip_twist, vm.tip_twist, rtol=0, atol=1e-8)
    assert np.array_equal(cc.stable, vm.stable)


def test_arclength_corrector_of_a_family_and_of_a_graph_agree():
    """One corrector step of the snap map's curve from the same point: the family's kernel
    and the one on a graph's own functions (multiple shooting, no family) land on the same
    (base twist, tip twist) point, on the arc and in equilibrium."""
    from ctr_casadi.solvers.solve import TOLERANCE
    robot, beta, a0 = load_robot("two_tube"), np.array([-0.05, -0.1]), np.zeros(2)
    t, h = np.array([1.0, 1.0]) / np.sqrt(2), 0.05
    points = []
    for method in ("shooting", Shooting(condensed=False)):
        sol = solve(robot, a0, beta, method=method)
        g = graph_for(robot, beta, Loads(), "multi", method, previous=sol.graph_key)
        par0 = g.par.pack(a0, beta, robot.params(), Loads().vector())
        dpar = np.eye(par0.size)[1]  # (alpha_2)
        start = np.array([0.0, sol.twist_tip[1] - sol.twist_tip[0]])
        out = g.numeric.corrector(np.r_[sol.w, 0.0], None, np.r_[par0, t, start + h * t, dpar],
                                  1, TOLERANCE, 12)
        assert out.residual <= TOLERANCE
        point = np.array([out.w[-1], out.tip[0]])
        assert abs(t @ (point - start) - h) < 1e-12  # on the arc
        points.append(point)
    assert type(g.numeric).__name__ == "GraphNumeric"
    assert np.allclose(points[0], points[1], rtol=0, atol=1e-10)
