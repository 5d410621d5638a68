"""IPOPT problems on the compiled path: inverse kinematics (`ik`), planning's joint problem
(`plan`), the forward solve's feasibility fallback (`solve`) and design's joint problem
(`design`, its stability proxy on the family's node states, `proxy`).

A problem built on a family's looped functions (`compiled.Numeric.symbolic_tip`, with
the RK4 step counts a parameter) depends only on the family and on its own formulation,
not on the resolution: `NlpSolver` solves it on the CasADi VM at first, and compiles its
functions (the NLP, its gradient and constraint Jacobian, as IPOPT calls them) with the
system C compiler into the disk cache once it has run `compiled.compile_after` seconds on
the VM (``CTR_CASADI_COMPILE`` and ``CTR_CASADI_CC`` as for the families; ``always``
compiles at once and waits), with ``CTR_CASADI_NLP_CFLAGS`` (default: -O3 for small
problems, -O1 for large ones, where -O3 takes many times longer, `compiled.cflags`). The
compilation runs in the background (~20 s of gcc for an IK problem, about a minute for a
plan of four waypoints or a design of two targets); solves switch to the library when it
is there, and later processes load it from the cache without building the problem (its
constraint bounds are in the library's metadata; `nlp_problem` takes a builder). The
library's name hashes the problem's key (family, variant), the source of the modules that
formulate it, the IPOPT options, the CasADi installation, the model sources, the compiler
and its flags.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
import weakref
from dataclasses import dataclass, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..description.checks import integer, real
from ..description.errors import InputError
from ..model.lazy_casadi import ca
from .compile_jobs import Compilable, start_library_compile
from .disk_cache import (casadi_identity, digest, library_path, read_verified,
                         source_fingerprint, verified, write_atomic)
from .function_cache import FunctionCache
from .settings import NLP_PREFIX, mode

_SOLVERS: weakref.WeakSet = weakref.WeakSet()  # every NlpSolver of this process
#: The options every problem of the package is solved with: quiet, and a failed solve is a
#: result (its status says so), not an exception.
QUIET = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "error_on_fail": False,
         "show_eval_warnings": False}
HESSIANS = ("exact", "limited-memory")


@dataclass(frozen=True)
class IpoptOptions:
    """IPOPT options a caller sets for a task's problem (IK, planning, design); a field left
    None keeps the task's own default."""

    max_iter: int | None = None
    """Most IPOPT iterations of one solve."""
    tol: float | None = None
    """IPOPT's overall convergence tolerance (``tol``)."""
    constr_viol_tol: float | None = None
    """Largest constraint violation accepted as converged (the BVP residual among them)."""
    hessian_approximation: str | None = None
    """'exact' (second derivatives by AD) or 'limited-memory' (L-BFGS)."""
    print_level: int | None = None
    """IPOPT's output, 0 (none, the default) to 12."""

    def __post_init__(self):
        positive = {"low": 0, "above": True}
        for name, check, bounds in (("max_iter", integer, {"least": 1}),
                                    ("print_level", integer, {"least": 0, "most": 12}),
                                    ("tol", real, positive), ("constr_viol_tol", real, positive)):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check(getattr(self, name), f"ipopt.{name}",
                                                     **bounds))
        if self.hessian_approximation not in (None, *HESSIANS):
            raise InputError("ipopt.hessian_approximation",
                             f"unknown value {self.hessian_approximation!r}; allowed: "
                             f"{', '.join(HESSIANS)}")

    def options(self, defaults: dict) -> dict:
        """The nlpsol options: `QUIET`, a task's ``defaults`` (IPOPT names without the
        ``ipopt.`` prefix), then the fields that are set."""
        out = {**QUIET, **{f"ipopt.{k}": v for k, v in defaults.items()}}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f"ipopt.{f.name}"] = value
        return out

    def key(self, base):
        """A problem cache key: ``base`` for the default options, else with them."""
        return base if self == IpoptOptions() else (base, self)


DEFAULT_IPOPT = IpoptOptions()


