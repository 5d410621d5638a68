"""A bounded in-process cache for the CasADi Functions built per graph."""

from __future__ import annotations

from collections import OrderedDict


class FunctionCache:
    """Keeps the ``size`` most recently used entries (graphs differ per transition-point
    order, so a long batch or calibration would otherwise grow without bound)."""

    def __init__(self, size: int = 64):
        self.size = size
        self._items: OrderedDict = OrderedDict()

    def __contains__(self, key):
        return key in self._items

    def __getitem__(self, key):
        self._items.move_to_end(key)
        return self._items[key]

    def __setitem__(self, key, value):
        self._items[key] = value
        self._items.move_to_end(key)
        if len(self._items) > self.size:
            self._items.popitem(last=False)

    def clear(self):
        self._items.clear()
