"""Fast numerics for the forward solve: looped graphs, compiled to C, cached on disk.

`solve` evaluates a graph through its `Graph.numeric` (``residual``, ``residual_jacobian``,
``guess``, ``nodes``, ``tip``: numpy in, numpy out) via CasADi function buffers (compiled
libraries: through ctypes, without importing casadi), about 1 us
of overhead per call instead of ~80 us for a plain ``Function`` call.

**Families.** For the default condensed shooting (`Shooting(condensed=True)`) the numerics
do not come from the graph's unrolled SX functions but from one *looped* form per
*family* = (event order, model, capacity): one RK4 step function per set of tubes present
(at most ``n`` of them), and blocks of 1, 2, 4, 8, ... of its steps (each built by doubling
the one before); a segment runs the blocks whose bit is set in its step count, which is a
runtime *input*. Every resolution and every robot of the same structure and
event order shares one family, so a batch whose rows change the segment lengths (and hence
the step counts: 140 graph keys, but 4 families, in 200 random rows of ``three_tube``)
builds and compiles a handful of functions instead of one per key. The Jacobian comes from
forward sensitivities (RK4 applied to the variational equations, which is forward-mode AD
of the RK4 recursion). The family is built from a graph's own ingredients (`Graph.source`:
the `Problem`, the segment parameters, the model's right-hand side, `discretisation.rk4`)
and reproduces the graph's numbers to rounding (tests/test_compiled.py). The unrolled SX
graph itself is far too large for a C compiler (~17 MB of C, minutes of gcc).
Other discretisations run the graph's own functions on the VM.

**The disk cache** (``$CTR_CASADI_CACHE``, default ``~/.cache/ctr_casadi``; ``off``
disables it) holds per family ``<family>.json`` (metadata), ``<family>.casadi`` (the
serialized VM functions, written when the family is first made) and, once compiled,
``<family>_<compiler>.so`` (the functions as C from CasADi's ``CodeGenerator``, built with
the system C compiler). The family name hashes the family, the CasADi installation
and the source of the modules that build graphs; the library name adds the compiler, its
flags and the platform. A process that finds them builds no SX graph: it loads the library
(milliseconds) or the serialized functions (tens of ms), and a graph's unrolled SX
functions (used by IK, planning, IPOPT, sensitivities) are built on first use. A new
family is made from a graph of its event order with one interval per segment (~0.1 s).
Files appear atomically (written aside, then renamed), so concurrent processes are safe.
The cache keeps at most ``CTR_CASADI_CACHE_MB`` (default 1000) MB: `prune_cache` removes the
least recently used families when a new one is written.

When to compile (``CTR_CASADI_COMPILE``):

- ``auto`` (default): once a family has spent ``CTR_CASADI_COMPILE_AFTER`` seconds
  (default 0.3) on the VM, compile it in the background; the process keeps solving on the
  VM and switches when the library is ready (~3-5 s of gcc for three tubes). A compilation
  still running at exit finishes and lands in the cache for the next process. One-off
  solves never wait for a compiler.
- ``always``: compile a family as soon as it is made or loaded, and wait.
- ``never``: the VM only (no compiler is run and no library loaded).

``CTR_CASADI_CC`` names the C compiler (default ``$CC``, else ``gcc`` or ``cc`` on the
PATH); when it is not an executable, everything runs on the CasADi VM.
``CTR_CASADI_CFLAGS`` (default ``-O3``: ~10% faster kernels than -O2, the same arithmetic
without -ffast-math or -march); ``CTR_CASADI_NLP_CFLAGS`` for the IPOPT problems (default:
-O3 for small ones, -O1 for large ones, `cflags`). The build cost is reported once per compilation
(one line on stderr) and kept in `BUILD_LOG`.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import sys
import threading
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from . import kernels
from ._casadi import ca
from .discretisation import Shooting, rk4
from .graph import N_LOAD, Graph, ParLayout, _load_dict
from .models import make_model

try:  # hashlib's blake2b itself, without hashlib loading OpenSSL (~3 ms of a short process)
    from _blake2 import blake2b as _blake2b
except ImportError:  # pragma: no cover - another Python implementation
    from hashlib import blake2b as _blake2b

#: One entry per compilation finished in this process (dicts: what, seconds, path, ...).
BUILD_LOG: list[dict] = []
#: A family of capacity ``b`` (bits) runs up to 2**b - 1 RK4 steps per segment, as blocks
#: of 1, 2, 4, ... steps, each on or off (the bits of the step count).
CAPACITIES = (5, 7, 10)
_SOURCES = ("graph.py", "discretisation.py", "models.py", "layout.py", "robot.py", "compiled.py",
            "kernels.py")
_FINGERPRINT: list[str] = []
_CASADI: list[str] = []
#: Cache names of compiled IPOPT problems (`nlp`) begin with this (families: "ctr_" + hash).
NLP_PREFIX = "ctr_nlp_"
#: Generated C of an IPOPT problem below this size compiles with -O3, above it with -O1
#: (`cflags`).
NLP_O3_BYTES = 2_000_000
_FAMILIES: dict = {}
_JOBS: list["_Job"] = []
_WARNED: set = set()
_LOCK = threading.RLock()


# --------------------------------------------------------------------------- settings

def mode() -> str:
    """``CTR_CASADI_COMPILE``: 'auto', 'always' or 'never'."""
    value = os.environ.get("CTR_CASADI_COMPILE", "auto").strip().lower()
    aliases = {"1": "always", "yes": "always", "true": "always", "0": "never", "no": "never",
               "false": "never", "off": "never", "": "auto"}
    value = aliases.get(value, value)
    return value if value in ("auto", "always", "never") else "auto"


def compile_after() -> float:
    try:
        return float(os.environ.get("CTR_CASADI_COMPILE_AFTER", "0.3"))
    except ValueError:
        return 0.3


def cflags(nlp: bool = False, c_bytes: int | None = None) -> list[str]:
    """The C compiler's flags: ``CTR_CASADI_CFLAGS`` (default ``-O3``) for the families,
    ``CTR_CASADI_NLP_CFLAGS`` for the IPOPT problems (`nlp`). Their default depends on the
    size of the generated C (``c_bytes``; without it, the rule itself, for the library's
    hash): ``-O3`` below `NLP_O3_BYTES`, ``-O1`` above, where -O3 takes many times longer
    (an IK problem: 1.4 MB of C, ~20 s of gcc -O3; a two-target design: 9.7 MB, over ten
    minutes with -O3, under one with -O1)."""
    if not nlp:
        return shlex.split(os.environ.get("CTR_CASADI_CFLAGS", "-O3"))
    if "CTR_CASADI_NLP_CFLAGS" in os.environ:
        return shlex.split(os.environ["CTR_CASADI_NLP_CFLAGS"])
    if c_bytes is None:
        return [f"-O3 below {NLP_O3_BYTES} bytes of C, else -O1"]
    return ["-O3" if c_bytes < NLP_O3_BYTES else "-O1"]


def compiler() -> str | None:
    """The C compiler's path, or None (then everything runs on the CasADi VM)."""
    name = os.environ.get("CTR_CASADI_CC") or os.environ.get("CC")
    if name:
        return shutil.which(name)
    return shutil.which("gcc") or shutil.which("cc")


