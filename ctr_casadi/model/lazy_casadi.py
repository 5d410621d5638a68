"""``ca``: the casadi module, imported on first use.

Every module of the package takes casadi from here (``from .lazy_casadi import ca``). A run
that only evaluates compiled libraries (a warm ``ctr solve --batch``: `compiled` loads
them with ctypes) then never imports casadi, which is ~15 ms of a ~0.25 s process. The
first attribute looked up imports it (under the import lock: thread-safe); each name is
then an ordinary attribute of this object."""

from __future__ import annotations

import importlib


class _Casadi:
    def __getattr__(self, name: str):
        if name.startswith("__") and name not in ("__version__", "__file__"):
            raise AttributeError(name)  # copy, pickle and inspect probe dunders
        value = getattr(importlib.import_module("casadi"), name)
        self.__dict__[name] = value
        return value

    def __repr__(self):
        return "<casadi, imported on first use>"


ca = _Casadi()
