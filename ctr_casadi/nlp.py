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
is there, and later processes load it from the cache. The library's name hashes the
problem's key (family, variant), the source of the modules that formulate it, the IPOPT
options, the CasADi installation, the model sources, the compiler and its flags.
"""

from __future__ import annotations

import json
import time
import weakref
from pathlib import Path

from . import compiled
from ._casadi import ca


_SOLVERS: weakref.WeakSet = weakref.WeakSet()  # every NlpSolver of this process


class NlpSolver(compiled.Compilable):
    """``nlpsol(name, 'ipopt', nlp, opts)``, called the same way, compiled when hot."""

    def __init__(self, name: str, nlp: dict, opts: dict, *, key, source: str):
        _SOLVERS.add(self)
        self.name, self._opts = name, opts
        self._vm = self._solver = ca.nlpsol(name, "ipopt", nlp, opts)
        text = json.dumps({"key": repr(key), "opts": repr(sorted(opts.items())),
                           "source": compiled.digest(b"".join(
                               Path(f).read_bytes() for f in _files(source))),
                           "casadi": compiled._casadi_identity(),
                           "models": compiled._fingerprint()}, sort_keys=True)
        self.lib_name = compiled.NLP_PREFIX + compiled.digest(text)[:20]
        self._what = f"the {name} problem of {key[0] if isinstance(key, tuple) else key}"
        if compiled.mode() != "never" and not self._load() and compiled.mode() == "always":
            self.compile(wait=True)

    def _library(self) -> Path | None:
        cc = compiled.compiler()
        if cc is None or not compiled.disk_cache():
            return None
        return compiled.cache_dir() / f"{compiled.library_hash(self.lib_name, cc)}.so"

    def _load(self) -> bool:
        so = self._library()
        if so is None or not so.is_file():
            return False
        try:
            self._solver = ca.nlpsol(self.name, "ipopt", str(so), self._opts)
        except RuntimeError:  # a damaged library: compile a new one
            return False
        self.backend = "compiled"
        try:  # last use, for compiled.prune_cache
            compiled._write(so.with_name(f"{self.lib_name}.json"), json.dumps({"what": self._what}))
        except OSError:
            pass
        return True

    def _start(self, wait: bool):
        so, solver = self._library(), self._vm
        if so is None:
            return None

        def generate(c_file: Path):
            cg = ca.CodeGenerator(c_file.name, {"with_header": False})
            cg.add(solver.oracle())  # "nlp": (x, p) -> (f, g), and what IPOPT calls
            for fname in solver.get_function():
                cg.add(solver.get_function(fname))
            cg.generate(str(c_file.parent) + "/")
        return compiled.start_library_compile(so.stem, generate, self._what, wait)

    def _use(self, job) -> bool:
        return self._load()

    def __call__(self, **kwargs) -> dict:
        t = time.perf_counter()
        out = self._solver(**kwargs)
        if self.backend == "vm":
            self._ran_on_vm(time.perf_counter() - t)
        return out

    def stats(self) -> dict:
        return self._solver.stats()


def _files(source) -> tuple:
    return (source,) if isinstance(source, (str, Path)) else tuple(source)


def compile_all() -> int:
    """Compile (and wait for) every IPOPT problem of this process still on the VM, whatever
    ``CTR_CASADI_COMPILE`` says; returns how many are compiled now."""
    return sum(solver.compile(wait=True) for solver in list(_SOLVERS))


def nlp_solver(name: str, nlp: dict, opts: dict, *, key, looped: bool, source: str):
    """IPOPT on ``nlp``: an `NlpSolver` (compiled when hot) for a problem on a family's
    looped functions (``looped``), plain ``nlpsol`` otherwise (an unrolled graph is far too
    large to compile). ``source``: the file (or files) of the modules that formulate the
    problem."""
    if looped:
        return NlpSolver(name, nlp, opts, key=key, source=source)
    return ca.nlpsol(name, "ipopt", nlp, opts)
