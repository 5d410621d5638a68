"""Exceptions raised by ctr_casadi.

`InputError` is raised for anything a user can fix in their input: it names the
field and says what is allowed. The CLI turns it into exit code 2.
`ConvergenceError` is raised when a solve did not converge; it carries the last
iterate (a `Solution` with ``converged=False``). The CLI turns it into exit code 1.
"""

from __future__ import annotations

from contextlib import contextmanager


class CTRError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(CTRError, ValueError):
    """Invalid input. ``field`` names the offending value (e.g. ``tube[2].length``)."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


@contextmanager
def as_field(field: str):
    """`InputError`s raised inside as errors of ``field`` (a parameter holding the checked
    value), their own field kept in the message: ``q0: beta[1]: must be <= 0``."""
    try:
        yield
    except InputError as exc:
        raise InputError(field, f"{exc.field}: {exc.message}") from None


class ConvergenceError(CTRError, RuntimeError):
    """A solve did not converge. ``solution`` holds the last iterate."""

    def __init__(self, message: str, solution=None):
        self.solution = solution
        super().__init__(message)
