"""Property-based tests (issue 7): random valid robots solve or fail cleanly, random invalid
robot files are refused with the field named, and physical invariants hold.

Each new robot structure / transition order / resolution builds a CasADi graph (~0.5-1 s),
so the example counts are small."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from ctr_casadi import ConvergenceError, InputError, Loads, parse_robot
from ctr_casadi.backend import compiled
from ctr_casadi import solve
from robot_text import robot_toml, run_cli

#: CTR_PROPERTY_SCALE=20 multiplies every example count (a longer, offline search).
SCALE = int(os.environ.get("CTR_PROPERTY_SCALE", "1"))
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])
length_m = st.floats(0.05, 0.3)


@pytest.fixture(autouse=True, scope="module")
def _no_compiles():
    """Random robots are new families each, never solved again: nothing to compile (a
    background compile would only take the CPU from the tests). What earlier tests left
    compiling lands first: no family switches from the VM to compiled code mid-module."""
    compiled.wait_for_compilations()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CTR_CASADI_COMPILE", "never")
        yield
curvature = st.floats(0.0, 15.0)


@st.composite
def robots(draw, n=None, straight=False):
    """Tube tables (outermost first) of a valid robot: 1-3 NiTi tubes with nested diameters
    (built from the innermost out), curvature 0-15 /m, lengths 0.05-0.3 m."""
    n = draw(st.integers(1, 3)) if n is None else n
    walls, idia = [], draw(st.floats(0.3e-3, 0.8e-3))
    for _ in range(n):
        od = idia + draw(st.floats(0.15e-3, 0.5e-3))
        walls.append((od, idia))
        idia = od + draw(st.floats(0.05e-3, 0.3e-3))  # clearance to the next outer tube
    tubes = []
    for k, (od, idia) in enumerate(reversed(walls)):
        length = draw(length_m)
        kind = draw(st.sampled_from(["straight-then-curved", "fully curved", "straight"]))
        curved = {"straight-then-curved": draw(st.floats(0.2, 0.8)) * length,
                  "fully curved": length, "straight": 0.0}[kind]
        kappa = 0.0 if straight else draw(curvature)
        if not straight and draw(st.booleans()):
            phi = draw(st.floats(-math.pi, math.pi))
            kappa = [kappa * math.cos(phi), kappa * math.sin(phi)]
        tubes.append(dict(name=f"t{k + 1}", length=length, curved_length=curved, curvature=kappa,
                          outer_diameter=od, inner_diameter=idia,
                          youngs_modulus=draw(st.floats(40e9, 80e9)),
                          poisson_ratio=draw(st.floats(0.25, 0.4))))
    return tubes


@st.composite
def valid_q(draw, lengths):
    """(alpha, beta) with -L_i < beta_i <= 0 and telescoping distal ends d_1 <= .. <= d_n."""
    n = len(lengths)
    alpha = [draw(st.floats(-math.pi, math.pi)) for _ in range(n)]
    ends, low = [], 0.0
    for i in range(n):
        high = min(lengths[i:])
        ends.append(low + draw(st.floats(0.15, 1.0)) * (high - low))
        low = ends[-1]
    beta = [min(0.0, d - L) for d, L in zip(ends, lengths)]
    return alpha, beta


def q_is_valid(lengths, beta) -> bool:
    ends = np.asarray(beta) + np.asarray(lengths)
    return bool(np.all(np.asarray(beta) <= 0) and np.all(ends > 0)
                and np.all(np.diff(ends) >= -1e-12))


def rz(phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --- random valid robots: a solution or a clean error, never anything else ------------------

@settings(max_examples=12 * SCALE, **SETTINGS)
@given(data=st.data())
def test_random_robot_solves_or_fails_cleanly(data, tmp_path, capsys):
    tubes = data.draw(robots())
    robot = parse_robot(robot_toml(tubes))
    lengths = [t["length"] for t in tubes]
    if data.draw(st.booleans()):
        alpha, beta = data.draw(valid_q(lengths))
    else:  # anything in a box around the valid set: often invalid
        alpha = [data.draw(st.floats(-7.0, 7.0)) for _ in tubes]
        beta = [data.draw(st.floats(-1.1 * L, 0.02)) for L in lengths]
    force = data.draw(st.sampled_from([(0.0, 0.0, 0.0), (0.05, 0.0, 0.0), (0.0, -0.2, 0.1)]))
    valid = q_is_valid(lengths, beta)
    try:
        sol = solve(robot, alpha, beta, Loads(tip_force=force))
    except InputError as exc:
        event("invalid q refused")
        assert not valid, f"valid q refused: {exc}"
        assert "beta" in exc.field
    except ConvergenceError as exc:
        event("not converged")
        assert valid and exc.solution is not None and not exc.solution.converged
    else:
        event("solved")
        assert valid and sol.converged
        assert np.all(np.isfinite(sol.p)) and np.all(np.isfinite(sol.R))
        assert sol.s[-1] == pytest.approx(max(np.asarray(beta) + lengths))
        # the same through the command line (the graph is cached: cheap)
        path = tmp_path / "r.toml"
        path.write_text(robot_toml(tubes))
        code, out, err = run_cli(["solve", path, "--alpha=" + ",".join(map(repr, alpha)),
                                  "--beta=" + ",".join(map(repr, beta)),
                                  "--tip-force=" + ",".join(map(repr, force)), "--json"], capsys)
        assert code == 0 and "Traceback" not in err, err
        tip = json.loads(out)["tip"]["position"]
        assert np.allclose(tip, sol.tip_position, atol=1e-12)


# --- random invalid robot files: exit code 2, the field named --------------------------------

def _mutations(tubes, i):
    """(field, value, fields the message must name) making tube i (1-based) invalid."""
    t = tubes[i - 1]
    od, idia, length = t["outer_diameter"], t["inner_diameter"], t["length"]
    bad_numbers = [0.0, -1.0, float("nan"), float("inf"), float("-inf"), "abc", True, [1.0]]
    out = [("length", v, ["length"]) for v in bad_numbers + [None]]
    out += [("curved_length", v, ["curved_length"])
            for v in [-0.01, length * 1.5, float("nan"), "x", [0.1]]]
    out += [("curvature", v, ["curvature"]) for v in
            [float("nan"), float("inf"), "x", [1.0, 2.0, 3.0], [float("nan"), 0.0], True, [1.0]]]
    out += [("outer_diameter", v, ["outer_diameter"]) for v in bad_numbers + [None, idia,
                                                                          0.9 * idia]]
    out += [("inner_diameter", v, ["inner_diameter"])
            for v in [-1e-4, float("nan"), "x", None, od, 1.1 * od]]
    if i > 1:  # too big for the next outer tube
        out.append(("outer_diameter", tubes[i - 2]["inner_diameter"], ["outer_diameter"]))
    if i < len(tubes):  # too small for the next inner tube
        out.append(("inner_diameter", tubes[i]["outer_diameter"], ["inner_diameter"]))
    out += [("youngs_modulus", v, ["youngs_modulus"]) for v in bad_numbers + [None]]
    out += [("poisson_ratio", v, ["poisson_ratio"]) for v in [0.6, -1.0, float("nan"), "x", None]]
    out += [(k, 1.0, [k, "unknown"]) for k in ["lenght", "curvatures", "OD", "youngs"]]
    return out


@settings(max_examples=100 * SCALE, **SETTINGS)
@given(data=st.data())
def test_random_invalid_file_is_refused_naming_the_field(data, tmp_path, capsys):
    tubes = data.draw(robots())
    i = data.draw(st.integers(1, len(tubes)))
    field, value, names = data.draw(st.sampled_from(_mutations(tubes, i)))
    if value is None:
        del tubes[i - 1][field]
    else:
        tubes[i - 1][field] = value
    path = tmp_path / "bad.toml"
    path.write_text(robot_toml(tubes))
    n = len(tubes)
    code, out, err = run_cli(["solve", path, "--alpha=" + ",".join(["0"] * n),
                              "--beta=" + ",".join(["0"] * n)], capsys)
    assert code == 2, (field, value, out, err)
    assert "Traceback" not in out + err
    assert f"tube[{i}]" in err, (field, value, err)
    for name in names:
        assert name in err, (field, value, err)


# --- physical invariants ---------------------------------------------------------------------

@settings(max_examples=8 * SCALE, **SETTINGS)
@given(data=st.data())
def test_zero_load_equals_unloaded(data):
    tubes = data.draw(robots())
    robot = parse_robot(robot_toml(tubes))
    alpha, beta = data.draw(valid_q([t["length"] for t in tubes]))
    zero = Loads(tip_force=(0.0, 0.0, 0.0), tip_moment=(0.0, 0.0, 0.0),
                 distributed_force=(0.0, 0.0, 0.0), distributed_moment=(0.0, 0.0, 0.0),
                 tip_frame=data.draw(st.booleans()))
    # Bit-for-bit equality needs the same numerics for both solves: no background
    # compilation may switch a family from the VM to compiled code between them
    # (`_no_compiles`: none runs in this module).
    try:
        free = solve(robot, alpha, beta)
    except ConvergenceError:
        assume(False)
    loaded = solve(robot, alpha, beta, zero)
    for name in ("s", "p", "R", "n", "m", "u", "theta", "u_z", "twist_base", "twist_tip"):
        assert np.array_equal(getattr(free, name), getattr(loaded, name), equal_nan=True), name
    assert np.allclose(free.n, 0, atol=1e-10) and np.allclose(free.m, 0, atol=1e-10)
    # the single-tube approximation is built on the unloaded multi-tube curvature: unloaded,
    # it is the same shape
    single = solve(robot, alpha, beta, zero, model="single")
    assert np.allclose(single.p, free.p, atol=1e-9)


@settings(max_examples=8 * SCALE, **SETTINGS)
@given(data=st.data())
def test_straight_robot_under_axial_compression_stays_straight(data):
    tubes = data.draw(robots(straight=True))
    robot = parse_robot(robot_toml(tubes))
    lengths = [t["length"] for t in tubes]
    alpha, beta = data.draw(valid_q(lengths))
    L = max(np.asarray(beta) + lengths)
    ei_min = min(sec.bending_stiffness for t in robot.tubes for sec in t.sections)
    critical = math.pi ** 2 * ei_min / (4 * L ** 2)  # a lower bound of the buckling load
    force = data.draw(st.floats(0.01, 0.5)) * critical
    tip_frame = data.draw(st.booleans())
    sol = solve(robot, alpha, beta, Loads(tip_force=(0.0, 0.0, -force), tip_frame=tip_frame))
    assert np.max(np.abs(sol.p[:, :2])) < 1e-9
    assert sol.p[-1, 2] == pytest.approx(L, abs=1e-9)  # inextensible
    assert np.allclose(sol.n[-1], [0.0, 0.0, -force], atol=1e-9)


@settings(max_examples=8 * SCALE, **SETTINGS)
@given(data=st.data())
def test_rotating_every_alpha_rotates_the_shape(data):
    tubes = data.draw(robots())
    robot = parse_robot(robot_toml(tubes))
    alpha, beta = data.draw(valid_q([t["length"] for t in tubes]))
    phi = data.draw(st.floats(-math.pi, math.pi))
    try:
        a = solve(robot, alpha, beta)
        b = solve(robot, np.asarray(alpha) + phi, beta)
    except ConvergenceError:
        assume(False)
    Q = rz(phi)
    assert np.allclose(b.p, a.p @ Q.T, atol=1e-8)
    assert np.allclose(b.R, Q @ a.R @ Q.T, atol=1e-7)  # the Bishop frame starts at I
    assert np.allclose(b.theta, a.theta + phi, atol=1e-7, equal_nan=True)
