"""Progress bars: tqdm's on an interactive stderr, nothing otherwise.

tqdm is imported only when a bar is shown: its import (~30 ms) is a noticeable part of a
short non-interactive batch.
"""

from __future__ import annotations

import sys


def progress(iterable, **options):
    """``tqdm(iterable, **options)`` when stderr is a terminal, else ``iterable`` itself."""
    if options.get("disable") is True or not sys.stderr.isatty():
        return iterable
    from tqdm import tqdm
    return tqdm(iterable, **options)