class NlpSolver(Compilable):
    """``nlpsol(name, 'ipopt', nlp, opts)``, called the same way, compiled when hot.

    ``build() -> (nlp, extras)`` makes the problem (``extras``: JSON-able values its caller
    needs with it, e.g. the constraint bounds; kept in the compiled library's metadata). A
    process that finds the library compiled loads it with its extras and never builds the
    problem: building it takes the families' VM functions (tens to hundreds of ms each)."""

    def __init__(self, name: str, build, opts: dict, *, key, source: str):
        _SOLVERS.add(self)
        self.name, self._opts, self._build = name, opts, build
        self._vm = self._solver = self._ran = None
        self.extras: dict | None = None
        text = json.dumps({"key": repr(key), "opts": repr(sorted(opts.items())),
                           "source": digest(b"".join(
                               Path(f).read_bytes() for f in _files(source))),
                           "casadi": casadi_identity(),
                           "models": source_fingerprint()}, sort_keys=True)
        self.lib_name = NLP_PREFIX + digest(text)[:20]
        self._what = f"the {name} problem of {key[0] if isinstance(key, tuple) else key}"
        if mode() != "never" and self._load():
            return
        self._on_vm()
        if mode() == "always":
            self.compile(wait=True)

    def _on_vm(self):
        """The problem on the CasADi VM (built now if it is not yet)."""
        if self._vm is None:
            nlp, self.extras = self._build()
            self._vm = ca.nlpsol(self.name, "ipopt", nlp, self._opts)
            if self._solver is None:
                self._solver = self._ran = self._vm
        return self._vm

    def _load(self) -> bool:
        so = library_path(self.lib_name)
        if so is None or not verified(so):  # (a damaged library is removed: compiled anew)
            return False
        used = so.with_name(f"{self.lib_name}.json")
        try:
            record = json.loads(read_verified(used))
        except (OSError, ValueError):
            record = {}
        extras = self.extras if self.extras is not None else record.get("extras")
        if extras is None:  # (its metadata is not there yet: the problem is built)
            return False
        try:
            solver = ca.nlpsol(self.name, "ipopt", str(so), self._opts)
        except RuntimeError:  # a damaged library: compile a new one
            return False
        self._solver, self.extras, self.backend = solver, extras, "compiled"
        if self._ran is None:
            self._ran = solver
        try:  # last use, for disk_cache.prune
            if "extras" in record:
                os.utime(used)
            else:
                write_atomic(used, json.dumps({"what": self._what, "extras": extras}))
        except OSError:
            pass
        return True

    def _start(self, wait: bool):
        so, solver = library_path(self.lib_name), self._on_vm()
        if so is None:
            return None
        # "nlp": (x, p) -> (f, g), and what IPOPT calls
        functions = [solver.oracle(), *map(solver.get_function, solver.get_function())]
        return start_library_compile(so, functions, self._what, wait)

    def _use(self, job) -> bool:
        return self._load()

    def __call__(self, **kwargs) -> dict:
        t = time.perf_counter()
        self._ran = solver = self._solver  # (a compiled one may replace it in _ran_on_vm)
        # CasADi warns on stderr at every call of a problem with more equality constraints
        # than variables (IK with a tip direction for a robot of fewer than 5 actuators: the
        # task's result says what that means); what else it writes there is passed on.
        with contextlib.redirect_stderr(io.StringIO()) as err:
            out = solver(**kwargs)
        if "KeyboardInterruptException" in err.getvalue():  # Ctrl-C: CasADi ends the solve
            raise KeyboardInterrupt  # with a warning, as if it had failed; it was stopped
        sys.stderr.write("".join(line for line in err.getvalue().splitlines(keepends=True)
                                 if "NLP is overconstrained" not in line))
        if solver is self._vm:
            self._ran_on_vm(time.perf_counter() - t)
        return out

    def stats(self) -> dict:
        """The statistics of the last call, from the solver that ran it (not a compiled one
        that replaced it when that call finished)."""
        return self._ran.stats()


def _files(source) -> tuple:
    return (source,) if isinstance(source, (str, Path)) else tuple(source)


def compile_all() -> int:
    """Compile (and wait for) every IPOPT problem of this process still on the VM, whatever
    ``CTR_CASADI_COMPILE`` says; returns how many are compiled now."""
    return sum(solver.compile(wait=True) for solver in list(_SOLVERS))


class Problem(NamedTuple):
    """An IPOPT problem as `nlp_problem` returns it."""

    solver: object
    """`NlpSolver` or a plain ``nlpsol``: ``solver(x0=, p=, lbx=, ubx=, lbg=, ubg=)``."""
    lbg: np.ndarray
    ubg: np.ndarray
    """The constraint bounds (``extras["lbg"]``, ``["ubg"]``; empty where there are none)."""
    extras: dict


_PROBLEMS = FunctionCache()


def check_ipopt(ipopt) -> IpoptOptions:
    """``ipopt`` (None: the defaults) if it is an `IpoptOptions`; else an `InputError`."""
    if ipopt is None:
        return DEFAULT_IPOPT
    if not isinstance(ipopt, IpoptOptions):
        raise InputError("ipopt", f"must be a ctr_casadi.IpoptOptions(max_iter=..., tol=...), "
                                  f"got {ipopt!r}")
    return ipopt


def nlp_problem(name: str, build, defaults: dict, *, key, looped: bool, source,
                ipopt: IpoptOptions | None = None) -> Problem:
    """IPOPT on the problem ``build() -> (nlp, extras)`` makes, memoised per ``(name,
    key, ipopt)``: an `NlpSolver` (compiled when hot; a compiled problem is loaded without
    being built) for a problem on a family's looped functions (``looped``), plain
    ``nlpsol`` otherwise (an unrolled graph is far too large to compile). ``defaults``: the
    task's IPOPT options (names without ``ipopt.``), which ``ipopt`` may override
    (`IpoptOptions.options`). ``source``: the file (or files) of the modules that
    formulate the problem."""
    ipopt = check_ipopt(ipopt)
    key = ipopt.key(key)
    if (name, key) not in _PROBLEMS:
        opts = ipopt.options(defaults)
        if looped:
            solver = NlpSolver(name, build, opts, key=key, source=source)
            extras = solver.extras
        else:
            nlp, extras = build()
            solver = ca.nlpsol(name, "ipopt", nlp, opts)
        _PROBLEMS[name, key] = Problem(solver, *(np.array(extras.get(k, ()), dtype=float)
                                                 for k in ("lbg", "ubg")), extras)
    return _PROBLEMS[name, key]


def problems(name: str) -> list[Problem]:
    """The problems named ``name`` (``"ik"``, ``"plan"``, ``"design"``,
    ``"forward_ipopt"``) this process holds, least recently used first."""
    return [problem for (n, _), problem in _PROBLEMS.items() if n == name]
