"""Who may write a batch output: one batch at a time.

``OUT.csv.lock``, next to a batch output ``OUT.csv``, is locked (``flock``, exclusive) by
the one batch writing ``OUT.csv``: a second one is refused at once instead of mixing its
rows into the first one's (or truncating them). It is named after the resolved path, so
two spellings of one output share it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

from ..description.errors import InputError

try:
    import fcntl
except ImportError:  # not on a POSIX system: no locking
    fcntl = None


def _beside(out: Path, suffix: str) -> Path:
    real = Path(os.path.realpath(out))
    return real.with_name(real.name + suffix)


def lock_path(out: str | Path) -> Path:
    return _beside(Path(out), ".lock")


@contextmanager
def exclusive(out: str | Path):
    """Hold the lock of the batch output ``out`` (non-blocking: `InputError` naming --out
    when another process holds it). The lock file stays (removing it could let two
    writers lock two different files)."""
    if fcntl is None:
        yield
        return
    path = lock_path(out)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise InputError("--out", f"cannot make the lock file '{path}' ({exc.strerror})") \
            from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError("--out", f"another ctr batch is writing '{out}' (it holds "
                                      f"'{path}'): wait for it to finish, or give another "
                                      "--out") from None
        yield
    finally:
        os.close(fd)  # releases the lock
