"""Discretisations of the split-boundary BVP, as swappable strategies.

A strategy turns the continuous problem, handed to it as a `Problem` (right-hand
side per segment, segment lengths, the state at the base as a function of the base
unknowns ``z``, the jumps and conditions at each segment end, the tip conditions)
into a square nonlinear system ``g(w) = 0``. Every strategy puts ``z`` first in
``w``. Segment boundaries sit on every discontinuity: the strategies integrate up to
a jump and never across it.

- `Shooting`: an explicit RK4 integrator with sub-steps. ``condensed=True`` (single
  shooting) keeps only ``z`` as unknowns, the small system a Newton iteration likes;
  ``condensed=False`` is direct multiple shooting, with the state at the start of every
  shooting interval an unknown and continuity constraints between intervals.
- `Collocation`: orthogonal collocation on each interval (Legendre or Radau points of
  a chosen degree), the state at every collocation point an unknown.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..description.checks import flag, integer, real
from ..description.errors import InputError
from ..model.lazy_casadi import ca
from ..model.problem import Problem


@dataclass(frozen=True)
class Transcription:
    w: ca.SX
    g: ca.SX
    w_guess: ca.SX  # a guess of w as an expression of z (forward simulation)
    node_s: list  # arc length of each output node
    node_x: list  # state at each output node
    node_segment: list[int]  # segment of each output node


def rk4(f, x, h):
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@dataclass(frozen=True)
class Shooting:
    """Shooting with RK4 (error O(h^4)). Each segment gets the fewest shooting intervals
    of ``substeps`` RK4 steps that keeps the step at most ``max_step`` (counts rounded up
    to 1, 2, 3, 4, 6, 8, 12, ... so that nearby ``q`` share a graph)."""

    max_step: float = 5e-3
    """Longest RK4 step (m). The default is the coarsest that met 1e-6 m tip accuracy in every
    case measured (2-6 tubes, loaded, precurvatures up to 40/m: results/bench/fk.md); 8e-3
    costs ~35% less and meets it up to ~20/m."""
    substeps: int = 2
    """RK4 steps per shooting interval."""
    condensed: bool = True
    """True: single shooting (unknowns z only). False: direct multiple shooting."""

    name = "shooting"
    resolution_field = "max_step"

    def __post_init__(self):
        _checked(self, "substeps", integer)
        _checked(self, "max_step", real, 1e-4, unit="m")  # (finer: hours, beyond the model)
        _checked(self, "condensed", flag)

    def resolution(self, lengths) -> tuple[int, ...]:
        """Shooting intervals per segment for these numeric segment lengths."""
        h = self.max_step * self.substeps
        return tuple([_rounded_count(ell / h) for ell in lengths])

    def symbolic_resolution(self, lengths):
        """`resolution` of an expression of the segment lengths (a CasADi column): the
        shooting intervals per segment, as an expression (a compiled path solve,
        `tasks.path_executable`)."""
        return _rounded_count_expression(lengths / (self.max_step * self.substeps))

    def transcribe(self, prob: Problem, z: ca.SX) -> Transcription:
        w, g, guess = [z], [], [z]
        x = sim = prob.x0(z)
        s = 0
        nodes_s, nodes_x, nodes_k = [s], [x], [0]
        for k, (length, f, count) in enumerate(zip(prob.lengths, prob.rhs, prob.intervals)):
            h = length / (count * self.substeps)
            for j in range(count):
                if not self.condensed and (k, j) != (0, 0):
                    node = ca.SX.sym(f"x_{k}_{j}", prob.nx)
                    w.append(node)
                    guess.append(sim)
                    g.append(node - x)  # continuity
                    x = node
                for _ in range(self.substeps):
                    x = rk4(f, x, h)
                    if not self.condensed:
                        sim = rk4(f, sim, h)
                    s = s + h
                    nodes_s.append(s)
                    nodes_x.append(x)
                    nodes_k.append(k)
            x, conditions = prob.after[k](x)
            if not self.condensed:
                sim, _ = prob.after[k](sim)
            g += conditions
        g.append(prob.tip(x))
        return Transcription(ca.vertcat(*w), ca.vertcat(*g), ca.vertcat(*guess),
                             nodes_s, nodes_x, nodes_k)


@dataclass(frozen=True)
class Collocation:
    """Orthogonal collocation with ``degree`` points per interval at the roots of Legendre
    (order 2 * degree) or Radau (order 2 * degree - 1) polynomials; each segment gets the
    fewest intervals no longer than ``max_interval`` (counts rounded as for `Shooting`)."""

    max_interval: float = 0.03
    """Longest collocation interval (m)."""
    degree: int = 4
    """Collocation points per interval."""
    scheme: str = "legendre"
    """'legendre' or 'radau'."""

    name = "collocation"
    resolution_field = "max_interval"

    def __post_init__(self):
        _checked(self, "degree", integer, 1, 9)  # (CasADi's collocation points: to 9)
        _checked(self, "max_interval", real, 1e-3, unit="m")
        if self.scheme not in ("legendre", "radau"):
            raise InputError("collocation.scheme", f"unknown scheme '{self.scheme}'; allowed: "
                                                   "legendre, radau")

    def resolution(self, lengths) -> tuple[int, ...]:
        return tuple([_rounded_count(ell / self.max_interval) for ell in lengths])

    def coefficients(self):
        """C[r][j]: derivative of Lagrange basis r at point j; D[r]: basis r at 1."""
        tau = [0.0] + ca.collocation_points(self.degree, self.scheme)
        d = self.degree
        C = [[0.0] * (d + 1) for _ in range(d + 1)]
        D = [0.0] * (d + 1)
        for r in range(d + 1):
            basis = [1.0]
            for q in range(d + 1):
                if q != r:
                    basis = _poly_mul(basis, [-tau[q] / (tau[r] - tau[q]), 1 / (tau[r] - tau[q])])
            D[r] = sum(c for c in basis)
            deriv = [i * c for i, c in enumerate(basis)][1:]
            for j in range(d + 1):
                C[r][j] = sum(c * tau[j] ** i for i, c in enumerate(deriv))
        return tau, C, D

    def transcribe(self, prob: Problem, z: ca.SX) -> Transcription:
        tau, C, D = self.coefficients()
        d = self.degree
        w, g, guess = [z], [], [z]
        x = sim = prob.x0(z)
        s = 0
        nodes_s, nodes_x, nodes_k = [s], [x], [0]
        for k, (length, f, count) in enumerate(zip(prob.lengths, prob.rhs, prob.intervals)):
            h = length / count
            for j in range(count):
                xc = [ca.SX.sym(f"xc_{k}_{j}_{r}", prob.nx) for r in range(d)]
                w += xc
                guess += [rk4(f, sim, tau[r + 1] * h) for r in range(d)]
                for col in range(1, d + 1):
                    slope = C[0][col] * x + sum(C[r][col] * xc[r - 1] for r in range(1, d + 1))
                    g.append(h * f(xc[col - 1]) - slope)
                x = D[0] * x + sum(D[r] * xc[r - 1] for r in range(1, d + 1))
                sim = rk4(f, sim, h)
                s = s + h
                nodes_s.append(s)
                nodes_x.append(x)
                nodes_k.append(k)
            x, conditions = prob.after[k](x)
            sim, _ = prob.after[k](sim)
            g += conditions
        g.append(prob.tip(x))
        return Transcription(ca.vertcat(*w), ca.vertcat(*g), ca.vertcat(*guess),
                             nodes_s, nodes_x, nodes_k)


METHODS = {"shooting": Shooting, "collocation": Collocation}


def make_method(method) -> Shooting | Collocation:
    """A strategy from a name ('shooting', 'collocation') or a strategy object."""
    if isinstance(method, (Shooting, Collocation)):
        return method
    if not isinstance(method, str) or method not in METHODS:
        raise InputError("method", f"unknown method '{method}'; allowed: {', '.join(METHODS)}")
    return _default_method(method)


@lru_cache(maxsize=None)
def _default_method(name: str) -> Shooting | Collocation:
    """One default strategy object per name (they are immutable)."""
    return METHODS[name]()


def _checked(obj, name: str, check, *args, **kwargs):
    """Field ``name`` of a strategy through ``check`` (`description.checks`), stored as the
    plain number it returns (a numpy integer: the same key as an int)."""
    object.__setattr__(obj, name, check(getattr(obj, name), f"{obj.name}.{name}", *args,
                                        **kwargs))


_COUNTS = [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256]


def _rounded_count(x: float) -> int:
    """The smallest count in 1, 2, 3, 4, 6, 8, 12, ... that is >= x."""
    i = bisect_left(_COUNTS, x - 1e-9)
    return _COUNTS[i] if i < len(_COUNTS) else int(np.ceil(x))


def _rounded_count_expression(x):
    """`_rounded_count` of each entry of an expression ``x``."""
    out = ca.ceil(x)
    for c in reversed(_COUNTS):
        out = ca.if_else(x - 1e-9 <= c, c, out)
    return out


def _poly_mul(a, b):
    out = [0.0] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out
