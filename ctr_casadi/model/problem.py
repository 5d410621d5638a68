"""The split-boundary BVP as a discretisation strategy receives it (`discretisation`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Problem:
    """What a strategy needs; every callable works on CasADi SX."""

    nx: int
    nz: int
    lengths: list  # per segment, its arc length (expression of the parameters)
    intervals: tuple[int, ...]  # per segment, the number of intervals (from `resolution`)
    rhs: list[Callable]  # per segment, x -> dx/ds
    x0: Callable  # z -> x(0)
    after: list[Callable]  # per segment, x -> (x after the jumps at its end, [conditions])
    tip: Callable  # x(L) -> tip conditions
