"""What the benchmark and study scripts share: the machine a timing was taken on, timing a
call at its best of several runs, one child process's wall time, exit code, stderr and peak
memory, writing a result's JSON, table and figure, and the test suite's independent scipy
solver."""

from __future__ import annotations

import importlib.util
import os
import platform
import subprocess
import time
from pathlib import Path

from ..backend import settings
from .reports import json_text


def machine() -> dict:
    """What this run's timings depend on: the CPU and its cores, the load average now, the
    versions of Python, CasADi, numpy and scipy, the C compiler and its flags."""
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip()
                   for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cc = settings.compiler()
    version = subprocess.run([cc, "--version"], capture_output=True, text=True
                             ).stdout.splitlines()[0] if cc else None
    import casadi
    import numpy
    import scipy
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "casadi": casadi.__version__, "numpy": numpy.__version__,
            "scipy": scipy.__version__, "cc": version, "cflags": settings.cflags(),
            "load_average_start": os.getloadavg()}


def machine_text(m: dict, load_end=None) -> str:
    """The sentence a report names its machine (`machine`) with; ``load_end``: the load
    average at the end of the run."""
    end = "" if load_end is None else f", {load_end[0]:.1f} at the end"
    return (f"Machine: {m['cpu']}, {m['cores']} cores, load average "
            f"{m['load_average_start'][0]:.1f} at the start{end}; Python {m['python']}, "
            f"CasADi {m['casadi']}, scipy {m['scipy']}, {m['cc']} {' '.join(m['cflags'])}.")


def best_of(fn, repeats: int = 3):
    """``(fastest seconds, last result)`` of ``repeats`` calls of ``fn()``."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run_process(argv, env, workdir: Path):
    """Wall time, exit code, stderr and max RSS (KB) of one child process (its stdout in
    ``workdir/stdout.txt``)."""
    with (workdir / "stdout.txt").open("wb") as fo, (workdir / "stderr.txt").open("wb") as fe:
        t = time.perf_counter()
        proc = subprocess.Popen(argv, env=env, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
    return wall, os.waitstatus_to_exitcode(status), (workdir / "stderr.txt").read_text(), \
        usage.ru_maxrss


def wait_for_background_compiles(cache: Path, timeout: float = 300):
    """Wait until no compilation left by an exited process runs in ``cache`` (each leaves a
    ``tmp-*`` directory until it is done)."""
    t = time.time()
    while list(cache.glob("tmp-*")) and time.time() - t < timeout:
        time.sleep(0.2)


def write_results(out: Path, stem: str, results: dict, markdown, figure,
                  seconds: float | None = None):
    """``stem.json`` (``results``), ``stem.md`` (``markdown(results, path)``) and ``stem.png``
    (``figure(results, path)``) in the folder ``out``, and a line saying so."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json_text(results, indent=1) + "\n")
    markdown(results, out / f"{stem}.md")
    figure(results, out / f"{stem}.png")
    print(f"wrote {out / stem}.json, {stem}.md, {stem}.png"
          + ("" if seconds is None else f" in {seconds:.0f} s"))


#: The `ctr` command as a child process, isolated from the current directory.
CTR = ("-I", "-c", "from ctr_casadi.cli.main import entry; entry()")


def load_test_oracle(repository: Path):
    """The test suite's independent numpy/scipy solver of the model (``tests/reference.py``
    of the checkout at ``repository``: it imports nothing from ctr_casadi), loaded from its
    file: the scripts' scipy baseline and reference."""
    spec = importlib.util.spec_from_file_location("reference", repository / "tests" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
