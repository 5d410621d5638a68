"""Progress bars, the one helper every long piece of work uses: tqdm's on an interactive
stderr, shown once the work has taken `DELAY` seconds; nothing otherwise.

tqdm is imported only when a bar is shown: its import (~30 ms) is a noticeable part of a
short non-interactive batch.
"""

from __future__ import annotations

import sys

#: Seconds before a bar appears: work that ends sooner shows none.
DELAY = 2.0


def interactive() -> bool:
    """Whether stderr is a terminal: somebody is watching."""
    return sys.stderr.isatty()


def progress(iterable=None, *, show: bool | None = None, **options):
    """``tqdm(iterable, **options)`` (cleared when done, unless ``leave``) when ``show``
    (None: when stderr is a terminal), else ``iterable`` itself. With no ``iterable``, a bar
    to `update` by hand (a silent one when not shown); either works as a context manager."""
    if show is None:
        show = interactive()
    if not show:
        return _Silent() if iterable is None else iterable
    from tqdm import tqdm
    options.setdefault("delay", DELAY)
    options.setdefault("leave", False)
    return tqdm(iterable, **options)


class _Silent:
    """The bar when none is shown: every call does nothing."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n=1):
        pass

    def set_postfix_str(self, text=""):
        pass

    def close(self):
        pass