def cache_dir() -> Path:
    env = os.environ.get("CTR_CASADI_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ctr_casadi"


def digest(data: str | bytes) -> str:
    """The hex digest (BLAKE2b, 256 bits) naming cache entries."""
    return _blake2b(data.encode() if isinstance(data, str) else data, digest_size=32).hexdigest()


def _fingerprint() -> str:
    if not _FINGERPRINT:
        h = _blake2b(digest_size=32)
        here = Path(__file__).parent
        for name in _SOURCES:
            h.update((here / name).read_bytes())
        _FINGERPRINT.append(h.hexdigest())
    return _FINGERPRINT[0]


def _casadi_identity() -> str:
    """The installed CasADi (its extension module's path, size and time), found without
    importing it: a process that only loads compiled libraries never imports casadi."""
    if not _CASADI:
        import importlib.util
        origin = Path(importlib.util.find_spec("casadi").origin).parent / "_casadi.so"
        try:
            st = origin.stat()
            _CASADI.append(f"{origin}:{st.st_size}:{st.st_mtime_ns}")
        except OSError:  # another layout of the package: its version (imports it)
            _CASADI.append(ca.__version__)
    return _CASADI[0]


def family_of(layout, model_name: str, method, intervals) -> tuple | None:
    """The family ``(layout, model, capacity)`` of a graph key, or None when the key has no
    looped form (not condensed shooting, or more steps per segment than the capacity)."""
    if not (isinstance(method, Shooting) and method.condensed):
        return None
    steps = max(intervals) * method.substeps
    for bits in CAPACITIES:
        if steps < 2 ** bits:
            return (layout, model_name, bits)
    return None


def family_hash(family: tuple) -> str:
    """The name of a family (its functions, metadata and serialized VM form in the cache)."""
    text = json.dumps({"family": repr(family), "casadi": _casadi_identity(),
                       "source": _fingerprint()}, sort_keys=True)
    return "ctr_" + digest(text)[:24]


def library_hash(name: str, cc: str) -> str:
    """The name of a family's compiled library: the family, the compiler and its flags."""
    text = json.dumps({"family": name, "cc": cc, "cflags": cflags(name.startswith(NLP_PREFIX)),
                       "platform": sys.platform,
                       "machine": os.uname().machine}, sort_keys=True)
    return f"{name}_{digest(text)[:12]}"


def cache_limit() -> int:
    """Bytes the disk cache may hold (``CTR_CASADI_CACHE_MB``, default 1000): beyond it the
    least recently used families are removed."""
    try:
        return int(float(os.environ.get("CTR_CASADI_CACHE_MB", "1000")) * 2 ** 20)
    except ValueError:
        return 1000 * 2 ** 20


def prune_cache(limit: int | None = None) -> int:
    """Remove the least recently used families (metadata, VM form and libraries) until the
    cache holds at most ``limit`` bytes (default `cache_limit`), never one in use by this
    process, and compile leftovers older than an hour. Returns the families removed."""
    d = cache_dir()
    if not disk_cache() or not d.is_dir():
        return 0
    limit = cache_limit() if limit is None else limit
    now = time.time()
    for tmp in d.glob("tmp-ctr_*"):
        try:
            if now - tmp.stat().st_mtime > 3600:
                shutil.rmtree(tmp, ignore_errors=True)
        except OSError:
            pass
    groups: dict = {}
    for path in d.glob("ctr_*"):
        try:
            st = path.stat()
        except OSError:
            continue
        g = groups.setdefault(path.name[:28], {"files": [], "bytes": 0, "used": 0.0})
        g["files"].append(path)
        g["bytes"] += st.st_size
        if path.suffix == ".json":
            g["used"] = st.st_mtime  # touched whenever the family is loaded
    total = sum(g["bytes"] for g in groups.values())
    in_use = {f.name for f in _FAMILIES.values()}
    removed = 0
    for name, g in sorted(groups.items(), key=lambda item: item[1]["used"]):
        if total <= limit:
            break
        if name in in_use:
            continue
        for path in g["files"]:
            try:
                path.unlink()
            except OSError:
                pass
        total -= g["bytes"]
        removed += 1
    return removed


def disk_cache() -> bool:
    """False when ``CTR_CASADI_CACHE`` is 'off' (nothing is read from or written to disk)."""
    return os.environ.get("CTR_CASADI_CACHE", "").strip().lower() not in ("off", "none", "0")


def _say(text: str):
    print(f"ctr_casadi: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- evaluation

def _copy_inputs(name: str, buffers: list, args):
    """Copy the arguments of a call into its persistent input buffers."""
    for i, (dst, a) in enumerate(zip(buffers, args)):
        if isinstance(a, float) and dst.size == 1:
            dst[0] = a
            continue
        if getattr(a, "size", -1) != dst.size:  # a list, or the wrong size
            a = np.ravel(a)
            if a.size != dst.size:
                raise ValueError(f"{name}: input {i} has {a.size} values, needs {dst.size}")
        try:
            dst[:] = a
        except ValueError:  # a column (n, 1)
            dst[:] = np.ravel(a)


def _outputs(buffers: list, shapes: list) -> list:
    """Copies of a call's output buffers: vectors flat, matrices (rows, columns)."""
    return [o.copy() if c == 1 else o.copy().reshape((c, r)).T
            for o, (r, c) in zip(buffers, shapes)]


class _Evaluator:
    """Fast numpy evaluation of a Function with dense outputs (through FunctionBuffer)."""

    def __init__(self, f: ca.Function):
        f = self.dense(f)
        self.f = f
        self.sizes_in = [f.nnz_in(i) for i in range(f.n_in())]
        self.shapes = [(f.size1_out(i), f.size2_out(i)) for i in range(f.n_out())]
        self.names = f.name_out()
        self._local = threading.local()

    @staticmethod
    def dense(f: ca.Function) -> ca.Function:
        """``f`` with every output densified (an MX wrapper if needed)."""
        if all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
            return f
        args = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        outs = f.call(args)
        return ca.Function(f.name(), args, [ca.densify(o) for o in outs], f.name_in(),
                           f.name_out())

    def _bind(self, loc):
        """This thread's buffer, bound once to persistent numpy arrays (binding costs ~4 us
        per argument, copying into bound arrays ~0.3 us)."""
        buf, trigger = self.f.buffer()
        ins = [np.empty(size) for size in self.sizes_in]
        outs = [np.empty(r * c) for r, c in self.shapes]
        for i, a in enumerate(ins):
            buf.set_arg(i, memoryview(a))
        for i, o in enumerate(outs):
            buf.set_res(i, memoryview(o))
        loc.bound = (ins, outs, trigger, buf)
        return loc.bound

    def __call__(self, *args):
        bound = getattr(self._local, "bound", None)
        ins, outs, trigger, buf = bound if bound is not None else self._bind(self._local)
        _copy_inputs(self.f.name(), ins, args)
        trigger()
        if buf.ret():
            raise RuntimeError(f"evaluation of {self.f.name()} failed")
        return _outputs(outs, self.shapes)


class _LibraryFunction:
    """One function of a compiled family library, called through ctypes on persistent numpy
    buffers (the generated C API: ``f(arg, res, iw, w, mem)``, ``f_work``, ``f_sparsity_*``):
    what `_Evaluator` does for a CasADi ``Function``, without importing casadi."""

    def __init__(self, lib, name: str):
        import ctypes
        self.name, self._lib = name, lib
        ptr = ctypes.POINTER
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ptr(ptr(ctypes.c_double)), ptr(ptr(ctypes.c_double)),
                             ptr(ctypes.c_longlong), ptr(ctypes.c_double), ctypes.c_int]
        for suffix in ("_n_in", "_n_out"):
            getattr(lib, name + suffix).restype = ctypes.c_longlong
        for suffix in ("_sparsity_in", "_sparsity_out"):
            f = getattr(lib, name + suffix)
            f.restype, f.argtypes = ptr(ctypes.c_longlong), [ctypes.c_longlong]
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, name + "_work")(*[ctypes.byref(v) for v in sizes])
        n_arg, n_res, n_iw, n_w = (v.value for v in sizes)

        def shape(sp):  # CasADi's compressed column format; [nrow, ncol, 1]: dense
            nrow, ncol = sp[0], sp[1]
            if sp[2] != 1 and sp[2 + ncol] != nrow * ncol:
                raise ValueError(f"{name}: sparse arguments are not supported")
            return nrow, ncol
        shapes_in = [shape(getattr(lib, name + "_sparsity_in")(i))
                     for i in range(getattr(lib, name + "_n_in")())]
        self.shapes = [shape(getattr(lib, name + "_sparsity_out")(i))
                       for i in range(getattr(lib, name + "_n_out")())]
        self._ins = [np.empty(r * c) for r, c in shapes_in]
        self._outs = [np.empty(r * c) for r, c in self.shapes]
        as_ptr = lambda a: a.ctypes.data_as(ptr(ctypes.c_double))  # noqa: E731
        self._arg = (ptr(ctypes.c_double) * max(n_arg, 1))(*map(as_ptr, self._ins))
        self._res = (ptr(ctypes.c_double) * max(n_res, 1))(*map(as_ptr, self._outs))
        self._iw = (ctypes.c_longlong * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        getattr(lib, name + "_incref")()
        self._mem = getattr(lib, name + "_checkout")()
        self._lock = threading.Lock()  # one set of buffers: one call at a time

    def __call__(self, *args):
        with self._lock:
            _copy_inputs(self.name, self._ins, args)
            if self._fn(self._arg, self._res, self._iw, self._w, self._mem):
                raise RuntimeError(f"evaluation of {self.name} failed")
            return _outputs(self._outs, self.shapes)


class _Library(dict):
    """The functions ``names`` (key: C name) of a compiled family library, each set up for
    ctypes on first use (~0.3 ms each; a batch uses two or three of a family's seven)."""

    def __init__(self, so: Path, names: dict):
        import ctypes
        super().__init__()
        self._lib, self._names = ctypes.CDLL(str(so)), dict(names)
        if getattr(self._lib, f"{so.stem}_casadi_int_size")() != ctypes.sizeof(ctypes.c_longlong):
            raise OSError(f"{so}: casadi_int is not a C long long")
        for cname in self._names.values():  # every function is there (or the library is damaged)
            getattr(self._lib, cname)

    def __missing__(self, key):
        self[key] = _LibraryFunction(self._lib, self._names[key])
        return self[key]


class Compilable:
    """What a family and an IPOPT problem (`nlp.NlpSolver`) share: they run on the VM until a
    library of theirs is in the disk cache, and compile one when hot. Subclasses give
    ``_load()`` (use a cached library: bool), ``_start(wait)`` (start compiling: a `_Job` or
    None) and ``_use(job)`` (switch to a finished job's library: bool)."""

    backend = "vm"
    compile_failed = False
    _job: "_Job | None" = None
    _vm_seconds = 0.0
    _next_try = 0.0  # when a VM call may next try to compile (or find a library)

    def compile(self, wait: bool = True) -> bool:
        """Compile now (``wait=False``: in the background). True when the compiled functions
        are in use (without waiting: or being compiled)."""
        with _LOCK:
            if self.backend == "compiled":
                return True
            if self._job is None:
                if self._load():
                    return True
                if self.compile_failed:
                    return False
                self._job = self._start(wait)
                if self._job is None:
                    self.compile_failed = True
                    return False
            if wait:
                self._job.wait()
            self._poll()
            return self.backend == "compiled" or self._job is not None

    def _poll(self):
        job = self._job
        if job is not None and job.done():
            self._job = None
            try:
                used = job.ok() and self._use(job)
            except (OSError, AttributeError, ValueError, RuntimeError):  # a damaged library
                used = False
            if not used:
                self.compile_failed = True

    def _ran_on_vm(self, seconds: float):
        """Account a VM evaluation; compile in the background once `compile_after` seconds
        have run on the VM (``auto``), one compiler at a time."""
        self._vm_seconds += seconds
        if self._job is not None:
            self._poll()
        elif (self._vm_seconds >= compile_after() and mode() == "auto"
              and time.monotonic() >= self._next_try and not compiler_busy()):
            self._next_try = time.monotonic() + 1.0  # (another process may be compiling it)
            self.compile(wait=False)


class Family(Compilable):
    """The looped numerics of one family, on the VM or compiled; shared by its graph keys."""

    def __init__(self, family: tuple, name: str, functions: dict, meta: dict, *,
                 backend: str, path: Path | None = None):
        self.family, self.name, self.meta = family, name, meta
        self.backend, self.path = backend, path
        # ``functions``: CasADi Functions on the VM (kept to generate C from), or a compiled
        # `_Library`.
        self._vm_functions = functions if backend == "vm" else None
        self._fn = functions if backend == "compiled" else \
            {k: _Evaluator(f) for k, f in functions.items()}

    def call(self, name: str, *args):
        if self.backend == "compiled":
            return self._fn[name](*args)
        t = time.perf_counter()
        out = self._fn[name](*args)
        self._ran_on_vm(time.perf_counter() - t)
        return out

    def _use(self, job) -> bool:
        self._fn = _Library(job.so, job.names)
        self.backend, self.path = "compiled", job.so
        return True

    def _start(self, wait: bool):
        return _start_compile(self, wait)

    def symbolic(self, name: str) -> ca.Function:
        """A family function on the VM (differentiable), also for a compiled family."""
        with _LOCK:
            if self._vm_functions is None:
                de = ca.StringDeserializer(_paths(self.name)["vm"].read_text())
                self._vm_functions = {key: de.unpack() for key in sorted(self.meta["functions"])}
            return self._vm_functions[name]

    def _load(self) -> bool:
        """Use this compiler's library of the family if it is in the cache already (another
        process may have compiled it)."""
        cc = compiler()
        if cc is None or not disk_cache():
            return False
        so = cache_dir() / f"{library_hash(self.name, cc)}.so"
        if not so.is_file():
            return False
        try:
            self._fn = _Library(so, self.meta["functions"])
        except Exception:  # noqa: BLE001 - a damaged library: compile a new one
            return False
        self.backend, self.path = "compiled", so
        return True


class Numeric:
    """The numeric functions `solve` evaluates for one graph key: its family's functions
    with this key's step counts."""

    def __init__(self, family: Family, intervals, substeps: int):
        self.family = family
        meta = family.meta
        self.nx, self.n = meta["nx"], meta["n"]
        steps = [c * substeps for c in intervals]
        self.steps = np.array(steps, dtype=float)
        index, present = [0], [meta["presence"][0]]
        col = 1
        for k, st in enumerate(steps):
            for bit in range(family.family[2]):  # the blocks of 2**bit steps, those that run
                if st >> bit & 1:
                    index += list(range(col, col + 2 ** bit))
                col += 2 ** bit
            present += [meta["presence"][k]] * st
        self.node_index = np.array(index)
        self.present = np.array(present, dtype=float).T
        last = np.cumsum(steps)
        self.tube_end_nodes = tuple(int(last[k]) for k in meta["tube_end_segments"])

    @property
    def backend(self) -> str:
        return self.family.backend

    def residual(self, w, par):
        return self.family.call("residual", w, par, self.steps)[0]

    def residual_jacobian(self, w, par):
        return tuple(self.family.call("residual_jacobian", w, par, self.steps))

    def guess(self, z, par):
        return self.family.call("guess", z, par)[0]

    def quasi_newton(self, w, inv, par, tol):
        """The family's compiled quasi-Newton kernel (`kernels.quasi_newton_kernel`):
        ``(w, inv, max |g| (inf if not finite), iterations, tip position, tip rotation)``."""
        w, inv, g, its, tip = self.family.call("quasi_newton", w, inv.ravel(order="F"), par,
                                               self.steps, tol)
        gmax = float(np.abs(g).max())  # NaN propagates: reported as inf
        return w, inv, gmax if gmax <= np.inf else np.inf, int(its[0]), tip[:3], tip[3:].reshape(3, 3).T

    def nodes(self, w, par) -> dict:
        m = self.family.call("nodes", w, par, self.steps)[0][:, self.node_index]
        nx, n = self.nx, self.n
        return {"s": m[:1], "x": m[1:1 + nx], "u": m[1 + nx:4 + nx],
                "theta": m[4 + nx:4 + nx + n], "u_z": m[4 + nx + n:4 + nx + 2 * n],
                "present": self.present}

    def tip(self, w, par):
        """Tip position and frame: the rod part of the last node (as `Graph.tip`)."""
        x = self.nodes(w, par)["x"][:, -1]
        off = self.nx - 18  # p, R (column-major), n, m close every model's state
        return x[off:off + 3].copy(), x[off + 3:off + 12].reshape(3, 3).T.copy()

    def compile(self, wait: bool = True) -> bool:
        return self.family.compile(wait)

    #: The IPOPT problems of a family are built on MX (its looped functions).
    looped = True

    @property
    def nlp_key(self) -> str:
        """What an IPOPT problem built on `symbolic_tip` depends on (with its step counts
        as a parameter): the family, whatever the resolution."""
        return self.family.name

    def symbolic_tip(self, w, par, steps):
        """``(g, p(L), R(L))`` as expressions of the family's looped functions, the RK4 step
        counts per segment ``steps`` a symbol (pass `steps` when solving): an IPOPT problem
        built on them serves every resolution of the family (and is compiled once, `nlp`)."""
        g, tip = self.family.symbolic("residual_tip")(w, par, steps)
        return g, tip[:3], ca.reshape(tip[3:12], 3, 3)

    def symbolic_order(self, par):
        """Margins of the event order (all >= 0 while ``q`` keeps this layout)."""
        return self.family.symbolic("order")(par)


class GraphNumeric:
    """A graph's own Functions through function buffers (keys without a family)."""

    backend = "vm"

    def __init__(self, graph: Graph):
        self._graph = graph
        self._fn = {name: _Evaluator(getattr(graph, name))
                    for name in ("residual", "guess", "nodes", "tip")}
        # Small Newton systems: a dense numpy Jacobian; large sparse ones keep the DM.
        self._jac = _Evaluator(graph.residual_jacobian) if graph.nw <= 300 else None

    def residual(self, w, par):
        return self._fn["residual"](w, par)[0]

    def residual_jacobian(self, w, par):
        if self._jac is None:
            return tuple(self._graph.residual_jacobian(w, par))
        return tuple(self._jac(w, par))

    def guess(self, z, par):
        return self._fn["guess"](z, par)[0]

    def nodes(self, w, par) -> dict:
        return dict(zip(self._fn["nodes"].names, self._fn["nodes"](w, par)))

    def tip(self, w, par):
        return tuple(self._fn["tip"](w, par))

    def compile(self, wait: bool = True) -> bool:
        return False

    looped = False
    steps = np.zeros(0)  # no step-count parameter: the graph's own (unrolled) functions

    @property
    def nlp_key(self):
        return self._graph.key

    def symbolic_tip(self, w, par, steps):
        return (self._graph.residual(w, par), *self._graph.tip(w, par))

    def symbolic_order(self, par):
        return self._graph.order(par)


# --------------------------------------------------------------------------- lazy SX graph

class _Builder:
    """Builds the SX graph of a key once, on demand."""

    def __init__(self, build, args):
        self._build, self._args, self._graph = build, args, None
        self._lock = threading.Lock()

    def graph(self) -> Graph:
        with self._lock:
            if self._graph is None:
                self._graph = self._build(*self._args)
            return self._graph


class LazyFunction:
    """Stands in for one of a graph's `casadi.Function`s (or a tuple of them) until it is
    needed: the SX graph is built on first use (a call, an index, an iteration, any
    attribute)."""

    def __init__(self, builder: _Builder, name: str):
        self._builder, self._name = builder, name

    def function(self):
        return getattr(self._builder.graph(), self._name)

    def __call__(self, *args, **kwargs):
        return self.function()(*args, **kwargs)

    def __getattr__(self, attr):
        if attr.startswith("_"):
            raise AttributeError(attr)
        return getattr(self.function(), attr)

    def __iter__(self):
        return iter(self.function())

    def __len__(self):
        return len(self.function())

    def __getitem__(self, item):
        return self.function()[item]

    def __repr__(self):
        return f"LazyFunction({self._name!r})"


# --------------------------------------------------------------------------- get_graph

def cached_graph(layout, model_name: str, method, intervals, build) -> Graph:
    """The `Graph` of a key with its `Graph.numeric` (called by `graph.get_graph`).

    The graph's own (unrolled SX) Functions are `LazyFunction`s, built on first use (IK,
    planning, IPOPT, sensitivities); the Newton loop runs on the family. A family comes from
    this process, from the disk cache (compiled, or serialized for the VM), or is made
    from a graph of the same event order with one interval per segment (cheap to build:
    the family does not depend on the resolution) and saved to the disk cache."""
    intervals = tuple(intervals)
    fam = family_of(layout, model_name, method, intervals)
    if fam is None:
        graph = build(layout, model_name, method, intervals)
        return replace(graph, numeric=GraphNumeric(graph))
    with _LOCK:
        family = _FAMILIES.get(fam) or _load_family(fam)
        if family is None:
            family = _new_family(fam, build(layout, model_name, method, (1,) * len(intervals)))
        _FAMILIES[fam] = family
    num = Numeric(family, intervals, method.substeps)
    n = layout.n
    model = make_model(model_name, n)
    values = {"layout": layout, "model": model, "method": method,
              "par": ParLayout(n, sum(layout.structure), layout.n_point), "nw": model.nz,
              "nz": model.nz, "tube_end_nodes": num.tube_end_nodes, "intervals": intervals,
              "source": None, "numeric": num}
    builder = _Builder(build, (layout, model_name, method, intervals))
    for f in fields(Graph):
        if f.name not in values:
            values[f.name] = LazyFunction(builder, f.name)
    graph = Graph(**values)
    if mode() == "always" and family.backend == "vm":
        family.compile(wait=True)
    return graph


def _paths(name: str) -> dict[str, Path]:
    d = cache_dir()
    return {"meta": d / f"{name}.json", "vm": d / f"{name}.casadi"}


def _write(path: Path, data: bytes | str):
    """Write atomically (a reader sees the old file, nothing, or the whole new file)."""
    part = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    if isinstance(data, str):
        part.write_text(data)
    else:
        part.write_bytes(data)
    os.replace(part, path)


def _new_family(fam: tuple, graph: Graph) -> Family:
    """A family made from a freshly built graph: on the VM, saved to the disk cache."""
    name = family_hash(fam)
    functions, meta = family_functions(graph, name, fam[2])
    meta["functions"] = {k: f.name() for k, f in functions.items()}
    if mode() == "always" and compiler() is None and "cc" not in _WARNED:
        _WARNED.add("cc")
        _say("no C compiler found (CTR_CASADI_CC, CC, gcc, cc): using the CasADi VM")
    if disk_cache():
        try:
            paths = _paths(name)
            paths["meta"].parent.mkdir(parents=True, exist_ok=True)
            ser = ca.StringSerializer()
            for key in sorted(functions):
                ser.pack(functions[key])
            _write(paths["vm"], ser.encode())
            _write(paths["meta"], json.dumps(meta, indent=1))
        except OSError as exc:
            _warn_cache(exc)
    family = Family(fam, name, functions, meta, backend="vm")
    _FAMILIES[fam] = family  # in use: never pruned by this process
    prune_cache()
    return family


def _warn_cache(exc):
    if "cache" not in _WARNED:
        _WARNED.add("cache")
        _say(f"cannot write the cache {cache_dir()} ({exc}); going on without it")


def _load_family(fam: tuple) -> Family | None:
    """The family from the disk cache: its compiled library when there is one for this
    compiler, else its serialized VM functions; None when neither is there."""
    if not disk_cache():
        return None
    name = family_hash(fam)
    paths = _paths(name)
    try:
        meta = json.loads(paths["meta"].read_text())
        if meta.get("family") != repr(fam):
            return None
        os.utime(paths["meta"])  # last use, for prune_cache
    except (OSError, ValueError):
        return None
    so = None
    if mode() != "never":
        cc = compiler()
        if cc is not None:
            so = cache_dir() / f"{library_hash(name, cc)}.so"
        else:  # no compiler now: a library compiled earlier (by any compiler) still works
            found = sorted(cache_dir().glob(f"{name}_*.so"), key=lambda p: p.stat().st_mtime)
            so = found[-1] if found else None
    if so is not None and so.is_file():
        try:
            return Family(fam, name, _Library(so, meta["functions"]), meta,
                          backend="compiled", path=so)
        except Exception:  # noqa: BLE001 - a damaged library: fall back to the VM form
            pass
    try:
        de = ca.StringDeserializer(paths["vm"].read_text())
        functions = {key: de.unpack() for key in sorted(meta["functions"])}
        return Family(fam, name, functions, meta, backend="vm")
    except Exception:  # noqa: BLE001 - a damaged or foreign entry: rebuild it
        return None


def reset():
    """Forget the families of this process (the disk cache stays); clears `get_graph`'s cache."""
    from .graph import get_graph
    with _LOCK:
        _FAMILIES.clear()
    get_graph.cache_clear()


# --------------------------------------------------------------------------- compilation

def _run_compiler(argv: list[str], *, wait: bool, then: str = "",
                  log: Path | None = None) -> subprocess.Popen:
    """Run the C compiler (its output to ``log``), then the shell command ``then`` if it
    succeeded. Every compiler invocation goes through here (the tests spy on it)."""
    import subprocess  # imported here: a run that compiles nothing does not pay for it
    cmd = shlex.join(argv) + (f" >{shlex.quote(str(log))} 2>&1" if log else "") + \
        (f" && {then}" if then else "")
    proc = subprocess.Popen(["sh", "-c", cmd], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    if wait:
        proc.wait()
    return proc


class _Job:
    def __init__(self, proc, so: Path, names: dict, started: float, info: dict, tmp: Path):
        self.proc, self.so, self.names, self.started, self.info, self.tmp = \
            proc, so, names, started, info, tmp
        self._result = None
        _JOBS.append(self)

    def done(self) -> bool:
        return self.proc.poll() is not None

    def wait(self, timeout=None):
        self.proc.wait(timeout)

    def ok(self) -> bool:
        if self._result is None:
            self._result = self.proc.returncode == 0 and self.so.is_file()
            seconds = time.perf_counter() - self.started
            if self._result:
                entry = {**self.info, "seconds": seconds, "path": str(self.so)}
                BUILD_LOG.append(entry)
                _say(f"compiled {entry['what']} in {seconds:.1f} s (code generation "
                     f"{entry['codegen_seconds']:.2f} s, {entry['cc']} "
                     f"{' '.join(entry['cflags'])}); cached as {self.so}")
            else:
                try:
                    err = (self.tmp / "cc.log").read_text(errors="replace").strip()[:300]
                except OSError:
                    err = f"exit status {self.proc.returncode}"
                _say(f"compiling {self.info['what']} failed ({err}); using the CasADi VM")
            shutil.rmtree(self.tmp, ignore_errors=True)
        return self._result


def compiler_busy() -> bool:
    """A compilation started by this process is running (one compiler at a time)."""
    return any(not job.done() for job in _JOBS)


def wait_for_compilations(timeout: float | None = None):
    """Wait for the background compilations started by this process, and use them."""
    for job in list(_JOBS):
        job.wait(timeout)
    for family in list(_FAMILIES.values()):
        family._poll()


def _compiling_elsewhere(d: Path, lib: str, minutes: float = 10.0) -> bool:
    """Another compilation of ``lib`` started less than ``minutes`` ago (its temporary
    directory is removed when it succeeds; a failed one is not retried before then)."""
    now = time.time()
    try:
        return any(now - tmp.stat().st_mtime < 60 * minutes for tmp in d.glob(f"tmp-{lib}-*"))
    except OSError:
        return False


def start_library_compile(lib: str, generate, what: str, wait: bool,
                          names: dict | None = None) -> _Job | None:
    """Write C with ``generate(c_file)`` into a temporary directory of the cache and compile
    it to ``<cache>/<lib>.so`` (in the background unless ``wait``): the one compilation path
    of the families and of the IPOPT problems (`nlp`). None when there is no compiler or
    cache, or when another process is compiling ``lib``."""
    cc = compiler()
    d = cache_dir()
    if cc is None or not disk_cache() or _compiling_elsewhere(d, lib):
        return None
    import tempfile
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"tmp-{lib}-", dir=d))
    except OSError as exc:
        _warn_cache(exc)
        return None
    t0 = time.perf_counter()
    c_file = tmp / f"{lib}.c"
    generate(c_file)
    codegen = time.perf_counter() - t0
    so, tmp_so = d / f"{lib}.so", tmp / f"{lib}.so"
    flags = cflags(lib.startswith(NLP_PREFIX), c_file.stat().st_size)
    argv = [cc, *flags, "-shared", "-fPIC", "-o", str(tmp_so), str(c_file), "-lm"]
    # On success the library is moved into place and the temporary directory removed (also
    # when this process has exited by then); on failure it keeps the C file and cc.log.
    then = (f"mv -f {shlex.quote(str(tmp_so))} {shlex.quote(str(so))} && "
            f"rm -rf {shlex.quote(str(tmp))}")
    info = {"what": what, "codegen_seconds": codegen, "cc": cc, "cflags": flags}
    return _Job(_run_compiler(argv, wait=wait, then=then, log=tmp / "cc.log"), so, names or {},
                t0, info, tmp)


