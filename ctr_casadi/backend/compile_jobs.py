"""Compilations: C from CasADi's code generator built by the system C compiler into the disk
cache, one process per job in the background (or waited for), and `Compilable`, what runs
on the VM until a library of it is compiled (families, IPOPT problems)."""

from __future__ import annotations

import os
import shlex
import shutil
import sys
import threading
import time
from pathlib import Path

from ..model.lazy_casadi import ca
from .disk_cache import INSTALL, cache_ok, warn_cache
from .settings import NLP_PREFIX, cache_dir, cflags, compile_after, compiler, mode, say

#: One entry per compilation finished in this process (dicts: what, seconds, path, ...).
BUILD_LOG: list[dict] = []
_JOBS: list["CompileJob"] = []
#: Held while a family or problem changes its backend or starts a compilation.
LOCK = threading.RLock()


def run_compiler(argv: list[str], *, wait: bool, then: str = "",
                  log: Path | None = None):
    """Run the C compiler (its output to ``log``), then the shell command ``then`` if it
    succeeded, in the directory of ``log`` (the compilation's own, in the cache; not the
    user's). Every compiler invocation goes through here (the tests spy on it)."""
    import subprocess  # imported here: a run that compiles nothing does not pay for it
    cmd = shlex.join(argv) + (f" >{shlex.quote(str(log))} 2>&1" if log else "") + \
        (f" && {then}" if then else "")
    proc = subprocess.Popen(["sh", "-c", cmd], cwd=log.parent if log else None,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL)
    if wait:
        proc.wait()
    return proc


class CompileJob:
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
                say(f"compiled {entry['what']} in {seconds:.1f} s (code generation "
                     f"{entry['codegen_seconds']:.2f} s, {entry['cc']} "
                     f"{' '.join(entry['cflags'])}); cached as {self.so}")
            else:
                try:
                    err = (self.tmp / "cc.log").read_text(errors="replace").strip()[:300]
                except OSError:
                    err = f"exit status {self.proc.returncode}"
                say(f"compiling {self.info['what']} failed ({err}); using the CasADi VM")
            shutil.rmtree(self.tmp, ignore_errors=True)
        return self._result


def compiler_busy() -> bool:
    """A compilation started by this process is running (one compiler at a time)."""
    return any(not job.done() for job in _JOBS)


def wait_for_jobs(timeout: float | None = None):
    """Wait for the background compilations started by this process."""
    for job in list(_JOBS):
        job.wait(timeout)


def compiling_elsewhere(d: Path, lib: str, minutes: float = 10.0) -> bool:
    """Another compilation of ``lib`` started less than ``minutes`` ago (its temporary
    directory is removed when it succeeds; a failed one is not retried before then)."""
    now = time.time()
    try:
        return any(now - tmp.stat().st_mtime < 60 * minutes for tmp in d.glob(f"tmp-{lib}-*"))
    except OSError:
        return False


def start_library_compile(so: Path, functions, what: str, wait: bool,
                          names: dict | None = None) -> CompileJob | None:
    """Write the CasADi ``functions`` as C (CasADi's ``CodeGenerator``) into a temporary
    directory of the cache and compile them to the library ``so`` (a path in the cache:
    `disk_cache.library_path`), in the background unless ``wait``: the one compilation path
    of the families and of the IPOPT problems (`nlp`). None when there is no compiler or
    cache, or when another process is compiling it."""
    cc = compiler()
    d, lib = cache_dir(), so.stem
    if cc is None or not cache_ok() or compiling_elsewhere(d, lib):
        return None
    import tempfile
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f"tmp-{lib}-", dir=d))
    except OSError as exc:
        warn_cache(exc)
        return None
    t0 = time.perf_counter()
    c_file = tmp / f"{lib}.c"
    cg = ca.CodeGenerator(c_file.name, {"with_header": False})
    for f in functions:
        cg.add(f)
    cg.generate(str(tmp) + os.sep)
    codegen = time.perf_counter() - t0
    tmp_so = tmp / f"{lib}.so"
    flags = cflags(lib.startswith(NLP_PREFIX), c_file.stat().st_size)
    argv = [cc, *flags, "-shared", "-fPIC", "-o", str(tmp_so), str(c_file), "-lm"]
    # On success the library's digest is recorded and the library moved into place
    # (`disk_cache.INSTALL`), and the temporary directory removed (also when this process
    # has exited by then); on failure it keeps the C file and cc.log.
    then = (shlex.join([sys.executable or "python3", "-I", "-c", INSTALL, str(tmp_so), str(so)])
            + f" && rm -rf {shlex.quote(str(tmp))}")
    info = {"what": what, "codegen_seconds": codegen, "cc": cc, "cflags": flags}
    megabytes = c_file.stat().st_size / 1e6
    per_mb = {"-O3": 15.0, "-O2": 12.0, "-O1": 6.0, "-O0": 3.0}.get(flags[0] if flags else "", 10.0)
    say(f"compiling {what} once ({'now' if wait else 'in the background'}, about "
        f"{max(1, round(per_mb * megabytes))} s); later runs reuse it")
    return CompileJob(run_compiler(argv, wait=wait, then=then, log=tmp / "cc.log"), so, names or {},
                t0, info, tmp)


class Compilable:
    """What a family and an IPOPT problem (`nlp.NlpSolver`) share: they run on the VM until a
    library of theirs is in the disk cache, and compile one when hot. Subclasses give
    ``_load()`` (use a cached library: bool), ``_start(wait)`` (start compiling: a `CompileJob` or
    None) and ``_use(job)`` (switch to a finished job's library: bool)."""

    backend = "vm"
    compile_failed = False
    _job: "CompileJob | None" = None
    _vm_seconds = 0.0
    _next_try = 0.0  # when a VM call may next try to compile (or find a library)

    def compile(self, wait: bool = True) -> bool:
        """Compile now (``wait=False``: in the background). True when the compiled functions
        are in use (without waiting: or being compiled)."""
        with LOCK:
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
            self.poll()
            return self.backend == "compiled" or self._job is not None

    def poll(self):
        """Use a finished compilation (or note that it failed)."""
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
            self.poll()
        elif (self._vm_seconds >= compile_after() and mode() == "auto"
              and time.monotonic() >= self._next_try and not compiler_busy()):
            self._next_try = time.monotonic() + 1.0  # (another process may be compiling it)
            self.compile(wait=False)
