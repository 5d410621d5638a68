"""Fault injection into the disk cache (`backend.disk_cache`): truncated, replaced and foreign
files, and a cache directory others can write. Each run is a fresh `ctr solve` process on a
copy of one warm cache; it must exit 0 with the tip of the healthy run, and what it loads
is observed (a planted library announces that it was loaded by creating a file)."""

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import CTR

SOLVE = ["solve", "two_tube", "--alpha=0.3,2.0", "--beta=-0.08,-0.05", "--json"]
CC = shutil.which("gcc") or shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")
#: Loaded, this library creates the file $CANARY_FILE (a stand-in for someone else's code).
CANARY_C = r"""
#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void canary(void) {
    const char *path = getenv("CANARY_FILE");
    FILE *f = path ? fopen(path, "w") : NULL;
    if (f) { fputs("loaded\n", f); fclose(f); }
}
int f(const double **arg, double **res, long long *iw, double *w, int mem) { return 0; }
"""


def _run(cache: Path, *, canary: Path | None = None, **env):
    full = {**os.environ, "CTR_CASADI_CACHE": str(cache), "CTR_CASADI_CFLAGS": "-O0",
            "CTR_CASADI_COMPILE": "auto", "CTR_CASADI_CC": "/nonexistent/cc", **env}
    if canary is not None:
        full["CANARY_FILE"] = str(canary)
    proc = subprocess.run([*CTR, *SOLVE], env=full, capture_output=True, text=True,
                          timeout=300)
    tip = json.loads(proc.stdout)["tip"]["position"] if proc.returncode == 0 else None
    return proc, tip


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """A cache with the family compiled (both its parts) and the tip it gives."""
    cache = tmp_path_factory.mktemp("warm") / "cache"
    proc, tip = _run(cache, CTR_CASADI_COMPILE="always", CTR_CASADI_CC=CC or "/nonexistent/cc")
    assert proc.returncode == 0, proc.stderr
    return cache, tip


@pytest.fixture
def cache(warm, tmp_path):
    """A copy of the warm cache for one test (its files as written, private)."""
    copy = tmp_path / "cache"
    shutil.copytree(warm[0], copy)
    return copy


def _library(cache: Path) -> Path:
    """The family's main library (the one every solve loads)."""
    (so,) = [p for p in cache.glob("ctr_*.so")
             if "_analysis_" not in p.name and "_snap_" not in p.name]
    return so


def _sum(path: Path) -> Path:
    """The sidecar of a cache file (`disk_cache.sum_path`)."""
    return path.with_name(path.name + ".sum")


def _intact(path: Path) -> bool:
    """``path`` is there, with the size and SHA-256 its sidecar records."""
    import hashlib
    rec = _sum(path).read_text().split()
    data = path.read_bytes()
    return hashlib.sha256(data).hexdigest() == rec[0] and len(data) == int(rec[1])


def _plant_canary(dest: Path, tmp_path: Path, *, seal: bool):
    """Replace ``dest`` by the canary library (``seal``: with a matching sidecar, as someone
    who can write the directory would leave it)."""
    src = tmp_path / "canary.c"
    src.write_text(CANARY_C)
    built = tmp_path / "canary.so"
    subprocess.run([CC, "-shared", "-fPIC", "-o", str(built), str(src)], check=True)
    data = built.read_bytes()
    dest.write_bytes(data)
    os.chmod(dest, 0o755)
    if seal:
        import hashlib
        _sum(dest).write_text(f"{hashlib.sha256(data).hexdigest()} {len(data)}\n")
    return built


def test_every_file_of_the_cache_has_its_digest(warm):
    cache, _ = warm
    files = [p for p in cache.iterdir() if p.suffix != ".sum"]
    assert {p.suffix for p in files} == {".json", ".casadi", ".so"}
    assert all(_intact(p) for p in files)
    assert all(not p.stat().st_mode & 0o022 for p in cache.iterdir())
    assert cache.stat().st_mode & 0o777 == 0o700


