"""Where the BVP's right-hand side jumps: the ordered transition points.

Every section end of every tube (``beta_i + cumulative section length``) and every
point force is an *event*. Events at ``s <= 0`` lie behind the base and only decide
which section of each tube is at the base; events in ``(0, L]`` cut the robot into
segments with smooth right-hand sides. The solver integrates each segment exactly
from one event to the next (never across a jump). The *order* of the events is the
layout's identity: positions are symbolic functions of ``beta``, section lengths and
point-force positions, so one graph serves every ``q`` with the same order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import accumulate

from ..description.errors import InputError


@dataclass(frozen=True)
class Event:
    kind: str  # "section": section `section` of tube `tube` ends; "point": point force `index`
    tube: int = -1
    section: int = -1
    index: int = -1


@dataclass(frozen=True)
class Layout:
    """Structure of one graph: tubes' section counts, event order, point-force count."""

    structure: tuple[int, ...]
    events: tuple[Event, ...]
    """Events in (0, L] in increasing arc length; the last one is the end of the robot."""
    base_sections: tuple[int, ...]
    """Per tube, the index of the section at s = 0."""
    n_point: int

    def __hash__(self):  # cached: graph lookups hash the layout of every solve
        if "_hash" not in self.__dict__:
            object.__setattr__(self, "_hash", hash((self.structure, self.events,
                                                    self.base_sections, self.n_point)))
        return self._hash

    @property
    def n(self) -> int:
        return len(self.structure)

    def active_sections(self) -> list[list[int | None]]:
        """Per segment, per tube: the section index in that segment, None if the tube ended."""
        current = list(self.base_sections)
        out = []
        for ev in self.events:
            out.append([c if c < self.structure[i] else None for i, c in enumerate(current)])
            if ev.kind == "section":
                current[ev.tube] += 1
        return out

    def tube_end_segment(self, tube: int) -> int:
        """Index of the segment at whose end tube ``tube`` ends."""
        for k, ev in enumerate(self.events):
            if ev.kind == "section" and ev.tube == tube and ev.section == self.structure[tube] - 1:
                return k
        raise AssertionError("every tube ends inside the robot")


def event_position(ev: Event, beta, section_lengths, point_s):
    """Arc length of an event; works on numbers and on CasADi symbols alike."""
    if ev.kind == "point":
        return point_s[ev.index]
    pos = beta[ev.tube]
    for j in range(ev.section + 1):
        pos = pos + section_lengths[ev.tube][j]
    return pos


@lru_cache(maxsize=32)
def _candidates(structure: tuple[int, ...], n_point: int) -> tuple[tuple[Event, ...], tuple]:
    """Every event: section ends, outer tubes first, then point forces; and the tube of
    each section end."""
    sections = tuple(Event("section", tube=i, section=j)
                     for i in range(len(structure)) for j in range(structure[i]))
    return sections + tuple(Event("point", index=k) for k in range(n_point)), \
        tuple(e.tube for e in sections)


_LAYOUTS: dict = {}  # one Layout object per distinct layout (cheap hashing and equality)


@lru_cache(maxsize=64)
def _section_ends(section_lengths: tuple[tuple[float, ...], ...]) -> tuple[float, ...]:
    """Every section's distal end relative to its tube's proximal end, outer tubes first."""
    return tuple(end for lengths in section_lengths for end in accumulate(lengths))


def layout_and_segments(structure: tuple[int, ...], beta, section_lengths: tuple, point_s
                        ) -> tuple[Layout, list[float]]:
    """The layout for numeric ``beta`` and the arc length of each of its segments
    (``section_lengths``: per tube, a tuple of its section lengths, as
    `Robot.section_lengths`). On every solve's path: plain floats, no numpy."""
    n_point = len(point_s)
    candidates, tube_of = _candidates(structure, n_point)
    beta = beta.tolist() if hasattr(beta, "tolist") else [float(b) for b in beta]
    positions = [beta[i] + end for i, end in zip(tube_of, _section_ends(section_lengths))]
    length = max(positions)
    for k, s in enumerate(point_s):
        if not 0 < s < length:
            raise InputError(f"point_force[{k + 1}].s", f"must lie inside the robot, 0 < s < "
                                                        f"L = {length:.6g} m, got {s}")
    positions += [float(s) for s in point_s]
    # Ties keep a fixed order: sections before point forces, outer tubes first. The
    # robot's last event then is the innermost tube's end (it ends at L).
    order = sorted(range(len(candidates)), key=positions.__getitem__)  # (stable: ties by k)
    inside = tuple([k for k in order if positions[k] > 0])
    base_sections = [0] * len(structure)
    for i, pos in zip(tube_of, positions):
        if pos <= 0:
            base_sections[i] += 1
    if abs(length) <= 1e-8 or not inside:
        raise InputError("beta", "the robot has no length in front of the base")
    key = (structure, inside, tuple(base_sections), n_point)
    layout = _LAYOUTS.get(key)
    if layout is None:
        layout = _LAYOUTS.setdefault(key, Layout(structure, tuple(candidates[k] for k in inside),
                                                 tuple(base_sections), n_point))
    ends = [positions[k] for k in inside]
    return layout, [b - a for a, b in zip([0.0] + ends[:-1], ends)]
