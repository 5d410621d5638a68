"""The disk cache of compiled and serialized functions: entry names (hashes of what they
depend on), atomic writes, and pruning to the size limit (`settings.cache_limit`).

An entry ``ctr_<hash>`` is a family (`compiled`) or an IPOPT problem (``ctr_nlp_<hash>``,
`nlp`): ``<name>.json`` (metadata, touched on every use), ``<name>.casadi`` (serialized VM
functions) and ``<name>_<compiler hash>.so`` (compiled). Files appear atomically (written
aside, then renamed), so concurrent processes are safe.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path

from ..model.lazy_casadi import ca
from .settings import NLP_PREFIX, cache_dir, cache_enabled, cache_limit, cflags, say

try:  # hashlib's blake2b itself, without hashlib loading OpenSSL (~3 ms of a short process)
    from _blake2 import blake2b as _blake2b
except ImportError:  # pragma: no cover - other Python builds
    from hashlib import blake2b as _blake2b

#: The modules whose source a family's numbers depend on (paths in the package): a change
#: to any of them names new families.
SOURCES = ("model/graph.py", "model/problem.py", "model/mechanics.py", "model/layout.py",
           "description/robot.py", "discretisation/strategies.py",
           "discretisation/looped_shooting.py", "backend/compiled.py",
           "backend/newton_kernels.py")
_FINGERPRINT: list[str] = []
_CASADI: list[str] = []
_WARNED: set = set()


def digest(data: str | bytes) -> str:
    """The hex digest (BLAKE2b, 256 bits) naming cache entries."""
    return _blake2b(data.encode() if isinstance(data, str) else data, digest_size=32).hexdigest()


def source_fingerprint() -> str:
    """The hash of the `SOURCES`."""
    if not _FINGERPRINT:
        h = _blake2b(digest_size=32)
        here = Path(__file__).parent.parent
        for name in SOURCES:
            h.update((here / name).read_bytes())
        _FINGERPRINT.append(h.hexdigest())
    return _FINGERPRINT[0]


def casadi_identity() -> str:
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


def library_hash(name: str, cc: str) -> str:
    """The name of a family's compiled library: the family, the compiler and its flags."""
    text = json.dumps({"family": name, "cc": cc, "cflags": cflags(name.startswith(NLP_PREFIX)),
                       "platform": sys.platform,
                       "machine": os.uname().machine}, sort_keys=True)
    return f"{name}_{digest(text)[:12]}"


def prune(limit: int | None = None, in_use=frozenset()) -> int:
    """Remove the least recently used entries (a family's metadata, VM form and libraries)
    until the cache holds at most ``limit`` bytes (default `cache_limit`), never one named
    in ``in_use``, and compile leftovers older than an hour. Returns the entries removed."""
    d = cache_dir()
    if not cache_enabled() or not d.is_dir():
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


def entry_paths(name: str) -> dict[str, Path]:
    d = cache_dir()
    return {"meta": d / f"{name}.json", "vm": d / f"{name}.casadi"}


def write_atomic(path: Path, data: bytes | str):
    """Write atomically (a reader sees the old file, nothing, or the whole new file)."""
    part = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    if isinstance(data, str):
        part.write_text(data)
    else:
        part.write_bytes(data)
    os.replace(part, path)


def warn_cache(exc):
    if "cache" not in _WARNED:
        _WARNED.add("cache")
        say(f"cannot write the cache {cache_dir()} ({exc}); going on without it")
