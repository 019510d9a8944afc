"""The task-kind object: what differs between a brick and a tile, looked up by name."""

from __future__ import annotations

import doctest
import math

import pytest

from stages.common import task
from stages.common.task import TASK_KINDS, task_kind


def test_the_kinds_and_what_differs() -> None:
    assert TASK_KINDS == ("brick", "tile")
    brick, tile = task_kind("brick"), task_kind("tile")
    assert (brick.hold, tile.hold) == ("fingers", "vacuum")
    assert (brick.source, tile.source) == ("pile", "stack")
    assert brick.place_turns((0.1016, 0.0508, 0.0508)) == (0.0, math.pi)
    assert len(tile.place_turns((0.302, 0.302, 0.014))) == 4
    assert tile.place_turns((0.6, 0.3, 0.014)) == (0.0, math.pi)  # a rectangular tile
    assert brick.cell_value(7, False) == 7 and tile.cell_value(7, False) is False
    assert tile.cell_value(0, True) is True


def test_an_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match=r"task kind must be one of \['brick', 'tile'\]"):
        task_kind("window")


def test_examples() -> None:
    assert doctest.testmod(task).failed == 0
