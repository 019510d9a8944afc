"""Task kinds: what differs between a brick on a wall and a tile in a ceiling frame, in one
place instead of ``kind == "brick"`` tests spread over the stages.

A :class:`TaskKind` says how the object is held, how it is symmetric, where it waits, how a
Table I cell counts it, and the words for it. :func:`task_kind` looks one up by the name the
recordings, layouts and records carry (``"brick"``, ``"tile"``).

Example:
    >>> task_kind("brick").hold, task_kind("tile").hold
    ('fingers', 'vacuum')
    >>> task_kind("tile").place_turns((0.302, 0.302, 0.014))
    (0.0, 1.5707963267948966, 3.141592653589793, 4.71238898038469)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class KindLook:
    """How a kind's objects are drawn (RGBA in [0, 1]; Rerun and Foxglove alike).

    Attributes:
        object_rgba: the object itself (plan / simulate: held, placed).
        goal_rgba: its goal ghost in the plan / simulate views.
        source_rgba: the objects waiting at their source in the plan view.
        layout_goal_rgba: a goal in the instances view (the layout: the object's colour,
            translucent).
        layout_source_rgba: an object at its source in the instances view.
    """

    object_rgba: RGBA
    goal_rgba: RGBA
    source_rgba: RGBA
    layout_goal_rgba: RGBA
    layout_source_rgba: RGBA


@dataclass(frozen=True)
class TaskKind:
    """One kind of construction task.

    Attributes:
        name: ``"brick"`` or ``"tile"`` (the name in recordings, layouts and records).
        hold: ``"fingers"`` (the Franka Hand closes on the object) or ``"vacuum"`` (a pad on
            a rod holds it from below).
        square_symmetric: a square object is unchanged by quarter turns about its z (a tile);
            otherwise only by a half turn (a brick).
        source: where the objects wait: ``"pile"`` (bricks) or ``"stack"`` (tiles).
        counts_objects: a Table I cell counts the objects placed before the first failure
            (walls); False: the cell is whether every object was installed (ceilings).
        plural: the word for several objects (``"bricks"``).
        stacked: the objects rest on those placed before (a wall's courses): the layout's
            support check and plinths, the planner's corner repair and set-down from above,
            and the simulation's wall metrics (disturbed neighbours) apply.
        in_frame: the object goes up from below into a ceiling frame: the frame's geometry
            comes with the layout, the robot starts hand up, the recording lifts it, and the
            simulation holds it until the frame supports it.
        reference: the kind of the reference object a demonstration's sidecar names (the
            brick below, or the ceiling frame).
        nominal_size_m: the usual (l, b, h) [m] (the ingest stage's unit-mistake check and the
            instances stage's default size).
        source_label: the word for the source in a task instance's ``source`` label.
        look: its colours in every view (:class:`KindLook`).
    """

    name: str
    hold: str
    square_symmetric: bool
    source: str
    counts_objects: bool
    plural: str
    stacked: bool
    in_frame: bool
    reference: str
    nominal_size_m: tuple[float, float, float]
    source_label: str
    look: KindLook

    @property
    def fingers(self) -> bool:
        """The Franka Hand's fingers close on the object (else they stay open)."""
        return self.hold == "fingers"

    def closed_finger_m(self, object_size_m: Sequence[float], open_m: float) -> float:
        """Each finger's opening while the object is held [m]: half the object's breadth
        when the fingers close on it, else ``open_m`` (they stay open)."""
        return float(object_size_m[1]) / 2.0 if self.fingers else float(open_m)

    def of(self, params: object, template: str) -> object:
        """This kind's value of a per-kind parameter: ``template`` names the field with
        ``{}`` for the kind's name, e.g. ``kind.of(params, "{}_mass_kg")``."""
        return getattr(params, template.format(self.name))

    def place_turns(self, object_size_m: Sequence[float]) -> tuple[float, ...]:
        """Turns about the object's own z that leave its goal unchanged [rad]."""
        l, b = float(object_size_m[0]), float(object_size_m[1])
        if self.square_symmetric and abs(l - b) <= 1e-6 * max(l, b):
            return (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)
        return (0.0, math.pi)

    def cell_value(self, placed_before_first_failure: int, all_succeeded: bool) -> int | bool:
        """Table I's value of one cell: a count (walls) or all-or-nothing (ceilings)."""
        return int(placed_before_first_failure) if self.counts_objects else bool(all_succeeded)


BRICK = TaskKind("brick", hold="fingers", square_symmetric=False, source="pile",
                 counts_objects=True, plural="bricks", stacked=True, in_frame=False,
                 reference="brick", nominal_size_m=(0.1016, 0.0508, 0.0508),
                 source_label="pile",
                 look=KindLook(object_rgba=(0.75, 0.2, 0.12, 1.0), goal_rgba=(0.2, 0.8, 0.3, 0.25),
                               source_rgba=(0.75, 0.45, 0.2, 0.5),
                               layout_goal_rgba=(0.80, 0.30, 0.20, 0.35),
                               layout_source_rgba=(0.75, 0.15, 0.10, 1.0)))
TILE = TaskKind("tile", hold="vacuum", square_symmetric=True, source="stack",
                counts_objects=False, plural="tiles", stacked=False, in_frame=True,
                reference="ceiling_frame", nominal_size_m=(0.302, 0.302, 0.014),
                source_label="tile_stack",
                look=KindLook(object_rgba=(0.92, 0.92, 0.88, 1.0), goal_rgba=(0.2, 0.8, 0.3, 0.25),
                              source_rgba=(0.75, 0.75, 0.7, 0.5),
                              layout_goal_rgba=(0.85, 0.85, 0.80, 0.45),
                              layout_source_rgba=(0.90, 0.90, 0.85, 1.0)))
#: Every task kind by name.
KINDS: dict[str, TaskKind] = {k.name: k for k in (BRICK, TILE)}
#: Their names, in order.
TASK_KINDS: tuple[str, ...] = tuple(KINDS)


def task_kind(name: str | TaskKind) -> TaskKind:
    """The task kind called ``name`` (a :class:`TaskKind` is returned as it is).

    Raises:
        ValueError: not a known kind.
    """
    if isinstance(name, TaskKind):
        return name
    try:
        return KINDS[name]
    except (KeyError, TypeError):
        raise ValueError(f"task kind must be one of {list(TASK_KINDS)}, got {name!r}") from None


def names_where(attribute: str) -> tuple[str, ...]:
    """The names of the kinds whose ``attribute`` is true, in order (for filtering tables by
    their ``kind`` column), e.g. ``names_where("counts_objects")`` -> ``("brick",)``."""
    return tuple(k.name for k in KINDS.values() if getattr(k, attribute))