def _start_compile(family: Family, wait: bool) -> _Job | None:
    cc = compiler()
    if cc is None or not disk_cache():
        return None
    if not _paths(family.name)["meta"].is_file():  # the cache was cleared meanwhile
        try:
            _paths(family.name)["meta"].parent.mkdir(parents=True, exist_ok=True)
            _write(_paths(family.name)["meta"], json.dumps(family.meta, indent=1))
        except OSError as exc:
            _warn_cache(exc)
            return None

    def generate(c_file: Path):
        cg = ca.CodeGenerator(c_file.name, {"with_header": False})
        for f in family._vm_functions.values():
            cg.add(f)
        cg.generate(str(c_file.parent) + os.sep)
    meta = family.meta
    what = (f"{meta['model']} model, {meta['n']} tubes, {len(meta['presence'])} segments "
            f"(family {family.name})")
    return start_library_compile(library_hash(family.name, cc), generate, what, wait,
                                 dict(meta["functions"]))


def compile_cache(wait: bool = True, names=None) -> int:
    """Compile every family in the disk cache (or those of ``names``) that has no library for
    this compiler yet, one after the other (e.g. after a run that made them; ``wait=False``
    starts only the first). Returns the number of compilations started."""
    cc = compiler()
    if cc is None or not disk_cache():
        return 0
    started = 0
    for meta_path in sorted(cache_dir().glob("ctr_*.json")):
        name = meta_path.stem
        if name.startswith(NLP_PREFIX) or (names is not None and name not in names) or \
                (cache_dir() / f"{library_hash(name, cc)}.so").is_file():
            continue
        try:
            meta = json.loads(meta_path.read_text())
            de = ca.StringDeserializer(_paths(name)["vm"].read_text())
            functions = {key: de.unpack() for key in sorted(meta["functions"])}
            family = Family((None, meta["model"], meta["bits"]), name, functions, meta,
                            backend="vm")
        except Exception:  # noqa: BLE001 - not a family of this version: leave it
            continue
        job = _start_compile(family, wait)
        if job is not None:
            started += 1
            if wait:
                job.ok()
            else:
                break
    return started


