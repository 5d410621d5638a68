"""IPOPT problems on the compiled path (ctr_casadi.backend.nlp): the IK problem of a family runs on
the VM, compiles into the disk cache, gives the same answer compiled, and another process
loads it without compiling."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ctr_casadi import Loads, load_robot
from ctr_casadi import solve
from ctr_casadi.backend import compile_jobs, compiled, settings
from ctr_casadi.tasks.ik import ik_nlp, inverse_kinematics
from ctr_casadi.backend import nlp
from ctr_casadi.backend.nlp import NlpSolver
from ctr_casadi.solvers.solve import graph_for

ROBOT = load_robot("two_tube")
LOADS = Loads(tip_force=(0.1, -0.05, 0.02))
Q = (np.array([0.4, 1.9]), np.array([-0.07, -0.04]))


@pytest.fixture(autouse=True)
def cache(private_cache):
    yield private_cache  # (it empties the in-process caches, IPOPT problems included)


def _target():
    return solve(ROBOT, *Q, LOADS).tip_position + np.array([0.002, -0.001, 0.001])


def _check(res, target):
    assert res.converged and res.error <= 1e-6
    fk = solve(ROBOT, res.alpha, res.beta, LOADS)  # FK of the IK answer hits the target
    assert np.linalg.norm(fk.tip_position - target) <= 1e-6


def test_ik_problem_of_a_family_compiles_and_agrees_with_the_vm(cache, monkeypatch):
    target = _target()
    on_vm = inverse_kinematics(ROBOT, target, loads=LOADS, q0=Q)
    _check(on_vm, target)
    graph = graph_for(ROBOT, Q[1], LOADS, "multi", "shooting")
    solver, _, _ = ik_nlp(graph, False, False)
    assert isinstance(solver, NlpSolver) and solver.backend == "vm"
    assert solver.compile(wait=True) and solver.backend == "compiled"
    assert list(cache.glob(f"{settings.NLP_PREFIX}*.so"))
    assert compile_jobs.BUILD_LOG[-1]["what"].startswith("the ik problem")
    fast = inverse_kinematics(ROBOT, target, loads=LOADS, q0=Q)
    _check(fast, target)
    assert np.allclose(fast.alpha, on_vm.alpha, atol=1e-7)
    assert np.allclose(fast.beta, on_vm.beta, atol=1e-9)


def test_another_process_loads_the_compiled_problem_without_compiling(cache, monkeypatch):
    target = _target()
    graph = graph_for(ROBOT, Q[1], LOADS, "multi", "shooting")
    solver, lbg, ubg = ik_nlp(graph, False, False)
    assert solver.compile(wait=True)
    script = textwrap.dedent(f"""
        import json, numpy as np
        from ctr_casadi import Loads, load_robot
        from ctr_casadi.backend import compile_jobs
        from ctr_casadi.tasks.ik import ik_nlp, inverse_kinematics
        from ctr_casadi.solvers.solve import graph_for
        from ctr_casadi.tasks import ik as ik_module
        def no_compiler(*a, **k):
            raise AssertionError("the compiler was called")
        def not_built(*a, **k):
            raise AssertionError("the IK problem was built: its library holds its bounds")
        compile_jobs.run_compiler = no_compiler
        ik_module._ik_problem = not_built
        robot = load_robot("two_tube")
        loads = Loads(tip_force=(0.1, -0.05, 0.02))
        q = ({Q[0].tolist()}, {Q[1].tolist()})
        res = inverse_kinematics(robot, {target.tolist()}, loads=loads, q0=q)
        graph = graph_for(robot, np.array(q[1]), loads, "multi", "shooting")
        solver, lbg, ubg = ik_nlp(graph, False, False)
        print(json.dumps({{"backend": solver.backend, "lbg": lbg.tolist(), "ubg": ubg.tolist(),
                          "error": res.error, "converged": res.converged}}))
    """)
    env = {**os.environ, "CTR_CASADI_COMPILE": "auto"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["backend"] == "compiled" and got["converged"] and got["error"] <= 1e-6
    np.testing.assert_array_equal(got["lbg"], lbg)  # the bounds its library's metadata kept
    np.testing.assert_array_equal(got["ubg"], ubg)


@pytest.mark.parametrize("mode", ["never", "auto"])
def test_a_hot_problem_compiles_in_the_background_unless_never(cache, monkeypatch, mode):
    monkeypatch.setenv("CTR_CASADI_COMPILE", mode)
    monkeypatch.setenv("CTR_CASADI_COMPILE_AFTER", "0")  # hot after its first VM solve
    target = _target()
    for _ in range(3):  # one compiler at a time: the family's first, then the problem's
        _check(inverse_kinematics(ROBOT, target, loads=LOADS, q0=Q), target)  # (polls)
        compiled.wait_for_compilations()
    _check(inverse_kinematics(ROBOT, target, loads=LOADS, q0=Q), target)
    graph = graph_for(ROBOT, Q[1], LOADS, "multi", "shooting")
    solver, _, _ = ik_nlp(graph, False, False)
    libraries = list(cache.glob(f"{settings.NLP_PREFIX}*.so"))
    if mode == "never":
        assert solver.backend == "vm" and not libraries
    else:
        assert solver.backend == "compiled" and libraries


def test_plan_problem_compiles_and_agrees_with_the_vm(cache):
    """The joint planning problem of a sequence of families: VM, then compiled, the same
    plan (and its waypoints reached: FK of the plan with its forces)."""
    from ctr_casadi.tasks import plan as plan_module
    normal = np.array([0.0, 0.3, -1.0]) / np.linalg.norm([0.0, 0.3, -1.0])
    waypoints = np.array([solve(ROBOT, [0.4 + 0.15 * k, 1.9], [-0.07, -0.04],
                                Loads(tip_force=tuple(0.05 * normal))).tip_position
                          for k in range(2)])
    on_vm = plan_module.plan(ROBOT, waypoints, normal, 0.02, 0.1)
    assert on_vm.converged and not on_vm.message  # the joint NLP converged
    (solver,) = [problem.solver for problem in nlp.problems("plan")]
    assert isinstance(solver, NlpSolver) and solver.backend == "vm"
    assert solver.compile(wait=True) and solver.backend == "compiled"
    assert compile_jobs.BUILD_LOG[-1]["what"] == "the plan problem of 2 waypoints"
    fast = plan_module.plan(ROBOT, waypoints, normal, 0.02, 0.1)
    assert fast.converged and not fast.message
    assert np.allclose(fast.alpha, on_vm.alpha, atol=1e-7)
    assert np.allclose(fast.beta, on_vm.beta, atol=1e-9)
    assert np.allclose(fast.forces, on_vm.forces, atol=1e-8)
    for a, b, f, wp in zip(fast.alpha, fast.beta, fast.tip_forces, waypoints):
        assert np.linalg.norm(solve(ROBOT, a, b, Loads(tip_force=tuple(f))).tip_position
                              - wp) <= 1e-6


def test_design_problem_compiles_and_agrees_with_the_vm(cache):
    """Design's joint problem (curvatures, one actuation per target, stability proxies on
    the family's node states): VM, then compiled, the same design; the designed robot
    reaches the target and is stable there (re-solved and checked by `design`)."""
    from ctr_casadi.tasks.design import design, design_robot, design_variables
    truth = design_robot(ROBOT, design_variables(ROBOT, ["curvature"]), (2.5, 9.0))
    target = solve(truth, [0.0, 1.2], [-0.05, -0.12]).tip_position
    on_vm = design(ROBOT, [target], ["curvature"])
    assert on_vm.converged and on_vm.configurations[0].stability.stable
    (solver,) = [problem.solver for problem in nlp.problems("design")]
    assert isinstance(solver, NlpSolver) and solver.backend == "vm"
    assert solver.compile(wait=True) and solver.backend == "compiled"
    assert compile_jobs.BUILD_LOG[-1]["what"].startswith("the design problem of 1 configuration,")
    fast = design(ROBOT, [target], ["curvature"])
    assert fast.converged and fast.configurations[0].stability.stable
    assert np.allclose(fast.values, on_vm.values, rtol=1e-7)
    for a, b in zip(fast.configurations, on_vm.configurations):
        assert np.allclose(a.alpha, b.alpha, atol=1e-7) and np.allclose(a.beta, b.beta, atol=1e-9)
        assert a.error <= 1e-6


def test_stats_come_from_the_solver_that_ran_the_call(cache, monkeypatch):
    """Issue 16: a compiled problem that replaces the VM one when the call finishes (a
    background compile done, `_ran_on_vm`) is never asked for that call's statistics: it
    has none ('No stats available')."""
    from ctr_casadi.model.lazy_casadi import ca
    x = ca.MX.sym("x", 2)
    nlp = {"x": x, "f": ca.sumsqr(x - 1), "g": x[0] + x[1]}
    solver = NlpSolver("toy", lambda: (nlp, {}), {"ipopt.print_level": 0, "print_time": False,
                                                  "ipopt.sb": "yes"}, key="toy", source=__file__)
    fresh = ca.nlpsol("toy", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                            "ipopt.sb": "yes"})

    def swap(seconds):  # what `poll` does when a compile has finished: another solver
        solver._solver, solver.backend = fresh, "compiled"
    monkeypatch.setattr(solver, "_ran_on_vm", swap)
    out = solver(x0=[3.0, -1.0], lbg=0.0, ubg=0.0)
    assert solver._solver is fresh  # the swap happened during the call
    stats = solver.stats()
    assert stats["success"] and stats["iter_count"] >= 1
    assert np.allclose(np.asarray(out["x"]).ravel(), [0.0, 0.0], atol=1e-8)


def test_a_ctrl_c_in_ipopt_is_an_interrupt_not_a_failed_solve():
    """CasADi ends an IPOPT solve that Ctrl-C stops with a warning and a failed status: a
    batch took that row for a non-convergence and went on. The problem raises it again."""
    from ctr_casadi.model.lazy_casadi import ca

    class Interrupted(ca.Callback):  # an objective during whose evaluation Ctrl-C comes
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("interrupted", {"enable_fd": True})

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(2, 1)

        def eval(self, arg):
            raise KeyboardInterrupt

    f = Interrupted()
    x = ca.MX.sym("x", 2)
    solver = NlpSolver("interrupted", lambda: ({"x": x, "f": f(x)}, {}),
                       {**nlp.QUIET, "ipopt.hessian_approximation": "limited-memory"},
                       key="interrupted", source=__file__)
    with pytest.raises(KeyboardInterrupt):
        solver(x0=[1.0, 2.0])
