"""Output paths, checked before the work starts: an error naming the option instead of a
traceback after minutes of solving."""

from __future__ import annotations

import os
from pathlib import Path

from ..description.errors import InputError

#: Figure formats a ``--plot`` file may have (matplotlib's, without extra packages).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".jpg", ".jpeg", ".eps", ".ps", ".tif",
                   ".tiff")


def check_output_path(path, option: str, *, figure: bool = False) -> Path:
    """``path`` as a file that can be written: not a directory, its directory made (or
    there) and writable, and (``figure``) a format a figure can be saved in."""
    path = Path(path)
    if figure and path.suffix.lower() not in FIGURE_SUFFIXES:
        raise InputError(option, f"'{path}': a figure is saved as one of "
                                 f"{', '.join(FIGURE_SUFFIXES)}")
    if path.is_dir():
        raise InputError(option, f"'{path}' is a directory: name a file in it")
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(option, f"cannot make the directory '{parent}' ({exc.strerror})") \
            from None
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise InputError(option, f"'{path}' cannot be written (permission denied)")
    return path
