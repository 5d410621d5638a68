"""Output paths, checked before the work starts: an error naming the option instead of a
traceback after minutes of solving."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ..description.errors import InputError

#: Figure formats a ``--plot`` file may have (matplotlib's, without extra packages).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".jpg", ".jpeg", ".eps", ".ps", ".tif",
                   ".tiff")


def check_output_path(path, option: str, *, figure: bool = False) -> Path:
    """``path`` as a file that can be written: not a directory, a device or a pipe (outputs
    are written beside it and renamed over it), its directory made (or there) and writable,
    and (``figure``) a format a figure can be saved in."""
    path = _path(path, option)
    if figure and path.suffix.lower() not in FIGURE_SUFFIXES:
        raise InputError(option, f"'{path}': a figure is saved as one of "
                                 f"{', '.join(FIGURE_SUFFIXES)}")
    if path.is_dir():
        raise InputError(option, f"'{path}' is a directory: name a file in it")
    if path.exists() and not path.is_file():
        raise InputError(option, f"'{path}' is not a regular file (a device, pipe or socket): "
                                 "name a file")
    check_output_dir(path.parent, option)
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(option, f"'{path}' cannot be written (permission denied)")
    return path


def check_output_dir(path, option: str) -> Path:
    """``path`` as a directory files can be written in: made if it is not there, and tried
    with a file of its own (permissions, read-only or pseudo file systems)."""
    path = _path(path, option)
    if path.exists() and not path.is_dir():
        raise InputError(option, f"'{path}' is a file, not a directory: name a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".ctr-write-test-"):
            pass
    except OSError as exc:
        raise InputError(option, f"cannot write in the directory '{path}' "
                                 f"({exc.strerror or exc})") from None
    return path


def _path(path, option: str) -> Path:
    if not isinstance(path, (str, Path)) or not str(path):
        raise InputError(option, f"must be a path, got {path!r}")
    return Path(path)
