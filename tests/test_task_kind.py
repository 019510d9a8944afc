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


def test_every_kind_has_its_per_kind_parameters_and_a_grasp() -> None:
    """A kind added to the registry without its parameters, its source table or a grasp for
    its hold fails here, not deep inside a run."""
    import numpy as np

    from stages.common import grasp
    from stages.instances.params import LayoutSpec
    from stages.instances.params import Params as InstancesParams
    from stages.segment.params import Params as SegmentParams
    from stages.simulate.params import Params as SimulateParams

    ip = InstancesParams()
    for k in task.KINDS.values():
        assert k.of(ip, "{}_size_m") == k.nominal_size_m
        assert k.of(SegmentParams(), "roi_radius_{}_m") > 0
        assert k.of(SimulateParams(), "{}_mass_kg") > 0
        assert k.of(SimulateParams(), "{}_friction") > 0
        assert k.source in {f.name for f in LayoutSpec.__dataclass_fields__.values()}
        T = grasp.T_obj_tcp(k, k.nominal_size_m)
        assert T.shape == (4, 4) and np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
        closed = k.closed_finger_m(k.nominal_size_m, 0.035)
        assert closed == (k.nominal_size_m[1] / 2 if k.fingers else 0.035)


def test_what_the_properties_decide() -> None:
    brick, tile = task_kind("brick"), task_kind("tile")
    assert brick.stacked and not tile.stacked          # courses rest on earlier objects
    assert tile.in_frame and not brick.in_frame        # goes up from below into a frame
    assert (brick.reference, tile.reference) == ("brick", "ceiling_frame")
    assert task.names_where("counts_objects") == ("brick",)
    assert task.names_where("fingers") == ("brick",)
    assert task_kind(brick) is brick                   # a kind passes through
