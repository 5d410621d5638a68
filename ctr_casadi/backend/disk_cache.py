"""The disk cache of compiled and serialized functions: entry names (hashes of what they
depend on), atomic writes, and pruning to the size limit (`settings.cache_limit`).

An entry ``ctr_<hash>`` is a family (`compiled`) or an IPOPT problem (``ctr_nlp_<hash>``,
`nlp`): ``<name>.json`` (metadata, touched on every use), ``<name>.casadi`` (serialized VM
functions) and ``<name>_<compiler hash>.so`` (compiled). Files appear atomically (written
aside, then renamed), so concurrent processes are safe.

**What the cache trusts.** A library is code run in the process, and so is a ``.casadi``
file (a serialized external function loads its library when unpacked). The cache is used
only when its directory (created ``0o700``) belongs to the user and is not writable by
group or others (`cache_ok`; otherwise one warning names the directory and the fix, and
the process goes on without the disk cache, as with ``CTR_CASADI_CACHE=off``). Every file
the cache writes gets a sidecar ``<file>.sum`` (written first, atomically): the SHA-256 of
its bytes and its size (`write_atomic`; a compiled library's by `INSTALL`, the last step
of its compilation). Before a file is loaded, `verified` checks that it is the user's, not
writable by others, of the recorded size and with the recorded digest; a file that fails
(truncated, replaced, corrupted, or without a sidecar) is deleted with a one-line notice,
and the caller rebuilds it or goes on without it (the VM).

Hashing costs: SHA-256 without OpenSSL (Python's own ``_sha256``) hashes 60-150 MB/s on
this project's 2-core machine, and importing hashlib's OpenSSL instead takes 15-20 ms; a
warm one-shot ``ctr solve`` loads about 0.8 MB of libraries (a serialized family is 3-5 MB),
so hashing each on every load would add 5-15 ms to a ~250 ms process. Hence a file loaded
from its path (a library, a ``.casadi`` file) is hashed in full the first time it is loaded
after it was written, and its sidecar then also records its stat stamp (device, inode,
mtime and ctime in ns); later loads compare its size and stamp (a ``stat``, microseconds)
and hash it again only when they differ. A truncation, a replacement or any write to the
file changes its size, inode or ctime (the kernel sets the ctime on every change, to its
clock tick of a few ms, and no call sets it back), and another user cannot write it at
all (the ownership checks). The metadata, small, read whole and touched on every use, is
hashed on every load (microseconds).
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
from .settings import NLP_PREFIX, cache_dir, cache_limit, cflags, compiler, say, settings

try:  # hashlib's blake2b itself, without hashlib loading OpenSSL (~3 ms of a short process)
    from _blake2 import blake2b as _blake2b
except ImportError:  # pragma: no cover - other Python builds
    from hashlib import blake2b as _blake2b
try:  # the same for sha256 (the files' digests)
    from _sha256 import sha256 as _sha256
except ImportError:  # pragma: no cover - Python 3.12+, other builds
    try:
        from _sha2 import sha256 as _sha256
    except ImportError:
        from hashlib import sha256 as _sha256

#: The modules whose source a family's numbers depend on (paths in the package): a change
#: to any of them names new families.
SOURCES = ("model/graph.py", "model/problem.py", "model/mechanics.py", "model/layout.py",
           "description/robot.py", "discretisation/strategies.py",
           "discretisation/looped_shooting.py", "backend/compiled.py",
           "backend/newton_kernels.py")
_FINGERPRINT: list[str] = []
_CASADI: list[str] = []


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


def library_path(name: str) -> Path | None:
    """Where this compiler's library of ``name`` (a family, a part of one, an IPOPT problem)
    is in the cache (`library_hash`), whether it is there or not; None when there is no
    compiler or no disk cache."""
    cc = compiler()
    if cc is None or not cache_ok():
        return None
    return cache_dir() / f"{library_hash(name, cc)}.so"


def prune(limit: int | None = None, in_use=frozenset()) -> int:
    """Remove the least recently used entries (a family's metadata, VM form and libraries)
    until the cache holds at most ``limit`` bytes (default `cache_limit`), never one named
    in ``in_use``, and compile leftovers older than an hour. Returns the entries removed."""
    if not cache_ok():
        return 0
    d = cache_dir()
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


#: The last step of a compilation, run by its shell after the compiler (also when the
#: process that started it has exited) as ``python -I -c INSTALL BUILT DEST``: the digest of
#: the built library goes beside DEST (the sidecar of `write_atomic`), then the library,
#: not writable by others, to DEST. It imports nothing of the package.
INSTALL = """
import os, sys
from hashlib import sha256
built, dest = sys.argv[1:]
data = open(built, "rb").read()
part = f"{dest}.sum.{os.getpid()}.tmp"
with open(os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), "w") as f:
    f.write(f"{sha256(data).hexdigest()} {len(data)}\\n")
