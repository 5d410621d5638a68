"""What a batch output belongs to, and who may write it.

Next to a batch output ``OUT.csv`` lie

- ``OUT.csv.json``, its record: the *binding* (everything that determines its rows: the
  command, the package version, the robot's content, the loads, the model, the method and
  the options that change rows; the command builds it) and, after an interruption, the
  warm-start state to continue from (``interrupted``: the number of rows it follows, a
  digest of the file's text up to them, and the state). `--resume` refuses an output
  whose binding differs from its own, naming what differs;
- ``OUT.csv.lock``, locked (``flock``, exclusive) by the one batch writing ``OUT.csv``: a
  second one is refused at once instead of mixing its rows into the first one's.

Both are named after the resolved path, so two spellings of one output share them.
"""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

from .. import __version__
from ..description.errors import InputError
from ..description.loads import Loads
from ..description.robot import Robot
from ..description.robot_file import robot_to_toml

try:
    import fcntl
except ImportError:  # not on a POSIX system: no locking
    fcntl = None

#: The ``format`` of a record this version writes and reads.
FORMAT = "ctr-batch 1"


def _beside(out: Path, suffix: str) -> Path:
    real = Path(os.path.realpath(out))
    return real.with_name(real.name + suffix)


def record_path(out: str | Path) -> Path:
    return _beside(Path(out), ".json")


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


def write_atomically(path: Path, text: str, *, sync: bool = False):
    """``text`` as the file ``path``, written beside it and renamed over it (a crash leaves
    the old file or the new one); ``sync``: on disk before the rename."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w") as fh:
        fh.write(text)
        if sync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def batch_binding(command: str, robot: Robot, loads: Loads, **options) -> dict:
    """What determines a batch's rows, recorded with its output for ``--resume`` to check:
    the command, this version, the robot's content (digest), the loads and ``options``
    (JSON-able: model, method, ...)."""
    digest = hashlib.sha256(robot_to_toml(robot).encode()).hexdigest()
    return {"command": command, "ctr_casadi": __version__, "robot": robot.name,
            "robot_content": f"sha256:{digest}", "loads": asdict(loads), **options}


def write_record(out: str | Path, binding: dict, interrupted: dict | None = None):
    """Write the record of ``out`` atomically (a crash leaves the old one or the new one)."""
    data = {"format": FORMAT, "binding": binding}
    if interrupted is not None:
        data["interrupted"] = interrupted
    write_atomically(record_path(out), json.dumps(data), sync=True)


def remove_record(out: str | Path):
    record_path(out).unlink(missing_ok=True)


def read_record(out: str | Path) -> dict:
    """The record of ``out``; `InputError` naming --resume when it is missing or damaged
    (then nothing says which batch wrote the rows)."""
    path = record_path(out)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("--resume", f"'{out}' has no record of the batch that wrote it "
                                     f"('{path}' is missing: not written by this version "
                                     "of ctr): its rows cannot be checked; give another "
                                     "--out, or run without --resume to start afresh") \
            from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError("--resume", f"cannot read '{path}', the record of '{out}' ({exc}); "
                                     "give another --out, or run without --resume") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or \
            not isinstance(data.get("binding"), dict):
        raise InputError("--resume", f"'{path}' is not a record of a ctr batch; give another "
                                     "--out, or run without --resume")
    return data


def check_binding(record: dict, binding: dict, out: str | Path):
    """`InputError` naming --resume and what differs when ``out`` was written by a batch
    bound to something else than ``binding``."""
    differ = _differences(record["binding"], json.loads(json.dumps(binding)))
    if differ:
        raise InputError("--resume", f"'{out}' was written by another batch ({'; '.join(differ)}"
                                     "): give another --out for this one, or resume with the "
                                     "robot and options that wrote it")


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for key in list(new) + [k for k in old if k not in new]:
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key} {_show(a)} then, {_show(b)} now")
    return out


def _show(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, str) and value.startswith("sha256:"):
        return value[:19]  # 12 hex digits name it well enough
    return json.dumps(value)
