"""Settings as frozen dataclasses: the backend's (the environment supplies defaults,
`configure` overrides them, bad values are refused naming the field), IPOPT options a
caller passes to a task, and one holder of every in-process cache."""

import numpy as np
import pytest

from ctr_casadi import (
    BackendSettings,
    InputError,
    IpoptOptions,
    Loads,
    configure,
    load_robot,
    solve,
)
from ctr_casadi.backend import compiled, function_cache, settings
from ctr_casadi.backend.nlp import QUIET
from ctr_casadi.solvers.solve import graph_for
from ctr_casadi.tasks.ik import ik_nlp


def test_environment_supplies_the_defaults(tmp_path):
    s = BackendSettings.from_environment({
        "CTR_CASADI_COMPILE": "no", "CTR_CASADI_CFLAGS": "-O1 -g",
        "CTR_CASADI_CACHE": str(tmp_path), "CTR_CASADI_CACHE_MB": "5"})
    assert (s.compile, s.cflags, s.cache, s.cache_mb) == ("never", ("-O1", "-g"), tmp_path, 5.0)
    assert BackendSettings.from_environment({"CTR_CASADI_CACHE": "off"}).cache is None
    assert BackendSettings.from_environment({"CTR_CASADI_CC": "/nonexistent/cc"}).cc is None


@pytest.mark.parametrize("name, value", [
    ("CTR_CASADI_CACHE_MB", "inf"), ("CTR_CASADI_CACHE_MB", "-1"), ("CTR_CASADI_CACHE_MB", "lots"),
    ("CTR_CASADI_COMPILE_AFTER", "abc"), ("CTR_CASADI_COMPILE", "nevr"),
    ("CTR_CASADI_CFLAGS", '"-O3'), ("CTR_CASADI_NLP_CFLAGS", "-O0 'x")])
def test_a_bad_environment_variable_is_an_error_naming_it(name, value):
    with pytest.raises(InputError) as err:
        BackendSettings.from_environment({name: value})
    assert err.value.field == name


def test_the_ctr_command_reports_a_bad_variable_once_without_a_traceback(tmp_path):
    """The installed command reads the settings again after the command ran (the background
    compilation): a bad variable is one error line, exit 2."""
    import os
    import subprocess
    import sys
    env = {**os.environ, "CTR_CASADI_CACHE_MB": "abc", "CTR_CASADI_CACHE": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-c", "from ctr_casadi.cli.main import entry; entry()",
                           "solve", "two_tube", "--alpha=0,1", "--beta=-0.05,-0.1"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        "error: CTR_CASADI_CACHE_MB: must be a finite number >= 0, got 'abc' (or unset it)"]


def test_configure_overrides_the_environment_until_reset(monkeypatch):
    monkeypatch.setenv("CTR_CASADI_COMPILE", "always")
    try:
        assert configure(compile="never").compile == "never"
        assert settings.mode() == "never"
        with pytest.raises(InputError) as err:
            configure(compile="sometimes")
        assert "allowed: auto, always, never" in err.value.message
        with pytest.raises(InputError) as err:
            configure(compiler="gcc")
        assert err.value.field == "compiler" and "cc" in err.value.message
    finally:
        configure()
    assert settings.mode() == "always"


def test_ipopt_options_override_a_tasks_defaults():
    opts = IpoptOptions(max_iter=7, hessian_approximation="exact").options(
        {"max_iter": 200, "tol": 1e-10})
    assert opts["ipopt.max_iter"] == 7 and opts["ipopt.tol"] == 1e-10
    assert opts["ipopt.hessian_approximation"] == "exact"
    assert {k: opts[k] for k in QUIET} == QUIET
    for bad in (dict(max_iter=0), dict(tol=-1.0), dict(hessian_approximation="bfgs"),
                dict(print_level=13)):
        with pytest.raises(InputError) as err:
            IpoptOptions(**bad)
        assert err.value.field == f"ipopt.{next(iter(bad))}"


def test_ipopt_options_reach_the_ik_problem():
    """A task's problem with other options is another problem; the options hold in it."""
    robot = load_robot("two_tube")
    graph = graph_for(robot, np.array([-0.05, -0.1]), Loads(), "multi", "shooting")
    default = ik_nlp(graph, False, False)[0]
    capped = ik_nlp(graph, False, False, IpoptOptions(max_iter=1))[0]
    assert capped is not default and ik_nlp(graph, False, False)[0] is default
    sol = solve(robot, [0.0, 1.0], [-0.05, -0.1])
    n = robot.n
    p = np.concatenate([robot.params(), Loads().vector(), sol.tip_position + 0.01, np.zeros(3),
                        np.zeros(n), [-0.05, -0.1], [robot.lengths[-1]], robot.lengths,
                        graph.numeric.steps])
    _, lbg, ubg = ik_nlp(graph, False, False, IpoptOptions(max_iter=1))
    capped(x0=np.r_[sol.w, sol.alpha, sol.beta], p=p, lbg=lbg, ubg=ubg,
           lbx=np.r_[-np.inf * np.ones(graph.nw + n), -np.inf, -np.inf],
           ubx=np.r_[np.inf * np.ones(graph.nw + n), 0.0, 0.0])
    assert capped.stats()["iter_count"] <= 1


def test_reset_empties_every_cache():
    """`compiled.reset` forgets the families and empties every cache made by
    `function_cache` (one holder), the graphs of `get_graph` among them."""
    cache = function_cache.FunctionCache()
    cache["key"] = "value"
    solve(load_robot("two_tube"), [0.0, 1.0], [-0.05, -0.1])
    assert compiled.get_graph.cache_info().currsize > 0
    compiled.reset()
    assert "key" not in cache
    assert compiled.get_graph.cache_info().currsize == 0