os.replace(part, dest + ".sum")
os.chmod(built, os.stat(built).st_mode & ~0o022)
os.replace(built, dest)
"""


def _put(path: Path, data: bytes):
    """Write ``data`` aside (not writable by others, whatever the umask), then rename."""
    part = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), "wb") as f:
        f.write(data)
    os.replace(part, path)


def sum_path(path: Path) -> Path:
    """The sidecar of a cache file: its digest and size (`write_atomic`, `verified`)."""
    return path.with_name(path.name + ".sum")


def write_atomic(path: Path, data: bytes | str):
    """Write atomically (a reader sees the old file, nothing, or the whole new file), after
    its sidecar (`sum_path`: the SHA-256 and size of ``data``, as `INSTALL` writes it)."""
    data = data.encode() if isinstance(data, str) else data
    _put(sum_path(path), f"{_sha256(data).hexdigest()} {len(data)}\n".encode())
    _put(path, data)


def _unsafe(st: os.stat_result) -> str | None:
    """Why a file or directory with this stat is not to be trusted, or None."""
    if st.st_uid != os.getuid():
        return f"owned by uid {st.st_uid}, not by you (uid {os.getuid()})"
    if st.st_mode & 0o022:
        return f"writable by group or others (mode {st.st_mode & 0o777:o})"
    return None


def cache_ok() -> bool:
    """True when the disk cache is on and may be loaded from: its directory (made ``0o700``
    when missing) is the user's and not writable by group or others. When it is not, one
    warning names the directory and the fix, and the process goes on without the disk
    cache (as with ``CTR_CASADI_CACHE=off``)."""
    d = settings().cache
    if d is None:
        return False
    try:
        try:
            st = os.stat(d)
        except FileNotFoundError:
            d.mkdir(mode=0o700, parents=True, exist_ok=True)
            st = os.stat(d)
    except OSError as exc:
        warn_cache(exc)
        return False
    why = _unsafe(st)
    if why is not None:
        say(f"not using the cache {d}: it is {why}, so others could put code in it; "
            f"going on without it (fix: chmod go-w {d}, or set CTR_CASADI_CACHE to a "
            "directory of yours, or CTR_CASADI_CACHE=off)", once=("unsafe", d))
    return why is None


def _stamp(st: os.stat_result) -> list[str]:
    return [str(st.st_dev), str(st.st_ino), str(st.st_mtime_ns), str(st.st_ctime_ns)]


def verified(path: Path, data: bytes | None = None) -> bool:
    """True when the cache file ``path`` may be loaded: its directory and the file are the
    user's and not writable by others, and it has the size and SHA-256 its sidecar
    recorded when it was written (``data``: its bytes, already read, hashed every time;
    without it the file is hashed once after each write, then its stat stamp stands for
    the digest: module docstring). A file that fails is deleted (with its sidecar) with a
    one-line notice, so that the caller builds it anew. False also when it is missing."""
    try:
        if _unsafe(os.stat(path.parent)) is not None:
            return False  # (`cache_ok` warns)
        st = os.stat(path)
    except OSError:
        return False
    side = sum_path(path)
    why = _unsafe(st)
    why = why and f"is {why}"
    if why is None:
        try:
            rec = side.read_text().split()
            size = int(rec[1])
        except (OSError, ValueError, IndexError):
            rec, size = [], None
        got = st.st_size if data is None else len(data)
        if size is None:
            why = "has no recorded digest"
        elif got != size:
            why = f"has {got} bytes, {size} when it was written"
        elif data is None and rec[2:] == _stamp(st):
            return True  # hashed since it was written, and untouched since
        else:
            try:
                ok = _sha256(path.read_bytes() if data is None else data).hexdigest() == rec[0]
            except OSError:
                return False
            if ok:
                if data is None:  # from now on its stamp stands for the digest
                    try:
                        _put(side, " ".join([*rec[:2], *_stamp(st)]).encode() + b"\n")
                    except OSError:
                        pass
                return True
            why = "differs from the digest recorded when it was written"
    for p in (path, side):
        try:
            p.unlink()
        except OSError:
            pass
    say(f"removed the cache file {path}: it {why}; it is rebuilt (or not used)")
    return False


def read_verified(path: Path) -> bytes:
    """The bytes of a cache file that passes `verified` (OSError when it does not)."""
    if not verified(path):
        raise OSError(f"{path}: missing or damaged")
    return path.read_bytes()


def warn_cache(exc):
    say(f"cannot write the cache {cache_dir()} ({exc}); going on without it", once="cache")
