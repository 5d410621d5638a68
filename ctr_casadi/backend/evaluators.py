"""Fast evaluation of one function, numpy in, numpy out, on persistent buffers: a CasADi
``Function`` through its ``FunctionBuffer`` (`FunctionEvaluator`, about 1 us of overhead per
call instead of ~80 us for a plain call), or a function of a compiled library through
ctypes, without importing casadi (`LibraryFunction`, `Library`: a library of the disk cache,
loaded only when it passes `disk_cache.verified`)."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ..model.lazy_casadi import ca
from .disk_cache import verified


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


class FunctionEvaluator:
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


class LibraryFunction:
    """One function of a compiled family library, called through ctypes on persistent numpy
    buffers (the generated C API: ``f(arg, res, iw, w, mem)``, ``f_work``, ``f_sparsity_*``):
    what `FunctionEvaluator` does for a CasADi ``Function``, without importing casadi."""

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


class Library(dict):
    """The functions ``names`` (key: C name) of a compiled family library, each set up for
    ctypes on first use (~0.3 ms each; a batch uses two or three of a family's seven).
    OSError when ``so`` fails `disk_cache.verified` (then it is never loaded)."""

    def __init__(self, so: Path, names: dict):
        import ctypes
        super().__init__()
        if not verified(so):
            raise OSError(f"{so}: missing, or failed the disk cache's check")
        self._lib, self._names = ctypes.CDLL(str(so)), dict(names)
        if getattr(self._lib, f"{so.stem}_casadi_int_size")() != ctypes.sizeof(ctypes.c_longlong):
            raise OSError(f"{so}: casadi_int is not a C long long")
        for cname in self._names.values():  # every function is there (or the library is damaged)
            getattr(self._lib, cname)

    def __missing__(self, key):
        self[key] = LibraryFunction(self._lib, self._names[key])
        return self[key]