def compile_in_background() -> int:
    """Start one detached process that compiles, one after the other, the families this
    process ran on the CasADi VM without compiling them (``auto`` mode), so that the next
    process finds them compiled: a short run never reaches `compile_after` seconds of VM
    time. The `ctr` command calls it when it exits. Returns the number of families."""
    if mode() != "auto" or compiler() is None or not disk_cache():
        return 0
    names = [f.name for f in _FAMILIES.values() if f.backend == "vm" and f._job is None
             and not f.compile_failed and f._vm_seconds > 0]
    if names:
        import subprocess
        subprocess.Popen([sys.executable, "-m", __name__, *names], start_new_session=True,
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    return len(names)


def compile_graph(graph: Graph, wait: bool = True) -> bool:
    """Compile ``graph``'s family now, whatever ``CTR_CASADI_COMPILE`` says. True when the
    compiled functions are in use (``wait=False``: or being compiled)."""
    num = graph.numeric
    return bool(num is not None and num.compile(wait))


# --------------------------------------------------------------------------- looped form

def family_functions(graph: Graph, prefix: str, bits: int) -> tuple[dict, dict]:
    """The looped numerics of ``graph``'s family and their metadata.

    Functions (``steps``: RK4 steps per segment, integers as floats):
    ``residual(w, par, steps) -> g``, ``residual_jacobian(w, par, steps) -> (g, jac_g_w)``,
    ``guess(z, par) -> w`` and ``nodes(w, par, steps) -> rows [s; x; u; theta; u_z]`` of
    every node slot (`Numeric` picks the key's nodes and takes the tip from the last);
    for the IPOPT problems ``residual_tip(w, par, steps) -> (g, [p(L); R(L)])`` and
    ``order(par)``; and the root-finding loops of `kernels`, ``quasi_newton`` and
    ``newton``. A segment of ``steps < 2**bits`` steps runs the blocks of ``2**j`` steps (``j < bits``)
    whose bit is set in ``steps``."""
    src = graph.source
    if src is None:
        raise ValueError("family_functions needs a built graph (Graph.source)")
    prob, par_sx, z_sx, seg_sp = src["problem"], src["par"], src["z"], src["segments"]
    model, pl, layout = graph.model, graph.par, graph.layout
    n, nx, nz, nseg = pl.n, prob.nx, prob.nz, len(prob.lengths)
    assert graph.nw == nz, "condensed shooting: w = z"
    nn = 1 + nx + 3 + 2 * n  # node rows: s, x, u, theta, u_z
    alpha_sx, _, _, load_sx = pl.split(par_sx)
    xs = ca.SX.sym("x", nx)
    Xs = ca.SX.sym("X", nx, nz)
    patterns: dict = {}

    def looped(step, ny, name, nodes_rows=0):
        """(y, qh, bits of the step count) -> y, or (y, node columns), for a step
        (y, qh) -> y, or (y, column): blocks of 2**j steps, by doubling, each run or not."""
        y = ca.MX.sym("y", ny)
        qh = ca.MX.sym("qh", step.size1_in(1))
        block, conds = step, []
        for j in range(bits):
            if j:  # two blocks of 2**(j-1) steps
                outs = block.call([y, qh])
                outs2 = block.call([outs[0], qh])
                cols = [ca.horzcat(outs[1], outs2[1])] if nodes_rows else []
                block = ca.Function(f"{name}_{2 ** j}", [y, qh], [outs2[0]] + cols)
            skip = [y, ca.DM.zeros(nodes_rows, 2 ** j)] if nodes_rows else [y]
            conds.append(ca.Function.conditional(
                f"{name}_c{2 ** j}", [ca.Function(f"{name}_skip{2 ** j}", [y, qh], skip)], block))
        on = ca.MX.sym("on", bits)
        yk, cols = y, []
        for j, cond in enumerate(conds):
            outs = cond.call([on[j], yk, qh])
            yk = outs[0]
            cols += outs[1:]
        return ca.Function(name, [y, qh, on], [yk] + ([ca.horzcat(*cols)] if cols else []))

    def pattern(sp):
        """Looped segment functions for one set of tubes present."""
        present = tuple(s is not None for s in sp)
        if present in patterns:
            return patterns[present]
        i = len(patterns)
        spv = [ca.SX.sym(f"sp{j}", 4) if s is not None else None for j, s in enumerate(sp)]
        al = ca.SX.sym("alpha", n)
        ld = ca.SX.sym("load", N_LOAD)
        q = ca.vertcat(*[v for v in spv if v is not None], al, ld)
        sp_sym = [None if v is None else tuple(v[j] for j in range(4)) for v in spv]
        f = model.rhs(xs, sp_sym, al, _load_dict(ld))  # as graph.build_graph's rhs_k
        rhs = ca.Function(f"{prefix}_rhs{i}", [xs, q], [f], {"cse": True})
        rhs_j = ca.Function(f"{prefix}_rhsj{i}", [xs, Xs, q], [f, ca.jtimes(f, xs, Xs)],
                            {"cse": True})
        # Node outputs as graph.build_graph's `nodes`: curvature, twist, torsion u_z.
        th, tau = model.twist(xs, al)
        uz = ca.vertcat(*[0 if s is None else tau[j] / s[1] for j, s in enumerate(sp_sym)])
        out = ca.Function(f"{prefix}_out{i}", [xs, q],
                          [ca.densify(ca.vertcat(model.curvature(xs, sp_sym, al), th, uz))],
                          {"cse": True})
        nq = q.numel()
        qh = ca.MX.sym("qh", nq + 1)
        qm, h = qh[:nq], qh[nq]
        y = ca.MX.sym("y", nx)
        step = ca.Function(f"{prefix}_step{i}", [y, qh], [rk4(lambda v: rhs(v, qm), y, h)])
        yj = ca.MX.sym("yj", nx * (1 + nz))

        def augmented(v):  # the variational equations: d/dz of x' = f(x)
            fv, fj = rhs_j(v[:nx], ca.reshape(v[nx:], nx, nz), qm)
            return ca.vertcat(fv, ca.vec(fj))
        step_j = ca.Function(f"{prefix}_stepj{i}", [yj, qh], [rk4(augmented, yj, h)])
        ys = ca.MX.sym("ys", nx + 1)  # [x; s]
        x1 = rk4(lambda v: rhs(v, qm), ys[:nx], h)
        s1 = ys[nx] + h
        step_n = ca.Function(f"{prefix}_stepn{i}", [ys, qh],
                             [ca.vertcat(x1, s1), ca.vertcat(s1, x1, out(x1, qm))])
        patterns[present] = {
            "seg": looped(step, nx, f"{prefix}_seg{i}"),
            "segj": looped(step_j, nx * (1 + nz), f"{prefix}_segj{i}"),
            "segn": looped(step_n, nx + 1, f"{prefix}_segn{i}", nodes_rows=nn),
            "out": out, "present": [1 if p else 0 for p in present]}
        return patterns[present]

    # Per segment: [section parameters of the tubes present, alpha, loads, step h].
    steps_sx = ca.SX.sym("steps", nseg)
    seg_q = [ca.vertcat(*[ca.vertcat(*s) for s in sp if s is not None], alpha_sx,
                        load_sx[:N_LOAD], length / steps_sx[k])
             for k, (length, sp) in enumerate(zip(prob.lengths, seg_sp))]
    segpar = ca.Function(f"{prefix}_segpar", [par_sx, steps_sx], seg_q, {"cse": True})
    x0 = prob.x0(z_sx)
    init = ca.Function(f"{prefix}_x0", [z_sx, par_sx],
                       [ca.densify(x0), ca.densify(ca.jacobian(x0, z_sx))])
    afters = []
    for k in range(nseg):
        xa, conds = prob.after[k](xs)
        c = ca.vertcat(*conds) if conds else ca.SX(0, 1)
        afters.append(ca.Function(f"{prefix}_after{k}", [xs, par_sx],
                                  [xa, c, ca.jacobian(xa, xs), ca.jacobian(c, xs)]))
    tip_c = prob.tip(xs)
    tipf = ca.Function(f"{prefix}_tipc", [xs, par_sx], [tip_c, ca.jacobian(tip_c, xs)])

    w = ca.MX.sym("w", nz)
    par = ca.MX.sym("par", pl.size)
    steps = ca.MX.sym("steps", nseg)
    qs = segpar.call([par, steps])  # a list, also for one segment
    # The bits of each segment's step count (which blocks of 2**j steps run).
    on = [ca.vertcat(*[ca.fmod(ca.floor(steps[k] / 2 ** j), 2) for j in range(bits)])
          for k in range(nseg)]
    x, X = init(w, par)
    xr = xn = x
    sn = ca.MX(0)
    g, G, gr, cols = [], [], [], []
    p0 = pattern(seg_sp[0])
    cols.append(ca.vertcat(0, x, p0["out"](x, qs[0][:-1])))
    for k, sp in enumerate(seg_sp):
        pat = pattern(sp)
        yj = pat["segj"](ca.vertcat(x, ca.vec(X)), qs[k], on[k])
        x, X = yj[:nx], ca.reshape(yj[nx:], nx, nz)
        xa, c, Ja, Jc = afters[k](x, par)
        g.append(c)
        G.append(ca.mtimes(Jc, X))
        x, X = xa, ca.mtimes(Ja, X)
        xr = pat["seg"](xr, qs[k], on[k])
        xr, cr = afters[k](xr, par)[:2]
        gr.append(cr)
        yn, c_k = pat["segn"](ca.vertcat(xn, sn), qs[k], on[k])
        cols.append(c_k)
        xn, sn = afters[k](yn[:nx], par)[0], yn[nx]
    t, Jt = tipf(x, par)
    g.append(t)
    G.append(ca.mtimes(Jt, X))
    gr.append(tipf(xr, par)[0])
    names = ["w", "par", "steps"]
    fns = {
        "residual": ca.Function(f"{prefix}_residual", [w, par, steps],
                                [ca.densify(ca.vertcat(*gr))], names, ["g"]),
        "residual_jacobian": ca.Function(
            f"{prefix}_residual_jacobian", [w, par, steps],
            [ca.densify(ca.vertcat(*g)), ca.densify(ca.vertcat(*G))], names, ["g", "jac_g_w"]),
        "nodes": ca.Function(f"{prefix}_nodes", [w, par, steps],
                             [ca.densify(ca.horzcat(*cols))], names, ["nodes"]),
    }
    # For the IPOPT problems (`nlp`): g and the tip [p(L); R(L) column-major], and the
    # margins of the event order (>= 0 while q keeps this family's layout).
    fns["residual_tip"] = ca.Function(f"{prefix}_residual_tip", [w, par, steps],
                                      [ca.densify(ca.vertcat(*gr)),
                                       ca.densify(xr[nx - 18:nx - 6])], names, ["g", "tip"])
    fns["order"] = ca.Function(f"{prefix}_order", [par_sx], [ca.densify(graph.order(par_sx))],
                               ["par"], ["margin"])
    fns["quasi_newton"] = kernels.quasi_newton_kernel(fns["residual_tip"], prefix, nz, pl.size,
                                                      nseg)
    fns["newton"] = kernels.newton_kernel(fns["residual_tip"], fns["residual_jacobian"], prefix,
                                          nz, pl.size, nseg)
    zg = ca.MX.sym("z", nz)
    fns["guess"] = ca.Function(f"{prefix}_guess", [zg, par], [ca.densify(graph.guess(zg, par))],
                               ["z", "par"], ["w"])
    meta = {"family": repr((layout, model.name, bits)), "model": model.name, "bits": bits,
            "nx": nx, "nz": nz, "n": n,
            "presence": [[1 if s is not None else 0 for s in sp] for sp in seg_sp],
            "tube_end_segments": [layout.tube_end_segment(i) for i in range(n)],
            "casadi": ca.__version__}
    return fns, meta


if __name__ == "__main__":  # `compile_in_background`'s detached process
    compile_cache(wait=True, names=set(sys.argv[1:]))
