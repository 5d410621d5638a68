"""The in-process caches of the package, in one holder: bounded caches of the CasADi
Functions built per graph (`FunctionCache`), memoised functions (`memoised`), and
`clear_all`, which empties every one of them (`compiled.reset`)."""

from __future__ import annotations

from collections import OrderedDict
from functools import lru_cache

_CLEARS: list = []  # the clear() of every cache made here


class FunctionCache:
    """Keeps the ``size`` most recently used entries (graphs differ per transition-point
    order, so a long batch or calibration would otherwise grow without bound)."""

    def __init__(self, size: int = 64):
        self.size = size
        self._items: OrderedDict = OrderedDict()
        _CLEARS.append(self.clear)

    def __contains__(self, key):
        return key in self._items

    def __getitem__(self, key):
        self._items.move_to_end(key)
        return self._items[key]

    def get(self, key, default=None):
        return self[key] if key in self._items else default

    def __setitem__(self, key, value):
        self._items[key] = value
        self._items.move_to_end(key)
        if len(self._items) > self.size:
            self._items.popitem(last=False)

    def items(self) -> list:
        return list(self._items.items())

    def clear(self):
        self._items.clear()


def memoised(maxsize: int | None = 64):
    """`functools.lru_cache`, registered with `clear_all`."""
    def wrap(fn):
        cached = lru_cache(maxsize=maxsize)(fn)
        _CLEARS.append(cached.cache_clear)
        return cached
    return wrap


def clear_all():
    """Empty every cache of the process made by this module."""
    for clear in _CLEARS:
        clear()