@needs_cc
@pytest.mark.parametrize("rebuild", [False, True], ids=["no compiler", "compiler"])
def test_a_truncated_library_is_removed_and_rebuilt(warm, cache, rebuild):
    """The old code loaded it and died of SIGBUS (exit 135, nothing on stderr)."""
    so = _library(cache)
    size = so.stat().st_size
    os.truncate(so, size // 3)
    env = {"CTR_CASADI_CC": CC, "CTR_CASADI_COMPILE": "always"} if rebuild else {}
    proc, tip = _run(cache, **env)
    assert proc.returncode == 0, proc.stderr
    assert np.allclose(tip, warm[1], rtol=0, atol=1e-12)
    assert f"removed the cache file {so}" in proc.stderr and "bytes" in proc.stderr
    if rebuild:  # compiled anew, with its digest
        assert "compiled" in proc.stderr and _intact(so)
    else:  # gone: the solve ran on the VM
        assert not so.exists() and not _sum(so).exists()
    again, tip2 = _run(cache)  # and the next run is quiet
    assert again.returncode == 0 and "removed" not in again.stderr
    assert np.allclose(tip2, tip, rtol=0, atol=1e-12)


def test_a_library_changed_in_place_is_not_loaded(warm, cache):
    """Same size, its mtime put back, after a run that hashed it and recorded its stat: the
    ctime tells (the kernel sets it on every write)."""
    so = _library(cache)
    proc, _ = _run(cache)  # the first load hashes it and records its stamp
    assert proc.returncode == 0 and len(_sum(so).read_text().split()) == 6
    st = so.stat()
    time.sleep(0.05)  # past the clock tick of the last ctime
    data = bytearray(so.read_bytes())
    data[len(data) // 2] ^= 0xFF
    with open(so, "r+b") as f:
        f.write(data)
    os.utime(so, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert so.stat().st_size == st.st_size and so.stat().st_mtime_ns == st.st_mtime_ns
    proc, tip = _run(cache)
    assert proc.returncode == 0, proc.stderr
    assert np.allclose(tip, warm[1], rtol=0, atol=1e-12)
    assert f"removed the cache file {so}" in proc.stderr and "digest" in proc.stderr
    assert not so.exists()


def test_a_truncated_serialized_family_is_rebuilt(warm, cache):
    (vm,) = cache.glob("ctr_*.casadi")
    os.truncate(vm, vm.stat().st_size // 2)
    proc, tip = _run(cache, CTR_CASADI_COMPILE="never")  # the VM form is what it loads
    assert proc.returncode == 0, proc.stderr
    assert np.allclose(tip, warm[1], rtol=0, atol=1e-12)
    assert f"removed the cache file {vm}" in proc.stderr
    assert _intact(vm)  # written anew from a graph


@needs_cc
def test_a_replaced_serialized_family_is_not_unpacked(warm, cache, tmp_path):
    """A ``.casadi`` file holding an external function loads its library when unpacked
    (the old code ran the canary); one that is not as written is never unpacked."""
    import casadi as ca
    (vm,) = cache.glob("ctr_*.casadi")
    built = _plant_canary(tmp_path / "planted.so", tmp_path, seal=False)
    ser = ca.StringSerializer()
    ser.pack(ca.external("f", str(built)))
    vm.write_text(ser.encode())
    canary = tmp_path / "loaded"
    proc, tip = _run(cache, canary=canary, CTR_CASADI_COMPILE="never")
    assert proc.returncode == 0, proc.stderr
    assert np.allclose(tip, warm[1], rtol=0, atol=1e-12)
    assert not canary.exists()
    assert f"removed the cache file {vm}" in proc.stderr and _intact(vm)


@needs_cc
def test_a_cache_others_can_write_is_not_used(warm, cache, tmp_path):
    """A group-writable cache: whatever is in it (here a library with a valid digest) is
    not loaded, a warning names the directory and the fix, and nothing is written there."""
    so = _library(cache)
    _plant_canary(so, tmp_path, seal=True)
    os.chmod(cache, 0o775)
    before = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    canary = tmp_path / "loaded"
    proc, tip = _run(cache, canary=canary)
    assert proc.returncode == 0, proc.stderr
    assert np.allclose(tip, warm[1], rtol=0, atol=1e-12)
    assert not canary.exists()
    assert f"not using the cache {cache}" in proc.stderr and f"chmod go-w {cache}" in proc.stderr
    assert proc.stderr.count("not using the cache") == 1
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == before
    os.chmod(cache, 0o700)  # fixed as the warning says: the cache is used again
    proc, _ = _run(cache, canary=canary)
    assert proc.returncode == 0 and "not using the cache" not in proc.stderr
    assert canary.exists()  # (its digest is valid: the check above was the directory's)


@needs_cc
@pytest.mark.parametrize("how", ["group-writable", "another owner"])
def test_a_foreign_file_in_the_cache_is_not_loaded(warm, cache, tmp_path, how):
    so = _library(cache)
    _plant_canary(so, tmp_path, seal=True)
    if how == "group-writable":
        os.chmod(so, 0o775)
    else:
        if os.getuid() != 0:
            pytest.skip("changing a file's owner needs root")
        os.chown(so, 65534, 65534)
    canary = tmp_path / "loaded"
    proc, tip = _run(cache, canary=canary)
    assert proc.returncode == 0, proc.stderr
    assert np.allclose(tip, warm[1], rtol=0, atol=1e-12)
    assert not canary.exists()
    assert f"removed the cache file {so}" in proc.stderr
    assert ("writable by group" if how == "group-writable" else "owned by uid 65534") \
        in proc.stderr
    assert not so.exists()
